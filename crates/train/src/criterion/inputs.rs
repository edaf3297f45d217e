//! What the criterion compares: the ground truth of a batch and the network's predictions, as
//! tensors stacked (B samples, N views, …), named as in the authors' batch dictionaries
//! (SPEC-TRAIN §1, §4) so that fixtures and training share one vocabulary.

use super::{ops, quaternion};
use crate::error::{Result, TrainError};
use candle_core::{DType, Tensor, D};
use std::collections::HashMap;

/// Per-view ground truth of a batch.
#[derive(Debug, Clone)]
pub struct GroundTruth {
    /// World points (augmented dataset frame), (B, N, H, W, 3).
    pub pts3d: Tensor,
    /// Camera-frame points, (B, N, H, W, 3).
    pub pts3d_cam: Tensor,
    /// Unit rays of every pixel, (B, N, H, W, 3).
    pub ray_directions: Tensor,
    /// Camera-to-world poses, (B, N, 4, 4).
    pub camera_pose: Tensor,
    /// Camera-to-world rotations as quaternions x y z w (sign as given), (B, N, 4).
    pub quats: Tensor,
    /// Camera centres, (B, N, 3).
    pub trans: Tensor,
    /// Pixels the losses use (valid and not ambiguous) as 0/1 in f32, (B, N, H, W).
    pub mask: Tensor,
    /// The same mask on the host, in (b, n, y, x) order.
    pub mask_host: Vec<bool>,
    /// Per sample: synthetic data (selects the normal and gradient losses and exempts the
    /// sample from the top-5 % exclusion).
    pub is_synthetic: Vec<bool>,
}

/// The predictions in the loss's vocabulary (the wrapper's per-view dictionary).
#[derive(Debug, Clone)]
pub struct Predictions {
    /// World points, (B, N, H, W, 3).
    pub pts3d: Tensor,
    /// Camera-frame points, (B, N, H, W, 3).
    pub pts3d_cam: Tensor,
    /// Unit rays, (B, N, H, W, 3).
    pub ray_directions: Tensor,
    /// Camera centres, (B, N, 3).
    pub cam_trans: Tensor,
    /// Camera-to-world rotations, x y z w, (B, N, 4).
    pub cam_quats: Tensor,
}

/// The network's raw outputs that the criterion needs (GeoFF3D `forward`).
#[derive(Debug, Clone)]
pub struct NetworkOutputs {
    /// `points`, (B, N, H, W, 3).
    pub points: Tensor,
    /// `local_points`, (B, N, H, W, 3).
    pub local_points: Tensor,
    /// `camera_poses` (camera-to-world), (B, N, 4, 4).
    pub camera_poses: Tensor,
}

impl NetworkOutputs {
    /// The wrapper's conversion (§4): rays are the normalised local points (not the network's
    /// ray head), quaternions come from the rotation blocks, translations from the last column.
    pub fn to_predictions(&self) -> Result<Predictions> {
        let depth = ops::norm_last(&self.local_points)?.maximum(1e-8)?;
        let rotation = self
            .camera_poses
            .narrow(D::Minus2, 0, 3)?
            .narrow(D::Minus1, 0, 3)?;
        let cam_trans = self
            .camera_poses
            .narrow(D::Minus2, 0, 3)?
            .narrow(D::Minus1, 3, 1)?
            .squeeze(D::Minus1)?;
        Ok(Predictions {
            pts3d: self.points.clone(),
            pts3d_cam: self.local_points.clone(),
            ray_directions: self.local_points.broadcast_div(&depth)?,
            cam_trans,
            cam_quats: quaternion::from_rotation(&rotation.contiguous()?)?,
        })
    }
}

/// Batch dimensions (B, N, H, W).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BatchShape {
    pub samples: usize,
    pub views: usize,
    pub height: usize,
    pub width: usize,
}

impl GroundTruth {
    pub fn shape(&self) -> BatchShape {
        let d = self.mask.dims();
        BatchShape {
            samples: d[0],
            views: d[1],
            height: d[2],
            width: d[3],
        }
    }

    /// The samples with at least one usable pixel in view `v` (those whose poses count).
    pub fn samples_with_pixels(&self, v: usize) -> Vec<usize> {
        (0..self.shape().samples)
            .filter(|&b| self.pixel_mask(b, v).iter().any(|&m| m))
            .collect()
    }

    /// The host mask of sample `b`, view `v`, (H·W) in row order.
    pub fn pixel_mask(&self, b: usize, v: usize) -> &[bool] {
        let s = self.shape();
        let px = s.height * s.width;
        let start = (b * s.views + v) * px;
        &self.mask_host[start..start + px]
    }

