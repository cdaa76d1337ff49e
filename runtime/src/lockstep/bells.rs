//! Lockstep's doorbells: futex words in a file every loop process of a run maps shared.
//!
//! The tick and acknowledgement samples travel over iceoryx2; a bell only says "look
//! again". An iceoryx2 event (a unix datagram) costs a `sendto` per notify and a
//! `recvfrom` per wait whether or not anybody sleeps, and its semaphore variant waits by
//! polling. A bell is a sequence number and a count of sleepers: ringing is an atomic
//! increment, plus a `FUTEX_WAKE` only when somebody sleeps on it; waiting spins briefly,
//! then sleeps in `FUTEX_WAIT` until the number moves.
//!
//! Slot 0 is the start barrier (processes that have set up their ports), slot 1 the
//! master's (acknowledgements), slot 2 + i the bell of loop i of the set, and the slot after
//! the loops' the MCAP recorder's: its bell, whether it is attached and the tick up to which
//! it has read every topic (the master holds simulated time back when it falls too far
//! behind, so a lockstep recording misses nothing). The last is the Zenoh bridge's, in a
//! set split over hosts: the bell of every loop that runs on another host (the bridge
//! carries the ticks to it and its acknowledgements back) and, on a host without the
//! master, the master's. After it, `TAPS` slots like the recorder's for the other tools that
//! must see every sample of a lockstep run (the MAVLink bridges, one per vehicle).

use core::sync::atomic::{AtomicU32, AtomicU64, Ordering};
use std::io;
use std::path::Path;

/// Bytes per bell: one cache line, so that two bells never share one.
const SLOT: usize = 64;
/// Spins before a waiter sleeps (about a microsecond): a sleep and a wake-up saved when the
/// other side answers that fast. 0, 200 and 2000 spins fly the default mission at the same
/// speed within the noise on 2 vCPUs; 20000 (about 100 us) is 4x slower, the spinner
/// taking the core a loop needs.
const SPINS: u32 = 200;
pub const BARRIER: usize = 0;
pub const MASTER: usize = 1;

/// The bell of loop `i` (its index in the set).
pub fn of_loop(i: usize) -> usize {
    2 + i
}

/// The recorder's slot in a run of `n` loops.
pub fn recorder(n: usize) -> usize {
    of_loop(n)
}

/// The Zenoh bridge's slot in a run of `n` loops (a set split over hosts).
pub fn bridge(n: usize) -> usize {
    recorder(n) + 1
}

/// Slots for readers of every sample besides the recorder (a MAVLink bridge per vehicle):
/// the master holds simulated time back for each attached one as for the recorder.
pub const TAPS: usize = 8;

/// Tap `j`'s slot (0 <= j < TAPS) in a run of `n` loops.
pub fn tap(n: usize, j: usize) -> usize {
    assert!(j < TAPS, "tap {j} of {TAPS}");
    bridge(n) + 1 + j
}

/// Every slot whose reader the master may wait for: the recorder's and the taps'.
pub fn readers(n: usize) -> impl Iterator<Item = usize> {
    std::iter::once(recorder(n)).chain((0..TAPS).map(move |j| tap(n, j)))
}

/// The doorbells of one run, mapped.
pub struct Bells {
    base: *mut u8,
    len: usize,
}

// SAFETY: the mapping is shared memory accessed only through atomics.
unsafe impl Send for Bells {}
// SAFETY: as above: every access through `&self` is atomic.
unsafe impl Sync for Bells {}

impl Bells {
    /// Opens (creating it when it is the first) `run_dir/lockstep.bells` with `n` loops'
    /// bells and maps it. Every process of the run may call it at once: creation without
    /// truncation and extension to one size are idempotent.
    pub fn open(run_dir: &Path, n: usize) -> io::Result<Self> {
        let len = ((tap(n, TAPS - 1) + 1) * SLOT).next_multiple_of(4096);
        let file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(run_dir.join(crate::run_dir::LOCKSTEP_BELLS))?;
        if file.metadata()?.len() < len as u64 {
            file.set_len(len as u64)?;
        }
        Ok(Bells {
            base: crate::shm::map(&file, len)?,
            len,
        })
    }

