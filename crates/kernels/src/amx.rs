//! bf16 GEMM on Intel AMX tiles: `y[m, n] = Σ_k bf16(x[m, k]) · w[n, k]`, f32 sums.
//!
//! `tdpbf16ps` multiplies a 16 × 32 bf16 tile by a 32 × 16 one into 16 × 16 f32 sums in one
//! instruction — 16 k-products per output where `vdpbf16ps` gives 2 — so the prefix and the
//! vision tower (hundreds of rows) run at a multiple of the AVX-512 kernels' rate.
//!
//! Layout, chosen so that the output needs no transposition and the checkpoint's weights are
//! read in place:
//! * A tiles are activations: x rounded to bf16 once per call and laid out tile after tile
//!   (each tile load reads 1 KiB in a row rather than 16 lines a row-stride apart), zero
//!   past the last row and column;
//! * B tiles are weights in AMX's pair-interleaved ("VNNI") order. The checkpoint stores w as
//!   (n × k), so a B tile is a 16 × 16 transpose of 32-bit bf16 pairs; each panel of 32 weight
//!   rows × [`KC`] columns is repacked into a small per-thread buffer and then reused by
//!   every activation tile;
//! * C tiles are y itself (row stride n): each K-chunk loads, accumulates and stores them.
//!
//! Register use: C in tmm0–3 (two activation tiles × two weight tiles), A in tmm4–5, B in
//! tmm6–7. Linux hands AMX state to a process only on request (`crate::cpu::amx` asks once).

use std::arch::asm;
use std::arch::x86_64::*;

use half::bf16;
use rayon::prelude::*;

use crate::output::SendPtr;

/// Rows (and f32 columns) of one tile.
const TILE: usize = 16;
/// bf16 values of K that one tile row holds (64 bytes).
const TILE_K: usize = 32;
/// K per chunk. C tiles travel to and from y once per chunk and a weight panel of 32 rows ×
/// KC (128 KiB) stays in L2 while the activation tiles pass it; docs/speed.md says
/// how the smaller choices compared (`cargo bench -p vla-benches --bench matmul`).
const KC: usize = 2048;

/// The 64-byte operand of `ldtilecfg` (palette 1).
#[repr(C, align(64))]
struct TileConfig {
    palette: u8,
    start_row: u8,
    reserved: [u8; 14],
    bytes_per_row: [u16; 16],
    rows: [u8; 16],
}

impl TileConfig {
    /// Two activation tiles of `rows0` and `rows1` rows: C tmm0–1 and A tmm4 hold the first,
    /// C tmm2–3 and A tmm5 the second (0 rows: unused); B (tmm6–7) is always full.
    fn for_rows(rows0: usize, rows1: usize) -> Self {
        let mut config = Self {
            palette: 1,
            start_row: 0,
            reserved: [0; 14],
            bytes_per_row: [0; 16],
            rows: [0; 16],
        };
        for (tile, rows) in [rows0, rows0, rows1, rows1, rows0, rows1, TILE, TILE]
            .into_iter()
            .enumerate()
        {
            if rows > 0 {
                config.bytes_per_row[tile] = 64;
                config.rows[tile] = rows as u8;
            }
        }
        config
    }

    #[inline]
    unsafe fn load(&self) {
        asm!("ldtilecfg [{}]", in(reg) self as *const Self, options(nostack, readonly));
    }
}

/// `y (m × n) = bf16(x) (m × k) · wᵀ`, w (n × k) bf16 row-major, for columns `0..n/16·16`;
/// the caller computes any remaining columns. Callers check `crate::cpu::amx` first.
/// `prepacked`, when given, holds `w` already in B-tile order (built once with
/// [`PackedWeights::new`]), which spares the per-call repacking. Every row of those columns
/// is written before anything of y is read, so y may start uninitialised.
///
/// # Safety
/// `y` must be valid for writes of m × n values that nothing else accesses during the call.
pub unsafe fn matmul_bf16(
    x: &[f32],
    w: &[bf16],
    prepacked: Option<&PackedWeights>,
    y: *mut f32,
    m: usize,
    n: usize,
    k: usize,
) {
    assert!(
        crate::cpu::amx(),
        "AMX bf16 is not available on this machine"
    );
    if let Some(packed) = prepacked {
        assert_eq!(
            (packed.n, packed.k),
            (n, k),
            "prepacked weights of another shape"
        );
    }
    let kp = k.div_ceil(TILE_K) * TILE_K;
    let xa = activations_bf16(x, m, k, kp);
    let panels = n / TILE;
    // Tasks of whole 32-column panels; enough of them to balance the threads.
    let tasks = (2 * rayon::current_num_threads()).max(1);
    let per_task = panels.div_ceil(tasks).div_ceil(2).max(1) * 2;
    let out = SendPtr(y);
    (0..panels.div_ceil(per_task))
        .into_par_iter()
        .for_each(|task| {
            let t0 = task * per_task;
            let t1 = (t0 + per_task).min(panels);
            // SAFETY: AMX is available (asserted above); the task writes only y's columns
            // t0·16..t1·16, and every pointer stays inside x, w and y as sized by m, n, k.
            unsafe {
                column_tiles(
                    &xa,
                    w,
                    prepacked,
                    out.get(),
                    m,
                    n,
                    k,
                    kp,
                    t0 * TILE,
                    t1 * TILE,
                )
            };
        });
}

