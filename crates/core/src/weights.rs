//! A checkpoint directory: `config.json` plus `model.safetensors`, or shards listed in
//! `model.safetensors.index.json`. Files are memory-mapped; tensors are checked for name,
//! shape and dtype as the model asks for them, and every failure names the file and tensor.
//!
//! [`Weights`] is the tensor files alone, for any model family ([`NameScheme`] says how its
//! names look); each family pairs them with its own config.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use candle_core::{DType, Device, Shape, Tensor};
use candle_nn::var_builder::{SimpleBackend, VarBuilder};
use memmap2::Mmap;
use rayon::prelude::*;
use safetensors::{Dtype, SafeTensors};

use crate::error::CheckpointError;

/// Where a tensor lives inside one of the mapped files.
#[derive(Debug, Clone)]
struct TensorEntry {
    file: usize,
    dtype: Dtype,
    shape: Vec<usize>,
    range: std::ops::Range<usize>,
}

#[derive(Debug)]
struct MappedFile {
    path: PathBuf,
    mmap: Mmap,
}

/// How one model family's tensor names look in the files: the model asks for names that start
/// with `root`, and a producer may have put one of `prefixes` in front of all of them.
#[derive(Debug, Clone, Copy)]
pub struct NameScheme {
    /// The family's name, for the error when no tensor matches.
    pub model: &'static str,
    pub root: &'static str,
    /// Tried in order; the first with a tensor named `prefix + root…` is used.
    pub prefixes: &'static [&'static str],
}

/// The tensor files of a checkpoint directory, memory-mapped, with the name prefix found.
#[derive(Debug)]
pub struct Weights {
    files: Vec<MappedFile>,
    tensors: HashMap<String, TensorEntry>,
    /// Prefix to put in front of the engine's names to find them in the files.
    name_prefix: &'static str,
    /// The file to blame for a missing tensor: the single weights file or the shard index.
    weights_path: PathBuf,
}

/// A missing directory, as the error every loader reports.
pub fn require_dir(dir: &Path) -> Result<(), CheckpointError> {
    if dir.is_dir() {
        return Ok(());
    }
    Err(CheckpointError::Io {
        path: dir.to_path_buf(),
        source: std::io::Error::new(
            std::io::ErrorKind::NotFound,
            "checkpoint directory not found",
        ),
    })
}

impl Weights {
    /// Maps `dir`'s `model.safetensors` or the shards its index lists; fails unless some
    /// tensor's name fits `scheme`.
    pub fn open(dir: &Path, scheme: &NameScheme) -> Result<Self, CheckpointError> {
        let (weights_path, shard_paths) = weight_files(dir)?;
        let mut files = Vec::with_capacity(shard_paths.len());
        let mut tensors = HashMap::new();
        for path in shard_paths {
            let index = files.len();
            let file = map_file(&path)?;
            let st = SafeTensors::deserialize(&file.mmap).map_err(|e| {
                CheckpointError::NotSafetensors {
                    path: path.clone(),
                    reason: e.to_string(),
                }
            })?;
            let base = file.mmap.as_ptr() as usize;
            for (name, view) in st.tensors() {
                let start = view.data().as_ptr() as usize - base;
                tensors.insert(
                    name,
                    TensorEntry {
                        file: index,
                        dtype: view.dtype(),
                        shape: view.shape().to_vec(),
                        range: start..start + view.data().len(),
                    },
                );
            }
            files.push(file);
        }
        let found = scheme.prefixes.iter().find(|prefix| {
            let start = format!("{prefix}{}", scheme.root);
            tensors.keys().any(|k| k.starts_with(&start))
        });
        let Some(&name_prefix) = found else {
            let expected = scheme
                .prefixes
                .iter()
                .map(|prefix| format!("`{prefix}{}`", scheme.root))
                .collect::<Vec<_>>()
                .join(" or ");
            return Err(CheckpointError::NotTheModel {
                path: weights_path,
                model: scheme.model,
                expected,
            });
        };
        Ok(Self {
            files,
            tensors,
            name_prefix,
            weights_path,
        })
    }

    /// Whether the files hold the engine's tensor `name` (the prefix found is added).
    pub fn contains(&self, name: &str) -> bool {
        self.tensors
            .contains_key(&format!("{}{name}", self.name_prefix))
    }

    /// Total bytes of the tensor data in the mapped files.
    pub fn weight_bytes(&self) -> usize {
        self.tensors.values().map(|t| t.range.len()).sum()
    }

    /// The file to blame for a missing tensor: the single weights file or the shard index.
    pub fn weights_path(&self) -> &Path {
        &self.weights_path
    }

