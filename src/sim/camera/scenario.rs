//! Scenario files for the simulated camera (`config/scenarios/*.toml`): people as skeletons
//! moving along timed waypoints, arm poses over time, the cameras that watch them and the
//! faults those cameras suffer (drops, a freeze, a disconnect, silence, bad frames).
//!
//! Evaluation is a pure function of scenario time, so the same scenario gives the same
//! skeletons on every run; only the sending is clocked.

use serde::Deserialize;

use crate::core::JointSet;
use crate::perception::extrinsics::Extrinsics;
use crate::perception::joints::{LANDMARKS, Landmark, extras, landmark_index, parse_joint_set};
use crate::protocol::sensor::{Intrinsics, WireBody, WireJoint};
use crate::tasks::sensors::{PoseRaw, validate_pose};

/// The built-in scenario library (`cellguard demo --scenario NAME`).
pub const BUILTIN: &[(&str, &str)] = &[
    ("demo", include_str!("../../../config/scenarios/demo.toml")),
    (
        "approach_retreat",
        include_str!("../../../config/scenarios/approach_retreat.toml"),
    ),
    (
        "thesis_profile",
        include_str!("../../../config/scenarios/thesis_profile.toml"),
    ),
    (
        "two_people",
        include_str!("../../../config/scenarios/two_people.toml"),
    ),
    (
        "hand_raise",
        include_str!("../../../config/scenarios/hand_raise.toml"),
    ),
    (
        "reach_over_table",
        include_str!("../../../config/scenarios/reach_over_table.toml"),
    ),
    (
        "camera_dropout",
        include_str!("../../../config/scenarios/camera_dropout.toml"),
    ),
];

/// Kinect v2 depth intrinsics used when a scenario camera gives none (typical factory values).
pub const KINECT_V2_INTRINSICS: Intrinsics = Intrinsics {
    fx: 365.46,
    fy: 365.46,
    cx: 254.88,
    cy: 205.40,
};

