//! Alignment for evaluation: which similarity maps the prediction into the GT frame before the
//! point metrics, and the trimmed nearest-neighbour ICP with scale that finds it for the points.
//!
//! Two ICP schedules share the sampling, the nearest neighbours and the trimming:
//! * [`IcpIterations::Fixed`] is the paper's protocol: point-to-point, a fixed number of
//!   Umeyama Sim(3) re-fits (8 in the paper);
//! * [`IcpIterations::Converge`] (the default) runs point-to-plane Gauss–Newton steps with
//!   scale until a step moves no point by more than a tolerance, or a cap. Point-to-point ICP
//!   between two surfaces slides along them only through their slopes (about 1 % of a 5° yaw
//!   per iteration on rolling terrain); the point-to-plane step solves for the slide directly.

use crate::nn::NnIndex;
use crate::sample::{sample_points, stream};
use geoff3d_core::rotation::exp_so3;
use geoff3d_core::{stats, Mat3, Sim3, Vec3};
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::{SMatrix, SVector, SymmetricEigen};
use rayon::prelude::*;
use std::num::NonZeroUsize;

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
    /// From the camera Sim(3), when there is one (the default): the closer the start, the
    /// fewer iterations; without matched cameras it starts from the identity.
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

/// Iterations of the paper's protocol.
pub const PAPER_ICP_ITERATIONS: usize = 8;

/// `--icp-iterations`: the ICP schedule.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum IcpIterations {
    /// Point-to-plane steps with scale until convergence ([`IcpParams::tolerance`]) or
    /// [`IcpParams::max_iterations`].
    #[default]
    Converge,
    /// The paper's point-to-point ICP, exactly this many iterations (unless it cannot go on).
    Fixed(usize),
}

impl IcpIterations {
    /// The paper's schedule: 8 point-to-point iterations.
    pub const PAPER: IcpIterations = IcpIterations::Fixed(PAPER_ICP_ITERATIONS);

    /// `converge` or the number of iterations, as the flag spells it.
    pub fn label(self) -> String {
        match self {
            IcpIterations::Converge => "converge".into(),
            IcpIterations::Fixed(n) => n.to_string(),
        }
    }

    /// What each iteration minimises.
    pub fn method(self) -> &'static str {
        match self {
            IcpIterations::Converge => "point-to-plane",
            IcpIterations::Fixed(_) => "point-to-point",
        }
    }
}

impl std::str::FromStr for IcpIterations {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "converge" => Ok(IcpIterations::Converge),
            "paper" => Ok(IcpIterations::PAPER),
            other => match other.parse::<usize>() {
                Ok(n) if n > 0 => Ok(IcpIterations::Fixed(n)),
                _ => Err(format!(
                    "unknown ICP schedule {other:?} (expected converge, paper or a positive \
                     number of iterations)"
                )),
            },
        }
    }
}

/// Parameters of the trimmed ICP. The default converges; [`IcpParams::paper`] is the paper's
/// protocol.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IcpParams {
    pub iterations: IcpIterations,
    /// Keep correspondences with distance ≤ this quantile of the current distances.
    pub trim_quantile: f64,
    /// Each cloud is sub-sampled to at most this many points for the fit.
    pub max_points: usize,
    /// Cap of [`IcpIterations::Converge`].
    pub max_iterations: usize,
    /// Converged when a step moves no sample point by more than this fraction of the GT
    /// sample's extent (its RMS distance from its centroid).
    pub tolerance: f64,
}

impl Default for IcpParams {
    fn default() -> Self {
        IcpParams {
            iterations: IcpIterations::Converge,
            trim_quantile: 0.7,
            max_points: 100_000,
            max_iterations: 200,
            tolerance: 1e-6,
        }
    }
}

impl IcpParams {
    /// The paper's protocol: 8 point-to-point iterations.
    pub fn paper() -> Self {
        IcpParams {
            iterations: IcpIterations::PAPER,
            ..Default::default()
        }
    }
}

