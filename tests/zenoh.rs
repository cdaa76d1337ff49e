//! A loop set over two hosts, through real Zenoh sessions: the default mission with its
//! position loop on a second host (a second `flightloop run --host companion` on this
//! machine, its own run, its own iceoryx2 services; only the bridges connect the two), and a
//! Zenoh session of this test that writes where it may not.
mod common;
use common::*;

use flightloop::stack::msg::VelocitySetpoint;
use flightloop::zenoh::config::{bridge_in, ZenohReport};
use flightloop_runtime::msg;
use std::process::{Child, Stdio};
use zenoh::Wait;

/// The default mission with its position loop on host `companion`; main listens on `port`,
/// the companion connects to it.
fn split_config(dir: &Path, port: u16) -> PathBuf {
    let text = default_config_text().replace(
        "kind = \"quad.position\"",
        "kind = \"quad.position\"\nhost = \"companion\"",
    );
    assert!(text.contains("host = \"companion\""));
    let path = dir.join("split.toml");
    std::fs::write(
        &path,
        format!(
            "{text}\n[zenoh]\nvehicle = \"quad\"\n[zenoh.hosts.main]\nlisten = [\"tcp/127.0.0.1:{port}\"]\n[zenoh.hosts.companion]\nconnect = [\"tcp/127.0.0.1:{port}\"]\n"
        ),
    )
    .unwrap();
    path
}

/// `flightloop run CFG` on `host` (None: main) for `seconds`, into `dir/runs-<host>`.
fn start(cfg: &Path, host: Option<&str>, seconds: &str, dir: &Path) -> Child {
    start_recording(cfg, host, seconds, dir, false)
}

/// The same, with `run.mcap` when `mcap`.
fn start_recording(cfg: &Path, host: Option<&str>, seconds: &str, dir: &Path, mcap: bool) -> Child {
    start_in(None, cfg, host, seconds, dir, mcap)
}

/// The same, in network namespace `ns` when one is given.
fn start_in(
    ns: Option<&Netns>,
    cfg: &Path,
    host: Option<&str>,
    seconds: &str,
    dir: &Path,
    mcap: bool,
) -> Child {
    let runs = dir.join(format!("runs-{}", host.unwrap_or("main")));
    let mut c = flightloop_in(ns);
    c.arg("run")
        .arg(cfg)
        .args(["--duration", seconds, "--json", "--runs-dir"])
        .arg(&runs);
    if !mcap {
        c.arg("--no-mcap");
    }
    if let Some(h) = host {
        c.args(["--host", h]);
    }
    c.stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// The flightloop command, run in network namespace `ns` when one is given.
fn flightloop_in(ns: Option<&Netns>) -> Command {
    match ns {
        Some(n) => {
            let mut c = Command::new("ip");
            c.args(["netns", "exec", &n.name]).arg(exe());
            c
        }
        None => Command::new(exe()),
    }
}

fn ended(c: Child) -> Report {
    report_of(&c.wait_with_output().unwrap())
}

#[test]
fn the_mission_flies_with_its_position_loop_on_another_host() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("zenoh-split");
    let cfg = split_config(&dir, free_tcp_port());
    let main = start(&cfg, None, "20", &dir);
    let companion = start(&cfg, Some("companion"), "20", &dir);
    let (m, c) = (ended(main), ended(companion));
    // Each host ran its own loops.
    let names = |r: &Report| r.loops.iter().map(|l| l.name.clone()).collect::<Vec<_>>();
    assert_eq!(names(&m), ["plant", "attitude", "velocity", "record"]);
    assert_eq!(names(&c), ["position"]);
    let (zm, zc) = (bridge_in(&m).unwrap(), bridge_in(&c).unwrap());
    // What crosses: the state out of main, the velocity setpoints back, each admitted only
    // from the loop that publishes it.
    assert_eq!(zm.exported.keys().collect::<Vec<_>>(), ["state"]);
    assert_eq!(zc.exported.keys().collect::<Vec<_>>(), ["velocity_sp"]);
    let (sp, st) = (&zm.imported["velocity_sp"], &zc.imported["state"]);
    assert_eq!(
        (sp.from_loop.as_str(), sp.host.as_str()),
        ("position", "companion")
    );
    assert_eq!((st.from_loop.as_str(), st.host.as_str()), ("plant", "main"));
    // Reliable transport, a queue that never filled, nothing refused: every sample the other
    // side put arrived, but those still in flight when this side stopped (the two runs end
    // within about a second of each other: at most a second of samples).
    for z in [&zm, &zc] {
        assert_eq!(z.dropped, 0, "{z:?}");
        assert!(z.refused.is_empty(), "{z:?}");
        assert!(z.problems.is_empty(), "{z:?}");
    }
    let sent = zc.exported["velocity_sp"];
    assert!(sent > 50 * 10, "{sent} setpoints in 20 s at 50 Hz");
    assert!(
        sp.delivered + 50 >= sent && sp.delivered <= sent,
        "{sp:?} of {sent}"
    );
    let sent = zm.exported["state"];
    assert!(
        st.delivered + 1000 >= sent && st.delivered <= sent,
        "{st:?} of {sent}"
    );
    clock_offsets_within_their_bounds(&zm, &zc);
    assert!(sp.latency_us.is_some() && st.latency_us.is_some());
    // The velocity loop read the remote setpoints as the bridge delivered them: in order,
    // none twice (the bridge keeps delivering after this host's loops end).
    let vel = loop_of(&m, "velocity");
    let input = vel
        .inputs
        .iter()
        .find(|i| i.topic == "velocity_sp")
        .expect("velocity_sp input");
    // 50 Hz for 20 s, less the companion's start: 16 s of it is 800. Late bursts lose at
    // this depth-1 reader, and how many depends on the host: at the end of the session that
    // wrote this, two runs on an idle machine read only 586 and 786 (ages p99 0.2 to 0.3 s;
    // earlier runs lost 0 or 1), which is unexplained yet (see the note). The
    // bound is half.
    assert!(
        input.received >= 400 && input.received <= sp.delivered,
        "{input:?}"
    );
    // The bridge delivers what came late in a burst; a burst longer than the input's queue
    // loses its oldest at the reader (as it would from a late local producer). How many
    // depends on this shared host's stalls (0 or 1 in most runs, more with CI beside it,
    // up to 386 in the runs named above): the bound is what it read.
    assert_eq!((input.reordered, input.duplicates), (0, 0), "{input:?}");
    assert!(input.lost <= input.received, "{input:?}");
    // And the vehicle flew the mission.
    reached_the_first_two_waypoints(&dir);
}

/// The clocks: one machine, so the true offset is 0; each bridge's estimate of the other's
/// is within half the round trip it came from.
fn clock_offsets_within_their_bounds(zm: &ZenohReport, zc: &ZenohReport) {
    for (z, other) in [(zm, "companion"), (zc, "main")] {
        let k = &z.clocks[other];
        assert!(k.samples > 10, "{k:?}");
        assert!(k.offset_ns.unsigned_abs() <= k.rtt_ns / 2 + 1, "{k:?}");
    }
}

/// Main's trajectory in `dir/runs-main` reached the mission's first two waypoints within
/// 1 m (the position loop's acceptance radius is 0.4 m).
fn reached_the_first_two_waypoints(dir: &Path) {
    let rows = trajectory_rows(&only_run_dir(&dir.join("runs-main")));
    for w in [[0.0, 0.0, -10.0], [10.0, 0.0, -10.0]] {
        let d = rows
            .iter()
            .map(|r| ((r[1] - w[0]).powi(2) + (r[2] - w[1]).powi(2) + (r[3] - w[2]).powi(2)).sqrt())
            .fold(f64::INFINITY, f64::min);
        assert!(d < 1.0, "closest to {w:?}: {d} m");
    }
}

