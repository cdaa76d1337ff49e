#!/usr/bin/env bash
# The run's time base, CLOCK_MONOTONIC against the calibrated CPU counter (issue 35), in one
# session and one binary: `bench --time-base monotonic` and `bench --time-base auto`
# alternate, N rounds, for `bench ipc` (bus / raw iceoryx2, each measured by that clock in
# the same blocks), `bench wakeup` (executive / cyclictest) and `bench e2e` (the default
# set's runs take the same [run] time_base). Prints each run's paired ratios.
#   bench/time_base_ab.sh [BIN] [N] [WHICH...]   (default target/release/flightloop, 3,
#                                                 ipc wakeup e2e)
set -euo pipefail
cd "$(dirname "$0")/.."
B=${1:-target/release/flightloop}
N=${2:-3}
shift $(( $# > 2 ? 2 : $# )) || true
WHICH=${*:-ipc wakeup e2e}
O=/tmp/flightloop-time-base-ab
rm -rf "$O"; mkdir -p "$O"
for i in $(seq "$N"); do
  for w in $WHICH; do
    for tb in monotonic auto; do
      case $w in
        ipc) args=(ipc --repeats 20) ;;
        wakeup) args=(wakeup --blocks 10 --loops 2000) ;;
        e2e) args=(e2e --seconds 10 --repeats 1) ;;
      esac
      "$B" bench --time-base "$tb" "${args[@]}" --out "$O/$w-$tb-$i.json" > "$O/$w-$tb-$i.txt" 2>&1
    done
  done
done
python3 - "$O" $WHICH <<'PY'
import json, sys, glob, os
o, which = sys.argv[1], sys.argv[2:]
def pr(p):
    return f"{p['median']:.3f} [{p['lo']:.3f}, {p['hi']:.3f}]" if p else "-"
for w in which:
    print(f"\n{w}:")
    for tb in ("monotonic", "auto"):
        for f in sorted(glob.glob(f"{o}/{w}-{tb}-*.json")):
            r = json.load(open(f))
            k = os.path.basename(f)[:-5]
            if w == "ipc":
                bus = next(s for s in r["series"] if s["name"] == "bus")["all"]
                raw = next(s for s in r["series"] if s["name"] == "iceoryx2")["all"]
                print(f"  {k}: bus/iceoryx2 p50 {pr(r['paired_bus_p50'])} p99 {pr(r['paired_bus_p99'])}; bus p50 {bus['p50']/1e3:.2f} us, iceoryx2 p50 {raw['p50']/1e3:.2f} us")
            elif w == "wakeup":
                print(f"  {k}: executive/cyclictest p50 {pr(r['paired_p50'])} p99 {pr(r['paired_p99'])} p99.9 {pr(r['paired_p999'])}")
            else:
                s = {x["name"]: x["all"] for x in r["series"]}
                d = s["data-triggered sensor_to_command"]
                ev = s["iceoryx2 event wake-up"]
                print(f"  {k}: data-triggered sensor_to_command p50 {d['p50']/1e3:.1f} us p99 {d['p99']/1e3:.1f} us; event wake-up p50 {ev['p50']/1e3:.1f} us; ratio {r['ratio_data_to_event_p50']:.2f}")
PY
