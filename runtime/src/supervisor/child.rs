//! A tool child's side (the recorder, the bridges): the start-up handshake with the
//! supervisor (`recording.rs`'s `Tool`), and the CPU time it used, for its report.

use std::io::{BufRead, Write as _};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// A tool child's side of the supervisor's handshake (`supervisor::recording`): says
/// `ready`, then watches its standard input; the flag is set when the supervisor closes it.
pub fn ready() -> std::io::Result<Arc<AtomicBool>> {
    println!("ready");
    std::io::stdout().flush()?;
    let closed = Arc::new(AtomicBool::new(false));
    let flag = closed.clone();
    std::thread::spawn(move || {
        for _ in std::io::stdin().lock().lines() {}
        flag.store(true, Ordering::Release);
    });
    Ok(closed)
}

/// CPU time this process used so far, user and system [s].
pub fn cpu_seconds() -> f64 {
    // SAFETY: getrusage writes into a local.
    let mut u: libc::rusage = unsafe { core::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) };
    let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    tv(u.ru_utime) + tv(u.ru_stime)
}
