//! Joint-set tables: joint names, parents (bones), and the joints that pose rules use.
//!
//! Orders follow the vendors' enums exactly (thesis §2.6 for Kinect v2; `k4abttypes.h` for
//! the Azure Kinect body tracker; MediaPipe's `PoseLandmark`; the COCO keypoint order),
//! because the wire carries no per-joint names. The generic `points` set has no hierarchy:
//! its points are named by position (`p0`, `p1`, ...).

use crate::body::JointSet;

/// Joint names, index = wire position: one table for the whole crate, kept with the bone
/// hierarchy in `geometry` (Kinect v2 `JointType`, thesis §2.6; `k4abt_joint_id_t`).
pub use crate::geometry::{
    COCO_JOINTS as COCO_17, K4ABT_JOINTS as K4ABT_32, KINECT_V2_JOINTS as KINECT_V2_25,
    MEDIAPIPE_JOINTS as MEDIAPIPE_33, POINT_NAMES,
};

/// Kinect v2 parent of each joint (`None` for the root), from the SDK's body hierarchy.
pub const KINECT_V2_25_PARENT: [Option<usize>; 25] = [
    None,     // spine_base
    Some(0),  // spine_mid
    Some(20), // neck
    Some(2),  // head
    Some(20), // shoulder_left
    Some(4),  // elbow_left
    Some(5),  // wrist_left
    Some(6),  // hand_left
    Some(20), // shoulder_right
    Some(8),  // elbow_right
    Some(9),  // wrist_right
    Some(10), // hand_right
    Some(0),  // hip_left
    Some(12), // knee_left
    Some(13), // ankle_left
    Some(14), // foot_left
    Some(0),  // hip_right
    Some(16), // knee_right
    Some(17), // ankle_right
    Some(18), // foot_right
    Some(1),  // spine_shoulder
    Some(7),  // hand_tip_left
    Some(6),  // thumb_left
    Some(11), // hand_tip_right
    Some(10), // thumb_right
];

/// k4abt parent of each joint (`None` for the root), from the SDK's joint hierarchy.
pub const K4ABT_32_PARENT: [Option<usize>; 32] = [
    None,     // pelvis
    Some(0),  // spine_navel
    Some(1),  // spine_chest
    Some(2),  // neck
    Some(2),  // clavicle_left
    Some(4),  // shoulder_left
    Some(5),  // elbow_left
    Some(6),  // wrist_left
    Some(7),  // hand_left
    Some(8),  // handtip_left
    Some(7),  // thumb_left
    Some(2),  // clavicle_right
    Some(11), // shoulder_right
    Some(12), // elbow_right
    Some(13), // wrist_right
    Some(14), // hand_right
    Some(15), // handtip_right
    Some(14), // thumb_right
    Some(0),  // hip_left
    Some(18), // knee_left
    Some(19), // ankle_left
    Some(20), // foot_left
    Some(0),  // hip_right
    Some(22), // knee_right
    Some(23), // ankle_right
    Some(24), // foot_right
    Some(3),  // head
    Some(26), // nose
    Some(26), // eye_left
    Some(26), // ear_left
    Some(26), // eye_right
    Some(26), // ear_right
];

/// MediaPipe Pose parent of each landmark (`None` for the roots): the nose and the two hips
/// (MediaPipe has no pelvis or spine joint, so the skeleton is a forest; the bones the human
/// model draws are in `geometry::human`).
pub const MEDIAPIPE_33_PARENT: [Option<usize>; 33] = [
    None,     // nose
    Some(0),  // left_eye_inner
    Some(1),  // left_eye
    Some(2),  // left_eye_outer
    Some(0),  // right_eye_inner
    Some(4),  // right_eye
    Some(5),  // right_eye_outer
    Some(3),  // left_ear
    Some(6),  // right_ear
    Some(0),  // mouth_left
    Some(0),  // mouth_right
    Some(23), // left_shoulder
    Some(24), // right_shoulder
    Some(11), // left_elbow
    Some(12), // right_elbow
    Some(13), // left_wrist
    Some(14), // right_wrist
    Some(15), // left_pinky
    Some(16), // right_pinky
    Some(15), // left_index
    Some(16), // right_index
    Some(15), // left_thumb
    Some(16), // right_thumb
    None,     // left_hip
    None,     // right_hip
    Some(23), // left_knee
    Some(24), // right_knee
    Some(25), // left_ankle
    Some(26), // right_ankle
    Some(27), // left_heel
    Some(28), // right_heel
    Some(27), // left_foot_index
    Some(28), // right_foot_index
];

