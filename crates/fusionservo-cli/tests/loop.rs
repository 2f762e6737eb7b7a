//! `fusionservo-loop` end to end on a tiny dataset folder written here.

use fusionservo_cli::{run, SUMMARY};
use std::f64::consts::PI;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::process::Command;

const W: u32 = 48;
const H: u32 = 40;

fn scratch_path(name: &str) -> PathBuf {
    Path::new(env!("CARGO_TARGET_TMPDIR")).join("fusionservo-loop").join(name)
}

/// A fresh folder for one test under cargo's per-target temporary folder.
fn scratch(name: &str) -> PathBuf {
    let dir = scratch_path(name);
    if dir.exists() {
        std::fs::remove_dir_all(&dir).unwrap();
    }
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn write_png(path: &Path, width: u32, height: u32, color: png::ColorType, data: &[u8]) {
    let mut encoder = png::Encoder::new(BufWriter::new(File::create(path).unwrap()), width, height);
    encoder.set_color(color);
    encoder.set_depth(png::BitDepth::Eight);
    encoder.write_header().unwrap().write_image_data(data).unwrap();
}

/// A dataset folder as `fusionservo generate` lays it out, with only what the loop reads:
/// a 48×40 textured reference seen from (0, 0, 0.746) looking down at the plane z = 0.
fn dataset(dir: &Path) -> PathBuf {
    let data = dir.join("data");
    std::fs::create_dir_all(&data).unwrap();
    let meta = serde_json::json!({
        "format_version": 1,
        "scene": "test:noise",
        "image_size": [H, W],
        "K": [[40.0, 0.0, 23.5], [0.0, 40.0, 19.5], [0.0, 0.0, 1.0]],
        "reference_pose": [0.0, 0.0, 0.746, PI, 0.0, 0.0],
        "plane": {"normal_world": [0.0, 0.0, 1.0], "distance_world": 0.0},
        "background": {"fill_rgb": [9, 9, 9], "kmeans": {"k": 3, "seed": 0, "max_iter": 50}},
        "n_images": 0,
    });
    std::fs::write(data.join("dataset.json"), meta.to_string()).unwrap();
    let texture: Vec<u8> = (0..(W * H * 3) as usize).map(|i| ((i * 37) % 251) as u8).collect();
    write_png(&data.join("reference.png"), W, H, png::ColorType::Rgb, &texture);
    data
}

/// Writes `config` (a JSON object) as `dir/<name>.json` and returns its path.
fn config(dir: &Path, name: &str, config: serde_json::Value) -> PathBuf {
    let path = dir.join(format!("{name}.json"));
    std::fs::write(&path, config.to_string()).unwrap();
    path
}

/// Two starts a few centimetres and degrees from the reference.
fn starts() -> serde_json::Value {
    serde_json::json!([[0.02, -0.015, 0.72, PI - 0.03, 0.02, 0.05], [-0.01, 0.012, 0.77, PI + 0.02, -0.015, -0.04]])
}

fn pbvs_converges_on(robot: &str) {
    let dir = scratch(&format!("pbvs_{robot}"));
    dataset(&dir);
    let cfg = config(
        &dir,
        &format!("pbvs_{robot}"),
        serde_json::json!({
            "dataset": "data", "controller": "pbvs", "lambda": 1.0, "robot": robot,
            "starts": starts(), "out": "out", "image_every": 5,
        }),
    );
    let summary = run(&cfg).unwrap();
    assert_eq!(summary.episodes.len(), 2);
    for row in &summary.episodes {
        assert_eq!(row.stop_reason.as_str(), "converged", "{row}");
        assert!(row.metrics.strict_success, "{row}");
        let mcap = row.mcap.as_ref().unwrap();
        assert_eq!(mcap, &dir.join("out/mcap").join(format!("pbvs_{:03}.mcap", row.index)));
        assert!(std::fs::metadata(mcap).unwrap().len() > 0);
    }
    assert_eq!((summary.aggregate.success_rate, summary.aggregate.strict_success_rate), (1.0, 1.0));
    let written: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("out").join(SUMMARY)).unwrap()).unwrap();
    assert_eq!(written["aggregate"]["episodes"], 2);
    assert_eq!(written["aggregate"]["stop_reasons"], serde_json::json!({"converged": 2}));
    assert_eq!(written["episodes"][1]["stop_reason"], "converged");
    assert_eq!(written["episodes"][1]["controller"], "pbvs");
    assert_eq!(written["config"]["desired"], serde_json::json!([0.0, 0.0, 0.746, PI, 0.0, 0.0]));
    assert!(written["episodes"][0]["metrics"]["final_translation_error_m"].as_f64().unwrap() < 1e-3);
}

#[test]
fn pbvs_converges_on_the_free_camera() {
    pbvs_converges_on("free");
}

#[test]
fn pbvs_converges_on_the_ur5() {
    pbvs_converges_on("ur5");
}

/// The error `run` gives for the config object `fields` (dataset "data" in the same folder).
fn error_of(name: &str, fields: serde_json::Value) -> String {
    let dir = scratch(name);
    dataset(&dir);
    run(&config(&dir, name, fields)).unwrap_err()
}

#[test]
fn unknown_field_is_named_with_the_expected_ones() {
    let err = error_of(
        "unknown_field",
        serde_json::json!({"dataset": "data", "controller": "pbvs", "starts": starts(), "out": "out", "gain": 1.0}),
    );
    assert!(err.contains("unknown field `gain`, expected one of `dataset`, `controller`, `lambda`"), "{err}");
}

