//! Servo episodes stepped by actions from outside, many at once: the loop of
//! [`crate::loop_step`] as a reinforcement-learning environment (Gymnasium's
//! `fusionservo/Servo-v0` and its vectorized form). Each step of each episode is one
//! [`LoopState::advance`], the same code `run_episode` runs; episodes of a batch step in parallel.

use crate::episode::{StepRecord, StopReason};
use crate::loop_step::{check_command, Goal, LoopState, StepOutcome};
use crate::robot::{Robot, RobotKind, Ur5Config};
use crate::scene_view::SceneView;
use crate::servo_loop::LoopConfig;
use fusionservo_core::{Mat4, Vec6};
use rayon::prelude::*;

/// Most episodes in one batch (a slot each, allocated up front).
pub const MAX_EPISODES: usize = 1 << 16;
/// Most bytes of the views a batch hands out per step (every episode's current image).
const MAX_IMAGE_BYTES: usize = 4 << 30;

/// The reward's scale of a pose error: 1 cm of translation counts as much as 1° of rotation
/// (the project's success tolerance).
pub const POSE_UNITS: (f64, f64) = (0.01, std::f64::consts::PI / 180.0);

/// What the reward measures; each step's reward is the decrease of that error.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Reward {
    /// `‖t‖/1 cm + θ/1°` of `cTc*` (ground truth).
    #[default]
    Pose,
    /// The RMS pixel error `√MSE` (0–255 grey levels) against the desired image: images only.
    Pixel,
}

impl std::str::FromStr for Reward {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "pose" => Ok(Reward::Pose),
            "pixel" => Ok(Reward::Pixel),
            other => Err(format!("reward is '{other}'; expected 'pose' or 'pixel'")),
        }
    }
}

impl Reward {
    /// The error of a step's state this reward decreases with.
    pub fn error(self, r: &StepRecord) -> f64 {
        match self {
            Reward::Pose => r.translation_error / POSE_UNITS.0 + r.rotation_error / POSE_UNITS.1,
            Reward::Pixel => r.pixel_mse.sqrt(),
        }
    }
}

/// Everything a batch's episodes share.
#[derive(Debug, Clone)]
pub struct EnvConfig {
    /// What carries the camera.
    pub robot: RobotKind,
    /// The UR5, when it does.
    pub ur5: Ur5Config,
    /// The loop: period, speed limits, convergence and divergence stops; `max_steps` is the step
    /// budget after which an episode is truncated.
    pub config: LoopConfig,
    /// What the reward measures.
    pub reward: Reward,
    /// An episode terminates as converged once its translation (m) and rotation (rad) errors are
    /// both below these.
    pub tolerance: (f64, f64),
}

impl EnvConfig {
    /// Checks the loop, the UR5 and the tolerance.
    pub fn validate(&self) -> Result<(), String> {
        self.config.validate()?;
        self.ur5.validate()?;
        let (t, r) = self.tolerance;
        if !(t.is_finite() && t > 0.0 && r.is_finite() && r > 0.0) {
            return Err(format!("tolerance must be two finite numbers > 0 (m, rad), got ({t}, {r})"));
        }
        Ok(())
    }
}

/// One episode's step.
#[derive(Debug, Clone, PartialEq)]
pub struct EnvStep {
    /// The state now: the new one, or the last one when the step ended the episode without moving.
    pub record: StepRecord,
    /// Decrease of the reward's error over the step (0 when nothing moved).
    pub reward: f64,
    /// The episode ended: converged (within the tolerance, or the loop's own convergence), diverged,
    /// or a stop of the robot or the view.
    pub terminated: bool,
    /// The step budget ran out (and the episode did not terminate).
    pub truncated: bool,
    /// Why it ended, if it did.
    pub stop: Option<StopReason>,
    /// What exactly stopped it (empty otherwise).
    pub detail: String,
}

struct Slot {
    robot: Box<dyn Robot>,
    state: LoopState,
    last: StepRecord,
    ended: bool,
}

