//! A campaign on a real Slurm: the test starts a one-node Slurm of its own (munged, slurmctld
//! and slurmd with its own configuration, ports and directories, stopped at the end even on
//! failure), runs the smallest shipped campaign as a job array of 4 tasks with its merge as a
//! dependent job (`flightloop campaign --slurm`), and checks that the merged report has the
//! same runs, trajectory digests and verdict as the campaign flown on this machine alone.
//!
//! Slurm needs its packages (`apt-get install slurm-wlm munge`) and root. Without them the
//! test says so; with FLIGHTLOOP_REQUIRE_SLURM=1 (set by .ci/run, which installs them) it
//! fails, so CI runs it.

mod common;

use common::{exe, free_tcp_port, tmp};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

/// A one-node Slurm, stopped when dropped.
struct Slurm {
    dir: PathBuf,
    conf: PathBuf,
    /// The munged this test started (None: one was running).
    munged: Option<u32>,
}

impl Drop for Slurm {
    fn drop(&mut self) {
        let _ = Command::new("scancel")
            .env("SLURM_CONF", &self.conf)
            .args(["--user", "root"])
            .output();
        let mut pids: Vec<i32> = ["slurmd.pid", "slurmctld.pid"]
            .iter()
            .filter_map(|f| std::fs::read_to_string(self.dir.join(f)).ok())
            .filter_map(|p| p.trim().parse().ok())
            .collect();
        pids.extend(self.munged.map(|p| p as i32));
        // Gone, or a zombie (a daemon's parent here is init, which may not reap it).
        let alive = |p: i32| {
            std::fs::read_to_string(format!("/proc/{p}/stat"))
                .ok()
                .and_then(|s| s.rsplit_once(") ").map(|(_, r)| !r.starts_with('Z')))
                .unwrap_or(false)
        };
        for &p in &pids {
            // SAFETY: a signal to a daemon this test started.
            unsafe { libc::kill(p, libc::SIGTERM) };
        }
        let t0 = Instant::now();
        while pids.iter().any(|&p| alive(p)) && t0.elapsed() < Duration::from_secs(10) {
            std::thread::sleep(Duration::from_millis(100));
        }
        for &p in pids.iter().filter(|&&p| alive(p)) {
            // SAFETY: as above.
            unsafe { libc::kill(p, libc::SIGKILL) };
        }
    }
}

fn installed(cmd: &str) -> bool {
    ["/usr/sbin", "/usr/bin", "/sbin", "/bin"]
        .iter()
        .any(|d| Path::new(d).join(cmd).exists())
}

/// Why this machine cannot run a Slurm of the test's own, if it cannot.
fn cannot() -> Option<String> {
    // SAFETY: reading this process's effective uid.
    if unsafe { libc::geteuid() } != 0 {
        return Some("not root (slurmd runs the tasks as root here)".into());
    }
    let missing: Vec<&str> = ["munged", "slurmctld", "slurmd", "sbatch", "squeue"]
        .into_iter()
        .filter(|c| !installed(c))
        .collect();
    (!missing.is_empty()).then(|| {
        format!(
            "{} not installed (apt-get install slurm-wlm munge)",
            missing.join(", ")
        )
    })
}

fn host() -> String {
    let o = Command::new("hostname").arg("-s").output().unwrap();
    String::from_utf8_lossy(&o.stdout).trim().to_string()
}

