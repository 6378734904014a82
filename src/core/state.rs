//! The safety states (product spec §6), the causes that put the core in them, and alarms.

use std::fmt;

use serde::{Deserialize, Serialize};

use super::time::Time;

/// Why the core is not moving the robot at the speed its law would allow.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Cause {
    /// Zones law: someone is at or inside the stop distance.
    SeparationBelowStopDistance,
    /// ISO law: even the lowest speed would not keep the protective separation distance.
    SeparationBelowProtectiveDistance,
    /// A tracked person holds a hand above their own head.
    HandAboveHead {
        /// Camera that saw it.
        camera_id: String,
        /// Tracker body id.
        body_id: u64,
    },
    /// The optional thesis rule: a hand above an absolute height.
    HandAboveAbsoluteHeight {
        /// Camera that saw it.
        camera_id: String,
        /// Tracker body id.
        body_id: u64,
    },
    /// A required camera sent nothing for its timeout.
    CameraStale {
        /// The camera.
        camera_id: String,
    },
    /// No camera at all is fresh (nothing is watching the cell).
    NoFreshCamera,
    /// Robot state is older than the robot state timeout.
    RobotStateStale,
    /// The robot link reported down.
    RobotLinkDown,
    /// A camera sent data that cannot be real.
    ImplausibleCamera {
        /// The camera.
        camera_id: String,
        /// What was wrong.
        reason: Implausible,
    },
    /// The robot reported a state that cannot be real.
    ImplausibleRobot {
        /// What was wrong.
        reason: Implausible,
    },
    /// The robot moved outside the envelope of the stop the core holds (a stop that did not
    /// take effect, motion starting again, or a program someone else started).
    StopNotEffective,
    /// The robot's `target_speed_fraction` did not follow the slider cellguard wrote (within
    /// three RTDE periods of the controller applying it): another RTDE client, a fieldbus or
    /// the pendant overrides it.
    SliderNotEffective {
        /// The fraction cellguard wrote.
        commanded: String,
        /// The fraction the robot reported.
        reported: String,
    },
    /// The controller refused a dashboard command cellguard sent.
    CommandRefused {
        /// The command line (`pause`, `stop`, `play`).
        command: String,
        /// The controller's exact reply.
        reply: String,
    },
    /// A configured stop channel needs remote control (e-Series) and the robot is in local
    /// mode: the dashboard and the script ports refuse cellguard's commands.
    RobotNotInRemoteControl,
    /// cellguard's task program ended without the core asking (the robot's RTDE watchdog, the
    /// pendant, a runtime error). Sending it again is a start, so it goes through the restart
    /// policy like any robot fault instead of the link restarting it by itself.
    RobotProgramEnded {
        /// The program's name.
        program: String,
    },
    /// A program cellguard sent was not seen running by its deadline, or the controller
    /// reported a runtime exception for it: the command did not take effect.
    ProgramNotEffective {
        /// The program's name.
        program: String,
        /// What was (not) seen.
        reason: String,
    },
    /// The robot is not the one the config describes (model, controller generation, TCP).
    RobotMismatch {
        /// What differs (`model`, `controller`, `tcp`).
        what: String,
        /// The config's value.
        config: String,
        /// The robot's value.
        robot: String,
    },
    /// The shell asked for shutdown; the core is finished.
    Shutdown,
    /// The latch state file of this host was missing, unreadable or corrupt at start: what
    /// was latched before is unknown, so an operator must reset.
    LatchStateLost,
    /// The reset button (`[robot.reset_input]`) has been held longer than a press may last:
    /// stuck, or wired wrong. Not a reset; a fault until it is released.
    ResetInputStuck,
}

/// Why a piece of data was judged implausible.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Implausible {
    /// NaN or infinity, or a confidence outside [0, 1].
    NonFinite,
    /// A coordinate beyond any cell (|x| > 100 m).
    OutOfRange,
    /// A body with a joint count that does not match its joint set.
    WrongJointCount,
    /// A person moved faster than the configured bound between two frames.
    Teleport,
    /// Capture time ahead of the receive time by more than the camera timeout.
    FutureTimestamp,
    /// A joint angle outside the model's position limits.
    JointOutOfLimits,
    /// A joint speed beyond the model's speed limit.
    JointOverspeed,
    /// Speed scaling or slider outside [0, 1].
    ScalingOutOfRange,
}

