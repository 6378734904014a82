//! cellguard's robot link against `sim-robot` over loopback: the RTDE server's protocol
//! behaviour (v1/v2, NOT_FOUND, IN_USE, inputs before START, several clients), the dashboard,
//! primary and realtime servers, and the robot task (500 Hz stream, slider, stop, task cycle,
//! reconnect after a simulator restart, watchdog stop when the heartbeat stops, final stop on
//! shutdown). Every simulator here uses ephemeral ports; bounded waits, no sleeps as sync.

use std::sync::Arc;
use std::time::Duration;

use tokio::io::{AsyncBufReadExt, AsyncReadExt, AsyncWriteExt, BufReader};
use tokio::net::TcpStream;
use tokio::sync::mpsc;

use cellguard::core::{Input, RobotCommand, RobotFinding};
use cellguard::kinematics::{RobotModel, pose_to_ur};
use cellguard::metrics::Metrics;
use cellguard::protocol::primary::{Package, RobotMessage};
use cellguard::protocol::realtime::{Layout, RealtimeState};
use cellguard::protocol::rtde::{
    self, ClientMessage, ControllerVersion, RtdeType, ServerMessage, Value, runtime_state,
};
use cellguard::sim::robot::{PortSpec, SimRobot, SimRobotHandle, SimRobotOptions, SimState};
use cellguard::tasks::controller::{Clock, Command, Stamped};
use cellguard::tasks::robot::{
    ControlStyle, Escalation, RobotLinkConfig, RobotLinkStats, RobotTask, TaskConfig,
};

const WAIT: Duration = Duration::from_secs(10);

fn sim(version: &str) -> SimRobotHandle {
    SimRobot::start(SimRobotOptions {
        controller_version: ControllerVersion::parse(version).unwrap(),
        ..SimRobotOptions::default()
    })
    .unwrap()
}

/// A raw RTDE client over the codec, for the server-side checks.
struct Raw {
    stream: TcpStream,
    buf: Vec<u8>,
    version: u16,
}

impl Raw {
    async fn connect(sim: &SimRobotHandle) -> Raw {
        Raw {
            stream: TcpStream::connect(sim.ports().rtde).await.unwrap(),
            buf: Vec::new(),
            version: 1,
        }
    }
    async fn send(&mut self, msg: ClientMessage) {
        let mut out = Vec::new();
        msg.encode(self.version, &mut out).unwrap();
        self.stream.write_all(&out).await.unwrap();
    }
    async fn recv(&mut self) -> ServerMessage {
        loop {
            if let Some((frame, used)) = rtde::decode_frame(&self.buf).unwrap() {
                let msg = ServerMessage::decode(frame, self.version).unwrap();
                self.buf.drain(..used);
                return msg;
            }
            let mut chunk = [0u8; 4096];
            let n = tokio::time::timeout(WAIT, self.stream.read(&mut chunk))
                .await
                .unwrap()
                .unwrap();
            assert!(n > 0, "server closed");
            self.buf.extend_from_slice(&chunk[..n]);
        }
    }
    async fn request(&mut self, msg: ClientMessage) -> ServerMessage {
        self.send(msg).await;
        self.recv().await
    }
}

/// Controller timestamps of consecutive packages: strictly increasing, and each step a whole
/// number of the controller's `tick`s, at least `min_ticks` of them (the recipe's divisor).
/// Not exactly one period: on a loaded host the simulator skips ticks, stepping the due ones
/// at once and publishing only the newest (steps of 0.008, 0.016, 0.048 s at 125 Hz).
fn assert_whole_ticks(stamps: &[f64], tick: f64, min_ticks: f64, what: &str) {
    assert!(stamps.len() >= 2, "{what}: too few packages: {stamps:?}");
    for w in stamps.windows(2) {
        let step = w[1] - w[0];
        let n = (step / tick).round();
        assert!(
            step > 0.0 && n >= min_ticks && (step - n * tick).abs() < 1e-9,
            "{what}: a step of {step} s is not a whole number (>= {min_ticks}) of {tick} s ticks: {stamps:?}"
        );
    }
}

#[tokio::test]
async fn rtde_v1_and_v2_setup_types_and_data() {
    let sim = sim("3.15.0.1");
    // v1: no frequency, no recipe ids in data, always the controller maximum (125 Hz).
    let mut c = Raw::connect(&sim).await;
    assert_eq!(
        c.request(ClientMessage::RequestProtocolVersion(1)).await,
        ServerMessage::ProtocolVersionAccepted(true)
    );
    let ServerMessage::UrcontrolVersion(v) = c.request(ClientMessage::GetUrcontrolVersion).await
    else {
        panic!()
    };
    assert_eq!((v.major, v.minor), (3, 15));
    let names = [
        "timestamp",
        "actual_q",
        "runtime_state",
        "joint_mode",
        "payload_cog",
    ]
    .map(String::from)
    .to_vec();
    let reply = c
        .request(ClientMessage::SetupOutputs {
            frequency: None,
            names,
        })
        .await;
    let types = vec![
        RtdeType::Double,
        RtdeType::Vector6d,
        RtdeType::Uint32,
        RtdeType::Vector6Int32,
        RtdeType::Vector3d,
    ];
    assert_eq!(
        reply,
        ServerMessage::SetupOutputs {
            recipe_id: None,
            types: types.clone()
        }
    );
    assert_eq!(
        c.request(ClientMessage::Start).await,
        ServerMessage::StartAccepted(true)
    );
    let mut stamps = Vec::new();
    for _ in 0..20 {
        let ServerMessage::Data {
            recipe_id: None,
            payload,
        } = c.recv().await
        else {
            panic!("v1 data")
        };
        let values = rtde::decode_values(&types, &payload).unwrap();
        let Value::Double(t) = values[0] else {
            panic!()
        };
        stamps.push(t);
        assert_eq!(
            values[1],
            Value::Vector6d(cellguard::sim::robot::DEFAULT_Q0)
        );
    }
    assert_whole_ticks(&stamps, 0.008, 1.0, "125 Hz ticks");
    assert_eq!(
        c.request(ClientMessage::Pause).await,
        ServerMessage::PauseAccepted(true)
    );

    // v2 on a second client at once: frequency divisor, NOT_FOUND with recipe id 0.
    let mut d = Raw::connect(&sim).await;
    assert_eq!(
        d.request(ClientMessage::RequestProtocolVersion(2)).await,
        ServerMessage::ProtocolVersionAccepted(true)
    );
    d.version = 2;
    let bad = d
        .request(ClientMessage::SetupOutputs {
            frequency: Some(125.0),
            names: vec!["timestamp".into(), "warp_drive".into()],
        })
        .await;
    assert_eq!(
        bad,
        ServerMessage::SetupOutputs {
            recipe_id: Some(0),
            types: vec![RtdeType::Double, RtdeType::NotFound]
        }
    );
    let ok = d
        .request(ClientMessage::SetupOutputs {
            frequency: Some(62.5),
            names: vec!["timestamp".into()],
        })
        .await;
    assert_eq!(
        ok,
        ServerMessage::SetupOutputs {
            recipe_id: Some(1),
            types: vec![RtdeType::Double]
        }
    );
    assert_eq!(
        d.request(ClientMessage::Start).await,
        ServerMessage::StartAccepted(true)
    );
    let mut stamps = Vec::new();
    for _ in 0..20 {
        let ServerMessage::Data {
            recipe_id: Some(1),
            payload,
        } = d.recv().await
        else {
            panic!("v2 data")
        };
        stamps.push(f64::from_be_bytes(payload.try_into().unwrap()));
    }
    assert_whole_ticks(&stamps, 0.008, 2.0, "62.5 Hz = every 2nd tick");
}

