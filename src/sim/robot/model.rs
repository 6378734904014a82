//! The simulated arm's model: joint limits, speed limits and the TCP pose from forward
//! kinematics (`actual_TCP_pose` must equal cellguard's FK of `actual_q`).

use super::motion::Limits;

/// Model data the simulator needs.
#[derive(Debug, Clone)]
pub struct ArmModel {
    /// Model name as given (`ur10`, …).
    pub name: String,
    /// Joint limits.
    pub limits: Limits,
}

impl ArmModel {
    /// The model by name; `None` for an unknown name.
    pub fn by_name(name: &str) -> Option<ArmModel> {
        // Published UR joint speed limits (deg/s): the big arms move base and shoulder slower.
        let deg = std::f64::consts::PI / 180.0;
        let qd_max = match name {
            "ur3" | "ur3e" => [180.0, 180.0, 180.0, 360.0, 360.0, 360.0],
            "ur5" | "ur5e" => [180.0; 6],
            "ur10" | "ur10e" | "ur16e" => [120.0, 120.0, 180.0, 180.0, 180.0, 180.0],
            _ => return None,
        }
        .map(|v| v * deg);
        Some(ArmModel {
            name: name.to_owned(),
            limits: Limits {
                q_min: [-2.0 * std::f64::consts::PI; 6],
                q_max: [2.0 * std::f64::consts::PI; 6],
                qd_max,
            },
        })
    }

    /// `actual_TCP_pose` for joint angles `q`: flange pose, xyz + rotation vector.
    pub fn tcp_pose(&self, _q: &[f64; 6]) -> [f64; 6] {
        // Placeholder until the kinematics module lands its forward kinematics.
        [0.0; 6]
    }
}
