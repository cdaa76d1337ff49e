//! The recorder child of a run: `<exe> record --run DIR`, started before the loops (it says
//! `ready` once it subscribes to every topic) and closed after the report (its standard input
//! closes; it writes `recording.json` and exits).

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use crate::report::Recording;

/// How long the recorder may take to subscribe to every topic.
const READY_TIMEOUT: Duration = Duration::from_secs(20);
/// How long it may take to write its last samples, the channels at the end and the
/// attachments.
const CLOSE_TIMEOUT: Duration = Duration::from_secs(120);

/// A running recorder.
pub(super) struct Recorder {
    child: Child,
    stdin: Option<ChildStdin>,
}

impl Recorder {
    /// Starts the recorder and waits until it has subscribed to every topic.
    pub(super) fn start(exe: &Path, run_dir: &Path) -> Result<Recorder, String> {
        let mut child = Command::new(exe)
            .arg("record")
            .arg("--run")
            .arg(run_dir)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .spawn()
            .map_err(|e| format!("cannot start the recorder ({}): {e}", exe.display()))?;
        let stdout = child.stdout.take().expect("piped stdout");
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            let mut line = String::new();
            let _ = BufReader::new(stdout).read_line(&mut line);
            let _ = tx.send(line);
        });
        let stdin = child.stdin.take();
        let mut r = Recorder { child, stdin };
        match rx.recv_timeout(READY_TIMEOUT) {
            Ok(line) if line.trim() == "ready" => Ok(r),
            Ok(_) => {
                let why = r.exit_text();
                Err(format!("the recorder failed before it was ready ({why})"))
            }
            Err(_) => {
                r.kill();
                Err(format!(
                    "the recorder was not ready within {} s; killed",
                    READY_TIMEOUT.as_secs()
                ))
            }
        }
    }

    fn exit_text(&mut self) -> String {
        match self.child.wait() {
            Ok(s) => s.to_string(),
            Err(e) => e.to_string(),
        }
    }

    fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// Closes the recording (every loop has ended and the report is written) and returns what
    /// it says it wrote; a recorder that failed or had to be killed gives a recording with the
    /// problem named.
    pub(super) fn close(mut self, run_dir: &Path) -> Recording {
        drop(self.stdin.take());
        let start = Instant::now();
        let mut problems = vec![];
        loop {
            match self.child.try_wait() {
                Ok(Some(s)) if s.success() => break,
                Ok(Some(s)) => {
                    problems.push(format!("the recorder failed ({s}); its stderr says why"));
                    break;
                }
                Ok(None) if start.elapsed() > CLOSE_TIMEOUT => {
                    self.kill();
                    problems.push(format!(
                        "the recorder did not finish within {} s and was killed: run.mcap has no summary",
                        CLOSE_TIMEOUT.as_secs()
                    ));
                    break;
                }
                Ok(None) => std::thread::sleep(Duration::from_millis(10)),
                Err(e) => {
                    problems.push(format!("cannot wait for the recorder: {e}"));
                    break;
                }
            }
        }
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