/// Why the ICP stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum IcpStop {
    /// The last step met the tolerance (`Converge`).
    Converged,
    /// `Converge` reached [`IcpParams::max_iterations`] without meeting the tolerance.
    Cap,
    /// `Fixed` ran all its iterations.
    Done,
    /// Too few usable correspondences at this (1-based) iteration: fewer than 3 for a
    /// point-to-point step, 7 (with a GT normal) for a point-to-plane step.
    TooFewPairs { iteration: usize },
    /// The fit was degenerate at this (1-based) iteration.
    Degenerate { iteration: usize },
}

impl IcpStop {
    /// The reason, when the ICP had to stop before its schedule was done.
    pub fn early(self) -> Option<String> {
        match self {
            IcpStop::TooFewPairs { .. } | IcpStop::Degenerate { .. } => Some(self.to_string()),
            _ => None,
        }
    }
}

impl std::fmt::Display for IcpStop {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            IcpStop::Converged => write!(f, "converged"),
            IcpStop::Cap => write!(f, "iteration cap reached before convergence"),
            IcpStop::Done => write!(f, "fixed number of iterations done"),
            IcpStop::TooFewPairs { iteration } => {
                write!(f, "iteration {iteration}: too few correspondences")
            }
            IcpStop::Degenerate { iteration } => write!(
                f,
                "iteration {iteration}: degenerate correspondences (the fit failed)"
            ),
        }
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct IcpResult {
    /// Maps the prediction onto the GT.
    pub transform: Sim3,
    /// The schedule that ran.
    pub schedule: IcpIterations,
    /// Iterations the schedule allowed: its fixed count, or the cap of `Converge`.
    pub max_iterations: usize,
    pub iterations_run: usize,
    /// Whether the last step met the tolerance (in `Fixed` too: then it says whether the fixed
    /// schedule was long enough).
    pub converged: bool,
    pub stop: IcpStop,
    /// Largest displacement of a sample point by the last step, over the GT extent.
    pub last_step: f64,
}

fn to_vec3(p: &[f64; 3]) -> Vec3 {
    Vec3::new(p[0], p[1], p[2])
}

/// RMS distance of the points from their centroid.
fn rms_radius(points: &[Vec3]) -> f64 {
    let n = points.len() as f64;
    let c = points.iter().sum::<Vec3>() / n;
    (points.iter().map(|p| (p - c).norm_squared()).sum::<f64>() / n).sqrt()
}

/// Largest displacement of a point by `step`.
fn max_displacement(step: &Sim3, points: &[[f64; 3]]) -> f64 {
    points
        .iter()
        .map(|p| {
            let p = to_vec3(p);
            (step.apply(&p) - p).norm()
        })
        .fold(0.0, f64::max)
}

/// The samples and the GT index both schedules work on.
struct IcpSetup {
    src: Vec<Vec3>,
    gt: Vec<Vec3>,
    index: NnIndex,
    /// RMS distance of the GT sample from its centroid: the scale of the tolerance (the GT
    /// does not move, so it is the same at every iteration).
    extent: f64,
    /// The trim quantile, clamped to [0.05, 1].
    q: f64,
}

impl IcpSetup {
    fn new(pred: &[[f64; 3]], gt: &[[f64; 3]], params: &IcpParams, seed: u64) -> Option<Self> {
        let src: Vec<Vec3> = sample_points(pred, params.max_points, seed, stream::ICP_PRED)
            .iter()
            .map(to_vec3)
            .collect();
        let gt_sample = sample_points(gt, params.max_points, seed, stream::ICP_GT);
        let index = NnIndex::new(&gt_sample)?;
        if src.is_empty() {
            return None;
        }
        let gt: Vec<Vec3> = gt_sample.iter().map(to_vec3).collect();
        Some(IcpSetup {
            extent: rms_radius(&gt).max(f64::MIN_POSITIVE),
            src,
            gt,
            index,
            q: params.trim_quantile.clamp(0.05, 1.0),
        })
    }

