//! Fuzz target: the dashboard server's line protocol from both ends: lines split off a stream,
//! parsed as commands and executed by the simulated controller (what sim-robot does with a
//! client's bytes), and parsed as replies (what the daemon does with the controller's).
#![no_main]

use cellguard::protocol::dashboard::{self, Command};
use cellguard::protocol::rtde::ControllerVersion;
use cellguard::sim::robot::controller::Controller;
use cellguard::sim::robot::model::ArmModel;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Some(model) = ArmModel::by_name("ur10") else {
        return;
    };
    let version = ControllerVersion {
        major: 5,
        minor: 11,
        bugfix: 0,
        build: 1,
    };
    let mut controller = Controller::new(model, version, [0.0, -1.57, 1.57, -1.57, -1.57, 0.0]);
    let mut rest = data;
    while let Ok(Some((line, used))) = dashboard::split_line(rest) {
        assert!(used > 0 && used <= rest.len());
        rest = &rest[used..];
        let _ = dashboard::parse_robot_mode_reply(&line);
        let _ = dashboard::parse_safety_mode_reply(&line);
        let _ = dashboard::parse_running_reply(&line);
        let _ = dashboard::parse_program_state_reply(&line);
        let command = Command::parse(&line);
        let _ = command.as_line();
        let _ = controller.dashboard(&command, "UR10");
        controller.step(0.002);
    }
});
