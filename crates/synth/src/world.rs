//! The procedural world: a terrain height field (two planar triangles per cell, so ray hits
//! are exact), buildings (convex boxes with flat or gabled roofs) in blocks along a street
//! grid, and trees (ellipsoid crowns). All geometry is in the scene frame (local ENU metres,
//! Z up).

use crate::grid_walk::GridSpec;
use crate::noise::{cell_hash, fbm2};
use geoff3d_core::rng::{rng_for, Stage};
use geoff3d_core::Vec3;
use rand::Rng as _;

/// Settings of the world generator. The defaults give ~10–40 m relief over a kilometre,
/// 5–60 m buildings on 90 m blocks, and trees in parks and countryside.
#[derive(Clone, Debug)]
pub struct WorldSettings {
    /// Terrain sample spacing (m).
    pub terrain_cell: f64,
    /// Peak-to-trough relief of the terrain noise (m).
    pub relief: f64,
    /// Wavelength of the largest terrain undulation (m).
    pub relief_wavelength: f64,
    /// Street grid pitch (m) and street width (m).
    pub block_pitch: f64,
    pub street_width: f64,
    /// Fraction of blocks that are built up (the rest are parks / fields with trees).
    pub urban_fraction: f64,
    /// Trees per 100 m² in non-built areas where the tree-density noise allows them.
    pub tree_density: f64,
}

impl Default for WorldSettings {
    fn default() -> Self {
        WorldSettings {
            terrain_cell: 4.0,
            relief: 30.0,
            relief_wavelength: 700.0,
            block_pitch: 90.0,
            street_width: 12.0,
            urban_fraction: 0.55,
            tree_density: 0.35,
        }
    }
}

/// The terrain: heights at the vertices of a `GridSpec`, triangulated along the (0,0)–(1,1)
/// diagonal of each cell.
#[derive(Clone, Debug)]
pub struct Terrain {
    pub grid: GridSpec,
    /// (nx + 1) × (ny + 1) vertex heights, row-major in y.
    pub heights: Vec<f64>,
    /// Per cell: lowest and highest vertex height.
    cell_range: Vec<[f64; 2]>,
}

impl Terrain {
    fn h(&self, i: usize, j: usize) -> f64 {
        self.heights[j * (self.grid.nx + 1) + i]
    }

    /// Exact height of the triangulated surface at (x, y), clamped to the grid.
    pub fn height_at(&self, x: f64, y: f64) -> f64 {
        let g = &self.grid;
        let fx = ((x - g.x0) / g.cell).clamp(0.0, g.nx as f64 - 1e-9);
        let fy = ((y - g.y0) / g.cell).clamp(0.0, g.ny as f64 - 1e-9);
        let (i, j) = (fx.floor() as usize, fy.floor() as usize);
        let (u, v) = (fx - i as f64, fy - j as f64);
        let (h00, h10, h01, h11) = (
            self.h(i, j),
            self.h(i + 1, j),
            self.h(i, j + 1),
            self.h(i + 1, j + 1),
        );
        if u >= v {
            h00 + u * (h10 - h00) + v * (h11 - h10)
        } else {
            h00 + v * (h01 - h00) + u * (h11 - h01)
        }
    }

    /// Lowest and highest terrain height over the XY box (vertex heights of the cells it covers).
    pub fn range_over(&self, lo: [f64; 2], hi: [f64; 2]) -> [f64; 2] {
        let Some((i0, j0, i1, j1)) = self.grid.cells_of_box(lo, hi) else {
            return [0.0, 0.0];
        };
        let mut r = [f64::INFINITY, f64::NEG_INFINITY];
        for j in j0..=j1 {
            for i in i0..=i1 {
                let c = self.cell_range[j * self.grid.nx + i];
                r = [r[0].min(c[0]), r[1].max(c[1])];
            }
        }
        r
    }

