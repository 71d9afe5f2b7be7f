//! Writing results: files appear whole or not at all, and tables read at a glance.

use std::path::Path;

use anyhow::{Context, Result};

/// Writes `bytes` to a sibling temporary file and renames it into place, so an interrupted
/// run never leaves a truncated output behind.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> Result<()> {
    let file_name = path
        .file_name()
        .with_context(|| format!("{}: not a file path", path.display()))?;
    let tmp = path.with_file_name(format!(".{}.partial", file_name.to_string_lossy()));
    std::fs::write(&tmp, bytes).with_context(|| format!("{}: cannot write", path.display()))?;
    std::fs::rename(&tmp, path).with_context(|| {
        let _ = std::fs::remove_file(&tmp);
        format!(
            "{}: cannot move the finished file into place",
            path.display()
        )
    })
}

/// f32 tensors as a safetensors file, written atomically.
/// The tensor `vla infer --dump-attention` writes: (steps, layers, heads, chunk, keys).
pub const DUMP_TENSOR: &str = "attention";
/// Its metadata entry: the denoising steps it holds, in order, as a JSON list.
pub const CAPTURED_STEPS_KEY: &str = "captured_steps";

/// Writes f32 tensors (name, shape, values) and string metadata as one safetensors file.
pub fn write_safetensors(
    path: &Path,
    tensors: &[(&str, Vec<usize>, &[f32])],
    metadata: Option<std::collections::HashMap<String, String>>,
) -> Result<()> {
    let bytes: Vec<Vec<u8>> = tensors
        .iter()
        .map(|(_, _, v)| v.iter().flat_map(|x| x.to_le_bytes()).collect())
        .collect();
    let views = tensors
        .iter()
        .zip(&bytes)
        .map(|((name, shape, _), data)| {
            safetensors::tensor::TensorView::new(safetensors::Dtype::F32, shape.clone(), data)
                .map(|view| (name.to_string(), view))
                .context("tensor shape does not match its data")
        })
        .collect::<Result<Vec<_>>>()?;
    let serialized =
        safetensors::serialize(views, metadata).context("cannot serialise safetensors")?;
    write_atomically(path, &serialized)
}

/// The chunk as a table: one row per step, marking the executed prefix.
pub fn chunk_table(actions: &[f32], action_dim: usize, horizon: usize) -> String {
    let mut out = String::new();
    out.push_str("  step │");
    for d in 0..action_dim {
        out.push_str(&format!(" {:>8}", format!("a{d}")));
    }
    out.push('\n');
    out.push_str(&format!("───────┼{}\n", "─".repeat(9 * action_dim)));
    for (i, row) in actions.chunks_exact(action_dim.max(1)).enumerate() {
        let mark = if i < horizon { '▶' } else { ' ' };
        out.push_str(&format!("{mark} {i:>4} │"));
        for v in row {
            out.push_str(&format!(" {v:>8.4}"));
        }
        out.push('\n');
        if i + 1 == horizon {
            out.push_str(&format!(
                "───────┼{} execution horizon = {horizon}\n",
                "─".repeat(9 * action_dim)
            ));
        }
    }
    out
}

/// Rows of `values` (row-major, `cols` wide) as nested JSON arrays.
pub fn json_rows(values: &[f32], cols: usize) -> serde_json::Value {
    serde_json::Value::Array(
        values
            .chunks_exact(cols.max(1))
            .map(|row| serde_json::json!(row))
            .collect(),
    )
}
