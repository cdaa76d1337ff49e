//! The tool children of a run, started before the loops (each says `ready` once it subscribes
//! to every topic it reads) and closed when the loops have ended (its standard input closes;
//! it writes its summary file and exits): the recorder (`<exe> record --run DIR`, closed
//! after the report, `recording.json`), the processes of a tool's table (the MAVLink
//! bridge, `<exe> mavlink-bridge --run DIR`, closed before the report, `mavlink.json`) and
//! the Zenoh bridge.

use std::io::{BufRead, BufReader, Write};
use std::path::Path;
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use crate::report::Recording;

/// How long a tool may take to subscribe to every topic.
const READY_TIMEOUT: Duration = Duration::from_secs(20);
/// How long it may take to write its last samples, the channels at the end and the
/// attachments.
const CLOSE_TIMEOUT: Duration = Duration::from_secs(120);

/// A running tool child.
pub(super) struct Tool {
    /// What it is, for messages ("the recorder").
    what: &'static str,
    child: Child,
    stdin: Option<ChildStdin>,
    /// Its standard error's last line (each line is passed on to the supervisor's): why it
    /// failed, in the report.
    last_err: std::sync::Arc<std::sync::Mutex<String>>,
}

/// A running recorder.
pub(super) struct Recorder(Tool);

impl Recorder {
    /// Starts the recorder and waits until it has subscribed to every topic.
    pub(super) fn start(exe: &Path, run_dir: &Path) -> Result<Recorder, String> {
        Tool::start(exe, "record", run_dir, "the recorder").map(Recorder)
    }

    /// Closes the recording (every loop has ended and the report is written) and returns what
    /// it says it wrote; a recorder that failed or had to be killed gives a recording with the
    /// problem named.
    pub(super) fn close(self, run_dir: &Path) -> Recording {
        let problems = self.0.close();
        let path = run_dir.join(crate::run_dir::RECORDING);
        let mut rec = std::fs::read_to_string(&path)
            .ok()
            .and_then(|t| serde_json::from_str::<Recording>(&t).ok())
            .unwrap_or_else(|| Recording {
                file: crate::run_dir::MCAP.to_string(),
                bytes: std::fs::metadata(run_dir.join(crate::run_dir::MCAP))
                    .map(|m| m.len())
                    .unwrap_or(0),
                ..Recording::default()
            });
        rec.problems.extend(problems);
        rec
    }
}

/// A running process of a tool's table (a MAVLink bridge): `.1` says which.
pub(super) struct TableTool(Tool, crate::config::tool::ToolProcess);

impl TableTool {
    /// Starts the process and waits until it reads its topics (a bridge: its socket bound).
    pub(super) fn start(
        exe: &Path,
        run_dir: &Path,
        p: crate::config::tool::ToolProcess,
        what: &'static str,
    ) -> Result<TableTool, String> {
        let args: Vec<&str> = p.args.iter().map(String::as_str).collect();
        Tool::start_with(exe, p.command, &args, run_dir, what).map(|t| TableTool(t, p))
    }

    /// Closes the process (every loop has ended) and returns its summary, with any problem
    /// of its end named.
    pub(super) fn close(self, run_dir: &Path) -> serde_json::Value {
        let problems = self.0.close();
        let mut rep = std::fs::read_to_string(run_dir.join(&self.1.summary_file))
            .ok()
            .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
            .unwrap_or_default();
        crate::config::tool::add_problems(&mut rep, problems);
        rep
    }
}

impl Tool {
    /// Starts `<exe> <cmd> --run DIR` and waits for its `ready` line.
    fn start(exe: &Path, cmd: &str, run_dir: &Path, what: &'static str) -> Result<Tool, String> {
        Tool::start_with(exe, cmd, &[], run_dir, what)
    }

    /// Starts `<exe> <cmd> ARGS --run DIR` and waits for its `ready` line.
    fn start_with(
        exe: &Path,
        cmd: &str,
        args: &[&str],
        run_dir: &Path,
        what: &'static str,
    ) -> Result<Tool, String> {
        let mut child = Command::new(exe)
            .arg(cmd)
            .args(args)
            .arg("--run")
            .arg(run_dir)
            .env(crate::clock::ENV, crate::clock::env_value())
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| format!("cannot start {what} ({}): {e}", exe.display()))?;
        let stdout = child.stdout.take().expect("piped stdout");
        let stderr = child.stderr.take().expect("piped stderr");
        let last_err = std::sync::Arc::new(std::sync::Mutex::new(String::new()));
        let keep = last_err.clone();
        std::thread::spawn(move || {
            // Drained to the end whatever happens to the supervisor's own stderr: a tool
            // that cannot write its stderr would block.
            for bytes in BufReader::new(stderr).split(b'\n').map_while(Result::ok) {
                let line = String::from_utf8_lossy(&bytes);
                let _ = writeln!(std::io::stderr(), "{line}");
                if !line.trim().is_empty() {
                    *keep.lock().unwrap_or_else(|e| e.into_inner()) = line.into_owned();
                }
            }
        });
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            let mut line = String::new();
            let _ = BufReader::new(stdout).read_line(&mut line);
            let _ = tx.send(line);
        });
        let stdin = child.stdin.take();
        let mut r = Tool {
            what,
            child,
            stdin,
            last_err,
        };
        match rx.recv_timeout(READY_TIMEOUT) {
            Ok(line) if line.trim() == "ready" => Ok(r),
            Ok(_) => {
                let why = r.exit_text();
                Err(format!("{what} failed before it was ready ({why})"))
            }
            Err(_) => {
                r.kill();
                Err(format!(
                    "{what} was not ready within {} s; killed",
                    READY_TIMEOUT.as_secs()
                ))
            }
        }
    }

    /// How it ended, with the last line of its standard error.
    fn exit_text(&mut self) -> String {
        let status = match self.child.wait() {
            Ok(s) => s.to_string(),
            Err(e) => e.to_string(),
        };
        // The reader thread passes the last lines on as the pipe closes.
        std::thread::sleep(Duration::from_millis(50));
        match self
            .last_err
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .as_str()
        {
            "" => status,
            said => format!("{status}: {said}"),
        }
    }

    fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// Closes its standard input and waits for it to end; what went wrong.
    fn close(mut self) -> Vec<String> {
        let what = self.what;
        drop(self.stdin.take());
        let start = Instant::now();
        let mut problems = vec![];
        loop {
            match self.child.try_wait() {
                Ok(Some(s)) if s.success() => break,
                Ok(Some(s)) => {
                    std::thread::sleep(Duration::from_millis(50));
                    let said = self
                        .last_err
                        .lock()
                        .unwrap_or_else(|e| e.into_inner())
                        .clone();
                    problems.push(match said.is_empty() {
                        true => format!("{what} failed ({s})"),
                        false => format!("{what} failed ({s}): {said}"),
                    });
                    break;
                }
                Ok(None) if start.elapsed() > CLOSE_TIMEOUT => {
                    self.kill();
                    problems.push(format!(
                        "{what} did not finish within {} s and was killed",
                        CLOSE_TIMEOUT.as_secs()
                    ));
                    break;
                }
                Ok(None) => std::thread::sleep(Duration::from_millis(10)),
                Err(e) => {
                    problems.push(format!("cannot wait for {what}: {e}"));
                    break;
                }
            }
        }
        problems
    }
}
