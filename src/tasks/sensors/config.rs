//! The `[sensors]` and `[[cameras]]` config sections: raw TOML mirrors and their validation
//! into typed values (HELPERS config convention: every problem with its full key path).
//!
//! Safety-relevant values have no default: a camera's `timeout_ms` and its pose must be
//! written down. Operational knobs (listen addresses, connection limits) have defaults.
//! `required` defaults to `true`, the fail-safe choice.

use std::net::{IpAddr, SocketAddr};
use std::time::Duration;

use serde::Deserialize;

use crate::config_problem::ConfigProblem;
use crate::core::config::CameraView;
use crate::core::{CameraRequirement, JointSet};
use crate::perception::depth::PixelCentre;
use crate::perception::extrinsics::Extrinsics;
use crate::perception::freeze::{DEFAULT_MAX_IDENTICAL_FRAMES, MIN_MAX_IDENTICAL_FRAMES};
use crate::perception::joints::parse_joint_set;
use crate::perception::pointcloud::{Aabb, CloudSettings};
use crate::perception::skeleton::{SkeletonSpec, Units};
use crate::protocol::sensor::DEFAULT_MAX_DEPTH_FRAME_BYTES;

/// Default skeleton listen address (product spec §4).
pub const DEFAULT_SKELETON_LISTEN: &str = "127.0.0.1:7700";
/// Default depth listen address (product spec §4).
pub const DEFAULT_DEPTH_LISTEN: &str = "127.0.0.1:7701";
/// Default limit of concurrent sensor connections (both ports together).
pub const DEFAULT_MAX_CONNECTIONS: usize = 16;
/// Default idle timeout: a connection that delivers no complete message for this long is
/// closed, so silent connections cannot hold connection slots forever.
pub const DEFAULT_IDLE_TIMEOUT_MS: u64 = 10_000;

/// `[sensors]` as written.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorsConfigRaw {
    /// Skeleton NDJSON listen address; default `127.0.0.1:7700`.
    pub skeleton_listen: Option<String>,
    /// Depth frame listen address; default `127.0.0.1:7701`.
    pub depth_listen: Option<String>,
    /// Shared token every connection must present in its `hello`; none by default.
    pub token: Option<String>,
    /// Concurrent connections across both ports; default 16.
    pub max_connections: Option<usize>,
    /// Largest depth frame in bytes; default 8 MiB.
    pub max_depth_frame_bytes: Option<usize>,
    /// Close a connection idle for this long; default 10000.
    pub idle_timeout_ms: Option<u64>,
    /// `[sensors.pointcloud]`: depth frames become point clouds only when present.
    pub pointcloud: Option<PointCloudRaw>,
}

/// `[sensors.pointcloud]` as written.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PointCloudRaw {
    /// Cell volume minimum corner, world frame, metres. Required.
    pub crop_min_m: Option<[f64; 3]>,
    /// Cell volume maximum corner. Required.
    pub crop_max_m: Option<[f64; 3]>,
    /// Static fixtures removed from the cloud (their inside only); default none.
    pub static_boxes: Option<Vec<BoxRaw>>,
    /// Margin around the static boxes, metres; default 0.02.
    pub box_margin_m: Option<f64>,
    /// Voxel edge, metres. Required (it bounds the position error).
    pub voxel_m: Option<f64>,
    /// Outlier guard: points needed in a voxel's 3x3x3 neighbourhood. Required.
    pub min_neighbors: Option<u32>,
    /// Robot self-filter margin, metres. Required.
    pub self_filter_margin_m: Option<f64>,
}

/// A static box as written.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoxRaw {
    /// Minimum corner, metres.
    pub min_m: [f64; 3],
    /// Maximum corner, metres.
    pub max_m: [f64; 3],
}

/// `[cameras.depth]` as written.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraDepthRaw {
    /// Depth frames of the empty cell (depth-port framing) to learn the background from.
    pub background_file: Option<std::path::PathBuf>,
    /// A pixel within this of the background depth is background; required with a file.
    pub background_tolerance_mm: Option<u16>,
    /// `half` (Kinect v2, default) or `integer` (RealSense, OpenCV).
    pub pixel_centre: Option<String>,
    /// Whether this camera's depth frames may drop ghosts whose region they see free (the
    /// range image rides on its point clouds); default false. Needs `[sensors.pointcloud]`.
    pub clears_ghosts: Option<bool>,
}

/// `[cameras.depth]`, validated.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraDepth {
    /// Background calibration file and tolerance.
    pub background: Option<(std::path::PathBuf, u16)>,
    /// Pixel-centre convention.
    pub centre: PixelCentre,
    /// Its depth frames carry free-space evidence (a range image) that may drop ghosts.
    pub clears_ghosts: bool,
}

