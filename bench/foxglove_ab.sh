#!/usr/bin/env bash
# The live Foxglove view's cost to the loops, interleaved in one session: the default mission
# in real time for 20 s with `--foxglove 127.0.0.1:0` and without, 3 pairs, the same settings
# otherwise (priorities, cores, wake-up, no run.mcap). No client is connected: the server
# still reads every sample of every topic, waking about 100 times a second (max_delay_ms
# 10). Prints per loop: wake-up lateness and response p99 with / without (median of the 3),
# deadline misses and skips (sums), and the server's CPU and wake-ups.
#   bench/foxglove_ab.sh [BIN] [OUT]     (default target/release/flightloop, /tmp/foxglove_ab)
set -euo pipefail
cd "$(dirname "$0")/.."
B=${1:-target/release/flightloop}
O=${2:-/tmp/foxglove_ab}
rm -rf "$O"; mkdir -p "$O"
for i in 1 2 3; do
  "$B" run --duration 20 --no-mcap --json --runs-dir "$O/with" --foxglove 127.0.0.1:0 > "$O/with$i.json" 2>/dev/null
  "$B" run --duration 20 --no-mcap --json --runs-dir "$O/without" > "$O/without$i.json" 2>/dev/null
done
python3 - "$O" <<'PY'
import json, statistics as st, sys
d = sys.argv[1]
rows = {}
for i in (1, 2, 3):
    for tag in ("with", "without"):
        for l in json.load(open(f"{d}/{tag}{i}.json"))["loops"]:
            rows.setdefault(l["name"], {}).setdefault(tag, []).append(l)
med = lambda L, k: st.median(l[k]["p99"] / 1000 for l in L)
print("loop | wake-up lateness p99 [us] with / without (median of 3) | response p99 [us] | misses with / without (sum) | skips")
for n, r in rows.items():
    s, w = r["with"], r["without"]
    print(f"{n} | {med(s, 'wakeup_lateness_ns'):.0f} / {med(w, 'wakeup_lateness_ns'):.0f} | {med(s, 'response_ns'):.0f} / {med(w, 'response_ns'):.0f} | "
          f"{sum(l['deadline_misses'] for l in s)} / {sum(l['deadline_misses'] for l in w)} | {sum(l['skipped'] for l in s)} / {sum(l['skipped'] for l in w)}")
for i in (1, 2, 3):
    f = json.load(open(f"{d}/with{i}.json"))["foxglove"]
    n = sum(t["received"] for t in f["topics"].values()); m = sum(t["missed"] for t in f["topics"].values())
    print(f"run {i}: server CPU {f['cpu_s']:.2f} s of 20 s, {f['wakeups']} wake-ups, {n} samples read, {m} missed")
PY
