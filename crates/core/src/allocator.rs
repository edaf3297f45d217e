//! The process's allocator (glibc's): keeping freed memory for the next tensor, and handing
//! it back after a stage that frees a lot of it.
//!
//! Every candle op allocates its output afresh. By default glibc hands large freed blocks back
//! to the kernel (blocks above a moving mmap threshold, and the heap's free top above the trim
//! threshold), so the next op's output faults its pages in again: about 290,000 page faults
//! and a second of kernel time per Pi3 forward at N = 2 (`/usr/bin/time -v`, 2 threads).
//! With a fixed mmap threshold of 32 MiB (glibc's largest) and a trim threshold of 2 GiB the
//! heap keeps those pages and reuses them; peak RSS is unchanged (3.65 GiB) because the same
//! sizes come back at every layer. Blocks over 32 MiB still come from and go back to the kernel.

/// Set the process's allocator to keep freed memory (see the module docs). Call once at the
/// start of a program that runs the networks; it changes nothing but speed, and is a no-op
/// outside Linux with glibc.
pub fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets two tunables of the allocator; both values are in range.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, i32::MAX);
    }
}

/// Hand memory the allocator keeps but no longer uses back to the kernel. Call after a stage
/// that frees much memory in blocks under the mmap threshold, which the allocator (tuned by
/// [`keep_freed_memory`]) would otherwise keep resident through every later stage: the tiled
/// fusion grid frees its cells and indices in thousands of such blocks. A no-op outside Linux
/// with glibc.
pub fn release_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: malloc_trim only returns free pages of the allocator's own heaps to the kernel.
    unsafe {
        libc::malloc_trim(0);
    }
}
