//! The simulated controller's state machine: robot, safety and runtime modes, the URScript
//! interpreter, the RTDE input table with ownership (`IN_USE`) and the `rtde_set_watchdog`
//! dead-man. Synchronous and clock-free: the tick task calls [`Controller::step`] with the
//! elapsed time, and the network tasks call the other methods under one mutex.

use std::collections::BTreeMap;

use crate::protocol::dashboard::{self, Command, ProgramState};
use crate::protocol::primary::RobotMessage;
use crate::protocol::rtde::{
    self, ControllerVersion, RtdeType, Value, robot_mode, runtime_state, safety_mode,
};
use crate::protocol::urscript::{self, Arg, Call, Expr, Stmt};

use super::control::{ControlCommand, Faults};
use super::model::ArmModel;
use super::motion::Arm;

/// Deceleration used when a program is stopped or replaced while the arm moves, rad/s².
pub const PROGRAM_STOP_DECELERATION: f64 = 4.0;
/// Time the pause ramp takes to bring the speed scaling from 1 to 0 (and back on resume), s.
pub const PAUSE_RAMP_S: f64 = 0.3;
/// Upper bound on statements executed per tick, so `while True:` without a blocking call
/// cannot hang the simulator.
const MAX_STATEMENTS_PER_TICK: usize = 1000;

/// What the controller does when a watched input is not refreshed in time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WatchdogAction {
    /// Nothing (`"ignore"`).
    Ignore,
    /// Pause the program (`"pause"`, the default).
    Pause,
    /// Stop the program (`"stop"`).
    Stop,
}

/// An active `rtde_set_watchdog`.
#[derive(Debug, Clone, PartialEq)]
pub struct Watchdog {
    /// Watched input name.
    pub input: String,
    /// Minimum update frequency, Hz.
    pub min_frequency: f64,
    /// Action on timeout.
    pub action: WatchdogAction,
    armed_at: f64,
}

/// The introspection view of the simulator (also what RTDE, realtime and primary publish).
#[derive(Debug, Clone, PartialEq)]
pub struct SimState {
    /// Controller time, s since start.
    pub timestamp: f64,
    /// Tick counter.
    pub tick: u64,
    /// `actual_q`.
    pub q: [f64; 6],
    /// `actual_qd`.
    pub qd: [f64; 6],
    /// `target_qdd`.
    pub qdd: [f64; 6],
    /// Goal of the current move (the current position when idle).
    pub move_target_q: [f64; 6],
    /// `actual_TCP_pose` (= forward kinematics of `q`).
    pub tcp_pose: [f64; 6],
    /// `actual_TCP_speed`.
    pub tcp_speed: [f64; 6],
    /// `elbow_position`: origin of the forearm joint frame, m.
    pub elbow_position: [f64; 3],
    /// `target_speed_fraction`: the speed slider.
    pub target_speed_fraction: f64,
    /// `speed_scaling`: slider times the pause ramp.
    pub speed_scaling: f64,
    /// `runtime_state`.
    pub runtime_state: u32,
    /// `robot_mode`.
    pub robot_mode: i32,
    /// `safety_mode`.
    pub safety_mode: i32,
    /// Name of the loaded program.
    pub program: Option<String>,
    /// `actual_digital_output_bits` (standard 0-7, configurable 8-15, tool 16-17).
    pub digital_outputs: u64,
    /// `actual_digital_input_bits` (standard 0-7, configurable 8-15, tool 16-17), set through
    /// the control interface.
    pub digital_inputs: u64,
    /// The fault modes in force.
    pub faults: Faults,
    /// The slider value a second writer holds (`slider pin`), if any.
    pub pinned_slider: Option<f64>,
    /// Programs dropped by local control or `discard_scripts` so far.
    pub scripts_discarded: u64,
    /// The active watchdog.
    pub watchdog: Option<Watchdog>,
    /// Current input values by name (read back as outputs).
    pub inputs: BTreeMap<String, Value>,
    /// Runtime exceptions reported so far.
    pub runtime_exceptions: u64,
    /// Controller version.
    pub version: ControllerVersion,
}

impl SimState {
    /// `robot_status_bits`: bit 0 power on, bit 1 program running.
    pub fn robot_status_bits(&self) -> u32 {
        let power = matches!(
            self.robot_mode,
            robot_mode::POWER_ON | robot_mode::IDLE | robot_mode::RUNNING
        );
        u32::from(power) | (u32::from(self.runtime_state == runtime_state::PLAYING) << 1)
    }

