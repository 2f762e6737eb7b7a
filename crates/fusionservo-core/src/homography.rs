//! Plane-induced homography between two cameras (seed 000, eqs. 3–5; `shared/CONVENTIONS.md`).

use crate::se3::{check_rigid, inverse, rotation, translation};
use crate::{GeometryError, Mat3, Mat4, Vec3};

/// `H = K (R + t nᵀ/d) K⁻¹`, mapping camera-1 pixels to camera-2 pixels (`x₂ ~ H x₁`).
///
/// `(R, t) = c2Tc1`; the plane is `nᵀX₁ = d` in camera-1 coordinates with `d > 0`.
pub fn plane_homography(k: &Mat3, c2_t_c1: &Mat4, n: &Vec3, d: f64) -> Result<Mat3, GeometryError> {
    check_rigid(c2_t_c1)?;
    if !(d.is_finite() && d > 0.0) {
        return Err(GeometryError::InvalidArgument(format!(
            "plane distance d must be finite and > 0 (camera 1 in front of the plane), got {d}"
        )));
    }
    let norm = n.norm();
    if !(norm.is_finite() && (norm - 1.0).abs() < 1e-6) {
        return Err(GeometryError::InvalidArgument(format!("plane normal must be a unit vector, got norm {norm}")));
    }
    let k_inv = k.try_inverse().filter(|_| k.iter().all(|x| x.is_finite())).ok_or_else(|| {
        GeometryError::InvalidArgument("intrinsics K must be a finite invertible 3×3 matrix".into())
    })?;
    let euclidean = rotation(c2_t_c1) + translation(c2_t_c1) * n.transpose() / d;
    Ok(k * euclidean * k_inv)
}

/// The plane `n_wᵀX = d_w` in the coordinates of camera `w_t_c`, oriented so that `d > 0`.
pub fn plane_in_camera(w_t_c: &Mat4, n_w: &Vec3, d_w: f64) -> Result<(Vec3, f64), GeometryError> {
    let n = rotation(w_t_c).transpose() * n_w;
    let d = d_w - n_w.dot(&translation(w_t_c));
    if d.is_nan() || d.abs() <= 1e-12 {
        return Err(GeometryError::InvalidArgument(format!(
            "camera centre lies on the scene plane (distance {d}); it must be off the plane"
        )));
    }
    Ok(if d > 0.0 { (n, d) } else { (-n, -d) })
}

/// Homography from the view of camera `w_t_c1` to the view of camera `w_t_c2` of the world plane.
pub fn homography_between_poses(
    k: &Mat3,
    w_t_c1: &Mat4,
    w_t_c2: &Mat4,
    n_w: &Vec3,
    d_w: f64,
) -> Result<Mat3, GeometryError> {
    check_rigid(w_t_c1)?;
    check_rigid(w_t_c2)?;
    let (n1, d1) = plane_in_camera(w_t_c1, n_w, d_w)?;
    plane_homography(k, &(inverse(w_t_c2) * w_t_c1), &n1, d1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::se3::pose_to_matrix;
    use nalgebra::Vector6;
    use proptest::prelude::*;

    fn k() -> Mat3 {
        Mat3::new(300.0, 0.0, 113.0, 0.0, 310.0, 113.0, 0.0, 0.0, 1.0)
    }

    fn pixel(k: &Mat3, w_t_c: &Mat4, x: &Vec3) -> (f64, f64) {
        let c = inverse(w_t_c);
        let q = k * (rotation(&c) * x + translation(&c));
        (q.x / q.z, q.y / q.z)
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(500))]

        #[test]
        fn maps_projected_plane_points(
            d1 in proptest::array::uniform6(-0.05f64..0.05),
            d2 in proptest::array::uniform6(-0.05f64..0.05),
            xy in proptest::array::uniform2(-0.2f64..0.2),
        ) {
            // Table plane z = 0 with upward normal; cameras 0.75 m above it looking down.
            let base = Vector6::new(0.0, 0.0, 0.75, std::f64::consts::PI, 0.0, 0.0);
            let c1 = pose_to_matrix(&(base + Vector6::from(d1)));
            let c2 = pose_to_matrix(&(base + Vector6::from(d2)));
            let h = homography_between_poses(&k(), &c1, &c2, &Vec3::z(), 0.0).unwrap();
            let x = Vec3::new(xy[0], xy[1], 0.0);
            let (u1, v1) = pixel(&k(), &c1, &x);
            let (u2, v2) = pixel(&k(), &c2, &x);
            let m = h * Vec3::new(u1, v1, 1.0);
            prop_assert!((m.x / m.z - u2).abs() < 1e-8 && (m.y / m.z - v2).abs() < 1e-8);
        }
    }

    #[test]
    fn identity_for_the_same_camera() {
        let c = pose_to_matrix(&Vector6::new(0.1, 0.2, 0.7, 3.0, 0.1, 0.2));
        let h = homography_between_poses(&k(), &c, &c, &Vec3::z(), 0.0).unwrap();
        assert!((h - Mat3::identity()).norm() < 1e-12);
    }

    #[test]
    fn rejects_bad_planes() {
        let c = Mat4::identity();
        assert!(plane_homography(&k(), &c, &Vec3::z(), 0.0).is_err());
        assert!(plane_homography(&k(), &c, &(Vec3::z() * 2.0), 1.0).is_err());
        assert!(plane_homography(&Mat3::zeros(), &c, &Vec3::z(), 1.0).is_err());
        assert!(plane_in_camera(&c, &Vec3::z(), 0.0).is_err());
    }
}
