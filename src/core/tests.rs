//! Unit tests of the controller's basic contract; the behaviour is covered by the scenario
//! transcripts (`tests/scenarios/`) and the property tests (`src/core/props.rs`).

use std::time::Duration;

use super::Controller;
use super::config::{self, CameraRequirement, CoreConfig, SafetyConfigRaw};
use super::input::{Body, CameraObservation, Input, Joint, JointSet, RobotStatus};
use super::output::{Output, RobotCommand};
use super::time::Time;
use crate::geometry::{GeometryConfig, HumanModel, RobotGeometry};
use crate::kinematics::RobotModel;

pub(crate) const SAFETY_TOML: &str = r#"
law = "zones"
resume_hysteresis_m = 0.1
resume_delay_ms = 500
speed_ramp_per_s = 0.5
min_speed_fraction = 0.05
stop_deceleration_rad_s2 = 3.0
robot_state_timeout_ms = 100
max_human_speed_mps = 5.0
[zones]
stop_distance_m = 1.0
slow_distance_m = 2.0
[pose_stop]
enabled = true
hand_above_head_margin_m = 0.1
hold_time_ms = 300
[restart]
daemon_start = "auto"
monitored_stop = "auto"
pose_stop = "manual"
camera_fault = "auto"
robot_fault = "auto"
implausible_data = "manual"
stop_not_effective = "manual"
"#;

pub(crate) fn core_config(safety_toml: &str) -> CoreConfig {
    let raw: SafetyConfigRaw = toml::from_str(safety_toml).unwrap_or_else(|e| panic!("{e}"));
    let mut problems = Vec::new();
    let safety = config::validate(&raw, "safety", &mut problems);
    assert!(problems.is_empty(), "{problems:?}");
    CoreConfig::compose(
        safety.unwrap_or_else(|| panic!("no config")),
        RobotModel::by_name("ur10").unwrap_or_else(|| panic!("no ur10")),
        &GeometryConfig {
            robot: RobotGeometry::example_ur10(),
            human: HumanModel::example(),
        },
        vec![CameraRequirement {
            id: "cam0".into(),
            required: true,
            timeout: Duration::from_millis(100),
            view: None,
            clears_ghosts: false,
        }],
        Some(0.05),
    )
}

/// A standing person as a vertical column of joints at (x, y); hands at 1.0 m, head at 1.7 m.
pub(crate) fn standing(id: u64, x: f64, y: f64, hand_raised: bool) -> Body {
    let mut joints: Vec<Option<Joint>> = (0..25)
        .map(|i| {
            Some(Joint {
                position: [x, y, 0.1 + 1.2 * (i as f64 / 24.0)],
                confidence: 1.0,
            })
        })
        .collect();
    joints[3] = Some(Joint {
        position: [x, y, 1.7],
        confidence: 1.0,
    });
    for k in JointSet::KinectV2_25.hand_joints() {
        let z = if hand_raised && *k == 23 { 2.0 } else { 1.0 };
        joints[*k] = Some(Joint {
            position: [x, y, z],
            confidence: 1.0,
        });
    }
    Body { id, joints }
}

pub(crate) fn frame(seq: u64, t: Time, bodies: Vec<Body>) -> Input {
    Input::Camera(CameraObservation {
        camera_id: "cam0".into(),
        epoch: 0,
        seq,
        t_capture: t,
        joint_set: JointSet::KinectV2_25,
        bodies,
    })
}

pub(crate) fn robot() -> Input {
    Input::RobotStatus(RobotStatus {
        q: [0.0, -1.57, 1.57, -1.57, -1.57, 0.0],
        qd: [0.0; 6],
        tcp_pose: [0.0; 6],
        speed_scaling: 1.0,
        target_speed_fraction: 1.0,
        robot_mode: 7,
        safety_mode: 1,
        runtime_state: 2,
        controller_time_s: 0.0,
        reset_input: None,
    })
}

fn drain(c: &mut Controller) -> Vec<Output> {
    std::iter::from_fn(|| c.poll_output()).collect()
}

