#!/usr/bin/env python
"""AutoHorizon (Alg. 1, §3.4 of the paper), written from the paper's text in numpy, as an
independent reference for the engine's horizon. It is NOT a translation of crates/horizon:
only the conventions the paper leaves open are taken from the engine's documentation
(crates/horizon/src/lib.rs, "Conventions of Alg. 1 as implemented"), numbered C1–C9 below.

Paper, §3.4 / Alg. 1, for an attention matrix S (p × p, rows = query actions, columns = key
actions) and its reverse S~:

    1  H[i] = -(1/log p) Σ_j S[i,j] log S[i,j]                                    (Eq. 5)
    2  R = {i | H[i] <= Q_q(H)}                                                  (Eq. 4)
    3  μ[i] = max(Σ_j j·S[i,j], max_{k<=i} μ[k])                                 (Eq. 6)
    4  Δμ = diff(μ)
    5  P = {i | Δμ[i] < τ}                                                       (Eq. 7)
    6  N_f = ⌊μ[min(R ∩ P)]⌋ + 1                                                 (Eq. 8)
    7  steps 3–6 on S~ give N_b
    8  N = p if N_f + N_b >= p else N_f

Conventions where the paper is silent (from the engine's docs):
    C1 S = the action-query × action-key block of the capture (the last p keys), averaged over
       layers and heads, then each row divided by its sum over the action keys; f64 throughout.
    C2 0·log 0 = 0; needs p >= 2.
    C3 Q_q = numpy's default linear-interpolation quantile; `<=` keeps ties.
    C4 keys are 0-based in Σ_j j·S[i,j].
    C5 Δμ[i] exists for i >= 1 only, so row 0 is never in P; strict `<`.
    C6 R ∩ P empty -> the pass gives p; the result is clamped to [1, p].
    C7 S~[i,j] = S[p-1-i, p-1-j]; R is computed once on S and mirrored (R~ = {p-1-i}).
    C8 fusion as in line 8.
    C9 defaults q = 0.9, τ = 0.3, attention of denoising step 2 (0-based).

  python tools/reference/autohorizon_ref.py --self-test
"""
from __future__ import annotations

import math

import numpy as np

DEFAULT_Q = 0.9
DEFAULT_TAU = 0.3
DEFAULT_CAPTURE_STEP = 2


def matrix_from_capture(capture) -> np.ndarray:
    """C1: (layers, heads, p, keys) post-softmax probabilities of the action queries, whose last
    p keys are the action keys -> the row-normalised p × p matrix S (f64)."""
    a = np.asarray(capture, dtype=np.float64)
    if a.ndim != 4:
        raise ValueError(f"capture must be (layers, heads, p, keys), got shape {a.shape}")
    p = a.shape[2]
    if a.shape[3] < p:
        raise ValueError(f"capture has {a.shape[3]} keys < p = {p}")
    block = a[..., a.shape[3] - p:].mean(axis=(0, 1))
    return normalise_rows(block)


def normalise_rows(m) -> np.ndarray:
    m = np.asarray(m, dtype=np.float64)
    if m.ndim != 2 or m.shape[0] != m.shape[1]:
        raise ValueError(f"expected a square matrix, got shape {m.shape}")
    if m.shape[0] < 2:
        raise ValueError("p must be at least 2 (the entropy is divided by log p)")
    if not np.isfinite(m).all() or (m < 0).any():
        raise ValueError("attention weights must be finite and non-negative")
    sums = m.sum(axis=1, keepdims=True)
    if (sums <= 0).any():
        raise ValueError("a row of the action block sums to zero")
    return m / sums


def row_entropy(s: np.ndarray) -> np.ndarray:
    """Eq. 5 with C2."""
    p = s.shape[1]
    with np.errstate(divide="ignore", invalid="ignore"):
        terms = np.where(s > 0, s * np.log(np.where(s > 0, s, 1.0)), 0.0)
    return -terms.sum(axis=1) / math.log(p)


def soft_pointer(s: np.ndarray) -> np.ndarray:
    """Eq. 6 with C4: the running maximum of each row's expected key index."""
    expected = s @ np.arange(s.shape[1], dtype=np.float64)
    return np.maximum.accumulate(expected)


def one_pass(s: np.ndarray, low_entropy: np.ndarray, tau: float) -> tuple[int, dict]:
    """Alg. 1 lines 3–6 on `s` with the boolean row mask `low_entropy` (R)."""
    p = s.shape[0]
    mu = soft_pointer(s)
    dmu = np.diff(mu)                       # dmu[k] = Δμ[k+1]
    plateau = np.zeros(p, dtype=bool)
    plateau[1:] = dmu < tau                 # C5: row 0 is never in P
    both = np.flatnonzero(low_entropy & plateau)
    if both.size == 0:                      # C6
        n, first = p, None
    else:
        first = int(both[0])
        n = math.floor(mu[first]) + 1
    n = min(max(n, 1), p)
    return n, {"mu": mu, "delta_mu": dmu, "plateau": plateau, "first": first}