impl Slot {
    fn step(&mut self, scene: &dyn SceneView, goal: &Goal, env: &EnvConfig, action: &Vec6) -> Result<EnvStep, String> {
        let before = env.reward.error(&self.last);
        let (reward, stop, detail) = match self.state.advance(scene, self.robot.as_mut(), goal, &env.config, action)? {
            StepOutcome::Moved { record, stop } => {
                let within = record.translation_error < env.tolerance.0 && record.rotation_error < env.tolerance.1;
                let stop = if within { Some(StopReason::Converged) } else { stop };
                let reward = before - env.reward.error(&record);
                self.last = record;
                (reward, stop, String::new())
            }
            StepOutcome::Stopped { reason, detail } => (0.0, Some(reason), detail),
        };
        let terminated = stop.is_some();
        let truncated = !terminated && self.state.step() >= env.config.max_steps;
        self.ended = terminated || truncated;
        let stop = if truncated { Some(StopReason::MaxSteps) } else { stop };
        Ok(EnvStep { record: self.last.clone(), reward, terminated, truncated, stop, detail })
    }
}

/// `n` episodes in one scene towards one goal, reset and stepped by index.
pub struct EnvBatch {
    env: EnvConfig,
    goal: Goal,
    slots: Vec<Option<Slot>>,
}

impl EnvBatch {
    /// `n` episodes (none started yet) towards `desired_pose`, whose view is rendered here.
    pub fn new(scene: &dyn SceneView, env: EnvConfig, desired_pose: &Mat4, n: usize) -> Result<EnvBatch, String> {
        env.validate()?;
        if n == 0 || n > MAX_EPISODES {
            return Err(format!("an environment batch holds 1 to {MAX_EPISODES} episodes, got {n}"));
        }
        let goal = Goal::render(scene, desired_pose)?;
        if n.saturating_mul(goal.image.len()) > MAX_IMAGE_BYTES {
            return Err(format!(
                "{n} episodes of {}-byte views would need {} GiB of observations per step; at most {} GiB",
                goal.image.len(),
                n.saturating_mul(goal.image.len()) >> 30,
                MAX_IMAGE_BYTES >> 30
            ));
        }
        Ok(EnvBatch { env, goal, slots: (0..n).map(|_| None).collect() })
    }

    /// Number of episodes.
    pub fn len(&self) -> usize {
        self.slots.len()
    }

    /// Always false: a batch has at least one episode.
    pub fn is_empty(&self) -> bool {
        self.slots.is_empty()
    }

    /// The desired pose and view.
    pub fn goal(&self) -> &Goal {
        &self.goal
    }

    /// The shared settings.
    pub fn config(&self) -> &EnvConfig {
        &self.env
    }

    /// The latest record of episode `i` (step 0 right after its reset), or None before its first reset.
    pub fn last(&self, i: usize) -> Option<&StepRecord> {
        self.slots.get(i)?.as_ref().map(|s| &s.last)
    }

    /// Starts episode `indices[j]` with its camera at `starts[j]` (a UR5 by IK), in parallel;
    /// returns each one's step-0 record. On an error no episode is changed.
    pub fn reset(&mut self, scene: &dyn SceneView, indices: &[usize], starts: &[Mat4]) -> Result<Vec<StepRecord>, String> {
        if indices.len() != starts.len() {
            return Err(format!("reset needs one start pose per index, got {} indices and {} poses", indices.len(), starts.len()));
        }
        let n = self.len();
        for (j, &i) in indices.iter().enumerate() {
            if i >= n || indices[..j].contains(&i) {
                return Err(format!("reset indices must be distinct and < {n}, got {indices:?}"));
            }
        }
        let (env, goal) = (&self.env, &self.goal);
        let built: Vec<Slot> = starts
            .par_iter()
            .zip(indices)
            .map(|(start, i)| {
                let robot = env.robot.build(start, &env.ur5).map_err(|e| format!("episode {i}: {e}"))?;
                let (state, last) = LoopState::start(scene, robot.as_ref(), goal, &env.config).map_err(|e| format!("episode {i}: {e}"))?;
                Ok(Slot { robot, state, last, ended: false })
            })
            .collect::<Result<_, String>>()?;
        let records = built.iter().map(|s| s.last.clone()).collect();
        for (&i, slot) in indices.iter().zip(built) {
            self.slots[i] = Some(slot);
        }
        Ok(records)
    }

