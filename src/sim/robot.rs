//! The simulated UR controller (`cellguard sim-robot`, product spec §3): dashboard, primary,
//! secondary, realtime and RTDE servers over one simulated arm, faithful enough for the real
//! client libraries (`ur-protocols.md`).
//!
//! Startable in-process: [`SimRobot::start`] binds the ports on the calling thread (so a bind
//! error is returned at once), then runs the simulator on its own thread and single-threaded
//! tokio runtime, isolated from the caller's runtime like a separate controller would be. The
//! [`SimRobotHandle`] reports the bound ports, exposes the state for tests ([`SimRobotHandle::state`])
//! and shuts everything down (closing every connection) on [`SimRobotHandle::shutdown`] or drop.

pub mod control;
pub mod controller;
pub mod model;
pub mod motion;
mod net;

use std::f64::consts::FRAC_PI_2;
use std::io::Write as _;
use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::sync::Arc;
use std::sync::atomic::AtomicU64;

use anyhow::Context as _;
use tokio::sync::{broadcast, oneshot, watch};

pub use control::{ControlCommand, Faults, InputBank};
pub use controller::{PAUSE_RAMP_S, PROGRAM_STOP_DECELERATION, SimState, Watchdog, WatchdogAction};
pub use motion::Limits;

use crate::cli::{Outcome, SimRobotArgs};
use crate::protocol::dashboard::Command;
use crate::protocol::rtde::ControllerVersion;

/// The default initial pose: the arm upright-ish, clear of singularities.
pub const DEFAULT_Q0: [f64; 6] = [0.0, -FRAC_PI_2, FRAC_PI_2, -FRAC_PI_2, -FRAC_PI_2, 0.0];

/// Standard port numbers: dashboard, primary, secondary, realtime, RTDE.
pub const STANDARD_PORTS: [u16; 5] = [29999, 30001, 30002, 30003, 30004];

/// Where the simulator listens.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PortSpec {
    /// 29999, 30001, 30002, 30003, 30004 (what ur-rtde connects to).
    Standard,
    /// N dashboard, N+1 primary, N+2 secondary, N+3 realtime, N+4 RTDE.
    Base(u16),
    /// Five ports chosen by the OS (tests).
    Ephemeral,
    /// These five ports: dashboard, primary, secondary, realtime, RTDE (a restart on the
    /// ports of an earlier run).
    Fixed([u16; 5]),
}

/// Options of the simulator.
#[derive(Debug, Clone)]
pub struct SimRobotOptions {
    /// Model name (`ur3` … `ur16e`).
    pub model: String,
    /// Controller version reported on RTDE, primary and dashboard; 3.x runs at 125 Hz, 5.x at 500 Hz.
    pub controller_version: ControllerVersion,
    /// Address to bind.
    pub bind: IpAddr,
    /// Ports.
    pub ports: PortSpec,
    /// Initial joint angles, rad.
    pub q0: [f64; 6],
    /// Highest RTDE protocol version accepted (2; 1 imitates an old controller, for the
    /// client's fallback).
    pub rtde_protocol_max: u16,
    /// Fault modes at start (changeable later through the control interface).
    pub faults: Faults,
    /// `actual_digital_input_bits` at start.
    pub digital_inputs: u64,
    /// Port of the loopback test-control interface: `Some(0)` for one chosen by the OS,
    /// `None` for none (bound on the same address as the robot ports).
    pub control_port: Option<u16>,
}

impl Default for SimRobotOptions {
    fn default() -> Self {
        SimRobotOptions {
            model: "ur10".to_owned(),
            controller_version: ControllerVersion {
                major: 5,
                minor: 11,
                bugfix: 0,
                build: 108249,
            },
            bind: IpAddr::V4(Ipv4Addr::LOCALHOST),
            ports: PortSpec::Ephemeral,
            q0: DEFAULT_Q0,
            rtde_protocol_max: 2,
            faults: Faults::default(),
            digital_inputs: 0,
            control_port: Some(0),
        }
    }
}

/// The bound addresses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SimPorts {
    /// Dashboard server (29999).
    pub dashboard: SocketAddr,
    /// Primary interface (30001).
    pub primary: SocketAddr,
    /// Secondary interface (30002).
    pub secondary: SocketAddr,
    /// Realtime interface (30003).
    pub realtime: SocketAddr,
    /// RTDE (30004).
    pub rtde: SocketAddr,
    /// The test-control interface, when bound.
    pub control: Option<SocketAddr>,
}

/// Entry point of the simulator.
#[derive(Debug)]
pub struct SimRobot;

/// A running simulator; dropping it shuts the simulator down.
#[derive(Debug)]
pub struct SimRobotHandle {
    ports: SimPorts,
    shared: Arc<net::Shared>,
    tick_hz: f64,
    stop_tx: Option<oneshot::Sender<()>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl std::fmt::Debug for net::Shared {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Shared")
            .field("model", &self.model_name)
            .finish_non_exhaustive()
    }
}

