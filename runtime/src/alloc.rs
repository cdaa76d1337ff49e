//! The allocator of loop processes: proves, and keeps, the real-time path free of malloc.
//!
//! iceoryx2 0.10 heap-allocates one small block (a 48-byte `Rc`) per loaned sample, freed
//! when the sample is sent, so a loop that publishes would call malloc every release. The
//! flightloop binary therefore installs [`RtAllocator`]: while a process is in its release
//! phase ([`enter_release_phase`]), blocks of up to 64 bytes come from a static, lock-free
//! pool (a Treiber stack with a generation tag against ABA) and never reach malloc; any other
//! allocation still goes to the system allocator but is counted, and the count is in every
//! loop's summary (`heap_allocs_in_releases`). Outside the release phase it is the system
//! allocator.
//!
//! One thing in a release must allocate: connecting to a peer that appeared since the last
//! release (a restarted loop, `flightloop inject`'s control publisher). iceoryx2 maps the
//! peer's memory and builds its connection on the heap inside the next receive or send. The
//! bus therefore connects explicitly, inside [`connecting`], just before every receive and
//! send; what that allocates is counted apart (`heap_allocs_in_reconnects`, with the
//! releases it happened in), and the receive or send that follows finds nothing new to
//! connect. `heap_allocs_in_releases` is then what the loop itself allocated, 0 even under
//! peer churn, and the cost of churn stays visible instead of hiding in it.

use core::alloc::{GlobalAlloc, Layout};
use core::cell::UnsafeCell;
use core::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::alloc::System;

/// Size and alignment of a pool block [bytes].
pub const BLOCK: usize = 64;
/// Number of pool blocks (512 KiB in all).
pub const BLOCKS: usize = 8192;

#[repr(C, align(64))]
struct Block(UnsafeCell<[u8; BLOCK]>);

struct Pool([Block; BLOCKS]);
// SAFETY: blocks are handed to one owner at a time by the lock-free stack below.
unsafe impl Sync for Pool {}

static POOL: Pool = Pool([const { Block(UnsafeCell::new([0; BLOCK])) }; BLOCKS]);
/// Free-list head: (generation << 32) | (index + 1); 0 in the low half = empty.
static HEAD: AtomicU64 = AtomicU64::new(0);
static INIT: AtomicBool = AtomicBool::new(false);
static IN_RELEASES: AtomicBool = AtomicBool::new(false);
static HEAP_ALLOCS: AtomicU64 = AtomicU64::new(0);
static POOL_ALLOCS: AtomicU64 = AtomicU64::new(0);
static IN_CONNECT: AtomicBool = AtomicBool::new(false);
static CONNECT_ALLOCS: AtomicU64 = AtomicU64::new(0);
static CONNECTS: AtomicU64 = AtomicU64::new(0);
/// FLIGHTLOOP_ALLOC_TRACE=1: print a backtrace of the first heap allocation in a release.
static TRACE: AtomicBool = AtomicBool::new(false);

fn block_ptr(i: usize) -> *mut u8 {
    POOL.0[i].0.get() as *mut u8
}

fn pool_index(p: *mut u8) -> Option<usize> {
    let base = block_ptr(0) as usize;
    let a = p as usize;
    if a >= base && a < base + BLOCK * BLOCKS {
        Some((a - base) / BLOCK)
    } else {
        None
    }
}

unsafe fn next_of(i: usize) -> u32 {
    // SAFETY: a free block's first 4 bytes hold the next index; a stale read is caught by
    // the generation tag in the CAS.
    unsafe { core::ptr::read_volatile(block_ptr(i) as *const u32) }
}

fn push(i: usize) {
    let mut h = HEAD.load(Ordering::Acquire);
    loop {
        // SAFETY: block i is owned by the caller until the CAS publishes it.
        unsafe { core::ptr::write_volatile(block_ptr(i) as *mut u32, h as u32) };
        let new = ((h >> 32).wrapping_add(1) << 32) | (i as u64 + 1);
        match HEAD.compare_exchange_weak(h, new, Ordering::AcqRel, Ordering::Acquire) {
            Ok(_) => return,
            Err(cur) => h = cur,
        }
    }
}