/// `[sensors]`, validated.
#[derive(Debug, Clone, PartialEq)]
pub struct SensorsConfig {
    /// Skeleton listen address.
    pub skeleton_listen: SocketAddr,
    /// Depth listen address.
    pub depth_listen: SocketAddr,
    /// Shared token, when configured.
    pub token: Option<String>,
    /// Concurrent connection limit.
    pub max_connections: usize,
    /// Depth frame size limit.
    pub max_depth_frame_bytes: usize,
    /// Idle connection timeout.
    pub idle_timeout: Duration,
    /// Point-cloud settings; `None`: depth frames are validated and counted only.
    pub pointcloud: Option<CloudSettings>,
}

impl SensorsConfig {
    /// The core's point-cloud self-filter margin (`CoreConfig::compose`); `None` without
    /// `[sensors.pointcloud]`.
    pub fn cloud_self_filter_margin_m(&self) -> Option<f64> {
        self.pointcloud.as_ref().map(|p| p.self_filter_margin_m)
    }
}

/// `[cameras.pose]` as written: position plus either Euler angles or a quaternion.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseRaw {
    /// Camera position x in the world frame, metres.
    pub x_m: Option<f64>,
    /// Camera position y, metres.
    pub y_m: Option<f64>,
    /// Camera position z, metres.
    pub z_m: Option<f64>,
    /// Intrinsic XYZ Euler angle about x, degrees (thesis §6.1).
    pub alpha_deg: Option<f64>,
    /// About the new y, degrees.
    pub beta_deg: Option<f64>,
    /// About the newest z, degrees.
    pub gamma_deg: Option<f64>,
    /// Orientation as a unit quaternion `[w, x, y, z]`, instead of the Euler angles.
    pub quaternion_wxyz: Option<[f64; 4]>,
}

/// One `[[cameras]]` entry as written.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfigRaw {
    /// Camera id, as sent in `camera_id` (letters, digits, `_`, `-`; at most 32).
    pub id: Option<String>,
    /// `kinect_v2_25` or `k4abt_32`.
    pub joint_set: Option<String>,
    /// A camera silent for this long is stale (stale means stop). Required.
    pub timeout_ms: Option<u64>,
    /// Whether the cell may run without this camera; default true (fail-safe).
    pub required: Option<bool>,
    /// Peer addresses (IP or CIDR) allowed to speak for this camera; default loopback only.
    pub allowed_sources: Option<Vec<String>>,
    /// When set (`m` or `mm`), frames in other units are refused.
    pub units: Option<String>,
    /// `synchronized` (default: `t_capture_ns` is trusted for latency and refused when older
    /// than `timeout_ms`) or `unsynchronized` (capture time = receive time).
    pub clock: Option<String>,
    /// Camera-to-world pose. Required.
    pub pose: Option<PoseRaw>,
    /// Horizontal and vertical field of view, degrees, for the dashboard; default Kinect v2.
    pub fov_deg: Option<[f64; 2]>,
    /// When set, the side edges of this camera's view are where people leave: a body this
    /// camera loses within this many degrees of a side edge (or beyond it) leaves no ghost.
    /// Needs `fov_deg` written. Absent (the default): every loss keeps a ghost.
    pub fov_edge_margin_deg: Option<f64>,
    /// Depth settings of this camera.
    pub depth: Option<CameraDepthRaw>,
    /// Consecutive bit-identical frames with people in view tolerated before the tracker is
    /// taken to be frozen (frames refused as `frozen`); default 10, at least 2.
    pub max_identical_frames: Option<u64>,
}

/// How capture timestamps are treated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CaptureClock {
    /// Sender and daemon clocks are synchronised (chrony/PTP): latency is measured and a frame
    /// older than the timeout at receipt is refused.
    Synchronized,
    /// Sender clock unknown: the capture time is taken to be the receive time.
    Unsynchronized,
}

/// An allowed source: an address and prefix length.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SourceNet {
    /// Network address.
    pub addr: IpAddr,
    /// Prefix length in bits.
    pub prefix: u8,
}

impl SourceNet {
    /// Parses `10.0.0.5`, `10.0.0.0/24`, `::1`.
    pub fn parse(s: &str) -> Option<SourceNet> {
        let (addr, prefix) = match s.split_once('/') {
            Some((a, p)) => (a.parse::<IpAddr>().ok()?, Some(p.parse::<u8>().ok()?)),
            None => (s.parse::<IpAddr>().ok()?, None),
        };
        let max = if addr.is_ipv4() { 32 } else { 128 };
        let prefix = prefix.unwrap_or(max);
        (prefix <= max).then_some(SourceNet { addr, prefix })
    }

