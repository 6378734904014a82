//! The human as capsules: a capsule per bone between connected skeleton joints (Kinect v2 25,
//! Azure Kinect k4abt 32, MediaPipe Pose 33 and COCO 17), spheres at the head and hands, radii
//! per body region from the validated `[geometry.human]` config section. The generic `points`
//! set has no bones: every point is a sphere of `point_radius_m`.
//!
//! Low-confidence joints (occluded or inferred, confidence at or below the threshold) are still
//! a person: their parts are kept, inflated by a configured margin and flagged. A joint the tracker did not report (`None`), or
//! one with non-finite coordinates, has no parts; the count is in
//! [`BodyCapsules::missing_joints`] and the safety core decides what missing data means.

use serde::Deserialize;

use super::robot::{length, positive_length, required};
use crate::body::{Body, JointSet};
use crate::config_problem::ConfigProblem;

/// Body region of a part; each region has its own radius.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum PartKind {
    /// Spine, clavicles, shoulders, hips.
    Torso,
    /// Neck, up to the head joint.
    Neck,
    /// The head sphere and face bones.
    Head,
    /// Upper arm and forearm.
    Arm,
    /// Hand spheres and hand bones (hand tip, thumb).
    Hand,
    /// Thigh and shin.
    Leg,
    /// Ankle to foot.
    Foot,
    /// A point of the generic `points` set (`point_radius_m`).
    Point,
}

struct Bone {
    a: usize,
    b: usize,
    kind: PartKind,
    name: &'static str,
}

#[derive(Clone, Copy)]
struct Sphere {
    joint: usize,
    kind: PartKind,
    name: &'static str,
}

/// Joint names of `KINECT_V2`, in wire order.
pub const KINECT_V2_JOINTS: [&str; 25] = [
    "spine_base",
    "spine_mid",
    "neck",
    "head",
    "shoulder_left",
    "elbow_left",
    "wrist_left",
    "hand_left",
    "shoulder_right",
    "elbow_right",
    "wrist_right",
    "hand_right",
    "hip_left",
    "knee_left",
    "ankle_left",
    "foot_left",
    "hip_right",
    "knee_right",
    "ankle_right",
    "foot_right",
    "spine_shoulder",
    "hand_tip_left",
    "thumb_left",
    "hand_tip_right",
    "thumb_right",
];

/// Joint names of `K4ABT`, in wire order.
pub const K4ABT_JOINTS: [&str; 32] = [
    "pelvis",
    "spine_navel",
    "spine_chest",
    "neck",
    "clavicle_left",
    "shoulder_left",
    "elbow_left",
    "wrist_left",
    "hand_left",
    "handtip_left",
    "thumb_left",
    "clavicle_right",
    "shoulder_right",
    "elbow_right",
    "wrist_right",
    "hand_right",
    "handtip_right",
    "thumb_right",
    "hip_left",
    "knee_left",
    "ankle_left",
    "foot_left",
    "hip_right",
    "knee_right",
    "ankle_right",
    "foot_right",
    "head",
    "nose",
    "eye_left",
    "ear_left",
    "eye_right",
    "ear_right",
];

