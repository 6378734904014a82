//! The speed ramp: turns the speed fraction the law allows into speed-slider commands. Hazard
//! on the way down: a late slowdown, so slowing down is immediate and never rate-limited.
//! Hazard on the way up: a sudden speed-up next to a person, so increases follow the
//! configured ramp (`speed_ramp_per_s`), advanced every [`RAMP_TICK`] while below the target.
//!
//! Invariants:
//! - The commanded fraction is 0 exactly while stopped; leaving a stop starts at the floor
//!   (`min_speed_fraction`, never 0: the UR slider protective-stops on 0), and the slider is
//!   set before the resume.
//! - The commanded fraction never exceeds the allowed one by more than [`DECREASE_DEADBAND`].

use std::time::Duration;

use super::output::RobotCommand;
use super::time::Time;

/// How often the speed ramp advances while speeding up, when no input arrives in between.
pub const RAMP_TICK: Duration = Duration::from_millis(100);

/// Speed increases smaller than this are accumulated, not sent (keeps the slider traffic and
/// the transcripts readable); decreases are always sent. The slack absorbs float rounding of
/// `ramp · tick`.
const SEND_DEADBAND: f64 = 0.05 - 1e-9;

/// Decreases smaller than this are accumulated (float noise of the ISO law's finite
/// differences): the commanded speed never exceeds the allowed one by more than this.
pub const DECREASE_DEADBAND: f64 = 1e-3;

/// The commanded speed and the ramp towards the allowed one.
#[derive(Debug, Clone)]
pub struct SpeedRamp {
    /// Speed fraction last sent (0 when stopped).
    commanded_fraction: f64,
    /// The ramp's internal value (>= commanded while speeding up).
    ramp_fraction: f64,
    /// When the ramp last advanced.
    last_advance: Time,
}

/// What the ramp asks the robot to do this cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RampStep {
    /// Nothing to send.
    Hold,
    /// Send this slider value.
    Set(f64),
    /// Leaving a stop: set the slider to this value, then resume.
    Resume(f64),
}

impl RampStep {
    /// The robot commands of this step, in order.
    pub fn commands(self) -> impl Iterator<Item = RobotCommand> {
        let (set, resume) = match self {
            RampStep::Hold => (None, false),
            RampStep::Set(f) => (Some(f), false),
            RampStep::Resume(f) => (Some(f), true),
        };
        set.map(RobotCommand::SetSpeedFraction)
            .into_iter()
            .chain(resume.then_some(RobotCommand::Resume))
    }
}

impl SpeedRamp {
    /// A stopped ramp.
    pub fn stopped(now: Time) -> SpeedRamp {
        SpeedRamp {
            commanded_fraction: 0.0,
            ramp_fraction: 0.0,
            last_advance: now,
        }
    }

    /// The speed fraction last sent (0 while stopped).
    pub fn commanded(&self) -> f64 {
        self.commanded_fraction
    }

    /// A stop was sent: the next motion starts again from the floor.
    pub fn stop(&mut self) {
        self.commanded_fraction = 0.0;
        self.ramp_fraction = 0.0;
    }

    /// Advances the ramp towards `target` (the allowed fraction; the robot may move).
    pub fn advance(&mut self, now: Time, target: f64, floor: f64, ramp_per_s: f64) -> RampStep {
        if self.commanded_fraction <= 0.0 {
            let start = floor.min(target);
            self.commanded_fraction = start;
            self.ramp_fraction = start;
            self.last_advance = now;
            return RampStep::Resume(start);
        }
        let dt = now
            .saturating_duration_since(self.last_advance)
            .as_secs_f64();
        self.last_advance = now;
        if target < self.ramp_fraction {
            // Hazard: a late slowdown. Slowing down is immediate and never rate-limited.
            self.ramp_fraction = target;
        } else {
            // Hazard: a sudden speed-up next to a person. Increases follow the ramp.
            self.ramp_fraction = (self.ramp_fraction + ramp_per_s * dt).min(target);
        }
        let (ramp, sent) = (self.ramp_fraction, self.commanded_fraction);
        let send = if ramp < sent {
            sent - ramp >= DECREASE_DEADBAND
        } else {
            ramp - sent >= SEND_DEADBAND || (ramp == target && ramp > sent)
        };
        if !send {
            return RampStep::Hold;
        }
        self.commanded_fraction = ramp;
        RampStep::Set(ramp)
    }

    /// The next ramp tick, while speeding up towards `target`.
    pub fn tick_deadline(&self, target: f64) -> Option<Time> {
        (self.ramp_fraction < target).then(|| self.last_advance.saturating_add(RAMP_TICK))
    }
}
