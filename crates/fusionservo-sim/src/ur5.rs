//! UR5 (CB3) kinematics with the standard Denavit–Hartenberg parameters of
//! `shared/CONVENTIONS.md`: forward kinematics, the geometric Jacobian, manipulability, damped
//! least-squares rates and the inverse kinematics (closed-form seeds, polished by Newton steps).
//!
//! Standard DH (Spong, Hutchinson & Vidyasagar, *Robot Modeling and Control*, §3.2): link `i`
//! is `A_i = Rz(q_i)·Tz(d_i)·Tx(a_i)·Rx(α_i)`, and `0T6 = A_1 ⋯ A_6` maps flange coordinates to
//! base coordinates. Metres and radians throughout.

use fusionservo_core::se3::{inverse as se3_inverse, log, rotation, translation};
use fusionservo_core::{so3, Mat4, Mat6, Vec3, Vec6};
use nalgebra::SVD;
use std::f64::consts::{FRAC_PI_2, FRAC_PI_4, PI};

/// DH link offsets `d_i` (m), CONVENTIONS "UR5 (CB3), standard DH".
pub const DH_D: [f64; 6] = [0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823];
/// DH link lengths `a_i` (m).
pub const DH_A: [f64; 6] = [0.0, -0.425, -0.39225, 0.0, 0.0, 0.0];
/// DH link twists `α_i` (rad).
pub const DH_ALPHA: [f64; 6] = [FRAC_PI_2, 0.0, 0.0, FRAC_PI_2, -FRAC_PI_2, 0.0];

/// `(sin α_i, cos α_i)` of [`DH_ALPHA`], as `f64::sin_cos` gives them (tested): a link
/// transform needs only its joint's sine and cosine.
const DH_ALPHA_SIN_COS: [(f64, f64); 6] =
    [(1.0, 6.123233995736766e-17), (0.0, 1.0), (0.0, 1.0), (1.0, 6.123233995736766e-17), (-1.0, 6.123233995736766e-17), (0.0, 1.0)];

/// The standard-DH link transform `(i−1)T(i) = Rz(q)·Tz(d_i)·Tx(a_i)·Rx(α_i)` of link `i ∈ 1..=6`
/// (index `i − 1` into the tables).
pub fn link_transform(index: usize, q: f64) -> Mat4 {
    let (st, ct) = q.sin_cos();
    let (sa, ca) = DH_ALPHA_SIN_COS[index];
    let (a, d) = (DH_A[index], DH_D[index]);
    Mat4::new(
        ct, -st * ca, st * sa, a * ct, //
        st, ct * ca, -ct * sa, a * st, //
        0.0, sa, ca, d, //
        0.0, 0.0, 0.0, 1.0,
    )
}

/// The base frame and the six link frames `0T0 = I, 0T1, …, 0T6` (`0T6` is the flange).
pub fn joint_frames(q: &[f64; 6]) -> [Mat4; 7] {
    let mut frames = [Mat4::identity(); 7];
    for i in 0..6 {
        frames[i + 1] = frames[i] * link_transform(i, q[i]);
    }
    frames
}

/// Base→flange transform `0T6`.
pub fn forward(q: &[f64; 6]) -> Mat4 {
    joint_frames(q)[6]
}

/// Geometric Jacobian from the frames of [`joint_frames`]: column `i` is
/// `(z_{i−1} × (o_6 − o_{i−1}); z_{i−1})` for the revolute joint `i` (Spong §4.6).
pub fn jacobian_of_frames(frames: &[Mat4; 7]) -> Mat6 {
    let o6 = translation(&frames[6]);
    let mut j = Mat6::zeros();
    for (i, frame) in frames[..6].iter().enumerate() {
        let z = frame.fixed_view::<3, 1>(0, 2).into_owned();
        let v = z.cross(&(o6 - translation(frame)));
        j.fixed_view_mut::<3, 1>(0, i).copy_from(&v);
        j.fixed_view_mut::<3, 1>(3, i).copy_from(&z);
    }
    j
}

/// Geometric Jacobian in the base frame: `J(q)·q̇ = (v, ω)`, with `v` the velocity of the flange
/// origin and `ω` the angular velocity, both in base coordinates.
pub fn jacobian(q: &[f64; 6]) -> Mat6 {
    jacobian_of_frames(&joint_frames(q))
}

/// Yoshikawa's manipulability `√det(J Jᵀ)`, computed as `|det J|` (equal for a square J).
pub fn manipulability(q: &[f64; 6]) -> f64 {
    jacobian(q).determinant().abs()
}