/// Issue 10: another client (here as the UR ROS 2 driver's default input recipe does) owns the
/// slider: cellguard's setup fails with `IN_USE`, naming the field and saying how to coexist.
#[tokio::test]
async fn an_input_owned_by_another_client_is_refused_with_the_field_and_the_ros2_fix() {
    let sim = sim("5.11.0.1");
    let mut driver = Raw::connect(&sim).await;
    driver
        .request(ClientMessage::RequestProtocolVersion(2))
        .await;
    driver.version = 2;
    let names = ["speed_slider_mask", "speed_slider_fraction"]
        .map(String::from)
        .to_vec();
    let ServerMessage::SetupInputs { recipe_id: 1, .. } =
        driver.request(ClientMessage::SetupInputs { names }).await
    else {
        panic!("the driver's recipe")
    };
    let Err(err) = cellguard::tasks::robot::RtdeSession::connect(
        &sim.ports().rtde.to_string(),
        WAIT,
        Some(500.0),
        "input_int_register_24",
        false,
        false,
    )
    .await
    else {
        panic!("IN_USE did not refuse cellguard's recipe")
    };
    let text = err.to_string();
    assert!(
        text.contains("speed_slider_mask=IN_USE") && text.contains("IN_USE"),
        "{text}"
    );
    assert!(
        text.contains("ROS 2") && text.contains("input_recipe_filename"),
        "{text}"
    );
}

#[tokio::test]
async fn inputs_apply_before_start_and_are_owned_per_client() {
    let sim = sim("5.11.0.1");
    let mut a = Raw::connect(&sim).await;
    a.request(ClientMessage::RequestProtocolVersion(2)).await;
    a.version = 2;
    // ur-rtde's RTDEIOInterface style: a trailing comma, no START, register repeated per recipe.
    let mut r1 = Vec::new();
    ClientMessage::SetupInputs {
        names: vec!["input_int_register_23".into()],
    }
    .encode(2, &mut r1)
    .unwrap();
    a.stream.write_all(&r1).await.unwrap();
    let ServerMessage::SetupInputs { recipe_id: 1, .. } = a.recv().await else {
        panic!("recipe 1")
    };
    let names = [
        "input_int_register_23",
        "speed_slider_mask",
        "speed_slider_fraction",
        "",
    ]
    .map(String::from)
    .to_vec();
    let reply = a.request(ClientMessage::SetupInputs { names }).await;
    assert_eq!(
        reply,
        ServerMessage::SetupInputs {
            recipe_id: 2,
            types: vec![RtdeType::Int32, RtdeType::Uint32, RtdeType::Double]
        }
    );
    let mut out = Vec::new();
    rtde::encode_input_data(
        2,
        &[Value::Int32(22), Value::Uint32(1), Value::Double(0.3)],
        &mut out,
    )
    .unwrap();
    a.stream.write_all(&out).await.unwrap();
    let (s, ok) = sim.wait_for(WAIT, |s| s.target_speed_fraction == 0.3).await;
    assert!(
        ok,
        "slider applied without START: {}",
        s.target_speed_fraction
    );

    let mut b = Raw::connect(&sim).await;
    b.request(ClientMessage::RequestProtocolVersion(2)).await;
    b.version = 2;
    let reply = b
        .request(ClientMessage::SetupInputs {
            names: vec![
                "speed_slider_fraction".into(),
                "input_double_register_30".into(),
            ],
        })
        .await;
    assert_eq!(
        reply,
        ServerMessage::SetupInputs {
            recipe_id: 0,
            types: vec![RtdeType::InUse, RtdeType::Double]
        }
    );
    let reply = b
        .request(ClientMessage::SetupInputs {
            names: vec!["no_such_input".into()],
        })
        .await;
    assert_eq!(
        reply,
        ServerMessage::SetupInputs {
            recipe_id: 0,
            types: vec![RtdeType::NotFound]
        }
    );
    // Pause is answered even when never started (ur-rtde's disconnect waits for it).
    assert_eq!(
        a.request(ClientMessage::Pause).await,
        ServerMessage::PauseAccepted(true)
    );
    drop(a);
    // The owner left: the input is free again.
    let deadline = tokio::time::Instant::now() + WAIT;
    loop {
        let reply = b
            .request(ClientMessage::SetupInputs {
                names: vec!["speed_slider_fraction".into()],
            })
            .await;
        if let ServerMessage::SetupInputs { recipe_id: 1.., .. } = reply {
            break;
        }
        assert!(
            tokio::time::Instant::now() < deadline,
            "input never released"
        );
        tokio::task::yield_now().await;
    }
}

#[tokio::test]
async fn dashboard_primary_and_realtime_servers() {
    let sim = sim("5.11.0.108249");
    let dash = TcpStream::connect(sim.ports().dashboard).await.unwrap();
    let (rd, mut wr) = dash.into_split();
    let mut lines = BufReader::new(rd).lines();
    let mut next = async || {
        tokio::time::timeout(WAIT, lines.next_line())
            .await
            .unwrap()
            .unwrap()
            .unwrap()
    };
    assert_eq!(next().await, "Connected: Universal Robots Dashboard Server");
    for (cmd, reply) in [
        ("robotmode", "Robotmode: RUNNING"),
        ("safetymode", "Safetymode: NORMAL"),
        ("running", "Program running: false"),
        ("play", "Failed to execute: play"),
        ("get robot model", "UR10"),
        ("PolyscopeVersion", "URSoftware 5.11.0.108249 (Dec 13 2026)"),
        ("power off", "Powering off"),
        ("robotmode", "Robotmode: POWER_OFF"),
        ("power on", "Powering on"),
        ("brake release", "Brake releasing"),
        ("robotmode", "Robotmode: RUNNING"),
        ("fly", "could not understand: 'fly'"),
    ] {
        wr.write_all(format!("{cmd}\n").as_bytes()).await.unwrap();
        assert_eq!(next().await, reply, "{cmd}");
    }

    // Primary: the version message first, then robot state; a bad script on the secondary
    // port comes back as a runtime exception on the primary port only.
    let mut primary = TcpStream::connect(sim.ports().primary).await.unwrap();
    let mut buf = Vec::new();
    let read_package = async |stream: &mut TcpStream, buf: &mut Vec<u8>| loop {
        if let Some((p, used)) = Package::decode(buf).unwrap() {
            buf.drain(..used);
            return p;
        }
        let mut chunk = [0u8; 4096];
        let n = tokio::time::timeout(WAIT, stream.read(&mut chunk))
            .await
            .unwrap()
            .unwrap();
        assert!(n > 0);
        buf.extend_from_slice(&chunk[..n]);
    };
    let first = read_package(&mut primary, &mut buf).await;
    assert!(
        matches!(
            first,
            Package::RobotMessage(RobotMessage::Version {
                major: 5,
                minor: 11,
                ..
            })
        ),
        "{first:?}"
    );
    let mut secondary = TcpStream::connect(sim.ports().secondary).await.unwrap();
    secondary
        .write_all(b"def bad():\n  textmsg(\"hi\")\n  warp(9)\nend\n")
        .await
        .unwrap();
    loop {
        if let Package::RobotMessage(RobotMessage::RuntimeException { line, text, .. }) =
            read_package(&mut primary, &mut buf).await
        {
            assert_eq!(line, 3);
            assert!(text.contains("warp"), "{text}");
            break;
        }
    }

    // Realtime: the 1220-byte layout for 5.10+, with q and the TCP pose from FK.
    let mut realtime = TcpStream::connect(sim.ports().realtime).await.unwrap();
    let mut rbuf = Vec::new();
    let state = loop {
        if let Some((s, layout, _)) = RealtimeState::decode(&rbuf).unwrap() {
            assert_eq!(layout, Layout::V1220);
            break s;
        }
        let mut chunk = [0u8; 4096];
        let n = tokio::time::timeout(WAIT, realtime.read(&mut chunk))
            .await
            .unwrap()
            .unwrap();
        rbuf.extend_from_slice(&chunk[..n]);
    };
    assert_eq!(state.q_actual, cellguard::sim::robot::DEFAULT_Q0);
    assert_eq!(
        state.tool_vector_actual,
        pose_to_ur(&RobotModel::by_name("ur10").unwrap().fk(&state.q_actual).tcp)
    );
}

