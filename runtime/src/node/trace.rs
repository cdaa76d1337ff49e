//! The read trace: what each release of a loop process read, for `flightloop replay`.
//!
//! After every release the process writes one row into `<loop>.<pid>.reads`, a file mapped
//! shared and touched in full before the first release (so a row is a few stores: no
//! allocation, no syscall, and a killed process leaves every row it wrote): the release's
//! index and wake time, and per input the time of its last read and the publisher instance
//! and sequence number of the newest sample it had taken. With run.mcap's samples (every
//! sample on the wire, with its header) that says what the loop saw at each release, in
//! order and at its time; replay feeds exactly that to the same law.

use std::io;
use std::path::Path;

use crate::stats::InputStats;
use std::cell::RefCell;
use std::rc::Rc;

/// The file's first eight bytes.
pub const MAGIC: &[u8; 8] = b"FLREADS1";
/// Header: magic, inputs per row, capacity [rows], rows written.
const HEAD: usize = 32;
/// Most rows a process keeps (16 minutes at 1 kHz); later releases are not traced.
pub const MAX_ROWS: usize = 1_000_000;

/// Bytes per row with `n` inputs: index, wake, then (read time, instance, seq) per input.
pub const fn row_bytes(n: usize) -> usize {
    16 + 24 * n
}

/// One input at one release, as traced.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct InputRead {
    /// When the loop last read it in this release [ns, the run's clock].
    pub read_ns: u64,
    /// Publisher instance and sequence number of the newest sample it had taken (0: none).
    pub instance: u32,
    pub seq: u64,
}

/// One traced release.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Row {
    pub index: u64,
    pub wake_ns: u64,
    pub inputs: Vec<InputRead>,
}

/// The mapped trace of one process.
pub(super) struct Trace {
    base: *mut u8,
    len: usize,
    n: usize,
    cap: usize,
    rows: usize,
}

impl Trace {
    /// Creates `path` for `n` inputs and up to `rows` releases (at most `MAX_ROWS`).
    pub(super) fn create(path: &Path, n: usize, rows: usize) -> io::Result<Self> {
        let cap = rows.min(MAX_ROWS);
        let len = HEAD + cap * row_bytes(n);
        let base = crate::shm::create_touched(path, len.max(1))?;
        // SAFETY: inside the `len` bytes just mapped; the header's words are 8-aligned.
        unsafe {
            core::ptr::copy_nonoverlapping(MAGIC.as_ptr(), base, 8);
            (base.add(8) as *mut u64).write(n as u64);
            (base.add(16) as *mut u64).write(cap as u64);
        }
        Ok(Trace {
            base,
            len,
            n,
            cap,
            rows: 0,
        })
    }

    /// Appends the row of release `index` woken at `wake_ns` (real-time safe).
    #[inline]
    pub(super) fn row(&mut self, index: u64, wake_ns: u64, inputs: &[Rc<RefCell<InputStats>>]) {
        if self.rows >= self.cap {
            return;
        }
        // SAFETY: row `rows` < `cap` lies inside the mapping; every field is 8-aligned
        // (HEAD and the row size are multiples of 8).
        unsafe {
            let r = self.base.add(HEAD + self.rows * row_bytes(self.n)) as *mut u64;
            r.write(index);
            r.add(1).write(wake_ns);
            for (k, i) in inputs.iter().take(self.n).enumerate() {
                let s = i.borrow();
                r.add(2 + 3 * k).write(s.read_ns);
                r.add(3 + 3 * k).write(s.last_instance as u64);
                r.add(4 + 3 * k).write(s.last_seq);
            }
            self.rows += 1;
            (self.base.add(24) as *mut u64).write_volatile(self.rows as u64);
        }
    }
}

impl Drop for Trace {
    fn drop(&mut self) {
        // SAFETY: unmapping exactly what `create` mapped, at the end of its one owner.
        unsafe { crate::shm::unmap(self.base, self.len.max(1)) }
    }
}

/// The rows of a trace file.
pub fn read(path: &Path) -> io::Result<Vec<Row>> {
    let b = std::fs::read(path)?;
    let bad = || io::Error::new(io::ErrorKind::InvalidData, "not a flightloop read trace");
    if b.get(..8) != Some(MAGIC.as_slice()) {
        return Err(bad());
    }
    let word = |at: usize| -> io::Result<u64> {
        Ok(u64::from_le_bytes(
            b.get(at..at + 8)
                .ok_or_else(bad)?
                .try_into()
                .map_err(|_| bad())?,
        ))
    };
    let n = word(8)? as usize;
    let rows = word(24)? as usize;
    let mut out = Vec::with_capacity(rows);
    for r in 0..rows {
        let at = HEAD + r * row_bytes(n);
        let mut row = Row {
            index: word(at)?,
            wake_ns: word(at + 8)?,
            inputs: Vec::with_capacity(n),
        };
        for k in 0..n {
            let a = at + 16 + 24 * k;
            row.inputs.push(InputRead {
                read_ns: word(a)?,
                instance: word(a + 8)? as u32,
                seq: word(a + 16)?,
            });
        }
        out.push(row);
    }
    Ok(out)
}