    /// Whether `ip` is inside this network (IPv4-mapped IPv6 peers match IPv4 entries).
    pub fn contains(&self, ip: IpAddr) -> bool {
        let ip = match ip {
            IpAddr::V6(v6) => v6.to_ipv4_mapped().map(IpAddr::V4).unwrap_or(ip),
            v4 => v4,
        };
        match (self.addr, ip) {
            (IpAddr::V4(net), IpAddr::V4(ip)) => {
                let mask = u32::MAX
                    .checked_shl(32 - u32::from(self.prefix))
                    .unwrap_or(0);
                u32::from(net) & mask == u32::from(ip) & mask
            }
            (IpAddr::V6(net), IpAddr::V6(ip)) => {
                let mask = u128::MAX
                    .checked_shl(128 - u32::from(self.prefix))
                    .unwrap_or(0);
                u128::from(net) & mask == u128::from(ip) & mask
            }
            _ => false,
        }
    }
}

/// One camera, validated.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraConfig {
    /// Camera id.
    pub id: String,
    /// What its skeleton frames are checked against (joint set, units, pose).
    pub spec: SkeletonSpec,
    /// Staleness timeout.
    pub timeout: Duration,
    /// Whether the cell may run without it.
    pub required: bool,
    /// Allowed peer networks.
    pub allowed_sources: Vec<SourceNet>,
    /// Capture clock treatment.
    pub clock: CaptureClock,
    /// Field of view (h, v) in degrees, for display (and the view edge rule).
    pub fov_deg: [f64; 2],
    /// The ghost rule's side-edge margin, degrees (`None`: no loss is at an edge).
    pub fov_edge_margin_deg: Option<f64>,
    /// Depth settings.
    pub depth: CameraDepth,
    /// More consecutive bit-identical frames with people in view than this = frozen tracker.
    pub max_identical_frames: u32,
}

impl CameraConfig {
    /// Whether a peer address may speak for this camera.
    pub fn allows(&self, ip: IpAddr) -> bool {
        self.allowed_sources.iter().any(|net| net.contains(ip))
    }

    /// The joint set.
    pub fn joint_set(&self) -> JointSet {
        self.spec.joint_set
    }

    /// What the core needs to know of this camera (`CoreConfig::compose`).
    pub fn requirement(&self) -> CameraRequirement {
        CameraRequirement {
            id: self.id.clone(),
            required: self.required,
            timeout: self.timeout,
            view: self.fov_edge_margin_deg.map(|m| CameraView {
                extrinsics: self.spec.extrinsics,
                horizontal_fov_deg: self.fov_deg[0],
                edge_margin_deg: m,
            }),
            clears_ghosts: self.depth.clears_ghosts,
        }
    }
}

/// Config reload: a camera's pose, units, joint set and capture clock are restart-only. They
/// would move or re-time everyone that camera sees in the world frame at once, bypassing the
/// core's "loosening waits while someone is near" rule (review F11), so a reload keeps the
/// running values for every camera that was already configured; everything else (timeouts,
/// sources, the frozen-tracker limit, new cameras) applies.
pub fn keep_restart_only(running: &[CameraConfig], new: &[CameraConfig]) -> Vec<CameraConfig> {
    new.iter()
        .map(|c| match running.iter().find(|r| r.id == c.id) {
            Some(r) => CameraConfig {
                spec: r.spec,
                clock: r.clock,
                ..c.clone()
            },
            None => c.clone(),
        })
        .collect()
}

/// The restart-only keys (see [`keep_restart_only`]) that differ between the running and a
/// newly loaded camera table, as key paths.
pub fn restart_only_camera_changes(running: &[CameraConfig], new: &[CameraConfig]) -> Vec<String> {
    let mut changed = Vec::new();
    for c in new {
        if let Some(r) = running.iter().find(|r| r.id == c.id) {
            if r.spec != c.spec {
                changed.push(format!("cameras[{}] pose / units / joint_set", c.id));
            }
            if r.clock != c.clock {
                changed.push(format!("cameras[{}].clock", c.id));
            }
        }
    }
    changed
}