/// A scenario could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// TOML syntax or shape.
    #[error("scenario is not valid TOML for this format")]
    Parse(#[source] toml::de::Error),
    /// Validation problems, each with its key path.
    #[error("invalid scenario: {}", .0.join("; "))]
    Invalid(Vec<String>),
    /// The file could not be read.
    #[error("cannot read scenario {path}")]
    Read {
        /// The path.
        path: String,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ScenarioRaw {
    name: Option<String>,
    description: Option<String>,
    duration_s: f64,
    #[serde(default, rename = "loop")]
    looped: bool,
    #[serde(default)]
    cameras: Vec<CameraRaw>,
    #[serde(default)]
    people: Vec<PersonRaw>,
    #[serde(default)]
    scene: Vec<BoxRaw>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct CameraRaw {
    id: String,
    rate_hz: f64,
    joint_set: String,
    #[serde(default)]
    frame_id: Option<String>,
    #[serde(default)]
    units: Option<String>,
    pose: PoseRaw,
    #[serde(default)]
    depth_width: Option<u32>,
    #[serde(default)]
    depth_height: Option<u32>,
    #[serde(default)]
    intrinsics: Option<Intrinsics>,
    #[serde(default)]
    events: Vec<EventRaw>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct EventRaw {
    kind: String,
    from_s: f64,
    to_s: f64,
    #[serde(default)]
    every_n: Option<u32>,
    #[serde(default)]
    bad: Option<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PersonRaw {
    id: u64,
    #[serde(default)]
    height_m: Option<f64>,
    #[serde(default)]
    visible_from_s: Option<f64>,
    #[serde(default)]
    visible_to_s: Option<f64>,
    #[serde(default)]
    face: Option<String>,
    waypoints: Vec<WaypointRaw>,
    #[serde(default)]
    poses: Vec<PoseEventRaw>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct WaypointRaw {
    x_m: f64,
    y_m: f64,
    #[serde(default)]
    t_s: Option<f64>,
    #[serde(default)]
    speed_mps: Option<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PoseEventRaw {
    t_s: f64,
    #[serde(default)]
    left: Option<String>,
    #[serde(default)]
    right: Option<String>,
    #[serde(default)]
    blend_s: Option<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct BoxRaw {
    min_m: [f64; 3],
    max_m: [f64; 3],
}

/// A loaded, validated scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    /// Name (file stem by default).
    pub name: String,
    /// One-line description.
    pub description: String,
    /// Length of one pass, seconds.
    pub duration_s: f64,
    /// Whether to play again from the start (sequence numbers keep increasing).
    pub looped: bool,
    /// The cameras.
    pub cameras: Vec<SimCameraSpec>,
    /// The people.
    pub people: Vec<Person>,
    /// Static boxes of the scene (tables, fixtures), world frame, for depth rendering.
    pub scene: Vec<([f64; 3], [f64; 3])>,
}

/// One simulated camera.
#[derive(Debug, Clone, PartialEq)]
pub struct SimCameraSpec {
    /// Camera id.
    pub id: String,
    /// Frames per second.
    pub rate_hz: f64,
    /// Joint set of the emitted skeletons.
    pub joint_set: JointSet,
    /// Whether joints are sent in the camera frame (true) or the world frame.
    pub camera_frame: bool,
    /// Whether positions are sent in millimetres.
    pub millimetres: bool,
    /// Camera-to-world pose.
    pub pose: Extrinsics,
    /// Depth image size.
    pub depth_size: (u32, u32),
    /// Depth intrinsics.
    pub intrinsics: Intrinsics,
    /// Faults, in time order.
    pub events: Vec<CameraEvent>,
}

/// What goes wrong with a camera for a while.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EventKind {
    /// Frames are not sent (every n-th with `every_n`); `seq` still advances, so the
    /// receiver sees gaps.
    Drop,
    /// The tracker freezes: the frame at `from_s` is repeated with new sequence numbers.
    Freeze,
    /// The connection is closed and reopened at `to_s`.
    Disconnect,
    /// Connected but nothing is sent.
    Silence,
    /// Bad frames replace the good ones.
    BadFrames(BadFrame),
    /// The tracker loses everyone: frames keep coming at the camera rate, fresh and empty
    /// (what Kinect and k4abt do with a person the arm occludes). Depth frames still show
    /// the scene.
    LosePeople,
}

/// The kind of bad frame to send.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BadFrame {
    /// Not JSON.
    MalformedJson,
    /// A body with one joint missing from the array.
    WrongJointCount,
    /// A coordinate of 1000 m.
    Absurd,
    /// A camera id nobody configured.
    UnknownCamera,
    /// A line over the 64 KiB limit.
    Overlong,
}

/// A fault window.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraEvent {
    /// The fault.
    pub kind: EventKind,
    /// Start, scenario seconds.
    pub from_s: f64,
    /// End, scenario seconds.
    pub to_s: f64,
    /// Only every n-th frame is affected (1 = all).
    pub every_n: u32,
}

/// An arm pose.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ArmPose {
    /// Hanging down.
    Down,
    /// Hand above the head (the stop sign).
    Raised,
    /// Pointing forward horizontally.
    Forward,
    /// Forward and down: reaching over a table.
    Reach,
}

impl ArmPose {
    fn parse(s: &str) -> Option<ArmPose> {
        match s {
            "down" => Some(ArmPose::Down),
            "raised" => Some(ArmPose::Raised),
            "forward" => Some(ArmPose::Forward),
            "reach" => Some(ArmPose::Reach),
            _ => None,
        }
    }

    /// Arm direction in the person frame (forward, left, up), `side` +1 left / -1 right.
    fn direction(self, side: f64) -> [f64; 3] {
        match self {
            ArmPose::Down => [0.0, 0.12 * side, -1.0],
            ArmPose::Raised => [0.05, 0.15 * side, 1.0],
            ArmPose::Forward => [1.0, 0.05 * side, 0.0],
            ArmPose::Reach => [1.0, 0.0, -0.35],
        }
    }
}

/// A timed waypoint (resolved times).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Waypoint {
    /// Arrival time, seconds.
    pub t_s: f64,
    /// Floor position, metres.
    pub xy: [f64; 2],
}

/// A change of arm pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseChange {
    /// Start of the change, seconds.
    pub t_s: f64,
    /// New left arm pose.
    pub left: Option<ArmPose>,
    /// New right arm pose.
    pub right: Option<ArmPose>,
    /// Blend time, seconds.
    pub blend_s: f64,
}

/// A simulated person.
#[derive(Debug, Clone, PartialEq)]
pub struct Person {
    /// Body id on the wire.
    pub id: u64,
    /// Standing height, metres.
    pub height_m: f64,
    /// Visible from this time.
    pub visible_from_s: f64,
    /// Visible until this time.
    pub visible_to_s: f64,
    /// Whether the person faces the robot (origin) rather than the walking direction.
    pub face_robot: bool,
    /// Waypoints with resolved arrival times.
    pub waypoints: Vec<Waypoint>,
    /// Arm pose changes in time order.
    pub poses: Vec<PoseChange>,
}

impl Scenario {
    /// Parses and validates a scenario.
    pub fn from_toml_str(text: &str, default_name: &str) -> Result<Scenario, ScenarioError> {
        let raw: ScenarioRaw = toml::from_str(text).map_err(ScenarioError::Parse)?;
        validate(raw, default_name)
    }

    /// Reads a scenario file.
    pub fn load(path: &std::path::Path) -> Result<Scenario, ScenarioError> {
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Read {
            path: path.display().to_string(),
            source,
        })?;
        let stem = path
            .file_stem()
            .and_then(|s| s.to_str())
            .unwrap_or("scenario");
        Scenario::from_toml_str(&text, stem)
    }

    /// A scenario of the built-in library by name.
    pub fn builtin(name: &str) -> Option<Scenario> {
        BUILTIN
            .iter()
            .find(|(n, _)| *n == name)
            .and_then(|(n, text)| Scenario::from_toml_str(text, n).ok())
    }

    /// A built-in name or a path.
    pub fn by_name_or_path(name_or_path: &str) -> Result<Scenario, ScenarioError> {
        match Scenario::builtin(name_or_path) {
            Some(s) => Ok(s),
            None => Scenario::load(std::path::Path::new(name_or_path)),
        }
    }

    /// Scenario time for a time since start (wraps when looped, clamps otherwise).
    pub fn scenario_time(&self, elapsed_s: f64) -> f64 {
        if self.looped && self.duration_s > 0.0 {
            elapsed_s.rem_euclid(self.duration_s)
        } else {
            elapsed_s.min(self.duration_s)
        }
    }

    /// Every visible person's landmarks in the world frame at scenario time `t`.
    pub fn people_at(&self, t: f64) -> Vec<(u64, [[f64; 3]; LANDMARKS.len()])> {
        self.people
            .iter()
            .filter(|p| t >= p.visible_from_s && t <= p.visible_to_s)
            .map(|p| (p.id, p.landmarks_at(t)))
            .collect()
    }
}

