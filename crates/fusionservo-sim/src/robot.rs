//! What the servo loop drives: something that carries the camera and moves it by a camera-frame
//! twist — a ViSP-style free-flying camera, or a kinematic UR5 with the camera on its flange.

use crate::collision::{CollisionConfig, CollisionWorld};
use crate::ur5::{dls, inverse_solutions, seeds_for, jacobian_of_frames, joint_frames, manipulability, IkOptions};
use fusionservo_core::se3::{check_rigid, integrate_twist, inverse, rotation, translation};
use fusionservo_core::{Mat4, Vec3, Vec6};
use serde::{Deserialize, Serialize};
use std::f64::consts::{PI, TAU};

/// Why a robot refused a step; it did not move.
#[derive(Debug, Clone, PartialEq)]
pub enum RobotStop {
    /// A joint would leave its range. A non-finite command (NaN or infinite twist or dt, or a
    /// negative dt) is refused this way too: its joint targets are not valid joint positions.
    JointLimit(String),
    /// The arm or the camera would touch the table or another link.
    Collision(String),
    /// The arm would come too close to a kinematic singularity.
    Singularity(String),
}

/// Something that carries the camera.
pub trait Robot: Send {
    /// World-frame camera pose wTc (OpenCV camera frame).
    fn camera_pose(&self) -> Mat4;
    /// Joint positions, for an arm.
    fn joints(&self) -> Option<[f64; 6]>;
    /// Moves the camera by `twist` (v, ω in the CURRENT CAMERA frame) for `dt` seconds.
    /// Returns the joint velocities used (arm) or None (free camera). On Err nothing moved.
    fn step(&mut self, twist: &Vec6, dt: f64) -> Result<Option<[f64; 6]>, RobotStop>;
}

/// Refuses a non-finite twist or a negative or non-finite `dt` (see [`RobotStop::JointLimit`]).
fn check_command(twist: &Vec6, dt: f64) -> Result<(), RobotStop> {
    if twist.iter().all(|x| x.is_finite()) && dt.is_finite() && dt >= 0.0 {
        return Ok(());
    }
    Err(RobotStop::JointLimit(format!(
        "command must be a finite twist and a finite dt ≥ 0, got twist {:?}, dt {dt}",
        twist.as_slice()
    )))
}

/// ViSP-style free-flying camera (`vpSimulatorCamera`): `wTc ← wTc·exp(dt·ξ^)`; saturating the
/// twist is the loop's job. A non-finite command is refused like an arm's
/// ([`RobotStop::JointLimit`]) and leaves the pose unchanged.
#[derive(Debug, Clone, PartialEq)]
pub struct FreeCamera {
    w_t_c: Mat4,
}

impl FreeCamera {
    /// A free camera at the world-frame pose `w_t_c`.
    pub fn new(w_t_c: Mat4) -> Self {
        Self { w_t_c }
    }
}

impl Robot for FreeCamera {
    fn camera_pose(&self) -> Mat4 {
        self.w_t_c
    }

    fn joints(&self) -> Option<[f64; 6]> {
        None
    }

    fn step(&mut self, twist: &Vec6, dt: f64) -> Result<Option<[f64; 6]>, RobotStop> {
        check_command(twist, dt)?;
        self.w_t_c = integrate_twist(&self.w_t_c, twist, dt);
        Ok(None)
    }
}

/// What carries the camera, by name: `ur5` or `free`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RobotKind {
    /// A kinematic UR5 ([`Ur5Arm`]), put at the start pose by inverse kinematics.
    #[default]
    Ur5,
    /// A ViSP-style free-flying camera ([`FreeCamera`]).
    Free,
}

impl std::str::FromStr for RobotKind {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "ur5" => Ok(RobotKind::Ur5),
            "free" => Ok(RobotKind::Free),
            other => Err(format!("robot is '{other}'; expected 'ur5' or 'free'")),
        }
    }
}

