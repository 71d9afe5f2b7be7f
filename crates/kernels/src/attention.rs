//! Scaled dot-product attention over several key/value blocks, in place, on the CPU:
//!
//! `P = softmax(scale · Q Kᵀ)` over the keys of all blocks in order, then `O = P V`,
//! with query heads grouped onto the key/value head they share.
//!
//! The blocks stay separate (the action expert reads the prefix cache in place at every
//! denoising step) and are never concatenated: every block's scores are written straight
//! into their columns of one probability matrix, the scaling is fused into the softmax, and
//! each block's `P·V` reads its columns in place and accumulates into one output. The
//! products are the `gemm` crate's strided GEMMs (as candle's matmul), so results agree with
//! a tensor-op form of the same formula to rounding.
//!
//! Layouts (row-major): queries (B, heads, Lq, D); each block's keys and values
//! (B or 1, kv_heads, T, D) — one batch row is shared by every query row; probabilities
//! (B, heads, Lq, ΣT); output (B, Lq, heads·D), the layout the output projection reads.

use rayon::prelude::*;

use crate::activation::softmax_rows_scaled;
use crate::dispatch::threads;
use crate::matmul::{gemm_strided, Strided};

/// Dimensions that do not fit together; the message says which.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ShapeError(pub String);

impl std::fmt::Display for ShapeError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for ShapeError {}

/// The dimensions of one attention call, checked against each other.
#[derive(Debug, Clone)]
pub struct Shape {
    pub batch: usize,
    pub heads: usize,
    pub queries: usize,
    pub head_dim: usize,
    pub kv_heads: usize,
    /// Keys per block.
    keys: Vec<usize>,
    /// Per block: true when the block has one batch row shared by every query batch row.
    shared: Vec<bool>,
}

impl Shape {
    /// `queries` is (B, heads, Lq, D); `blocks` the (keys, values) dims of each block.
    pub fn new(
        queries: [usize; 4],
        blocks: &[([usize; 4], [usize; 4])],
    ) -> Result<Self, ShapeError> {
        let [batch, heads, lq, head_dim] = queries;
        let Some(first) = blocks.first() else {
            return Err(ShapeError(
                "attention needs at least one key/value block".into(),
            ));
        };
        let kv_heads = first.0[1];
        if kv_heads == 0 || heads % kv_heads != 0 {
            return Err(ShapeError(format!(
                "{heads} query heads cannot share {kv_heads} key/value heads"
            )));
        }
        let (mut keys, mut shared) = (Vec::new(), Vec::new());
        for &(k, v) in blocks {
            let fits =
                k == v && (k[0] == 1 || k[0] == batch) && k[1] == kv_heads && k[3] == head_dim;
            if !fits {
                return Err(ShapeError(format!(
                    "key/value block of keys {k:?} and values {v:?} does not fit queries {queries:?}"
                )));
            }
            keys.push(k[2]);
            shared.push(k[0] == 1);
        }
        if keys.iter().sum::<usize>() == 0 {
            return Err(ShapeError("attention over no keys".into()));
        }
        Ok(Self {
            batch,
            heads,
            queries: lq,
            head_dim,
            kv_heads,
            keys,
            shared,
        })
    }

    /// Keys over all blocks: the probabilities' last dimension.
    pub fn total_keys(&self) -> usize {
        self.keys.iter().sum()
    }

    /// (B, heads, Lq, ΣT): the probabilities' dimensions.
    pub fn probabilities_dims(&self) -> [usize; 4] {
        [self.batch, self.heads, self.queries, self.total_keys()]
    }

    /// (B, Lq, heads·D): the output's dimensions.
    pub fn output_dims(&self) -> [usize; 3] {
        [self.batch, self.queries, self.heads * self.head_dim]
    }