impl Person {
    /// Floor position and walking direction at time `t`.
    pub fn position_at(&self, t: f64) -> ([f64; 2], [f64; 2]) {
        let w = &self.waypoints;
        let mut heading = [0.0, 0.0];
        let mut pos = w[0].xy;
        for pair in w.windows(2) {
            let (a, b) = (pair[0], pair[1]);
            let d = [b.xy[0] - a.xy[0], b.xy[1] - a.xy[1]];
            let len = (d[0] * d[0] + d[1] * d[1]).sqrt();
            if len > 1e-9 {
                heading = [d[0] / len, d[1] / len];
            }
            if t <= a.t_s {
                break;
            }
            if t < b.t_s {
                let f = (t - a.t_s) / (b.t_s - a.t_s);
                pos = [a.xy[0] + f * d[0], a.xy[1] + f * d[1]];
                return (pos, heading);
            }
            pos = b.xy;
        }
        (pos, heading)
    }

    fn arm_at(&self, t: f64, left: bool) -> [f64; 3] {
        let side = if left { 1.0 } else { -1.0 };
        let mut current = ArmPose::Down.direction(side);
        for change in &self.poses {
            let Some(pose) = (if left { change.left } else { change.right }) else {
                continue;
            };
            if t < change.t_s {
                break;
            }
            let target = pose.direction(side);
            let f = if change.blend_s <= 0.0 {
                1.0
            } else {
                ((t - change.t_s) / change.blend_s).min(1.0)
            };
            current = normalize(lerp(normalize(current), normalize(target), f));
        }
        normalize(current)
    }

