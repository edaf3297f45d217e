//! Local ENU → (UTM easting, northing, ellipsoidal height) for large clouds. The exact
//! conversion (ENU → ECEF → geodetic → Krüger series) costs a few dozen transcendental
//! functions a point; on a fused cloud of 10⁸ points that was half of the export. The map is
//! smooth at the scale of metres (its third derivatives are of the order of 1/R² ≈ 2.5e-14
//! m⁻²), so on each cube of a fixed lattice it is sampled exactly at 3 × 3 × 3 nodes and
//! interpolated (tensor-product quadratic Lagrange), which stays within 10 nanometres of
//! the exact f64 result (the f64 northing itself is only resolved to 0.9 nm). Every cube is
//! checked against the exact conversion at points between its nodes and converted exactly
//! if it disagrees by more than [`MAX_CUBE_ERROR`] (near a singularity of the projection).
//!
//! The result for a point depends only on the point and on the batch it is converted in
//! (a batch with too many distinct cubes is converted exactly), never on thread timing.

use crate::geodesy::{EnuFrame, Geodetic};
use crate::utm::{to_utm_in_zone, UtmZone};
use crate::Vec3;

/// Edge of a lattice cube (m).
pub const CUBE: f64 = 64.0;

/// Spacing of a cube's 3 × 3 × 3 nodes (m).
const NODE_STEP: f64 = CUBE / 2.0;

/// Largest disagreement with the exact conversion a cube may show at its check points (m).
pub const MAX_CUBE_ERROR: f64 = 1e-7;

/// Cubes whose index lies beyond this are converted exactly (there the f64 lattice corners
/// would lose the precision the interpolation relies on).
const MAX_CUBE_INDEX: f64 = 1e9;

/// The exact conversion of one local point.
pub fn enu_to_utm_exact(frame: &EnuFrame, zone: UtmZone, p: &[f64; 3]) -> [f64; 3] {
    let g: Geodetic = frame.enu_to_geodetic(&Vec3::new(p[0], p[1], p[2]));
    let u = to_utm_in_zone(&g, zone);
    [u.easting, u.northing, g.h]
}

type Cube = [i64; 3];

fn cube_of(p: &[f64; 3]) -> Option<Cube> {
    let mut c = [0i64; 3];
    for k in 0..3 {
        let i = (p[k] / CUBE).floor();
        if !(i.abs() < MAX_CUBE_INDEX) {
            return None;
        }
        c[k] = i as i64;
    }
    Some(c)
}

/// Quadratic Lagrange weights of the nodes 0, 1, 2 at `u` (node units).
fn weights(u: f64) -> [f64; 3] {
    [
        0.5 * (u - 1.0) * (u - 2.0),
        -u * (u - 2.0),
        0.5 * u * (u - 1.0),
    ]
}

/// One cube's interpolant: node values relative to the centre node's (the differences are
/// small, so the weighted sum loses nothing to the northing's magnitude).
struct Patch {
    corner: [f64; 3],
    centre: [f64; 3],
    delta: [[f64; 3]; 27],
}

impl Patch {
    fn new(frame: &EnuFrame, zone: UtmZone, c: Cube) -> Option<Patch> {
        let corner = c.map(|i| i as f64 * CUBE);
        let node = |i: usize, j: usize, k: usize| {
            [
                corner[0] + i as f64 * NODE_STEP,
                corner[1] + j as f64 * NODE_STEP,
                corner[2] + k as f64 * NODE_STEP,
            ]
        };
        let centre = enu_to_utm_exact(frame, zone, &node(1, 1, 1));
        let mut delta = [[0.0; 3]; 27];
        for (n, d) in delta.iter_mut().enumerate() {
            let v = enu_to_utm_exact(frame, zone, &node(n % 3, (n / 3) % 3, n / 9));
            *d = [v[0] - centre[0], v[1] - centre[1], v[2] - centre[2]];
        }
        if !delta.iter().flatten().chain(&centre).all(|v| v.is_finite()) {
            return None;
        }
        let patch = Patch {
            corner,
            centre,
            delta,
        };
        // Between the nodes, where a quadratic misses most: the cube's quarter points.
        let checks = [[0.25, 0.25, 0.25], [0.75, 0.6, 0.35], [0.4, 0.8, 0.9]];
        let fits = checks.iter().all(|f| {
            let p = [0, 1, 2].map(|k| corner[k] + f[k] * CUBE);
            let (a, e) = (patch.eval(&p), enu_to_utm_exact(frame, zone, &p));
            (0..3).all(|k| (a[k] - e[k]).abs() <= MAX_CUBE_ERROR)
        });
        fits.then_some(patch)
    }

