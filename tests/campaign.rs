//! Campaigns of real lockstep runs (processes over iceoryx2): the same report twice, a rerun
//! of one index reproducing its trajectory, shards merged into the one-machine report, a
//! finished run not run again, and a failing criterion reported with its runs.

mod common;

use common::{exe, tmp, SERIAL};
use std::path::{Path, PathBuf};
use std::process::Command;

/// Six runs on two parameters (3 x 2), a random plant seed each, 3 s of the default mission.
const CAMPAIGN: &str = r#"
[campaign]
name = "small"
seed = 5
duration_s = 3.0
# No flight tilts less than a thousandth of a degree: every run fails, and must be listed.
pass = "path_error_m.max < 100 and envelope.tilt_deg.max < 0.001"

[grid]
"attitude.wn" = [8.0, 12.0, 16.0]
"position.kp" = [0.5, 0.65]

[random]
"plant.seed" = { seed = true }
"#;

fn campaign(args: &[&str]) -> std::process::Output {
    let o = Command::new(exe())
        .arg("campaign")
        .args(args)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "campaign {args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

/// Copies the run summaries of campaign directory `from` into `to`.
fn copy_runs(from: &Path, to: &Path) {
    for e in std::fs::read_dir(from.join("runs")).unwrap().flatten() {
        let d = to.join("runs").join(e.file_name());
        std::fs::create_dir_all(&d).unwrap();
        std::fs::copy(e.path().join("summary.json"), d.join("summary.json")).unwrap();
    }
}

fn report(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("campaign.json")).unwrap()).unwrap()
}