    /// Landmarks in the world frame at time `t` (index = `LANDMARKS` order).
    pub fn landmarks_at(&self, t: f64) -> [[f64; 3]; LANDMARKS.len()] {
        let (xy, heading) = self.position_at(t);
        let forward = if self.face_robot {
            let n = (xy[0] * xy[0] + xy[1] * xy[1]).sqrt();
            if n > 1e-6 {
                [-xy[0] / n, -xy[1] / n]
            } else {
                [1.0, 0.0]
            }
        } else if heading == [0.0, 0.0] {
            [1.0, 0.0]
        } else {
            heading
        };
        let left = [-forward[1], forward[0]];
        let h = self.height_m;
        let to_world = |f: f64, l: f64, u: f64| -> [f64; 3] {
            [
                xy[0] + f * forward[0] + l * left[0],
                xy[1] + f * forward[1] + l * left[1],
                u,
            ]
        };
        let add =
            |p: [f64; 3], d: [f64; 3], s: f64| [p[0] + d[0] * s, p[1] + d[1] * s, p[2] + d[2] * s];
        let arm_world = |dir: [f64; 3]| {
            normalize([
                dir[0] * forward[0] + dir[1] * left[0],
                dir[0] * forward[1] + dir[1] * left[1],
                dir[2],
            ])
        };
        let mut out = [[0.0; 3]; LANDMARKS.len()];
        let mut set = |l: Landmark, p: [f64; 3]| {
            if let Some(i) = LANDMARKS.iter().position(|x| *x == l) {
                out[i] = p;
            }
        };
        set(Landmark::Pelvis, to_world(0.0, 0.0, 0.53 * h));
        set(Landmark::SpineMid, to_world(0.0, 0.0, 0.63 * h));
        set(Landmark::SpineChest, to_world(0.0, 0.0, 0.74 * h));
        set(Landmark::Neck, to_world(0.0, 0.0, 0.83 * h));
        set(Landmark::Head, to_world(0.0, 0.0, 0.92 * h));
        for (side, sh, el, wr, ha, tip, th, hip, kn, an, ft) in [
            (
                1.0,
                Landmark::ShoulderLeft,
                Landmark::ElbowLeft,
                Landmark::WristLeft,
                Landmark::HandLeft,
                Landmark::HandTipLeft,
                Landmark::ThumbLeft,
                Landmark::HipLeft,
                Landmark::KneeLeft,
                Landmark::AnkleLeft,
                Landmark::FootLeft,
            ),
            (
                -1.0,
                Landmark::ShoulderRight,
                Landmark::ElbowRight,
                Landmark::WristRight,
                Landmark::HandRight,
                Landmark::HandTipRight,
                Landmark::ThumbRight,
                Landmark::HipRight,
                Landmark::KneeRight,
                Landmark::AnkleRight,
                Landmark::FootRight,
            ),
        ] {
            let shoulder = to_world(0.0, 0.115 * h * side, 0.81 * h);
            let dir = arm_world(self.arm_at(t, side > 0.0));
            let elbow = add(shoulder, dir, 0.186 * h);
            let wrist = add(elbow, dir, 0.146 * h);
            let hand = add(wrist, dir, 0.04 * h);
            set(sh, shoulder);
            set(el, elbow);
            set(wr, wrist);
            set(ha, hand);
            set(tip, add(hand, dir, 0.05 * h));
            set(th, add(wrist, [forward[0], forward[1], 0.0], 0.03 * h));
            set(hip, to_world(0.0, 0.055 * h * side, 0.52 * h));
            set(kn, to_world(0.01 * h, 0.055 * h * side, 0.285 * h));
            set(an, to_world(0.0, 0.055 * h * side, 0.045 * h));
            set(ft, to_world(0.06 * h, 0.055 * h * side, 0.01 * h));
        }
        out
    }
}

