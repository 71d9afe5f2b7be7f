//! [`crate::attention::attend`] for f32 tensors on the CPU, computed in place.
//!
//! The tensor-op form concatenates the blocks' scores, scales them, softmaxes them in a
//! separate pass, cuts the probabilities back into blocks, copies each cut, and adds the
//! blocks' outputs — about a third of the action expert's attention time went to those
//! copies. Here every block's scores are written straight into their columns of one
//! probability matrix, scaling is fused into the softmax, and each block's `P·V` reads its
//! columns in place and accumulates into one output. The products are the same strided
//! GEMMs (the `gemm` crate, as candle's matmul), so results agree with the tensor-op form to
//! rounding.

use candle_core::{bail, DType, Layout, Result, StorageRef, Tensor};
use rayon::prelude::*;

use crate::activation::softmax_rows_scaled;
use crate::attention::KvBlock;
use crate::host::f32_values;
use crate::matmul::{gemm_strided, threads, Strided};

/// `q` (B, heads, Lq, D) over `blocks` (keys and values (B or 1, kv_heads, T, D)), all f32
/// on the CPU. Returns (B, Lq, heads·D).
pub(crate) fn attend(
    q: &Tensor,
    blocks: &[&KvBlock],
    scale: f64,
    mut edit_probs: impl FnMut(Tensor) -> Result<Tensor>,
) -> Result<Tensor> {
    let shape = Shape::of(q, blocks)?;
    let Shape {
        batch,
        heads,
        queries,
        head_dim,
        ..
    } = shape;
    let total = shape.keys.iter().sum::<usize>();
    if queries == 0 || head_dim == 0 {
        // Nothing to attend with (and no rows to split into tasks).
        return Tensor::zeros((batch, queries, heads * head_dim), DType::F32, q.device());
    }

    let q = q.contiguous()?;
    let keys = contiguous(blocks.iter().map(|b| &b.k))?;
    let values = contiguous(blocks.iter().map(|b| &b.v))?;

    // Scores of every (batch row, key/value head) unit: its query heads' rows, stacked.
    let mut probs = vec![0.0f32; batch * heads * queries * total];
    {
        let q_guard = q.storage_and_layout();
        let q_all = f32_values(&q_guard, "queries")?;
        let guards: Vec<_> = keys.iter().map(Tensor::storage_and_layout).collect();
        let k_all = all_f32_values(&guards, "keys")?;
        shape.for_each_unit(&mut probs, total, |unit, scores, parallel| {
            let rows = shape.unit_rows();
            let q_rows = &q_all[unit * rows * head_dim..(unit + 1) * rows * head_dim];
            for (block, column, len) in shape.columns() {
                let k = shape.block_of(k_all[block], block, unit);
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
    }
    softmax_rows_scaled(&mut probs, total, scale as f32);

    let probs = Tensor::from_vec(probs, (batch, heads, queries, total), q.device())?;
    let probs = edit_probs(probs)?.contiguous()?;
    if probs.dims() != [batch, heads, queries, total] {
        bail!(
            "attention probabilities were replaced by a {:?} tensor, expected {:?}",
            probs.dims(),
            [batch, heads, queries, total]
        );
    }

    // Each unit's output rows (its query heads' rows, stacked), accumulated over the blocks.
    let mut stacked = vec![0.0f32; batch * heads * queries * head_dim];
    {
        let p_guard = probs.storage_and_layout();
        let p_all = f32_values(&p_guard, "attention probabilities")?;
        let guards: Vec<_> = values.iter().map(Tensor::storage_and_layout).collect();
        let v_all = all_f32_values(&guards, "values")?;
        shape.for_each_unit(&mut stacked, head_dim, |unit, out, parallel| {
            let rows = shape.unit_rows();
            let p_rows = &p_all[unit * rows * total..(unit + 1) * rows * total];
            for (block, column, len) in shape.columns() {
                let v = shape.block_of(v_all[block], block, unit);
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
    }

    // (B, heads, Lq, D) → (B, Lq, heads·D), the layout the output projection reads.
    let mut out = vec![0.0f32; stacked.len()];
    for (b, batch_out) in out.chunks_exact_mut(queries * heads * head_dim).enumerate() {
        for (i, token) in batch_out.chunks_exact_mut(heads * head_dim).enumerate() {
            for (h, dst) in token.chunks_exact_mut(head_dim).enumerate() {
                let src = ((b * heads + h) * queries + i) * head_dim;
                dst.copy_from_slice(&stacked[src..src + head_dim]);
            }
        }
    }
    Tensor::from_vec(out, (batch, queries, heads * head_dim), q.device())
}

/// The dimensions of one attention call, checked against each other.
#[derive(Debug, Clone)]
struct Shape {
    batch: usize,
    heads: usize,
    queries: usize,
    head_dim: usize,
    kv_heads: usize,
    /// Keys per block.
    keys: Vec<usize>,
    /// Per block: true when the block has one batch row shared by every query batch row.
    shared: Vec<bool>,
}

impl Shape {
    fn of(q: &Tensor, blocks: &[&KvBlock]) -> Result<Self> {
        let (batch, heads, queries, head_dim) = q.dims4()?;
        let Some(first) = blocks.first() else {
            bail!("attention needs at least one key/value block");
        };
        let kv_heads = first.k.dims4()?.1;
        if kv_heads == 0 || heads % kv_heads != 0 {
            bail!("{heads} query heads cannot share {kv_heads} key/value heads");
        }
        let (mut keys, mut shared) = (Vec::new(), Vec::new());
        for block in blocks {
            let (k, v) = (block.k.dims4()?, block.v.dims4()?);
            let fits = k == v && (k.0 == 1 || k.0 == batch) && k.1 == kv_heads && k.3 == head_dim;
            if !fits {
                bail!(
                    "key/value block of keys {:?} and values {:?} does not fit queries {:?}",
                    block.k.dims(),
                    block.v.dims(),
                    q.dims()
                );
            }
            keys.push(k.2);
            shared.push(k.0 == 1);
        }
        if keys.iter().sum::<usize>() == 0 {
            bail!("attention over no keys");
        }
        Ok(Self {
            batch,
            heads,
            queries,
            head_dim,
            kv_heads,
            keys,
            shared,
        })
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

/// The values of each tensor behind `guards` (see [`f32_values`]).
fn all_f32_values<'a>(
    guards: &'a [(StorageRef<'_>, &Layout)],
    what: &str,
) -> Result<Vec<&'a [f32]>> {
    guards.iter().map(|g| f32_values(g, what)).collect()
}

fn contiguous<'a>(tensors: impl Iterator<Item = &'a Tensor>) -> Result<Vec<Tensor>> {
    tensors.map(Tensor::contiguous).collect()
}

#[cfg(test)]
mod tests {
    use candle_core::{Device, Tensor};

    use crate::attention::{attend_with_tensor_ops, KvBlock};

    fn rand(shape: &[usize], seed: u64) -> Tensor {
        let n: usize = shape.iter().product();
        let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        let values: Vec<f32> = (0..n)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                (s >> 40) as f32 / (1u64 << 24) as f32 * 4.0 - 2.0
            })
            .collect();
        Tensor::from_vec(values, shape, &Device::Cpu).unwrap()
    }

    fn block(batch: usize, kv_heads: usize, len: usize, d: usize, seed: u64) -> KvBlock {
        KvBlock {
            k: rand(&[batch, kv_heads, len, d], seed),
            v: rand(&[batch, kv_heads, len, d], seed + 1),
        }
    }

    fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
        assert_eq!(a.dims(), b.dims());
        (a - b)
            .unwrap()
            .abs()
            .unwrap()
            .flatten_all()
            .unwrap()
            .max(0)
            .unwrap()
            .to_scalar()
            .unwrap()
    }

    /// Grouped heads, a block shared by every batch row beside per-row blocks, an empty
    /// block, and enough units to take the parallel-units branch: the in-place path equals
    /// the tensor-op form to rounding, probabilities included.
    #[test]
    fn in_place_attention_matches_the_tensor_ops() {
        for (batch, heads, kv_heads, lq, d) in
            [(2, 8, 2, 5, 16), (1, 8, 1, 50, 64), (3, 4, 4, 7, 9)]
        {
            let q = rand(&[batch, heads, lq, d], 1);
            let shared = block(1, kv_heads, 13, d, 10);
            let empty = block(batch, kv_heads, 0, d, 20);
            let own = block(batch, kv_heads, lq, d, 30);
            let blocks = [&shared, &empty, &own];
            let (mut seen_fast, mut seen_ops) = (None, None);
            let fast = super::attend(&q, &blocks, 0.3, |p| {
                seen_fast = Some(p.clone());
                Ok(p)
            })
            .unwrap();
            let ops = attend_with_tensor_ops(&q, &blocks, 0.3, |p| {
                seen_ops = Some(p.clone());
                Ok(p)
            })
            .unwrap();
            assert_eq!(fast.dims(), [batch, lq, heads * d]);
            assert!(
                max_diff(&fast, &ops) < 1e-5,
                "output differs for {:?}",
                q.dims()
            );
            let (pf, po) = (seen_fast.unwrap(), seen_ops.unwrap());
            assert!(
                max_diff(&pf, &po) < 1e-6,
                "probabilities differ for {:?}",
                q.dims()
            );
        }
    }

    /// The observer's replacement probabilities are the ones multiplied with the values.
    #[test]
    fn edited_probabilities_are_used() {
        let (heads, lq, d) = (2, 3, 4);
        let q = rand(&[1, heads, lq, d], 5);
        let own = block(1, 1, 6, d, 6);
        let uniform = |p: Tensor| p.ones_like()? / 6.0;
        let fast = super::attend(&q, &[&own], 1.0, uniform).unwrap();
        let ops = attend_with_tensor_ops(&q, &[&own], 1.0, uniform).unwrap();
        assert!(max_diff(&fast, &ops) < 1e-6);
        // Uniform attention averages the values: every head of every query gets the mean.
        let mean = own
            .v
            .mean(2)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let got = fast.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        for (i, v) in got.iter().enumerate() {
            assert!((v - mean[i % d]).abs() < 1e-6);
        }
    }

    #[test]
    fn no_queries_give_an_empty_output() {
        let q = rand(&[1, 8, 0, 16], 1);
        let out = super::attend(&q, &[&block(1, 1, 5, 16, 2)], 1.0, Ok).unwrap();
        assert_eq!(out.dims(), [1, 0, 128]);
    }

    #[test]
    fn mismatched_blocks_are_an_error() {
        let q = rand(&[1, 4, 3, 8], 1);
        let wrong_dim = block(1, 1, 5, 7, 2);
        let err = super::attend(&q, &[&wrong_dim], 1.0, Ok).unwrap_err();
        assert!(err.to_string().contains("does not fit"), "{err}");
        let err = super::attend(&q, &[&block(1, 3, 5, 8, 2)], 1.0, Ok).unwrap_err();
        assert!(err.to_string().contains("cannot share"), "{err}");
        let bad_edit = super::attend(&q, &[&block(1, 1, 5, 8, 2)], 1.0, |p| p.narrow(3, 0, 2));
        assert!(bad_edit.unwrap_err().to_string().contains("replaced"));
    }
}