const KINECT_V2_BONES: [Bone; 24] = [
    Bone {
        a: 0,
        b: 1,
        kind: PartKind::Torso,
        name: "spine_base-spine_mid",
    },
    Bone {
        a: 1,
        b: 20,
        kind: PartKind::Torso,
        name: "spine_mid-spine_shoulder",
    },
    Bone {
        a: 20,
        b: 2,
        kind: PartKind::Neck,
        name: "spine_shoulder-neck",
    },
    Bone {
        a: 2,
        b: 3,
        kind: PartKind::Neck,
        name: "neck-head",
    },
    Bone {
        a: 20,
        b: 4,
        kind: PartKind::Torso,
        name: "spine_shoulder-shoulder_left",
    },
    Bone {
        a: 4,
        b: 5,
        kind: PartKind::Arm,
        name: "shoulder_left-elbow_left",
    },
    Bone {
        a: 5,
        b: 6,
        kind: PartKind::Arm,
        name: "elbow_left-wrist_left",
    },
    Bone {
        a: 6,
        b: 7,
        kind: PartKind::Hand,
        name: "wrist_left-hand_left",
    },
    Bone {
        a: 7,
        b: 21,
        kind: PartKind::Hand,
        name: "hand_left-hand_tip_left",
    },
    Bone {
        a: 6,
        b: 22,
        kind: PartKind::Hand,
        name: "wrist_left-thumb_left",
    },
    Bone {
        a: 20,
        b: 8,
        kind: PartKind::Torso,
        name: "spine_shoulder-shoulder_right",
    },
    Bone {
        a: 8,
        b: 9,
        kind: PartKind::Arm,
        name: "shoulder_right-elbow_right",
    },
    Bone {
        a: 9,
        b: 10,
        kind: PartKind::Arm,
        name: "elbow_right-wrist_right",
    },
    Bone {
        a: 10,
        b: 11,
        kind: PartKind::Hand,
        name: "wrist_right-hand_right",
    },
    Bone {
        a: 11,
        b: 23,
        kind: PartKind::Hand,
        name: "hand_right-hand_tip_right",
    },
    Bone {
        a: 10,
        b: 24,
        kind: PartKind::Hand,
        name: "wrist_right-thumb_right",
    },
    Bone {
        a: 0,
        b: 12,
        kind: PartKind::Torso,
        name: "spine_base-hip_left",
    },
    Bone {
        a: 12,
        b: 13,
        kind: PartKind::Leg,
        name: "hip_left-knee_left",
    },
    Bone {
        a: 13,
        b: 14,
        kind: PartKind::Leg,
        name: "knee_left-ankle_left",
    },
    Bone {
        a: 14,
        b: 15,
        kind: PartKind::Foot,
        name: "ankle_left-foot_left",
    },
    Bone {
        a: 0,
        b: 16,
        kind: PartKind::Torso,
        name: "spine_base-hip_right",
    },
    Bone {
        a: 16,
        b: 17,
        kind: PartKind::Leg,
        name: "hip_right-knee_right",
    },
    Bone {
        a: 17,
        b: 18,
        kind: PartKind::Leg,
        name: "knee_right-ankle_right",
    },
    Bone {
        a: 18,
        b: 19,
        kind: PartKind::Foot,
        name: "ankle_right-foot_right",
    },
];

