//! The `equirl` binary: everything lives in [`equirl_cli::run`] so tests share the real entry point.

fn main() {
    keep_freed_memory();
    std::process::exit(equirl_cli::main_impl());
}

/// Keeps freed memory in the process for the next allocation, where glibc
/// would hand it back to the kernel.
///
/// Every training step allocates and frees the same tensors, up to ~75 MB
/// each at the paper preset (the 64 × 64 layer's im2col columns). glibc
/// serves blocks above its mmap threshold (128 KiB, rising to at most
/// 32 MiB) with a fresh `mmap`, unmaps them on free, and trims the heap's
/// free top: each step then faults its buffers in again page by page, and
/// each unmap stops the other threads to flush their
/// TLBs. With both thresholds out of reach the heap is reused: the paper
/// encoder's train step runs ~1.3× faster (docs/performance.md). The process
/// keeps its peak footprint (paper IQL: 1.3 GB instead of 0.95) rather than
/// returning it between steps. Float results are the same bit for bit.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
fn keep_freed_memory() {
    const GLIBC_MMAP_THRESHOLD_MAX: libc::c_int = 32 << 20;
    // SAFETY: mallopt only sets the allocator's parameters; nothing else runs yet.
    unsafe {
        // A glibc that caps the threshold refuses a larger one: take its cap.
        if libc::mallopt(libc::M_MMAP_THRESHOLD, libc::c_int::MAX) == 0 {
            libc::mallopt(libc::M_MMAP_THRESHOLD, GLIBC_MMAP_THRESHOLD_MAX);
        }
        libc::mallopt(libc::M_TRIM_THRESHOLD, libc::c_int::MAX);
    }
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
fn keep_freed_memory() {}
