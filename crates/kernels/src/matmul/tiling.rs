//! How the dot-product kernels cut a call: output columns (weight rows) in L2-sized blocks
//! run in parallel, K in L1-sized slices, rows in MR × NR register tiles.

use rayon::prelude::*;

use crate::output::SendPtr;

/// Activation rows of one register tile.
pub(crate) const MR: usize = 6;
/// Weight rows of one register tile.
pub(crate) const NR: usize = 4;
/// Bytes of weight rows one task keeps hot in L2 while the activation tiles stream past.
const BLOCK_BYTES: usize = 512 * 1024;
/// Bytes of one row's K-slice: an MR-row activation tile of 6 × 4 KiB stays in L1.
pub(crate) const KC_BYTES: usize = 4096;

/// Splits N into blocks of weight rows, a multiple of NR, small enough for L2 and numerous
/// enough to keep every thread busy.
fn block_rows(n: usize, k: usize, elem_bytes: usize) -> usize {
    let threads = rayon::current_num_threads().max(1);
    let by_cache = (BLOCK_BYTES / (k * elem_bytes).clamp(1, KC_BYTES)).max(NR);
    let by_threads = n.div_ceil(4 * threads).max(NR);
    let rows = by_cache.min(by_threads);
    rows.div_ceil(NR) * NR
}

/// Splits y's columns (weight rows) into L2-sized blocks of `weight_bytes`-wide elements and
/// runs `block(y_ptr, n0, n1)` for each on rayon's pool.
pub(crate) fn for_each_column_block(
    y: *mut f32,
    n: usize,
    k: usize,
    weight_bytes: usize,
    block: impl Fn(*mut f32, usize, usize) + Sync,
) {
    let rows = block_rows(n, k, weight_bytes);
    let out = SendPtr(y);
    (0..n.div_ceil(rows)).into_par_iter().for_each(|index| {
        let n0 = index * rows;
        block(out.get(), n0, (n0 + rows).min(n));
    });
}

/// Calls the tile kernel instantiated for an R × C tile (R ≤ MR, C ≤ NR): each shape unrolls
/// into straight-line code.
macro_rules! dispatch_tile {
    ($kernel:ident, $r:expr, $c:expr, $($args:expr),*) => {
        match ($r, $c) {
            (6, 4) => $kernel::<6, 4>($($args),*),
            (6, 3) => $kernel::<6, 3>($($args),*),
            (6, 2) => $kernel::<6, 2>($($args),*),
            (6, 1) => $kernel::<6, 1>($($args),*),
            (5, 4) => $kernel::<5, 4>($($args),*),
            (5, 3) => $kernel::<5, 3>($($args),*),
            (5, 2) => $kernel::<5, 2>($($args),*),
            (5, 1) => $kernel::<5, 1>($($args),*),
            (4, 4) => $kernel::<4, 4>($($args),*),
            (4, 3) => $kernel::<4, 3>($($args),*),
            (4, 2) => $kernel::<4, 2>($($args),*),
            (4, 1) => $kernel::<4, 1>($($args),*),
            (3, 4) => $kernel::<3, 4>($($args),*),
            (3, 3) => $kernel::<3, 3>($($args),*),
            (3, 2) => $kernel::<3, 2>($($args),*),
            (3, 1) => $kernel::<3, 1>($($args),*),
            (2, 4) => $kernel::<2, 4>($($args),*),
            (2, 3) => $kernel::<2, 3>($($args),*),
            (2, 2) => $kernel::<2, 2>($($args),*),
            (2, 1) => $kernel::<2, 1>($($args),*),
            (1, 4) => $kernel::<1, 4>($($args),*),
            (1, 3) => $kernel::<1, 3>($($args),*),
            (1, 2) => $kernel::<1, 2>($($args),*),
            (1, 1) => $kernel::<1, 1>($($args),*),
            _ => unreachable!("tile larger than MR × NR"),
        }
    };
}
pub(crate) use dispatch_tile;

/// The blocking every vector kernel shares (each architecture's tile kernel plugged in): output columns n0..n1 (weight rows) of every
/// activation row, K cut into slices of `kc` so that an activation tile stays in L1 while
/// the block's weight rows (in L2) pass it; the first slice stores its sums, the others
/// add theirs. A macro rather than a function taking the tile kernel, because the closure
/// version is slower (the kernel call is no longer inlined per tile shape).
macro_rules! for_each_tile {
    ($kernel:ident, $x:expr, $w:expr, $y:expr, $m:expr, $n:expr, $k:expr, $n0:expr, $n1:expr, $kc:expr) => {{
        let (x, w, y, m, n, k, kc) = ($x, $w, $y, $m, $n, $k, $kc);
        for k0 in (0..k).step_by(kc) {
            let kl = kc.min(k - k0);
            for i in (0..m).step_by($crate::matmul::tiling::MR) {
                let r = $crate::matmul::tiling::MR.min(m - i);
                for j in ($n0..$n1).step_by($crate::matmul::tiling::NR) {
                    let c = $crate::matmul::tiling::NR.min($n1 - j);
                    $crate::matmul::tiling::dispatch_tile!(
                        $kernel,
                        r,
                        c,
                        x.add(i * k + k0),
                        w.add(j * k + k0),
                        y.add(i * n + j),
                        kl,
                        k,
                        n,
                        k0 > 0
                    );
                }
            }
        }
    }};
}
pub(crate) use for_each_tile;

