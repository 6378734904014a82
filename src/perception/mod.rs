//! Perception (pure): joint-set tables, camera extrinsics and their calibration, skeleton validation, frozen-tracker
//! detection, depth deprojection, the point-cloud pipeline (crop, background, robot
//! self-filter, outlier guard, separation), and the coarse range image of free-space evidence.
//!
//! Invariants: nothing here reads a clock, a socket or a file; every function takes its data
//! and time as arguments. Data that cannot be trusted is refused with a
//! [`crate::protocol::sensor::RejectReason`], never silently repaired into "nobody there".

#![deny(clippy::disallowed_methods, clippy::disallowed_types)]
#![warn(missing_docs)]

pub mod calibration;
pub mod depth;
pub mod extrinsics;
pub mod freeze;
pub mod joints;
pub mod pointcloud;
pub mod range_image;
pub mod skeleton;