    /// `(block, first column, keys)` of every non-empty block, in key order.
    fn columns(&self) -> impl Iterator<Item = (usize, usize, usize)> + '_ {
        let mut start = 0;
        self.keys
            .iter()
            .enumerate()
            .filter_map(move |(block, &len)| {
                let column = start;
                start += len;
                (len > 0).then_some((block, column, len))
            })
    }

    /// Query rows per unit: the query heads sharing one key/value head, stacked.
    fn unit_rows(&self) -> usize {
        self.heads / self.kv_heads * self.queries
    }

    /// The `keys[block] × head_dim` keys or values of `unit` in block `block`'s `all`.
    fn block_of<'a>(&self, all: &'a [f32], block: usize, unit: usize) -> &'a [f32] {
        let (b, h) = (unit / self.kv_heads, unit % self.kv_heads);
        let b = if self.shared[block] { 0 } else { b };
        let len = self.keys[block] * self.head_dim;
        let start = (b * self.kv_heads + h) * len;
        &all[start..start + len]
    }

    fn check_blocks(&self, all: &[&[f32]], what: &str) {
        assert_eq!(all.len(), self.keys.len(), "{what}: one slice per block");
        for (block, values) in all.iter().enumerate() {
            let rows = if self.shared[block] { 1 } else { self.batch };
            let len = rows * self.kv_heads * self.keys[block] * self.head_dim;
            assert_eq!(
                values.len(),
                len,
                "{what} of block {block} do not fit its shape"
            );
        }
    }

    /// Runs `task(unit, unit's rows of out, parallel)` for every (batch row, key/value head):
    /// units in parallel when there are enough to fill the threads, else one after the
    /// other with each GEMM split over the threads instead.
    fn for_each_unit(
        &self,
        out: &mut [f32],
        cols: usize,
        task: impl Fn(usize, &mut [f32], bool) + Sync,
    ) {
        let units = self.batch * self.kv_heads;
        let unit_len = self.unit_rows() * cols;
        if units >= threads() {
            out.par_chunks_mut(unit_len)
                .enumerate()
                .for_each(|(unit, rows)| task(unit, rows, false));
        } else {
            out.chunks_mut(unit_len)
                .enumerate()
                .for_each(|(unit, rows)| task(unit, rows, true));
        }
    }
}

/// `softmax(scale · Q Kᵀ)` over the keys of all blocks: (B, heads, Lq, ΣT). `keys` holds
/// each block's keys in its (B or 1, kv_heads, T, D) layout.
pub fn probabilities(shape: &Shape, q: &[f32], keys: &[&[f32]], scale: f32) -> Vec<f32> {
    let (head_dim, total) = (shape.head_dim, shape.total_keys());
    assert_eq!(
        q.len(),
        shape.batch * shape.heads * shape.queries * head_dim,
        "queries do not fit their shape"
    );
    shape.check_blocks(keys, "keys");
    let mut probs = vec![0.0f32; shape.batch * shape.heads * shape.queries * total];
    if shape.queries == 0 || head_dim == 0 {
        return probs;
    }
    // Scores of every (batch row, key/value head) unit: its query heads' rows, stacked.
    shape.for_each_unit(&mut probs, total, |unit, scores, parallel| {
        let rows = shape.unit_rows();
        let q_rows = &q[unit * rows * head_dim..(unit + 1) * rows * head_dim];
        for (block, column, len) in shape.columns() {
            let k = shape.block_of(keys[block], block, unit);
            // SAFETY: the scores of this unit are rows × total, and this block's columns
            // column..column + len lie inside them; q rows are rows × head_dim, k is
            // len × head_dim read transposed; `scores` belongs to this task alone.
            unsafe {
                gemm_strided(
                    (rows, len, head_dim),
                    Strided::row_major(scores[column..].as_mut_ptr(), total),
                    Strided::row_major(q_rows.as_ptr(), head_dim),
                    Strided::column_major(k.as_ptr(), head_dim),
                    false,
                    parallel,
                );
            }
        }
    });
    softmax_rows_scaled(&mut probs, total, scale);
    probs
}

