//! One denoising step of the action expert at π0.5's full size, f32, random weights: the
//! attention of one layer — 50 action queries (8 heads sharing one key/value head of 256) over
//! the 552-token prefix cache and their own 50 keys — in place (what the CPU runs) and in
//! candle's tensor ops (the previous path), one projection for scale, and all 18 layers.
//!
//!     cargo bench -p vla-benches --bench expert_attention

use candle_core::{DType, Device, Module, Tensor};
use candle_nn::{VarBuilder, VarMap};
use vla_backbone::attention::{attend, attend_with_tensor_ops, KvBlock};
use vla_backbone::linear::Linear;
use vla_backbone::rope::Rope;
use vla_backbone::{Decoder, GemmaConfig, NoObserver};
use vla_benches::{median, report, runs, time_ms};

fn main() {
    let dev = Device::Cpu;
    let cfg = GemmaConfig::gemma_300m();
    let (heads, hd, width) = (cfg.num_heads, cfg.head_dim, cfg.width);
    let (actions, prefix) = (50, 552);
    let rand = |shape: &[usize]| Tensor::randn(0f32, 1f32, shape, &dev).expect("randn");
    let q = rand(&[1, heads, actions, hd]);
    let context = KvBlock {
        k: rand(&[1, 1, prefix, hd]),
        v: rand(&[1, 1, prefix, hd]),
    };
    let own = KvBlock {
        k: rand(&[1, 1, actions, hd]),
        v: rand(&[1, 1, actions, hd]),
    };
    let n = runs(20);
    let rate = |gflop: f64, s: &[f64]| format!("{:.1} GFLOP/s", gflop / (median(s) / 1e3));

    let attention_gflop = 2.0 * 2.0 * (heads * actions * (prefix + actions) * hd) as f64 / 1e9;
    let scale = (hd as f64).powf(-0.5);
    let s = time_ms(2, n, || {
        attend(&q, &[&context, &own], scale, Ok).expect("attend");
    });
    report("expert attention, in place", &s, &rate(attention_gflop, &s));
    let s = time_ms(2, n, || {
        attend_with_tensor_ops(&q, &[&context, &own], scale, Ok).expect("attend");
    });
    report(
        "expert attention, tensor ops",
        &s,
        &rate(attention_gflop, &s),
    );

    let x = rand(&[1, actions, width]);
    let q_proj = Linear::new(rand(&[heads * hd, width]), None);
    let s = time_ms(2, n, || {
        q_proj.forward(&x).expect("q_proj");
    });
    let gflop = 2.0 * (actions * heads * hd * width) as f64 / 1e9;
    report("expert q_proj (50 × 2048 × 1024)", &s, &rate(gflop, &s));

    // All 18 adaptive layers over the same cache: one denoising step's decoder.
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, &dev);
    let decoder = Decoder::load(&cfg, Some(width), vb).expect("expert");
    let cache: Vec<KvBlock> = (0..cfg.depth).map(|_| context.clone()).collect();
    let positions: Vec<i64> = (prefix as i64..(prefix + actions) as i64).collect();
    let rope = Rope::new(hd, cfg.rope_theta)
        .table(&positions, &dev)
        .expect("rope");
    let cond = rand(&[1, width]);
    let s = time_ms(1, runs(5), || {
        decoder
            .forward_with_cache(&x, Some(&cond), &rope, &cache, &mut NoObserver)
            .expect("expert forward");
    });
    report("expert decoder, 18 layers (one step)", &s, "");
}
