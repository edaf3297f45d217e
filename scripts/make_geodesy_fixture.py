"""Regenerates crates/core/tests/fixtures/geodesy_pyproj.json: ECEF, local ENU and UTM
coordinates computed by pyproj (PROJ) and pymap3d for a set of positions, the oracle for
geoff3d-core's geodesy. One-off: run in a scratch virtual environment with
`pip install pyproj pymap3d`, from the repository root."""

import json
import random

import pymap3d
import pyproj

random.seed(20261213)
to_ecef = pyproj.Transformer.from_crs("EPSG:4979", "EPSG:4978", always_xy=True)

origins = [
    (45.0315956666667, 7.62046586111111, 349.583),
    (-33.9, 151.2, 40.0),
    (64.1, -21.9, 10.0),
    (0.2, -78.5, 2850.0),
]
positions = []
for lat0, lon0, h0 in origins:
    for _ in range(6):
        positions.append(
            (
                lat0 + random.uniform(-0.05, 0.05),
                lon0 + random.uniform(-0.05, 0.05),
                h0 + random.uniform(-50, 400),
            )
        )
# Spread over the globe, zone edges and the Norway/Svalbard exceptions.
positions += [
    (60.5, 4.5, 100.0),
    (78.2, 15.6, 20.0),
    (-45.0, 170.9, 0.0),
    (10.0, 5.999, 0.0),
    (10.0, 6.001, 0.0),
    (83.9, 100.0, 0.0),
    (-79.9, -100.0, 0.0),
]

records = []
for lat, lon, h in positions:
    x, y, z = to_ecef.transform(lon, lat, h)
    zone = int((lon + 180) // 6) + 1
    if 56 <= lat < 64 and 3 <= lon < 12:
        zone = 32
    if 72 <= lat <= 84 and 0 <= lon < 42:
        zone = 31 if lon < 9 else 33 if lon < 21 else 35 if lon < 33 else 37
    epsg = (32600 if lat >= 0 else 32700) + zone
    utm = pyproj.Transformer.from_crs("EPSG:4326", f"EPSG:{epsg}", always_xy=True)
    e, n = utm.transform(lon, lat)
    records.append(
        {
            "lat": lat,
            "lon": lon,
            "h": h,
            "ecef": [x, y, z],
            "utm_epsg": epsg,
            "utm": [e, n],
        }
    )

enu = []
for lat0, lon0, h0 in origins:
    for lat, lon, h in positions[:24]:
        e, n, u = pymap3d.geodetic2enu(lat, lon, h, lat0, lon0, h0)
        if abs(e) < 50_000 and abs(n) < 50_000:
            enu.append({"origin": [lat0, lon0, h0], "point": [lat, lon, h], "enu": [e, n, u]})

out = {
    "generator": f"pyproj {pyproj.__version__} (PROJ {pyproj.proj_version_str}), pymap3d {pymap3d.__version__}",
    "positions": records,
    "enu": enu,
}
with open("crates/core/tests/fixtures/geodesy_pyproj.json", "w") as f:
    json.dump(out, f, indent=1)
