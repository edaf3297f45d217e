//! Host-side prior preparation, exactly as the reference networks do it: ray maps from pixel
//! intrinsics, Pi3X depth/pose normalisation (relative to view 0, depth-mean or pose-distance
//! scale, single-posed-view rule) and GeoFF3D world-translation normalisation (c_T, s_T).

use nalgebra::{Matrix3, Matrix4, Vector3};

/// Ray map (2, H, W) of one view: (K⁻¹·[u + 0.5, v + 0.5, 1])[:2], pixel centres at +0.5, not
/// normalised to unit length. Returns `None` when K is not invertible.
pub fn ray_map(k: &Matrix3<f64>, height: usize, width: usize) -> Option<Vec<f32>> {
    let kinv = k.try_inverse()?;
    let mut out = vec![0f32; 2 * height * width];
    let (xs, ys) = out.split_at_mut(height * width);
    for v in 0..height {
        for u in 0..width {
            let r = kinv * Vector3::new(u as f64 + 0.5, v as f64 + 0.5, 1.0);
            xs[v * width + u] = r.x as f32;
            ys[v * width + u] = r.y as f32;
        }
    }
    Some(out)
}

/// Mean of the positive values (the Pi3X depth factor, over all views of a batch element,
/// masked or not); `None` when there are none.
pub fn mean_positive(values: &[f32]) -> Option<f64> {
    let (sum, n) = values
        .iter()
        .filter(|&&d| d > 0.0)
        .fold((0f64, 0usize), |(s, n), &d| (s + d as f64, n + 1));
    (n > 0).then(|| sum / n as f64)
}

/// Pi3X pose prior of one batch element after normalisation.
#[derive(Clone, Debug)]
pub struct Pi3xPoses {
    /// inv(P₀)·Pᵢ with translations scaled (camera-to-world, OpenCV axes).
    pub normalized: Vec<Matrix4<f64>>,
    /// The pose mask after the single-posed-view rule.
    pub mask: Vec<bool>,
    /// The factor translations were divided by (depth mean, times the pose scale without depth).
    pub factor: f64,
}

/// Normalise the poses of one batch element: relative to view 0 (even when view 0 is unposed),
/// translations divided by the depth factor; when no view uses depth and N > 1, divided
/// instead by the mean ‖t‖ of views 1..N−1 unless the element is static (max ‖t‖ < 0.02).
/// A mask with a single posed view is cleared.
pub fn normalize_pi3x_poses(
    poses: &[Matrix4<f64>],
    mask: &[bool],
    depth_factor: f64,
    uses_depth: bool,
) -> Pi3xPoses {
    let n = poses.len();
    let p0_inv = poses[0].try_inverse().unwrap_or_else(Matrix4::identity);
    let mut rel: Vec<Matrix4<f64>> = poses.iter().map(|p| p0_inv * p).collect();
    let mut factor = depth_factor;
    let mut scale = depth_factor;
    if !uses_depth && n > 1 {
        let norms: Vec<f64> = rel
            .iter()
            .map(|p| Vector3::new(p[(0, 3)], p[(1, 3)], p[(2, 3)]).norm())
            .collect();
        let max = norms.iter().cloned().fold(0.0, f64::max);
        if max >= 0.02 {
            let s = norms[1..].iter().sum::<f64>() / (n - 1) as f64;
            scale = depth_factor * s;
            factor = depth_factor * s;
        }
    }
    for p in rel.iter_mut() {
        for r in 0..3 {
            p[(r, 3)] /= scale;
        }
    }
    let mut mask = mask.to_vec();
    if mask.iter().filter(|&&m| m).count() == 1 {
        mask.iter_mut().for_each(|m| *m = false);
    }
    Pi3xPoses {
        normalized: rel,
        mask,
        factor,
    }
}

/// GeoFF3D translation normalisation of one batch element: c_T = mean of the masked
/// translations, s_T = mean ‖t − c_T‖ over them (1 when ≤ 1e-6). Without any masked view the
/// frame is left as it is (c_T = 0, s_T = 1).
pub fn world_normalization(translations: &[Vector3<f64>], mask: &[bool]) -> (Vector3<f64>, f64) {
    let picked: Vec<&Vector3<f64>> = translations
        .iter()
        .zip(mask)
        .filter(|(_, &m)| m)
        .map(|(t, _)| t)
        .collect();
    if picked.is_empty() {
        return (Vector3::zeros(), 1.0);
    }
    let centre = picked.iter().fold(Vector3::zeros(), |a, &t| a + t) / picked.len() as f64;
    let scale = picked.iter().map(|&t| (t - centre).norm()).sum::<f64>() / picked.len() as f64;
    (centre, if scale <= 1e-6 { 1.0 } else { scale })
}

/// The 6-D rotation input: the first two columns of R_c2w, `[R00, R10, R20, R01, R11, R21]`.
pub fn rotation_6d(r: &Matrix3<f64>) -> [f64; 6] {
    [
        r[(0, 0)],
        r[(1, 0)],
        r[(2, 0)],
        r[(0, 1)],
        r[(1, 1)],
        r[(2, 1)],
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn single_posed_view_clears_the_mask() {
        let poses = vec![Matrix4::identity(); 3];
        let out = normalize_pi3x_poses(&poses, &[false, true, false], 1.0, true);
        assert_eq!(out.mask, vec![false; 3]);
    }

    #[test]
    fn poses_are_relative_to_view_zero() {
        let mut p1 = Matrix4::identity();
        p1[(0, 3)] = 3.0;
        let mut p2 = Matrix4::identity();
        p2[(0, 3)] = 5.0;
        let out = normalize_pi3x_poses(&[p1, p2], &[true, true], 2.0, true);
        assert!((out.normalized[0] - Matrix4::identity()).norm() < 1e-12);
        assert!((out.normalized[1][(0, 3)] - 1.0).abs() < 1e-12);
    }

    #[test]
    fn world_normalization_uses_masked_views_only() {
        let t = [
            Vector3::new(0.0, 0.0, 0.0),
            Vector3::new(2.0, 0.0, 0.0),
            Vector3::new(100.0, 0.0, 0.0),
        ];
        let (c, s) = world_normalization(&t, &[true, true, false]);
        assert!((c - Vector3::new(1.0, 0.0, 0.0)).norm() < 1e-12);
        assert!((s - 1.0).abs() < 1e-12);
    }
}