impl RobotKind {
    /// A robot of this kind with its camera at `start` (world frame); a UR5 uses `ur5`.
    pub fn build(self, start: &Mat4, ur5: &Ur5Config) -> Result<Box<dyn Robot>, String> {
        Ok(match self {
            RobotKind::Free => {
                check_rigid(start).map_err(|e| format!("camera pose: {e}"))?;
                Box::new(FreeCamera::new(*start))
            }
            RobotKind::Ur5 => Box::new(Ur5Arm::at_camera_pose(start, ur5.clone())?),
        })
    }
}

/// A robot by name (`ur5` or `free`, see [`RobotKind`]) with its camera at `start`.
pub fn by_name(name: &str, start: &Mat4, ur5: &Ur5Config) -> Result<Box<dyn Robot>, String> {
    name.parse::<RobotKind>()?.build(start, ur5)
}

/// Height of the UR5 base above the scene's plane (world z = 0) in the default set-up (m).
///
/// A camera looking straight down from world z = 0.746 with the flange 0.05 m behind it is out of
/// the UR5's reach from a base on that plane 0.651 m away (the wrist centre would sit 0.79 m above
/// the shoulder, beyond a2 + a3 = 0.817 m with that horizontal offset): raised by 0.5 m on a
/// pedestal, the base reaches every pose of the dataset's ±0.1/±0.1/±0.15 m box with
/// manipulability ≥ 0.01.
pub const DEFAULT_BASE_HEIGHT: f64 = 0.5;

/// The default `flangeTcamera`: camera axes = flange axes (the camera looks along the tool axis
/// z), camera origin 0.05 m out along the flange z.
pub fn default_hand_eye() -> Mat4 {
    let mut hand_eye = Mat4::identity();
    hand_eye[(2, 3)] = 0.05;
    hand_eye
}

/// A UR5 carrying the camera: kinematics, limits and collision geometry.
#[derive(Debug, Clone, PartialEq)]
pub struct Ur5Config {
    /// `wTbase`. Default: translation (0.46224, 0.45865, [`DEFAULT_BASE_HEIGHT`]), identity
    /// rotation, so the scene's reference camera (world (0, 0, 0.746), looking down) sits at seed
    /// 000's reference x, y (−0.46224, −0.45865) in the base frame, 0.246 m above the base.
    pub base: Mat4,
    /// `flangeTcamera`, where the camera and its collision box ride. Default: [`default_hand_eye`].
    pub hand_eye: Mat4,
    /// Lower joint limits (rad). Default −2π (CONVENTIONS).
    pub joint_min: [f64; 6],
    /// Upper joint limits (rad). Default 2π.
    pub joint_max: [f64; 6],
    /// Largest joint speed (rad/s); a faster q̇ is scaled down as a whole, keeping the camera's
    /// direction of motion. Default π (CONVENTIONS).
    pub joint_speed_max: f64,
    /// DLS damping μ. Default 0.01: the rates are biased by μ²/(σ² + μ²), under 1 % for the
    /// Jacobian's singular values σ > 0.1 around the working poses, and bounded by |ξ|/(2μ) = 50·|ξ|
    /// at a singularity.
    pub damping: f64,
    /// Smallest manipulability |det J| a step may reach. Default 1e-3: about 1 % of the value at
    /// the default reference pose (≈ 0.1), where the weakest singular value is a few millimetres
    /// per radian and DLS no longer follows the commanded twist.
    pub min_manipulability: f64,
    /// Collision geometry in the base frame. Default: [`CollisionConfig::default`] with the table
    /// at the scene's plane, `table_height = −DEFAULT_BASE_HEIGHT` (the pedestal is not modelled).
    pub collision: CollisionConfig,
}

impl Default for Ur5Config {
    fn default() -> Self {
        let collision = CollisionConfig { table_height: -DEFAULT_BASE_HEIGHT, ..CollisionConfig::default() };
        let mut base = Mat4::identity();
        base[(0, 3)] = 0.46224;
        base[(1, 3)] = 0.45865;
        base[(2, 3)] = DEFAULT_BASE_HEIGHT;
        Self {
            base,
            hand_eye: default_hand_eye(),
            joint_min: [-TAU; 6],
            joint_max: [TAU; 6],
            joint_speed_max: PI,
            damping: 0.01,
            min_manipulability: 1e-3,
            collision,
        }
    }
}

