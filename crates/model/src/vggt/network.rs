//! A loaded VGGT: aggregator, camera head, point head and depth head, in the reference's
//! `state_dict()` order. The tracking head is not built (see the module docs).

use crate::error::{ModelError, Result};
use crate::params::{LoadReport, Params, WeightFile};
use crate::precision::Precision;
use crate::runner::build_from_file;
use crate::trace::Trace;
use crate::vggt::aggregator::Aggregator;
use crate::vggt::camera_head::CameraHead;
use crate::vggt::config::VggtConfig;
use crate::vggt::dpt::{Activation, DptHead};
use crate::vggt::pose_encoding::decode;
use candle_core::{DType, Device, Tensor};
use std::collections::BTreeMap;

/// VGGT checkpoints carry the tracking head, which is not built.
pub fn is_tracking_key(name: &str) -> bool {
    name.starts_with("track_head.")
}

/// Build `cfg`'s VGGT from an open checkpoint; the tracking head's tensors are left unused
/// without a warning.
pub fn vggt_from_file(
    cfg: &VggtConfig,
    file: &WeightFile,
    device: &Device,
    precision: Precision,
) -> Result<(Vggt, LoadReport)> {
    build_from_file(file, device, precision, is_tracking_key, |p| {
        Vggt::load(cfg, p, device)
    })
}

/// Which heads a forward pass runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Heads {
    /// The point head's `world_points` (SLRF's predictor unprojects depth instead).
    pub points: bool,
}

pub struct Vggt {
    pub cfg: VggtConfig,
    device: Device,
    aggregator: Aggregator,
    camera_head: CameraHead,
    point_head: DptHead,
    depth_head: DptHead,
}

impl Vggt {
    pub fn load(cfg: &VggtConfig, p: &mut Params, device: &Device) -> Result<Self> {
        let patch = cfg.encoder.patch_size;
        let dim_in = 2 * cfg.aggregator.dim;
        let aggregator = Aggregator::load(&mut p.pp("aggregator"), cfg, device)?;
        let camera_head = CameraHead::load(&mut p.pp("camera_head"), &cfg.camera_head, device)?;
        let point_head = DptHead::load(
            p,
            "point_head",
            dim_in,
            &cfg.dpt,
            patch,
            4,
            Activation::InverseLog,
        )?;
        let depth_head =
            DptHead::load(p, "depth_head", dim_in, &cfg.dpt, patch, 2, Activation::Exp)?;
        Ok(Self {
            cfg: cfg.clone(),
            device: device.clone(),
            aggregator,
            camera_head,
            point_head,
            depth_head,
        })
    }

    pub fn device(&self) -> &Device {
        &self.device
    }

    pub fn patch_size(&self) -> usize {
        self.cfg.encoder.patch_size
    }

    /// `imgs` (B, S, 3, H, W), RGB in [0, 1], sides multiples of the patch size → `pose_enc`
    /// (B, S, 9), `depth` (B, S, H, W, 1), `depth_conf` (B, S, H, W), `extrinsic` (B, S, 3, 4),
    /// `intrinsic` (B, S, 3, 3) and, with `heads.points`, `world_points` (B, S, H, W, 3) and
    /// `world_points_conf` (B, S, H, W). Intermediates go to `trace` under the fixture names.
    pub fn forward(
        &self,
        imgs: &Tensor,
        heads: Heads,
        trace: &mut Trace,
    ) -> Result<BTreeMap<String, Tensor>> {
        let bad = |reason: String| ModelError::Input {
            name: "imgs".into(),
            reason,
        };
        let (b, s, c, hh, ww) = imgs.dims5().map_err(|e| bad(e.to_string()))?;
        let patch = self.patch_size();
        if c != 3 || s == 0 || hh == 0 || ww == 0 || hh % patch != 0 || ww % patch != 0 {
            return Err(bad(format!(
                "shape ({b}, {s}, {c}, {hh}, {ww}): need 3 channels, at least one view and sides that are multiples of {patch}"
            )));
        }
        let imgs = imgs.to_device(&self.device)?.to_dtype(DType::F32)?;
        let depth = self.cfg.aggregator.depth;
        let mut keep = self.cfg.dpt.intermediate_layer_idx.clone();
        keep.push(depth - 1);
        let agg = self.aggregator.forward(&imgs, &keep, trace)?;
        let last = agg
            .layers
            .get(&(depth - 1))
            .ok_or_else(|| bad("no block output".into()))?;
        let pose_enc = self.camera_head.forward(last, trace)?;
        let mut out = BTreeMap::new();
        let dims = (b, s, hh, ww);
        let (depth_map, depth_conf) = self.depth_head.forward(&agg, dims, trace)?;
        out.insert("depth".to_string(), depth_map);
        out.insert("depth_conf".to_string(), depth_conf);
        if heads.points {
            let (points, points_conf) = self.point_head.forward(&agg, dims, trace)?;
            out.insert("world_points".to_string(), points);
            out.insert("world_points_conf".to_string(), points_conf);
        }
        let enc: Vec<f32> = pose_enc.flatten_all()?.to_vec1()?;
        let (mut extrinsic, mut intrinsic) = (Vec::new(), Vec::new());
        for e in enc.chunks_exact(9) {
            let cam = decode(e, hh, ww);
            extrinsic.extend(cam.extrinsic);
            intrinsic.extend(cam.intrinsic);
        }
        out.insert(
            "extrinsic".to_string(),
            Tensor::from_vec(extrinsic, (b, s, 3, 4), &self.device)?,
        );
        out.insert(
            "intrinsic".to_string(),
            Tensor::from_vec(intrinsic, (b, s, 3, 3), &self.device)?,
        );
        out.insert("pose_enc".to_string(), pose_enc);
        Ok(out)
    }
}
