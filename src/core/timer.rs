//! Named deadlines (quinn-proto's `Timer`, derived rather than stored): every time at which
//! the core must be woken even if no input arrives, with the reason. The deadlines are
//! recomputed from the state on each call, so none can be forgotten or left armed; naming them
//! lets `handle_timeout` log which one fired and a transcript say why the core woke up.
//!
//! A new time-driven rule adds a variant here and a line in `Controller::poll_timer`.

use super::latch::LatchKind;

/// Why the core wants to be woken.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Timer {
    /// The camera at this index in the config goes stale.
    CameraStale(usize),
    /// The robot state goes stale.
    RobotStale,
    /// A clearing latch of this kind releases.
    LatchRelease(LatchKind),
    /// A raised hand reaches the pose stop's hold time.
    PoseHold,
    /// The speed ramp advances.
    RampTick,
}