    /// First hit of the ray with the terrain for t in [t0, t1]: (t, unit normal).
    pub fn intersect(&self, o: &Vec3, d: &Vec3, t0: f64, t1: f64) -> Option<(f64, Vec3)> {
        let g = self.grid;
        let mut best: Option<(f64, Vec3)> = None;
        g.walk(o, d, t0, t1, |i, j, ta, tb| {
            let [lo, hi] = self.cell_range[j * g.nx + i];
            let (za, zb) = (o.z + d.z * ta, o.z + d.z * tb);
            if za.min(zb) > hi + 1e-6 || za.max(zb) < lo - 1e-6 {
                return true;
            }
            // Work relative to the cell corner so the plane solve keeps its precision.
            let cx = g.x0 + i as f64 * g.cell;
            let cy = g.y0 + j as f64 * g.cell;
            let (ox, oy) = ((o.x - cx) / g.cell, (o.y - cy) / g.cell);
            let (dx, dy) = (d.x / g.cell, d.y / g.cell);
            let (h00, h10, h01, h11) = (
                self.h(i, j),
                self.h(i + 1, j),
                self.h(i, j + 1),
                self.h(i + 1, j + 1),
            );
            // Lower triangle (u ≥ v): z = h00 + u (h10 − h00) + v (h11 − h10);
            // upper (u < v): z = h00 + v (h01 − h00) + u (h11 − h01).
            let planes = [
                (h00, h10 - h00, h11 - h10, true),
                (h00, h11 - h01, h01 - h00, false),
            ];
            for (a, b, c, lower) in planes {
                let denom = d.z - b * dx - c * dy;
                if denom.abs() < 1e-15 {
                    continue;
                }
                let t = (a + b * ox + c * oy - o.z) / denom;
                if t < ta - 1e-9 || t > tb + 1e-9 || t < t0 {
                    continue;
                }
                let (u, v) = (ox + dx * t, oy + dy * t);
                let eps = 1e-9;
                let inside = u >= -eps && u <= 1.0 + eps && v >= -eps && v <= 1.0 + eps;
                if !inside || (lower && u + eps < v) || (!lower && v + eps < u) {
                    continue;
                }
                if best.is_none_or(|(bt, _)| t < bt) {
                    let n = Vec3::new(-b / g.cell, -c / g.cell, 1.0).normalize();
                    best = Some((t, n));
                }
            }
            best.is_none()
        });
        best
    }
}

/// What a surface is made of (drives its texture).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Material {
    Ground,
    Roof { tint: [f32; 3], gabled: bool },
    Wall { tint: [f32; 3] },
    Tree { tint: [f32; 3] },
}

/// A building: the convex solid {p : n·p ≤ d for every plane}. The last planes are the roof.
#[derive(Clone, Debug)]
pub struct Building {
    pub planes: Vec<(Vec3, f64)>,
    pub lo: [f64; 3],
    pub hi: [f64; 3],
    /// Height of the eaves (top of the walls).
    pub eaves: f64,
    pub roof_tint: [f32; 3],
    pub wall_tint: [f32; 3],
    pub gabled: bool,
}

impl Building {
    /// Entry of the ray into the solid: (t, outward normal of the entered face, is roof).
    fn intersect(&self, o: &Vec3, d: &Vec3) -> Option<(f64, Vec3, bool)> {
        let (mut t_enter, mut t_exit) = (f64::NEG_INFINITY, f64::INFINITY);
        let mut normal = Vec3::z();
        for (n, off) in &self.planes {
            let denom = n.dot(d);
            let num = off - n.dot(o);
            if denom.abs() < 1e-15 {
                if num < 0.0 {
                    return None;
                }
                continue;
            }
            let t = num / denom;
            if denom < 0.0 {
                if t > t_enter {
                    t_enter = t;
                    normal = *n;
                }
            } else if t < t_exit {
                t_exit = t;
            }
            if t_enter > t_exit {
                return None;
            }
        }
        (t_enter > 0.0 && t_enter <= t_exit).then(|| (t_enter, normal, normal.z > 0.1))
    }
}

/// A tree crown: an ellipsoid with horizontal radius `r` and vertical semi-axis `rz`.
#[derive(Clone, Debug)]
pub struct Tree {
    pub centre: Vec3,
    pub r: f64,
    pub rz: f64,
    pub tint: [f32; 3],
}

