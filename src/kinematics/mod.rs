//! UR family kinematics (pure): DH models, forward and inverse kinematics, transforms.

pub mod cli;
