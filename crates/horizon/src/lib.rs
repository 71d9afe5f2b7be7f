//! # AutoHorizon
//!
//! Per-chunk execution-horizon estimation for action-chunking VLA policies
//! (π0.5), from the action self-attention of one denoising step, plus the
//! paper's baselines and a synchronous chunk runner for a control loop.
//! No tensor library: everything works on plain slices.
//!
//! * [`autohorizon_from_capture`] / [`autohorizon_from_matrix`] — Alg. 1.
//! * [`HorizonStrategy`] — AutoHorizon and the baselines (Static, Random,
//!   Action Trigger, Uncertainty Proxy), parseable from strings via [`Strategy`].
//! * [`ChunkRunner`] — one action per tick, re-planning when the executed
//!   prefix runs out, recording horizons and executed actions.
//! * [`AsyncRunner`] — the same on a policy thread: one action per tick from a
//!   queue, never waiting for inference; lerobot's threshold trigger and
//!   aggregate overlaps, RTC, and delay-aware AutoHorizon
//!   ([`delay_aware_switch`]). Its rules are in the README, "Real-time
//!   execution".
//! * `synthetic` — radial-sink attention matrices for tests and demos (feature
//!   `test-support`; not part of the API).
//!
//! ## Conventions of Alg. 1 as implemented
//!
//! Where the paper is explicit we follow it; where it is silent, the choice and
//! its reason are given.
//!
//! 1. **The matrix `S`.** From a capture of shape `(layers, heads, p, keys)`
//!    (action queries only; the **last `p` keys are the action keys**) take the
//!    action-query × action-key block, average it over layers and heads, then
//!    divide each row by its sum (§3.4: "average them across all transformer
//!    blocks and attention heads, followed by row-wise normalization"). The sum
//!    is over the action keys only, so each row of `S` is a distribution over
//!    the chunk's own actions; vision/language keys never enter. An
//!    already-reduced `p×p` matrix is accepted too and row-normalised the same
//!    way. Arithmetic is f64 throughout so `f32` captures lose nothing to
//!    accumulation.
//! 2. **Entropy.** `H[i] = −(1/log p)·Σ_j S[i,j]·log S[i,j]` with
//!    `0·log 0 = 0` (the limit; attention rows often contain exact zeros after
//!    masking). Dividing by `log p` puts `H` in `[0, 1]`; it needs `p ≥ 2`.
//! 3. **Low-entropy rows.** `R = {i : H[i] ≤ Q_q(H)}`. The paper does not
//!    define `Q_q`; we use numpy's default linear-interpolation quantile
//!    (`np.quantile(H, q, method="linear")`, also PyTorch's default), since
//!    that is what a Python reference implementation computes. The comparison is
//!    `≤`, so rows tied with the quantile are kept.
//! 4. **Soft pointer.** `μ[i] = max(Σ_j j·S[i,j], μ[i−1])`, i.e. the running
//!    maximum of the expected key index (Eq. 6; keys are 0-based).
//! 5. **Plateau set.** `Δμ[i] = μ[i] − μ[i−1]` exists only for `i ≥ 1`
//!    (Alg. 1 uses `diff`, which drops row 0), so **row 0 is never in `P`**;
//!    `P = {i ≥ 1 : Δμ[i] < τ}` with a strict `<` as in Eq. 7.
//! 6. **Forward horizon.** `N_f = ⌊μ[min(R ∩ P)]⌋ + 1`. The paper does not say
//!    what happens when `R ∩ P` is empty; then the pass gives `p`: no row marks
//!    a point where the attention stops advancing, so nothing limits the
//!    horizon before the chunk's end (and `p` makes the fusion below pick the
//!    full chunk). The result is clamped to `[1, p]`; for a normalised `S`,
//!    `0 ≤ μ ≤ p − 1` already, so the clamp only guards against rounding.
//! 7. **Backward horizon.** `N_b` is the same pass on the reversed matrix
//!    `S̃[i,j] = S[p−1−i, p−1−j]`. Alg. 1 line 7 re-applies steps 3–6 only, so
//!    `R` is computed once on `S` and mirrored (`R̃ = {p−1−i : i ∈ R}`); since
//!    a row of `S̃` is a permutation of a row of `S`, its entropy is the same
//!    anyway, and mirroring avoids rounding differences from re-summing.
//! 8. **Fusion.** `N = p` if `N_f + N_b ≥ p`, else `N = N_f`.
//! 9. **Defaults.** `q = 0.9`, `τ = 0.3` (§4.1), and the attention of the
//!    **third denoising step, 0-based index 2** (§4.1 "first or third sampling
//!    step"; the sensitivity table's best `L = 3`). All three live in
//!    [`AutoHorizonConfig`].
//! 10. **Bad input is an error, never a panic:** wrong shapes, `p < 2`, NaN or
//!     infinite weights, negative weights (a sign that logits, not
//!     probabilities, were captured), rows whose action block sums to zero, and
//!     `q ∉ [0, 1]` or non-finite `τ` all return a [`HorizonError`] whose
//!     message says what to fix.
//!
//! ## Conventions of the baselines (supplement, "More Baselines")
//!
//! * **Static(e)** executes `min(e, p)` actions.
//! * **Random** draws `e ~ U{1, …, p}` per chunk from a seeded SplitMix64
//!   (seed 0 unless given) so rollouts reproduce.
//! * **ActionTrigger(τ_a)**: the first `i` with `‖a[i+1] − a[i]‖₂ > τ_a`
//!   gives horizon `i + 1` (the jump is not executed); none gives `p`.
//! * **UncertaintyProxy(τ_u, k = 4)**: the policy samples `k` chunks (from `k`
//!   noise draws sharing one prefix KV cache, in one batched pass). Per step,
//!   the variance across samples (population variance, divide by `k`: the
//!   paper says only "Monte Carlo variance") averaged over action dimensions;
//!   the horizon is the index of the first step whose value exceeds `τ_u`
//!   (0-based, so the uncertain step itself is not executed), at least 1, and
//!   `p` if none does. The executed actions are the mean chunk.
//!
//! ## Smoothness
//!
//! See [`metrics`]: joint velocity norm `‖(a[t+1] − a[t]) / control_dt‖₂` over
//! the executed sequence, actions taken as joint positions.

pub mod alg;
pub mod attention;
pub mod error;
pub mod metrics;
pub mod quantile;
pub mod realtime;
pub mod rng;
pub mod runner;
pub mod strategy;
#[cfg(feature = "test-support")]
pub mod synthetic;

pub use alg::{
    autohorizon_from_capture, autohorizon_from_matrix, AutoHorizonConfig, HorizonEstimate,
};
pub use attention::{normalize_matrix, reduce_capture, Attention, CaptureShape};
pub use error::{HorizonError, WeightLocation};
pub use metrics::Smoothness;
pub use quantile::quantile_linear;
pub use realtime::{
    delay_aware_switch, ActionSource, AsyncRunner, DelayEstimator, IgnoreGuide, Overlap,
    RealtimeChunkRecord, RealtimeConfig, RealtimeError, RealtimePolicy, RealtimeRecord, Remainder,
    StartError, SwitchPlan, TickOutput, Trigger,
};
pub use runner::{ChunkPolicy, ChunkRecord, ChunkRunner, RolloutRecord, RunnerError};
pub use strategy::{
    ActionTrigger, AutoHorizon, ChunkRequest, Decision, HorizonStrategy, ParseStrategyError,
    PredictedChunk, RandomHorizon, StaticHorizon, Strategy, UncertaintyProxy,
};

/// Compiles and runs the README's example as a doctest.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
pub struct ReadmeDoctests;
