//! The fault ledger: what each fault did ([`FaultRecord`]), the file-backed mapping that
//! outlives its process, the rows of the run's `ledger.csv` and their merge.
//!
//! The events of one port's faults go to a file-backed shared mapping in the run directory
//! (`<loop>.<pid>.<k>.ledger.bin`).
//!
//! A fault injector books every sample it acts on with plain stores into the mapping, so a
//! process killed by SIGKILL leaves its ledger behind in the page cache; the report reads the
//! files of processes that did not write their results. A process that ends normally writes
//! its `ledger.csv` part and removes its files.
//!
//! Layout (little-endian): magic `FLLEDG01`, fault count, the run's time base [ns], topic
//! (128 bytes, NUL-padded), side (8), reader (64); then per fault: name (96), kind (16), capacity, listed, injected,
//! first and last time [ns] (u64 each); then each fault's (time, seq) pairs.

use std::io;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::FaultKind;

const MAGIC: &[u8; 8] = b"FLLEDG01";
const TOPIC: usize = 128;
const SIDE: usize = 8;
const READER: usize = 64;
const NAME: usize = 96;
const KIND: usize = 16;
const HEAD: usize = 8 + 8 + 8 + TOPIC + SIDE + READER;
const STR_AT: usize = 24;
const META: usize = NAME + KIND + 5 * 8;

/// Most sequence numbers a ledger record in a loop's summary lists (the count is always
/// exact; every event goes to the run's `ledger.csv`).
pub const LEDGER_SEQS: usize = 32;

/// The ledger of one fault at one port.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, Default)]
pub struct FaultRecord {
    pub name: String,
    pub kind: FaultKind,
    pub topic: String,
    /// "publish", or "receive" (then `reader` is the loop whose input it faulted).
    #[serde(default)]
    pub side: String,
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub reader: String,
    /// Samples the fault acted on.
    pub injected: u64,
    /// When it first / last acted [ns, the run's time base].
    pub first_ns: u64,
    pub last_ns: u64,
    /// The first sequence numbers it acted on.
    pub seqs: Vec<u64>,
    /// Delayed samples sent undelayed because the hold buffer was full.
    #[serde(default)]
    pub overflow: u64,
    /// Events beyond the ledger's preallocated capacity (counted, not listed).
    #[serde(default)]
    pub unlisted: u64,
    /// Every event (time [ns, the run's time base], seq), for the run's ledger.csv.
    #[serde(skip)]
    pub events: Vec<(u64, u64)>,
}

/// Where one fault books its events in a mapping.
#[derive(Debug, Clone, Copy)]
pub struct Slot {
    meta: *mut u8,
    events: *mut u64,
    cap: usize,
}

impl Slot {
    /// Books event (`t_ns`, `seq`) and the fault's counts. Real-time safe: plain stores.
    #[inline]
    pub fn book(&self, listed: usize, t_ns: u64, seq: u64, injected: u64, first_ns: u64) {
        // SAFETY: the slot points into a live mapping of the size `create` made (it outlives
        // the slot: both belong to the same `TopicFaults`), `listed < cap` is checked, and
        // the offsets are 8-aligned.
        unsafe {
            if listed < self.cap {
                self.events.add(2 * listed).write_volatile(t_ns);
                self.events.add(2 * listed + 1).write_volatile(seq);
            }
            let c = self.meta.add(NAME + KIND) as *mut u64;
            c.add(1).write_volatile((listed + 1).min(self.cap) as u64);
            c.add(2).write_volatile(injected);
            c.add(3).write_volatile(first_ns);
            c.add(4).write_volatile(t_ns);
        }
    }

    /// Writes the fault's name and kind (a live slot when it is given a fault). Real-time
    /// safe: byte copies.
    pub fn set_name(&self, name: &[u8], kind: &str) {
        // SAFETY: as in `book`; the copies are bounded by the field sizes.
        unsafe {
            put(self.meta, NAME, name);
            put(self.meta.add(NAME), KIND, kind.as_bytes());
        }
    }
}

