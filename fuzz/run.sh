#!/bin/sh
# Runs every fuzz target under libFuzzer (cargo fuzz, nightly) for SECS seconds each
# (default 60), starting from the committed corpus; new inputs that widen coverage land in
# fuzz/corpus/<target>/ (review and commit the ones worth keeping), crashes in
# fuzz/artifacts/<target>/. Usage: fuzz/run.sh [SECS] [TARGET...]
set -eu
cd "$(dirname "$0")/.."
secs=${1:-60}
[ $# -gt 0 ] && shift
targets=${*:-"loopset fault_file design_json vehicle control inject campaign tables"}
for t in $targets; do
    echo "== $t ($secs s)"
    cargo +nightly fuzz run "$t" "fuzz/corpus/$t" -- -max_total_time="$secs" -max_len=16384 -timeout=10
done
