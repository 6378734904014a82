//! Skeleton validation: a wire [`Skeleton`] checked against its camera's configuration and
//! turned into world-frame [`Body`] values.
//!
//! Invariant: a frame is accepted whole or refused whole. A single bad joint refuses the
//! frame (and so does not renew the camera's freshness) rather than being dropped, because a
//! silently dropped joint could be the hand that is closest to the robot.

use crate::body::{Body, Joint, JointSet, MAX_POINTS};
use crate::protocol::sensor::{
    DecodeError, MAX_ABS_COORDINATE_M, MAX_BODIES, RejectReason, Skeleton,
};

use super::extrinsics::Extrinsics;
use super::joints::parse_joint_set;

/// Length units on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Units {
    /// Metres.
    #[serde(rename = "m")]
    Metres,
    /// Millimetres.
    #[serde(rename = "mm")]
    Millimetres,
}

impl Units {
    /// Parses `m` / `mm`.
    pub fn parse(s: &str) -> Option<Units> {
        match s {
            "m" => Some(Units::Metres),
            "mm" => Some(Units::Millimetres),
            _ => None,
        }
    }

    /// Factor to metres.
    pub fn to_metres(self) -> f64 {
        match self {
            Units::Metres => 1.0,
            Units::Millimetres => 1e-3,
        }
    }
}

/// What a camera's frames are checked against.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SkeletonSpec {
    /// The configured joint set.
    pub joint_set: JointSet,
    /// When set, frames in other units are refused.
    pub units: Option<Units>,
    /// Camera-to-world pose, applied to `frame_id = "camera"` frames.
    pub extrinsics: Extrinsics,
}

