//! Which allocator serves a block, and how glibc treats the large ones it keeps.
//!
//! Two workloads share the process and want different allocators:
//!
//! - A training step allocates and frees the same activation-sized buffers (up to about
//!   100 MB for the `paper` preset) again and again, on the trainer's threads. glibc, told to
//!   keep freed memory ([`keep_freed_memory`]), serves them fastest: `bench train --preset
//!   paper` ran at 35 samples/s with glibc and 28–30 with mimalloc for every block.
//! - Shard intake allocates a shard's buffers on the async runtime thread that decoded it
//!   and frees them, when the replay evicts the shard, on whichever runtime thread inserts
//!   then. In glibc that free takes the lock of the other thread's heap: 82% of the
//!   learner's context switches under load waited there. mimalloc frees a block from a
//!   foreign thread with one atomic push, and intake with it reached 0.87–0.90 of a bare
//!   tonic stream against about 0.81 with glibc.
//!
//! So [`RoutedAllocator`] gives blocks of [`ROUTED_MIN_BYTES`] or more that the async
//! runtime's worker threads allocate to mimalloc, and everything else to glibc. A block is
//! freed by whichever allocator owns it, whatever thread frees it: mimalloc's page map
//! answers that in a few loads, and only for blocks at least [`ROUTED_MIN_BYTES`] long,
//! since no smaller block is ever mimalloc's. Intake with this routing: a median 0.87 of
//! the bare stream in eight runs, against 0.82 with glibc alone, and training as fast as
//! before (`docs/benchmarks.md`).

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::ffi::c_void;

/// Blocks shorter than this always come from glibc, which spares each of their many frees
/// the ownership check. Routing the workers' small blocks too gained nothing measurable
/// (intake 0.88 against 0.87 in five runs each) and slowed a learner's first fill of its
/// replay in all five.
pub const ROUTED_MIN_BYTES: usize = 4096;

thread_local! {
    // A const initialiser and no destructor: reading it never allocates, so the allocator
    // itself may read it, on any thread and at any point of the thread's life.
    static ON_RUNTIME_WORKER: Cell<bool> = const { Cell::new(false) };
}

/// Marks the calling thread as one of the async runtime's workers, whose large blocks
/// mimalloc serves. Called by the runtime each time a worker idles or wakes; the blocking
/// pool and the trainer's threads never call it. A worker that became a blocking thread
/// through `block_in_place` would stay marked, so clippy.toml refuses that call.
pub fn mark_runtime_worker() {
    ON_RUNTIME_WORKER.with(|marked| marked.set(true));
}

fn on_runtime_worker() -> bool {
    ON_RUNTIME_WORKER.with(Cell::get)
}

/// mimalloc for large blocks of the runtime's workers, glibc for the rest.
#[derive(Clone, Copy)]
pub struct RoutedAllocator;

impl RoutedAllocator {
    fn routes_to_mimalloc(size: usize) -> bool {
        size >= ROUTED_MIN_BYTES && on_runtime_worker()
    }

    /// Whether mimalloc owns a block of `size` bytes at `ptr`.
    ///
    /// # Safety
    /// `ptr` must be a live block of this allocator, of that size.
    unsafe fn owned_by_mimalloc(ptr: *mut u8, size: usize) -> bool {
        // SAFETY: mi_is_in_heap_region only looks `ptr` up in mimalloc's page map; it never
        // reads the memory behind a pointer that is not mimalloc's.
        size >= ROUTED_MIN_BYTES && unsafe { libmimalloc_sys::mi_is_in_heap_region(ptr.cast()) }
    }
}