    fn eval(&self, p: &[f64; 3]) -> [f64; 3] {
        let mut out = [[0.0; 3]];
        self.eval_group::<1>(std::slice::from_ref(p), &mut out);
        out[0]
    }

    /// Points of this cube into `out`, `GROUP` at a time.
    fn eval_run(&self, points: &[[f64; 3]], out: &mut [[f64; 3]]) {
        const GROUP: usize = 8;
        let mut ps = points.chunks_exact(GROUP);
        let mut os = out.chunks_exact_mut(GROUP);
        for (p, o) in (&mut ps).zip(&mut os) {
            self.eval_group::<GROUP>(p, o);
        }
        for (p, o) in ps.remainder().iter().zip(os.into_remainder()) {
            *o = self.eval(p);
        }
    }

    /// `G` points at once: each point's sum runs over the 27 nodes in the same order as for
    /// one point (the same result to the bit), but the `G` sums are independent, so they
    /// overlap instead of waiting on one chain of additions.
    fn eval_group<const G: usize>(&self, points: &[[f64; 3]], out: &mut [[f64; 3]]) {
        let w: [[[f64; 3]; 3]; G] = std::array::from_fn(|j| {
            [0, 1, 2].map(|k| weights((points[j][k] - self.corner[k]) / NODE_STEP))
        });
        let mut acc = [[0.0f64; 3]; G];
        for (n, d) in self.delta.iter().enumerate() {
            for (a, [wx, wy, wz]) in acc.iter_mut().zip(&w) {
                let wn = wx[n % 3] * wy[(n / 3) % 3] * wz[n / 9];
                for k in 0..3 {
                    a[k] += wn * d[k];
                }
            }
        }
        for (o, a) in out.iter_mut().zip(&acc) {
            *o = [0, 1, 2].map(|k| self.centre[k] + a[k]);
        }
    }
}

/// Converts local ENU points about a frame's origin into a UTM zone.
pub struct EnuToUtm {
    frame: EnuFrame,
    zone: UtmZone,
}

impl EnuToUtm {
    pub fn new(origin: Geodetic, zone: UtmZone) -> Self {
        Self {
            frame: EnuFrame::new(origin),
            zone,
        }
    }

    pub fn exact(&self, p: &[f64; 3]) -> [f64; 3] {
        enu_to_utm_exact(&self.frame, self.zone, p)
    }

