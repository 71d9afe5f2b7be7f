//! The AutoHorizon decision at π0.5's full size: a (18 layers, 8 heads, 50, 50) action block,
//! read cold (a 64 MB buffer is touched before each run, as the denoising steps that follow
//! the captured one evict it in practice).
//!
//!     cargo bench -p vla-benches --bench horizon

use autohorizon::alg::{autohorizon_from_capture, AutoHorizonConfig};
use autohorizon::attention::CaptureShape;
use vla_benches::{report, runs};

fn main() {
    let (layers, heads, p) = (18, 8, 50);
    let matrix = autohorizon::synthetic::radial_sink(p, 4.0, 0.5, 0.01).expect("synthetic matrix");
    let capture: Vec<f32> = (0..layers * heads)
        .flat_map(|_| matrix.iter().copied())
        .collect();
    let shape = CaptureShape {
        layers,
        heads,
        actions: p,
        keys: p,
    };
    let config = AutoHorizonConfig::default();
    let mut samples = Vec::new();
    let mut evict = vec![0u8; 64 << 20];
    for run in 0..runs(50) {
        evict.iter_mut().for_each(|b| *b = run as u8);
        std::hint::black_box(&evict);
        let started = std::time::Instant::now();
        let estimate = autohorizon_from_capture(&capture, shape, &config).expect("valid capture");
        samples.push(started.elapsed().as_secs_f64() * 1e3);
        std::hint::black_box(estimate.horizon);
    }
    report("autohorizon decision 18x8x50x50 (cold)", &samples, "");
}