/// Damped least squares `q̇ = Jᵀ(J Jᵀ + μ²I)⁻¹ ξ` (Wampler 1986; Nakamura & Hanafusa 1986) for a
/// Jacobian `j` and a twist `xi` in the Jacobian's frame and reference point.
///
/// Solved by Cholesky; if `J Jᵀ + μ²I` is singular (μ = 0 at a singularity) the SVD form
/// `Σ σᵢ/(σᵢ² + μ²)·vᵢuᵢᵀ ξ` is used with the vanishing terms dropped: the minimum-norm
/// least-squares rates.
pub fn dls(j: &Mat6, xi: &Vec6, damping: f64) -> Vec6 {
    let m = j * j.transpose() + Mat6::identity() * (damping * damping);
    if let Some(chol) = m.cholesky() {
        return j.transpose() * chol.solve(xi);
    }
    let svd = SVD::new(*j, true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Vec6::zeros();
    };
    let uxi = u.transpose() * xi;
    let mut y = Vec6::zeros();
    for k in 0..6 {
        let s = svd.singular_values[k];
        let den = s * s + damping * damping;
        if den > 0.0 {
            y[k] = s / den * uxi[k];
        }
    }
    v_t.transpose() * y
}

/// Joint velocities that give the flange the twist `flange_twist_base` = (v of the flange origin,
/// ω), both in base coordinates, by damped least squares with damping `μ` (see [`dls`]).
pub fn dls_joint_velocity(q: &[f64; 6], flange_twist_base: &Vec6, damping: f64) -> [f64; 6] {
    dls(&jacobian(q), flange_twist_base, damping).into()
}

/// Base→flange transforms of many configurations (for vectorized bindings).
pub fn ur5_forward_batch(qs: &[[f64; 6]]) -> Vec<Mat4> {
    qs.iter().map(forward).collect()
}

/// Base-frame Jacobians of many configurations (for vectorized bindings).
pub fn ur5_jacobian_batch(qs: &[[f64; 6]]) -> Vec<Mat6> {
    qs.iter().map(jacobian).collect()
}

/// Angle wrapped into (−π, π].
fn wrap_angle(x: f64) -> f64 {
    let y = (x + PI).rem_euclid(2.0 * PI) - PI;
    if y == -PI {
        PI
    } else {
        y
    }
}

/// Settings of the numerical inverse kinematics.
#[derive(Debug, Clone, PartialEq)]
pub struct IkOptions {
    /// Convergence threshold on both the position error (m) and the rotation angle (rad).
    pub tolerance: f64,
    /// Newton iterations per seed.
    pub max_iterations: usize,
    /// DLS damping of the Newton steps: keeps steps bounded near singular seeds, and its bias
    /// factor μ²/(σ² + μ²) is negligible near a regular solution.
    pub damping: f64,
    /// Largest joint change of one Newton step (rad); larger steps are scaled down as a whole.
    pub max_step: f64,
}

impl Default for IkOptions {
    fn default() -> Self {
        Self { tolerance: 1e-10, max_iterations: 100, damping: 1e-4, max_step: 0.5 }
    }
}

/// Default IK seeds: 64 configurations spanning the UR5's eight analytic branches (shoulder
/// left/right ×4 headings, elbow up/down, wrist flip) around common working postures.
pub fn ik_seeds() -> Vec<[f64; 6]> {
    let mut seeds = Vec::with_capacity(64);
    for q1 in [-3.0 * FRAC_PI_4, -FRAC_PI_4, FRAC_PI_4, 3.0 * FRAC_PI_4] {
        for q2 in [-FRAC_PI_4, -3.0 * FRAC_PI_4] {
            for q3 in [-FRAC_PI_2, FRAC_PI_2] {
                for q4 in [-FRAC_PI_2, FRAC_PI_2] {
                    for q5 in [-FRAC_PI_2, FRAC_PI_2] {
                        seeds.push([q1, q2, q3, q4, q5, 0.0]);
                    }
                }
            }
        }
    }
    seeds
}