/// COCO parent of each keypoint (`None` for the roots: the nose and the hips).
pub const COCO_17_PARENT: [Option<usize>; 17] = [
    None,     // nose
    Some(0),  // left_eye
    Some(0),  // right_eye
    Some(1),  // left_ear
    Some(2),  // right_ear
    Some(11), // left_shoulder
    Some(12), // right_shoulder
    Some(5),  // left_elbow
    Some(6),  // right_elbow
    Some(7),  // left_wrist
    Some(8),  // right_wrist
    None,     // left_hip
    None,     // right_hip
    Some(11), // left_knee
    Some(12), // right_knee
    Some(13), // left_ankle
    Some(14), // right_ankle
];

/// The `points` set: every point is its own root.
pub const POINTS_PARENT: [Option<usize>; crate::body::MAX_POINTS] = [None; crate::body::MAX_POINTS];

/// Named anatomical landmarks that every supported joint set provides; simulators and pose
/// rules work with these and map them to wire indices per joint set.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Landmark {
    /// Pelvis / spine base.
    Pelvis,
    /// Mid spine (navel).
    SpineMid,
    /// Upper spine (chest / spine shoulder).
    SpineChest,
    /// Neck.
    Neck,
    /// Head centre.
    Head,
    /// Left shoulder.
    ShoulderLeft,
    /// Left elbow.
    ElbowLeft,
    /// Left wrist.
    WristLeft,
    /// Left hand.
    HandLeft,
    /// Left hand tip.
    HandTipLeft,
    /// Left thumb.
    ThumbLeft,
    /// Right shoulder.
    ShoulderRight,
    /// Right elbow.
    ElbowRight,
    /// Right wrist.
    WristRight,
    /// Right hand.
    HandRight,
    /// Right hand tip.
    HandTipRight,
    /// Right thumb.
    ThumbRight,
    /// Left hip.
    HipLeft,
    /// Left knee.
    KneeLeft,
    /// Left ankle.
    AnkleLeft,
    /// Left foot.
    FootLeft,
    /// Right hip.
    HipRight,
    /// Right knee.
    KneeRight,
    /// Right ankle.
    AnkleRight,
    /// Right foot.
    FootRight,
}

/// Number of joints of a joint set on the wire.
pub fn joint_count(set: JointSet) -> usize {
    names(set).len()
}

/// Joint names of a set, index = wire position (`points`: `p0` ... `p63`, the most a body
/// may carry).
pub fn names(set: JointSet) -> &'static [&'static str] {
    crate::geometry::joint_names(set)
}

/// Parent of each joint of a set (`None` for a root).
pub fn parents(set: JointSet) -> &'static [Option<usize>] {
    match set {
        JointSet::KinectV2_25 => &KINECT_V2_25_PARENT,
        JointSet::K4abt32 => &K4ABT_32_PARENT,
        JointSet::Mediapipe33 => &MEDIAPIPE_33_PARENT,
        JointSet::Coco17 => &COCO_17_PARENT,
        JointSet::Points => &POINTS_PARENT,
    }
}

/// Bones of a set as (parent, child) index pairs, in child order.
pub fn bones(set: JointSet) -> impl Iterator<Item = (usize, usize)> {
    parents(set)
        .iter()
        .enumerate()
        .filter_map(|(child, parent)| parent.map(|p| (p, child)))
}

/// Every joint set, in the order the docs list them.
pub const JOINT_SETS: [JointSet; 5] = [
    JointSet::KinectV2_25,
    JointSet::K4abt32,
    JointSet::Mediapipe33,
    JointSet::Coco17,
    JointSet::Points,
];

/// The wire name of a joint set (`kinect_v2_25`, `k4abt_32`, `mediapipe_33`, `coco_17`,
/// `points`).
pub fn joint_set_name(set: JointSet) -> &'static str {
    set.as_str()
}

/// Parses a wire joint-set name.
pub fn parse_joint_set(name: &str) -> Option<JointSet> {
    JOINT_SETS.into_iter().find(|s| s.as_str() == name)
}