/// Rows of the zero-padded K-tail buffers of [`pad_tail`]: a tile's activation or weight rows.
pub(crate) const PAD_ROWS: usize = if MR > NR { MR } else { NR };

/// Copies the last `rest` (< LANES) values of `rows` (≤ [`PAD_ROWS`]) rows, `ld` apart, into
/// zero-padded buffers, so that a kernel's K tail runs as one ordinary K-step.
///
/// # Safety
/// Each of the rows has `rest` readable values at `src + r · ld`.
#[inline]
pub(crate) unsafe fn pad_tail<T: Copy + Default, const LANES: usize>(
    src: *const T,
    ld: usize,
    rows: usize,
    rest: usize,
) -> [[T; LANES]; PAD_ROWS] {
    let mut buf = [[T::default(); LANES]; PAD_ROWS];
    for (r, row) in buf.iter_mut().enumerate().take(rows) {
        std::ptr::copy_nonoverlapping(src.add(r * ld), row.as_mut_ptr(), rest);
    }
    buf
}

/// Defines `$name::<G, C>`: G activation rows × C weight rows of full-K dot products, from
/// `$zero` accumulators through `$step::<G, C>(acc, x, w, ldx, ldw)` (one K-step of `$lanes`
/// values) to `$store::<G, C>(acc, y, ldy, add)`; the K tail runs as one more step on
/// zero-padded copies ([`pad_tail`]).
macro_rules! full_k_kernel {
    ($feature:literal, $name:ident, $elem:ty, $lanes:expr, $zero:expr, $step:ident, $store:ident) => {
        /// G × C dot products over the full K (see the module docs).
        #[inline]
        #[target_feature(enable = $feature)]
        unsafe fn $name<const G: usize, const C: usize>(
            x: *const $elem,
            w: *const $elem,
            y: *mut f32,
            k: usize,
            ld: usize,
            ldy: usize,
            add: bool,
        ) {
            let mut acc = $zero;
            let full = k / $lanes * $lanes;
            let mut p = 0;
            while p < full {
                $step::<G, C>(&mut acc, x.add(p), w.add(p), ld, ld);
                p += $lanes;
            }
            if p < k {
                let xt = pad_tail::<$elem, $lanes>(x.add(p), ld, G, k - p);
                let wt = pad_tail::<$elem, $lanes>(w.add(p), ld, C, k - p);
                $step::<G, C>(&mut acc, xt[0].as_ptr(), wt[0].as_ptr(), $lanes, $lanes);
            }
            $store::<G, C>(&acc, y, ldy, add);
        }
    };
}
pub(crate) use full_k_kernel;

/// Defines `$name::<R, C>`, the R × C tile kernel [`for_each_tile!`] calls, for a register
/// file too small for an MR × NR tile of accumulators: the tile's rows run in groups of at
/// most `$rows` (1 to 3) through the group kernel `$group::<G, C>`, each over the full K.
macro_rules! tile_in_row_groups {
    ($feature:literal, $name:ident, $elem:ty, $group:ident, $rows:expr) => {
        /// One R × C tile, its rows in groups.
        #[inline]
        #[target_feature(enable = $feature)]
        unsafe fn $name<const R: usize, const C: usize>(
            x: *const $elem,
            w: *const $elem,
            y: *mut f32,
            k: usize,
            ld: usize,
            ldy: usize,
            add: bool,
        ) {
            const { assert!($rows >= 1 && $rows <= 3) };
            for g in (0..R).step_by($rows) {
                let (x, y) = (x.add(g * ld), y.add(g * ldy));
                match (R - g).min($rows) {
                    1 => $group::<1, C>(x, w, y, k, ld, ldy, add),
                    2 => $group::<2, C>(x, w, y, k, ld, ldy, add),
                    _ => $group::<3, C>(x, w, y, k, ld, ldy, add),
                }
            }
        }
    };
}
pub(crate) use tile_in_row_groups;

/// Defines `pub unsafe fn $name(x, w, y, m, n, k, n0, n1)`: output columns n0..n1 (weight
/// rows) of every activation row of `y (m × n) = x (m × k) · wᵀ` through the tile kernel
/// `$tile`, blocked as [`for_each_tile!`] blocks, K cut into [`KC_BYTES`] slices. The caller
/// (`matmul::f32_into`, `matmul::bf16_into`) has checked the CPU and the shapes; `y` is valid
/// for m × n writes and columns n0..n1 are this call's alone.
macro_rules! column_block {
    ($(#[$doc:meta])* $name:ident, $elem:ty, $raw:ty, $tile:ident) => {
        $(#[$doc])*
        #[allow(clippy::too_many_arguments)]
        pub unsafe fn $name(
            x: &[$elem],
            w: &[$elem],
            y: *mut f32,
            m: usize,
            n: usize,
            k: usize,
            n0: usize,
            n1: usize,
        ) {
            let (x, w) = (x.as_ptr() as *const $raw, w.as_ptr() as *const $raw);
            let kc = $crate::matmul::tiling::KC_BYTES / std::mem::size_of::<$elem>();
            $crate::matmul::tiling::for_each_tile!($tile, x, w, y, m, n, k, n0, n1, kc);
        }
    };
}
pub(crate) use column_block;
