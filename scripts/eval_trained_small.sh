#!/usr/bin/env bash
# The small trained GeoFF3D against the simulated predictor, the same network untrained and the
# naive ground-plane baseline, on simulated scenes whose seeds were never used in training.
# Prints one markdown table (F@1, F@5, Chamfer, ATE, GDE per scene and predictor).
#
#   scripts/eval_trained_small.sh [MODEL_DIR] [WORK_DIR]
#
# MODEL_DIR holds config.json, weights.safetensors and initial.safetensors (default
# models/geoff3d-small); WORK_DIR receives the scenes and runs (default target/eval-small).
set -euo pipefail
cd "$(dirname "$0")/.."
model=${1:-models/geoff3d-small}
work=${2:-target/eval-small}
side=112
cargo build --release -q --bin geoff3d
bin=target/release/geoff3d
mkdir -p "$work"
scenes=("block:7" "corridor:8")
for s in "${scenes[@]}"; do
    preset=${s%%:*}
    seed=${s##*:}
    dir="$work/${preset}${seed}"
    [ -d "$dir/cams" ] || $bin synth --preset "$preset" --seed "$seed" --views 48 \
        --width 160 --height 120 --out "$dir" >/dev/null
done
predictors=(
    "trained-small|--predictor geoff3d --weights $model/weights.safetensors --model-config $model/config.json"
    "simulated:anchored|--predictor simulated:anchored"
    "untrained (same network)|--predictor geoff3d --weights $model/initial.safetensors --model-config $model/config.json"
    "ground-plane baseline|--predictor ground-plane"
)
echo "| scene | predictor | F@1 | F@5 | CD (m) | ATE (m) | GDE (°) |"
echo "|---|---|---:|---:|---:|---:|---:|"
for s in "${scenes[@]}"; do
    name="${s%%:*}${s##*:}"
    for p in "${predictors[@]}"; do
        label=${p%%|*}
        flags=${p#*|}
        run="$work/runs/$name-$(echo "$label" | tr -c 'a-z0-9' '_')"
        # shellcheck disable=SC2086
        $bin reconstruct "$work/$name" --out "$run" $flags --max-side $side >/dev/null 2>&1 \
            || { echo "| $name | $label | failed: see $bin reconstruct $work/$name --out $run $flags |"; continue; }
        $bin eval "$run" --gt "$work/$name" --out "$run/metrics.json" >/dev/null 2>&1
        python3 - "$run/metrics.json" "$name" "$label" <<'PY'
import json, sys
m = json.load(open(sys.argv[1]))
f = lambda k, d=3: f"{m[k]:.{d}f}" if m.get(k) is not None else "n/a"
print(f"| {sys.argv[2]} | {sys.argv[3]} | {f('fscore_1')} | {f('fscore_5')} | {f('chamfer_l1', 2)} | {f('ate_rmse', 2)} | {f('gde_mean_deg', 2)} |")
PY
    done
done
echo
echo "CPU: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs)"