    /// `safety_status_bits`: bit 0 normal, bit 1 reduced, bit 2 protective stop, …
    pub fn safety_status_bits(&self) -> u32 {
        match self.safety_mode {
            m @ 1..=9 => 1 << (m - 1),
            _ => 0,
        }
    }
}

struct Frame {
    stmts: Vec<Stmt>,
    idx: usize,
    cond: Option<Expr>,
}

enum Wait {
    None,
    Motion,
    Sleep(f64),
}

struct Running {
    name: String,
    frames: Vec<Frame>,
    wait: Wait,
}

struct InputSlot {
    value: Value,
    written_at: f64,
}

/// The simulated controller.
pub struct Controller {
    model: ArmModel,
    version: ControllerVersion,
    arm: Arm,
    time: f64,
    tick: u64,
    slider: f64,
    pause_factor: f64,
    runtime: u32,
    robot_mode: i32,
    safety_mode: i32,
    program: Option<Running>,
    last_program: Option<String>,
    program_name: Option<String>,
    watchdog: Option<Watchdog>,
    inputs: BTreeMap<String, InputSlot>,
    owners: BTreeMap<String, u64>,
    digital_outputs: u64,
    digital_inputs: u64,
    faults: Faults,
    pinned_slider: Option<f64>,
    scripts_discarded: u64,
    messages: Vec<RobotMessage>,
    runtime_exceptions: u64,
}

impl std::fmt::Debug for Controller {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Controller")
            .field("time", &self.time)
            .field("runtime", &self.runtime)
            .finish_non_exhaustive()
    }
}

impl Controller {
    /// A controller powered on, brakes released (`RUNNING`), no program, slider at 100 %.
    pub fn new(model: ArmModel, version: ControllerVersion, q0: [f64; 6]) -> Controller {
        let arm = Arm::new(q0, model.limits);
        Controller {
            model,
            version,
            arm,
            time: 0.0,
            tick: 0,
            slider: 1.0,
            pause_factor: 1.0,
            runtime: runtime_state::STOPPED,
            robot_mode: robot_mode::RUNNING,
            safety_mode: safety_mode::NORMAL,
            program: None,
            last_program: None,
            program_name: None,
            watchdog: None,
            inputs: BTreeMap::new(),
            owners: BTreeMap::new(),
            digital_outputs: 0,
            digital_inputs: 0,
            faults: Faults::default(),
            pinned_slider: None,
            scripts_discarded: 0,
            messages: Vec::new(),
            runtime_exceptions: 0,
        }
    }

    /// Robot messages (text, runtime exceptions) produced since the last call.
    pub fn drain_messages(&mut self) -> Vec<RobotMessage> {
        std::mem::take(&mut self.messages)
    }

    fn timestamp_us(&self) -> u64 {
        (self.time * 1e6) as u64
    }

    fn report_exception(&mut self, line: u32, column: u32, text: String) {
        tracing::info!(line, column, %text, "sim-robot runtime exception");
        self.runtime_exceptions += 1;
        self.messages.push(RobotMessage::RuntimeException {
            timestamp: self.timestamp_us(),
            source: -2,
            line,
            column,
            text,
        });
    }

    fn text_message(&mut self, text: String) {
        self.messages.push(RobotMessage::Text {
            timestamp: self.timestamp_us(),
            source: -2,
            text,
        });
    }

    /// Loads a program text received on a script port: it replaces the running program.
    /// Syntax and compile errors are reported as runtime exceptions and nothing starts. In
    /// local control, or with `discard_scripts`, the text is dropped without a word: the
    /// sender can only tell from the program state that nothing ran.
    pub fn load_script(&mut self, text: &str) {
        if self.faults.local_control || self.faults.discard_scripts {
            self.scripts_discarded += 1;
            tracing::debug!(
                local_control = self.faults.local_control,
                "sim-robot: script dropped"
            );
            return;
        }
        self.load_program(text);
    }

    /// The fault modes in force.
    pub fn faults(&self) -> Faults {
        self.faults
    }

    /// Sets the fault modes.
    pub fn set_faults(&mut self, faults: Faults) {
        self.faults = faults;
    }

    /// Sets `actual_digital_input_bits` (bits 18 and up are ignored).
    pub fn set_digital_inputs(&mut self, bits: u64) {
        self.digital_inputs = bits & ((1 << 18) - 1);
    }