    fn moved(&self, t: &Sim3) -> Vec<[f64; 3]> {
        self.src.iter().map(|p| t.apply(p).into()).collect()
    }
}

/// Trimmed ICP with scale from `initial`: each iteration matches the current prediction
/// sample to its nearest GT sample point, keeps the pairs at or below the trim quantile of the
/// distances and fits a step on them: an Umeyama Sim(3) (`Fixed`, the paper's protocol) or a
/// point-to-plane Gauss–Newton Sim(3) (`Converge`, see [`converge_point_to_plane`]). `None`
/// when a cloud is empty or not finite.
pub fn icp_sim3(
    pred: &[[f64; 3]],
    gt: &[[f64; 3]],
    params: &IcpParams,
    initial: Sim3,
    seed: u64,
) -> Option<IcpResult> {
    let setup = IcpSetup::new(pred, gt, params, seed)?;
    Some(match params.iterations {
        IcpIterations::Fixed(n) => fixed_point_to_point(&setup, n, params.tolerance, initial),
        IcpIterations::Converge => converge_point_to_plane(&setup, params, initial),
    })
}

/// The paper's ICP: `n` Umeyama re-fits, each composed onto the transform.
fn fixed_point_to_point(setup: &IcpSetup, n: usize, tolerance: f64, initial: Sim3) -> IcpResult {
    let mut result = IcpResult {
        transform: initial,
        schedule: IcpIterations::Fixed(n),
        max_iterations: n,
        iterations_run: 0,
        converged: false,
        stop: IcpStop::Done,
        last_step: f64::NAN,
    };
    for it in 0..n {
        let moved = setup.moved(&result.transform);
        let nn = setup.index.nearest_all(&moved);
        let step = match point_to_point_step(&moved, &nn, &setup.index, setup.q) {
            Ok(s) => s,
            Err(failure) => {
                result.stop = failure.at(it + 1);
                break;
            }
        };
        result.last_step = max_displacement(&step, &moved) / setup.extent;
        result.converged = result.last_step <= tolerance;
        result.transform = step.compose(&result.transform);
        result.iterations_run = it + 1;
    }
    result
}

/// The pose the point-to-plane ICP has accepted: its transform, its moved sample, its cost
/// and the Gauss–Newton step fitted there.
struct Accepted {
    transform: Sim3,
    moved: Vec<[f64; 3]>,
    fit: PlaneFit,
}

/// Point-to-plane ICP with scale and a backtracking line search. An iteration matches the
/// sample at a trial pose; the pose is accepted when its trimmed point-to-plane RMS residual
/// is below that of the last accepted pose, and the next trial is the Gauss–Newton step from
/// there, at twice the fraction of the step just taken (at most the full step); otherwise the
/// step from the accepted pose is halved. It has converged when the step to try moves no
/// sample point by more than `tolerance` × the GT extent; the result is the last accepted
/// pose. The line search is what makes it stop: with nearest-neighbour correspondences a full
/// step can hop between two sets of matches for ever (seen on terrain: a 50 µm two-cycle)
/// while each hop lowers nothing.
fn converge_point_to_plane(setup: &IcpSetup, params: &IcpParams, initial: Sim3) -> IcpResult {
    let normals = gt_normals(&setup.gt);
    let mut result = IcpResult {
        transform: initial,
        schedule: IcpIterations::Converge,
        max_iterations: params.max_iterations,
        iterations_run: 0,
        converged: false,
        stop: IcpStop::Cap,
        last_step: f64::NAN,
    };
    let mut accepted: Option<Accepted> = None;
    let (mut trial, mut alpha) = (initial, 1.0_f64);
    for it in 1..=params.max_iterations {
        result.iterations_run = it;
        let moved = setup.moved(&trial);
        let nn = setup.index.nearest_all(&moved);
        match plane_fit(&moved, &nn, &setup.gt, &normals, setup.q) {
            Err(failure) if accepted.is_none() => {
                result.stop = failure.at(it);
                break;
            }
            Ok(fit) if accepted.as_ref().is_none_or(|b| fit.rms < b.fit.rms) => {
                accepted = Some(Accepted {
                    transform: trial,
                    moved,
                    fit,
                });
                // A step that had to be shortened is likely to be again: grow it back
                // gradually rather than retrying the full step every time.
                alpha = (2.0 * alpha).min(1.0);
            }
            // No better than the accepted pose (or no fit there): try half the step.
            _ => alpha *= 0.5,
        }
        let Some(acc) = &accepted else { break };
        result.transform = acc.transform;
        let step = acc.fit.step(alpha);
        result.last_step = max_displacement(&step, &acc.moved) / setup.extent;
        if result.last_step <= params.tolerance {
            result.converged = true;
            result.stop = IcpStop::Converged;
            break;
        }
        trial = step.compose(&acc.transform);
    }
    result
}

