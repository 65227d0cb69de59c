//! A global allocator that counts allocations, for the allocation tests of the
//! workspace. Include it with `#[path]` and install it with `#[global_allocator]` in a
//! test binary of its own.
//!
//! Only the allocations of the threads that do the planning are counted: the test's
//! own thread and the workers of the pool from [`counted_pool`]. The test harness
//! allocates on threads of its own at times of its choosing (its timers and output
//! capture), which made a process-wide count flaky.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

/// Forwards to the system allocator and counts the allocations of counted threads.
pub struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    // Const-initialised without a destructor: reading it never allocates, so the
    // allocator itself may.
    static COUNTED: Cell<bool> = const { Cell::new(false) };
}

/// Counts the allocations of the calling thread from now on.
pub fn count_this_thread() {
    COUNTED.with(|c| c.set(true));
}

/// A pool of `threads` workers whose allocations are counted, started and idle.
pub fn counted_pool(threads: usize) -> rayon::ThreadPool {
    count_this_thread();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .start_handler(|_| count_this_thread())
        .build()
        .expect("thread pool");
    // Every worker has started (and run its start handler) once each has run a job.
    pool.broadcast(|_| ());
    pool
}

/// Allocations so far on counted threads.
pub fn allocations() -> usize {
    ALLOCATIONS.load(Ordering::SeqCst)
}

// SAFETY: forwards to the system allocator and only counts.
#[allow(unsafe_code)]
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        // `try_with`: false while the thread's locals are being torn down.
        if COUNTED.try_with(Cell::get).unwrap_or(false) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
}
