//! Sanity of the GNSS altitudes of a survey, in acquisition order.
//!
//! With a relative (above take-off) altitude per view, `GNSS altitude − relative altitude` is the
//! take-off height and must stay constant over a flight: a steady trend is GNSS (or barometer)
//! drift, and a single view far from the trend is an outlier. Without one, a survey flies
//! straight lines at constant height, so altitudes are checked along each flight line, and a
//! view that jumps away from neighbours that agree with each other is an outlier.
//!
//! The checks only warn: the numbers are in the message, and `--altitude-from relative`
//! (take-off height + relative altitude) is the fix when relative altitudes exist.

use geoff3d_core::stats::median;

/// A drift or jump below this (m) is within the noise of drone GNSS and barometers.
pub const ALTITUDE_TOLERANCE_M: f64 = 5.0;
/// Views at the start of a flight whose take-off height estimates are averaged (median) by
/// `--altitude-from relative`: the earliest ones have had the least time to drift.
pub const TAKEOFF_VIEWS: usize = 5;
/// Consecutive views whose heading turns by more than this start a new flight line (degrees).
const LINE_TURN_DEG: f64 = 30.0;
/// Flight lines with fewer views than this are not checked for drift.
const MIN_LINE_VIEWS: usize = 5;
/// Half-width of the neighbourhood a view is compared with for jumps.
const JUMP_WINDOW: usize = 3;

/// One view's altitude evidence, in acquisition order.
#[derive(Clone, Debug)]
pub struct AltitudeSample {
    pub name: String,
    /// Horizontal position in a local metric frame (m).
    pub xy: [f64; 2],
    /// GNSS altitude (m).
    pub altitude: f64,
    /// Relative (above take-off / ground) altitude, when the image has one.
    pub relative: Option<f64>,
}

/// What the checks found: human sentences with the numbers.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct AltitudeFindings {
    pub warnings: Vec<String>,
}

/// Least-squares line `y = a + b·x`; `None` for fewer than two distinct x.
fn fit_line(x: &[f64], y: &[f64]) -> Option<(f64, f64)> {
    let n = x.len() as f64;
    if x.len() < 2 {
        return None;
    }
    let mx = x.iter().sum::<f64>() / n;
    let my = y.iter().sum::<f64>() / n;
    let sxx: f64 = x.iter().map(|v| (v - mx) * (v - mx)).sum();
    if sxx <= 0.0 {
        return None;
    }
    let sxy: f64 = x.iter().zip(y).map(|(a, b)| (a - mx) * (b - my)).sum();
    let b = sxy / sxx;
    Some((my - b * mx, b))
}

/// Views whose value is far from the line through their neighbours (in acquisition order)
/// while those neighbours agree with that line (a spread well below the offset): `(index,
/// value − line)`. A line, not a median, so that a steady climb or drift, and the first and
/// last views whose neighbours are all on one side, are not taken for jumps.
fn jumps(values: &[f64]) -> Vec<(usize, f64)> {
    let mut out = Vec::new();
    for i in 0..values.len() {
        let lo = i.saturating_sub(JUMP_WINDOW);
        let hi = (i + JUMP_WINDOW + 1).min(values.len());
        let idx: Vec<f64> = (lo..hi).filter(|&j| j != i).map(|j| j as f64).collect();
        let nbrs: Vec<f64> = (lo..hi).filter(|&j| j != i).map(|j| values[j]).collect();
        if nbrs.len() < 3 {
            continue;
        }
        let Some((a, b)) = fit_line(&idx, &nbrs) else {
            continue;
        };
        let spread = idx
            .iter()
            .zip(&nbrs)
            .map(|(x, v)| (v - (a + b * x)).abs())
            .fold(0.0, f64::max);
        let off = values[i] - (a + b * i as f64);
        if off.abs() > ALTITUDE_TOLERANCE_M && spread < 0.5 * off.abs() {
            out.push((i, off));
        }
    }
    out
}