#[test]
fn missing_dataset_says_what_a_dataset_is() {
    let err = error_of(
        "missing_dataset",
        serde_json::json!({"dataset": "nowhere", "controller": "pbvs", "starts": starts(), "out": "out"}),
    );
    assert!(err.contains("nowhere/dataset.json") && err.contains("expected a dataset folder written by `fusionservo generate`"), "{err}");
}

#[test]
fn bad_controller_lists_the_controllers() {
    let err = error_of(
        "bad_controller",
        serde_json::json!({"dataset": "data", "controller": "pid", "starts": starts(), "out": "out"}),
    );
    assert!(err.contains(r#"controller is "pid"; expected "pbvs", "label", "label-printed", "ibvs" or a .onnx / .pt policy file"#), "{err}");
}

#[test]
fn reference_png_must_be_rgb8_of_the_stated_size() {
    let fields = serde_json::json!({"dataset": "data", "controller": "pbvs", "starts": starts(), "out": "out"});
    let dir = scratch("bad_png");
    let data = dataset(&dir);
    write_png(&data.join("reference.png"), W, H, png::ColorType::Grayscale, &vec![0; (W * H) as usize]);
    let err = run(&config(&dir, "c", fields.clone())).unwrap_err();
    assert!(err.contains("found a 48×40 8-bit Grayscale PNG; expected an 8-bit RGB PNG of 48×40"), "{err}");
    write_png(&data.join("reference.png"), W, H + 1, png::ColorType::Rgb, &vec![0; (W * (H + 1) * 3) as usize]);
    let err = run(&config(&dir, "c", fields)).unwrap_err();
    assert!(err.contains("found a 48×41 8-bit Rgb PNG; expected an 8-bit RGB PNG of 48×40"), "{err}");
}

#[test]
fn bad_start_fails_before_writing_anything() {
    let looking_up = [0.0, 0.0, 0.746, 0.0, 0.0, 0.0];
    let out_of_reach = [3.0, 0.0, 0.746, PI, 0.0, 0.0];
    let cases = [
        ("looking_up", looking_up, "starts[0] [0.0, 0.0, 0.746, 0.0, 0.0, 0.0]: ", "expected a camera that sees"),
        ("out_of_reach", out_of_reach, "starts[1] [3.0, 0.0, 0.746, ", "no usable UR5 configuration"),
    ];
    for (name, bad, prefix, why) in cases {
        let reference = [0.0, 0.0, 0.746, PI, 0.0, 0.0];
        let starts = if name == "looking_up" { [bad, reference] } else { [reference, bad] };
        let err = error_of(name, serde_json::json!({"dataset": "data", "controller": "ibvs", "starts": starts, "out": "out"}));
        assert!(err.starts_with(prefix) && err.contains(why), "{err}");
        assert!(!scratch_path(name).join("out").exists());
    }
}

#[test]
fn binary_prints_one_error_line_and_exits_2() {
    let dir = scratch("binary");
    dataset(&dir);
    let cfg = config(&dir, "bad", serde_json::json!({"dataset": "data", "controller": "pbvs", "out": "out"}));
    let output = Command::new(env!("CARGO_BIN_EXE_fusionservo-loop")).arg(&cfg).output().unwrap();
    assert_eq!(output.status.code(), Some(2));
    let stderr = String::from_utf8(output.stderr).unwrap();
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(stderr.starts_with("fusionservo-loop: error: config ") && stderr.contains("missing field `starts`"), "{stderr}");
    assert!(output.stdout.is_empty());
}

#[test]
fn binary_runs_ibvs_and_prints_one_line_per_episode() {
    let dir = scratch("binary_ibvs");
    dataset(&dir);
    let cfg = config(
        &dir,
        "ibvs",
        serde_json::json!({"dataset": "data", "controller": "ibvs", "lambda": 1.0, "robot": "free",
                           "starts": starts(), "out": "out", "mcap": false}),
    );
    let output = Command::new(env!("CARGO_BIN_EXE_fusionservo-loop")).arg(&cfg).output().unwrap();
    let stdout = String::from_utf8(output.stdout).unwrap();
    assert_eq!(output.status.code(), Some(0), "{stdout}{}", String::from_utf8_lossy(&output.stderr));
    let lines: Vec<&str> = stdout.lines().collect();
    assert_eq!(lines.len(), 3, "{stdout}");
    assert!(lines[0].starts_with("ibvs_000 converged ") && lines[1].starts_with("ibvs_001 converged "), "{stdout}");
    assert!(lines[2].starts_with("2 episodes success_rate=1.000 strict_success_rate=1.000"), "{stdout}");
    assert!(dir.join("out").join(SUMMARY).exists() && !dir.join("out/mcap").exists());
}

#[test]
fn a_policy_path_is_taken_from_the_config_folder_and_checked_before_writing() {
    let err = error_of(
        "relative_policy",
        serde_json::json!({"dataset": "data", "controller": "./policies/missing.onnx", "starts": starts(), "out": "out"}),
    );
    let resolved = scratch_path("relative_policy").join("policies/missing.onnx");
    assert!(err.contains(&format!("policy {}", resolved.display())), "{err}");
    assert!(!scratch_path("relative_policy").join("out").exists());
}
