//! The deterministic safety core: a pure state machine from timestamped observations to robot
//! commands (quinn-proto shape: `handle_input` / `handle_timeout` in, `poll_output` /
//! `poll_timeout` out). It owns no socket, clock, thread or random number.

#![deny(clippy::disallowed_methods, clippy::disallowed_types)]
#![warn(missing_docs)]

pub mod input;
pub mod output;
pub mod time;

pub use input::{
    Body, CameraObservation, Input, Joint, JointSet, PointCloudObservation, RobotStatus,
};
pub use output::{Output, RobotCommand};
pub use time::Time;
