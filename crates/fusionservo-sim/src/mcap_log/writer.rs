//! The MCAP file of one episode: channels with their schemas, one JSON message per topic and
//! step, a summary and a metadata record at the end, written to a `.partial` name first.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use base64::Engine as _;
use serde::Serialize;

use super::messages::{
    EpisodeSummary, FrameTransform, JointStates, Pose, PoseInFrame, RawImage, ServoErrors, ServoTwist, Time, Twist,
    UR5_JOINT_NAMES,
};
use super::{finite_pose, EpisodeMeta, Topic, DEPTH, ERRORS, IMAGE, JOINTS, METADATA_NAME, POSE, SUMMARY, TF, TWIST};
use crate::episode::{EpisodeMetrics, StepRecord, StepSink};

/// The MCAP writer plus what every JSON message write needs.
struct JsonOut {
    mcap: mcap::Writer<BufWriter<File>>,
    /// The `.partial` file being written, for error messages.
    path: PathBuf,
    /// Serialization buffer reused across messages.
    json: Vec<u8>,
    sequence: u32,
}

/// A channel added to the file.
#[derive(Debug, Clone, Copy)]
struct Channel {
    id: u16,
    topic: &'static str,
}

impl JsonOut {
    fn add_channel(&mut self, topic: &Topic) -> Result<Channel, String> {
        let what = |e: mcap::McapError| format!("adding channel {} to {}: {e}", topic.name, self.path.display());
        let schema = self.mcap.add_schema(topic.schema_name, "jsonschema", topic.schema.as_bytes()).map_err(what)?;
        let id = self.mcap.add_channel(schema, topic.name, "json", &BTreeMap::new()).map_err(what)?;
        Ok(Channel { id, topic: topic.name })
    }

    /// Writes `message` as JSON on `channel` at log time `time_ns`.
    fn write<T: Serialize>(&mut self, channel: Channel, time_ns: u64, message: &T) -> Result<(), String> {
        self.json.clear();
        serde_json::to_writer(&mut self.json, message)
            .map_err(|e| format!("serializing a {} message: {e}", channel.topic))?;
        let header = mcap::records::MessageHeader {
            channel_id: channel.id,
            sequence: self.sequence,
            log_time: time_ns,
            publish_time: time_ns,
        };
        self.sequence = self.sequence.wrapping_add(1);
        self.mcap
            .write_to_known_channel(&header, &self.json)
            .map_err(|e| format!("writing a {} message to {}: {e}", channel.topic, self.path.display()))
    }
}

/// Channels added when the file is created; the joint channel is added on the first step with joints.
struct Channels {
    image: Channel,
    pose: Channel,
    tf: Channel,
    twist: Channel,
    errors: Channel,
    summary: Channel,
}

/// Writes one servo episode to an MCAP file, step by step (see the module docs for the topics).
///
/// Dropping it without [`finish`](Self::finish) leaves only the `.mcap.partial` file.
pub struct McapEpisodeWriter {
    out: JsonOut,
    channels: Channels,
    joints: Option<Channel>,
    depth: Option<Channel>,
    meta: EpisodeMeta,
    path: PathBuf,
    /// Base64 buffer reused across images.
    base64: String,
    last_time_ns: Option<u64>,
    steps_logged: usize,
}

impl McapEpisodeWriter {
    /// Starts the episode file that [`finish`](Self::finish) will rename to `path`, writing to
    /// `path.with_extension("mcap.partial")` until then; logs the world→desired camera transform at t = 0.
    pub fn create(path: &Path, meta: &EpisodeMeta) -> Result<Self, String> {
        meta.check()?;
        let partial = path.with_extension("mcap.partial");
        let file = File::create(&partial)
            .map_err(|e| format!("cannot create {}: {e} (expected a writable, existing folder)", partial.display()))?;
        // Zstd level 1 keeps most of level 3's ratio at half its time on textured images; one
        // thread, because episodes run in parallel and the writer must not spawn its own pool.
        let options = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_level(1)
            .compression_threads(0);
        let mcap = options
            .create(BufWriter::new(file))
            .map_err(|e| format!("cannot start an MCAP file at {}: {e}", partial.display()))?;
        let mut out = JsonOut { mcap, path: partial, json: Vec::new(), sequence: 0 };
        let channels = Channels {
            image: out.add_channel(&IMAGE)?,
            pose: out.add_channel(&POSE)?,
            tf: out.add_channel(&TF)?,
            twist: out.add_channel(&TWIST)?,
            errors: out.add_channel(&ERRORS)?,
            summary: out.add_channel(&SUMMARY)?,
        };
        let desired_frame = format!("desired_{}", meta.frame_id_camera);
        let desired = FrameTransform::new(Time::from_ns(0), &meta.frame_id_world, &desired_frame, &meta.desired_pose);
        out.write(channels.tf, 0, &desired)?;
        Ok(McapEpisodeWriter {
            out,
            channels,
            joints: None,
            depth: None,
            meta: meta.clone(),
            path: path.to_path_buf(),
            base64: String::new(),
            last_time_ns: None,
            steps_logged: 0,
        })
    }