impl Tree {
    fn intersect(&self, o: &Vec3, d: &Vec3) -> Option<(f64, Vec3)> {
        let s = Vec3::new(1.0 / self.r, 1.0 / self.r, 1.0 / self.rz);
        let oc = (o - self.centre).component_mul(&s);
        let dd = d.component_mul(&s);
        let a = dd.norm_squared();
        let b = oc.dot(&dd);
        let c = oc.norm_squared() - 1.0;
        let disc = b * b - a * c;
        if disc < 0.0 {
            return None;
        }
        let t = (-b - disc.sqrt()) / a;
        if t <= 0.0 {
            return None;
        }
        let p = o + d * t - self.centre;
        let n = p.component_mul(&s).component_mul(&s).normalize();
        Some((t, n))
    }
}

/// A ray hit: parameter (z-depth when the ray has camera z = 1), unit normal, material.
#[derive(Clone, Copy, Debug)]
pub struct Hit {
    pub t: f64,
    pub normal: Vec3,
    pub material: Material,
}

/// Objects standing on the terrain, bucketed on a uniform XY grid for ray casting.
#[derive(Clone, Debug)]
pub struct World {
    pub seed: u64,
    pub settings: WorldSettings,
    pub terrain: Terrain,
    pub buildings: Vec<Building>,
    pub trees: Vec<Tree>,
    /// Street grid offset (m): streets are centred on x ≡ offset (mod pitch), same in y.
    pub street_offset: [f64; 2],
    buckets: GridSpec,
    /// Per bucket: object ids (< buildings.len(): building; else tree − buildings.len()).
    bucket_items: Vec<Vec<u32>>,
    /// z range of everything, and of the terrain alone (its ray walk starts lower).
    z_range: [f64; 2],
    terrain_z_range: [f64; 2],
}

impl World {
    /// Generate the world covering the XY box [lo, hi] from `seed`.
    pub fn generate(seed: u64, lo: [f64; 2], hi: [f64; 2], settings: WorldSettings) -> World {
        let terrain = make_terrain(seed, lo, hi, &settings);
        let mut rng = rng_for(seed, Stage::Synth, 1);
        let street_offset = [
            rng.gen::<f64>() * settings.block_pitch,
            rng.gen::<f64>() * settings.block_pitch,
        ];
        let mut world = World {
            seed,
            settings,
            terrain,
            buildings: Vec::new(),
            trees: Vec::new(),
            street_offset,
            buckets: GridSpec {
                x0: 0.0,
                y0: 0.0,
                cell: 1.0,
                nx: 1,
                ny: 1,
            },
            bucket_items: vec![Vec::new()],
            z_range: [0.0, 0.0],
            terrain_z_range: [0.0, 0.0],
        };
        world.place_buildings_and_trees(lo, hi);
        world.build_buckets();
        world
    }

    /// Signed distance (m) from (x, y) to the nearest street centre line (≥ 0).
    pub fn street_distance(&self, x: f64, y: f64) -> f64 {
        let p = self.settings.block_pitch;
        let dist = |v: f64, off: f64| {
            let m = (v - off).rem_euclid(p);
            m.min(p - m)
        };
        dist(x, self.street_offset[0]).min(dist(y, self.street_offset[1]))
    }

    pub fn is_street(&self, x: f64, y: f64) -> bool {
        self.street_distance(x, y) < 0.5 * self.settings.street_width
    }

    fn place_buildings_and_trees(&mut self, lo: [f64; 2], hi: [f64; 2]) {
        let s = self.settings.clone();
        let p = s.block_pitch;
        let half_street = 0.5 * s.street_width;
        let bx0 = ((lo[0] - self.street_offset[0]) / p).floor() as i64;
        let bx1 = ((hi[0] - self.street_offset[0]) / p).ceil() as i64;
        let by0 = ((lo[1] - self.street_offset[1]) / p).floor() as i64;
        let by1 = ((hi[1] - self.street_offset[1]) / p).ceil() as i64;
        for by in by0..by1 {
            for bx in bx0..bx1 {
                let x0 = self.street_offset[0] + bx as f64 * p + half_street;
                let y0 = self.street_offset[1] + by as f64 * p + half_street;
                let size = p - 2.0 * half_street;
                let block_index = ((bx + (1 << 20)) as u64) << 24 | (by + (1 << 20)) as u64;
                let mut rng = rng_for(self.seed, Stage::Synth, 1000 + block_index);
                let urban = fbm2(self.seed ^ 0x55, x0 + 0.5 * size, y0 + 0.5 * size, 400.0, 2)
                    < 0.25 + 0.5 * s.urban_fraction + 0.1 * (cell_hash(self.seed, bx, by, 3) - 0.5);
                if urban {
                    self.place_lots(&mut rng, x0, y0, size);
                } else {
                    self.place_trees(&mut rng, x0, y0, size, s.tree_density);
                }
            }
        }
    }

