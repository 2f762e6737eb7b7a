//! The config file of `fusionservo-loop` (see the crate docs for the format) and what it builds:
//! the loop settings, one robot per start pose and one controller per episode.

use fusionservo_core::se3::pose_to_matrix;
use fusionservo_core::{Mat4, Vec6};
use fusionservo_sim::controller::{self, Controller, IBVS_SIDE, ORACLES};
use fusionservo_sim::robot::{Robot, RobotKind, Ur5Config};
use fusionservo_sim::servo_loop::LoopConfig;
use fusionservo_vision::planar_scene::PlanarScene;
use serde::{Deserialize, Serialize};
use std::path::{Component, Path, PathBuf};

/// A world-frame camera pose `(x, y, z, φ, θ, ψ)`, m and rad.
pub type Pose = [f64; 6];

/// Who chooses the twist: a ground-truth oracle, or a learned policy file run in embedded Python.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum ControllerKind {
    /// One of `fusionservo_sim::controller::ORACLES`, built by `controller::by_name`.
    Oracle(String),
    /// An exported policy (`.onnx` or TorchScript `.pt`), loaded by `fusionservo.policy`.
    Policy(PathBuf),
}

impl ControllerKind {
    /// The name used in logs and the summary: the oracle's name or the policy's path.
    pub fn name(&self) -> String {
        match self {
            ControllerKind::Oracle(name) => name.clone(),
            ControllerKind::Policy(path) => path.to_string_lossy().into_owned(),
        }
    }

    /// The name as a file-name part, by the rule `fusionservo servo` names its MCAP files with
    /// (`fusionservo_sim::mcap_log::log_file_stem`).
    pub fn file_name(&self) -> String {
        fusionservo_sim::mcap_log::log_file_stem(&self.name())
    }
}

impl TryFrom<String> for ControllerKind {
    type Error = String;

    fn try_from(s: String) -> Result<Self, String> {
        if ORACLES.contains(&s.as_str()) {
            return Ok(ControllerKind::Oracle(s));
        }
        if s.ends_with(".onnx") || s.ends_with(".pt") {
            return Ok(ControllerKind::Policy(PathBuf::from(s)));
        }
        let oracles: Vec<String> = ORACLES.iter().map(|o| format!("\"{o}\"")).collect();
        Err(format!("controller is \"{s}\"; expected {} or a .onnx / .pt policy file", oracles.join(", ")))
    }
}

impl From<ControllerKind> for String {
    fn from(c: ControllerKind) -> String {
        c.name()
    }
}

/// One run of `fusionservo-loop`: every field as documented in `--help`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// Dataset folder written by `fusionservo generate`.
    pub dataset: PathBuf,
    /// The oracle or the policy file.
    pub controller: ControllerKind,
    /// Controller gain λ.
    #[serde(default = "default_lambda")]
    pub lambda: f64,
    /// What carries the camera.
    #[serde(default)]
    pub robot: RobotKind,
    /// Start poses, one episode each.
    pub starts: Vec<Pose>,
    /// Goal pose; `None` means the dataset's reference pose.
    #[serde(default)]
    pub desired: Option<Pose>,
    /// Control period, s.
    #[serde(default = "default_dt")]
    pub dt: f64,
    /// Step budget per episode.
    #[serde(default = "default_max_steps")]
    pub max_steps: usize,
    /// Output folder.
    pub out: PathBuf,
    /// Write one MCAP file per episode.
    #[serde(default = "default_mcap")]
    pub mcap: bool,
    /// Log the image every this many steps in the MCAP files.
    #[serde(default = "default_image_every")]
    pub image_every: usize,
}

/// Seed 000's gain.
fn default_lambda() -> f64 {
    0.25
}

fn default_dt() -> f64 {
    LoopConfig::default().dt
}

fn default_max_steps() -> usize {
    LoopConfig::default().max_steps
}

fn default_mcap() -> bool {
    true
}

fn default_image_every() -> usize {
    1
}

