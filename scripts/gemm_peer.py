#!/usr/bin/env python3
"""The BLAS peer of the model benchmark's `gemm_<M>x<K>x<N>` cases (docs/benchmarks-model.md).

The reference PyTorch timings of the networks were taken on another CPU; to tell the port's
speed from the machine's, this times the same float32 linear-layer products, (M, K) times the
transpose of an (N, K) weight, with numpy's bundled BLAS (OpenBLAS in the PyPI wheels) on the
machine at hand. Run it by hand, never in CI:

    python3 -m venv .venv-peer && .venv-peer/bin/pip install numpy
    OPENBLAS_NUM_THREADS=2 .venv-peer/bin/python scripts/gemm_peer.py 522x1024x4096 522x4096x1024
"""

import sys
import time

import numpy as np


def main():
    shapes = sys.argv[1:] or ["522x1024x4096", "522x4096x1024", "2088x1024x1024"]
    rng = np.random.default_rng(0)
    print(f"numpy {np.__version__}")
    for shape in shapes:
        m, k, n = (int(v) for v in shape.split("x"))
        x = rng.random((m, k), dtype=np.float32)
        w = rng.random((n, k), dtype=np.float32)
        x @ w.T  # warm-up
        times = []
        for _ in range(7):
            t = time.perf_counter()
            x @ w.T
            times.append(time.perf_counter() - t)
        median = sorted(times)[3]
        print(
            f"| gemm_{shape} | median {median * 1e3:.2f} ms | {2 * m * k * n / median / 1e9:.1f} GFLOP/s |"
        )


if __name__ == "__main__":
    main()
