//! Camera images -> model pixels.
//!
//! The resize must match `openpi_client.image_tools.resize_with_pad`, which
//! uses PIL. Any other bilinear (image crate, OpenCV, torch) differs by a few
//! LSB and, when downscaling, a lot: PIL widens the triangle filter by the
//! downscale factor (antialiasing). So `pil_resize_bilinear` is a direct port
//! of Pillow's libImaging/Resample.c for 8-bit images: f64 coefficients,
//! normalised per output pixel, quantised to 22-bit fixed point, two separable
//! passes (order as Pillow picks it, see [`PilVersion`]), each rounded and
//! clamped to u8.

mod torch;

use std::path::Path;
use vla_text::one_line;

pub use torch::torch_resize_with_pad;

use crate::error::{PreprocessError, Result};

/// A packed RGB uint8 image, row-major H×W×3 (what PIL/numpy hand around).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RgbImage {
    pub width: usize,
    pub height: usize,
    /// `height * width * 3` bytes, HWC.
    pub data: Vec<u8>,
}

impl RgbImage {
    /// Wrap an already-decoded H×W×3 uint8 buffer (e.g. from the websocket server).
    pub fn from_hwc(width: usize, height: usize, data: Vec<u8>) -> Result<Self> {
        check_len(width, height, data.len())?;
        Ok(Self {
            width,
            height,
            data,
        })
    }

    /// Accept a planar 3×H×W uint8 buffer (torch/lerobot layout) and repack to HWC.
    pub fn from_chw(width: usize, height: usize, data: &[u8]) -> Result<Self> {
        check_len(width, height, data.len())?;
        let plane = width * height;
        let mut out = vec![0u8; plane * 3];
        for i in 0..plane {
            for c in 0..3 {
                out[i * 3 + c] = data[c * plane + i];
            }
        }
        Ok(Self {
            width,
            height,
            data: out,
        })
    }
}

fn check_len(width: usize, height: usize, got: usize) -> Result<()> {
    let expected = width
        .checked_mul(height)
        .and_then(|n| n.checked_mul(3))
        .unwrap_or(usize::MAX);
    if got != expected {
        return Err(PreprocessError::ImageBufferSize {
            width,
            height,
            expected,
            got,
        });
    }
    Ok(())
}

fn from_dynamic(img: ::image::DynamicImage) -> RgbImage {
    // Same as PIL `.convert("RGB")` for 8-bit L/LA/RGB/RGBA: alpha dropped, gray replicated.
    let rgb = img.to_rgb8();
    RgbImage {
        width: rgb.width() as usize,
        height: rgb.height() as usize,
        data: rgb.into_raw(),
    }
}

/// Most bytes an image may decode to. A PNG header can claim 53 × 2.7 million pixels in a
/// 1.6 KB file (found by cargo fuzz) and the decoder allocates that buffer, 427 MB, before it
/// finds the pixel data missing; the image crate's own cap is 512 MiB. 128 MiB still holds a 4K
/// frame at 16 bits per channel with alpha.
pub const MAX_DECODED_IMAGE_BYTES: u64 = 128 << 20;

/// Sniff the format and decode within [`MAX_DECODED_IMAGE_BYTES`].
fn decode_within_limit<R: std::io::BufRead + std::io::Seek>(
    reader: ::image::ImageReader<R>,
) -> std::result::Result<::image::DynamicImage, String> {
    let mut reader = reader.with_guessed_format().map_err(|e| e.to_string())?;
    let mut limits = ::image::Limits::default();
    limits.max_alloc = Some(MAX_DECODED_IMAGE_BYTES);
    reader.limits(limits);
    reader.decode().map_err(|e| match e {
        ::image::ImageError::Limits(_) => format!(
            "its header claims more pixels than fit in {} MiB ({e})",
            MAX_DECODED_IMAGE_BYTES >> 20
        ),
        e => one_line(&e.to_string()),
    })
}

