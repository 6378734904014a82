//! `[safety.restart]`: after which stops motion may resume by itself (`auto`) and after which only an operator reset releases it (`manual`), per cause class.
//!
//! Hazard: an unexpected start (IEC 60204-1 §7.5, ISO 13849-1 §5.2.3). Every cause that stops
//! the robot belongs to one [`RestartClass`]; the class's policy decides how its latch is
//! released. The daemon's own start is a class too: after every start the robot stays in
//! `startup` until an operator start, unless `daemon_start = "auto"`.
//!
//! Like every safety limit, no key has a default: the file must say it. `auto` is refused for
//! `implausible_data` (a tracking or robot-state error is not "a person who left") and for
//! `stop_not_effective` (the robot did not stop when told: a person must look).

use serde::{Deserialize, Serialize};

use crate::config_problem::{self, ConfigProblem, key_path};

use super::config::ResetPolicy;
use super::state::Cause;

/// `[safety.restart]` as written.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RestartRaw {
    /// After the daemon starts (boot, `systemctl start`, a crash and systemd's restart).
    pub daemon_start: Option<String>,
    /// After a monitored stop (someone inside the stop or protective distance).
    pub monitored_stop: Option<String>,
    /// After a pose stop (a raised hand).
    pub pose_stop: Option<String>,
    /// After a camera fault (a required camera stale, no fresh camera).
    pub camera_fault: Option<String>,
    /// After a robot fault (robot state stale, link down, the reset button stuck).
    pub robot_fault: Option<String>,
    /// After implausible data (a teleport, joint angles out of limits, ...). `manual` only.
    pub implausible_data: Option<String>,
    /// After a stop that the robot did not carry out. `manual` only.
    pub stop_not_effective: Option<String>,
}

/// A class of stop causes with one restart policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RestartClass {
    /// The daemon (re)started.
    DaemonStart,
    /// A person inside the stop or protective distance.
    MonitoredStop,
    /// A raised hand.
    PoseStop,
    /// Camera data missing or stale.
    CameraFault,
    /// Robot data missing or stale, the link down, a stuck reset button.
    RobotFault,
    /// Data that cannot be real.
    ImplausibleData,
    /// The robot kept moving after a stop.
    StopNotEffective,
}

impl RestartClass {
    /// Every class, in the order of `[safety.restart]`.
    pub const ALL: [RestartClass; 7] = [
        RestartClass::DaemonStart,
        RestartClass::MonitoredStop,
        RestartClass::PoseStop,
        RestartClass::CameraFault,
        RestartClass::RobotFault,
        RestartClass::ImplausibleData,
        RestartClass::StopNotEffective,
    ];

    /// The `[safety.restart]` key.
    pub fn as_str(self) -> &'static str {
        match self {
            RestartClass::DaemonStart => "daemon_start",
            RestartClass::MonitoredStop => "monitored_stop",
            RestartClass::PoseStop => "pose_stop",
            RestartClass::CameraFault => "camera_fault",
            RestartClass::RobotFault => "robot_fault",
            RestartClass::ImplausibleData => "implausible_data",
            RestartClass::StopNotEffective => "stop_not_effective",
        }
    }

    /// Whether `auto` is refused for this class.
    pub fn manual_only(self) -> bool {
        matches!(
            self,
            RestartClass::ImplausibleData | RestartClass::StopNotEffective
        )
    }

    /// The class of a stop cause. Exhaustive on purpose: a new cause must be classified.
    pub fn of(cause: &Cause) -> RestartClass {
        match cause {
            Cause::SeparationBelowStopDistance | Cause::SeparationBelowProtectiveDistance => {
                RestartClass::MonitoredStop
            }
            Cause::HandAboveHead { .. } | Cause::HandAboveAbsoluteHeight { .. } => {
                RestartClass::PoseStop
            }
            Cause::CameraStale { .. } | Cause::NoFreshCamera => RestartClass::CameraFault,
            Cause::RobotStateStale
            | Cause::RobotLinkDown
            | Cause::ResetInputStuck
            | Cause::SliderNotEffective { .. }
            | Cause::CommandRefused { .. }
            | Cause::RobotNotInRemoteControl
            | Cause::RobotProgramEnded { .. }
            | Cause::ProgramNotEffective { .. }
            | Cause::RobotMismatch { .. } => RestartClass::RobotFault,
            Cause::ImplausibleCamera { .. } | Cause::ImplausibleRobot { .. } => {
                RestartClass::ImplausibleData
            }
            // The daemon is ending, or what it held before it ended is unknown: both are
            // about the daemon's start (and a lost state file always needs a reset).
            Cause::StopNotEffective => RestartClass::StopNotEffective,
            Cause::Shutdown | Cause::LatchStateLost => RestartClass::DaemonStart,
        }
    }
}

