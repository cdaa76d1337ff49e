#!/usr/bin/env bash
# What a network partition does to the remote loop: the default mission with its position loop
# on host "companion" (as bench/zenoh_split.sh), the companion cut off from 10 to 12 s
# ([[fault]] kind = "partition": both bridges lose everything that would cross), in real time
# for 18 s, 3 times, main recording run.mcap. Prints, per run:
#   - what each bridge lost (its ledger) and when the readers saw it (the report's detections:
#     the velocity loop on main, the position loop on the companion);
#   - the velocity loop's failsafe: its attitude setpoints with FLAG_FAILSAFE during the cut
#     (from run.mcap), when it began and when it flew a remote setpoint again after the heal;
#   - the closed-loop outcome the report measured (path error before / during / after, the
#     time after the heal until it stays within its tolerance for 1 s).
# The baseline of the same run: the failsafe outputs and path error outside the cut.
#   bench/zenoh_partition.sh [BIN] [OUT]   (default target/release/flightloop, /tmp/zenoh_partition)
# Needs Python's mcap (pip install mcap).
set -euo pipefail
cd "$(dirname "$0")/.."
B=${1:-target/release/flightloop}
O=${2:-/tmp/zenoh_partition}
rm -rf "$O"; mkdir -p "$O"
PORT=17941
python3 bench/zenoh_split_config.py "$O/split.toml" "$PORT" '[[fault]]
name = "cut"
kind = "partition"
target = "companion"
start_s = 10.0
duration_s = 2.0
'
for i in 1 2 3; do
  "$B" run "$O/split.toml" --duration 18 --json --runs-dir "$O/main$i" > "$O/main$i.json" 2>/dev/null &
  M=$!
  "$B" run "$O/split.toml" --host companion --duration 18 --no-mcap --json --runs-dir "$O/comp$i" > "$O/comp$i.json" 2>/dev/null
  wait $M
done
python3 - "$O" <<'PY'
import glob, json, struct, sys
from mcap.reader import make_reader
d = sys.argv[1]
for i in (1, 2, 3):
    m = json.load(open(f"{d}/main{i}.json")); c = json.load(open(f"{d}/comp{i}.json"))
    run = glob.glob(f"{d}/main{i}/*/")[0]
    epoch = json.load(open(run + "epoch.json"))["epoch_ns"]
    out = []  # (t [s], failsafe) of the velocity loop's attitude setpoints
    with open(run + "run.mcap", "rb") as f:
        for _, ch, msg in make_reader(f).iter_messages(topics=["attitude_sp"]):
            stamp, = struct.unpack_from("<Q", msg.data, 4 + 8)
            flags, = struct.unpack_from("<I", msg.data, 4 + 36)
            out.append(((stamp - epoch) * 1e-9, flags & 4 != 0))
    fs = [t for t, x in out if x]
    during = [t for t in fs if 10.0 <= t < 12.0]
    outside = [t for t in fs if 7.0 <= t < 10.0 or 13.0 <= t < 18.0]
    healed = next(t for t, x in out if t >= 12.0 and not x)
    print(f"run {i}:")
    for name, r, l in (("main", m, "velocity"), ("companion", c, "position")):
        f = next(x for x in r["faults"] if x["name"] == "cut")
        det = ", ".join(f"{x['detector']} {x['count']} (first after {x['time_to_detect_ms']:.0f} ms)"
                        for x in f["detections"] if x["loop_name"] == l and x["time_to_detect_ms"] is not None)
        print(f"  {name}'s bridge lost {f['injected']} samples; {l} saw: {det}")
    print(f"  velocity failsafe: {len(during)} outputs in the 2 s cut (100 Hz), from {min(during):.3f} s; "
          f"a remote setpoint flown again at {healed:.3f} s ({(healed - 12.0) * 1e3:.0f} ms after the heal); "
          f"baseline outside the cut: {len(outside)} in 8 s")
    o = next(x for x in m["faults"] if x["name"] == "cut")["outcome"]["measures"]
    print("  outcome: " + ", ".join(f"{x['name']} {x['value']:.2f} {x['unit']}" if x["value"] is not None
                                     else f"{x['name']} -" for x in o))
PY