/// Copies `src` (truncated) into the `len`-byte field at `dst`, NUL-padded.
///
/// # Safety
/// `dst` must be valid for `len` bytes of writes.
unsafe fn put(dst: *mut u8, len: usize, src: &[u8]) {
    let n = src.len().min(len);
    // SAFETY: by the caller's contract; `n <= len`.
    unsafe {
        core::ptr::copy_nonoverlapping(src.as_ptr(), dst, n);
        core::ptr::write_bytes(dst.add(n), 0, len - n);
    }
}

/// `live-<k>` as bytes, without allocating.
pub fn live_name(k: usize, out: &mut [u8; 24]) -> usize {
    let prefix = b"live-";
    out[..prefix.len()].copy_from_slice(prefix);
    let mut digits = [0u8; 20];
    let (mut n, mut v) = (0, k);
    loop {
        digits[n] = b'0' + (v % 10) as u8;
        n += 1;
        v /= 10;
        if v == 0 {
            break;
        }
    }
    for i in 0..n {
        out[prefix.len() + i] = digits[n - 1 - i];
    }
    prefix.len() + n
}

/// A ledger file mapped shared, for one port.
pub struct Mapping {
    base: *mut u8,
    len: usize,
    slots: Vec<Slot>,
}

impl Mapping {
    /// Creates `path` for faults with capacities `caps` (events each) at the port of
    /// `topic` on `side` (`reader` for a receive side), event times on the run's time base
    /// `base_ns`; maps it and touches every page.
    pub fn create(
        path: &Path,
        topic: &str,
        side: &str,
        reader: &str,
        base_ns: u64,
        caps: &[usize],
    ) -> io::Result<Self> {
        let len = HEAD + caps.len() * META + caps.iter().sum::<usize>() * 16;
        let base = crate::shm::create_touched(path, len)?;
        // SAFETY: every offset below is inside the `len` bytes just mapped, 8-aligned where
        // u64s go (HEAD and META are multiples of 8).
        unsafe {
            put(base, 8, MAGIC);
            (base.add(8) as *mut u64).write(caps.len() as u64);
            (base.add(16) as *mut u64).write(base_ns);
            put(base.add(STR_AT), TOPIC, topic.as_bytes());
            put(base.add(STR_AT + TOPIC), SIDE, side.as_bytes());
            put(base.add(STR_AT + TOPIC + SIDE), READER, reader.as_bytes());
        }
        let mut slots = Vec::with_capacity(caps.len());
        let mut events_at = HEAD + caps.len() * META;
        for (i, cap) in caps.iter().enumerate() {
            // SAFETY: as above.
            let (meta, events) = unsafe {
                let meta = base.add(HEAD + i * META);
                (meta.add(NAME + KIND) as *mut u64).write(*cap as u64);
                (meta, base.add(events_at) as *mut u64)
            };
            slots.push(Slot {
                meta,
                events,
                cap: *cap,
            });
            events_at += cap * 16;
        }
        Ok(Mapping { base, len, slots })
    }

    /// The slot of fault `i` (in `caps` order).
    pub fn slot(&self, i: usize) -> Slot {
        self.slots[i]
    }
}

impl Drop for Mapping {
    fn drop(&mut self) {
        // SAFETY: unmapping exactly what `create` mapped, at the end of its one owner.
        unsafe { crate::shm::unmap(self.base, self.len) }
    }
}

fn text(b: &[u8]) -> String {
    let end = b.iter().position(|c| *c == 0).unwrap_or(b.len());
    String::from_utf8_lossy(&b[..end]).into_owned()
}

fn u64_at(b: &[u8], at: usize) -> Option<u64> {
    Some(u64::from_le_bytes(b.get(at..at + 8)?.try_into().ok()?))
}

