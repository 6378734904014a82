//! Outputs of the safety core: commands for the robot link and notifications for the shell.

use serde::{Deserialize, Serialize};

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

/// Everything the core asks the shell to do or to know.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Output {
    /// Send this command to the robot.
    Robot(RobotCommand),
}
