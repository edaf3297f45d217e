//! Checks that refuse a plan that cannot be right, before any work is spent on it: views of
//! several surveys far apart mixed into one scene, and a ground plane that leaves the cameras
//! below or barely above it (the ground height was not known and defaulted), or that
//! contradicts the images' own height above ground.
//!
//! Each check returns the message a user needs (numbers and the fix); the planner turns it into
//! an error, or into a warning with `force`.

use super::{GroundHeight, GroundSource};
use geoff3d_core::stats::median;
use geoff3d_core::Vec3;
use std::collections::HashMap;

/// Views more than this far (horizontally, m) from every view of another group belong to
/// another survey: drone surveys space their photos by metres to tens of metres.
pub const SURVEY_GAP_M: f64 = 2_000.0;
/// A median camera height above the ground plane below this (m) means the plane is wrong.
pub const MIN_PLAUSIBLE_AGL_M: f64 = 2.0;
/// Above this (m) no survey drone flies: the plane is wrong (sign or datum).
pub const MAX_PLAUSIBLE_AGL_M: f64 = 3_000.0;

/// Groups of views (indices into `centres`) that are within [`SURVEY_GAP_M`] of each other,
/// by single linkage; groups in order of their first view.
pub fn survey_groups(centres: &[Vec3], gap: f64) -> Vec<Vec<usize>> {
    // Cells of side gap/√2: any two views in one cell are within the gap, so a cell is one
    // group; cells then link when two of their views are within the gap (cells at most two
    // apart can).
    let side = gap / std::f64::consts::SQRT_2;
    let mut cells: HashMap<(i64, i64), Vec<usize>> = HashMap::new();
    for (i, c) in centres.iter().enumerate() {
        let key = ((c.x / side).floor() as i64, (c.y / side).floor() as i64);
        cells.entry(key).or_default().push(i);
    }
    let mut keys: Vec<(i64, i64)> = cells.keys().copied().collect();
    keys.sort_unstable();
    let index: HashMap<(i64, i64), usize> = keys.iter().enumerate().map(|(n, k)| (*k, n)).collect();
    let mut parent: Vec<usize> = (0..keys.len()).collect();
    fn root(parent: &mut [usize], mut a: usize) -> usize {
        while parent[a] != a {
            parent[a] = parent[parent[a]];
            a = parent[a];
        }
        a
    }
    let close = |a: &[usize], b: &[usize]| {
        a.iter().any(|&i| {
            b.iter().any(|&j| {
                let d = centres[i] - centres[j];
                d.x * d.x + d.y * d.y <= gap * gap
            })
        })
    };
    for (n, k) in keys.iter().enumerate() {
        for dx in -2..=2 {
            for dy in -2..=2 {
                let Some(&m) = index.get(&(k.0 + dx, k.1 + dy)) else {
                    continue;
                };
                if m <= n {
                    continue;
                }
                let (ra, rb) = (root(&mut parent, n), root(&mut parent, m));
                if ra != rb && close(&cells[k], &cells[&keys[m]]) {
                    parent[ra.max(rb)] = ra.min(rb);
                }
            }
        }
    }
    let mut groups: HashMap<usize, Vec<usize>> = HashMap::new();
    for (n, k) in keys.iter().enumerate() {
        let r = root(&mut parent, n);
        groups.entry(r).or_default().extend(&cells[k]);
    }
    let mut out: Vec<Vec<usize>> = groups
        .into_values()
        .map(|mut g| {
            g.sort_unstable();
            g
        })
        .collect();
    out.sort_by_key(|g| g[0]);
    out
}

