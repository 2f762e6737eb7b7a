//! Controllers choose the camera twist each step from what the loop observes. The oracles (PBVS,
//! the label law, IBVS on a virtual square) read the ground-truth poses; a learned policy, plugged
//! in from Python by the bindings, reads the images.

use fusionservo_core::ibvs::{ibvs_velocity, Interaction};
use fusionservo_core::se3::{inverse, rotation, translation};
use fusionservo_core::{label_law, pbvs, GeometryError, Mat3, Mat4, Vec3, Vec6};
use crate::scene_view::SceneView;

/// Side of the virtual IBVS square, m (ViSP's `tutorial-ibvs-4pts` uses 0.2 m).
pub const IBVS_SIDE: f64 = 0.2;

/// The oracles [`by_name`] builds, by name.
pub const ORACLES: [&str; 4] = ["pbvs", "label", "label-printed", "ibvs"];

/// A fresh oracle by name (one of [`ORACLES`]) with gain `lambda`; `ibvs` servoes the corners of a
/// square of side `ibvs_side` m where the reference camera looks ([`IbvsController::on_scene`]) with the
/// interaction matrix `interaction` (`current`, `desired` or `mean`), which the other laws ignore.
pub fn by_name(
    name: &str,
    lambda: f64,
    scene: &dyn SceneView,
    ibvs_side: f64,
    interaction: &str,
) -> Result<Box<dyn Controller + Send>, String> {
    if !(lambda.is_finite() && lambda > 0.0) {
        return Err(format!("controller gain lambda is {lambda}; expected a finite gain > 0"));
    }
    let pose = |law| -> Result<Box<dyn Controller + Send>, String> { Ok(Box::new(PoseController::new(law, lambda))) };
    match name {
        "pbvs" => pose(PoseLaw::Pbvs),
        "label" => pose(PoseLaw::Label),
        "label-printed" => pose(PoseLaw::LabelPrinted),
        "ibvs" => {
            if !(ibvs_side.is_finite() && ibvs_side > 0.0) {
                return Err(format!("ibvs_side is {ibvs_side}; expected a finite square side > 0 m"));
            }
            let kind: Interaction = interaction.parse().map_err(|e: GeometryError| e.to_string())?;
            Ok(Box::new(IbvsController::on_scene(scene, ibvs_side, lambda, kind)))
        }
        other => Err(format!("controller is '{other}'; expected one of {ORACLES:?}")),
    }
}

/// Everything a controller may look at in one step.
pub struct Observation<'a> {
    /// Step index (0 before the first command).
    pub step: usize,
    /// Ground-truth world-frame camera pose `wTc`.
    pub camera_pose: &'a Mat4,
    /// Ground-truth desired camera pose.
    pub desired_pose: &'a Mat4,
    /// Current image, `height×width×3` RGB.
    pub image: &'a [u8],
    /// Desired image, same size.
    pub desired_image: &'a [u8],
    /// Image width, px.
    pub width: usize,
    /// Image height, px.
    pub height: usize,
    /// Camera intrinsics.
    pub k: &'a Mat3,
}

/// Picks the camera twist `(v, ω)` in the current camera frame.
pub trait Controller {
    /// A short name for logs and tables.
    fn name(&self) -> String;
    /// The twist for this step; an error stops the episode with `invalid_command`.
    fn command(&mut self, obs: &Observation<'_>) -> Result<Vec6, String>;
}

/// Which pose-based law an oracle runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PoseLaw {
    /// Seed 001 eq. 15.
    Pbvs,
    /// The project's label law (seed 000 Alg. 3 with the sign correction): the dataset's labels.
    Label,
    /// Seed 000 Alg. 3 exactly as printed, which drives the camera away (`shared/CONVENTIONS.md`).
    LabelPrinted,
}

/// An oracle controller on ground-truth poses.
pub struct PoseController {
    law: PoseLaw,
    lambda: f64,
}