/// Validates `[sensors]` (a missing section is all defaults).
pub fn validate(
    raw: &SensorsConfigRaw,
    path: &str,
    problems: &mut Vec<ConfigProblem>,
) -> Option<SensorsConfig> {
    let n_before = problems.len();
    let mut addr = |value: &Option<String>, key: &str, default: &str| {
        let text = value.as_deref().unwrap_or(default);
        match text.parse::<SocketAddr>() {
            Ok(a) => Some(a),
            Err(_) => {
                problem(
                    problems,
                    format!("{path}.{key}"),
                    format!("{text:?} is not an address like 127.0.0.1:7700"),
                );
                None
            }
        }
    };
    let skeleton_listen = addr(
        &raw.skeleton_listen,
        "skeleton_listen",
        DEFAULT_SKELETON_LISTEN,
    );
    let depth_listen = addr(&raw.depth_listen, "depth_listen", DEFAULT_DEPTH_LISTEN);
    if let Some(token) = &raw.token
        && (token.is_empty() || token.len() > 256)
    {
        problem(
            problems,
            format!("{path}.token"),
            "must be 1 to 256 characters".into(),
        );
    }
    let max_connections = raw.max_connections.unwrap_or(DEFAULT_MAX_CONNECTIONS);
    if !(1..=1024).contains(&max_connections) {
        problem(
            problems,
            format!("{path}.max_connections"),
            "must be 1..=1024".into(),
        );
    }
    let max_depth_frame_bytes = raw
        .max_depth_frame_bytes
        .unwrap_or(DEFAULT_MAX_DEPTH_FRAME_BYTES);
    if !(1024..=64 * 1024 * 1024).contains(&max_depth_frame_bytes) {
        problem(
            problems,
            format!("{path}.max_depth_frame_bytes"),
            "must be 1 KiB ..= 64 MiB".into(),
        );
    }
    let idle_timeout_ms = raw.idle_timeout_ms.unwrap_or(DEFAULT_IDLE_TIMEOUT_MS);
    if idle_timeout_ms < 100 {
        problem(
            problems,
            format!("{path}.idle_timeout_ms"),
            "must be at least 100".into(),
        );
    }
    let pointcloud = raw
        .pointcloud
        .as_ref()
        .and_then(|pc| validate_pointcloud(pc, &format!("{path}.pointcloud"), problems));
    if problems.len() != n_before {
        return None;
    }
    Some(SensorsConfig {
        pointcloud,
        skeleton_listen: skeleton_listen?,
        depth_listen: depth_listen?,
        token: raw.token.clone(),
        max_connections,
        max_depth_frame_bytes,
        idle_timeout: Duration::from_millis(idle_timeout_ms),
    })
}

/// Validates every `[[cameras]]` entry (`path` is `cameras`); ids must be unique and at least
/// one camera must be configured (a cell nobody watches cannot be declared free).
pub fn validate_cameras(
    raw: &[CameraConfigRaw],
    path: &str,
    problems: &mut Vec<ConfigProblem>,
) -> Option<Vec<CameraConfig>> {
    let n_before = problems.len();
    if raw.is_empty() {
        problem(
            problems,
            path.to_owned(),
            "at least one [[cameras]] entry is required".into(),
        );
    }
    let mut cameras = Vec::new();
    for (i, cam) in raw.iter().enumerate() {
        let key = format!("{path}[{i}]");
        if let Some(c) = validate_camera(cam, &key, problems) {
            if cameras.iter().any(|other: &CameraConfig| other.id == c.id) {
                problem(
                    problems,
                    format!("{key}.id"),
                    format!("duplicate camera id {:?}", c.id),
                );
            }
            cameras.push(c);
        }
    }
    (problems.len() == n_before).then_some(cameras)
}

