//! The simulator's network side: the tick task and one tokio task per connection on the five
//! ports (dashboard, primary, secondary, realtime, RTDE). Every connection reads and writes
//! through the pure codecs; bad bytes from a client close that connection or are ignored,
//! never crash the simulator.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{broadcast, watch};

use crate::protocol::dashboard::{self, Command};
use crate::protocol::primary::{
    self, CartesianInfo, JointState, MasterBoardData, Package, RobotMessage, RobotModeData,
    SubPackage,
};
use crate::protocol::realtime::{Layout, RealtimeState};
use crate::protocol::rtde::{
    self, ClientMessage, ControllerVersion, RtdeType, ServerMessage, Value, robot_mode,
    runtime_state,
};
use crate::protocol::urscript::ScriptSplitter;

use super::control::ControlCommand;
use super::controller::{Controller, SimState};

/// State shared by the tick task, the connections and the handle.
pub(super) struct Shared {
    pub(super) controller: Mutex<Controller>,
    pub(super) state_tx: watch::Sender<Arc<SimState>>,
    pub(super) messages: broadcast::Sender<RobotMessage>,
    pub(super) next_client: AtomicU64,
    pub(super) model_name: String,
    pub(super) version: ControllerVersion,
    pub(super) tick_hz: f64,
    pub(super) rtde_protocol_max: u16,
}

impl Shared {
    pub(super) fn lock(&self) -> MutexGuard<'_, Controller> {
        // A poisoned lock means a panic elsewhere; the simulator keeps serving what it has.
        self.controller.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Runs one control line. The change is published with the next tick (clients see it in
    /// the next package, as with a real input edge).
    pub(super) fn control(&self, line: &str) -> String {
        match ControlCommand::parse(line) {
            Ok(cmd) => self.lock().control(&cmd),
            Err(e) => format!("error: {e}"),
        }
    }
}

/// Steps the controller at the controller's rate and publishes each state. Controller time
/// advances by exactly one period per tick, as on a real controller; when the scheduler wakes
/// late, the due ticks are stepped at once and only the newest state is published (clients see
/// a skipped package, which is what happened).
pub(super) async fn tick_loop(shared: Arc<Shared>) {
    let period = Duration::from_secs_f64(1.0 / shared.tick_hz);
    let mut interval = tokio::time::interval(period);
    interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let start = tokio::time::Instant::now();
    let mut done: u64 = 0;
    loop {
        interval.tick().await;
        let due = (start.elapsed().as_secs_f64() * shared.tick_hz) as u64;
        let (state, messages) = {
            let mut c = shared.lock();
            // At most one second of catch-up, so a stalled process does not spin afterwards.
            let steps = due.saturating_sub(done).clamp(1, shared.tick_hz as u64);
            if steps > 1 {
                c.host_stalled((steps - 1) as f64 / shared.tick_hz);
            }
            for _ in 0..steps {
                c.step(1.0 / shared.tick_hz);
            }
            done = due.max(done + steps);
            (c.snapshot(), c.drain_messages())
        };
        for m in messages {
            // No subscriber is fine: nobody listens on the primary port.
            let _ = shared.messages.send(m);
        }
        shared.state_tx.send_replace(Arc::new(state));
    }
}

/// Which server a listener belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Port {
    Dashboard,
    Primary,
    Secondary,
    Realtime,
    Rtde,
    /// The test-control port (`control.rs`).
    Control,
}

pub(super) async fn accept_loop(listener: TcpListener, port: Port, shared: Arc<Shared>) {
    loop {
        let (stream, peer) = match listener.accept().await {
            Ok(x) => x,
            Err(e) => {
                tracing::warn!(error = %e, ?port, "sim-robot accept failed");
                tokio::time::sleep(Duration::from_millis(50)).await;
                continue;
            }
        };
        let _ = stream.set_nodelay(true);
        let shared = shared.clone();
        tokio::spawn(async move {
            let result = match port {
                Port::Dashboard => serve_dashboard(stream, &shared).await,
                Port::Primary => serve_primary(stream, &shared, true).await,
                Port::Secondary => serve_primary(stream, &shared, false).await,
                Port::Realtime => serve_realtime(stream, &shared).await,
                Port::Rtde => serve_rtde(stream, &shared).await,
                Port::Control => serve_control(stream, &shared).await,
            };
            if let Err(e) = result {
                tracing::debug!(error = %e, ?port, %peer, "sim-robot connection closed");
            }
        });
    }
}

