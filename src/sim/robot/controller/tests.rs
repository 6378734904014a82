//! Controller state-machine tests: programs, replacement, pause/stop, watchdog, inputs.

use super::*;

const DT: f64 = 0.002;

fn controller() -> Controller {
    let version = ControllerVersion {
        major: 5,
        minor: 11,
        bugfix: 0,
        build: 1,
    };
    Controller::new(
        ArmModel::by_name("ur10").unwrap(),
        version,
        [0.0, -1.57, 1.57, -1.57, -1.57, 0.0],
    )
}

fn run(c: &mut Controller, seconds: f64) {
    for _ in 0..(seconds / DT).round() as usize {
        c.step(DT);
    }
}

#[test]
fn one_line_movej_runs_and_finishes() {
    let mut c = controller();
    c.load_script("movej([0.5, -1.57, 1.57, -1.57, -1.57, 0.0], a=1.4, v=1.0)");
    assert_eq!(c.snapshot().runtime_state, runtime_state::PLAYING);
    run(&mut c, 0.3);
    assert!(c.snapshot().qd[0] > 0.0);
    run(&mut c, 2.0);
    let s = c.snapshot();
    assert_eq!(s.runtime_state, runtime_state::STOPPED);
    assert!((s.q[0] - 0.5).abs() < 1e-9);
}

#[test]
fn unknown_function_is_a_runtime_exception_and_nothing_runs() {
    let mut c = controller();
    c.load_script("def p():\n  textmsg(\"a\")\n  fly(1)\nend\n");
    let s = c.snapshot();
    assert_eq!(s.runtime_state, runtime_state::STOPPED);
    assert_eq!(s.runtime_exceptions, 1);
    let msgs = c.drain_messages();
    assert!(
        matches!(&msgs[0], RobotMessage::RuntimeException { line: 3, text, .. } if text.contains("fly"))
    );
}

#[test]
fn stopj_replaces_a_moving_program_and_decelerates() {
    let mut c = controller();
    c.load_script("def a():\n  movej([2.0, -1.57, 1.57, -1.57, -1.57, 0.0], a=2, v=1)\nend\n");
    run(&mut c, 1.0);
    assert!((c.snapshot().qd[0] - 1.0).abs() < 1e-6);
    c.load_script("stopj(2)");
    run(&mut c, 0.25);
    let s = c.snapshot();
    assert!(
        (s.qd[0] - 0.5).abs() < 0.01,
        "decelerating at 2 rad/s²: {}",
        s.qd[0]
    );
    run(&mut c, 0.3);
    let s = c.snapshot();
    assert_eq!(s.qd[0], 0.0);
    assert_eq!(s.runtime_state, runtime_state::STOPPED);
}

#[test]
fn watchdog_stops_when_input_goes_stale_and_pause_can_resume() {
    let mut c = controller();
    let names = vec!["input_int_register_24".to_owned()];
    assert!(c.claim_inputs(1, &names).0);
    c.load_script("def t():\n  rtde_set_watchdog(\"input_int_register_24\", 10, \"pause\")\n  movej([1.0, -1.57, 1.57, -1.57, -1.57, 0.0], a=1, v=0.5)\nend\n");
    for i in 0..100 {
        c.apply_inputs(&names, &[Value::Int32(i)]);
        run(&mut c, 0.01);
    }
    assert_eq!(c.snapshot().runtime_state, runtime_state::PLAYING);
    run(&mut c, 0.15);
    assert_eq!(c.snapshot().runtime_state, runtime_state::PAUSING);
    run(&mut c, 0.4);
    let s = c.snapshot();
    assert_eq!(s.runtime_state, runtime_state::PAUSED);
    assert_eq!(s.qd[0], 0.0);
    assert_eq!(c.dashboard(&Command::Play, "ur10"), "Starting program");
    for i in 0..50 {
        c.apply_inputs(&names, &[Value::Int32(i)]);
        run(&mut c, 0.01);
    }
    assert_eq!(c.snapshot().runtime_state, runtime_state::PLAYING);
    assert!(c.snapshot().qd[0] > 0.0);
}

#[test]
fn inputs_ownership_and_slider() {
    let mut c = controller();
    let slider = vec![
        "speed_slider_mask".to_owned(),
        "speed_slider_fraction".to_owned(),
    ];
    let (ok, types) = c.claim_inputs(1, &slider);
    assert!(ok);
    assert_eq!(types, vec![RtdeType::Uint32, RtdeType::Double]);
    assert!(
        c.claim_inputs(1, &slider).0,
        "the owner may repeat its fields"
    );
    let (ok, types) = c.claim_inputs(2, &[slider[1].clone(), "nope".to_owned()]);
    assert!(!ok);
    assert_eq!(types, vec![RtdeType::InUse, RtdeType::NotFound]);
    c.apply_inputs(&slider, &[Value::Uint32(0), Value::Double(0.3)]);
    assert_eq!(
        c.snapshot().target_speed_fraction,
        1.0,
        "mask 0 leaves the slider"
    );
    c.apply_inputs(&slider, &[Value::Uint32(1), Value::Double(0.3)]);
    assert_eq!(c.snapshot().target_speed_fraction, 0.3);
    c.release_inputs(1);
    assert!(c.claim_inputs(2, &slider).0);
}

#[test]
fn dashboard_modes() {
    let mut c = controller();
    assert_eq!(
        c.dashboard(&Command::RobotMode, "ur10"),
        "Robotmode: RUNNING"
    );
    assert_eq!(
        c.dashboard(&Command::Play, "ur10"),
        "Failed to execute: play"
    );
    assert_eq!(c.dashboard(&Command::GetRobotModel, "ur10e"), "UR10");
    c.load_script("def a():\n  sleep(10)\nend\n");
    assert_eq!(c.dashboard(&Command::ProgramState, "ur10"), "PLAYING a");
    assert_eq!(
        c.dashboard(&Command::Running, "ur10"),
        "Program running: true"
    );
    assert_eq!(c.dashboard(&Command::Stop, "ur10"), "Stopped");
    assert_eq!(c.dashboard(&Command::ProgramState, "ur10"), "STOPPED a");
    assert_eq!(c.dashboard(&Command::PowerOff, "ur10"), "Powering off");
    c.load_script("textmsg(1)");
    assert_eq!(
        c.snapshot().runtime_exceptions,
        1,
        "no program runs while powered off"
    );
}
