//! Separation geometry (pure): robot link capsules, human body capsules, minimum distance with
//! witness points.
//!
//! Everything here is f64 `[f64; 3]` in the world frame, metres. Robot capsules come from
//! `crate::kinematics` poses (nalgebra); the one boundary to parry3d's glam/f32 types is
//! [`parry`], for callers that want parry shapes and for the property tests that use parry3d as
//! an oracle.

#![deny(clippy::disallowed_methods, clippy::disallowed_types)]
#![warn(missing_docs)]

mod distance;
mod human;
pub mod parry;
mod robot;

pub use distance::{
    Closest, ClosestPoint, closest_of_pair, closest_point_segment, closest_points_segments,
    min_separation, points_separation,
};
pub use human::{
    BodyCapsules, BodyPart, COCO_JOINTS, HumanModel, HumanModelRaw, K4ABT_JOINTS, KINECT_V2_JOINTS,
    MEDIAPIPE_JOINTS, POINT_NAMES, PartKind, body_capsules, bones, joint_names,
};
pub use robot::{
    LinkCapsule, RobotCapsules, RobotGeometry, RobotGeometryRaw, RobotLink, robot_capsules,
};

use serde::Deserialize;

use crate::config_problem::ConfigProblem;

/// The whole `[geometry]` section: `[geometry.robot]` and `[geometry.human]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GeometryConfigRaw {
    /// `[geometry.robot]`.
    pub robot: Option<RobotGeometryRaw>,
    /// `[geometry.human]`.
    pub human: Option<HumanModelRaw>,
}

/// The validated `[geometry]` section.
#[derive(Debug, Clone, PartialEq)]
pub struct GeometryConfig {
    /// Robot capsules.
    pub robot: RobotGeometry,
    /// Human body model.
    pub human: HumanModel,
}

impl GeometryConfig {
    /// Validate `[geometry]` (`path` is its key path, normally `geometry`), pushing every problem.
    pub fn validate(
        raw: &GeometryConfigRaw,
        path: &str,
        problems: &mut Vec<ConfigProblem>,
    ) -> Option<GeometryConfig> {
        let robot = match &raw.robot {
            Some(r) => RobotGeometry::validate(r, &format!("{path}.robot"), problems),
            None => {
                problems.push(ConfigProblem {
                    key_path: format!("{path}.robot"),
                    message: "missing section".into(),
                });
                None
            }
        };
        let human = match &raw.human {
            Some(h) => HumanModel::validate(h, &format!("{path}.human"), problems),
            None => {
                problems.push(ConfigProblem {
                    key_path: format!("{path}.human"),
                    message: "missing section".into(),
                });
                None
            }
        };
        Some(GeometryConfig {
            robot: robot?,
            human: human?,
        })
    }
}
