//! The `/api/status` document and the one place it is built (product spec §5).
//!
//! The controller task calls [`StatusBuilder::build`] after every cycle it publishes; the
//! daemon calls [`StatusBuilder::initial`] for the snapshot before the first cycle. Both take
//! the config part from [`ConfigStatus::of`] and the camera counters from the sensors'
//! [`SensorStats`], so the document's fields are filled in one place and nowhere patched
//! afterwards. The router only serialises what it is handed.

use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::core::{CoreSnapshot, Time};
use crate::tasks::reload::ConfigState;
use crate::tasks::sensors::SensorStats;

/// The `/api/status` document (product spec §5 plus the fields agreed for the dashboard).
///
/// Times (`since_ms`, `now_ms`, `events[].t_ms`) are milliseconds on the daemon's monotonic
/// time line (since start), so `now_ms - since_ms` is how long the current state has lasted.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Status {
    /// Safety state name (product spec §6).
    pub state: String,
    /// Why the robot is slowed or stopped, or null.
    pub cause: Option<String>,
    /// When the current state was entered.
    pub since_ms: u64,
    /// When this snapshot was taken.
    pub now_ms: u64,
    /// The commanded speed fraction, 0..1 (0 while stopped).
    pub speed_fraction: f64,
    /// Minimum person-robot separation, null when nobody is seen.
    pub min_separation_m: Option<f64>,
    /// Separation the law requires at the current speed.
    pub protective_separation_m: Option<f64>,
    /// The closest robot-link/body-part pair, or null.
    pub closest: Option<ClosestStatus>,
    /// One entry per configured camera.
    pub cameras: Vec<CameraStatus>,
    /// The robot link and the latest robot state.
    pub robot: RobotLinkStatus,
    /// The running config.
    pub config: ConfigStatus,
    /// Shapes for the dashboard's 3D view.
    pub geometry: GeometryStatus,
    /// The separation law's parameters.
    pub zones: ZonesStatus,
    /// The last state changes, oldest first (at most [`MAX_EVENTS`]).
    pub events: Vec<StateEvent>,
    /// The latches set now (restored ones included), with their phase.
    #[serde(default)]
    pub latches: Vec<crate::core::snapshot::LatchSnapshot>,
    /// An operator reset is needed before the robot may move: a latch awaits it, or the start
    /// interlock holds the robot in `startup`.
    #[serde(default)]
    pub reset_required: bool,
    /// The start interlock holds the robot in `startup` until an operator start.
    #[serde(default)]
    pub awaiting_operator_start: bool,
    /// A loosening config change is deferred (until the robot is stopped or the cell clear, and
    /// no latch waits for a reset).
    #[serde(default)]
    pub config_deferred: bool,
    /// Persons the tracker lost (ghosts): held where last seen with a growing reach, counted
    /// like a person until evidence drops them.
    #[serde(default)]
    pub ghosts: Vec<crate::core::snapshot::GhostSnapshot>,
}

/// How many state changes `/api/status` keeps.
pub const MAX_EVENTS: usize = 50;

/// The closest pair of the latest separation computation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClosestStatus {
    /// Robot link name (`geometry::RobotLink::as_str`).
    pub link: String,
    /// Tracker body id.
    pub body_id: u64,
    /// Bone or joint name.
    pub part: String,
    /// Witness point on the robot, world frame, metres.
    pub robot_point: [f64; 3],
    /// Witness point on the person, world frame, metres.
    pub human_point: [f64; 3],
    /// Surface-to-surface distance, metres.
    pub distance_m: f64,
}

/// One camera's health.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraStatus {
    /// Configured id.
    pub id: String,
    /// Whether the camera must be fresh for the robot to move.
    pub required: bool,
    /// A sensor connection from this camera is open.
    pub connected: bool,
    /// The newest accepted frame is within the camera's timeout.
    pub fresh: bool,
    /// Age of the newest accepted frame, null before the first.
    pub age_ms: Option<f64>,
    /// Bodies in the newest accepted frame.
    pub bodies: usize,
    /// Accepted frames per second over the last second.
    pub fps: f64,
    /// Frames rejected since start.
    pub rejects_total: u64,
    /// Accepted frames a newer one of the same camera replaced before the controller took
    /// them (latest wins): each is a decision not made on that frame. Growing means the
    /// controller falls behind its cameras.
    #[serde(default)]
    pub superseded_total: u64,
}