/// Decode an image file (PNG, JPEG, BMP; format sniffed from content) to RGB.
pub fn load_image(path: impl AsRef<Path>) -> Result<RgbImage> {
    let path = path.as_ref();
    let err = |reason: String| PreprocessError::UnreadableImage {
        path: path.to_path_buf(),
        reason: one_line(&reason),
    };
    let reader = ::image::ImageReader::open(path).map_err(|e| err(e.to_string()))?;
    Ok(from_dynamic(decode_within_limit(reader).map_err(err)?))
}

/// Decode encoded image bytes (PNG, JPEG, BMP) to RGB.
pub fn decode_image(bytes: &[u8]) -> Result<RgbImage> {
    let reader = ::image::ImageReader::new(std::io::Cursor::new(bytes));
    let img = decode_within_limit(reader).map_err(PreprocessError::UndecodableImage)?;
    Ok(from_dynamic(img))
}

// ---- Pillow Resample.c port ------------------------------------------------

/// Pillow: `#define PRECISION_BITS (32 - 8 - 2)`.
const PRECISION_BITS: u32 = 32 - 8 - 2;

fn bilinear_filter(x: f64) -> f64 {
    let x = x.abs();
    if x < 1.0 {
        1.0 - x
    } else {
        0.0
    }
}

/// Per output pixel: first input index, tap count, fixed-point weights with `precision`
/// fraction bits.
struct Coeffs {
    bounds: Vec<(usize, usize)>,
    ksize: usize,
    kk: Vec<i32>,
    precision: u32,
}

/// `precompute_coeffs` + `normalize_coeffs_8bpc` for box (0, in_size), support 1.0.
#[allow(clippy::needless_range_loop)] // mirrors the C loops index for index
fn precompute_coeffs(in_size: usize, out_size: usize) -> Coeffs {
    let scale = in_size as f64 / out_size as f64;
    // Downscaling stretches the filter (antialias); upscaling keeps support 1.
    let filterscale = if scale < 1.0 { 1.0 } else { scale };
    let support = 1.0 * filterscale;
    let ksize = support.ceil() as usize * 2 + 1;
    let mut bounds = Vec::with_capacity(out_size);
    let mut kk = vec![0i32; out_size * ksize];
    let mut k = vec![0f64; ksize];
    for xx in 0..out_size {
        let center = 0.0 + (xx as f64 + 0.5) * scale;
        let ss = 1.0 / filterscale;
        // C `(int)` truncates toward zero; values are clamped right after.
        let xmin = ((center - support + 0.5) as i64).max(0) as usize;
        let xmax = ((center + support + 0.5) as i64).min(in_size as i64) as usize;
        let n = xmax.saturating_sub(xmin);
        let mut ww = 0.0;
        for x in 0..n {
            let w = bilinear_filter(((x + xmin) as f64 - center + 0.5) * ss);
            k[x] = w;
            ww += w;
        }
        for x in 0..n {
            let v = if ww != 0.0 { k[x] / ww } else { k[x] };
            let f = v * (1u32 << PRECISION_BITS) as f64;
            kk[xx * ksize + x] = if v < 0.0 {
                (-0.5 + f) as i32
            } else {
                (0.5 + f) as i32
            };
        }
        bounds.push((xmin, n));
    }
    Coeffs {
        bounds,
        ksize,
        kk,
        precision: PRECISION_BITS,
    }
}

/// Keys' cubic convolution with a = −0.5, the filter of PIL's BICUBIC and of torch's
/// antialiased bicubic.
fn bicubic_filter(x: f64) -> f64 {
    const A: f64 = -0.5;
    let x = x.abs();
    if x < 1.0 {
        ((A + 2.0) * x - (A + 3.0)) * x * x + 1.0
    } else if x < 2.0 {
        (((x - 5.0) * x + 8.0) * x - 4.0) * A
    } else {
        0.0
    }
}