fn pop() -> Option<usize> {
    let mut h = HEAD.load(Ordering::Acquire);
    loop {
        let top = h as u32;
        if top == 0 {
            return None;
        }
        let i = (top - 1) as usize;
        // SAFETY: i < BLOCKS by construction.
        let next = unsafe { next_of(i) } as u64;
        let new = ((h >> 32).wrapping_add(1) << 32) | next;
        match HEAD.compare_exchange_weak(h, new, Ordering::AcqRel, Ordering::Acquire) {
            Ok(_) => return Some(i),
            Err(cur) => h = cur,
        }
    }
}

fn init_pool() {
    if !INIT.swap(true, Ordering::AcqRel) {
        for i in (0..BLOCKS).rev() {
            push(i);
        }
    }
}

/// Starts the release phase of this process: from now on small blocks come from the pool and
/// every other allocation is counted. Touches the pool so its pages are resident.
pub fn enter_release_phase() {
    init_pool();
    TRACE.store(
        std::env::var_os("FLIGHTLOOP_ALLOC_TRACE").is_some(),
        Ordering::SeqCst,
    );
    IN_RELEASES.store(true, Ordering::SeqCst);
}

/// Ends the release phase.
pub fn leave_release_phase() {
    IN_RELEASES.store(false, Ordering::SeqCst);
}

/// (allocations that reached the system allocator, allocations served by the pool) during
/// release phases so far. The first is what must stay 0.
pub fn release_phase_counts() -> (u64, u64) {
    (
        HEAP_ALLOCS.load(Ordering::SeqCst),
        POOL_ALLOCS.load(Ordering::SeqCst),
    )
}

std::thread_local! {
    /// Set on helper threads of a loop process (the interval-log writer): their allocations
    /// are not the real-time path's, neither counted nor served by the pool.
    static OFF_RT: core::cell::Cell<bool> = const { core::cell::Cell::new(false) };
}

/// Marks the calling thread as not real-time: the release phase does not apply to it.
pub fn leave_real_time_thread() {
    OFF_RT.with(|f| f.set(true));
}

/// True on the threads the release phase applies to (all but helper threads).
#[inline]
pub fn on_real_time_thread() -> bool {
    !OFF_RT.with(|f| f.get())
}

#[inline]
fn in_releases() -> bool {
    IN_RELEASES.load(Ordering::Relaxed) && on_real_time_thread()
}

/// Runs `f` (a port's connection update) with its allocations counted as reconnect
/// allocations, not release allocations (see the module documentation).
#[inline]
pub fn connecting<R>(f: impl FnOnce() -> R) -> R {
    if !IN_RELEASES.load(Ordering::Relaxed) {
        return f();
    }
    let before = CONNECT_ALLOCS.load(Ordering::Relaxed);
    IN_CONNECT.store(true, Ordering::Relaxed);
    let r = f();
    IN_CONNECT.store(false, Ordering::Relaxed);
    if CONNECT_ALLOCS.load(Ordering::Relaxed) != before {
        CONNECTS.fetch_add(1, Ordering::Relaxed);
    }
    r
}

/// (heap allocations made connecting to new peers during release phases, connection updates
/// that allocated) so far.
pub fn connect_counts() -> (u64, u64) {
    (
        CONNECT_ALLOCS.load(Ordering::SeqCst),
        CONNECTS.load(Ordering::SeqCst),
    )
}

/// The allocator flightloop's processes run on (see the module documentation).
pub struct RtAllocator;

/// Set by the first allocation [`RtAllocator`] serves (see [`is_global_allocator`]).
static SERVED: AtomicBool = AtomicBool::new(false);

/// True when this process's global allocator is [`RtAllocator`] (the release-phase counts
/// are measured only then): allocates once and sees whether it passed through.
pub fn is_global_allocator() -> bool {
    drop(std::hint::black_box(Box::new(0u64)));
    SERVED.load(Ordering::Relaxed)
}