/// munged as Slurm's recipe wants it: /run/munge owned by munge, its key there (made when
/// missing), started as the munge user unless one runs. Its pid when this test started it.
fn start_munge() -> Option<u32> {
    let running = Command::new("munge")
        .arg("-n")
        .output()
        .is_ok_and(|o| o.status.success());
    if running {
        return None;
    }
    std::fs::create_dir_all("/run/munge").unwrap();
    let sh = |c: &str| {
        let o = Command::new("sh").args(["-c", c]).output().unwrap();
        assert!(
            o.status.success(),
            "{c}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
    };
    sh("chown munge:munge /run/munge && chmod 755 /run/munge");
    if !Path::new("/etc/munge/munge.key").exists() {
        sh("mungekey --create --keyfile /etc/munge/munge.key && chown munge:munge /etc/munge/munge.key && chmod 400 /etc/munge/munge.key");
    }
    sh("runuser -u munge -- /usr/sbin/munged");
    let pid = std::fs::read_to_string("/run/munge/munged.pid")
        .ok()
        .and_then(|p| p.trim().parse().ok());
    assert!(
        pid.is_some(),
        "munged started but wrote no /run/munge/munged.pid"
    );
    pid
}

impl Slurm {
    /// Starts munged (if none runs), slurmctld and slurmd on ports of their own, and waits
    /// until the node takes jobs.
    fn start(dir: &Path) -> Slurm {
        let munged = start_munge();
        for d in ["state", "spool"] {
            std::fs::create_dir_all(dir.join(d)).unwrap();
        }
        let (h, d) = (host(), dir.display());
        let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
        let conf = dir.join("slurm.conf");
        std::fs::write(
            &conf,
            format!(
                "ClusterName=fltest\nSlurmctldHost={h}(127.0.0.1)\nSlurmUser=root\nSlurmdUser=root\n\
                 SlurmctldPort={}\nSlurmdPort={}\nAuthType=auth/munge\n\
                 ProctrackType=proctrack/linuxproc\nTaskPlugin=task/none\n\
                 SelectType=select/cons_tres\nSelectTypeParameters=CR_Core\n\
                 SchedulerType=sched/backfill\nMpiDefault=none\nReturnToService=2\n\
                 StateSaveLocation={d}/state\nSlurmdSpoolDir={d}/spool\n\
                 SlurmctldPidFile={d}/slurmctld.pid\nSlurmdPidFile={d}/slurmd.pid\n\
                 SlurmctldLogFile={d}/slurmctld.log\nSlurmdLogFile={d}/slurmd.log\n\
                 JobCompType=jobcomp/none\n\
                 NodeName={h} NodeAddr=127.0.0.1 CPUs={cpus} State=UNKNOWN\n\
                 PartitionName=flightloop Nodes=ALL Default=YES MaxTime=INFINITE State=UP\n",
                free_tcp_port(),
                free_tcp_port(),
            ),
        )
        .unwrap();
        let s = Slurm {
            dir: dir.to_path_buf(),
            conf: conf.clone(),
            munged,
        };
        for daemon in ["slurmctld", "slurmd"] {
            let o = Command::new(daemon).arg("-f").arg(&conf).output().unwrap();
            assert!(
                o.status.success(),
                "{daemon}: {}",
                String::from_utf8_lossy(&o.stderr)
            );
        }
        let up = Instant::now();
        loop {
            let o = s.cmd("sinfo").args(["-h", "-o", "%t"]).output().unwrap();
            let state = String::from_utf8_lossy(&o.stdout).trim().to_string();
            if state == "idle" {
                return s;
            }
            assert!(
                up.elapsed() < Duration::from_secs(60),
                "the node is {state:?}, not idle, after 60 s; slurmctld.log:\n{}",
                std::fs::read_to_string(dir.join("slurmctld.log")).unwrap_or_default()
            );
            std::thread::sleep(Duration::from_millis(300));
        }
    }

    /// `cmd` against this Slurm.
    fn cmd(&self, cmd: &str) -> Command {
        let mut c = Command::new(cmd);
        c.env("SLURM_CONF", &self.conf);
        c
    }

    /// `flightloop campaign FILE --slurm --array-size 4 --out OUT ARGS` against this Slurm.
    fn campaign(&self, file: &str, out: &Path, args: &[&str]) -> std::process::Output {
        self.cmd(exe())
            .args(["campaign", file, "--slurm", "--array-size", "4", "--out"])
            .arg(out)
            .args(args)
            .output()
            .unwrap()
    }

    /// Waits until none of `jobs` is queued or running (at most `limit`).
    fn wait_done(&self, jobs: &[&str], limit: Duration) {
        let t0 = Instant::now();
        loop {
            let o = self
                .cmd("squeue")
                .args(["-h", "-j", &jobs.join(","), "-o", "%i %t"])
                .output()
                .unwrap();
            let left = String::from_utf8_lossy(&o.stdout).trim().to_string();
            if left.is_empty() {
                return;
            }
            assert!(
                t0.elapsed() < limit,
                "jobs still queued after {limit:?}: {left}"
            );
            std::thread::sleep(Duration::from_millis(500));
        }
    }
}

fn json_of(o: &std::process::Output, what: &str) -> serde_json::Value {
    assert!(
        o.status.success(),
        "{what}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_slice(&o.stdout).unwrap_or_else(|e| {
        panic!(
            "{what}: not JSON ({e}): {}",
            String::from_utf8_lossy(&o.stdout)
        )
    })
}