    /// One batch into `out` (same length). Interpolated where the batch's points share few
    /// cubes (a spatially ordered cloud: a fused cloud comes out tile by tile), exact
    /// otherwise, and exact for a point outside the lattice or a cube that fails its check.
    /// Returns how many points were interpolated.
    pub fn convert_batch(&self, points: &[[f64; 3]], out: &mut [[f64; 3]]) -> usize {
        // Building a patch costs 31 exact conversions: worth it only when shared.
        let budget = points.len() / 256;
        // The batch's distinct cubes in order of first appearance, and per point the index of
        // its cube among them. Consecutive points mostly share a cube, so the previous
        // point's is tried first; the list is short (at most `budget`).
        let mut cubes: Vec<Cube> = Vec::new();
        let mut slot: Vec<Option<u32>> = Vec::with_capacity(points.len());
        let mut last: Option<(Cube, u32)> = None;
        let mut too_many = false;
        for p in points {
            let Some(c) = cube_of(p) else {
                slot.push(None);
                continue;
            };
            let s = match last {
                Some((lc, ls)) if lc == c => ls,
                _ => match cubes.iter().position(|&k| k == c) {
                    Some(s) => s as u32,
                    None => {
                        if cubes.len() >= budget {
                            too_many = true;
                            break;
                        }
                        cubes.push(c);
                        (cubes.len() - 1) as u32
                    }
                },
            };
            last = Some((c, s));
            slot.push(Some(s));
        }
        if too_many {
            for (o, p) in out.iter_mut().zip(points) {
                *o = self.exact(p);
            }
            return 0;
        }
        let patches: Vec<Option<Patch>> = cubes
            .iter()
            .map(|&c| Patch::new(&self.frame, self.zone, c))
            .collect();
        // Runs of points in one cube, each converted by its patch or exactly.
        let mut interpolated = 0;
        let mut start = 0;
        for run in slot.chunk_by(|a, b| a == b) {
            let end = start + run.len();
            let (ps, os) = (&points[start..end], &mut out[start..end]);
            match run[0].and_then(|s| patches[s as usize].as_ref()) {
                Some(patch) => {
                    patch.eval_run(ps, os);
                    interpolated += run.len();
                }
                None => {
                    for (o, p) in os.iter_mut().zip(ps) {
                        *o = self.exact(p);
                    }
                }
            }
            start = end;
        }
        interpolated
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A spatially ordered cloud like a fused one: dense 128 m × 128 m × 40 m sites scattered
    /// over `extent` metres, heights in `z`, site after site.
    fn survey(extent: f64, z: (f64, f64), sites: usize, per_site: usize) -> Vec<[f64; 3]> {
        let mut s = 0x9E37_79B9_7F4A_7C15u64;
        let mut next = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut pts = Vec::with_capacity(sites * per_site);
        for _ in 0..sites {
            let base = [
                (next() - 0.5) * extent,
                (next() - 0.5) * extent,
                z.0 + next() * (z.1 - z.0),
            ];
            for _ in 0..per_site {
                pts.push([
                    base[0] + next() * 128.0,
                    base[1] + next() * 128.0,
                    base[2] + next() * 40.0,
                ]);
            }
        }
        pts
    }

    #[test]
    fn interpolation_stays_within_nanometres_of_the_exact_conversion() {
        // Mid-latitude, near a zone edge (3° from the central meridian), southern, high north.
        let origins = [
            (45.07, 7.62, 250.0),
            (48.9, 11.95, 500.0),
            (-33.9, 18.4, 30.0),
            (69.6, 18.9, 10.0),
            (0.2, -78.5, 2800.0),
        ];
        for (lat, lon, h) in origins {
            let origin = Geodetic::new(lat, lon, h);
            let conv = EnuToUtm::new(origin, UtmZone::for_position(lat, lon));
            let pts = survey(20_000.0, (-300.0, 1500.0), 12, 20_000);
            let mut out = vec![[0.0; 3]; pts.len()];
            let interpolated: usize = out
                .chunks_mut(16 * 1024)
                .zip(pts.chunks(16 * 1024))
                .map(|(o, p)| conv.convert_batch(p, o))
                .sum();
            assert!(interpolated > pts.len() * 9 / 10, "{interpolated}");
            let worst = pts
                .iter()
                .zip(&out)
                .map(|(p, o)| {
                    let e = conv.exact(p);
                    (0..3).map(|k| (o[k] - e[k]).abs()).fold(0.0, f64::max)
                })
                .fold(0.0, f64::max);
            assert!(worst < 2e-8, "{lat} {lon}: {worst:e} m");
        }
    }

    #[test]
    fn scattered_batches_and_bad_points_are_converted_exactly() {
        let origin = Geodetic::new(45.07, 7.62, 250.0);
        let conv = EnuToUtm::new(origin, UtmZone::for_position(45.07, 7.62));
        // Few points over many cubes: no patch pays off.
        let pts: Vec<[f64; 3]> = (0..100)
            .map(|i| [i as f64 * 500.0, -(i as f64) * 300.0, 10.0])
            .collect();
        let mut out = vec![[0.0; 3]; pts.len()];
        assert_eq!(conv.convert_batch(&pts, &mut out), 0);
        for (p, o) in pts.iter().zip(&out) {
            assert_eq!(*o, conv.exact(p));
        }
        let bad = [[f64::NAN, 0.0, 0.0], [f64::INFINITY, 1.0, 2.0]];
        let mut out = [[0.0; 3]; 2];
        assert_eq!(conv.convert_batch(&bad, &mut out), 0);
        assert!(out.iter().all(|o| o.iter().any(|v| !v.is_finite())));
    }

    #[test]
    fn grouped_evaluation_is_the_single_point_sum_to_the_bit() {
        let origin = Geodetic::new(48.9, 11.95, 500.0);
        let frame = EnuFrame::new(origin);
        let zone = UtmZone::for_position(48.9, 11.95);
        let patch = Patch::new(&frame, zone, [3, -7, 1]).expect("a smooth cube");
        // The sum written out for one point: nodes in order, weights multiplied x, y, z.
        let one = |p: &[f64; 3]| {
            let [wx, wy, wz] = [0, 1, 2].map(|k| weights((p[k] - patch.corner[k]) / NODE_STEP));
            let mut acc = [0.0; 3];
            for (n, d) in patch.delta.iter().enumerate() {
                let w = wx[n % 3] * wy[(n / 3) % 3] * wz[n / 9];
                for k in 0..3 {
                    acc[k] += w * d[k];
                }
            }
            [0, 1, 2].map(|k| patch.centre[k] + acc[k])
        };
        let pts: Vec<[f64; 3]> = survey(64.0, (64.0, 128.0), 1, 21)
            .into_iter()
            .map(|p| {
                [
                    192.0 + p[0].rem_euclid(64.0),
                    -448.0 + p[1].rem_euclid(64.0),
                    p[2],
                ]
            })
            .collect();
        let mut out = vec![[0.0; 3]; pts.len()];
        patch.eval_run(&pts, &mut out);
        for (p, o) in pts.iter().zip(&out) {
            assert_eq!(o.map(f64::to_bits), one(p).map(f64::to_bits));
        }
    }
}