/// The wire index of a landmark in a joint set; `None` where the set has no such joint
/// (MediaPipe and COCO have no spine or pelvis; `points` has no anatomy).
pub fn landmark_index(set: JointSet, landmark: Landmark) -> Option<usize> {
    use Landmark as L;
    Some(match set {
        JointSet::Points => return None,
        JointSet::Mediapipe33 => match landmark {
            L::Pelvis | L::SpineMid | L::SpineChest | L::Neck => return None,
            L::Head => 0,
            L::ShoulderLeft => 11,
            L::ElbowLeft => 13,
            L::WristLeft => 15,
            L::HandLeft => 19,
            L::HandTipLeft => 17,
            L::ThumbLeft => 21,
            L::ShoulderRight => 12,
            L::ElbowRight => 14,
            L::WristRight => 16,
            L::HandRight => 20,
            L::HandTipRight => 18,
            L::ThumbRight => 22,
            L::HipLeft => 23,
            L::KneeLeft => 25,
            L::AnkleLeft => 27,
            L::FootLeft => 31,
            L::HipRight => 24,
            L::KneeRight => 26,
            L::AnkleRight => 28,
            L::FootRight => 32,
        },
        JointSet::Coco17 => match landmark {
            L::Head => 0,
            L::ShoulderLeft => 5,
            L::ElbowLeft => 7,
            L::WristLeft => 9,
            L::ShoulderRight => 6,
            L::ElbowRight => 8,
            L::WristRight => 10,
            L::HipLeft => 11,
            L::KneeLeft => 13,
            L::AnkleLeft => 15,
            L::HipRight => 12,
            L::KneeRight => 14,
            L::AnkleRight => 16,
            _ => return None,
        },
        JointSet::KinectV2_25 => match landmark {
            L::Pelvis => 0,
            L::SpineMid => 1,
            L::SpineChest => 20,
            L::Neck => 2,
            L::Head => 3,
            L::ShoulderLeft => 4,
            L::ElbowLeft => 5,
            L::WristLeft => 6,
            L::HandLeft => 7,
            L::HandTipLeft => 21,
            L::ThumbLeft => 22,
            L::ShoulderRight => 8,
            L::ElbowRight => 9,
            L::WristRight => 10,
            L::HandRight => 11,
            L::HandTipRight => 23,
            L::ThumbRight => 24,
            L::HipLeft => 12,
            L::KneeLeft => 13,
            L::AnkleLeft => 14,
            L::FootLeft => 15,
            L::HipRight => 16,
            L::KneeRight => 17,
            L::AnkleRight => 18,
            L::FootRight => 19,
        },
        JointSet::K4abt32 => match landmark {
            L::Pelvis => 0,
            L::SpineMid => 1,
            L::SpineChest => 2,
            L::Neck => 3,
            L::Head => 26,
            L::ShoulderLeft => 5,
            L::ElbowLeft => 6,
            L::WristLeft => 7,
            L::HandLeft => 8,
            L::HandTipLeft => 9,
            L::ThumbLeft => 10,
            L::ShoulderRight => 12,
            L::ElbowRight => 13,
            L::WristRight => 14,
            L::HandRight => 15,
            L::HandTipRight => 16,
            L::ThumbRight => 17,
            L::HipLeft => 18,
            L::KneeLeft => 19,
            L::AnkleLeft => 20,
            L::FootLeft => 21,
            L::HipRight => 22,
            L::KneeRight => 23,
            L::AnkleRight => 24,
            L::FootRight => 25,
        },
    })
}

/// Every landmark, in declaration order.
pub const LANDMARKS: [Landmark; 25] = {
    use Landmark as L;
    [
        L::Pelvis,
        L::SpineMid,
        L::SpineChest,
        L::Neck,
        L::Head,
        L::ShoulderLeft,
        L::ElbowLeft,
        L::WristLeft,
        L::HandLeft,
        L::HandTipLeft,
        L::ThumbLeft,
        L::ShoulderRight,
        L::ElbowRight,
        L::WristRight,
        L::HandRight,
        L::HandTipRight,
        L::ThumbRight,
        L::HipLeft,
        L::KneeLeft,
        L::AnkleLeft,
        L::FootLeft,
        L::HipRight,
        L::KneeRight,
        L::AnkleRight,
        L::FootRight,
    ]
};

/// Joints of a set that are not landmarks, each with the landmark it is placed relative to and
/// the fraction of the way from that landmark towards a second one (simulated cameras).
pub fn extras(set: JointSet) -> &'static [(usize, Landmark, Landmark, f64)] {
    match set {
        JointSet::K4abt32 => &K4ABT_EXTRA,
        JointSet::Mediapipe33 => &MEDIAPIPE_EXTRA,
        JointSet::Coco17 => &COCO_EXTRA,
        JointSet::KinectV2_25 | JointSet::Points => &[],
    }
}

/// MediaPipe landmarks that are not [`Landmark`]s: eyes, ears, mouth and heels (a little
/// behind the ankle, away from the foot).
pub const MEDIAPIPE_EXTRA: [(usize, Landmark, Landmark, f64); 12] = [
    (1, Landmark::Head, Landmark::ShoulderLeft, 0.05),
    (2, Landmark::Head, Landmark::ShoulderLeft, 0.07),
    (3, Landmark::Head, Landmark::ShoulderLeft, 0.09),
    (4, Landmark::Head, Landmark::ShoulderRight, 0.05),
    (5, Landmark::Head, Landmark::ShoulderRight, 0.07),
    (6, Landmark::Head, Landmark::ShoulderRight, 0.09),
    (7, Landmark::Head, Landmark::ShoulderLeft, 0.12),
    (8, Landmark::Head, Landmark::ShoulderRight, 0.12),
    (9, Landmark::Head, Landmark::ShoulderLeft, 0.15),
    (10, Landmark::Head, Landmark::ShoulderRight, 0.15),
    (29, Landmark::AnkleLeft, Landmark::FootLeft, -0.3),
    (30, Landmark::AnkleRight, Landmark::FootRight, -0.3),
];