const K4ABT_BONES: [Bone; 31] = [
    Bone {
        a: 0,
        b: 1,
        kind: PartKind::Torso,
        name: "pelvis-spine_navel",
    },
    Bone {
        a: 1,
        b: 2,
        kind: PartKind::Torso,
        name: "spine_navel-spine_chest",
    },
    Bone {
        a: 2,
        b: 3,
        kind: PartKind::Neck,
        name: "spine_chest-neck",
    },
    Bone {
        a: 2,
        b: 4,
        kind: PartKind::Torso,
        name: "spine_chest-clavicle_left",
    },
    Bone {
        a: 4,
        b: 5,
        kind: PartKind::Torso,
        name: "clavicle_left-shoulder_left",
    },
    Bone {
        a: 5,
        b: 6,
        kind: PartKind::Arm,
        name: "shoulder_left-elbow_left",
    },
    Bone {
        a: 6,
        b: 7,
        kind: PartKind::Arm,
        name: "elbow_left-wrist_left",
    },
    Bone {
        a: 7,
        b: 8,
        kind: PartKind::Hand,
        name: "wrist_left-hand_left",
    },
    Bone {
        a: 8,
        b: 9,
        kind: PartKind::Hand,
        name: "hand_left-handtip_left",
    },
    Bone {
        a: 7,
        b: 10,
        kind: PartKind::Hand,
        name: "wrist_left-thumb_left",
    },
    Bone {
        a: 2,
        b: 11,
        kind: PartKind::Torso,
        name: "spine_chest-clavicle_right",
    },
    Bone {
        a: 11,
        b: 12,
        kind: PartKind::Torso,
        name: "clavicle_right-shoulder_right",
    },
    Bone {
        a: 12,
        b: 13,
        kind: PartKind::Arm,
        name: "shoulder_right-elbow_right",
    },
    Bone {
        a: 13,
        b: 14,
        kind: PartKind::Arm,
        name: "elbow_right-wrist_right",
    },
    Bone {
        a: 14,
        b: 15,
        kind: PartKind::Hand,
        name: "wrist_right-hand_right",
    },
    Bone {
        a: 15,
        b: 16,
        kind: PartKind::Hand,
        name: "hand_right-handtip_right",
    },
    Bone {
        a: 14,
        b: 17,
        kind: PartKind::Hand,
        name: "wrist_right-thumb_right",
    },
    Bone {
        a: 0,
        b: 18,
        kind: PartKind::Torso,
        name: "pelvis-hip_left",
    },
    Bone {
        a: 18,
        b: 19,
        kind: PartKind::Leg,
        name: "hip_left-knee_left",
    },
    Bone {
        a: 19,
        b: 20,
        kind: PartKind::Leg,
        name: "knee_left-ankle_left",
    },
    Bone {
        a: 20,
        b: 21,
        kind: PartKind::Foot,
        name: "ankle_left-foot_left",
    },
    Bone {
        a: 0,
        b: 22,
        kind: PartKind::Torso,
        name: "pelvis-hip_right",
    },
    Bone {
        a: 22,
        b: 23,
        kind: PartKind::Leg,
        name: "hip_right-knee_right",
    },
    Bone {
        a: 23,
        b: 24,
        kind: PartKind::Leg,
        name: "knee_right-ankle_right",
    },
    Bone {
        a: 24,
        b: 25,
        kind: PartKind::Foot,
        name: "ankle_right-foot_right",
    },
    Bone {
        a: 3,
        b: 26,
        kind: PartKind::Neck,
        name: "neck-head",
    },
    Bone {
        a: 26,
        b: 27,
        kind: PartKind::Head,
        name: "head-nose",
    },
    Bone {
        a: 26,
        b: 28,
        kind: PartKind::Head,
        name: "head-eye_left",
    },
    Bone {
        a: 26,
        b: 29,
        kind: PartKind::Head,
        name: "head-ear_left",
    },
    Bone {
        a: 26,
        b: 30,
        kind: PartKind::Head,
        name: "head-eye_right",
    },
    Bone {
        a: 26,
        b: 31,
        kind: PartKind::Head,
        name: "head-ear_right",
    },
];

const KINECT_V2_SPHERES: [Sphere; 3] = [
    Sphere {
        joint: 3,
        kind: PartKind::Head,
        name: "head",
    },
    Sphere {
        joint: 7,
        kind: PartKind::Hand,
        name: "hand_left",
    },
    Sphere {
        joint: 11,
        kind: PartKind::Hand,
        name: "hand_right",
    },
];

const K4ABT_SPHERES: [Sphere; 3] = [
    Sphere {
        joint: 26,
        kind: PartKind::Head,
        name: "head",
    },
    Sphere {
        joint: 8,
        kind: PartKind::Hand,
        name: "hand_left",
    },
    Sphere {
        joint: 15,
        kind: PartKind::Hand,
        name: "hand_right",
    },
];

const fn bone(a: usize, b: usize, kind: PartKind, name: &'static str) -> Bone {
    Bone { a, b, kind, name }
}

const fn sphere(joint: usize, kind: PartKind, name: &'static str) -> Sphere {
    Sphere { joint, kind, name }
}

/// Joint names of `MEDIAPIPE_33`, in wire order (MediaPipe `PoseLandmark`).
pub const MEDIAPIPE_JOINTS: [&str; 33] = [
    "nose",
    "left_eye_inner",
    "left_eye",
    "left_eye_outer",
    "right_eye_inner",
    "right_eye",
    "right_eye_outer",
    "left_ear",
    "right_ear",
    "mouth_left",
    "mouth_right",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_pinky",
    "right_pinky",
    "left_index",
    "right_index",
    "left_thumb",
    "right_thumb",
    "left_hip",
    "right_hip",
    "left_knee",
    "right_knee",
    "left_ankle",
    "right_ankle",
    "left_heel",
    "right_heel",
    "left_foot_index",
    "right_foot_index",
];

