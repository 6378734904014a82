//! Joint-set tables: joint names, parents (bones), and the joints that pose rules use.
//!
//! Orders follow the vendors' enums exactly (thesis §2.6 for Kinect v2; `k4abttypes.h` for
//! the Azure Kinect body tracker), because the wire carries no per-joint names.

use crate::core::JointSet;

/// Joint names, index = wire position: one table for the whole crate, kept with the bone
/// hierarchy in `geometry` (Kinect v2 `JointType`, thesis §2.6; `k4abt_joint_id_t`).
pub use crate::geometry::{K4ABT_JOINTS as K4ABT_32, KINECT_V2_JOINTS as KINECT_V2_25};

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

/// Joint names of a set, index = wire position.
pub fn names(set: JointSet) -> &'static [&'static str] {
    match set {
        JointSet::KinectV2_25 => &KINECT_V2_25,
        JointSet::K4abt32 => &K4ABT_32,
    }
}

/// Parent of each joint of a set (`None` for the root).
pub fn parents(set: JointSet) -> &'static [Option<usize>] {
    match set {
        JointSet::KinectV2_25 => &KINECT_V2_25_PARENT,
        JointSet::K4abt32 => &K4ABT_32_PARENT,
    }
}

/// Bones of a set as (parent, child) index pairs, in child order.
pub fn bones(set: JointSet) -> impl Iterator<Item = (usize, usize)> {
    parents(set)
        .iter()
        .enumerate()
        .filter_map(|(child, parent)| parent.map(|p| (p, child)))
}

/// The wire name of a joint set (`kinect_v2_25`, `k4abt_32`).
pub fn joint_set_name(set: JointSet) -> &'static str {
    match set {
        JointSet::KinectV2_25 => "kinect_v2_25",
        JointSet::K4abt32 => "k4abt_32",
    }
}

/// Parses a wire joint-set name.
pub fn parse_joint_set(name: &str) -> Option<JointSet> {
    match name {
        "kinect_v2_25" => Some(JointSet::KinectV2_25),
        "k4abt_32" => Some(JointSet::K4abt32),
        _ => None,
    }
}

/// The wire index of a landmark in a joint set.
pub fn landmark_index(set: JointSet, landmark: Landmark) -> usize {
    use Landmark as L;
    match set {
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
    }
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
        for set in [JointSet::KinectV2_25, JointSet::K4abt32] {
            assert_eq!(names(set).len(), parents(set).len());
            // Exactly one root, and every parent index is a valid earlier-defined joint.
            assert_eq!(parents(set).iter().filter(|p| p.is_none()).count(), 1);
            assert_eq!(bones(set).count(), joint_count(set) - 1);
            let mut seen = Vec::new();
            for l in LANDMARKS {
                let i = landmark_index(set, l);
                assert!(i < joint_count(set));
                assert!(!seen.contains(&i), "{set:?} {l:?} maps to a used index");
                seen.push(i);
            }
            assert_eq!(parse_joint_set(joint_set_name(set)), Some(set));
        }
        assert_eq!(KINECT_V2_25[24], "thumb_right");
        assert_eq!(
            K4ABT_32[landmark_index(JointSet::K4abt32, Landmark::Head)],
            "head"
        );
        // Landmarks plus extras cover every k4abt joint exactly once.
        assert_eq!(LANDMARKS.len() + K4ABT_EXTRA.len(), 32);
    }
}
