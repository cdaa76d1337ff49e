#!/usr/bin/env bash
# The recorder's cost, interleaved in one session: the default mission in real time for 20 s
# with and without run.mcap (5 pairs), one 60 s run for the file's size, then the 60 s
# mission in lockstep with and without it (5 pairs, wall time). Prints the table the README
# and the issue notes quote.
#   bench/mcap_ab.sh [BIN] [OUT]     (default target/release/flightloop, /tmp/mcap_ab)
set -euo pipefail
cd "$(dirname "$0")/.."
B=${1:-target/release/flightloop}
O=${2:-/tmp/mcap_ab}
rm -rf "$O"; mkdir -p "$O"
"$B" run --json --runs-dir "$O/full" > "$O/full.json" 2>/dev/null
for i in 1 2 3 4 5; do
  "$B" run --duration 20 --json --runs-dir "$O/on" > "$O/on$i.json" 2>/dev/null
  "$B" run --duration 20 --json --no-mcap --runs-dir "$O/off" > "$O/off$i.json" 2>/dev/null
done
for i in 1 2 3 4 5; do
  /usr/bin/time -f "on %e" "$B" run --lockstep --json --runs-dir "$O/lson" > "$O/lson$i.json" 2>>"$O/ls_times.txt"
  /usr/bin/time -f "off %e" "$B" run --lockstep --json --no-mcap --runs-dir "$O/lsoff" > "$O/lsoff$i.json" 2>>"$O/ls_times.txt"
done
python3 - "$O" <<'PY'
import json, statistics as st, sys
d = sys.argv[1]
load = lambda n: json.load(open(f"{d}/{n}"))
rec = load("full.json")["recording"]
print("60 s mission: %.1f MB, %d messages, missed %d, recorder CPU %.2f s" % (rec["bytes"] / 1e6, rec["messages"], rec["missed"], rec["cpu_s"]))
rows = {}
for tag in ["on", "off"]:
    for i in range(1, 6):
        for l in load(f"{tag}{i}.json")["loops"]:
            rows.setdefault(l["name"], {}).setdefault(tag, []).append(l)
med = lambda L, k: st.median(l[k]["p99"] / 1000 for l in L)
print("loop | wake-up lateness p99 [us] on / off (median of 5) | response p99 [us] | misses on / off (sum) | skips")
for n, v in rows.items():
    on, off = v["on"], v["off"]
    print(f"{n} | {med(on, 'wakeup_lateness_ns'):.0f} / {med(off, 'wakeup_lateness_ns'):.0f} | {med(on, 'response_ns'):.0f} / {med(off, 'response_ns'):.0f} | "
          f"{sum(l['deadline_misses'] for l in on)} / {sum(l['deadline_misses'] for l in off)} | {sum(l['skipped'] for l in on)} / {sum(l['skipped'] for l in off)}")
print("recorder CPU per 20 s run [s]:", [round(load(f"on{i}.json")["recording"]["cpu_s"], 3) for i in range(1, 6)],
      "missed:", [load(f"on{i}.json")["recording"]["missed"] for i in range(1, 6)])
t = {}
for line in open(f"{d}/ls_times.txt"):
    k, v = line.split()
    t.setdefault(k, []).append(float(v))
waits = [next(l for l in load(f"lson{i}.json")["loops"] if l["name"] == "plant")["counters"].get("lockstep.recorder_waits") for i in range(1, 6)]
print("lockstep 60 s wall [s]: on median %.2f (%s), off median %.2f (%s); recorder waits %s; missed %s" % (
    st.median(t["on"]), ", ".join(map(str, t["on"])), st.median(t["off"]), ", ".join(map(str, t["off"])), waits,
    [load(f"lson{i}.json")["recording"]["missed"] for i in range(1, 6)]))
PY