impl Ur5Config {
    /// Checks that the transforms are rigid, the limits ordered and finite, the speed limit
    /// positive, the damping and manipulability floor ≥ 0, and the collision geometry valid.
    pub fn validate(&self) -> Result<(), String> {
        check_rigid(&self.base).map_err(|e| format!("UR5 base transform: {e}"))?;
        check_rigid(&self.hand_eye).map_err(|e| format!("UR5 hand-eye transform: {e}"))?;
        for i in 0..6 {
            let (lo, hi) = (self.joint_min[i], self.joint_max[i]);
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(format!("joint {} limits must be finite with min < max, got [{lo}, {hi}]", i + 1));
            }
        }
        if !(self.joint_speed_max.is_finite() && self.joint_speed_max > 0.0) {
            return Err(format!("joint speed limit must be finite and > 0, got {}", self.joint_speed_max));
        }
        if !(self.damping.is_finite() && self.damping >= 0.0) {
            return Err(format!("DLS damping must be finite and ≥ 0, got {}", self.damping));
        }
        if !(self.min_manipulability.is_finite() && self.min_manipulability >= 0.0) {
            return Err(format!("manipulability floor must be finite and ≥ 0, got {}", self.min_manipulability));
        }
        self.collision.validate()
    }

    /// The first joint outside its limits, as a message.
    fn limit_violation(&self, q: &[f64; 6]) -> Option<String> {
        (0..6).find(|&i| !(self.joint_min[i] <= q[i] && q[i] <= self.joint_max[i])).map(|i| {
            format!(
                "joint {} at {} rad, outside its range [{}, {}]",
                i + 1,
                q[i],
                self.joint_min[i],
                self.joint_max[i]
            )
        })
    }

    /// `q` with each joint moved by a multiple of 2π into its limits, if possible.
    fn fit_to_limits(&self, q: &[f64; 6]) -> Option<[f64; 6]> {
        let mut out = *q;
        for i in 0..6 {
            let (lo, hi) = (self.joint_min[i], self.joint_max[i]);
            out[i] = [q[i], q[i] - TAU, q[i] + TAU].into_iter().find(|x| lo <= *x && *x <= hi)?;
        }
        Some(out)
    }
}

/// A kinematic UR5 with the camera on its flange (seed 000's eye-in-hand set-up).
#[derive(Debug)]
pub struct Ur5Arm {
    config: Ur5Config,
    q: [f64; 6],
    /// [`joint_frames`] of `q`, kept for the next step's Jacobian.
    frames: [Mat4; 7],
    w_t_c: Mat4,
    world: CollisionWorld,
}

impl Ur5Arm {
    /// An arm whose camera is at `w_t_c` (world frame), found by IK from several seeds, choosing the
    /// collision-free solution with the best manipulability; an error if none exists.
    pub fn at_camera_pose(w_t_c: &Mat4, config: Ur5Config) -> Result<Self, String> {
        config.validate()?;
        check_rigid(w_t_c).map_err(|e| format!("camera pose: {e}"))?;
        let target = inverse(&config.base) * w_t_c * inverse(&config.hand_eye);
        let mut world = CollisionWorld::new(&config.collision, &config.hand_eye)?;
        let solutions = inverse_solutions(&target, &seeds_for(&target), &IkOptions::default());
        let mut rejected = Vec::new();
        for q in &solutions {
            let Some(q) = config.fit_to_limits(q) else {
                rejected.push(format!("{q:.3?}: outside the joint limits"));
                continue;
            };
            if let Some(hit) = world.check(&q) {
                rejected.push(format!("{q:.3?}: {hit}"));
                continue;
            }
            let m = manipulability(&q);
            if m < config.min_manipulability {
                rejected.push(format!("{q:.3?}: manipulability {m:.2e} below {:.2e}", config.min_manipulability));
                continue;
            }
            return Ok(Self::assemble(config, q, world));
        }
        let p = translation(w_t_c);
        Err(format!(
            "no usable UR5 configuration puts the camera at world ({:.4}, {:.4}, {:.4}) m: \
             {} IK solutions{}{}; expected a pose the arm reaches collision-free with manipulability ≥ {:.1e}",
            p.x,
            p.y,
            p.z,
            solutions.len(),
            if rejected.is_empty() { "" } else { ", rejected: " },
            rejected.join("; "),
            config.min_manipulability
        ))
    }