#[test]
fn a_campaign_is_reproducible_resumable_shardable_and_names_its_failures() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let root = tmp("campaign");
    let file = root.join("small.toml");
    std::fs::write(&file, CAMPAIGN).unwrap();
    let f = file.to_str().unwrap();
    let (a, b) = (root.join("a"), root.join("b"));
    campaign(&[f, "--out", a.to_str().unwrap(), "--jobs", "2"]);
    // The second with a process per loop (`run --lockstep`), the first in `sim`'s one
    // thread (the default).
    campaign(&[
        f,
        "--out",
        b.to_str().unwrap(),
        "--jobs",
        "2",
        "--processes",
    ]);
    let ra = report(&a);
    assert_eq!(ra["planned"], 6);
    assert_eq!(ra["done"], 6);
    assert_eq!(
        ra["errors"].as_array().unwrap().len(),
        0,
        "{:#}",
        ra["errors"]
    );
    // Lockstep and per-index seeds: the same report, byte for byte, from a second campaign,
    // whichever executor flew it.
    assert_eq!(
        std::fs::read_to_string(a.join("campaign.json")).unwrap(),
        std::fs::read_to_string(b.join("campaign.json")).unwrap()
    );
    // Every combination of the grid once, each run with its own seed.
    let runs = ra["runs"].as_array().unwrap();
    let mut combos: Vec<String> = runs
        .iter()
        .map(|r| {
            format!(
                "{}/{}",
                r["spec"]["values"]["attitude.wn"], r["spec"]["values"]["position.kp"]
            )
        })
        .collect();
    combos.sort();
    combos.dedup();
    assert_eq!(combos.len(), 6);
    let seeds: std::collections::BTreeSet<String> = runs
        .iter()
        .map(|r| r["spec"]["values"]["plant.seed"].to_string())
        .collect();
    assert_eq!(seeds.len(), 6);
    // The gain changes the flight: the runs are not all one trajectory.
    let digests: std::collections::BTreeSet<&str> =
        runs.iter().map(|r| r["digest"].as_str().unwrap()).collect();
    assert_eq!(digests.len(), 6, "{digests:?}");
    // The failing criterion: every run fails, each is listed, and its own metrics say why.
    assert_eq!(ra["passed"], 0);
    assert_eq!(ra["failed"], serde_json::json!([0, 1, 2, 3, 4, 5]));
    for r in runs {
        assert_eq!(r["pass"], false);
        assert!(r["metrics"]["envelope.tilt_deg.max"].as_f64().unwrap() >= 0.001);
    }
    // A box per grid point for each criterion metric and tracking error, drawn as PNG.
    let plots: Vec<&str> = ra["plots"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p.as_str().unwrap())
        .collect();
    for want in [
        "plot_envelope_tilt_deg_max.png",
        "plot_path_error_m_max.png",
        "plot_path_error_m_rms.png",
    ] {
        assert!(
            plots.contains(&want),
            "{want} in {plots:?} ({:#})",
            ra["notes"]
        );
        let bytes = std::fs::read(a.join(want)).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
    }
    // The worst runs' tracks (every run failed: ranked by the criterion's first metric).
    assert!(plots.contains(&"plot_worst_tracks.png"), "{plots:?}");
    assert_eq!(
        &std::fs::read(a.join("plot_worst_tracks.png")).unwrap()[1..4],
        b"PNG"
    );
    // Each run keeps its track beside its summary: 3 s at 0.2 s steps.
    let track = std::fs::read_to_string(a.join("runs/00002/track.csv")).unwrap();
    assert!(track.starts_with("t_s,pn,pe,alt\n"), "{track}");
    let n = track.lines().count() - 1;
    assert!((15..=16).contains(&n), "{n} rows: {track}");
    let md = std::fs::read_to_string(a.join("campaign.md")).unwrap();
    assert!(
        md.contains("0 of 6 passed") && md.contains("failed: runs 0, 1, 2, 3, 4, 5"),
        "{md}"
    );
    // Resumable: a finished run is not run again.
    let stamp = |d: &Path| {
        std::fs::metadata(d.join("runs/00003/summary.json"))
            .unwrap()
            .modified()
            .unwrap()
    };
    let before = stamp(&a);
    let o = campaign(&[f, "--out", a.to_str().unwrap(), "--jobs", "2"]);
    assert_eq!(stamp(&a), before);
    let said = String::from_utf8_lossy(&o.stderr);
    assert!(
        said.contains("6 of 6 runs already done") && said.contains("flying the other 0"),
        "{said}"
    );
    // A changed spec (a longer flight) does not resume on the old runs: refused, named.
    let longer = root.join("longer.toml");
    std::fs::write(
        &longer,
        CAMPAIGN.replace("duration_s = 3.0", "duration_s = 4.0"),
    )
    .unwrap();
    let o = Command::new(exe())
        .args([
            "campaign",
            longer.to_str().unwrap(),
            "--out",
            a.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && e.contains("it holds runs of another campaign spec (campaign.toml"),
        "{e}"
    );
    // The criterion is judged by the report: a changed one needs no run again.
    let lenient = root.join("lenient.toml");
    std::fs::write(
        &lenient,
        CAMPAIGN.replace(
            "envelope.tilt_deg.max < 0.001",
            "envelope.tilt_deg.max < 1000",
        ),
    )
    .unwrap();
    let dir = root.join("lenient");
    copy_runs(&a, &dir);
    let copied = stamp(&dir);
    campaign(&[lenient.to_str().unwrap(), "--out", dir.to_str().unwrap()]);
    assert_eq!(report(&dir)["passed"], 6);
    assert_eq!(stamp(&dir), copied, "no run flown again");
    // Rerun of one index: the same trajectory as the campaign's record.
    let o = campaign(&["rerun", a.to_str().unwrap(), "--index", "3"]);
    let said = String::from_utf8_lossy(&o.stdout);
    assert!(said.contains("equals the campaign's"), "{said}");
    // Two shards on "two machines", merged: the one-machine report.
    let (s0, s1, m) = (root.join("s0"), root.join("s1"), root.join("merged"));
    campaign(&[
        f,
        "--out",
        s0.to_str().unwrap(),
        "--shard",
        "0/2",
        "--jobs",
        "1",
    ]);
    campaign(&[
        f,
        "--out",
        s1.to_str().unwrap(),
        "--shard",
        "1/2",
        "--jobs",
        "1",
    ]);
    assert_eq!(report(&s0)["done"], 3);
    // A merge whose output is one of its shards is refused, and the shard keeps every byte.
    let bytes = |d: &Path| -> Vec<(PathBuf, Vec<u8>)> {
        let mut files = vec![];
        for e in std::fs::read_dir(d.join("runs")).unwrap().flatten() {
            for f in std::fs::read_dir(e.path()).unwrap().flatten() {
                files.push((f.path(), std::fs::read(f.path()).unwrap()));
            }
        }
        files.sort();
        assert!(files.iter().all(|(_, b)| !b.is_empty()), "{d:?}");
        files
    };
    let before = bytes(&s0);
    let o = Command::new(exe())
        .args(["campaign", "merge", "--out"])
        .args([&s0, &s0, &s1])
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && e.contains("it is (or holds, or is inside) the shard"),
        "{e}"
    );
    assert_eq!(bytes(&s0), before, "the shard was written");
    campaign(&[
        "merge",
        "--out",
        m.to_str().unwrap(),
        s0.to_str().unwrap(),
        s1.to_str().unwrap(),
    ]);
    assert_eq!(
        std::fs::read_to_string(m.join("campaign.json")).unwrap(),
        std::fs::read_to_string(a.join("campaign.json")).unwrap()
    );
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn a_bad_campaign_names_the_key_and_the_fix() {
    let root = tmp("campaign-bad");
    let file = root.join("bad.toml");
    std::fs::write(
        &file,
        "[campaign]\nname = \"bad\"\npass = \"path_error_m.max ~ 2\"\n[grid]\n\"attitude.wn\" = []\n[random]\n\"plant.seed\" = { uniform = [3.0, 1.0] }\n",
    )
    .unwrap();
    let o = Command::new(exe())
        .args(["campaign", file.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    for want in [
        "campaign.pass",
        "not one of",
        "grid.\"attitude.wn\": give at least one value",
        "random.\"plant.seed\".uniform",
    ] {
        assert!(e.contains(want), "{want:?} in {e}");
    }
    // A campaign too large to plan is refused before anything is built (it once grew to
    // 24 GB): the count overflowing, and a grid of 10^8 points.
    for (grid, rpp, says) in [
        (
            "[1, 2]",
            i64::MAX.to_string(),
            "2 grid points x runs_per_point 9223372036854775807",
        ),
        ("[1, 2]", "50001".to_string(), "more than 100000 runs"),
    ] {
        std::fs::write(
            &file,
            format!("[campaign]\nname = \"big\"\nruns_per_point = {rpp}\n[grid]\n\"attitude.wn\" = {grid}\n"),
        )
        .unwrap();
        let o = Command::new(exe())
            .args(["campaign", file.to_str().unwrap(), "--out"])
            .arg(root.join("big"))
            .output()
            .unwrap();
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && e.contains(says), "{e}");
    }
    // Parallel runs cannot share a fixed MAVLink port: refused before any run.
    let base = root.join("mav.toml");
    std::fs::write(
        &base,
        format!(
            "{}\n[mavlink]\nbind = \"127.0.0.1:14999\"\n",
            flightloop_stack::DEFAULT_CONFIG
        ),
    )
    .unwrap();
    std::fs::write(
        &file,
        "[campaign]\nname = \"mav\"\nconfig = \"mav.toml\"\n[grid]\n\"attitude.wn\" = [8.0, 9.0]\n",
    )
    .unwrap();
    let o = Command::new(exe())
        .args(["campaign", file.to_str().unwrap(), "--jobs", "2", "--out"])
        .arg(root.join("mav"))
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success()
            && e.contains(
                "--jobs 2: the base loop set's [mavlink] binds the fixed address 127.0.0.1:14999"
            ),
        "{e}"
    );
    // An --out that is a file is named, with what to give.
    let not_a_dir = root.join("a-file");
    std::fs::write(&not_a_dir, "x").unwrap();
    let ok = root.join("ok.toml");
    std::fs::write(
        &ok,
        "[campaign]\nname = \"ok\"\nduration_s = 1.0\n[grid]\n\"attitude.wn\" = [8.0]\n",
    )
    .unwrap();
    let o = Command::new(exe())
        .args(["campaign", ok.to_str().unwrap(), "--out"])
        .arg(&not_a_dir)
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && e.contains("cannot make the campaign directory there"),
        "{e}"
    );
    // A rerun of a directory that is no campaign names the file it looked for.
    let o = Command::new(exe())
        .args(["campaign", "rerun"])
        .arg(root.join("nothing-here"))
        .args(["--index", "0"])
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && e.contains("nothing-here/campaign.toml: cannot read it"),
        "{e}"
    );
    // A key that names no loop, a parameter the kind lacks, a value out of its range:
    // refused before any run, each with the loops or the range it has.
    std::fs::write(
        &file,
        "[campaign]\nname = \"typo\"\nduration_s = 1.0\n[grid]\n\"atitude.wn\" = [8.0]\n\"attitude.wnn\" = [8.0]\n\"attitude.wn\" = [-5.0, 8.0]\n",
    )
    .unwrap();
    let out = root.join("typo");
    let o = Command::new(exe())
        .args(["campaign", file.to_str().unwrap(), "--out"])
        .arg(&out)
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{e}");
    for want in [
        "refused before any run",
        "grid.\"atitude.wn\" = 8.0",
        "no loop is named \"atitude\"",
        "grid.\"attitude.wnn\" = 8.0",
        "grid.\"attitude.wn\" = -5.0",
    ] {
        assert!(e.contains(want), "{want:?} in {e}");
    }
    assert!(!out.join("runs").exists(), "nothing was run");
    // A bound that is no finite number is refused with the criterion.
    for bound in ["nan", "1e309"] {
        std::fs::write(
            &file,
            format!("[campaign]\nname = \"b\"\npass = \"path_error_m.max < {bound}\"\n[grid]\n\"attitude.wn\" = [8.0]\n"),
        )
        .unwrap();
        let o = Command::new(exe())
            .args(["campaign", file.to_str().unwrap(), "--out"])
            .arg(root.join("b"))
            .output()
            .unwrap();
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(
            !o.status.success() && e.contains("is not a finite number"),
            "{e}"
        );
    }
    // A metric no run has: found on the first run, before any other flies, and named.
    std::fs::write(
        &file,
        "[campaign]\nname = \"m\"\nduration_s = 1.0\npass = \"nosuch.metric < 1\"\n[grid]\n\"attitude.wn\" = [8.0, 9.0]\n",
    )
    .unwrap();
    let o = Command::new(exe())
        .args(["campaign", file.to_str().unwrap(), "--jobs", "1", "--out"])
        .arg(root.join("m"))
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success()
            && e.contains("campaign.pass: metric \"nosuch.metric\" is not in this run's report")
            && e.contains("checked on run 0, before the others fly"),
        "{e}"
    );
    assert!(!root.join("m/runs/00001").exists(), "run 1 flew");
    let _ = std::fs::remove_dir_all(&root);
}

