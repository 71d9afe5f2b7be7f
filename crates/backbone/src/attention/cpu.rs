//! [`super::attend`] for f32 tensors on the CPU: the tensors' values borrowed in place and
//! handed to `vla_kernels::attention`, which computes the same formula without the tensor-op
//! form's concatenations and copies.

use candle_core::{bail, DType, Result, Tensor};
use vla_kernels::attention::{probabilities, weighted_values, Shape};

use crate::host::f32_values;

/// `q` (B, heads, Lq, D) over `blocks` (each a block's keys and values, (B or 1, kv_heads, T,
/// D)), all f32 on the CPU. Returns (B, Lq, heads·D).
pub(super) fn attend(
    q: &Tensor,
    blocks: &[(&Tensor, &Tensor)],
    scale: f64,
    mut edit_probs: impl FnMut(Tensor) -> Result<Tensor>,
) -> Result<Tensor> {
    let dims = |t: &Tensor| -> Result<[usize; 4]> {
        let (a, b, c, d) = t.dims4()?;
        Ok([a, b, c, d])
    };
    let block_dims = blocks
        .iter()
        .map(|(k, v)| Ok((dims(k)?, dims(v)?)))
        .collect::<Result<Vec<_>>>()?;
    let shape = Shape::new(dims(q)?, &block_dims).map_err(candle_core::Error::wrap)?;
    if shape.queries == 0 || shape.head_dim == 0 {
        // Nothing to attend with (and no rows to split into tasks).
        return Tensor::zeros(shape.output_dims().to_vec(), DType::F32, q.device());
    }

    let q = q.contiguous()?;
    let keys = contiguous(blocks.iter().map(|(k, _)| *k))?;
    let values = contiguous(blocks.iter().map(|(_, v)| *v))?;

    let probs = {
        let q_guard = q.storage_and_layout();
        let guards: Vec<_> = keys.iter().map(Tensor::storage_and_layout).collect();
        let k_all = guards
            .iter()
            .map(|g| f32_values(g, "keys"))
            .collect::<Result<Vec<_>>>()?;
        probabilities(
            &shape,
            f32_values(&q_guard, "queries")?,
            &k_all,
            scale as f32,
        )
    };
    let probs = Tensor::from_vec(probs, shape.probabilities_dims().to_vec(), q.device())?;
    let probs = edit_probs(probs)?.contiguous()?;
    if probs.dims() != shape.probabilities_dims() {
        bail!(
            "attention probabilities were replaced by a {:?} tensor, expected {:?}",
            probs.dims(),
            shape.probabilities_dims()
        );
    }

    let out = {
        let p_guard = probs.storage_and_layout();
        let guards: Vec<_> = values.iter().map(Tensor::storage_and_layout).collect();
        let v_all = guards
            .iter()
            .map(|g| f32_values(g, "values"))
            .collect::<Result<Vec<_>>>()?;
        weighted_values(
            &shape,
            f32_values(&p_guard, "attention probabilities")?,
            &v_all,
        )
    };
    Tensor::from_vec(out, shape.output_dims().to_vec(), q.device())
}

fn contiguous<'a>(tensors: impl Iterator<Item = &'a Tensor>) -> Result<Vec<Tensor>> {
    tensors.map(Tensor::contiguous).collect()
}

#[cfg(test)]
mod tests {
    use candle_core::{Device, Tensor};

    use super::super::{attend_causal, attend_with_tensor_ops, KvBlock};

    /// The in-place path on KvBlocks, as `attend` calls it.
    fn attend(
        q: &Tensor,
        blocks: &[&KvBlock],
        scale: f64,
        edit: impl FnMut(Tensor) -> candle_core::Result<Tensor>,
    ) -> candle_core::Result<Tensor> {
        let pairs: Vec<_> = blocks.iter().map(|b| (&b.k, &b.v)).collect();
        super::attend(q, &pairs, scale, edit)
    }

    fn rand(shape: &[usize], seed: u64) -> Tensor {
        let n: usize = shape.iter().product();
        let values = vla_kernels::test_values::values(n, seed, 2.0);
        Tensor::from_vec(values, shape, &Device::Cpu).unwrap()
    }

    fn block(batch: usize, kv_heads: usize, len: usize, d: usize, seed: u64) -> KvBlock {
        KvBlock {
            k: rand(&[batch, kv_heads, len, d], seed),
            v: rand(&[batch, kv_heads, len, d], seed + 1),
        }
    }

    /// max |a − b|, failing on a NaN or an infinity on either side (a tensor `max` may drop
    /// NaN) and on unequal shapes.
    fn max_diff(a: &Tensor, b: &Tensor) -> f64 {
        assert_eq!(a.dims(), b.dims());
        let flat = |t: &Tensor| -> Vec<f32> { t.flatten_all().unwrap().to_vec1().unwrap() };
        vla_kernels::test_support::max_abs_diff("attention", &flat(a), &flat(b))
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
            let fast = attend(&q, &blocks, 0.3, |p| {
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
        let fast = attend(&q, &[&own], 1.0, uniform).unwrap();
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
        let out = attend(&q, &[&block(1, 1, 5, 16, 2)], 1.0, Ok).unwrap();
        assert_eq!(out.dims(), [1, 0, 128]);
    }

    #[test]
    fn mismatched_blocks_are_an_error() {
        let q = rand(&[1, 4, 3, 8], 1);
        let wrong_dim = block(1, 1, 5, 7, 2);
        let err = attend(&q, &[&wrong_dim], 1.0, Ok).unwrap_err();
        assert!(err.to_string().contains("does not fit"), "{err}");
        let err = attend(&q, &[&block(1, 3, 5, 8, 2)], 1.0, Ok).unwrap_err();
        assert!(err.to_string().contains("cannot share"), "{err}");
        let bad_edit = attend(&q, &[&block(1, 1, 5, 8, 2)], 1.0, |p| p.narrow(3, 0, 2));
        assert!(bad_edit.unwrap_err().to_string().contains("replaced"));
    }

    /// Causal attention: each query's output is plain attention over the keys up to its own
    /// position alone (grouped heads, batch 2).
    #[test]
    fn causal_attention_reads_only_earlier_keys() {
        let (batch, heads, kv_heads, len, d) = (2, 4, 2, 6, 8);
        let q = rand(&[batch, heads, len, d], 7);
        let own = block(batch, kv_heads, len, d, 9);
        let causal = attend_causal(&q, &own, 0.4).unwrap();
        for i in 0..len {
            let prefix = KvBlock {
                k: own.k.narrow(2, 0, i + 1).unwrap(),
                v: own.v.narrow(2, 0, i + 1).unwrap(),
            };
            let qi = q.narrow(2, i, 1).unwrap();
            let want = attend_with_tensor_ops(&qi, &[&prefix], 0.4, Ok).unwrap();
            let got = causal.narrow(1, i, 1).unwrap();
            assert!(max_diff(&got, &want) < 1e-6, "query {i}");
        }
        assert!(attend_causal(&q, &block(batch, kv_heads, len + 1, d, 3), 0.4).is_err());
    }
}