struct Client {
    commands_tx: mpsc::Sender<Command>,
    inputs_rx: mpsc::Receiver<Stamped>,
    stats: Arc<RobotLinkStats>,
    task: tokio::task::JoinHandle<Result<(), cellguard::tasks::robot::RobotLinkError>>,
}

fn waypoints() -> Vec<[f64; 6]> {
    vec![
        [0.0, -1.5, 1.5, -1.5, -1.5, 0.0],
        [0.6, -1.3, 1.3, -1.5, -1.5, 0.3],
    ]
}

fn task_style() -> ControlStyle {
    ControlStyle::Task(TaskConfig {
        waypoints: waypoints(),
        joint_speed_rad_s: 1.5,
        joint_acceleration_rad_s2: 4.0,
    })
}

fn client(sim: &SimRobotHandle, control: ControlStyle) -> Client {
    client_with(sim, control, |_| {})
}

/// [`client`] with a config edit.
fn client_with(
    sim: &SimRobotHandle,
    control: ControlStyle,
    edit: impl FnOnce(&mut RobotLinkConfig),
) -> Client {
    let p = sim.ports();
    let mut config = RobotLinkConfig::for_sim("127.0.0.1", 0, control);
    config.rtde_port = p.rtde.port();
    config.dashboard_port = p.dashboard.port();
    config.script_port = p.secondary.port();
    config.reconnect_backoff_max = Duration::from_millis(200);
    edit(&mut config);
    let (commands_tx, commands_rx) = mpsc::channel(16);
    let (inputs_tx, inputs_rx) = mpsc::channel(16);
    let stats = Arc::new(RobotLinkStats::default());
    let task = RobotTask {
        config,
        clock: Clock::start(),
        commands_rx,
        inputs_tx,
        metrics: Arc::new(Metrics::new()),
        stats: stats.clone(),
        liveness: None,
    };
    Client {
        commands_tx,
        inputs_rx,
        stats,
        task: tokio::spawn(task.run()),
    }
}

impl Client {
    async fn next(&mut self) -> Input {
        tokio::time::timeout(WAIT, self.inputs_rx.recv())
            .await
            .expect("an input in time")
            .expect("task alive")
            .input
    }
    async fn until_link_up(&mut self) {
        while !matches!(self.next().await, Input::RobotLinkUp) {}
    }
    /// The next finding set the task reports that satisfies `pred` (earlier ones skipped).
    async fn until_findings(
        &mut self,
        what: &str,
        mut pred: impl FnMut(&[RobotFinding]) -> bool,
    ) -> Vec<RobotFinding> {
        let deadline = tokio::time::Instant::now() + WAIT;
        loop {
            let next = tokio::time::timeout_at(deadline, self.inputs_rx.recv())
                .await
                .unwrap_or_else(|_| panic!("no findings {what} within {WAIT:?}"))
                .expect("task alive");
            if let Input::RobotFindings(f) = next.input
                && pred(&f)
            {
                return f;
            }
        }
    }
    async fn command(&self, command: RobotCommand) {
        self.commands_tx
            .send(Command {
                command,
                decided_from: None,
            })
            .await
            .unwrap();
    }
}

fn near(a: &[f64; 6], b: &[f64; 6]) -> bool {
    a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-3)
}

#[tokio::test]
async fn client_streams_at_500_hz_and_drives_the_slider() {
    let sim = sim("5.11.0.1");
    let mut c = client(&sim, task_style());
    c.until_link_up().await;
    let mut stamps = Vec::new();
    while stamps.len() < 50 {
        if let Input::RobotStatus(s) = c.next().await {
            let fk = pose_to_ur(&RobotModel::by_name("ur10").unwrap().fk(&s.q).tcp);
            assert_eq!(s.tcp_pose, fk, "actual_TCP_pose is FK(actual_q)");
            stamps.push(s.controller_time_s);
        }
    }
    assert_eq!(c.stats.frequency_hz(), 500.0);
    // Every package at a 2 ms tick (the link hands on the newest, so steps may be longer).
    assert_whole_ticks(&stamps, 0.002, 1.0, "500 Hz");
    // While stopped the slider is held at the floor: resume first.
    c.command(RobotCommand::Resume).await;
    c.command(RobotCommand::SetSpeedFraction(0.4)).await;
    let (s, ok) = sim.wait_for(WAIT, |s| s.target_speed_fraction == 0.4).await;
    assert!(ok, "slider {}", s.target_speed_fraction);
    // Only the inputs in use are claimed: no digital outputs without a stop signal or permit
    // output, so a fieldbus or the ROS 2 driver may keep them.
    assert_eq!(
        s.inputs.keys().map(String::as_str).collect::<Vec<_>>(),
        [
            "input_int_register_24",
            "speed_slider_fraction",
            "speed_slider_mask"
        ],
        "cellguard's input recipe"
    );
    // And the client sees it come back.
    loop {
        if let Input::RobotStatus(s) = c.next().await
            && s.target_speed_fraction == 0.4
        {
            break;
        }
    }
}