    /// Applies one control command; returns the reply line (`ok …` or `error: …`).
    pub fn control(&mut self, cmd: &ControlCommand) -> String {
        match cmd {
            ControlCommand::Remote(on) => self.faults.local_control = !on,
            ControlCommand::RefusePause(on) => self.faults.refuse_pause = *on,
            ControlCommand::DiscardScripts(on) => self.faults.discard_scripts = *on,
            ControlCommand::SharedInputs(on) => self.faults.shared_inputs = *on,
            ControlCommand::PendantPlay => {
                if !self.play() {
                    return "error: nothing to play".to_owned();
                }
            }
            ControlCommand::PendantPause => {
                if !self.pause_program() {
                    return "error: nothing to pause".to_owned();
                }
            }
            ControlCommand::PendantStop => self.stop_program(),
            ControlCommand::Program(text) => {
                let before = self.runtime_exceptions;
                self.load_program(text);
                if self.runtime_exceptions != before {
                    return "error: the program did not start (runtime exception)".to_owned();
                }
            }
            ControlCommand::Slider(f) => self.slider = *f,
            ControlCommand::PinSlider(f) => {
                self.pinned_slider = Some(*f);
                self.slider = *f;
            }
            ControlCommand::UnpinSlider => self.pinned_slider = None,
            ControlCommand::Input(bank, n, on) => {
                let Some(bit) = bank.bit(*n) else {
                    return "error: input number out of range".to_owned();
                };
                if *on {
                    self.digital_inputs |= 1 << bit;
                } else {
                    self.digital_inputs &= !(1 << bit);
                }
            }
            ControlCommand::Inputs(bits) => self.set_digital_inputs(*bits),
            ControlCommand::ProtectiveStop => self.protective_stop(),
            ControlCommand::State => {
                let s = self.snapshot();
                let qd_max = s.qd.iter().fold(0.0f64, |m, v| m.max(v.abs()));
                return format!(
                    "ok runtime_state={} program={} slider={} speed_scaling={} qd_max={qd_max} \
                     remote={} digital_inputs={} digital_outputs={} robot_mode={} safety_mode={} \
                     scripts_discarded={} q={}",
                    s.runtime_state,
                    s.program.as_deref().unwrap_or("-"),
                    s.target_speed_fraction,
                    s.speed_scaling,
                    !s.faults.local_control,
                    s.digital_inputs,
                    s.digital_outputs,
                    s.robot_mode,
                    s.safety_mode,
                    s.scripts_discarded,
                    s.q.map(|x| x.to_string()).join(","),
                );
            }
        }
        "ok".to_owned()
    }

    /// Loads a program, whatever its origin (script port or pendant).
    fn load_program(&mut self, text: &str) {
        let program = match urscript::parse_program(text) {
            Ok(p) => p,
            Err(e) => {
                self.report_exception(
                    e.line,
                    e.column,
                    format!("syntax_error_on_line:{}:{}:", e.line, e.message),
                );
                return;
            }
        };
        if program.kind == urscript::ProgramKind::Secondary {
            // Secondary programs cannot move the arm; run their I/O calls at once.
            let mut errors = Vec::new();
            for stmt in &program.body {
                if let Stmt::Call { call, line } = stmt {
                    match call.name.as_str() {
                        "textmsg" | "set_standard_digital_out" => {
                            if let Err(e) = self.exec_call(call) {
                                errors.push((*line, e));
                            }
                        }
                        other => {
                            errors.push((*line, format!("compile_error_name_not_found:{other}:")))
                        }
                    }
                }
            }
            for (line, e) in errors {
                self.report_exception(line, 1, e);
            }
            return;
        }
        if let Some((line, name)) = first_unknown_call(&program.body) {
            self.report_exception(line, 1, format!("compile_error_name_not_found:{name}:"));
            return;
        }
        if self.robot_mode != robot_mode::RUNNING || self.safety_mode != safety_mode::NORMAL {
            self.report_exception(
                1,
                1,
                format!(
                    "robot cannot run a program: robot mode {}, safety mode {}",
                    robot_mode::name(self.robot_mode),
                    safety_mode::name(self.safety_mode)
                ),
            );
            return;
        }
        let name = program.name.clone().unwrap_or_else(|| "script".to_owned());
        self.last_program = Some(text.to_owned());
        self.start(name, program.body);
    }

    fn start(&mut self, name: String, body: Vec<Stmt>) {
        // The replaced program's motion is handed over: a stopj or movej in the new program
        // re-plans from the current state; anything else lets the arm come to a stop.
        if self.arm.is_executing_move() {
            let _ = self.arm.stop_j(PROGRAM_STOP_DECELERATION);
        }
        self.watchdog = None;
        self.program_name = Some(name.clone());
        self.program = Some(Running {
            name,
            frames: vec![Frame {
                stmts: body,
                idx: 0,
                cond: None,
            }],
            wait: Wait::None,
        });
        self.runtime = runtime_state::PLAYING;
        self.pause_factor = 1.0;
    }