/// The weights of torch's uint8 `interpolate(mode="bicubic", antialias=True)` along one axis
/// (`_compute_index_ranges_int16_weights`): PIL's footprint, but int16 weights whose fraction
/// bits are the most that keep the largest weight below 2¹⁵.
#[allow(clippy::needless_range_loop)] // mirrors the C++ loops index for index
fn torch_bicubic_aa_coeffs(in_size: usize, out_size: usize) -> Coeffs {
    let scale = in_size as f64 / out_size as f64;
    let support = if scale >= 1.0 { 2.0 * scale } else { 2.0 };
    let invscale = if scale >= 1.0 { 1.0 / scale } else { 1.0 };
    let ksize = support.ceil() as usize * 2 + 1;
    let mut bounds = Vec::with_capacity(out_size);
    let mut weights = vec![0f64; out_size * ksize];
    let mut w_max = 0f64;
    for i in 0..out_size {
        let center = scale * (i as f64 + 0.5);
        let xmin = ((center - support + 0.5) as i64).max(0);
        let xsize = (((center + support + 0.5) as i64).min(in_size as i64) - xmin)
            .clamp(0, ksize as i64) as usize;
        let w = &mut weights[i * ksize..i * ksize + xsize];
        let mut total = 0.0;
        for j in 0..xsize {
            w[j] = bicubic_filter((j as f64 + xmin as f64 - center + 0.5) * invscale);
            total += w[j];
        }
        if total != 0.0 {
            for v in w.iter_mut() {
                *v /= total;
                w_max = w_max.max(*v);
            }
        }
        bounds.push((xmin as usize, xsize));
    }
    let mut precision = 0u32;
    while precision < 22 && ((0.5 + w_max * (1u64 << (precision + 1)) as f64) as i64) < (1 << 15) {
        precision += 1;
    }
    let kk = weights
        .iter()
        .map(|&w| {
            let v = w * (1u64 << precision) as f64;
            if v < 0.0 {
                (-0.5 + v) as i32
            } else {
                (0.5 + v) as i32
            }
        })
        .collect();
    Coeffs {
        bounds,
        ksize,
        kk,
        precision,
    }
}

/// Drop the fixed-point fraction, clamp to 0..=255 (Pillow's `clip8`, torch's saturating pack).
fn clip8(v: i64, precision: u32) -> u8 {
    (v >> precision).clamp(0, 255) as u8
}

fn resample_horizontal(src: &RgbImage, out_w: usize) -> RgbImage {
    resample_horizontal_with(src, &precompute_coeffs(src.width, out_w), out_w)
}

fn resample_horizontal_with(src: &RgbImage, c: &Coeffs, out_w: usize) -> RgbImage {
    let mut out = vec![0u8; src.height * out_w * 3];
    for y in 0..src.height {
        let row = &src.data[y * src.width * 3..(y + 1) * src.width * 3];
        for xx in 0..out_w {
            let (xmin, n) = c.bounds[xx];
            let k = &c.kk[xx * c.ksize..xx * c.ksize + n];
            let mut ss = [1i64 << (c.precision - 1); 3];
            for (x, &w) in k.iter().enumerate() {
                let p = &row[(xmin + x) * 3..(xmin + x) * 3 + 3];
                for ch in 0..3 {
                    ss[ch] += p[ch] as i64 * w as i64;
                }
            }
            for ch in 0..3 {
                out[(y * out_w + xx) * 3 + ch] = clip8(ss[ch], c.precision);
            }
        }
    }
    RgbImage {
        width: out_w,
        height: src.height,
        data: out,
    }
}

fn resample_vertical(src: &RgbImage, out_h: usize) -> RgbImage {
    resample_vertical_with(src, &precompute_coeffs(src.height, out_h), out_h)
}

