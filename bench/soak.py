#!/usr/bin/env python3
"""Soak: the default mission under chaos for a long real-time run, then checks.

Usage: python3 bench/soak.py [--minutes 10] [--exe target/release/flightloop]

- The default mission (configs/quadrotor.toml) with the topic faults of
  configs/faults/chaos.toml repeated every 20 s over the whole run, the attitude and velocity
  loops killed (SIGKILL) every 60 s in turn and restarted (restart = "on-failure"), and a live
  injection every 30 s (`flightloop inject --fault soak-command-loss --for 2`: an armed fault of
  30 % command loss, switched on again each time).
- RSS of every loop process sampled every 5 s from /proc.
- Checks at the end: every injection accepted; no loop lost (every loop's last instance ran to the end); no allocation
  in releases (heap_allocs_in_releases = 0 in every summary); memory flat (each process's RSS
  over the second half of its life within 1 MiB of its first sample of that half); no
  iceoryx2 node of the run left behind; and a lockstep segment (chaos.toml, 13 s, run twice)
  where every fault's ledger rows equal its injected count and the two runs' ledgers and
  detections are identical.
Prints the figures and exits 1 when a check fails.
"""
import argparse
import csv
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
import tomllib

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def rss_kib(pid):
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def loop_pids(run_dir):
    out = {}
    for p in os.listdir("/proc"):
        if not p.isdigit():
            continue
        try:
            cmd = open(f"/proc/{p}/cmdline", "rb").read().split(b"\0")
        except OSError:
            continue
        if b"node" in cmd and run_dir.encode() in cmd:
            i = cmd.index(b"node")
            out[int(p)] = cmd[i + 1].decode()
    return out


def repeated_faults(duration_s, period_s=20.0):
    with open(os.path.join(ROOT, "configs/faults/chaos.toml"), "rb") as f:
        chaos = tomllib.load(f)["fault"]
    lines = []
    k = 0
    t0 = 0.0
    while t0 + 14.0 < duration_s:
        for f in chaos:
            if "topic" not in f:
                continue
            g = dict(f)
            g["name"] = f"{f['name']}-{k}"
            g["start_s"] = f["start_s"] + t0
            lines.append("[[fault]]")
            for key, v in g.items():
                lines.append(f"{key} = {json.dumps(v)}")
            lines.append("")
        k += 1
        t0 += period_s
    # The live injections switch this armed fault on again and again (a described fault
    # would take one of the run's 4 live slots each time).
    lines += ["[[fault]]", 'name = "soak-command-loss"', 'kind = "drop"', 'topic = "actuators"',
              "probability = 0.3", "seed = 5", "armed = true", ""]
    return "\n".join(lines)


def ledger_rows(run_dir):
    rows = {}
    path = os.path.join(run_dir, "ledger.csv")
    if not os.path.exists(path):
        return rows
    with open(path) as f:
        for r in csv.DictReader(f):
            rows[r["fault"]] = rows.get(r["fault"], 0) + 1
    return rows


