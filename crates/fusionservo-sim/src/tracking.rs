//! Tracking a flange trajectory with the UR5 (seed 002 §VII.D, imitation): an IK start, then
//! damped-least-squares Newton steps from each pose's joints to the next pose's, checked at every
//! step against the tracking tolerance, the joint speed limit, the manipulability floor and the
//! rapier collision world; the joint limits are checked on the whole path, each joint shifted by
//! the multiple of 2π that fits it (the kinematics and collisions repeat every 2π per joint).
//!
//! The first failed check ends the path: the result holds the joints of every step that passed
//! and the reason, so no step beyond a failure is ever returned. With `retime`, a step whose
//! fastest joint would pass the speed limit in `dt` is given the time that joint needs at the
//! limit instead of ending the path: the poses are the same, reached later.

use crate::collision::{CollisionConfig, CollisionWorld};
use crate::robot::default_hand_eye;
use crate::ur5::{dls, inverse_solutions, seeds_for, jacobian_of_frames, joint_frames, manipulability, IkOptions};
use fusionservo_core::se3::{check_rigid, inverse, log, rotation, translation};
use fusionservo_core::{so3, Mat4, Vec3, Vec6};
use std::f64::consts::{PI, TAU};

/// Settings of [`track`]; lengths in metres, angles in radians, times in seconds.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackingConfig {
    /// Time between consecutive poses (s), for the joint speed check.
    pub dt: f64,
    /// Lower joint limits. Default −2π (CONVENTIONS).
    pub joint_min: [f64; 6],
    /// Upper joint limits. Default 2π.
    pub joint_max: [f64; 6],
    /// Largest joint speed (rad/s). Default π (CONVENTIONS).
    pub joint_speed_max: f64,
    /// Stretch a step too fast for `joint_speed_max` to the time its fastest joint needs at that
    /// speed instead of stopping there. Default false.
    pub retime: bool,
    /// DLS damping μ of the Newton steps. Default 1e-4 (as the IK's): bounded steps near a
    /// singularity, a negligible bias near a regular solution.
    pub damping: f64,
    /// Newton steps per pose. Default 20.
    pub iterations: usize,
    /// Largest flange position error a tracked step may keep (m). Default 2e-3 (issue 15).
    pub position_tolerance: f64,
    /// Largest flange rotation error a tracked step may keep (rad). Default 0.5°.
    pub rotation_tolerance: f64,
    /// Smallest manipulability |det J| a step may reach. Default 1e-3 (as `Ur5Config`'s).
    pub min_manipulability: f64,
    /// Collision geometry in the UR5 base frame.
    pub collision: CollisionConfig,
    /// `flangeTcamera` of the collision world's camera box (for imitation: the gripper's body
    /// between the flange and the grasp). Default `robot::default_hand_eye`.
    pub hand_eye: Mat4,
}

impl Default for TrackingConfig {
    fn default() -> Self {
        Self {
            dt: 1.0 / 30.0,
            joint_min: [-TAU; 6],
            joint_max: [TAU; 6],
            joint_speed_max: PI,
            retime: false,
            damping: 1e-4,
            iterations: 20,
            position_tolerance: 2e-3,
            rotation_tolerance: 0.5_f64.to_radians(),
            min_manipulability: 1e-3,
            collision: CollisionConfig::default(),
            hand_eye: default_hand_eye(),
        }
    }
}

impl TrackingConfig {
    /// Checks that every number is finite and in range and the geometry valid.
    pub fn validate(&self) -> Result<(), String> {
        let positive = [
            ("dt", self.dt),
            ("joint_speed_max", self.joint_speed_max),
            ("position_tolerance", self.position_tolerance),
            ("rotation_tolerance", self.rotation_tolerance),
        ];
        if let Some((name, x)) = positive.iter().find(|(_, x)| !(x.is_finite() && *x > 0.0)) {
            return Err(format!("tracking {name} must be finite and > 0, got {x}"));
        }
        if !(self.damping.is_finite() && self.damping >= 0.0 && self.min_manipulability.is_finite() && self.min_manipulability >= 0.0) {
            return Err(format!(
                "tracking damping and min_manipulability must be finite and ≥ 0, got {} and {}",
                self.damping, self.min_manipulability
            ));
        }
        if self.iterations == 0 {
            return Err("tracking iterations must be ≥ 1, got 0".into());
        }
        for i in 0..6 {
            let (lo, hi) = (self.joint_min[i], self.joint_max[i]);
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(format!("joint {} limits must be finite with min < max, got [{lo}, {hi}]", i + 1));
            }
        }
        check_rigid(&self.hand_eye).map_err(|e| format!("tracking hand-eye transform: {e}"))?;
        self.collision.validate()
    }
}

