//! Robot link task: RTDE client, URScript and dashboard commands, reconnect with backoff.
//!
//! One tokio task drives the link (mini-redis `Connection` shape over the pure codecs):
//! - RTDE: negotiates protocol v2 (falls back to v1), reads the controller version, runs the
//!   output recipe at the configured rate or the controller's maximum (125 Hz CB3, 500 Hz
//!   e-Series), and writes one input recipe (speed slider mask + fraction, the heartbeat
//!   register, the stop-signal digital output).
//! - Every state sample becomes `Input::RobotStatus`, delivered latest-wins: a full channel never
//!   blocks the socket, the newest sample replaces the one waiting. `RobotLinkUp`/`RobotLinkDown`
//!   mark the link's life; controller timestamp gaps count as missed packets.
//! - Commands (`tasks::controller::Command`) map onto URScript programs on the script port,
//!   dashboard calls and slider writes (`control.rs`). This task holds no safety policy.
//! - Shutdown: the task exits only when its command channel closes, after writing a final stop.
//! - The heartbeat is written from the receive loop, so a hung task stops it and the
//!   controller's `rtde_set_watchdog` stops cellguard's program by itself.

pub mod config;
pub mod control;
pub mod dashboard;
pub mod identity;
pub mod secondary;

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio::net::tcp::{OwnedReadHalf, OwnedWriteHalf};
use tokio::sync::mpsc;
use tokio::time::Instant;

pub use config::{
    ControlStyle, DEFAULT_ESCALATION_LADDER, DigitalInputBank, Escalation, PermitOutput,
    ResetInput, RobotLinkConfig, RobotLinkConfigRaw, SuperviseStop, TaskConfig, TaskConfigRaw,
    WatchdogAction, validate,
};
pub use control::{Action, Control, Sample};
pub use dashboard::DashboardClient;
pub use secondary::SecondaryStream;

use crate::core::{Input, RobotFinding, RobotStatus};
use crate::metrics::Metrics;
use crate::protocol::dashboard::{Command as DashboardCommand, ProgramState};
use crate::protocol::rtde::{
    self, ClientMessage, ControllerVersion, RtdeType, ServerMessage, Value,
};
use crate::tasks::controller::{Clock, Command, LIVENESS_MAX_AGE, Liveness, Stamped};

/// The output recipe cellguard asks for, in order; the heartbeat register follows it, read
/// back (inputs can be outputs), so each sample says which of cellguard's input packages the
/// controller had applied ([`Sample::heartbeat_echo`]): the slider readback check compares
/// only samples that already reflect the write.
pub const OUTPUT_RECIPE: &[&str] = &[
    "timestamp",
    "actual_q",
    "actual_qd",
    "actual_TCP_pose",
    "actual_TCP_speed",
    "speed_scaling",
    "target_speed_fraction",
    "robot_mode",
    "safety_mode",
    "runtime_state",
    "robot_status_bits",
    "safety_status_bits",
];

/// The output recipe: [`OUTPUT_RECIPE`], the heartbeat register read back (index 12), plus
/// `actual_digital_input_bits` (standard, configurable and tool inputs in one word) only when
/// a reset button is configured (ask for nothing unused).
pub fn output_recipe(heartbeat_input: &str, digital_inputs: bool) -> Vec<String> {
    let mut names: Vec<String> = OUTPUT_RECIPE.iter().map(|n| (*n).to_owned()).collect();
    names.push(heartbeat_input.to_owned());
    if digital_inputs {
        names.push("actual_digital_input_bits".to_owned());
    }
    names
}

/// Shortest spacing of heartbeat writes (the heartbeat rides on received samples).
pub const HEARTBEAT_SPACING: Duration = Duration::from_millis(8);
/// How often the remote-control mode is queried (issue 10: at connect and every 2 s).
pub const REMOTE_CHECK_INTERVAL: Duration = Duration::from_secs(2);
/// First reconnect delay; doubles up to the configured maximum.
pub const RECONNECT_BACKOFF_MIN: Duration = Duration::from_millis(100);