/// A weight matrix (n × k bf16) in the B-tile order of [`pack_panel`], every 32-row panel
/// over the whole K: for a layer that runs many times on few rows — the action expert's 50
/// tokens, ten steps a chunk — repacking per call would cost about as much as the tiles'
/// products. Same size as the weights.
pub struct PackedWeights {
    /// `[panel][step][tile][pair row][col]`, 512 u32 per K-step of a panel.
    panels: Vec<u32>,
    n: usize,
    k: usize,
}

/// u32 per K-step of a 32-row panel: two 16 × 16 B tiles.
const PANEL_STEP: usize = 2 * TILE * TILE;

impl PackedWeights {
    /// Repacks the first `n / 16 · 16` rows of `w` (the ones the tiles compute). Callers
    /// check `crate::cpu::amx` first.
    pub fn new(w: &[bf16], n: usize, k: usize) -> Self {
        assert!(
            crate::cpu::amx(),
            "AMX bf16 is not available on this machine"
        );
        assert_eq!(w.len(), n * k, "weights are not n × k");
        let covered = n / TILE * TILE;
        let steps = k.div_ceil(TILE_K);
        let mut panels = vec![0u32; covered.div_ceil(2 * TILE) * steps * PANEL_STEP];
        if steps > 0 {
            panels
                .par_chunks_mut(steps * PANEL_STEP)
                .enumerate()
                .for_each(|(panel, out)| {
                    let j = panel * 2 * TILE;
                    let count = if j + TILE < covered { 2 } else { 1 };
                    for k0 in (0..k).step_by(KC) {
                        let chunk_steps = (k - k0).min(KC).div_ceil(TILE_K);
                        let at = k0 / TILE_K * PANEL_STEP;
                        // SAFETY: AVX-512 is available (part of `available`); the panel's
                        // rows j..j + 16·count < n and columns < k lie inside w, and
                        // `chunk_steps` steps fill out[at..] exactly.
                        unsafe { pack_panel(w, k, k0, chunk_steps, j, count, &mut out[at..]) };
                    }
                });
        }
        Self { panels, n, k }
    }

    /// The B tiles of the panel starting at weight row `j` (a multiple of 32), from K-chunk
    /// `k0` (a multiple of [`KC`]) on.
    fn panel(&self, j: usize, k0: usize) -> *const u32 {
        let steps = self.k.div_ceil(TILE_K);
        let at = (j / (2 * TILE) * steps + k0 / TILE_K) * PANEL_STEP;
        self.panels[at..].as_ptr()
    }
}

/// x rounded to bf16 (nearest even) and laid out tile by tile, so that every A-tile load
/// reads 1 KiB of consecutive memory: `xa[tile][step][row][col] = x[16·tile + row][32·step + col]`,
/// zero past m and k.
fn activations_bf16(x: &[f32], m: usize, k: usize, kp: usize) -> Vec<bf16> {
    let mut xa = vec![bf16::ZERO; m.div_ceil(TILE) * TILE * kp];
    xa.par_chunks_mut(TILE * kp)
        .enumerate()
        .for_each(|(tile, dst)| {
            for row in 0..TILE.min(m - tile * TILE) {
                let src = &x[(tile * TILE + row) * k..][..k];
                for (step, part) in src.chunks(TILE_K).enumerate() {
                    let out = &mut dst[(step * TILE + row) * TILE_K..][..part.len()];
                    crate::bf16::round_into_bf16(part, out);
                }
            }
        });
    xa
}