fn resample_vertical_with(src: &RgbImage, c: &Coeffs, out_h: usize) -> RgbImage {
    let w = src.width;
    let mut out = vec![0u8; out_h * w * 3];
    for yy in 0..out_h {
        let (ymin, n) = c.bounds[yy];
        let k = &c.kk[yy * c.ksize..yy * c.ksize + n];
        for x in 0..w {
            let mut ss = [1i64 << (c.precision - 1); 3];
            for (y, &wt) in k.iter().enumerate() {
                let p = &src.data[((ymin + y) * w + x) * 3..((ymin + y) * w + x) * 3 + 3];
                for ch in 0..3 {
                    ss[ch] += p[ch] as i64 * wt as i64;
                }
            }
            for ch in 0..3 {
                out[(yy * w + x) * 3 + ch] = clip8(ss[ch], c.precision);
            }
        }
    }
    RgbImage {
        width: w,
        height: out_h,
        data: out,
    }
}

/// Which Pillow to be bit-exact with. The only difference is the order of
/// the two passes (each pass rounds to u8, so order changes the last bit).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum PilVersion {
    /// Pillow >= 13: vertical pass first when the height shrinks by more
    /// than twice as many pixels as the width (what openpi-client installs today).
    #[default]
    Pillow13,
    /// Pillow <= 12: always horizontal first.
    Pillow12,
}

/// PIL `Image.resize((out_w, out_h), resample=BILINEAR)` for an RGB image,
/// as Pillow >= 13 does it. Sizes must be >= 1 (PIL raises for 0).
pub fn pil_resize_bilinear(src: &RgbImage, out_w: usize, out_h: usize) -> RgbImage {
    pil_resize_bilinear_with(src, out_w, out_h, PilVersion::default())
}

/// [`pil_resize_bilinear`] matching a chosen Pillow version.
pub fn pil_resize_bilinear_with(
    src: &RgbImage,
    out_w: usize,
    out_h: usize,
    pil: PilVersion,
) -> RgbImage {
    // ImagingResampleInner: a pass only runs when that axis changes size, and
    // the intermediate image is u8. (Pillow's horizontal pass skips rows the
    // vertical pass never reads; that saves time but changes no value.)
    let (iw, ih, ow, oh) = (
        src.width as i64,
        src.height as i64,
        out_w as i64,
        out_h as i64,
    );
    let horizontal_first = match pil {
        PilVersion::Pillow12 => true,
        PilVersion::Pillow13 => !((ih - oh) > 0 && (ih - oh) > (iw - ow) * 2),
    };
    let mut img = src.clone();
    if horizontal_first {
        if out_w != img.width {
            img = resample_horizontal(&img, out_w);
        }
        if out_h != img.height {
            img = resample_vertical(&img, out_h);
        }
    } else {
        if out_h != img.height {
            img = resample_vertical(&img, out_h);
        }
        if out_w != img.width {
            img = resample_horizontal(&img, out_w);
        }
    }
    img
}

/// torchvision `F.resize(img, (out_h, out_w), BICUBIC, antialias=True)` on a uint8 image, as
/// the Eagle 2.5 image processor of GR00T N1.5 calls it: torch's native uint8 kernel,
/// horizontal pass first, each pass rounding to u8 and only run when that axis changes size.
/// Sizes must be >= 1.
pub fn torch_resize_bicubic_aa(src: &RgbImage, out_w: usize, out_h: usize) -> RgbImage {
    let mut img = src.clone();
    if out_w != img.width {
        let c = torch_bicubic_aa_coeffs(img.width, out_w);
        img = resample_horizontal_with(&img, &c, out_w);
    }
    if out_h != img.height {
        let c = torch_bicubic_aa_coeffs(img.height, out_h);
        img = resample_vertical_with(&img, &c, out_h);
    }
    img
}

/// `openpi_client.image_tools.resize_with_pad(img, target_h, target_w)`:
/// keep aspect ratio, PIL bilinear, paste centred on black.
pub fn resize_with_pad(src: &RgbImage, target_w: usize, target_h: usize) -> Result<RgbImage> {
    resize_with_pad_with(src, target_w, target_h, PilVersion::default())
}