    /// (sequence, sleepers) of bell `i`.
    fn words(&self, i: usize) -> (&AtomicU32, &AtomicU32) {
        assert!(
            (i + 1) * SLOT <= self.len,
            "bell {i} is outside the mapping"
        );
        // SAFETY: inside the mapping (checked above), 4-aligned (page-aligned base, SLOT
        // a multiple of 4), and only ever accessed atomically by every process.
        unsafe {
            let p = self.base.add(i * SLOT) as *const AtomicU32;
            (&*p, &*p.add(1))
        }
    }

    /// Slot `i`'s two 64-bit words after its bell: (value, flag).
    fn values(&self, i: usize) -> (&AtomicU64, &AtomicU64) {
        assert!(
            (i + 1) * SLOT <= self.len,
            "slot {i} is outside the mapping"
        );
        // SAFETY: inside the mapping (checked above), 8-aligned (bytes 8 and 16 of a
        // 64-byte slot of a page-aligned mapping), only ever accessed atomically.
        unsafe {
            let p = self.base.add(i * SLOT + 8) as *const AtomicU64;
            (&*p, &*p.add(1))
        }
    }

    /// Recorder: it has read every topic up to tick `tick`; attaches it and rings its bell.
    pub fn set_recorded(&self, n: usize, tick: u64) {
        self.set_read(recorder(n), tick);
    }

    /// Recorder: it stops reading (the master no longer waits for it).
    pub fn detach_recorder(&self, n: usize) {
        self.detach(recorder(n));
    }

    /// The tick up to which the recorder has read every topic; None when no recorder is
    /// attached.
    pub fn recorded(&self, n: usize) -> Option<u64> {
        self.read_up_to(recorder(n))
    }

    /// The reader of slot `slot` (the recorder's or a tap) has read every topic it reads up
    /// to tick `tick`: attaches it and rings its bell.
    pub fn set_read(&self, slot: usize, tick: u64) {
        let (v, flag) = self.values(slot);
        v.store(tick, Ordering::SeqCst);
        flag.store(1, Ordering::SeqCst);
        self.ring(slot);
    }

    /// The reader of slot `slot` stops reading (the master no longer waits for it).
    pub fn detach(&self, slot: usize) {
        self.values(slot).1.store(0, Ordering::SeqCst);
        self.ring(slot);
    }

    /// The tick up to which the reader of slot `slot` has read; None when none is attached.
    pub fn read_up_to(&self, slot: usize) -> Option<u64> {
        let (v, flag) = self.values(slot);
        (flag.load(Ordering::SeqCst) == 1).then(|| v.load(Ordering::SeqCst))
    }

    /// The sequence number of bell `i`: read it before looking for what the bell announces,
    /// then `wait` on it.
    pub fn seq(&self, i: usize) -> u32 {
        self.words(i).0.load(Ordering::SeqCst)
    }

    /// Rings bell `i`: its sequence moves on and its sleepers wake.
    pub fn ring(&self, i: usize) {
        let (seq, sleepers) = self.words(i);
        seq.fetch_add(1, Ordering::SeqCst);
        if sleepers.load(Ordering::SeqCst) > 0 {
            futex(seq, libc::FUTEX_WAKE, i32::MAX as u32, None);
        }
    }

    /// Waits until bell `i`'s sequence is no longer `seen`, or `timeout` passed.
    pub fn wait(&self, i: usize, seen: u32, timeout: core::time::Duration) {
        let (seq, sleepers) = self.words(i);
        for _ in 0..SPINS {
            if seq.load(Ordering::SeqCst) != seen {
                return;
            }
            core::hint::spin_loop();
        }
        sleepers.fetch_add(1, Ordering::SeqCst);
        // The sleeper is counted before this second look: a ring after it sees the count.
        if seq.load(Ordering::SeqCst) == seen {
            futex(seq, libc::FUTEX_WAIT, seen, Some(timeout));
        }
        sleepers.fetch_sub(1, Ordering::SeqCst);
    }

