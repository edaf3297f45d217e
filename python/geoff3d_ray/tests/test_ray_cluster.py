"""A local Ray cluster (a head and two worker nodes on this machine) reconstructs a simulated
block with the simulated predictor; the outputs are byte-identical to `geoff3d reconstruct
--propagation-order level` on the same scene, also when a worker node is killed in the middle
of the run. The chunks, the fusion bands, the COPC parts and the orthophoto's parts are Ray tasks. Run from
the repository root:

    target/ray-venv/bin/pip install -e python/geoff3d_ray
    target/ray-venv/bin/python python/geoff3d_ray/tests/test_ray_cluster.py [VIEWS]

with `geoff3d` on PATH or GEOFF3D=target/release/geoff3d. Prints what it measured."""

import json
import os
import subprocess
import sys
import tempfile
import threading
import time


import ray
from ray.cluster_utils import Cluster

from geoff3d_ray.executor import geoff3d_binary, run_on_ray

OUTPUTS = [
    "points.ply",
    "points.laz",
    "points.copc.laz",
    "cameras.json",
    "dsm.tif",
    "orthophoto.tif",
    "sparse/0/images.txt",
    "sparse/0/points3D.txt",
]
FLAGS = ["--seed", "3", "--perturb", "paper"]


def same_outputs(a, b):
    for f in OUTPUTS:
        with open(os.path.join(a, f), "rb") as x, open(os.path.join(b, f), "rb") as y:
            if x.read() != y.read():
                raise AssertionError(f"{f} differs between {a} and {b}")


def fusion_bands_used(run_dir):
    """How many fusion bands the finish read (its report says so), failing if it fused alone
    or wrote a point file from the cloud instead of putting it together from the tasks'."""
    with open(os.path.join(run_dir, "report.json")) as f:
        notes = json.load(f)["notes"]
    used = [n for n in notes if n.startswith("fused in ")]
    assert used, f"the finish did not use the fusion bands: {notes}"
    bands = int(used[0].split()[2])
    for f, what in [("points.laz", "parts"), ("points.ply", "clouds")]:
        note = f"{f} put together from the {bands} fusion bands' {what}"
        assert note in notes, f"{f} was not put together from the bands: {notes}"
    note = f"points.copc.laz put together from its {bands} parts (`geoff3d run copc`)"
    assert note in notes, f"points.copc.laz was not put together from its parts: {notes}"
    return bands


def ortho_parts_from_tasks(run_dir):
    """How many orthophoto parts Ray tasks coloured, failing unless they coloured them all."""
    with open(os.path.join(run_dir, "report.json")) as f:
        notes = json.load(f)["notes"]
    used = [n for n in notes if n.startswith("orthophoto coloured in ") and "parts" in n]
    assert used, f"the orthophoto was not coloured in parts: {notes}"
    words = used[0].replace("(", "").split()
    parts, by_tasks = int(words[3]), int(words[5])
    assert parts == by_tasks, used[0]
    return parts


def chunks_done(run_dir):
    d = os.path.join(run_dir, "chunks")
    return sum(f.endswith(".safetensors") for f in os.listdir(d)) if os.path.isdir(d) else 0


def worker_not_driving(workers):
    """A worker node the driver is not attached to: on one machine every node has the same
    address, so Ray may attach the driver to any of them, and removing that one would end the
    driver rather than test a lost worker."""
    driver = ray._private.worker.global_worker.node._raylet_socket_name
    others = [w for w in workers if w._raylet_socket_name != driver]
    if not others:
        raise RuntimeError("every worker node is the driver's node")
    return others[0]


def main():
    views = sys.argv[1] if len(sys.argv) > 1 else "300"
    g = geoff3d_binary()
    with tempfile.TemporaryDirectory() as tmp:
        scene = os.path.join(tmp, "scene")
        subprocess.run(
            [g, "synth", "--preset", "block", "--seed", "3", "--views", views]
            + ["--width", "160", "--height", "120", "--out", scene],
            check=True,
            capture_output=True,
        )
        whole = os.path.join(tmp, "whole")
        t = time.monotonic()
        subprocess.run(
            [g, "reconstruct", scene, "--out", whole, "--propagation-order", "level", *FLAGS],
            check=True,
            capture_output=True,
        )
        t_whole = time.monotonic() - t

        cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 0})
        workers = [cluster.add_node(num_cpus=1) for _ in range(2)]
        ray.init(address=cluster.address, log_to_driver=False)
        try:
            on_ray = os.path.join(tmp, "ray")
            t = time.monotonic()
            run_on_ray(scene, on_ray, FLAGS, cluster.address, fusion_bands=3, log=lambda s: None)
            t_ray = time.monotonic() - t
            same_outputs(whole, on_ray)
            bands = fusion_bands_used(on_ray)
            parts = ortho_parts_from_tasks(on_ray)
            print(
                f"ray, 2 workers, fusion and the COPC file in {bands} band and part tasks, the "
                f"orthophoto in {parts} part tasks: byte-identical ({t_ray:.1f} s; one process "
                f"{t_whole:.1f} s)"
            )

            killed = os.path.join(tmp, "killed")
            state = {}

            def kill_a_worker():
                while chunks_done(killed) < 3:
                    time.sleep(0.05)
                try:
                    cluster.remove_node(worker_not_driving(workers), allow_graceful=False)
                    state["killed_at"] = chunks_done(killed)
                except Exception as e:  # reported by the assertion below, not lost in a thread
                    state["kill_error"] = repr(e)

            killer = threading.Thread(target=kill_a_worker, daemon=True)
            killer.start()
            t = time.monotonic()
            run_on_ray(scene, killed, FLAGS, cluster.address, fusion_bands=3, log=lambda s: None)
            t_killed = time.monotonic() - t
            killer.join(timeout=60)
            assert "killed_at" in state, f"no worker was killed during the run: {state}"
            same_outputs(whole, killed)
            print(
                f"ray, a worker killed after {state['killed_at']} chunks: byte-identical "
                f"({t_killed:.1f} s)"
            )
        finally:
            ray.shutdown()
            cluster.shutdown()


if __name__ == "__main__":
    main()
