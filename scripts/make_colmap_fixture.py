"""Reads a COLMAP text model with pycolmap and dumps what pycolmap understood as JSON: the oracle
for geoff3d-io's COLMAP writer (crates/io/tests/colmap_vs_pycolmap.rs).

One-off, never run in CI. In a scratch virtual environment outside the repository
(`python3 -m venv VENV && VENV/bin/pip install pycolmap numpy`), from the repository root:

    # 1. input.json and the three .txt files, written by geoff3d's writer:
    cargo test -p geoff3d-io --test colmap_vs_pycolmap -- --ignored regenerate
    # 2. what pycolmap reads from those files:
    VENV/bin/python scripts/make_colmap_fixture.py crates/io/tests/fixtures/colmap

The dump goes to DIR/pycolmap.json: per camera its model name, size and parameters; per image
its name, camera, cam_from_world rotation matrix and translation and projection centre; per
point its coordinates and colour; and the pycolmap version.
"""

import json
import sys
from pathlib import Path

import numpy as np
import pycolmap


def call_or_get(obj, name):
    """pycolmap turned some properties into methods across versions (cam_from_world)."""
    value = getattr(obj, name)
    return value() if callable(value) else value


def dump(model_dir: Path) -> dict:
    rec = pycolmap.Reconstruction(str(model_dir))
    cameras = {}
    for cam_id, cam in sorted(rec.cameras.items()):
        cameras[str(cam_id)] = {
            "model": cam.model.name,
            "width": int(cam.width),
            "height": int(cam.height),
            "params": [float(p) for p in cam.params],
        }
    images = {}
    for img_id, img in sorted(rec.images.items()):
        pose = call_or_get(img, "cam_from_world")
        images[str(img_id)] = {
            "name": img.name,
            "camera_id": int(img.camera_id),
            "cam_from_world_rotation": np.asarray(pose.rotation.matrix()).tolist(),
            "cam_from_world_translation": np.asarray(pose.translation).tolist(),
            "projection_center": np.asarray(img.projection_center()).tolist(),
        }
    points = []
    for pid, p in sorted(rec.points3D.items()):
        points.append(
            {
                "id": int(pid),
                "xyz": np.asarray(p.xyz).tolist(),
                "color": [int(c) for c in p.color],
                "error": float(p.error),
            }
        )
    return {
        "pycolmap_version": pycolmap.__version__,
        "num_points3D": rec.num_points3D(),
        "cameras": cameras,
        "images": images,
        "points3D": points,
    }


def main() -> None:
    model_dir = Path(sys.argv[1])
    out = dump(model_dir)
    (model_dir / "pycolmap.json").write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
