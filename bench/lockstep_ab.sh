#!/bin/sh
# A/B of lockstep speed: 5 interleaved runs of the default mission with two binaries, the
# one before a change at /tmp/fl_before and the one after at /tmp/fl_after.
#   cp <old>/flightloop /tmp/fl_before; cp target/release/flightloop /tmp/fl_after
#   bench/lockstep_ab.sh            (CFG=configs/fixedwing.toml for the other mission)
set -eu
root=$(cd "$(dirname "$0")/.." && pwd)
cfg=${CFG:-$root/configs/quadrotor.toml}
for i in 1 2 3 4 5; do
  for tag in before after; do
    bin=/tmp/fl_$tag
    work=$(mktemp -d)
    t0=$(date +%s.%N)
    "$bin" run "$cfg" --lockstep --runs-dir "$work" --json > "$work/out.json" 2>/dev/null
    t1=$(date +%s.%N)
    rep=$(find "$work" -name report.json | head -1)
    python3 - "$rep" "$tag" "$t0" "$t1" <<'PY'
import json,sys
r=json.load(open(sys.argv[1])); t0,t1=float(sys.argv[3]),float(sys.argv[4])
m=[l for l in r['loops'] if l['kind']=='plant'][0]
print(f"{sys.argv[2]:6} wall {t1-t0:6.2f} s  lockstep phase (plant active) {m.get('achieved_rate_hz',0) and m['releases']/m['achieved_rate_hz']:6.2f} s  sim {r['duration_s']} s")
PY
    rm -rf "$work"
  done
done
