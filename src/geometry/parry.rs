//! The one boundary to parry3d (glam, f32): our f64 capsules as parry shapes and poses.
//!
//! parry3d 0.31 is f32 and glam-based; our kinematics is f64 nalgebra. Conversions live only
//! here, so precision loss (about 1e-7 relative) is confined to callers that choose parry.

use parry3d::math::{Pose, Vector};
use parry3d::shape::{Capsule, Segment};

use super::human::BodyPart;
use super::robot::LinkCapsule;

fn v(p: [f64; 3]) -> Vector {
    // Narrowing to f32 is the point of this boundary.
    Vector::new(p[0] as f32, p[1] as f32, p[2] as f32)
}

/// A robot capsule as a parry capsule in world coordinates (use with [`identity`]).
pub fn link_capsule(c: &LinkCapsule) -> Capsule {
    Capsule::new(v(c.a), v(c.b), c.radius as f32)
}

/// A body part as a parry capsule in world coordinates (use with [`identity`]).
pub fn body_part(p: &BodyPart) -> Capsule {
    Capsule::new(v(p.a), v(p.b), p.radius as f32)
}

/// The axis of a robot capsule as a parry segment (parry's closed-form segment-segment
/// distance; its capsule-capsule distance goes through f32 GJK, which in our property tests was off by up to 1 % (2.6 mm at 0.19 m)).
pub fn link_segment(c: &LinkCapsule) -> Segment {
    Segment::new(v(c.a), v(c.b))
}

/// The axis of a body part as a parry segment.
pub fn part_segment(p: &BodyPart) -> Segment {
    Segment::new(v(p.a), v(p.b))
}

/// The identity pose: every shape from this module is already in world coordinates.
pub fn identity() -> Pose {
    Pose::IDENTITY
}

/// An f64 nalgebra pose as a parry pose.
pub fn pose(iso: &nalgebra::Isometry3<f64>) -> Pose {
    let f: nalgebra::Isometry3<f32> = iso.cast::<f32>();
    Pose::from(f)
}
