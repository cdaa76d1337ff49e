#!/usr/bin/env bash
# Lockstep across hosts against lockstep on one host, interleaved in one session: the default
# mission in simulated time for 60 s, split (its position loop on host "companion", a second
# `flightloop run --host companion --lockstep` on this machine, the ticks through the Zenoh
# bridges) and whole (every loop on one host), 3 pairs, no recording either way. Prints each
# pair's wall-clock seconds (the split one from both starts to the later end, less the
# companion's start), whether the trajectories are equal bit for bit, and what the bridges
# carried and held.
#   bench/zenoh_lockstep.sh [BIN] [OUT]     (default target/release/flightloop, /tmp/zenoh_lockstep)
set -euo pipefail
cd "$(dirname "$0")/.."
B=${1:-target/release/flightloop}
O=${2:-/tmp/zenoh_lockstep}
rm -rf "$O"; mkdir -p "$O"
PORT=17953
cp configs/quadrotor.toml "$O/whole.toml"
python3 bench/zenoh_split_config.py "$O/split.toml" "$PORT"
now() { date +%s.%N; }
for i in 1 2 3; do
  t0=$(now)
  "$B" run "$O/split.toml" --lockstep --duration 60 --no-mcap --json --runs-dir "$O/split$i" > "$O/split$i.json" 2>/dev/null &
  M=$!
  "$B" run "$O/split.toml" --lockstep --host companion --duration 60 --no-mcap --json --runs-dir "$O/comp$i" > "$O/comp$i.json" 2>/dev/null
  wait $M
  t1=$(now)
  "$B" run "$O/whole.toml" --lockstep --duration 60 --no-mcap --json --runs-dir "$O/whole$i" > "$O/whole$i.json" 2>/dev/null
  t2=$(now)
  same=$(cmp -s "$O"/split$i/*/trajectory.csv "$O"/whole$i/*/trajectory.csv && echo equal || echo DIFFERENT)
  python3 - "$O" "$i" "$t0" "$t1" "$t2" "$same" <<'PY'
import json, sys
d, i, t0, t1, t2, same = sys.argv[1], sys.argv[2], *map(float, sys.argv[3:6]), sys.argv[6]
m = json.load(open(f"{d}/split{i}.json"))["zenoh"]
c = json.load(open(f"{d}/comp{i}.json"))["zenoh"]
lm, lc = m["lockstep"], c["lockstep"]
wait = lm["barrier_wait_s"]
print(f"pair {i}: split {t1 - t0:.2f} s (of which {wait:.2f} s waiting for the companion at the barrier), "
      f"whole {t2 - t1:.2f} s; trajectories {same}; ticks {lm['ticks_sent']} sent / {lc['ticks_delivered']} delivered, "
      f"acks {lc['acks_sent']} / {lm['acks_delivered']}, held {lm['held'] + lc['held']}, let go {lm['unmatched'] + lc['unmatched']}; "
      f"bridge CPU {m['cpu_s']:.2f} + {c['cpu_s']:.2f} s")
PY
done