    fn stop_program(&mut self) {
        self.program = None;
        self.watchdog = None;
        if self.arm.is_executing_move() {
            let _ = self.arm.stop_j(PROGRAM_STOP_DECELERATION);
        }
        self.runtime = if self.arm.is_moving() {
            runtime_state::STOPPING
        } else {
            runtime_state::STOPPED
        };
    }

    fn pause_program(&mut self) -> bool {
        match self.runtime {
            runtime_state::PLAYING | runtime_state::RESUMING => {
                self.runtime = runtime_state::PAUSING;
                true
            }
            runtime_state::PAUSING | runtime_state::PAUSED => true,
            _ => false,
        }
    }

    fn play(&mut self) -> bool {
        if self.robot_mode != robot_mode::RUNNING || self.safety_mode != safety_mode::NORMAL {
            return false;
        }
        match self.runtime {
            runtime_state::PAUSED | runtime_state::PAUSING => {
                self.runtime = runtime_state::RESUMING;
                if let Some(w) = &mut self.watchdog {
                    w.armed_at = self.time;
                }
                true
            }
            runtime_state::PLAYING | runtime_state::RESUMING => true,
            _ => match self.last_program.clone() {
                Some(text) => {
                    self.load_program(&text);
                    self.runtime == runtime_state::PLAYING
                }
                None => false,
            },
        }
    }

    /// Puts the arm into a protective stop (a test hook; a real arm does this on collisions).
    pub fn protective_stop(&mut self) {
        self.safety_mode = safety_mode::PROTECTIVE_STOP;
        self.program = None;
        self.watchdog = None;
        if self.arm.is_moving() {
            let _ = self.arm.stop_j(PROGRAM_STOP_DECELERATION * 2.0);
        }
        self.runtime = runtime_state::STOPPED;
    }

    /// Executes one dashboard command and returns the reply line (without `\n`).
    pub fn dashboard(&mut self, cmd: &Command, model_name: &str) -> String {
        let ok = |c: &Command| c.success_reply().unwrap_or_default().to_owned();
        if self.faults.local_control && acts(cmd) {
            return dashboard::LOCAL_CONTROL_REFUSAL.to_owned();
        }
        match cmd {
            Command::PowerOn => {
                if self.robot_mode <= robot_mode::POWER_ON {
                    self.robot_mode = robot_mode::IDLE;
                }
                ok(cmd)
            }
            Command::PowerOff => {
                self.stop_program();
                self.arm.stop_j(PROGRAM_STOP_DECELERATION * 2.0).ok();
                self.robot_mode = robot_mode::POWER_OFF;
                ok(cmd)
            }
            Command::BrakeRelease => {
                if self.robot_mode == robot_mode::POWER_OFF {
                    return cmd.failure_reply();
                }
                self.robot_mode = robot_mode::RUNNING;
                ok(cmd)
            }
            Command::Play => {
                if self.play() {
                    ok(cmd)
                } else {
                    cmd.failure_reply()
                }
            }
            Command::Pause => {
                if !self.faults.refuse_pause && self.pause_program() {
                    ok(cmd)
                } else {
                    cmd.failure_reply()
                }
            }
            Command::Stop => {
                self.stop_program();
                ok(cmd)
            }
            Command::UnlockProtectiveStop => {
                if self.safety_mode == safety_mode::PROTECTIVE_STOP {
                    self.safety_mode = safety_mode::NORMAL;
                }
                ok(cmd)
            }
            Command::CloseSafetyPopup | Command::RestartSafety => ok(cmd),
            Command::RobotMode => dashboard::robot_mode_reply(self.robot_mode),
            Command::SafetyMode => dashboard::safety_mode_reply(self.safety_mode),
            Command::SafetyStatus => dashboard::safety_status_reply(self.safety_mode),
            Command::Running => dashboard::running_reply(self.runtime == runtime_state::PLAYING),
            Command::ProgramState => {
                let state = match self.runtime {
                    runtime_state::PLAYING | runtime_state::RESUMING => ProgramState::Playing,
                    runtime_state::PAUSED | runtime_state::PAUSING => ProgramState::Paused,
                    _ => ProgramState::Stopped,
                };
                let name = self
                    .program_name
                    .clone()
                    .unwrap_or_else(|| "<unnamed>".to_owned());
                dashboard::program_state_reply(state, &name)
            }
            Command::PolyscopeVersion => {
                dashboard::polyscope_version_reply(&self.version.to_string(), "Dec 13 2026")
            }
            Command::Version => self.version.to_string(),
            Command::GetRobotModel => model_name.trim_end_matches('e').to_uppercase(),
            Command::GetSerialNumber => "20265000001".to_owned(),
            // The query exists from PolyScope 5.6 on; CB3 and early e-Series do not know it.
            Command::IsInRemoteControl
                if self.version.major >= 6
                    || (self.version.major == 5 && self.version.minor >= 6) =>
            {
                (!self.faults.local_control).to_string()
            }
            Command::IsInRemoteControl => dashboard::unknown_reply("is in remote control"),
            Command::Load(p) => format!("File not found: {p}"),
            Command::Quit => ok(cmd),
            Command::Shutdown => ok(cmd),
            Command::Unknown(text) => dashboard::unknown_reply(text),
        }
    }

