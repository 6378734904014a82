//! Converter from the Azure Kinect body tracking `offline_processor` JSON export
//! (microsoft/Azure-Kinect-Samples) into a recording, so captured sessions can be replayed.
//!
//! The export has positions in millimetres in the depth camera frame, device timestamps in
//! microseconds and no per-joint confidence. The converter applies the configured camera's
//! pose (its `[[cameras]]` entry with `joint_set = "k4abt_32"`), maps device time to receive
//! time as `t0 + (timestamp - first timestamp)`, sets every confidence to 1 (the SDK exports
//! only joints it reports, and an occluded joint is still a person), and, since the export
//! holds no robot data, adds a stationary robot at `robot_q` (RUNNING, speed 1) at
//! `robot_rate_hz` so that the replayed core is judged on the people alone.

use serde::Deserialize;

use crate::config::Config;
use crate::core::{CameraObservation, Input, RobotStatus, Time};
use crate::perception::skeleton::validate_skeleton;
use crate::protocol::sensor::{Skeleton, WireBody};

use super::{RECORDING_VERSION, RecordedEvent, Recording, RecordingError, RecordingHeader};

/// Conversion options.
#[derive(Debug, Clone, PartialEq)]
pub struct ConvertOptions {
    /// The camera id to attribute the frames to (default: the first `k4abt_32` camera).
    pub camera_id: Option<String>,
    /// A stationary robot at these joint angles; `None` adds no robot data.
    pub robot_q: Option<[f64; 6]>,
    /// Rate of the synthetic robot status, Hz.
    pub robot_rate_hz: f64,
    /// Receive time of the first frame, ns.
    pub t0_ns: u64,
}

impl Default for ConvertOptions {
    fn default() -> Self {
        ConvertOptions {
            camera_id: None,
            robot_q: Some([
                0.0,
                -std::f64::consts::FRAC_PI_2,
                0.0,
                -std::f64::consts::FRAC_PI_2,
                0.0,
                0.0,
            ]),
            robot_rate_hz: 125.0,
            t0_ns: 1_000_000_000,
        }
    }
}

#[derive(Debug, Deserialize)]
struct Export {
    frames: Vec<ExportFrame>,
}

#[derive(Debug, Deserialize)]
struct ExportFrame {
    timestamp_usec: u64,
    #[serde(default)]
    frame_id: Option<u64>,
    #[serde(default)]
    bodies: Vec<ExportBody>,
}

#[derive(Debug, Deserialize)]
struct ExportBody {
    body_id: u64,
    joint_positions: Vec<[f64; 3]>,
}

/// Whether a file looks like an `offline_processor` export rather than a recording: a JSON
/// object whose first line is not a recording header and which has the export's keys (the
/// sample writes keys sorted, so `k4abt_sdk_version` may come after all the frames).
pub fn looks_like_export(text: &str) -> bool {
    let first_line = text.lines().next().unwrap_or("");
    text.trim_start().starts_with('{')
        && !first_line.contains("\"recording_header\"")
        && (text.contains("\"k4abt_sdk_version\"")
            || (text.contains("\"frames\"") && text.contains("\"joint_positions\"")))
}

/// Converts an export into a recording under `config_text`.
pub fn convert(
    export_text: &str,
    config_text: &str,
    options: &ConvertOptions,
) -> Result<Recording, RecordingError> {
    let err = |m: String| RecordingError::K4abt(m);
    let export: Export =
        serde_json::from_str(export_text).map_err(|e| err(format!("not an export: {e}")))?;
    let config = Config::from_toml_str(config_text)
        .map_err(|e| RecordingError::Config(e.problem_lines().join("; ")))?;
    let camera = config
        .cameras
        .iter()
        .find(|c| match &options.camera_id {
            Some(id) => c.id == *id,
            None => c.joint_set() == crate::core::JointSet::K4abt32,
        })
        .ok_or_else(|| err("no [[cameras]] entry with joint_set = \"k4abt_32\"".into()))?;
    // The export is always millimetres; a units pin in the config is about the live wire.
    let mut spec = camera.spec;
    spec.units = None;
    let first = export.frames.first().map_or(0, |f| f.timestamp_usec);
    let mut events = Vec::new();
    let mut last_t = options.t0_ns;
    for (i, frame) in export.frames.iter().enumerate() {
        let dt_ns = frame
            .timestamp_usec
            .saturating_sub(first)
            .saturating_mul(1000);
        let t_ns = options.t0_ns.saturating_add(dt_ns);
        last_t = last_t.max(t_ns);
        let seq = frame.frame_id.unwrap_or(i as u64);
        let wire = Skeleton {
            v: 1,
            camera_id: camera.id.clone(),
            seq,
            t_capture_ns: 0,
            t_sent_ns: None,
            frame_id: "camera".into(),
            units: "mm".into(),
            joint_set: "k4abt_32".into(),
            bodies: frame
                .bodies
                .iter()
                .map(|b| WireBody {
                    id: b.body_id,
                    joints: b
                        .joint_positions
                        .iter()
                        .map(|p| Some([p[0], p[1], p[2], 1.0]))
                        .collect(),
                })
                .collect(),
        };
        let bodies = validate_skeleton(&wire, &spec).map_err(|e| err(format!("frame {i}: {e}")))?;
        events.push(RecordedEvent::Input {
            t_ns,
            input: Input::Camera(CameraObservation {
                camera_id: camera.id.clone(),
                epoch: 0,
                seq,
                t_capture: Time::from_nanos(t_ns),
                joint_set: camera.joint_set(),
                bodies,
            }),
        });
    }
    if let Some(q) = options.robot_q {
        let tcp_pose = crate::kinematics::pose_to_ur(&config.core.robot.fk_flange(&q));
        let period_ns = (1e9 / options.robot_rate_hz.max(1.0)) as u64;
        events.push(RecordedEvent::Input {
            t_ns: options.t0_ns.saturating_sub(1),
            input: Input::RobotLinkUp,
        });
        let mut t = options.t0_ns.saturating_sub(period_ns);
        while t <= last_t {
            events.push(RecordedEvent::Input {
                t_ns: t,
                input: Input::RobotStatus(RobotStatus::at_rest(q, tcp_pose, t as f64 * 1e-9)),
            });
            t += period_ns.max(1);
        }
    }
    events.sort_by_key(RecordedEvent::time);
    Ok(Recording {
        header: RecordingHeader {
            kind: "recording_header".into(),
            v: RECORDING_VERSION,
            created: String::new(),
            daemon_version: env!("CARGO_PKG_VERSION").to_owned(),
            reason: "import".into(),
            config_sha256: crate::config::sha256_hex(config_text.as_bytes()),
            latches: Vec::new(),
            config: config_text.to_owned(),
        },
        events,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn detects_exports_but_not_recordings() {
        assert!(looks_like_export(
            r#"{ "k4abt_sdk_version": "1.1.2", "source_file": "a.mkv", "frames": [] }"#
        ));
        assert!(!looks_like_export(
            r#"{"type":"recording_header","v":1,"k4abt_sdk_version":""}"#
        ));
        assert!(!looks_like_export("[1,2]"));
    }
}
