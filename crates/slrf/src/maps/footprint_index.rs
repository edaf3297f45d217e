//! Which views may see a block of orthophoto cells, found without testing every view against
//! every block (which grows with views × area: 10¹² tests at 200,000 views). Each view's
//! ground box is the horizontal bounding box of its image's frustum between the lowest and the
//! highest height of the cells' points; the boxes go into a uniform grid of bins over the
//! blocks, and a block takes the views of the bins its own box touches whose ground box meets
//! its box. A view that sees one of the block's points has that point in its frustum and in the
//! height range, so it is always among them; the exact test follows (`ortho::may_see`).

use geoff3d_core::{Pinhole, Se3, Vec3};

/// A horizontal box in the local frame (metres).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct XyBox {
    pub lo: [f64; 2],
    pub hi: [f64; 2],
}

impl XyBox {
    /// The bounding box of `points`, grown by `margin` on every side.
    pub fn around(points: &[Vec3], margin: f64) -> XyBox {
        let mut b = XyBox {
            lo: [f64::INFINITY; 2],
            hi: [f64::NEG_INFINITY; 2],
        };
        for p in points {
            b.lo = [b.lo[0].min(p.x), b.lo[1].min(p.y)];
            b.hi = [b.hi[0].max(p.x), b.hi[1].max(p.y)];
        }
        b.grown(margin)
    }

    fn grown(self, m: f64) -> XyBox {
        XyBox {
            lo: [self.lo[0] - m, self.lo[1] - m],
            hi: [self.hi[0] + m, self.hi[1] + m],
        }
    }

    pub fn union(self, o: &XyBox) -> XyBox {
        XyBox {
            lo: [self.lo[0].min(o.lo[0]), self.lo[1].min(o.lo[1])],
            hi: [self.hi[0].max(o.hi[0]), self.hi[1].max(o.hi[1])],
        }
    }

    pub fn meets(&self, o: &XyBox) -> bool {
        self.lo[0] <= o.hi[0]
            && o.lo[0] <= self.hi[0]
            && self.lo[1] <= o.hi[1]
            && o.lo[1] <= self.hi[1]
    }
}

/// The ground box of a view: where its image's frustum crosses heights `zlo` to `zhi` (local
/// frame), grown by `margin`; `None` when that region is unbounded (the camera not above
/// `zhi`, or an image corner's ray not going down), so the view may see anything.
pub fn view_ground_box(
    c2w: &Se3,
    k: &Pinhole,
    (zlo, zhi): (f64, f64),
    margin: f64,
) -> Option<XyBox> {
    let c = c2w.t;
    if !(c.z > zhi) {
        return None;
    }
    let (w, h) = (k.width as f64, k.height as f64);
    // Every ray of the frustum is a positive sum of its edge rays, so where it crosses a
    // height is a convex combination of where the edge rays cross it.
    let mut hits = Vec::with_capacity(8);
    for (x, y) in [(0.0, 0.0), (w, 0.0), (0.0, h), (w, h)] {
        let d = c2w.apply_dir(&k.ray_at(x, y));
        if !(d.z < 0.0) {
            return None;
        }
        for z in [zlo, zhi] {
            hits.push(c + d * ((z - c.z) / d.z));
        }
    }
    let b = XyBox::around(&hits, margin);
    (b.lo.iter().chain(&b.hi).all(|v| v.is_finite())).then_some(b)
}

/// The views' ground boxes in bins over an extent.
pub struct ViewIndex {
    extent: XyBox,
    bin: f64,
    across: usize,
    down: usize,
    bins: Vec<Vec<usize>>,
    boxes: Vec<Option<XyBox>>,
    /// Views with no ground box: candidates everywhere.
    unbounded: Vec<usize>,
}