/// The closed-form inverse kinematics of the UR5's DH chain (Hawkins, "Analytic Inverse
/// Kinematics for the Universal Robots UR-5/UR-10 Arms", 2013): up to eight configurations
/// (shoulder left/right, wrist up/down, elbow up/down) for the base→flange pose `target`, as
/// seeds for [`inverse_solutions`], whose Newton steps polish each to the tolerance. Branches
/// that do not exist (the wrist centre inside the shoulder's `d4` cylinder, an arm too short, a
/// wrist singularity where `θ6` is undetermined) are left out; unreachable targets give none.
pub fn analytic_seeds(target: &Mat4) -> Vec<[f64; 6]> {
    let (a2, a3, d4, d6) = (DH_A[1], DH_A[2], DH_D[3], DH_D[5]);
    let (r, z, p) = (rotation(target), target.column(2).xyz(), target.column(3).xyz());
    // The wrist centre (frame 5's origin) lies d6 behind the flange along its z axis.
    let p5 = p - z * d6;
    let reach = p5.x.hypot(p5.y);
    if reach.is_nan() || reach <= d4.abs() {
        return Vec::new();
    }
    let mut seeds = Vec::with_capacity(8);
    let (psi, phi) = (p5.y.atan2(p5.x), (d4 / reach).acos());
    for q1 in [psi + phi + FRAC_PI_2, psi - phi + FRAC_PI_2] {
        let (s1, c1) = q1.sin_cos();
        let c5 = (p.x * s1 - p.y * c1 - d4) / d6;
        if c5.abs() > 1.0 {
            continue;
        }
        for q5 in [c5.acos(), -c5.acos()] {
            let s5 = q5.sin();
            if s5.abs() < 1e-9 {
                continue; // θ6 undetermined: a wrist singularity, below any manipulability floor
            }
            // The base's x and y axes seen from the flange: rows 0 and 1 of the flange's rotation.
            let q6 = ((-r[(0, 1)] * s1 + r[(1, 1)] * c1) / s5).atan2((r[(0, 0)] * s1 - r[(1, 0)] * c1) / s5);
            // The shoulder–elbow–wrist plane: frame 1 to frame 4, then the planar 2R arm.
            let t14 = se3_inverse(&link_transform(0, q1)) * target * se3_inverse(&(link_transform(4, q5) * link_transform(5, q6)));
            let p13 = t14 * nalgebra::Vector4::new(0.0, -d4, 0.0, 1.0);
            let (px, py) = (p13.x, p13.y);
            let l2 = px * px + py * py;
            let c3 = (l2 - a2 * a2 - a3 * a3) / (2.0 * a2 * a3);
            if c3.abs() > 1.0 {
                continue;
            }
            for q3 in [c3.acos(), -c3.acos()] {
                let q2 = -py.atan2(-px) + (a3 * q3.sin() / l2.sqrt()).asin();
                let t34 = se3_inverse(&(link_transform(1, q2) * link_transform(2, q3))) * t14;
                let q4 = t34[(1, 0)].atan2(t34[(0, 0)]);
                seeds.push([q1, q2, q3, q4, q5, q6].map(wrap_angle));
            }
        }
    }
    seeds
}

/// The seeds for `target`: its [`analytic_seeds`], or [`ik_seeds`] where the closed form gives
/// none.
pub fn seeds_for(target: &Mat4) -> Vec<[f64; 6]> {
    let seeds = analytic_seeds(target);
    if seeds.is_empty() {
        ik_seeds()
    } else {
        seeds
    }
}

/// Position error (m) and rotation angle (rad) between `t` and `target`.
fn pose_errors(t: &Mat4, target: &Mat4) -> (f64, f64) {
    let dp = (translation(t) - translation(target)).norm();
    let dr = so3::angle(&(rotation(t).transpose() * rotation(target)));
    (dp, dr)
}

/// Newton iterations (DLS steps on the SE(3) log error) from one seed; the wrapped solution if
/// both errors fall below the tolerance.
fn solve_from(target: &Mat4, seed: &[f64; 6], options: &IkOptions) -> Option<[f64; 6]> {
    let mut q = *seed;
    for _ in 0..options.max_iterations {
        let frames = joint_frames(&q);
        let t = frames[6];
        let (dp, dr) = pose_errors(&t, target);
        if !(dp.is_finite() && dr.is_finite()) {
            return None;
        }
        if dp < options.tolerance && dr < options.tolerance {
            return Some(q.map(wrap_angle));
        }
        // The body twist log(T⁻¹T*) rotated into the base frame is the flange twist of J's frame.
        let e = log(&(se3_inverse(&t) * target));
        let r = rotation(&t);
        let v = r * Vec3::new(e[0], e[1], e[2]);
        let w = r * Vec3::new(e[3], e[4], e[5]);
        let mut dq = dls(&jacobian_of_frames(&frames), &Vec6::new(v.x, v.y, v.z, w.x, w.y, w.z), options.damping);
        let largest = dq.amax();
        if largest > options.max_step {
            dq *= options.max_step / largest;
        }
        for (qi, dqi) in q.iter_mut().zip(dq.iter()) {
            *qi += dqi;
        }
    }
    None
}