/// Why one step could not be fitted (the iteration is filled in by the caller).
enum StepFailure {
    TooFewPairs,
    Degenerate,
}

impl StepFailure {
    fn at(self, iteration: usize) -> IcpStop {
        match self {
            StepFailure::TooFewPairs => IcpStop::TooFewPairs { iteration },
            StepFailure::Degenerate => IcpStop::Degenerate { iteration },
        }
    }
}

/// The distance at the trim quantile; `None` when there is no finite distance.
fn trim_cut(nn: &[(usize, f64)], q: f64) -> Option<f64> {
    let d: Vec<f64> = nn.iter().map(|(_, d)| *d).collect();
    stats::quantile(&d, q)
}

/// The paper's step: an Umeyama Sim(3) of the kept pairs (moved point → its nearest GT point).
fn point_to_point_step(
    moved: &[[f64; 3]],
    nn: &[(usize, f64)],
    index: &NnIndex,
    q: f64,
) -> Result<Sim3, StepFailure> {
    let cut = trim_cut(nn, q).ok_or(StepFailure::TooFewPairs)?;
    let (mut a, mut b) = (Vec::new(), Vec::new());
    for (m, (j, dist)) in moved.iter().zip(nn) {
        if *dist <= cut {
            a.push(to_vec3(m));
            b.push(to_vec3(&index.point(*j)));
        }
    }
    if a.len() < 3 {
        return Err(StepFailure::TooFewPairs);
    }
    geoff3d_core::sim3::umeyama(&a, &b, true).ok_or(StepFailure::Degenerate)
}

/// Neighbours that define a GT point's tangent plane.
const NORMAL_NEIGHBOURS: usize = 10;

/// Unit normal of every GT point (the eigenvector of the smallest eigenvalue of its
/// neighbourhood's covariance), `None` where the neighbourhood spans no plane (duplicates, a
/// line). Each point is independent, so the parallel map gives the same bytes whatever the
/// thread count.
fn gt_normals(points: &[Vec3]) -> Vec<Option<Vec3>> {
    let coords: Vec<[f64; 3]> = points.iter().map(|p| [p.x, p.y, p.z]).collect();
    let k = NonZeroUsize::new(NORMAL_NEIGHBOURS.min(coords.len())).unwrap_or(NonZeroUsize::MIN);
    let Ok(tree) = ImmutableKdTree::<f64, 3>::new_from_slice(&coords) else {
        return vec![None; points.len()];
    };
    coords
        .par_iter()
        .map(|p| {
            let near = tree
                .query(p)
                .nearest_n::<SquaredEuclidean<f64>>(k)
                .execute();
            let nb: Vec<Vec3> = near.iter().map(|n| points[n.item as usize]).collect();
            plane_normal(&nb)
        })
        .collect()
}

