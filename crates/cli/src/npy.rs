//! Just enough of the `.npy` format for attention matrices and noise: little-endian f32 or
//! f64, C order, any rank.

use std::path::Path;
use vla_text::escape_controls;

use anyhow::{bail, Context, Result};

pub struct NpyArray {
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

pub fn read(path: &Path) -> Result<NpyArray> {
    let bytes = std::fs::read(path).with_context(|| format!("{}: cannot read", path.display()))?;
    parse(&bytes).with_context(|| format!("{}: not a readable .npy array", path.display()))
}

fn parse(bytes: &[u8]) -> Result<NpyArray> {
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        bail!("missing the \\x93NUMPY magic");
    }
    let (header_len, header_start) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 if bytes.len() >= 12 => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
        v => bail!("unsupported .npy version {v}"),
    };
    let header = bytes
        .get(header_start..header_start + header_len)
        .context("header runs past the end of the file")?;
    let header = std::str::from_utf8(header).context("header is not text")?;
    let field = |name: &str| -> Result<&str> {
        let key = format!("'{name}':");
        let at = header
            .find(&key)
            .with_context(|| format!("header has no `{name}`"))?;
        Ok(header[at + key.len()..].trim_start())
    };
    let descr = field("descr")?;
    let width: usize = if descr.starts_with("'<f4'") {
        4
    } else if descr.starts_with("'<f8'") {
        8
    } else {
        bail!(
            "dtype {} is not little-endian float32 or float64",
            escape_controls(descr.split([',', '}']).next().unwrap_or(descr).trim())
        );
    };
    if field("fortran_order")?.starts_with("True") {
        bail!("Fortran-ordered arrays are not supported; save with np.ascontiguousarray");
    }
    let shape_text = field("shape")?
        .strip_prefix('(')
        .context("malformed shape: not a tuple")?;
    let close = shape_text.find(')').context("malformed shape")?;
    let shape = shape_text[..close]
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse::<usize>().context("malformed shape"))
        .collect::<Result<Vec<_>>>()?;
    // Checked: a wrapped product would let a tiny file claim a huge shape.
    let needed = shape
        .iter()
        .try_fold(width, |n, &d| n.checked_mul(d))
        .with_context(|| format!("shape {shape:?} is too large for any file"))?;
    let body = &bytes[header_start + header_len..];
    if body.len() != needed {
        bail!(
            "holds {} bytes of data, shape {shape:?} needs {needed}",
            body.len(),
        );
    }
    let data = if width == 4 {
        body.chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect()
    } else {
        body.chunks_exact(8)
            .map(|b| f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]) as f32)
            .collect()
    };
    Ok(NpyArray { shape, data })
}