/// Joint names of `COCO_17`, in wire order (the COCO keypoint order).
pub const COCO_JOINTS: [&str; 17] = [
    "nose",
    "left_eye",
    "right_eye",
    "left_ear",
    "right_ear",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_hip",
    "right_hip",
    "left_knee",
    "right_knee",
    "left_ankle",
    "right_ankle",
];

/// Names of the generic `points` set: by position, `p0` ... `p63`.
pub const POINT_NAMES: [&str; crate::body::MAX_POINTS] = [
    "p0", "p1", "p2", "p3", "p4", "p5", "p6", "p7", "p8", "p9", "p10", "p11", "p12", "p13", "p14",
    "p15", "p16", "p17", "p18", "p19", "p20", "p21", "p22", "p23", "p24", "p25", "p26", "p27",
    "p28", "p29", "p30", "p31", "p32", "p33", "p34", "p35", "p36", "p37", "p38", "p39", "p40",
    "p41", "p42", "p43", "p44", "p45", "p46", "p47", "p48", "p49", "p50", "p51", "p52", "p53",
    "p54", "p55", "p56", "p57", "p58", "p59", "p60", "p61", "p62", "p63",
];

// MediaPipe and COCO have no spine: the torso is the shoulder-hip quadrilateral, its four
// edges and both diagonals, so that with the torso radius the capsules cover its inside
// (shoulders ~0.38 m apart, hips ~0.2 m: the centre is within ~0.15 m of a diagonal). The
// neck runs from each shoulder to the ear above it; the head is the ear-to-ear capsule plus a
// sphere at the nose.
const MEDIAPIPE_BONES: [Bone; 31] = {
    use PartKind::{Arm, Foot, Hand, Head, Leg, Neck, Torso};
    [
        bone(11, 12, Torso, "left_shoulder-right_shoulder"),
        bone(23, 24, Torso, "left_hip-right_hip"),
        bone(11, 23, Torso, "left_shoulder-left_hip"),
        bone(12, 24, Torso, "right_shoulder-right_hip"),
        bone(11, 24, Torso, "left_shoulder-right_hip"),
        bone(12, 23, Torso, "right_shoulder-left_hip"),
        bone(11, 7, Neck, "left_shoulder-left_ear"),
        bone(12, 8, Neck, "right_shoulder-right_ear"),
        bone(7, 8, Head, "left_ear-right_ear"),
        bone(11, 13, Arm, "left_shoulder-left_elbow"),
        bone(13, 15, Arm, "left_elbow-left_wrist"),
        bone(12, 14, Arm, "right_shoulder-right_elbow"),
        bone(14, 16, Arm, "right_elbow-right_wrist"),
        bone(15, 17, Hand, "left_wrist-left_pinky"),
        bone(15, 19, Hand, "left_wrist-left_index"),
        bone(15, 21, Hand, "left_wrist-left_thumb"),
        bone(17, 19, Hand, "left_pinky-left_index"),
        bone(16, 18, Hand, "right_wrist-right_pinky"),
        bone(16, 20, Hand, "right_wrist-right_index"),
        bone(16, 22, Hand, "right_wrist-right_thumb"),
        bone(18, 20, Hand, "right_pinky-right_index"),
        bone(23, 25, Leg, "left_hip-left_knee"),
        bone(25, 27, Leg, "left_knee-left_ankle"),
        bone(24, 26, Leg, "right_hip-right_knee"),
        bone(26, 28, Leg, "right_knee-right_ankle"),
        bone(27, 29, Foot, "left_ankle-left_heel"),
        bone(29, 31, Foot, "left_heel-left_foot_index"),
        bone(27, 31, Foot, "left_ankle-left_foot_index"),
        bone(28, 30, Foot, "right_ankle-right_heel"),
        bone(30, 32, Foot, "right_heel-right_foot_index"),
        bone(28, 32, Foot, "right_ankle-right_foot_index"),
    ]
};

const MEDIAPIPE_SPHERES: [Sphere; 3] = [
    sphere(0, PartKind::Head, "head"),
    sphere(19, PartKind::Hand, "hand_left"),
    sphere(20, PartKind::Hand, "hand_right"),
];