/// Output columns n0..n1 (a multiple of 16) of every row, on this thread's tiles.
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx512f,avx512bw")]
unsafe fn column_tiles(
    xa: &[bf16],
    w: &[bf16],
    prepacked: Option<&PackedWeights>,
    y: *mut f32,
    m: usize,
    n: usize,
    k: usize,
    kp: usize,
    n0: usize,
    n1: usize,
) {
    // Pairs of full 16-row tiles, then whatever is left (1–31 rows) as one last pair or
    // single with its own row counts — so 50 rows are two pairs, not a pair, a single and a
    // 2-row tail.
    let pairs_end = m / (2 * TILE) * (2 * TILE);
    let left = m - pairs_end;
    let main = TileConfig::for_rows(TILE, TILE);
    let last = TileConfig::for_rows(left.min(TILE), left.saturating_sub(TILE));
    let mut panel = match prepacked {
        Some(_) => Vec::new(),
        None => vec![0u32; KC / TILE_K * PANEL_STEP],
    };
    let x = xa.as_ptr() as *const u8;
    main.load();
    for k0 in (0..k).step_by(KC) {
        let steps = (k - k0).min(KC).div_ceil(TILE_K);
        let accumulate = k0 > 0;
        for j in (n0..n1).step_by(2 * TILE) {
            let two = j + TILE < n1;
            let b = match prepacked {
                Some(packed) => packed.panel(j, k0),
                None => {
                    pack_panel(w, k, k0, steps, j, if two { 2 } else { 1 }, &mut panel);
                    panel.as_ptr()
                }
            } as *const u8;
            // Activation row i (a multiple of 16) at this chunk's first K-step.
            let a = |i: usize| x.add((i * kp + k0 * TILE) * 2);
            let c = |i: usize| y.add(i * n + j);
            let ld = (TILE_K * 2, n * 4);
            // Rows i.. as `count` (1 or 2) activation tiles against the panel's weight tiles.
            let run = |i: usize, count: usize| {
                let (a0, c0) = (a(i), c(i));
                let (a1, c1) = if count == 2 {
                    (a(i + TILE), c(i + TILE))
                } else {
                    (a0, c0)
                };
                match (count == 2, two) {
                    (true, true) => tiles::<2, 2>(a0, a1, b, c0, c1, steps, ld, accumulate),
                    (true, false) => tiles::<2, 1>(a0, a1, b, c0, c1, steps, ld, accumulate),
                    (false, true) => tiles::<1, 2>(a0, a1, b, c0, c1, steps, ld, accumulate),
                    (false, false) => tiles::<1, 1>(a0, a1, b, c0, c1, steps, ld, accumulate),
                }
            };
            for i in (0..pairs_end).step_by(2 * TILE) {
                run(i, 2);
            }
            if left > 0 {
                last.load();
                run(pairs_end, if left > TILE { 2 } else { 1 });
                main.load();
            }
        }
    }
    asm!("tilerelease", options(nostack, nomem));
}

/// Repacks weight rows j..j + 16·count, columns k0..k0 + 32·steps (zeros past k), into B
/// tiles: `panel[step][tile][pair r][col c] = (w[j + 16·tile + c][k0 + 32·step + 2r], …+1)`.
#[target_feature(enable = "avx512f,avx512bw")]
unsafe fn pack_panel(
    w: &[bf16],
    k: usize,
    k0: usize,
    steps: usize,
    j: usize,
    count: usize,
    panel: &mut [u32],
) {
    let w = w.as_ptr() as *const u16;
    let out = panel.as_mut_ptr();
    for step in 0..steps {
        let kk = k0 + step * TILE_K;
        let left = (k - kk).min(TILE_K);
        let mask: __mmask32 = if left == TILE_K {
            u32::MAX
        } else {
            (1u32 << left) - 1
        };
        for tile in 0..count {
            let mut rows = [_mm512_setzero_si512(); TILE];
            for (c, row) in rows.iter_mut().enumerate() {
                *row = _mm512_maskz_loadu_epi16(
                    mask,
                    w.add((j + tile * TILE + c) * k + kk) as *const i16,
                );
            }
            let cols = transpose_16x16(rows);
            let dst = out.add(step * PANEL_STEP + tile * TILE * TILE);
            for (r, col) in cols.iter().enumerate() {
                _mm512_storeu_si512(dst.add(r * TILE) as *mut _, *col);
            }
        }
    }
}

