//! A deterministic cloud for checking the COPC writer against other readers (the tests and the
//! laspy oracle, `scripts/make_copc_laspy_fixture.py`, write exactly these points).

/// The check clouds: file name, points, with colours or not. All in UTM zone 32N
/// ([`check_wkt`]).
pub const CHECK_CLOUDS: [(&str, usize, bool); 2] = [
    ("terrain_rgb.copc.laz", 150_000, true),
    ("terrain_plain.copc.laz", 60_001, false),
];

/// WKT of the check clouds' CRS (WGS 84 / UTM zone 32N).
pub fn check_wkt() -> String {
    geoff3d_core::utm::UtmZone {
        number: 32,
        north: true,
    }
    .wkt()
}

fn unit(i: u64, salt: u64) -> f64 {
    // SplitMix64 of (i, salt), mapped to [0, 1): a fixed pseudo-random field, no generator.
    let mut z = (i ^ salt.rotate_left(32)).wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
}

/// `n` points over a 300 m × 200 m patch of rolling ground with three flat-roofed blocks,
/// scattered at random (so nodes are unevenly filled), coloured by height.
pub fn check_cloud(n: usize) -> (Vec<[f64; 3]>, Vec<[u8; 3]>) {
    let (e0, n0) = (391_234.5, 4_991_676.25);
    let blocks = [
        (40.0, 30.0, 30.0, 20.0, 12.0),
        (150.0, 120.0, 25.0, 40.0, 21.5),
        (230.0, 60.0, 50.0, 15.0, 7.25),
    ];
    (0..n as u64)
        .map(|i| {
            let (x, y) = (300.0 * unit(i, 1), 200.0 * unit(i, 2));
            let ground = 250.0 + 3.0 * (x / 40.0).sin() + 2.0 * (y / 25.0).cos();
            let roof = blocks
                .iter()
                .filter(|b| x >= b.0 && x < b.0 + b.2 && y >= b.1 && y < b.1 + b.3)
                .map(|b| b.4)
                .fold(0.0, f64::max);
            let z = ground + roof + 0.05 * (unit(i, 3) - 0.5);
            let t = ((z - 245.0) / 30.0).clamp(0.0, 1.0);
            let rgb = [
                (255.0 * t) as u8,
                (255.0 * (1.0 - t)) as u8,
                (i % 256) as u8,
            ];
            ([e0 + x, n0 + y, z], rgb)
        })
        .unzip()
}