unsafe impl GlobalAlloc for RtAllocator {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        if !SERVED.load(Ordering::Relaxed) {
            SERVED.store(true, Ordering::Relaxed);
        }
        let releases = in_releases();
        if releases && IN_CONNECT.load(Ordering::Relaxed) {
            // A new peer's connection lives as long as the peer: the system allocator's.
            CONNECT_ALLOCS.fetch_add(1, Ordering::Relaxed);
        } else if releases {
            if l.size() <= BLOCK && l.align() <= BLOCK {
                if let Some(i) = pop() {
                    POOL_ALLOCS.fetch_add(1, Ordering::Relaxed);
                    return block_ptr(i);
                }
            }
            HEAP_ALLOCS.fetch_add(1, Ordering::Relaxed);
            if TRACE.swap(false, Ordering::SeqCst) {
                // Diagnostics only: leave the release phase while printing (it allocates).
                IN_RELEASES.store(false, Ordering::SeqCst);
                eprintln!(
                    "heap allocation of {} bytes in a release:\n{}",
                    l.size(),
                    std::backtrace::Backtrace::force_capture()
                );
                IN_RELEASES.store(true, Ordering::SeqCst);
            }
        }
        // SAFETY: forwarded with the caller's layout.
        unsafe { System.alloc(l) }
    }

    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        match pool_index(p) {
            Some(i) => push(i),
            // SAFETY: p came from System with layout l.
            None => unsafe { System.dealloc(p, l) },
        }
    }

    unsafe fn realloc(&self, p: *mut u8, l: Layout, new_size: usize) -> *mut u8 {
        if pool_index(p).is_some() || in_releases() {
            // SAFETY: the layout is the caller's with the new size (valid per GlobalAlloc).
            let new_l = unsafe { Layout::from_size_align_unchecked(new_size, l.align()) };
            // SAFETY: as alloc / dealloc above.
            let q = unsafe { self.alloc(new_l) };
            if !q.is_null() {
                // SAFETY: both blocks hold at least min(old, new) bytes.
                unsafe { core::ptr::copy_nonoverlapping(p, q, l.size().min(new_size)) };
                unsafe { self.dealloc(p, l) };
            }
            q
        } else {
            // SAFETY: p came from System with layout l.
            unsafe { System.realloc(p, l, new_size) }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    // Both tests use the one global pool.
    static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

    #[test]
    fn small_blocks_come_from_the_pool_and_big_ones_are_counted() {
        let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
        let small = Layout::from_size_align(48, 8).unwrap();
        let big = Layout::from_size_align(1024, 8).unwrap();
        enter_release_phase();
        let (h0, p0) = release_phase_counts();
        // SAFETY: layouts are valid and each block is freed with its layout.
        unsafe {
            let a = RtAllocator.alloc(small);
            let b = RtAllocator.alloc(small);
            assert!(pool_index(a).is_some() && pool_index(b).is_some() && a != b);
            assert_eq!(a as usize % BLOCK, 0);
            let c = RtAllocator.alloc(big);
            assert!(pool_index(c).is_none());
            // realloc out of the pool keeps the contents.
            a.write(7);
            let a2 = RtAllocator.realloc(a, small, 200);
            assert_eq!(a2.read(), 7);
            RtAllocator.dealloc(a2, Layout::from_size_align(200, 8).unwrap());
            RtAllocator.dealloc(b, small);
            RtAllocator.dealloc(c, big);
        }
        let (h1, p1) = release_phase_counts();
        leave_release_phase();
        assert_eq!(p1 - p0, 2);
        // The 1024-byte block and the 200-byte realloc reached the system allocator.
        assert_eq!(h1 - h0, 2);
        // Outside the release phase nothing is counted.
        let (h2, _) = release_phase_counts();
        // SAFETY: as above.
        unsafe { RtAllocator.dealloc(RtAllocator.alloc(big), big) };
        assert_eq!(release_phase_counts().0, h2);
    }

    #[test]
    fn the_pool_hands_out_every_block_once_then_falls_back() {
        let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
        // Exercise the free list directly (the phase flag is not involved).
        init_pool();
        let mut taken = vec![];
        while let Some(i) = pop() {
            taken.push(i);
        }
        let mut sorted = taken.clone();
        sorted.sort_unstable();
        sorted.dedup();
        assert_eq!(sorted.len(), taken.len(), "a block was handed out twice");
        for i in taken {
            push(i);
        }
        assert!(pop().map(push).is_some());
    }
}
