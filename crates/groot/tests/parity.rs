//! Parity with lerobot 0.5.1's GR00T N1.5 on the committed fixtures, raw-input contract: the
//! processor's token ids, pixel values, state and embodiment id as the reference fed them, the
//! reference's noise. Run with `--nocapture` for the measured differences.
//!
//! Two fixtures, the same tests on each (one module per fixture, see `fixture_tests!`):
//! `groot_tiny` (4 DiT blocks, 32 future tokens, 3 of 5 language-model layers) and
//! `groot_small_alt` (3 DiT blocks, so cross / self / cross; 5 future tokens; all 5 layers; the
//! cross-attention's q/k scaled ×5 so its softmax over the VL tokens is nearly one-hot).
//!
//! Each fixture carries, beside lerobot's float32 reference, lerobot's own action head run in
//! float64 on the same backbone features (`reference_f64.safetensors`,
//! tools/reference/groot/action_head_f64.py). Where lerobot's float32 is itself further from
//! float64 than a comparison's bound, the engine cannot be told apart from it at that bound: the
//! comparison is then judged against float64 (the engine's error no worse than lerobot's own, up to
//! `F64_SLACK`); otherwise against lerobot's float32 at the bound. See [`Judge::compare`]. The
//! float64 head starts from lerobot's float32 backbone features: the action head alone on
//! lerobot's VL features is judged so exactly; end to end, the engine's DiT starts from its own
//! VL features, and the allowance grows with how much further from float64's they are (see
//! [`Judge::end_to_end`]).

mod common;

use std::collections::HashMap;
use std::path::PathBuf;

use candle_core::{Device, Tensor};
use common::{
    fixture_dir, inputs, load_from, max_abs_diff, max_diff, noise, read_tensors, values, Array,
};
use vla_core::{Precision, StepSelection};
use vla_groot::{Encoded, Groot, GrootCapture, GrootSample};

/// The backbone's and the VL self-attention's outputs (width 64, |x| up to ~7): 1e-4.
const FEATURES: f64 = 1e-4;
/// Each step's velocity, as the actions: the actions are the noise plus dt × the velocities
/// (dt = 1/4), so a velocity bound looser than the actions' would not hold them, and one
/// tighter is not what the engine is asked for.
const VELOCITIES: f64 = 1e-4;
const ACTIONS: f64 = 1e-4;
/// Post-softmax attention weights (in [0, 1]).
const ATTENTION: f64 = 1e-5;
/// Judged against float64, the engine's max error may exceed lerobot float32's by this fraction
/// of it. Both are float32 computations of the same formulas with other summation orders (the
/// engine's tiled GEMMs and fused softmax against PyTorch's): their rounding errors are of one
/// distribution, and the maximum over a tensor of either is a random draw from it — demanding
/// the engine's to be the smaller one would be a coin toss per comparison. On the full-size
/// random N1.5 (tools/reference/groot/README.md) the engine's error against float64 was 0.95 to
/// 1.2 × lerobot's; on the two fixtures here, the action head alone, 0.63 to 1.18 × (column
/// `ratio` of the tests' output).
const F64_SLACK: f64 = 0.25;

/// A fixture: lerobot's float32 reference, its float64 action head, its meta.json.
struct Fixture {
    name: &'static str,
    dir: PathBuf,
    reference: HashMap<String, Array>,
    f64: HashMap<String, Array>,
    meta: serde_json::Value,
}

