#!/usr/bin/env bash
# The Zenoh bridge against Zenoh itself, interleaved in one session (issue 36): per round,
# Zenoh's own one-way latency on a TCP loopback link (`flightloop zenoh-pingpong`: two Zenoh
# peers, 200 B, express publishers, one round trip a millisecond, 5000 of them; half the
# round trip), then the default mission split over two hosts on this machine (its position
# loop on "companion", as bench/zenoh_links.sh) over the same kind of link for 20 s, with
# the bridges' publication-to-delivery latency of `state` (1 kHz, main -> companion) and
# `velocity_sp` (50 Hz back), their CPU, and each bridge's estimate of the other's clock
# (one machine: the true offset is 0). 3 rounds. With ZLINK=quic in the environment, both over
# QUIC with the test certificates of tests/fixtures/zenoh-tls (the split with [zenoh.tls] and
# its access control, the ping-pong with the same CA and main's certificate).
#   [ZLINK=quic] bench/zenoh_vs_own.sh [BIN] [OUT] [PINGPONG_BIN]
#     (default target/release/flightloop, /tmp/zenoh_vs_own, BIN: the ping-pong can come
#     from another binary, so that an older bridge is measured against the same baseline)
set -euo pipefail
cd "$(dirname "$0")/.."
B=${1:-target/release/flightloop}
O=${2:-/tmp/zenoh_vs_own}
P=${3:-$B}
rm -rf "$O"; mkdir -p "$O"
PORT=17961
LINK=${ZLINK:-tcp}
TLS=()
if [ "$LINK" != tcp ]; then
  F=tests/fixtures/zenoh-tls
  TLS=(--ca "$F/ca.pem" --cert "$F/main.pem" --key "$F/main.key")
fi
for i in 1 2 3; do
  "$P" zenoh-pingpong --endpoint "$LINK/127.0.0.1:$PORT" "${TLS[@]}" --samples 5000 --payload 200 --json > "$O/own$i.json"
  PORT=$((PORT + 1))
  ZLINK=$LINK python3 bench/zenoh_split_config.py "$O/split$i.toml" "$PORT"
  "$B" run "$O/split$i.toml" --duration 20 --no-mcap --json --runs-dir "$O/main" > "$O/main$i.json" 2>/dev/null &
  M=$!
  "$B" run "$O/split$i.toml" --host companion --duration 20 --no-mcap --json --runs-dir "$O/comp" > "$O/comp$i.json" 2>/dev/null
  wait $M
  PORT=$((PORT + 1))
done
python3 - "$O" <<'PY'
import json, statistics as st, sys
d = sys.argv[1]
rows = []
print("| round | Zenoh own one way p50 / p99 us | bridged state p50 / p99 us | bridged velocity_sp p50 / p99 us | state p50 / own p50 | bridges' CPU s (main, companion) | clock offset +- bound us (main's of companion, companion's of main) |")
print("|---|---|---|---|---|---|---|")
for i in (1, 2, 3):
    own = json.load(open(f"{d}/own{i}.json"))
    m = json.load(open(f"{d}/main{i}.json"))["zenoh"]; c = json.load(open(f"{d}/comp{i}.json"))["zenoh"]
    st_, sp = c["imported"]["state"]["latency_us"], m["imported"]["velocity_sp"]["latency_us"]
    o = own["one_way_us"]
    k = lambda z, h: z["clocks"].get(h, {})
    ck = lambda e: f"{e.get('offset_ns', 0) / 1e3:+.1f} +- {e.get('rtt_ns', 0) / 2e3:.1f}"
    rows.append((o[0], st_[0], sp[0]))
    print(f"| {i} | {o[0]:.1f} / {o[1]:.1f} | {st_[0]:.0f} / {st_[1]:.0f} | {sp[0]:.0f} / {sp[1]:.0f} | {st_[0] / o[0]:.2f} | "
          f"{m['cpu_s']:.2f}, {c['cpu_s']:.2f} | {ck(k(m, 'companion'))}, {ck(k(c, 'main'))} |")
print(f"median: own p50 {st.median(r[0] for r in rows):.1f} us, state p50 {st.median(r[1] for r in rows):.0f} us, "
      f"velocity_sp p50 {st.median(r[2] for r in rows):.0f} us, state / own {st.median(r[1] / r[0] for r in rows):.2f}")
PY