/// Validated `[safety.restart]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct RestartPolicy {
    /// `daemon_start`.
    pub daemon_start: ResetPolicy,
    /// `monitored_stop`.
    pub monitored_stop: ResetPolicy,
    /// `pose_stop`.
    pub pose_stop: ResetPolicy,
    /// `camera_fault`.
    pub camera_fault: ResetPolicy,
    /// `robot_fault`.
    pub robot_fault: ResetPolicy,
    /// `implausible_data` (always `Manual` once validated).
    pub implausible_data: ResetPolicy,
    /// `stop_not_effective` (always `Manual` once validated).
    pub stop_not_effective: ResetPolicy,
}

impl RestartPolicy {
    /// Every class manual: the strictest policy.
    pub const MANUAL: RestartPolicy = RestartPolicy {
        daemon_start: ResetPolicy::Manual,
        monitored_stop: ResetPolicy::Manual,
        pose_stop: ResetPolicy::Manual,
        camera_fault: ResetPolicy::Manual,
        robot_fault: ResetPolicy::Manual,
        implausible_data: ResetPolicy::Manual,
        stop_not_effective: ResetPolicy::Manual,
    };

    /// The policy of `class`.
    pub fn of(&self, class: RestartClass) -> ResetPolicy {
        match class {
            RestartClass::DaemonStart => self.daemon_start,
            RestartClass::MonitoredStop => self.monitored_stop,
            RestartClass::PoseStop => self.pose_stop,
            RestartClass::CameraFault => self.camera_fault,
            RestartClass::RobotFault => self.robot_fault,
            RestartClass::ImplausibleData => self.implausible_data,
            RestartClass::StopNotEffective => self.stop_not_effective,
        }
    }

    /// The policy for a stop with `cause`.
    pub fn for_cause(&self, cause: &Cause) -> ResetPolicy {
        self.of(RestartClass::of(cause))
    }

    fn slot(&mut self, class: RestartClass) -> &mut ResetPolicy {
        match class {
            RestartClass::DaemonStart => &mut self.daemon_start,
            RestartClass::MonitoredStop => &mut self.monitored_stop,
            RestartClass::PoseStop => &mut self.pose_stop,
            RestartClass::CameraFault => &mut self.camera_fault,
            RestartClass::RobotFault => &mut self.robot_fault,
            RestartClass::ImplausibleData => &mut self.implausible_data,
            RestartClass::StopNotEffective => &mut self.stop_not_effective,
        }
    }

    /// Class by class, `manual` wins (the merge of a config change).
    pub fn strictest(a: &RestartPolicy, b: &RestartPolicy) -> RestartPolicy {
        let mut out = *a;
        for class in RestartClass::ALL {
            if b.of(class) == ResetPolicy::Manual {
                *out.slot(class) = ResetPolicy::Manual;
            }
        }
        out
    }

    /// The classes `new` releases automatically although `self` does not (a loosening).
    pub fn loosened_in(&self, new: &RestartPolicy) -> Vec<RestartClass> {
        RestartClass::ALL
            .into_iter()
            .filter(|c| self.of(*c) == ResetPolicy::Manual && new.of(*c) == ResetPolicy::Auto)
            .collect()
    }
}