impl ViewIndex {
    /// `boxes` by view index; bins of `bin` metres over `extent` (at most about a million).
    pub fn new(boxes: Vec<Option<XyBox>>, extent: XyBox, bin: f64) -> ViewIndex {
        let span = |a: usize| (extent.hi[a] - extent.lo[a]).max(0.0);
        let cells = (span(0) / bin).ceil() * (span(1) / bin).ceil();
        let bin = if cells > 1e6 {
            bin * (cells / 1e6).sqrt()
        } else {
            bin
        };
        let across = ((span(0) / bin).ceil() as usize).max(1);
        let down = ((span(1) / bin).ceil() as usize).max(1);
        let mut index = ViewIndex {
            extent,
            bin,
            across,
            down,
            bins: vec![Vec::new(); across * down],
            boxes: Vec::new(),
            unbounded: Vec::new(),
        };
        for (i, b) in boxes.iter().enumerate() {
            match b {
                None => index.unbounded.push(i),
                Some(b) if b.meets(&extent) => {
                    let (xs, ys) = index.bin_range(b);
                    for y in ys {
                        for x in xs.clone() {
                            index.bins[y * across + x].push(i);
                        }
                    }
                }
                Some(_) => {}
            }
        }
        index.boxes = boxes;
        index
    }

    /// The bins a box inside (or partly inside) the extent touches.
    fn bin_range(&self, b: &XyBox) -> (std::ops::Range<usize>, std::ops::Range<usize>) {
        let at = |v: f64, a: usize, n: usize| {
            (((v - self.extent.lo[a]) / self.bin).floor().max(0.0) as usize).min(n - 1)
        };
        (
            at(b.lo[0], 0, self.across)..at(b.hi[0], 0, self.across) + 1,
            at(b.lo[1], 1, self.down)..at(b.hi[1], 1, self.down) + 1,
        )
    }

    /// The views whose ground box meets `b` (or that have none), ascending.
    pub fn candidates(&self, b: &XyBox) -> Vec<usize> {
        let mut out = self.unbounded.clone();
        if b.meets(&self.extent) {
            let (xs, ys) = self.bin_range(b);
            for y in ys {
                for x in xs.clone() {
                    out.extend(
                        self.bins[y * self.across + x]
                            .iter()
                            .filter(|&&i| self.boxes[i].is_some_and(|v| v.meets(b))),
                    );
                }
            }
        }
        out.sort_unstable();
        out.dedup();
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use geoff3d_core::Mat3;

    #[test]
    fn a_nadir_view_covers_its_footprint_and_an_oblique_one_everything() {
        let down = Mat3::new(1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0);
        let k = Pinhole::from_hfov_deg(90.0, 100, 50);
        let nadir = Se3::new(down, Vec3::new(10.0, 20.0, 100.0));
        let b = view_ground_box(&nadir, &k, (0.0, 50.0), 0.0).unwrap();
        // 90° across: ±100 m at the lowest height; 50 px of 100 down: ±50 m.
        for (got, want) in b.lo.iter().chain(&b.hi).zip([-90.0, -30.0, 110.0, 70.0]) {
            assert!((got - want).abs() < 1e-9, "{b:?}");
        }
        assert_eq!(view_ground_box(&nadir, &k, (0.0, 120.0), 0.0), None);
        // Tilted 80° from nadir: the upper corners look above the horizon.
        let (c, s) = (80f64.to_radians().cos(), 80f64.to_radians().sin());
        let tilt = Mat3::new(1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c) * down;
        let oblique = Se3::new(tilt, Vec3::new(0.0, 0.0, 100.0));
        assert_eq!(view_ground_box(&oblique, &k, (0.0, 50.0), 0.0), None);

        let extent = XyBox {
            lo: [-200.0, -200.0],
            hi: [200.0, 200.0],
        };
        let far = XyBox {
            lo: [500.0, 500.0],
            hi: [600.0, 600.0],
        };
        let index = ViewIndex::new(vec![Some(b), None, Some(far)], extent, 16.0);
        let at = |x: f64, y: f64| XyBox {
            lo: [x, y],
            hi: [x + 1.0, y + 1.0],
        };
        assert_eq!(index.candidates(&at(0.0, 0.0)), vec![0, 1]);
        assert_eq!(index.candidates(&at(150.0, 0.0)), vec![1]);
        assert_eq!(index.candidates(&at(-90.5, 69.5)), vec![0, 1]);
    }
}