/// `P V` accumulated over the blocks, as (B, Lq, heads·D). `probs` is (B, heads, Lq, ΣT),
/// `values` each block's values in its (B or 1, kv_heads, T, D) layout.
pub fn weighted_values(shape: &Shape, probs: &[f32], values: &[&[f32]]) -> Vec<f32> {
    let (heads, queries, head_dim, total) = (
        shape.heads,
        shape.queries,
        shape.head_dim,
        shape.total_keys(),
    );
    assert_eq!(
        probs.len(),
        shape.batch * heads * queries * total,
        "probabilities do not fit their shape"
    );
    shape.check_blocks(values, "values");
    let mut stacked = vec![0.0f32; shape.batch * heads * queries * head_dim];
    if queries == 0 || head_dim == 0 {
        return stacked;
    }
    // Each unit's output rows (its query heads' rows, stacked), accumulated over the blocks.
    shape.for_each_unit(&mut stacked, head_dim, |unit, out, parallel| {
        let rows = shape.unit_rows();
        let p_rows = &probs[unit * rows * total..(unit + 1) * rows * total];
        for (block, column, len) in shape.columns() {
            let v = shape.block_of(values[block], block, unit);
            // SAFETY: out is rows × head_dim (zeroed, so every block accumulates); the
            // probabilities' columns column..column + len of rows × total, and v is
            // len × head_dim; `out` is this task's alone.
            unsafe {
                gemm_strided(
                    (rows, head_dim, len),
                    Strided::row_major(out.as_mut_ptr(), head_dim),
                    Strided::row_major(p_rows[column..].as_ptr(), total),
                    Strided::row_major(v.as_ptr(), head_dim),
                    true,
                    parallel,
                );
            }
        }
    });

    // (B, heads, Lq, D) → (B, Lq, heads·D).
    let mut out = vec![0.0f32; stacked.len()];
    for (b, batch_out) in out.chunks_exact_mut(queries * heads * head_dim).enumerate() {
        for (i, token) in batch_out.chunks_exact_mut(heads * head_dim).enumerate() {
            for (h, dst) in token.chunks_exact_mut(head_dim).enumerate() {
                let src = ((b * heads + h) * queries + i) * head_dim;
                dst.copy_from_slice(&stacked[src..src + head_dim]);
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_support::assert_close;

    fn values(len: usize, seed: u64) -> Vec<f32> {
        crate::test_values::values(len, seed, 2.0)
    }

    /// The formula in f64 over the concatenated keys, one query head at a time.
    fn reference(
        shape: &Shape,
        q: &[f32],
        blocks: &[(Vec<f32>, Vec<f32>)],
        scale: f64,
    ) -> (Vec<f64>, Vec<f64>) {
        let (b_n, heads, lq, d, kvh) = (
            shape.batch,
            shape.heads,
            shape.queries,
            shape.head_dim,
            shape.kv_heads,
        );
        let total = shape.total_keys();
        let (mut probs, mut out) = (Vec::new(), vec![0.0; b_n * lq * heads * d]);
        for b in 0..b_n {
            for h in 0..heads {
                let kv = h / (heads / kvh);
                for i in 0..lq {
                    let qi = &q[((b * heads + h) * lq + i) * d..][..d];
                    let mut keys = Vec::new();
                    for (block, (k, v)) in blocks.iter().enumerate() {
                        let bb = if shape.shared[block] { 0 } else { b };
                        let t = shape.keys[block];
                        for j in 0..t {
                            let at = ((bb * kvh + kv) * t + j) * d;
                            keys.push((&k[at..at + d], &v[at..at + d]));
                        }
                    }
                    let scores: Vec<f64> = keys
                        .iter()
                        .map(|(k, _)| {
                            scale
                                * qi.iter()
                                    .zip(*k)
                                    .map(|(a, b)| *a as f64 * *b as f64)
                                    .sum::<f64>()
                        })
                        .collect();
                    let max = scores.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                    let sum: f64 = scores.iter().map(|s| (s - max).exp()).sum();
                    let p: Vec<f64> = scores.iter().map(|s| (s - max).exp() / sum).collect();
                    for (pj, (_, v)) in p.iter().zip(&keys) {
                        for c in 0..d {
                            out[((b * lq + i) * heads + h) * d + c] += pj * v[c] as f64;
                        }
                    }
                    assert_eq!(p.len(), total);
                    probs.extend(p);
                }
            }
        }
        (probs, out)
    }

    /// Grouped heads, a block shared by every batch row beside per-row blocks, an empty block.
    #[test]
    fn attention_matches_the_formula_in_f64() {
        for (batch, heads, kv_heads, lq, d) in [(2, 8, 2, 5, 16), (1, 4, 1, 50, 8), (3, 4, 4, 7, 9)]
        {
            let q = values(batch * heads * lq * d, 1);
            let lens = [(1, 13), (batch, 0), (batch, lq)];
            let blocks: Vec<(Vec<f32>, Vec<f32>)> = lens
                .iter()
                .enumerate()
                .map(|(i, &(rows, t))| {
                    let n = rows * kv_heads * t * d;
                    (values(n, 10 + i as u64), values(n, 20 + i as u64))
                })
                .collect();
            let dims: Vec<_> = lens
                .iter()
                .map(|&(rows, t)| ([rows, kv_heads, t, d], [rows, kv_heads, t, d]))
                .collect();
            let shape = Shape::new([batch, heads, lq, d], &dims).unwrap();
            let keys: Vec<&[f32]> = blocks.iter().map(|b| b.0.as_slice()).collect();
            let vals: Vec<&[f32]> = blocks.iter().map(|b| b.1.as_slice()).collect();
            let probs = probabilities(&shape, &q, &keys, 0.3);
            let out = weighted_values(&shape, &probs, &vals);
            let (want_probs, want_out) = reference(&shape, &q, &blocks, 0.3f32 as f64);
            assert_close("probabilities", &probs, &want_probs, 1e-5);
            assert_close("outputs", &out, &want_out, 1e-4);
        }
    }

    #[test]
    fn shapes_that_do_not_fit_are_errors() {
        let err = Shape::new([1, 4, 3, 8], &[([1, 1, 5, 7], [1, 1, 5, 7])]).unwrap_err();
        assert!(err.0.contains("does not fit"), "{err}");
        let err = Shape::new([1, 4, 3, 8], &[([1, 3, 5, 8], [1, 3, 5, 8])]).unwrap_err();
        assert!(err.0.contains("cannot share"), "{err}");
        assert!(Shape::new([1, 4, 3, 8], &[]).is_err());
        assert!(Shape::new([1, 4, 3, 8], &[([1, 1, 0, 8], [1, 1, 0, 8])]).is_err());
    }
}