fn validate_camera(
    raw: &CameraConfigRaw,
    key: &str,
    problems: &mut Vec<ConfigProblem>,
) -> Option<CameraConfig> {
    let n_before = problems.len();
    let id = match &raw.id {
        None => {
            problem(problems, format!("{key}.id"), "missing".into());
            None
        }
        Some(id) if !is_valid_id(id) => {
            problem(
                problems,
                format!("{key}.id"),
                format!("{id:?}: use 1-32 letters, digits, '_' or '-' (not \"unknown\")"),
            );
            None
        }
        Some(id) => Some(id.clone()),
    };
    let joint_set = match raw.joint_set.as_deref() {
        None => {
            problem(problems, format!("{key}.joint_set"), "missing".into());
            None
        }
        Some(name) => {
            let set = parse_joint_set(name);
            if set.is_none() {
                problem(
                    problems,
                    format!("{key}.joint_set"),
                    format!(
                        "{name:?}: expected \"kinect_v2_25\", \"k4abt_32\", \"mediapipe_33\", \"coco_17\" or \"points\""
                    ),
                );
            }
            set
        }
    };
    let timeout = match raw.timeout_ms {
        None => {
            problem(
                problems,
                format!("{key}.timeout_ms"),
                "missing (no default for a safety timeout)".into(),
            );
            None
        }
        Some(ms) if !(1..=10_000).contains(&ms) => {
            problem(
                problems,
                format!("{key}.timeout_ms"),
                format!("{ms}: must be 1..=10000"),
            );
            None
        }
        Some(ms) => Some(Duration::from_millis(ms)),
    };
    let units = match raw.units.as_deref() {
        None => None,
        Some(u) => {
            let parsed = Units::parse(u);
            if parsed.is_none() {
                problem(
                    problems,
                    format!("{key}.units"),
                    format!("{u:?}: expected \"m\" or \"mm\""),
                );
            }
            parsed
        }
    };
    let clock = match raw.clock.as_deref() {
        None | Some("synchronized") => CaptureClock::Synchronized,
        Some("unsynchronized") => CaptureClock::Unsynchronized,
        Some(other) => {
            problem(
                problems,
                format!("{key}.clock"),
                format!("{other:?}: expected \"synchronized\" or \"unsynchronized\""),
            );
            CaptureClock::Synchronized
        }
    };
    let default_sources = ["127.0.0.1".to_owned(), "::1".to_owned()];
    let sources = raw.allowed_sources.as_deref().unwrap_or(&default_sources);
    let mut allowed_sources = Vec::new();
    for (j, s) in sources.iter().enumerate() {
        match SourceNet::parse(s) {
            Some(net) => allowed_sources.push(net),
            None => problem(
                problems,
                format!("{key}.allowed_sources[{j}]"),
                format!("{s:?} is not an IP address or CIDR network"),
            ),
        }
    }
    if sources.is_empty() {
        problem(
            problems,
            format!("{key}.allowed_sources"),
            "empty: no sender could ever connect".into(),
        );
    }
    let extrinsics = match &raw.pose {
        None => {
            problem(
                problems,
                format!("{key}.pose"),
                "missing: give x_m, y_m, z_m and alpha_deg, beta_deg, gamma_deg or quaternion_wxyz"
                    .into(),
            );
            None
        }
        Some(pose) => validate_pose(pose, &format!("{key}.pose"), problems),
    };
    let fov_deg = raw.fov_deg.unwrap_or([70.0, 60.0]);
    if !fov_deg
        .iter()
        .all(|v| v.is_finite() && *v > 0.0 && *v < 180.0)
    {
        problem(
            problems,
            format!("{key}.fov_deg"),
            "each angle must be in (0, 180)".into(),
        );
    }
    // Hazard: dropping a ghost at an edge the integrator never looked at. The rule needs the
    // field of view written down, not the dashboard's default.
    let fov_edge_margin_deg = match raw.fov_edge_margin_deg {
        None => None,
        Some(_) if raw.fov_deg.is_none() => {
            problem(
                problems,
                format!("{key}.fov_edge_margin_deg"),
                "needs fov_deg written (the camera's measured field of view, degrees)".into(),
            );
            None
        }
        Some(m) if m.is_finite() && m >= 0.0 && m < 0.5 * fov_deg[0] => Some(m),
        Some(m) => {
            problem(
                problems,
                format!("{key}.fov_edge_margin_deg"),
                format!("{m} must be in [0, half the horizontal fov_deg)"),
            );
            None
        }
    };
    // A default is acceptable here (unlike the timeouts): the key tunes a check that is on
    // either way, and the default is tight enough for a 30 Hz tracker.
    let max_identical_frames = match raw.max_identical_frames {
        None => DEFAULT_MAX_IDENTICAL_FRAMES,
        Some(n) => match u32::try_from(n) {
            Ok(n) if (MIN_MAX_IDENTICAL_FRAMES..=100_000).contains(&n) => n,
            _ => {
                problem(
                    problems,
                    format!("{key}.max_identical_frames"),
                    format!("{n}: must be {MIN_MAX_IDENTICAL_FRAMES}..=100000"),
                );
                DEFAULT_MAX_IDENTICAL_FRAMES
            }
        },
    };
    let depth_raw = raw.depth.clone().unwrap_or_default();
    // Hazard: a ghost dropped on a depth frame older than its time stamp says. The rule
    // compares the frame's capture time with the time the person was last seen; with
    // `unsynchronized` both are receive times, and a depth stream lagging behind the skeleton
    // stream would show the region as it was before they walked into it.
    let clears_ghosts = depth_raw.clears_ghosts.unwrap_or(false);
    if clears_ghosts && clock == CaptureClock::Unsynchronized {
        problem(
            problems,
            format!("{key}.depth.clears_ghosts"),
            "needs clock = \"synchronized\": the rule compares capture times".into(),
        );
    }
    let centre = match depth_raw.pixel_centre.as_deref() {
        None | Some("half") => PixelCentre::HalfPixel,
        Some("integer") => PixelCentre::Integer,
        Some(other) => {
            problem(
                problems,
                format!("{key}.depth.pixel_centre"),
                format!("{other:?}: expected \"half\" or \"integer\""),
            );
            PixelCentre::HalfPixel
        }
    };
    let background = match (depth_raw.background_file, depth_raw.background_tolerance_mm) {
        (None, None) => None,
        (Some(file), Some(tol)) if tol > 0 => Some((file, tol)),
        (Some(_), _) => {
            problem(
                problems,
                format!("{key}.depth.background_tolerance_mm"),
                "required (and positive) with background_file".into(),
            );
            None
        }
        (None, Some(_)) => {
            problem(
                problems,
                format!("{key}.depth.background_file"),
                "background_tolerance_mm without a background_file".into(),
            );
            None
        }
    };
    if problems.len() != n_before {
        return None;
    }
    Some(CameraConfig {
        depth: CameraDepth {
            background,
            centre,
            clears_ghosts,
        },
        id: id?,
        spec: SkeletonSpec {
            joint_set: joint_set?,
            units,
            extrinsics: extrinsics?,
        },
        timeout: timeout?,
        required: raw.required.unwrap_or(true),
        allowed_sources,
        clock,
        fov_deg,
        fov_edge_margin_deg,
        max_identical_frames,
    })
}