def lockstep_segment(exe, work):
    runs = []
    for i in range(2):
        d = os.path.join(work, f"lockstep{i}")
        out = subprocess.run(
            [exe, "run", "--lockstep", "--faults", os.path.join(ROOT, "configs/faults/chaos.toml"),
             "--duration", "13", "--runs-dir", d, "--json"],
            capture_output=True, text=True)
        if out.returncode != 0:
            return [f"lockstep run {i} failed: {out.stderr[-500:]}"], None
        rep = json.loads(out.stdout)
        run_dir = os.path.join(d, os.listdir(d)[0])
        runs.append((rep, ledger_rows(run_dir), open(os.path.join(run_dir, "ledger.csv")).read()))
    problems = []
    rep, rows, text = runs[0]
    for f in rep["faults"]:
        if f["at"] and f["kind"] not in ("kill", "hang", "hog", "slow"):
            if rows.get(f["name"], 0) != f["injected"]:
                problems.append(f"lockstep: fault {f['name']}: {rows.get(f['name'], 0)} ledger rows, {f['injected']} injected")
    if runs[0][2] != runs[1][2]:
        problems.append("lockstep: the two runs' ledgers differ")
    det = [[(d["loop_name"], d["detector"], d["count"]) for d in f["detections"]] for f in runs[0][0]["faults"]]
    det2 = [[(d["loop_name"], d["detector"], d["count"]) for d in f["detections"]] for f in runs[1][0]["faults"]]
    if det != det2:
        problems.append("lockstep: the two runs' detections differ")
    summary = {f["name"]: (f["injected"], rows.get(f["name"], 0)) for f in rep["faults"]}
    return problems, summary


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--exe", default=os.path.join(ROOT, "target/release/flightloop"))
    a = ap.parse_args()
    duration = a.minutes * 60.0
    work = tempfile.mkdtemp(prefix="flightloop-soak-")
    with open(os.path.join(ROOT, "configs/quadrotor.toml")) as f:
        cfg = f.read()
    # The loops the soak kills restart after each kill.
    cfg = re.sub(r'\nrestart(_limit)? = .*', "", cfg)
    for name in ("attitude", "velocity"):
        cfg = cfg.replace(f'name = "{name}"\n', f'name = "{name}"\nrestart = "on-failure"\nrestart_limit = 100\n', 1)
    cfg_path = os.path.join(work, "soak.toml")
    open(cfg_path, "w").write(cfg)
    faults_path = os.path.join(work, "faults.toml")
    open(faults_path, "w").write(repeated_faults(duration))
    runs = os.path.join(work, "runs")
    out_f = open(os.path.join(work, "report.json"), "w+")
    err_f = open(os.path.join(work, "stderr.txt"), "w+")
    sup = subprocess.Popen(
        [exe_of(a), "run", cfg_path, "--faults", faults_path, "--duration", str(duration),
         "--runs-dir", runs, "--json"],
        stdout=out_f, stderr=err_f, text=True)
    t_start = time.time()
    while not (os.path.isdir(runs) and os.listdir(runs)):
        if sup.poll() is not None:
            err_f.seek(0)
            print("the run did not start:\n" + err_f.read()[-2000:])
            sys.exit(1)
        time.sleep(0.1)
    run_dir = os.path.join(runs, os.listdir(runs)[0])
    rss = {}  # pid -> [(t, kib)]
    names = {}
    kills = injections = injection_failures = 0
    refusals = []
    next_kill, next_inject, victim = 60.0, 30.0, 0
    while sup.poll() is None:
        t = time.time() - t_start
        for pid, name in loop_pids(run_dir).items():
            v = rss_kib(pid)
            if v is not None:
                rss.setdefault(pid, []).append((t, v))
                names[pid] = name
        if t > next_kill and t < duration - 20:
            target = ("attitude", "velocity")[victim % 2]
            victim += 1
            for pid, name in loop_pids(run_dir).items():
                if name == target:
                    os.kill(pid, signal.SIGKILL)
                    kills += 1
            next_kill += 60.0
        if t > next_inject and t < duration - 10:
            r = subprocess.run([exe_of(a), "inject", "--run", run_dir, "--fault", "soak-command-loss",
                                "--for", "2"],
                               capture_output=True, text=True)
            injections += 1
            if r.returncode != 0:
                injection_failures += 1
                refusals.append(r.stderr.strip().splitlines()[-1] if r.stderr.strip() else f"exit {r.returncode}")
            next_inject += 30.0
        time.sleep(5.0)
    sup.wait()
    out_f.seek(0)
    err_f.seek(0)
    out, err = out_f.read(), err_f.read()
    problems = []
    try:
        rep = json.loads(out)
    except json.JSONDecodeError:
        print(err[-2000:])
        sys.exit(1)
    for why in sorted(set(refusals)):
        problems.append(f"an injection was refused: {why}")
    for lp in rep["loops"]:
        if lp["exit"] != "end":
            problems.append(f"loop {lp['name']}: last instance ended with {lp['exit']}")
        if lp["counters"].get("heap_allocs_in_releases", 0) != 0:
            problems.append(f"loop {lp['name']}: {lp['counters']['heap_allocs_in_releases']} heap allocations in releases")
    flat = []
    # The plant and the recorder keep their logs (trajectory.csv, log.csv) in memory by design,
    # bounded at 1M rows: they grow with the run; they are shown, not judged.
    for pid, samples in rss.items():
        half = [v for (t, v) in samples if t >= samples[0][0] + (samples[-1][0] - samples[0][0]) / 2]
        if len(half) >= 3:
            growth = max(half) - half[0]
            flat.append((names[pid], pid, half[0], max(half), growth))
            if growth > 1024 and names[pid] not in ("plant", "record"):
                problems.append(f"{names[pid]} (pid {pid}): RSS grew {growth} KiB over the second half of its life")
    run_id = os.path.basename(run_dir)
    left = []
    for d in ("/tmp/iceoryx2", "/dev/shm"):
        for base, _, files in os.walk(d):
            left += [os.path.join(base, f) for f in files if run_id in f]
    if left:
        problems.append(f"{len(left)} iceoryx2 files of the run left behind, e.g. {left[0]}")
    lock_problems, lock_summary = lockstep_segment(exe_of(a), work)
    problems += lock_problems
    print(f"soak: {duration:.0f} s real time, run {run_dir}")
    print(f"  process faults: {kills} SIGKILLs, restarts per loop: " + ", ".join(
        f"{lp['name']} {lp['instances'] - 1}" for lp in rep["loops"]))
    print(f"  live injections: {injections} ({injection_failures} refused or failed)")
    print(f"  topic faults: {len(rep['faults'])} windows, {sum(f['injected'] for f in rep['faults'])} samples faulted")
    print("  releases and misses: " + ", ".join(
        f"{lp['name']} {lp['releases']} / {lp['deadline_misses']}" for lp in rep["loops"]))
    print("  heap allocations in releases: " + ", ".join(
        f"{lp['name']} {lp['counters'].get('heap_allocs_in_releases', 0):.0f}" for lp in rep["loops"]))
    print("  reconnecting to new peers (allocations / connection updates): " + ", ".join(
        f"{lp['name']} {lp['counters'].get('heap_allocs_in_reconnects', 0):.0f} / "
        f"{lp['counters'].get('reconnects', 0):.0f}" for lp in rep["loops"]))
    print("  RSS over the second half of each process's life (first / max KiB):")
    for name, pid, first, mx, growth in sorted(flat):
        print(f"    {name:10s} pid {pid:7d} {first:7d} / {mx:7d} (+{growth})")
    print(f"  iceoryx2 files of the run left: {len(left)}")
    print(f"  lockstep segment (chaos.toml twice): injected / ledger rows per fault: {lock_summary}")
    if problems:
        print("FAILED:\n  - " + "\n  - ".join(problems))
        sys.exit(1)
    print("every check passed")


def exe_of(a):
    return a.exe


if __name__ == "__main__":
    main()