    fn place_lots(&mut self, rng: &mut geoff3d_core::rng::Rng, x0: f64, y0: f64, size: f64) {
        let nx = rng.gen_range(1..=3usize);
        let ny = rng.gen_range(1..=3usize);
        let (lw, lh) = (size / nx as f64, size / ny as f64);
        for j in 0..ny {
            for i in 0..nx {
                if rng.gen::<f64>() < 0.12 {
                    // An empty lot: a small garden.
                    let (gx, gy) = (x0 + i as f64 * lw, y0 + j as f64 * lh);
                    self.place_trees(rng, gx, gy, lw.min(lh), 0.6);
                    continue;
                }
                let setback = rng.gen_range(1.5..5.0);
                let bx0 = x0 + i as f64 * lw + setback;
                let by0 = y0 + j as f64 * lh + setback;
                let bx1 = x0 + (i + 1) as f64 * lw - setback;
                let by1 = y0 + (j + 1) as f64 * lh - setback;
                if bx1 - bx0 < 6.0
                    || by1 - by0 < 6.0
                    || !self.inside_terrain([bx0, by0], [bx1, by1])
                {
                    continue;
                }
                // Mostly low-rise, occasionally a tower: 5–60 m.
                let u: f64 = rng.gen();
                let height = if u < 0.08 {
                    rng.gen_range(30.0..60.0)
                } else {
                    rng.gen_range(5.0..22.0)
                };
                let gabled = height < 14.0 && rng.gen::<f64>() < 0.6;
                let roof_tint = if gabled {
                    [
                        rng.gen_range(0.45..0.7),
                        rng.gen_range(0.2..0.35),
                        rng.gen_range(0.15..0.25),
                    ]
                } else {
                    let g = rng.gen_range(0.35..0.7);
                    [
                        g,
                        g * rng.gen_range(0.95..1.05),
                        g * rng.gen_range(0.9..1.05),
                    ]
                };
                let w = rng.gen_range(0.55..0.9);
                let wall_tint = [
                    w,
                    w * rng.gen_range(0.85..1.0),
                    w * rng.gen_range(0.7..0.95),
                ];
                let ground = self.terrain.range_over([bx0, by0], [bx1, by1]);
                let base = ground[0] - 1.0;
                let eaves = ground[1] + height;
                let mut planes = vec![
                    (Vec3::new(-1.0, 0.0, 0.0), -bx0),
                    (Vec3::new(1.0, 0.0, 0.0), bx1),
                    (Vec3::new(0.0, -1.0, 0.0), -by0),
                    (Vec3::new(0.0, 1.0, 0.0), by1),
                    (Vec3::new(0.0, 0.0, -1.0), -base),
                ];
                let mut top = eaves;
                if gabled {
                    // Ridge along the longer side; roof pitch 30–40°.
                    let along_x = bx1 - bx0 >= by1 - by0;
                    let half = if along_x {
                        0.5 * (by1 - by0)
                    } else {
                        0.5 * (bx1 - bx0)
                    };
                    let slope = rng.gen_range(30f64..40.0).to_radians().tan();
                    let ridge = eaves + slope * half;
                    top = ridge;
                    let (mid, axis) = if along_x {
                        (0.5 * (by0 + by1), 1)
                    } else {
                        (0.5 * (bx0 + bx1), 0)
                    };
                    // z ≤ ridge − slope·|c − mid| as two half-spaces.
                    for sign in [1.0, -1.0] {
                        let mut n = Vec3::new(0.0, 0.0, 1.0);
                        n[axis] = sign * slope;
                        planes.push((n, ridge + sign * slope * mid));
                    }
                } else {
                    planes.push((Vec3::new(0.0, 0.0, 1.0), eaves));
                }
                let planes = planes
                    .into_iter()
                    .map(|(n, d)| (n / n.norm(), d / n.norm()))
                    .collect();
                self.buildings.push(Building {
                    planes,
                    lo: [bx0, by0, base],
                    hi: [bx1, by1, top],
                    eaves,
                    roof_tint,
                    wall_tint,
                    gabled,
                });
            }
        }
    }