impl PoseController {
    /// A PBVS or label-law oracle with gain `lambda`.
    pub fn new(law: PoseLaw, lambda: f64) -> Self {
        PoseController { law, lambda }
    }
}

impl Controller for PoseController {
    fn name(&self) -> String {
        match self.law {
            PoseLaw::Pbvs => "pbvs".into(),
            PoseLaw::Label => "label".into(),
            PoseLaw::LabelPrinted => "label-printed".into(),
        }
    }

    fn command(&mut self, obs: &Observation<'_>) -> Result<Vec6, String> {
        Ok(match self.law {
            PoseLaw::Pbvs => pbvs::pbvs_velocity(obs.camera_pose, obs.desired_pose, self.lambda),
            PoseLaw::Label => label_law::label_velocity(obs.camera_pose, obs.desired_pose, self.lambda),
            PoseLaw::LabelPrinted => label_law::label_velocity_printed(obs.camera_pose, obs.desired_pose, self.lambda),
        })
    }
}

/// IBVS on the four corners of a virtual square lying on the scene plane (ViSP's
/// `tutorial-ibvs-4pts`): the points are projected with the ground-truth poses.
pub struct IbvsController {
    corners: [Vec3; 4],
    lambda: f64,
    interaction: Interaction,
}

impl IbvsController {
    /// Corners of a square of side `side` centred on `centre` in the plane with unit normal `normal`.
    pub fn square(centre: Vec3, normal: Vec3, side: f64, lambda: f64, interaction: Interaction) -> Self {
        let n = normal.normalize();
        let helper = if n.x.abs() < 0.9 { Vec3::x() } else { Vec3::y() };
        let a = n.cross(&helper).normalize() * (side / 2.0);
        let b = n.cross(&a);
        let corners = [centre - a - b, centre + a - b, centre + a + b, centre - a + b];
        IbvsController { corners, lambda, interaction }
    }

    /// The square of side `side` centred where the reference optical axis meets the scene
    /// ([`SceneView::target`]).
    pub fn on_scene(scene: &dyn SceneView, side: f64, lambda: f64, interaction: Interaction) -> Self {
        let (centre, normal) = scene.target();
        Self::square(centre, normal, side, lambda, interaction)
    }

    /// Normalized coordinates and depths of the corners seen from `w_t_c`.
    fn project(&self, w_t_c: &Mat4) -> Result<(Vec<[f64; 2]>, Vec<f64>), String> {
        let c_t_w = inverse(w_t_c);
        let (r, t) = (rotation(&c_t_w), translation(&c_t_w));
        let mut points = Vec::with_capacity(4);
        let mut depths = Vec::with_capacity(4);
        for p in &self.corners {
            let q = r * p + t;
            if q.z <= 1e-6 {
                return Err(format!("IBVS target point {:?} is behind the camera (depth {:.4} m)", p.as_slice(), q.z));
            }
            points.push([q.x / q.z, q.y / q.z]);
            depths.push(q.z);
        }
        Ok((points, depths))
    }
}

impl Controller for IbvsController {
    fn name(&self) -> String {
        "ibvs".into()
    }

    fn command(&mut self, obs: &Observation<'_>) -> Result<Vec6, String> {
        let (s, z) = self.project(obs.camera_pose)?;
        let (sd, zd) = self.project(obs.desired_pose)?;
        ibvs_velocity(&s, &sd, &z, Some(&zd), self.lambda, self.interaction).map_err(|e| e.to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use fusionservo_core::se3::{integrate_twist, pose_to_matrix};
    use fusionservo_vision::planar_scene::PlanarScene;

    fn observe<'a>(pose: &'a Mat4, desired: &'a Mat4, k: &'a Mat3) -> Observation<'a> {
        Observation { step: 0, camera_pose: pose, desired_pose: desired, image: &[], desired_image: &[], width: 0, height: 0, k }
    }

