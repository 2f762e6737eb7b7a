//! Position-based visual servoing, seed 001 eq. 15: `s = (c*t_c, θu)` with `c*Tc = Tdes⁻¹·Tcurr`,
//! `v = −λ Rᵀ c*t_c`, `ω = −λ θu` (straight-line camera path).

use crate::se3::{inverse, rotation, translation};
use crate::{so3, Mat4, Vec6};

/// PBVS twist in the current camera frame from world-frame camera poses `current` and `desired`.
pub fn pbvs_velocity(current: &Mat4, desired: &Mat4, lambda: f64) -> Vec6 {
    let cd_t_c = inverse(desired) * current;
    let r = rotation(&cd_t_c);
    let v = -(r.transpose() * translation(&cd_t_c)) * lambda;
    let w = -so3::log(&r) * lambda;
    Vec6::new(v.x, v.y, v.z, w.x, w.y, w.z)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::se3::{integrate_twist, pose_to_matrix};

    /// Largest distance of the camera centre from the start–goal segment, and the final errors.
    fn run(law: fn(&Mat4, &Mat4, f64) -> Vec6) -> (f64, f64, f64) {
        // Looking down, 1.6 mrad off the θ = π rotation that has no unique θu axis.
        let desired = pose_to_matrix(&Vec6::new(0.0, 0.0, 0.75, std::f64::consts::PI - 1.6e-3, 0.0, 0.3));
        let mut t = pose_to_matrix(&Vec6::new(0.1, -0.05, 0.6, 2.9, 0.2, -0.4));
        let goal = translation(&desired);
        let dir = (translation(&t) - goal).normalize();
        let mut off_line = 0.0f64;
        for _ in 0..6000 {
            t = integrate_twist(&t, &law(&t, &desired, 1.0), 0.002);
            let p = translation(&t) - goal;
            off_line = off_line.max((p - dir * p.dot(&dir)).norm());
        }
        let d = inverse(&t) * desired;
        (off_line, translation(&d).norm(), so3::angle(&rotation(&d)))
    }

    #[test]
    fn converges_along_a_straight_line() {
        let (off_line, t_err, r_err) = run(pbvs_velocity);
        // 0.19 m displacement: the path stays within 0.1 mm of the straight line (dt = 2 ms).
        assert!(off_line < 1e-4, "PBVS left the straight line by {off_line} m");
        assert!(t_err < 1e-4 && r_err < 1e-4);
        let (label_off_line, _, _) = run(crate::label_law::label_velocity);
        assert!(label_off_line > 10.0 * off_line, "the label law is not a straight-line law: {label_off_line} vs {off_line}");
    }
}