/// The robot link and the latest state sample (nulls before the first sample).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotLinkStatus {
    /// The link is up.
    pub connected: bool,
    /// Age of the newest state sample.
    pub age_ms: Option<f64>,
    /// `actual_q`, radians.
    pub q: Option<[f64; 6]>,
    /// `actual_TCP_pose`: metres and rotation vector.
    pub tcp_pose: Option<[f64; 6]>,
    /// Controller speed scaling, 0..1.
    pub speed_scaling: Option<f64>,
    /// Speed slider, 0..1.
    pub target_speed_fraction: Option<f64>,
    /// UR `robot_mode`.
    pub robot_mode: Option<i32>,
    /// UR `safety_mode`.
    pub safety_mode: Option<i32>,
    /// UR `runtime_state`.
    pub runtime_state: Option<u32>,
}

/// The running config.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ConfigStatus {
    /// sha256 of the file's bytes, hex.
    pub sha256: String,
    /// Wall-clock time the running config was loaded, RFC 3339.
    pub loaded_at: String,
    /// Path it was loaded from.
    pub path: String,
    /// Whether the last (re)load attempt succeeded.
    pub last_reload_successful: bool,
    /// Problems of the last rejected reload, each `key.path: message`.
    pub last_reload_problems: Vec<String>,
    /// Keys changed by the last reload that only take effect after a restart.
    pub restart_required: Vec<String>,
}

/// Shapes for the dashboard's 3D view.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct GeometryStatus {
    /// Robot link capsules at the latest joint angles.
    pub robot_capsules: Vec<CapsuleStatus>,
    /// Bodies as last seen, per camera, world frame.
    pub bodies: Vec<BodyStatus>,
    /// Camera poses.
    pub cameras: Vec<CameraPoseStatus>,
}

/// One robot link capsule.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CapsuleStatus {
    /// Link name.
    pub link: String,
    /// Segment start, metres.
    pub a: [f64; 3],
    /// Segment end, metres.
    pub b: [f64; 3],
    /// Radius, metres.
    pub radius: f64,
}

/// One tracked body.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BodyStatus {
    /// Camera id.
    pub camera: String,
    /// Tracker body id.
    pub id: u64,
    /// Joint set name (`kinect_v2_25`, `k4abt_32`).
    pub joint_set: String,
    /// `[x, y, z, confidence]` per joint, null for a missing joint.
    pub joints: Vec<Option<[f64; 4]>>,
}

/// One camera pose.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraPoseStatus {
    /// Camera id.
    pub id: String,
    /// Position, world frame, metres.
    pub position: [f64; 3],
    /// Unit viewing direction, world frame.
    pub forward: [f64; 3],
    /// Horizontal and vertical field of view, degrees.
    pub fov_deg: [f64; 2],
}

/// The separation law's parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ZonesStatus {
    /// `zones` or `iso15066`.
    pub law: String,
    /// Stop distance (zones law), metres.
    pub stop_distance_m: Option<f64>,
    /// Slow distance (zones law), metres.
    pub slow_distance_m: Option<f64>,
    /// Margin the separation must clear before a resume, metres.
    pub resume_hysteresis_m: Option<f64>,
}

/// One state change.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StateEvent {
    /// When, on the monotonic time line.
    pub t_ms: u64,
    /// The state entered.
    pub state: String,
    /// Its cause, or null.
    pub cause: Option<String>,
}

impl Status {
    /// The snapshot before the controller's first cycle: stopped, nothing known.
    pub fn initial(config: ConfigStatus, zones: ZonesStatus) -> Status {
        Status {
            state: "startup".to_owned(),
            cause: Some("starting".to_owned()),
            since_ms: 0,
            now_ms: 0,
            speed_fraction: 0.0,
            min_separation_m: None,
            protective_separation_m: None,
            closest: None,
            cameras: Vec::new(),
            robot: RobotLinkStatus::disconnected(),
            config,
            geometry: GeometryStatus::default(),
            zones,
            events: Vec::new(),
            latches: Vec::new(),
            reset_required: false,
            awaiting_operator_start: false,
            ghosts: Vec::new(),
            config_deferred: false,
        }
    }

    /// Why the daemon is not ready (empty when ready): the robot link is down or stale, or a
    /// required camera is not fresh.
    pub fn not_ready_reasons(&self) -> Vec<String> {
        let mut reasons = Vec::new();
        if !self.robot.connected {
            reasons.push("robot link down".to_owned());
        }
        for camera in self.cameras.iter().filter(|c| c.required) {
            if !camera.connected {
                reasons.push(format!("camera {} not connected", camera.id));
            } else if !camera.fresh {
                reasons.push(format!("camera {} stale", camera.id));
            }
        }
        reasons
    }
}

impl ConfigStatus {
    /// The running config's part of the document.
    pub fn of(state: &ConfigState) -> ConfigStatus {
        ConfigStatus {
            sha256: state.config.sha256.clone(),
            loaded_at: state.loaded_at.clone(),
            path: state.path.display().to_string(),
            last_reload_successful: state.last_reload_successful,
            last_reload_problems: state.last_problems.clone(),
            restart_required: state.restart_required.clone(),
        }
    }
}

