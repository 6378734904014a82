//! The deterministic safety core: a pure state machine from timestamped observations to robot
//! commands (quinn-proto shape: `handle_input` / `handle_timeout` in, `poll_output` /
//! `poll_timeout` out). It owns no socket, clock, thread or random number.
//!
//! Reading order: [`input`] and [`output`] (the contract with the shell), [`config`] (the
//! `[safety]` section and [`CoreConfig`]), [`state`] (states and causes), [`law`] (the zones
//! and ISO/TS 15066 formulas), then [`Controller`] (`controller.rs`: the map of one decision
//! cycle; what each input does before it in `controller/intake.rs`, the operator reset in
//! `controller/reset.rs`) and the concerns it composes, each owning its state: [`track`]
//! (per-source data and plausibility), [`faults`] (fault priority, readiness), [`eval`] and
//! [`fusion`] (separation law over the fresh data), [`latch`] (one latch type: phases,
//! evidence, release; the set of latches and their restart policy), [`pose`] (raised hands),
//! [`ramp`] (the speed ramp), [`reconfig`] and [`merge`] (config changes), [`timer`] (named
//! deadlines), [`snapshot`] (what `/api/status` shows); [`transcript`] drives a core on
//! simulated time (replay, scenarios, property tests). The rules
//! and the hazards they cover are in `docs/safety.md`.

#![deny(clippy::disallowed_methods, clippy::disallowed_types)]
#![warn(missing_docs)]

pub mod config;
mod controller;
pub mod eval;
pub mod faults;
pub mod free_space;
pub mod fusion;
pub mod ghosts;
pub mod input;
pub mod latch;
pub mod law;
pub mod merge;
pub mod output;
pub mod pose;
pub mod ramp;
pub mod reconfig;
pub mod reset_button;
pub mod restart;
pub mod snapshot;
pub mod state;
pub mod supervise;
pub mod time;
pub mod timer;
pub mod track;
pub mod transcript;

pub use config::{CameraRequirement, CoreConfig, SafetyConfig, SafetyConfigRaw};
pub use controller::{Controller, EVENT_HISTORY, Phase};
pub use eval::ClosestPair;
pub use input::{
    Body, CameraObservation, Input, Joint, JointSet, MAX_POINTS, PointCloudObservation,
    RobotFinding, RobotStatus,
};
pub use latch::{Evidence, Latch, LatchKind, LatchPhase, PersistedLatch, Release, ResetRefusal};
pub use output::{Alarm, Cleared, Output, ResetSource, RobotCommand};
pub use ramp::RAMP_TICK;
pub use reset_button::{ButtonEvent, ButtonTiming};
pub use snapshot::CoreSnapshot;
pub use state::{Cause, Implausible, SafetyState, SpeedLimit, StateName};
pub use time::Time;
pub use timer::Timer;

#[cfg(test)]
mod props;
#[cfg(test)]
mod tests;