    /// Sets up an input recipe for `client`: the types, or `NOT_FOUND` / `IN_USE` markers
    /// (then nothing is claimed). Fields this client already owns may repeat.
    pub fn claim_inputs(&mut self, client: u64, names: &[String]) -> (bool, Vec<RtdeType>) {
        let types: Vec<RtdeType> = names
            .iter()
            .map(|n| match rtde::input_type(n) {
                None => RtdeType::NotFound,
                Some(_)
                    if !self.faults.shared_inputs
                        && self.owners.get(n).is_some_and(|&o| o != client) =>
                {
                    RtdeType::InUse
                }
                Some(t) => t,
            })
            .collect();
        let ok = !names.is_empty() && types.iter().all(|t| t.is_data());
        if ok {
            for n in names {
                self.owners.insert(n.clone(), client);
            }
        }
        (ok, types)
    }

    /// Releases every input `client` owns (its connection closed).
    pub fn release_inputs(&mut self, client: u64) {
        self.owners.retain(|_, owner| *owner != client);
    }

    /// Applies an input data package (before or after START, as the controller does).
    pub fn apply_inputs(&mut self, names: &[String], values: &[Value]) {
        for (name, value) in names.iter().zip(values) {
            self.inputs.insert(
                name.clone(),
                InputSlot {
                    value: *value,
                    written_at: self.time,
                },
            );
        }
        let touched = |n: &str| names.iter().any(|x| x == n);
        if touched("speed_slider_mask") || touched("speed_slider_fraction") {
            let mask = self
                .input("speed_slider_mask")
                .and_then(|v| v.as_f64())
                .unwrap_or(0.0);
            let fraction = self.input("speed_slider_fraction").and_then(|v| v.as_f64());
            if let (1.0, Some(f), None) = (mask, fraction, self.pinned_slider)
                && f.is_finite()
            {
                self.slider = f.clamp(0.0, 1.0);
            }
        }
        for (mask_name, value_name, shift, width) in [
            (
                "standard_digital_output_mask",
                "standard_digital_output",
                0,
                8,
            ),
            (
                "configurable_digital_output_mask",
                "configurable_digital_output",
                8,
                8,
            ),
            ("tool_digital_output_mask", "tool_digital_output", 16, 2),
        ] {
            if touched(mask_name) || touched(value_name) {
                let mask = self
                    .input(mask_name)
                    .and_then(|v| v.as_f64())
                    .unwrap_or(0.0) as u64;
                let value = self
                    .input(value_name)
                    .and_then(|v| v.as_f64())
                    .unwrap_or(0.0) as u64;
                let field = ((1u64 << width) - 1) << shift;
                let mask = (mask << shift) & field;
                self.digital_outputs = (self.digital_outputs & !mask) | ((value << shift) & mask);
            }
        }
    }

    fn input(&self, name: &str) -> Option<Value> {
        self.inputs.get(name).map(|s| s.value)
    }

    /// The host descheduled the simulator for `dt` seconds beyond one period (the tick loop
    /// steps the due ticks at once). A client could not have been heard during it: its input
    /// packages wait in the socket until the ticks are done. So the stall does not count
    /// against `rtde_set_watchdog` (a real controller never stalls; this keeps a loaded test
    /// machine from firing the watchdog on a client that wrote on time).
    pub fn host_stalled(&mut self, dt: f64) {
        if !(dt.is_finite() && dt > 0.0) {
            return;
        }
        if let Some(w) = &mut self.watchdog {
            w.armed_at += dt;
        }
        for slot in self.inputs.values_mut() {
            slot.written_at += dt;
        }
    }