/// Why a link session ended.
#[derive(Debug, thiserror::Error)]
pub enum RobotLinkError {
    /// TCP connect failed.
    #[error("connecting to the {what} port at {addr}")]
    Connect {
        /// Which port.
        what: &'static str,
        /// Address.
        addr: String,
        /// Cause.
        #[source]
        source: std::io::Error,
    },
    /// TCP connect timed out.
    #[error("timed out connecting to the {what} port at {addr}")]
    ConnectTimeout {
        /// Which port.
        what: &'static str,
        /// Address.
        addr: String,
    },
    /// Socket error.
    #[error("robot link i/o")]
    Io(#[from] std::io::Error),
    /// Bad RTDE bytes from the controller.
    #[error("bad RTDE package from the controller")]
    Decode(#[from] rtde::DecodeError),
    /// Neither protocol version was accepted.
    #[error("the controller refused RTDE protocol versions 2 and 1")]
    ProtocolRefused,
    /// A setup reply was not what the request needs.
    #[error("unexpected RTDE reply during setup: {0}")]
    Unexpected(String),
    /// The output recipe was refused.
    #[error("output recipe refused: {0}")]
    OutputsRefused(String),
    /// The input recipe was refused.
    #[error(
        "input recipe refused: {0} (IN_USE: another RTDE client or a fieldbus owns it; next to the UR ROS 2 driver, drop speed_slider_mask and speed_slider_fraction from a copy of its input recipe and set its input_recipe_filename to the copy: docs/operations.md)"
    )]
    InputsRefused(String),
    /// START refused.
    #[error("the controller refused to start RTDE output")]
    StartRefused,
    /// No data for the link timeout.
    #[error("no RTDE data for {0:?}")]
    LinkTimeout(Duration),
    /// The controller closed a connection.
    #[error("the controller closed the {0} connection")]
    Closed(&'static str),
    /// Dashboard problem.
    #[error("dashboard: {0}")]
    Dashboard(String),
    /// The controller answered a dashboard command with something other than UR's success
    /// string.
    #[error("dashboard {command:?} refused: {reply:?}")]
    Refused {
        /// The command line.
        command: String,
        /// The controller's exact reply.
        reply: String,
    },
}

/// Counters of the link, shared with metrics, tests and the soak benchmark.
#[derive(Debug, Default)]
pub struct RobotLinkStats {
    /// Data packages received.
    pub packets: AtomicU64,
    /// Packages the controller timestamps say were skipped.
    pub missed: AtomicU64,
    /// Packages that arrived more than two periods after the previous one.
    pub late: AtomicU64,
    /// Largest receive gap seen, µs.
    pub max_gap_us: AtomicU64,
    /// Successful connects.
    pub connects: AtomicU64,
    /// Samples replaced in the channel before the controller took them (latest wins).
    pub superseded: AtomicU64,
    /// Output frequency of the current session, Hz (as f64 bits).
    pub frequency_hz_bits: AtomicU64,
    /// Protective commands the controller refused (dashboard replies other than UR's
    /// success string).
    pub refusals: AtomicU64,
    /// Stops re-sent or escalated because the arm kept moving.
    pub escalations: AtomicU64,
    /// Input packages not written because the controller task had not renewed its liveness
    /// token (the heartbeat stops so the robot's watchdog acts).
    pub heartbeats_withheld: AtomicU64,
    /// Remote/local control mode changes seen (each reconnects the dashboard and script).
    pub mode_changes: AtomicU64,
    /// Robot state packages decoded from the script socket (the secondary or primary stream).
    pub script_states: AtomicU64,
    /// Packages on the script socket that did not decode (counted, skipped, logged).
    pub script_decode_errors: AtomicU64,
}

impl RobotLinkStats {
    /// Output frequency of the current session, Hz.
    pub fn frequency_hz(&self) -> f64 {
        f64::from_bits(self.frequency_hz_bits.load(Ordering::Relaxed))
    }
}

/// Everything the robot task owns.
#[derive(Debug)]
pub struct RobotTask {
    /// The `[robot]` section.
    pub config: RobotLinkConfig,
    /// The shell's clock (stamps inputs).
    pub clock: Clock,
    /// Commands from the controller; closing it ends the task after a final stop.
    pub commands_rx: mpsc::Receiver<Command>,
    /// Inputs to the controller.
    pub inputs_tx: mpsc::Sender<Stamped>,
    /// Metrics (decision latency).
    pub metrics: Arc<Metrics>,
    /// Link counters.
    pub stats: Arc<RobotLinkStats>,
    /// The controller task's liveness token: input packages (and so the heartbeat) are
    /// written only while it is fresh ([`LIVENESS_MAX_AGE`]). `None` only where no controller
    /// task exists (link tests that play the controller themselves).
    pub liveness: Option<Liveness>,
}

async fn connect(
    what: &'static str,
    addr: &str,
    timeout: Duration,
) -> Result<TcpStream, RobotLinkError> {
    let stream = tokio::time::timeout(timeout, TcpStream::connect(addr))
        .await
        .map_err(|_| RobotLinkError::ConnectTimeout {
            what,
            addr: addr.to_owned(),
        })?
        .map_err(|source| RobotLinkError::Connect {
            what,
            addr: addr.to_owned(),
            source,
        })?;
    let _ = stream.set_nodelay(true);
    Ok(stream)
}

/// An RTDE session after setup.
#[derive(Debug)]
pub struct RtdeSession {
    reader: OwnedReadHalf,
    writer: OwnedWriteHalf,
    buf: Vec<u8>,
    /// Negotiated protocol version (2, or 1 as fallback).
    pub protocol: u16,
    /// Controller software version.
    pub controller: ControllerVersion,
    /// Output frequency, Hz.
    pub frequency_hz: f64,
    output_types: Vec<RtdeType>,
    input_recipe: u8,
    input_types: Vec<RtdeType>,
}

/// The values cellguard writes with each input package.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InputValues {
    /// Slider fraction; `None` writes mask 0 (leave the slider).
    pub slider: Option<f64>,
    /// Heartbeat counter.
    pub heartbeat: i32,
    /// Standard digital output mask and values; `None` when no output is configured (then the
    /// recipe does not claim the outputs at all).
    pub digital: Option<(u8, u8)>,
}

impl InputValues {
    /// The package values in the input recipe's order ([`input_recipe`]).
    pub fn values(&self) -> Vec<Value> {
        let mut v = vec![
            Value::Uint32(u32::from(self.slider.is_some())),
            Value::Double(self.slider.unwrap_or(0.0)),
            Value::Int32(self.heartbeat),
        ];
        if let Some((mask, value)) = self.digital {
            v.push(Value::Uint8(mask));
            v.push(Value::Uint8(value));
        }
        v
    }
}

/// The input recipe's field names: the slider pair and the heartbeat register, and the
/// standard digital outputs only when cellguard drives one (claim only what is in use, so a
/// fieldbus or the UR ROS 2 driver can keep the rest).
pub fn input_recipe(heartbeat_input: &str, digital_outputs: bool) -> Vec<String> {
    let mut names = vec![
        "speed_slider_mask".to_owned(),
        "speed_slider_fraction".to_owned(),
        heartbeat_input.to_owned(),
    ];
    if digital_outputs {
        names.push("standard_digital_output_mask".to_owned());
        names.push("standard_digital_output".to_owned());
    }
    names
}

