#!/usr/bin/env bash
# The port against the reference PyTorch Pi3 / Pi3X / VGGT, case by case, in one run on one machine
# (see docs/benchmarks-model.md). For each variant the reference's random-initialised state
# dict is written once as a safetensors checkpoint, and both runtimes load that same file;
# each case then runs in a fresh process per runtime (one right after the other, the order
# alternating from pair to pair), so every peak RSS belongs to one case. Prints one table with the CPU's name.
#
#   scripts/bench_model_vs_torch.sh                  # every case
#   scripts/bench_model_vs_torch.sh pi3_n2 pi3x_n2   # only these
#
# Environment:
#   BENCH_DIR    scratch folder: venv, reference source, checkpoints (default target/bench-torch)
#   PI3_SOURCE   a checkout of github.com/yyfz/Pi3 at 9fa3ddb (default: cloned into BENCH_DIR)
#   VGGT_SOURCE  a checkout of github.com/facebookresearch/vggt (default: cloned into BENCH_DIR,
#                without its example images and videos)
#   THREADS      threads for both runtimes (default 2)
#   PAIRS        pairs of reference and port runs per case (default 2; odd pairs run the
#                reference first, even pairs the port first)
# Needs python3 with venv, git and network access on the first run (PyPI, GitHub).
set -euo pipefail
cd "$(dirname "$0")/.."

bench_dir="${BENCH_DIR:-target/bench-torch}"
threads="${THREADS:-2}"
ref_commit=9fa3ddb
mkdir -p "$bench_dir"
bench_dir="$(cd "$bench_dir" && pwd)"

cases=("$@")
if [ ${#cases[@]} -eq 0 ]; then
    cases=(pi3_n2 pi3_n4 pi3_n8 pi3x_n2 pi3x_n4 pi3x_n4_priors vggt_n2 vggt_n4 vggt_n8
        attn_global_30x518x392)
fi

venv="$bench_dir/venv"
if [ ! -x "$venv/bin/python" ] || ! "$venv/bin/python" -c "import torch, einops, huggingface_hub, safetensors" 2>/dev/null; then
    echo "installing the reference's Python packages into $venv" >&2
    python3 -m venv "$venv"
    "$venv/bin/pip" install -q torch==2.15.0 numpy==2.4.6 safetensors==0.8.0 einops==0.8.2 \
        huggingface_hub==2.7.0 pillow==13.0.0
fi
source_dir="${PI3_SOURCE:-$bench_dir/Pi3}"
needs_pi3=false
for case in "${cases[@]}"; do [[ "$case" == vggt* ]] || needs_pi3=true; done
if $needs_pi3 && [ ! -d "$source_dir/pi3" ]; then
    echo "fetching the reference source (yyfz/Pi3 @ $ref_commit) into $source_dir" >&2
    git clone -q https://github.com/yyfz/Pi3 "$source_dir"
    git -C "$source_dir" checkout -q "$ref_commit"
fi

vggt_dir="${VGGT_SOURCE:-$bench_dir/vggt}"
if [[ " ${cases[*]}" == *" vggt"* ]] && [ ! -d "$vggt_dir/vggt" ]; then
    echo "fetching the VGGT reference source into $vggt_dir" >&2
    git clone -q --depth 1 --filter=blob:none --sparse https://github.com/facebookresearch/vggt "$vggt_dir"
    git -C "$vggt_dir" sparse-checkout set vggt
fi
# The reference source a case's network comes from.
source_of() { if [[ "$1" == vggt* ]]; then echo "$vggt_dir"; else echo "$source_dir"; fi; }

cargo build --release -p geoff3d-model --example bench_model >&2
port="${CARGO_TARGET_DIR:-target}/release/examples/bench_model"
python="$venv/bin/python"
reference=scripts/bench_model_torch.py
export RAYON_NUM_THREADS="$threads" OMP_NUM_THREADS="$threads" MKL_NUM_THREADS="$threads"

# The reference prints notes (e.g. that its compiled RoPE is absent) before its JSON line.
reference_case() { "$python" "$reference" "$@" | tail -n 1; }
# Field `name` of a JSON line.
json_field() { "$python" -c "import json,sys; print(json.loads(sys.argv[1])[sys.argv[2]])" "$1" "$2"; }
# The number after `label` in a result line of the port's benchmark.
port_field() { sed -E "s/.*$2 ([0-9.]+).*/\1/" <<<"$1"; }

checkpoint() {
    local file="$bench_dir/$1.safetensors"
    if [ ! -f "$file" ]; then
        echo "writing the reference's random-initialised $1 state dict to $file" >&2
        "$python" "$reference" "$1_n2" "$(source_of "$1")" --save-weights "$file" --threads "$threads" >&2
    fi
    echo "$file"
}

echo "# $(date -u +%Y-%m-%dT%H:%M:%SZ), $(nproc) CPUs: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), $threads threads, f32, torch $("$python" -c 'import torch; print(torch.__version__)')"
echo
# The machine's speed drifts within minutes (a shared virtual machine), so each case runs in
# PAIRS pairs (reference then port, then port then reference, ...) and the table gives the
# median over the pairs of each runtime's own median, with every pair's two figures beside it
# (reference / port, whichever ran first).
pairs="${PAIRS:-2}"
# The median of the numbers given (mean of the two middle ones for an even count).
median() { "$python" -c "import statistics,sys; print(statistics.median(float(x) for x in sys.argv[1:]))" "$@"; }

echo "| case | reference median s | port median s | port / reference | pairs (reference / port s) | reference peak RSS GiB | port peak RSS GiB | load before → after |"
echo "|---|---:|---:|---:|---|---:|---:|---|"
for case in "${cases[@]}"; do
    before=$(cut -d' ' -f1 /proc/loadavg)
    ref_runs=() port_runs=() detail=()
    for pair in $(seq "$pairs"); do
        # Odd pairs run the reference first, even pairs the port first, so that neither
        # runtime always follows the other's memory use (page cache, freed memory).
        if [[ "$case" == attn_* ]]; then
            run_ref() { ref=$(reference_case "$case" "$source_dir" --threads "$threads"); }
            run_port() {
                out=$("$port" "$case")
                port_s=$(sed -E 's/.*fused ([0-9.]+) s.*/\1/' <<<"$out")
            }
        else
            weights=$(checkpoint "${case%%_n*}")
            run_ref() {
                ref=$(reference_case "$case" "$(source_of "$case")" --weights "$weights" --threads "$threads")
            }
            run_port() {
                out=$("$port" "$case" --weights "$weights")
                port_s=$(port_field "$out" "median")
            }
        fi
        if (( pair % 2 == 1 )); then
            run_ref
            run_port
        else
            run_port
            run_ref
        fi
        port_rss=$(port_field "$out" "peak RSS")
        ref_s=$(json_field "$ref" median_s)
        ref_rss=$(json_field "$ref" peak_rss_gib)
        ref_runs+=("$ref_s") port_runs+=("$port_s")
        detail+=("$(printf '%.2f / %.2f' "$ref_s" "$port_s")")
    done
    ref_s=$(median "${ref_runs[@]}")
    port_s=$(median "${port_runs[@]}")
    after=$(cut -d' ' -f1 /proc/loadavg)
    printf '| %s | %.3f | %.3f | %.2f× | %s | %.2f | %.2f | %s → %s |\n' "$case" "$ref_s" "$port_s" \
        "$("$python" -c "print($port_s / $ref_s)")" "$(IFS=';'; echo "${detail[*]}" | sed 's/;/; /g')" \
        "$ref_rss" "$port_rss" "$before" "$after"
done