/// Normal of the best-fit plane of `pts`, if they span one.
fn plane_normal(pts: &[Vec3]) -> Option<Vec3> {
    if pts.len() < 3 {
        return None;
    }
    let c = pts.iter().sum::<Vec3>() / pts.len() as f64;
    let cov = pts
        .iter()
        .fold(Mat3::zeros(), |acc, p| acc + (p - c) * (p - c).transpose());
    let eig = SymmetricEigen::new(cov);
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
    let (mid, big) = (eig.eigenvalues[order[1]], eig.eigenvalues[order[2]]);
    // A plane needs two spread directions; collinear or coincident points have no normal.
    let spans_a_plane = big > 0.0 && mid > 1e-9 * big;
    if !spans_a_plane {
        return None;
    }
    Some(eig.eigenvectors.column(order[0]).into_owned())
}

type Mat7 = SMatrix<f64, 7, 7>;
type Vec7 = SVector<f64, 7>;

/// The point-to-plane fit at one pose: the cost there and the Gauss–Newton step from there.
struct PlaneFit {
    /// RMS of the point-to-plane residuals of the kept pairs (m).
    rms: f64,
    /// Centroid and RMS radius of the kept moved points: the frame of `theta`.
    c: Vec3,
    l: f64,
    /// (ω, τ, σ): rotation vector, translation / L, log-scale.
    theta: Vec7,
}

impl PlaneFit {
    /// The fraction `alpha` of the step: m ↦ c + L·(e^{ασ}·exp(αω)·(m − c)/L + ατ).
    fn step(&self, alpha: f64) -> Sim3 {
        let th = self.theta * alpha;
        let (s, r) = (th[6].exp(), exp_so3(&Vec3::new(th[0], th[1], th[2])));
        let tau = Vec3::new(th[3], th[4], th[5]);
        Sim3::new(s, r, self.c - s * (r * self.c) + self.l * tau)
    }
}

/// The trimmed point-to-plane objective with scale, Σ ((s·R·m + t − g)·n_g)² over the kept
/// pairs (m moved, g its nearest GT point, n_g the GT normal there), linearised about the
/// centroid c of the kept moved points in coordinates x = (m − c)/L (L their RMS radius), so
/// the seven unknowns are commensurate: residual ≈ r + ω·(x × n) + τ·n + σ·(n·x).
fn plane_fit(
    moved: &[[f64; 3]],
    nn: &[(usize, f64)],
    gt: &[Vec3],
    normals: &[Option<Vec3>],
    q: f64,
) -> Result<PlaneFit, StepFailure> {
    let cut = trim_cut(nn, q).ok_or(StepFailure::TooFewPairs)?;
    let pairs: Vec<(Vec3, Vec3, Vec3)> = moved
        .iter()
        .zip(nn)
        .filter(|(_, (_, d))| *d <= cut)
        .filter_map(|(m, (j, _))| normals[*j].map(|n| (to_vec3(m), gt[*j], n)))
        .collect();
    if pairs.len() < 7 {
        return Err(StepFailure::TooFewPairs);
    }
    let kept: Vec<Vec3> = pairs.iter().map(|p| p.0).collect();
    let c = kept.iter().sum::<Vec3>() / kept.len() as f64;
    let l = rms_radius(&kept);
    if l.is_nan() || l <= 0.0 {
        return Err(StepFailure::Degenerate);
    }
    let (mut h, mut g, mut sq) = (Mat7::zeros(), Vec7::zeros(), 0.0);
    for (m, p, n) in &pairs {
        let x = (m - c) / l;
        let r = n.dot(&(m - p)) / l;
        let xn = x.cross(n);
        let j = Vec7::from_column_slice(&[xn.x, xn.y, xn.z, n.x, n.y, n.z, n.dot(&x)]);
        h += j * j.transpose();
        g += j * r;
        sq += r * r;
    }
    let theta = solve_observable(&h, &(-g)).ok_or(StepFailure::Degenerate)?;
    let fit = PlaneFit {
        rms: l * (sq / pairs.len() as f64).sqrt(),
        c,
        l,
        theta,
    };
    fit.step(1.0)
        .is_finite()
        .then_some(fit)
        .ok_or(StepFailure::Degenerate)
}

