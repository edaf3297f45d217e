#!/usr/bin/env python3
"""Evaluation benchmarks, side by side with Open3D (run by hand; see docs/benchmarks-eval.md).

1. 1M vs 1M nearest-neighbour distances: Open3D's compute_point_cloud_distance against
   geoff3d's (the criterion bench `nn_distances` of geoff3d-eval), on the same PLY files.
2. `geoff3d eval --align paper` end to end on 300k / 300k points (release binary).

Usage (from the repository root, with a venv that has open3d-cpu and numpy):
    cargo build --release -p geoff3d
    .venv-oracle/bin/python scripts/eval_bench.py [--workdir eval-bench-work]
Without Open3D the Open3D column is skipped.
"""

import argparse
import os
import re
import subprocess
import time

import numpy as np


def terrain(rng, n, half):
    xy = rng.uniform(-half, half, size=(n, 2))
    z = 10.0 * np.sin(xy[:, 0] / 40.0) * np.cos(xy[:, 1] / 60.0)
    return np.column_stack([xy, z])


def write_ply(path, pts):
    header = (
        f"ply\nformat binary_little_endian 1.0\nelement vertex {len(pts)}\n"
        "property double x\nproperty double y\nproperty double z\nend_header\n"
    )
    with open(path, "wb") as f:
        f.write(header.encode())
        f.write(np.ascontiguousarray(pts, dtype="<f8").tobytes())


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--workdir", default="eval-bench-work")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    os.makedirs(args.workdir, exist_ok=True)
    rng = np.random.default_rng(1)
    pred = terrain(rng, 1_000_000, 500.0)
    gt = terrain(rng, 1_000_000, 500.0)
    pred_path = os.path.join(args.workdir, "pred_1m.ply")
    gt_path = os.path.join(args.workdir, "gt_1m.ply")
    write_ply(pred_path, pred)
    write_ply(gt_path, gt)

    try:
        import open3d as o3d

        p = o3d.io.read_point_cloud(pred_path)
        g = o3d.io.read_point_cloud(gt_path)
        times = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            d = np.asarray(p.compute_point_cloud_distance(g))
            times.append(time.perf_counter() - t0)
        print(
            f"open3d {o3d.__version__} compute_point_cloud_distance 1M x 1M: "
            f"median {np.median(times):.3f} s (min {min(times):.3f} s, {args.repeats} runs), mean d {d.mean():.6f}"
        )
    except ImportError:
        print("open3d not installed: Open3D column skipped")

    env = dict(os.environ, GEOFF3D_BENCH_PRED=pred_path, GEOFF3D_BENCH_GT=gt_path)
    out = subprocess.run(
        ["cargo", "bench", "-p", "geoff3d-eval", "--bench", "nn_distances"],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    m = re.search(r"time:\s+\[([^\]]+)\]", out)
    print(
        "geoff3d nn_distances 1M x 1M (criterion [low median high]):",
        m.group(1) if m else out,
    )

    # End to end: geoff3d eval --align paper on 300k / 300k (a shifted, scaled, noisy copy).
    pred3 = terrain(rng, 300_000, 300.0) * 1.01 + np.array([1.0, -2.0, 0.5])
    pred3 += rng.normal(0, 0.05, size=pred3.shape)
    gt3 = terrain(rng, 300_000, 300.0)
    p3 = os.path.join(args.workdir, "pred_300k.ply")
    g3 = os.path.join(args.workdir, "gt_300k.ply")
    write_ply(p3, pred3)
    write_ply(g3, gt3)
    binary = os.path.join(os.environ.get("CARGO_TARGET_DIR", "target"), "release", "geoff3d")
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        subprocess.run(
            [
                binary,
                "eval",
                "--pred-points",
                p3,
                "--gt-points",
                g3,
                "--align",
                "paper",
                "--out",
                os.path.join(args.workdir, "metrics.json"),
            ],
            check=True,
            capture_output=True,
        )
        times.append(time.perf_counter() - t0)
    print(
        f"geoff3d eval --align paper 300k/300k: median {np.median(times):.2f} s (runs {', '.join(f'{t:.2f}' for t in times)})"
    )


if __name__ == "__main__":
    main()