    /// An arm at joint positions `q`, which must be finite and within the limits. A colliding or
    /// singular `q` is accepted (CONVENTIONS' test poses include both); [`Self::collision`] tells,
    /// and [`Robot::step`] refuses every move that stays in collision or below the manipulability
    /// floor.
    pub fn with_joints(q: [f64; 6], config: Ur5Config) -> Result<Self, String> {
        config.validate()?;
        if let Some(v) = config.limit_violation(&q) {
            return Err(format!("start configuration: {v}"));
        }
        let world = CollisionWorld::new(&config.collision, &config.hand_eye)?;
        Ok(Self::assemble(config, q, world))
    }

    fn assemble(config: Ur5Config, q: [f64; 6], world: CollisionWorld) -> Self {
        let frames = joint_frames(&q);
        let w_t_c = Self::camera_of(&config, &frames[6]);
        Self { config, q, frames, w_t_c, world }
    }

    /// `wTc = wTbase · baseTflange · flangeTcamera`.
    fn camera_of(config: &Ur5Config, b_t_f: &Mat4) -> Mat4 {
        config.base * b_t_f * config.hand_eye
    }

    /// Manipulability |det J| at the current joints.
    pub fn manipulability(&self) -> f64 {
        manipulability(&self.q)
    }

    /// The first colliding pair at the current joints, or None.
    pub fn collision(&mut self) -> Option<String> {
        self.world.check(&self.q)
    }

    /// The arm's configuration.
    pub fn config(&self) -> &Ur5Config {
        &self.config
    }

    /// Joint rates for a camera twist `(v, ω)` in the current camera frame: the twist becomes the
    /// flange twist in the base frame (ω rotated by baseRcamera; v rotated, then moved from the
    /// camera origin to the flange origin by `v_f = v_c + ω × (p_f − p_c)`), then DLS, then the
    /// whole vector is scaled down to the speed limit.
    fn joint_rates(&self, twist: &Vec6) -> Vec6 {
        let frames = &self.frames;
        let b_t_f = frames[6];
        let b_t_c = b_t_f * self.config.hand_eye;
        let r = rotation(&b_t_c);
        let w = r * Vec3::new(twist[3], twist[4], twist[5]);
        let v_c = r * Vec3::new(twist[0], twist[1], twist[2]);
        let v_f = v_c + w.cross(&(translation(&b_t_f) - translation(&b_t_c)));
        let qd = dls(&jacobian_of_frames(frames), &Vec6::new(v_f.x, v_f.y, v_f.z, w.x, w.y, w.z), self.config.damping);
        let fastest = qd.amax();
        if fastest > self.config.joint_speed_max {
            qd * (self.config.joint_speed_max / fastest)
        } else {
            qd
        }
    }
}

impl Robot for Ur5Arm {
    fn camera_pose(&self) -> Mat4 {
        self.w_t_c
    }

    fn joints(&self) -> Option<[f64; 6]> {
        Some(self.q)
    }