async fn serve_dashboard(mut stream: TcpStream, shared: &Shared) -> std::io::Result<()> {
    stream
        .write_all(format!("{}\n", dashboard::GREETING).as_bytes())
        .await?;
    let mut buf = Vec::new();
    let mut chunk = [0u8; 1024];
    loop {
        let n = stream.read(&mut chunk).await?;
        if n == 0 {
            return Ok(());
        }
        buf.extend_from_slice(&chunk[..n]);
        loop {
            let (line, used) = match dashboard::split_line(&buf) {
                Ok(Some(x)) => x,
                Ok(None) => break,
                Err(e) => return Err(std::io::Error::other(e)),
            };
            buf.drain(..used);
            let cmd = Command::parse(&line);
            let reply = shared.lock().dashboard(&cmd, &shared.model_name);
            stream.write_all(format!("{reply}\n").as_bytes()).await?;
            if cmd == Command::Quit {
                return Ok(());
            }
        }
    }
}

/// The control port: one command line in, one reply line out (`control.rs`).
async fn serve_control(mut stream: TcpStream, shared: &Shared) -> std::io::Result<()> {
    let mut buf = Vec::new();
    let mut chunk = [0u8; 4096];
    loop {
        let n = stream.read(&mut chunk).await?;
        if n == 0 {
            return Ok(());
        }
        buf.extend_from_slice(&chunk[..n]);
        loop {
            let (line, used) = match dashboard::split_line(&buf) {
                Ok(Some(x)) => x,
                Ok(None) => break,
                Err(e) => return Err(std::io::Error::other(e)),
            };
            buf.drain(..used);
            let reply = shared.control(&line);
            stream.write_all(format!("{reply}\n").as_bytes()).await?;
        }
    }
}

fn load_scripts(
    shared: &Shared,
    splitter: &mut ScriptSplitter,
    bytes: &[u8],
) -> std::io::Result<()> {
    let programs = splitter.push(bytes).map_err(std::io::Error::other)?;
    for text in programs {
        shared.lock().load_script(&text);
    }
    Ok(())
}

fn version_message(v: ControllerVersion) -> Package {
    Package::RobotMessage(RobotMessage::Version {
        timestamp: 0,
        source: -2,
        project_name: "URControl".to_owned(),
        major: u8::try_from(v.major).unwrap_or(u8::MAX),
        minor: u8::try_from(v.minor).unwrap_or(u8::MAX),
        bugfix: i32::try_from(v.bugfix).unwrap_or(i32::MAX),
        build: i32::try_from(v.build).unwrap_or(i32::MAX),
        build_date: "13-12-2026, 00:00:00".to_owned(),
    })
}

fn robot_state_package(s: &SimState, layout: primary::Layout) -> Package {
    let running = s.runtime_state == runtime_state::PLAYING;
    let mode = RobotModeData {
        timestamp: (s.timestamp * 1e6) as u64,
        real_robot_connected: true,
        real_robot_enabled: true,
        robot_power_on: s.robot_status_bits() & 1 == 1,
        emergency_stopped: false,
        protective_stopped: s.safety_mode == rtde::safety_mode::PROTECTIVE_STOP,
        program_running: running,
        program_paused: s.runtime_state == runtime_state::PAUSED,
        robot_mode: i8::try_from(s.robot_mode).unwrap_or(-1),
        control_mode: 0,
        target_speed_fraction: s.target_speed_fraction,
        speed_scaling: s.speed_scaling,
        target_speed_fraction_limit: 1.0,
    };
    let joints = std::array::from_fn(|i| JointState {
        q_actual: s.q[i],
        q_target: s.q[i],
        qd_actual: s.qd[i],
        i_actual: 0.0,
        v_actual: 48.0,
        t_motor: 30.0,
        t_micro: 35.0,
        joint_mode: joint_mode(s) as u8,
    });
    // Inputs and outputs are 18 bits wide (standard, configurable, tool).
    let io_bits = |bits: u64| u32::try_from(bits & 0x3_ffff).unwrap_or(0);
    let master_board = MasterBoardData {
        digital_input_bits: io_bits(s.digital_inputs),
        digital_output_bits: io_bits(s.digital_outputs),
        temperature: 35.0,
        robot_voltage_48v: 48.0,
        robot_current: 0.0,
        safety_mode: u8::try_from(s.safety_mode).unwrap_or(0),
        in_reduced_mode: s.safety_mode == rtde::safety_mode::REDUCED,
    };
    // The order of a real controller's stream: mode, joints, (tool), master board, cartesian.
    Package::RobotState(vec![
        SubPackage::RobotMode(mode),
        SubPackage::Joint(joints),
        master_board.to_sub_package(layout),
        SubPackage::Cartesian(CartesianInfo {
            tcp: s.tcp_pose,
            tcp_offset: [0.0; 6],
        }),
    ])
}

