//! The human as capsules: a capsule per bone between connected skeleton joints (Kinect v2 25
//! and Azure Kinect k4abt 32 hierarchies), spheres at the head and hands, radii per body region
//! from the validated `[geometry.human]` config section.
//!
//! Low-confidence joints (occluded or inferred, confidence at or below the threshold) are still
//! a person: their parts are kept, inflated by a configured margin and flagged. A joint the tracker did not report (`None`), or
//! one with non-finite coordinates, has no parts; the count is in
//! [`BodyCapsules::missing_joints`] and the safety core decides what missing data means.

use serde::Deserialize;

use super::robot::{length, positive_length, required};
use crate::config_problem::ConfigProblem;
use crate::core::{Body, JointSet};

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
}

struct Bone {
    a: usize,
    b: usize,
    kind: PartKind,
    name: &'static str,
}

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

/// The joint names of a joint set, in wire order.
pub fn joint_names(set: JointSet) -> &'static [&'static str] {
    match set {
        JointSet::KinectV2_25 => &KINECT_V2_JOINTS,
        JointSet::K4abt32 => &K4ABT_JOINTS,
    }
}

fn tables(set: JointSet) -> (&'static [Bone], &'static [Sphere]) {
    match set {
        JointSet::KinectV2_25 => (&KINECT_V2_BONES, &KINECT_V2_SPHERES),
        JointSet::K4abt32 => (&K4ABT_BONES, &K4ABT_SPHERES),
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

/// The capsules of one body: bones whose two joints are present, head and hand spheres whose
/// joint is present.
pub fn body_capsules(model: &HumanModel, set: JointSet, body: &Body) -> BodyCapsules {
    let (bone_table, sphere_table) = tables(set);
    let expected = joint_names(set).len();
    let mut missing_joints = 0;
    let mut low_confidence_joints = 0;
    for i in 0..expected {
        match joint(body, i, model) {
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
        let (Some((a, la)), Some((b, lb))) =
            (joint(body, bone.a, model), joint(body, bone.b, model))
        else {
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
        let Some((c, low)) = joint(body, sphere.joint, model) else {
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