/// [`resize_with_pad`] matching a chosen Pillow version.
pub fn resize_with_pad_with(
    src: &RgbImage,
    target_w: usize,
    target_h: usize,
    pil: PilVersion,
) -> Result<RgbImage> {
    if src.width == target_w && src.height == target_h {
        return Ok(src.clone()); // reference returns the input untouched
    }
    // Same float64 expressions as the Python, including int() truncation.
    let ratio = f64::max(
        src.width as f64 / target_w as f64,
        src.height as f64 / target_h as f64,
    );
    let rh = (src.height as f64 / ratio) as usize;
    let rw = (src.width as f64 / ratio) as usize;
    if rh == 0 || rw == 0 || src.width == 0 || src.height == 0 {
        return Err(PreprocessError::DegenerateResize {
            width: src.width,
            height: src.height,
            target_width: target_w,
            target_height: target_h,
        });
    }
    let resized = pil_resize_bilinear_with(src, rw, rh, pil);
    let pad_h = ((target_h as f64 - rh as f64) / 2.0).max(0.0) as usize;
    let pad_w = ((target_w as f64 - rw as f64) / 2.0).max(0.0) as usize;
    let mut out = vec![0u8; target_w * target_h * 3];
    for y in 0..rh.min(target_h - pad_h) {
        let n = rw.min(target_w - pad_w) * 3;
        let dst = ((y + pad_h) * target_w + pad_w) * 3;
        out[dst..dst + n].copy_from_slice(&resized.data[y * rw * 3..y * rw * 3 + n]);
    }
    Ok(RgbImage {
        width: target_w,
        height: target_h,
        data: out,
    })
}

/// uint8 HWC -> f32 C×H×W in [-1, 1] as `x / 255 * 2 - 1` (openpi and lerobot agree).
pub fn to_model_image(img: &RgbImage) -> Vec<f32> {
    let plane = img.width * img.height;
    let mut out = vec![0f32; plane * 3];
    for i in 0..plane {
        for c in 0..3 {
            out[c * plane + i] = img.data[i * 3 + c] as f32 / 255.0 * 2.0 - 1.0;
        }
    }
    out
}

/// One camera slot as the model consumes it.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelImage {
    /// 3×resolution×resolution f32 in [-1, 1].
    pub pixels: Vec<f32>,
    /// false for a missing camera: the model must not attend to it.
    pub mask: bool,
}

/// How a frame of another size reaches the checkpoint's resolution: as the producer that
/// trained it resizes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ResizeMethod {
    /// openpi: `openpi_client.image_tools.resize_with_pad` (PIL bilinear, uint8).
    #[default]
    OpenpiClient,
    /// lerobot: `resize_with_pad_torch` inside the model (float bilinear, no antialias).
    LerobotTorch,
}

/// Resizes every camera to the checkpoint's square resolution.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ImagePreprocessor {
    pub resolution: usize,
    pub method: ResizeMethod,
}

impl ImagePreprocessor {
    pub fn new(resolution: usize) -> Self {
        Self::with_method(resolution, ResizeMethod::default())
    }

    pub fn with_method(resolution: usize, method: ResizeMethod) -> Self {
        Self { resolution, method }
    }

    /// Resize with padding (see [`ResizeMethod`]) + scale to [-1, 1], C×H×W.
    pub fn process(&self, img: &RgbImage) -> Result<ModelImage> {
        let s = self.resolution;
        match self.method {
            ResizeMethod::OpenpiClient => Ok(ModelImage {
                pixels: to_model_image(&resize_with_pad(img, s, s)?),
                mask: true,
            }),
            ResizeMethod::LerobotTorch => torch_resize_with_pad(img, s, s),
        }
    }

    /// A camera the robot doesn't have: all -1 (black after scaling) and masked
    /// off, as lerobot's pi0.5 does for absent/empty cameras.
    pub fn missing(&self) -> ModelImage {
        ModelImage {
            pixels: vec![-1.0; 3 * self.resolution * self.resolution],
            mask: false,
        }
    }

    pub fn process_optional(&self, img: Option<&RgbImage>) -> Result<ModelImage> {
        match img {
            Some(img) => self.process(img),
            None => Ok(self.missing()),
        }
    }
}