    #[test]
    fn square_corners_lie_on_the_plane() {
        let c = IbvsController::square(Vec3::new(0.1, 0.2, 0.0), Vec3::z(), 0.2, 0.5, Interaction::Current);
        for p in &c.corners {
            assert!(p.z.abs() < 1e-15);
        }
        assert!(((c.corners[0] - c.corners[1]).norm() - 0.2).abs() < 1e-12);
        assert!(((c.corners[0] - c.corners[2]).norm() - 0.2 * 2f64.sqrt()).abs() < 1e-12);
    }

    #[test]
    fn oracles_converge_on_a_free_camera() {
        let desired = pose_to_matrix(&Vec6::new(0.0, 0.0, 0.75, std::f64::consts::PI, 0.0, 0.0));
        let k = Mat3::identity();
        let mut controllers: Vec<Box<dyn Controller>> = vec![
            Box::new(PoseController::new(PoseLaw::Pbvs, 1.0)),
            Box::new(PoseController::new(PoseLaw::Label, 1.0)),
            Box::new(IbvsController::square(Vec3::zeros(), Vec3::z(), 0.2, 1.0, Interaction::Current)),
        ];
        for c in controllers.iter_mut() {
            let mut t = pose_to_matrix(&Vec6::new(0.03, -0.02, 0.7, 3.0, 0.1, 0.2));
            for _ in 0..2000 {
                let v = c.command(&observe(&t, &desired, &k)).unwrap();
                t = integrate_twist(&t, &v, 0.01);
            }
            let d = inverse(&t) * desired;
            assert!(translation(&d).norm() < 1e-6, "{} did not converge", c.name());
        }
    }

    #[test]
    fn ibvs_refuses_points_behind_the_camera() {
        let looking_up = pose_to_matrix(&Vec6::new(0.0, 0.0, 0.75, 0.0, 0.0, 0.0));
        let k = Mat3::identity();
        let mut c = IbvsController::square(Vec3::zeros(), Vec3::z(), 0.2, 1.0, Interaction::Current);
        assert!(c.command(&observe(&looking_up, &looking_up, &k)).unwrap_err().contains("behind the camera"));
    }

    #[test]
    fn by_name_builds_every_oracle_and_explains_bad_input() {
        let k = Mat3::new(40.0, 0.0, 3.5, 0.0, 40.0, 2.5, 0.0, 0.0, 1.0);
        let reference = pose_to_matrix(&Vec6::new(0.0, 0.0, 0.75, std::f64::consts::PI, 0.0, 0.0));
        let scene = PlanarScene::new(vec![0; 8 * 6 * 3], 8, 6, k, reference, Vec3::z(), 0.0, [0; 3]).unwrap();
        let start = pose_to_matrix(&Vec6::new(0.02, -0.01, 0.7, 3.1, 0.05, 0.1));
        let mut twists = Vec::new();
        for name in ORACLES {
            let mut c = by_name(name, 0.5, &scene, IBVS_SIDE, "current").unwrap();
            assert_eq!(c.name(), name);
            twists.push(c.command(&observe(&start, &reference, &k)).unwrap());
        }
        // The printed label law is the project's with both signs flipped (CONVENTIONS).
        assert_eq!(twists[2], -twists[1]);
        assert!(by_name("pid", 0.5, &scene, IBVS_SIDE, "current").map(|c| c.name()).unwrap_err().contains("expected one of"));
        assert!(by_name("pbvs", -1.0, &scene, IBVS_SIDE, "current").map(|c| c.name()).unwrap_err().contains("lambda is -1"));
        assert!(by_name("ibvs", 0.5, &scene, 0.0, "current").map(|c| c.name()).unwrap_err().contains("ibvs_side"));
        assert!(by_name("ibvs", 0.5, &scene, IBVS_SIDE, "both").map(|c| c.name()).unwrap_err().contains("interaction"));
    }
}
