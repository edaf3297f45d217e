//! `metrics.json` and the printed table: the flat keys of SPEC-EVAL.md, numbers only (NaN
//! written as null), plus `align_mode` (a string), `icp` (an object, or null without a point
//! ICP), `seeds` (an object) and `notes`.

use crate::align::IcpResult;
use crate::evaluate::Evaluation;
use crate::sample::stream;
use geoff3d_core::rotation::rotation_angle_between;
use geoff3d_core::Mat3;
use serde_json::{json, Map, Value};
use std::fmt::Write as _;

/// The point ICP as `metrics.json` records it: the object `"icp"`.
#[derive(Clone, Debug, PartialEq)]
pub struct IcpReport {
    /// `converge`, or the fixed number of iterations (the paper: 8).
    pub schedule: String,
    /// `point-to-plane` (converge) or `point-to-point` (fixed, the paper's).
    pub method: String,
    pub iterations: usize,
    pub max_iterations: usize,
    /// Whether the last step met the tolerance.
    pub converged: bool,
    /// Why it stopped.
    pub stop: String,
}

impl IcpReport {
    fn of(r: &IcpResult) -> IcpReport {
        IcpReport {
            schedule: r.schedule.label(),
            method: r.schedule.method().to_string(),
            iterations: r.iterations_run,
            max_iterations: r.max_iterations,
            converged: r.converged,
            stop: r.stop.to_string(),
        }
    }

    fn to_json(&self) -> Value {
        json!({
            "schedule": self.schedule,
            "method": self.method,
            "iterations": self.iterations,
            "max_iterations": self.max_iterations,
            "converged": self.converged,
            "stop": self.stop,
        })
    }
}

/// The flat metrics, in display order.
#[derive(Clone, Debug)]
pub struct Report {
    pub values: Vec<(String, f64)>,
    pub align_mode: String,
    /// The point ICP, when one ran (`--align paper`).
    pub icp: Option<IcpReport>,
    pub seeds: Vec<(String, u64)>,
    pub notes: Vec<String>,
}

/// `1.0` → `"1"`, `0.5` → `"0.5"`: the threshold spelling of the keys.
fn tau_key(tau: f64) -> String {
    format!("{tau}")
}

impl Report {
    pub fn from_evaluation(e: &Evaluation) -> Report {
        let mut v: Vec<(String, f64)> = Vec::new();
        let mut put = |k: &str, x: f64| v.push((k.to_string(), x));
        let c = &e.cloud;
        for (name, s) in [("accuracy", &c.accuracy), ("completeness", &c.completeness)] {
            put(&format!("{name}_mean"), s.mean);
            put(&format!("{name}_median"), s.median);
            put(&format!("{name}_rmse"), s.rmse);
            put(&format!("{name}_p90"), s.p90);
        }
        put("chamfer_l1", c.chamfer_l1);
        for f in &c.fscores {
            put(&format!("precision_{}", tau_key(f.tau)), f.precision);
            put(&format!("recall_{}", tau_key(f.tau)), f.recall);
            put(&format!("fscore_{}", tau_key(f.tau)), f.fscore);
        }
        let nan = f64::NAN;
        let p = e.poses.as_ref();
        put("ate_rmse", p.map_or(nan, |p| p.ate_rmse));
        put("ate_mean", p.map_or(nan, |p| p.ate_mean));
        put("ate_median", p.map_or(nan, |p| p.ate_median));
        put("ate_max", p.map_or(nan, |p| p.ate_max));
        put("rot_err_mean_deg", p.map_or(nan, |p| p.rot_err_mean_deg));
        put(
            "rot_err_median_deg",
            p.map_or(nan, |p| p.rot_err_median_deg),
        );
        for k in crate::pose_metrics::RPE_STEPS {
            let r = p.and_then(|p| p.rpe.iter().find(|r| r.k == k));
            put(&format!("rpe_trans_{k}"), r.map_or(nan, |r| r.trans));
            put(&format!("rpe_rot_deg_{k}"), r.map_or(nan, |r| r.rot_deg));
        }
        put("gde_mean_deg", e.gde_deg.map_or(nan, |g| g.0));
        put("gde_median_deg", e.gde_deg.map_or(nan, |g| g.1));
        put(
            "gde_after_sim3_mean_deg",
            e.gde_after_sim3_mean_deg.unwrap_or(nan),
        );
        put("seam_3d", e.seams.as_ref().map_or(nan, |s| s.seam_3d));
        put("seam_z", e.seams.as_ref().map_or(nan, |s| s.seam_z));
        put("n_pred_points", e.n_pred_points as f64);
        put("n_gt_points", e.n_gt_points as f64);
        put("n_cameras_matched", e.n_cameras_matched as f64);
        let t = &e.points_transform;
        put("align_scale", t.s);
        put(
            "align_rotation_deg",
            rotation_angle_between(&Mat3::identity(), &t.r).to_degrees(),
        );
        put("align_translation_m", t.t.norm());
        let icp = e.icp.as_ref();
        put(
            "icp_iterations",
            icp.map_or(nan, |r| r.iterations_run as f64),
        );
        put("camera_sim3_scale", e.camera_sim3.map_or(nan, |s| s.s));
        let seeds = vec![
            ("base".to_string(), e.seed),
            ("pred_sample_stream".to_string(), stream::PRED_SAMPLE),
            ("gt_sample_stream".to_string(), stream::GT_SAMPLE),
            ("icp_pred_stream".to_string(), stream::ICP_PRED),
            ("icp_gt_stream".to_string(), stream::ICP_GT),
        ];
        Report {
            values: v,
            align_mode: e.align.as_str().to_string(),
            icp: icp.map(IcpReport::of),
            seeds,
            notes: e.notes.clone(),
        }
    }

    pub fn get(&self, key: &str) -> Option<f64> {
        self.values.iter().find(|(k, _)| k == key).map(|(_, v)| *v)
    }

    pub fn to_json(&self) -> Value {
        let mut m = Map::new();
        for (k, x) in &self.values {
            m.insert(
                k.clone(),
                serde_json::Number::from_f64(*x).map_or(Value::Null, Value::Number),
            );
        }
        m.insert("align_mode".into(), json!(self.align_mode));
        let icp = self.icp.as_ref().map_or(Value::Null, IcpReport::to_json);
        m.insert("icp".into(), icp);
        let seeds: Map<String, Value> = self
            .seeds
            .iter()
            .map(|(k, s)| (k.clone(), json!(s)))
            .collect();
        m.insert("seeds".into(), Value::Object(seeds));
        m.insert("notes".into(), json!(self.notes));
        Value::Object(m)
    }

    /// A human-readable table, one metric a line, then the notes.
    pub fn table(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(s, "{:<26} {:>14}", "metric", "value");
        let _ = writeln!(s, "{:<26} {:>14}", "align_mode", self.align_mode);
        if let Some(icp) = &self.icp {
            let _ = writeln!(s, "{:<26} {:>14}", "icp_schedule", icp.schedule);
            let done = if icp.converged { "yes" } else { "no" };
            let _ = writeln!(s, "{:<26} {:>14}", "icp_converged", done);
        }
        for (k, x) in &self.values {
            let shown = if x.is_nan() {
                "—".to_string()
            } else if k.starts_with("n_") || k == "icp_iterations" {
                format!("{}", *x as u64)
            } else {
                format!("{x:.6}")
            };
            let _ = writeln!(s, "{k:<26} {shown:>14}");
        }
        for n in &self.notes {
            let _ = writeln!(s, "note: {n}");
        }
        s
    }
}
