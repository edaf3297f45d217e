//! The evaluation pipeline: clean the inputs, fit the camera Sim(3), align the points as the
//! mode says, sub-sample, score. Everything it could not compute is NaN with a note saying why.

use crate::align::{icp_sim3, AlignMode, IcpInit, IcpParams, IcpResult, IcpStop};
use crate::cloud_metrics::{cloud_metrics, CloudMetrics};
use crate::error::{EvalError, Result};
use crate::pose_metrics::{
    camera_sim3, gde_deg, match_cameras, pose_metrics, NamedPose, PoseMetrics,
};
use crate::report::Report;
use crate::sample::{sample_points, stream};
use crate::seam::{seam_errors, SeamEdge, SeamReport};
use geoff3d_core::{stats, Mat3, Sim3};

/// At most this many predicted and GT points are scored.
pub const MAX_EVAL_POINTS: usize = 300_000;

#[derive(Clone, Debug)]
pub struct EvalOptions {
    pub align: AlignMode,
    /// Base seed of every sub-sample (recorded in the report).
    pub seed: u64,
    pub max_points: usize,
    pub icp: IcpParams,
    pub icp_init: IcpInit,
}

impl Default for EvalOptions {
    fn default() -> Self {
        EvalOptions {
            align: AlignMode::Paper,
            seed: 0,
            max_points: MAX_EVAL_POINTS,
            icp: IcpParams::default(),
            icp_init: IcpInit::Cameras,
        }
    }
}

/// What is evaluated. Cameras are optional (point metrics only without them); seam edges come
/// from the chunk artifacts of a run.
#[derive(Clone, Debug, Default)]
pub struct EvalInput {
    pub pred_points: Vec<[f64; 3]>,
    pub gt_points: Vec<[f64; 3]>,
    pub pred_cameras: Option<Vec<NamedPose>>,
    pub gt_cameras: Option<Vec<NamedPose>>,
    pub seam_edges: Option<Vec<SeamEdge>>,
    /// Notes from loading (sources, assumptions), copied into the report.
    pub notes: Vec<String>,
}

fn finite_only(points: Vec<[f64; 3]>, which: &str, notes: &mut Vec<String>) -> Vec<[f64; 3]> {
    let n = points.len();
    let kept: Vec<[f64; 3]> = points
        .into_iter()
        .filter(|p| p.iter().all(|c| c.is_finite()))
        .collect();
    if kept.len() < n {
        notes.push(format!(
            "{which} cloud: dropped {} points with non-finite coordinates",
            n - kept.len()
        ));
    }
    kept
}

/// Everything `evaluate` computed, before flattening into `metrics.json`.
#[derive(Clone, Debug)]
pub struct Evaluation {
    pub align: AlignMode,
    pub seed: u64,
    pub n_pred_points: usize,
    pub n_gt_points: usize,
    pub n_cameras_matched: usize,
    pub cloud: CloudMetrics,
    /// The similarity applied to the predicted points.
    pub points_transform: Sim3,
    /// The point ICP (`paper` only): its schedule, iterations, convergence and stop.
    pub icp: Option<IcpResult>,
    pub camera_sim3: Option<Sim3>,
    pub poses: Option<PoseMetrics>,
    pub gde_deg: Option<(f64, f64)>,
    pub gde_after_sim3_mean_deg: Option<f64>,
    pub seams: Option<SeamReport>,
    pub notes: Vec<String>,
}

fn icp_start(init: IcpInit, cam_sim3: Option<Sim3>, notes: &mut Vec<String>) -> Sim3 {
    match (init, cam_sim3) {
        (IcpInit::Identity, _) => Sim3::identity(),
        (IcpInit::Cameras, Some(s)) => s,
        (IcpInit::Cameras, None) => {
            notes.push("no matched cameras: the ICP started from the identity".into());
            Sim3::identity()
        }
    }
}

/// A note when the ICP did not finish its schedule the way it should.
fn icp_note(r: &IcpResult) -> Option<String> {
    if let Some(why) = r.stop.early() {
        return Some(format!("ICP stopped early: {why}"));
    }
    (r.stop == IcpStop::Cap).then(|| {
        format!(
            "ICP did not converge in {} iterations (last step {:.1e} of the GT extent)",
            r.iterations_run, r.last_step
        )
    })
}

pub fn evaluate(input: EvalInput, opts: &EvalOptions) -> Result<Report> {
    Ok(Report::from_evaluation(&run(input, opts)?))
}

