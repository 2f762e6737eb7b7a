//! One MCAP file per servo episode, openable in Foxglove and readable by the `mcap` Python
//! package: camera images, camera pose and transforms in the Foxglove schemas, twist, errors,
//! joint states and a final summary as JSON messages with JSON Schemas.
//!
//! | topic                 | schema                       | when                                           |
//! |-----------------------|------------------------------|------------------------------------------------|
//! | `/camera/image`       | `foxglove.RawImage` (`rgb8`) | every `image_every`-th step (step 0 always)    |
//! | `/camera/depth`       | `foxglove.RawImage` (`32FC1`, metres, NaN = none) | with each image, when the scene has depth |
//! | `/camera/pose`        | `foxglove.PoseInFrame`       | every step, world frame                        |
//! | `/tf`                 | `foxglove.FrameTransform`    | world→camera every step; world→desired at t = 0 |
//! | `/servo/twist`        | `fusionservo.ServoTwist`     | every step                                     |
//! | `/servo/errors`       | `fusionservo.ServoErrors`    | every step                                     |
//! | `/robot/joint_states` | `fusionservo.JointStates`    | every step that carries joints                 |
//! | `/servo/summary`      | `fusionservo.EpisodeSummary` | once, at the last step's time                  |
//!
//! Log time is simulated time (epoch 0). The file is written as `NAME.mcap.partial` and renamed to
//! its final name by [`McapEpisodeWriter::finish`], so a crash never leaves a truncated file
//! under the final name.

mod messages;
mod writer;

pub use writer::McapEpisodeWriter;

use fusionservo_core::Mat4;

/// Name of the MCAP metadata record written by [`McapEpisodeWriter::finish`].
pub const METADATA_NAME: &str = "fusionservo.episode";

/// A JSON channel: its topic and the JSON Schema its messages follow (`schemas/*.json`).
struct Topic {
    name: &'static str,
    schema_name: &'static str,
    schema: &'static str,
}

const IMAGE: Topic =
    Topic { name: "/camera/image", schema_name: "foxglove.RawImage", schema: include_str!("../../schemas/RawImage.json") };
const DEPTH: Topic =
    Topic { name: "/camera/depth", schema_name: "foxglove.RawImage", schema: include_str!("../../schemas/RawImage.json") };
const POSE: Topic = Topic {
    name: "/camera/pose",
    schema_name: "foxglove.PoseInFrame",
    schema: include_str!("../../schemas/PoseInFrame.json"),
};
const TF: Topic =
    Topic { name: "/tf", schema_name: "foxglove.FrameTransform", schema: include_str!("../../schemas/FrameTransform.json") };
const TWIST: Topic = Topic {
    name: "/servo/twist",
    schema_name: "fusionservo.ServoTwist",
    schema: include_str!("../../schemas/ServoTwist.json"),
};
const ERRORS: Topic = Topic {
    name: "/servo/errors",
    schema_name: "fusionservo.ServoErrors",
    schema: include_str!("../../schemas/ServoErrors.json"),
};
const JOINTS: Topic = Topic {
    name: "/robot/joint_states",
    schema_name: "fusionservo.JointStates",
    schema: include_str!("../../schemas/JointStates.json"),
};
const SUMMARY: Topic = Topic {
    name: "/servo/summary",
    schema_name: "fusionservo.EpisodeSummary",
    schema: include_str!("../../schemas/EpisodeSummary.json"),
};

const TOPICS: [&Topic; 8] = [&IMAGE, &DEPTH, &POSE, &TF, &TWIST, &ERRORS, &JOINTS, &SUMMARY];

/// The file stem of a controller's episode logs (`<stem>_<index>.mcap`): characters other than
/// letters, digits, `-`, `_` and `.` become `_`, only the last 120 are kept, and leading `.` / `_`
/// go (no hidden files); `policy` if nothing is left.
pub fn log_file_stem(controller: &str) -> String {
    let safe: Vec<char> = controller.chars().map(|c| if c.is_alphanumeric() || "-_.".contains(c) { c } else { '_' }).collect();
    let tail: String = safe[safe.len().saturating_sub(120)..].iter().collect();
    match tail.trim_start_matches(['.', '_']) {
        "" => "policy".into(),
        t => t.into(),
    }
}

