//! Counting global allocator, to prove the control tick allocates nothing of its own.
//!
//! A binary (the CLI for `bench`, a test) installs it with
//! `#[global_allocator] static A: armpilot::alloc_probe::CountingAlloc = CountingAlloc;`.
//! Allocations made while [`in_tract`] is running (tract's per-op outputs, which no tract
//! API avoids) and inside [`in_device`] (a device's own work) are counted apart from ours,
//! so a test can demand zero of ours per tick.
//!
//! The markers cost two thread-local counter updates and count nothing unless a binary
//! installs [`CountingAlloc`]: the tests do; `armpilot` does only with the cargo feature
//! `alloc-count` (on by default, off in the robot's build, whose allocator is the system's).

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

/// The system allocator, counting every allocation into this thread's [`AllocCounts`].
pub struct CountingAlloc;

thread_local! {
    static IN_TRACT: Cell<u32> = const { Cell::new(0) };
    static OURS: Cell<u64> = const { Cell::new(0) };
    static TRACT: Cell<u64> = const { Cell::new(0) };
    static TRACT_BYTES: Cell<u64> = const { Cell::new(0) };
    static IN_DEVICE: Cell<u32> = const { Cell::new(0) };
    static DEVICE: Cell<u64> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        record(layout.size());
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        record(layout.size());
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        record(new_size);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

fn record(size: usize) {
    // `try_with`: thread-locals may be gone while a thread exits.
    let bump = |c: &Cell<u64>, n: u64| c.set(c.get() + n);
    if IN_TRACT.try_with(|c| c.get()).unwrap_or(0) > 0 {
        let _ = TRACT.try_with(|c| bump(c, 1));
        let _ = TRACT_BYTES.try_with(|c| bump(c, size as u64));
    } else if IN_DEVICE.try_with(|c| c.get()).unwrap_or(0) > 0 {
        let _ = DEVICE.try_with(|c| bump(c, 1));
    } else {
        let _ = OURS.try_with(|c| bump(c, 1));
    }
}

/// Run `f` (a call into tract) with its allocations counted as tract's.
#[inline]
pub fn in_tract<R>(f: impl FnOnce() -> R) -> R {
    IN_TRACT.with(|c| c.set(c.get() + 1));
    let r = f();
    IN_TRACT.with(|c| c.set(c.get() - 1));
    r
}

/// Run `f` (a device call: a camera's `latest`, a serial write) with its allocations
/// counted as the device's (e.g. the MJPEG decoder's, or the simulated camera's renderer).
#[inline]
pub fn in_device<R>(f: impl FnOnce() -> R) -> R {
    IN_DEVICE.with(|c| c.set(c.get() + 1));
    let r = f();
    IN_DEVICE.with(|c| c.set(c.get() - 1));
    r
}

/// This thread's counts so far (only meaningful where `CountingAlloc` is the global
/// allocator). Per thread, so capture threads and the test harness do not blur the
/// control loop's figures.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct AllocCounts {
    /// Allocations outside tract and the devices: the ones a tick must not make.
    pub ours: u64,
    /// Allocations inside tract's runs.
    pub tract: u64,
    /// Bytes of those.
    pub tract_bytes: u64,
    /// Allocations inside device calls.
    pub device: u64,
}

impl AllocCounts {
    /// This thread's counts now.
    pub fn now() -> Self {
        AllocCounts {
            ours: OURS.with(Cell::get),
            tract: TRACT.with(Cell::get),
            tract_bytes: TRACT_BYTES.with(Cell::get),
            device: DEVICE.with(Cell::get),
        }
    }
    /// The counts between `earlier` and `self`.
    pub fn since(self, earlier: AllocCounts) -> AllocCounts {
        AllocCounts {
            ours: self.ours - earlier.ours,
            tract: self.tract - earlier.tract,
            tract_bytes: self.tract_bytes - earlier.tract_bytes,
            device: self.device - earlier.device,
        }
    }
}