    /// Steps episode `i` by `actions[i]` wherever `active[i]`, in parallel. Every active episode
    /// must have been reset and not have ended, and every active action must pass the loop's
    /// [`check_command`]: otherwise nothing moves and the error says which.
    pub fn step(&mut self, scene: &dyn SceneView, actions: &[Vec6], active: &[bool]) -> Result<Vec<Option<EnvStep>>, String> {
        let n = self.len();
        if actions.len() != n || active.len() != n {
            return Err(format!("step needs {n} actions and {n} flags, got {} and {}", actions.len(), active.len()));
        }
        for i in (0..n).filter(|&i| active[i]) {
            match &self.slots[i] {
                None => return Err(format!("episode {i} was never reset; reset it before stepping")),
                Some(s) if s.ended => return Err(format!("episode {i} has ended (terminated or truncated); reset it before stepping")),
                Some(_) => check_command(&actions[i], &self.env.config).map_err(|e| format!("action {i} rejected: {e}"))?,
            }
        }
        let (env, goal) = (&self.env, &self.goal);
        let one = |(i, slot): (usize, &mut Option<Slot>)| -> Result<Option<EnvStep>, String> {
            match slot.as_mut().filter(|_| active[i]) {
                Some(s) => s.step(scene, goal, env, &actions[i]).map(Some).map_err(|e| format!("episode {i}: {e}")),
                None => Ok(None),
            }
        };
        // Threads only for two or more episodes to step: waking them costs more than one step.
        if active.iter().filter(|&&a| a).nth(1).is_some() {
            self.slots.par_iter_mut().enumerate().map(one).collect()
        } else {
            self.slots.iter_mut().enumerate().map(one).collect()
        }
    }

