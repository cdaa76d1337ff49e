#!/usr/bin/env bash
# The MAVLink bridge's cost to the loops, interleaved in one session: the default mission in
# real time for 20 s with and without a [mavlink] table (5 pairs; telemetry to a UDP sink on
# loopback, as QGroundControl would take it), the same settings otherwise (priorities, cores,
# wake-up). Prints loop timing on / off, the bridge's sample-to-datagram latency and its CPU.
#   bench/mavlink_ab.sh [BIN] [OUT]     (default target/release/flightloop, /tmp/mavlink_ab)
set -euo pipefail
cd "$(dirname "$0")/.."
B=${1:-target/release/flightloop}
O=${2:-/tmp/mavlink_ab}
rm -rf "$O"; mkdir -p "$O"
PORT=14990
cp configs/quadrotor.toml "$O/off.toml"
{ cat configs/quadrotor.toml; printf '\n[mavlink]\nendpoints = ["127.0.0.1:%s"]\n' "$PORT"; } > "$O/on.toml"
python3 -c "
import socket
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.bind(('127.0.0.1', $PORT))
while True: s.recv(4096)
" &
SINK=$!
trap 'kill $SINK' EXIT
for i in 1 2 3 4 5; do
  "$B" run "$O/on.toml" --duration 20 --json --runs-dir "$O/on" > "$O/on$i.json" 2>/dev/null
  "$B" run "$O/off.toml" --duration 20 --json --runs-dir "$O/off" > "$O/off$i.json" 2>/dev/null
done
python3 - "$O" <<'PY'
import json, statistics as st, sys
d = sys.argv[1]
load = lambda n: json.load(open(f"{d}/{n}"))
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
m = [load(f"on{i}.json")["mavlink"] for i in range(1, 6)]
print("bridge: state sample -> ATTITUDE datagram p50 [us]", [x["latency_us"]["p50"] for x in m],
      "p99", [x["latency_us"]["p99"] for x in m], "max", [x["latency_us"]["max"] for x in m])
print("bridge CPU per 20 s run [s]:", [round(x["cpu_s"], 3) for x in m], "datagrams:", [sum(x["sent"].values()) for x in m])
PY
