#!/usr/bin/env bash
# The GPU check of the networks, run on a GPU machine that has the NVIDIA driver, Python with
# NVIDIA's CUDA 13 libraries (a PyTorch environment) and no Rust toolchain. Build and pack first,
# on any machine: scripts/build_cuda.sh (→ target/cuda-dist, which travels with the checkout).
#
#   scripts/gpu_check.sh            # the full check, about 5 minutes on one H100
#   scripts/gpu_check.sh --quick    # small sizes: a smoke test of this script itself
#
# It runs, and prints as one table:
#   1. the tiny parity fixtures (Pi3, Pi3X, GeoFF3D, VGGT) on the GPU in f32 and bf16, against the
#      PyTorch reference's outputs (f32 within 1e-4·max|ref|; bf16 within 24 rounding units,
#      the bound derived in crates/model/tests/precision.rs);
#   2. one forward of a 30-view 518×392 chunk of full-size Pi3X and GeoFF3D (with all priors),
#      f32 and bf16: median time and peak GPU memory;
#   3. `geoff3d reconstruct` of a 300-view simulated block with the full-size GeoFF3D network
#      (deterministic synthetic weights: the run exercises SLRF around a real network of the
#      real size; its geometry is meaningless, its timings are not);
#   4. one stage-2 training micro-step of the full-size GeoFF3D (constructor initialisation,
#      4 views at 518×392, gradient checkpointing, with the AdamW update), bf16 and f32: time
#      of each part and peak GPU memory.
#
# Environment: GPU_CHECK_DEVICE (default cuda; `cpu` runs the same steps on the CPU build),
# GPU_CHECK_STEPS (default parity,forward,reconstruct,train: a rerun can take fewer),
# GEOFF3D_BIN and BENCH_MODEL_BIN (binaries to use instead of those packed in target/cuda-dist),
# GPU_CHECK_WORK (scratch folder, default target/gpu-check). The table and the logs are
# also written to $OUT when it is set.
set -uo pipefail
cd "$(dirname "$0")/.."

quick=0
[ "${1:-}" = "--quick" ] && quick=1
device="${GPU_CHECK_DEVICE:-cuda}"
steps=",${GPU_CHECK_STEPS:-parity,forward,reconstruct,train},"
wanted() { [[ "$steps" == *",$1,"* ]]; }
dist=target/cuda-dist
work="${GPU_CHECK_WORK:-target/gpu-check}"
logs="$work/logs"
rm -rf "$work"
mkdir -p "$work/bin" "$logs"
started=$(date +%s)

note() { echo "== $(date -u +%H:%M:%S) $*" >&2; }

# --- binaries and libraries ----------------------------------------------------------------
unpack() {
    local name=$1 override=$2
    if [ -n "$override" ]; then
        [ -x "$override" ] || { echo "error: $override is not an executable" >&2; exit 1; }
        echo "$override"
    elif [ -f "$dist/$name.xz" ]; then
        xz -dc "$dist/$name.xz" >"$work/bin/$name" && chmod +x "$work/bin/$name"
        echo "$work/bin/$name"
    else
        echo "error: $dist/$name.xz missing: run scripts/build_cuda.sh first" >&2
        exit 1
    fi
}
geoff3d=$(unpack geoff3d "${GEOFF3D_BIN:-}") || exit 1
bench=$(unpack bench_model "${BENCH_MODEL_BIN:-}") || exit 1
fixtures="$dist/fixtures"
[ -d "$fixtures" ] || fixtures=../shared/fixtures/model

if [ "$device" != cpu ]; then
    # cuBLAS, cuRAND, NVRTC and the CUDA runtime from the Python environment's NVIDIA wheels
    # (or wherever the loader does not already find them); the driver's libcuda is the system's.
    for lib in libcublas.so.13 libcublasLt.so.13 libcurand.so.10 libnvrtc.so.13 libcudart.so.13; do
        if ! ldconfig -p | grep -q "$lib"; then
            found=$(python3 - "$lib" <<'EOF'
import glob, os, site, sys
roots = site.getsitepackages() + [site.getusersitepackages()]
for root in roots:
    for hit in glob.glob(os.path.join(root, "**", sys.argv[1]), recursive=True):
        print(os.path.dirname(hit))
        raise SystemExit
EOF
            )
            [ -n "$found" ] && LD_LIBRARY_PATH="$found${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
        fi
    done
    export LD_LIBRARY_PATH
    missing=$(ldd "$geoff3d" | grep "not found" || true)
    if [ -n "$missing" ]; then
        echo "error: libraries not found for $geoff3d:" >&2
        echo "$missing" >&2
        exit 1
    fi
    nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader >&2 || true
fi

# --- measuring -------------------------------------------------------------------------------
rows=()
# row FIELD…: one line of the table.
row() {
    local IFS='|'
    local joined="$*"
    rows+=("| ${joined//|/ | } |")
}