impl SimRobot {
    /// Binds the five ports and starts the simulator on its own thread.
    pub fn start(opts: SimRobotOptions) -> anyhow::Result<SimRobotHandle> {
        let model = model::ArmModel::by_name(&opts.model)
            .with_context(|| format!("unknown robot model {:?}", opts.model))?;
        let version = opts.controller_version;
        let tick_hz = version.max_frequency_hz();
        let ports: [u16; 5] = match opts.ports {
            PortSpec::Standard => STANDARD_PORTS,
            PortSpec::Base(n) => {
                let p = |k: u16| n.checked_add(k).context("port base too high");
                [p(0)?, p(1)?, p(2)?, p(3)?, p(4)?]
            }
            PortSpec::Ephemeral => [0; 5],
            PortSpec::Fixed(ports) => ports,
        };
        let mut listeners = Vec::new();
        for port in ports {
            let addr = SocketAddr::new(opts.bind, port);
            let l = std::net::TcpListener::bind(addr).with_context(|| format!("binding {addr}"))?;
            l.set_nonblocking(true)?;
            listeners.push(l);
        }
        let addrs: Vec<SocketAddr> = listeners
            .iter()
            .map(|l| l.local_addr())
            .collect::<Result<_, _>>()?;
        let control_listener = match opts.control_port {
            Some(port) => {
                let addr = SocketAddr::new(opts.bind, port);
                let l = std::net::TcpListener::bind(addr)
                    .with_context(|| format!("binding the control port {addr}"))?;
                l.set_nonblocking(true)?;
                Some(l)
            }
            None => None,
        };
        let control_addr = control_listener
            .as_ref()
            .map(|l| l.local_addr())
            .transpose()?;
        let sim_ports = SimPorts {
            dashboard: addrs[0],
            primary: addrs[1],
            secondary: addrs[2],
            realtime: addrs[3],
            rtde: addrs[4],
            control: control_addr,
        };
        let mut controller = controller::Controller::new(model, version, opts.q0);
        controller.set_faults(opts.faults);
        controller.set_digital_inputs(opts.digital_inputs);
        let (state_tx, _) = watch::channel(Arc::new(controller.snapshot()));
        let shared = Arc::new(net::Shared {
            controller: std::sync::Mutex::new(controller),
            state_tx,
            messages: broadcast::channel(256).0,
            next_client: AtomicU64::new(1),
            model_name: opts.model.clone(),
            version,
            tick_hz,
            rtde_protocol_max: opts.rtde_protocol_max,
        });
        let (stop_tx, stop_rx) = oneshot::channel::<()>();
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .context("building the simulator runtime")?;
        let thread_shared = shared.clone();
        let thread = std::thread::Builder::new()
            .name("sim-robot".to_owned())
            .spawn(move || {
                runtime.block_on(async move {
                    let kinds = [
                        net::Port::Dashboard,
                        net::Port::Primary,
                        net::Port::Secondary,
                        net::Port::Realtime,
                        net::Port::Rtde,
                    ];
                    let control = control_listener.map(|l| (l, net::Port::Control));
                    let all = listeners.into_iter().zip(kinds).chain(control);
                    for (listener, kind) in all {
                        match tokio::net::TcpListener::from_std(listener) {
                            Ok(l) => {
                                tokio::spawn(net::accept_loop(l, kind, thread_shared.clone()));
                            }
                            Err(e) => {
                                tracing::error!(error = %e, "sim-robot: listener setup failed")
                            }
                        }
                    }
                    tokio::select! {
                        _ = net::tick_loop(thread_shared) => {}
                        _ = stop_rx => {}
                    }
                });
                // Dropping the runtime here drops every connection task and closes its socket.
                drop(runtime);
            })
            .context("spawning the simulator thread")?;
        Ok(SimRobotHandle {
            ports: sim_ports,
            shared,
            tick_hz,
            stop_tx: Some(stop_tx),
            thread: Some(thread),
        })
    }
}

impl SimRobotHandle {
    /// The bound addresses.
    pub fn ports(&self) -> SimPorts {
        self.ports
    }

    /// The bound port numbers in `PortSpec::Fixed` order.
    pub fn port_numbers(&self) -> [u16; 5] {
        let p = self.ports;
        [p.dashboard, p.primary, p.secondary, p.realtime, p.rtde].map(|a| a.port())
    }

    /// The controller tick rate (125 Hz for 3.x, 500 Hz for 5.x): the highest RTDE frequency.
    pub fn tick_hz(&self) -> f64 {
        self.tick_hz
    }

    /// The latest published state (q, qd, slider, program and modes, inputs, watchdog).
    pub fn state(&self) -> SimState {
        (**self.shared.state_tx.borrow()).clone()
    }

