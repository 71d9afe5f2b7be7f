//! lerobot's in-model resize: `resize_with_pad_torch` (lerobot 0.6.1
//! `policies/common/vla_utils.py`, a copy of openpi's), which lerobot's π0.5 applies to
//! every float frame whose size is not the checkpoint's `image_resolution`.
//!
//! The frame arrives as float32 `x / 255`; `F.interpolate(mode="bilinear",
//! align_corners=False)` without antialias, `clamp(0, 1)`, centred zero padding, then
//! `x * 2 - 1`. Unlike openpi_client's PIL resize nothing is rounded back to uint8, and
//! downscaling reads only the two nearest source pixels per axis (no antialias filter).

use super::{ModelImage, RgbImage};
use crate::error::{PreprocessError, Result};

/// One output coordinate's two source indices and weights, as ATen's
/// `compute_source_index_and_lambda` computes them in float32.
struct Tap {
    i0: usize,
    i1: usize,
    l0: f32,
    l1: f32,
}

fn taps(input: usize, output: usize) -> Vec<Tap> {
    let scale = input as f32 / output as f32;
    (0..output)
        .map(|o| {
            // PyTorch's build contracts `scale * (o + 0.5) - 0.5` into one FMA; so do we.
            let real = scale.mul_add(o as f32 + 0.5, -0.5).max(0.0);
            let i0 = real as usize;
            let i1 = if i0 + 1 < input { i0 + 1 } else { i0 };
            let l1 = (real - i0 as f32).clamp(0.0, 1.0);
            Tap {
                i0,
                i1,
                l0: 1.0 - l1,
                l1,
            }
        })
        .collect()
}

/// `resize_with_pad_torch(x / 255, h, w) * 2 - 1` as C×H×W in [-1, 1].
pub fn torch_resize_with_pad(
    src: &RgbImage,
    target_w: usize,
    target_h: usize,
) -> Result<ModelImage> {
    let plane = target_w * target_h;
    let mut out = vec![-1.0f32; 3 * plane];
    let unit = |v: u8| v as f32 / 255.0;
    if src.width == target_w && src.height == target_h {
        for (i, px) in src.data.chunks_exact(3).enumerate() {
            for c in 0..3 {
                out[c * plane + i] = unit(px[c]) * 2.0 - 1.0;
            }
        }
        return Ok(ModelImage {
            pixels: out,
            mask: true,
        });
    }
    // Python's float64 `max(w / W, h / H)` and `int()` truncation.
    let ratio = f64::max(
        src.width as f64 / target_w as f64,
        src.height as f64 / target_h as f64,
    );
    let rh = (src.height as f64 / ratio) as usize;
    let rw = (src.width as f64 / ratio) as usize;
    if rh == 0 || rw == 0 || rh > target_h || rw > target_w {
        return Err(PreprocessError::DegenerateResize {
            width: src.width,
            height: src.height,
            target_width: target_w,
            target_height: target_h,
        });
    }
    let (pad_h, pad_w) = ((target_h - rh) / 2, (target_w - rw) / 2);
    let (rows, cols) = (taps(src.height, rh), taps(src.width, rw));
    let at = |y: usize, x: usize, c: usize| unit(src.data[(y * src.width + x) * 3 + c]);
    for (oy, r) in rows.iter().enumerate() {
        for (ox, k) in cols.iter().enumerate() {
            // One weight per corner; PyTorch's vectorised kernels may round the sum in
            // another order, which moves the result by at most an ulp.
            let (w00, w01) = (r.l0 * k.l0, r.l0 * k.l1);
            let (w10, w11) = (r.l1 * k.l0, r.l1 * k.l1);
            for c in 0..3 {
                let v = at(r.i0, k.i0, c) * w00
                    + at(r.i0, k.i1, c) * w01
                    + at(r.i1, k.i0, c) * w10
                    + at(r.i1, k.i1, c) * w11;
                out[c * plane + (oy + pad_h) * target_w + ox + pad_w] =
                    v.clamp(0.0, 1.0) * 2.0 - 1.0;
            }
        }
    }
    Ok(ModelImage {
        pixels: out,
        mask: true,
    })
}