# run LOG CMD…: the command's output in $logs/LOG; sets $status, $secs and $peak_gib (the
# GPU's memory in use at its peak, above what was in use before; "n/a" on the CPU).
run() {
    local log="$logs/$1"
    shift
    local sampler="" base=0
    if [ "$device" != cpu ] && command -v nvidia-smi >/dev/null; then
        base=$(nvidia-smi --query-gpu=memory.used --format=csv,noheader,nounits | head -n 1)
        nvidia-smi --query-gpu=memory.used --format=csv,noheader,nounits -lms 100 >"$log.mem" &
        sampler=$!
    fi
    local t0
    t0=$(date +%s.%N)
    "$@" >"$log" 2>&1
    status=$?
    secs=$(python3 -c "import sys; print(f'{float(sys.argv[2]) - float(sys.argv[1]):.1f}')" "$t0" "$(date +%s.%N)")
    if [ -n "$sampler" ]; then
        kill "$sampler" 2>/dev/null
        wait "$sampler" 2>/dev/null
        peak_gib=$(python3 -c "import sys; v=[int(l) for l in open(sys.argv[1]) if l.strip().isdigit()]; print(f'{(max(v, default=0) - int(sys.argv[2])) / 1024:.1f}')" "$log.mem" "$base")
    else
        peak_gib=n/a
    fi
    [ "$status" = 0 ] || { note "FAILED ($status): $*"; tail -n 5 "$log" >&2; }
}

verdict() { [ "$1" = 0 ] && echo ok || echo "FAILED (exit $1, see $2)"; }

# --- 1. parity of the tiny fixtures ----------------------------------------------------------
wanted parity && note "parity of the tiny fixtures on $device"
for case in pi3_tiny pi3x_tiny geoff3d_tiny vggt_tiny; do
    wanted parity || break
    case_dir="$fixtures/$case"
    # Outside the packed folder VGGT's fixture is the repository's own.
    [ -d "$case_dir" ] || case_dir=crates/model/tests/fixtures/$case
    keys=points,local_points,camera_poses,conf
    [ "$case" != pi3_tiny ] && keys=$keys,rays,metric
    [ "$case" = vggt_tiny ] && keys=pose_enc,depth,depth_conf,world_points,world_points_conf,extrinsic,intrinsic
    for dtype in f32 bf16; do
        tolerance=1e-4
        [ "$dtype" = bf16 ] && tolerance=0.09375 # 24 · 2^-8
        [ "$dtype" = bf16 ] && [ "$case" = vggt_tiny ] && tolerance=0.1171875 # 30 · 2^-8
        out="$work/$case.$dtype.safetensors"
        run "$case.$dtype.run" "$geoff3d" weights run --config "$case_dir/config.json" \
            --weights "$case_dir/weights.safetensors" --inputs "$case_dir/inputs.safetensors" \
            --out "$out" --device "$device" --dtype "$dtype"
        forward=$(grep -oE 'forward [0-9.]+ s' "$logs/$case.$dtype.run" | head -n 1)
        if [ "$status" = 0 ]; then
            run "$case.$dtype.compare" "$geoff3d" weights compare "$out" "$case_dir/outputs.safetensors" \
                --keys "$keys" --tolerance "$tolerance"
            worst=$(grep -oE 'worst .*' "$logs/$case.$dtype.compare" | tail -n 1)
            [ "$status" = 0 ] || worst=$(tail -n 1 "$logs/$case.$dtype.compare")
        else
            worst="-"
        fi
        row "parity $case" "$dtype" "${forward:-"-"}" "-" "$(verdict "$status" "$case.$dtype.*"): ${worst:-"-"} (tolerance $tolerance)"
    done
done

# --- 2. a 30-view 518×392 chunk of the full-size networks -------------------------------------
if [ "$quick" = 1 ]; then shape=n2; else shape=n30; fi
size=392x518
[ "$quick" = 1 ] && size=224x224
for variant in pi3x geoff3d; do
    wanted forward || break
    weights="$work/$variant.safetensors"
    note "synthetic full-size $variant weights"
    run "$variant.init" "$geoff3d" weights init --config "$variant" --out "$weights"
    [ "$status" = 0 ] || { row "init $variant" "-" "-" "-" "$(verdict "$status" "$variant.init")"; continue; }
    for dtype in f32 bf16; do
        case_name="${variant}_${shape}_priors_${size}"
        note "forward $case_name $dtype"
        run "$case_name.$dtype" "$bench" "$case_name" --weights "$weights" --device "$device" \
            --dtype "$dtype" --runs 3
        median=$(grep -oE 'median [0-9.]+ s' "$logs/$case_name.$dtype" | head -n 1)
        row "forward $case_name" "$dtype" "${median:-"-"}" "$peak_gib" "$(verdict "$status" "$case_name.$dtype")"
    done
    rm -f "$weights"