/// The pipeline, returning the structured result.
pub fn run(input: EvalInput, opts: &EvalOptions) -> Result<Evaluation> {
    let mut notes = input.notes;
    let pred = finite_only(input.pred_points, "predicted", &mut notes);
    let gt = finite_only(input.gt_points, "GT", &mut notes);
    if pred.is_empty() {
        return Err(EvalError::EmptyCloud {
            which: "predicted",
            path: None,
        });
    }
    if gt.is_empty() {
        return Err(EvalError::EmptyCloud {
            which: "GT",
            path: None,
        });
    }

    // Cameras: match by stem, fit the Sim(3) of the centres.
    let mut pairs = Vec::new();
    let mut cam_sim3 = None;
    match (&input.pred_cameras, &input.gt_cameras) {
        (Some(p), Some(g)) => {
            let m = match_cameras(p, g);
            if !m.pred_only.is_empty() {
                notes.push(format!(
                    "{} predicted cameras have no GT camera (e.g. {:?})",
                    m.pred_only.len(),
                    m.pred_only[0]
                ));
            }
            if !m.gt_only.is_empty() {
                notes.push(format!(
                    "{} GT cameras were not predicted (e.g. {:?})",
                    m.gt_only.len(),
                    m.gt_only[0]
                ));
            }
            if !m.ambiguous.is_empty() {
                notes.push(format!(
                    "{} cameras share a file stem with another and were left out",
                    m.ambiguous.len()
                ));
            }
            pairs = m.pairs;
            if pairs.len() < 3 {
                notes.push(format!(
                    "only {} cameras matched by name (3 needed): no pose metrics",
                    pairs.len()
                ));
                pairs.clear();
            } else {
                cam_sim3 = camera_sim3(&pairs);
                if cam_sim3.is_none() {
                    notes.push(
                        "camera centres are collinear or coincident: no camera Sim(3)".into(),
                    );
                }
            }
        }
        _ => notes.push(
            "no cameras given: pose metrics, GDE and the camera alignment are not computed".into(),
        ),
    }

    // The points' transform.
    let mut icp = None;
    let points_transform = match opts.align {
        AlignMode::None => Sim3::identity(),
        AlignMode::Cameras => cam_sim3.ok_or_else(|| {
            EvalError::Input(
                "--align cameras needs at least 3 matched, non-collinear cameras".into(),
            )
        })?,
        AlignMode::Paper => match icp_sim3(
            &pred,
            &gt,
            &opts.icp,
            icp_start(opts.icp_init, cam_sim3, &mut notes),
            opts.seed,
        ) {
            Some(r) => {
                notes.extend(icp_note(&r));
                let t = r.transform;
                icp = Some(r);
                t
            }
            None => {
                notes.push("ICP could not run: points left unaligned".into());
                Sim3::identity()
            }
        },
    };

    let pred_s: Vec<[f64; 3]> =
        sample_points(&pred, opts.max_points, opts.seed, stream::PRED_SAMPLE)
            .iter()
            .map(|p| points_transform.apply(&(*p).into()).into())
            .collect();
    let gt_s = sample_points(&gt, opts.max_points, opts.seed, stream::GT_SAMPLE);
    let (cloud, _, _) = cloud_metrics(&pred_s, &gt_s)
        .ok_or_else(|| EvalError::Input("point metrics: empty cloud after alignment".into()))?;

    // Pose metrics: with the camera Sim(3) except in mode `none`.
    let pose_align = match opts.align {
        AlignMode::None => Some(Sim3::identity()),
        _ => cam_sim3,
    };
    let poses = match pose_align {
        Some(a) if !pairs.is_empty() => Some(pose_metrics(&pairs, &a)),
        _ => None,
    };
    if pairs.len() >= 3 && pairs.len() <= 10 {
        notes.push(format!(
            "{} matched cameras: RPE at k ≥ {} has no pair",
            pairs.len(),
            pairs.len()
        ));
    }
    let gde = (!pairs.is_empty()).then(|| {
        let g = gde_deg(&pairs, &Mat3::identity());
        (
            stats::mean(&g).unwrap_or(f64::NAN),
            stats::median(&g).unwrap_or(f64::NAN),
        )
    });
    let gde_after = cam_sim3
        .filter(|_| !pairs.is_empty())
        .map(|s| stats::mean(&gde_deg(&pairs, &s.r)).unwrap_or(f64::NAN));

    let seams = input.seam_edges.as_ref().map(|e| seam_errors(e, opts.seed));
    if seams.is_none() {
        notes.push("seam_3d/seam_z need the chunk artifacts of a run: not computed".into());
    }
    Ok(Evaluation {
        align: opts.align,
        seed: opts.seed,
        n_pred_points: pred_s.len(),
        n_gt_points: gt_s.len(),
        n_cameras_matched: pairs.len(),
        cloud,
        points_transform,
        icp,
        camera_sim3: cam_sim3,
        poses,
        gde_deg: gde,
        gde_after_sim3_mean_deg: gde_after,
        seams,
        notes,
    })
}