#[tokio::test]
async fn task_cycle_stop_resume_and_final_stop() {
    let sim = sim("5.11.0.1");
    let mut c = client(&sim, task_style());
    c.until_link_up().await;
    c.command(RobotCommand::Resume).await;
    let wps = waypoints();
    let (s, ok) = sim
        .wait_for(WAIT, |s| near(&s.q, &wps[0]) && s.qd == [0.0; 6])
        .await;
    assert!(ok, "reached waypoint 0: {:?}", s.q);
    let (s, ok) = sim
        .wait_for(WAIT, |s| {
            s.runtime_state == runtime_state::PLAYING && s.qd.iter().any(|v| v.abs() > 0.1)
        })
        .await;
    assert!(ok, "moving on to waypoint 1: {s:?}");
    assert_eq!(s.program.as_deref(), Some("cellguard_task"));
    let wd = s.watchdog.expect("every program arms the watchdog");
    assert_eq!(
        (wd.input.as_str(), wd.min_frequency),
        ("input_int_register_24", 10.0)
    );

    c.command(RobotCommand::Stop { deceleration: 2.0 }).await;
    let (s, ok) = sim
        .wait_for(WAIT, |s| {
            s.qd == [0.0; 6] && s.runtime_state == runtime_state::STOPPED
        })
        .await;
    assert!(ok, "stopped");
    assert_eq!(s.program.as_deref(), Some("cellguard_stop"));
    assert!(!near(&s.q, &wps[1]), "stopped before the waypoint");
    assert_eq!(
        s.target_speed_fraction, 0.05,
        "the stop took the slider to the floor"
    );

    // As the core does: resume, then raise the slider (it stays at the floor until told).
    c.command(RobotCommand::Resume).await;
    c.command(RobotCommand::SetSpeedFraction(1.0)).await;
    let (s, ok) = sim
        .wait_for(WAIT, |s| near(&s.q, &wps[1]) && s.qd == [0.0; 6])
        .await;
    assert!(ok, "resume re-sent the interrupted target: {s:?}");
    let (_, ok) = sim
        .wait_for(WAIT, |s| s.qd.iter().any(|v| v.abs() > 0.1))
        .await;
    assert!(ok, "the cycle goes on (back to waypoint 0)");

    // Shutdown: closing the command channel makes the task write a final stop and exit.
    let Client {
        commands_tx, task, ..
    } = c;
    drop(commands_tx);
    tokio::time::timeout(WAIT, task)
        .await
        .unwrap()
        .unwrap()
        .unwrap();
    let (s, ok) = sim.wait_for(WAIT, |s| s.qd == [0.0; 6]).await;
    assert!(ok);
    assert_eq!(
        s.program.as_deref(),
        Some("cellguard_stop"),
        "the last word is a stop"
    );
}

#[tokio::test]
async fn watchdog_stops_the_robot_when_the_heartbeat_stops() {
    let sim = sim("5.11.0.1");
    let mut c = client(&sim, task_style());
    c.until_link_up().await;
    c.command(RobotCommand::Resume).await;
    let (_, ok) = sim
        .wait_for(WAIT, |s| s.qd.iter().any(|v| v.abs() > 0.1))
        .await;
    assert!(ok, "moving");
    // cellguard dies (no final stop, no goodbye): only the controller's watchdog can stop it.
    c.task.abort();
    let (s, ok) = sim
        .wait_for(WAIT, |s: &SimState| {
            s.runtime_state == runtime_state::STOPPED && s.qd == [0.0; 6]
        })
        .await;
    assert!(ok, "watchdog stopped the program: {:?}", s.runtime_state);
    assert_eq!(
        s.program.as_deref(),
        Some("cellguard_task"),
        "stopped by the watchdog, not by a stop program"
    );
}