done

# --- 3. reconstruct a simulated block with the full-size GeoFF3D ------------------------------
views=300 scene_size=(--width 518 --height 392)
# Small images too: the smoke test runs on a CPU.
[ "$quick" = 1 ] && views=40 scene_size=(--width 224 --height 168)
if wanted reconstruct; then
    note "synthetic block of $views views"
    run synth "$geoff3d" synth --preset block --views "$views" --seed 7 "${scene_size[@]}" --out "$work/scene"
    if [ "$status" = 0 ]; then
        model_config=()
        config=geoff3d
        if [ "$quick" = 1 ]; then
            # The tiny GeoFF3D config keeps the smoke test short on a CPU.
            config="$fixtures/geoff3d_tiny/config.json"
            model_config=(--model-config "$config")
        fi
        run reconstruct.init "$geoff3d" weights init --config "$config" --out "$work/geoff3d.safetensors"
        for dtype in bf16; do
            note "reconstruct $views views with GeoFF3D ($dtype)"
            run "reconstruct.$dtype" "$geoff3d" reconstruct "$work/scene" --out "$work/run.$dtype" \
                --predictor geoff3d --weights "$work/geoff3d.safetensors" "${model_config[@]}" \
                --device "$device" --dtype "$dtype"
            detail="-"
            if [ "$status" = 0 ]; then
                detail=$(python3 - "$work/run.$dtype/report.json" <<'EOF'
import json, sys
r = json.load(open(sys.argv[1]))
t = r.get("timings_s", {})
print(f"{len(r.get('chunks', []))} chunks, predictor {t.get('predictor', 0):.1f} s, inference "
      f"loop {t.get('inference', 0):.1f} s, alignment {t.get('alignment', 0):.1f} s, fusion "
      f"{t.get('fusion', 0):.1f} s, export {t.get('export', 0):.1f} s")
EOF
                )
            fi
            row "reconstruct block $views views, GeoFF3D $([ "$quick" = 1 ] && echo tiny || echo full size)" "$dtype" "wall ${secs} s" "$peak_gib" "$(verdict "$status" "reconstruct.$dtype"): $detail"
        done
    else
        row "synth block $views views" "-" "-" "-" "$(verdict "$status" synth)"
    fi
fi

# --- 4. one training micro-step of the full-size GeoFF3D, stage 2 ---------------------------------
if wanted train; then
    train_config=geoff3d train_label="full size" train_size=(--views 4 --width 518 --height 392)
    if [ "$quick" = 1 ]; then
        train_config="$fixtures/geoff3d_tiny/config.json" train_label=tiny
        train_size=(--views 2 --width 112 --height 84)
    fi
    for dtype in bf16 f32; do
        note "stage-2 training step, GeoFF3D $train_label, $dtype, gradient checkpointing"
        run "train.$dtype" "$geoff3d" bench train-step --model-config "$train_config" --stage 2 \
            "${train_size[@]}" --device "$device" --dtype "$dtype" --gradient-checkpointing --with-optimizer
        # "| part | seconds | …" rows of the benchmark's own table → "part s, …".
        parts=$(grep -E '^\| (forward|backward|clip)' "$logs/train.$dtype" | awk -F'|' '{gsub(/^ +| +$/, "", $2); gsub(/ /, "", $3); printf "%s%s %s s", sep, $2, $3; sep=", "}')
        row "train step stage 2, GeoFF3D $train_label, ${train_size[*]}, checkpointing" "$dtype" "wall ${secs} s" "$peak_gib" "$(verdict "$status" "train.$dtype"): ${parts:-"-"}"
    done
fi

# --- the table ---------------------------------------------------------------------------------
{
    echo "# geoff3d GPU check, $(date -u +%Y-%m-%dT%H:%M:%SZ), device $device$([ "$quick" = 1 ] && echo ', --quick')"
    [ -f "$dist/BUILD_INFO" ] && sed 's/^/# /' "$dist/BUILD_INFO"
    if [ "$device" != cpu ]; then
        echo "# GPU: $(nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader 2>/dev/null | head -n 1)"
    fi
    echo "# CPU: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), $(nproc) cores"
    echo
    echo "| step | dtype | time | peak GPU memory GiB | result |"
    echo "|---|---|---|---:|---|"
    printf '%s\n' "${rows[@]}"
    echo
    echo "total $(($(date +%s) - started)) s"
} | tee "$work/table.md"
if [ -n "${OUT:-}" ]; then
    cp "$work/table.md" "$OUT/gpu_check.md"
    tar -czf "$OUT/gpu_check_logs.tar.gz" -C "$work" logs
fi
! grep -q FAILED "$work/table.md"