/// What [`track`] executed: the joints of every step that passed every check, in order from
/// the first pose, when each was reached, and why it stopped early (`None` when every pose was
/// tracked).
#[derive(Debug, Clone, PartialEq)]
pub struct Tracked {
    /// Joint positions (rad) of the tracked poses `0 … joints.len() − 1`.
    pub joints: Vec<[f64; 6]>,
    /// When each tracked pose is reached (s, the first at 0): `dt` apart, more where retimed.
    pub times: Vec<f64>,
    /// The reason the path ends before the last pose, naming the pose index.
    pub stop: Option<String>,
}

/// Position error (m) and rotation angle (rad) between two poses.
fn pose_errors(t: &Mat4, target: &Mat4) -> (f64, f64) {
    ((translation(t) - translation(target)).norm(), so3::angle(&(rotation(t).transpose() * rotation(target))))
}

/// Newton steps with DLS from `q` towards `target` (base→flange); the joints reached.
fn newton(q: &[f64; 6], target: &Mat4, config: &TrackingConfig) -> [f64; 6] {
    let mut q = *q;
    for _ in 0..config.iterations {
        let frames = joint_frames(&q);
        let (dp, dr) = pose_errors(&frames[6], target);
        if dp < 1e-10 && dr < 1e-10 {
            break;
        }
        // the body twist log(T⁻¹T*) rotated into the base frame is the flange twist of J's frame
        let e = log(&(inverse(&frames[6]) * target));
        let r = rotation(&frames[6]);
        let (v, w) = (r * Vec3::new(e[0], e[1], e[2]), r * Vec3::new(e[3], e[4], e[5]));
        let dq = dls(&jacobian_of_frames(&frames), &Vec6::new(v.x, v.y, v.z, w.x, w.y, w.z), config.damping);
        for (qi, dqi) in q.iter_mut().zip(dq.iter()) {
            *qi += dqi;
        }
    }
    q
}

/// The first failed check of the joints `q` reached for pose `index` from `previous`, if any.
fn check_step(index: usize, q: &[f64; 6], previous: &[f64; 6], target: &Mat4, config: &TrackingConfig, world: &mut CollisionWorld) -> Option<String> {
    let (dp, dr) = pose_errors(&joint_frames(q)[6], target);
    if !(dp <= config.position_tolerance && dr <= config.rotation_tolerance) {
        return Some(format!(
            "pose {index} not reached: the flange stays {:.2} mm and {:.3}° away after {} DLS steps (tolerance {:.2} mm, \
             {:.3}°): out of the arm's reach or across a singularity",
            dp * 1e3,
            dr.to_degrees(),
            config.iterations,
            config.position_tolerance * 1e3,
            config.rotation_tolerance.to_degrees()
        ));
    }
    if let Some(i) = (0..6).max_by(|&a, &b| (q[a] - previous[a]).abs().total_cmp(&(q[b] - previous[b]).abs())) {
        let speed = (q[i] - previous[i]).abs() / config.dt;
        if speed > config.joint_speed_max && !config.retime {
            return Some(format!(
                "pose {index}: joint {} would turn at {speed:.2} rad/s, above the limit {:.2} rad/s",
                i + 1,
                config.joint_speed_max
            ));
        }
    }
    let m = manipulability(q);
    if m < config.min_manipulability {
        return Some(format!("pose {index}: manipulability {m:.2e} below {:.1e} (near a singularity)", config.min_manipulability));
    }
    world.check(q).map(|hit| format!("pose {index}: {hit}"))
}

/// Follows `targets` from the start joints `q0` (which passed its checks) until a check fails.
/// Reasons name pose `index` as `first_index + index`.
fn follow(q0: [f64; 6], targets: &[Mat4], first_index: usize, config: &TrackingConfig, world: &mut CollisionWorld) -> Tracked {
    let (mut joints, mut times) = (vec![q0], vec![0.0]);
    for (index, target) in targets.iter().enumerate().skip(1) {
        let previous = joints[joints.len() - 1];
        let q = newton(&previous, target, config);
        if let Some(reason) = check_step(first_index + index, &q, &previous, target, config, world) {
            return Tracked { joints, times, stop: Some(reason) };
        }
        times.push(times[times.len() - 1] + step_time(&q, &previous, config));
        joints.push(q);
    }
    Tracked { joints, times, stop: None }
}

/// The time of the step `previous → q`: `dt`, or with `retime` what its fastest joint needs at the speed limit if longer.
fn step_time(q: &[f64; 6], previous: &[f64; 6], config: &TrackingConfig) -> f64 {
    let widest = q.iter().zip(previous).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
    if config.retime {
        config.dt.max(widest / config.joint_speed_max)
    } else {
        config.dt
    }
}