/// (index, trajectory digest, pass) of every run of a campaign report.
fn runs_of(r: &serde_json::Value) -> Vec<(u64, String, Option<bool>)> {
    let mut v: Vec<(u64, String, Option<bool>)> = r["runs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| {
            (
                x["spec"]["index"].as_u64().unwrap(),
                x["digest"].as_str().unwrap().to_string(),
                x["pass"].as_bool(),
            )
        })
        .collect();
    v.sort();
    v
}

#[test]
fn a_campaign_as_a_slurm_job_array_merges_into_the_one_machine_report() {
    if let Some(why) = cannot() {
        assert!(
            std::env::var_os("FLIGHTLOOP_REQUIRE_SLURM").is_none(),
            "FLIGHTLOOP_REQUIRE_SLURM is set and Slurm cannot start here: {why}"
        );
        eprintln!("not run: Slurm cannot start here: {why}");
        return;
    }
    let dir = tmp("slurm");
    let file = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/configs/campaigns/attitude-gain.toml"
    );
    // On this machine alone first.
    let alone = Command::new(exe())
        .args(["campaign", file, "--jobs", "2", "--json", "--out"])
        .arg(dir.join("alone"))
        .output()
        .unwrap();
    let alone = json_of(&alone, "the campaign on this machine");
    let slurm = Slurm::start(&dir.join("slurm"));
    // The scripts only: nothing is submitted.
    let dry = slurm.campaign(file, &dir.join("dry"), &["--dry-run"]);
    assert!(
        dry.status.success(),
        "{}",
        String::from_utf8_lossy(&dry.stderr)
    );
    let text = String::from_utf8_lossy(&dry.stdout);
    assert!(
        text.contains("#SBATCH --array=0-3") && text.contains("campaign merge"),
        "{text}"
    );
    assert!(!dir.join("dry/shards").exists(), "a dry run ran a shard");
    // The array of 4 shards and the merge after it.
    let sub = slurm.campaign(file, &dir.join("cluster"), &["--jobs", "1", "--json"]);
    let sub = json_of(&sub, "campaign --slurm");
    let (a, m) = (
        sub["array_job"].as_str().unwrap().to_string(),
        sub["merge_job"].as_str().unwrap().to_string(),
    );
    slurm.wait_done(&[&a, &m], Duration::from_secs(600));
    for i in 0..4 {
        assert!(
            dir.join(format!("cluster/shards/{i}/campaign.json"))
                .exists(),
            "task {i} wrote no shard; its log:\n{}",
            std::fs::read_to_string(dir.join(format!("cluster/slurm/task-{i}.log")))
                .unwrap_or_default()
        );
    }
    let merged_json = dir.join("cluster/slurm/merged.json");
    let merged: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&merged_json).unwrap_or_else(|e| {
            panic!(
                "{}: {e}; the merge's log:\n{}",
                merged_json.display(),
                std::fs::read_to_string(dir.join("cluster/slurm/merge.log")).unwrap_or_default()
            )
        }))
        .unwrap();
    // The same runs, each the same trajectory, and the same verdict.
    assert_eq!(runs_of(&merged), runs_of(&alone));
    assert_eq!(runs_of(&alone).len(), 8);
    for k in ["planned", "done", "passed", "failed", "errors"] {
        assert_eq!(merged[k], alone[k], "{k}");
    }
    assert!(dir.join("cluster/merged/campaign.json").exists());
}
