"""Regenerates crates/io/tests/fixtures/cog_gdal.json: what GDAL (through rasterio) reads from
the Cloud-Optimized GeoTIFFs geoff3d writes: CRS, geotransform, size, data type, nodata, block
size, compression, predictor, the vertical CRS, overview factors, statistics of the valid pixels, and GDAL's own
the COG rules as rio-cogeo's validator checks them (GDAL's: tiled, overviews, directories
before data, smallest overview's data first). The SHA-256 of each file ties
the answers to the exact bytes: the Rust test writes the same files again and compares hashes.

One-off, from the repository root, in a scratch virtual environment:
    python3 -m venv target/oracle-venv && target/oracle-venv/bin/pip install rasterio rio-cogeo numpy
    target/oracle-venv/bin/python scripts/make_cog_gdal_fixture.py
"""

import json
import os
import pathlib

# GDAL hides a GeoTIFF's vertical CRS unless asked (its default, for older readers); ask, so
# the answers say what a vertical-aware client (QGIS, PDAL) sees.
os.environ["GTIFF_REPORT_COMPD_CS"] = "YES"

import numpy as np
import pyproj
import rasterio
from rio_cogeo.cogeo import cog_validate

from check_files import check_files, sha256

OUT = pathlib.Path("crates/io/tests/fixtures/cog_gdal.json")


def crs_answers(crs):
    """The horizontal EPSG code and what GDAL (through PROJ) makes of the heights."""
    crs = pyproj.CRS.from_wkt(crs.to_wkt())
    if crs.is_compound:
        horizontal, vertical = crs.sub_crs_list
        return {
            "epsg": horizontal.to_epsg(),
            "vertical": vertical.name,
            "vertical_epsg": vertical.to_epsg(),
        }
    heights = [a.name for a in crs.axis_info[2:]]
    return {
        "epsg": crs.to_epsg() or (crs.to_2d().to_epsg()),
        "vertical": heights[0] if heights else None,
    }


with check_files("cog_check_files") as tmp:
    answers = {
        "gdal_version": rasterio.__gdal_version__,
        "rasterio_version": rasterio.__version__,
        "files": {},
    }
    for path in sorted(tmp.glob("*.tif")):
        with rasterio.open(path) as ds:
            band = ds.read(1, masked=True)
            if ds.count == 4:
                mask = ds.read(4) > 0
                valid = ds.read(1)[mask].astype(np.float64)
            else:
                valid = band.compressed().astype(np.float64)
            valid_cog, cog_errors, cog_warnings = cog_validate(str(path), quiet=True)
            answers["files"][path.name] = {
                "cog_valid": valid_cog,
                "cog_errors": cog_errors,
                "cog_warnings": cog_warnings,
                "sha256": sha256(path),
                **crs_answers(ds.crs),
                "crs_name": ds.crs.to_dict().get("proj", "")
                + " zone "
                + str(ds.crs.to_dict().get("zone", "")),
                "transform": list(ds.transform)[:6],
                "width": ds.width,
                "height": ds.height,
                "count": ds.count,
                "dtypes": list(ds.dtypes),
                "nodata": ds.nodata,
                "block_shapes": [list(s) for s in ds.block_shapes],
                "tiled": bool(ds.profile.get("tiled", False)),
                "compression": ds.compression.name if ds.compression else None,
                "predictor": ds.tags(ns="IMAGE_STRUCTURE").get("PREDICTOR"),
                "interleave": ds.interleaving.name if ds.interleaving else None,
                "color_interp": [c.name for c in ds.colorinterp],
                "overviews": ds.overviews(1),
                "valid_pixels": int(valid.size),
                "band1_min": float(valid.min()),
                "band1_max": float(valid.max()),
                "band1_mean": float(valid.mean()),
            }
    OUT.write_text(json.dumps(answers, indent=1, sort_keys=True) + "\n")
    print(f"wrote {OUT}")
