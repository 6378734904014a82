//! Inputs to the safety core. Every input arrives with a monotonic `Time` from the shell.
//!
//! These are the shared contract between the I/O tasks (sensors, robot link, reload, HTTP) and
//! the core; positions are in the world frame, SI units (metres, radians, seconds).

use serde::{Deserialize, Serialize};

pub use crate::body::{Body, Joint, JointSet, MAX_POINTS};

use super::config::CoreConfig;
use super::time::Time;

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
    /// Free-space evidence of the same frame, for a camera whose config lets its depth drop
    /// ghosts (`[cameras.depth] clears_ghosts`): per coarse cell the nearest return of every
    /// pixel, background and robot included (`perception::range_image`). Absent otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub free_space: Option<Box<crate::perception::range_image::RangeImage>>,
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
    /// The reset button's level (`[robot.reset_input]`, a bit of `actual_digital_input_bits`):
    /// `Some(true)` while pressed; `None` when no button is configured.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reset_input: Option<bool>,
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
            reset_input: None,
        }
    }
}

/// What the robot link found when it checked cellguard's commands and the robot's identity
/// against what the robot reports (`docs/robot-link.md` "What cellguard verifies"). The link
/// only observes; the core decides (each finding is a fault cause while it is reported).
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RobotFinding {
    /// `target_speed_fraction` does not follow the written slider.
    SliderNotEffective {
        /// Written fraction (as text: causes compare exactly).
        commanded: String,
        /// Reported fraction.
        reported: String,
    },
    /// A dashboard command was refused.
    CommandRefused {
        /// The command.
        command: String,
        /// The controller's exact reply.
        reply: String,
    },
    /// The robot is in local control while a stop channel needs remote control.
    NotInRemoteControl,
    /// cellguard's own task program ended while motion was allowed, away from its waypoint
    /// (the robot's RTDE watchdog, the pendant's stop, a runtime error): the robot stands still
    /// while the state says it may move, and restarting it is a start.
    ProgramEnded {
        /// The program's name.
        program: String,
    },
    /// A program cellguard sent was not seen running by its deadline (RTDE `runtime_state`
    /// or the script socket's robot state), or the controller reported a runtime exception.
    ProgramNotRunning {
        /// The program's name.
        program: String,
        /// What was (not) seen.
        reason: String,
    },
    /// While the core holds a stop and the stop had taken effect (the arm seen still with no
    /// program playing), the robot moves or a program plays that is not cellguard's own stop
    /// program: a pendant `play`, a second client's program, hand guiding. The link's ladder
    /// stops it at once; the core faults with `stop_not_effective` all the same (issue 10).
    ForeignMotion {
        /// The program's name where the protocol gives it; RTDE gives none, so this says so.
        program: String,
        /// What was seen (`runtime_state PLAYING`, `joint motion`).
        seen: String,
    },
    /// Model, controller generation or TCP differ from the config.
    Mismatch {
        /// `model`, `controller` or `tcp`.
        what: String,
        /// The config's value.
        config: String,
        /// The robot's value.
        robot: String,
    },
}

impl RobotFinding {
    /// The fault cause this finding puts the core in.
    pub fn cause(&self) -> super::state::Cause {
        use super::state::Cause;
        match self.clone() {
            RobotFinding::SliderNotEffective {
                commanded,
                reported,
            } => Cause::SliderNotEffective {
                commanded,
                reported,
            },
            RobotFinding::CommandRefused { command, reply } => {
                Cause::CommandRefused { command, reply }
            }
            RobotFinding::NotInRemoteControl => Cause::RobotNotInRemoteControl,
            RobotFinding::ProgramEnded { program } => Cause::RobotProgramEnded { program },
            RobotFinding::ProgramNotRunning { program, reason } => {
                Cause::ProgramNotEffective { program, reason }
            }
            RobotFinding::ForeignMotion { .. } => Cause::StopNotEffective,
            RobotFinding::Mismatch {
                what,
                config,
                robot,
            } => Cause::RobotMismatch {
                what,
                config,
                robot,
            },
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
    /// Everything the robot link currently finds wrong (empty: nothing). Replaces the
    /// previous set; a link loss clears it (the next session checks again).
    RobotFindings(Vec<RobotFinding>),
    /// A validated new configuration; the core decides when it takes effect. Not serialized:
    /// recordings store the config text, not this value.
    #[serde(skip)]
    ConfigChanged(Box<CoreConfig>),
    /// The operator acknowledged a latched stop (`POST /api/reset`). The reset button is no
    /// input of its own: its level rides on every `RobotStatus` and the core times the press.
    OperatorReset,
    /// The shell asks for a safe stop and the end of operation.
    ShutdownRequested,
}