/// Shifts each joint of the path by the multiple of 2π that keeps it within its limits (the one
/// nearest the middle of the range), cutting the path at the first pose where none does.
fn fit_limits(mut tracked: Tracked, config: &TrackingConfig) -> Tracked {
    let (mut lo, mut hi) = ([f64::INFINITY; 6], [f64::NEG_INFINITY; 6]);
    let mut shift = [0.0; 6];
    for (index, q) in tracked.joints.iter().enumerate() {
        let mut next = shift;
        for i in 0..6 {
            let (l, h) = (lo[i].min(q[i]), hi[i].max(q[i]));
            let (min, max) = (config.joint_min[i], config.joint_max[i]);
            let middle = 0.5 * (min + max) - 0.5 * (l + h);
            let k0 = (middle / TAU).round();
            let fits = |k: f64| min <= l + k * TAU && h + k * TAU <= max;
            let Some(k) = [k0, k0 - 1.0, k0 + 1.0].into_iter().find(|&k| fits(k)) else {
                tracked.joints.truncate(index);
                tracked.times.truncate(index);
                tracked.stop = Some(format!(
                    "pose {index}: joint {} would sweep [{l:.3}, {h:.3}] rad, {:.3} rad, more than its range [{min:.3}, {max:.3}] \
                     holds (up to 2π shifts)",
                    i + 1,
                    h - l
                ));
                return apply(tracked, &shift);
            };
            (lo[i], hi[i], next[i]) = (l, h, k * TAU);
        }
        shift = next;
    }
    apply(tracked, &shift)
}

fn apply(mut tracked: Tracked, shift: &[f64; 6]) -> Tracked {
    for q in &mut tracked.joints {
        for (qi, s) in q.iter_mut().zip(shift) {
            *qi += s;
        }
    }
    tracked
}

/// Tracks the base→flange poses `targets` from the joints `start` (which must hold the first
/// pose): no IK search and no 2π shifts, so a closed loop can go on from where the arm stands; a
/// joint outside its limits ends the path like any other failed check. Reasons name the poses
/// from `first_index` (the index of `targets[0]` in the caller's whole path).
pub fn track_from(start: &[f64; 6], targets: &[Mat4], first_index: usize, config: &TrackingConfig) -> Result<Tracked, String> {
    check_targets(targets, config)?;
    if start.iter().any(|q| !q.is_finite()) {
        return Err(format!("start joints must be finite, got {start:?}"));
    }
    let mut world = CollisionWorld::new(&config.collision, &config.hand_eye)?;
    if let Some(why) = check_step(first_index, start, start, &targets[0], config, &mut world) {
        return Ok(Tracked { joints: Vec::new(), times: Vec::new(), stop: Some(why) });
    }
    let mut tracked = follow(*start, targets, first_index, config, &mut world);
    let outside = |q: &[f64; 6]| (0..6).find(|&i| !(config.joint_min[i] <= q[i] && q[i] <= config.joint_max[i]));
    if let Some((index, i)) = tracked.joints.iter().enumerate().find_map(|(k, q)| outside(q).map(|i| (k, i))) {
        let q = tracked.joints[index][i];
        tracked.joints.truncate(index);
        tracked.times.truncate(index);
        tracked.stop = Some(format!(
            "pose {}: joint {} at {q:.3} rad leaves its range [{:.3}, {:.3}]",
            first_index + index,
            i + 1,
            config.joint_min[i],
            config.joint_max[i]
        ));
    }
    Ok(tracked)
}

fn check_targets(targets: &[Mat4], config: &TrackingConfig) -> Result<(), String> {
    config.validate()?;
    if targets.is_empty() {
        return Err("need at least one target pose, got 0".into());
    }
    for (i, t) in targets.iter().enumerate() {
        check_rigid(t).map_err(|e| format!("target pose {i}: {e}"))?;
    }
    Ok(())
}