impl RtdeSession {
    /// Connects and runs the setup: V (2, then 1), v, O, I, S. `digital_inputs` adds the
    /// digital input word to the output recipe (the reset button).
    pub async fn connect(
        addr: &str,
        timeout: Duration,
        frequency: Option<f64>,
        heartbeat_input: &str,
        digital_outputs: bool,
        digital_inputs: bool,
    ) -> Result<RtdeSession, RobotLinkError> {
        let stream = connect("RTDE", addr, timeout).await?;
        let (reader, writer) = stream.into_split();
        let mut s = RtdeSession {
            reader,
            writer,
            buf: Vec::new(),
            protocol: 1,
            controller: ControllerVersion {
                major: 0,
                minor: 0,
                bugfix: 0,
                build: 0,
            },
            frequency_hz: 0.0,
            output_types: Vec::new(),
            input_recipe: 0,
            input_types: Vec::new(),
        };
        let setup = async {
            for version in [2u16, 1] {
                if let ServerMessage::ProtocolVersionAccepted(true) = s
                    .request(ClientMessage::RequestProtocolVersion(version))
                    .await?
                {
                    s.protocol = version;
                    break;
                }
                if version == 1 {
                    return Err(RobotLinkError::ProtocolRefused);
                }
            }
            match s.request(ClientMessage::GetUrcontrolVersion).await? {
                ServerMessage::UrcontrolVersion(v) => s.controller = v,
                other => return Err(RobotLinkError::Unexpected(format!("{other:?}"))),
            }
            let max = s.controller.max_frequency_hz();
            // Protocol v1 cannot choose a rate: the controller sends at its maximum.
            s.frequency_hz = if s.protocol >= 2 {
                frequency.map_or(max, |f| f.min(max))
            } else {
                max
            };
            let names = output_recipe(heartbeat_input, digital_inputs);
            let setup = ClientMessage::SetupOutputs {
                frequency: Some(s.frequency_hz),
                names: names.clone(),
            };
            match s.request(setup).await? {
                ServerMessage::SetupOutputs { types, .. } => {
                    let expected: Vec<RtdeType> =
                        names.iter().filter_map(|n| rtde::output_type(n)).collect();
                    if types != expected {
                        return Err(RobotLinkError::OutputsRefused(describe(&names, &types)));
                    }
                    s.output_types = types;
                }
                other => return Err(RobotLinkError::Unexpected(format!("{other:?}"))),
            }
            let names = input_recipe(heartbeat_input, digital_outputs);
            match s
                .request(ClientMessage::SetupInputs {
                    names: names.clone(),
                })
                .await?
            {
                ServerMessage::SetupInputs { recipe_id, types } => {
                    if recipe_id == 0
                        || types.iter().any(|t| !t.is_data())
                        || types.len() != names.len()
                    {
                        return Err(RobotLinkError::InputsRefused(describe(&names, &types)));
                    }
                    s.input_recipe = recipe_id;
                    s.input_types = types;
                }
                other => return Err(RobotLinkError::Unexpected(format!("{other:?}"))),
            }
            match s.request(ClientMessage::Start).await? {
                ServerMessage::StartAccepted(true) => Ok(()),
                _ => Err(RobotLinkError::StartRefused),
            }
        };
        tokio::time::timeout(timeout, setup)
            .await
            .map_err(|_| RobotLinkError::Unexpected("setup timed out".to_owned()))??;
        Ok(s)
    }

    async fn request(&mut self, msg: ClientMessage) -> Result<ServerMessage, RobotLinkError> {
        let mut out = Vec::new();
        msg.encode(self.protocol, &mut out)
            .map_err(|e| RobotLinkError::Unexpected(e.to_string()))?;
        self.writer.write_all(&out).await?;
        loop {
            match self.next_message().await? {
                ServerMessage::Text(t) => {
                    tracing::info!(message = %t.message, source = %t.source, "controller RTDE message")
                }
                ServerMessage::Data { .. } => {}
                reply => return Ok(reply),
            }
        }
    }

    async fn next_message(&mut self) -> Result<ServerMessage, RobotLinkError> {
        loop {
            if let Some((frame, used)) = rtde::decode_frame(&self.buf)? {
                let msg = ServerMessage::decode(frame, self.protocol);
                self.buf.drain(..used);
                match msg {
                    Ok(m) => return Ok(m),
                    Err(e) => {
                        tracing::warn!(error = %e, "ignoring a bad RTDE package from the controller");
                        continue;
                    }
                }
            }
            self.read_more().await?;
        }
    }

    async fn read_more(&mut self) -> Result<(), RobotLinkError> {
        self.buf.reserve(16 * 1024);
        let n = self.reader.read_buf(&mut self.buf).await?;
        if n == 0 {
            return Err(RobotLinkError::Closed("RTDE"));
        }
        Ok(())
    }

    /// Decodes every complete package in the buffer into samples (texts are logged).
    fn drain_samples(&mut self, out: &mut Vec<Sample>) -> Result<(), RobotLinkError> {
        let mut used_total = 0;
        while let Some((frame, used)) = rtde::decode_frame(&self.buf[used_total..])? {
            used_total += used;
            match ServerMessage::decode(frame, self.protocol) {
                Ok(ServerMessage::Data { payload, .. }) => {
                    match rtde::decode_values(&self.output_types, &payload) {
                        Ok(values) => {
                            if let Some(s) = sample_from(&values) {
                                out.push(s);
                            }
                        }
                        Err(e) => {
                            tracing::warn!(error = %e, "data package does not match the output recipe")
                        }
                    }
                }
                Ok(ServerMessage::Text(t)) => {
                    tracing::info!(message = %t.message, "controller RTDE message")
                }
                Ok(other) => tracing::debug!(?other, "unexpected RTDE package after START"),
                Err(e) => {
                    tracing::warn!(error = %e, "ignoring a bad RTDE package from the controller")
                }
            }
        }
        self.buf.drain(..used_total);
        Ok(())
    }

    /// The next state sample (the newest of what has arrived; older ones in the same read are
    /// superseded). For tools that only watch the robot (`cellguard calibrate`).
    pub async fn next_sample(&mut self) -> Result<Sample, RobotLinkError> {
        let mut out = Vec::new();
        loop {
            self.drain_samples(&mut out)?;
            if let Some(s) = out.pop() {
                return Ok(s);
            }
            self.read_more().await?;
        }
    }

