//! Keeping the engine's large transient buffers in the process between uses.
//!
//! A prefix pass allocates and frees tens of buffers of 10–40 MB per layer. glibc hands
//! blocks above its mmap threshold (at most 32 MB by default, dynamically adjusted) back to
//! the kernel on free, so the next allocation page-faults and the kernel zero-fills every
//! page again (`clear_page`; docs/speed.md says how much of the chunk that was).
//! Raising the thresholds makes freed blocks reusable; the price is that the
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

/// Asks Linux to back `len` bytes at `ptr` with transparent huge pages where the system
/// allows it on request (`madvise` mode): a model's weights then take 512× fewer page faults
/// to fill and far fewer TLB entries to stream. A hint only: failure changes nothing.
pub fn advise_huge_pages(ptr: *const u8, len: usize) {
    #[cfg(target_os = "linux")]
    {
        const HUGE: usize = 2 << 20;
        let start = (ptr as usize).div_ceil(HUGE) * HUGE;
        let end = (ptr as usize + len) / HUGE * HUGE;
        if end > start {
            // SAFETY: MADV_HUGEPAGE changes how the kernel backs these (whole, owned-by-the-
            // caller) pages, never their contents.
            unsafe { libc::madvise(start as *mut libc::c_void, end - start, libc::MADV_HUGEPAGE) };
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = (ptr, len);
}