#[test]
fn starts_stopped_and_moves_only_once_inputs_are_fresh() {
    let mut c = Controller::new(core_config(SAFETY_TOML), Time::ZERO);
    let first = drain(&mut c);
    assert!(
        matches!(first.as_slice(), [Output::Robot(RobotCommand::Stop { .. })]),
        "{first:?}"
    );
    c.handle_input(Time::from_millis(10), robot());
    assert_eq!(c.state().name(), "startup");
    c.handle_input(
        Time::from_millis(20),
        frame(1, Time::from_millis(15), vec![]),
    );
    assert_eq!(c.state().name(), "normal");
    let out = drain(&mut c);
    assert!(
        out.contains(&Output::Robot(RobotCommand::Resume)),
        "{out:?}"
    );
}

#[test]
fn silent_camera_faults_at_its_deadline() {
    let mut c = Controller::new(core_config(SAFETY_TOML), Time::ZERO);
    c.handle_input(Time::from_millis(10), robot());
    c.handle_input(
        Time::from_millis(20),
        frame(1, Time::from_millis(20), vec![]),
    );
    drain(&mut c);
    c.handle_input(Time::from_millis(60), robot());
    // Ramp ticks come first; the camera deadline is 20 ms capture + 100 ms timeout.
    let mut last = Time::ZERO;
    while let Some(t) = c.poll_timeout().filter(|t| *t <= Time::from_millis(120)) {
        assert_eq!(
            c.state().name(),
            "normal",
            "stale before its deadline at {t:?}"
        );
        c.handle_timeout(t);
        last = t;
    }
    assert_eq!(last, Time::from_millis(120));
    assert_eq!(c.state().name(), "fault");
    let snap = c.snapshot();
    assert_eq!(snap.cause.as_deref(), Some("camera_stale(cam0)"));
}

#[test]
fn shutdown_ends_with_a_stop_and_silences_the_core() {
    let mut c = Controller::new(core_config(SAFETY_TOML), Time::ZERO);
    c.handle_input(Time::from_millis(10), robot());
    c.handle_input(
        Time::from_millis(20),
        frame(1, Time::from_millis(20), vec![]),
    );
    c.handle_input(Time::from_millis(30), Input::ShutdownRequested);
    c.handle_input(
        Time::from_millis(40),
        frame(2, Time::from_millis(40), vec![]),
    );
    let out = drain(&mut c);
    assert!(
        matches!(out.last(), Some(Output::Robot(RobotCommand::Stop { .. }))),
        "{out:?}"
    );
    assert_eq!(c.poll_timeout(), None);
}

#[test]
fn person_inside_stop_distance_stops() {
    let mut c = Controller::new(core_config(SAFETY_TOML), Time::ZERO);
    c.handle_input(Time::from_millis(10), robot());
    c.handle_input(
        Time::from_millis(20),
        frame(1, Time::from_millis(20), vec![standing(1, 3.0, 0.0, false)]),
    );
    assert_eq!(c.state().name(), "normal");
    c.handle_input(
        Time::from_millis(50),
        frame(2, Time::from_millis(50), vec![standing(1, 3.0, 0.0, false)]),
    );
    c.handle_input(Time::from_millis(80), robot());
    c.handle_input(
        Time::from_millis(90),
        frame(3, Time::from_millis(90), vec![standing(2, 1.2, 0.0, false)]),
    );
    assert_eq!(
        c.state().name(),
        "monitored_stop",
        "{:?}",
        c.snapshot().min_separation_m
    );
}

#[test]
fn reduced_speed_names_what_limits_the_speed() {
    let mut c = Controller::new(core_config(SAFETY_TOML), Time::ZERO);
    let mut out = Vec::new();
    // Walk in 2 cm per 20 ms frame (1 m/s) until the slow zone.
    let mut x = 3.0;
    for seq in 1..100u64 {
        let t = Time::from_millis(20 * seq);
        c.handle_input(t, robot());
        c.handle_input(t, frame(seq, t, vec![standing(1, x, 0.0, false)]));
        out.extend(drain(&mut c));
        if c.state().name() == "reduced_speed" {
            break;
        }
        x -= 0.02;
    }
    assert_eq!(c.state().name(), "reduced_speed");
    let snap = c.snapshot();
    assert_eq!(snap.cause.as_deref(), Some("separation_in_slow_zone"));
    assert_eq!(snap.cause_kind.as_deref(), Some("separation_in_slow_zone"));
    assert!(
        out.iter().any(|o| matches!(
            o,
            Output::StateChanged {
                limit: Some(super::SpeedLimit::SeparationInSlowZone),
                cause: None,
                ..
            }
        )),
        "{out:?}"
    );
}