/// Minimum-norm solution of H·θ = b over the directions the data determine: eigen-directions
/// of H whose eigenvalue is below 1e-10 of the largest (a flat patch leaves the slide along it
/// and the scale undetermined) get no update instead of an arbitrary one.
fn solve_observable(h: &Mat7, b: &Vec7) -> Option<Vec7> {
    let eig = SymmetricEigen::new(*h);
    let top = eig.eigenvalues.max();
    if !top.is_finite() || top <= 0.0 {
        return None;
    }
    let mut theta = Vec7::zeros();
    for (i, &lambda) in eig.eigenvalues.iter().enumerate() {
        if lambda > 1e-10 * top {
            let v = eig.eigenvectors.column(i);
            theta += v * (v.dot(b) / lambda);
        }
    }
    theta.iter().all(|x| x.is_finite()).then_some(theta)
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
    fn schedules_parse_and_print() {
        for s in [
            IcpIterations::Converge,
            IcpIterations::Fixed(8),
            IcpIterations::Fixed(30),
        ] {
            assert_eq!(s.label().parse::<IcpIterations>().unwrap(), s);
        }
        assert_eq!(
            "paper".parse::<IcpIterations>().unwrap(),
            IcpIterations::Fixed(8)
        );
        for bad in ["0", "-3", "many", ""] {
            assert!(bad
                .parse::<IcpIterations>()
                .unwrap_err()
                .contains("converge"));
        }
    }

    fn bumpy(n: usize) -> Vec<[f64; 3]> {
        (0..n * n)
            .map(|i| {
                let (x, y) = ((i % n) as f64, (i / n) as f64);
                [x, y, (x / 3.0).sin() + (y / 4.0).cos()]
            })
            .collect()
    }

    #[test]
    fn identical_clouds_stay_put() {
        let pts = bumpy(20);
        for params in [IcpParams::paper(), IcpParams::default()] {
            let r = icp_sim3(&pts, &pts, &params, Sim3::identity(), 0).unwrap();
            assert!((r.transform.s - 1.0).abs() < 1e-12 && r.transform.t.norm() < 1e-12);
            assert!(r.converged);
            assert!(icp_sim3(&pts, &[], &params, Sim3::identity(), 0).is_none());
        }
        let r = icp_sim3(&pts, &pts, &IcpParams::paper(), Sim3::identity(), 0).unwrap();
        assert_eq!((r.iterations_run, r.stop), (8, IcpStop::Done));
        let r = icp_sim3(&pts, &pts, &IcpParams::default(), Sim3::identity(), 0).unwrap();
        assert_eq!((r.iterations_run, r.stop), (1, IcpStop::Converged));
    }

    #[test]
    fn a_flat_plane_leaves_the_slide_alone_instead_of_failing() {
        // On a plane only the offset along the normal, and two tilts, are determined.
        let flat: Vec<[f64; 3]> = bumpy(20).iter().map(|p| [p[0], p[1], 0.0]).collect();
        let lifted: Vec<[f64; 3]> = flat.iter().map(|p| [p[0], p[1], 0.5]).collect();
        let r = icp_sim3(&lifted, &flat, &IcpParams::default(), Sim3::identity(), 0).unwrap();
        assert_eq!(r.stop, IcpStop::Converged);
        assert!((r.transform.t - Vec3::new(0.0, 0.0, -0.5)).norm() < 1e-9);
        assert!((r.transform.s - 1.0).abs() < 1e-9);
    }

    #[test]
    fn plane_normals() {
        let n = plane_normal(&[
            Vec3::new(0.0, 0.0, 1.0),
            Vec3::new(1.0, 0.0, 1.0),
            Vec3::new(0.0, 1.0, 1.0),
            Vec3::new(1.0, 1.0, 1.0),
        ])
        .unwrap();
        assert!((n.z.abs() - 1.0).abs() < 1e-12);
        let line: Vec<Vec3> = (0..5).map(|i| Vec3::new(i as f64, 0.0, 0.0)).collect();
        assert!(plane_normal(&line).is_none());
        assert!(plane_normal(&[Vec3::zeros(); 4]).is_none());
    }
}