/// COCO keypoints that are not [`Landmark`]s: eyes and ears.
pub const COCO_EXTRA: [(usize, Landmark, Landmark, f64); 4] = [
    (1, Landmark::Head, Landmark::ShoulderLeft, 0.07),
    (2, Landmark::Head, Landmark::ShoulderRight, 0.07),
    (3, Landmark::Head, Landmark::ShoulderLeft, 0.12),
    (4, Landmark::Head, Landmark::ShoulderRight, 0.12),
];

/// k4abt joints that are not landmarks (clavicles, face points), each with the landmark it
/// is placed relative to and the fraction of the way from that landmark towards a second one.
pub const K4ABT_EXTRA: [(usize, Landmark, Landmark, f64); 7] = [
    (4, Landmark::SpineChest, Landmark::ShoulderLeft, 0.4),
    (11, Landmark::SpineChest, Landmark::ShoulderRight, 0.4),
    (27, Landmark::Head, Landmark::Head, 0.0),
    (28, Landmark::Head, Landmark::Head, 0.0),
    (29, Landmark::Head, Landmark::ShoulderLeft, 0.1),
    (30, Landmark::Head, Landmark::Head, 0.0),
    (31, Landmark::Head, Landmark::ShoulderRight, 0.1),
];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tables_are_consistent() {
        for set in JOINT_SETS {
            assert_eq!(names(set).len(), parents(set).len(), "{set:?}");
            assert_eq!(names(set).len(), set.joint_count(), "{set:?}");
            // Every parent index is a valid joint other than itself.
            for (i, p) in parents(set).iter().enumerate() {
                assert!(
                    p.is_none_or(|p| p < joint_count(set) && p != i),
                    "{set:?} {i}"
                );
            }
            let mut seen = Vec::new();
            for l in LANDMARKS {
                let Some(i) = landmark_index(set, l) else {
                    continue;
                };
                assert!(i < joint_count(set));
                assert!(!seen.contains(&i), "{set:?} {l:?} maps to a used index");
                seen.push(i);
            }
            for (i, from, towards, _) in extras(set) {
                assert!(!seen.contains(i), "{set:?} extra {i} is a landmark");
                assert!(landmark_index(set, *from).is_some());
                assert!(landmark_index(set, *towards).is_some());
                seen.push(*i);
            }
            // Landmarks plus extras cover every joint of an anatomical set exactly once.
            if set != JointSet::Points {
                assert_eq!(seen.len(), joint_count(set), "{set:?}");
            }
            assert_eq!(parse_joint_set(joint_set_name(set)), Some(set));
        }
        // One root for the two tracker hierarchies.
        for set in [JointSet::KinectV2_25, JointSet::K4abt32] {
            assert_eq!(parents(set).iter().filter(|p| p.is_none()).count(), 1);
            assert_eq!(bones(set).count(), joint_count(set) - 1);
        }
        assert_eq!(KINECT_V2_25[24], "thumb_right");
        assert_eq!(
            K4ABT_32[landmark_index(JointSet::K4abt32, Landmark::Head).unwrap_or(0)],
            "head"
        );
        assert_eq!(MEDIAPIPE_33[32], "right_foot_index");
        assert_eq!(COCO_17[16], "right_ankle");
        assert_eq!(POINT_NAMES[63], "p63");
        assert_eq!(parse_joint_set("coco_18"), None);
    }

    #[test]
    fn pose_rule_joints_are_heads_and_hands() {
        for set in JOINT_SETS {
            if let Some(h) = set.head() {
                assert!(["head", "nose"].contains(&names(set)[h]), "{set:?}");
            }
            for &k in set.hand_joints() {
                let n = names(set)[k];
                assert!(
                    ["wrist", "hand", "tip", "pinky", "index", "thumb"]
                        .iter()
                        .any(|w| n.contains(w)),
                    "{set:?} {n}"
                );
            }
        }
        assert!(!JointSet::Points.has_pose_landmarks());
        assert!(JointSet::Coco17.has_pose_landmarks());
        assert!(JointSet::Points.accepts_joint_count(1));
        assert!(JointSet::Points.accepts_joint_count(64));
        assert!(!JointSet::Points.accepts_joint_count(0));
        assert!(!JointSet::Points.accepts_joint_count(65));
        assert!(!JointSet::Coco17.accepts_joint_count(18));
    }
}