#[test]
fn a_robot_finding_faults_with_its_details_until_cleared_for_the_resume_delay() {
    use super::input::RobotFinding;
    let mut c = Controller::new(core_config(SAFETY_TOML), Time::ZERO);
    // Before the first start: the cell does not start, and says why.
    c.handle_input(
        Time::from_millis(5),
        Input::RobotFindings(vec![RobotFinding::NotInRemoteControl]),
    );
    c.handle_input(Time::from_millis(10), robot());
    c.handle_input(
        Time::from_millis(20),
        frame(1, Time::from_millis(20), vec![]),
    );
    assert_eq!(c.state().name(), "fault");
    assert_eq!(
        c.snapshot().cause.as_deref(),
        Some("robot_not_in_remote_control")
    );
    let refused = RobotFinding::CommandRefused {
        command: "pause".into(),
        reply: "Failed to execute: pause".into(),
    };
    c.handle_input(Time::from_millis(30), Input::RobotFindings(vec![refused]));
    assert_eq!(
        c.snapshot().cause.as_deref(),
        Some("command_refused(pause: \"Failed to execute: pause\")")
    );
    let out = drain(&mut c);
    assert!(
        !out.contains(&Output::Robot(RobotCommand::Resume)),
        "{out:?}"
    );
    // Cleared: the fault holds for the resume delay (500 ms) of fresh evidence, then starts.
    c.handle_input(Time::from_millis(40), Input::RobotFindings(vec![]));
    let mut t = 40;
    let mut seq = 2;
    while t < 700 {
        t += 20;
        seq += 1;
        c.handle_input(Time::from_millis(t), robot());
        c.handle_input(
            Time::from_millis(t),
            frame(seq, Time::from_millis(t), vec![]),
        );
        if t < 520 {
            assert_eq!(c.state().name(), "fault", "at {t} ms");
        }
    }
    assert_eq!(c.state().name(), "normal");
    // A link loss forgets what the link found (the next session checks again).
    c.handle_input(
        Time::from_millis(720),
        Input::RobotFindings(vec![RobotFinding::SliderNotEffective {
            commanded: "0.05".into(),
            reported: "1".into(),
        }]),
    );
    assert_eq!(
        c.snapshot().cause.as_deref(),
        Some("slider_not_effective(commanded 0.05, robot 1)")
    );
    c.handle_input(Time::from_millis(730), Input::RobotLinkDown);
    assert_eq!(c.snapshot().cause.as_deref(), Some("robot_link_down"));
}

/// Issue 12: an operator reset clears the persons the tracker lost only with the cell in view
/// (every required camera fresh); with the camera stale the ghost stays.
#[test]
fn an_operator_reset_clears_ghosts_only_with_the_cell_in_view() {
    let mut c = Controller::new(core_config(SAFETY_TOML), Time::ZERO);
    c.handle_input(Time::from_millis(10), robot());
    c.handle_input(
        Time::from_millis(20),
        frame(1, Time::from_millis(20), vec![standing(1, 1.5, 0.0, false)]),
    );
    c.handle_input(
        Time::from_millis(40),
        frame(2, Time::from_millis(40), vec![]),
    );
    assert_eq!(c.snapshot().ghosts.len(), 1, "the lost body is a ghost");
    // The camera is stale (timeout 100 ms): the cell is not in view, the ghost stays.
    c.handle_input(Time::from_millis(300), robot());
    c.handle_input(Time::from_millis(300), Input::OperatorReset);
    assert_eq!(
        c.snapshot().ghosts.len(),
        1,
        "a reset without the cell in view cleared a ghost"
    );
    // Fresh again and still empty: the reset now clears it.
    c.handle_input(
        Time::from_millis(320),
        frame(3, Time::from_millis(320), vec![]),
    );
    assert_eq!(
        c.snapshot().ghosts.len(),
        1,
        "an empty frame is no evidence"
    );
    c.handle_input(Time::from_millis(330), Input::OperatorReset);
    assert!(
        c.snapshot().ghosts.is_empty(),
        "a reset with the cell in view kept a ghost"
    );
    drain(&mut c);
}