    /// Writes the `/servo/summary` message and the metadata record, closes the file and moves it
    /// to its final name, which it returns.
    pub fn finish(mut self, metrics: &EpisodeMetrics) -> Result<PathBuf, String> {
        let time_ns = self.last_time_ns.unwrap_or(0);
        let summary = EpisodeSummary {
            timestamp: Time::from_ns(time_ns),
            controller: &self.meta.controller,
            scenario: &self.meta.scenario,
            dt: self.meta.dt,
            image_every: self.meta.image_every,
            steps_logged: self.steps_logged,
            metrics,
        };
        self.out.write(self.channels.summary, time_ns, &summary)?;
        let partial = self.out.path.clone();
        let mcap_error = |what: &str, e: mcap::McapError| format!("{what} {}: {e}", partial.display());
        let metadata = mcap::records::Metadata { name: METADATA_NAME.into(), metadata: self.metadata(metrics) };
        self.out.mcap.write_metadata(&metadata).map_err(|e| mcap_error("writing the metadata record to", e))?;
        self.out.mcap.finish().map_err(|e| mcap_error("closing", e))?;
        let file = self
            .out
            .mcap
            .into_inner()
            .into_inner()
            .map_err(|e| format!("flushing {}: {}", partial.display(), e.error()))?;
        file.sync_all().map_err(|e| format!("syncing {}: {e}", partial.display()))?;
        std::fs::rename(&partial, &self.path)
            .map_err(|e| format!("renaming {} to {}: {e}", partial.display(), self.path.display()))?;
        Ok(self.path)
    }

