//! Camera extrinsics: the camera-to-world pose, from the thesis's x, y, z + intrinsic XYZ
//! Euler angles (§4.3, §6.1) or from a quaternion, and applying it to points.
//!
//! Convention: the pose maps camera-frame coordinates to world coordinates,
//! `p_world = R * p_camera + t`, with `R = Rx(alpha) * Ry(beta) * Rz(gamma)` (intrinsic XYZ:
//! rotate about x, then about the new y, then about the newest z), as in the thesis.

use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion, Vector3};

/// A validated camera-to-world pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Extrinsics {
    /// Camera-to-world transform.
    pub camera_to_world: Isometry3<f64>,
}

/// Why a pose could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ExtrinsicsError {
    /// A value is NaN or infinite.
    #[error("pose values must be finite")]
    NonFinite,
    /// The quaternion is far from unit length (a typo, not rounding).
    #[error("quaternion norm {0} is not 1 (within 1e-3)")]
    NotUnit(f64),
}

impl Extrinsics {
    /// The identity pose (camera frame = world frame).
    pub fn identity() -> Self {
        Extrinsics {
            camera_to_world: Isometry3::identity(),
        }
    }

    /// From a position in metres and intrinsic XYZ Euler angles in degrees (thesis §6.1).
    pub fn from_euler_xyz_deg(
        xyz_m: [f64; 3],
        alpha_deg: f64,
        beta_deg: f64,
        gamma_deg: f64,
    ) -> Result<Self, ExtrinsicsError> {
        let values = [xyz_m[0], xyz_m[1], xyz_m[2], alpha_deg, beta_deg, gamma_deg];
        if !values.iter().all(|v| v.is_finite()) {
            return Err(ExtrinsicsError::NonFinite);
        }
        let rotation = euler_xyz_intrinsic(
            alpha_deg.to_radians(),
            beta_deg.to_radians(),
            gamma_deg.to_radians(),
        );
        Ok(Extrinsics {
            camera_to_world: Isometry3::from_parts(
                Translation3::new(xyz_m[0], xyz_m[1], xyz_m[2]),
                rotation,
            ),
        })
    }

    /// From a position in metres and a unit quaternion `[w, x, y, z]`.
    pub fn from_quaternion_wxyz(xyz_m: [f64; 3], wxyz: [f64; 4]) -> Result<Self, ExtrinsicsError> {
        if !xyz_m.iter().chain(wxyz.iter()).all(|v| v.is_finite()) {
            return Err(ExtrinsicsError::NonFinite);
        }
        let q = Quaternion::new(wxyz[0], wxyz[1], wxyz[2], wxyz[3]);
        let norm = q.norm();
        if (norm - 1.0).abs() > 1e-3 {
            return Err(ExtrinsicsError::NotUnit(norm));
        }
        Ok(Extrinsics {
            camera_to_world: Isometry3::from_parts(
                Translation3::new(xyz_m[0], xyz_m[1], xyz_m[2]),
                UnitQuaternion::from_quaternion(q),
            ),
        })
    }

    /// Camera-frame point to world frame.
    pub fn to_world(&self, p: [f64; 3]) -> [f64; 3] {
        let w = self.camera_to_world * Point3::new(p[0], p[1], p[2]);
        [w.x, w.y, w.z]
    }

    /// World-frame point to camera frame (used by the simulated camera).
    pub fn to_camera(&self, p: [f64; 3]) -> [f64; 3] {
        let c = self
            .camera_to_world
            .inverse_transform_point(&Point3::new(p[0], p[1], p[2]));
        [c.x, c.y, c.z]
    }

    /// Camera position in the world.
    pub fn position(&self) -> [f64; 3] {
        let t = self.camera_to_world.translation.vector;
        [t.x, t.y, t.z]
    }

    /// Optical axis (camera +z) in the world.
    pub fn forward(&self) -> [f64; 3] {
        let f = self.camera_to_world.rotation * Vector3::z();
        [f.x, f.y, f.z]
    }
}

/// `Rx(alpha) * Ry(beta) * Rz(gamma)` (radians): intrinsic XYZ Euler angles.
pub fn euler_xyz_intrinsic(alpha: f64, beta: f64, gamma: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::x_axis(), alpha)
        * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), beta)
        * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), gamma)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: [f64; 3], b: [f64; 3]) -> bool {
        a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-9)
    }

    #[test]
    fn thesis_example_4_8() {
        // Thesis eq. 4.8: R = Rz(90 deg), t = (-7, 3, 4), p2 = (2, 3, 4) -> p1 = (-10, 5, 8).
        let e = Extrinsics::from_euler_xyz_deg([-7.0, 3.0, 4.0], 0.0, 0.0, 90.0).unwrap();
        assert!(close(e.to_world([2.0, 3.0, 4.0]), [-10.0, 5.0, 8.0]));
        assert!(close(e.to_camera([-10.0, 5.0, 8.0]), [2.0, 3.0, 4.0]));
    }

    #[test]
    fn intrinsic_order_is_x_then_new_y_then_newest_z() {
        // Rx(90) then Ry(90) about the new y: camera x ends up along world ... computed by hand:
        // Rx(90)*Ry(90) maps x -> (0, 1, 0)?  Rx(90)*Ry(90)*x = Rx(90)*(0,0,-1) = (0,1,0).
        let e = Extrinsics::from_euler_xyz_deg([0.0; 3], 90.0, 90.0, 0.0).unwrap();
        assert!(close(e.to_world([1.0, 0.0, 0.0]), [0.0, 1.0, 0.0]));
        // And z -> Rx(90)*Ry(90)*z = Rx(90)*(1,0,0) = (1,0,0).
        assert!(close(e.to_world([0.0, 0.0, 1.0]), [1.0, 0.0, 0.0]));
    }

    #[test]
    fn quaternion_matches_euler_and_rejects_typos() {
        let half = std::f64::consts::FRAC_PI_4;
        let q =
            Extrinsics::from_quaternion_wxyz([1.0, 2.0, 3.0], [half.cos(), 0.0, 0.0, half.sin()])
                .unwrap();
        let e = Extrinsics::from_euler_xyz_deg([1.0, 2.0, 3.0], 0.0, 0.0, 90.0).unwrap();
        assert!(close(
            q.to_world([0.3, -0.2, 1.1]),
            e.to_world([0.3, -0.2, 1.1])
        ));
        assert_eq!(
            Extrinsics::from_quaternion_wxyz([0.0; 3], [1.0, 1.0, 0.0, 0.0]),
            Err(ExtrinsicsError::NotUnit(2f64.sqrt()))
        );
        assert_eq!(
            Extrinsics::from_euler_xyz_deg([f64::NAN, 0.0, 0.0], 0.0, 0.0, 0.0),
            Err(ExtrinsicsError::NonFinite)
        );
    }
}