// COCO: the same torso and head construction; no hand or foot points, so the hand sphere sits
// on the wrist and the shin runs to the ankle.
const COCO_BONES: [Bone; 17] = {
    use PartKind::{Arm, Head, Leg, Neck, Torso};
    [
        bone(5, 6, Torso, "left_shoulder-right_shoulder"),
        bone(11, 12, Torso, "left_hip-right_hip"),
        bone(5, 11, Torso, "left_shoulder-left_hip"),
        bone(6, 12, Torso, "right_shoulder-right_hip"),
        bone(5, 12, Torso, "left_shoulder-right_hip"),
        bone(6, 11, Torso, "right_shoulder-left_hip"),
        bone(5, 3, Neck, "left_shoulder-left_ear"),
        bone(6, 4, Neck, "right_shoulder-right_ear"),
        bone(3, 4, Head, "left_ear-right_ear"),
        bone(5, 7, Arm, "left_shoulder-left_elbow"),
        bone(7, 9, Arm, "left_elbow-left_wrist"),
        bone(6, 8, Arm, "right_shoulder-right_elbow"),
        bone(8, 10, Arm, "right_elbow-right_wrist"),
        bone(11, 13, Leg, "left_hip-left_knee"),
        bone(13, 15, Leg, "left_knee-left_ankle"),
        bone(12, 14, Leg, "right_hip-right_knee"),
        bone(14, 16, Leg, "right_knee-right_ankle"),
    ]
};

const COCO_SPHERES: [Sphere; 3] = [
    sphere(0, PartKind::Head, "head"),
    sphere(9, PartKind::Hand, "hand_left"),
    sphere(10, PartKind::Hand, "hand_right"),
];

const POINT_SPHERES: [Sphere; crate::body::MAX_POINTS] = {
    let mut out = [sphere(0, PartKind::Point, "p0"); crate::body::MAX_POINTS];
    let mut i = 0;
    while i < out.len() {
        out[i] = sphere(i, PartKind::Point, POINT_NAMES[i]);
        i += 1;
    }
    out
};

/// The joint names of a joint set, in wire order.
pub fn joint_names(set: JointSet) -> &'static [&'static str] {
    match set {
        JointSet::KinectV2_25 => &KINECT_V2_JOINTS,
        JointSet::K4abt32 => &K4ABT_JOINTS,
        JointSet::Mediapipe33 => &MEDIAPIPE_JOINTS,
        JointSet::Coco17 => &COCO_JOINTS,
        JointSet::Points => &POINT_NAMES,
    }
}

fn tables(set: JointSet) -> (&'static [Bone], &'static [Sphere]) {
    match set {
        JointSet::KinectV2_25 => (&KINECT_V2_BONES, &KINECT_V2_SPHERES),
        JointSet::K4abt32 => (&K4ABT_BONES, &K4ABT_SPHERES),
        JointSet::Mediapipe33 => (&MEDIAPIPE_BONES, &MEDIAPIPE_SPHERES),
        JointSet::Coco17 => (&COCO_BONES, &COCO_SPHERES),
        JointSet::Points => (&[], &POINT_SPHERES),
    }
}

/// The bones of a joint set as `(joint a, joint b, name)`, e.g. `(5, 6, "elbow_left-wrist_left")`.
pub fn bones(set: JointSet) -> impl Iterator<Item = (usize, usize, &'static str)> {
    tables(set).0.iter().map(|b| (b.a, b.b, b.name))
}

/// Validated human body model: radius per region and the low-confidence rule.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HumanModel {
    /// Torso capsule radius (m).
    pub torso_radius_m: f64,
    /// Neck capsule radius (m).
    pub neck_radius_m: f64,
    /// Head sphere and face capsule radius (m).
    pub head_radius_m: f64,
    /// Upper arm and forearm radius (m).
    pub arm_radius_m: f64,
    /// Hand sphere and hand bone radius (m).
    pub hand_radius_m: f64,
    /// Thigh and shin radius (m).
    pub leg_radius_m: f64,
    /// Foot radius (m).
    pub foot_radius_m: f64,
    /// A joint whose confidence is at or below this is low-confidence (in `[0, 1]`; 0.5 makes
    /// Kinect "inferred" and k4abt LOW joints low-confidence).
    pub low_confidence_below: f64,
    /// Extra radius (m) for every part that rests on a low-confidence joint.
    pub low_confidence_margin_m: f64,
    /// Sphere radius (m) of each point of the generic `points` set; required when a camera
    /// uses that set (checked with the cameras), unused otherwise.
    pub point_radius_m: Option<f64>,
}

