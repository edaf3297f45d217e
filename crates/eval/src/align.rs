//! Alignment for evaluation: which similarity maps the prediction into the GT frame before the
//! point metrics, and the trimmed nearest-neighbour ICP with scale of the paper's protocol.

use crate::nn::NnIndex;
use crate::sample::{sample_points, stream};
use geoff3d_core::{stats, Sim3, Vec3};

/// `--align`: how the prediction is brought onto the GT before scoring.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum AlignMode {
    /// Cameras: Umeyama Sim(3) of the centres; points: trimmed ICP with scale, independent of
    /// the camera fit.
    #[default]
    Paper,
    /// No alignment at all: the score of a georeferenced product as delivered.
    None,
    /// The camera Sim(3) for the points as well.
    Cameras,
}

impl AlignMode {
    pub fn as_str(self) -> &'static str {
        match self {
            AlignMode::Paper => "paper",
            AlignMode::None => "none",
            AlignMode::Cameras => "cameras",
        }
    }
}

impl std::str::FromStr for AlignMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "paper" => Ok(AlignMode::Paper),
            "none" => Ok(AlignMode::None),
            "cameras" => Ok(AlignMode::Cameras),
            other => Err(format!(
                "unknown alignment mode {other:?} (expected paper, none or cameras)"
            )),
        }
    }
}

/// Where the point ICP starts.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum IcpInit {
    /// From the identity, independent of the cameras (the reference protocol).
    Identity,
    /// From the camera Sim(3), when there is one (the default): ICP is a local refinement and
    /// needs a start near the GT frame; without matched cameras it starts from the identity.
    #[default]
    Cameras,
}

impl IcpInit {
    pub fn as_str(self) -> &'static str {
        match self {
            IcpInit::Identity => "identity",
            IcpInit::Cameras => "cameras",
        }
    }
}

impl std::str::FromStr for IcpInit {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "identity" => Ok(IcpInit::Identity),
            "cameras" => Ok(IcpInit::Cameras),
            other => Err(format!(
                "unknown ICP start {other:?} (expected identity or cameras)"
            )),
        }
    }
}

/// Parameters of the trimmed ICP (defaults: the paper's protocol).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IcpParams {
    pub iterations: usize,
    /// Keep correspondences with distance ≤ this quantile of the current distances.
    pub trim_quantile: f64,
    /// Each cloud is sub-sampled to at most this many points for the fit.
    pub max_points: usize,
}

impl Default for IcpParams {
    fn default() -> Self {
        IcpParams {
            iterations: 8,
            trim_quantile: 0.7,
            max_points: 100_000,
        }
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct IcpResult {
    /// Maps the prediction onto the GT.
    pub transform: Sim3,
    pub iterations_run: usize,
    /// Why it stopped before the last iteration, if it did.
    pub stopped_early: Option<String>,
}

fn to_vec3(p: &[f64; 3]) -> Vec3 {
    Vec3::new(p[0], p[1], p[2])
}

/// Trimmed point-to-point ICP with scale from `initial`: each iteration matches the current
/// prediction sample to its nearest GT sample point, keeps the pairs at or below the trim
/// quantile of the distances, fits an Umeyama Sim(3) on them and composes it.
pub fn icp_sim3(
    pred: &[[f64; 3]],
    gt: &[[f64; 3]],
    params: &IcpParams,
    initial: Sim3,
    seed: u64,
) -> Option<IcpResult> {
    let src: Vec<Vec3> = sample_points(pred, params.max_points, seed, stream::ICP_PRED)
        .iter()
        .map(to_vec3)
        .collect();
    let gt_sample = sample_points(gt, params.max_points, seed, stream::ICP_GT);
    let index = NnIndex::new(&gt_sample)?;
    if src.is_empty() {
        return None;
    }
    let q = params.trim_quantile.clamp(0.05, 1.0);
    let mut transform = initial;
    let mut stopped_early = None;
    let mut iterations_run = 0;
    for it in 0..params.iterations {
        let moved: Vec<[f64; 3]> = src.iter().map(|p| transform.apply(p).into()).collect();
        let nn = index.nearest_all(&moved);
        let d: Vec<f64> = nn.iter().map(|(_, d)| *d).collect();
        let Some(cut) = stats::quantile(&d, q) else {
            break;
        };
        let (mut a, mut b) = (Vec::new(), Vec::new());
        for (m, (j, dist)) in moved.iter().zip(&nn) {
            if *dist <= cut {
                a.push(to_vec3(m));
                b.push(to_vec3(&index.point(*j)));
            }
        }
        if a.len() < 3 {
            stopped_early = Some(format!(
                "iteration {}: fewer than 3 correspondences",
                it + 1
            ));
            break;
        }
        let Some(step) = geoff3d_core::sim3::umeyama(&a, &b, true) else {
            stopped_early = Some(format!(
                "iteration {}: degenerate correspondences (Umeyama failed)",
                it + 1
            ));
            break;
        };
        transform = step.compose(&transform);
        iterations_run = it + 1;
    }
    Some(IcpResult {
        transform,
        iterations_run,
        stopped_early,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn modes_parse_and_print() {
        for m in [AlignMode::Paper, AlignMode::None, AlignMode::Cameras] {
            assert_eq!(m.as_str().parse::<AlignMode>().unwrap(), m);
        }
        assert!("icp".parse::<AlignMode>().unwrap_err().contains("paper"));
    }

    #[test]
    fn identical_clouds_stay_put() {
        let pts: Vec<[f64; 3]> = (0..400)
            .map(|i| [(i % 20) as f64, (i / 20) as f64, ((i % 7) as f64).sin()])
            .collect();
        let r = icp_sim3(&pts, &pts, &IcpParams::default(), Sim3::identity(), 0).unwrap();
        assert!((r.transform.s - 1.0).abs() < 1e-12 && r.transform.t.norm() < 1e-12);
        assert_eq!(r.iterations_run, 8);
        assert!(icp_sim3(&pts, &[], &IcpParams::default(), Sim3::identity(), 0).is_none());
    }
}