/// Largest tracker jitter the simulated camera adds to each coordinate, metres.
pub const JITTER_M: f64 = 0.001;

/// Deterministic tracker jitter in `[-JITTER_M, JITTER_M]` for one coordinate of one
/// landmark of one body at scene time `t` (a hash, no randomness, no clock). Real trackers
/// never report a person bit-identically twice; the daemon treats a run of identical frames
/// as a frozen tracker. Keyed on the scene time, so a `freeze` event (which repeats the scene
/// at `from_s`) repeats the jitter too, bit-identically.
pub fn jitter_m(t: f64, body_id: u64, landmark: usize, axis: usize) -> f64 {
    let mut h = t.to_bits()
        ^ body_id.wrapping_mul(0x9e37_79b9_7f4a_7c15)
        ^ ((landmark as u64) << 8 | axis as u64).wrapping_mul(0xc2b2_ae3d_27d4_eb4f);
    // splitmix64 finaliser.
    h = (h ^ (h >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    h = (h ^ (h >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    h ^= h >> 31;
    let unit = (h >> 11) as f64 / (1u64 << 53) as f64;
    (unit * 2.0 - 1.0) * JITTER_M
}

/// Landmarks with [`jitter_m`] added to every coordinate.
pub fn jittered(
    t: f64,
    body_id: u64,
    landmarks: &[[f64; 3]; LANDMARKS.len()],
) -> [[f64; 3]; LANDMARKS.len()] {
    let mut out = *landmarks;
    for (i, p) in out.iter_mut().enumerate() {
        for (axis, v) in p.iter_mut().enumerate() {
            *v += jitter_m(t, body_id, i, axis);
        }
    }
    out
}

/// Maps landmarks to a joint set's wire order, in the given frame and units, conf 1.
pub fn wire_body(
    id: u64,
    landmarks: &[[f64; 3]; LANDMARKS.len()],
    set: JointSet,
    transform: impl Fn([f64; 3]) -> [f64; 3],
    scale: f64,
) -> WireBody {
    let n = crate::perception::joints::joint_count(set);
    let mut joints: Vec<Option<WireJoint>> = vec![None; n];
    let to_wire = |p: [f64; 3]| {
        let c = transform(p);
        Some([c[0] * scale, c[1] * scale, c[2] * scale, 1.0])
    };
    for (i, l) in LANDMARKS.iter().enumerate() {
        if let Some(k) = landmark_index(set, *l) {
            joints[k] = to_wire(landmarks[i]);
        }
    }
    let at = |l: Landmark| landmarks[LANDMARKS.iter().position(|x| *x == l).unwrap_or(0)];
    for &(index, from, towards, f) in extras(set) {
        joints[index] = to_wire(lerp(at(from), at(towards), f));
    }
    WireBody { id, joints }
}

fn lerp(a: [f64; 3], b: [f64; 3], f: f64) -> [f64; 3] {
    [
        a[0] + (b[0] - a[0]) * f,
        a[1] + (b[1] - a[1]) * f,
        a[2] + (b[2] - a[2]) * f,
    ]
}

fn normalize(v: [f64; 3]) -> [f64; 3] {
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    if n < 1e-12 {
        [0.0, 0.0, -1.0]
    } else {
        [v[0] / n, v[1] / n, v[2] / n]
    }
}

fn validate(raw: ScenarioRaw, default_name: &str) -> Result<Scenario, ScenarioError> {
    let mut problems: Vec<String> = Vec::new();
    let mut bad = |key: String, msg: &str| problems.push(format!("{key}: {msg}"));
    if !(raw.duration_s.is_finite() && raw.duration_s > 0.0) {
        bad("duration_s".into(), "must be positive");
    }
    let mut cameras = Vec::new();
    for (i, c) in raw.cameras.iter().enumerate() {
        let key = format!("cameras[{i}]");
        let mut config_problems = Vec::new();
        let pose = validate_pose(&c.pose, &format!("{key}.pose"), &mut config_problems);
        for p in config_problems {
            bad(p.key_path, &p.message);
        }
        // The simulated person is anatomical: the generic `points` set has nothing to map.
        let joint_set = parse_joint_set(&c.joint_set).filter(|s| *s != JointSet::Points);
        if joint_set.is_none() {
            bad(
                format!("{key}.joint_set"),
                "expected kinect_v2_25, k4abt_32, mediapipe_33 or coco_17",
            );
        }
        if !(c.rate_hz.is_finite() && c.rate_hz > 0.0 && c.rate_hz <= 120.0) {
            bad(format!("{key}.rate_hz"), "must be in (0, 120]");
        }
        let camera_frame = match c.frame_id.as_deref() {
            None | Some("camera") => true,
            Some("world") => false,
            Some(_) => {
                bad(format!("{key}.frame_id"), "expected camera or world");
                true
            }
        };
        let millimetres = match c.units.as_deref() {
            None | Some("m") => false,
            Some("mm") => true,
            Some(_) => {
                bad(format!("{key}.units"), "expected m or mm");
                false
            }
        };
        let mut events = Vec::new();
        for (j, e) in c.events.iter().enumerate() {
            let ekey = format!("{key}.events[{j}]");
            let kind = match (e.kind.as_str(), e.bad.as_deref()) {
                ("drop", _) => Some(EventKind::Drop),
                ("freeze", _) => Some(EventKind::Freeze),
                ("disconnect", _) => Some(EventKind::Disconnect),
                ("silence", _) => Some(EventKind::Silence),
                ("lose_people", _) => Some(EventKind::LosePeople),
                ("bad_frames", b) => match b.unwrap_or("malformed_json") {
                    "malformed_json" => Some(EventKind::BadFrames(BadFrame::MalformedJson)),
                    "wrong_joint_count" => Some(EventKind::BadFrames(BadFrame::WrongJointCount)),
                    "absurd" => Some(EventKind::BadFrames(BadFrame::Absurd)),
                    "unknown_camera" => Some(EventKind::BadFrames(BadFrame::UnknownCamera)),
                    "overlong" => Some(EventKind::BadFrames(BadFrame::Overlong)),
                    _ => None,
                },
                _ => None,
            };
            if kind.is_none() {
                bad(format!("{ekey}.kind"), "unknown kind or bad frame type");
            }
            if !(e.from_s.is_finite() && e.to_s.is_finite() && e.to_s > e.from_s) {
                bad(format!("{ekey}.to_s"), "must be after from_s");
            }
            if let Some(kind) = kind {
                events.push(CameraEvent {
                    kind,
                    from_s: e.from_s,
                    to_s: e.to_s,
                    every_n: e.every_n.unwrap_or(1).max(1),
                });
            }
        }
        if let (Some(pose), Some(joint_set)) = (pose, joint_set) {
            cameras.push(SimCameraSpec {
                id: c.id.clone(),
                rate_hz: c.rate_hz,
                joint_set,
                camera_frame,
                millimetres,
                pose,
                depth_size: (c.depth_width.unwrap_or(512), c.depth_height.unwrap_or(424)),
                intrinsics: c.intrinsics.unwrap_or(KINECT_V2_INTRINSICS),
                events,
            });
        }
    }
    if cameras.is_empty() {
        bad("cameras".into(), "at least one camera is required");
    }
    let mut people = Vec::new();
    for (i, p) in raw.people.iter().enumerate() {
        let key = format!("people[{i}]");
        if p.waypoints.is_empty() {
            bad(
                format!("{key}.waypoints"),
                "at least one waypoint is required",
            );
            continue;
        }
        let mut waypoints: Vec<Waypoint> = Vec::new();
        for (j, w) in p.waypoints.iter().enumerate() {
            let t = match (w.t_s, w.speed_mps, waypoints.last()) {
                (Some(t), None, _) => t,
                (None, None, None) => 0.0,
                (None, Some(v), Some(prev)) if v > 0.0 && v.is_finite() => {
                    let d = ((w.x_m - prev.xy[0]).powi(2) + (w.y_m - prev.xy[1]).powi(2)).sqrt();
                    prev.t_s + d / v
                }
                _ => {
                    bad(
                        format!("{key}.waypoints[{j}]"),
                        "give t_s, or a positive speed_mps after the first waypoint",
                    );
                    continue;
                }
            };
            if waypoints.last().is_some_and(|prev| t < prev.t_s) {
                bad(
                    format!("{key}.waypoints[{j}].t_s"),
                    "times must not decrease",
                );
            }
            waypoints.push(Waypoint {
                t_s: t,
                xy: [w.x_m, w.y_m],
            });
        }
        let mut poses = Vec::new();
        for (j, e) in p.poses.iter().enumerate() {
            let mut arm = |v: &Option<String>, name: &str| match v.as_deref() {
                None => None,
                Some(s) => {
                    let pose = ArmPose::parse(s);
                    if pose.is_none() {
                        bad(
                            format!("{key}.poses[{j}].{name}"),
                            "expected down, raised, forward or reach",
                        );
                    }
                    pose
                }
            };
            let left = arm(&e.left, "left");
            let right = arm(&e.right, "right");
            poses.push(PoseChange {
                t_s: e.t_s,
                left,
                right,
                blend_s: e.blend_s.unwrap_or(0.3),
            });
        }
        poses.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
        let face_robot = match p.face.as_deref() {
            None | Some("robot") => true,
            Some("motion") => false,
            Some(_) => {
                bad(format!("{key}.face"), "expected robot or motion");
                true
            }
        };
        let height_m = p.height_m.unwrap_or(1.75);
        if !(1.0..=2.3).contains(&height_m) {
            bad(format!("{key}.height_m"), "must be 1.0..=2.3");
        }
        people.push(Person {
            id: p.id,
            height_m,
            visible_from_s: p.visible_from_s.unwrap_or(f64::NEG_INFINITY),
            visible_to_s: p.visible_to_s.unwrap_or(f64::INFINITY),
            face_robot,
            waypoints,
            poses,
        });
    }
    let scene = raw.scene.iter().map(|b| (b.min_m, b.max_m)).collect();
    if !problems.is_empty() {
        return Err(ScenarioError::Invalid(problems));
    }
    Ok(Scenario {
        name: raw.name.unwrap_or_else(|| default_name.to_owned()),
        description: raw.description.unwrap_or_default(),
        duration_s: raw.duration_s,
        looped: raw.looped,
        cameras,
        people,
        scene,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_builtin_scenario_loads() {
        for (name, text) in BUILTIN {
            let s = Scenario::from_toml_str(text, name).unwrap_or_else(|e| panic!("{name}: {e}"));
            assert!(!s.cameras.is_empty(), "{name}");
        }
    }

    #[test]
    fn lose_people_is_an_event_of_its_camera() {
        let s = Scenario::from_toml_str(
            r#"
            duration_s = 10
            [[cameras]]
            id = "c"
            rate_hz = 30
            joint_set = "kinect_v2_25"
            pose = { x_m = 0, y_m = 0, z_m = 2, alpha_deg = 0, beta_deg = 0, gamma_deg = 0 }
            events = [{ kind = "lose_people", from_s = 2, to_s = 4 }]
            [[people]]
            id = 1
            waypoints = [{ x_m = 1, y_m = 0, t_s = 0 }]
            "#,
            "t",
        )
        .unwrap();
        let e = &s.cameras[0].events[0];
        assert_eq!(e.kind, EventKind::LosePeople);
        assert_eq!((e.from_s, e.to_s), (2.0, 4.0));
    }

    #[test]
    fn waypoints_with_speed_resolve_times_and_positions() {
        let s = Scenario::from_toml_str(
            r#"
            duration_s = 10
            [[cameras]]
            id = "c"
            rate_hz = 30
            joint_set = "kinect_v2_25"
            pose = { x_m = 0, y_m = 0, z_m = 2, alpha_deg = 0, beta_deg = 0, gamma_deg = 0 }
            [[people]]
            id = 1
            waypoints = [{ x_m = 4, y_m = 0, t_s = 1 }, { x_m = 1, y_m = 0, speed_mps = 1.5 }]
            poses = [{ t_s = 5, right = "raised", blend_s = 0 }]
            "#,
            "t",
        )
        .unwrap();
        let p = &s.people[0];
        assert_eq!(p.waypoints[1].t_s, 3.0);
        assert_eq!(p.position_at(0.0).0, [4.0, 0.0]);
        assert_eq!(p.position_at(2.0).0, [2.5, 0.0]);
        assert_eq!(p.position_at(9.0).0, [1.0, 0.0]);
        let head = landmark_z(p, 6.0, Landmark::Head);
        assert!(landmark_z(p, 6.0, Landmark::HandRight) > head);
        assert!(landmark_z(p, 4.0, Landmark::HandRight) < head);
        assert!(landmark_z(p, 6.0, Landmark::HandLeft) < head);
    }

    #[test]
    fn jitter_is_small_deterministic_and_differs_between_frames() {
        let mut seen = Vec::new();
        for k in 0..300 {
            let t = f64::from(k) / 30.0;
            for l in 0..LANDMARKS.len() {
                for axis in 0..3 {
                    let j = jitter_m(t, 1, l, axis);
                    assert!(j.abs() <= JITTER_M, "{j}");
                    assert_eq!(j.to_bits(), jitter_m(t, 1, l, axis).to_bits());
                    seen.push(j);
                }
            }
        }
        // Spread over the whole range, not stuck at one value.
        assert!(seen.iter().any(|j| *j > 0.8 * JITTER_M));
        assert!(seen.iter().any(|j| *j < -0.8 * JITTER_M));
        // A person standing still is never bit-identical between consecutive frames.
        let still = [[0.0, -2.5, 1.0]; LANDMARKS.len()];
        for k in 0..300 {
            let (a, b) = (f64::from(k) / 30.0, f64::from(k + 1) / 30.0);
            assert_ne!(jittered(a, 1, &still), jittered(b, 1, &still));
        }
    }

    fn landmark_z(p: &Person, t: f64, l: Landmark) -> f64 {
        p.landmarks_at(t)[LANDMARKS.iter().position(|x| *x == l).unwrap()][2]
    }

    #[test]
    fn bad_scenarios_report_every_problem() {
        let e = Scenario::from_toml_str(
            r#"
            duration_s = -1
            [[cameras]]
            id = "c"
            rate_hz = 0
            joint_set = "coco"
            pose = { x_m = 0, y_m = 0, z_m = 2 }
            events = [{ kind = "explode", from_s = 2, to_s = 1 }]
            "#,
            "t",
        )
        .unwrap_err();
        let ScenarioError::Invalid(problems) = e else {
            panic!("{e}");
        };
        assert!(problems.len() >= 6, "{problems:?}");
    }
}