fn joint_mode(s: &SimState) -> i32 {
    // 253 JOINT_RUNNING_MODE, 239 JOINT_POWER_OFF_MODE.
    if s.robot_mode == robot_mode::RUNNING {
        253
    } else {
        239
    }
}

/// 30001 (primary: state, version and every robot message) and 30002 (secondary: state and
/// version). Both take URScript. Robot state is written in the layout of the claimed
/// controller version (python-urx tells 3.0, 3.2 and later apart by the `RobotModeData` length).
async fn serve_primary(
    stream: TcpStream,
    shared: &Shared,
    primary_port: bool,
) -> std::io::Result<()> {
    // Before 3.0 (CB2) the protocol differs; the simulator claims no such version but writes
    // the newest layout rather than refuse.
    let layout = primary::Layout::for_version(shared.version.major, shared.version.minor)
        .unwrap_or_default();
    let (mut rd, mut wr) = stream.into_split();
    let mut messages = shared.messages.subscribe();
    let mut out = Vec::new();
    version_message(shared.version).encode(&mut out);
    wr.write_all(&out).await?;
    let mut state_timer = tokio::time::interval(Duration::from_millis(100));
    let mut splitter = ScriptSplitter::new();
    let mut chunk = vec![0u8; 16 * 1024];
    loop {
        out.clear();
        tokio::select! {
            n = rd.read(&mut chunk) => {
                let n = n?;
                if n == 0 {
                    return Ok(());
                }
                load_scripts(shared, &mut splitter, &chunk[..n])?;
            }
            _ = state_timer.tick() => {
                let state = shared.state_tx.borrow().clone();
                robot_state_package(&state, layout).encode_with(layout, &mut out);
            }
            m = messages.recv(), if primary_port => match m {
                Ok(m) => Package::RobotMessage(m).encode(&mut out),
                Err(broadcast::error::RecvError::Lagged(_)) => {}
                Err(broadcast::error::RecvError::Closed) => return Ok(()),
            },
        }
        if !out.is_empty() {
            wr.write_all(&out).await?;
        }
    }
}

fn realtime_state(s: &SimState) -> RealtimeState {
    RealtimeState {
        time: s.timestamp,
        q_target: s.q,
        qd_target: s.qd,
        qdd_target: s.qdd,
        q_actual: s.q,
        qd_actual: s.qd,
        tool_vector_actual: s.tcp_pose,
        tcp_speed_actual: s.tcp_speed,
        tool_vector_target: s.tcp_pose,
        tcp_speed_target: s.tcp_speed,
        motor_temperatures: [30.0; 6],
        controller_timer: s.timestamp,
        robot_mode: f64::from(s.robot_mode),
        joint_modes: [f64::from(joint_mode(s)); 6],
        safety_mode: f64::from(s.safety_mode),
        tool_accelerometer: [0.0, 0.0, 9.81],
        speed_scaling: s.speed_scaling,
        v_main: 48.0,
        v_robot: 48.0,
        v_actual: [48.0; 6],
        digital_outputs: s.digital_outputs,
        digital_input_bits: s.digital_inputs,
        elbow_position: s.elbow_position,
        program_state: f64::from(s.runtime_state),
        safety_status: f64::from(s.safety_mode),
        ..RealtimeState::default()
    }
}