    /// Advances the controller by `dt` seconds.
    pub fn step(&mut self, dt: f64) {
        let dt = if dt.is_finite() {
            dt.clamp(0.0, 0.1)
        } else {
            0.0
        };
        self.time += dt;
        self.tick += 1;
        self.check_watchdog();
        let ramp = dt / PAUSE_RAMP_S;
        match self.runtime {
            runtime_state::PAUSING => {
                self.pause_factor = (self.pause_factor - ramp).max(0.0);
                if self.pause_factor <= 0.0 {
                    self.runtime = runtime_state::PAUSED;
                }
            }
            runtime_state::RESUMING => {
                self.pause_factor = (self.pause_factor + ramp).min(1.0);
                if self.pause_factor >= 1.0 {
                    self.runtime = runtime_state::PLAYING;
                }
            }
            _ => {}
        }
        self.arm.step(dt, self.slider * self.pause_factor);
        if matches!(
            self.runtime,
            runtime_state::PLAYING | runtime_state::RESUMING
        ) {
            self.run_program(dt);
        }
        if self.runtime == runtime_state::STOPPING && !self.arm.is_moving() {
            self.runtime = runtime_state::STOPPED;
        }
    }

    fn check_watchdog(&mut self) {
        let Some(w) = &self.watchdog else {
            return;
        };
        if !matches!(
            self.runtime,
            runtime_state::PLAYING | runtime_state::RESUMING
        ) || w.action == WatchdogAction::Ignore
        {
            return;
        }
        let last = self
            .inputs
            .get(&w.input)
            .map_or(w.armed_at, |s| s.written_at.max(w.armed_at));
        if self.time - last <= 1.0 / w.min_frequency {
            return;
        }
        let (input, action) = (w.input.clone(), w.action);
        self.text_message(format!(
            "RTDE input watchdog: {input} was not updated, program {}",
            if action == WatchdogAction::Stop {
                "stopped"
            } else {
                "paused"
            }
        ));
        tracing::info!(%input, ?action, "sim-robot watchdog fired");
        match action {
            WatchdogAction::Stop => self.stop_program(),
            _ => {
                self.pause_program();
            }
        }
    }

    fn run_program(&mut self, dt: f64) {
        for _ in 0..MAX_STATEMENTS_PER_TICK {
            let Some(run) = &mut self.program else {
                return;
            };
            match &mut run.wait {
                Wait::Motion if self.arm.is_moving() => return,
                Wait::Sleep(rest) => {
                    *rest -= dt;
                    if *rest > 0.0 {
                        return;
                    }
                    run.wait = Wait::None;
                }
                _ => run.wait = Wait::None,
            }
            let Some(frame) = run.frames.last_mut() else {
                self.finish_program();
                return;
            };
            if frame.idx >= frame.stmts.len() {
                let again = match &frame.cond {
                    Some(cond) => cond.eval().map(|v| v.truthy()).unwrap_or(false),
                    None => false,
                };
                if again {
                    frame.idx = 0;
                    // One loop round per statement budget unit, so a busy loop yields.
                    continue;
                }
                run.frames.pop();
                if run.frames.is_empty() {
                    self.finish_program();
                    return;
                }
                continue;
            }
            let stmt = frame.stmts[frame.idx].clone();
            match stmt {
                Stmt::While { cond, body, line } => {
                    frame.idx += 1;
                    match cond.eval() {
                        Ok(v) if v.truthy() => run.frames.push(Frame {
                            stmts: body,
                            idx: 0,
                            cond: Some(cond),
                        }),
                        Ok(_) => {}
                        Err(e) => {
                            self.runtime_error(line, e.to_string());
                            return;
                        }
                    }
                }
                Stmt::Call { call, line } => match self.exec_call(&call) {
                    Ok(Flow::Next) => self.advance(),
                    Ok(Flow::Block(wait)) => {
                        self.advance();
                        if let Some(run) = &mut self.program {
                            run.wait = wait;
                        }
                        return;
                    }
                    Ok(Flow::Retry) => {
                        if let Some(run) = &mut self.program {
                            run.wait = Wait::Motion;
                        }
                        return;
                    }
                    Err(e) => {
                        self.runtime_error(line, e);
                        return;
                    }
                },
            }
        }
    }

    fn advance(&mut self) {
        if let Some(frame) = self.program.as_mut().and_then(|r| r.frames.last_mut()) {
            frame.idx += 1;
        }
    }

    fn finish_program(&mut self) {
        tracing::debug!(program = ?self.program.as_ref().map(|r| r.name.clone()), "sim-robot program finished");
        self.stop_program();
    }

    fn runtime_error(&mut self, line: u32, text: String) {
        self.report_exception(line, 1, text);
        self.stop_program();
    }