/// Tracks the base→flange poses `targets`: every IK solution of the first pose that is
/// collision-free and above the manipulability floor is followed in turn (best manipulability
/// first) until one tracks every pose; otherwise the one that got furthest is returned with its
/// reason. An error only for invalid input (non-finite or non-rigid targets, bad settings).
pub fn track(targets: &[Mat4], config: &TrackingConfig) -> Result<Tracked, String> {
    check_targets(targets, config)?;
    let mut world = CollisionWorld::new(&config.collision, &config.hand_eye)?;
    let starts = inverse_solutions(&targets[0], &seeds_for(&targets[0]), &IkOptions::default());
    let mut rejected = Vec::new();
    let mut best: Option<Tracked> = None;
    for q in starts.iter() {
        if let Some(why) = check_step(0, q, q, &targets[0], config, &mut world) {
            rejected.push(why);
            continue;
        }
        let tracked = fit_limits(follow(*q, targets, 0, config, &mut world), config);
        if tracked.stop.is_none() {
            return Ok(tracked);
        }
        if best.as_ref().is_none_or(|b| tracked.joints.len() > b.joints.len()) {
            best = Some(tracked);
        }
    }
    Ok(best.unwrap_or_else(|| {
        let p = translation(&targets[0]);
        Tracked {
            joints: Vec::new(),
            times: Vec::new(),
            stop: Some(format!(
                "pose 0 unreachable: {} IK solutions for the flange at ({:.3}, {:.3}, {:.3}) m in the base frame{}{}",
                starts.len(),
                p.x,
                p.y,
                p.z,
                if rejected.is_empty() { "" } else { ", rejected: " },
                rejected.join("; ")
            )),
        }
    }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ur5::forward;

    const Q: [f64; 6] = [0.3, -1.2, 1.4, -1.6, -1.5, 0.2];

    fn path(n: usize, rate: f64) -> Vec<Mat4> {
        (0..n).map(|i| forward(&Q.map(|q| q + rate * i as f64))).collect()
    }

    #[test]
    fn tracks_a_reachable_path_within_the_tolerance() {
        let targets = path(50, 0.004);
        let tracked = track(&targets, &TrackingConfig::default()).unwrap();
        assert_eq!(tracked.stop, None, "{:?}", tracked.stop);
        assert_eq!(tracked.joints.len(), 50);
        for (q, t) in tracked.joints.iter().zip(&targets) {
            let (dp, dr) = pose_errors(&forward(q), t);
            assert!(dp < 1e-6 && dr < 1e-6, "{dp} {dr}");
        }
    }

    #[test]
    fn a_pose_out_of_reach_stops_the_path_there() {
        let mut targets = path(20, 0.01);
        targets[12][(0, 3)] += 1.5;
        let tracked = track(&targets, &TrackingConfig::default()).unwrap();
        assert_eq!(tracked.joints.len(), 12);
        assert!(tracked.stop.unwrap().starts_with("pose 12 not reached"));
    }

    #[test]
    fn a_fast_path_stops_at_the_speed_limit() {
        let config = TrackingConfig { dt: 0.001, ..TrackingConfig::default() };
        let tracked = track(&path(5, 0.01), &config).unwrap();
        assert_eq!(tracked.joints.len(), 1);
        assert!(tracked.stop.unwrap().contains("above the limit"));
    }

    #[test]
    fn tracking_from_given_joints_goes_on_from_them_and_stops_at_a_limit() {
        let targets = path(10, 0.01);
        let tracked = track_from(&Q, &targets, 0, &TrackingConfig::default()).unwrap();
        assert_eq!(tracked.stop, None);
        for (i, q) in tracked.joints.iter().enumerate() {
            assert!(q.iter().zip(Q).all(|(a, b)| (a - b - 0.01 * i as f64).abs() < 1e-6), "{q:?}");
        }
        let mut config = TrackingConfig::default();
        config.joint_max[5] = 0.245;
        let stopped = track_from(&Q, &targets, 100, &config).unwrap();
        assert_eq!(stopped.joints.len(), 5);
        assert!(stopped.stop.unwrap().starts_with("pose 105: joint 6"));
        assert!(track_from(&[f64::NAN; 6], &targets, 0, &config).is_err());
        let elsewhere = track_from(&[0.0; 6], &targets, 7, &TrackingConfig::default()).unwrap();
        assert!(elsewhere.joints.is_empty() && elsewhere.stop.unwrap().starts_with("pose 7 not reached"));
    }

    #[test]
    fn retiming_a_fast_path_tracks_it_at_the_speed_limit() {
        let config = TrackingConfig { dt: 0.001, retime: true, ..TrackingConfig::default() };
        let tracked = track(&path(5, 0.01), &config).unwrap();
        assert_eq!(tracked.stop, None);
        // every joint turns 0.01 rad per step: 0.01/π s at the limit, not the 1 ms asked for
        for w in tracked.times.windows(2) {
            assert!((w[1] - w[0] - 0.01 / PI).abs() < 1e-6, "{:?}", tracked.times);
        }
        let slow = TrackingConfig { dt: 0.1, retime: true, ..TrackingConfig::default() };
        let times = track(&path(5, 0.01), &slow).unwrap().times;
        assert!(times.iter().enumerate().all(|(i, t)| (t - 0.1 * i as f64).abs() < 1e-12), "{times:?}");
    }
}
