//! Keeping the engine's large transient buffers in the process between uses.
//!
//! A prefix pass allocates and frees tens of buffers of 10–40 MB per layer. glibc hands
//! blocks above its mmap threshold (at most 32 MB by default, dynamically adjusted) back to
//! the kernel on free, so the next allocation page-faults and the kernel zero-fills every
//! page again: measured on the full-size bf16 chunk, a fifth of the time went to
//! `clear_page`. Raising the thresholds makes freed blocks reusable; the price is that the
//! process keeps its peak heap resident.

/// Raises glibc's mmap threshold to 1 GiB and its trim threshold to 2 GiB for this process. Call it
/// once at start-up, before loading a model (`vla` does; an embedding controller may, or
/// may choose its own allocator). Returns whether the allocator accepted both settings;
/// on other platforms and allocators it does nothing and returns `false`.
pub fn retain_freed_buffers() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        const MMAP_THRESHOLD: libc::c_int = 1 << 30;
        const TRIM_THRESHOLD: libc::c_int = i32::MAX;
        // SAFETY: mallopt only changes allocator parameters; it is safe to call at any time.
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD) == 1
                && libc::mallopt(libc::M_TRIM_THRESHOLD, TRIM_THRESHOLD) == 1
        }
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        false
    }
}
