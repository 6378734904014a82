//! The robot as capsules: one or two per link, placed from forward kinematics, with radii, the
//! lateral offsets of upper arm and forearm, the robot's base pose in the world and a tool
//! capsule from the validated `[geometry.robot]` config section.
//!
//! The DH chain puts joints 2-4 in one plane; the real upper arm and forearm sit beside that
//! plane along the shoulder axis (UR10: 0.2209 m and 0.0490 m from the base plane, while the
//! wrist is at `d4` = 0.1639 m). The offsets are config so the capsules follow the metal, and
//! the short capsules along the joint axes (shoulder, elbow, wrist 1) bridge the steps.

use nalgebra::{Isometry3, Point3, Vector3};
use serde::Deserialize;

use crate::config_problem::{
    self, ConfigProblem, key_path, length_at_most, positive_length_at_most, vector_within,
};
use crate::kinematics::{RobotModel, euler_xyz_intrinsic};

/// A robot link, as named in status JSON and metrics.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum RobotLink {
    /// From the floor plate to the shoulder joint.
    Base,
    /// The shoulder housing along the shoulder axis.
    Shoulder,
    /// The upper arm tube.
    UpperArm,
    /// The elbow housing and the forearm tube.
    Forearm,
    /// The wrist 1 housing.
    Wrist1,
    /// The wrist 2 housing.
    Wrist2,
    /// The wrist 3 housing up to the flange.
    Wrist3,
    /// The configured tool or payload.
    Tool,
}

impl RobotLink {
    /// Every link, base first.
    pub const ALL: [RobotLink; 8] = [
        RobotLink::Base,
        RobotLink::Shoulder,
        RobotLink::UpperArm,
        RobotLink::Forearm,
        RobotLink::Wrist1,
        RobotLink::Wrist2,
        RobotLink::Wrist3,
        RobotLink::Tool,
    ];

    /// The snake-case name: `base`, `shoulder`, `upper_arm`, `forearm`, `wrist_1`, `wrist_2`,
    /// `wrist_3`, `tool`.
    pub fn as_str(self) -> &'static str {
        match self {
            RobotLink::Base => "base",
            RobotLink::Shoulder => "shoulder",
            RobotLink::UpperArm => "upper_arm",
            RobotLink::Forearm => "forearm",
            RobotLink::Wrist1 => "wrist_1",
            RobotLink::Wrist2 => "wrist_2",
            RobotLink::Wrist3 => "wrist_3",
            RobotLink::Tool => "tool",
        }
    }
}

impl std::fmt::Display for RobotLink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// One capsule: the segment `a b` swept by a ball of `radius` (m, world frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkCapsule {
    /// The link it belongs to (a link may have more than one capsule).
    pub link: RobotLink,
    /// Segment start (m).
    pub a: [f64; 3],
    /// Segment end (m).
    pub b: [f64; 3],
    /// Radius (m).
    pub radius: f64,
}

impl LinkCapsule {
    /// Signed distance from `p` to the capsule surface (m): negative inside.
    pub fn signed_distance(&self, p: [f64; 3]) -> f64 {
        let c = super::distance::closest_point_segment(self.a, self.b, p);
        let d = [p[0] - c[0], p[1] - c[1], p[2] - c[2]];
        (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt() - self.radius
    }
}

/// The robot's capsules at one joint configuration, in the world frame.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RobotCapsules {
    /// Capsules in link order, base first.
    pub links: Vec<LinkCapsule>,
}

impl RobotCapsules {
    /// Signed distance (m) from `p` to the nearest capsule surface, negative inside, with its
    /// link; `None` without capsules. For self-filtering point clouds.
    pub fn signed_distance(&self, p: [f64; 3]) -> Option<(f64, RobotLink)> {
        let mut best: Option<(f64, RobotLink)> = None;
        for c in &self.links {
            let d = c.signed_distance(p);
            if best.is_none_or(|b| d < b.0) {
                best = Some((d, c.link));
            }
        }
        best
    }
}

/// Validated robot geometry: capsule radii, offsets, base pose and tool.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotGeometry {
    /// Robot base in the world frame (the frame the cameras' extrinsics use).
    pub base_pose: Isometry3<f64>,
    /// Radius of the base capsule (m).
    pub base_radius_m: f64,
    /// Radius of the shoulder capsule (m).
    pub shoulder_radius_m: f64,
    /// Radius of the upper-arm capsule (m).
    pub upper_arm_radius_m: f64,
    /// Radius of the elbow and forearm capsules (m).
    pub forearm_radius_m: f64,
    /// Radius of the wrist 1 capsules (m).
    pub wrist_1_radius_m: f64,
    /// Radius of the wrist 2 capsule (m).
    pub wrist_2_radius_m: f64,
    /// Radius of the wrist 3 capsule (m).
    pub wrist_3_radius_m: f64,
    /// Offset of the upper-arm axis from the base plane along the shoulder axis (m).
    pub upper_arm_offset_m: f64,
    /// Offset of the forearm axis from the base plane along the shoulder axis (m).
    pub forearm_offset_m: f64,
    /// Far end of the tool capsule in the flange frame (m); the near end is the flange.
    pub tool_tip_m: [f64; 3],
    /// Radius of the tool capsule (m).
    pub tool_radius_m: f64,
}