impl Fixture {
    fn open(name: &'static str) -> Self {
        let dir = fixture_dir(name);
        let meta: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("meta.json")).unwrap()).unwrap();
        let fixture = Fixture {
            name,
            reference: read_tensors(&dir.join("reference.safetensors")),
            // Required: a fixture without it could not apply the float64 rule.
            f64: read_tensors(&dir.join("reference_f64.safetensors")),
            meta,
            dir,
        };
        for key in [
            "vl_features",
            "velocities",
            "actions",
            "self_attention",
            "cross_attention",
        ] {
            let (want, got) = (&fixture.reference[key], &fixture.f64[key]);
            assert_eq!(got.shape, want.shape, "{name}: float64 {key} shape");
            assert_eq!(
                got.f64.len(),
                want.f32.len(),
                "{name}: float64 {key} is not F64"
            );
        }
        fixture.check_recorded_f64_errors();
        fixture
    }

    fn load(&self, layout: &str, precision: Precision) -> Groot {
        load_from(&self.dir, layout, precision)
    }

    fn steps(&self) -> usize {
        self.reference["velocities"].shape[0]
    }

    fn blocks(&self, key: &str) -> Vec<usize> {
        self.meta[key]
            .as_array()
            .unwrap_or_else(|| panic!("{}: meta.json has no {key}", self.name))
            .iter()
            .map(|b| b.as_u64().unwrap() as usize)
            .collect()
    }

    /// meta.json's record of lerobot's f32 − f64 (where the fixture script wrote one) is what
    /// the two files hold.
    fn check_recorded_f64_errors(&self) {
        let Some(recorded) = self.meta.get("f64_reference") else {
            return;
        };
        let lerobot_err = |key: &str, range: std::ops::Range<usize>| {
            max_abs_diff(
                key,
                &self.reference[key].f32[range.clone()],
                &self.f64[key].f64[range],
            )
        };
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * a.abs().max(b.abs());
        let all = self.reference["actions"].f32.len();
        let actions = recorded["max_abs_lerobot_f32_vs_f64"]["actions"]
            .as_f64()
            .unwrap();
        assert!(
            close(actions, lerobot_err("actions", 0..all)),
            "{}: meta.json actions",
            self.name
        );
        let per_step = self.reference["velocities"].f32.len() / self.steps();
        let velocities = recorded["max_abs_lerobot_f32_vs_f64_per_step"]["velocities"]
            .as_array()
            .unwrap();
        assert_eq!(velocities.len(), self.steps());
        for (s, v) in velocities.iter().enumerate() {
            let got = lerobot_err("velocities", s * per_step..(s + 1) * per_step);
            assert!(
                close(v.as_f64().unwrap(), got),
                "{}: meta.json velocity step {s}",
                self.name
            );
        }
    }

    fn tensor(&self, key: &str) -> Tensor {
        let a = &self.reference[key];
        Tensor::from_vec(a.f32.clone(), a.shape.as_slice(), &Device::Cpu).unwrap()
    }
}

/// The comparisons of one run, judged by one rule; [`Judge::finish`] prints them all, then fails
/// on any that did not hold (all of them are listed, not only the first).
struct Judge<'a> {
    fixture: &'a Fixture,
    run: &'static str,
    /// How many times further from float64's the DiT's input (the VL features) is than
    /// lerobot's float32 VL features are, at least 1: 1 when the DiT runs on lerobot's.
    input_ratio: f64,
    rows: Vec<String>,
    failures: Vec<String>,
}

impl<'a> Judge<'a> {
    /// A run whose DiT had lerobot's float32 VL features as input, as lerobot's own float32 and
    /// float64 DiTs had.
    fn on_lerobot_features(fixture: &'a Fixture, run: &'static str) -> Self {
        Judge {
            fixture,
            run,
            input_ratio: 1.0,
            rows: Vec::new(),
            failures: Vec::new(),
        }
    }

    /// A run from the processor's outputs: the engine's own backbone and VL features, compared
    /// first (at `FEATURES` against lerobot's float32: lerobot's float32 VL features are ~2e-6
    /// from float64's, far inside the bound). The DiT then starts `input_ratio` times as far
    /// from float64's input as lerobot's did (measured: 2.3 on groot_tiny, 2.8 on
    /// groot_small_alt — the backbones' f32 roundings differ by ~4e-6 and lerobot's float64 head
    /// starts from lerobot's backbone features). To first order a DiT output's error is its own
    /// rounding plus its input's error times the DiT's sensitivity, so a DiT as accurate as
    /// lerobot's (rounding ≤ (1 + F64_SLACK) × lerobot's) has an error of at most
    /// max(1 + F64_SLACK, input_ratio) × lerobot's: that is the limit where the comparison is
    /// judged against float64. The strict judgement is the action head alone's.
    fn end_to_end(fixture: &'a Fixture, run: &'static str, encoded: &Encoded) -> Self {
        let mut judge = Self::on_lerobot_features(fixture, run);
        let backbone = values(&encoded.backbone_features);
        judge.direct(
            "backbone features",
            &backbone,
            &fixture.reference["backbone_features"].f32,
            FEATURES,
        );
        let vl = values(&encoded.vl_features);
        judge.whole("VL features", &vl, "vl_features", FEATURES);
        let truth = &fixture.f64["vl_features"].f64;
        let ours = max_abs_diff("VL features vs f64", &vl, truth);
        let theirs = max_abs_diff(
            "lerobot VL features vs f64",
            &fixture.reference["vl_features"].f32,
            truth,
        );
        assert!(
            theirs > 0.0,
            "lerobot's float32 VL features are float64's exactly?"
        );
        judge.input_ratio = (ours / theirs).max(1.0);
        judge
    }

