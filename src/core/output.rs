//! Outputs of the safety core: commands for the robot link and notifications for the shell.

use serde::{Deserialize, Serialize};

use super::latch::{PersistedLatch, ResetRefusal};
use super::reset_button::ButtonEvent;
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
        /// Who asked.
        #[serde(default, skip_serializing_if = "ResetSource::is_request")]
        source: ResetSource,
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
        /// Who asked.
        #[serde(default, skip_serializing_if = "ResetSource::is_request")]
        source: ResetSource,
    },
    /// The reset button did something that is not a reset: a press too short to count, held
    /// so long it is stuck (the core faults), or released after it was stuck.
    ResetButton(ButtonEvent),
    /// The daemon started motion without an operator start (`[safety.restart] daemon_start =
    /// "auto"`).
    AutoStart,
}

/// Who gave an operator reset.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ResetSource {
    /// `Input::OperatorReset`: a request the shell handed over (it knows who sent it, e.g.
    /// the peer of `POST /api/reset`).
    #[default]
    Request,
    /// The reset button (`[robot.reset_input]`), released after a valid press.
    Button {
        /// How long it was held, ms.
        held_ms: u64,
    },
}

impl ResetSource {
    /// Whether this is [`ResetSource::Request`] (for serde: transcripts keep their old shape).
    pub fn is_request(&self) -> bool {
        *self == ResetSource::Request
    }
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