    /// Writes one input package.
    pub async fn write_inputs(&mut self, inputs: &InputValues) -> Result<(), RobotLinkError> {
        let mut out = Vec::with_capacity(32);
        rtde::encode_input_data(self.input_recipe, &inputs.values(), &mut out)
            .map_err(|e| RobotLinkError::Unexpected(e.to_string()))?;
        self.writer.write_all(&out).await?;
        Ok(())
    }
}

fn describe(names: &[String], types: &[RtdeType]) -> String {
    names
        .iter()
        .zip(
            types
                .iter()
                .map(|t| t.as_str())
                .chain(std::iter::repeat("missing")),
        )
        .filter(|(n, t)| rtde::output_type(n).is_none_or(|x| x.as_str() != *t))
        .map(|(n, t)| format!("{n}={t}"))
        .collect::<Vec<_>>()
        .join(", ")
}

fn sample_from(values: &[Value]) -> Option<Sample> {
    let d = |i: usize| match values.get(i) {
        Some(Value::Double(x)) => Some(*x),
        _ => None,
    };
    let v6 = |i: usize| match values.get(i) {
        Some(Value::Vector6d(x)) => Some(*x),
        _ => None,
    };
    let i32_ = |i: usize| match values.get(i) {
        Some(Value::Int32(x)) => Some(*x),
        _ => None,
    };
    let u32_ = |i: usize| match values.get(i) {
        Some(Value::Uint32(x)) => Some(*x),
        _ => None,
    };
    let digital_inputs = match values.get(13) {
        Some(Value::Uint64(x)) => Some(*x),
        _ => None,
    };
    Some(Sample {
        timestamp: d(0)?,
        q: v6(1)?,
        qd: v6(2)?,
        tcp_pose: v6(3)?,
        tcp_speed: v6(4)?,
        speed_scaling: d(5)?,
        target_speed_fraction: d(6)?,
        robot_mode: i32_(7)?,
        safety_mode: i32_(8)?,
        runtime_state: u32_(9)?,
        robot_status_bits: u32_(10)?,
        safety_status_bits: u32_(11)?,
        heartbeat_echo: i32_(12),
        digital_inputs,
    })
}

impl Sample {
    /// The core's view of a sample; `reset_input` picks the reset button's bit.
    pub fn to_status(&self, reset_input: Option<ResetInput>) -> RobotStatus {
        RobotStatus {
            q: self.q,
            qd: self.qd,
            tcp_pose: self.tcp_pose,
            speed_scaling: self.speed_scaling,
            target_speed_fraction: self.target_speed_fraction,
            robot_mode: self.robot_mode,
            safety_mode: self.safety_mode,
            runtime_state: self.runtime_state,
            controller_time_s: self.timestamp,
            reset_input: reset_input.and_then(|r| self.digital_inputs.map(|bits| r.pressed(bits))),
        }
    }
}

enum SessionEnd {
    CommandsClosed,
    Failed(RobotLinkError),
}

/// The sockets of one connection.
struct Link {
    rtde: RtdeSession,
    script: TcpStream,
    dashboard: Option<DashboardClient>,
    /// The last `is in remote control` answer (`None`: the controller has no such mode).
    remote: Option<bool>,
    next_remote_check: Instant,
    /// What the identity check at connect found.
    identity: Vec<RobotFinding>,
}

impl Link {
    /// `is in remote control` (PolyScope 5.6+; `None` where the controller has no such mode
    /// or no dashboard is connected).
    async fn query_remote(&mut self) -> Result<Option<bool>, RobotLinkError> {
        match self.dashboard.as_mut() {
            Some(d) => d.is_in_remote_control().await,
            None => Ok(None),
        }
    }
}

impl RobotTask {
    fn addr(&self, port: u16) -> String {
        format!("{}:{port}", self.config.host)
    }

    /// Runs until the command channel closes (after a final stop is written).
    pub async fn run(mut self) -> Result<(), RobotLinkError> {
        // The command state outlives each connection: what the core last asked for is
        // re-asserted on reconnect, the stop first.
        let mut control = Control::new(&self.config);
        let mut backoff = RECONNECT_BACKOFF_MIN;
        loop {
            let (end, was_up) = match self.open().await {
                Ok(link) => {
                    backoff = RECONNECT_BACKOFF_MIN;
                    let (end, back) = Session::start(&mut self, link, control).drive().await;
                    control = back;
                    (end, true)
                }
                Err(e) => (SessionEnd::Failed(e), false),
            };
            let err = match end {
                SessionEnd::CommandsClosed => return Ok(()),
                SessionEnd::Failed(err) => err,
            };
            if was_up {
                self.deliver_event(Input::RobotLinkDown).await;
            }
            tracing::warn!(error = %err, retry_in = ?backoff, "robot link down");
            let deadline = Instant::now() + backoff;
            loop {
                tokio::select! {
                    cmd = self.commands_rx.recv() => match cmd {
                        // Remember what was asked (slider, stopped) for the next session.
                        Some(cmd) => { control.on_command(&cmd.command, None); }
                        None => {
                            self.best_effort_final_stop(&mut control).await;
                            return Ok(());
                        }
                    },
                    _ = tokio::time::sleep_until(deadline) => break,
                }
            }
            backoff = (backoff * 2).min(self.config.reconnect_backoff_max);
        }
    }

    async fn deliver_event(&self, input: Input) {
        let stamped = Stamped {
            received: self.clock.now(),
            input,
        };
        // Link events are rare and must not be lost: wait for room, but never forever (a
        // wedged controller must not wedge the link, which keeps the heartbeat honest).
        match tokio::time::timeout(self.config.link_timeout, self.inputs_tx.send(stamped)).await {
            Ok(Ok(())) => {}
            Ok(Err(_)) => tracing::debug!("controller gone; link event dropped"),
            Err(_) => tracing::error!("controller not taking inputs; link event dropped"),
        }
    }