impl RobotLinkStatus {
    /// No link, no state.
    pub fn disconnected() -> RobotLinkStatus {
        RobotLinkStatus {
            connected: false,
            age_ms: None,
            q: None,
            tcp_pose: None,
            speed_scaling: None,
            target_speed_fraction: None,
            robot_mode: None,
            safety_mode: None,
            runtime_state: None,
        }
    }
}

/// Builds `/api/status`: the only code that fills a [`Status`] from the daemon's state.
#[derive(Debug, Clone, Default)]
pub struct StatusBuilder {
    /// The sensors' per-camera counters (connections, rate, rejects); without them a camera
    /// counts as connected while it is fresh and its rate and rejects read 0.
    sensors: Option<Arc<SensorStats>>,
}

impl StatusBuilder {
    /// A builder that takes the camera counters from `sensors`.
    pub fn new(sensors: Option<Arc<SensorStats>>) -> StatusBuilder {
        StatusBuilder { sensors }
    }

    /// The snapshot before the controller's first cycle: stopped, nothing known, the running
    /// config and the law's name and hysteresis from the config.
    pub fn initial(&self, config: &ConfigState) -> Status {
        let safety = &config.config.safety;
        Status::initial(
            ConfigStatus::of(config),
            ZonesStatus {
                law: safety.law.name().to_owned(),
                stop_distance_m: None,
                slow_distance_m: None,
                resume_hysteresis_m: Some(safety.resume_hysteresis_m),
            },
        )
    }

