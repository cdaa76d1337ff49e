#!/bin/sh
# Digests of the lockstep trajectories of the two reference missions, to show that a change
# leaves the flight bit for bit as it was: run it with the binary before and after.
#   bench/lockstep_digests.sh [BINARY]   (default ./target/release/flightloop)
set -eu
bin=${1:-./target/release/flightloop}
root=$(cd "$(dirname "$0")/.." && pwd)
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
for cfg in quadrotor fixedwing; do
    "$bin" run "$root/configs/$cfg.toml" --lockstep --runs-dir "$work/$cfg" --json >/dev/null 2>&1
    traj=$(find "$work/$cfg" -name trajectory.csv | head -1)
    printf '%s  %s.toml lockstep trajectory.csv (%s rows)\n' \
        "$(sha256sum "$traj" | cut -d' ' -f1)" "$cfg" "$(($(wc -l <"$traj") - 1))"
done