    /// The prefix found in front of the model's names (`""` when there is none).
    pub fn name_prefix(&self) -> &'static str {
        self.name_prefix
    }

    /// A `VarBuilder` over the files that converts tensors to `dtype` on `device`.
    /// Errors raised through it are kept, typed, in the returned [`LoadErrors`].
    pub fn var_builder(
        self: &Arc<Self>,
        dtype: DType,
        device: &Device,
    ) -> (VarBuilder<'static>, LoadErrors) {
        let errors = LoadErrors::default();
        let backend = Backend {
            weights: Arc::clone(self),
            errors: errors.clone(),
        };
        (
            VarBuilder::from_backend(Box::new(backend), dtype, device.clone()),
            errors,
        )
    }

    fn load(
        &self,
        name: &str,
        expected: &Shape,
        dtype: DType,
        device: &Device,
    ) -> Result<Tensor, CheckpointError> {
        let full = format!("{}{}", self.name_prefix, name);
        let entry = self
            .tensors
            .get(&full)
            .ok_or_else(|| CheckpointError::MissingTensor {
                path: self.weights_path.clone(),
                tensor: full.clone(),
            })?;
        let file = &self.files[entry.file];
        let source_dtype = match entry.dtype {
            Dtype::F32 => DType::F32,
            Dtype::BF16 => DType::BF16,
            Dtype::F16 => DType::F16,
            other => {
                return Err(CheckpointError::WrongDtype {
                    path: file.path.clone(),
                    tensor: full,
                    dtype: format!("{other:?}"),
                })
            }
        };
        if entry.shape != expected.dims() {
            return Err(CheckpointError::WrongShape {
                path: file.path.clone(),
                tensor: full,
                expected: expected.dims().to_vec(),
                actual: entry.shape.clone(),
            });
        }
        let bytes = &file.mmap[entry.range.clone()];
        let tensor =
            tensor_from_bytes(bytes, source_dtype, dtype, &entry.shape, device).map_err(|e| {
                CheckpointError::NotSafetensors {
                    path: file.path.clone(),
                    reason: format!("tensor `{full}`: {e}"),
                }
            })?;
        // The tensor owns a copy now: drop the range's pages from this mapping so the copy and
        // the mapped file are not both resident (a later read of the range refaults them).
        // SAFETY: the map is a shared, read-only file mapping: MADV_DONTNEED discards no data.
        #[cfg(unix)]
        let _ = unsafe {
            file.mmap.unchecked_advise_range(
                memmap2::UncheckedAdvice::DontNeed,
                entry.range.start,
                entry.range.len(),
            )
        };
        Ok(tensor)
    }
}

/// The tensor stored as `bytes` (little-endian `source` elements), as `target` on `device`.
///
/// On the CPU the copy out of the mapping, and the bf16 → f32 widening the f32 mode needs,
/// run on every core straight into the tensor's buffer (candle's `from_raw_buffer` +
/// `to_dtype` makes an extra copy and converts on one thread: most of an f32 load).
fn tensor_from_bytes(
    bytes: &[u8],
    source: DType,
    target: DType,
    shape: &[usize],
    device: &Device,
) -> candle_core::Result<Tensor> {
    if device.is_cpu() {
        match (source, target) {
            (DType::BF16, DType::F32) => {
                let values = convert(bytes, |b: [u8; 2]| {
                    f32::from_bits((u16::from_le_bytes(b) as u32) << 16)
                });
                return Tensor::from_vec(values, shape, device);
            }
            (DType::BF16, DType::BF16) => {
                let values = convert(bytes, |b: [u8; 2]| {
                    half::bf16::from_bits(u16::from_le_bytes(b))
                });
                return Tensor::from_vec(values, shape, device);
            }
            (DType::F32, DType::F32) => {
                let values = convert(bytes, f32::from_le_bytes);
                return Tensor::from_vec(values, shape, device);
            }
            _ => {}
        }
    }
    Tensor::from_raw_buffer(bytes, source, shape, device)?.to_dtype(target)
}

/// Decodes consecutive `N`-byte elements of `bytes` in parallel chunks.
fn convert<T: Send, const N: usize>(bytes: &[u8], decode: impl Fn([u8; N]) -> T + Sync) -> Vec<T> {
    const CHUNK: usize = 1 << 16;
    let len = bytes.len() / N;
    let mut out: Vec<T> = Vec::with_capacity(len);
    vla_backbone::advise_huge_pages(out.as_ptr() as *const u8, len * std::mem::size_of::<T>());
    out.spare_capacity_mut()[..len]
        .par_chunks_mut(CHUNK)
        .zip(bytes.par_chunks(CHUNK * N))
        .for_each(|(dst, src)| {
            for (d, s) in dst.iter_mut().zip(src.chunks_exact(N)) {
                d.write(decode(s.try_into().expect("chunks_exact yields N bytes")));
            }
        });
    // SAFETY: the loop above wrote every one of the first `len` elements (the chunks of dst and
    // src pair up one to one: CHUNK elements ↔ CHUNK·N bytes).
    unsafe { out.set_len(len) };
    out
}