    async fn best_effort_final_stop(&self, control: &mut Control) {
        // The link is down: try the script port once, briefly; the controller's watchdog stops
        // our program anyway when the heartbeat is gone.
        let actions = control.final_stop();
        let Ok(mut script) = connect(
            "script",
            &self.addr(self.config.script_port),
            Duration::from_millis(500),
        )
        .await
        else {
            return;
        };
        for action in actions {
            if let Action::Program(p) = action {
                let _ = script.write_all(p.as_bytes()).await;
            }
        }
        let _ = script.flush().await;
        let _ = script.shutdown().await;
    }

    async fn open(&self) -> Result<Link, RobotLinkError> {
        let timeout = self.config.connect_timeout;
        let rtde = RtdeSession::connect(
            &self.addr(self.config.rtde_port),
            timeout,
            self.config.rtde_frequency_hz,
            &self.config.heartbeat_input(),
            self.config.stop_signal_output.is_some() || self.config.permit_output.is_some(),
            self.config.reset_input.is_some(),
        )
        .await?;
        let script = connect("script", &self.addr(self.config.script_port), timeout).await?;
        let dashboard = self.open_dashboard().await?;
        let mut link = Link {
            rtde,
            script,
            dashboard,
            remote: None,
            next_remote_check: Instant::now() + REMOTE_CHECK_INTERVAL,
            identity: Vec::new(),
        };
        link.remote = link.query_remote().await?;
        link.identity = self.check_identity(&mut link).await?;
        Ok(link)
    }

    /// Robot identity at connect ([`identity`]): `get robot model` against `[robot] model`
    /// and the controller's major version against `controller_major`. The TCP is checked on
    /// the session's first sample (`Control::on_sample`).
    async fn check_identity(&self, link: &mut Link) -> Result<Vec<RobotFinding>, RobotLinkError> {
        let mut found = Vec::new();
        if let Some(d) = link.dashboard.as_mut() {
            let reply = d.command(&DashboardCommand::GetRobotModel).await?;
            if !reply.trim().starts_with("UR") {
                tracing::warn!(%reply, "get robot model: no model name in the reply; not compared");
            }
            found.extend(identity::model_finding(&self.config.model, &reply));
        }
        match identity::controller_finding(self.config.controller_major, &link.rtde.controller) {
            Some(f) => found.push(f),
            None if self.config.controller_major.is_none() => tracing::info!(
                controller = %link.rtde.controller,
                "controller version not compared (robot.controller_major is not set)"
            ),
            None => {}
        }
        for f in &found {
            tracing::error!(finding = ?f, "the robot is not the one the config describes");
        }
        Ok(found)
    }

    /// The dashboard connection: required in supervise style (its stop and resume channel);
    /// in task style it carries the remote-control query and the ladder's `stop` rung, and a
    /// controller without a reachable dashboard server is run without them (logged).
    async fn open_dashboard(&self) -> Result<Option<DashboardClient>, RobotLinkError> {
        let addr = self.addr(self.config.dashboard_port);
        match (
            &self.config.control,
            DashboardClient::connect(&addr, self.config.connect_timeout).await,
        ) {
            (_, Ok(d)) => Ok(Some(d)),
            (ControlStyle::Supervise { .. }, Err(e)) => Err(e),
            (ControlStyle::Task(_), Err(e)) => {
                tracing::warn!(error = %e, "no dashboard server: remote control mode is not checked and the ladder's top rung is stopj again");
                Ok(None)
            }
        }
    }
}

/// What woke the session loop.
enum Event {
    Command(Option<Command>),
    Rtde(std::io::Result<usize>),
    Script(std::io::Result<usize>),
    LinkTimeout,
    RemoteCheck,
}

/// One connection's loop state: the sockets, the command state (handed back when the
/// session ends, so the next one re-asserts it) and what the receive loop keeps between
/// wake-ups.
struct Session<'t> {
    task: &'t mut RobotTask,
    link: Link,
    control: Control,
    /// RTDE period of this session.
    period: Duration,
    /// The newest sample (what a `Resume` is judged against).
    latest: Option<Sample>,
    /// The newest sample not yet taken by the controller (latest wins).
    pending: Option<Stamped>,
    /// When the last data package arrived (the link timeout runs from here).
    last_data: Instant,
    last_heartbeat: Instant,
    /// Controller timestamp of the last sample (missed-package count).
    last_timestamp: Option<f64>,
    /// Samples decoded from one read (reused).
    samples: Vec<Sample>,
    script_chunk: Vec<u8>,
    rtde_chunk: Vec<u8>,
    /// The script socket's stream decoder (`None` for a controller before 3.0).
    secondary: Option<SecondaryStream>,
    /// What the core has been told the link finds wrong (a link loss cleared it).
    findings_sent: Vec<RobotFinding>,
}

