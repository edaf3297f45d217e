//! Quaternions as tensors over a last axis of length 4, in the loss's order x, y, z, w
//! (SPEC-TRAIN §5.1): rotation matrices, inverse, Hamilton product, and the matrix → quaternion
//! conversion the wrapper applies to the network's poses (§4).

use super::ops::{norm_last, normalize_last};
use candle_core::{DType, Result, Tensor, D};

fn component(q: &Tensor, i: usize) -> Result<Tensor> {
    q.narrow(D::Minus1, i, 1)
}

/// The conjugate (−x, −y, −z, w).
pub fn conjugate(q: &Tensor) -> Result<Tensor> {
    Tensor::cat(
        &[q.narrow(D::Minus1, 0, 3)?.neg()?, component(q, 3)?],
        D::Minus1,
    )
}

/// q⁻¹ = conj(q)/‖q‖².
pub fn inverse(q: &Tensor) -> Result<Tensor> {
    conjugate(q)?.broadcast_div(&q.sqr()?.sum_keepdim(D::Minus1)?)
}

/// The Hamilton product a ⊗ b.
pub fn multiply(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    let (ax, ay, az, aw) = (
        component(a, 0)?,
        component(a, 1)?,
        component(a, 2)?,
        component(a, 3)?,
    );
    let (bx, by, bz, bw) = (
        component(b, 0)?,
        component(b, 1)?,
        component(b, 2)?,
        component(b, 3)?,
    );
    let sum4 = |t: [Tensor; 4]| -> Result<Tensor> { ((&t[0] + &t[1])? + &t[2])? + &t[3] };
    let x = sum4([
        (&aw * &bx)?,
        (&ax * &bw)?,
        (&ay * &bz)?,
        (&az * &by)?.neg()?,
    ])?;
    let y = sum4([
        (&aw * &by)?,
        (&ax * &bz)?.neg()?,
        (&ay * &bw)?,
        (&az * &bx)?,
    ])?;
    let z = sum4([
        (&aw * &bz)?,
        (&ax * &by)?,
        (&ay * &bx)?.neg()?,
        (&az * &bw)?,
    ])?;
    let w = sum4([
        (&aw * &bw)?,
        (&ax * &bx)?.neg()?,
        (&ay * &by)?.neg()?,
        (&az * &bz)?.neg()?,
    ])?;
    Tensor::cat(&[x, y, z, w], D::Minus1)
}

/// The rotation matrix of q after normalising it: (…, 4) → (…, 3, 3).
pub fn to_rotation(q: &Tensor) -> Result<Tensor> {
    let q = q.broadcast_div(&norm_last(q)?)?;
    let (x, y, z, w) = (
        component(&q, 0)?,
        component(&q, 1)?,
        component(&q, 2)?,
        component(&q, 3)?,
    );
    let two = |a: &Tensor, b: &Tensor| -> Result<Tensor> { (a * b)? * 2.0 };
    let one_minus = |a: Tensor, b: Tensor| -> Result<Tensor> { ((a + b)? * -1.0)? + 1.0 };
    let entries = [
        one_minus(two(&y, &y)?, two(&z, &z)?)?,
        (two(&x, &y)? - two(&z, &w)?)?,
        (two(&x, &z)? + two(&y, &w)?)?,
        (two(&x, &y)? + two(&z, &w)?)?,
        one_minus(two(&x, &x)?, two(&z, &z)?)?,
        (two(&y, &z)? - two(&x, &w)?)?,
        (two(&x, &z)? - two(&y, &w)?)?,
        (two(&y, &z)? + two(&x, &w)?)?,
        one_minus(two(&x, &x)?, two(&y, &y)?)?,
    ];
    let flat = Tensor::cat(&entries, D::Minus1)?;
    let mut dims = flat.dims().to_vec();
    dims.pop();
    dims.extend([3, 3]);
    flat.reshape(dims)
}

/// R·v for rotations (…, 3, 3) and vectors (…, 3) with the same leading axes.
pub fn rotate(r: &Tensor, v: &Tensor) -> Result<Tensor> {
    r.matmul(&v.unsqueeze(D::Minus1)?)?.squeeze(D::Minus1)
}

