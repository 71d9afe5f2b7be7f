//! What every matmul entry point checks and adds: the shapes of its slices, the bias.

/// Panics unless the slices are m × k, n × k, m × n and n long: a caller's bug, not input.
pub(crate) fn check(
    x: usize,
    w: usize,
    bias: Option<usize>,
    y: usize,
    m: usize,
    n: usize,
    k: usize,
) {
    assert_eq!(x, m * k, "activations are not m × k");
    assert_eq!(w, n * k, "weights are not n × k");
    assert_eq!(y, m * n, "output is not m × n");
    if let Some(b) = bias {
        assert_eq!(b, n, "bias is not n long");
    }
}

pub(crate) fn add_bias(y: &mut [f32], bias: Option<&[f32]>, n: usize) {
    if let Some(bias) = bias {
        for row in y.chunks_exact_mut(n) {
            for (v, b) in row.iter_mut().zip(bias) {
                *v += b;
            }
        }
    }
}
