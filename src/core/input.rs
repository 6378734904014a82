//! Inputs to the safety core. Every input arrives with a monotonic `Time` from the shell.
//!
//! These are the shared contract between the I/O tasks (sensors, robot link, reload, HTTP) and
//! the core; positions are in the world frame, SI units (metres, radians, seconds).

use serde::{Deserialize, Serialize};

use super::config::CoreConfig;
use super::time::Time;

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

/// One camera frame after ingestion: bodies already in the world frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraObservation {
    /// Configured camera id.
    pub camera_id: String,
    /// Sequence epoch: the shell starts a new one for every sender connection, so a restarted
    /// sender's `seq` is judged afresh. Older epochs are out of order. (0 in recordings made
    /// before epochs existed.)
    #[serde(default)]
    pub epoch: u64,
    /// Sequence number from the camera (increasing within an epoch).
    pub seq: u64,
    /// Capture time mapped onto the shell's monotonic time line.
    pub t_capture: Time,
    /// The joint order of every body.
    pub joint_set: JointSet,
    /// Tracked people; empty means "seen, nobody there".
    pub bodies: Vec<Body>,
}

/// One depth camera frame after ingestion: points in the world frame, metres, already cropped
/// to the cell volume and with the static background removed. The core applies
/// `perception::pointcloud::self_filter_and_separation` with its latest robot state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PointCloudObservation {
    /// Configured camera id.
    pub camera_id: String,
    /// Sequence epoch: the shell starts a new one for every sender connection, so a restarted
    /// sender's `seq` is judged afresh. Older epochs are out of order. (0 in recordings made
    /// before epochs existed.)
    #[serde(default)]
    pub epoch: u64,
    /// Sequence number from the camera (increasing within an epoch).
    pub seq: u64,
    /// Capture time mapped onto the shell's monotonic time line.
    pub t_capture: Time,
    /// World-frame points, metres; empty means "seen, nothing dynamic in the cell".
    pub points: Vec<[f32; 3]>,
}

/// The robot state the link delivers (latest wins), as read from RTDE.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotStatus {
    /// `actual_q`, radians.
    pub q: [f64; 6],
    /// `actual_qd`, rad/s.
    pub qd: [f64; 6],
    /// `actual_TCP_pose`: x, y, z (m), rotation vector (rad).
    pub tcp_pose: [f64; 6],
    /// `speed_scaling`: the controller's actual scaling, 0..1.
    pub speed_scaling: f64,
    /// `target_speed_fraction`: the speed slider, 0..1.
    pub target_speed_fraction: f64,
    /// `robot_mode` (UR enum, e.g. 7 = RUNNING).
    pub robot_mode: i32,
    /// `safety_mode` (UR enum, e.g. 1 = NORMAL, 3 = PROTECTIVE_STOP).
    pub safety_mode: i32,
    /// `runtime_state` (UR enum, e.g. 2 = PLAYING).
    pub runtime_state: u32,
    /// Controller `timestamp`, seconds since controller start.
    pub controller_time_s: f64,
}

impl RobotStatus {
    /// A robot at rest at `q`, powered and running a program at full slider (RUNNING, NORMAL,
    /// PLAYING): the robot side of synthetic recordings (scenario and tracker-export replays),
    /// where only the people move.
    pub fn at_rest(q: [f64; 6], tcp_pose: [f64; 6], controller_time_s: f64) -> RobotStatus {
        RobotStatus {
            q,
            qd: [0.0; 6],
            tcp_pose,
            speed_scaling: 1.0,
            target_speed_fraction: 1.0,
            robot_mode: 7,
            safety_mode: 1,
            runtime_state: 2,
            controller_time_s,
        }
    }
}

/// An input to the core.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Input {
    /// A camera frame.
    Camera(CameraObservation),
    /// A depth camera's point set.
    PointCloud(PointCloudObservation),
    /// A robot state sample (also proves that the link is up).
    RobotStatus(RobotStatus),
    /// The robot link is (re)connected. Informational: motion needs a fresh `RobotStatus`.
    RobotLinkUp,
    /// The robot link went down.
    RobotLinkDown,
    /// A validated new configuration; the core decides when it takes effect. Not serialized:
    /// recordings store the config text, not this value.
    #[serde(skip)]
    ConfigChanged(Box<CoreConfig>),
    /// The operator acknowledged a latched stop (`POST /api/reset`).
    OperatorReset,
    /// The shell asks for a safe stop and the end of operation.
    ShutdownRequested,
}