impl Implausible {
    /// snake_case name.
    pub fn as_str(self) -> &'static str {
        match self {
            Implausible::NonFinite => "non_finite",
            Implausible::OutOfRange => "out_of_range",
            Implausible::WrongJointCount => "wrong_joint_count",
            Implausible::Teleport => "teleport",
            Implausible::FutureTimestamp => "future_timestamp",
            Implausible::JointOutOfLimits => "joint_out_of_limits",
            Implausible::JointOverspeed => "joint_overspeed",
            Implausible::ScalingOutOfRange => "scaling_out_of_range",
        }
    }
}

impl Cause {
    /// A short label with bounded cardinality, for `cellguard_stops_total{cause}`.
    pub fn kind(&self) -> &'static str {
        match self {
            Cause::SeparationBelowStopDistance => "separation_below_stop_distance",
            Cause::SeparationBelowProtectiveDistance => "separation_below_protective_distance",
            Cause::HandAboveHead { .. } => "hand_above_head",
            Cause::HandAboveAbsoluteHeight { .. } => "hand_above_absolute_height",
            Cause::CameraStale { .. } => "camera_stale",
            Cause::NoFreshCamera => "no_fresh_camera",
            Cause::RobotStateStale => "robot_state_stale",
            Cause::RobotLinkDown => "robot_link_down",
            Cause::ImplausibleCamera { .. } => "implausible_camera",
            Cause::ImplausibleRobot { .. } => "implausible_robot",
            Cause::StopNotEffective => "stop_not_effective",
            Cause::SliderNotEffective { .. } => "slider_not_effective",
            Cause::CommandRefused { .. } => "command_refused",
            Cause::RobotNotInRemoteControl => "robot_not_in_remote_control",
            Cause::RobotProgramEnded { .. } => "robot_program_ended",
            Cause::ProgramNotEffective { .. } => "program_not_effective",
            Cause::RobotMismatch { .. } => "robot_mismatch",
            Cause::Shutdown => "shutdown",
            Cause::LatchStateLost => "latch_state_lost",
            Cause::ResetInputStuck => "reset_input_stuck",
        }
    }
}

impl fmt::Display for Cause {
    /// The kind, with its details in parentheses: `camera_stale(cam0)`,
    /// `hand_above_head(cam0 body 3)`, `implausible_camera(cam1 teleport)`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.kind())?;
        match self {
            Cause::HandAboveHead { camera_id, body_id }
            | Cause::HandAboveAbsoluteHeight { camera_id, body_id } => {
                write!(f, "({camera_id} body {body_id})")
            }
            Cause::CameraStale { camera_id } => write!(f, "({camera_id})"),
            Cause::ImplausibleCamera { camera_id, reason } => {
                write!(f, "({camera_id} {})", reason.as_str())
            }
            Cause::ImplausibleRobot { reason } => write!(f, "({})", reason.as_str()),
            Cause::SliderNotEffective {
                commanded,
                reported,
            } => write!(f, "(commanded {commanded}, robot {reported})"),
            Cause::CommandRefused { command, reply } => write!(f, "({command}: {reply:?})"),
            Cause::RobotProgramEnded { program } => write!(f, "({program})"),
            Cause::ProgramNotEffective { program, reason } => write!(f, "({program}: {reason})"),
            Cause::RobotMismatch {
                what,
                config,
                robot,
            } => write!(f, "({what}: config {config}, robot {robot})"),
            _ => Ok(()),
        }
    }
}

/// Why the law holds the speed below full in `reduced_speed` (not a stop: nothing latches, and
/// `cellguard_stops_total` does not count it). The spec strings are `as_str`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SpeedLimit {
    /// Zones law: someone is inside the slow distance (or, after entering it, not yet beyond it
    /// by the hysteresis margin).
    SeparationInSlowZone,
    /// ISO law: full speed would not keep the protective separation distance of some pair.
    ProtectiveSeparationLimitsSpeed,
}

impl SpeedLimit {
    /// `separation_in_slow_zone` or `protective_separation_limits_speed`.
    pub fn as_str(self) -> &'static str {
        match self {
            SpeedLimit::SeparationInSlowZone => "separation_in_slow_zone",
            SpeedLimit::ProtectiveSeparationLimitsSpeed => "protective_separation_limits_speed",
        }
    }
}