    /// The episode's metadata record: its meta and outcome as strings.
    fn metadata(&self, metrics: &EpisodeMetrics) -> BTreeMap<String, String> {
        let m = &self.meta;
        // Row-major, as a 4×4 reads on paper.
        let desired: Vec<f64> = m.desired_pose.transpose().iter().copied().collect();
        [
            ("controller", m.controller.clone()),
            ("scenario", m.scenario.clone()),
            ("dt", m.dt.to_string()),
            ("image_every", m.image_every.to_string()),
            ("frame_id_world", m.frame_id_world.clone()),
            ("frame_id_camera", m.frame_id_camera.clone()),
            ("desired_pose_row_major", serde_json::to_string(&desired).unwrap_or_default()),
            ("stop_reason", metrics.stop_reason.as_str().into()),
            ("steps", metrics.steps.to_string()),
            ("success", metrics.success.to_string()),
            ("strict_success", metrics.strict_success.to_string()),
            ("writer", concat!("fusionservo-sim ", env!("CARGO_PKG_VERSION")).into()),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect()
    }

    /// Log time of `step` in ns, checked to be finite, non-negative and after the previous step.
    fn step_time_ns(&self, step: &StepRecord) -> Result<u64, String> {
        let ns = step.time * 1e9;
        if !(ns.is_finite() && ns >= 0.0 && ns < u64::MAX as f64) {
            return Err(format!("step {} has time {} s; expected a finite time ≥ 0", step.step, step.time));
        }
        let ns = ns.round() as u64;
        match self.last_time_ns {
            Some(last) if ns <= last => Err(format!(
                "step {} has time {} s, not after the previous step's {} s; expected increasing times",
                step.step,
                step.time,
                last as f64 * 1e-9
            )),
            _ => Ok(ns),
        }
    }

    /// The channel of `topic` held in `slot`, added to the file when first needed (joint states
    /// and depth exist only for some robots and scenes).
    fn lazy_channel(out: &mut JsonOut, slot: &mut Option<Channel>, topic: &Topic) -> Result<Channel, String> {
        match *slot {
            Some(channel) => Ok(channel),
            None => {
                let channel = out.add_channel(topic)?;
                *slot = Some(channel);
                Ok(channel)
            }
        }
    }
}

impl StepSink for McapEpisodeWriter {
    fn record(&mut self, step: &StepRecord, image: &[u8], depth: Option<&[f32]>, width: usize, height: usize) -> Result<(), String> {
        let time_ns = self.step_time_ns(step)?;
        finite_pose(&step.camera_pose, &format!("the camera pose of step {}", step.step))?;
        let errors = [step.translation_error, step.rotation_error, step.pixel_mse];
        if !errors.iter().all(|e| e.is_finite()) {
            return Err(format!("step {} has errors {errors:?}; expected finite values", step.step));
        }
        if let Some(q) = step.joints.filter(|q| !q.iter().all(|v| v.is_finite())) {
            return Err(format!("step {} has joints {q:?}; expected finite angles", step.step));
        }
        let expected = width.checked_mul(height).and_then(|n| n.checked_mul(3));
        if expected != Some(image.len()) {
            return Err(format!(
                "step {} image has {} bytes; expected {width}×{height}×3 RGB bytes",
                step.step,
                image.len()
            ));
        }
        if let Some(depth) = depth.filter(|d| d.len() != width * height) {
            return Err(format!("step {} depth has {} values; expected {width}×{height}", step.step, depth.len()));
        }
        let timestamp = Time::from_ns(time_ns);
        let meta = &self.meta;
        if step.step.is_multiple_of(meta.image_every) {
            self.base64.clear();
            base64::engine::general_purpose::STANDARD.encode_string(image, &mut self.base64);
            let message = RawImage {
                timestamp,
                frame_id: &meta.frame_id_camera,
                width,
                height,
                encoding: "rgb8",
                step: width * 3,
                data: &self.base64,
            };
            self.out.write(self.channels.image, time_ns, &message)?;
            if let Some(depth) = depth {
                let bytes: Vec<u8> = depth.iter().flat_map(|z| z.to_le_bytes()).collect();
                self.base64.clear();
                base64::engine::general_purpose::STANDARD.encode_string(&bytes, &mut self.base64);
                let message = RawImage {
                    timestamp,
                    frame_id: &meta.frame_id_camera,
                    width,
                    height,
                    encoding: "32FC1",
                    step: width * 4,
                    data: &self.base64,
                };
                let channel = Self::lazy_channel(&mut self.out, &mut self.depth, &DEPTH)?;
                self.out.write(channel, time_ns, &message)?;
            }
        }
        let pose = Pose::from_matrix(&step.camera_pose);
        self.out.write(self.channels.pose, time_ns, &PoseInFrame { timestamp, frame_id: &meta.frame_id_world, pose })?;
        let tf = FrameTransform::new(timestamp, &meta.frame_id_world, &meta.frame_id_camera, &step.camera_pose);
        self.out.write(self.channels.tf, time_ns, &tf)?;
        let twist = ServoTwist {
            timestamp,
            step: step.step,
            frame_id: &meta.frame_id_camera,
            commanded: Twist::from(&step.commanded_twist),
            applied: Twist::from(&step.applied_twist),
        };
        self.out.write(self.channels.twist, time_ns, &twist)?;
        let errors = ServoErrors {
            timestamp,
            step: step.step,
            translation_error_m: step.translation_error,
            rotation_error_rad: step.rotation_error,
            pixel_mse: step.pixel_mse,
        };
        self.out.write(self.channels.errors, time_ns, &errors)?;
        if let Some(positions) = &step.joints {
            let channel = Self::lazy_channel(&mut self.out, &mut self.joints, &JOINTS)?;
            let states = JointStates {
                timestamp,
                step: step.step,
                names: UR5_JOINT_NAMES,
                positions,
                velocities: step.joint_velocities.as_ref().map_or(&[], |v| &v[..]),
            };
            self.out.write(channel, time_ns, &states)?;
        }
        self.last_time_ns = Some(time_ns);
        self.steps_logged += 1;
        Ok(())
    }
}
