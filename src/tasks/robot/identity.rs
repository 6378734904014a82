//! Robot identity at connect (issue 10, `docs/robot-link.md` "What cellguard verifies"): the
//! model the dashboard names, the controller's major version and the TCP the controller
//! reports, each against the `[robot]` config. Pure: the task feeds it the replies and the
//! first sample; every difference is a `RobotFinding::Mismatch` (the core's
//! `fault(robot_mismatch)`) carrying both values.
//!
//! Why the TCP: a config naming the wrong generation (`ur10` on a UR10e: the dashboard
//! answers `UR10` for both) or a tool the config does not know gives the core wrong link
//! capsules. The controller computes `actual_TCP_pose` with its own kinematics and its TCP
//! offset; cellguard computes FK(`actual_q`) with the configured model and
//! `tcp_offset_m`. Both from the same sample, so the arm's motion cancels out.

use crate::core::RobotFinding;
use crate::kinematics::{RobotModel, ur_to_pose};
use crate::protocol::rtde::ControllerVersion;

use nalgebra::{Isometry3, Translation3, UnitQuaternion};

/// Largest distance between FK(q)·tool and `actual_TCP_pose` that still counts as the same
/// robot and tool (issue 10: 5 mm). The calibrated kinematics of a real arm differ from the
/// published DH parameters by well under a millimetre at the flange.
pub const TCP_TOLERANCE_M: f64 = 0.005;

/// Controller major versions: 3 (CB3), 5 (e-Series), 10 (PolyScope X).
pub const CONTROLLER_MAJORS: [u32; 3] = [3, 5, 10];

/// `get robot model` against `[robot] model`. UR answers the family without the e-Series
/// suffix (`UR10` for ur10 and ur10e), so the generation is not told apart here (the TCP
/// check does). A reply that is not a model name (an old controller) is `None`: not compared.
pub fn model_finding(config_model: &str, reply: &str) -> Option<RobotFinding> {
    let reply = reply.trim();
    if !reply.starts_with("UR") {
        return None;
    }
    let expected = config_model.trim_end_matches('e').to_uppercase();
    (reply != expected).then(|| RobotFinding::Mismatch {
        what: "model".to_owned(),
        config: config_model.to_owned(),
        robot: reply.to_owned(),
    })
}

/// The controller's major version (RTDE `get_urcontrol_version`) against
/// `[robot] controller_major`; `None` in the config compares nothing.
pub fn controller_finding(
    expected_major: Option<u32>,
    actual: &ControllerVersion,
) -> Option<RobotFinding> {
    let expected = expected_major?;
    (actual.major != expected).then(|| RobotFinding::Mismatch {
        what: "controller".to_owned(),
        config: format!("{expected}.x"),
        robot: actual.to_string(),
    })
}

/// The TCP check: the configured model with the configured tool offset.
#[derive(Debug, Clone, PartialEq)]
pub struct TcpCheck {
    model: RobotModel,
}

impl TcpCheck {
    /// `model` by name (validated by the config) with the TCP `offset_m` on the flange (the
    /// pendant's TCP; its rotation does not move the TCP's position, so it is not needed).
    /// `None` for an unknown model name.
    pub fn new(model: &str, offset_m: [f64; 3]) -> Option<TcpCheck> {
        let tool = Isometry3::from_parts(
            Translation3::new(offset_m[0], offset_m[1], offset_m[2]),
            UnitQuaternion::identity(),
        );
        Some(TcpCheck {
            model: RobotModel::by_name(model)?.with_tcp(tool),
        })
    }