impl<'t> Session<'t> {
    /// A session on a freshly opened link; tells the controller the link is up when driven.
    fn start(task: &'t mut RobotTask, link: Link, control: Control) -> Session<'t> {
        let period = Duration::from_secs_f64(1.0 / link.rtde.frequency_hz.max(1.0));
        let now = Instant::now();
        let version = link.rtde.controller;
        let secondary = SecondaryStream::new(version.major, version.minor);
        if secondary.is_none() {
            tracing::warn!(controller = %version, "no robot state decoder for this controller: programs are checked on RTDE alone");
        }
        Session {
            task,
            link,
            control,
            period,
            latest: None,
            pending: None,
            last_data: now,
            last_heartbeat: now - HEARTBEAT_SPACING,
            last_timestamp: None,
            samples: Vec::new(),
            script_chunk: vec![0u8; 4096],
            rtde_chunk: vec![0u8; 64 * 1024],
            secondary,
            findings_sent: Vec::new(),
        }
    }

    /// Runs the session until the link fails or the commands end; hands the command state
    /// back either way.
    async fn drive(mut self) -> (SessionEnd, Control) {
        let end = self.run().await;
        (end, self.control)
    }

    async fn run(&mut self) -> SessionEnd {
        let stats = &self.task.stats;
        stats.connects.fetch_add(1, Ordering::Relaxed);
        stats
            .frequency_hz_bits
            .store(self.link.rtde.frequency_hz.to_bits(), Ordering::Relaxed);
        tracing::info!(
            controller = %self.link.rtde.controller,
            protocol = self.link.rtde.protocol,
            frequency_hz = self.link.rtde.frequency_hz,
            "robot link up"
        );
        self.task.deliver_event(Input::RobotLinkUp).await;
        if let Err(e) = self.begin().await {
            return SessionEnd::Failed(e);
        }
        loop {
            let event = self.next_event().await;
            let mut actions = Vec::new();
            let mut decided_from = None;
            match event {
                Event::Command(Some(cmd)) => {
                    decided_from = cmd.decided_from;
                    actions = self.control.on_command(&cmd.command, self.latest.as_ref());
                }
                Event::Command(None) => {
                    self.final_stop().await;
                    return SessionEnd::CommandsClosed;
                }
                Event::Rtde(n) => match self.on_rtde(n) {
                    Ok(Some(a)) => actions = a,
                    Ok(None) => continue,
                    Err(e) => return SessionEnd::Failed(e),
                },
                // The secondary port streams robot state at 10 Hz: the program check reads it.
                Event::Script(Ok(0)) => {
                    return SessionEnd::Failed(RobotLinkError::Closed("script"));
                }
                Event::Script(Ok(n)) => {
                    if let Err(e) = self.on_script_bytes(n).await {
                        return SessionEnd::Failed(e);
                    }
                }
                Event::Script(Err(e)) => return SessionEnd::Failed(e.into()),
                Event::LinkTimeout => {
                    return SessionEnd::Failed(RobotLinkError::LinkTimeout(
                        self.task.config.link_timeout,
                    ));
                }
                Event::RemoteCheck => {
                    if let Err(e) = self.check_remote().await {
                        return SessionEnd::Failed(e);
                    }
                }
            }
            self.deliver_pending();
            if let Err(e) = self.execute(actions, decided_from).await {
                return SessionEnd::Failed(e);
            }
            self.task
                .stats
                .escalations
                .store(self.control.escalations, Ordering::Relaxed);
            self.deliver_findings();
        }
    }

    /// The start of a session: the command state learns the link and what the core last
    /// asked for is re-asserted at once, the stop first (a `Stop` that came while the link was
    /// down, or the startup stop), before anything else; then the operator's slider is read if
    /// the cap needs it (the stop leaves the slider alone), then the inputs (slider, outputs).
    async fn begin(&mut self) -> Result<(), RobotLinkError> {
        self.control.session_started(self.link.rtde.frequency_hz);
        self.control.set_local_mode(self.link.remote == Some(false));
        self.control.identity = self.link.identity.clone();
        let (inputs, mut stop): (Vec<Action>, Vec<Action>) = self
            .control
            .on_connect()
            .into_iter()
            .partition(|a| *a == Action::WriteInputs);
        if matches!(self.task.config.control, ControlStyle::Supervise { .. })
            && stop.iter().any(|a| matches!(a, Action::Program(_)))
            && let Some(d) = self.link.dashboard.as_mut()
            && d.program_state().await?.0 != ProgramState::Playing
        {
            // Supervise style with `stopj`: the program is the operator's; one that is STOPPED
            // or PAUSED stands still, and a `stopj` would only end it (the ladder still acts
            // on any motion).
            stop.clear();
        }
        self.execute(stop, None).await?;
        if self.control.needs_pendant_slider() {
            // The operator's slider, before cellguard takes the mask (the cap).
            let timeout = self.task.config.link_timeout;
            match tokio::time::timeout(timeout, self.link.rtde.next_sample()).await {
                Ok(Ok(s)) => self.control.set_pendant_slider(s.target_speed_fraction),
                Ok(Err(e)) => return Err(e),
                Err(_) => return Err(RobotLinkError::LinkTimeout(timeout)),
            }
        }
        self.execute(inputs, None).await
    }

    async fn next_event(&mut self) -> Event {
        let timeout_at = self.last_data + self.task.config.link_timeout;
        let remote_known = self.link.remote.is_some();
        tokio::select! {
            biased;
            cmd = self.task.commands_rx.recv() => Event::Command(cmd),
            n = self.link.rtde.reader.read(&mut self.rtde_chunk) => Event::Rtde(n),
            n = self.link.script.read(&mut self.script_chunk) => Event::Script(n),
            _ = tokio::time::sleep_until(timeout_at) => Event::LinkTimeout,
            _ = tokio::time::sleep_until(self.link.next_remote_check), if remote_known => Event::RemoteCheck,
        }
    }

    /// The commands ended: a last stop, then the script socket is closed.
    async fn final_stop(&mut self) {
        let actions = self.control.final_stop();
        if let Err(e) = self.execute(actions, None).await {
            tracing::error!(error = %e, "final stop could not be written");
        }
        let _ = self.link.script.flush().await;
        let _ = self.link.script.shutdown().await;
    }

    /// Bytes on the RTDE socket: the samples in them feed the command state and the newest
    /// waits for the controller. `None` when no complete sample arrived.
    fn on_rtde(
        &mut self,
        n: std::io::Result<usize>,
    ) -> Result<Option<Vec<Action>>, RobotLinkError> {
        let n = match n {
            Ok(0) => return Err(RobotLinkError::Closed("RTDE")),
            Ok(n) => n,
            Err(e) => return Err(e.into()),
        };
        let now = Instant::now();
        self.link.rtde.buf.extend_from_slice(&self.rtde_chunk[..n]);
        self.samples.clear();
        self.link.rtde.drain_samples(&mut self.samples)?;
        if self.samples.is_empty() {
            return Ok(None);
        }
        let gap = now.saturating_duration_since(self.last_data);
        self.last_data = now;
        self.count(gap);
        let mut actions = Vec::new();
        for s in &self.samples {
            actions.extend(self.control.on_sample(s));
        }
        let Some(newest) = self.samples.pop() else {
            return Ok(None);
        };
        let stamped = Stamped {
            received: self.task.clock.at(now),
            input: Input::RobotStatus(newest.to_status(self.task.config.reset_input)),
        };
        self.latest = Some(newest);
        if self.pending.replace(stamped).is_some() {
            self.task.stats.superseded.fetch_add(1, Ordering::Relaxed);
        }
        if now.saturating_duration_since(self.last_heartbeat) >= HEARTBEAT_SPACING {
            self.last_heartbeat = now;
            actions.push(Action::WriteInputs);
        }
        Ok(Some(actions))
    }

    /// Bytes on the script socket: the robot state and messages the controller streams there
    /// ([`secondary`]) feed the program check. Decode errors are counted and logged (the
    /// first and then every power of two); a lost framing reconnects the socket.
    async fn on_script_bytes(&mut self, n: usize) -> Result<(), RobotLinkError> {
        let Some(stream) = self.secondary.as_mut() else {
            return Ok(());
        };
        let fed = stream.feed(&self.script_chunk[..n]);
        let stats = &self.task.stats;
        for seen in &fed.seen {
            if matches!(seen, secondary::Seen::ProgramRunning { .. }) {
                stats.script_states.fetch_add(1, Ordering::Relaxed);
            }
            self.control.on_secondary(seen);
        }
        if fed.decode_errors > 0 {
            let before = stats
                .script_decode_errors
                .fetch_add(fed.decode_errors, Ordering::Relaxed);
            let after = before + fed.decode_errors;
            if before == 0 || after.next_power_of_two() != before.next_power_of_two() {
                tracing::warn!(
                    errors = after,
                    framing_lost = fed.framing_lost,
                    "undecodable packages on the script socket"
                );
            }
        }
        if fed.framing_lost {
            tracing::warn!("script socket framing lost: reconnecting it");
            let _ = self.link.script.shutdown().await;
            self.link.script = connect(
                "script",
                &self.task.addr(self.task.config.script_port),
                self.task.config.connect_timeout,
            )
            .await?;
            let v = self.link.rtde.controller;
            self.secondary = SecondaryStream::new(v.major, v.minor);
        }
        Ok(())
    }

    /// Hands the newest sample to the controller if it has room (never blocks the link).
    fn deliver_pending(&mut self) {
        if let Some(stamped) = self.pending.take() {
            match self.task.inputs_tx.try_send(stamped) {
                Ok(()) => {}
                Err(mpsc::error::TrySendError::Full(s)) => self.pending = Some(s),
                // The controller is gone; keep holding the robot until our commands end.
                Err(mpsc::error::TrySendError::Closed(_)) => {}
            }
        }
    }

    /// Tells the core when what the link finds wrong changed.
    fn deliver_findings(&mut self) {
        let findings = self.control.findings();
        if findings == self.findings_sent {
            return;
        }
        let stamped = Stamped {
            received: self.task.clock.now(),
            input: Input::RobotFindings(findings.clone()),
        };
        // Never blocks the link; a full channel retries on the next sample.
        match self.task.inputs_tx.try_send(stamped) {
            Ok(()) => {
                self.findings_sent = findings;
                self.control.findings_delivered();
            }
            Err(mpsc::error::TrySendError::Full(_)) => {}
            Err(mpsc::error::TrySendError::Closed(_)) => {}
        }
    }

    /// Every [`REMOTE_CHECK_INTERVAL`]: the remote-control mode. Local mode is a finding (every
    /// stop channel but the RTDE slider needs remote control); a change of mode reconnects
    /// the dashboard and script sockets (UR: connections from before the switch stay refused).
    async fn check_remote(&mut self) -> Result<(), RobotLinkError> {
        self.link.next_remote_check = Instant::now() + REMOTE_CHECK_INTERVAL;
        let now = self.link.query_remote().await?;
        if let (Some(before), Some(after)) = (self.link.remote, now)
            && before != after
        {
            tracing::warn!(
                remote = after,
                "remote control mode changed: reconnecting the dashboard and script sockets"
            );
            self.task.stats.mode_changes.fetch_add(1, Ordering::Relaxed);
            let _ = self.link.script.shutdown().await;
            self.link.script = connect(
                "script",
                &self.task.addr(self.task.config.script_port),
                self.task.config.connect_timeout,
            )
            .await?;
            self.link.dashboard = self.task.open_dashboard().await?;
            let v = self.link.rtde.controller;
            self.secondary = SecondaryStream::new(v.major, v.minor);
        }
        self.link.remote = now;
        self.control.set_local_mode(now == Some(false));
        Ok(())
    }

    fn inputs(&self, heartbeat: i32) -> InputValues {
        InputValues {
            slider: self.control.slider,
            heartbeat,
            digital: self.control.digital_outputs(),
        }
    }

    /// Writes one input package with the next heartbeat, unless the controller task has not
    /// completed a cycle within [`LIVENESS_MAX_AGE`]: then nothing is written, so the robot's
    /// `rtde_set_watchdog` sees the heartbeat stop.
    async fn write_inputs(&mut self) -> Result<(), RobotLinkError> {
        if let Some(liveness) = &self.task.liveness
            && !liveness.is_fresh(self.task.clock.now(), LIVENESS_MAX_AGE)
        {
            let n = self
                .task
                .stats
                .heartbeats_withheld
                .fetch_add(1, Ordering::Relaxed);
            if n.is_power_of_two() || n == 0 {
                tracing::error!(
                    withheld = n + 1,
                    "controller task silent: heartbeat withheld so the robot's watchdog stops it"
                );
            }
            return Ok(());
        }
        let heartbeat = self.control.next_heartbeat();
        let inputs = self.inputs(heartbeat);
        self.link.rtde.write_inputs(&inputs).await?;
        self.control.wrote_inputs(heartbeat);
        Ok(())
    }

    /// Counts packages, controller-timestamp gaps (missed) and receive gaps (late) of the
    /// samples just decoded.
    fn count(&mut self, gap: Duration) {
        let stats = &self.task.stats;
        let first_batch = self.last_timestamp.is_none();
        stats
            .packets
            .fetch_add(self.samples.len() as u64, Ordering::Relaxed);
        // Controller timestamps advance one period per package: a larger step means skipped packages.
        let p = self.period.as_secs_f64();
        for s in &self.samples {
            if let Some(prev) = self.last_timestamp {
                let steps = ((s.timestamp - prev) / p).round();
                if steps.is_finite() && steps > 1.0 {
                    stats.missed.fetch_add(steps as u64 - 1, Ordering::Relaxed);
                }
            }
            self.last_timestamp = Some(s.timestamp);
        }
        if first_batch {
            return;
        }
        if gap > self.period * 2 {
            stats.late.fetch_add(1, Ordering::Relaxed);
        }
        let gap_us = u64::try_from(gap.as_micros()).unwrap_or(u64::MAX);
        stats.max_gap_us.fetch_max(gap_us, Ordering::Relaxed);
    }

    async fn execute(
        &mut self,
        actions: Vec<Action>,
        decided_from: Option<crate::tasks::controller::Origin>,
    ) -> Result<(), RobotLinkError> {
        if actions.is_empty() {
            return Ok(());
        }
        let mut queue: std::collections::VecDeque<Action> = actions.into();
        // A refused stop climbs the ladder at once; bounded so a robot refusing everything
        // cannot keep this loop busy (the samples re-trigger the ladder every 100 ms anyway).
        let mut refusals = 0;
        while let Some(action) = queue.pop_front() {
            match action {
                Action::Program(program) => {
                    self.link.script.write_all(program.as_bytes()).await?;
                    self.link.script.flush().await?;
                }
                Action::DashboardStop if self.link.dashboard.is_none() => {
                    // No dashboard server (task style may run without): the ladder's last
                    // rung is the stopj program again.
                    let a = self.control.last_deceleration();
                    let program = self.control.stop_program(a);
                    self.link.script.write_all(program.as_bytes()).await?;
                    self.link.script.flush().await?;
                }
                Action::WriteInputs => self.write_inputs().await?,
                Action::DashboardPause | Action::DashboardStop => {
                    let Some(d) = self.link.dashboard.as_mut() else {
                        tracing::error!("dashboard action without a dashboard connection");
                        continue;
                    };
                    let before = d.program_state().await?;
                    if before.0 == ProgramState::Stopped
                        || (action == Action::DashboardPause && before.0 == ProgramState::Paused)
                    {
                        // Nothing runs: nothing to pause or stop (UR refuses `pause` here); a
                        // paused program needs no second pause (a stop rung may still end it).
                        continue;
                    }
                    let cmd = if action == Action::DashboardPause {
                        DashboardCommand::Pause
                    } else {
                        DashboardCommand::Stop
                    };
                    match d.expect_success(&cmd).await {
                        Ok(()) => {
                            if action == Action::DashboardPause && before.0 == ProgramState::Playing
                            {
                                self.control.own_pause = Some(before.1);
                            }
                        }
                        Err(RobotLinkError::Refused { command, reply }) => {
                            tracing::error!(%command, %reply, "stop command refused; escalating");
                            self.control.refused(&command, &reply);
                            self.task.stats.refusals.fetch_add(1, Ordering::Relaxed);
                            refusals += 1;
                            if refusals <= self.control.ladder().len() {
                                let refused = if cmd == DashboardCommand::Pause {
                                    Action::DashboardPause
                                } else {
                                    Action::DashboardStop
                                };
                                queue.extend(self.control.escalate_after_refusal(&refused));
                            }
                        }
                        Err(e) => return Err(e),
                    }
                }
                Action::DashboardPlay => {
                    let Some(d) = self.link.dashboard.as_mut() else {
                        tracing::error!("dashboard action without a dashboard connection");
                        continue;
                    };
                    // Supervise style never starts a program: `play` only undoes cellguard's
                    // own pause, while the same program is still PAUSED.
                    let (state, program) = d.program_state().await?;
                    match self.control.own_pause.take() {
                        Some(own) if state == ProgramState::Paused && own == program => {
                            match d.expect_success(&DashboardCommand::Play).await {
                                Ok(()) => {}
                                Err(RobotLinkError::Refused { command, reply }) => {
                                    tracing::error!(%command, %reply, "play refused");
                                    self.control.refused(&command, &reply);
                                    self.task.stats.refusals.fetch_add(1, Ordering::Relaxed);
                                }
                                Err(e) => return Err(e),
                            }
                        }
                        own => tracing::info!(
                            own_pause = ?own,
                            state = state.as_str(),
                            %program,
                            "not sending play: cellguard did not pause this program"
                        ),
                    }
                }
            }
        }
        if let Some(from) = decided_from {
            let now = self.task.clock.now();
            let latency = now.as_secs_f64() - from.received.as_secs_f64();
            self.task
                .metrics
                .decision_latency_seconds
                .observe(latency.max(0.0));
            // Capture latency + decision + command write: cellguard's part of T_r.
            self.task
                .metrics
                .observe_reaction_time(now, now.saturating_duration_since(from.captured));
        }
        Ok(())
    }
}
