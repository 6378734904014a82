//! Simulated parts shipped as product: the UR controller and the cameras. Nothing on the control path imports this module.

pub mod camera;
pub mod robot;
