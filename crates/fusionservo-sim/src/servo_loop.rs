//! The closed loop of seed 000 §4.3: render the current view, ask the controller for a twist,
//! check and saturate it, move the robot, measure, repeat — deterministic for the same inputs.

use crate::controller::{Controller, Observation};
use crate::episode::{metrics, EpisodeMetrics, StepRecord, StepSink, StopReason};
use crate::loop_step::{Goal, LoopState, StepOutcome};
use crate::mcap_log::{EpisodeMeta, McapEpisodeWriter};
use crate::robot::Robot;
use fusionservo_core::saturation::{DEFAULT_V_MAX, DEFAULT_W_MAX};
use fusionservo_core::Mat4;
use crate::scene_view::SceneView;
use std::path::{Path, PathBuf};

/// Loop parameters; defaults are ViSP's camera simulator's (40 ms, 1 m/s, π/2 rad/s).
#[derive(Debug, Clone, PartialEq)]
pub struct LoopConfig {
    /// Control period, s.
    pub dt: f64,
    /// Step budget.
    pub max_steps: usize,
    /// Linear speed limit per component, m/s (whole-twist scaling).
    pub v_max: f64,
    /// Angular speed limit per component, rad/s.
    pub w_max: f64,
    /// Converged when ‖applied twist‖ falls below this…
    pub converge_twist: f64,
    /// …and the pixel MSE below this (0–255 scale). Not ~0: a camera a few µm off the goal flips
    /// a border column between texture and fill, worth up to ~20 on a textured 227×227 scene.
    pub converge_pixel_mse: f64,
    /// A command with any |component| above this is out of range and never applied.
    pub max_command: f64,
    /// Stop as `diverged` once the translation error exceeds this factor times its initial value
    /// (floored at 1 nm, so a start on the goal does not stop at once); `None` never stops so.
    pub diverge_factor: Option<f64>,
}

impl Default for LoopConfig {
    fn default() -> Self {
        LoopConfig {
            dt: 0.04,
            max_steps: 1000,
            v_max: DEFAULT_V_MAX,
            w_max: DEFAULT_W_MAX,
            converge_twist: 1e-5,
            converge_pixel_mse: 25.0,
            max_command: 100.0,
            diverge_factor: None,
        }
    }
}

impl LoopConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<(), String> {
        let positive = [("dt", self.dt), ("v_max", self.v_max), ("w_max", self.w_max), ("max_command", self.max_command)];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("loop {name} must be finite and > 0, got {v}"));
            }
        }
        if self.max_steps == 0 {
            return Err("loop max_steps must be ≥ 1".into());
        }
        if !(self.converge_twist >= 0.0 && self.converge_pixel_mse >= 0.0) {
            return Err("loop convergence thresholds must be ≥ 0".into());
        }
        if let Some(f) = self.diverge_factor.filter(|f| !(f.is_finite() && *f > 0.0)) {
            return Err(format!("loop diverge_factor must be finite and > 0 (or None), got {f}"));
        }
        Ok(())
    }
}

/// One finished episode.
#[derive(Debug, Clone)]
pub struct Episode {
    /// The controller's name.
    pub controller: String,
    /// Every step, step 0 being the initial state.
    pub records: Vec<StepRecord>,
    /// Why it ended, with a human-readable detail.
    pub stop_reason: StopReason,
    /// What exactly stopped it (empty when converged or out of steps).
    pub stop_detail: String,
    /// Metrics of seed 000 §4.3 and smoothness.
    pub metrics: EpisodeMetrics,
    /// The desired image and the final image, `height×width×3` RGB.
    pub desired_image: Vec<u8>,
    /// The image at the last step.
    pub final_image: Vec<u8>,
    /// The image at step 0.
    pub initial_image: Vec<u8>,
}