/// A robot report at `t` ms (controller time = core time) with joint 0 at `qd0` rad/s.
fn robot_at(t: u64, qd0: f64) -> Input {
    let Input::RobotStatus(mut s) = robot() else {
        unreachable!("robot() is a status")
    };
    s.qd[0] = qd0;
    s.controller_time_s = t as f64 / 1e3;
    Input::RobotStatus(s)
}

/// A stop that did not bite needs an operator (`stop_not_effective = "manual"`), also when the
/// robot state goes stale after it: the fault latch keeps the cause that needs the reset instead
/// of following the later, automatically released one, so fresh data alone never restarts it.
#[test]
fn a_stop_not_effective_latch_stays_manual_when_a_later_cause_is_automatic() {
    let mut c = Controller::new(core_config(SAFETY_TOML), Time::ZERO);
    let person = || vec![standing(1, 0.5, 0.0, false)];
    c.handle_input(Time::from_millis(10), robot_at(10, 0.0));
    c.handle_input(
        Time::from_millis(20),
        frame(1, Time::from_millis(20), vec![]),
    );
    assert_eq!(c.state().name(), "normal");
    let mut seq = 1;
    let mut feed = |c: &mut Controller, t: u64, qd0: Option<f64>, bodies: Vec<Body>| {
        seq += 1;
        if let Some(v) = qd0 {
            c.handle_input(Time::from_millis(t), robot_at(t, v));
        }
        c.handle_input(
            Time::from_millis(t),
            frame(seq, Time::from_millis(t), bodies),
        );
    };
    // Someone close: monitored_stop, the arm standing still.
    for t in (40..=440).step_by(20) {
        feed(&mut c, t, Some(0.0), person());
    }
    assert_eq!(c.state().name(), "monitored_stop");
    // They leave; the arm moves while the stop is held: the stop is not effective.
    feed(&mut c, 460, Some(1.0), vec![]);
    assert_eq!(c.snapshot().cause.as_deref(), Some("stop_not_effective"));
    // It stands still again, then its reports stop coming for 300 ms (robot state stale).
    feed(&mut c, 480, Some(0.0), vec![]);
    for t in (500..=780).step_by(20) {
        feed(&mut c, t, None, vec![]);
    }
    assert_eq!(c.state().name(), "fault");
    // Everything fresh and clear for far longer than the resume delay: still latched.
    for t in (800..=3000).step_by(20) {
        feed(&mut c, t, Some(0.0), vec![]);
    }
    assert_eq!(c.state().name(), "fault");
    assert_eq!(c.snapshot().cause.as_deref(), Some("stop_not_effective"));
    // The operator's reset releases it.
    c.handle_input(Time::from_millis(3010), Input::OperatorReset);
    for t in (3020..=3700).step_by(20) {
        feed(&mut c, t, Some(0.0), vec![]);
    }
    assert_eq!(c.state().name(), "normal");
}

#[test]
fn a_foreign_motion_the_link_finds_while_stopped_is_stop_not_effective_until_a_reset() {
    use super::input::RobotFinding;
    use super::output::Alarm;
    use super::state::Cause;
    let mut c = Controller::new(core_config(SAFETY_TOML), Time::ZERO);
    c.handle_input(Time::from_millis(10), robot());
    c.handle_input(
        Time::from_millis(20),
        frame(1, Time::from_millis(20), vec![standing(1, 0.3, 0.0, false)]),
    );
    assert_eq!(c.state().name(), "monitored_stop");
    drain(&mut c);
    // The link saw a program play after the stop had taken effect; listed after another
    // finding, it still names the cause (the hazard first).
    let foreign = RobotFinding::ForeignMotion {
        program: "unknown (RTDE reports no program name)".into(),
        seen: "runtime_state PLAYING".into(),
    };
    let mismatch = RobotFinding::Mismatch {
        what: "model".into(),
        config: "ur10".into(),
        robot: "UR5".into(),
    };
    c.handle_input(
        Time::from_millis(30),
        Input::RobotFindings(vec![mismatch, foreign]),
    );
    assert_eq!(c.state().name(), "fault");
    assert_eq!(c.snapshot().cause.as_deref(), Some("stop_not_effective"));
    let out = drain(&mut c);
    assert!(
        out.contains(&Output::Alarm(Alarm::Fault(Cause::StopNotEffective))),
        "{out:?}"
    );
    // The ladder stopped it and the finding clears; the person left: the fault holds
    // (stop_not_effective is manual only) until an operator reset.
    c.handle_input(Time::from_millis(40), Input::RobotFindings(vec![]));
    let mut t = 40;
    let mut seq = 1;
    while t < 1500 {
        t += 20;
        seq += 1;
        c.handle_input(Time::from_millis(t), robot());
        c.handle_input(
            Time::from_millis(t),
            frame(seq, Time::from_millis(t), vec![]),
        );
        assert_eq!(c.state().name(), "fault", "at {t} ms");
    }
    assert!(
        !drain(&mut c).contains(&Output::Robot(RobotCommand::Resume)),
        "resumed without a reset"
    );
    c.handle_input(Time::from_millis(t), Input::OperatorReset);
    c.handle_input(Time::from_millis(t + 20), robot());
    c.handle_input(
        Time::from_millis(t + 20),
        frame(seq + 1, Time::from_millis(t + 20), vec![]),
    );
    assert_ne!(c.state().name(), "fault", "a reset releases it");
}