    /// The document for the core's `snapshot` at `now` under the running `config`.
    #[must_use]
    pub fn build(&self, snapshot: &CoreSnapshot, now: Time, config: &ConfigState) -> Status {
        let robot = &snapshot.robot;
        let latest = robot.status.as_ref();
        Status {
            latches: snapshot.latches.clone(),
            reset_required: snapshot.awaiting_operator_start
                || snapshot.latches.iter().any(|l| l.manual),
            awaiting_operator_start: snapshot.awaiting_operator_start,
            ghosts: snapshot.ghosts.clone(),
            config_deferred: snapshot.config_pending,
            state: snapshot.state.clone(),
            cause: snapshot.cause.clone(),
            since_ms: snapshot.since_ms,
            now_ms: now.as_nanos() / 1_000_000,
            speed_fraction: snapshot.speed_fraction,
            min_separation_m: snapshot.min_separation_m,
            protective_separation_m: snapshot.protective_separation_m,
            closest: snapshot.closest.as_ref().map(|c| ClosestStatus {
                link: c.link.clone(),
                body_id: c.body_id,
                part: c.part.clone(),
                robot_point: c.robot_point,
                human_point: c.human_point,
                distance_m: c.distance_m,
            }),
            cameras: {
                // One pass over the sensors' counters, not one per camera.
                let counters = self
                    .sensors
                    .as_ref()
                    .map(|stats| stats.snapshot(now))
                    .unwrap_or_default();
                snapshot
                    .cameras
                    .iter()
                    .map(|c| {
                        let counted = counters.iter().find(|s| s.camera == c.id);
                        CameraStatus {
                            id: c.id.clone(),
                            required: c.required,
                            // Without the sensors' connection count, fresh frames mean a link.
                            connected: counted.map_or(c.fresh, |s| s.connections > 0),
                            fresh: c.fresh,
                            age_ms: c.age_ms.map(|ms| ms as f64),
                            bodies: c.bodies,
                            fps: counted.and_then(|s| s.fps).unwrap_or(0.0),
                            rejects_total: counted.map_or(0, |s| s.rejects_total),
                            superseded_total: counted.map_or(0, |s| s.superseded_total),
                        }
                    })
                    .collect()
            },
            robot: RobotLinkStatus {
                connected: robot.connected,
                age_ms: robot.age_ms.map(|ms| ms as f64),
                q: latest.map(|s| s.q),
                tcp_pose: latest.map(|s| s.tcp_pose),
                speed_scaling: latest.map(|s| s.speed_scaling),
                target_speed_fraction: latest.map(|s| s.target_speed_fraction),
                robot_mode: latest.map(|s| s.robot_mode),
                safety_mode: latest.map(|s| s.safety_mode),
                runtime_state: latest.map(|s| s.runtime_state),
            },
            config: ConfigStatus::of(config),
            geometry: GeometryStatus {
                robot_capsules: snapshot
                    .robot_capsules
                    .iter()
                    .map(|c| CapsuleStatus {
                        link: c.link.clone(),
                        a: c.a,
                        b: c.b,
                        radius: c.radius,
                    })
                    .collect(),
                bodies: snapshot
                    .bodies
                    .iter()
                    .map(|b| BodyStatus {
                        camera: b.camera.clone(),
                        id: b.id,
                        joint_set: b.joint_set.clone(),
                        joints: b.joints.clone(),
                    })
                    .collect(),
                cameras: config
                    .config
                    .cameras
                    .iter()
                    .map(|c| {
                        let pose = c.spec.extrinsics.camera_to_world;
                        let t = pose.translation.vector;
                        // Depth cameras look along their optical z axis.
                        let forward = pose.rotation * nalgebra::Vector3::z();
                        CameraPoseStatus {
                            id: c.id.clone(),
                            position: [t.x, t.y, t.z],
                            forward: [forward.x, forward.y, forward.z],
                            fov_deg: c.fov_deg,
                        }
                    })
                    .collect(),
            },
            zones: ZonesStatus {
                law: snapshot.zones.law.clone(),
                stop_distance_m: snapshot.zones.stop_distance_m,
                slow_distance_m: snapshot.zones.slow_distance_m,
                resume_hysteresis_m: Some(snapshot.zones.resume_hysteresis_m),
            },
            events: snapshot
                .events
                .iter()
                .map(|e| StateEvent {
                    t_ms: e.t_ms,
                    state: e.state.clone(),
                    cause: e.cause.clone(),
                })
                .collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use super::*;
    use crate::config::Config;
    use crate::core::Controller;
    use crate::protocol::sensor::RejectReason;

    const EXAMPLE: &str = include_str!("../../config/cellguard.toml");

    fn setup() -> (ConfigState, CoreSnapshot) {
        let config = Config::from_toml_str(EXAMPLE).expect("example config");
        let core = Controller::new(config.core.clone(), Time::ZERO);
        let state = ConfigState::initial(config, Path::new("/etc/cellguard/cellguard.toml"));
        (state, core.snapshot())
    }

    /// The keys of a JSON object, recursively for nested objects (arrays are not entered).
    fn keys(value: &serde_json::Value, prefix: &str, out: &mut Vec<String>) {
        if let Some(map) = value.as_object() {
            for (key, inner) in map {
                let path = format!("{prefix}{key}");
                keys(inner, &format!("{path}."), out);
                out.push(path);
            }
        }
    }

    #[test]
    fn camera_counters_come_from_the_sensors_when_they_are_there() {
        let (config, snapshot) = setup();
        let now = Time::from_millis(1_500);
        let id = config.config.cameras[0].id.clone();
        let without = StatusBuilder::new(None).build(&snapshot, now, &config);
        let camera = &without.cameras[0];
        assert_eq!(camera.id, id);
        assert!(!camera.fresh, "no frame yet");
        assert_eq!(camera.connected, camera.fresh);
        assert_eq!((camera.fps, camera.rejects_total), (0.0, 0));

        let stats = Arc::new(SensorStats::new(
            config.config.cameras.iter().map(|c| c.id.as_str()),
            None,
        ));
        stats.connection(&id, true);
        stats.rejected(&id, RejectReason::Frozen);
        stats.rejected(&id, RejectReason::Frozen);
        let with = StatusBuilder::new(Some(stats)).build(&snapshot, now, &config);
        let camera = &with.cameras[0];
        assert!(camera.connected, "one open connection counts, fresh or not");
        assert!(!camera.fresh);
        assert_eq!(camera.rejects_total, 2);
        assert_eq!(with.now_ms, 1_500);
    }

    #[test]
    fn the_initial_document_has_the_shape_of_a_built_one() {
        let (config, snapshot) = setup();
        let builder = StatusBuilder::default();
        let initial = serde_json::to_value(builder.initial(&config)).expect("json");
        let built =
            serde_json::to_value(builder.build(&snapshot, Time::ZERO, &config)).expect("json");
        let (mut a, mut b) = (Vec::new(), Vec::new());
        keys(&initial, "", &mut a);
        keys(&built, "", &mut b);
        a.sort();
        b.sort();
        assert_eq!(a, b);
        // Product spec §5's fields, by name.
        for key in [
            "state",
            "cause",
            "since_ms",
            "speed_fraction",
            "min_separation_m",
            "protective_separation_m",
            "closest",
            "cameras",
            "robot.connected",
            "robot.q",
            "robot.tcp_pose",
            "robot.speed_scaling",
            "robot.target_speed_fraction",
            "robot.robot_mode",
            "robot.safety_mode",
            "robot.runtime_state",
            "config.sha256",
            "config.loaded_at",
        ] {
            assert!(b.iter().any(|k| k == key), "{key} missing");
        }
        assert_eq!(initial["config"], built["config"]);
        assert_eq!(initial["zones"]["law"], built["zones"]["law"]);
        assert_eq!(initial["state"], "startup");
    }
}
