//! Outputs of the safety core: commands for the robot link and notifications for the shell.

use std::fmt;

use serde::{Deserialize, Serialize, Serializer};

use super::latch::{LatchKind, PersistedLatch, ResetRefusal};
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

/// Something an operator or the log should know about; never a command. Written by the shell
/// (logs, transcripts, `cellguard replay`), never read back: a cause's `Display` form, which
/// [`Cleared`] serializes to, does not parse back into a cause.
#[derive(Debug, Clone, PartialEq, Serialize)]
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
    /// An operator reset was accepted and released these latches, persons the tracker lost
    /// and/or the start interlock.
    ResetAccepted {
        /// What it released, in order: persons the tracker lost, the latches, the start.
        cleared: Vec<Cleared>,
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

/// What an accepted operator reset released. The shell formats it: `Display`, and
/// `Serialize` as the same string, give `<kind>: <cause>` for a latch (`pose:
/// hand_above_head(cam0 body 3)`), `persons the tracker lost` and `operator start`: the strings
/// of transcripts, recordings, logs and the `/api/reset` answer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Cleared {
    /// A latch that waited for an operator reset.
    Latch {
        /// Its rule.
        kind: LatchKind,
        /// What armed it (for a fault: what was wrong last).
        cause: Cause,
    },
    /// Persons the tracker lost (ghosts), dropped with the cell in view.
    LostPersons,
    /// The operator start the start interlock waited for.
    OperatorStart,
}

impl fmt::Display for Cleared {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Cleared::Latch { kind, cause } => write!(f, "{}: {cause}", kind.as_str()),
            Cleared::LostPersons => f.write_str("persons the tracker lost"),
            Cleared::OperatorStart => f.write_str("operator start"),
        }
    }
}

impl Serialize for Cleared {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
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

/// Everything the core asks the shell to do or to know (written by the shell, never read
/// back: see [`Alarm`]).
#[derive(Debug, Clone, PartialEq, Serialize)]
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn what_a_reset_cleared_serializes_as_the_strings_transcripts_and_api_reset_show() {
        let cleared = vec![
            Cleared::LostPersons,
            Cleared::Latch {
                kind: LatchKind::Pose,
                cause: Cause::HandAboveHead {
                    camera_id: "cam0".into(),
                    body_id: 3,
                },
            },
            Cleared::Latch {
                kind: LatchKind::Fault,
                cause: Cause::LatchStateLost,
            },
            Cleared::OperatorStart,
        ];
        let shown: Vec<String> = cleared.iter().map(ToString::to_string).collect();
        assert_eq!(
            shown,
            [
                "persons the tracker lost",
                "pose: hand_above_head(cam0 body 3)",
                "fault: latch_state_lost",
                "operator start",
            ]
        );
        let alarm = Alarm::ResetAccepted {
            cleared,
            source: ResetSource::Request,
        };
        let json = serde_json::to_string(&alarm).unwrap_or_default();
        assert_eq!(
            json,
            format!(
                r#"{{"ResetAccepted":{{"cleared":{}}}}}"#,
                serde_json::to_string(&shown).unwrap_or_default()
            )
        );
    }
}
