"""The task graph of a prepared run executed on Ray.

Every chunk is one task that runs `geoff3d run chunk RUN ID` on whichever node Ray picks; a
task is submitted with the object references of the chunks it depends on, so Ray starts it only
when they are done. Then the driver aligns the chunks (`geoff3d run align`), every band of tile
rows of the fusion grid is one task (`geoff3d run fuse RUN BAND`), every part of the COPC
file's octree is one task (`geoff3d run copc RUN PART`), the driver finishes (exports) with
the bands' clouds and the COPC parts but leaves the orthophoto to tasks, one per part of its
rows (`geoff3d run ortho RUN PART`), and puts the parts together (`geoff3d run ortho RUN`).
The run directory must be on a filesystem every node sees at the same path
(NFS, a cluster filesystem, or one machine). A task that fails (the command fails, or its node
dies) is retried by Ray; `geoff3d run chunk` keeps a chunk already written, so a retry after a
lost result costs nothing and writes nothing twice.
"""

import json
import os
import shutil
import subprocess
import sys
import time

import ray


def geoff3d_binary():
    """`geoff3d` on PATH (on the driver; the workers look it up on theirs)."""
    path = os.environ.get("GEOFF3D") or shutil.which("geoff3d")
    if not path:
        raise SystemExit("geoff3d-ray: `geoff3d` is not on PATH (or set GEOFF3D=/path/to/geoff3d)")
    return path


def _stage_command(stage, run_dir, task_id):
    return [
        os.environ.get("GEOFF3D") or shutil.which("geoff3d") or "geoff3d",
        "run",
        stage,
        run_dir,
        str(task_id),
    ]


@ray.remote
def _stage_task(stage, run_dir, task_id, *dependencies):
    """One chunk or band; `dependencies` are the results of the tasks it reads (Ray resolves
    them before the task starts, which is the point of passing them)."""
    done = subprocess.run(_stage_command(stage, run_dir, task_id), capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"{stage} {task_id}: {done.stderr.strip() or done.stdout.strip()}")
    return task_id


def _eta(done, total, started):
    if done == 0:
        return "ETA –"
    elapsed = time.monotonic() - started
    left = elapsed / done * (total - done)
    return f"ETA {int(left // 60)} min {int(left % 60):02d} s"


def run_on_ray(
    scene,
    run_dir,
    flags,
    address,
    num_cpus=1,
    num_gpus=0,
    max_retries=3,
    fusion_bands=None,
    ortho_bands=None,
    log=print,
):
    """Prepare; the chunks as Ray tasks; align; the fusion bands as Ray tasks; the COPC
    file's parts as Ray tasks; finish; the orthophoto's parts as Ray tasks; put them together. Returns the output of the finish and
    of the assembly."""
    binary = geoff3d_binary()
    run_dir = os.path.abspath(run_dir)
    prepare = [binary, "run", "prepare", scene, "--out", run_dir, *flags]
    if os.path.exists(os.path.join(run_dir, "dag.json")) and "--force" not in flags:
        prepare.append("--resume")  # chunks already done are kept
    subprocess.run(prepare, check=True)
    with open(os.path.join(run_dir, "dag.json")) as f:
        dag = json.load(f)
    if not ray.is_initialized():
        ray.init(address=address, log_to_driver=False)
    task = _stage_task.options(
        num_cpus=num_cpus, num_gpus=num_gpus, max_retries=max_retries, retry_exceptions=True
    )
    refs = {}
    for chunk in dag["chunks"]:  # ids ascending: dependencies are submitted first
        deps = [refs[d] for d in chunk["depends_on"]]
        refs[chunk["id"]] = task.remote("chunk", run_dir, chunk["id"], *deps)
    log(f"[chunks] {len(refs)} chunks in {dag['levels']} levels on Ray at {address}")
    _wait_all("chunks", list(refs.values()), log)
    align = [binary, "run", "align", run_dir]
    if fusion_bands:
        align += ["--bands", str(fusion_bands)]
    subprocess.run(align, check=True, capture_output=True, text=True)
    with open(os.path.join(run_dir, "fused", "fusion.json")) as f:
        bands = json.load(f)["bands"]
    # Fusion is CPU work: a band task asks for CPUs only, whatever the chunks needed.
    band_task = _stage_task.options(
        num_cpus=num_cpus, num_gpus=0, max_retries=max_retries, retry_exceptions=True
    )
    band_refs = [band_task.remote("fuse", run_dir, b) for b in range(len(bands))]
    log(f"[fusion] {len(band_refs)} bands of tile rows on Ray")
    _wait_all("fusion", band_refs, log)
    # points.copc.laz in parts (one per band, each from the bands' points near its columns of
    # the octree); the finish puts them together.
    copc_refs = [band_task.remote("copc", run_dir, k) for k in range(len(bands))]
    log(f"[copc] {len(copc_refs)} parts of the octree on Ray")
    _wait_all("copc", copc_refs, log)
    # The orthophoto's parts are tasks too (CPU work, like the bands): the finish cuts them
    # when the run has an orthophoto, and the driver puts them together.
    parts_wanted = ortho_bands or len(bands)
    finish = subprocess.run(
        [binary, "run", "finish", run_dir, "--ortho-bands", str(parts_wanted)],
        check=True,
        capture_output=True,
        text=True,
    )
    plan_path = os.path.join(run_dir, "maps", "ortho.json")
    if not os.path.exists(plan_path):
        return finish.stdout
    with open(plan_path) as f:
        parts = json.load(f)["parts"]
    part_refs = [band_task.remote("ortho", run_dir, p) for p in range(len(parts))]
    log(f"[orthophoto] {len(part_refs)} parts of rows on Ray")
    _wait_all("orthophoto", part_refs, log)
    ortho = subprocess.run(
        [binary, "run", "ortho", run_dir], check=True, capture_output=True, text=True
    )
    return finish.stdout + ortho.stdout


def _wait_all(what, pending, log):
    """Waits for every task, with progress; raises when one failed after its retries."""
    total, done, started = len(pending), 0, time.monotonic()
    while pending:
        ready, pending = ray.wait(pending, num_returns=1, timeout=30)
        for ref in ready:
            ray.get(ref)
            done += 1
        rate = done / max(time.monotonic() - started, 1e-9)
        log(
            f"[{what}] {done}/{total} ({100 * done // total}%), {rate:.2f} tasks/s, "
            f"{_eta(done, total, started)}"
        )
