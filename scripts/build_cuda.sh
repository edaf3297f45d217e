#!/usr/bin/env bash
# Builds geoff3d and the model benchmark with `--features cuda` on a machine with no GPU and no
# CUDA installation, and packs what `scripts/gpu_check.sh` needs on a GPU machine that has no
# Rust toolchain:
#
#   scripts/build_cuda.sh            # → target/cuda-dist/
#
# The CUDA compiler and the libraries the link needs come from NVIDIA's PyPI wheels, pinned to
# CUDA 13.0: a GPU driver loads PTX only from an nvcc no newer than itself, and the GPU
# machines this targets run the 13.0 driver. candle compiles its kernels to PTX for
# CUDA_COMPUTE_CAP (default 90, Hopper: H100/H200) and links cudarc dynamically, so the binary
# needs libcuda (the driver), libcublas, libcublasLt, libcurand, libnvrtc and libcudart at run
# time, from the GPU machine's driver and its PyTorch environment (gpu_check.sh finds them).
# The driver has no wheel: the link uses a stub with the driver's soname (libcuda.so.1) that
# defines the driver API's symbols; the real driver replaces it at run time.
#
# Environment: CUDA_COMPUTE_CAP (default 90), CARGO_TARGET_DIR (default target/cuda, apart
# from the CPU build so neither rebuilds the other).
set -euo pipefail
cd "$(dirname "$0")/.."

compute_cap="${CUDA_COMPUTE_CAP:-90}"
toolchain=target/cuda-toolchain
dist=target/cuda-dist
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-target/cuda}"

# CUDA 13.0 update 2: compiler, headers (CCCL), runtime and the libraries candle links.
wheels=(
    nvidia-cuda-nvcc==13.0.88
    nvidia-cuda-crt==13.0.88
    nvidia-nvvm==13.0.88
    nvidia-cuda-cccl==13.0.85
    nvidia-cuda-runtime==13.0.96
    nvidia-cuda-nvrtc==13.0.88
    nvidia-cublas==13.0.2.14
    nvidia-curand==10.4.0.35
)

step() { echo "== $(date -u +%H:%M:%S) $*" >&2; }

if [ ! -x "$toolchain/venv/bin/python" ]; then
    step "CUDA 13.0 toolchain from PyPI into $toolchain/venv"
    python3 -m venv "$toolchain/venv"
fi
"$toolchain/venv/bin/python" -m pip install -q --disable-pip-version-check --no-deps "${wheels[@]}"
cuda_root=$("$toolchain/venv/bin/python" -c \
    'import nvidia, os; print(os.path.join(list(nvidia.__path__)[0], "cu13"))')
[ -x "$cuda_root/bin/nvcc" ] || { echo "error: no nvcc in $cuda_root/bin" >&2; exit 1; }

# Unversioned names for the linker (the wheels ship only the sonames) and the driver stub.
libdir="$toolchain/lib"
mkdir -p "$libdir"
for lib in cublas cublasLt curand nvrtc cudart; do
    versioned=$(find "$cuda_root/lib" -maxdepth 1 -name "lib$lib.so.*" | sort | head -n 1)
    [ -n "$versioned" ] || { echo "error: lib$lib.so.* not in $cuda_root/lib" >&2; exit 1; }
    ln -sfn "$(realpath "$versioned")" "$libdir/lib$lib.so"
done
if [ ! -f "$libdir/libcuda.so" ]; then
    step "driver stub libcuda.so (soname libcuda.so.1)"
    cargo fetch >&2
    # The driver API functions cudarc declares (every CUDA version it knows: a superset is
    # harmless, the real driver resolves what the binary uses).
    bindings=$(find "${CARGO_HOME:-$HOME/.cargo}/registry/src" -path '*/cudarc-0.19.10/src/driver/sys/mod.rs' | head -n 1)
    [ -n "$bindings" ] || { echo "error: cudarc 0.19.10 sources not found (cargo fetch)" >&2; exit 1; }
    grep -oE '^\s+fn cu[A-Z][A-Za-z0-9_]*\(' "$bindings" | sed -E 's/^\s+fn (.*)\(/\1/' | sort -u |
        sed -E 's/(.*)/int \1(void) { return 999; }/' >"$toolchain/libcuda_stub.c"
    gcc -shared -fPIC -Wl,-soname,libcuda.so.1 -o "$libdir/libcuda.so" "$toolchain/libcuda_stub.c"
fi

export PATH="$cuda_root/bin:$PATH" CUDA_HOME="$cuda_root" CUDA_PATH="$cuda_root"
export CUDA_COMPUTE_CAP="$compute_cap" LIBRARY_PATH="$(realpath "$libdir")${LIBRARY_PATH:+:$LIBRARY_PATH}"
step "cargo build --release --features cuda (compute capability $compute_cap, $(nvcc --version | grep -o 'release [0-9.]*'))"
cargo build --release -p geoff3d --features cuda >&2
cargo build --release -p geoff3d-model --features cuda --example bench_model >&2

step "packing $dist"
rm -rf "$dist"
mkdir -p "$dist/fixtures"
for bin in "$CARGO_TARGET_DIR/release/geoff3d" "$CARGO_TARGET_DIR/release/examples/bench_model"; do
    strip -o "$dist/$(basename "$bin")" "$bin"
    xz -T0 -6 -f "$dist/$(basename "$bin")"
done
# The tiny parity fixtures travel with the binaries (the shared folder beside the repository
# does not).
for case in pi3_tiny pi3x_tiny geoff3d_tiny vggt_tiny; do
    source=../shared/fixtures/model/$case
    [ "$case" = vggt_tiny ] && source=crates/model/tests/fixtures/$case
    mkdir -p "$dist/fixtures/$case"
    cp "$source"/{config.json,weights.safetensors,inputs.safetensors,outputs.safetensors} \
        "$dist/fixtures/$case/"
done
{
    echo "commit $(git rev-parse --short HEAD)$(git diff --quiet HEAD || echo ' (with uncommitted changes)')"
    echo "built $(date -u +%Y-%m-%dT%H:%M:%SZ)"
    echo "nvcc $(nvcc --version | grep -oE 'V[0-9]+\.[0-9.]+')"
    echo "compute capability $compute_cap"
} >"$dist/BUILD_INFO"
ls -l "$dist"/*.xz >&2
step "done: carry $dist to the GPU machine and run scripts/gpu_check.sh"
