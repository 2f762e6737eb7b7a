//! Image-based visual servoing on normalized image points: `v = −λ L⁺ (s − s*)`
//! (Chaumette & Hutchinson 2006), with the interaction matrix from the current, the desired or
//! the mean features, as ViSP's `vpServo::CURRENT / DESIRED / MEAN`.

use crate::{GeometryError, Vec6};
use nalgebra::{DMatrix, DVector, SMatrix};

/// Relative threshold of the pseudo-inverse: singular values below `1e-6·σ_max` are dropped.
pub const PINV_RELATIVE_THRESHOLD: f64 = 1e-6;
/// Most implicit-shift QR sweeps of the SVD, well above LAPACK `dbdsqr`'s 6·n² = 216 for n = 6:
/// without a cap nalgebra loops forever on a matrix it cannot reduce.
const SVD_MAX_ITERATIONS: usize = 1000;

/// Which features the interaction matrix is evaluated at.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Interaction {
    /// `L(s, Z)`: current points and depths.
    Current,
    /// `L(s*, Z*)`: desired points and depths.
    Desired,
    /// `½(L(s, Z) + L(s*, Z*))`.
    Mean,
}

impl std::str::FromStr for Interaction {
    type Err = GeometryError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "current" => Ok(Interaction::Current),
            "desired" => Ok(Interaction::Desired),
            "mean" => Ok(Interaction::Mean),
            other => Err(GeometryError::InvalidArgument(format!(
                "interaction must be 'current', 'desired' or 'mean', got '{other}'"
            ))),
        }
    }
}

/// 2×6 interaction matrix of the normalized point `(x, y)` at depth `z`.
pub fn point_interaction(x: f64, y: f64, z: f64) -> SMatrix<f64, 2, 6> {
    let iz = 1.0 / z;
    SMatrix::<f64, 2, 6>::from_row_slice(&[
        -iz, 0.0, x * iz, x * y, -(1.0 + x * x), y, //
        0.0, -iz, y * iz, 1.0 + y * y, -x * y, -x,
    ])
}

/// Stacked 2N×6 interaction matrix of N points.
pub fn interaction_matrix(points: &[[f64; 2]], depths: &[f64]) -> DMatrix<f64> {
    let mut l = DMatrix::zeros(2 * points.len(), 6);
    for (i, (p, &z)) in points.iter().zip(depths).enumerate() {
        l.fixed_view_mut::<2, 6>(2 * i, 0).copy_from(&point_interaction(p[0], p[1], z));
    }
    l
}

/// Moore–Penrose pseudo-inverse, singular values below `relative_threshold·σ_max` treated as zero;
/// `None` when `m` is not finite or its SVD does not converge.
pub fn pseudo_inverse(m: &DMatrix<f64>, relative_threshold: f64) -> Option<DMatrix<f64>> {
    if m.iter().any(|x| !x.is_finite()) {
        return None;
    }
    let svd = m.clone().try_svd(true, true, 5.0 * f64::EPSILON, SVD_MAX_ITERATIONS)?;
    let s_max = svd.singular_values.max();
    let cut = relative_threshold * s_max;
    let s_inv = svd.singular_values.map(|s| if s > cut && s > 0.0 { 1.0 / s } else { 0.0 });
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        unreachable!("SVD computed with both U and Vᵀ")
    };
    Some(v_t.transpose() * DMatrix::from_diagonal(&s_inv) * u.transpose())
}