/// Runs one episode: `robot` starts where it is and servos towards `desired_pose`, one
/// [`LoopState::advance`] per step with the controller's command.
pub fn run_episode(
    scene: &dyn SceneView,
    robot: &mut dyn Robot,
    controller: &mut dyn Controller,
    desired_pose: &Mat4,
    config: &LoopConfig,
    mut sink: Option<&mut dyn StepSink>,
) -> Result<Episode, String> {
    config.validate()?;
    let (w, h) = (scene.width(), scene.height());
    let goal = Goal::render(scene, desired_pose)?;
    let (mut state, first) = LoopState::start(scene, robot, &goal, config)?;
    let initial_image = state.image().to_vec();
    if let Some(s) = sink.as_deref_mut() {
        s.record(&first, state.image(), state.depth(), w, h)?;
    }
    let mut records = vec![first];
    let (mut stop, mut detail) = (StopReason::MaxSteps, String::new());
    for step in 1..=config.max_steps {
        let pose = robot.camera_pose();
        let obs = Observation {
            step,
            camera_pose: &pose,
            desired_pose,
            image: state.image(),
            desired_image: &goal.image,
            width: w,
            height: h,
            k: scene.k(),
        };
        let commanded = match controller.command(&obs) {
            Ok(v) => v,
            Err(e) => {
                (stop, detail) = (StopReason::InvalidCommand, e);
                break;
            }
        };
        match state.advance(scene, robot, &goal, config, &commanded)? {
            StepOutcome::Stopped { reason, detail: d } => {
                (stop, detail) = (reason, d);
                break;
            }
            StepOutcome::Moved { record, stop: end } => {
                if let Some(s) = sink.as_deref_mut() {
                    s.record(&record, state.image(), state.depth(), w, h)?;
                }
                records.push(record);
                if let Some(end) = end {
                    stop = end;
                    break;
                }
            }
        }
    }
    let metrics = metrics(&records, stop);
    Ok(Episode {
        controller: controller.name(),
        records,
        stop_reason: stop,
        stop_detail: detail,
        metrics,
        desired_image: goal.image,
        final_image: state.into_image(),
        initial_image,
    })
}

/// Where and how [`run_logged_episode`] writes an episode's MCAP log.
#[derive(Debug, Clone, Copy)]
pub struct McapLog<'a> {
    /// The final path of the file.
    pub path: &'a Path,
    /// Scenario name recorded in the file.
    pub scenario: &'a str,
    /// Log the image every this many steps (step 0 always).
    pub image_every: usize,
}

