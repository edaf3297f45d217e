#!/usr/bin/env bash
# Every test: the Rust workspace, then the Ray executor on a local Ray cluster (a head and two
# worker nodes on this machine, one of them killed mid-run) against `geoff3d reconstruct`.
# Makes target/test-venv (Python 3.10+, Ray from PyPI) on first use.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo test --workspace
cargo build --bin geoff3d
if [ ! -x target/test-venv/bin/python ]; then
    python3 -m venv target/test-venv
fi
target/test-venv/bin/pip install -q -e python/geoff3d_ray
GEOFF3D="$PWD/target/debug/geoff3d" target/test-venv/bin/python \
    python/geoff3d_ray/tests/test_ray_cluster.py 300
