#!/usr/bin/env bash
# Two flightloop binaries A and B against each other on the split mission (position loop on
# host "companion", tcp on loopback, 20 s in real time), interleaved, 3 rounds: the Zenoh
# bridges' latency, delivery and CPU. Used for a build without Zenoh's `stats` feature
# against one with it (remove "stats" from the zenoh features in Cargo.toml, build, copy).
#   bench/zenoh_bin_ab.sh /abs/A /abs/B [OUT]     (default OUT /tmp/zenoh_bin_ab)
set -euo pipefail
cd "$(dirname "$0")/.."
A=$1; B=$2; O=${3:-/tmp/zenoh_bin_ab}; rm -rf $O; mkdir -p $O
PORT=17971
for i in 1 2 3; do
  for b in A B; do
    python3 bench/zenoh_split_config.py "$O/s.toml" "$PORT"
    "${!b}" run "$O/s.toml" --duration 20 --no-mcap --json --runs-dir "$O/main-$b" > "$O/main-$b$i.json" 2>/dev/null &
    M=$!
    "${!b}" run "$O/s.toml" --host companion --duration 20 --no-mcap --json --runs-dir "$O/comp-$b" > "$O/comp-$b$i.json" 2>/dev/null
    wait $M
    PORT=$((PORT+1))
  done
done
python3 - $O <<'PY'
import json,sys
d=sys.argv[1]
for i in (1,2,3):
  for b in ("A","B"):
    m=json.load(open(f"{d}/main-{b}{i}.json")); c=json.load(open(f"{d}/comp-{b}{i}.json"))
    zm,zc=m["zenoh"],c["zenoh"]; st=zc["imported"]["state"]; sp=zm["imported"]["velocity_sp"]
    print(f"round {i} {b}: state {st['delivered']}/{zm['exported']['state']} p50 {st['latency_us'][0]:.0f} us p99 {st['latency_us'][1]:.0f} us; velocity_sp p50 {sp['latency_us'][0]:.0f} us p99 {sp['latency_us'][1]:.0f} us; CPU main {zm['cpu_s']:.2f} companion {zc['cpu_s']:.2f}")
PY