    /// The start barrier: counts this process in and waits until `n` are, or `stop()`.
    /// True when all `n` arrived.
    pub fn arrive_and_wait(&self, n: u32, stop: impl Fn() -> bool) -> bool {
        let (count, _) = self.words(BARRIER);
        self.ring(BARRIER);
        loop {
            let c = count.load(Ordering::SeqCst);
            if c >= n {
                return true;
            }
            if stop() {
                return false;
            }
            self.wait(BARRIER, c, core::time::Duration::from_millis(20));
        }
    }
}

impl Drop for Bells {
    fn drop(&mut self) {
        // SAFETY: unmapping exactly what `open` mapped, at the end of its one owner.
        unsafe { crate::shm::unmap(self.base, self.len) }
    }
}

/// FUTEX_WAIT / FUTEX_WAKE on a shared (not process-private) futex word.
fn futex(word: &AtomicU32, op: i32, val: u32, timeout: Option<core::time::Duration>) {
    let ts = timeout.map(|t| libc::timespec {
        tv_sec: t.as_secs() as libc::time_t,
        tv_nsec: t.subsec_nanos() as libc::c_long,
    });
    let ts_ptr = ts
        .as_ref()
        .map_or(core::ptr::null(), |t| t as *const libc::timespec);
    // SAFETY: a futex call on a live, aligned u32 in a shared mapping; the timeout (relative,
    // for FUTEX_WAIT) lives across the call. EINTR, EAGAIN and ETIMEDOUT are all "look again".
    unsafe {
        libc::syscall(
            libc::SYS_futex,
            word.as_ptr(),
            op,
            val,
            ts_ptr,
            core::ptr::null::<u32>(),
            0u32,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;
    use std::time::Duration;

    fn dir() -> std::path::PathBuf {
        let d = std::env::temp_dir().join(format!(
            "flightloop-bells-{}-{:?}",
            std::process::id(),
            std::thread::current().id()
        ));
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn a_ring_wakes_a_sleeper_in_another_mapping() {
        let d = dir();
        let a = Bells::open(&d, 3).unwrap();
        let b = Arc::new(Bells::open(&d, 3).unwrap());
        let seen = a.seq(of_loop(2));
        let b2 = b.clone();
        let t = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(50));
            b2.ring(of_loop(2));
        });
        let t0 = std::time::Instant::now();
        a.wait(of_loop(2), seen, Duration::from_secs(30));
        assert_ne!(a.seq(of_loop(2)), seen, "woke without the ring");
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "slept to the timeout"
        );
        t.join().unwrap();
        // Other bells did not move.
        assert_eq!(a.seq(of_loop(1)), 0);
        assert_eq!(a.seq(MASTER), 0);
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn a_wait_on_a_moved_sequence_returns_at_once_and_a_silent_bell_times_out() {
        let d = dir();
        let a = Bells::open(&d, 1).unwrap();
        let seen = a.seq(MASTER);
        a.ring(MASTER);
        a.wait(MASTER, seen, Duration::from_secs(30));
        assert_eq!(a.seq(MASTER), seen + 1);
        // Nobody rings: the wait ends by its timeout with the sequence unchanged.
        a.wait(MASTER, seen + 1, Duration::from_millis(10));
        assert_eq!(a.seq(MASTER), seen + 1);
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn the_barrier_opens_when_the_last_one_arrives() {
        let d = dir();
        let n = 4;
        let threads: Vec<_> = (0..n)
            .map(|k| {
                let d = d.clone();
                std::thread::spawn(move || {
                    std::thread::sleep(Duration::from_millis(10 * k));
                    let b = Bells::open(&d, 2).unwrap();
                    b.arrive_and_wait(n as u32, || false)
                })
            })
            .collect();
        for t in threads {
            assert!(t.join().unwrap());
        }
        let b = Bells::open(&d, 2).unwrap();
        assert_eq!(b.seq(BARRIER), n as u32);
        // A barrier that cannot fill gives up on the stop request.
        assert!(!b.arrive_and_wait(n as u32 + 5, || true));
        let _ = std::fs::remove_dir_all(&d);
    }
}