    fn place_trees(
        &mut self,
        rng: &mut geoff3d_core::rng::Rng,
        x0: f64,
        y0: f64,
        size: f64,
        density: f64,
    ) {
        let expected = density * size * size / 100.0;
        let n = (expected * rng.gen_range(0.3..1.4)).round() as usize;
        for _ in 0..n {
            let x = x0 + rng.gen::<f64>() * size;
            let y = y0 + rng.gen::<f64>() * size;
            let r: f64 = rng.gen_range(1.8..4.5);
            let rz = r * rng.gen_range(0.9..1.5);
            let tint = [
                rng.gen_range(0.12..0.25),
                rng.gen_range(0.3..0.5),
                rng.gen_range(0.08..0.18),
            ];
            // Clumps: keep trees where the density noise is high.
            if fbm2(self.seed ^ 0x77, x, y, 60.0, 2) < 0.4 {
                continue;
            }
            if !self.inside_terrain([x - r, y - r], [x + r, y + r]) {
                continue;
            }
            let ground = self.terrain.range_over([x - r, y - r], [x + r, y + r])[0];
            let trunk = rng.gen_range(1.5..4.0);
            self.trees.push(Tree {
                centre: Vec3::new(x, y, ground + trunk + rz),
                r,
                rz,
                tint,
            });
        }
    }

    /// Objects stand on the terrain: their footprint must lie within its grid.
    fn inside_terrain(&self, lo: [f64; 2], hi: [f64; 2]) -> bool {
        let g = &self.terrain.grid;
        lo[0] >= g.x0 && lo[1] >= g.y0 && hi[0] <= g.x1() && hi[1] <= g.y1()
    }

    fn build_buckets(&mut self) {
        let tg = self.terrain.grid;
        let cell = 16.0;
        let nx = ((tg.x1() - tg.x0) / cell).ceil().max(1.0) as usize;
        let ny = ((tg.y1() - tg.y0) / cell).ceil().max(1.0) as usize;
        self.buckets = GridSpec {
            x0: tg.x0,
            y0: tg.y0,
            cell,
            nx,
            ny,
        };
        self.bucket_items = vec![Vec::new(); nx * ny];
        let mut z_range = [f64::INFINITY, f64::NEG_INFINITY];
        for h in &self.terrain.heights {
            z_range = [z_range[0].min(*h), z_range[1].max(*h)];
        }
        self.terrain_z_range = [z_range[0] - 1e-3, z_range[1] + 1e-3];
        let boxes: Vec<([f64; 3], [f64; 3])> = self
            .buildings
            .iter()
            .map(|b| (b.lo, b.hi))
            .chain(self.trees.iter().map(|t| {
                let c = t.centre;
                (
                    [c.x - t.r, c.y - t.r, c.z - t.rz],
                    [c.x + t.r, c.y + t.r, c.z + t.rz],
                )
            }))
            .collect();
        for (id, (lo, hi)) in boxes.iter().enumerate() {
            z_range = [z_range[0].min(lo[2]), z_range[1].max(hi[2])];
            if let Some((i0, j0, i1, j1)) =
                self.buckets.cells_of_box([lo[0], lo[1]], [hi[0], hi[1]])
            {
                for j in j0..=j1 {
                    for i in i0..=i1 {
                        self.bucket_items[j * nx + i].push(id as u32);
                    }
                }
            }
        }
        self.z_range = [z_range[0] - 1.0, z_range[1] + 1.0];
    }

    /// Lowest and highest z of anything in the world.
    pub fn z_range(&self) -> [f64; 2] {
        self.z_range
    }

