#!/usr/bin/env bash
# The two lockstep executors, interleaved in one session: the default 60 s mission as
# `run --lockstep` (a process per loop, recording on), `run --lockstep --no-mcap`, and `sim`
# (every loop in one thread), whole command, N rounds; then the shipped attitude-gain
# campaign (8 runs x 20 s) on one job with `sim` (the default) and with `--processes`.
# Prints medians and ranges, the ticks' own pace of `sim` (its report's note), and
# simulated seconds per wall second.
#   bench/executors.sh [BIN] [N]     (default target/release/flightloop, 5)
set -euo pipefail
cd "$(dirname "$0")/.."
B=${1:-target/release/flightloop}
N=${2:-5}
O=/tmp/flightloop-executors
rm -rf "$O"; mkdir -p "$O"
t() { local s; s=$(date +%s.%N); "$@" > "$O/last.json" 2>/dev/null; echo "$(date +%s.%N) - $s" | bc; }
for i in $(seq "$N"); do
  echo "ls $(t "$B" run --lockstep --json --runs-dir "$O/ls")" >> "$O/times"
  echo "ls-nomcap $(t "$B" run --lockstep --no-mcap --json --runs-dir "$O/lsn")" >> "$O/times"
  echo "sim $(t "$B" sim --json --runs-dir "$O/sim")" >> "$O/times"
  python3 -c "import json; print('simticks', json.load(open('$O/last.json'))['notes'][-1].split(' in ')[1].split(' s ')[0])" >> "$O/times"
done
for i in 1 2; do
  rm -rf "$O/c-sim" "$O/c-proc"
  echo "campaign-sim $(t "$B" campaign configs/campaigns/attitude-gain.toml --jobs 1 --out "$O/c-sim" --json)" >> "$O/times"
  echo "campaign-processes $(t "$B" campaign configs/campaigns/attitude-gain.toml --jobs 1 --processes --out "$O/c-proc" --json)" >> "$O/times"
done
cmp "$O/c-sim/campaign.json" "$O/c-proc/campaign.json" && echo "the two campaigns' reports are the same, byte for byte"
python3 - "$O/times" <<'PY'
import sys, statistics as st
rows = {}
for l in open(sys.argv[1]):
    k, v = l.split(); rows.setdefault(k, []).append(float(v))
sim_s = {"ls": 60, "ls-nomcap": 60, "sim": 60, "simticks": 60, "campaign-sim": 160, "campaign-processes": 160}
for k, v in rows.items():
    m = st.median(v)
    print(f"{k:20} median {m:7.3f} s  [{min(v):.3f}, {max(v):.3f}]  {sim_s[k] / m:6.0f} simulated s per wall s  (n={len(v)})")
PY