/// [`run_episode`], logged to an MCAP file (frames `world` and `camera`) when `log` is given;
/// returns the episode and the log's final path.
pub fn run_logged_episode(
    scene: &dyn SceneView,
    robot: &mut dyn Robot,
    controller: &mut dyn Controller,
    desired_pose: &Mat4,
    config: &LoopConfig,
    log: Option<McapLog<'_>>,
) -> Result<(Episode, Option<PathBuf>), String> {
    let Some(log) = log else {
        return Ok((run_episode(scene, robot, controller, desired_pose, config, None)?, None));
    };
    let meta = EpisodeMeta {
        image_every: log.image_every,
        ..EpisodeMeta::new(controller.name(), log.scenario, *desired_pose, config.dt)
    };
    let mut writer = McapEpisodeWriter::create(log.path, &meta)?;
    let episode = run_episode(scene, robot, controller, desired_pose, config, Some(&mut writer))?;
    let written = writer.finish(&episode.metrics)?;
    Ok((episode, Some(written)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use fusionservo_vision::planar_scene::PlanarScene;
    use crate::controller::{PoseController, PoseLaw};
    use crate::robot::{FreeCamera, Ur5Arm, Ur5Config};
    use fusionservo_core::se3::pose_to_matrix;
    use fusionservo_core::{Mat3, Vec3, Vec6};

    fn scene() -> (PlanarScene, Mat4) {
        let (w, h) = (48usize, 40usize);
        let image: Vec<u8> = (0..w * h * 3).map(|i| ((i * 37) % 251) as u8).collect();
        let k = Mat3::new(40.0, 0.0, 23.5, 0.0, 40.0, 19.5, 0.0, 0.0, 1.0);
        let reference = pose_to_matrix(&Vec6::new(0.0, 0.0, 0.746, std::f64::consts::PI, 0.0, 0.0));
        (PlanarScene::new(image, w, h, k, reference, Vec3::z(), 0.0, [9, 9, 9]).unwrap(), reference)
    }

    fn start() -> Mat4 {
        pose_to_matrix(&Vec6::new(0.02, -0.015, 0.72, std::f64::consts::PI - 0.03, 0.02, 0.05))
    }

    struct Nan;
    impl Controller for Nan {
        fn name(&self) -> String {
            "nan".into()
        }
        fn command(&mut self, _: &Observation<'_>) -> Result<Vec6, String> {
            Ok(Vec6::repeat(f64::NAN))
        }
    }

    #[test]
    fn free_camera_pbvs_converges_and_stops() {
        let (s, desired) = scene();
        let mut robot = FreeCamera::new(start());
        let mut c = PoseController::new(PoseLaw::Pbvs, 1.0);
        let e = run_episode(&s, &mut robot, &mut c, &desired, &LoopConfig::default(), None).unwrap();
        assert_eq!(e.stop_reason, StopReason::Converged);
        assert!(e.metrics.final_translation_error_m < 1e-5 && e.metrics.final_pixel_mse < 1.0);
        assert_eq!(e.records[0].step, 0);
        assert!(e.records.windows(2).all(|w| w[1].translation_error < w[0].translation_error));
    }

    #[test]
    fn invalid_command_never_moves_the_arm() {
        let (s, desired) = scene();
        let mut robot = Ur5Arm::at_camera_pose(&start(), Ur5Config::default()).unwrap();
        let before = robot.camera_pose();
        let e = run_episode(&s, &mut robot, &mut Nan, &desired, &LoopConfig::default(), None).unwrap();
        assert_eq!(e.stop_reason, StopReason::InvalidCommand);
        assert_eq!(e.records.len(), 1);
        assert_eq!(robot.camera_pose(), before);
    }

    #[test]
    fn episodes_are_bit_identical() {
        let (s, desired) = scene();
        let run = || {
            let mut robot = Ur5Arm::at_camera_pose(&start(), Ur5Config::default()).unwrap();
            let mut c = PoseController::new(PoseLaw::Label, 0.5);
            let cfg = LoopConfig { max_steps: 100, ..LoopConfig::default() };
            run_episode(&s, &mut robot, &mut c, &desired, &cfg, None).unwrap()
        };
        let (a, b) = (run(), run());
        assert_eq!(a.records, b.records);
    }

    #[test]
    fn rejects_bad_config() {
        let (s, desired) = scene();
        let mut robot = FreeCamera::new(start());
        let mut c = PoseController::new(PoseLaw::Pbvs, 1.0);
        let cfg = LoopConfig { dt: 0.0, ..LoopConfig::default() };
        assert!(run_episode(&s, &mut robot, &mut c, &desired, &cfg, None).unwrap_err().contains("dt"));
    }

    #[test]
    fn printed_label_law_stops_as_diverged_past_the_factor() {
        let (s, desired) = scene();
        let cfg = LoopConfig { diverge_factor: Some(1.5), ..LoopConfig::default() };
        let mut robot = FreeCamera::new(start());
        let mut c = PoseController::new(PoseLaw::LabelPrinted, 0.5);
        let e = run_episode(&s, &mut robot, &mut c, &desired, &cfg, None).unwrap();
        assert_eq!(e.stop_reason, StopReason::Diverged);
        let (first, n) = (e.records[0].translation_error, e.records.len());
        assert!(e.records[n - 1].translation_error > 1.5 * first);
        assert!(e.records[..n - 1].iter().all(|r| r.translation_error <= 1.5 * first));
        // Without a factor the same law runs until something else stops it.
        let mut robot = FreeCamera::new(start());
        let cfg = LoopConfig { max_steps: n + 5, ..LoopConfig::default() };
        let e = run_episode(&s, &mut robot, &mut c, &desired, &cfg, None).unwrap();
        assert_ne!(e.stop_reason, StopReason::Diverged);
        assert!(e.records.len() > n);
        let cfg = LoopConfig { diverge_factor: Some(0.0), ..LoopConfig::default() };
        assert!(run_episode(&s, &mut robot, &mut c, &desired, &cfg, None).unwrap_err().contains("diverge_factor"));
    }

    #[test]
    fn logged_episode_writes_its_mcap_file_and_returns_the_same_episode() {
        let (s, desired) = scene();
        let cfg = LoopConfig { max_steps: 20, ..LoopConfig::default() };
        let path = std::env::temp_dir().join(format!("fusionservo-logged-{}.mcap", std::process::id()));
        let run = |log| {
            let mut robot = FreeCamera::new(start());
            let mut c = PoseController::new(PoseLaw::Pbvs, 1.0);
            run_logged_episode(&s, &mut robot, &mut c, &desired, &cfg, log).unwrap()
        };
        let (plain, none) = run(None);
        let (logged, written) = run(Some(McapLog { path: &path, scenario: "unit", image_every: 5 }));
        assert_eq!((none, written.as_deref()), (None, Some(path.as_path())));
        assert_eq!(plain.records, logged.records);
        assert!(std::fs::metadata(&path).unwrap().len() > 0);
        std::fs::remove_file(&path).unwrap();
    }
}
