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
