//! Camera positions against their priors: how far each written camera centre moved from the
//! GNSS position it started from (east, north, up in the scene frame, metres).

use geoff3d_io::cameras_json::CamerasJson;
use geoff3d_io::Scene;
use std::collections::HashMap;

/// One camera's offset from its prior.
#[derive(Clone, Debug, PartialEq)]
pub struct Residual {
    pub name: String,
    pub east: f64,
    pub north: f64,
    pub up: f64,
}

impl Residual {
    pub fn horizontal(&self) -> f64 {
        self.east.hypot(self.north)
    }
}

/// Summary statistics of the residuals.
#[derive(Clone, Debug, PartialEq)]
pub struct ResidualStats {
    pub count: usize,
    pub rmse_horizontal: f64,
    pub rmse_up: f64,
    pub mean_up: f64,
    pub median_horizontal: f64,
    pub max_horizontal: f64,
}

/// The residual of every written camera whose view has a position prior, in camera order.
pub fn residuals(cameras: &CamerasJson, scene: &Scene) -> Vec<Residual> {
    let priors: HashMap<&str, _> = scene
        .views
        .iter()
        .filter_map(|v| Some((v.name.as_str(), v.translation_prior?)))
        .collect();
    cameras
        .cameras
        .iter()
        .filter_map(|c| {
            let prior = priors.get(c.name.as_str())?;
            let t = c.pose().t;
            Some(Residual {
                name: c.name.clone(),
                east: t.x - prior.x,
                north: t.y - prior.y,
                up: t.z - prior.z,
            })
        })
        .collect()
}

pub fn stats(r: &[Residual]) -> Option<ResidualStats> {
    if r.is_empty() {
        return None;
    }
    let n = r.len() as f64;
    let rms =
        |f: &dyn Fn(&Residual) -> f64| (r.iter().map(|x| f(x).powi(2)).sum::<f64>() / n).sqrt();
    let mut h: Vec<f64> = r.iter().map(Residual::horizontal).collect();
    h.sort_by(f64::total_cmp);
    Some(ResidualStats {
        count: r.len(),
        rmse_horizontal: rms(&Residual::horizontal),
        rmse_up: rms(&|x| x.up),
        mean_up: r.iter().map(|x| x.up).sum::<f64>() / n,
        median_horizontal: h[h.len() / 2],
        max_horizontal: h[h.len() - 1],
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn statistics_of_known_offsets() {
        let r = |e: f64, n: f64, u: f64| Residual {
            name: format!("{e}"),
            east: e,
            north: n,
            up: u,
        };
        let s = stats(&[r(3.0, 4.0, 1.0), r(0.0, 0.0, -1.0), r(0.0, 1.0, 2.0)]).unwrap();
        assert_eq!(s.count, 3);
        assert!((s.rmse_horizontal - (26.0f64 / 3.0).sqrt()).abs() < 1e-12);
        assert!((s.rmse_up - 2.0f64.sqrt()).abs() < 1e-12);
        assert!((s.mean_up - 2.0 / 3.0).abs() < 1e-12);
        assert_eq!((s.median_horizontal, s.max_horizontal), (1.0, 5.0));
        assert!(stats(&[]).is_none());
    }
}
