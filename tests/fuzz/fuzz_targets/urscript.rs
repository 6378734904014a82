//! Fuzz target: the simulator's URScript path: bytes through the script port's splitter, each
//! program through the parser and loaded into the simulated controller, which then runs it
//! for a simulated second (movements, waits, I/O calls, runtime errors).
#![no_main]

use cellguard::protocol::rtde::ControllerVersion;
use cellguard::protocol::urscript::ScriptSplitter;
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
    let mut splitter = ScriptSplitter::new();
    let mut programs = splitter.push(data).unwrap_or_default();
    // A program text without its final newline is also what a one-shot client may send.
    if programs.is_empty() {
        programs.push(String::from_utf8_lossy(data).into_owned());
    }
    for program in programs {
        controller.load_script(&program);
        for _ in 0..500 {
            controller.step(0.002);
        }
        let _ = controller.drain_messages();
    }
    let _ = controller.snapshot();
});
