"""Regenerates crates/io/tests/fixtures/copc_laspy.json: what laspy's COPC reader (laspy 2.6 with
the lazrs LAZ backend, an implementation independent of geoff3d's) reads from the COPC files
geoff3d writes: the LAS header (version, point format, count, scales, offsets, bounds), the CRS
(pyproj's EPSG code of the WKT), the COPC info record, every hierarchy entry, the points of each
level as a client streaming the file fetches them (node by node, from the hierarchy's offsets),
a spatial query, and the same points read as a plain LAZ (sequentially, through the chunk
table). The SHA-256 of each file ties the answers to the exact bytes: the Rust test writes the
same files again and compares hashes and per-level counts.

One-off, from the repository root, in a scratch virtual environment:
    python3 -m venv target/oracle-venv && target/oracle-venv/bin/pip install "laspy[lazrs]" pyproj
    target/oracle-venv/bin/python scripts/make_copc_laspy_fixture.py
"""

import json
import pathlib
from importlib.metadata import version

import laspy
import numpy as np

from check_files import check_files, sha256

OUT = pathlib.Path("crates/io/tests/fixtures/copc_laspy.json")


def sums(points):
    """Order-free checksums of the stored integers."""
    out = {k: int(np.asarray(points[k], dtype=np.int64).sum()) for k in ("X", "Y", "Z")}
    if "red" in points.point_format.dimension_names:
        for k in ("red", "green", "blue"):
            out[k] = int(np.asarray(points[k], dtype=np.int64).sum())
    return out


with check_files("copc_check_files") as tmp:
    answers = {
        "laspy_version": version("laspy"),
        "lazrs_version": version("lazrs"),
        "files": {},
    }
    for path in sorted(tmp.glob("*.copc.laz")):
        plain = laspy.read(path)
        h = plain.header
        with laspy.CopcReader.open(path) as reader:
            info = reader.copc_info
            entries = sorted(
                [
                    e.key.level,
                    e.key.x,
                    e.key.y,
                    e.key.z,
                    e.offset,
                    e.byte_size,
                    e.point_count,
                ]
                for e in reader.root_page.entries.values()
            )
            everything = reader.query()
            levels = []
            level = 0
            while True:
                pts = reader.query(level=level)
                if len(pts) == 0 and level > max(e[0] for e in entries):
                    break
                levels.append({"level": level, "points": len(pts), "sums": sums(pts)})
                level += 1
            lo, hi = h.mins, h.maxs
            box = laspy.copc.Bounds(
                mins=np.array([lo[0], lo[1], lo[2]]),
                maxs=np.array(
                    [
                        lo[0] + 0.4 * (hi[0] - lo[0]),
                        lo[1] + 0.5 * (hi[1] - lo[1]),
                        hi[2],
                    ]
                ),
            )
            in_box = reader.query(bounds=box)
            inside = (
                (plain.x >= box.mins[0])
                & (plain.x <= box.maxs[0])
                & (plain.y >= box.mins[1])
                & (plain.y <= box.maxs[1])
            )
        answers["files"][path.name] = {
            "sha256": sha256(path),
            "version": str(h.version),
            "point_format": h.point_format.id,
            "point_count": h.point_count,
            "scales": list(h.scales),
            "offsets": list(h.offsets),
            "mins": list(h.mins),
            "maxs": list(h.maxs),
            "epsg": h.parse_crs().to_epsg(),
            "copc_info": {
                "center": list(info.center),
                "halfsize": info.halfsize,
                "spacing": info.spacing,
                "hierarchy_root_offset": info.hierarchy_root_offset,
                "hierarchy_root_size": info.hierarchy_root_size,
            },
            "hierarchy": entries,
            "levels": levels,
            "streamed_points": len(everything),
            "streamed_sums": sums(everything),
            "sequential_points": len(plain.points),
            "sequential_sums": sums(plain),
            "box_query_points": len(in_box),
            "box_points_in_sequential_read": int(inside.sum()),
        }
    OUT.write_text(json.dumps(answers, indent=1, sort_keys=True) + "\n")
    print(f"wrote {OUT}")