    fn exec_call(&mut self, call: &Call) -> Result<Flow, String> {
        let name = call.name.as_str();
        match name {
            "movej" => {
                let args = bind(call, &["q", "a", "v", "t", "r"])?;
                let q = match args[0].map(Expr::eval) {
                    Some(Ok(v)) => match v {
                        urscript::Value::Pose(_) => {
                            return Err(
                                "movej: pose targets are not supported by the simulator".into()
                            );
                        }
                        other => other
                            .as_joints()
                            .ok_or("movej: q must be a list of six numbers")?,
                    },
                    Some(Err(e)) => return Err(e.to_string()),
                    None => return Err("movej: missing argument q".into()),
                };
                let a = number(&args[1], 1.4)?;
                let v = number(&args[2], 1.05)?;
                let t = number(&args[3], 0.0)?;
                let _blend_radius = number(&args[4], 0.0)?;
                if self.arm.is_moving() {
                    // The arm must be at standstill for a new move: decelerate at this move's `a`.
                    if self.arm.is_executing_move() {
                        self.arm.stop_j(a).map_err(|e| format!("movej: {e}"))?;
                    }
                    return Ok(Flow::Retry);
                }
                self.arm
                    .move_j(q, a, v, t)
                    .map_err(|e| format!("movej: {e}"))?;
                Ok(Flow::Block(Wait::Motion))
            }
            "stopj" => {
                let args = bind(call, &["a"])?;
                let a = number(&args[0], f64::NAN)?;
                self.arm.stop_j(a).map_err(|e| format!("stopj: {e}"))?;
                Ok(Flow::Block(Wait::Motion))
            }
            "sleep" => {
                let args = bind(call, &["t"])?;
                let t = number(&args[0], f64::NAN)?;
                if !(t.is_finite() && t >= 0.0) {
                    return Err("sleep: t must be a non-negative number".into());
                }
                Ok(Flow::Block(Wait::Sleep(t)))
            }
            "textmsg" => {
                let args = bind(call, &["s1", "s2"])?;
                let mut text = String::new();
                for a in args.iter().flatten() {
                    text.push_str(&display(&a.eval().map_err(|e| e.to_string())?));
                }
                self.text_message(text);
                Ok(Flow::Next)
            }
            "rtde_set_watchdog" => {
                let args = bind(call, &["variable_name", "min_frequency", "action"])?;
                let input = match args[0].map(Expr::eval) {
                    Some(Ok(urscript::Value::Str(s))) => s,
                    _ => return Err("rtde_set_watchdog: variable_name must be a string".into()),
                };
                if rtde::input_type(&input).is_none() {
                    return Err(format!("rtde_set_watchdog: unknown input {input}"));
                }
                let min_frequency = number(&args[1], f64::NAN)?;
                let action = match args[2].map(Expr::eval) {
                    None => WatchdogAction::Pause,
                    Some(Ok(urscript::Value::Str(s))) => match s.as_str() {
                        "ignore" => WatchdogAction::Ignore,
                        "pause" => WatchdogAction::Pause,
                        "stop" => WatchdogAction::Stop,
                        _ => return Err(format!("rtde_set_watchdog: unknown action {s}")),
                    },
                    _ => return Err("rtde_set_watchdog: action must be a string".into()),
                };
                if !min_frequency.is_finite() || min_frequency < 0.0 {
                    return Err(
                        "rtde_set_watchdog: min_frequency must be a non-negative number".into(),
                    );
                }
                self.watchdog = (min_frequency > 0.0).then_some(Watchdog {
                    input,
                    min_frequency,
                    action,
                    armed_at: self.time,
                });
                Ok(Flow::Next)
            }
            "set_standard_digital_out" => {
                let args = bind(call, &["n", "b"])?;
                let n = number(&args[0], f64::NAN)?;
                let b = args[1]
                    .as_ref()
                    .map(|e| e.eval().map(|v| v.truthy()))
                    .transpose()
                    .map_err(|e| e.to_string())?
                    .ok_or("set_standard_digital_out: missing argument b")?;
                if !(0.0..8.0).contains(&n) || n.fract() != 0.0 {
                    return Err("set_standard_digital_out: n must be 0..7".into());
                }
                let bit = 1u64 << (n as u64);
                if b {
                    self.digital_outputs |= bit;
                } else {
                    self.digital_outputs &= !bit;
                }
                Ok(Flow::Next)
            }
            other => Err(format!("compile_error_name_not_found:{other}:")),
        }
    }