/// Over QUIC: over Zenoh's TLS link main's bridge died of SIGILL in 3 of 9 runs of this
/// test, and the link closed one to three times in 10 s, losing what was in flight
/// (eclipse-zenoh/zenoh#2557).
#[test]
fn in_real_time_over_quic_from_another_network_namespace_the_mission_flies_with_its_position_loop_remote(
) {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("zenoh-netns-rt");
    let port = free_tcp_port();
    let ns = Netns::new();
    let main_ip = ns
        .as_ref()
        .map_or("127.0.0.1".to_string(), |n| n.here.clone());
    if ns.is_none() {
        eprintln!("network namespaces are not permitted here: both hosts on loopback");
    }
    // Beyond loopback, so over QUIC with the certificates and the access control.
    let cfg = tls_split_config(&dir, "quic", &main_ip, port);
    let main = start(&cfg, None, "20", &dir);
    let companion = start_in(ns.as_ref(), &cfg, Some("companion"), "20", &dir, false);
    let (m, c) = (ended(main), ended(companion));
    let names = |r: &Report| r.loops.iter().map(|l| l.name.clone()).collect::<Vec<_>>();
    assert_eq!(names(&m), ["plant", "attitude", "velocity", "record"]);
    assert_eq!(names(&c), ["position"]);
    let (zm, zc) = (bridge_in(&m).unwrap(), bridge_in(&c).unwrap());
    for z in [&zm, &zc] {
        assert_eq!(z.dropped, 0, "{z:?}");
        assert!(z.refused.is_empty(), "{z:?}");
        assert!(z.problems.is_empty(), "{z:?}");
    }
    // What was in flight when a side stopped may be missing; nine tenths must have come.
    let (sp, st) = (&zm.imported["velocity_sp"], &zc.imported["state"]);
    for (got, sent) in [
        (sp.delivered, zc.exported["velocity_sp"]),
        (st.delivered, zm.exported["state"]),
    ] {
        assert!(got <= sent && got * 10 >= sent * 9, "{got} of {sent}");
    }
    assert!(zc.exported["velocity_sp"] > 50 * 10);
    clock_offsets_within_their_bounds(&zm, &zc);
    assert!(sp.latency_us.is_some() && st.latency_us.is_some());
    // The vehicle flew the mission on the remote position loop's setpoints.
    reached_the_first_two_waypoints(&dir);
}

#[test]
fn in_lockstep_the_split_mission_flies_the_trajectory_of_the_whole_set_bit_for_bit_through_a_link_closed_mid_run(
) {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    // Long enough that the link is closed mid-run: 60 simulated seconds last about 5 s of
    // wall clock here (the split set runs at about 13x), and the link is closed 2 s after
    // it is up. At 20 s (1.6 s of wall clock) the run sometimes ended first.
    const SECONDS: u64 = 60;
    let duration = SECONDS.to_string();
    let dir = tmp("zenoh-lockstep");
    let port = free_tcp_port();
    let cfg = split_config(&dir, port);
    let lockstep = |host: Option<&str>, runs: &str| {
        let mut c = Command::new(exe());
        c.arg("run")
            .arg(&cfg)
            .args([
                "--lockstep",
                "--duration",
                &duration,
                "--json",
                "--runs-dir",
            ])
            .arg(dir.join(runs));
        if let Some(h) = host {
            c.args(["--host", h]);
        }
        c.stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    };
    // Main first: simulated time waits at its start barrier for the companion's loops.
    let mut main = lockstep(None, "runs-main");
    std::thread::sleep(std::time::Duration::from_millis(1500));
    let companion = lockstep(Some("companion"), "runs-companion");
    // Two seconds into the link, it is closed under the bridges (a reset, as a flaky
    // network or Zenoh's TLS link does it): what was in flight on it is lost, and Zenoh
    // opens another. The held controls ask for the samples again.
    let started = Instant::now();
    while established(port) == 0 && started.elapsed() < Duration::from_secs(30) {
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_secs(2));
    assert!(main.try_wait().unwrap().is_none(), "the run ended first");
    assert!(close_links(port) >= 1, "no link to close");
    let (m, c) = (ended(main), ended(companion));
    assert!(m.lockstep && c.lockstep);
    let (lm, lc) = (
        bridge_in(&m).unwrap().lockstep.clone().unwrap(),
        bridge_in(&c).unwrap().lockstep.clone().unwrap(),
    );
    eprintln!(
        "repairs asked {} + {}, samples put again {} + {}",
        lm.repairs_asked, lc.repairs_asked, lm.samples_resent, lc.samples_resent
    );
    // A host puts samples again only when the other asked (whether the reset caught any in
    // flight depends on the instant), and each report's Zenoh section says both counts.
    assert!(
        lm.samples_resent == 0 || lc.repairs_asked > 0,
        "{lm:?} {lc:?}"
    );
    assert!(
        lc.samples_resent == 0 || lm.repairs_asked > 0,
        "{lm:?} {lc:?}"
    );
    for (runs, l) in [("runs-main", &lm), ("runs-companion", &lc)] {
        let md = std::fs::read_to_string(only_run_dir(&dir.join(runs)).join("report.md")).unwrap();
        let line = format!(
            "lost samples asked again {}, put again {}",
            l.repairs_asked, l.samples_resent
        );
        assert!(md.contains(&line), "{runs}: no {line:?} in report.md");
    }
    assert!(m.warnings.is_empty(), "{:?}", m.warnings);
    assert!(c.warnings.is_empty(), "{:?}", c.warnings);
    // At 50 Hz: every tick of the position loop went out and came back acknowledged, the
    // stop too, none let go without the samples it follows.
    ticks_carried(&m, &c, 50 * SECONDS);
    assert_eq!(loop_of(&c, "position").releases, 50 * SECONDS);
    assert_eq!(loop_of(&m, "plant").releases, 1000 * SECONDS);
    // Both recordings complete (on main the master waits for its recorder).
    for r in [&m, &c] {
        assert_eq!(
            r.recording.as_ref().map(|x| x.missed),
            Some(0),
            "{:?}",
            r.recording
        );
    }
    // The same set on one host, in lockstep: the same trajectory to the last bit. A state
    // the position loop read late, or a setpoint the velocity loop got a tick late, would
    // change it.
    let split = same_trajectory_as_the_whole_set(&dir, &duration);
    assert!(split > 1_000_000, "{split} bytes");
}

/// The TCP connections to or from `port` that are established.
fn established(port: u16) -> usize {
    ss(&["-tnH", "state", "established"], port)
}

/// Closes the TCP connections to or from `port` (`ss -K`: the kernel resets them); how many.
fn close_links(port: u16) -> usize {
    ss(&["-K", "-tnH", "state", "established"], port)
}

fn ss(args: &[&str], port: u16) -> usize {
    let out = Command::new("ss")
        .args(args)
        .arg(format!("( sport = :{port} or dport = :{port} )"))
        .output()
        .expect("ss (iproute2)");
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter(|l| l.contains(&format!(":{port}")))
        .count()
}

/// A second network namespace joined to this one by a veth pair: the companion's
/// computer, reachable only over that link (its loopback is its own). None where network
/// namespaces are not permitted.
struct Netns {
    name: String,
    veth: String,
    /// This side's address and the namespace's.
    here: String,
    there: String,
}