/// docs/k8s/campaign-job.yaml, the campaign as a Kubernetes indexed Job: parsed as
/// Kubernetes would take it (an Indexed Job whose completions are the shards its command
/// names), and its container's command run here for two completion indices, with the
/// image's /opt/flightloop as this repository and the shared volume as a folder. No cluster
/// ran it: this checks what the pod would run, not Kubernetes.
#[test]
fn the_kubernetes_indexed_job_runs_one_shard_per_completion_index() {
    let root = env!("CARGO_MANIFEST_DIR");
    let text = std::fs::read_to_string(format!("{root}/docs/k8s/campaign-job.yaml")).unwrap();
    let job: serde_yaml::Value = serde_yaml::from_str(&text).unwrap();
    assert_eq!(job["apiVersion"].as_str(), Some("batch/v1"));
    assert_eq!(job["kind"].as_str(), Some("Job"));
    let spec = &job["spec"];
    assert_eq!(spec["completionMode"].as_str(), Some("Indexed"));
    let n = spec["completions"].as_u64().unwrap();
    let pod = &spec["template"]["spec"];
    assert_eq!(pod["restartPolicy"].as_str(), Some("Never"));
    let c = &pod["containers"][0];
    assert_eq!(
        c["command"],
        serde_yaml::from_str::<serde_yaml::Value>("[sh, -c]").unwrap()
    );
    let script = c["args"][0].as_str().unwrap().to_string();
    // The shard count it runs is the Job's completions, and its shard the pod's index.
    assert!(
        script.contains(&format!("--shard \"$JOB_COMPLETION_INDEX/{n}\"")),
        "{script}"
    );
    let mount = c["volumeMounts"][0]["mountPath"].as_str().unwrap();
    assert_eq!(
        pod["volumes"][0]["name"].as_str(),
        c["volumeMounts"][0]["name"].as_str()
    );
    let shared = tmp("k8s");
    let local = script
        .replace("/opt/flightloop", root)
        .replace(mount, &shared.display().to_string());
    let bin = Path::new(exe()).parent().unwrap();
    for index in [0u64, 1] {
        let o = Command::new("sh")
            .args(["-c", &local])
            .env("JOB_COMPLETION_INDEX", index.to_string())
            .env(
                "PATH",
                format!(
                    "{}:{}",
                    bin.display(),
                    std::env::var("PATH").unwrap_or_default()
                ),
            )
            .output()
            .unwrap();
        assert!(
            o.status.success(),
            "index {index}: {local}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        // The shard's runs are the indices i, i + n, ... of the campaign's 8, each flown.
        let r = report(&shared.join(format!("shards/{index}")));
        let mut runs: Vec<u64> = r["runs"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| {
                assert!(x["error"].as_str().unwrap().is_empty(), "{x}");
                assert!(!x["digest"].as_str().unwrap().is_empty(), "{x}");
                x["spec"]["index"].as_u64().unwrap()
            })
            .collect();
        runs.sort();
        let want: Vec<u64> = (0..8).filter(|i| i % n == index).collect();
        assert_eq!(runs, want, "index {index}");
    }
}
