//! Borrowing the values of CPU tensors in place, for the hand-written kernels.

use candle_core::{bail, CpuStorage, Layout, Result, Storage, StorageRef};

/// The values of a contiguous f32 CPU tensor, borrowed from its storage guard
/// (`tensor.storage_and_layout()`); an error naming `what` for any other tensor.
pub(crate) fn f32_values<'a>(
    guard: &'a (StorageRef<'_>, &Layout),
    what: &str,
) -> Result<&'a [f32]> {
    let (storage, layout) = guard;
    match (&**storage, layout.contiguous_offsets()) {
        (Storage::Cpu(CpuStorage::F32(all)), Some((start, end))) => Ok(&all[start..end]),
        _ => bail!("{what} are not a contiguous f32 CPU tensor"),
    }
}