/// Validates a `pose` table (also used by the scenario files of the simulated camera).
pub fn validate_pose(
    raw: &PoseRaw,
    key: &str,
    problems: &mut Vec<ConfigProblem>,
) -> Option<Extrinsics> {
    let n_before = problems.len();
    let mut need = |v: Option<f64>, name: &str| {
        if v.is_none() {
            problem(problems, format!("{key}.{name}"), "missing".into());
        }
        v.unwrap_or(0.0)
    };
    let xyz = [
        need(raw.x_m, "x_m"),
        need(raw.y_m, "y_m"),
        need(raw.z_m, "z_m"),
    ];
    let euler = [raw.alpha_deg, raw.beta_deg, raw.gamma_deg];
    let result = match (raw.quaternion_wxyz, euler) {
        (Some(q), [None, None, None]) => Extrinsics::from_quaternion_wxyz(xyz, q),
        (None, [Some(a), Some(b), Some(g)]) => Extrinsics::from_euler_xyz_deg(xyz, a, b, g),
        (Some(_), _) => {
            problem(
                problems,
                format!("{key}.quaternion_wxyz"),
                "give either quaternion_wxyz or the Euler angles, not both".into(),
            );
            return None;
        }
        (None, _) => {
            problem(
                problems,
                key.to_owned(),
                "give all of alpha_deg, beta_deg, gamma_deg (or quaternion_wxyz)".into(),
            );
            return None;
        }
    };
    match result {
        Ok(e) if problems.len() == n_before => Some(e),
        Ok(_) => None,
        Err(e) => {
            problem(problems, key.to_owned(), e.to_string());
            None
        }
    }
}

fn validate_pointcloud(
    raw: &PointCloudRaw,
    key: &str,
    problems: &mut Vec<ConfigProblem>,
) -> Option<CloudSettings> {
    let n_before = problems.len();
    let mut required = |v: Option<f64>, name: &str, lo: f64, hi: f64| -> f64 {
        match v {
            None => {
                problem(problems, format!("{key}.{name}"), "missing".into());
                0.0
            }
            Some(x) if !(x.is_finite() && x >= lo && x <= hi) => {
                problem(
                    problems,
                    format!("{key}.{name}"),
                    format!("{x}: must be in [{lo}, {hi}]"),
                );
                0.0
            }
            Some(x) => x,
        }
    };
    let voxel_m = required(raw.voxel_m, "voxel_m", 0.005, 0.2);
    let self_filter_margin_m = required(raw.self_filter_margin_m, "self_filter_margin_m", 0.0, 0.5);
    let box_margin_m = required(
        Some(raw.box_margin_m.unwrap_or(0.02)),
        "box_margin_m",
        0.0,
        0.5,
    );
    let mut corner = |v: Option<[f64; 3]>, name: &str| -> [f32; 3] {
        match v {
            Some(c) if c.iter().all(|x| x.is_finite() && x.abs() < 100.0) => c.map(|x| x as f32),
            Some(_) => {
                problem(
                    problems,
                    format!("{key}.{name}"),
                    "must be finite, within 100 m".into(),
                );
                [0.0; 3]
            }
            None => {
                problem(problems, format!("{key}.{name}"), "missing".into());
                [0.0; 3]
            }
        }
    };
    let crop = Aabb {
        min: corner(raw.crop_min_m, "crop_min_m"),
        max: corner(raw.crop_max_m, "crop_max_m"),
    };
    if (0..3).any(|k| crop.min[k] >= crop.max[k]) && problems.len() == n_before {
        problem(
            problems,
            format!("{key}.crop_max_m"),
            "must be greater than crop_min_m on every axis".into(),
        );
    }
    let min_neighbors = match raw.min_neighbors {
        None => {
            problem(problems, format!("{key}.min_neighbors"), "missing".into());
            1
        }
        Some(n) if !(1..=1000).contains(&n) => {
            problem(
                problems,
                format!("{key}.min_neighbors"),
                "must be 1..=1000".into(),
            );
            1
        }
        Some(n) => n,
    };
    let mut static_boxes = Vec::new();
    for (i, b) in raw.static_boxes.iter().flatten().enumerate() {
        let ok = (0..3)
            .all(|k| b.min_m[k].is_finite() && b.max_m[k].is_finite() && b.min_m[k] < b.max_m[k]);
        if ok {
            static_boxes.push(Aabb {
                min: b.min_m.map(|x| x as f32),
                max: b.max_m.map(|x| x as f32),
            });
        } else {
            problem(
                problems,
                format!("{key}.static_boxes[{i}]"),
                "min_m must be below max_m on every axis".into(),
            );
        }
    }
    (problems.len() == n_before).then_some(CloudSettings {
        crop,
        static_boxes,
        box_margin_m: box_margin_m as f32,
        voxel_m: voxel_m as f32,
        min_neighbors,
        self_filter_margin_m,
    })
}

