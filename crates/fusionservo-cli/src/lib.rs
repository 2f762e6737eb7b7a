//! `fusionservo-loop`, the headless closed loop of issue 6: the episodes of `fusionservo servo`
//! with the Rust oracles (`fusionservo-sim`) or a learned policy in embedded Python
//! ([`policy`]), driven by a JSON config file. [`run`] is the whole program; the binary only
//! parses its argument and prints.
//!
//! The `--help` text, which documents every config field:
//!
//! ```text
#![doc = include_str!("help.txt")]
//! ```

pub mod config;
pub mod dataset;
pub mod policy;

use config::{pose_matrix, Config, ControllerKind, Pose};
use fusionservo_core::Mat4;
use fusionservo_sim::aggregate::Aggregate;
use fusionservo_sim::controller::{Controller, Observation};
use fusionservo_sim::episode::{EpisodeMetrics, StopReason};
use fusionservo_sim::robot::Robot;
use fusionservo_sim::servo_loop::{run_logged_episode, McapLog};
use fusionservo_vision::planar_scene::PlanarScene;
use policy::Policy;
use rayon::prelude::*;
use serde::Serialize;
use std::ffi::OsString;
use std::fmt;
use std::io::Write;
use std::path::{Path, PathBuf};

/// The `--help` text.
pub const HELP: &str = include_str!("help.txt");

/// Name of the summary file in the output folder.
pub const SUMMARY: &str = "summary.json";

/// What `OUT/summary.json` holds.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    /// The config as run: paths resolved, `desired` filled in.
    pub config: Config,
    /// The config file's name without its extension, recorded in the MCAP files too.
    pub scenario: String,
    /// One row per start pose, in the config's order.
    pub episodes: Vec<EpisodeRow>,
    /// Success rates, median errors, steps and stop reasons over the episodes.
    pub aggregate: Aggregate,
}

/// One episode's row of the summary.
#[derive(Debug, Clone, Serialize)]
pub struct EpisodeRow {
    /// Index of its start pose in `starts`.
    pub index: usize,
    /// The start pose.
    pub start: Pose,
    /// The controller's name.
    pub controller: String,
    /// Why the episode ended.
    pub stop_reason: StopReason,
    /// What exactly stopped it (empty when converged or out of steps).
    pub stop_detail: String,
    /// Errors, settling steps and smoothness (seed 000 §4.3).
    pub metrics: EpisodeMetrics,
    /// Its MCAP log, when written.
    pub mcap: Option<PathBuf>,
}

impl fmt::Display for EpisodeRow {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let m = &self.metrics;
        write!(
            f,
            "{}_{:03} {} steps={} translation_error={:.3e} m rotation_error={:.3e} rad pixel_mse={:.3} success={}",
            self.controller,
            self.index,
            self.stop_reason.as_str(),
            m.steps,
            m.final_translation_error_m,
            m.final_rotation_error_rad,
            m.final_pixel_mse,
            m.success
        )?;
        if !self.stop_detail.is_empty() {
            write!(f, " ({})", self.stop_detail)?;
        }
        Ok(())
    }
}

/// Runs the episodes that the config file at `config_path` describes and writes
/// `OUT/summary.json` and, if asked, `OUT/mcap/<controller>_<iii>.mcap`.
///
/// Everything that can be checked before an episode starts is — the config, the dataset, that
/// the desired and start cameras see the plane, that the UR5 reaches every start, that a policy
/// loads and answers at the desired view — so bad input writes nothing.
pub fn run(config_path: &Path) -> Result<Summary, String> {
    let mut config = Config::load(config_path)?;
    let data = dataset::load(&config.dataset)?;
    let scene = &data.scene;
    let desired_pose = *config.desired.get_or_insert(data.reference_pose);
    let desired = pose_matrix(&desired_pose);
    let desired_view = check_view(scene, &desired, &format!("desired {desired_pose:?}"))?;
    let mut robots = config
        .starts
        .par_iter()
        .enumerate()
        .map(|(i, start)| {
            let what = format!("starts[{i}] {start:?}");
            let pose = pose_matrix(start);
            check_view(scene, &pose, &what)?;
            config.robot(&pose).map_err(|e| format!("{what}: {e}"))
        })
        .collect::<Result<Vec<_>, String>>()?;

    let policy = match &config.controller {
        ControllerKind::Policy(path) => {
            // One command at the desired view: a policy that cannot run on these images fails here.
            let probe = Observation {
                step: 0,
                camera_pose: &desired,
                desired_pose: &desired,
                image: &desired_view,
                desired_image: &desired_view,
                width: scene.width(),
                height: scene.height(),
                k: scene.k(),
            };
            Some(Policy::load(path, config.controller.name(), &probe)?)
        }
        _ => None,
    };

    let mcap_dir = config.out.join("mcap");
    let folder = if config.mcap { &mcap_dir } else { &config.out };
    std::fs::create_dir_all(folder)
        .map_err(|e| format!("cannot create the output folder {}: {e}; expected a writable path", folder.display()))?;
    let scenario = config_path.file_stem().map_or_else(String::new, |s| s.to_string_lossy().into_owned());
    let row = |index: usize, robot: &mut dyn Robot, controller: &mut dyn Controller| {
        let mcap = config.mcap.then(|| mcap_dir.join(format!("{}_{index:03}.mcap", config.controller.file_name())));
        let log = mcap.as_deref().map(|path| McapLog { path, scenario: &scenario, image_every: config.image_every });
        let (episode, _) = run_logged_episode(scene, robot, controller, &desired, &config.loop_config(), log)
            .map_err(|e| format!("episode {index} (starts[{index}]): {e}"))?;
        Ok(EpisodeRow {
            index,
            start: config.starts[index],
            controller: episode.controller,
            stop_reason: episode.stop_reason,
            stop_detail: episode.stop_detail,
            metrics: episode.metrics,
            mcap,
        })
    };
    let episodes = match &policy {
        // The interpreter runs one policy call at a time: its episodes go one after the other.
        Some(policy) => policy.episodes(robots.len(), |i, controller| row(i, robots[i].as_mut(), controller))?,
        None => robots
            .into_par_iter()
            .enumerate()
            .map(|(index, mut robot)| {
                let mut oracle = config.oracle(scene).ok_or("a policy runs in Python, not as an oracle")??;
                row(index, robot.as_mut(), oracle.as_mut())
            })
            .collect::<Result<Vec<_>, String>>()?,
    };

    let metrics: Vec<EpisodeMetrics> = episodes.iter().map(|e| e.metrics.clone()).collect();
    let summary = Summary { aggregate: Aggregate::of(&metrics)?, config, scenario, episodes };
    write_json(&summary.config.out.join(SUMMARY), &summary)?;
    Ok(summary)
}