/// The records of a ledger file left by a process that did not end normally: every named
/// fault with its counts and events (slots never given a fault are left out), and the run's
/// time base of their times [ns].
pub fn read(path: &Path) -> io::Result<(Vec<FaultRecord>, u64)> {
    let b = std::fs::read(path)?;
    let bad = || io::Error::new(io::ErrorKind::InvalidData, "not a flightloop ledger file");
    if b.get(..8) != Some(MAGIC.as_slice()) {
        return Err(bad());
    }
    let n = u64_at(&b, 8).ok_or_else(bad)? as usize;
    let base_ns = u64_at(&b, 16).ok_or_else(bad)?;
    let topic = text(b.get(STR_AT..STR_AT + TOPIC).ok_or_else(bad)?);
    let side = text(
        b.get(STR_AT + TOPIC..STR_AT + TOPIC + SIDE)
            .ok_or_else(bad)?,
    );
    let reader = text(b.get(STR_AT + TOPIC + SIDE..HEAD).ok_or_else(bad)?);
    let mut out = vec![];
    let mut events_at = HEAD + n * META;
    for i in 0..n {
        let m = HEAD + i * META;
        let name = text(b.get(m..m + NAME).ok_or_else(bad)?);
        let kind = text(b.get(m + NAME..m + NAME + KIND).ok_or_else(bad)?);
        let c = m + NAME + KIND;
        let cap = u64_at(&b, c).ok_or_else(bad)? as usize;
        let listed = (u64_at(&b, c + 8).ok_or_else(bad)? as usize).min(cap);
        let injected = u64_at(&b, c + 16).ok_or_else(bad)?;
        let first_ns = u64_at(&b, c + 24).ok_or_else(bad)?;
        let last_ns = u64_at(&b, c + 32).ok_or_else(bad)?;
        let events: Vec<(u64, u64)> = (0..listed)
            .map(|k| {
                let at = events_at + 16 * k;
                Some((u64_at(&b, at)?, u64_at(&b, at + 8)?))
            })
            .collect::<Option<_>>()
            .ok_or_else(bad)?;
        events_at += cap * 16;
        if name.is_empty() {
            continue;
        }
        let kind: FaultKind = kind.parse().map_err(|_| bad())?;
        out.push(FaultRecord {
            name,
            kind,
            topic: topic.clone(),
            side: side.clone(),
            reader: reader.clone(),
            injected,
            first_ns,
            last_ns,
            seqs: events.iter().take(LEDGER_SEQS).map(|e| e.1).collect(),
            overflow: 0,
            unlisted: injected - listed as u64,
            events,
        });
    }
    Ok((out, base_ns))
}

/// The ledger a killed process left in its files: (loop, pid, records, time base [ns]).
pub type Leftover = (String, u32, Vec<FaultRecord>, u64);

/// Header of the ledger files.
pub const LEDGER_HEADER: &str = "t_s,fault,kind,topic,side,port_of,seq";

/// The rows of `ledger.csv` for the records of loop `loop_name`'s ports, with their times
/// [s after `base_ns`]: one row per sample a fault acted on.
pub fn rows(loop_name: &str, recs: &[FaultRecord], base_ns: u64) -> Vec<(f64, String)> {
    let mut out = vec![];
    for r in recs {
        // The port that injected: the reader's on the receive side, else this loop's.
        let who = if r.side == "receive" {
            r.reader.as_str()
        } else {
            loop_name
        };
        for (t, seq) in &r.events {
            let t_s = t.saturating_sub(base_ns) as f64 * 1e-9;
            out.push((
                t_s,
                format!(
                    "{t_s:.6},{},{},{},{},{who},{seq}",
                    r.name, r.kind, r.topic, r.side
                ),
            ));
        }
    }
    out
}

/// The ledger files (`ledger::Mapping`) of loop instances that did not end normally (no
/// `ledger.csv` part of their own): (loop, pid, records, time base [ns]). Unreadable files
/// are skipped.
pub fn leftovers(run_dir: &Path) -> Vec<Leftover> {
    let mut out = vec![];
    let Ok(entries) = std::fs::read_dir(run_dir) else {
        return out;
    };
    for e in entries.flatten() {
        let path = e.path();
        let Some(stem) = path
            .file_name()
            .and_then(|f| f.to_str())
            .and_then(|f| f.strip_suffix(".ledger.bin"))
        else {
            continue;
        };
        // <loop>.<pid>.<k>
        let mut parts = stem.rsplitn(3, '.');
        let (Some(_k), Some(pid), Some(name)) = (parts.next(), parts.next(), parts.next()) else {
            continue;
        };
        let Ok(pid) = pid.parse::<u32>() else {
            continue;
        };
        if run_dir
            .join(crate::run_dir::ledger_file(name, pid))
            .exists()
        {
            continue;
        }
        if let Ok((recs, base)) = read(&path) {
            out.push((name.to_string(), pid, recs, base));
        }
    }
    out
}