/// `[geometry.human]` as written in TOML.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HumanModelRaw {
    /// See [`HumanModel`].
    pub torso_radius_m: Option<f64>,
    /// See [`HumanModel`].
    pub neck_radius_m: Option<f64>,
    /// See [`HumanModel`].
    pub head_radius_m: Option<f64>,
    /// See [`HumanModel`].
    pub arm_radius_m: Option<f64>,
    /// See [`HumanModel`].
    pub hand_radius_m: Option<f64>,
    /// See [`HumanModel`].
    pub leg_radius_m: Option<f64>,
    /// See [`HumanModel`].
    pub foot_radius_m: Option<f64>,
    /// See [`HumanModel`].
    pub low_confidence_below: Option<f64>,
    /// See [`HumanModel`].
    pub low_confidence_margin_m: Option<f64>,
    /// See [`HumanModel`].
    pub point_radius_m: Option<f64>,
}

impl HumanModel {
    /// Validate `[geometry.human]` (`path` is its key path, e.g. `geometry.human`), pushing
    /// every problem. Nothing has a default.
    pub fn validate(
        raw: &HumanModelRaw,
        path: &str,
        problems: &mut Vec<ConfigProblem>,
    ) -> Option<HumanModel> {
        let p = problems;
        let torso = positive_length(raw.torso_radius_m, path, "torso_radius_m", p);
        let neck = positive_length(raw.neck_radius_m, path, "neck_radius_m", p);
        let head = positive_length(raw.head_radius_m, path, "head_radius_m", p);
        let arm = positive_length(raw.arm_radius_m, path, "arm_radius_m", p);
        let hand = positive_length(raw.hand_radius_m, path, "hand_radius_m", p);
        let leg = positive_length(raw.leg_radius_m, path, "leg_radius_m", p);
        let foot = positive_length(raw.foot_radius_m, path, "foot_radius_m", p);
        let margin = length(
            raw.low_confidence_margin_m,
            path,
            "low_confidence_margin_m",
            p,
        );
        let point = match raw.point_radius_m {
            None => Some(None),
            Some(_) => positive_length(raw.point_radius_m, path, "point_radius_m", p).map(Some),
        };
        let below = required(raw.low_confidence_below, path, "low_confidence_below", p);
        let below = match below {
            Some(v) if (0.0..=1.0).contains(&v) => Some(v),
            Some(v) => {
                p.push(ConfigProblem {
                    key_path: format!("{path}.low_confidence_below"),
                    message: format!("must be a confidence in [0, 1], got {v}"),
                });
                None
            }
            None => None,
        };
        Some(HumanModel {
            torso_radius_m: torso?,
            neck_radius_m: neck?,
            head_radius_m: head?,
            arm_radius_m: arm?,
            hand_radius_m: hand?,
            leg_radius_m: leg?,
            foot_radius_m: foot?,
            low_confidence_below: below?,
            low_confidence_margin_m: margin?,
            point_radius_m: point?,
        })
    }

    /// The documented example (`docs/kinematics.md`): adult body with work clothes. For tests,
    /// benches and the example config; the daemon never falls back to it.
    pub fn example() -> HumanModel {
        HumanModel {
            torso_radius_m: 0.15,
            neck_radius_m: 0.07,
            head_radius_m: 0.12,
            arm_radius_m: 0.06,
            hand_radius_m: 0.10,
            leg_radius_m: 0.09,
            foot_radius_m: 0.07,
            low_confidence_below: 0.5,
            low_confidence_margin_m: 0.05,
            point_radius_m: None,
        }
    }