/// A message when the views form several surveys far apart.
pub fn check_single_survey(centres: &[Vec3], names: &[String]) -> Option<String> {
    let groups = survey_groups(centres, SURVEY_GAP_M);
    if groups.len() < 2 {
        return None;
    }
    let described: Vec<String> = groups
        .iter()
        .take(5)
        .map(|g| {
            let c = g.iter().map(|&i| centres[i]).sum::<Vec3>() / g.len() as f64;
            format!(
                "{} views from {} about ({:.0}, {:.0}) m",
                g.len(),
                names[g[0]],
                c.x,
                c.y
            )
        })
        .collect();
    let nearest_km = closest_group_distance(centres, &groups) / 1000.0;
    Some(format!(
        "the views form {} groups more than {:.0} km apart (the closest two {nearest_km:.1} km): {}{}; \
         these are separate surveys (or wrong positions): reconstruct each group from its own folder, \
         or pass --force-plan to plan them together",
        groups.len(),
        SURVEY_GAP_M / 1000.0,
        described.join("; "),
        if groups.len() > 5 { format!("; and {} more groups", groups.len() - 5) } else { String::new() }
    ))
}

/// Horizontal distance between the centres of the two closest groups (m); a lower bound is
/// not needed, this is for the message.
fn closest_group_distance(centres: &[Vec3], groups: &[Vec<usize>]) -> f64 {
    let mean: Vec<Vec3> = groups
        .iter()
        .map(|g| g.iter().map(|&i| centres[i]).sum::<Vec3>() / g.len() as f64)
        .collect();
    let mut best = f64::INFINITY;
    for a in 0..mean.len() {
        for b in a + 1..mean.len() {
            let d = mean[a] - mean[b];
            best = best.min((d.x * d.x + d.y * d.y).sqrt());
        }
    }
    best
}

/// What the ground check needs of each used view.
pub struct GroundEvidence<'a> {
    pub centres: &'a [Vec3],
    /// Heights above ground from the images' metadata, where there are any.
    pub above_ground: &'a [Option<f64>],
    /// Views whose footprint found no ground below the camera.
    pub not_above: usize,
}

fn source_words(g: &GroundHeight) -> &'static str {
    match g.source {
        GroundSource::User => "given with --ground-height",
        GroundSource::RelativeAltitude => "from the images' relative altitude",
        GroundSource::SceneJson => "from scene.json",
        GroundSource::DepthMaps => "from the depth maps",
        GroundSource::Default => {
            "a default: nothing in the scene gives the ground height (no relative altitude tag, no scene.json, no depth maps)"
        }
    }
}