/// 30003: the realtime packet every tick, and URScript.
async fn serve_realtime(stream: TcpStream, shared: &Shared) -> std::io::Result<()> {
    // Before 3.0 (CB2) the packet differs; the simulator claims no such version but writes the
    // oldest layout it knows rather than refuse.
    let layout =
        Layout::for_version(shared.version.major, shared.version.minor).unwrap_or(Layout::V1044);
    let (mut rd, mut wr) = stream.into_split();
    let mut state_rx = shared.state_tx.subscribe();
    let mut splitter = ScriptSplitter::new();
    let mut chunk = vec![0u8; 16 * 1024];
    let mut out = Vec::with_capacity(layout.len());
    loop {
        tokio::select! {
            n = rd.read(&mut chunk) => {
                let n = n?;
                if n == 0 {
                    return Ok(());
                }
                load_scripts(shared, &mut splitter, &chunk[..n])?;
            }
            changed = state_rx.changed() => {
                if changed.is_err() {
                    return Ok(());
                }
                let state = state_rx.borrow_and_update().clone();
                out.clear();
                realtime_state(&state).encode(layout, &mut out);
                wr.write_all(&out).await?;
            }
        }
    }
}

struct OutputRecipe {
    id: u8,
    names: Vec<String>,
    divisor: u64,
    next_tick: u64,
}

struct InputRecipe {
    names: Vec<String>,
    types: Vec<RtdeType>,
}

/// One RTDE client session (several run at once, each with its own recipes).
async fn serve_rtde(stream: TcpStream, shared: &Shared) -> std::io::Result<()> {
    let client = shared.next_client.fetch_add(1, Ordering::Relaxed);
    let result = rtde_session(stream, shared, client).await;
    shared.lock().release_inputs(client);
    result
}

async fn rtde_session(stream: TcpStream, shared: &Shared, client: u64) -> std::io::Result<()> {
    let (mut rd, mut wr) = stream.into_split();
    let mut state_rx = shared.state_tx.subscribe();
    let mut version: u16 = 1;
    let mut output: Option<OutputRecipe> = None;
    let mut inputs: BTreeMap<u8, InputRecipe> = BTreeMap::new();
    let (mut next_out_id, mut next_in_id) = (1u8, 1u8);
    let mut started = false;
    let mut buf: Vec<u8> = Vec::new();
    let mut chunk = vec![0u8; 64 * 1024];
    let mut out = Vec::new();
    let mut bad_data = 0u64;
    loop {
        out.clear();
        tokio::select! {
            n = rd.read(&mut chunk) => {
                let n = n?;
                if n == 0 {
                    return Ok(());
                }
                buf.extend_from_slice(&chunk[..n]);
                let mut used_total = 0;
                loop {
                    let (frame, used) = match rtde::decode_frame(&buf[used_total..]) {
                        Ok(Some(x)) => x,
                        Ok(None) => break,
                        Err(e) => return Err(std::io::Error::other(e)),
                    };
                    used_total += used;
                    let msg = match ClientMessage::decode(frame, version) {
                        Ok(m) => m,
                        Err(e) => {
                            tracing::debug!(error = %e, client, "sim-robot: bad RTDE package ignored");
                            continue;
                        }
                    };
                    let reply = match msg {
                        ClientMessage::RequestProtocolVersion(v) => {
                            let ok = v == 1 || (v == 2 && shared.rtde_protocol_max >= 2);
                            if ok {
                                version = v;
                            }
                            Some(ServerMessage::ProtocolVersionAccepted(ok))
                        }
                        ClientMessage::GetUrcontrolVersion => Some(ServerMessage::UrcontrolVersion(shared.version)),
                        ClientMessage::SetupOutputs { frequency, names } => {
                            let types: Vec<RtdeType> =
                                names.iter().map(|n| rtde::output_type(n).unwrap_or(RtdeType::NotFound)).collect();
                            let ok = !names.is_empty() && types.iter().all(|t| t.is_data());
                            let id = if ok {
                                let id = next_out_id;
                                next_out_id = next_out_id.checked_add(1).unwrap_or(1);
                                let max = shared.tick_hz;
                                let f = frequency.filter(|f| f.is_finite() && *f > 0.0).map_or(max, |f| f.min(max));
                                let divisor = ((max / f).round() as u64).max(1);
                                output = Some(OutputRecipe { id, names, divisor, next_tick: 0 });
                                id
                            } else {
                                0
                            };
                            Some(ServerMessage::SetupOutputs { recipe_id: (version >= 2).then_some(id), types })
                        }
                        ClientMessage::SetupInputs { names } => {
                            let (ok, types) = shared.lock().claim_inputs(client, &names);
                            let id = if ok {
                                let id = next_in_id;
                                next_in_id = next_in_id.checked_add(1).unwrap_or(1);
                                inputs.insert(id, InputRecipe { names, types: types.clone() });
                                id
                            } else {
                                0
                            };
                            Some(ServerMessage::SetupInputs { recipe_id: id, types })
                        }
                        ClientMessage::Start => {
                            started = output.is_some();
                            Some(ServerMessage::StartAccepted(started))
                        }
                        ClientMessage::Pause => {
                            started = false;
                            Some(ServerMessage::PauseAccepted(true))
                        }
                        ClientMessage::Data { recipe_id, payload } => {
                            match inputs.get(&recipe_id).map(|r| (r, rtde::decode_values(&r.types, &payload))) {
                                Some((recipe, Ok(values))) => shared.lock().apply_inputs(&recipe.names, &values),
                                _ => {
                                    bad_data += 1;
                                    if bad_data.is_power_of_two() {
                                        tracing::debug!(client, recipe_id, bad_data, "sim-robot: input package for no recipe");
                                    }
                                }
                            }
                            None
                        }
                        ClientMessage::Text(t) => {
                            tracing::debug!(client, message = %t.message, "sim-robot: RTDE text message");
                            None
                        }
                    };
                    if let Some(reply) = reply
                        && let Err(e) = reply.encode(version, &mut out)
                    {
                        tracing::warn!(error = %e, "sim-robot: cannot encode RTDE reply");
                    }
                }
                buf.drain(..used_total);
            }
            changed = state_rx.changed(), if started => {
                if changed.is_err() {
                    return Ok(());
                }
                let state = state_rx.borrow_and_update().clone();
                if let Some(recipe) = &mut output
                    && state.tick >= recipe.next_tick
                {
                    recipe.next_tick = state.tick + recipe.divisor;
                    let values: Vec<Value> = recipe.names.iter().map(|n| output_value(&state, n)).collect();
                    if let Err(e) = rtde::encode_output_data(version, recipe.id, &values, &mut out) {
                        tracing::warn!(error = %e, "sim-robot: output recipe too large");
                    }
                }
            }
        }
        if !out.is_empty() {
            wr.write_all(&out).await?;
        }
    }
}

