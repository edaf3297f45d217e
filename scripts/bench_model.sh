#!/usr/bin/env bash
# CPU benchmark of the networks of crates/model (see docs/benchmarks-model.md): builds the
# example in release, then runs each case in its own process (so each peak RSS belongs to one
# case) and prints its result line with the date and the load average before and after it.
#
#   scripts/bench_model.sh                 # every case of the reference timings
#   scripts/bench_model.sh pi3_n2 pi3_tiny # only these
#
# The build uses $CARGO_TARGET_DIR when set (default: target/).
set -euo pipefail
cd "$(dirname "$0")/.."

cases=("$@")
if [ ${#cases[@]} -eq 0 ]; then
    cases=(pi3_tiny pi3x_tiny geoff3d_tiny pi3_n2 pi3_n4 pi3_n8 pi3x_n2 pi3x_n4 pi3x_n4_priors)
fi

cargo build --release -p geoff3d-model --example bench_model
bin="${CARGO_TARGET_DIR:-target}/release/examples/bench_model"

echo "# $(date -u +%Y-%m-%dT%H:%M:%SZ), $(nproc) CPUs: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //')"
for case in "${cases[@]}"; do
    before=$(cut -d' ' -f1-3 /proc/loadavg)
    start=$(date -u +%H:%M:%S)
    line=$("$bin" "$case")
    after=$(cut -d' ' -f1-3 /proc/loadavg)
    echo "$line start $start UTC | load before $before | load after $after |"
done