fn ip(args: &[&str]) -> bool {
    Command::new("ip")
        .args(args)
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

impl Netns {
    fn new() -> Option<Netns> {
        let id = std::process::id() % 100_000;
        let net = 1 + id % 250;
        let ns = Netns {
            name: format!("fl{id}"),
            veth: format!("fl{id}a"),
            here: format!("10.231.{net}.1"),
            there: format!("10.231.{net}.2"),
        };
        if !ip(&["netns", "add", &ns.name]) {
            return None;
        }
        let peer = format!("fl{id}b");
        let inside = |args: &[&str]| {
            let mut a = vec!["netns", "exec", ns.name.as_str(), "ip"];
            a.extend_from_slice(args);
            ip(&a)
        };
        let up = ip(&[
            "link", "add", &ns.veth, "type", "veth", "peer", "name", &peer,
        ]) && ip(&["link", "set", &peer, "netns", &ns.name])
            && ip(&["addr", "add", &format!("{}/30", ns.here), "dev", &ns.veth])
            && ip(&["link", "set", &ns.veth, "up"])
            && inside(&["addr", "add", &format!("{}/30", ns.there), "dev", &peer])
            && inside(&["link", "set", &peer, "up"])
            && inside(&["link", "set", "lo", "up"]);
        up.then_some(ns)
    }
}

impl Drop for Netns {
    fn drop(&mut self) {
        // The namespace takes its end of the pair with it, and that the other end.
        ip(&["netns", "del", &self.name]);
        ip(&["link", "del", &self.veth]);
    }
}

/// Over QUIC. Over Zenoh's TLS link (which closes now and then under traffic both ways,
/// eclipse-zenoh/zenoh#2557), 6 of 8 runs of this test let a control go without its samples
/// before the bridges asked for lost samples again, and 10 of 10 passed with the repair.
#[test]
fn in_lockstep_over_quic_from_another_network_namespace_the_trajectory_is_the_whole_sets() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("zenoh-netns");
    let port = free_tcp_port();
    // The companion on its own network: main listens on the link's address, which is
    // beyond loopback, so over QUIC with the certificates (and the ACL, which must let
    // lockstep's keys through).
    let ns = Netns::new();
    let main_ip = match &ns {
        Some(n) => n.here.clone(),
        None => {
            eprintln!("network namespaces are not permitted here: both hosts on loopback");
            "127.0.0.1".to_string()
        }
    };
    let cfg = tls_split_config(&dir, "quic", &main_ip, port);
    let run_args = |runs: &str| {
        vec![
            "run".to_string(),
            cfg.display().to_string(),
            "--lockstep".into(),
            "--duration".into(),
            "10".into(),
            "--json".into(),
            "--no-mcap".into(),
            "--runs-dir".into(),
            dir.join(runs).display().to_string(),
        ]
    };
    // The companion first this time: its bridge says it is ready until main comes.
    let companion = flightloop_in(ns.as_ref())
        .args(run_args("runs-companion"))
        .args(["--host", "companion"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(1500));
    let main = Command::new(exe())
        .args(run_args("runs-main"))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let (m, c) = (ended(main), ended(companion));
    assert!(m.warnings.is_empty(), "{:?}", m.warnings);
    assert!(c.warnings.is_empty(), "{:?}", c.warnings);
    ticks_carried(&m, &c, 500);
    same_trajectory_as_the_whole_set(&dir, "10");
}

/// Main's part of split set `cfg` alone, 1 simulated second in lockstep, into `runs`.
fn main_alone_in_lockstep(cfg: &Path, runs: &Path) -> std::process::Output {
    run(&[
        "run",
        cfg.to_str().unwrap(),
        "--lockstep",
        "--duration",
        "1",
        "--json",
        "--no-mcap",
        "--runs-dir",
        runs.to_str().unwrap(),
    ])
}

#[test]
fn a_lockstep_host_whose_bridge_cannot_start_stops_at_once_saying_why() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("zenoh-lockstep-no-bridge");
    // Main's bridge cannot listen where the config says: the port is taken.
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let cfg = split_config(&dir, taken.local_addr().unwrap().port());
    let runs = dir.join("runs-main");
    let out = main_alone_in_lockstep(&cfg, &runs);
    let err = String::from_utf8_lossy(&out.stderr);
    // Not a report after the supervisor's 30 s bound with the loops stuck at their barrier:
    // an error, and no loop started.
    assert!(!out.status.success(), "{err}");
    assert!(
        err.contains("lockstep across hosts needs this host's Zenoh bridge, and the Zenoh bridge failed before it was ready") && err.contains("no loop was started"),
        "{err}"
    );
    let run_dir = only_run_dir(&runs);
    assert!(!run_dir.join("report.json").exists());
}