/// Transposes a 16 × 16 matrix of 32-bit elements held one row per register.
#[inline]
#[target_feature(enable = "avx512f")]
unsafe fn transpose_16x16(r: [__m512i; 16]) -> [__m512i; 16] {
    // 32-bit, then 64-bit interleaves inside 128-bit lanes, then two 128-bit lane shuffles:
    // after the last stage register c holds column c.
    let mut t = [_mm512_setzero_si512(); 16];
    for i in 0..8 {
        t[2 * i] = _mm512_unpacklo_epi32(r[2 * i], r[2 * i + 1]);
        t[2 * i + 1] = _mm512_unpackhi_epi32(r[2 * i], r[2 * i + 1]);
    }
    let mut u = [_mm512_setzero_si512(); 16];
    for i in 0..4 {
        u[4 * i] = _mm512_unpacklo_epi64(t[4 * i], t[4 * i + 2]);
        u[4 * i + 1] = _mm512_unpackhi_epi64(t[4 * i], t[4 * i + 2]);
        u[4 * i + 2] = _mm512_unpacklo_epi64(t[4 * i + 1], t[4 * i + 3]);
        u[4 * i + 3] = _mm512_unpackhi_epi64(t[4 * i + 1], t[4 * i + 3]);
    }
    for i in 0..2 {
        for j in 0..4 {
            t[8 * i + j] = _mm512_shuffle_i32x4::<0x88>(u[8 * i + j], u[8 * i + j + 4]);
            t[8 * i + j + 4] = _mm512_shuffle_i32x4::<0xdd>(u[8 * i + j], u[8 * i + j + 4]);
        }
    }
    for j in 0..8 {
        u[j] = _mm512_shuffle_i32x4::<0x88>(t[j], t[j + 8]);
        u[j + 8] = _mm512_shuffle_i32x4::<0xdd>(t[j], t[j + 8]);
    }
    u
}

/// MT activation tiles (at a0, a1) × NT weight tiles of the packed panel b, over `steps`
/// K-steps, into the C tiles at c0 (rows of a0) and c1 (rows of a1). `ld` is (A, C) row
/// strides in bytes. With `accumulate`, C starts from what y holds, else from zero.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
unsafe fn tiles<const MT: usize, const NT: usize>(
    a0: *const u8,
    a1: *const u8,
    b: *const u8,
    c0: *mut f32,
    c1: *mut f32,
    steps: usize,
    (lda, ldc): (usize, usize),
    accumulate: bool,
) {
    let c0b = c0.add(TILE);
    let c1b = c1.add(TILE);
    if accumulate {
        asm!("tileloadd tmm0, [{p} + {s} * 1]", p = in(reg) c0, s = in(reg) ldc, options(nostack, readonly));
        if NT == 2 {
            asm!("tileloadd tmm1, [{p} + {s} * 1]", p = in(reg) c0b, s = in(reg) ldc, options(nostack, readonly));
        }
        if MT == 2 {
            asm!("tileloadd tmm2, [{p} + {s} * 1]", p = in(reg) c1, s = in(reg) ldc, options(nostack, readonly));
            if NT == 2 {
                asm!("tileloadd tmm3, [{p} + {s} * 1]", p = in(reg) c1b, s = in(reg) ldc, options(nostack, readonly));
            }
        }
    } else {
        asm!("tilezero tmm0", options(nostack, nomem));
        // Only configured tiles may be touched: a single activation tile leaves tmm2–3 unset.
        if NT == 2 {
            asm!("tilezero tmm1", options(nostack, nomem));
        }
        if MT == 2 {
            asm!("tilezero tmm2", options(nostack, nomem));
            if NT == 2 {
                asm!("tilezero tmm3", options(nostack, nomem));
            }
        }
    }
    for step in 0..steps {
        let bs = b.add(step * 2 * TILE * 64);
        let off = step * TILE * TILE_K * 2;
        asm!("tileloadd tmm4, [{p} + {s} * 1]", p = in(reg) a0.add(off), s = in(reg) lda, options(nostack, readonly));
        asm!("tileloadd tmm6, [{p} + {s} * 1]", p = in(reg) bs, s = in(reg) 64usize, options(nostack, readonly));
        asm!("tdpbf16ps tmm0, tmm4, tmm6", options(nostack, nomem));
        if NT == 2 {
            asm!("tileloadd tmm7, [{p} + {s} * 1]", p = in(reg) bs.add(TILE * 64), s = in(reg) 64usize, options(nostack, readonly));
            asm!("tdpbf16ps tmm1, tmm4, tmm7", options(nostack, nomem));
        }
        if MT == 2 {
            asm!("tileloadd tmm5, [{p} + {s} * 1]", p = in(reg) a1.add(off), s = in(reg) lda, options(nostack, readonly));
            asm!("tdpbf16ps tmm2, tmm5, tmm6", options(nostack, nomem));
            if NT == 2 {
                asm!("tdpbf16ps tmm3, tmm5, tmm7", options(nostack, nomem));
            }
        }
    }
    asm!("tilestored [{p} + {s} * 1], tmm0", p = in(reg) c0, s = in(reg) ldc, options(nostack));
    if NT == 2 {
        asm!("tilestored [{p} + {s} * 1], tmm1", p = in(reg) c0b, s = in(reg) ldc, options(nostack));
    }
    if MT == 2 {
        asm!("tilestored [{p} + {s} * 1], tmm2", p = in(reg) c1, s = in(reg) ldc, options(nostack));
        if NT == 2 {
            asm!("tilestored [{p} + {s} * 1], tmm3", p = in(reg) c1b, s = in(reg) ldc, options(nostack));
        }
    }
}
