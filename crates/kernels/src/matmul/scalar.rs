//! The portable kernel: the same f32 sums as the vector tiles, one output at a time.

/// Output columns n0..n1 of every row of `y (m × n) = x (m × k) · wᵀ`.
///
/// # Safety
/// `y` is valid for m × n writes and columns n0..n1 are this call's alone.
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn block<T>(
    x: &[T],
    w: &[T],
    y: *mut f32,
    m: usize,
    n: usize,
    k: usize,
    n0: usize,
    n1: usize,
    to_f32: impl Fn(&T) -> f32,
) {
    for i in 0..m {
        let xr = &x[i * k..(i + 1) * k];
        for j in n0..n1 {
            let wr = &w[j * k..(j + 1) * k];
            let mut acc = 0.0f32;
            for (a, b) in xr.iter().zip(wr) {
                acc += to_f32(a) * to_f32(b);
            }
            *y.add(i * n + j) = acc;
        }
    }
}
