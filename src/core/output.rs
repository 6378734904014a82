//! Outputs of the safety core: commands for the robot link and notifications for the shell.

use serde::{Deserialize, Serialize};

use super::latch::{PersistedLatch, ResetRefusal};
use super::state::{Cause, SpeedLimit, StateName};
use super::time::Time;

/// A command for the robot link. The link turns it into RTDE inputs, URScript or dashboard calls.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum RobotCommand {
    /// Set the speed slider to this fraction (never 0: UR controllers protective-stop on that).
    SetSpeedFraction(f64),
    /// Stop the motion, decelerating at this joint acceleration (rad/s²).
    Stop {
        /// Joint deceleration, rad/s².
        deceleration: f64,
    },
    /// Resume the motion that a `Stop` interrupted.
    Resume,
}

/// Something an operator or the log should know about; never a command.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Alarm {
    /// The core entered `fault` with this cause.
    Fault(Cause),
    /// An operator reset was refused (nothing latched, the hand is still raised, or the
    /// camera that saw it is not fresh).
    ResetRejected {
        /// Why; `Display` gives the operator-facing sentence.
        reason: ResetRefusal,
    },
    /// A config change was accepted; `deferred` when it loosens a limit while a hazard is
    /// present, so only its tightening parts apply now.
    ConfigAccepted {
        /// The loosening parts wait for a stop or a clear cell.
        deferred: bool,
    },
    /// A deferred config change has now fully taken effect.
    ConfigApplied,
    /// An operator reset was accepted and released these latches (`kind: cause`), and/or
    /// gave the operator start.
    ResetAccepted {
        /// The released latches, `kind: cause`, and `operator start` for the start interlock.
        cleared: Vec<String>,
    },
    /// The daemon started motion without an operator start (`[safety.restart] daemon_start =
    /// "auto"`).
    AutoStart,
}

/// Everything the core asks the shell to do or to know.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Output {
    /// Send this command to the robot.
    Robot(RobotCommand),
    /// The safety state changed (by name, or the cause of a stopped state changed).
    StateChanged {
        /// Core time of the change.
        at: Time,
        /// The previous state.
        from: StateName,
        /// The new state.
        to: StateName,
        /// The cause of the new state, if it is a stopped state.
        cause: Option<Cause>,
        /// What limits the speed, if the new state is `reduced_speed`.
        limit: Option<SpeedLimit>,
    },
    /// An alarm for operators and logs.
    Alarm(Alarm),
    /// The latches that need an operator reset changed: the shell persists this list (the
    /// latch state file) so that a restart restores them.
    LatchesChanged(Vec<PersistedLatch>),
}