/// Merges the loops' ledger files into the run's `ledger.csv`, in time order, with the
/// ledgers killed processes left behind and `extra` rows (the live parameter changes, kind
/// `param`). Returns the number of rows, or None when no fault acted and `extra` is empty.
pub fn merge(run_dir: &Path, extra: &[(f64, String)]) -> io::Result<Option<usize>> {
    let mut rows: Vec<(f64, String)> = extra.to_vec();
    let at = |p: &Path, e: io::Error| io::Error::new(e.kind(), format!("{}: {e}", p.display()));
    let entries = std::fs::read_dir(run_dir).map_err(|e| at(run_dir, e))?;
    let mut any = false;
    for e in entries.flatten() {
        let path = e.path();
        if !path
            .file_name()
            .and_then(|f| f.to_str())
            .is_some_and(crate::run_dir::is_process_ledger)
        {
            continue;
        }
        any = true;
        let text = std::fs::read_to_string(&path).map_err(|e| at(&path, e))?;
        for line in text.lines().skip(1) {
            let t = line
                .split(',')
                .next()
                .and_then(|t| t.parse::<f64>().ok())
                .unwrap_or(0.0);
            rows.push((t, line.to_string()));
        }
    }
    for (name, _, recs, base) in leftovers(run_dir) {
        any = true;
        rows.extend(self::rows(&name, &recs, base));
    }
    if !any && extra.is_empty() {
        return Ok(None);
    }
    // By time, then by the row itself: rows of one instant from several ports come out in
    // the same order whichever process wrote its file first (a lockstep run's ledger is
    // then byte-identical from run to run).
    rows.sort_by(|a, b| a.0.total_cmp(&b.0).then_with(|| a.1.cmp(&b.1)));
    let mut out = String::from(LEDGER_HEADER);
    out.push('\n');
    for (_, r) in &rows {
        out.push_str(r);
        out.push('\n');
    }
    let path = run_dir.join(crate::run_dir::LEDGER);
    std::fs::write(&path, out).map_err(|e| at(&path, e))?;
    Ok(Some(rows.len()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_mapped_ledger_reads_back_what_was_booked() {
        let dir = std::env::temp_dir().join(format!("fl-ledger-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("x.ledger.bin");
        let m = Mapping::create(&path, "actuators", "receive", "plant", 5, &[4, 2, 3]).unwrap();
        m.slot(0).set_name(b"command-loss", "drop");
        let mut live = [0u8; 24];
        let n = live_name(12, &mut live);
        assert_eq!(&live[..n], b"live-12");
        m.slot(1).set_name(&live[..n], "nan");
        for k in 0..6u64 {
            // Six events into a capacity of four: all counted, four listed.
            m.slot(0).book(k as usize, 1000 + k, 10 + k, k + 1, 1000);
        }
        m.slot(1).book(0, 7, 70, 1, 7);
        // Slot 2 never named: left out. The file reads back without the mapping's help
        // (as after a SIGKILL).
        let (r, base) = read(&path).unwrap();
        drop(m);
        assert_eq!(base, 5);
        assert_eq!(r.len(), 2);
        assert_eq!(
            (r[0].name.as_str(), r[0].kind.name(), r[0].topic.as_str()),
            ("command-loss", "drop", "actuators")
        );
        assert_eq!(
            (r[0].side.as_str(), r[0].reader.as_str()),
            ("receive", "plant")
        );
        assert_eq!(
            (r[0].injected, r[0].unlisted, r[0].first_ns, r[0].last_ns),
            (6, 2, 1000, 1005)
        );
        assert_eq!(
            r[0].events,
            vec![(1000, 10), (1001, 11), (1002, 12), (1003, 13)]
        );
        assert_eq!(
            (r[1].name.as_str(), r[1].events.clone()),
            ("live-12", vec![(7, 70)])
        );
        std::fs::write(&path, b"garbage").unwrap();
        assert!(read(&path).is_err());
        std::fs::remove_dir_all(&dir).ok();
    }
}