    /// The radius of a body region (m).
    pub fn radius(&self, kind: PartKind) -> f64 {
        match kind {
            PartKind::Torso => self.torso_radius_m,
            PartKind::Neck => self.neck_radius_m,
            PartKind::Head => self.head_radius_m,
            PartKind::Arm => self.arm_radius_m,
            PartKind::Hand => self.hand_radius_m,
            PartKind::Leg => self.leg_radius_m,
            PartKind::Foot => self.foot_radius_m,
            // Validation requires the key for a `points` camera; without it (a model built by
            // hand) the largest region radius is the cautious stand-in.
            PartKind::Point => self.point_radius_m.unwrap_or(self.torso_radius_m),
        }
    }
}

/// One capsule of a body (a sphere when `a == b`), world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodyPart {
    /// Bone (`"elbow_left-wrist_left"`) or joint sphere (`"head"`) name.
    pub name: &'static str,
    /// Body region.
    pub kind: PartKind,
    /// Segment start (m).
    pub a: [f64; 3],
    /// Segment end (m).
    pub b: [f64; 3],
    /// Radius including any low-confidence margin (m).
    pub radius: f64,
    /// True when a joint it rests on has low confidence.
    pub low_confidence: bool,
}

/// A body's capsules.
#[derive(Debug, Clone, PartialEq)]
pub struct BodyCapsules {
    /// Tracker body id.
    pub body_id: u64,
    /// Parts in table order (bones, then spheres).
    pub parts: Vec<BodyPart>,
    /// Joints the set expects that were `None`, absent or not finite.
    pub missing_joints: usize,
    /// Joints present with confidence below the model's threshold.
    pub low_confidence_joints: usize,
}

/// A present, finite joint: `(position, low confidence)`.
fn joint(body: &Body, i: usize, model: &HumanModel) -> Option<([f64; 3], bool)> {
    let j = body.joints.get(i).copied().flatten()?;
    if !j.position.iter().all(|v| v.is_finite()) {
        return None;
    }
    // At or below the threshold is low: Kinect "inferred" and k4abt LOW joints sit exactly at
    // 0.5 and are guesses, so they get the margin. NaN confidence is not "high": `!(c > t)`
    // flags it.
    let low = !matches!(
        j.confidence.partial_cmp(&model.low_confidence_below),
        Some(std::cmp::Ordering::Greater)
    );
    Some((j.position, low))
}

/// Joints [`body_capsules`] looks up once each: the largest joint set (`points`).
const JOINT_TABLE: usize = crate::body::MAX_POINTS;

