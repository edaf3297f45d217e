"""Regenerates crates/io/tests/fixtures/laz_parts_laszip.json: what LASzip (the C++ library,
through laspy's `laszip` backend: a decoder independent of the `laz` crate geoff3d writes with)
reads from LAZ files geoff3d puts together from parts coded apart (the `points.laz` of a run
fused in bands): the LAS header (version, point format, count, scales, offsets, bounds), the
CRS (pyproj's EPSG code of the WKT), checksums of the stored integers and colours, and the first
and last records. The SHA-256 of each file ties the answers to the exact bytes: the Rust test
(crates/io/tests/laz_parts.rs) writes the same files again and compares hashes, then compares
LASzip's checksums with the points it coded.

One-off, from the repository root, in a scratch virtual environment:
    python3 -m venv target/oracle-venv && target/oracle-venv/bin/pip install laspy laszip pyproj
    target/oracle-venv/bin/python scripts/make_laz_parts_fixture.py
"""

import json
import pathlib
from importlib.metadata import version

import laspy
import numpy as np

from check_files import check_files, sha256

OUT = pathlib.Path("crates/io/tests/fixtures/laz_parts_laszip.json")
FIELDS = ("X", "Y", "Z", "red", "green", "blue")


def record(points, i):
    names = points.point_format.dimension_names
    return [int(points[k][i]) for k in FIELDS if k in names]


with check_files("laz_parts_check_files") as tmp:
    answers = {
        "laspy_version": version("laspy"),
        "laszip_version": version("laszip"),
        "files": {},
    }
    for path in sorted(tmp.glob("*.laz")):
        las = laspy.read(path, laz_backend=laspy.LazBackend.Laszip)
        h = las.header
        names = las.point_format.dimension_names
        answers["files"][path.name] = {
            "sha256": sha256(path),
            "version": str(h.version),
            "point_format": h.point_format.id,
            "point_count": h.point_count,
            "decoded_points": len(las.points),
            "scales": list(h.scales),
            "offsets": list(h.offsets),
            "mins": list(h.mins),
            "maxs": list(h.maxs),
            "epsg": h.parse_crs().to_epsg(),
            "sums": {
                k: int(np.asarray(las[k], dtype=np.int64).sum()) for k in FIELDS if k in names
            },
            "returns": sorted(
                {(int(r), int(n)) for r, n in zip(las.return_number, las.number_of_returns)}
            ),
            "first": record(las, 0),
            "last": record(las, len(las.points) - 1),
        }
    OUT.write_text(json.dumps(answers, indent=1, sort_keys=True) + "\n")
    print(f"wrote {OUT}")