    /// Copies every episode's current view into `out` (`n·height·width·3`, episode-major), on
    /// every core (64 views of 64×64 are 786 KB per step); an episode never reset gets zeros.
    pub fn write_images(&self, out: &mut [u8]) -> Result<(), String> {
        let len = self.goal.image.len();
        if out.len() != len * self.len() {
            return Err(format!("image buffer holds {} bytes, expected {}", out.len(), len * self.len()));
        }
        let views: Vec<Option<&[u8]>> = self.slots.iter().map(|s| s.as_ref().map(|s| s.state.image())).collect();
        out.par_chunks_exact_mut(len.max(1)).zip(views).for_each(|(chunk, view)| match view {
            Some(v) => chunk.copy_from_slice(v),
            None => chunk.fill(0),
        });
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::controller::{PoseController, PoseLaw};
    use crate::servo_loop::run_episode;
    use fusionservo_core::se3::pose_to_matrix;
    use fusionservo_core::{Mat3, Vec3};
    use fusionservo_vision::planar_scene::PlanarScene;

    fn scene() -> (PlanarScene, Mat4) {
        let (w, h) = (32usize, 24usize);
        let image: Vec<u8> = (0..w * h * 3).map(|i| ((i * 37) % 251) as u8).collect();
        let k = Mat3::new(30.0, 0.0, 15.5, 0.0, 30.0, 11.5, 0.0, 0.0, 1.0);
        let reference = pose_to_matrix(&Vec6::new(0.0, 0.0, 0.746, std::f64::consts::PI, 0.0, 0.0));
        (PlanarScene::new(image, w, h, k, reference, Vec3::z(), 0.0, [9, 9, 9]).unwrap(), reference)
    }

    fn start(dx: f64) -> Mat4 {
        pose_to_matrix(&Vec6::new(0.02 + dx, -0.015, 0.72, std::f64::consts::PI - 0.03, 0.02, 0.05))
    }

    fn env(robot: RobotKind, max_steps: usize) -> EnvConfig {
        EnvConfig {
            robot,
            ur5: Ur5Config::default(),
            config: LoopConfig { max_steps, ..LoopConfig::default() },
            reward: Reward::Pose,
            tolerance: (1e-3, 0.1 * POSE_UNITS.1),
        }
    }

    #[test]
    fn stepping_by_the_controllers_commands_is_the_loops_episode() {
        // The PBVS oracle's commands fed as actions retrace run_episode's records exactly.
        let (s, desired) = scene();
        for robot in [RobotKind::Free, RobotKind::Ur5] {
            let cfg = env(robot, 40);
            let mut arm = robot.build(&start(0.0), &cfg.ur5).unwrap();
            let mut c = PoseController::new(PoseLaw::Pbvs, 0.5);
            let episode = run_episode(&s, arm.as_mut(), &mut c, &desired, &cfg.config, None).unwrap();
            let mut batch = EnvBatch::new(&s, cfg, &desired, 1).unwrap();
            assert_eq!(batch.reset(&s, &[0], &[start(0.0)]).unwrap()[0], episode.records[0]);
            for r in &episode.records[1..] {
                let step = batch.step(&s, &[r.commanded_twist], &[true]).unwrap().pop().unwrap().unwrap();
                assert_eq!(&step.record, r);
            }
        }
    }

    #[test]
    fn batch_sizes_out_of_range_are_refused_before_any_allocation() {
        let (s, desired) = scene();
        for n in [0, MAX_EPISODES + 1, usize::MAX] {
            let err = EnvBatch::new(&s, env(RobotKind::Free, 5), &desired, n).err().unwrap();
            assert!(err.contains(&format!("1 to {MAX_EPISODES} episodes, got {n}")), "{err}");
        }
        assert_eq!(EnvBatch::new(&s, env(RobotKind::Free, 5), &desired, MAX_EPISODES).unwrap().len(), MAX_EPISODES);
    }

    #[test]
    fn rewards_sum_to_the_error_decrease_and_the_budget_truncates() {
        let (s, desired) = scene();
        let mut batch = EnvBatch::new(&s, env(RobotKind::Free, 5), &desired, 2).unwrap();
        let first = batch.reset(&s, &[0, 1], &[start(0.0), start(0.01)]).unwrap();
        let toward = Vec6::new(0.0, 0.0, 0.1, 0.0, 0.0, 0.0);
        let (mut total, mut last) = (0.0, None);
        for k in 1..=5 {
            let out = batch.step(&s, &[toward, toward], &[true, false]).unwrap();
            assert!(out[1].is_none());
            let step = out[0].clone().unwrap();
            total += step.reward;
            assert_eq!((step.truncated, step.terminated), (k == 5, false));
            last = Some(step);
        }
        let last = last.unwrap();
        assert_eq!(last.stop, Some(StopReason::MaxSteps));
        assert!((total - (Reward::Pose.error(&first[0]) - Reward::Pose.error(&last.record))).abs() < 1e-12);
        let err = batch.step(&s, &[toward, toward], &[true, true]).unwrap_err();
        assert!(err.contains("episode 0 has ended"), "{err}");
    }

    #[test]
    fn invalid_actions_move_nothing_and_an_episode_at_the_goal_terminates() {
        let (s, desired) = scene();
        let mut batch = EnvBatch::new(&s, env(RobotKind::Free, 100), &desired, 2).unwrap();
        batch.reset(&s, &[0, 1], &[start(0.0), desired]).unwrap();
        let mut before = vec![0u8; 2 * s.view_len()];
        batch.write_images(&mut before).unwrap();
        let nan = Vec6::new(0.0, f64::NAN, 0.0, 0.0, 0.0, 0.0);
        let err = batch.step(&s, &[Vec6::zeros(), nan], &[true, true]).unwrap_err();
        assert!(err.contains("action 1 rejected"), "{err}");
        let mut after = vec![0u8; 2 * s.view_len()];
        batch.write_images(&mut after).unwrap();
        assert_eq!(before, after);
        let out = batch.step(&s, &[Vec6::zeros(), Vec6::zeros()], &[true, true]).unwrap();
        let at_goal = out[1].clone().unwrap();
        assert!(at_goal.terminated && at_goal.stop == Some(StopReason::Converged));
        assert!(!out[0].clone().unwrap().terminated);
        assert!(batch.step(&s, &[Vec6::zeros(); 2], &[false, true]).unwrap_err().contains("episode 1 has ended"));
    }

    #[test]
    fn bad_batches_are_explained() {
        let (s, desired) = scene();
        let bad = EnvConfig { tolerance: (0.0, 1.0), ..env(RobotKind::Free, 5) };
        assert!(EnvBatch::new(&s, bad, &desired, 1).err().unwrap().contains("tolerance"));
        let mut batch = EnvBatch::new(&s, env(RobotKind::Free, 5), &desired, 2).unwrap();
        assert!(batch.step(&s, &[Vec6::zeros(); 2], &[true, false]).unwrap_err().contains("never reset"));
        assert!(batch.reset(&s, &[1, 1], &[desired, desired]).unwrap_err().contains("distinct"));
        assert!(batch.reset(&s, &[2], &[desired]).unwrap_err().contains("< 2"));
        assert!("nope".parse::<Reward>().unwrap_err().contains("'pose' or 'pixel'"));
    }
}