// SAFETY: every block comes from exactly one of two allocators, each of which meets
// GlobalAlloc's contract for the layouts it is given, and every block goes back to the one
// that owns it: a mimalloc block is always at least ROUTED_MIN_BYTES long (alloc routes
// only such sizes to it, realloc moves a block to glibc when it shrinks below), and for
// such blocks the owner is looked up rather than guessed.
unsafe impl GlobalAlloc for RoutedAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if Self::routes_to_mimalloc(layout.size()) {
            // SAFETY: mimalloc accepts any non-zero size with a power-of-two alignment.
            unsafe { libmimalloc_sys::mi_malloc_aligned(layout.size(), layout.align()).cast() }
        } else {
            // SAFETY: the caller's layout is passed on unchanged.
            unsafe { System.alloc(layout) }
        }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        if Self::routes_to_mimalloc(layout.size()) {
            // SAFETY: as in alloc.
            unsafe { libmimalloc_sys::mi_zalloc_aligned(layout.size(), layout.align()).cast() }
        } else {
            // SAFETY: the caller's layout is passed on unchanged.
            unsafe { System.alloc_zeroed(layout) }
        }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: the caller gives a live block of this allocator with its layout.
        if unsafe { Self::owned_by_mimalloc(ptr, layout.size()) } {
            // SAFETY: mimalloc owns the block.
            unsafe { libmimalloc_sys::mi_free(ptr.cast::<c_void>()) }
        } else {
            // SAFETY: glibc owns the block, allocated with this layout.
            unsafe { System.dealloc(ptr, layout) }
        }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        // SAFETY: the caller gives a live block of this allocator with its layout.
        let in_mimalloc = unsafe { Self::owned_by_mimalloc(ptr, layout.size()) };
        let to_mimalloc = if in_mimalloc {
            new_size >= ROUTED_MIN_BYTES
        } else {
            Self::routes_to_mimalloc(new_size)
        };
        match (in_mimalloc, to_mimalloc) {
            // SAFETY: mimalloc owns the block and keeps it at a size it may own.
            (true, true) => unsafe {
                libmimalloc_sys::mi_realloc_aligned(ptr.cast(), new_size, layout.align()).cast()
            },
            // SAFETY: glibc owns the block and keeps it; the caller's arguments pass on.
            (false, false) => unsafe { System.realloc(ptr, layout, new_size) },
            // SAFETY: the block moves to the other allocator: a new block from the one that
            // `to_mimalloc` names, the bytes both hold copied, the old block freed by its
            // owner (and left as it was if no new block could be had).
            _ => unsafe {
                let Ok(new_layout) = Layout::from_size_align(new_size, layout.align()) else {
                    return std::ptr::null_mut();
                };
                let moved = if to_mimalloc {
                    libmimalloc_sys::mi_malloc_aligned(new_size, layout.align()).cast::<u8>()
                } else {
                    System.alloc(new_layout)
                };
                if !moved.is_null() {
                    std::ptr::copy_nonoverlapping(ptr, moved, layout.size().min(new_size));
                    self.dealloc(ptr, layout);
                }
                moved
            },
        }
    }
}

/// Serves every glibc block from the heap and never returns freed memory to the system.
///
/// A training step allocates and frees the same activation-sized buffers again and again.
/// glibc serves blocks that large with fresh mappings and unmaps them on free, so every step
/// paid page faults, page zeroing and TLB shootdowns for memory it had just released: about
/// 8% of a `paper` training step under perf on the 2-core development machine. Keeping freed
/// memory in the heap costs resident memory up to the peak of one step, which the process
/// reaches anyway.
///
/// `M_MMAP_MAX=0` holds only in glibc's main arena: another thread's arena grows in heaps of
/// at most 64 MiB, and glibc maps any larger block afresh whatever the setting. The trainer
/// runs on a thread of its own, so the whole process gets one arena (`M_ARENA_MAX=1`).
/// `bench train --preset paper --on-thread` (7 updates) took 965,000 page faults before and
/// about 260,000 after, as many as on the main thread. Its speed is within this machine's
/// noise either way (docs/benchmarks.md has the runs); `bench ingest` kept its ratio to the
/// bare tonic stream (0.85 and 0.86, against 0.87 and 0.90 before in the same session).
#[cfg(all(target_os = "linux", target_env = "gnu"))]
pub fn keep_freed_memory() {
    // SAFETY: mallopt only sets allocator parameters, and it runs before any other thread
    // exists. A refused setting (return value 0) leaves glibc's defaults, which are correct,
    // only slower.
    unsafe {
        libc::mallopt(libc::M_ARENA_MAX, 1);
        libc::mallopt(libc::M_MMAP_MAX, 0);
        libc::mallopt(libc::M_TRIM_THRESHOLD, i32::MAX);
    }
}

/// Other allocators keep their own policy.
#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
pub fn keep_freed_memory() {}

#[cfg(test)]
mod tests {
    use super::*;

