"""Compare the georeferenced outputs of two runs of the same scene point by point and cell by
cell: points.laz and points.copc.laz (stored integer coordinates, colours, header bounds) and
dsm.tif (heights). For changes that are meant to keep the outputs, where a byte differs.

    python scripts/compare_runs.py RUN_A RUN_B        # numpy, laspy[lazrs], tifffile
"""

import sys
from pathlib import Path

import laspy
import numpy as np
import tifffile


def laz_records(path):
    las = laspy.read(path)
    cols = [np.asarray(las.X), np.asarray(las.Y), np.asarray(las.Z)]
    if "red" in las.point_format.dimension_names:
        cols += [np.asarray(las.red), np.asarray(las.green), np.asarray(las.blue)]
    return las.header, np.stack(cols, axis=1)


def compare_laz(name, a, b, ordered):
    ha, ra = laz_records(a)
    hb, rb = laz_records(b)
    print(f"{name}: {len(ra)} / {len(rb)} points")
    if len(ra) != len(rb):
        return
    if ordered:
        diff = ra != rb
        print(f"  records differing: {diff.any(axis=1).sum()} of {len(ra)}")
        for k, axis in enumerate("XYZ"):
            d = np.abs(ra[:, k].astype(np.int64) - rb[:, k].astype(np.int64))
            print(f"  {axis}: {np.count_nonzero(d)} differ, largest by {d.max()} units")
    else:
        # The octree's node order follows the coordinates: compare the records as multisets.
        va = np.ascontiguousarray(ra).view(np.dtype((np.void, ra.dtype.itemsize * ra.shape[1])))
        vb = np.ascontiguousarray(rb).view(np.dtype((np.void, rb.dtype.itemsize * rb.shape[1])))
        only_a = np.setdiff1d(va.ravel(), vb.ravel()).size
        only_b = np.setdiff1d(vb.ravel(), va.ravel()).size
        print(f"  records only in the first: {only_a}, only in the second: {only_b}")
    for what in ("mins", "maxs", "offsets", "scales"):
        va, vb = getattr(ha, what), getattr(hb, what)
        print(f"  header {what}: largest difference {np.max(np.abs(va - vb)):.3e}")


def compare_dsm(a, b):
    # Overviews are later pages; the first is the full-resolution band. Nodata is -9999.
    da = tifffile.imread(a, key=0).astype(np.float64)
    db = tifffile.imread(b, key=0).astype(np.float64)
    da[da == -9999.0] = np.nan
    db[db == -9999.0] = np.nan
    print(f"dsm.tif: {da.shape} / {db.shape}")
    if da.shape != db.shape:
        return
    both = np.isfinite(da) & np.isfinite(db)
    nodata = np.isfinite(da) != np.isfinite(db)
    d = np.abs(da - db)[both]
    print(
        f"  cells differing: {np.count_nonzero(d)} of {both.sum()} with heights, "
        f"largest by {d.max() if d.size else 0:.3e} m, mean {d.mean() if d.size else 0:.3e} m; "
        f"{nodata.sum()} differ in having a height"
    )


def main():
    a, b = Path(sys.argv[1]), Path(sys.argv[2])
    compare_laz("points.laz", a / "points.laz", b / "points.laz", ordered=True)
    compare_laz("points.copc.laz", a / "points.copc.laz", b / "points.copc.laz", ordered=False)
    compare_dsm(a / "dsm.tif", b / "dsm.tif")


if __name__ == "__main__":
    main()
