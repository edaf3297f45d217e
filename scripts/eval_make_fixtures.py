#!/usr/bin/env python3
"""Regenerate the conformance fixtures of crates/eval/tests/fixtures/ (run by hand, never in CI).

Needs a scratch virtual environment with `open3d-cpu`, `evo` and `numpy`:
    python3 -m venv .venv-oracle && .venv-oracle/bin/pip install open3d-cpu evo numpy
    .venv-oracle/bin/python scripts/eval_make_fixtures.py

Writes:
  pc_gt.ply      terrain-like GT cloud, written by Open3D as binary PLY (double xyz + colours)
  pc_pred.ply    a noisy, partial, shifted copy with outliers, written by Open3D as ASCII PLY
                 (with normals)
  pc_reference.json  accuracy/completeness/F-score numbers from Open3D's
                 compute_point_cloud_distance + numpy on the clouds as Open3D reads them back
  traj_gt.tum, traj_pred.tum   two trajectories (TUM format), pred = similarity + noise
  traj_reference.json  `evo_ape tum traj_gt.tum traj_pred.tum --align --correct_scale` statistics
"""

import json
import os
import subprocess
import sys
import tempfile
import zipfile

import numpy as np
import open3d as o3d

OUT = os.path.join(
    os.path.dirname(os.path.abspath(__file__)),
    "..",
    "crates",
    "eval",
    "tests",
    "fixtures",
)
TAUS = [0.5, 1.0, 2.0, 5.0]


def terrain(rng, n):
    xy = rng.uniform(-60.0, 60.0, size=(n, 2))
    z = 4.0 * np.sin(xy[:, 0] / 15.0) * np.cos(xy[:, 1] / 11.0) + 0.02 * xy[:, 0]
    # A few boxes (buildings) so the surface has vertical structure.
    for cx, cy, h in [(-20, 10, 8.0), (25, -15, 12.0), (5, 30, 6.0)]:
        inside = (np.abs(xy[:, 0] - cx) < 6) & (np.abs(xy[:, 1] - cy) < 5)
        z[inside] += h
    return np.column_stack([xy, z])


def point_clouds(rng):
    gt = terrain(rng, 7000)
    pred = terrain(rng, 6000)
    keep = ~((pred[:, 0] > 30) & (pred[:, 1] > 30))  # a hole: completeness suffers
    pred = pred[keep]
    pred += rng.normal(0.0, 0.15, size=pred.shape)
    pred += np.array([0.3, -0.2, 0.4])
    outliers = rng.uniform(-60, 60, size=(150, 3))
    outliers[:, 2] = rng.uniform(10, 40, size=150)
    pred = np.vstack([pred, outliers])

    g = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(gt))
    g.colors = o3d.utility.Vector3dVector(rng.uniform(0, 1, size=gt.shape))
    p = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pred))
    p.normals = o3d.utility.Vector3dVector(np.tile([0.0, 0.0, 1.0], (len(pred), 1)))
    gt_path = os.path.join(OUT, "pc_gt.ply")
    pred_path = os.path.join(OUT, "pc_pred.ply")
    o3d.io.write_point_cloud(gt_path, g, write_ascii=False)
    o3d.io.write_point_cloud(pred_path, p, write_ascii=True)

    g = o3d.io.read_point_cloud(gt_path)
    p = o3d.io.read_point_cloud(pred_path)
    acc = np.asarray(p.compute_point_cloud_distance(g))
    comp = np.asarray(g.compute_point_cloud_distance(p))
    ref = {"n_pred": len(acc), "n_gt": len(comp)}
    for name, d in [("accuracy", acc), ("completeness", comp)]:
        ref[f"{name}_mean"] = float(np.mean(d))
        ref[f"{name}_median"] = float(np.median(d))
        ref[f"{name}_rmse"] = float(np.sqrt(np.mean(d * d)))
        ref[f"{name}_p90"] = float(np.quantile(d, 0.9))
    ref["chamfer_l1"] = ref["accuracy_mean"] + ref["completeness_mean"]
    for tau in TAUS:
        key = f"{tau:g}"
        pr = float(np.mean(acc <= tau))
        rc = float(np.mean(comp <= tau))
        ref[f"precision_{key}"] = pr
        ref[f"recall_{key}"] = rc
        ref[f"fscore_{key}"] = 2 * pr * rc / (pr + rc) if pr + rc > 0 else 0.0
    ref["first_pred_point"] = np.asarray(p.points)[0].tolist()
    ref["first_gt_point"] = np.asarray(g.points)[0].tolist()
    ref["generator"] = f"open3d {o3d.__version__}, numpy {np.__version__}"
    with open(os.path.join(OUT, "pc_reference.json"), "w") as f:
        json.dump(ref, f, indent=1)


def rot_z(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def rot_x(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def quat_xyzw(r):
    # Shepperd's method; r is a rotation matrix.
    from scipy.spatial.transform import Rotation  # evo depends on scipy

    return Rotation.from_matrix(r).as_quat()


def trajectories(rng):
    n = 40
    t = np.arange(n, dtype=float)
    gt_pos = np.column_stack([8.0 * t, 30.0 * np.sin(t / 6.0), 100.0 + 0.5 * t])
    gt_rot = [rot_z(0.05 * i) @ rot_x(np.pi * 0.9) for i in range(n)]
    s, r, tr = 0.37, rot_z(0.8) @ rot_x(0.1), np.array([12.0, -40.0, 3.0])
    # pred = inverse similarity of GT, plus noise: the aligned pred should land near GT.
    pred_pos = ((gt_pos - tr) @ r) / s + rng.normal(0.0, 0.4, size=gt_pos.shape)
    pred_rot = [r.T @ g for g in gt_rot]

    def write(path, pos, rots):
        with open(path, "w") as f:
            for i in range(n):
                q = quat_xyzw(rots[i])
                vals = [t[i], *pos[i], *q]
                f.write(" ".join(repr(float(v)) for v in vals) + "\n")

    gt_path = os.path.join(OUT, "traj_gt.tum")
    pred_path = os.path.join(OUT, "traj_pred.tum")
    write(gt_path, gt_pos, gt_rot)
    write(pred_path, pred_pos, pred_rot)
    with tempfile.TemporaryDirectory() as tmp:
        zpath = os.path.join(tmp, "ape.zip")
        evo_ape = os.path.join(os.path.dirname(sys.executable), "evo_ape")
        subprocess.run(
            [
                evo_ape,
                "tum",
                gt_path,
                pred_path,
                "--align",
                "--correct_scale",
                "--save_results",
                zpath,
            ],
            check=True,
            capture_output=True,
        )
        with zipfile.ZipFile(zpath) as z:
            stats = json.loads(z.read("stats.json"))
    import evo

    stats["generator"] = (
        f"evo {evo.__version__}: evo_ape tum traj_gt.tum traj_pred.tum --align --correct_scale"
    )
    with open(os.path.join(OUT, "traj_reference.json"), "w") as f:
        json.dump(stats, f, indent=1)


def main():
    os.makedirs(OUT, exist_ok=True)
    rng = np.random.default_rng(20240613)
    point_clouds(rng)
    trajectories(rng)


if __name__ == "__main__":
    main()