    /// One sample: `None` when FK(`q`)·tool is within [`TCP_TOLERANCE_M`] of the reported
    /// `actual_TCP_pose`, else the mismatch with both positions (m) and the distance.
    /// Callers skip non-finite samples (the core faults on those as implausible).
    pub fn check(&self, q: &[f64; 6], reported: &[f64; 6]) -> Option<RobotFinding> {
        let expected = self.model.fk(q).tcp.translation.vector;
        let robot = ur_to_pose(reported).translation.vector;
        let distance = (expected - robot).norm();
        // `!(d <= tol)`: a NaN distance is a mismatch, never a pass.
        if distance <= TCP_TOLERANCE_M {
            return None;
        }
        let xyz = |v: &nalgebra::Vector3<f64>| format!("[{:.4}, {:.4}, {:.4}] m", v.x, v.y, v.z);
        Some(RobotFinding::Mismatch {
            what: "tcp".to_owned(),
            config: format!("FK(q)·tcp_offset_m {}", xyz(&expected)),
            robot: format!(
                "actual_TCP_pose {} ({:.1} mm apart)",
                xyz(&robot),
                distance * 1000.0
            ),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::pose_to_ur;

    const Q: [f64; 6] = [0.3, -1.2, 1.4, -1.7, -1.57, 0.2];

    fn v(major: u32, minor: u32) -> ControllerVersion {
        ControllerVersion {
            major,
            minor,
            bugfix: 0,
            build: 1,
        }
    }

    #[test]
    fn the_model_compares_the_family_and_skips_replies_without_a_name() {
        assert_eq!(model_finding("ur10", "UR10"), None);
        assert_eq!(model_finding("ur10e", "UR10"), None, "UR drops the e");
        assert_eq!(
            model_finding("ur10", "UR5\n"),
            Some(RobotFinding::Mismatch {
                what: "model".into(),
                config: "ur10".into(),
                robot: "UR5".into(),
            })
        );
        assert_eq!(
            model_finding("ur10", "could not understand: 'get robot model'"),
            None
        );
    }

    #[test]
    fn the_controller_major_is_compared_only_when_configured() {
        assert_eq!(controller_finding(None, &v(3, 15)), None);
        assert_eq!(controller_finding(Some(5), &v(5, 11)), None);
        assert_eq!(
            controller_finding(Some(5), &v(3, 15)),
            Some(RobotFinding::Mismatch {
                what: "controller".into(),
                config: "5.x".into(),
                robot: "3.15.0.1".into(),
            })
        );
    }

    #[test]
    fn the_tcp_passes_within_5_mm_and_names_both_positions_beyond() {
        let ur10 = RobotModel::by_name("ur10").unwrap();
        let flange = pose_to_ur(&ur10.fk(&Q).tcp);
        let check = TcpCheck::new("ur10", [0.0; 3]).unwrap();
        assert_eq!(check.check(&Q, &flange), None);
        let mut near = flange;
        near[2] += 0.004;
        assert_eq!(check.check(&Q, &near), None, "4 mm is the same robot");
        near[2] += 0.002;
        let Some(RobotFinding::Mismatch {
            what,
            config,
            robot,
        }) = check.check(&Q, &near)
        else {
            panic!("6 mm passed");
        };
        assert_eq!(what, "tcp");
        assert!(config.starts_with("FK(q)·tcp_offset_m ["), "{config}");
        assert!(robot.contains("(6.0 mm apart)"), "{robot}");
    }

    #[test]
    fn a_tool_the_config_does_not_know_and_the_wrong_generation_are_mismatches() {
        let ur10 = RobotModel::by_name("ur10").unwrap();
        let flange = pose_to_ur(&ur10.fk(&Q).tcp);
        // The controller knows a 10 cm tool; the config says none, then says it.
        let tooled = ur10.clone().with_tcp(Isometry3::translation(0.0, 0.0, 0.1));
        let reported = pose_to_ur(&tooled.fk(&Q).tcp);
        assert!(
            TcpCheck::new("ur10", [0.0; 3])
                .unwrap()
                .check(&Q, &reported)
                .is_some()
        );
        assert_eq!(
            TcpCheck::new("ur10", [0.0, 0.0, 0.1])
                .unwrap()
                .check(&Q, &reported),
            None
        );
        // A ur10 config on a UR10e (the dashboard cannot tell them apart).
        let ur10e = RobotModel::by_name("ur10e").unwrap();
        let e_flange = pose_to_ur(&ur10e.fk(&Q).tcp);
        assert!(
            TcpCheck::new("ur10", [0.0; 3])
                .unwrap()
                .check(&Q, &e_flange)
                .is_some()
        );
        assert_eq!(
            TcpCheck::new("ur10", [0.0; 3]).unwrap().check(&Q, &flange),
            None
        );
    }

    #[test]
    fn non_finite_values_never_pass() {
        let check = TcpCheck::new("ur10", [0.0; 3]).unwrap();
        let mut q = Q;
        q[1] = f64::NAN;
        assert!(check.check(&q, &[0.5, 0.1, 0.3, 0.0, 0.0, 0.0]).is_some());
        assert!(check.check(&Q, &[f64::NAN; 6]).is_some());
    }
}
