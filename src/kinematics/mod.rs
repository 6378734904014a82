//! UR family kinematics (pure): DH models, forward and inverse kinematics, transforms.
//!
//! nalgebra `Isometry3<f64>` is the pose type here and for every caller (camera extrinsics,
//! robot state). The separation geometry (`crate::geometry`) takes plain `[f64; 3]` points from
//! these poses; the conversion to parry3d's glam/f32 types happens only in
//! `crate::geometry::parry`.

#![deny(clippy::disallowed_methods, clippy::disallowed_types)]
#![warn(missing_docs)]

mod ik;
mod model;
mod transform;

pub use ik::IK_TOLERANCE;
pub use model::{DhParams, Fk, JointLimits, MODEL_NAMES, ModelError, RobotModel, UR_ALPHA};
pub use transform::{
    euler_xyz_intrinsic, from_rotation_vector, pose_error, pose_to_ur, quaternion_wxyz,
    rotation_vector, to_euler_xyz_intrinsic, to_quaternion_wxyz, to_row_major, ur_to_pose,
    wrap_angle,
};