impl Config {
    /// Reads, parses and checks `path`; relative `dataset`, `out` and policy paths become relative
    /// to its folder (a policy's path, its name, without `.` components).
    pub fn load(path: &Path) -> Result<Config, String> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| format!("cannot read config {}: {e}; expected a readable JSON file", path.display()))?;
        let mut config: Config = serde_json::from_str(&text)
            .map_err(|e| format!("config {}: {e} (see fusionservo-loop --help)", path.display()))?;
        let base = path.parent().unwrap_or(Path::new(""));
        config.dataset = base.join(&config.dataset);
        config.out = base.join(&config.out);
        if let ControllerKind::Policy(policy) = &mut config.controller {
            *policy = base.join(&*policy).components().filter(|c| !matches!(c, Component::CurDir)).collect();
        }
        config.validate().map_err(|e| format!("config {}: {e}", path.display()))?;
        Ok(config)
    }

    /// Checks the values serde cannot: ranges and a non-empty start list.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.lambda.is_finite() && self.lambda > 0.0) {
            return Err(format!("lambda is {}; expected a finite gain > 0", self.lambda));
        }
        if self.starts.is_empty() {
            return Err("starts is empty; expected at least one pose [x, y, z, φ, θ, ψ]".into());
        }
        if self.image_every == 0 {
            return Err("image_every is 0; expected 1 (every step) or more".into());
        }
        self.loop_config().validate()
    }

    /// The loop settings: `dt` and `max_steps` from the config, the rest `fusionservo-sim`'s defaults.
    pub fn loop_config(&self) -> LoopConfig {
        LoopConfig { dt: self.dt, max_steps: self.max_steps, ..LoopConfig::default() }
    }

    /// The robot of one episode, with its camera at `start` (world frame); a UR5 has the
    /// default set-up of `fusionservo-sim`.
    pub fn robot(&self, start: &Mat4) -> Result<Box<dyn Robot>, String> {
        self.robot.build(start, &Ur5Config::default())
    }

    /// A fresh oracle for one episode in `scene` (IBVS: the default square, interaction at the
    /// current points); `None` for a policy, which runs in Python.
    pub fn oracle(&self, scene: &PlanarScene) -> Option<Result<Box<dyn Controller + Send>, String>> {
        match &self.controller {
            ControllerKind::Oracle(name) => Some(controller::by_name(name, self.lambda, scene, IBVS_SIDE, "current")),
            ControllerKind::Policy(_) => None,
        }
    }
}

/// The 4×4 `wTc` of a pose vector.
pub fn pose_matrix(pose: &Pose) -> Mat4 {
    pose_to_matrix(&Vec6::from_row_slice(pose))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(json: &str) -> Result<Config, String> {
        serde_json::from_str::<Config>(json).map_err(|e| e.to_string()).and_then(|c| c.validate().map(|()| c))
    }

    #[test]
    fn defaults_fill_the_optional_fields() {
        let c = parse(r#"{"dataset": "d", "controller": "ibvs", "starts": [[0, 0, 1, 3, 0, 0]], "out": "o"}"#).unwrap();
        assert_eq!((c.lambda, c.robot, c.desired, c.mcap, c.image_every), (0.25, RobotKind::Ur5, None, true, 1));
        assert_eq!((c.dt, c.max_steps), (0.04, 1000));
        let printed = parse(r#"{"dataset": "d", "controller": "label-printed", "starts": [[0, 0, 1, 3, 0, 0]], "out": "o"}"#);
        assert_eq!(printed.unwrap().controller, ControllerKind::Oracle("label-printed".into()));
    }

    #[test]
    fn a_policy_file_is_a_controller_named_by_its_path() {
        let c = parse(r#"{"dataset": "d", "controller": "runs/a b/model.onnx", "starts": [[0, 0, 1, 3, 0, 0]], "out": "o"}"#).unwrap();
        assert_eq!(c.controller, ControllerKind::Policy("runs/a b/model.onnx".into()));
        assert_eq!((c.controller.name().as_str(), c.controller.file_name().as_str()), ("runs/a b/model.onnx", "runs_a_b_model.onnx"));
        assert_eq!(ControllerKind::Policy("./m.onnx".into()).file_name(), "m.onnx");
        assert_eq!(ControllerKind::Policy(format!("/{}/m.pt", "d".repeat(300)).into()).file_name().len(), 120);
        assert_eq!(serde_json::to_value(&c).unwrap()["controller"], "runs/a b/model.onnx");
        assert_eq!(serde_json::to_value(parse(r#"{"dataset": "d", "controller": "ibvs", "starts": [[0, 0, 1, 3, 0, 0]], "out": "o"}"#).unwrap()).unwrap()["controller"], "ibvs");
    }

    #[test]
    fn range_errors_name_the_field_and_the_expectation() {
        let base = r#""dataset": "d", "controller": "pbvs", "out": "o""#;
        let cases = [
            (r#""starts": [[0, 0, 1, 3, 0, 0]], "lambda": 0"#, "lambda is 0; expected a finite gain > 0"),
            (r#""starts": []"#, "starts is empty"),
            (r#""starts": [[0, 0, 1, 3, 0, 0]], "image_every": 0"#, "image_every is 0"),
            (r#""starts": [[0, 0, 1, 3, 0, 0]], "dt": -1"#, "dt"),
            (r#""starts": [[0, 0, 1, 3, 0]]"#, "invalid length 5, expected an array of length 6"),
            (r#""starts": [[0, 0, 1, 3, 0, 0]], "robot": "arm""#, "unknown variant `arm`, expected `ur5` or `free`"),
        ];
        for (fields, want) in cases {
            let err = parse(&format!("{{{base}, {fields}}}")).unwrap_err();
            assert!(err.contains(want), "{fields}: {err}");
        }
    }
}