    /// `got` against lerobot's float32 at `bound`, for an output with no float64 counterpart.
    fn direct(&mut self, what: &str, got: &[f32], lerobot: &[f32], bound: f64) {
        let label = format!("{} {}: {what}", self.fixture.name, self.run);
        let direct = max_abs_diff(&format!("{label} vs lerobot f32"), got, lerobot);
        let ok = direct <= bound;
        self.row(
            format!(
                "{what:<22} {direct:>10.2e} {:>10} {:>10} {:>6}  f32: {direct:.2e} <= {bound:.0e}",
                "-", "-", "-"
            ),
            ok,
        );
    }

    fn row(&mut self, row: String, ok: bool) {
        let row = if ok { row } else { format!("{row}  FAILED") };
        if !ok {
            self.failures
                .push(format!("{} {}: {row}", self.fixture.name, self.run));
        }
        self.rows.push(row);
    }

    /// `got` against lerobot's float32 at `bound`, unless lerobot's float32 is itself more
    /// than `bound` from float64 (`truth`, the same elements): then `got`'s distance to float64
    /// must be at most max(1 + F64_SLACK, input_ratio) × lerobot's. Lengths that differ, or a NaN
    /// or infinity on any side, fail.
    fn compare(&mut self, what: &str, got: &[f32], lerobot: &[f32], truth: &[f64], bound: f64) {
        let label = format!("{} {}: {what}", self.fixture.name, self.run);
        let direct = max_abs_diff(&format!("{label} vs lerobot f32"), got, lerobot);
        let ours = max_abs_diff(&format!("{label} vs f64"), got, truth);
        let theirs = max_abs_diff(&format!("{label}: lerobot f32 vs f64"), lerobot, truth);
        let (judged, ok) = if theirs > bound {
            let factor = (1.0 + F64_SLACK).max(self.input_ratio);
            let limit = theirs * factor;
            (
                format!("f64: {ours:.2e} <= {factor:.2} × {theirs:.2e}"),
                ours <= limit,
            )
        } else {
            (format!("f32: {direct:.2e} <= {bound:.0e}"), direct <= bound)
        };
        let ratio = if theirs > 0.0 {
            ours / theirs
        } else {
            f64::INFINITY
        };
        self.row(
            format!(
                "{what:<22} {direct:>10.2e} {ours:>10.2e} {theirs:>10.2e} {ratio:>6.2}  {judged}"
            ),
            ok,
        );
    }

    fn whole(&mut self, what: &str, got: &[f32], key: &str, bound: f64) {
        let f = self.fixture;
        self.compare(what, got, &f.reference[key].f32, &f.f64[key].f64, bound);
    }

    /// Each step's velocity against that step's.
    fn velocities(&mut self, velocities: &[Tensor]) {
        let steps = self.fixture.steps();
        assert_eq!(velocities.len(), steps, "one velocity per step");
        let f = self.fixture;
        let (lerobot, truth) = (&f.reference["velocities"].f32, &f.f64["velocities"].f64);
        assert_eq!(
            lerobot.len(),
            truth.len(),
            "velocities: the references' lengths differ"
        );
        let per_step = lerobot.len() / steps;
        for (s, v) in velocities.iter().enumerate() {
            let range = s * per_step..(s + 1) * per_step;
            self.compare(
                &format!("velocity, step {s}"),
                &values(v),
                &lerobot[range.clone()],
                &truth[range],
                VELOCITIES,
            );
        }
    }