impl fmt::Display for SpeedLimit {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The name of a safety state, without its data: what `Output::StateChanged` carries. `as_str`
/// (and `Display`, and serde) give the spec strings.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StateName {
    /// `startup`.
    Startup,
    /// `normal`.
    Normal,
    /// `reduced_speed`.
    ReducedSpeed,
    /// `monitored_stop`.
    MonitoredStop,
    /// `pose_stop`.
    PoseStop,
    /// `fault`.
    Fault,
}

impl StateName {
    /// `startup`, `normal`, `reduced_speed`, `monitored_stop`, `pose_stop` or `fault`.
    pub fn as_str(self) -> &'static str {
        match self {
            StateName::Startup => "startup",
            StateName::Normal => "normal",
            StateName::ReducedSpeed => "reduced_speed",
            StateName::MonitoredStop => "monitored_stop",
            StateName::PoseStop => "pose_stop",
            StateName::Fault => "fault",
        }
    }

    /// Whether this is a stop that a protective rule holds (`monitored_stop`, `pose_stop`,
    /// `fault`); `startup` is stopped too, but no rule fired.
    pub fn is_protective_stop(self) -> bool {
        matches!(
            self,
            StateName::MonitoredStop | StateName::PoseStop | StateName::Fault
        )
    }
}

impl fmt::Display for StateName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The safety state (product spec §6). `name()` gives the spec strings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum SafetyState {
    /// Stopped until every required input is fresh.
    Startup,
    /// Full speed allowed by the law.
    Normal,
    /// The law allows this fraction (< 1) of full speed.
    ReducedSpeed {
        /// Speed fraction the separation law allows (before the ramp).
        fraction: f64,
        /// Which rule of the law limits it.
        limit: SpeedLimit,
    },
    /// Safety-rated monitored stop: someone is too close.
    MonitoredStop {
        /// Which separation rule.
        cause: Cause,
        /// When the stop began.
        since: Time,
    },
    /// Latched stop by a raised hand.
    PoseStop {
        /// Who raised it.
        cause: Cause,
        /// When the stop began.
        since: Time,
    },
    /// Inputs are stale, missing or implausible.
    Fault {
        /// The first active fault cause.
        cause: Cause,
        /// When the fault began.
        since: Time,
    },
}

impl SafetyState {
    /// The state's name without its data.
    pub fn kind(&self) -> StateName {
        match self {
            SafetyState::Startup => StateName::Startup,
            SafetyState::Normal => StateName::Normal,
            SafetyState::ReducedSpeed { .. } => StateName::ReducedSpeed,
            SafetyState::MonitoredStop { .. } => StateName::MonitoredStop,
            SafetyState::PoseStop { .. } => StateName::PoseStop,
            SafetyState::Fault { .. } => StateName::Fault,
        }
    }

    /// `startup`, `normal`, `reduced_speed`, `monitored_stop`, `pose_stop` or `fault`.
    pub fn name(&self) -> &'static str {
        self.kind().as_str()
    }

    /// The cause, for the stopped states.
    pub fn cause(&self) -> Option<&Cause> {
        match self {
            SafetyState::MonitoredStop { cause, .. }
            | SafetyState::PoseStop { cause, .. }
            | SafetyState::Fault { cause, .. } => Some(cause),
            _ => None,
        }
    }

    /// What limits the speed, in `reduced_speed`.
    pub fn speed_limit(&self) -> Option<SpeedLimit> {
        match self {
            SafetyState::ReducedSpeed { limit, .. } => Some(*limit),
            _ => None,
        }
    }

    /// The reason a state gives in logs and `/api/status` (`cause`): the stop's cause, or what
    /// limits the speed in `reduced_speed`; `None` in `startup` and `normal`.
    pub fn reason(&self) -> Option<String> {
        match (self.cause(), self.speed_limit()) {
            (Some(c), _) => Some(c.to_string()),
            (None, Some(l)) => Some(l.as_str().to_owned()),
            (None, None) => None,
        }
    }

    /// Whether the robot may move in this state.
    pub fn is_moving(&self) -> bool {
        matches!(self, SafetyState::Normal | SafetyState::ReducedSpeed { .. })
    }
}