/// The capsules of one body: bones whose two joints are present, head and hand spheres whose
/// joint is present.
pub fn body_capsules(model: &HumanModel, set: JointSet, body: &Body) -> BodyCapsules {
    let (bone_table, sphere_table) = tables(set);
    // A `points` body carries as many points as it has (validated 1..=64), not the table's 64.
    let (expected, sphere_table) = if set == JointSet::Points {
        let n = body.joints.len().min(sphere_table.len());
        (n, &sphere_table[..n])
    } else {
        (joint_names(set).len(), sphere_table)
    };
    // Every joint looked up once (the bones share them): the same `joint` values, from a
    // table on the stack; an index beyond it (none of the sets has one) asks `joint` itself.
    let mut table = [None; JOINT_TABLE];
    let n_table = body.joints.len().min(JOINT_TABLE);
    for (i, slot) in table.iter_mut().enumerate().take(n_table) {
        *slot = joint(body, i, model);
    }
    let joint = |i: usize| match table.get(i) {
        Some(j) if i < n_table => *j,
        _ => joint(body, i, model),
    };
    let mut missing_joints = 0;
    let mut low_confidence_joints = 0;
    for i in 0..expected {
        match joint(i) {
            None => missing_joints += 1,
            Some((_, true)) => low_confidence_joints += 1,
            Some((_, false)) => {}
        }
    }
    let margin = |low: bool| {
        if low {
            model.low_confidence_margin_m
        } else {
            0.0
        }
    };
    let mut parts = Vec::with_capacity(bone_table.len() + sphere_table.len());
    for bone in bone_table {
        let (Some((a, la)), Some((b, lb))) = (joint(bone.a), joint(bone.b)) else {
            continue;
        };
        let low = la || lb;
        parts.push(BodyPart {
            name: bone.name,
            kind: bone.kind,
            a,
            b,
            radius: model.radius(bone.kind) + margin(low),
            low_confidence: low,
        });
    }
    for sphere in sphere_table {
        let Some((c, low)) = joint(sphere.joint) else {
            continue;
        };
        parts.push(BodyPart {
            name: sphere.name,
            kind: sphere.kind,
            a: c,
            b: c,
            radius: model.radius(sphere.kind) + margin(low),
            low_confidence: low,
        });
    }
    BodyCapsules {
        body_id: body.id,
        parts,
        missing_joints,
        low_confidence_joints,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::body::Joint;

    fn body(n: usize, conf: f64) -> Body {
        Body {
            id: 1,
            joints: (0..n)
                .map(|i| {
                    Some(Joint {
                        position: [i as f64 * 0.1, 0.0, 1.0],
                        confidence: conf,
                    })
                })
                .collect(),
        }
    }

    #[test]
    fn every_bone_and_sphere_names_valid_joints() {
        for set in crate::perception::joints::JOINT_SETS {
            let n = joint_names(set).len();
            let (bones, spheres) = tables(set);
            for b in bones {
                assert!(b.a < n && b.b < n && b.a != b.b, "{set:?} {}", b.name);
                assert_eq!(
                    b.name,
                    format!("{}-{}", joint_names(set)[b.a], joint_names(set)[b.b]),
                    "{set:?}"
                );
            }
            for s in spheres {
                assert!(s.joint < n, "{set:?} {}", s.name);
            }
        }
    }

    #[test]
    fn mediapipe_and_coco_bodies_have_torso_head_and_hands() {
        let model = HumanModel::example();
        for (set, n_bones) in [(JointSet::Mediapipe33, 31), (JointSet::Coco17, 17)] {
            let caps = body_capsules(&model, set, &body(set.joint_count(), 1.0));
            assert_eq!(caps.parts.len(), n_bones + 3, "{set:?}");
            assert_eq!(caps.missing_joints, 0);
            for kind in [
                PartKind::Torso,
                PartKind::Neck,
                PartKind::Head,
                PartKind::Arm,
            ] {
                assert!(
                    caps.parts.iter().any(|p| p.kind == kind),
                    "{set:?} {kind:?}"
                );
            }
            let hands = caps.parts.iter().filter(|p| p.kind == PartKind::Hand);
            assert!(hands.clone().all(|p| p.radius == model.hand_radius_m));
            assert!(hands.count() >= 2);
        }
    }

    #[test]
    fn points_are_spheres_of_the_point_radius_only() {
        let model = HumanModel {
            point_radius_m: Some(0.20),
            ..HumanModel::example()
        };
        let caps = body_capsules(&model, JointSet::Points, &body(3, 1.0));
        assert_eq!(caps.parts.len(), 3);
        assert_eq!(caps.missing_joints, 0);
        for (i, p) in caps.parts.iter().enumerate() {
            assert_eq!(p.kind, PartKind::Point);
            assert_eq!(p.a, p.b);
            assert_eq!(p.radius, 0.20);
            assert_eq!(p.name, POINT_NAMES[i]);
        }
        // Low confidence inflates a point like any other part.
        let low = body_capsules(&model, JointSet::Points, &body(2, 0.2));
        assert!(
            low.parts
                .iter()
                .all(|p| p.low_confidence && p.radius == 0.25)
        );
        // A missing point is counted, not drawn.
        let mut b = body(4, 1.0);
        b.joints[1] = None;
        let caps = body_capsules(&model, JointSet::Points, &b);
        assert_eq!((caps.parts.len(), caps.missing_joints), (3, 1));
        // Without the key (a model built by hand), the torso radius stands in.
        let bare = HumanModel {
            point_radius_m: None,
            ..model
        };
        assert_eq!(bare.radius(PartKind::Point), bare.torso_radius_m);
    }
}