    /// The current state.
    pub fn snapshot(&mut self) -> SimState {
        let tcp_pose = self.model.tcp_pose(&self.arm.q);
        SimState {
            timestamp: self.time,
            tick: self.tick,
            q: self.arm.q,
            qd: self.arm.qd,
            qdd: self.arm.qdd,
            move_target_q: self.arm.target_q,
            tcp_pose,
            elbow_position: self.model.elbow_position(&self.arm.q),
            tcp_speed: tcp_speed_of(&self.model, &self.arm.q, &self.arm.qd),
            target_speed_fraction: self.slider,
            speed_scaling: self.slider * self.pause_factor,
            runtime_state: self.runtime,
            robot_mode: self.robot_mode,
            safety_mode: self.safety_mode,
            program: self.program_name.clone(),
            digital_outputs: self.digital_outputs,
            digital_inputs: self.digital_inputs,
            faults: self.faults,
            pinned_slider: self.pinned_slider,
            scripts_discarded: self.scripts_discarded,
            watchdog: self.watchdog.clone(),
            inputs: self
                .inputs
                .iter()
                .map(|(k, v)| (k.clone(), v.value))
                .collect(),
            runtime_exceptions: self.runtime_exceptions,
            version: self.version,
        }
    }
}

/// Whether a dashboard command acts on the robot (refused in local control) rather than asks.
fn acts(cmd: &Command) -> bool {
    !matches!(
        cmd,
        Command::RobotMode
            | Command::SafetyMode
            | Command::SafetyStatus
            | Command::Running
            | Command::ProgramState
            | Command::PolyscopeVersion
            | Command::Version
            | Command::GetRobotModel
            | Command::GetSerialNumber
            | Command::IsInRemoteControl
            | Command::Quit
            | Command::Unknown(_)
    )
}

/// TCP linear velocity by a small forward step along `qd` (angular part left zero).
fn tcp_speed_of(model: &ArmModel, q: &[f64; 6], qd: &[f64; 6]) -> [f64; 6] {
    const H: f64 = 1e-4;
    if qd.iter().all(|v| *v == 0.0) {
        return [0.0; 6];
    }
    let a = model.tcp_pose(q);
    let q2: [f64; 6] = std::array::from_fn(|i| q[i] + qd[i] * H);
    let b = model.tcp_pose(&q2);
    [
        (b[0] - a[0]) / H,
        (b[1] - a[1]) / H,
        (b[2] - a[2]) / H,
        0.0,
        0.0,
        0.0,
    ]
}

enum Flow {
    Next,
    Block(Wait),
    Retry,
}

fn bind<'a>(call: &'a Call, params: &[&str]) -> Result<Vec<Option<&'a Expr>>, String> {
    let mut out = vec![None; params.len()];
    let mut positional = 0;
    for Arg { name, value } in &call.args {
        let slot = match name {
            Some(n) => params
                .iter()
                .position(|p| p == n)
                .ok_or_else(|| format!("{}: unknown argument {n}", call.name))?,
            None => {
                let s = positional;
                positional += 1;
                s
            }
        };
        if slot >= params.len() {
            return Err(format!("{}: too many arguments", call.name));
        }
        out[slot] = Some(value);
    }
    Ok(out)
}

fn number(arg: &Option<&Expr>, default: f64) -> Result<f64, String> {
    match arg {
        None if default.is_nan() => Err("missing argument".into()),
        None => Ok(default),
        Some(e) => e
            .eval()
            .map_err(|e| e.to_string())?
            .as_number()
            .ok_or_else(|| "number expected".into()),
    }
}

fn display(v: &urscript::Value) -> String {
    match v {
        urscript::Value::Number(n) => format!("{n}"),
        urscript::Value::Bool(b) => {
            if *b {
                "True".into()
            } else {
                "False".into()
            }
        }
        urscript::Value::Str(s) => s.clone(),
        urscript::Value::List(items) => format!(
            "[{}]",
            items.iter().map(display).collect::<Vec<_>>().join(", ")
        ),
        urscript::Value::Pose(p) => format!("p{p:?}"),
    }
}

const KNOWN_FUNCTIONS: &[&str] = &[
    "movej",
    "stopj",
    "sleep",
    "textmsg",
    "rtde_set_watchdog",
    "set_standard_digital_out",
];

fn first_unknown_call(stmts: &[Stmt]) -> Option<(u32, String)> {
    for stmt in stmts {
        match stmt {
            Stmt::Call { call, line } if !KNOWN_FUNCTIONS.contains(&call.name.as_str()) => {
                return Some((*line, call.name.clone()));
            }
            Stmt::While { body, .. } => {
                if let Some(found) = first_unknown_call(body) {
                    return Some(found);
                }
            }
            _ => {}
        }
    }
    None
}

#[cfg(test)]
mod tests;
