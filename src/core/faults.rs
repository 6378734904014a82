//! Fault priority and readiness: which input problem puts the core in `fault`, in which order,
//! and when every input the core needs is there for the first start. Also the counters of
//! inputs the core ignored ([`IgnoreReason`]).
//!
//! Priority (the first that holds is the cause): implausible robot data, implausible camera
//! data, a stop that was not effective, a stuck reset button, then (once started) robot link down, robot state stale, a required camera stale, no
//! camera fresh at all. Implausible data outranks link loss and staleness because it is the
//! more specific diagnosis: a robot reporting impossible joints is also "fresh", and an
//! operator must see that the data is wrong, not only that it is old.

use std::fmt;

use super::config::CoreConfig;
use super::state::Cause;
use super::time::Time;
use super::track::{CameraTrack, RobotTrack};

/// Implausible data, robot first: its own latch, released only by an operator reset
/// (`[safety.restart] implausible_data` is always `manual`). Faults at any time, also before
/// the first start.
#[must_use]
pub fn implausible(cameras: &[CameraTrack], robot: &RobotTrack) -> Option<Cause> {
    if let Some(reason) = robot.implausible {
        return Some(Cause::ImplausibleRobot { reason });
    }
    cameras.iter().find_map(|c| {
        c.implausible.map(|reason| Cause::ImplausibleCamera {
            camera_id: c.req.id.clone(),
            reason,
        })
    })
}

/// The first active stale-or-missing fault condition, in priority order (implausible data is
/// [`implausible`]'s). Before the first start (`started` false) missing inputs are `startup`,
/// not a fault.
#[must_use]
pub fn condition(
    cfg: &CoreConfig,
    cameras: &[CameraTrack],
    robot: &RobotTrack,
    started: bool,
    stop_not_effective: bool,
    reset_input_stuck: bool,
    now: Time,
) -> Option<Cause> {
    // Hazard: the robot moves while the core holds a stop (also during startup, a stop too):
    // seen by the core's supervisor, or by the link (a program cellguard did not start).
    if stop_not_effective
        || robot
            .findings
            .iter()
            .any(|f| f.cause() == Cause::StopNotEffective)
    {
        return Some(Cause::StopNotEffective);
    }
    // Hazard: a reset channel that can no longer give a deliberate reset (stuck, or wired to
    // a signal that is always on) goes unnoticed until the day it is needed.
    if reset_input_stuck {
        return Some(Cause::ResetInputStuck);
    }
    // Hazard: a robot that does not obey (slider overridden, commands refused, local mode)
    // or is not the robot the config describes. Also before the first start: the operator
    // must see why the cell does not start.
    if let Some(f) = robot.findings.first() {
        return Some(f.cause());
    }
    if !started {
        return None;
    }
    // Hazard: moving on a robot state that no longer describes the robot.
    if !robot.connected {
        return Some(Cause::RobotLinkDown);
    }
    if !robot.is_fresh(now, cfg.safety.robot_state_timeout) {
        return Some(Cause::RobotStateStale);
    }
    // Hazard: a blind camera read as an empty cell (the thesis's fail-unsafe path).
    if let Some(c) = cameras.iter().find(|c| c.req.required && !c.is_fresh(now)) {
        return Some(Cause::CameraStale {
            camera_id: c.req.id.clone(),
        });
    }
    if !cameras.iter().any(|c| c.is_fresh(now)) {
        return Some(Cause::NoFreshCamera);
    }
    None
}

/// Whether every input the first start needs is there: the link up, a fresh robot state,
/// every required camera fresh and at least one camera fresh. Hazard: an unexpected start on
/// partial data.
#[must_use]
pub fn all_inputs_ready(
    cfg: &CoreConfig,
    cameras: &[CameraTrack],
    robot: &RobotTrack,
    now: Time,
) -> bool {
    robot.connected
        && robot.is_fresh(now, cfg.safety.robot_state_timeout)
        && cameras.iter().all(|c| !c.req.required || c.is_fresh(now))
        && cameras.iter().any(|c| c.is_fresh(now))
}

/// Why the core ignored an input (counted, shown in the snapshot as `ignored_inputs`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum IgnoreReason {
    /// A frame from a camera the config does not name.
    UnknownCamera,
    /// A frame at or below the camera's last sequence number or capture time.
    OutOfOrderFrame,
    /// A frame that cannot be real (it also faults the core).
    ImplausibleFrame,
    /// A robot status that cannot be real (it also faults the core).
    ImplausibleRobotStatus,
}

impl IgnoreReason {
    /// snake_case name (the snapshot's key).
    pub fn as_str(self) -> &'static str {
        match self {
            IgnoreReason::UnknownCamera => "unknown_camera",
            IgnoreReason::OutOfOrderFrame => "out_of_order_frame",
            IgnoreReason::ImplausibleFrame => "implausible_frame",
            IgnoreReason::ImplausibleRobotStatus => "implausible_robot_status",
        }
    }
}

impl fmt::Display for IgnoreReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}