    fn finish(self) {
        println!(
            "{} {} — max |Δ|: engine − lerobot f32, engine − f64, lerobot f32 − f64, ratio, judged (DiT input ratio {:.2})",
            self.fixture.name, self.run, self.input_ratio
        );
        for row in &self.rows {
            println!("  {row}");
        }
        assert!(
            self.failures.is_empty(),
            "failed:\n{}",
            self.failures.join("\n")
        );
    }
}

/// The capture's bookkeeping is the fixture's: steps, blocks, heads, tokens.
fn check_capture(f: &Fixture, model: &Groot, capture: &GrootCapture) {
    let head = &model.config().action_head_cfg;
    let shape = &f.reference["self_attention"].shape;
    assert_eq!(capture.steps, (0..f.steps()).collect::<Vec<_>>());
    assert_eq!(capture.self_blocks, f.blocks("self_attention_blocks"));
    assert_eq!(capture.cross_blocks, f.blocks("cross_attention_blocks"));
    assert_eq!(capture.heads, shape[2]);
    assert_eq!(capture.tokens, shape[3]);
    assert_eq!(
        capture.tokens,
        1 + head.num_target_vision_tokens + head.action_horizon
    );
    assert_eq!(capture.vl_tokens, f.reference["cross_attention"].shape[4]);
}

/// The engine from the processor's outputs (its own backbone, VL self-attention and DiT), and
/// the judge of that run with its features already compared.
fn end_to_end<'a>(
    f: &'a Fixture,
    model: &Groot,
    run: &'static str,
    capture: &StepSelection,
) -> (GrootSample, Judge<'a>) {
    let inputs = inputs(&f.reference);
    let encoded = model.encode(&inputs).unwrap();
    let judge = Judge::end_to_end(f, run, &encoded);
    let sample = model
        .sample_encoded(&inputs, &encoded, &noise(&f.reference), capture)
        .unwrap();
    (sample, judge)
}

/// The DiT alone on lerobot's float32 VL features: the input lerobot's own float32 and float64
/// DiTs had.
fn on_lerobot_features(f: &Fixture, model: &Groot) -> GrootSample {
    let features = Encoded {
        backbone_features: f.tensor("backbone_features"),
        vl_features: f.tensor("vl_features"),
    };
    model
        .sample_encoded(
            &inputs(&f.reference),
            &features,
            &noise(&f.reference),
            &StepSelection::All,
        )
        .unwrap()
}

/// Velocities (each step), actions and both attentions of one run.
fn judge_the_dit(judge: &mut Judge, model: &Groot, sample: GrootSample) {
    judge.velocities(&sample.velocities);
    judge.whole("actions", &values(&sample.actions), "actions", ACTIONS);
    let capture = sample.attention.expect("every step captured");
    check_capture(judge.fixture, model, &capture);
    judge.whole(
        "self-attention",
        &capture.self_attention,
        "self_attention",
        ATTENTION,
    );
    judge.whole(
        "cross-attention",
        &capture.cross_attention,
        "cross_attention",
        ATTENTION,
    );
}

fn features_velocities_actions_and_attention(f: &Fixture) {
    let model = f.load("isaac", Precision::F32);
    let (sample, mut judge) = end_to_end(f, &model, "end to end", &StepSelection::All);
    judge_the_dit(&mut judge, &model, sample);
    judge.finish();
}

fn the_action_head_alone(f: &Fixture) {
    let model = f.load("isaac", Precision::F32);
    let sample = on_lerobot_features(f, &model);
    let mut judge = Judge::on_lerobot_features(f, "action head on lerobot's VL features");
    judge_the_dit(&mut judge, &model, sample);
    judge.finish();
}

