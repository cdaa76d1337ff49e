#!/usr/bin/env bash
# Zenoh's links against each other: the default mission split over two hosts on this machine
# (as bench/zenoh_split.sh) over tcp, quic and tls (the last two with the test certificates
# of tests/fixtures/zenoh-tls and the access control), in real time for 20 s, the three
# interleaved, 3 rounds. Prints, per run, the bridges' publication-to-delivery latency of
# `state` (1 kHz, main -> companion) and `velocity_sp` (50 Hz back), what was delivered of
# what was sent, the bridges' CPU time, and the problems the reports name. Same binary, same
# loops, priorities and cores in every run; only the link differs.
#   bench/zenoh_links.sh [BIN] [OUT]     (default target/release/flightloop, /tmp/zenoh_links)
set -euo pipefail
cd "$(dirname "$0")/.."
B=${1:-target/release/flightloop}
O=${2:-/tmp/zenoh_links}
rm -rf "$O"; mkdir -p "$O"
PORT=17941
for i in 1 2 3; do
  for link in tcp quic tls; do
    ZLINK=$link python3 bench/zenoh_split_config.py "$O/$link.toml" "$PORT"
    "$B" run "$O/$link.toml" --duration 20 --no-mcap --json --runs-dir "$O/main-$link" > "$O/main-$link$i.json" 2>/dev/null &
    M=$!
    "$B" run "$O/$link.toml" --host companion --duration 20 --no-mcap --json --runs-dir "$O/comp-$link" > "$O/comp-$link$i.json" 2>/dev/null
    wait $M
    PORT=$((PORT + 1))
  done
done
python3 - "$O" <<'PY'
import json, sys
d = sys.argv[1]
f = lambda l: "p50 %.0f us, p99 %.0f us, max %.0f us" % tuple(l)
for i in (1, 2, 3):
    for link in ("tcp", "quic", "tls"):
        m = json.load(open(f"{d}/main-{link}{i}.json")); c = json.load(open(f"{d}/comp-{link}{i}.json"))
        zm, zc = m["zenoh"], c["zenoh"]
        dead = [h for h, z in (("main", zm), ("companion", zc))
                if any("bridge failed" in p for p in z["problems"])]
        if dead:
            print(f"round {i} {link}: the bridge of {' and '.join(dead)} failed: "
                  + "; ".join(p for z in (zm, zc) for p in z["problems"] if "failed" in p))
            continue
        st, sp = zc["imported"]["state"], zm["imported"]["velocity_sp"]
        print(f"round {i} {link}: state {st['delivered']}/{zm['exported']['state']} {f(st['latency_us'])}; "
              f"velocity_sp {sp['delivered']}/{zc['exported']['velocity_sp']} {f(sp['latency_us'])}; "
              f"CPU main {zm['cpu_s']:.2f} s, companion {zc['cpu_s']:.2f} s; "
              f"problems {len(zm['problems']) + len(zc['problems'])}")
PY
