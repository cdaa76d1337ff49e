#!/usr/bin/env bash
# The Zenoh bridges' cost to the loops, interleaved in one session: the default mission in real
# time for 20 s, split (its position loop on host "companion", a second `flightloop run --host
# companion` on this machine, the bridges between them) and whole (every loop on one host, no
# bridge), 3 pairs, the same settings otherwise (priorities, cores, wake-up; the position loop
# on core 1 either way). Prints per loop: wake-up lateness and response p99 split / whole
# (median of the 3), deadline misses and skips (sums).
#   bench/zenoh_ab.sh [BIN] [OUT]     (default target/release/flightloop, /tmp/zenoh_ab)
set -euo pipefail
cd "$(dirname "$0")/.."
B=${1:-target/release/flightloop}
O=${2:-/tmp/zenoh_ab}
rm -rf "$O"; mkdir -p "$O"
PORT=17951
cp configs/quadrotor.toml "$O/whole.toml"
python3 bench/zenoh_split_config.py "$O/split.toml" "$PORT"
for i in 1 2 3; do
  "$B" run "$O/split.toml" --duration 20 --no-mcap --json --runs-dir "$O/split" > "$O/split$i.json" 2>/dev/null &
  M=$!
  "$B" run "$O/split.toml" --host companion --duration 20 --no-mcap --json --runs-dir "$O/comp" > "$O/comp$i.json" 2>/dev/null
  wait $M
  "$B" run "$O/whole.toml" --duration 20 --no-mcap --json --runs-dir "$O/whole" > "$O/whole$i.json" 2>/dev/null
done
python3 - "$O" <<'PY'
import json, statistics as st, sys
d = sys.argv[1]
rows = {}
for i in (1, 2, 3):
    for tag, files in (("split", (f"split{i}.json", f"comp{i}.json")), ("whole", (f"whole{i}.json",))):
        for f in files:
            for l in json.load(open(f"{d}/{f}"))["loops"]:
                rows.setdefault(l["name"], {}).setdefault(tag, []).append(l)
med = lambda L, k: st.median(l[k]["p99"] / 1000 for l in L)
print("loop | wake-up lateness p99 [us] split / whole (median of 3) | response p99 [us] | misses split / whole (sum) | skips")
for n, r in rows.items():
    s, w = r["split"], r["whole"]
    print(f"{n} | {med(s, 'wakeup_lateness_ns'):.0f} / {med(w, 'wakeup_lateness_ns'):.0f} | {med(s, 'response_ns'):.0f} / {med(w, 'response_ns'):.0f} | "
          f"{sum(l['deadline_misses'] for l in s)} / {sum(l['deadline_misses'] for l in w)} | {sum(l['skipped'] for l in s)} / {sum(l['skipped'] for l in w)}")
for i in (1, 2, 3):
    z = json.load(open(f"{d}/split{i}.json"))["zenoh"]; c = json.load(open(f"{d}/comp{i}.json"))["zenoh"]
    print(f"run {i}: bridge CPU main {z['cpu_s']:.2f} s, companion {c['cpu_s']:.2f} s of 20 s")
PY