/// Every schema an episode file uses, as `(schema name, JSON Schema text)`.
pub fn episode_json_schemas() -> Vec<(&'static str, &'static str)> {
    let mut schemas: Vec<(&'static str, &'static str)> = Vec::new();
    for t in TOPICS {
        if !schemas.iter().any(|(name, _)| *name == t.schema_name) {
            schemas.push((t.schema_name, t.schema)); // the image and the depth share RawImage
        }
    }
    schemas
}

/// What an episode file records about its episode besides the steps.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeMeta {
    /// Controller name (`pbvs`, `ibvs`, a policy file, …).
    pub controller: String,
    /// Scenario name.
    pub scenario: String,
    /// Name of the world frame (Foxglove's fixed frame), usually `world`.
    pub frame_id_world: String,
    /// Name of the camera frame, usually `camera`; the desired pose is `desired_<camera>`.
    pub frame_id_camera: String,
    /// Desired camera pose `wTc*`.
    pub desired_pose: Mat4,
    /// Log the image every this many steps (1 = every step; step 0 always).
    pub image_every: usize,
    /// Step period, s.
    pub dt: f64,
}

impl EpisodeMeta {
    /// Meta with the usual frame names (`world`, `camera`) and an image at every step.
    pub fn new(controller: impl Into<String>, scenario: impl Into<String>, desired_pose: Mat4, dt: f64) -> Self {
        EpisodeMeta {
            controller: controller.into(),
            scenario: scenario.into(),
            frame_id_world: "world".into(),
            frame_id_camera: "camera".into(),
            desired_pose,
            image_every: 1,
            dt,
        }
    }

    /// Why this meta cannot describe an episode, if it cannot.
    fn check(&self) -> Result<(), String> {
        if self.image_every == 0 {
            return Err("image_every is 0; expected 1 (every step) or more".into());
        }
        if !(self.dt.is_finite() && self.dt > 0.0) {
            return Err(format!("dt is {}; expected a positive finite step period in seconds", self.dt));
        }
        let (world, camera) = (&self.frame_id_world, &self.frame_id_camera);
        if world.is_empty() || camera.is_empty() || world == camera {
            return Err(format!(
                "frame ids are {world:?} and {camera:?}; expected two distinct non-empty names"
            ));
        }
        finite_pose(&self.desired_pose, "the desired pose")
    }
}