    /// Asks mimalloc's page map itself, whatever the size: `owned_by_mimalloc` answers
    /// "glibc" for small blocks without looking, which would make the checks that small
    /// blocks are glibc's unable to fail.
    fn owner(ptr: *mut u8) -> &'static str {
        // SAFETY: mi_is_in_heap_region only looks the pointer up; the tests pass live blocks.
        if unsafe { libmimalloc_sys::mi_is_in_heap_region(ptr.cast()) } {
            "mimalloc"
        } else {
            "glibc"
        }
    }

    /// Fills a block with a pattern of its own so that a move that loses bytes shows.
    fn fill(ptr: *mut u8, len: usize) {
        for i in 0..len {
            // SAFETY: the block is at least `len` bytes long.
            unsafe { ptr.add(i).write((i % 251) as u8) }
        }
    }

    fn holds_pattern(ptr: *mut u8, len: usize) -> bool {
        // SAFETY: the block is at least `len` bytes long and was filled by `fill`.
        (0..len).all(|i| unsafe { ptr.add(i).read() } == (i % 251) as u8)
    }

    #[test]
    fn the_runtime_marks_its_workers_and_not_its_blocking_pool() {
        let runtime = crate::commands::plumbing::runtime().unwrap();
        let (worker, blocking) = runtime.block_on(async {
            // Idle workers park, and wake (marked) to run what is spawned next.
            tokio::time::sleep(std::time::Duration::from_millis(50)).await;
            let worker = tokio::spawn(async { on_runtime_worker() }).await.unwrap();
            let blocking = tokio::task::spawn_blocking(on_runtime_worker)
                .await
                .unwrap();
            (worker, blocking)
        });
        assert!(worker, "a runtime worker is not marked");
        assert!(!blocking, "a thread of the blocking pool is marked");
        assert!(
            !on_runtime_worker(),
            "the thread that blocks on the runtime is marked"
        );
    }

    #[test]
    fn only_large_blocks_of_runtime_workers_go_to_mimalloc() {
        let a = RoutedAllocator;
        let large = Layout::from_size_align(ROUTED_MIN_BYTES, 64).unwrap();
        let small = Layout::from_size_align(ROUTED_MIN_BYTES - 1, 8).unwrap();
        let outside = std::thread::spawn(move || unsafe {
            let p = a.alloc(large);
            let owner = owner(p);
            a.dealloc(p, large);
            owner
        })
        .join()
        .unwrap();
        assert_eq!(outside, "glibc");

        let (large_owner, small_owner, aligned) = std::thread::spawn(move || unsafe {
            mark_runtime_worker();
            let p = a.alloc(large);
            let q = a.alloc_zeroed(small);
            let zeroed = std::slice::from_raw_parts(q, small.size())
                .iter()
                .all(|b| *b == 0);
            assert!(zeroed);
            let got = (owner(p), owner(q), (p as usize).is_multiple_of(64));
            a.dealloc(p, large);
            a.dealloc(q, small);
            got
        })
        .join()
        .unwrap();
        assert_eq!(
            (large_owner, small_owner, aligned),
            ("mimalloc", "glibc", true)
        );
    }

    #[test]
    fn a_block_is_freed_by_its_owner_on_any_thread() {
        let a = RoutedAllocator;
        let layout = Layout::from_size_align(256 * 1024, 8).unwrap();
        let blocks: Vec<usize> = std::thread::spawn(move || {
            mark_runtime_worker();
            (0..64)
                .map(|_| {
                    let p = unsafe { a.alloc(layout) };
                    fill(p, layout.size());
                    p as usize
                })
                .collect()
        })
        .join()
        .unwrap();
        for p in blocks {
            let p = p as *mut u8;
            assert_eq!(owner(p), "mimalloc");
            assert!(holds_pattern(p, layout.size()));
            unsafe { a.dealloc(p, layout) };
        }
    }

    #[test]
    fn realloc_moves_a_block_across_the_threshold_with_its_bytes() {
        let a = RoutedAllocator;
        std::thread::spawn(move || unsafe {
            mark_runtime_worker();
            // glibc to mimalloc as it grows past the threshold, as a growing buffer does.
            let small = Layout::from_size_align(1000, 16).unwrap();
            let p = a.alloc(small);
            fill(p, small.size());
            assert_eq!(owner(p), "glibc");
            let big = 3 * ROUTED_MIN_BYTES;
            let p = a.realloc(p, small, big);
            assert_eq!(owner(p), "mimalloc");
            assert!(holds_pattern(p, small.size()));
            fill(p, big);
            // Within mimalloc.
            let bigger = 10 * ROUTED_MIN_BYTES;
            let big_layout = Layout::from_size_align(big, 16).unwrap();
            let p = a.realloc(p, big_layout, bigger);
            assert_eq!(owner(p), "mimalloc");
            assert!(holds_pattern(p, big));
            // Back to glibc when it shrinks below, so that a small layout never names a
            // mimalloc block.
            let bigger_layout = Layout::from_size_align(bigger, 16).unwrap();
            let p = a.realloc(p, bigger_layout, 100);
            assert_eq!(owner(p), "glibc");
            assert!(holds_pattern(p, 100));
            a.dealloc(p, Layout::from_size_align(100, 16).unwrap());
        })
        .join()
        .unwrap();
    }

    #[test]
    fn a_mimalloc_block_grown_on_another_thread_stays_in_mimalloc() {
        let a = RoutedAllocator;
        let layout = Layout::from_size_align(2 * ROUTED_MIN_BYTES, 8).unwrap();
        let p = std::thread::spawn(move || unsafe {
            mark_runtime_worker();
            let p = a.alloc(layout);
            fill(p, layout.size());
            p as usize
        })
        .join()
        .unwrap() as *mut u8;
        unsafe {
            let grown = 4 * ROUTED_MIN_BYTES;
            let p = a.realloc(p, layout, grown);
            assert_eq!(owner(p), "mimalloc");
            assert!(holds_pattern(p, layout.size()));
            a.dealloc(p, Layout::from_size_align(grown, 8).unwrap());
        }
    }
}