/// Ghost rule (c) in the controller: a depth frame that sees a ghost's region free drops it
/// only from a camera the config lets clear ghosts, and only when the frame is accepted and
/// fresh.
#[test]
fn depth_free_space_drops_a_ghost_only_from_an_opted_in_camera_and_a_fresh_frame() {
    use crate::core::PointCloudObservation;
    use crate::perception::extrinsics::Extrinsics;
    use crate::perception::range_image::RangeImage;
    // A Kinect at (4, 0, 1.2) m looking along -x, 3 m from the person; every ray returns from
    // a wall 4.5 m away.
    let pose = Extrinsics::from_euler_xyz_deg([4.0, 0.0, 1.2], 0.0, -90.0, 90.0)
        .unwrap_or_else(|e| panic!("{e}"));
    let k = crate::protocol::sensor::Intrinsics {
        fx: 365.46 / 16.0,
        fy: 365.46 / 16.0,
        cx: 254.88 / 16.0,
        cy: 205.40 / 16.0,
    };
    let clear = RangeImage::filled(&pose, &k, 32, 26, 4500);
    let cloud = |seq: u64, t_ms: u64| {
        Input::PointCloud(PointCloudObservation {
            camera_id: "cam0".into(),
            epoch: 0,
            seq,
            t_capture: Time::from_millis(t_ms),
            points: Vec::new(),
            free_space: Some(Box::new(clear.clone())),
        })
    };
    let lost = |opted_in: bool| {
        let mut cfg = core_config(SAFETY_TOML);
        cfg.cameras[0].clears_ghosts = opted_in;
        let mut c = Controller::new(cfg, Time::ZERO);
        c.handle_input(Time::from_millis(10), robot());
        c.handle_input(
            Time::from_millis(20),
            frame(1, Time::from_millis(20), vec![standing(1, 1.0, 0.0, false)]),
        );
        c.handle_input(
            Time::from_millis(40),
            frame(2, Time::from_millis(40), vec![]),
        );
        assert_eq!(c.snapshot().ghosts.len(), 1, "the lost body is a ghost");
        c
    };
    let mut c = lost(false);
    c.handle_input(Time::from_millis(50), cloud(1, 50));
    assert_eq!(c.snapshot().ghosts.len(), 1, "a camera not opted in");
    let mut c = lost(true);
    // Stale on arrival (timeout 100 ms): no evidence.
    c.handle_input(Time::from_millis(200), cloud(1, 50));
    assert_eq!(c.snapshot().ghosts.len(), 1, "a stale frame");
    // Fresh, but its sequence number is not newer than the (stale) frame's: ignored.
    c.handle_input(Time::from_millis(210), cloud(1, 205));
    assert_eq!(c.snapshot().ghosts.len(), 1, "an out-of-order frame");
    let mut c = lost(true);
    c.handle_input(Time::from_millis(50), cloud(1, 50));
    assert!(c.snapshot().ghosts.is_empty(), "seen free: dropped");
    drain(&mut c);
}
