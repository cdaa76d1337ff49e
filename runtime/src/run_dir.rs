//! Every file name of a run directory, in one place: what the supervisor, the loop processes,
//! the report and the commands that read a run (`report`, `inject`, `probe`, the plots) agree
//! on. A leaf: it imports nothing of the runtime.

/// The loop set as run (validated, faults included).
pub const CONFIG: &str = "config.toml";
/// The shared epoch of the run's release grids.
pub const EPOCH: &str = "epoch.json";
/// Each loop's process ids, written when all have started.
pub const PIDS: &str = "pids.json";
/// The machine's facts at the run's start (see `machine`).
pub const MACHINE: &str = "machine.json";
/// The report, as JSON and as Markdown.
pub const REPORT_JSON: &str = "report.json";
pub const REPORT_MD: &str = "report.md";
/// Every faulted sample of the run, merged from the loops' ledgers.
pub const LEDGER: &str = "ledger.csv";
/// The plant's true state, one row per step.
pub const TRAJECTORY: &str = "trajectory.csv";

/// The trajectory file of plant loop `name`: `trajectory.csv` for the set's first plant
/// (`first`), `trajectory-<name>.csv` for each other plant of a run that flies several
/// vehicles (else they would write one file over the other).
pub fn trajectory_file(name: &str, first: bool) -> String {
    match first {
        true => TRAJECTORY.to_string(),
        false => format!("trajectory-{name}.csv"),
    }
}
/// The recorder's state / setpoint log.
pub const LOG: &str = "log.csv";
/// The MCAP recording of every topic (the recorder process writes it).
pub const MCAP: &str = "run.mcap";
/// What the recorder wrote and missed (`report::Recording`), read into the report.
pub const RECORDING: &str = "recording.json";
/// Lockstep's doorbells (futex words every loop process maps); removed when the run ends.
pub const LOCKSTEP_BELLS: &str = "lockstep.bells";

/// A loop process's summary: `<loop>.<pid>.json`.
pub fn summary_file(loop_name: &str, pid: u32) -> String {
    format!("{loop_name}.{pid}.json")
}

/// A loop process's interval histogram log: `<loop>.<pid>.hlog`.
pub fn hlog_file(loop_name: &str, pid: u32) -> String {
    format!("{loop_name}.{pid}.hlog")
}

/// A loop process's read trace (what each release read, for replay): `<loop>.<pid>.reads`.
pub fn reads_file(loop_name: &str, pid: u32) -> String {
    format!("{loop_name}.{pid}.reads")
}

/// A loop process's fault ledger: `<loop>.<pid>.ledger.csv`.
pub fn ledger_file(loop_name: &str, pid: u32) -> String {
    format!("{loop_name}.{pid}.ledger.csv")
}

/// Name of the `k`-th ledger file (one per faulted port) of a loop instance; a process
/// that ends normally removes them, a killed one leaves them for the report.
pub fn ledger_bin(loop_name: &str, pid: u32, k: usize) -> String {
    format!("{loop_name}.{pid}.{k}.ledger.bin")
}

/// True for a loop process's fault ledger (not the run's merged one).
pub fn is_process_ledger(file_name: &str) -> bool {
    file_name.ends_with(".ledger.csv")
}

/// The time base of a run's times (fault windows, ledger rows, events, parameter changes)
/// [ns]: 0 in lockstep (simulated time starts there), else the epoch of `epoch.json`
/// (0 when it cannot be read).
pub fn time_base_ns(run_dir: &std::path::Path, lockstep: bool) -> u64 {
    if lockstep {
        return 0;
    }
    std::fs::read_to_string(run_dir.join(EPOCH))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .and_then(|v| v["epoch_ns"].as_u64())
        .unwrap_or(0)
}

/// The run id of a run directory: its name.
pub fn run_id_of(run_dir: &std::path::Path) -> String {
    run_dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "run".into())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn per_process_files_are_named_by_loop_and_pid() {
        assert_eq!(summary_file("attitude", 42), "attitude.42.json");
        assert_eq!(hlog_file("attitude", 42), "attitude.42.hlog");
        assert_eq!(ledger_file("attitude", 42), "attitude.42.ledger.csv");
        assert!(is_process_ledger(&ledger_file("plant", 1)));
        assert!(!is_process_ledger(LEDGER));
    }
}