fn map_file(path: &Path) -> Result<MappedFile, CheckpointError> {
    let io = |source| CheckpointError::Io {
        path: path.to_path_buf(),
        source,
    };
    let file = std::fs::File::open(path).map_err(io)?;
    // SAFETY: the map is read-only and the engine never writes checkpoint files; a file
    // truncated underneath a running process is the same hazard every mmap-based loader has.
    let mmap = unsafe { Mmap::map(&file) }.map_err(io)?;
    Ok(MappedFile {
        path: path.to_path_buf(),
        mmap,
    })
}

/// The file that names the weights (for errors) and the files that hold them.
fn weight_files(dir: &Path) -> Result<(PathBuf, Vec<PathBuf>), CheckpointError> {
    let single = dir.join("model.safetensors");
    if single.is_file() {
        return Ok((single.clone(), vec![single]));
    }
    let index = dir.join("model.safetensors.index.json");
    if !index.is_file() {
        if dir.join("adapter_config.json").is_file() {
            return Err(CheckpointError::PeftAdapter {
                dir: dir.to_path_buf(),
            });
        }
        return Err(CheckpointError::NoWeights {
            dir: dir.to_path_buf(),
        });
    }
    let bad = |reason: String| CheckpointError::BadConfig {
        path: index.clone(),
        reason,
    };
    let text = std::fs::read_to_string(&index).map_err(|source| CheckpointError::Io {
        path: index.clone(),
        source,
    })?;
    let json: serde_json::Value = serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
    let map = json
        .get("weight_map")
        .and_then(|m| m.as_object())
        .ok_or_else(|| bad("no `weight_map` object".into()))?;
    let mut shards: Vec<PathBuf> = Vec::new();
    for (tensor, file) in map {
        let file = file.as_str().ok_or_else(|| {
            bad(format!(
                "weight_map entry `{}` is not a file name",
                tensor.escape_debug()
            ))
        })?;
        if !is_plain_file_name(file) {
            return Err(bad(format!(
                "weight_map entry `{}` must name a shard file in the checkpoint directory, got `{}`",
                tensor.escape_debug(),
                file.escape_debug()
            )));
        }
        let path = dir.join(file);
        if !shards.contains(&path) {
            shards.push(path);
        }
    }
    shards.sort();
    Ok((index, shards))
}

/// A shard named by the index must be a file beside it: not empty, `.`, `..`, absolute or
/// with a separator (which would read the directory itself or a file outside the checkpoint).
fn is_plain_file_name(name: &str) -> bool {
    !name.contains(['/', '\\'])
        && matches!(
            Path::new(name).components().collect::<Vec<_>>()[..],
            [std::path::Component::Normal(_)]
        )
}

/// The first checkpoint error raised while building the model, kept typed: candle's
/// `VarBuilder` only carries its own error type through the constructors.
#[derive(Debug, Clone, Default)]
pub struct LoadErrors(Arc<Mutex<Option<CheckpointError>>>);

impl LoadErrors {
    fn record(&self, error: CheckpointError) -> candle_core::Error {
        let message = error.to_string();
        if let Ok(mut slot) = self.0.lock() {
            slot.get_or_insert(error);
        }
        candle_core::Error::Msg(message)
    }

    pub fn take(&self) -> Option<CheckpointError> {
        self.0.lock().ok().and_then(|mut slot| slot.take())
    }
}

struct Backend {
    weights: Arc<Weights>,
    errors: LoadErrors,
}

impl SimpleBackend for Backend {
    fn get(
        &self,
        s: Shape,
        name: &str,
        _: candle_nn::Init,
        dtype: DType,
        dev: &Device,
    ) -> candle_core::Result<Tensor> {
        self.weights
            .load(name, &s, dtype, dev)
            .map_err(|e| self.errors.record(e))
    }

    fn get_unchecked(&self, name: &str, dtype: DType, dev: &Device) -> candle_core::Result<Tensor> {
        let full = format!("{}{}", self.weights.name_prefix, name);
        let shape = match self.weights.tensors.get(&full) {
            Some(entry) => Shape::from_dims(&entry.shape),
            None => {
                return Err(self.errors.record(CheckpointError::MissingTensor {
                    path: self.weights.weights_path.clone(),
                    tensor: full,
                }))
            }
        };
        self.get(shape, name, candle_nn::Init::Const(0.), dtype, dev)
    }

    fn contains_tensor(&self, name: &str) -> bool {
        self.weights.contains(name)
    }
}