/// IBVS twist `−λ L⁺ (s − s*)` for N ≥ 1 normalized points.
///
/// `depths` are the current depths; `desired_depths` are needed for `Desired` and `Mean`.
pub fn ibvs_velocity(
    points: &[[f64; 2]],
    desired_points: &[[f64; 2]],
    depths: &[f64],
    desired_depths: Option<&[f64]>,
    lambda: f64,
    interaction: Interaction,
) -> Result<Vec6, GeometryError> {
    let n = points.len();
    if n == 0 || desired_points.len() != n || depths.len() != n {
        return Err(GeometryError::InvalidArgument(format!(
            "ibvs needs N ≥ 1 points, N desired points and N depths, got {n}, {}, {}",
            desired_points.len(),
            depths.len()
        )));
    }
    let check_depths = |d: &[f64], what: &str| {
        if d.iter().any(|z| !(z.is_finite() && *z > 0.0)) {
            return Err(GeometryError::InvalidArgument(format!("{what} must be finite and positive")));
        }
        Ok(())
    };
    check_depths(depths, "depths")?;
    let l = match interaction {
        Interaction::Current => interaction_matrix(points, depths),
        Interaction::Desired | Interaction::Mean => {
            let zd = desired_depths.ok_or_else(|| {
                GeometryError::InvalidArgument(
                    "interaction 'desired' and 'mean' need desired_depths".into(),
                )
            })?;
            if zd.len() != n {
                return Err(GeometryError::InvalidArgument(format!(
                    "desired_depths must have N = {n} entries, got {}",
                    zd.len()
                )));
            }
            check_depths(zd, "desired_depths")?;
            let ld = interaction_matrix(desired_points, zd);
            if interaction == Interaction::Mean {
                (interaction_matrix(points, depths) + ld) * 0.5
            } else {
                ld
            }
        }
    };
    let e = DVector::from_iterator(
        2 * n,
        points.iter().zip(desired_points).flat_map(|(p, d)| [p[0] - d[0], p[1] - d[1]]),
    );
    let l_pinv = pseudo_inverse(&l, PINV_RELATIVE_THRESHOLD).ok_or_else(|| {
        GeometryError::NonFinite(
            "the interaction matrix has no pseudo-inverse (non-finite entries or no SVD convergence); \
             expected normalized points and depths of moderate magnitude"
                .into(),
        )
    })?;
    let v = l_pinv * e * (-lambda);
    Ok(Vec6::from_iterator(v.iter().copied()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::se3::{integrate_twist, inverse, pose_to_matrix, rotation, translation};
    use crate::{so3, Mat4, Vec3};

    fn project(w_t_c: &Mat4, points: &[Vec3]) -> (Vec<[f64; 2]>, Vec<f64>) {
        let c_t_w = inverse(w_t_c);
        points
            .iter()
            .map(|p| {
                let q = rotation(&c_t_w) * p + translation(&c_t_w);
                ([q.x / q.z, q.y / q.z], q.z)
            })
            .unzip()
    }

    #[test]
    fn pseudo_inverse_of_full_rank_is_inverse() {
        let m = DMatrix::from_row_slice(2, 2, &[2.0, 1.0, 1.0, 3.0]);
        assert!((pseudo_inverse(&m, 1e-6).unwrap() * &m - DMatrix::identity(2, 2)).norm() < 1e-12);
    }

    #[test]
    fn pseudo_inverse_drops_tiny_singular_values() {
        let m = DMatrix::from_row_slice(2, 2, &[1.0, 0.0, 0.0, 1e-9]);
        let p = pseudo_inverse(&m, 1e-6).unwrap();
        assert!((p[(0, 0)] - 1.0).abs() < 1e-12 && p[(1, 1)] == 0.0);
    }

    #[test]
    fn extreme_points_and_depths_are_errors_not_hangs() {
        // x·y overflows in L for huge coordinates; 1/z overflows for a subnormal depth.
        let huge = [[1e300, 1e300]; 4];
        assert!(ibvs_velocity(&huge, &[[0.0, 0.0]; 4], &[1.0; 4], None, 1.0, Interaction::Current).is_err());
        let tiny = [5e-324; 4];
        assert!(ibvs_velocity(&[[0.1, 0.2]; 4], &[[0.0, 0.0]; 4], &tiny, None, 1.0, Interaction::Current).is_err());
        assert!(pseudo_inverse(&DMatrix::from_element(2, 2, f64::NAN), 1e-6).is_none());
    }

    #[test]
    fn four_points_converge_for_every_interaction() {
        // A square target of side 0.2 m on the plane z = 0, camera looking down at it.
        let target: Vec<Vec3> =
            [(-0.1, -0.1), (0.1, -0.1), (0.1, 0.1), (-0.1, 0.1)].iter().map(|&(x, y)| Vec3::new(x, y, 0.0)).collect();
        let desired = pose_to_matrix(&nalgebra::Vector6::new(0.0, 0.0, 0.5, std::f64::consts::PI, 0.0, 0.0));
        let (sd, zd) = project(&desired, &target);
        for kind in [Interaction::Current, Interaction::Desired, Interaction::Mean] {
            let mut t = pose_to_matrix(&nalgebra::Vector6::new(0.05, -0.03, 0.6, 3.0, 0.1, 0.3));
            for _ in 0..3000 {
                let (s, z) = project(&t, &target);
                let v = ibvs_velocity(&s, &sd, &z, Some(&zd), 1.0, kind).unwrap();
                t = integrate_twist(&t, &v, 0.01);
            }
            let d = inverse(&t) * desired;
            assert!(translation(&d).norm() < 1e-6, "{kind:?}: {}", translation(&d).norm());
            assert!(so3::angle(&rotation(&d)) < 1e-6);
        }
    }

    #[test]
    fn rejects_bad_input() {
        assert!(ibvs_velocity(&[], &[], &[], None, 1.0, Interaction::Current).is_err());
        assert!(ibvs_velocity(&[[0.0, 0.0]], &[[0.0, 0.0]], &[-1.0], None, 1.0, Interaction::Current).is_err());
        assert!(ibvs_velocity(&[[0.0, 0.0]], &[[0.0, 0.0]], &[1.0], None, 1.0, Interaction::Mean).is_err());
        assert!("bogus".parse::<Interaction>().is_err());
    }
}
