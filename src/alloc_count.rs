//! A counting global allocator, for `bge bench --allocs`: the `bge` binary installs
//! [`Counting`] (`#[global_allocator]` in `main.rs`), which forwards to the system
//! allocator and, only while [`start`] has switched it on, counts allocations and bytes.
//! Switched off (always, outside that benchmark) it costs one relaxed atomic load per
//! allocation. Code that links the library without it (the Python module, the tests)
//! reads no counts: [`installed`] says so.
//!
//! Written here rather than taken from a crate: it is one forwarding impl, and the
//! counting-allocator crates count always, which the shipped binary should not pay for.
#![allow(unsafe_code)] // GlobalAlloc is an unsafe trait; every call forwards to `System`.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering::Relaxed};

static ON: AtomicBool = AtomicBool::new(false);
static ALLOCS: AtomicU64 = AtomicU64::new(0);
static BYTES: AtomicU64 = AtomicU64::new(0);

/// The system allocator, counting while switched on.
pub struct Counting;

// SAFETY: every method forwards its arguments unchanged to `System`, which upholds the
// GlobalAlloc contract; the counters are plain atomics.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count(layout.size());
        // SAFETY: the caller's contract is passed on unchanged.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count(layout.size());
        // SAFETY: as above.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count(new_size);
        // SAFETY: as above.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: as above.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[inline]
fn count(bytes: usize) {
    if ON.load(Relaxed) {
        ALLOCS.fetch_add(1, Relaxed);
        BYTES.fetch_add(bytes as u64, Relaxed);
    }
}

/// Allocations (and reallocations) and the bytes they asked for since [`start`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Counts {
    /// Calls to alloc, alloc_zeroed and realloc.
    pub allocs: u64,
    /// Bytes those calls asked for.
    pub bytes: u64,
}

impl std::ops::AddAssign for Counts {
    fn add_assign(&mut self, o: Counts) {
        self.allocs += o.allocs;
        self.bytes += o.bytes;
    }
}

/// Zeroes the counters and starts counting (every thread's allocations).
pub fn start() {
    ALLOCS.store(0, Relaxed);
    BYTES.store(0, Relaxed);
    ON.store(true, Relaxed);
}

/// Stops counting and returns the counts since [`start`].
pub fn stop() -> Counts {
    ON.store(false, Relaxed);
    Counts { allocs: ALLOCS.load(Relaxed), bytes: BYTES.load(Relaxed) }
}

/// Whether [`Counting`] is this process's global allocator (a counted allocation shows up).
pub fn installed() -> bool {
    start();
    let v = std::hint::black_box(vec![0u8; 64]);
    drop(v);
    stop().allocs > 0
}
