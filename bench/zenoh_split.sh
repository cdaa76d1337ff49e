#!/usr/bin/env bash
# The default mission over two hosts on this machine, through the Zenoh bridges: its position
# loop on host "companion" (a second `flightloop run --host companion`, its own run and
# iceoryx2 services), the rest on "main", in real time for 20 s, 3 times. Prints, per run, the
# bridges' publication-to-delivery latency (state 1 kHz main -> companion, velocity_sp 50 Hz
# back), throughput, the clock estimate and the bridges' CPU time. The iceoryx2 baseline of the
# same run: the attitude loop's age of the state it is released by (trigger = "state": a
# publication-to-read on iceoryx2 in the same process set, the same priorities and cores).
#   bench/zenoh_split.sh [BIN] [OUT]     (default target/release/flightloop, /tmp/zenoh_split)
set -euo pipefail
cd "$(dirname "$0")/.."
B=${1:-target/release/flightloop}
O=${2:-/tmp/zenoh_split}
rm -rf "$O"; mkdir -p "$O"
PORT=17931
python3 bench/zenoh_split_config.py "$O/split.toml" "$PORT"
for i in 1 2 3; do
  "$B" run "$O/split.toml" --duration 20 --no-mcap --json --runs-dir "$O/main" > "$O/main$i.json" 2>/dev/null &
  M=$!
  "$B" run "$O/split.toml" --host companion --duration 20 --no-mcap --json --runs-dir "$O/comp" > "$O/comp$i.json" 2>/dev/null
  wait $M
done
python3 - "$O" <<'PY'
import json, sys
d = sys.argv[1]
for i in (1, 2, 3):
    m = json.load(open(f"{d}/main{i}.json")); c = json.load(open(f"{d}/comp{i}.json"))
    zm, zc = m["zenoh"], c["zenoh"]
    st, sp = zc["imported"]["state"], zm["imported"]["velocity_sp"]
    att = next(l for l in m["loops"] if l["name"] == "attitude")
    age = next(x for x in att["inputs"] if x["topic"] == "state")["age_ns"]
    f = lambda l: "p50 %.0f us, p99 %.0f us, max %.0f us" % tuple(l)
    print(f"run {i}:")
    print(f"  state main->companion: {st['delivered']} of {zm['exported']['state']} delivered ({st['delivered']/20:.0f}/s), {f(st['latency_us'])}")
    print(f"  velocity_sp companion->main: {sp['delivered']} of {zc['exported']['velocity_sp']}, {f(sp['latency_us'])}")
    print(f"  iceoryx2 baseline (attitude's state age, same run): p50 {age['p50']/1e3:.0f} us, p99 {age['p99']/1e3:.0f} us, max {age['max']/1e3:.0f} us")
    k = zm["clocks"]["companion"]
    print(f"  clock of companion at main: {k['offset_ns']/1e3:+.1f} us, within {k['rtt_ns']/2e3:.1f} us")
    print(f"  bridge CPU: main {zm['cpu_s']:.2f} s, companion {zc['cpu_s']:.2f} s of 20 s; drops {zm['dropped']}+{zc['dropped']}, refused {zm['refused']} {zc['refused']}")
PY