def autohorizon(s, q: float = DEFAULT_Q, tau: float = DEFAULT_TAU) -> dict:
    """Alg. 1 on a p × p attention matrix (row-normalised here, C1). Returns N, N_f, N_b and
    the intermediate quantities (for margins: how far the inputs were from a decision edge)."""
    if not 0.0 <= q <= 1.0:
        raise ValueError("q must be in [0, 1]")
    if not math.isfinite(tau):
        raise ValueError("tau must be finite")
    s = normalise_rows(s)
    p = s.shape[0]
    h = row_entropy(s)
    threshold = float(np.quantile(h, q, method="linear"))   # C3
    r = h <= threshold
    n_f, fwd = one_pass(s, r, tau)
    s_rev = s[::-1, ::-1]                                    # C7
    n_b, bwd = one_pass(s_rev, r[::-1], tau)
    n = p if n_f + n_b >= p else n_f                         # C8
    return {
        "horizon": n, "forward": n_f, "backward": n_b, "p": p, "q": q, "tau": tau,
        "entropy": h, "entropy_quantile": threshold, "low_entropy": r,
        "forward_pass": fwd, "backward_pass": bwd,
    }


def margins(result: dict) -> dict:
    """How close the decision was to flipping: the smallest |H - Q_q(H)|, |Δμ - τ| and the
    distance of μ[first] to the integers, per pass (a tiny margin means a rounding-level change
    of the attention could change the horizon)."""
    out = {"entropy_vs_quantile": float(np.min(np.abs(result["entropy"] - result["entropy_quantile"])))}
    for name in ("forward_pass", "backward_pass"):
        ps = result[name]
        d = {"delta_mu_vs_tau": float(np.min(np.abs(ps["delta_mu"] - result["tau"])))}
        if ps["first"] is not None:
            m = ps["mu"][ps["first"]]
            d["mu_first_to_integer"] = float(min(m - math.floor(m), math.ceil(m) - m) if m != math.floor(m) else 0.0)
        out[name] = d
    return out


def _self_test():
    # Identity attention: every row looks at itself, H = 0 for all rows, R = all rows,
    # μ[i] = i, Δμ = 1 >= τ everywhere -> P empty -> N_f = N_b = p -> N = p.
    p = 6
    r = autohorizon(np.eye(p))
    assert (r["forward"], r["backward"], r["horizon"]) == (p, p, p), r
    # Every row attends to key 2 only: μ = 2 everywhere, Δμ = 0 < τ for i >= 1, H = 0, R = all.
    # Forward: first i in R ∩ P is 1, N_f = ⌊2⌋ + 1 = 3. Reversed: every row attends to key
    # p-1-2 = 3, same argument, N_b = 4. 3 + 4 >= 6 -> N = 6. With p = 10 (key 2 -> N_b = 8):
    # 3 + 8 >= 10 -> 10; a matrix whose backward pass is short gives N_f.
    m = np.zeros((p, p)); m[:, 2] = 1
    r = autohorizon(m)
    assert (r["forward"], r["backward"], r["horizon"]) == (3, 4, 6), r
    # Rows 0..3 advance one key per row (identity), rows 4..9 stay on key 3: μ = 0,1,2,3,3,...
    # Forward: Δμ = 1,1,1,0,... -> first plateau row 4, μ[4] = 3 -> N_f = 4. Reversed: rows
    # 0..6 attend key 6, rows 7,8,9 keys 7,8,9; μ~ = 6,...,6,7,8,9 -> first plateau row 1,
    # N_b = 7; 4 + 7 >= 10 -> N = 10.
    p = 10
    m = np.zeros((p, p))
    for i in range(p):
        m[i, min(i, 3)] = 1
    r = autohorizon(m)
    assert (r["forward"], r["backward"], r["horizon"]) == (4, 7, 10), r
    # Rows 0..4 attend key 1, rows 5..9 key 8 (S~ = S): μ = 1,1,1,1,1,8,... -> first plateau
    # row 1, N_f = N_b = 2; 2 + 2 < 10 -> N = N_f = 2 (the fusion's other branch).
    m = np.zeros((p, p)); m[:5, 1] = 1; m[5:, 8] = 1
    r = autohorizon(m)
    assert (r["forward"], r["backward"], r["horizon"]) == (2, 2, 2), r
    # Rows 0..3 identity (H = 0), rows 4..9 uniform (H = 1, μ = 4.5). q = 0.3: sorted H =
    # [0]*4 + [1]*6, position 0.3·9 = 2.7 -> Q = 0 -> R = rows 0..3, none of them in P
    # (Δμ = 1 for rows 1..3) -> R ∩ P empty -> N_f = p -> N = p.
    m = np.zeros((p, p))
    for i in range(4):
        m[i, i] = 1
    m[4:] = 1.0 / p
    r = autohorizon(m, q=0.3)
    assert r["forward"] == p and r["horizon"] == p, r
    assert np.allclose(r["entropy"][4:], 1.0) and np.allclose(r["entropy"][:4], 0.0)
    assert r["entropy_quantile"] == 0.0
    # A capture: (layers, heads, p, keys) with 3 prefix keys that never count (C1).
    cap = np.random.default_rng(0).random((2, 3, 5, 8))
    s = matrix_from_capture(cap)
    want = cap[..., 3:].mean(axis=(0, 1))
    assert np.allclose(s, want / want.sum(1, keepdims=True))
    print("autohorizon_ref self-test: OK")


if __name__ == "__main__":
    import sys

    if "--self-test" in sys.argv:
        _self_test()
    else:
        print(__doc__)