/// Validates `[safety.restart]` (the section and every key are required).
pub fn validate(
    raw: Option<&RestartRaw>,
    path: &str,
    problems: &mut Vec<ConfigProblem>,
) -> Option<RestartPolicy> {
    let path = key_path(path, "restart");
    let Some(raw) = raw else {
        problems.push(ConfigProblem::new(
            path,
            "missing (the restart policy has no default: set daemon_start, monitored_stop, pose_stop, camera_fault, robot_fault, implausible_data and stop_not_effective to \"manual\" or \"auto\")",
        ));
        return None;
    };
    let mut policy = RestartPolicy::MANUAL;
    let mut ok = true;
    for class in RestartClass::ALL {
        let value = match class {
            RestartClass::DaemonStart => &raw.daemon_start,
            RestartClass::MonitoredStop => &raw.monitored_stop,
            RestartClass::PoseStop => &raw.pose_stop,
            RestartClass::CameraFault => &raw.camera_fault,
            RestartClass::RobotFault => &raw.robot_fault,
            RestartClass::ImplausibleData => &raw.implausible_data,
            RestartClass::StopNotEffective => &raw.stop_not_effective,
        };
        let key = key_path(&path, class.as_str());
        let parsed = match value.as_deref() {
            Some("manual") => ResetPolicy::Manual,
            Some("auto") if class.manual_only() => {
                problems.push(ConfigProblem::new(
                    key,
                    "\"auto\" is not allowed: this stop is released only by an operator reset (\"manual\")",
                ));
                ok = false;
                continue;
            }
            Some("auto") => ResetPolicy::Auto,
            Some(other) => {
                problems.push(ConfigProblem::new(
                    key,
                    format!("{other:?} is not a restart policy (expected \"manual\" or \"auto\")"),
                ));
                ok = false;
                continue;
            }
            None => {
                config_problem::check(
                    false,
                    &key,
                    "missing (the restart policy has no default)",
                    problems,
                );
                ok = false;
                continue;
            }
        };
        *policy.slot(class) = parsed;
    }
    ok.then_some(policy)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn raw(value: &str) -> RestartRaw {
        let v = Some(value.to_owned());
        RestartRaw {
            daemon_start: v.clone(),
            monitored_stop: v.clone(),
            pose_stop: v.clone(),
            camera_fault: v.clone(),
            robot_fault: v.clone(),
            implausible_data: Some("manual".to_owned()),
            stop_not_effective: Some("manual".to_owned()),
        }
    }

    #[test]
    fn every_key_is_required_and_auto_is_refused_where_a_person_must_look() {
        let mut problems = Vec::new();
        assert_eq!(validate(None, "safety", &mut problems), None);
        assert!(
            problems[0]
                .to_string()
                .starts_with("safety.restart: missing")
        );

        let mut problems = Vec::new();
        let mut r = raw("auto");
        r.camera_fault = None;
        assert_eq!(validate(Some(&r), "safety", &mut problems), None);
        assert_eq!(problems.len(), 1, "{problems:?}");
        assert!(
            problems[0]
                .to_string()
                .starts_with("safety.restart.camera_fault: missing")
        );

        for class in ["implausible_data", "stop_not_effective"] {
            let mut problems = Vec::new();
            let mut r = raw("manual");
            match class {
                "implausible_data" => r.implausible_data = Some("auto".into()),
                _ => r.stop_not_effective = Some("auto".into()),
            }
            assert_eq!(validate(Some(&r), "safety", &mut problems), None);
            assert!(
                problems[0]
                    .to_string()
                    .starts_with(&format!("safety.restart.{class}: \"auto\" is not allowed")),
                "{problems:?}"
            );
        }

        let mut problems = Vec::new();
        let policy = validate(Some(&raw("auto")), "safety", &mut problems).expect("valid");
        assert!(problems.is_empty());
        assert_eq!(policy.daemon_start, ResetPolicy::Auto);
        assert_eq!(policy.implausible_data, ResetPolicy::Manual);
    }

    #[test]
    fn manual_wins_class_by_class_and_loosening_is_named() {
        let mut problems = Vec::new();
        let auto = validate(Some(&raw("auto")), "safety", &mut problems).expect("valid");
        let manual = RestartPolicy::MANUAL;
        assert_eq!(RestartPolicy::strictest(&auto, &manual), manual);
        assert_eq!(RestartPolicy::strictest(&manual, &auto), manual);
        assert_eq!(
            manual.loosened_in(&auto),
            vec![
                RestartClass::DaemonStart,
                RestartClass::MonitoredStop,
                RestartClass::PoseStop,
                RestartClass::CameraFault,
                RestartClass::RobotFault,
            ]
        );
        assert!(auto.loosened_in(&manual).is_empty());
    }

    #[test]
    fn every_cause_has_a_class() {
        let c = Cause::HandAboveHead {
            camera_id: "cam0".into(),
            body_id: 1,
        };
        assert_eq!(RestartClass::of(&c), RestartClass::PoseStop);
        assert_eq!(
            RestartClass::of(&Cause::NoFreshCamera),
            RestartClass::CameraFault
        );
    }
}
