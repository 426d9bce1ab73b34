//! How the process's allocator treats large blocks.
//!
//! A training step allocates and frees the same activation-sized buffers (up to about 100 MB
//! for the `paper` preset) again and again. glibc serves blocks that large with fresh
//! mappings and unmaps them on free, so every step paid page faults, page zeroing and TLB
//! shootdowns for memory it had just released: about 8% of a `paper` training step
//! under perf on the 2-core development machine. Keeping freed memory in the heap costs
//! resident memory up to the peak of one step, which the process reaches anyway.

/// Serves every block from the heap and never returns freed memory to the system.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
pub fn keep_freed_memory() {
    // SAFETY: mallopt only sets allocator parameters, and it runs before any other thread
    // exists. A refused setting (return value 0) leaves glibc's defaults, which are correct,
    // only slower.
    unsafe {
        libc::mallopt(libc::M_MMAP_MAX, 0);
        libc::mallopt(libc::M_TRIM_THRESHOLD, i32::MAX);
    }
}

/// Other allocators keep their own policy.
#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
pub fn keep_freed_memory() {}