    /// Reads `gt.*` tensors (names of the authors' batch dictionary) from a named map.
    pub fn from_named(tensors: &HashMap<String, Tensor>) -> Result<Self> {
        let get = |name: &str| -> Result<Tensor> {
            let key = format!("gt.{name}");
            tensors
                .get(&key)
                .cloned()
                .ok_or(TrainError::MissingTensor(key))
        };
        let valid = get("valid_mask")?;
        let dims = valid.dims().to_vec();
        if dims.len() != 4 {
            return Err(shape_error("gt.valid_mask", &dims, "(B, N, H, W)"));
        }
        let (b, n, h, w) = (dims[0], dims[1], dims[2], dims[3]);
        let mut mask = valid.to_dtype(DType::U8)?;
        if let Some(unambiguous) = tensors.get("gt.non_ambiguous_mask") {
            // Ambiguous pixels count as invalid (ambiguous_loss_value 0, SPEC-TRAIN §5.1).
            check_shape("gt.non_ambiguous_mask", unambiguous, &[b, n, h, w])?;
            mask = mask.minimum(&unambiguous.to_dtype(DType::U8)?)?;
        }
        let mask_host: Vec<bool> = mask
            .flatten_all()?
            .to_vec1::<u8>()?
            .into_iter()
            .map(|m| m != 0)
            .collect();
        let synthetic = get("is_synthetic")?;
        check_shape("gt.is_synthetic", &synthetic, &[b, n])?;
        let flags: Vec<Vec<u8>> = synthetic.to_dtype(DType::U8)?.to_vec2()?;
        let mut is_synthetic = Vec::with_capacity(b);
        for (sample, row) in flags.iter().enumerate() {
            if row.iter().any(|&f| (f != 0) != (row[0] != 0)) {
                return Err(TrainError::Inconsistent(format!(
                    "gt.is_synthetic differs between the views of sample {sample}"
                )));
            }
            is_synthetic.push(row[0] != 0);
        }
        let float = |name: &str, tail: &[usize]| -> Result<Tensor> {
            let t = get(name)?;
            let mut want = vec![b, n];
            want.extend_from_slice(tail);
            check_shape(&format!("gt.{name}"), &t, &want)?;
            Ok(t.to_dtype(DType::F32)?)
        };
        Ok(Self {
            pts3d: float("pts3d", &[h, w, 3])?,
            pts3d_cam: float("pts3d_cam", &[h, w, 3])?,
            ray_directions: float("ray_directions_cam", &[h, w, 3])?,
            camera_pose: float("camera_pose", &[4, 4])?,
            quats: float("camera_pose_quats", &[4])?,
            trans: float("camera_pose_trans", &[3])?,
            mask: mask.to_dtype(DType::F32)?,
            mask_host,
            is_synthetic,
        })
    }
}

/// The names of the prediction tensors (`pred.<name>`) and their per-view shape tails.
pub const PREDICTION_NAMES: [&str; 5] = [
    "pts3d",
    "pts3d_cam",
    "ray_directions",
    "cam_trans",
    "cam_quats",
];

/// The names of the network outputs (`model.<name>`) the criterion reads.
pub const NETWORK_OUTPUT_NAMES: [&str; 3] = ["points", "local_points", "camera_poses"];

fn per_view_tail(name: &str, shape: BatchShape) -> Vec<usize> {
    match name {
        "cam_trans" => vec![3],
        "cam_quats" => vec![4],
        "camera_poses" => vec![4, 4],
        _ => vec![shape.height, shape.width, 3],
    }
}

/// Reads `<prefix>.<name>` for each name, checked against the batch shape.
pub fn named_group<const K: usize>(
    tensors: &HashMap<String, Tensor>,
    prefix: &str,
    names: &[&str; K],
    shape: BatchShape,
) -> Result<[Tensor; K]> {
    let group: Vec<Tensor> = names
        .iter()
        .map(|name| {
            let key = format!("{prefix}.{name}");
            let t = tensors
                .get(&key)
                .ok_or_else(|| TrainError::MissingTensor(key.clone()))?;
            let mut want = vec![shape.samples, shape.views];
            want.extend(per_view_tail(name, shape));
            check_shape(&key, t, &want)?;
            Ok(t.to_dtype(DType::F32)?)
        })
        .collect::<Result<_>>()?;
    Ok(group.try_into().expect("one tensor per name"))
}

impl Predictions {
    /// Builds predictions from tensors in [`PREDICTION_NAMES`] order.
    pub fn from_ordered(
        [pts3d, pts3d_cam, ray_directions, cam_trans, cam_quats]: [Tensor; 5],
    ) -> Self {
        Self {
            pts3d,
            pts3d_cam,
            ray_directions,
            cam_trans,
            cam_quats,
        }
    }
}

impl NetworkOutputs {
    /// Builds outputs from tensors in [`NETWORK_OUTPUT_NAMES`] order.
    pub fn from_ordered([points, local_points, camera_poses]: [Tensor; 3]) -> Self {
        Self {
            points,
            local_points,
            camera_poses,
        }
    }
}

fn check_shape(name: &str, t: &Tensor, want: &[usize]) -> Result<()> {
    if t.dims() != want {
        return Err(shape_error(name, t.dims(), &format!("{want:?}")));
    }
    Ok(())
}

fn shape_error(name: &str, got: &[usize], expected: &str) -> TrainError {
    TrainError::Shape {
        name: name.to_string(),
        got: got.to_vec(),
        expected: expected.to_string(),
    }
}