/// A message when the ground plane cannot be right for these cameras.
pub fn check_ground(ground: &GroundHeight, ev: &GroundEvidence) -> Option<String> {
    let n = ev.centres.len();
    let zs: Vec<f64> = ev.centres.iter().map(|c| c.z).collect();
    let agl: Vec<f64> = zs.iter().map(|z| z - ground.value).collect();
    let median_agl = median(&agl)?;
    let (zmin, zmax) = zs
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), z| {
            (a.min(*z), b.max(*z))
        });
    let fix = "give the ground height in the scene frame with --ground-height Z \
               (metres; camera height minus the flight height above ground), \
               or pass --force-plan to plan anyway";
    // `+ 0.0` prints −0.0 as 0.00.
    let head = format!(
        "ground plane at z = {:.2} m ({}); cameras at z = {:.2} … {:.2} m",
        ground.value + 0.0,
        source_words(ground),
        zmin + 0.0,
        zmax + 0.0
    );
    if 2 * ev.not_above > n {
        return Some(format!(
            "{} of {n} views are not above the ground plane: {head}; {fix}",
            ev.not_above
        ));
    }
    if !(MIN_PLAUSIBLE_AGL_M..=MAX_PLAUSIBLE_AGL_M).contains(&median_agl) {
        return Some(format!(
            "the cameras would fly a median {median_agl:.2} m above the ground, implausible for a survey \
             (expected {MIN_PLAUSIBLE_AGL_M}–{MAX_PLAUSIBLE_AGL_M} m), and their footprints would be \
             {} for their field of view: {head}; {fix}",
            if median_agl < MIN_PLAUSIBLE_AGL_M { "collapsed" } else { "kilometres wide" }
        ));
    }
    // Heights above ground from the images against the plane's (not when they made it).
    if ground.source != GroundSource::RelativeAltitude {
        let tagged: Vec<f64> = ev
            .above_ground
            .iter()
            .zip(&agl)
            .filter_map(|(t, a)| Some(a - (*t)?))
            .collect();
        if 2 * tagged.len() >= n {
            let off = median(&tagged)?;
            let tag_median = median(
                &ev.above_ground
                    .iter()
                    .filter_map(|t| *t)
                    .collect::<Vec<f64>>(),
            )?;
            if off.abs() > 10f64.max(0.5 * tag_median.abs()) {
                return Some(format!(
                    "the ground plane puts the cameras a median {median_agl:.1} m above the ground, \
                     but the images say {tag_median:.1} m (relative altitude): {head}; {fix}"
                ));
            }
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(origin: [f64; 2], n: usize, z: f64) -> Vec<Vec3> {
        (0..n)
            .map(|i| {
                Vec3::new(
                    origin[0] + (i % 10) as f64 * 15.0,
                    origin[1] + (i / 10) as f64 * 20.0,
                    z,
                )
            })
            .collect()
    }

    #[test]
    fn one_survey_is_one_group_and_far_blocks_are_refused() {
        let one = grid([0.0, 0.0], 100, 80.0);
        assert_eq!(survey_groups(&one, SURVEY_GAP_M).len(), 1);
        let names: Vec<String> = (0..200).map(|i| format!("v{i}")).collect();
        assert!(check_single_survey(&one, &names).is_none());
        let mut two = one.clone();
        two.extend(grid([3.0e6, -1.0e6], 100, 80.0));
        let groups = survey_groups(&two, SURVEY_GAP_M);
        assert_eq!(groups.len(), 2);
        assert_eq!(groups[1][0], 100);
        let msg = check_single_survey(&two, &names).unwrap();
        assert!(
            msg.contains("2 groups") && msg.contains("--force-plan"),
            "{msg}"
        );
        assert!(msg.contains("3162"), "closest distance in km: {msg}");
    }

    #[test]
    fn a_chain_of_close_views_is_one_group_however_long() {
        // A 50 km corridor, one view every 100 m.
        let corridor: Vec<Vec3> = (0..500)
            .map(|i| Vec3::new(i as f64 * 100.0, 0.0, 90.0))
            .collect();
        assert_eq!(survey_groups(&corridor, SURVEY_GAP_M).len(), 1);
    }

    #[test]
    fn a_default_ground_at_the_cameras_is_refused_with_the_fix() {
        let c = grid([0.0, 0.0], 40, 0.3);
        let g = GroundHeight {
            value: 0.0,
            source: GroundSource::Default,
        };
        let none = vec![None; 40];
        let ev = GroundEvidence {
            centres: &c,
            above_ground: &none,
            not_above: 25,
        };
        let msg = check_ground(&g, &ev).unwrap();
        assert!(
            msg.contains("25 of 40") && msg.contains("--ground-height"),
            "{msg}"
        );
        let ev = GroundEvidence { not_above: 0, ..ev };
        assert!(check_ground(&g, &ev).unwrap().contains("collapsed"));
        let ok = GroundHeight {
            value: -80.0,
            source: GroundSource::User,
        };
        assert!(check_ground(&ok, &ev).is_none());
    }

    #[test]
    fn a_ground_that_contradicts_the_relative_altitude_is_refused() {
        let c = grid([0.0, 0.0], 40, 100.0);
        let tags = vec![Some(100.0); 40];
        let ev = GroundEvidence {
            centres: &c,
            above_ground: &tags,
            not_above: 0,
        };
        let wrong = GroundHeight {
            value: 60.0,
            source: GroundSource::User,
        };
        assert!(check_ground(&wrong, &ev)
            .unwrap()
            .contains("the images say 100.0 m"));
        let right = GroundHeight {
            value: 2.0,
            source: GroundSource::User,
        };
        assert!(check_ground(&right, &ev).is_none());
    }
}