/// `[geometry.robot]` as written in TOML.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotGeometryRaw {
    /// Robot base position in the world frame, `[x, y, z]` (m).
    pub base_position_m: Option<[f64; 3]>,
    /// Robot base orientation in the world frame, intrinsic XYZ Euler angles (deg).
    pub base_euler_xyz_deg: Option<[f64; 3]>,
    /// See [`RobotGeometry`].
    pub base_radius_m: Option<f64>,
    /// See [`RobotGeometry`].
    pub shoulder_radius_m: Option<f64>,
    /// See [`RobotGeometry`].
    pub upper_arm_radius_m: Option<f64>,
    /// See [`RobotGeometry`].
    pub forearm_radius_m: Option<f64>,
    /// See [`RobotGeometry`].
    pub wrist_1_radius_m: Option<f64>,
    /// See [`RobotGeometry`].
    pub wrist_2_radius_m: Option<f64>,
    /// See [`RobotGeometry`].
    pub wrist_3_radius_m: Option<f64>,
    /// See [`RobotGeometry`].
    pub upper_arm_offset_m: Option<f64>,
    /// See [`RobotGeometry`].
    pub forearm_offset_m: Option<f64>,
    /// See [`RobotGeometry`].
    pub tool_tip_m: Option<[f64; 3]>,
    /// See [`RobotGeometry`].
    pub tool_radius_m: Option<f64>,
}

/// Largest radius or offset accepted (m): anything larger is a unit mistake (mm for m).
const MAX_LENGTH_M: f64 = 5.0;

/// Why a missing geometry key is an error.
const MISSING: &str = "missing (no default for safety geometry)";

pub(crate) fn required<T>(
    value: Option<T>,
    path: &str,
    key: &str,
    problems: &mut Vec<ConfigProblem>,
) -> Option<T> {
    config_problem::required(value, &key_path(path, key), MISSING, problems)
}

/// A required length in `[0, MAX_LENGTH_M]`.
pub(crate) fn length(
    value: Option<f64>,
    path: &str,
    key: &str,
    problems: &mut Vec<ConfigProblem>,
) -> Option<f64> {
    let v = required(value, path, key, problems)?;
    length_at_most(v, MAX_LENGTH_M, &key_path(path, key), problems)
}

/// A required length in `(0, MAX_LENGTH_M]`.
pub(crate) fn positive_length(
    value: Option<f64>,
    path: &str,
    key: &str,
    problems: &mut Vec<ConfigProblem>,
) -> Option<f64> {
    let v = required(value, path, key, problems)?;
    positive_length_at_most(v, MAX_LENGTH_M, &key_path(path, key), problems)
}

fn vector(
    value: Option<[f64; 3]>,
    path: &str,
    key: &str,
    limit: f64,
    problems: &mut Vec<ConfigProblem>,
) -> Option<[f64; 3]> {
    let v = required(value, path, key, problems)?;
    vector_within(v, limit, &key_path(path, key), problems)
}

impl RobotGeometry {
    /// Validate `[geometry.robot]` (`path` is its key path, e.g. `geometry.robot`), pushing
    /// every problem. Nothing has a default: these are safety distances.
    pub fn validate(
        raw: &RobotGeometryRaw,
        path: &str,
        problems: &mut Vec<ConfigProblem>,
    ) -> Option<RobotGeometry> {
        let p = problems;
        let base_position = vector(raw.base_position_m, path, "base_position_m", 100.0, p);
        let base_euler = vector(raw.base_euler_xyz_deg, path, "base_euler_xyz_deg", 360.0, p);
        let base = positive_length(raw.base_radius_m, path, "base_radius_m", p);
        let shoulder = positive_length(raw.shoulder_radius_m, path, "shoulder_radius_m", p);
        let upper = positive_length(raw.upper_arm_radius_m, path, "upper_arm_radius_m", p);
        let fore = positive_length(raw.forearm_radius_m, path, "forearm_radius_m", p);
        let w1 = positive_length(raw.wrist_1_radius_m, path, "wrist_1_radius_m", p);
        let w2 = positive_length(raw.wrist_2_radius_m, path, "wrist_2_radius_m", p);
        let w3 = positive_length(raw.wrist_3_radius_m, path, "wrist_3_radius_m", p);
        let upper_off = length(raw.upper_arm_offset_m, path, "upper_arm_offset_m", p);
        let fore_off = length(raw.forearm_offset_m, path, "forearm_offset_m", p);
        let tool_tip = vector(raw.tool_tip_m, path, "tool_tip_m", MAX_LENGTH_M, p);
        let tool_radius = length(raw.tool_radius_m, path, "tool_radius_m", p);
        let [x, y, z] = base_position?;
        let [a, b, g] = base_euler?;
        let deg = std::f64::consts::PI / 180.0;
        Some(RobotGeometry {
            base_pose: euler_xyz_intrinsic(x, y, z, a * deg, b * deg, g * deg),
            base_radius_m: base?,
            shoulder_radius_m: shoulder?,
            upper_arm_radius_m: upper?,
            forearm_radius_m: fore?,
            wrist_1_radius_m: w1?,
            wrist_2_radius_m: w2?,
            wrist_3_radius_m: w3?,
            upper_arm_offset_m: upper_off?,
            forearm_offset_m: fore_off?,
            tool_tip_m: tool_tip?,
            tool_radius_m: tool_radius?,
        })
    }

