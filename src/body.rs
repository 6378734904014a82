//! People as the trackers report them: [`Body`], [`Joint`] and the [`JointSet`] their joints
//! follow. A leaf (it imports nothing from the crate), so geometry (capsules), perception
//! (wire frames to bodies) and the core (observations) share one vocabulary without importing
//! each other; `core::input` re-exports it as part of the core's contract.

use serde::{Deserialize, Serialize};

/// Most points a body of the generic `points` set may carry.
pub const MAX_POINTS: usize = 64;

/// The skeleton joint order a body's `joints` follow.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum JointSet {
    /// Kinect v2, 25 joints (thesis §2.6: SpineBase = 0 ... ThumbRight = 24).
    KinectV2_25,
    /// Azure Kinect body tracking, 32 joints.
    K4abt32,
    /// MediaPipe Pose, 33 landmarks (`PoseLandmark` order: nose = 0 ... right_foot_index = 32).
    #[serde(rename = "mediapipe_33")]
    Mediapipe33,
    /// COCO keypoints, 17 (nose = 0 ... right_ankle = 16), as YOLO-pose, RTMPose and
    /// OpenPose-COCO trackers report them.
    #[serde(rename = "coco_17")]
    Coco17,
    /// Named points with a radius and no bones (a PoseArray, a ZED object): 1 to
    /// [`MAX_POINTS`] per body. No head or hands, so no pose stop.
    Points,
}

impl JointSet {
    /// The spec name (`kinect_v2_25`, `k4abt_32`, `mediapipe_33`, `coco_17`, `points`).
    pub fn as_str(self) -> &'static str {
        match self {
            JointSet::KinectV2_25 => "kinect_v2_25",
            JointSet::K4abt32 => "k4abt_32",
            JointSet::Mediapipe33 => "mediapipe_33",
            JointSet::Coco17 => "coco_17",
            JointSet::Points => "points",
        }
    }

    /// Number of joints a body of this set carries; for `points` the most it may carry.
    pub fn joint_count(self) -> usize {
        match self {
            JointSet::KinectV2_25 => 25,
            JointSet::K4abt32 => 32,
            JointSet::Mediapipe33 => 33,
            JointSet::Coco17 => 17,
            JointSet::Points => MAX_POINTS,
        }
    }

    /// Whether a body with `n` joints fits the set (exactly the count; 1..=64 for `points`).
    pub fn accepts_joint_count(self, n: usize) -> bool {
        match self {
            JointSet::Points => (1..=MAX_POINTS).contains(&n),
            fixed => n == fixed.joint_count(),
        }
    }

    /// Index of the head joint for the pose rule (Kinect v2 `Head` = 3, k4abt `HEAD` = 26,
    /// MediaPipe and COCO: the nose = 0, the only landmark at the head's centre height);
    /// `None` for `points`, which has no pose stop.
    pub fn head(self) -> Option<usize> {
        match self {
            JointSet::KinectV2_25 => Some(3),
            JointSet::K4abt32 => Some(26),
            JointSet::Mediapipe33 | JointSet::Coco17 => Some(0),
            JointSet::Points => None,
        }
    }

    /// Indices of the joints that count as "a hand" for the pose stop: wrist, hand and hand tip
    /// of both sides (Kinect v2: 6, 7, 21 left; 10, 11, 23 right; k4abt: 7, 8, 9 left; 14, 15,
    /// 16 right; MediaPipe: wrist, pinky, index, thumb; COCO: the wrists); none for `points`.
    pub fn hand_joints(self) -> &'static [usize] {
        match self {
            JointSet::KinectV2_25 => &[6, 7, 21, 10, 11, 23],
            JointSet::K4abt32 => &[7, 8, 9, 14, 15, 16],
            JointSet::Mediapipe33 => &[15, 17, 19, 21, 16, 18, 20, 22],
            JointSet::Coco17 => &[9, 10],
            JointSet::Points => &[],
        }
    }

    /// Whether the pose stop can be evaluated on this set (it has a head and hands).
    pub fn has_pose_landmarks(self) -> bool {
        self.head().is_some() && !self.hand_joints().is_empty()
    }
}

/// One tracked joint: world-frame position in metres and tracking confidence in [0, 1].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Joint {
    /// Position in the world frame, metres.
    pub position: [f64; 3],
    /// Confidence in [0, 1]; low confidence means occluded or inferred, not absent.
    pub confidence: f64,
}

/// One tracked person.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Body {
    /// Tracker body id, stable while the person is tracked.
    pub id: u64,
    /// Joints in `JointSet` order; `None` for a joint the tracker did not report.
    pub joints: Vec<Option<Joint>>,
}