    /// Height of the top surface (roofs, canopy, terrain) at (x, y): what a DSM holds.
    pub fn surface_height(&self, x: f64, y: f64) -> Option<f64> {
        let top = self.z_range[1] + 1.0;
        self.intersect(&Vec3::new(x, y, top), &Vec3::new(0.0, 0.0, -1.0))
            .map(|hit| top - hit.t)
    }

    /// First surface hit along `o + t·d`, t > 0.
    pub fn intersect(&self, o: &Vec3, d: &Vec3) -> Option<Hit> {
        // Only the slab of z where the world has geometry can hold a hit.
        let (mut t0, mut t1) = (0.0, f64::INFINITY);
        if d.z.abs() < 1e-300 {
            if o.z < self.z_range[0] || o.z > self.z_range[1] {
                return None;
            }
        } else {
            let (a, b) = ((self.z_range[0] - o.z) / d.z, (self.z_range[1] - o.z) / d.z);
            t0 = f64::max(t0, a.min(b));
            t1 = t1.min(a.max(b));
        }
        if t0.is_nan() || t1.is_nan() || t0 > t1 {
            return None;
        }
        let mut best: Option<Hit> = None;
        let nb = self.buildings.len();
        self.buckets.walk(o, d, t0, t1, |i, j, _ta, tb| {
            for &id in &self.bucket_items[j * self.buckets.nx + i] {
                let id = id as usize;
                let hit = if id < nb {
                    let b = &self.buildings[id];
                    b.intersect(o, d).map(|(t, n, roof)| {
                        let material = if roof {
                            Material::Roof {
                                tint: b.roof_tint,
                                gabled: b.gabled,
                            }
                        } else {
                            Material::Wall { tint: b.wall_tint }
                        };
                        Hit {
                            t,
                            normal: n,
                            material,
                        }
                    })
                } else {
                    let tr = &self.trees[id - nb];
                    tr.intersect(o, d).map(|(t, n)| Hit {
                        t,
                        normal: n,
                        material: Material::Tree { tint: tr.tint },
                    })
                };
                if let Some(h) = hit {
                    if best.is_none_or(|b| h.t < b.t) {
                        best = Some(h);
                    }
                }
            }
            // A hit inside an earlier cell cannot be beaten by objects further along the ray.
            best.is_none_or(|b| b.t > tb)
        });
        let t_max = best.map_or(t1, |b| b.t);
        // The terrain can only be hit inside its own (thinner) z slab.
        let (mut ta, mut tb) = (t0, t_max);
        if d.z.abs() >= 1e-300 {
            let (a, b) = (
                (self.terrain_z_range[0] - o.z) / d.z,
                (self.terrain_z_range[1] - o.z) / d.z,
            );
            ta = ta.max(a.min(b));
            tb = tb.min(a.max(b));
        }
        if ta > tb {
            return best;
        }
        if let Some((t, n)) = self.terrain.intersect(o, d, ta, tb) {
            if best.is_none_or(|b| t < b.t) {
                best = Some(Hit {
                    t,
                    normal: n,
                    material: Material::Ground,
                });
            }
        }
        best
    }

    /// Median terrain height over the box (vertex samples), the scene's `ground_height`.
    pub fn median_ground(&self, lo: [f64; 2], hi: [f64; 2]) -> f64 {
        let g = &self.terrain.grid;
        let mut hs = Vec::new();
        for j in 0..=g.ny {
            for i in 0..=g.nx {
                let (x, y) = (g.x0 + i as f64 * g.cell, g.y0 + j as f64 * g.cell);
                if x >= lo[0] && x <= hi[0] && y >= lo[1] && y <= hi[1] {
                    hs.push(self.terrain.heights[j * (g.nx + 1) + i]);
                }
            }
        }
        geoff3d_core::stats::median(&hs).unwrap_or(0.0)
    }
}