/// Whether two wrapped configurations are the same up to 1e-6 rad per joint.
fn same_configuration(a: &[f64; 6], b: &[f64; 6]) -> bool {
    a.iter().zip(b).all(|(x, y)| wrap_angle(x - y).abs() < 1e-6)
}

/// All distinct configurations, joints wrapped into (−π, π], that the Newton iterations reach
/// from `seeds` for the base→flange pose `target_base_t_flange`, best manipulability first.
pub fn inverse_solutions(target_base_t_flange: &Mat4, seeds: &[[f64; 6]], options: &IkOptions) -> Vec<[f64; 6]> {
    let mut found: Vec<([f64; 6], f64)> = Vec::new();
    for q in seeds.iter().filter_map(|seed| solve_from(target_base_t_flange, seed, options)) {
        if !found.iter().any(|(p, _)| same_configuration(p, &q)) {
            found.push((q, manipulability(&q)));
        }
    }
    found.sort_by(|a, b| b.1.total_cmp(&a.1));
    found.into_iter().map(|(q, _)| q).collect()
}

/// Numerical inverse kinematics: the converged solution with the best manipulability among those
/// reached from `seeds` (e.g. [`ik_seeds`]), with position and rotation errors below
/// `options.tolerance`.
pub fn inverse(target_base_t_flange: &Mat4, seeds: &[[f64; 6]], options: &IkOptions) -> Result<[f64; 6], String> {
    if target_base_t_flange.iter().any(|x| !x.is_finite()) {
        return Err("IK target must be a finite base→flange transform, got NaN or inf".into());
    }
    inverse_solutions(target_base_t_flange, seeds, options).first().copied().ok_or_else(|| {
        let p = translation(target_base_t_flange);
        format!(
            "no IK solution within {:e} m/rad from {} seeds for the flange at ({:.5}, {:.5}, {:.5}) m \
             in the base frame; expected a pose inside the UR5's workspace",
            options.tolerance,
            seeds.len(),
            p.x,
            p.y,
            p.z
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use fusionservo_core::se3::from_parts;
    use fusionservo_core::Mat3;
    use proptest::prelude::*;

    fn joints() -> impl Strategy<Value = [f64; 6]> {
        proptest::array::uniform6(-PI..PI)
    }

    #[test]
    fn the_twist_table_is_the_sine_and_cosine_of_the_twists() {
        for (alpha, (s, c)) in DH_ALPHA.iter().zip(DH_ALPHA_SIN_COS) {
            let (s0, c0) = alpha.sin_cos();
            assert_eq!((s.to_bits(), c.to_bits()), (s0.to_bits(), c0.to_bits()), "α = {alpha}");
        }
    }

    #[test]
    fn conventions_test_vectors() {
        let t = forward(&[0.0; 6]);
        let r = Mat3::new(1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0);
        assert!((rotation(&t) - r).amax() < 1e-6);
        assert!((translation(&t) - Vec3::new(-0.81725, -0.19145, -0.005491)).amax() < 1e-6);

        let t = forward(&[0.0, -FRAC_PI_2, 0.0, -FRAC_PI_2, 0.0, 0.0]);
        let r = Mat3::new(-1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, -1.0, 0.0);
        assert!((rotation(&t) - r).amax() < 1e-6);
        assert!((translation(&t) - Vec3::new(0.0, -0.19145, 1.001059)).amax() < 1e-6);

        let t = forward(&[0.1, -0.5, 1.0, -0.3, 0.7, 1.2]);
        assert!((translation(&t) - Vec3::new(-0.72943289, -0.246148004, 0.001563613)).amax() < 1e-6);
        let row = Vec3::new(t[(0, 0)], t[(0, 1)], t[(0, 2)]);
        assert!((row - Vec3::new(0.109327367, -0.826735972, -0.551865164)).amax() < 1e-6);
    }

    #[test]
    fn batches_match_single_calls() {
        let qs = [[0.1, -0.5, 1.0, -0.3, 0.7, 1.2], [0.0; 6]];
        assert_eq!(ur5_forward_batch(&qs), vec![forward(&qs[0]), forward(&qs[1])]);
        assert_eq!(ur5_jacobian_batch(&qs), vec![jacobian(&qs[0]), jacobian(&qs[1])]);
    }

    #[test]
    fn manipulability_is_sqrt_det_j_jt_and_vanishes_at_the_straight_elbow() {
        let q = [0.1, -0.5, 1.0, -0.3, 0.7, 1.2];
        let j = jacobian(&q);
        assert!((manipulability(&q) - (j * j.transpose()).determinant().sqrt()).abs() < 1e-12);
        assert!(manipulability(&[0.0, -FRAC_PI_2, 0.0, -FRAC_PI_2, 0.0, 0.0]) < 1e-12);
    }

    #[test]
    fn undamped_dls_at_a_singularity_is_finite() {
        let q = [0.0, -FRAC_PI_2, 0.0, -FRAC_PI_2, 0.0, 0.0];
        let qd = dls_joint_velocity(&q, &Vec6::new(0.1, 0.0, 0.1, 0.0, 0.0, 0.2), 0.0);
        assert!(qd.iter().all(|x| x.is_finite()));
    }

    #[test]
    fn inverse_reports_unreachable_targets() {
        let far = from_parts(&Mat3::identity(), &Vec3::new(2.0, 0.0, 0.5));
        let err = inverse(&far, &ik_seeds(), &IkOptions::default()).unwrap_err();
        assert!(err.contains("no IK solution"), "{err}");
        assert!(inverse(&(Mat4::identity() * f64::NAN), &ik_seeds(), &IkOptions::default()).is_err());
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(200))]

        #[test]
        fn analytic_seeds_reach_the_pose_and_include_the_configuration(q in joints()) {
            let target = forward(&q);
            let seeds = analytic_seeds(&target);
            prop_assume!(manipulability(&q) > 1e-3);
            prop_assert!(!seeds.is_empty());
            for s in &seeds {
                let (dp, dr) = pose_errors(&forward(s), &target);
                prop_assert!(dp < 1e-9 && dr < 1e-9, "seed {:?} of {:?}: {} m, {} rad", s, q, dp, dr);
            }
            prop_assert!(seeds.iter().any(|s| s.iter().zip(&q).all(|(a, b)| wrap_angle(a - b).abs() < 1e-6)), "{:?} not in {:?}", q, seeds);
        }

        #[test]
        fn jacobian_matches_finite_differences(q in joints()) {
            let h = 1e-6;
            let j = jacobian(&q);
            let t0 = forward(&q);
            for i in 0..6 {
                let mut qh = q;
                qh[i] += h;
                let t1 = forward(&qh);
                let v = (translation(&t1) - translation(&t0)) / h;
                let w = so3::log(&(rotation(&t1) * rotation(&t0).transpose())) / h;
                prop_assert!((v - j.fixed_view::<3, 1>(0, i)).norm() < 1e-5);
                prop_assert!((w - j.fixed_view::<3, 1>(3, i)).norm() < 1e-5);
            }
        }

        #[test]
        fn dls_tracks_a_commanded_flange_twist(q in joints(), xi in proptest::array::uniform6(-0.2f64..0.2)) {
            // Away from singularities (σ_min > 0.05) the damping bias μ²/(σ² + μ²) is below 4e-4.
            prop_assume!(SVD::new(jacobian(&q), false, false).singular_values.min() > 0.05);
            let xi = Vec6::from(xi);
            let dt = 1e-5;
            let qd = dls_joint_velocity(&q, &xi, 1e-3);
            let mut q1 = q;
            for k in 0..6 {
                q1[k] += dt * qd[k];
            }
            let (t0, t1) = (forward(&q), forward(&q1));
            let v = (translation(&t1) - translation(&t0)) / dt;
            let w = so3::log(&(rotation(&t1) * rotation(&t0).transpose())) / dt;
            let got = Vec6::new(v.x, v.y, v.z, w.x, w.y, w.z);
            // First order in dt, plus the damping bias.
            prop_assert!((got - xi).norm() < 1e-3 * xi.norm() + 1e-6, "{got:?} vs {xi:?}");
        }
    }

    proptest! {
        // Each case runs 64 seeds of Newton iterations.
        #![proptest_config(ProptestConfig::with_cases(40))]

        #[test]
        fn inverse_round_trips_reachable_poses(q in joints()) {
            // Skip configurations too close to a singularity to be a well-posed round trip.
            prop_assume!(manipulability(&q) > 1e-3);
            let target = forward(&q);
            let sol = inverse(&target, &ik_seeds(), &IkOptions::default()).unwrap();
            let (dp, dr) = pose_errors(&forward(&sol), &target);
            prop_assert!(dp < 1e-9 && dr < 1e-9, "errors {dp} m, {dr} rad");
        }
    }
}