/// The quaternion of each rotation matrix (…, 3, 3), x y z w with w ≥ 0, by the
/// pytorch3d/VGGT method: of the four candidates built from 1 ± m00 ± m11 ± m22, the one with
/// the largest such term. The branch and the sign are chosen from the values (as the reference's
/// argmax and `where` do), so the gradient follows the chosen formula only.
pub fn from_rotation(m: &Tensor) -> Result<Tensor> {
    let lead: Vec<usize> = m.dims()[..m.rank() - 2].to_vec();
    let count: usize = lead.iter().product();
    let flat = m.reshape((count, 9))?;
    let e = |i: usize| flat.narrow(1, i, 1);
    let (m00, m01, m02) = (e(0)?, e(1)?, e(2)?);
    let (m10, m11, m12) = (e(3)?, e(4)?, e(5)?);
    let (m20, m21, m22) = (e(6)?, e(7)?, e(8)?);
    let terms = [
        (((&m00 + &m11)? + &m22)? + 1.0)?,
        (((&m00 - &m11)? - &m22)? + 1.0)?,
        (((&m11 - &m00)? - &m22)? + 1.0)?,
        (((&m22 - &m00)? - &m11)? + 1.0)?,
    ];
    // sqrt of the positive part; the floor only keeps non-chosen candidates' gradients finite.
    let q_abs: Vec<Tensor> = terms
        .iter()
        .map(|t| t.relu()?.maximum(1e-30)?.sqrt())
        .collect::<Result<_>>()?;
    let sq = |t: &Tensor| t.sqr();
    // Candidates in w x y z order, as the reference builds them.
    let rows = [
        [
            sq(&q_abs[0])?,
            (&m21 - &m12)?,
            (&m02 - &m20)?,
            (&m10 - &m01)?,
        ],
        [
            (&m21 - &m12)?,
            sq(&q_abs[1])?,
            (&m10 + &m01)?,
            (&m02 + &m20)?,
        ],
        [
            (&m02 - &m20)?,
            (&m10 + &m01)?,
            sq(&q_abs[2])?,
            (&m12 + &m21)?,
        ],
        [
            (&m10 - &m01)?,
            (&m20 + &m02)?,
            (&m21 + &m12)?,
            sq(&q_abs[3])?,
        ],
    ];
    let candidates: Vec<Tensor> = rows
        .iter()
        .zip(&q_abs)
        .map(|(row, a)| {
            // Reorder w x y z → x y z w.
            let xyzw = Tensor::cat(&[&row[1], &row[2], &row[3], &row[0]], 1)?;
            xyzw.broadcast_div(&(a.maximum(0.1)? * 2.0)?)
        })
        .collect::<Result<_>>()?;
    let terms_host: Vec<Vec<f32>> = Tensor::cat(&terms, 1)?.to_dtype(DType::F32)?.to_vec2()?;
    let mut one_hot = vec![0f32; count * 4];
    for (i, t) in terms_host.iter().enumerate() {
        // First index of the maximum, as torch.argmax; comparing the terms is comparing the
        // square roots of their positive parts.
        let best = (0..4).fold(0, |b, k| if t[k] > t[b] { k } else { b });
        one_hot[i * 4 + best] = 1.0;
    }
    let one_hot = Tensor::from_vec(one_hot, (count, 4), m.device())?.to_dtype(m.dtype())?;
    let mut q = candidates[0].broadcast_mul(&one_hot.narrow(1, 0, 1)?)?;
    for (k, c) in candidates.iter().enumerate().skip(1) {
        q = (q + c.broadcast_mul(&one_hot.narrow(1, k, 1)?)?)?;
    }
    // Standardise to w ≥ 0 (torch.where(w < 0, −q, q)).
    let w: Vec<f32> = q
        .narrow(1, 3, 1)?
        .flatten_all()?
        .to_dtype(DType::F32)?
        .to_vec1()?;
    let sign: Vec<f32> = w
        .iter()
        .map(|&w| if w < 0.0 { -1.0 } else { 1.0 })
        .collect();
    let sign = Tensor::from_vec(sign, (count, 1), m.device())?.to_dtype(m.dtype())?;
    let mut dims = lead;
    dims.push(4);
    q.broadcast_mul(&sign)?.reshape(dims)
}

/// The world up axis (0, 0, 1) in camera coordinates for a camera-to-world quaternion: the
/// normalised third row of R(normalize(q)), every normalisation with eps 1e-6 (§5.5).
pub fn up_in_camera(q: &Tensor) -> Result<Tensor> {
    let r = to_rotation(&normalize_last(q, 1e-6)?)?;
    let row = r.narrow(D::Minus2, 2, 1)?.squeeze(D::Minus2)?;
    normalize_last(&row, 1e-6)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    fn quat(v: [f32; 4]) -> Tensor {
        Tensor::new(&[v], &Device::Cpu).unwrap()
    }

    #[test]
    fn rotation_round_trip_every_branch() {
        // Quaternions whose largest term is each of the four candidates, and negative w.
        for v in [
            [0.1f32, 0.2, 0.3, 0.927],
            [0.9, 0.1, -0.2, 0.37],
            [0.1, -0.95, 0.2, 0.2],
            [-0.2, 0.1, 0.96, -0.15],
        ] {
            let q = quat(v);
            let q = (q.clone() / norm_last(&q).unwrap().to_vec2::<f32>().unwrap()[0][0] as f64)
                .unwrap();
            let back = from_rotation(&to_rotation(&q).unwrap()).unwrap();
            let want: Vec<f32> = q.flatten_all().unwrap().to_vec1().unwrap();
            let sign = if want[3] < 0.0 { -1.0 } else { 1.0 };
            let got: Vec<f32> = back.flatten_all().unwrap().to_vec1().unwrap();
            for k in 0..4 {
                assert!(
                    (got[k] - sign * want[k]).abs() < 1e-6,
                    "{got:?} vs {want:?}"
                );
            }
        }
    }

    #[test]
    fn product_with_inverse_is_identity() {
        let q = quat([0.3, -0.5, 0.2, 1.4]);
        let p = multiply(&inverse(&q).unwrap(), &q).unwrap();
        let got: Vec<f32> = p.flatten_all().unwrap().to_vec1().unwrap();
        for (g, w) in got.iter().zip([0.0, 0.0, 0.0, 1.0]) {
            assert!((g - w).abs() < 1e-6);
        }
        // Rotation of the product = product of rotations.
        let a = quat([0.1, 0.7, -0.3, 0.6]);
        let ra = to_rotation(&a).unwrap();
        let rq = to_rotation(&q).unwrap();
        let rp = to_rotation(&multiply(&a, &q).unwrap()).unwrap();
        let want: Vec<f32> = ra
            .matmul(&rq)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let got: Vec<f32> = rp.flatten_all().unwrap().to_vec1().unwrap();
        for (g, w) in got.iter().zip(&want) {
            assert!((g - w).abs() < 1e-6);
        }
    }
}