    /// Waits (without blocking a runtime: polls the published state) until `pred` holds or
    /// `timeout` passes; returns the last state and whether `pred` held.
    pub async fn wait_for(
        &self,
        timeout: std::time::Duration,
        mut pred: impl FnMut(&SimState) -> bool,
    ) -> (SimState, bool) {
        let mut rx = self.shared.state_tx.subscribe();
        let deadline = tokio::time::Instant::now() + timeout;
        loop {
            let state = (**rx.borrow_and_update()).clone();
            if pred(&state) {
                return (state, true);
            }
            match tokio::time::timeout_at(deadline, rx.changed()).await {
                Ok(Ok(())) => {}
                _ => return (state, false),
            }
        }
    }

    /// Runs a URScript program as if it arrived on a script port.
    pub fn load_script(&self, text: &str) {
        self.shared.lock().load_script(text);
    }

    /// Executes a dashboard command and returns its reply.
    pub fn dashboard(&self, cmd: &Command) -> String {
        self.shared.lock().dashboard(cmd, &self.shared.model_name)
    }

    /// Puts the arm into a protective stop (as a collision would).
    pub fn protective_stop(&self) {
        self.shared.lock().protective_stop();
    }

    /// Runs one line of the control language (`control.rs`, `docs/robot-link.md`), exactly as
    /// the control port would; returns the reply (`ok…` or `error: …`). Takes effect with the
    /// next controller tick.
    pub fn control(&self, line: &str) -> String {
        self.shared.control(line)
    }

    /// Sets the fault modes.
    pub fn set_faults(&self, faults: Faults) {
        self.shared.lock().set_faults(faults);
    }

    /// The fault modes in force.
    pub fn faults(&self) -> Faults {
        self.shared.lock().faults()
    }

    /// Sets one digital input (`bank` standard 0-7, configurable 0-7, tool 0-1); an
    /// out-of-range `n` is ignored and logged.
    pub fn set_digital_input(&self, bank: InputBank, n: u32, on: bool) {
        let reply = self
            .shared
            .lock()
            .control(&ControlCommand::Input(bank, n, on));
        if reply != "ok" {
            tracing::warn!(?bank, n, %reply, "sim-robot: digital input not set");
        }
    }

    /// Sets the whole `actual_digital_input_bits` word.
    pub fn set_digital_inputs(&self, bits: u64) {
        self.shared.lock().set_digital_inputs(bits);
    }

    /// Stops the simulator and closes every connection.
    pub fn shutdown(mut self) {
        self.stop();
    }

    fn stop(&mut self) {
        if let Some(tx) = self.stop_tx.take() {
            let _ = tx.send(());
        }
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

impl Drop for SimRobotHandle {
    fn drop(&mut self) {
        self.stop();
    }
}

/// `cellguard sim-robot`: runs until Ctrl-C (or SIGTERM).
pub fn run_cli(args: &SimRobotArgs) -> anyhow::Result<Outcome> {
    let Some(controller_version) = ControllerVersion::parse(&args.controller_version) else {
        return Ok(Outcome::Usage(format!(
            "invalid --controller-version {:?} (expected X.Y.Z.B)",
            args.controller_version
        )));
    };
    if model::ArmModel::by_name(&args.model).is_none() {
        return Ok(Outcome::Usage(format!(
            "unknown --model {:?} (ur3, ur5, ur10, ur3e, ur5e, ur10e, ur16e)",
            args.model
        )));
    }
    let q0 = match &args.q0 {
        None => DEFAULT_Q0,
        Some(q) => match <[f64; 6]>::try_from(q.as_slice()) {
            Ok(q) if q.iter().all(|x| x.is_finite()) => q,
            _ => {
                return Ok(Outcome::Usage(
                    "--q0 needs six finite joint angles in radians".to_owned(),
                ));
            }
        },
    };
    let opts = SimRobotOptions {
        model: args.model.clone(),
        controller_version,
        bind: args.bind,
        ports: args.port_base.map_or(PortSpec::Standard, PortSpec::Base),
        q0,
        rtde_protocol_max: 2,
        faults: Faults {
            local_control: args.local_control,
            refuse_pause: args.refuse_pause,
            discard_scripts: args.discard_scripts,
            shared_inputs: args.shared_inputs,
        },
        digital_inputs: args.digital_inputs,
        control_port: match (args.control_port, args.port_base) {
            (Some(p), _) => Some(p),
            (None, Some(base)) => base.checked_add(5),
            (None, None) => None,
        },
    };
    let handle = SimRobot::start(opts)?;
    let p = handle.ports();
    writeln!(
        std::io::stdout().lock(),
        "sim-robot ready: model {} controller {} ({} Hz) dashboard {} primary {} secondary {} realtime {} rtde {} control {}",
        args.model,
        controller_version,
        handle.tick_hz(),
        p.dashboard,
        p.primary,
        p.secondary,
        p.realtime,
        p.rtde,
        p.control
            .map_or_else(|| "off".to_owned(), |a| a.to_string())
    )?;
    std::io::stdout().lock().flush()?;
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    runtime.block_on(async {
        let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
        tokio::select! {
            r = tokio::signal::ctrl_c() => r,
            _ = term.recv() => Ok(()),
        }
    })?;
    handle.shutdown();
    Ok(Outcome::Ok)
}