    /// The documented example for a bare UR10 at the world origin with a 0.15 m tool
    /// (`docs/kinematics.md`; the same numbers as `config/cellguard.toml`). For tests, benches
    /// and the example config; the daemon never falls back to it.
    pub fn example_ur10() -> RobotGeometry {
        RobotGeometry {
            base_pose: Isometry3::identity(),
            base_radius_m: 0.10,
            shoulder_radius_m: 0.09,
            upper_arm_radius_m: 0.075,
            forearm_radius_m: 0.065,
            wrist_1_radius_m: 0.06,
            wrist_2_radius_m: 0.06,
            wrist_3_radius_m: 0.06,
            upper_arm_offset_m: 0.220941,
            forearm_offset_m: 0.049041,
            tool_tip_m: [0.0, 0.0, 0.15],
            tool_radius_m: 0.05,
        }
    }
}

fn arr(p: Point3<f64>) -> [f64; 3] {
    [p.x, p.y, p.z]
}

/// The robot's capsules at joint angles `q`, in the world frame: base, shoulder, upper arm,
/// elbow + forearm, wrist 1 (two), wrist 2, wrist 3, tool, in that order.
pub fn robot_capsules(model: &RobotModel, geometry: &RobotGeometry, q: &[f64; 6]) -> RobotCapsules {
    let fk = model.fk(q);
    let w = &geometry.base_pose;
    let origin = |t: &Isometry3<f64>| w * Point3::from(t.translation.vector);
    let along = |t: &Isometry3<f64>, z: f64| w * (t * Point3::new(0.0, 0.0, z));
    let [f1, f2, f3, f4, f5, f6] = fk.frames;
    let base_pt = w * Point3::origin();
    let shoulder = origin(&f1);
    // Joint 2 and 3 axes are z of frames 1 and 2; offsets are measured along them.
    let upper_a = along(&f1, geometry.upper_arm_offset_m);
    let upper_b = along(&f2, geometry.upper_arm_offset_m);
    let fore_a = along(&f2, geometry.forearm_offset_m);
    let fore_b = along(&f3, geometry.forearm_offset_m);
    let wrist1 = origin(&f4);
    let wrist2 = origin(&f5);
    let flange = origin(&f6);
    let tip = w * (f6 * Point3::from(Vector3::from(geometry.tool_tip_m)));
    let g = geometry;
    let cap = |link, a: Point3<f64>, b: Point3<f64>, radius| LinkCapsule {
        link,
        a: arr(a),
        b: arr(b),
        radius,
    };
    RobotCapsules {
        links: vec![
            cap(RobotLink::Base, base_pt, shoulder, g.base_radius_m),
            cap(RobotLink::Shoulder, shoulder, upper_a, g.shoulder_radius_m),
            cap(RobotLink::UpperArm, upper_a, upper_b, g.upper_arm_radius_m),
            cap(RobotLink::Forearm, upper_b, fore_a, g.forearm_radius_m),
            cap(RobotLink::Forearm, fore_a, fore_b, g.forearm_radius_m),
            cap(RobotLink::Wrist1, fore_b, wrist1, g.wrist_1_radius_m),
            cap(RobotLink::Wrist1, wrist1, wrist2, g.wrist_1_radius_m),
            cap(RobotLink::Wrist2, wrist2, flange, g.wrist_2_radius_m),
            cap(RobotLink::Wrist3, flange, flange, g.wrist_3_radius_m),
            cap(RobotLink::Tool, flange, tip, g.tool_radius_m),
        ],
    }
}