fn name_list(samples: &[&AltitudeSample], idx: &[(usize, f64)]) -> String {
    let shown: Vec<String> = idx
        .iter()
        .take(5)
        .map(|&(i, off)| format!("{} ({off:+.1} m)", samples[i].name))
        .collect();
    let more = if idx.len() > 5 {
        format!(" and {} more", idx.len() - 5)
    } else {
        String::new()
    };
    format!("{}{more}", shown.join(", "))
}

/// Take-off height + relative altitude against the GNSS altitude.
fn check_against_relative(s: &[&AltitudeSample], out: &mut AltitudeFindings) {
    let takeoff: Vec<f64> = s
        .iter()
        .map(|v| v.altitude - v.relative.expect("filtered"))
        .collect();
    let order: Vec<f64> = (0..s.len()).map(|i| i as f64).collect();
    if let Some((a, b)) = fit_line(&order, &takeoff) {
        let drift = b * (s.len() - 1) as f64;
        if drift.abs() > ALTITUDE_TOLERANCE_M {
            out.warnings.push(format!(
                "GNSS altitude drifts by {drift:+.1} m over the flight against the relative altitude \
                 (take-off height {:.1} m at {} → {:.1} m at {}); \
                 --altitude-from relative uses take-off height + relative altitude instead",
                a,
                s[0].name,
                a + drift,
                s[s.len() - 1].name
            ));
        }
    }
    let j = jumps(&takeoff);
    if !j.is_empty() {
        out.warnings.push(format!(
            "{} views' GNSS altitudes jump away from their neighbours' against the relative altitude: {}; \
             --altitude-from relative uses take-off height + relative altitude instead",
            j.len(),
            name_list(s, &j)
        ));
    }
}

/// Split views into flight lines: runs of consecutive views without a sharp turn.
fn flight_lines(s: &[&AltitudeSample]) -> Vec<std::ops::Range<usize>> {
    let heading = |i: usize| {
        let (a, b) = (s[i].xy, s[i + 1].xy);
        (b[1] - a[1]).atan2(b[0] - a[0])
    };
    let mut lines = Vec::new();
    let mut start = 0;
    for i in 1..s.len().saturating_sub(1) {
        let mut turn = (heading(i) - heading(i - 1)).to_degrees().abs() % 360.0;
        if turn > 180.0 {
            turn = 360.0 - turn;
        }
        if turn > LINE_TURN_DEG {
            lines.push(start..i + 1);
            start = i;
        }
    }
    lines.push(start..s.len());
    lines
}

/// Altitudes along each straight flight line, and jumps between neighbours.
fn check_flight_lines(s: &[&AltitudeSample], out: &mut AltitudeFindings) {
    let alt: Vec<f64> = s.iter().map(|v| v.altitude).collect();
    // Jumps first, so that one outlier does not tilt the line fit of its flight line.
    let j = jumps(&alt);
    let mut drifting = Vec::new();
    for line in flight_lines(s) {
        if line.len() < MIN_LINE_VIEWS {
            continue;
        }
        let origin = s[line.start].xy;
        let kept: Vec<usize> = line
            .clone()
            .filter(|i| !j.iter().any(|(k, _)| k == i))
            .collect();
        let along: Vec<f64> = kept
            .iter()
            .map(|&i| ((s[i].xy[0] - origin[0]).powi(2) + (s[i].xy[1] - origin[1]).powi(2)).sqrt())
            .collect();
        let heights: Vec<f64> = kept.iter().map(|&i| alt[i]).collect();
        if let Some((_, b)) = fit_line(&along, &heights) {
            let change = b * along.iter().fold(0.0f64, |m, v| m.max(*v));
            if change.abs() > ALTITUDE_TOLERANCE_M {
                drifting.push(format!(
                    "{}–{} {change:+.1} m",
                    s[line.start].name,
                    s[line.end - 1].name
                ));
            }
        }
    }
    if !drifting.is_empty() {
        out.warnings.push(format!(
            "GNSS altitude changes steadily along {} flight lines ({}); \
             if the drone flew at a constant height this is GNSS drift \
             (no relative altitude in the images to correct it)",
            drifting.len(),
            drifting.into_iter().take(5).collect::<Vec<_>>().join(", ")
        ));
    }
    if !j.is_empty() {
        out.warnings.push(format!(
            "{} views' GNSS altitudes jump away from their neighbours': {}",
            j.len(),
            name_list(s, &j)
        ));
    }
}

