#!/usr/bin/env bash
# The recorder's cost in lockstep, two binaries interleaved in one session: the 60 s default
# mission with run.mcap and without (--no-mcap, the same binary's baseline), 5 rounds, each
# round every binary once each way. Prints per binary the whole command's wall time with and
# without the recording (median and range), the recording's share of it, the recorder's CPU
# time, the samples it missed and how often the master waited for it.
#   bench/recorder_lockstep_ab.sh OLD_BIN NEW_BIN [OUT]     (default OUT /tmp/recorder_ab)
set -euo pipefail
cd "$(dirname "$0")/.."
OLD=$1
NEW=$2
O=${3:-/tmp/recorder_ab}
rm -rf "$O"; mkdir -p "$O"
for i in 1 2 3 4 5; do
  for tag in old new; do
    b=$OLD; [ "$tag" = new ] && b=$NEW
    /usr/bin/time -f "$tag on $i %e" "$b" run --lockstep --json --runs-dir "$O/$tag-on" > "$O/$tag-on$i.json" 2>>"$O/times.txt"
    /usr/bin/time -f "$tag off $i %e" "$b" run --lockstep --json --no-mcap --runs-dir "$O/$tag-off" > "$O/$tag-off$i.json" 2>>"$O/times.txt"
  done
done
python3 - "$O" <<'PY'
import json, statistics as st, sys
d = sys.argv[1]
wall = {}
for line in open(f"{d}/times.txt"):
    w = line.split()
    if len(w) == 4 and w[1] in ("on", "off"):
        wall.setdefault((w[0], w[1]), []).append(float(w[3]))
print("binary  with run.mcap [s]       --no-mcap [s]         recording share  recorder CPU [s]  missed  master waits")
for tag in ("old", "new"):
    on, off = wall[(tag, "on")], wall[(tag, "off")]
    recs = [json.load(open(f"{d}/{tag}-on{i}.json"))["recording"] for i in range(1, 6)]
    waits = []
    for i in range(1, 6):
        r = json.load(open(f"{d}/{tag}-on{i}.json"))
        waits.append(sum(l.get("counters", {}).get("lockstep.recorder_waits", 0) for l in r["loops"]))
    share = (st.median(on) - st.median(off)) / st.median(on)
    cpu = [r.get("cpu_s", 0.0) for r in recs]
    print(f"{tag:6}  {st.median(on):.2f} [{min(on):.2f}, {max(on):.2f}]    {st.median(off):.2f} [{min(off):.2f}, {max(off):.2f}]    {100 * share:5.1f} %          {st.median(cpu):.2f} [{min(cpu):.2f}, {max(cpu):.2f}]  {max(r.get('missed', 0) for r in recs):6}  {st.median(waits):.0f}")
PY