fn make_terrain(seed: u64, lo: [f64; 2], hi: [f64; 2], s: &WorldSettings) -> Terrain {
    let cell = s.terrain_cell;
    let x0 = (lo[0] / cell).floor() * cell;
    let y0 = (lo[1] / cell).floor() * cell;
    let nx = (((hi[0] - x0) / cell).ceil() as usize).max(1);
    let ny = (((hi[1] - y0) / cell).ceil() as usize).max(1);
    let grid = GridSpec {
        x0,
        y0,
        cell,
        nx,
        ny,
    };
    let mut heights = Vec::with_capacity((nx + 1) * (ny + 1));
    for j in 0..=ny {
        for i in 0..=nx {
            let (x, y) = (x0 + i as f64 * cell, y0 + j as f64 * cell);
            // Large undulations plus small bumps; centred on 0 so the ground is near z = 0.
            let big = fbm2(seed ^ 0x7E44, x, y, s.relief_wavelength, 5) - 0.5;
            heights.push(s.relief * 1.6 * big);
        }
    }
    let mut cell_range = Vec::with_capacity(nx * ny);
    for j in 0..ny {
        for i in 0..nx {
            let hs = [
                heights[j * (nx + 1) + i],
                heights[j * (nx + 1) + i + 1],
                heights[(j + 1) * (nx + 1) + i],
                heights[(j + 1) * (nx + 1) + i + 1],
            ];
            cell_range.push([
                hs.iter().cloned().fold(f64::INFINITY, f64::min),
                hs.iter().cloned().fold(f64::NEG_INFINITY, f64::max),
            ]);
        }
    }
    Terrain {
        grid,
        heights,
        cell_range,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small_world() -> World {
        World::generate(
            5,
            [-150.0, -150.0],
            [150.0, 150.0],
            WorldSettings::default(),
        )
    }

    #[test]
    fn vertical_rays_hit_the_terrain_at_its_height() {
        let w = small_world();
        for k in 0..50 {
            let x = -140.0 + k as f64 * 5.3;
            let y = 100.0 - k as f64 * 3.1;
            let o = Vec3::new(x, y, 500.0);
            let hit = w
                .terrain
                .intersect(&o, &Vec3::new(0.0, 0.0, -1.0), 0.0, f64::INFINITY)
                .unwrap();
            assert!((500.0 - hit.0 - w.terrain.height_at(x, y)).abs() < 1e-9);
            assert!(hit.1.z > 0.0);
        }
    }

    #[test]
    fn oblique_terrain_hits_lie_on_the_surface() {
        let w = small_world();
        for k in 0..50 {
            let o = Vec3::new(-100.0 + k as f64, -80.0, 120.0);
            let d = Vec3::new(0.3, 0.5 + 0.01 * k as f64, -0.6);
            if let Some((t, _)) = w.terrain.intersect(&o, &d, 0.0, f64::INFINITY) {
                let p = o + d * t;
                assert!(
                    (p.z - w.terrain.height_at(p.x, p.y)).abs() < 1e-7,
                    "off the surface by {}",
                    p.z - w.terrain.height_at(p.x, p.y)
                );
            }
        }
    }

    #[test]
    fn generated_world_has_buildings_trees_and_relief_and_is_seeded() {
        let w = small_world();
        assert!(!w.buildings.is_empty() && !w.trees.is_empty());
        for b in &w.buildings {
            let h = b.eaves - w.terrain.range_over([b.lo[0], b.lo[1]], [b.hi[0], b.hi[1]])[1];
            assert!((5.0 - 1e-9..=60.0).contains(&h), "building height {h}");
        }
        let again = small_world();
        assert_eq!(w.buildings.len(), again.buildings.len());
        assert_eq!(w.terrain.heights, again.terrain.heights);
        // A ray straight down onto a flat-roofed building hits the roof at the eaves height.
        let b = w.buildings.iter().find(|b| !b.gabled).unwrap();
        let c = Vec3::new(0.5 * (b.lo[0] + b.hi[0]), 0.5 * (b.lo[1] + b.hi[1]), 400.0);
        let hit = w.intersect(&c, &Vec3::new(0.0, 0.0, -1.0)).unwrap();
        assert!(matches!(
            hit.material,
            Material::Roof { .. } | Material::Tree { .. }
        ));
        if matches!(hit.material, Material::Roof { .. }) {
            assert!((400.0 - hit.t - b.eaves).abs() < 1e-9);
        }
    }
}
