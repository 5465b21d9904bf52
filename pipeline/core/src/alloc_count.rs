//! A global allocator that counts allocations while asked to, for the tests that prove a hot
//! path allocates nothing. Each test binary installs it for itself:
//! `#[global_allocator] static ALLOC: CountingAllocator = CountingAllocator::new();`.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

/// Forwards to the system allocator; counts allocations and reallocations on every thread
/// while counting is on, and optionally prints the backtrace of the first few.
pub struct CountingAllocator {
    counting: AtomicBool,
    count: AtomicU64,
    trace: AtomicBool,
}

/// Backtraces printed at most, when tracing.
const TRACED: u64 = 40;

thread_local! {
    // Set while this thread prints a backtrace: its own allocations are not counted.
    static IN_TRACE: Cell<bool> = const { Cell::new(false) };
}

impl CountingAllocator {
    /// Not counting, count 0.
    pub const fn new() -> Self {
        Self {
            counting: AtomicBool::new(false),
            count: AtomicU64::new(0),
            trace: AtomicBool::new(false),
        }
    }

    /// Start or stop counting.
    pub fn set_counting(&self, on: bool) {
        self.counting.store(on, Ordering::SeqCst);
    }

    /// Print a backtrace to stderr for each of the first counted allocations (to find them).
    pub fn set_trace(&self, on: bool) {
        self.trace.store(on, Ordering::SeqCst);
    }

    /// Allocations counted so far.
    pub fn count(&self) -> u64 {
        self.count.load(Ordering::SeqCst)
    }

    /// Allocations counted so far, resetting the count to 0.
    pub fn take(&self) -> u64 {
        self.count.swap(0, Ordering::SeqCst)
    }

    fn note(&self) {
        if !self.counting.load(Ordering::Relaxed) || IN_TRACE.with(Cell::get) {
            return;
        }
        let n = self.count.fetch_add(1, Ordering::Relaxed);
        if self.trace.load(Ordering::Relaxed) && n < TRACED {
            IN_TRACE.with(|t| {
                t.set(true);
                eprintln!(
                    "allocation:\n{}",
                    std::backtrace::Backtrace::force_capture()
                );
                t.set(false);
            });
        }
    }
}

impl Default for CountingAllocator {
    fn default() -> Self {
        Self::new()
    }
}

// SAFETY: every call forwards to the system allocator unchanged; counting only touches atomics
// and a thread-local flag.
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        self.note();
        // SAFETY: same contract as ours.
        unsafe { System.alloc(layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        self.note();
        // SAFETY: same contract as ours.
        unsafe { System.alloc_zeroed(layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        self.note();
        // SAFETY: same contract as ours.
        unsafe { System.realloc(ptr, layout, new_size) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as ours.
        unsafe { System.dealloc(ptr, layout) }
    }
}
