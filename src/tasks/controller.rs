//! Controller task: owns the pure core; select on inputs, the core's timer and cancellation; publishes snapshots.

use std::time::Duration;

use tokio::time::Instant;

use crate::core::Time;

/// The shell's monotonic clock: `Time` is nanoseconds since `origin`. Every task that stamps an
/// input (sensors, robot link, controller) shares one `Clock` so their times are comparable.
#[derive(Debug, Clone, Copy)]
pub struct Clock {
    origin: Instant,
}

impl Clock {
    /// A clock whose origin is now.
    pub fn start() -> Clock {
        Clock {
            origin: Instant::now(),
        }
    }

    /// A clock whose origin is `origin` (tests use an origin in the past).
    pub fn with_origin(origin: Instant) -> Clock {
        Clock { origin }
    }

    /// Now on the shell's time line.
    pub fn now(&self) -> Time {
        self.at(Instant::now())
    }

    /// `instant` on the shell's time line (the origin for instants before it).
    pub fn at(&self, instant: Instant) -> Time {
        let ns = instant.saturating_duration_since(self.origin).as_nanos();
        Time::from_nanos(u64::try_from(ns).unwrap_or(u64::MAX))
    }

    /// The instant of `time`.
    pub fn instant(&self, time: Time) -> Instant {
        self.origin + Duration::from_nanos(time.as_nanos())
    }
}

/// A request to the controller from the operator side (HTTP, reload), as opposed to the data
/// inputs that the sensors and the robot link send.
#[derive(Debug)]
pub enum Request {
    /// Operator acknowledge of a latched stop (`POST /api/reset`). The core decides whether it
    /// clears anything; it never resumes while the stop cause is present.
    OperatorReset,
    /// Write the flight recorder to disk now.
    WriteRecording,
}