/// Check the altitudes of a survey (samples in acquisition order).
pub fn check_altitudes(samples: &[AltitudeSample]) -> AltitudeFindings {
    let mut out = AltitudeFindings::default();
    let with_rel: Vec<&AltitudeSample> = samples.iter().filter(|v| v.relative.is_some()).collect();
    if with_rel.len() >= 3 && 2 * with_rel.len() >= samples.len() {
        check_against_relative(&with_rel, &mut out);
    } else if samples.len() >= 3 {
        let all: Vec<&AltitudeSample> = samples.iter().collect();
        check_flight_lines(&all, &mut out);
    }
    out
}

/// The take-off height (GNSS altitude − relative altitude) at the start of the flight: the
/// median over the first [`TAKEOFF_VIEWS`] views that have both.
pub fn takeoff_height(samples: &[AltitudeSample]) -> Option<f64> {
    let first: Vec<f64> = samples
        .iter()
        .filter_map(|v| Some(v.altitude - v.relative?))
        .take(TAKEOFF_VIEWS)
        .collect();
    median(&first)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A serpentine of 4 lines × 10 views, 20 m apart, at 100 m above a take-off at 250 m.
    fn survey(altitude: impl Fn(usize) -> f64, relative: bool) -> Vec<AltitudeSample> {
        (0..40)
            .map(|i| {
                let (line, k) = (i / 10, i % 10);
                let x = if line % 2 == 0 { k } else { 9 - k } as f64 * 20.0;
                AltitudeSample {
                    name: format!("IMG_{i:03}.JPG"),
                    xy: [x, line as f64 * 30.0],
                    altitude: altitude(i),
                    relative: relative.then_some(100.0),
                }
            })
            .collect()
    }

    #[test]
    fn a_clean_survey_gives_no_warning() {
        let noise = |i: usize| 350.0 + ((i * 7919) % 13) as f64 * 0.1;
        assert!(check_altitudes(&survey(noise, true)).warnings.is_empty());
        assert!(check_altitudes(&survey(noise, false)).warnings.is_empty());
        assert_eq!(
            takeoff_height(&survey(noise, true)).map(|t| t.round()),
            Some(250.0)
        );
    }

    #[test]
    fn drift_against_relative_altitude_is_reported_with_numbers() {
        let drift = |i: usize| 350.0 + 100.0 * i as f64 / 39.0;
        let w = check_altitudes(&survey(drift, true)).warnings;
        assert_eq!(w.len(), 1, "{w:?}");
        assert!(w[0].contains("+100.0 m") && w[0].contains("--altitude-from relative"));
        // Take-off height from the first views, before most of the drift.
        let t = takeoff_height(&survey(drift, true)).unwrap();
        assert!((t - 255.1).abs() < 0.1, "{t}");
    }

    #[test]
    fn a_jump_is_an_outlier_with_or_without_relative_altitude() {
        let jump = |i: usize| if i == 17 { 380.0 } else { 350.0 };
        for relative in [true, false] {
            let w = check_altitudes(&survey(jump, relative)).warnings;
            assert_eq!(w.len(), 1, "{w:?}");
            assert!(w[0].contains("IMG_017.JPG (+30.0 m)"), "{w:?}");
        }
    }

    #[test]
    fn drift_along_flight_lines_without_relative_altitude() {
        let drift = |i: usize| 350.0 + i as f64 * 2.5;
        let w = check_altitudes(&survey(drift, false)).warnings;
        assert!(
            w.iter().any(|m| m.contains("along 4 flight lines")),
            "{w:?}"
        );
    }
}