#[tokio::test]
async fn reconnects_after_the_simulator_restarts() {
    let first = sim("5.11.0.1");
    let ports = first.port_numbers();
    let mut c = client(&first, task_style());
    c.until_link_up().await;
    first.shutdown();
    while !matches!(c.next().await, Input::RobotLinkDown) {}
    // The restarted controller takes the same ports. Until it can, one of them may still be
    // held by another socket on this host (the tests run in parallel and their connections
    // take ports from the same ephemeral range), so it retries, as a real restart would.
    let deadline = tokio::time::Instant::now() + WAIT;
    let second = loop {
        match SimRobot::start(SimRobotOptions {
            ports: PortSpec::Fixed(ports),
            q0: waypoints()[1],
            ..SimRobotOptions::default()
        }) {
            Ok(sim) => break sim,
            Err(err)
                if tokio::time::Instant::now() < deadline
                    && err.chain().any(|e| {
                        e.downcast_ref::<std::io::Error>()
                            .is_some_and(|e| e.kind() == std::io::ErrorKind::AddrInUse)
                    }) =>
            {
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
            Err(err) => panic!("restarting the simulator on its ports: {err:#}"),
        }
    };
    c.until_link_up().await;
    loop {
        if let Input::RobotStatus(s) = c.next().await {
            assert_eq!(s.q, waypoints()[1], "data from the new simulator");
            break;
        }
    }
    assert!(c.stats.connects.load(std::sync::atomic::Ordering::Relaxed) >= 2);
    drop(second);
}

#[tokio::test]
async fn client_falls_back_to_protocol_v1_at_125_hz() {
    let sim = SimRobot::start(SimRobotOptions {
        controller_version: ControllerVersion::parse("3.9.0.1").unwrap(),
        rtde_protocol_max: 1,
        ..SimRobotOptions::default()
    })
    .unwrap();
    let mut c = client(&sim, task_style());
    c.until_link_up().await;
    let mut stamps = Vec::new();
    while stamps.len() < 10 {
        if let Input::RobotStatus(s) = c.next().await {
            stamps.push(s.controller_time_s);
        }
    }
    assert_eq!(c.stats.frequency_hz(), 125.0);
    assert_whole_ticks(&stamps, 0.008, 1.0, "125 Hz");
    // While stopped the slider is held at the floor: resume first.
    c.command(RobotCommand::Resume).await;
    c.command(RobotCommand::SetSpeedFraction(0.5)).await;
    let (_, ok) = sim.wait_for(WAIT, |s| s.target_speed_fraction == 0.5).await;
    assert!(ok, "inputs work on protocol v1");
}

// ---- simulator fault modes and the control interface (issue 10) ----

/// A line client for the dashboard or the control port.
struct Lines {
    lines: tokio::io::Lines<BufReader<tokio::net::tcp::OwnedReadHalf>>,
    wr: tokio::net::tcp::OwnedWriteHalf,
}

impl Lines {
    async fn connect(addr: std::net::SocketAddr) -> Lines {
        let (rd, wr) = TcpStream::connect(addr).await.unwrap().into_split();
        Lines {
            lines: BufReader::new(rd).lines(),
            wr,
        }
    }
    async fn next(&mut self) -> String {
        tokio::time::timeout(WAIT, self.lines.next_line())
            .await
            .unwrap()
            .unwrap()
            .unwrap()
    }
    async fn ask(&mut self, line: &str) -> String {
        self.wr
            .write_all(format!("{line}\n").as_bytes())
            .await
            .unwrap();
        self.next().await
    }
}

const MOVE: &str =
    "def foreign():\n  movej([0.8, -1.57, 1.57, -1.57, -1.57, 0.0], a=1.4, v=0.5)\nend\n";

#[tokio::test]
async fn local_control_refuses_dashboard_and_drops_scripts_but_the_pendant_still_runs() {
    let sim = sim("5.11.0.108249");
    let mut control = Lines::connect(sim.ports().control.unwrap()).await;
    assert_eq!(control.ask("remote off").await, "ok");
    let mut dash = Lines::connect(sim.ports().dashboard).await;
    assert_eq!(dash.next().await, cellguard::protocol::dashboard::GREETING);
    for cmd in ["play", "pause", "stop", "power off", "load a.urp"] {
        assert_eq!(
            dash.ask(cmd).await,
            cellguard::protocol::dashboard::LOCAL_CONTROL_REFUSAL,
            "{cmd}"
        );
    }
    assert_eq!(dash.ask("is in remote control").await, "false");
    assert_eq!(dash.ask("robotmode").await, "Robotmode: RUNNING");

    // A script on the secondary port is accepted at TCP level and dropped.
    let mut secondary = TcpStream::connect(sim.ports().secondary).await.unwrap();
    secondary.write_all(MOVE.as_bytes()).await.unwrap();
    let (s, ok) = sim.wait_for(WAIT, |s| s.scripts_discarded == 1).await;
    assert!(ok, "script dropped: {s:?}");
    assert_eq!(s.runtime_state, runtime_state::STOPPED);

    // The pendant (local operator) can start a program.
    let reply = control
        .ask(&format!("program {}", MOVE.replace('\n', "\\n")))
        .await;
    assert_eq!(reply, "ok");
    let (s, ok) = sim
        .wait_for(WAIT, |s| {
            s.runtime_state == runtime_state::PLAYING && s.qd[0] > 0.1
        })
        .await;
    assert!(ok, "foreign program moves: {s:?}");
    assert_eq!(s.program.as_deref(), Some("foreign"));
    assert_eq!(dash.ask("programState").await, "PLAYING foreign");
    assert!(control.ask("state").await.contains("remote=false"));

    // Back in remote control the dashboard acts again.
    assert_eq!(control.ask("remote on").await, "ok");
    assert_eq!(dash.ask("is in remote control").await, "true");
    assert_eq!(dash.ask("pause").await, "Pausing program");
    assert!(control.ask("fly away").await.starts_with("error: "));
}

#[tokio::test]
async fn refused_pause_discarded_scripts_and_cb3_remote_query() {
    // CB3 (125 Hz) where the test allows: it keeps the parallel test binary light.
    let sim = sim("3.15.0.1");
    sim.set_faults(cellguard::sim::robot::Faults {
        refuse_pause: true,
        discard_scripts: true,
        ..Default::default()
    });
    let mut secondary = TcpStream::connect(sim.ports().secondary).await.unwrap();
    secondary.write_all(MOVE.as_bytes()).await.unwrap();
    let (s, ok) = sim.wait_for(WAIT, |s| s.scripts_discarded == 1).await;
    assert!(ok && s.runtime_state == runtime_state::STOPPED, "{s:?}");
    // A pendant Play of a foreign program, then a refused pause.
    assert_eq!(
        sim.control(&format!("program {}", MOVE.replace('\n', "\\n"))),
        "ok"
    );
    let mut dash = Lines::connect(sim.ports().dashboard).await;
    dash.next().await;
    assert_eq!(dash.ask("pause").await, "Failed to execute: pause");
    let (s, ok) = sim.wait_for(WAIT, |s| s.qd[0] > 0.3).await;
    assert!(ok && s.runtime_state == runtime_state::PLAYING, "{s:?}");
    assert_eq!(
        sim.control("pause"),
        "ok",
        "the pendant's pause still works"
    );
    let (_, ok) = sim
        .wait_for(WAIT, |s| s.runtime_state == runtime_state::PAUSED)
        .await;
    assert!(ok);
    assert_eq!(sim.control("play"), "ok", "pendant play");
    let (_, ok) = sim
        .wait_for(WAIT, |s| s.runtime_state == runtime_state::PLAYING)
        .await;
    assert!(ok);

    assert_eq!(
        dash.ask("is in remote control").await,
        "could not understand: 'is in remote control'"
    );
}

async fn rtde_v2(sim: &SimRobotHandle) -> Raw {
    let mut c = Raw::connect(sim).await;
    c.request(ClientMessage::RequestProtocolVersion(2)).await;
    c.version = 2;
    c
}

#[tokio::test]
async fn digital_inputs_are_settable_and_read_over_rtde() {
    let sim = sim("3.15.0.1");
    let mut c = rtde_v2(&sim).await;
    let names = [
        "actual_digital_input_bits",
        "actual_configurable_digital_input_bits",
    ]
    .map(String::from)
    .to_vec();
    let ServerMessage::SetupOutputs { types, .. } = c
        .request(ClientMessage::SetupOutputs {
            frequency: Some(125.0),
            names,
        })
        .await
    else {
        panic!()
    };
    assert_eq!(types, vec![RtdeType::Uint64, RtdeType::Uint64]);
    assert_eq!(
        c.request(ClientMessage::Start).await,
        ServerMessage::StartAccepted(true)
    );
    let mut control = Lines::connect(sim.ports().control.unwrap()).await;
    for line in [
        "input standard 0 on",
        "input configurable 2 on",
        "input tool 1 on",
    ] {
        assert_eq!(control.ask(line).await, "ok", "{line}");
    }
    let want = 1 | 1 << 10 | 1 << 17;
    let deadline = tokio::time::Instant::now() + WAIT;
    loop {
        let ServerMessage::Data { payload, .. } = c.recv().await else {
            continue;
        };
        let v = rtde::decode_values(&types, &payload).unwrap();
        if v[0] == Value::Uint64(want) {
            assert_eq!(v[1], Value::Uint64(4), "configurable bank alone");
            break;
        }
        assert!(
            tokio::time::Instant::now() < deadline,
            "inputs never seen: {v:?}"
        );
    }
    sim.set_digital_input(cellguard::sim::robot::InputBank::Standard, 0, false);
    let (s, ok) = sim.wait_for(WAIT, |s| s.digital_inputs == want & !1).await;
    assert!(ok, "{:#x}", s.digital_inputs);
}

#[tokio::test]
async fn shared_inputs_and_a_pinned_slider_model_a_second_writer() {
    let sim = sim("3.15.0.1");
    let slider = ["speed_slider_mask", "speed_slider_fraction"]
        .map(String::from)
        .to_vec();
    let mut a = rtde_v2(&sim).await;
    let ServerMessage::SetupInputs { recipe_id: 1, .. } = a
        .request(ClientMessage::SetupInputs {
            names: slider.clone(),
        })
        .await
    else {
        panic!()
    };
    let mut b = rtde_v2(&sim).await;
    let ServerMessage::SetupInputs {
        recipe_id: 0,
        types,
    } = b
        .request(ClientMessage::SetupInputs {
            names: slider.clone(),
        })
        .await
    else {
        panic!()
    };
    assert_eq!(types, vec![RtdeType::InUse, RtdeType::InUse]);
    assert_eq!(sim.control("shared_inputs on"), "ok");
    let ServerMessage::SetupInputs { recipe_id: 1, .. } = b
        .request(ClientMessage::SetupInputs { names: slider })
        .await
    else {
        panic!("shared inputs: the second client owns the slider too")
    };
    let write = async |c: &mut Raw, f: f64| {
        let mut out = Vec::new();
        rtde::encode_input_data(1, &[Value::Uint32(1), Value::Double(f)], &mut out).unwrap();
        c.stream.write_all(&out).await.unwrap();
    };
    write(&mut a, 0.2).await;
    let (_, ok) = sim.wait_for(WAIT, |s| s.target_speed_fraction == 0.2).await;
    assert!(ok);
    write(&mut b, 0.9).await;
    let (_, ok) = sim.wait_for(WAIT, |s| s.target_speed_fraction == 0.9).await;
    assert!(ok, "the second writer wins until the first writes again");
    assert_eq!(sim.control("slider pin 0.6"), "ok");
    let (_, ok) = sim.wait_for(WAIT, |s| s.target_speed_fraction == 0.6).await;
    assert!(ok, "pinned");
    write(&mut a, 0.2).await;
    let (s, held) = sim
        .wait_for(Duration::from_millis(200), |s| {
            s.target_speed_fraction != 0.6
        })
        .await;
    assert!(!held, "pinned slider moved: {}", s.target_speed_fraction);
    assert_eq!(sim.control("slider unpin"), "ok");
    write(&mut a, 0.2).await;
    let (_, ok) = sim.wait_for(WAIT, |s| s.target_speed_fraction == 0.2).await;
    assert!(ok);
}

// ---- verification and escalation in the robot task (issue 10) ----

const CUSTOMER: &str = "def customer():\n  movej([1.2, -1.57, 1.57, -1.57, -1.57, 0.0], a=1.4, v=1.0)\n  movej([-1.2, -1.57, 1.57, -1.57, -1.57, 0.0], a=1.4, v=1.0)\nend\n";

fn pendant_program(sim: &SimRobotHandle, text: &str) {
    assert_eq!(
        sim.control(&format!("program {}", text.replace('\n', "\\n"))),
        "ok"
    );
}

fn max_qd(s: &SimState) -> f64 {
    s.qd.iter().fold(0.0f64, |m, v| m.max(v.abs()))
}

/// Lets the robot move (as the core does: resume, then raise the slider) and waits until the
/// simulator shows the slider (0.9: not the simulator's initial 1.0, and held at the floor
/// while stopped), so the link has taken the resume before the test goes on.
async fn resumed(c: &Client, sim: &SimRobotHandle) {
    c.command(RobotCommand::Resume).await;
    c.command(RobotCommand::SetSpeedFraction(0.9)).await;
    let (s, ok) = sim.wait_for(WAIT, |s| s.target_speed_fraction == 0.9).await;
    assert!(ok, "resumed: {s:?}");
}

fn supervise_pause() -> ControlStyle {
    ControlStyle::Supervise {
        stop: cellguard::tasks::robot::SuperviseStop::Pause,
    }
}

#[tokio::test]
async fn a_foreign_program_started_while_stopped_is_stopped_by_the_task() {
    let sim = sim("5.11.0.108249");
    let mut c = client(&sim, task_style());
    c.until_link_up().await;
    // cellguard has not resumed: it holds its startup stop, sent at connect. A second client
    // starts a program after it.
    let (s, ok) = sim
        .wait_for(WAIT, |s| {
            s.program.as_deref() == Some("cellguard_stop")
                && s.runtime_state == runtime_state::STOPPED
        })
        .await;
    assert!(ok, "the startup stop goes out at connect: {s:?}");
    pendant_program(&sim, CUSTOMER);
    let (first, ok) = sim.wait_for(WAIT, |s| max_qd(s) > 0.01).await;
    assert!(ok, "the foreign program moves");
    let (still, ok) = sim
        .wait_for(WAIT, |s| {
            s.program.as_deref() == Some("cellguard_stop") && max_qd(s) == 0.0
        })
        .await;
    assert!(ok, "stopped: {still:?}");
    assert_eq!(still.program.as_deref(), Some("cellguard_stop"));
    let travelled = (still.q[0] - first.q[0]).abs();
    assert!(
        travelled < 0.5,
        "stopped long before the 1.2 rad target: {travelled}"
    );
    assert!(
        c.stats
            .escalations
            .load(std::sync::atomic::Ordering::Relaxed)
            >= 1
    );
    // And reported to the core (which faults with stop_not_effective): a program playing
    // after the stop had taken effect; RTDE gives no program name, and the finding says so.
    let f = c
        .until_findings("with the foreign program", |f| !f.is_empty())
        .await;
    // (The program started within 0.5 s of cellguard's own stop program is seen by its
    // motion; later, already by its PLAYING.)
    assert!(
        matches!(f.as_slice(), [RobotFinding::ForeignMotion { program, seen }]
            if program == "unknown (RTDE reports no program name)"
                && (seen == "runtime_state PLAYING" || seen == "joint motion")),
        "{f:?}"
    );
    // Held until the core has been told and the arm stands still with nothing playing.
    c.until_findings("cleared", |f| f.is_empty()).await;
    // The time to standstill is a benchmark figure (docs/benchmarks.md, "Stop verification"),
    // not asserted here (run with --nocapture).
    #[allow(clippy::print_stderr)]
    {
        eprintln!(
            "foreign motion -> standstill: {:.3} s controller time, {travelled:.4} rad travelled",
            still.timestamp - first.timestamp
        );
    }
}

/// Issue 10: commands that arrive while the link is down are applied on reconnect, the stop
/// first. cellguard lets the robot move, the RTDE link drops (the controller's watchdog stops
/// cellguard's program), the core stops while it is down, and a pendant program moves the arm
/// meanwhile. On reconnect the stop in force goes out at once as the style's `stopj` program.
/// The ladder here is only `dashboard_stop`, so a `cellguard_stop` program can only come from
/// the reconnect, not from the stop supervision seeing the arm move.
#[tokio::test]
async fn a_stop_that_came_while_the_link_was_down_goes_out_first_on_reconnect() {
    let sim = sim("5.11.0.108249");
    let rtde = crate::util::Proxy::start(sim.ports().rtde).await;
    let mut c = client_with(&sim, task_style(), |cfg| {
        cfg.rtde_port = rtde.addr.port();
        cfg.stop_escalation = vec![Escalation::DashboardStop];
    });
    c.until_link_up().await;
    resumed(&c, &sim).await;
    rtde.cut();
    while !matches!(c.next().await, Input::RobotLinkDown) {}
    c.command(RobotCommand::Stop { deceleration: 2.0 }).await;
    let deadline = tokio::time::Instant::now() + WAIT;
    while c.commands_tx.capacity() < c.commands_tx.max_capacity() {
        assert!(
            tokio::time::Instant::now() < deadline,
            "the stop was not taken while the link was down"
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    let (s, ok) = sim
        .wait_for(WAIT, |s| {
            s.runtime_state == runtime_state::STOPPED && max_qd(s) == 0.0
        })
        .await;
    assert!(ok, "the watchdog stops cellguard's program: {s:?}");
    pendant_program(&sim, CUSTOMER);
    let (s, ok) = sim.wait_for(WAIT, |s| max_qd(s) > 0.1).await;
    assert!(
        ok,
        "the pendant program moves while the link is down: {s:?}"
    );
    rtde.restore();
    c.until_link_up().await;
    let (s, ok) = sim
        .wait_for(WAIT, |s| {
            s.program.as_deref() == Some("cellguard_stop") && max_qd(s) == 0.0
        })
        .await;
    assert!(ok, "the stop went out on reconnect: {s:?}");
    assert_eq!(s.target_speed_fraction, 0.05, "and the slider at the floor");
}

/// Supervise style with `supervise_stop = "stopj"`: the connect stop is a `stopj` program only
/// when the operator's program is PLAYING; a PAUSED one is left paused (a `stopj` would end it).
#[tokio::test]
async fn the_supervise_stopj_connect_stop_ends_only_a_playing_program() {
    let stopj = ControlStyle::Supervise {
        stop: cellguard::tasks::robot::SuperviseStop::Stopj,
    };
    let sim = sim("5.11.0.108249");
    pendant_program(&sim, CUSTOMER);
    assert_eq!(sim.control("pause"), "ok");
    let (_, ok) = sim
        .wait_for(WAIT, |s| s.runtime_state == runtime_state::PAUSED)
        .await;
    assert!(ok);
    let mut c = client(&sim, stopj.clone());
    c.until_link_up().await;
    // The session's first sample comes after the connect stop was (or was not) sent.
    while !matches!(c.next().await, Input::RobotStatus(_)) {}
    let (s, replaced) = sim
        .wait_for(Duration::from_millis(500), |s| {
            s.program.as_deref() != Some("customer") || s.runtime_state != runtime_state::PAUSED
        })
        .await;
    assert!(!replaced, "a paused program was ended at connect: {s:?}");
    drop(c);
    // PLAYING at connect: ended by the connect stop.
    let sim = self::sim("5.11.0.108249");
    pendant_program(&sim, CUSTOMER);
    let (_, ok) = sim.wait_for(WAIT, |s| max_qd(s) > 0.1).await;
    assert!(ok);
    let mut c = client(&sim, stopj);
    c.until_link_up().await;
    let (s, ok) = sim
        .wait_for(WAIT, |s| {
            s.program.as_deref() == Some("cellguard_stop") && max_qd(s) == 0.0
        })
        .await;
    assert!(ok, "a playing program was not stopped at connect: {s:?}");
}

#[tokio::test]
async fn a_refused_pause_escalates_to_a_stopj_program() {
    let sim = sim("5.11.0.108249");
    assert_eq!(sim.control("refuse_pause on"), "ok");
    let mut c = client(&sim, supervise_pause());
    c.until_link_up().await;
    // The operator starts the program once cellguard lets the robot move (a program running
    // at connect is paused at once: the startup stop).
    resumed(&c, &sim).await;
    pendant_program(&sim, CUSTOMER);
    let (moving, ok) = sim.wait_for(WAIT, |s| max_qd(s) > 0.5).await;
    assert!(ok, "the pendant program runs after the resume: {moving:?}");
    c.command(RobotCommand::Stop { deceleration: 2.0 }).await;
    let refusals = |_: &SimState| c.stats.refusals.load(std::sync::atomic::Ordering::Relaxed) > 0;
    let (refused, ok) = sim.wait_for(WAIT, refusals).await;
    assert!(ok, "the pause was not refused");
    let (escalated, ok) = sim
        .wait_for(WAIT, |s| s.program.as_deref() == Some("cellguard_stop"))
        .await;
    assert!(ok, "no stopj program after the refusal");
    let (s, ok) = sim
        .wait_for(WAIT, |s| {
            s.program.as_deref() == Some("cellguard_stop") && max_qd(s) == 0.0
        })
        .await;
    assert!(ok, "escalated to stopj: {s:?}");
    assert_eq!(s.target_speed_fraction, 0.05, "slider at the floor");
    // Figures for docs/benchmarks.md ("Stop verification"; run with --nocapture), not
    // assertions: the refusal is seen when the counter moves (a poll of the simulator).
    #[allow(clippy::print_stderr)]
    {
        eprintln!(
            "refused pause -> stopj running: {:.3} s, -> standstill: {:.3} s controller time (from {:.2} rad/s)",
            escalated.timestamp - refused.timestamp,
            s.timestamp - refused.timestamp,
            max_qd(&refused)
        );
    }
}

/// `robot.stop_escalation` chooses the rungs: with `["style", "dashboard_stop"]` a refused
/// `pause` goes straight to dashboard `stop` (the pendant program ends, no `stopj` program is
/// ever sent).
#[tokio::test]
async fn a_refused_pause_climbs_the_configured_ladder_to_dashboard_stop() {
    let sim = sim("5.11.0.108249");
    assert_eq!(sim.control("refuse_pause on"), "ok");
    let mut c = client_with(&sim, supervise_pause(), |cfg| {
        cfg.stop_escalation = vec![Escalation::Style, Escalation::DashboardStop];
    });
    c.until_link_up().await;
    resumed(&c, &sim).await;
    pendant_program(&sim, CUSTOMER);
    let (moving, ok) = sim.wait_for(WAIT, |s| max_qd(s) > 0.5).await;
    assert!(ok, "the pendant program runs after the resume: {moving:?}");
    c.command(RobotCommand::Stop { deceleration: 2.0 }).await;
    let mut programs = Vec::new();
    let (s, ok) = sim
        .wait_for(WAIT, |s| {
            programs.push(s.program.clone());
            s.runtime_state == runtime_state::STOPPED && max_qd(s) == 0.0
        })
        .await;
    assert!(ok, "stopped by dashboard stop: {s:?}");
    assert!(
        programs
            .iter()
            .all(|p| p.as_deref() != Some("cellguard_stop")),
        "a stopj program was sent: {programs:?}"
    );
    assert!(c.stats.refusals.load(std::sync::atomic::Ordering::Relaxed) >= 1);
}

#[tokio::test]
async fn a_refused_pause_is_reported_with_the_controllers_exact_reply() {
    let sim = sim("5.11.0.108249");
    assert_eq!(sim.control("refuse_pause on"), "ok");
    pendant_program(&sim, CUSTOMER);
    let mut c = client(&sim, supervise_pause());
    c.until_link_up().await;
    // The startup stop itself is a pause of the PLAYING pendant program: refused.
    c.command(RobotCommand::Stop { deceleration: 2.0 }).await;
    let refused = RobotFinding::CommandRefused {
        command: "pause".into(),
        reply: "Failed to execute: pause".into(),
    };
    let f = c
        .until_findings("with the refusal", |f| f.contains(&refused))
        .await;
    assert_eq!(f, vec![refused]);
    // The ladder stops the arm; standing still, the refusal is history and the finding clears.
    let (s, ok) = sim
        .wait_for(WAIT, |s| {
            s.program.as_deref() == Some("cellguard_stop") && max_qd(s) == 0.0
        })
        .await;
    assert!(ok, "escalated to stopj: {s:?}");
    c.until_findings("cleared", |f| f.is_empty()).await;
}

#[tokio::test]
async fn a_pinned_slider_is_slider_not_effective_until_it_follows_again() {
    let sim = sim("5.11.0.108249");
    let mut c = client(&sim, task_style());
    c.until_link_up().await;
    c.command(RobotCommand::Stop { deceleration: 2.0 }).await;
    let (_, ok) = sim
        .wait_for(WAIT, |s| s.target_speed_fraction == 0.05)
        .await;
    assert!(ok, "slider at the floor");
    // Another RTDE client (or a fieldbus) wins the slider.
    assert_eq!(sim.control("slider pin 0.8"), "ok");
    let f = c
        .until_findings("with the override", |f| !f.is_empty())
        .await;
    assert_eq!(
        f,
        vec![RobotFinding::SliderNotEffective {
            commanded: "0.05".into(),
            reported: "0.8".into(),
        }]
    );
    assert_eq!(sim.control("slider unpin"), "ok");
    c.until_findings("cleared", |f| f.is_empty()).await;
    let (s, ok) = sim
        .wait_for(WAIT, |s| s.target_speed_fraction == 0.05)
        .await;
    assert!(ok, "cellguard's slider again: {s:?}");
}

#[tokio::test]
async fn the_operators_slider_caps_what_cellguard_commands() {
    let sim = sim("3.15.0.1");
    // The operator set 40 % on the pendant before cellguard took the mask.
    assert_eq!(sim.control("slider 0.4"), "ok");
    let (_, ok) = sim.wait_for(WAIT, |s| s.target_speed_fraction == 0.4).await;
    assert!(ok);
    let mut c = client(&sim, task_style());
    c.until_link_up().await;
    c.command(RobotCommand::Resume).await;
    c.command(RobotCommand::SetSpeedFraction(0.9)).await;
    c.command(RobotCommand::SetSpeedFraction(0.25)).await;
    let (s, ok) = sim
        .wait_for(WAIT, |s| s.target_speed_fraction == 0.25)
        .await;
    assert!(ok, "a lower slider is commanded: {s:?}");
    c.command(RobotCommand::SetSpeedFraction(1.0)).await;
    let (s, ok) = sim.wait_for(WAIT, |s| s.target_speed_fraction == 0.4).await;
    assert!(ok, "capped at the operator's 0.4: {s:?}");
    let (s, above) = sim
        .wait_for(Duration::from_millis(300), |s| {
            s.target_speed_fraction > 0.4
        })
        .await;
    assert!(!above, "above the operator's slider: {s:?}");
}

#[tokio::test]
async fn supervise_style_plays_only_what_it_paused_itself() {
    let sim = sim("3.15.0.1");
    pendant_program(&sim, CUSTOMER);
    assert_eq!(
        sim.control("pause"),
        "ok",
        "the operator pauses on the pendant"
    );
    let (_, ok) = sim
        .wait_for(WAIT, |s| s.runtime_state == runtime_state::PAUSED)
        .await;
    assert!(ok);
    let mut c = client(&sim, supervise_pause());
    c.until_link_up().await;
    c.command(RobotCommand::Resume).await;
    let (s, resumed) = sim
        .wait_for(Duration::from_millis(500), |s| {
            s.runtime_state != runtime_state::PAUSED
        })
        .await;
    assert!(
        !resumed,
        "cellguard played a program it did not pause: {s:?}"
    );
    // The operator plays; cellguard pauses it, then may undo its own pause.
    assert_eq!(sim.control("play"), "ok");
    let (_, ok) = sim.wait_for(WAIT, |s| max_qd(s) > 0.3).await;
    assert!(ok);
    c.command(RobotCommand::Stop { deceleration: 2.0 }).await;
    let (_, ok) = sim
        .wait_for(WAIT, |s| s.runtime_state == runtime_state::PAUSED)
        .await;
    assert!(ok, "paused by cellguard");
    c.command(RobotCommand::Resume).await;
    let (s, ok) = sim
        .wait_for(WAIT, |s| s.runtime_state == runtime_state::PLAYING)
        .await;
    assert!(ok, "its own pause undone: {s:?}");
    // The operator stops the program: a later resume must not start it again.
    c.command(RobotCommand::Stop { deceleration: 2.0 }).await;
    let (_, ok) = sim
        .wait_for(WAIT, |s| s.runtime_state == runtime_state::PAUSED)
        .await;
    assert!(ok);
    assert_eq!(sim.control("stop"), "ok");
    let (_, ok) = sim
        .wait_for(WAIT, |s| s.runtime_state == runtime_state::STOPPED)
        .await;
    assert!(ok);
    c.command(RobotCommand::Resume).await;
    let (s, started) = sim
        .wait_for(Duration::from_millis(500), |s| {
            s.runtime_state != runtime_state::STOPPED
        })
        .await;
    assert!(!started, "started from STOPPED: {s:?}");
}

#[tokio::test]
async fn local_control_is_a_finding_until_remote_control_returns() {
    let sim = sim("5.11.0.108249");
    assert_eq!(sim.control("remote off"), "ok");
    let mut c = client(&sim, task_style());
    c.until_link_up().await;
    c.until_findings("local mode", |f| f == [RobotFinding::NotInRemoteControl])
        .await;
    // The operator switches the pendant to remote: the next 2 s query sees it, the dashboard
    // and script sockets are reconnected, the finding clears.
    assert_eq!(sim.control("remote on"), "ok");
    c.until_findings("cleared", |f| f.is_empty()).await;
    assert_eq!(
        c.stats
            .mode_changes
            .load(std::sync::atomic::Ordering::Relaxed),
        1
    );
    // The reconnected script socket carries programs.
    c.command(RobotCommand::Resume).await;
    let (s, ok) = sim
        .wait_for(WAIT, |s| s.program.as_deref() == Some("cellguard_task"))
        .await;
    assert!(ok, "program after the mode change: {s:?}");
}

#[tokio::test]
async fn a_robot_of_another_model_is_robot_mismatch_with_both_names() {
    let sim = SimRobot::start(SimRobotOptions {
        model: "ur5e".into(),
        ..SimRobotOptions::default()
    })
    .unwrap();
    // The config says ur10: the dashboard's name differs, and so does the TCP (a UR5e's
    // kinematics are not a UR10's).
    let mut c = client(&sim, task_style());
    c.until_link_up().await;
    let f = c
        .until_findings("with both mismatches", |f| f.len() >= 2)
        .await;
    assert_eq!(
        f[0],
        RobotFinding::Mismatch {
            what: "model".into(),
            config: "ur10".into(),
            robot: "UR5".into(),
        }
    );
    assert!(
        matches!(&f[1], RobotFinding::Mismatch { what, config, robot }
            if what == "tcp" && config.starts_with("FK(q)") && robot.starts_with("actual_TCP_pose")),
        "{f:?}"
    );
    assert_eq!(f.len(), 2, "{f:?}");
}

/// Issue 10: the controller's major version against `robot.controller_major`, and the TCP
/// against FK(q) with the configured tool: a CB3 controller where the config expects an
/// e-Series, and a tool the robot does not have, are both `robot_mismatch` with both values.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn another_controller_generation_or_tool_is_robot_mismatch_with_both_values() {
    let sim = sim("3.15.7.106331");
    let mut c = client_with(&sim, task_style(), |cfg| {
        cfg.controller_major = Some(5);
        cfg.tcp_offset_m = [0.0, 0.0, 0.1];
    });
    c.until_link_up().await;
    let f = c
        .until_findings("with both mismatches", |f| f.len() >= 2)
        .await;
    assert_eq!(
        f[0],
        RobotFinding::Mismatch {
            what: "controller".into(),
            config: "5.x".into(),
            robot: "3.15.7.106331".into(),
        }
    );
    let RobotFinding::Mismatch { what, robot, .. } = &f[1] else {
        panic!("{f:?}");
    };
    assert_eq!(what, "tcp");
    assert!(robot.ends_with("(100.0 mm apart)"), "{robot}");
    // Close this client (its inputs are owned per client), then one with the sim's own
    // configuration (its major, no tool): no mismatch.
    let Client {
        commands_tx, task, ..
    } = c;
    drop(commands_tx);
    tokio::time::timeout(WAIT, task)
        .await
        .unwrap()
        .unwrap()
        .unwrap();
    let mut ok = client_with(&sim, task_style(), |cfg| cfg.controller_major = Some(3));
    ok.until_link_up().await;
    // Several samples in: the TCP has been checked (its finding would have come with them).
    let mut samples = 0;
    while samples < 20 {
        match ok.next().await {
            Input::RobotStatus(_) => samples += 1,
            Input::RobotFindings(f) => assert!(f.is_empty(), "{f:?}"),
            _ => {}
        }
    }
}