    /// Camera twist → joint rates ([`Ur5Arm`]'s DLS and speed limit), `q' = q + dt·q̇`; refuses,
    /// without moving, a non-finite command, a joint limit, a collision at `q'`, or `q'` below the
    /// manipulability floor, in that order.
    fn step(&mut self, twist: &Vec6, dt: f64) -> Result<Option<[f64; 6]>, RobotStop> {
        check_command(twist, dt)?;
        let qd: [f64; 6] = self.joint_rates(twist).into();
        let next: [f64; 6] = std::array::from_fn(|i| self.q[i] + dt * qd[i]);
        if let Some(v) = self.config.limit_violation(&next) {
            return Err(RobotStop::JointLimit(format!("step refused: {v}")));
        }
        // One forward kinematics of `q'` for the collision check, the manipulability and the camera.
        let frames = joint_frames(&next);
        if let Some(hit) = self.world.check_frames(&next, &frames) {
            return Err(RobotStop::Collision(format!("step refused: {hit}")));
        }
        let m = jacobian_of_frames(&frames).determinant().abs(); // `manipulability(&next)`
        if m < self.config.min_manipulability {
            return Err(RobotStop::Singularity(format!(
                "step refused: manipulability would fall to {m:.3e}, below the floor {:.1e}",
                self.config.min_manipulability
            )));
        }
        self.q = next;
        self.frames = frames;
        self.w_t_c = Self::camera_of(&self.config, &frames[6]);
        Ok(Some(qd))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ur5::forward;
    use fusionservo_core::pbvs::pbvs_velocity;
    use fusionservo_core::se3::{from_parts, pose_to_matrix};
    use fusionservo_core::{so3, Mat3};
    use std::f64::consts::FRAC_PI_2;

    /// The scene's reference camera: world (0, 0, 0.746), looking down (R = Rx(π)).
    fn reference() -> Mat4 {
        from_parts(&Mat3::new(1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0), &Vec3::new(0.0, 0.0, 0.746))
    }

    fn bare_config() -> Ur5Config {
        Ur5Config { base: Mat4::identity(), hand_eye: Mat4::identity(), ..Ur5Config::default() }
    }

    /// Deterministic uniform numbers in [−1, 1) (xorshift64).
    fn uniform(state: &mut u64) -> f64 {
        *state ^= *state << 13;
        *state ^= *state >> 7;
        *state ^= *state << 17;
        (*state >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    }

    fn errors(a: &Mat4, b: &Mat4) -> (f64, f64) {
        let d = inverse(a) * b;
        (translation(&d).norm(), so3::angle(&rotation(&d)))
    }

    #[test]
    fn conventions_vectors_through_the_arm() {
        for q in [[0.0; 6], [0.0, -FRAC_PI_2, 0.0, -FRAC_PI_2, 0.0, 0.0], [0.1, -0.5, 1.0, -0.3, 0.7, 1.2]] {
            let arm = Ur5Arm::with_joints(q, bare_config()).unwrap();
            assert!((arm.camera_pose() - forward(&q)).amax() < 1e-12);
            assert_eq!(arm.joints(), Some(q));
        }
        let t = Ur5Arm::with_joints([0.1, -0.5, 1.0, -0.3, 0.7, 1.2], bare_config()).unwrap().camera_pose();
        assert!((translation(&t) - Vec3::new(-0.72943289, -0.246148004, 0.001563613)).amax() < 1e-6);
    }

    #[test]
    fn at_camera_pose_reaches_the_reference_with_good_manipulability() {
        let config = Ur5Config::default();
        let floor = config.min_manipulability;
        let mut arm = Ur5Arm::at_camera_pose(&reference(), config).unwrap();
        let (dt, dr) = errors(&arm.camera_pose(), &reference());
        assert!(dt < 1e-9 && dr < 1e-9, "{dt} m, {dr} rad");
        assert!(arm.manipulability() > 20.0 * floor, "{}", arm.manipulability());
        assert_eq!(arm.collision(), None);
    }

    #[test]
    fn at_camera_pose_explains_an_unreachable_pose() {
        let far = from_parts(&Mat3::identity(), &Vec3::new(3.0, 0.0, 0.5));
        let err = Ur5Arm::at_camera_pose(&far, Ur5Config::default()).unwrap_err();
        assert!(err.contains("0 IK solutions"), "{err}");
    }

    #[test]
    fn pbvs_converges_from_twenty_starts_near_the_reference() {
        let desired = reference();
        let mut state = 0x5eed_0006_u64;
        for start in 0..20 {
            let offset = Vec6::from_fn(|i, _| uniform(&mut state) * if i < 3 { 0.05 } else { 0.15 });
            let w_t_c = desired * pose_to_matrix(&offset);
            let mut arm = Ur5Arm::at_camera_pose(&w_t_c, Ur5Config::default()).unwrap();
            for _ in 0..500 {
                let twist = pbvs_velocity(&arm.camera_pose(), &desired, 0.5);
                arm.step(&twist, 0.04).unwrap_or_else(|e| panic!("start {start}: {e:?}"));
            }
            let (dt, dr) = errors(&arm.camera_pose(), &desired);
            assert!(dt < 1e-4 && dr < 0.01f64.to_radians(), "start {start}: {dt} m, {} deg", dr.to_degrees());
        }
    }

    #[test]
    fn joint_limit_stop_leaves_the_arm_in_place() {
        let mut config = Ur5Config::default();
        let q = Ur5Arm::at_camera_pose(&reference(), config.clone()).unwrap().q;
        config.joint_min[0] = q[0] - 1e-3;
        config.joint_max[0] = q[0] + 1e-3;
        let mut arm = Ur5Arm::with_joints(q, config).unwrap();
        let before = arm.camera_pose();
        // 1 cm along world x, partly tangential around the base axis: joint 1 turns by ~0.01 rad.
        let err = arm.step(&Vec6::new(0.1, 0.0, 0.0, 0.0, 0.0, 0.0), 0.1).unwrap_err();
        assert!(matches!(err, RobotStop::JointLimit(ref m) if m.contains("joint 1")), "{err:?}");
        assert_eq!((arm.camera_pose(), arm.joints()), (before, Some(q)));
    }

    /// Descends a camera looking down 0.15 m above the table at 5 cm/s until the arm refuses a
    /// step; returns the refusal and the camera height of the last accepted step.
    fn descend_to_the_table(hand_eye: Mat4) -> (RobotStop, f64) {
        let config = Ur5Config { base: Mat4::identity(), hand_eye, collision: CollisionConfig::default(), ..Ur5Config::default() };
        let low = from_parts(&rotation(&reference()), &Vec3::new(-0.45, -0.2, 0.15));
        let mut arm = Ur5Arm::at_camera_pose(&low, config).unwrap();
        let down = Vec6::new(0.0, 0.0, 0.05, 0.0, 0.0, 0.0);
        let (mut before, mut q) = (arm.camera_pose(), arm.joints());
        let err = loop {
            match arm.step(&down, 0.04) {
                Ok(_) => (before, q) = (arm.camera_pose(), arm.joints()),
                Err(e) => break e,
            }
        };
        assert_eq!((arm.camera_pose(), arm.joints()), (before, q), "a refused step leaves the arm in place");
        (err, translation(&before).z)
    }

    #[test]
    fn collision_stop_names_the_table_and_leaves_the_arm_in_place() {
        let margin = CollisionConfig::default().margin;
        let (err, z) = descend_to_the_table(default_hand_eye());
        assert!(matches!(err, RobotStop::Collision(ref m) if m.contains("the camera hits the table")), "{err:?}");
        // The camera box's front face is the camera origin: it stopped one 2 mm step above the margin.
        assert!(z >= margin && z < margin + 0.0021, "stopped at {z} m");
    }

    #[test]
    fn a_custom_hand_eye_carries_the_camera_and_its_collision_box() {
        // Camera 0.12 m out along the flange z and turned 90° about it: the camera pose follows,
        // and the camera box rides on it, so the descent still stops with the camera at the margin
        // (a box left on the default 0.05 m mount would let the camera sink 7 cm into the table).
        let mut hand_eye = from_parts(&so3::exp(&Vec3::new(0.0, 0.0, FRAC_PI_2)), &Vec3::zeros());
        hand_eye[(2, 3)] = 0.12;
        let arm = Ur5Arm::at_camera_pose(&reference(), Ur5Config { hand_eye, ..Ur5Config::default() }).unwrap();
        let (dt, dr) = errors(&arm.camera_pose(), &reference());
        assert!(dt < 1e-9 && dr < 1e-9, "{dt} m, {dr} rad");
        let flange = Ur5Config::default().base * forward(&arm.q);
        assert!((flange * hand_eye - arm.camera_pose()).amax() < 1e-12);
        let margin = CollisionConfig::default().margin;
        let (err, z) = descend_to_the_table(hand_eye);
        assert!(matches!(err, RobotStop::Collision(ref m) if m.contains("the camera hits the table")), "{err:?}");
        assert!(z >= margin && z < margin + 0.0021, "stopped at {z} m");
    }

    #[test]
    fn singularity_stop_and_non_finite_commands_leave_the_arm_in_place() {
        let start = Ur5Arm::at_camera_pose(&reference(), Ur5Config::default()).unwrap();
        let config = Ur5Config { min_manipulability: 2.0 * start.manipulability(), ..Ur5Config::default() };
        let q = start.q;
        let mut arm = Ur5Arm::with_joints(q, config).unwrap();
        let before = arm.camera_pose();
        let err = arm.step(&Vec6::new(0.01, 0.0, 0.0, 0.0, 0.0, 0.0), 0.04).unwrap_err();
        assert!(matches!(err, RobotStop::Singularity(_)), "{err:?}");
        for (twist, dt) in [(Vec6::repeat(f64::NAN), 0.04), (Vec6::zeros(), f64::INFINITY), (Vec6::zeros(), -0.04)] {
            assert!(matches!(arm.step(&twist, dt), Err(RobotStop::JointLimit(_))));
        }
        assert_eq!((arm.camera_pose(), arm.joints()), (before, Some(q)));
    }

    #[test]
    fn speed_limit_scales_the_whole_rate_vector() {
        let mut arm = Ur5Arm::at_camera_pose(&reference(), Ur5Config::default()).unwrap();
        let slow = Vec6::new(0.01, -0.02, 0.01, 0.0, 0.02, 0.03);
        let slow_rates = arm.joint_rates(&slow);
        let fast_rates: Vec6 = arm.step(&(slow * 1000.0), 0.001).unwrap().unwrap().into();
        assert!((fast_rates.amax() - PI).abs() < 1e-12);
        assert!((fast_rates.normalize() - slow_rates.normalize()).norm() < 1e-9);
    }

    #[test]
    fn arm_step_follows_the_commanded_camera_twist() {
        let mut arm = Ur5Arm::at_camera_pose(&reference(), Ur5Config::default()).unwrap();
        let twist = Vec6::new(0.02, -0.01, 0.03, 0.05, -0.04, 0.1);
        let before = arm.camera_pose();
        let dt = 1e-4;
        arm.step(&twist, dt).unwrap();
        let expected = integrate_twist(&before, &twist, dt);
        let (et, er) = errors(&arm.camera_pose(), &expected);
        // First order in dt plus the μ²/σ² damping bias on a 3.3e-6 m, 1.2e-5 rad move.
        assert!(et < 1e-7 && er < 2e-7, "{et} m, {er} rad");
    }

    #[test]
    fn free_camera_step_is_the_se3_exponential() {
        let start = pose_to_matrix(&Vec6::new(0.1, -0.2, 0.7, 3.0, 0.1, -0.4));
        let twist = Vec6::new(0.05, -0.02, 0.1, 0.2, -0.1, 0.3);
        let mut cam = FreeCamera::new(start);
        assert_eq!(cam.step(&twist, 0.04), Ok(None));
        assert_eq!(cam.camera_pose(), integrate_twist(&start, &twist, 0.04));
        assert_eq!(cam.joints(), None);
        assert!(cam.step(&Vec6::repeat(f64::NAN), 0.04).is_err());
        assert_eq!(cam.camera_pose(), integrate_twist(&start, &twist, 0.04));
    }

    #[test]
    fn bad_configs_are_explained() {
        let config = Ur5Config { joint_speed_max: 0.0, ..Ur5Config::default() };
        assert!(Ur5Arm::with_joints([0.0; 6], config).unwrap_err().contains("speed"));
        let mut sheared = default_hand_eye();
        sheared[(0, 1)] = 0.2;
        let config = Ur5Config { hand_eye: sheared, ..Ur5Config::default() };
        assert!(Ur5Arm::with_joints([0.0; 6], config).unwrap_err().contains("UR5 hand-eye transform"));
        let err = Ur5Arm::with_joints([7.0, 0.0, 0.0, 0.0, 0.0, 0.0], Ur5Config::default()).unwrap_err();
        assert!(err.contains("joint 1"), "{err}");
    }
}