fn is_valid_id(id: &str) -> bool {
    !id.is_empty()
        && id.len() <= 32
        && id != crate::tasks::sensors::UNKNOWN_CAMERA
        && id
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
}

fn problem(problems: &mut Vec<ConfigProblem>, key_path: String, message: String) {
    problems.push(ConfigProblem { key_path, message });
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse_cameras(text: &str) -> (Option<Vec<CameraConfig>>, Vec<ConfigProblem>) {
        #[derive(Deserialize)]
        struct Doc {
            #[serde(default)]
            cameras: Vec<CameraConfigRaw>,
        }
        let doc: Doc = toml::from_str(text).unwrap();
        let mut problems = Vec::new();
        (
            validate_cameras(&doc.cameras, "cameras", &mut problems),
            problems,
        )
    }

    #[test]
    fn a_complete_camera_validates() {
        let (cams, problems) = parse_cameras(
            r#"
            [[cameras]]
            id = "cam0"
            joint_set = "kinect_v2_25"
            timeout_ms = 200
            allowed_sources = ["10.0.0.0/24", "::1"]
            pose = { x_m = 3.0, y_m = 0.0, z_m = 2.0, alpha_deg = -110.0, beta_deg = 0.0, gamma_deg = 90.0 }
            "#,
        );
        assert!(problems.is_empty(), "{problems:?}");
        let cam = &cams.unwrap()[0];
        assert!(cam.required);
        assert_eq!(cam.clock, CaptureClock::Synchronized);
        assert!(cam.allows("10.0.0.77".parse().unwrap()));
        assert!(!cam.allows("10.0.1.77".parse().unwrap()));
        assert!(cam.allows("::1".parse().unwrap()));
        assert!(!cam.allows("127.0.0.1".parse().unwrap()));
    }

    #[test]
    fn the_view_edge_rule_needs_a_written_fov_and_a_margin_inside_it() {
        let camera = |extra: &str| {
            format!(
                r#"
            [[cameras]]
            id = "cam0"
            joint_set = "kinect_v2_25"
            timeout_ms = 200
            pose = {{ x_m = 3.0, y_m = 0.0, z_m = 2.0, alpha_deg = -110.0, beta_deg = 0.0, gamma_deg = 90.0 }}
            {extra}
            "#
            )
        };
        let (cams, problems) = parse_cameras(&camera(""));
        assert!(problems.is_empty(), "{problems:?}");
        assert_eq!(cams.unwrap()[0].requirement().view, None);
        let (cams, problems) =
            parse_cameras(&camera("fov_deg = [70.6, 60.0]\nfov_edge_margin_deg = 4.0"));
        assert!(problems.is_empty(), "{problems:?}");
        let view = cams.unwrap()[0].requirement().view.unwrap();
        assert_eq!(view.horizontal_fov_deg, 70.6);
        assert_eq!(view.edge_margin_deg, 4.0);
        for bad in [
            "fov_edge_margin_deg = 4.0",
            "fov_deg = [70.6, 60.0]\nfov_edge_margin_deg = 36.0",
            "fov_deg = [70.6, 60.0]\nfov_edge_margin_deg = -1.0",
        ] {
            let (_, problems) = parse_cameras(&camera(bad));
            assert!(
                problems
                    .iter()
                    .any(|p| p.key_path == "cameras[0].fov_edge_margin_deg"),
                "{bad}: {problems:?}"
            );
        }
    }

    #[test]
    fn every_problem_is_reported_with_its_path() {
        let (cams, problems) = parse_cameras(
            r#"
            [[cameras]]
            id = "cam 0"
            joint_set = "coco_18"
            units = "cm"
            allowed_sources = ["nowhere"]
            pose = { x_m = 1.0, y_m = 0.0, alpha_deg = 0.0, beta_deg = 0.0, gamma_deg = 0.0, quaternion_wxyz = [1.0, 0.0, 0.0, 0.0] }

            [[cameras]]
            id = "b"
            joint_set = "k4abt_32"
            timeout_ms = 100
            "#,
        );
        assert!(cams.is_none());
        let paths: Vec<_> = problems.iter().map(|p| p.key_path.as_str()).collect();
        for want in [
            "cameras[0].id",
            "cameras[0].joint_set",
            "cameras[0].timeout_ms",
            "cameras[0].units",
            "cameras[0].allowed_sources[0]",
            "cameras[0].pose.z_m",
            "cameras[0].pose.quaternion_wxyz",
            "cameras[1].pose",
        ] {
            assert!(paths.contains(&want), "{want} not in {paths:?}");
        }
        let (_, problems) = parse_cameras("");
        assert_eq!(problems[0].key_path, "cameras");
    }

    #[test]
    fn pointcloud_needs_its_safety_values_and_sane_boxes() {
        let parse = |text: &str| {
            let raw: SensorsConfigRaw = toml::from_str(text).unwrap();
            let mut problems = Vec::new();
            let ok = validate(&raw, "sensors", &mut problems);
            (ok, problems)
        };
        let (ok, problems) = parse(
            r#"
            [pointcloud]
            crop_min_m = [-2.0, -2.0, 0.05]
            crop_max_m = [2.0, 2.0, 2.5]
            voxel_m = 0.03
            min_neighbors = 8
            self_filter_margin_m = 0.05
            static_boxes = [{ min_m = [0.0, 0.0, 0.0], max_m = [1.0, 1.0, 0.8] }]
            "#,
        );
        assert!(problems.is_empty(), "{problems:?}");
        let pc = ok.unwrap().pointcloud.unwrap();
        assert_eq!(pc.static_boxes.len(), 1);
        assert_eq!(pc.box_margin_m, 0.02);
        let (ok, problems) = parse(
            r#"
            [pointcloud]
            crop_min_m = [-2.0, -2.0, 0.05]
            voxel_m = 0.0
            static_boxes = [{ min_m = [1.0, 0.0, 0.0], max_m = [0.0, 1.0, 0.8] }]
            "#,
        );
        assert!(ok.is_none());
        let paths: Vec<_> = problems.iter().map(|p| p.key_path.as_str()).collect();
        for want in [
            "sensors.pointcloud.voxel_m",
            "sensors.pointcloud.self_filter_margin_m",
            "sensors.pointcloud.crop_max_m",
            "sensors.pointcloud.min_neighbors",
            "sensors.pointcloud.static_boxes[0]",
        ] {
            assert!(paths.contains(&want), "{want} not in {paths:?}");
        }
    }

    #[test]
    fn camera_depth_background_needs_a_tolerance() {
        let (cams, problems) = parse_cameras(
            r#"
            [[cameras]]
            id = "cam0"
            joint_set = "k4abt_32"
            timeout_ms = 200
            pose = { x_m = 0.0, y_m = 0.0, z_m = 2.0, quaternion_wxyz = [1.0, 0.0, 0.0, 0.0] }
            depth = { background_file = "/tmp/bg.frames", pixel_centre = "corner" }
            "#,
        );
        assert!(cams.is_none());
        let paths: Vec<_> = problems.iter().map(|p| p.key_path.as_str()).collect();
        assert_eq!(
            paths,
            [
                "cameras[0].depth.pixel_centre",
                "cameras[0].depth.background_tolerance_mm"
            ]
        );
    }

    #[test]
    fn a_camera_clears_ghosts_only_when_asked_and_with_a_synchronised_clock() {
        let text = |extra: &str| {
            format!(
                r#"
            [[cameras]]
            id = "cam0"
            joint_set = "kinect_v2_25"
            timeout_ms = 200
            pose = {{ x_m = 0.0, y_m = 0.0, z_m = 2.0, quaternion_wxyz = [1.0, 0.0, 0.0, 0.0] }}
            {extra}
            "#
            )
        };
        let (cams, problems) = parse_cameras(&text(""));
        assert!(problems.is_empty(), "{problems:?}");
        let cam = &cams.unwrap()[0];
        assert!(!cam.depth.clears_ghosts && !cam.requirement().clears_ghosts);
        let (cams, problems) = parse_cameras(&text("depth = { clears_ghosts = true }"));
        assert!(problems.is_empty(), "{problems:?}");
        let cam = &cams.unwrap()[0];
        assert!(cam.depth.clears_ghosts && cam.requirement().clears_ghosts);
        let (cams, problems) = parse_cameras(&text(
            "clock = \"unsynchronized\"\ndepth = { clears_ghosts = true }",
        ));
        assert!(cams.is_none());
        let paths: Vec<_> = problems.iter().map(|p| p.key_path.as_str()).collect();
        assert_eq!(paths, ["cameras[0].depth.clears_ghosts"]);
    }

    #[test]
    fn sensors_defaults_and_bad_addresses() {
        let mut problems = Vec::new();
        let s = validate(&SensorsConfigRaw::default(), "sensors", &mut problems).unwrap();
        assert_eq!(s.skeleton_listen, "127.0.0.1:7700".parse().unwrap());
        assert_eq!(s.depth_listen, "127.0.0.1:7701".parse().unwrap());
        let raw = SensorsConfigRaw {
            skeleton_listen: Some("localhost".into()),
            token: Some(String::new()),
            ..Default::default()
        };
        assert!(validate(&raw, "sensors", &mut problems).is_none());
        let paths: Vec<_> = problems.iter().map(|p| p.key_path.as_str()).collect();
        assert_eq!(paths, ["sensors.skeleton_listen", "sensors.token"]);
    }
}