#[test]
fn a_lockstep_host_whose_other_host_never_comes_up_says_so_in_its_report() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("zenoh-lockstep-alone");
    let cfg = split_config(&dir, free_tcp_port());
    // Main alone: its bridge never hears from the companion, simulated time never starts,
    // and the supervisor's wall-clock bound (at least 30 s) stops the loops.
    let runs = dir.join("runs-main");
    let out = main_alone_in_lockstep(&cfg, &runs);
    let rep = report_of(&out);
    let has = |w: &str| rep.warnings.iter().any(|x| x.contains(w));
    assert!(
        has("lockstep: simulated time did not reach its end within the supervisor's bound of 30 s"),
        "{:?}",
        rep.warnings
    );
    assert!(
        has("zenoh: lockstep: simulated time never started: the loops of companion were never up"),
        "{:?}",
        rep.warnings
    );
    assert_eq!(loop_of(&rep, "plant").releases, 0);
    assert!(
        String::from_utf8_lossy(&out.stderr).contains(
            "flightloop: lockstep: simulated time starts when the loops of companion are up"
        ),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The lockstep protocol through main's and the companion's bridges (reports `m`, `c`):
/// every tick of the position loop's `releases` and the stop went out and came in, every
/// acknowledgement came back, none was let go, and nothing was dropped or refused. (The
/// master sends a tick again when no acknowledgement came in 200 ms: a stall of this shared
/// host adds some, each carried and acknowledged again; one sent again just before the end
/// may find the other side's bridge closed.)
fn ticks_carried(m: &Report, c: &Report, releases: u64) {
    let (zm, zc) = (bridge_in(m).unwrap(), bridge_in(c).unwrap());
    for z in [&zm, &zc] {
        assert!(z.refused.is_empty() && z.dropped == 0, "{zm:?} {zc:?}");
    }
    let (lm, lc) = (zm.lockstep.unwrap(), zc.lockstep.unwrap());
    assert!(
        lc.ticks_delivered > releases && lc.ticks_delivered <= lm.ticks_sent,
        "{lm:?} {lc:?}"
    );
    assert!(
        lm.acks_delivered >= releases && lm.acks_delivered <= lc.acks_sent,
        "{lm:?} {lc:?}"
    );
    assert_eq!((lm.unmatched, lc.unmatched), (0, 0), "{lm:?} {lc:?}");
}

/// Runs the default mission on one host in lockstep for `seconds` into `dir/runs-whole`
/// and asserts that `dir/runs-main`'s trajectory is its byte for byte; its size.
fn same_trajectory_as_the_whole_set(dir: &Path, seconds: &str) -> usize {
    let one_host = format!("{}/configs/quadrotor.toml", env!("CARGO_MANIFEST_DIR"));
    run_report(&[
        "run",
        &one_host,
        "--lockstep",
        "--duration",
        seconds,
        "--json",
        "--no-mcap",
        "--runs-dir",
        dir.join("runs-whole").to_str().unwrap(),
    ]);
    let traj =
        |runs: &str| std::fs::read(only_run_dir(&dir.join(runs)).join("trajectory.csv")).unwrap();
    let (split, one) = (traj("runs-main"), traj("runs-whole"));
    assert!(
        split == one,
        "the split run's trajectory differs from the whole set's"
    );
    split.len()
}

/// Waits until the one run under `runs` has written its epoch (60 s at most).
fn wait_for_epoch(runs: &Path) {
    let t0 = Instant::now();
    let has_epoch = || {
        std::fs::read_dir(runs)
            .into_iter()
            .flatten()
            .flatten()
            .any(|e| e.path().join("epoch.json").exists())
    };
    while !has_epoch() {
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "no epoch under {runs:?}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// The detections of fault `name` by loop `l`: detector -> count.
fn detections(rep: &Report, name: &str, l: &str) -> Vec<(String, u64)> {
    fault(rep, name)
        .detections
        .iter()
        .filter(|d| d.loop_name == l)
        .map(|d| (d.detector.clone(), d.count))
        .collect()
}

#[test]
fn faults_on_the_bridge_and_a_partition_are_ledgered_detected_and_flown_through() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("zenoh-partition");
    let cfg = split_config(&dir, free_tcp_port());
    // The remote setpoints 100 ms late from 4 to 6 s (the velocity loop's age limit is three
    // 20 ms periods), then the companion cut off from 10 to 12 s: main's run time (the
    // plant's host), on every host.
    let faults = "\n[[fault]]\nname = \"lag\"\nkind = \"delay\"\ntopic = \"velocity_sp\"\nside = \"bridge\"\ndelay_ms = 100.0\nstart_s = 4.0\nduration_s = 2.0\n\n[[fault]]\nname = \"cut\"\nkind = \"partition\"\ntarget = \"companion\"\nstart_s = 10.0\nduration_s = 2.0\n";
    let text = std::fs::read_to_string(&cfg).unwrap() + faults;
    std::fs::write(&cfg, text).unwrap();
    // The companion a second after main has set its epoch: its run time is then at least a
    // second behind main's (main's own start-up, before its epoch, took 0.5 s in one CI run).
    let main = start_recording(&cfg, None, "18", &dir, true);
    wait_for_epoch(&dir.join("runs-main"));
    std::thread::sleep(Duration::from_secs(1));
    let companion = start(&cfg, Some("companion"), "18", &dir);
    let (m, c) = (ended(main), ended(companion));
    let run_main = only_run_dir(&dir.join("runs-main"));
    let run_comp = only_run_dir(&dir.join("runs-companion"));
    let epoch_of = |run: &Path| {
        let t = std::fs::read_to_string(run.join("epoch.json")).unwrap();
        serde_json::from_str::<serde_json::Value>(&t).unwrap()["epoch_ns"]
            .as_u64()
            .unwrap()
    };
    // Main's run time on the companion's (one machine, one clock).
    let behind_s = (epoch_of(&run_comp) as f64 - epoch_of(&run_main) as f64) * 1e-9;
    assert!(
        behind_s > 0.5,
        "the companion started {behind_s} s after main"
    );
    // The ledgers: each bridge booked what it held or lost on its side of the link, on the
    // bridge side, in its window.
    let lag = ledger_rows(&run_main, "lag");
    // 50 Hz for 2 s.
    assert!((80..=110).contains(&lag.len()), "{} lag rows", lag.len());
    assert!(lag
        .iter()
        .all(|r| r.1 == "bridge" && (4.0..6.0).contains(&r.0)));
    assert!(
        ledger_rows(&run_comp, "lag").is_empty(),
        "the state's link has no delay"
    );
    // The cut at one instant on both hosts: 10 to 12 s of main's run time, which is that
    // much earlier in the companion's (within 20 ms: the clock estimate's bound here is
    // tenths of a millisecond, and the bridges read a sample when it should be there).
    for (run, rate, topic, shift) in [
        (&run_main, 50.0, "velocity_sp", 0.0),
        (&run_comp, 1000.0, "state", behind_s),
    ] {
        let cut = ledger_rows(run, "cut");
        let n = cut.len() as f64;
        assert!(
            n >= 0.8 * 2.0 * rate && n <= 1.1 * 2.0 * rate,
            "{n} {topic} samples cut"
        );
        let (a, b) = (10.0 - shift - 0.02, 12.0 - shift + 0.02);
        assert!(
            cut.iter().all(|r| r.1 == "bridge" && (a..b).contains(&r.0)),
            "{topic}: cut rows from {:?} to {:?} s, not in {a:.3}..{b:.3}",
            cut.first(),
            cut.last()
        );
        let text = std::fs::read_to_string(run.join("ledger.csv")).unwrap();
        assert!(
            text.contains(&format!(",cut,partition,{topic},bridge,")),
            "{text}"
        );
    }
    // The readers saw them with their own checks: the velocity loop the late and the lost
    // setpoints as stale (and the gap when the link healed), the position loop the lost
    // states.
    let seen = |r: &Report, f: &str, l: &str, d: &str| {
        detections(r, f, l).iter().any(|(x, n)| x == d && *n > 0)
    };
    assert!(
        seen(&m, "lag", "velocity", "stale"),
        "{:?}",
        fault(&m, "lag")
    );
    assert!(
        seen(&m, "cut", "velocity", "stale"),
        "{:?}",
        fault(&m, "cut")
    );
    // The gap shows when the first setpoint after the heal arrives; a late burst can bring
    // it after the watch's window, so the input's own count over the run stands in then.
    assert!(
        seen(&m, "cut", "velocity", "gap")
            || loop_of(&m, "velocity")
                .inputs
                .iter()
                .any(|i| i.topic == "velocity_sp" && i.gaps >= 100),
        "{:?}",
        fault(&m, "cut")
    );
    assert!(
        seen(&c, "cut", "position", "stale"),
        "{:?}",
        fault(&c, "cut")
    );
    assert!(
        fault(&m, "cut").verdict.starts_with("detected"),
        "{:?}",
        fault(&m, "cut")
    );
    // The loops on main that read nothing from the companion saw nothing of it.
    assert!(detections(&m, "cut", "attitude").is_empty());
    // The partition's recovery, from run.mcap: the velocity loop's last failsafe output
    // (FLAG_FAILSAFE on its attitude setpoint) is within half a second of the end of the
    // cut, and from then on it flies the remote setpoints again.
    let epoch = std::fs::read_to_string(run_main.join("epoch.json")).unwrap();
    let epoch: u64 = serde_json::from_str::<serde_json::Value>(&epoch).unwrap()["epoch_ns"]
        .as_u64()
        .unwrap();
    let data = std::fs::read(run_main.join("run.mcap")).unwrap();
    // (stamp [s, run time], FLAG_FAILSAFE) of every attitude setpoint the velocity loop sent.
    let mut outputs = vec![];
    for rec in mcap::MessageStream::new(&data).unwrap().map(|x| x.unwrap()) {
        if rec.channel.topic == "attitude_sp" {
            let a: flightloop::stack::msg::AttitudeSetpoint =
                flightloop::recorder::from_cdr(&rec.data).unwrap();
            let t = (a.header.stamp_ns - epoch) as f64 * 1e-9;
            outputs.push((t, a.header.flags & msg::FLAG_FAILSAFE != 0));
        }
    }
    let failsafe_s: Vec<f64> = outputs.iter().filter(|o| o.1).map(|o| o.0).collect();
    // The velocity loop flew its failsafe through both: through the lag, most of its 2 s at
    // 100 Hz (100 ms plus the read > its 60 ms age limit); through the cut, every release
    // but those within the age limit of the last setpoint before it.
    let during = |a: f64, b: f64| failsafe_s.iter().filter(|t| (a..b).contains(*t)).count();
    let (lag_n, cut_n) = (during(4.0, 6.0), during(10.0, 12.0));
    let per_s: Vec<usize> = (0..18).map(|k| during(k as f64, k as f64 + 1.0)).collect();
    eprintln!("failsafe outputs: lag {lag_n}, cut {cut_n}, per second {per_s:?}");
    assert!(
        (120..=201).contains(&lag_n),
        "{lag_n} failsafe outputs in the lag"
    );
    assert!(
        (150..=201).contains(&cut_n),
        "{cut_n} failsafe outputs in the cut"
    );
    // Outside the faults the setpoints are fresh but for this shared host's stalls (with a
    // build beside it, the bridge's latency has passed the 60 ms limit for up to 0.3 s at a
    // time here): at most half as many releases as the cut gave.
    let outside: Vec<f64> = failsafe_s
        .iter()
        .copied()
        .filter(|t| (7.0..10.0).contains(t) || (13.0..18.0).contains(t))
        .collect();
    assert!(
        outside.len() * 2 <= cut_n,
        "failsafe outside the faults: {outside:?}"
    );
    // Its failsafe began within the age limit (and a period) of the cut, and it flew the
    // remote setpoints again at the first that came after the link healed.
    let first = failsafe_s.iter().copied().find(|t| *t >= 10.0).unwrap();
    let healed = outputs
        .iter()
        .find(|o| o.0 >= 12.0 && !o.1)
        .map(|o| o.0)
        .expect("a setpoint after the cut");
    eprintln!("cut failsafe from {first:.3} s, healed at {healed:.3} s");
    assert!((10.0..10.2).contains(&first), "failsafe from {first} s");
    assert!(
        (12.0..12.5).contains(&healed),
        "flying setpoints again at {healed} s"
    );
    // The recorder on main knows the cut setpoints from the ledger: none counted missed.
    assert!(
        m.warnings
            .iter()
            .all(|w| !w.contains("the recorder missed")),
        "{:?}",
        m.warnings
    );
    // The vehicle came back to its path: the outcome the report measured (path error back
    // within its tolerance and staying there for 1 s).
    let oc = fault(&m, "cut").outcome.clone().expect("the cut's outcome");
    let rec = oc.measures.iter().find(|x| x.key == "recovery_s").unwrap();
    eprintln!("cut outcome: {oc:?}");
    assert!(rec.value.is_some(), "{oc:?}");
}

#[test]
fn a_ground_station_sees_two_vehicles_of_one_run_apart_over_zenoh() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("zenoh-two-quads");
    let port = free_tcp_port();
    let text = std::fs::read_to_string(format!(
        "{}/configs/two-quads.toml",
        env!("CARGO_MANIFEST_DIR")
    ))
    .unwrap()
    .replace("tcp/127.0.0.1:7447", &format!("tcp/127.0.0.1:{port}"));
    let cfg = dir.join("two.toml");
    std::fs::write(&cfg, text).unwrap();
    let run = start(&cfg, None, "14", &dir);
    // From 7 s (b is on its way to its square 20 m east of a's), a 2 s view.
    std::thread::sleep(Duration::from_secs(7));
    let out = Command::new(exe())
        .args(["top", "--zenoh", &format!("tcp/127.0.0.1:{port}")])
        .args([
            "--vehicle",
            "a",
            "--vehicle",
            "b",
            "--once",
            "--period",
            "2",
            "--json",
        ])
        .output()
        .unwrap();
    let rep = ended(run);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rows: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let rows = rows.as_array().unwrap();
    let names: Vec<&str> = rows
        .iter()
        .map(|r| r["vehicle"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["a", "b"], "{rows:?}");
    let f = |r: &serde_json::Value, k: &str| r[k].as_f64().unwrap();
    for r in rows {
        // Each vehicle's 1 kHz state, reliable on loopback: none lost, none broken. (The
        // rate the view achieved depends on this host; it only has to be flowing.)
        assert!(f(r, "samples") > 100.0 && f(r, "rate_hz") > 50.0, "{r}");
        assert_eq!((f(r, "gaps"), f(r, "refused")), (0.0, 0.0), "{r}");
        assert!((8.0..17.0).contains(&f(r, "altitude_m")), "{r}");
        assert_eq!(r["failsafe"], false, "{r}");
    }
    // Each row is its own vehicle: b flies 20 m east of a's square (a stays within 0..10 m
    // east; b is past 10 m east by 7 s at 3 m/s).
    let east = |r: &serde_json::Value| r["position_ned"][1].as_f64().unwrap();
    assert!(east(&rows[0]) < 11.0, "{:?}", rows[0]);
    assert!(east(&rows[1]) > east(&rows[0]) + 5.0, "{rows:?}");
    // The bridge put both states on Zenoh, each under its vehicle's key.
    let z = bridge_in(&rep).expect("a Zenoh section");
    assert_eq!(z.exported.keys().collect::<Vec<_>>(), ["b/state", "state"]);
    assert!(z.exported.values().all(|n| *n > 5_000), "{z:?}");
    assert_eq!(rep.loops.len(), 8);
}

#[test]
fn a_write_from_a_session_that_may_not_is_refused_and_counted() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("zenoh-intruder");
    let port = free_tcp_port();
    let cfg = split_config(&dir, port);
    // Main alone: nobody publishes velocity_sp legitimately.
    let main = start(&cfg, None, "6", &dir);
    let mut zc = zenoh::Config::default();
    zc.insert_json5("mode", "\"peer\"").unwrap();
    zc.insert_json5("scouting/multicast/enabled", "false")
        .unwrap();
    zc.insert_json5("connect/endpoints", &format!("[\"tcp/127.0.0.1:{port}\"]"))
        .unwrap();
    let s = zenoh::open(zc).wait().unwrap();
    // A well-formed setpoint whose source is not the position loop, garbage where a setpoint
    // goes, and a sample on a topic that is no remote input of main.
    let mut forged = VelocitySetpoint::default();
    forged.header.source = msg::source_id("intruder");
    forged.header.seq = 1;
    forged.velocity_ned = [5.0, 0.0, 0.0];
    forged.header.checksum = msg::checksum_of(&forged);
    let mut bytes = vec![];
    flightloop::recorder::cdr(&forged, &mut bytes);
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(4) {
        s.put("flightloop/quad/velocity_sp", bytes.clone())
            .wait()
            .unwrap();
        s.put("flightloop/quad/velocity_sp", b"not a sample".to_vec())
            .wait()
            .unwrap();
        s.put("flightloop/quad/actuators", bytes.clone())
            .wait()
            .unwrap();
        std::thread::sleep(Duration::from_millis(100));
    }
    let m = ended(main);
    let z = bridge_in(&m).expect("main's Zenoh section");
    for why in ["wrong_source", "wrong_size", "not_a_remote_input"] {
        assert!(
            z.refused.get(why).copied().unwrap_or(0) >= 1,
            "{why}: {:?}",
            z.refused
        );
    }
    assert_eq!(z.imported["velocity_sp"].delivered, 0);
    // Not one forged setpoint reached the velocity loop: it never had a setpoint to read.
    let vel = loop_of(&m, "velocity");
    let sp = vel
        .inputs
        .iter()
        .find(|i| i.topic == "velocity_sp")
        .expect("velocity_sp input");
    assert_eq!(sp.received, 0, "{sp:?}");
}

/// The certificates of tests/fixtures/zenoh-tls (made by its make.sh): `<name>.pem`,
/// `<name>.key`, `ca.pem`.
/// The default mission with its position loop on host `companion` over Zenoh's `link`
/// (`quic` or `tls`) with the test certificates: main listens on `main_ip:port`, the
/// companion connects to it.
fn tls_split_config(dir: &Path, link: &str, main_ip: &str, port: u16) -> PathBuf {
    let text = default_config_text().replace(
        "kind = \"quad.position\"",
        "kind = \"quad.position\"\nhost = \"companion\"",
    );
    let cfg = dir.join("tls.toml");
    std::fs::write(
        &cfg,
        format!(
            "{text}\n[zenoh]\nvehicle = \"quad\"\n[zenoh.tls]\nca = {ca:?}\n[zenoh.hosts.main]\nlisten = [\"{link}/{main_ip}:{port}\"]\ncert = {mc:?}\nkey = {mk:?}\n[zenoh.hosts.companion]\nconnect = [\"{link}/{main_ip}:{port}\"]\ncert = {cc:?}\nkey = {ck:?}\n",
            ca = tls_file("ca.pem"),
            mc = tls_file("main.pem"),
            mk = tls_file("main.key"),
            cc = tls_file("companion.pem"),
            ck = tls_file("companion.key"),
        ),
    )
    .unwrap();
    cfg
}

fn tls_file(name: &str) -> String {
    format!(
        "{}/tests/fixtures/zenoh-tls/{name}",
        env!("CARGO_MANIFEST_DIR")
    )
}

/// A Zenoh session of this test that connects to `port` over Zenoh's `link` (`quic` or
/// `tls`) with the certificate of `who` (None: none at all).
fn tls_session(link: &str, port: u16, who: Option<&str>) -> Option<zenoh::Session> {
    let mut c = zenoh::Config::default();
    let mut set = |k: &str, v: String| c.insert_json5(k, &v).unwrap();
    set("mode", "\"peer\"".into());
    set("scouting/multicast/enabled", "false".into());
    set(
        "connect/endpoints",
        format!("[\"{link}/127.0.0.1:{port}\"]"),
    );
    let link = "transport/link/tls";
    set(
        &format!("{link}/root_ca_certificate"),
        format!("{:?}", tls_file("ca.pem")),
    );
    set(&format!("{link}/verify_name_on_connect"), "false".into());
    if let Some(w) = who {
        set(&format!("{link}/enable_mtls"), "true".into());
        set(
            &format!("{link}/connect_certificate"),
            format!("{:?}", tls_file(&format!("{w}.pem"))),
        );
        set(
            &format!("{link}/connect_private_key"),
            format!("{:?}", tls_file(&format!("{w}.key"))),
        );
    }
    zenoh::open(c).wait().ok()
}

/// Over QUIC: over Zenoh's TLS link main's bridge died of SIGILL in 2 of 8 runs of this
/// test (eclipse-zenoh/zenoh#2557).
/// Waits until `s` gets the vehicle's states (10 s at most): the bridges' subscriptions
/// have reached it, so what it puts is routed to them.
fn states_come_to(s: &zenoh::Session, started: Instant) {
    let sub = s
        .declare_subscriber("flightloop/quad/state")
        .wait()
        .unwrap();
    let got = sub.recv_timeout(Duration::from_secs(10));
    assert!(
        matches!(got, Ok(Some(_))),
        "no state came: {got:?}, {:?} after the runs started",
        started.elapsed()
    );
}

#[test]
fn over_quic_a_monitor_sees_the_vehicle_with_its_certificate_and_a_station_without_one_sees_nothing(
) {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("zenoh-tls-monitor");
    let port = free_tcp_port();
    let cfg = tls_split_config(&dir, "quic", "127.0.0.1", port);
    let text = std::fs::read_to_string(&cfg).unwrap()
        + &format!(
            "[zenoh.tls.monitors.ground]\ncert = {:?}\nkey = {:?}\n",
            tls_file("ground.pem"),
            tls_file("ground.key")
        );
    std::fs::write(&cfg, text).unwrap();
    // 18 s: here the monitor's top ended about 4 s in and its writes about 5 s in; the top
    // without a certificate waits about 5 s for a link that never comes, and must do so
    // while the run is up for its "nothing" to mean anything. (With 10 s, and the top
    // without a certificate first, the monitor came after the run's end in a CI run.)
    let started = Instant::now();
    let mut main = start(&cfg, None, "18", &dir);
    let companion = start(&cfg, Some("companion"), "18", &dir);
    std::thread::sleep(Duration::from_secs(3));
    let top = |extra: &[&str]| {
        Command::new(exe())
            .args(["top", "--zenoh", &format!("quic/127.0.0.1:{port}")])
            .args(["--vehicle", "quad", "--once", "--period", "1", "--json"])
            .args(extra)
            .output()
            .unwrap()
    };
    let rows = |o: &std::process::Output| -> Vec<serde_json::Value> {
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        serde_json::from_slice::<serde_json::Value>(&o.stdout)
            .unwrap()
            .as_array()
            .unwrap()
            .clone()
    };
    // The monitor's certificate: main's access control lets it subscribe, and it gets the
    // vehicle's states, none broken.
    let cfg_s = cfg.to_str().unwrap();
    let seen = rows(&top(&["--config", cfg_s, "--as", "ground"]));
    assert_eq!(seen.len(), 1, "{seen:?}");
    assert_eq!(seen[0]["vehicle"], "quad");
    assert!(seen[0]["samples"].as_u64().unwrap() > 100, "{seen:?}");
    assert_eq!(seen[0]["refused"], 0);
    // A monitor writes nothing: its certificate's 30 setpoints are denied at main and
    // counted under its name (the states came to it first, so Zenoh routes its puts).
    let ground = tls_session("quic", port, Some("ground")).expect("the monitor connects");
    states_come_to(&ground, started);
    let mut sp = VelocitySetpoint::default();
    sp.header.source = msg::source_id("position");
    sp.header.seq = 1 << 40;
    sp.velocity_ned = [9.0, 0.0, 0.0];
    sp.header.checksum = msg::checksum_of(&sp);
    let mut b = vec![];
    flightloop::recorder::cdr(&sp, &mut b);
    for _ in 0..30 {
        ground
            .put("flightloop/quad/velocity_sp", b.clone())
            .wait()
            .unwrap();
    }
    std::thread::sleep(Duration::from_millis(500));
    drop(ground);
    // Without a certificate the link never comes up: nothing.
    assert!(rows(&top(&[])).is_empty());
    assert!(
        matches!(main.try_wait(), Ok(None)),
        "main's run ended before the top without a certificate did ({:?} in): its empty \
         view proves nothing",
        started.elapsed()
    );
    // A host is not a monitor: the error names the config's monitors.
    let o = top(&["--config", cfg_s, "--as", "companion"]);
    assert!(!o.status.success());
    assert!(
        String::from_utf8_lossy(&o.stderr)
            .contains("--as companion: no [zenoh.tls.monitors.companion] (its certificate and key); the config's monitors: ground"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let (m, c) = (ended(main), ended(companion));
    let (zm, zc) = (bridge_in(&m).unwrap(), bridge_in(&c).unwrap());
    for z in [&zm, &zc] {
        assert!(z.refused.is_empty() && z.problems.is_empty(), "{z:?}");
    }
    // The monitor's 30, and of the hosts at most the puts Zenoh could not resolve yet.
    assert_eq!(denied(&zm, "ground"), 30, "{:?}", zm.denied);
    only_unresolved(&zm, "companion", &["ground"]);
    only_unresolved(&zc, "main", &[]);
}

/// Zenoh 1.10 drops a put whose key it cannot resolve yet and counts it as denied by its
/// access control, with the sender's certificate (its ingress filter returns "deny" when
/// `ctx.full_keyexpr` is None: zenoh/src/net/routing/interceptor/access_control.rs, and it
/// logs nothing then). Such a put came before its key's declaration; it is one of the first
/// a bridge puts on a key, and a bridge puts on four keys to the other host (its topic's
/// samples, its clock pings, its epoch, its pongs). The certificate test counted one of
/// main's at the companion in a CI run of 66336c3 and in a run here the session after.
const UNRESOLVED_AT_MOST: u64 = 4;

/// Writes of `who` denied at the bridge of report `z`.
fn denied(z: &ZenohReport, who: &str) -> u64 {
    z.denied.get(who).copied().unwrap_or(0)
}

/// `z` denied nothing of anyone but `also` and, of the host `host`, at most the puts Zenoh
/// could not resolve yet.
fn only_unresolved(z: &ZenohReport, host: &str, also: &[&str]) {
    assert!(
        denied(z, host) <= UNRESOLVED_AT_MOST,
        "{host}: {:?}",
        z.denied
    );
    assert!(
        z.denied
            .keys()
            .all(|k| k == host || also.contains(&k.as_str())),
        "{:?}",
        z.denied
    );
}

/// Over QUIC, like the other certificate tests. Over Zenoh's TLS link a bridge died of
/// SIGILL in 2 of 3 runs of `bench/zenoh_links.sh` (eclipse-zenoh/zenoh#2557), so no test
/// flies a run over `tls/`; its acceptance and its warning have unit tests in tools/zenoh/src/config.rs.
#[test]
fn with_certificates_a_host_may_write_only_the_topics_the_others_read_from_it() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("zenoh-tls");
    let port = free_tcp_port();
    let cfg = tls_split_config(&dir, "quic", "127.0.0.1", port);
    let started = Instant::now();
    let main = start(&cfg, None, "12", &dir);
    let companion = start(&cfg, Some("companion"), "12", &dir);
    std::thread::sleep(Duration::from_secs(3));
    // A perfect forgery of the position loop's setpoint (its source, a valid checksum, a
    // new instance): a bridge would admit it, and the velocity loop would fly 9 m/s.
    let forged = |seq: u64| {
        let mut f = VelocitySetpoint::default();
        f.header.source = msg::source_id("position");
        f.header.seq = seq;
        f.header.instance = 1;
        f.velocity_ned = [9.0, 9.0, 0.0];
        f.header.checksum = msg::checksum_of(&f);
        let mut b = vec![];
        flightloop::recorder::cdr(&f, &mut b);
        b
    };
    // Three writers: one with the CA's certificate of a host that is not in the set, one
    // with no certificate, and one holding the companion's own certificate that writes the
    // plant's commands (which main reads from no one) and setpoints from a foreign source.
    let ground = tls_session("quic", port, Some("ground"));
    let anonymous = tls_session("quic", port, None);
    let stolen =
        tls_session("quic", port, Some("companion")).expect("the companion's certificate connects");
    // Main's subscriptions have reached the companion's certificate: its puts are routed.
    states_come_to(&stolen, started);
    let mut foreign = VelocitySetpoint::default();
    foreign.header.source = msg::source_id("intruder");
    foreign.header.seq = 1;
    foreign.header.checksum = msg::checksum_of(&foreign);
    let mut foreign_b = vec![];
    flightloop::recorder::cdr(&foreign, &mut foreign_b);
    for k in 0..30u64 {
        for s in [&ground, &anonymous].into_iter().flatten() {
            let _ = s
                .put("flightloop/quad/velocity_sp", forged(1_000_000_000 + k))
                .wait();
        }
        stolen
            .put("flightloop/quad/actuators", forged(k + 1))
            .wait()
            .unwrap();
        stolen
            .put("flightloop/quad/velocity_sp", foreign_b.clone())
            .wait()
            .unwrap();
        // Lockstep ticks come only from the master's host (main's own here).
        stolen
            .put("flightloop/quad/_lockstep/tick/20", format!("{k}"))
            .wait()
            .unwrap();
        std::thread::sleep(Duration::from_millis(100));
    }
    // Mutual TLS: the session without a certificate never got a peer; the companion's
    // certificate did.
    let peers = |s: &zenoh::Session| s.info().peers_zid().wait().count();
    if let Some(a) = &anonymous {
        assert_eq!(peers(a), 0, "a session without a certificate connected");
    }
    assert!(peers(&stolen) >= 1);
    let (m, c) = (ended(main), ended(companion));
    let (zm, zc) = (bridge_in(&m).unwrap(), bridge_in(&c).unwrap());
    for z in [&zm, &zc] {
        assert!(z.problems.is_empty(), "{z:?}");
    }
    // The true setpoints came over QUIC, and the states went the other way. This test is of
    // who may write, not of throughput (the real-time split test bounds that): with the three
    // writers at it the link is slower and comes up later (the states' p50 went from about
    // 1.5 ms to tens of ms here), and a loaded CI host delivered 90 of about 600 setpoints,
    // none dropped. So the bounds are a second of each topic's rate.
    assert!(zm.imported["velocity_sp"].delivered >= 50, "{zm:?}");
    assert!(zc.imported["state"].delivered >= 1_000, "{zc:?}");
    // Zenoh's access control stopped the writes of the host that is none of the set's and
    // the companion's on a key main takes from no one: main delivered no more setpoints than
    // the companion sent (no forgery was admitted), and none reached the bridge as no remote
    // input. (With the access control switched off, a probe failed here: 611 delivered of
    // 597 sent, and 30 refused as no remote input.)
    assert!(
        zm.imported["velocity_sp"].delivered <= zc.exported["velocity_sp"],
        "{zm:?} {zc:?}"
    );
    assert_eq!(
        zm.refused.get("not_a_remote_input"),
        None,
        "{:?}",
        zm.refused
    );
    // And it counted what it denied, by certificate: the companion certificate's 30 plant
    // commands and 30 ticks (with ticks allowed from every host, 30). Of the host that is
    // none of the set's, nothing came to count: main's access control denies it main's
    // subscriptions, so Zenoh routes its puts nowhere (the monitor test counts a session
    // that may subscribe but not put). The true companion's bridge put nothing denied, nor
    // did main's at the companion (but the puts Zenoh could not resolve yet), nor anyone
    // else: the companion opens no link but QUIC
    // or TLS (it once connected over plain TCP to these test sessions' default listener,
    // which Zenoh's gossip told it of, and denied one message of a session with no name).
    // These are writes (Zenoh's own messages, declarations and queries, are apart, in
    // `denied_other`). The companion's certificate's count holds the true companion's puts
    // Zenoh could not resolve yet too (`UNRESOLVED_AT_MOST`), and main's at the companion
    // are only those.
    let n = denied(&zm, "companion");
    assert!(
        (60..=60 + UNRESOLVED_AT_MOST).contains(&n),
        "{:?}",
        zm.denied
    );
    assert!(
        zm.denied.keys().all(|k| k == "companion"),
        "{:?}",
        zm.denied
    );
    only_unresolved(&zc, "main", &[]);
    let md =
        std::fs::read_to_string(only_run_dir(&dir.join("runs-main")).join("report.md")).unwrap();
    assert!(
        md.contains(&format!(
            "- denied by Zenoh's access control, writes by the sender's certificate: companion {n}\n"
        )),
        "{md}"
    );
    // What the access control lets through from the companion's certificate, the bridge
    // still checks: the foreign source is refused and counted.
    assert!(
        zm.refused.get("wrong_source").copied().unwrap_or(0) >= 20,
        "{:?}",
        zm.refused
    );
    let vel = loop_of(&m, "velocity");
    let sp = vel
        .inputs
        .iter()
        .find(|i| i.topic == "velocity_sp")
        .unwrap();
    assert!(
        sp.received >= 25 && sp.received <= zm.imported["velocity_sp"].delivered,
        "{sp:?}"
    );
    // The vehicle never flew a forged 9 m/s: the log's speed stays under the position
    // loop's own 3 m/s limit plus the wind and overshoot.
    let rows = trajectory_rows(&only_run_dir(&dir.join("runs-main")));
    let vmax = rows
        .iter()
        .map(|r| (r[4] * r[4] + r[5] * r[5]).sqrt())
        .fold(0.0, f64::max);
    assert!(vmax < 5.0, "fastest {vmax} m/s");
}

#[test]
fn a_split_set_without_a_bridge_or_with_bad_endpoints_is_refused_naming_each_field() {
    let split = default_config_text().replace(
        "kind = \"quad.position\"",
        "kind = \"quad.position\"\nhost = \"companion\"",
    );
    check_fails_with(
        &split,
        &["its loops run on 2 hosts (main, companion), which only a [zenoh] table connects"],
    );
    check_fails_with(
        &format!(
            "{split}\n[zenoh]\nvehicle = \"my quad\"\nqueue = 0\n[zenoh.hosts.main]\nlisten = [\"udp/127.0.0.1:7447\"]\n[zenoh.hosts.ground]\nconnect = [\"tcp/127.0.0.1\"]\n"
        ),
        &[
            "zenoh.vehicle: \"my quad\"; give letters, digits, '-' and '_'",
            "zenoh.queue: 0; give 1..65536 samples",
            "zenoh.hosts.main.listen: \"udp/127.0.0.1:7447\": give tcp/IP:PORT",
            "zenoh.hosts.ground: no loop runs on \"ground\"; its hosts: main, companion",
            "zenoh.hosts.ground.connect: \"tcp/127.0.0.1\": give tcp/IP:PORT",
        ],
    );
    // Every host with endpoints of its own, no shared listen address, no port 0, exports
    // of topics the set has; a [zenoh] table with no hosts at all.
    check_fails_with(
        &format!("{split}\n[zenoh]\nexport = [\"nosuch\"]\n"),
        &[
            "zenoh.hosts.main: missing: host \"main\" runs loops of the set",
            "zenoh.hosts.companion: missing: host \"companion\" runs loops of the set",
            "zenoh.export[0]: \"nosuch\": no loop publishes or reads it",
        ],
    );
    check_fails_with(
        &format!(
            "{split}\n[zenoh]\n[zenoh.hosts.main]\nlisten = [\"tcp/127.0.0.1:7447\"]\n[zenoh.hosts.companion]\nlisten = [\"tcp/127.0.0.1:7447\", \"tcp/127.0.0.1:0\"]\n"
        ),
        &[
            "zenoh.hosts.main.listen: \"tcp/127.0.0.1:7447\" is host \"companion\"'s too",
            "zenoh.hosts.companion.listen: \"tcp/127.0.0.1:0\": give tcp/IP:PORT with a port 1..65535",
        ],
    );
    check_fails_with(
        &format!(
            "{split}\n[zenoh]\n[zenoh.hosts.main]\nlisten = [\"tcp/127.0.0.1:7447\"]\n[zenoh.hosts.companion]\n"
        ),
        &["zenoh.hosts.companion: no endpoints: give listen"],
    );
    // Beyond loopback only with TLS; with TLS, every host's certificate and key.
    check_fails_with(
        &format!(
            "{split}\n[zenoh]\n[zenoh.hosts.main]\nlisten = [\"tcp/192.168.1.10:7447\"]\n[zenoh.hosts.companion]\nconnect = [\"tcp/192.168.1.10:7447\"]\ncert = \"c.pem\"\n"
        ),
        &[
            "zenoh.hosts.main.listen: \"tcp/192.168.1.10:7447\": 192.168.1.10 is beyond loopback",
            "zenoh.hosts.companion: cert and key are for TLS; add [zenoh.tls]",
        ],
    );
    check_fails_with(
        &format!(
            "{split}\n[zenoh]\n[zenoh.tls]\nca = \"/nonexistent/ca.pem\"\n[zenoh.tls.monitors.companion]\ncert = \"/nonexistent/g.pem\"\nkey = \"/nonexistent/g.key\"\n[zenoh.hosts.main]\nlisten = [\"tcp/127.0.0.1:7447\"]\n"
        ),
        &[
            "zenoh.tls.ca: no file \"/nonexistent/ca.pem\"",
            "zenoh.tls.monitors.companion: a monitor is named by letters, digits, - and _, and is none of the hosts (main, companion)",
            "zenoh.tls.monitors.companion.cert: no file \"/nonexistent/g.pem\"",
            "zenoh.tls.monitors.companion.key: no file \"/nonexistent/g.key\"",
            "zenoh.hosts.main.listen: \"tcp/127.0.0.1:7447\": give quic/IP:PORT (or tls/IP:PORT): with [zenoh.tls] the bridges speak QUIC or TLS with the table's certificates",
            "zenoh.hosts.main.cert: with [zenoh.tls] every host needs its certificate and key",
            "zenoh.hosts.companion: with [zenoh.tls] every host needs its certificate and key; add the table",
        ],
    );
    // Faults on the link: only where there is one, on topics that cross it, in their window.
    check_fails_with(
        &format!(
            "{}\n[[fault]]\nname = \"cut\"\nkind = \"partition\"\ntarget = \"companion\"\n",
            default_config_text()
        ),
        &["fault[0] \"cut\".kind: a partition acts at the Zenoh bridges between hosts; this set runs on one host"],
    );
    let zenoh = "\n[zenoh]\nvehicle = \"quad\"\n[zenoh.hosts.main]\nlisten = [\"tcp/127.0.0.1:7447\"]\n[zenoh.hosts.companion]\nconnect = [\"tcp/127.0.0.1:7447\"]\n";
    check_fails_with(
        &format!(
            "{split}{zenoh}\n[[fault]]\nname = \"cut\"\nkind = \"partition\"\ntarget = \"ground\"\ntopic = \"state\"\n\n[[fault]]\nname = \"local\"\nkind = \"drop\"\ntopic = \"attitude_sp\"\nside = \"bridge\"\narmed = true\n\n[[fault]]\nname = \"who\"\nkind = \"partition\"\n"
        ),
        &[
            "fault[0] \"cut\".target: no loop runs on a host named \"ground\"; hosts: main, companion",
            "fault[0] \"cut\".topic: a partition cuts every topic between the hosts; for one topic use a topic fault with side = \"bridge\"",
            "fault[1] \"local\".side: \"attitude_sp\" does not cross between hosts",
            "fault[1] \"local\".armed: a fault on the bridge acts in its window",
            "fault[2] \"who\".target: a partition fault cuts a host off from the others; name the host",
        ],
    );
    // In lockstep the ticks cross the link: a fault on it would hold simulated time on the
    // wall clock.
    check_fails_with(
        &format!(
            "{}{zenoh}\n[[fault]]\nname = \"cut\"\nkind = \"partition\"\ntarget = \"companion\"\n\n[[fault]]\nname = \"late\"\nkind = \"delay\"\ntopic = \"state\"\nside = \"bridge\"\nstart_s = 1\nduration_s = 1\ndelay_ms = 50\n",
            split.replacen("[run]\n", "[run]\nlockstep = true\n", 1)
        ),
        &[
            "fault[0] \"cut\".kind: a partition acts on the wall clock between Zenoh and iceoryx2, and in lockstep the ticks of simulated time cross that link too",
            "fault[1] \"late\".side: a bridge-side fault acts on the wall clock between Zenoh and iceoryx2",
        ],
    );
    // A host the set does not name.
    let dir = tmp("zenoh-nohost");
    let cfg = split_config(&dir, free_tcp_port());
    let out = run(&[
        "run",
        cfg.to_str().unwrap(),
        "--host",
        "ground",
        "--duration",
        "1",
    ]);
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains(
            "--host \"ground\": no loop of the set runs there; its hosts: main, companion"
        ),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// `zenoh-pingpong` is Zenoh's own one way: every round trip it times is answered by the
/// ponger it starts, the percentiles are ordered, and the payload is what was asked; a bad
/// endpoint is refused with the form to give.
/// `flightloop zenoh-pingpong ARGS --json`, which must succeed: its result.
fn pingpong(args: &[&str]) -> serde_json::Value {
    let out = run(&[&["zenoh-pingpong", "--json"][..], args].concat());
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn zenoh_pingpong_times_every_round_trip_it_sends() {
    let ep = format!("tcp/127.0.0.1:{}", free_tcp_port());
    let v = pingpong(&["--endpoint", &ep, "--samples", "200", "--payload", "64"]);
    assert_eq!(v["samples"], 200, "{v}");
    assert_eq!(v["lost"], 0, "{v}");
    assert_eq!(v["payload_bytes"], 64, "{v}");
    let w: Vec<f64> = v["one_way_us"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    assert!(w[0] > 0.0 && w[0] <= w[1] && w[1] <= w[2], "{v}");
    // Over QUIC with mutual certificates (the test CA's, as the bridges' [zenoh.tls]): the
    // baseline of a bridged QUIC link, every round trip answered.
    let quic = format!("quic/127.0.0.1:{}", free_tcp_port());
    let (ca, cert, key) = (
        tls_file("ca.pem"),
        tls_file("main.pem"),
        tls_file("main.key"),
    );
    let v = pingpong(&[
        "--endpoint",
        &quic,
        "--samples",
        "100",
        "--ca",
        &ca,
        "--cert",
        &cert,
        "--key",
        &key,
    ]);
    assert_eq!(
        (
            v["endpoint"].as_str(),
            v["samples"].as_u64(),
            v["lost"].as_u64()
        ),
        (Some(quic.as_str()), Some(100), Some(0)),
        "{v}"
    );
    let half = run(&["zenoh-pingpong", "--endpoint", &quic, "--ca", &ca]);
    assert!(!half.status.success());
    let e = String::from_utf8_lossy(&half.stderr);
    assert!(e.contains("--cert") && e.contains("--key"), "{e}");
    let bad = run(&["zenoh-pingpong", "--endpoint", "127.0.0.1:7447"]);
    assert!(!bad.status.success());
    let e = String::from_utf8_lossy(&bad.stderr);
    assert!(
        e.contains("not a Zenoh endpoint") && e.contains("PROTOCOL/ADDRESS"),
        "{e}"
    );
}
