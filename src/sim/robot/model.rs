//! The simulated arm's model: joint limits, speed limits and the TCP pose from cellguard's own
//! forward kinematics, so `actual_TCP_pose` equals `kinematics` FK of `actual_q` exactly.

use crate::kinematics::{RobotModel, pose_to_ur};

use super::motion::Limits;

/// Model data the simulator needs.
#[derive(Debug, Clone)]
pub struct ArmModel {
    /// The kinematic model.
    pub kinematics: RobotModel,
    /// Joint position and speed limits.
    pub limits: Limits,
}

impl ArmModel {
    /// The model by name (`ur3` … `ur16e`); `None` for an unknown name.
    pub fn by_name(name: &str) -> Option<ArmModel> {
        let kinematics = RobotModel::by_name(name)?;
        let limits = Limits {
            q_min: kinematics.joint_limits().lower,
            q_max: kinematics.joint_limits().upper,
            qd_max: *kinematics.max_joint_speed(),
        };
        Some(ArmModel { kinematics, limits })
    }

    /// `actual_TCP_pose` for joint angles `q`: TCP pose (the flange without a tool), xyz in
    /// metres + rotation vector.
    pub fn tcp_pose(&self, q: &[f64; 6]) -> [f64; 6] {
        pose_to_ur(&self.kinematics.fk(q).tcp)
    }

    /// `elbow_position`: the origin of the forearm joint frame.
    pub fn elbow_position(&self, q: &[f64; 6]) -> [f64; 3] {
        let t = self.kinematics.fk(q).frames[1].translation.vector;
        [t.x, t.y, t.z]
    }
}