/// The LeRobot layout (`_groot_model.` names, sizes from its `base_model_path`) is the same model.
fn the_lerobot_layout_gives_the_same_actions(f: &Fixture) {
    let inputs = inputs(&f.reference);
    let noise = noise(&f.reference);
    let isaac = f
        .load("isaac", Precision::F32)
        .sample(&inputs, &noise, &StepSelection::None)
        .unwrap();
    let model = f.load("lerobot", Precision::F32);
    let (lerobot, mut judge) = end_to_end(f, &model, "LeRobot layout", &StepSelection::None);
    assert_eq!(values(&isaac.actions), values(&lerobot.actions));
    assert_eq!(
        isaac.velocities.iter().flat_map(values).collect::<Vec<_>>(),
        lerobot
            .velocities
            .iter()
            .flat_map(values)
            .collect::<Vec<_>>()
    );
    judge.whole("actions", &values(&lerobot.actions), "actions", ACTIONS);
    judge.finish();
    assert!(isaac.attention.is_none() && lerobot.attention.is_none());
}

/// Capturing one step records that step alone, as the full capture has it, and changes nothing.
fn capturing_a_chosen_step_records_it_and_leaves_the_actions_alone(f: &Fixture) {
    let model = f.load("isaac", Precision::F32);
    let inputs = inputs(&f.reference);
    let noise = noise(&f.reference);
    let steps = f.steps();
    let all = model.sample(&inputs, &noise, &StepSelection::All).unwrap();
    let one = model
        .sample(&inputs, &noise, &StepSelection::Steps(vec![2]))
        .unwrap();
    let none = model.sample(&inputs, &noise, &StepSelection::None).unwrap();
    assert_eq!(values(&all.actions), values(&none.actions));
    assert_eq!(values(&one.actions), values(&none.actions));
    let (all, one) = (all.attention.unwrap(), one.attention.unwrap());
    assert_eq!(one.steps, vec![2]);
    let per_step = all.self_attention.len() / steps;
    assert_eq!(
        one.self_attention,
        all.self_attention[2 * per_step..3 * per_step]
    );
    let per_step = all.cross_attention.len() / steps;
    assert_eq!(
        one.cross_attention,
        all.cross_attention[2 * per_step..3 * per_step]
    );
}

/// Rows `prefix..` of each (block, head) of `step`'s (blocks, heads, tokens, tokens) weights:
/// the action queries.
fn action_rows<T: Copy>(
    data: &[T],
    steps: usize,
    step: usize,
    tokens: usize,
    prefix: usize,
) -> Vec<T> {
    let per_step = data.len() / steps;
    data[step * per_step..(step + 1) * per_step]
        .chunks_exact(tokens * tokens)
        .flat_map(|bh| bh.chunks_exact(tokens).skip(prefix).flatten().copied())
        .collect()
}

/// The horizon code's view of the capture (action queries over all the DiT tokens, action ×
/// action block apart) is the reference's attention cut the same way, and AutoHorizon decides the
/// same horizon on both.
fn autohorizon_reads_the_action_self_attention(f: &Fixture) {
    use autohorizon::{autohorizon_from_capture, AutoHorizonConfig, CaptureShape};

    let model = f.load("isaac", Precision::F32);
    let head = &model.config().action_head_cfg;
    let (sample, mut judge) = end_to_end(f, &model, "AutoHorizon's capture", &StepSelection::All);
    let capture = sample.attention.unwrap().action_self_attention();
    // The reference's (steps, self blocks, heads, tokens, tokens).
    let shape = &f.reference["self_attention"].shape;
    let (blocks, heads, tokens) = (shape[1], shape[2], shape[3]);
    let horizon = head.action_horizon;
    let prefix = 1 + head.num_target_vision_tokens;
    assert_eq!(
        (capture.layers, capture.heads, capture.queries, capture.keys),
        (blocks, heads, horizon, tokens)
    );
    assert_eq!(
        capture.layout.logical_prefix_len, prefix,
        "1 state + the future tokens"
    );
    // Step 2's action rows, and their action columns, cut the same way from lerobot's float32
    // and from float64.
    let step = 2;
    let action_columns = |rows: &[f32]| -> Vec<f32> {
        rows.chunks_exact(tokens)
            .flat_map(|row| row[prefix..].iter().copied())
            .collect()
    };
    let want_rows = action_rows(
        &f.reference["self_attention"].f32,
        f.steps(),
        step,
        tokens,
        prefix,
    );
    let truth_rows = action_rows(
        &f.f64["self_attention"].f64,
        f.steps(),
        step,
        tokens,
        prefix,
    );
    let rows = capture.step(step).unwrap();
    judge.compare(
        "action rows, step 2",
        rows,
        &want_rows,
        &truth_rows,
        ATTENTION,
    );
    judge.finish();
    let actions = capture.action_step(step).unwrap();
    assert_eq!(
        actions,
        action_columns(rows).as_slice(),
        "the action block is the rows' action columns"
    );
    let want_actions = action_columns(&want_rows);
    let capture_shape = CaptureShape {
        layers: blocks,
        heads,
        actions: horizon,
        keys: horizon,
    };
    let config = AutoHorizonConfig::default();
    let ours = autohorizon_from_capture(actions, capture_shape, &config).unwrap();
    let theirs = autohorizon_from_capture(&want_actions, capture_shape, &config).unwrap();
    println!(
        "{}: AutoHorizon on step {step}: {} (reference attention: {})",
        f.name, ours.horizon, theirs.horizon
    );
    assert_eq!(ours.horizon, theirs.horizon);
    assert_eq!(ours.forward, theirs.forward);
    assert_eq!(ours.backward, theirs.backward);
}