/// The view from `pose`; fails unless the camera sees the scene's plane (so the episode can render step 0).
fn check_view(scene: &PlanarScene, pose: &Mat4, what: &str) -> Result<Vec<u8>, String> {
    let mut view = vec![0u8; scene.view_len()];
    scene.render(pose, &mut view).map_err(|e| format!("{what}: {e}; expected a camera that sees the dataset's plane"))?;
    Ok(view)
}

/// Writes `value` as pretty JSON to `path` through a temporary file, so a reader never sees half a file.
fn write_json(path: &Path, value: &impl Serialize) -> Result<(), String> {
    let text = serde_json::to_string_pretty(value).map_err(|e| format!("cannot serialize {}: {e}", path.display()))?;
    let tmp = path.with_extension("json.tmp");
    std::fs::write(&tmp, text + "\n").map_err(|e| format!("cannot write {}: {e}", tmp.display()))?;
    std::fs::rename(&tmp, path).map_err(|e| format!("cannot rename {} to {}: {e}", tmp.display(), path.display()))
}

/// What the command line asks for.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Command {
    /// Print [`HELP`].
    Help,
    /// Run the config file at this path.
    Run(PathBuf),
}

/// Parses the arguments after the program name: `CONFIG.json`, or `--help` / `-h`.
pub fn parse_args(args: impl IntoIterator<Item = OsString>) -> Result<Command, String> {
    let args: Vec<OsString> = args.into_iter().collect();
    match args.as_slice() {
        [a] if a == "--help" || a == "-h" => Ok(Command::Help),
        [a] if a.to_string_lossy().starts_with('-') => {
            Err(format!("unknown option {a:?}; expected CONFIG.json or --help"))
        }
        [a] => Ok(Command::Run(PathBuf::from(a))),
        _ => Err(format!("got {} arguments; expected one, CONFIG.json (or --help)", args.len())),
    }
}

/// The program: parses `args`, then prints the help or runs the config and prints one line per
/// episode and one for the aggregate to `stdout`.
pub fn cli(args: impl IntoIterator<Item = OsString>, stdout: &mut dyn Write) -> Result<(), String> {
    let printed = |r: std::io::Result<()>| r.map_err(|e| format!("cannot write to stdout: {e}"));
    match parse_args(args)? {
        Command::Help => printed(stdout.write_all(HELP.as_bytes())),
        Command::Run(path) => {
            let summary = run(&path)?;
            for row in &summary.episodes {
                printed(writeln!(stdout, "{row}"))?;
            }
            printed(writeln!(stdout, "{}; {}", summary.aggregate, summary.config.out.join(SUMMARY).display()))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(a: &[&str]) -> Vec<OsString> {
        a.iter().map(OsString::from).collect()
    }

    #[test]
    fn arguments() {
        assert_eq!(parse_args(args(&["--help"])), Ok(Command::Help));
        assert_eq!(parse_args(args(&["-h"])), Ok(Command::Help));
        assert_eq!(parse_args(args(&["a.json"])), Ok(Command::Run("a.json".into())));
        assert!(parse_args(args(&[])).unwrap_err().contains("got 0 arguments; expected one"));
        assert!(parse_args(args(&["a", "b"])).unwrap_err().contains("got 2 arguments"));
        assert!(parse_args(args(&["--verbose"])).unwrap_err().contains("unknown option"));
    }

    #[test]
    fn help_documents_every_config_field() {
        // serde lists the fields it expects when it meets an unknown one: the help must cover them all.
        let err = serde_json::from_str::<Config>(r#"{"no such field": 0}"#).unwrap_err().to_string();
        let fields: Vec<&str> = err.split('`').skip(3).step_by(2).collect();
        assert!(fields.len() >= 11, "{err}");
        for field in fields {
            assert!(HELP.lines().any(|l| l.trim_start().starts_with(&format!("{field} "))), "--help lacks {field}");
        }
    }
}