/// Checks a skeleton frame and returns its bodies in the world frame, metres.
pub fn validate_skeleton(msg: &Skeleton, spec: &SkeletonSpec) -> Result<Vec<Body>, DecodeError> {
    let reject = |reason, detail: String| DecodeError {
        reason,
        camera_id: Some(msg.camera_id.clone()),
        detail,
    };
    if parse_joint_set(&msg.joint_set) != Some(spec.joint_set) {
        return Err(reject(
            RejectReason::JointSetMismatch,
            format!("joint_set {:?}", msg.joint_set),
        ));
    }
    let units = match Units::parse(&msg.units) {
        Some(u) if spec.units.is_none_or(|want| want == u) => u,
        _ => {
            return Err(reject(
                RejectReason::BadUnits,
                format!("units {:?}", msg.units),
            ));
        }
    };
    let in_camera_frame = match msg.frame_id.as_str() {
        "camera" => true,
        "world" => false,
        other => {
            return Err(reject(
                RejectReason::BadFrameId,
                format!("frame_id {other:?}"),
            ));
        }
    };
    if msg.bodies.len() > MAX_BODIES {
        return Err(reject(
            RejectReason::BadBodies,
            format!("{} bodies", msg.bodies.len()),
        ));
    }
    let set = spec.joint_set;
    let scale = units.to_metres();
    let mut bodies = Vec::with_capacity(msg.bodies.len());
    for (i, body) in msg.bodies.iter().enumerate() {
        if msg.bodies[..i].iter().any(|b| b.id == body.id) {
            return Err(reject(
                RejectReason::BadBodies,
                format!("duplicate body id {}", body.id),
            ));
        }
        if !set.accepts_joint_count(body.joints.len()) {
            let needs = match set {
                JointSet::Points => format!("1 to {MAX_POINTS}"),
                fixed => fixed.joint_count().to_string(),
            };
            return Err(reject(
                RejectReason::WrongJointCount,
                format!(
                    "body {} has {} joints, {} needs {needs}",
                    body.id,
                    body.joints.len(),
                    msg.joint_set
                ),
            ));
        }
        let mut joints = Vec::with_capacity(body.joints.len());
        for (j, joint) in body.joints.iter().enumerate() {
            let Some([x, y, z, conf]) = *joint else {
                joints.push(None);
                continue;
            };
            if ![x, y, z, conf].iter().all(|v| v.is_finite()) {
                return Err(reject(
                    RejectReason::NonFinite,
                    format!("body {} joint {j}", body.id),
                ));
            }
            let p = [x * scale, y * scale, z * scale];
            if p.iter().any(|v| v.abs() > MAX_ABS_COORDINATE_M) {
                return Err(reject(
                    RejectReason::ImplausibleCoordinates,
                    format!("body {} joint {j} at {p:?} m", body.id),
                ));
            }
            if !(0.0..=1.0).contains(&conf) {
                return Err(reject(
                    RejectReason::BadConfidence,
                    format!("body {} joint {j} conf {conf}", body.id),
                ));
            }
            let position = if in_camera_frame {
                spec.extrinsics.to_world(p)
            } else {
                p
            };
            joints.push(Some(Joint {
                position,
                confidence: conf,
            }));
        }
        bodies.push(Body {
            id: body.id,
            joints,
        });
    }
    Ok(bodies)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::sensor::WireBody;

    fn frame(joints: Vec<Option<[f64; 4]>>) -> Skeleton {
        Skeleton {
            v: 1,
            camera_id: "cam0".into(),
            seq: 1,
            t_capture_ns: 0,
            t_sent_ns: None,
            frame_id: "camera".into(),
            units: "mm".into(),
            joint_set: "kinect_v2_25".into(),
            bodies: vec![WireBody { id: 7, joints }],
        }
    }

    fn spec() -> SkeletonSpec {
        SkeletonSpec {
            joint_set: JointSet::KinectV2_25,
            units: None,
            extrinsics: Extrinsics::from_euler_xyz_deg([1.0, 0.0, 0.0], 0.0, 0.0, 90.0).unwrap(),
        }
    }

    fn good_joints() -> Vec<Option<[f64; 4]>> {
        let mut j = vec![Some([100.0, 0.0, 2000.0, 1.0]); 25];
        j[3] = None;
        j
    }

    #[test]
    fn converts_units_and_applies_extrinsics() {
        let bodies = validate_skeleton(&frame(good_joints()), &spec()).unwrap();
        let p = bodies[0].joints[0].unwrap().position;
        // (0.1, 0, 2) rotated 90 deg about z -> (0, 0.1, 2), then +1 in x.
        assert!((p[0] - 1.0).abs() < 1e-12 && (p[1] - 0.1).abs() < 1e-12);
        assert!((p[2] - 2.0).abs() < 1e-12);
        assert_eq!(bodies[0].joints[3], None);
        let mut world = frame(good_joints());
        world.frame_id = "world".into();
        let bodies = validate_skeleton(&world, &spec()).unwrap();
        assert_eq!(bodies[0].joints[0].unwrap().position, [0.1, 0.0, 2.0]);
    }

    #[test]
    fn refuses_every_kind_of_bad_frame() {
        let reason = |f: Skeleton| validate_skeleton(&f, &spec()).unwrap_err().reason;
        let mut f = frame(good_joints());
        f.joint_set = "k4abt_32".into();
        assert_eq!(reason(f), RejectReason::JointSetMismatch);
        let mut f = frame(good_joints());
        f.units = "cm".into();
        assert_eq!(reason(f), RejectReason::BadUnits);
        let mut f = frame(good_joints());
        f.frame_id = "robot".into();
        assert_eq!(reason(f), RejectReason::BadFrameId);
        assert_eq!(reason(frame(vec![None; 24])), RejectReason::WrongJointCount);
        let mut j = good_joints();
        j[5] = Some([f64::NAN, 0.0, 0.0, 1.0]);
        assert_eq!(reason(frame(j)), RejectReason::NonFinite);
        let mut j = good_joints();
        j[5] = Some([0.0, 0.0, 25_000.0, 1.0]);
        assert_eq!(reason(frame(j)), RejectReason::ImplausibleCoordinates);
        let mut j = good_joints();
        j[5] = Some([0.0, 0.0, 1.0, 1.5]);
        assert_eq!(reason(frame(j)), RejectReason::BadConfidence);
        let mut f = frame(good_joints());
        f.bodies.push(f.bodies[0].clone());
        assert_eq!(reason(f), RejectReason::BadBodies);
        let mut strict = spec();
        strict.units = Some(Units::Metres);
        assert_eq!(
            validate_skeleton(&frame(good_joints()), &strict)
                .unwrap_err()
                .reason,
            RejectReason::BadUnits
        );
    }

    #[test]
    fn new_joint_sets_take_their_counts_and_points_any_count_up_to_64() {
        for (set, n) in [
            (JointSet::Mediapipe33, 33),
            (JointSet::Coco17, 17),
            (JointSet::Points, 1),
            (JointSet::Points, 64),
        ] {
            let mut f = frame(vec![Some([100.0, 0.0, 2000.0, 1.0]); n]);
            f.joint_set = set.as_str().into();
            let s = SkeletonSpec {
                joint_set: set,
                ..spec()
            };
            let bodies = validate_skeleton(&f, &s).unwrap();
            assert_eq!(bodies[0].joints.len(), n, "{set:?}");
        }
        for (set, n) in [
            (JointSet::Mediapipe33, 32),
            (JointSet::Coco17, 18),
            (JointSet::Points, 0),
            (JointSet::Points, 65),
        ] {
            let mut f = frame(vec![Some([100.0, 0.0, 2000.0, 1.0]); n]);
            f.joint_set = set.as_str().into();
            let s = SkeletonSpec {
                joint_set: set,
                ..spec()
            };
            let err = validate_skeleton(&f, &s).unwrap_err();
            assert_eq!(err.reason, RejectReason::WrongJointCount, "{set:?} {n}");
        }
    }
}