/// bf16 weights (the published checkpoints' dtype) run and stay near the f32 actions; the drift
/// is rounding, not parity, so the bound is loose (`bound`: per fixture, see `fixture_tests!`).
fn bf16_weights_stay_near_the_f32_actions(f: &Fixture, bound: f32) {
    let bf16 = f
        .load("isaac", Precision::Bf16)
        .sample(
            &inputs(&f.reference),
            &noise(&f.reference),
            &StepSelection::None,
        )
        .unwrap();
    let drift = max_diff(&values(&bf16.actions), &f.reference["actions"].f32);
    println!(
        "{}: bf16 weights: actions drift max |Δ| {drift:.2e} from the f32 reference (bound {bound})",
        f.name
    );
    assert!(drift > 0.0, "bf16 rounding must show");
    assert!(drift < bound, "bf16 drift {drift:e}");
}

/// The same tests on one fixture, in a module named after it.
macro_rules! fixture_tests {
    ($fixture:ident, bf16_drift: $bf16:expr) => {
        mod $fixture {
            fn fixture() -> super::Fixture {
                super::Fixture::open(stringify!($fixture))
            }

            #[test]
            fn features_velocities_actions_and_attention_match_lerobot() {
                super::features_velocities_actions_and_attention(&fixture());
            }

            #[test]
            fn the_action_head_alone_matches_lerobot() {
                super::the_action_head_alone(&fixture());
            }

            #[test]
            fn the_lerobot_layout_gives_the_same_actions() {
                super::the_lerobot_layout_gives_the_same_actions(&fixture());
            }

            #[test]
            fn capturing_a_chosen_step_records_it_and_leaves_the_actions_alone() {
                super::capturing_a_chosen_step_records_it_and_leaves_the_actions_alone(&fixture());
            }

            #[test]
            fn autohorizon_reads_the_action_self_attention() {
                super::autohorizon_reads_the_action_self_attention(&fixture());
            }

            #[test]
            fn bf16_weights_stay_near_the_f32_actions() {
                super::bf16_weights_stay_near_the_f32_actions(&fixture(), $bf16);
            }
        }
    };
}

// bf16 drift from the f32 reference, measured 2026-12-21 on an AMD EPYC Zen 4 (family 25 model
// 17; AVX-512F, AVX512-BF16, no AMX) at VLA_CPU=scalar / avx2 / avx512 / avx512bf16 (the
// default there): groot_tiny 1.94e-2 / 1.94e-2 / 2.03e-2 / 1.98e-2, groot_small_alt 1.28e-1 /
// 1.28e-1 / 1.32e-1 / 1.28e-1. Each bound is about 3 × the largest.
fixture_tests!(groot_tiny, bf16_drift: 0.06);
// The cross-attention's scores are 25 × groot_tiny's: bf16's relative rounding of the scaled
// q/k weights moves them 25 × as far, and near-ties between two VL tokens flip further (drift
// 6.5 × groot_tiny's; lerobot's own f32 rounding is 32 × groot_tiny's on the actions, 4.8e-5
// against 1.5e-6).
fixture_tests!(groot_small_alt, bf16_drift: 0.4);