/// The value of an output field, with the field's real type.
pub(super) fn output_value(s: &SimState, name: &str) -> Value {
    let v6 = Value::Vector6d;
    match name {
        "timestamp" => Value::Double(s.timestamp),
        "actual_q" | "target_q" => v6(s.q),
        "actual_qd" | "target_qd" => v6(s.qd),
        "target_qdd" => v6(s.qdd),
        "actual_TCP_pose" | "target_TCP_pose" => v6(s.tcp_pose),
        "actual_TCP_speed" | "target_TCP_speed" => v6(s.tcp_speed),
        "joint_temperatures" => v6([30.0; 6]),
        "actual_joint_voltage" => v6([48.0; 6]),
        "speed_scaling" => Value::Double(s.speed_scaling),
        "target_speed_fraction" => Value::Double(s.target_speed_fraction),
        "runtime_state" => Value::Uint32(s.runtime_state),
        "robot_mode" => Value::Int32(s.robot_mode),
        "safety_mode" | "safety_status" => Value::Int32(s.safety_mode),
        "robot_status_bits" => Value::Uint32(s.robot_status_bits()),
        "safety_status_bits" => Value::Uint32(s.safety_status_bits()),
        "joint_mode" => Value::Vector6Int32([joint_mode(s); 6]),
        "actual_digital_output_bits" => Value::Uint64(s.digital_outputs),
        "actual_digital_input_bits" => Value::Uint64(s.digital_inputs),
        "actual_configurable_digital_input_bits" => Value::Uint64((s.digital_inputs >> 8) & 0xff),
        "actual_configurable_digital_output_bits" => Value::Uint64((s.digital_outputs >> 8) & 0xff),
        "actual_tool_accelerometer" => Value::Vector3d([0.0, 0.0, 9.81]),
        "elbow_position" => Value::Vector3d(s.elbow_position),
        "actual_main_voltage" | "actual_robot_voltage" => Value::Double(48.0),
        "actual_execution_time" => Value::Double(0.3),
        _ => {
            if let Some(v) = s.inputs.get(name) {
                return *v;
            }
            let ty = rtde::output_type(name).unwrap_or(RtdeType::Double);
            Value::zero(ty).unwrap_or(Value::Double(0.0))
        }
    }
}