/// Fails unless every entry of `pose` is finite.
fn finite_pose(pose: &Mat4, what: &str) -> Result<(), String> {
    if pose.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(format!("{what} has non-finite entries; expected a finite rigid transform"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::episode::{metrics, StepRecord, StepSink, StopReason};
    use base64::Engine as _;
    use fusionservo_core::Vec6;
    use nalgebra::Rotation3;
    use serde_json::Value;
    use std::collections::HashMap;
    use std::path::{Path, PathBuf};

    const W: usize = 8;
    const H: usize = 6;

    fn temp_path(name: &str) -> PathBuf {
        let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos());
        std::env::temp_dir().join(format!("fusionservo-mcap-{}-{nanos}-{name}.mcap", std::process::id()))
    }

    fn pose(z: f64, yaw: f64) -> Mat4 {
        let r = Rotation3::from_axis_angle(&nalgebra::Vector3::z_axis(), yaw);
        nalgebra::Isometry3::from_parts(nalgebra::Translation3::new(0.1, -0.2, z), r.into()).to_homogeneous()
    }

    fn step(i: usize, joints: bool) -> StepRecord {
        let v = 0.1 / (i + 1) as f64;
        StepRecord {
            step: i,
            time: i as f64 * 0.04,
            camera_pose: pose(0.5 - 0.01 * i as f64, 0.1 * i as f64),
            commanded_twist: Vec6::new(v, -v, 0.0, 0.0, 0.0, 2.0 * v),
            applied_twist: Vec6::new(v, -v, 0.0, 0.0, 0.0, v),
            translation_error: 0.05 / (i + 1) as f64,
            rotation_error: 0.02 / (i + 1) as f64,
            pixel_mse: 100.0 / (i + 1) as f64,
            joints: joints.then(|| [0.1 * i as f64, -1.0, 1.2, 0.0, 1.57, 0.3]),
            joint_velocities: (joints && i > 0).then_some([0.5, 0.0, 0.0, 0.0, 0.0, -0.5]),
        }
    }

    fn image(i: usize, width: usize, height: usize) -> Vec<u8> {
        (0..width * height * 3).map(|k| ((k * 7 + i * 13) % 251) as u8).collect()
    }

    fn meta(image_every: usize) -> EpisodeMeta {
        EpisodeMeta { image_every, ..EpisodeMeta::new("pbvs", "unit-test", pose(0.4, 0.0), 0.04) }
    }

    /// Writes a `steps`-step episode and returns its final path.
    fn write_episode(name: &str, steps: usize, image_every: usize, joints: bool) -> PathBuf {
        let path = temp_path(name);
        let mut writer = McapEpisodeWriter::create(&path, &meta(image_every)).expect("create");
        let records: Vec<StepRecord> = (0..steps).map(|i| step(i, joints)).collect();
        for r in &records {
            writer.record(r, &image(r.step, W, H), None, W, H).expect("record");
        }
        let done = writer.finish(&metrics(&records, StopReason::MaxSteps)).expect("finish");
        assert_eq!(done, path);
        done
    }

    /// The JSON Schema subset the schemas use; also rejects keys a schema does not declare.
    fn validate(schema: &Value, value: &Value, at: &str) -> Result<(), String> {
        if let Some(t) = schema.get("type") {
            let types: Vec<&str> = match t {
                Value::Array(a) => a.iter().filter_map(Value::as_str).collect(),
                _ => t.as_str().into_iter().collect(),
            };
            let is = |t: &str| match t {
                "object" => value.is_object(),
                "array" => value.is_array(),
                "string" => value.is_string(),
                "number" => value.is_number(),
                "integer" => value.is_u64() || value.is_i64(),
                "boolean" => value.is_boolean(),
                "null" => value.is_null(),
                _ => false,
            };
            if !types.iter().any(|t| is(t)) {
                return Err(format!("{at} = {value} is not of type {types:?}"));
            }
        }
        if let (Some(min), Some(x)) = (schema.get("minimum").and_then(Value::as_f64), value.as_f64()) {
            if x < min {
                return Err(format!("{at} = {x} is below {min}"));
            }
        }
        if let (Some(max), Some(x)) = (schema.get("maximum").and_then(Value::as_f64), value.as_f64()) {
            if x > max {
                return Err(format!("{at} = {x} is above {max}"));
            }
        }
        if let Some(allowed) = schema.get("enum").and_then(Value::as_array) {
            if !allowed.contains(value) {
                return Err(format!("{at} = {value} is not one of {allowed:?}"));
            }
        }
        if let Value::Object(object) = value {
            for key in schema.get("required").and_then(Value::as_array).into_iter().flatten() {
                let key = key.as_str().unwrap_or_default();
                if !object.contains_key(key) {
                    return Err(format!("{at} lacks the required {key}"));
                }
            }
            for (key, v) in object {
                let sub = schema.get("properties").and_then(|p| p.get(key));
                let sub = sub.ok_or_else(|| format!("{at}.{key} is not declared by the schema"))?;
                validate(sub, v, &format!("{at}.{key}"))?;
            }
        }
        if let Value::Array(items) = value {
            let count = items.len() as u64;
            if schema.get("minItems").and_then(Value::as_u64).is_some_and(|n| count < n)
                || schema.get("maxItems").and_then(Value::as_u64).is_some_and(|n| count > n)
            {
                return Err(format!("{at} has {count} items"));
            }
            for (i, item) in items.iter().enumerate() {
                validate(schema.get("items").unwrap_or(&Value::Bool(true)), item, &format!("{at}[{i}]"))?;
            }
        }
        Ok(())
    }

    struct Logged {
        topic: String,
        log_time: u64,
        json: Value,
    }

    /// Reads every message back, checking each against its channel's embedded schema.
    fn read_back(path: &Path) -> (Vec<Logged>, Vec<u8>) {
        let bytes = std::fs::read(path).expect("read file");
        let mut out = Vec::new();
        for message in mcap::MessageStream::new(&bytes).expect("mcap stream") {
            let message = message.expect("message");
            let channel = &message.channel;
            assert_eq!(channel.message_encoding, "json", "{}", channel.topic);
            let schema = channel.schema.as_ref().expect("every channel has a schema");
            assert_eq!(schema.encoding, "jsonschema", "{}", channel.topic);
            let schema: Value = serde_json::from_slice(&schema.data).expect("schema is JSON");
            let json: Value = serde_json::from_slice(&message.data).expect("message is JSON");
            validate(&schema, &json, &channel.topic).expect("message follows its schema");
            out.push(Logged { topic: channel.topic.clone(), log_time: message.log_time, json });
        }
        (out, bytes)
    }

    fn by_topic(messages: &[Logged]) -> HashMap<&str, Vec<&Logged>> {
        let mut map: HashMap<&str, Vec<&Logged>> = HashMap::new();
        for m in messages {
            map.entry(m.topic.as_str()).or_default().push(m);
        }
        map
    }

    #[test]
    fn mcap_episode_holds_every_step_in_foxglove_schemas() {
        let path = write_episode("every-step", 5, 2, true);
        assert!(!path.with_extension("mcap.partial").exists(), "the partial file is renamed");
        let (messages, bytes) = read_back(&path);
        let topics = by_topic(&messages);
        let count = |t: &str| topics.get(t).map_or(0, Vec::len);
        assert_eq!(count("/camera/image"), 3, "steps 0, 2 and 4");
        assert_eq!(count("/camera/pose"), 5);
        assert_eq!(count("/tf"), 6, "world→camera per step plus world→desired_camera");
        assert_eq!(count("/servo/twist"), 5);
        assert_eq!(count("/servo/errors"), 5);
        assert_eq!(count("/robot/joint_states"), 5);
        assert_eq!(count("/servo/summary"), 1);
        assert_eq!(topics.len(), 7);

        for t in ["/camera/pose", "/servo/twist", "/servo/errors", "/robot/joint_states", "/camera/image"] {
            let times: Vec<u64> = topics[t].iter().map(|m| m.log_time).collect();
            assert!(times.windows(2).all(|w| w[0] < w[1]), "{t} times increase: {times:?}");
            for m in &topics[t] {
                let stamp = &m.json["timestamp"];
                let ns = stamp["sec"].as_u64().unwrap() * 1_000_000_000 + stamp["nsec"].as_u64().unwrap();
                assert_eq!(ns, m.log_time, "{t} timestamp is the log time");
            }
        }
        assert_eq!(topics["/servo/errors"][4].log_time, 160_000_000);

        let img = &topics["/camera/image"][1].json;
        assert_eq!((img["width"].as_u64(), img["height"].as_u64(), img["step"].as_u64()), (Some(8), Some(6), Some(24)));
        assert_eq!((img["encoding"].as_str(), img["frame_id"].as_str()), (Some("rgb8"), Some("camera")));
        let data = base64::engine::general_purpose::STANDARD.decode(img["data"].as_str().unwrap()).unwrap();
        assert_eq!(data, image(2, W, H));

        let tf = &topics["/tf"];
        assert_eq!(tf[0].json["child_frame_id"], "desired_camera");
        assert_eq!(tf[0].log_time, 0);
        assert_eq!(tf[1].json["parent_frame_id"], "world");
        assert_eq!(tf[1].json["child_frame_id"], "camera");
        // Step 3: translation (0.1, -0.2, 0.47), yaw 0.3 about z.
        let q = &tf[4].json["rotation"];
        let expected = [0.0, 0.0, (0.15f64).sin(), (0.15f64).cos()];
        for (key, e) in ["x", "y", "z", "w"].iter().zip(expected) {
            assert!((q[key].as_f64().unwrap() - e).abs() < 1e-12, "quaternion {key}");
        }
        assert!((tf[4].json["translation"]["z"].as_f64().unwrap() - 0.47).abs() < 1e-12);
        assert_eq!(topics["/camera/pose"][3].json["pose"]["orientation"], *q);

        let twist = &topics["/servo/twist"][1].json;
        assert_eq!(twist["commanded"]["wz"].as_f64(), Some(0.1));
        assert_eq!(twist["applied"]["wz"].as_f64(), Some(0.05));
        let joints = &topics["/robot/joint_states"];
        assert_eq!(joints[0].json["velocities"], serde_json::json!([]));
        assert_eq!(joints[1].json["velocities"][5].as_f64(), Some(-0.5));
        assert_eq!(joints[0].json["names"][2], "elbow_joint");

        let summary = &topics["/servo/summary"][0];
        assert_eq!(summary.json["stop_reason"], "max_steps");
        assert_eq!(summary.json["steps"], 4);
        assert_eq!(summary.json["steps_logged"], 5);
        assert_eq!(summary.log_time, 160_000_000);

        let index = mcap::Summary::read(&bytes).unwrap().expect("a summary section");
        assert_eq!(index.metadata_indexes.len(), 1);
        let meta = mcap::read::metadata(&bytes, &index.metadata_indexes[0]).unwrap();
        assert_eq!(meta.name, METADATA_NAME);
        assert_eq!(meta.metadata["controller"], "pbvs");
        assert_eq!(meta.metadata["stop_reason"], "max_steps");
        let desired: Vec<f64> = serde_json::from_str(&meta.metadata["desired_pose_row_major"]).unwrap();
        assert_eq!(desired[11], 0.4);
        std::fs::remove_file(&path).unwrap();
    }

    #[test]
    fn mcap_free_camera_episode_has_no_joint_channel_and_images_every_step() {
        let path = write_episode("free-camera", 5, 1, false);
        let (messages, _) = read_back(&path);
        let topics = by_topic(&messages);
        assert!(!topics.contains_key("/robot/joint_states"));
        assert_eq!(topics["/camera/image"].len(), 5);
        std::fs::remove_file(&path).unwrap();
    }

    #[test]
    fn mcap_depth_is_logged_as_32fc1_with_each_image() {
        let path = temp_path("depth");
        let mut writer = McapEpisodeWriter::create(&path, &meta(2)).unwrap();
        let records: Vec<StepRecord> = (0..3).map(|i| step(i, false)).collect();
        let depth = |i: usize| -> Vec<f32> { (0..W * H).map(|k| if k == 5 { f32::NAN } else { 0.5 + (i * k) as f32 * 1e-3 }).collect() };
        for r in &records {
            writer.record(r, &image(r.step, W, H), Some(&depth(r.step)), W, H).unwrap();
        }
        assert!(writer.record(&step(3, false), &image(3, W, H), Some(&depth(3)[1..]), W, H).unwrap_err().contains("depth has"));
        writer.finish(&metrics(&records, StopReason::MaxSteps)).unwrap();
        let (messages, _) = read_back(&path);
        let topics = by_topic(&messages);
        assert_eq!(topics["/camera/depth"].len(), 2, "steps 0 and 2, as the images");
        let d = &topics["/camera/depth"][1].json;
        assert_eq!((d["encoding"].as_str(), d["step"].as_u64(), d["width"].as_u64()), (Some("32FC1"), Some(4 * W as u64), Some(W as u64)));
        let bytes = base64::engine::general_purpose::STANDARD.decode(d["data"].as_str().unwrap()).unwrap();
        let back: Vec<f32> = bytes.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
        assert!(back[5].is_nan());
        assert!(back.iter().zip(depth(2)).enumerate().all(|(k, (a, b))| k == 5 || *a == b));
        std::fs::remove_file(&path).unwrap();
    }

    #[test]
    fn mcap_non_finite_command_is_logged_as_null() {
        let path = temp_path("nan-command");
        let mut writer = McapEpisodeWriter::create(&path, &meta(1)).unwrap();
        let mut bad = step(0, false);
        bad.commanded_twist[0] = f64::NAN;
        writer.record(&bad, &image(0, W, H), None, W, H).unwrap();
        writer.finish(&metrics(&[bad], StopReason::InvalidCommand)).unwrap();
        let (messages, _) = read_back(&path);
        let twist = messages.iter().find(|m| m.topic == "/servo/twist").unwrap();
        assert!(twist.json["commanded"]["vx"].is_null());
        std::fs::remove_file(&path).unwrap();
    }

    #[test]
    fn mcap_writer_dropped_without_finish_leaves_no_final_file() {
        let path = temp_path("dropped");
        let mut writer = McapEpisodeWriter::create(&path, &meta(1)).unwrap();
        writer.record(&step(0, true), &image(0, W, H), None, W, H).unwrap();
        drop(writer);
        assert!(!path.exists());
        let partial = path.with_extension("mcap.partial");
        assert!(partial.exists());
        std::fs::remove_file(partial).unwrap();
    }

    #[test]
    fn mcap_writer_rejects_bad_input() {
        let path = temp_path("bad-input");
        let err = McapEpisodeWriter::create(&path, &meta(0)).err().unwrap();
        assert!(err.contains("image_every"), "{err}");
        let mut writer = McapEpisodeWriter::create(&path, &meta(1)).unwrap();
        let err = writer.record(&step(0, false), &image(0, W, H)[1..], None, W, H).unwrap_err();
        assert!(err.contains("8×6×3"), "{err}");
        writer.record(&step(1, false), &image(1, W, H), None, W, H).unwrap();
        let err = writer.record(&step(1, false), &image(1, W, H), None, W, H).unwrap_err();
        assert!(err.contains("increasing"), "{err}");
        let mut lost = step(2, false);
        lost.camera_pose[(0, 3)] = f64::INFINITY;
        let err = writer.record(&lost, &image(2, W, H), None, W, H).unwrap_err();
        assert!(err.contains("non-finite"), "{err}");
        drop(writer);
        std::fs::remove_file(path.with_extension("mcap.partial")).unwrap();
        let err = McapEpisodeWriter::create(Path::new("/nonexistent-dir/x.mcap"), &meta(1)).err().unwrap();
        assert!(err.contains("cannot create"), "{err}");
    }

    #[test]
    fn mcap_diverged_episode_follows_the_summary_schema() {
        let path = temp_path("diverged");
        let mut writer = McapEpisodeWriter::create(&path, &meta(1)).unwrap();
        let records: Vec<StepRecord> = (0..2).map(|i| step(i, false)).collect();
        for r in &records {
            writer.record(r, &image(r.step, W, H), None, W, H).unwrap();
        }
        writer.finish(&metrics(&records, StopReason::Diverged)).unwrap();
        let (messages, _) = read_back(&path);
        let summary = messages.iter().find(|m| m.topic == "/servo/summary").unwrap();
        assert_eq!(summary.json["stop_reason"], "diverged");
        std::fs::remove_file(&path).unwrap();
    }

    #[test]
    fn mcap_published_schemas_are_json_objects() {
        let schemas = episode_json_schemas();
        assert_eq!(schemas.len(), 7);
        for (name, text) in schemas {
            let schema: Value = serde_json::from_str(text).unwrap_or_else(|e| panic!("{name}: {e}"));
            assert_eq!(schema["title"], name);
            assert_eq!(schema["type"], "object");
        }
    }
}
