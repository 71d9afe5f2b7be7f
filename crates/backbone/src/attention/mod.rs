//! Scaled dot-product attention over one or more key/value blocks, with grouped query heads:
//!
//! `attend(Q, [(K₁, V₁), …]) = softmax(scale · Q [K₁; K₂; …]ᵀ) · [V₁; V₂; …]`,
//! query head `h` reading key/value head `h / (heads / kv_heads)`, the probabilities shown
//! to (and replaceable by) the caller between the softmax and the product with the values.
//!
//! Keys are kept as separate blocks instead of one concatenated tensor so that the action
//! expert can read the prefix cache in place at every denoising step; the probabilities are
//! still one softmax over all blocks, in block order, exactly as attention over the
//! concatenation would give.

use candle_core::{DType, Result, Tensor};

mod cpu;

/// Keys and values of one block of tokens, each (B, kv_heads, T, head_dim), RoPE applied to keys.
#[derive(Debug, Clone)]
pub struct KvBlock {
    pub k: Tensor,
    pub v: Tensor,
}

impl KvBlock {
    pub fn len(&self) -> usize {
        self.k.dims()[2]
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Sees — and may replace — the post-softmax probabilities of a decoder layer.
///
/// `probs` is (B, heads, queries, keys) over the layer's key blocks in order. Returning the
/// input unchanged leaves the model exactly as it is.
pub trait AttentionObserver {
    fn observe(&mut self, layer: usize, probs: Tensor) -> Result<Tensor>;
}

/// Leaves attention untouched.
pub struct NoObserver;

impl AttentionObserver for NoObserver {
    fn observe(&mut self, _layer: usize, probs: Tensor) -> Result<Tensor> {
        Ok(probs)
    }
}

/// `q` is (B, heads, Lq, D). Returns (B, Lq, heads·D).
///
/// Query heads are grouped by the key/value head they share, so each block costs one matmul
/// per key/value head instead of one per query head.
pub fn attend(
    q: &Tensor,
    blocks: &[&KvBlock],
    scale: f64,
    edit_probs: impl FnMut(Tensor) -> Result<Tensor>,
) -> Result<Tensor> {
    let on_cpu_f32 = |t: &Tensor| t.device().is_cpu() && t.dtype() == DType::F32;
    if on_cpu_f32(q) && blocks.iter().all(|b| on_cpu_f32(&b.k) && on_cpu_f32(&b.v)) {
        let pairs: Vec<_> = blocks.iter().map(|b| (&b.k, &b.v)).collect();
        return cpu::attend(q, &pairs, scale, edit_probs);
    }
    attend_with_tensor_ops(q, blocks, scale, edit_probs)
}

/// [`attend`] in candle's tensor ops, for every device (the CPU's f32 path computes the
/// same products in place, without the concatenations and copies).
pub fn attend_with_tensor_ops(
    q: &Tensor,
    blocks: &[&KvBlock],
    scale: f64,
    edit_probs: impl FnMut(Tensor) -> Result<Tensor>,
) -> Result<Tensor> {
    attend_masked(q, blocks, scale, None, edit_probs)
}

/// Causal self-attention of a decoder-only language model: query `i` of `q` (B, heads, L, D)
/// reads keys `0..=i` of `own` (B, kv_heads, L, D) — the masked keys get probability exactly 0,
/// as `-inf` scores do in the reference. Returns (B, L, heads·D).
pub fn attend_causal(q: &Tensor, own: &KvBlock, scale: f64) -> Result<Tensor> {
    let len = q.dims()[2];
    if own.len() != len {
        candle_core::bail!(
            "causal attention needs as many keys as queries, got {} and {len}",
            own.len()
        );
    }
    let mask: Vec<f32> = (0..len)
        .flat_map(|i| (0..len).map(move |j| if j <= i { 0.0 } else { f32::NEG_INFINITY }))
        .collect();
    let mask = Tensor::from_vec(mask, (len, len), q.device())?.to_dtype(q.dtype())?;
    attend_masked(q, &[own], scale, Some(&mask), Ok)
}

/// The tensor-op attention, with an additive (Lq, ΣT) score mask when one is given.
fn attend_masked(
    q: &Tensor,
    blocks: &[&KvBlock],
    scale: f64,
    mask: Option<&Tensor>,
    mut edit_probs: impl FnMut(Tensor) -> Result<Tensor>,
) -> Result<Tensor> {
    let (b, heads, lq, d) = q.dims4()?;
    let kv_heads = blocks[0].k.dims()[1];
    let group = heads / kv_heads;
    let q = q.contiguous()?;

    let mut scores = Vec::with_capacity(blocks.len());
    for block in blocks {
        scores.push(block_matmul(
            &q,
            &block.k.contiguous()?.t()?,
            b,
            kv_heads,
            group,
            lq,
        )?);
    }
    let scores = (Tensor::cat(&scores, 3)? * scale)?;
    let total_keys = scores.dims()[3];
    let mut scores = scores.reshape((b, heads, lq, total_keys))?;
    if let Some(mask) = mask {
        scores = scores.broadcast_add(mask)?;
    }
    let probs = candle_nn::ops::softmax_last_dim(&scores)?;
    let probs = edit_probs(probs)?;

    let mut out: Option<Tensor> = None;
    let mut offset = 0;
    for block in blocks {
        let len = block.len();
        let p = probs.narrow(3, offset, len)?.contiguous()?;
        let o = block_matmul(&p, &block.v.contiguous()?, b, kv_heads, group, lq)?;
        out = Some(match out {
            None => o,
            Some(acc) => (acc + o)?,
        });
        offset += len;
    }
    let out = out.expect("at least one key block");
    out.reshape((b, heads, lq, d))?
        .transpose(1, 2)?
        .reshape((b, lq, heads * d))
}

/// `lhs` (B, heads, Lq, X) times `rhs` (B or 1, kv_heads, X, Y) → (B, kv_heads, group·Lq, Y),
/// with query heads `g·kv_heads…` folded onto their shared key/value head.
fn block_matmul(
    lhs: &Tensor,
    rhs: &Tensor,
    b: usize,
    kv_heads: usize,
    group: usize,
    lq: usize,
) -> Result<Tensor> {
    let x = lhs.dims()[3];
    let y = rhs.dims()[3];
    let rhs_batch = rhs.dims()[0];
    if rhs_batch == b {
        let lhs = lhs.reshape((b, kv_heads, group * lq, x))?;
        return lhs.matmul(rhs);
    }
    // A block shared by every batch row (the prefix cache under several noise samples): fold
    // the batch into the rows of one matmul rather than broadcasting the block.
    let lhs = lhs
        .reshape((b, kv_heads, group * lq, x))?
        .transpose(0, 1)?
        .contiguous()?
        .reshape((1, kv_heads, b * group * lq, x))?;
    let out = lhs.matmul(rhs)?;
    out.reshape((kv_heads, b, group * lq, y))?
        .transpose(0, 1)?
        .contiguous()
}
