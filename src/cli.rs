//! The command line exactly as `product-spec.md` §2 defines it.
//!
//! Parsing lives here so that every subcommand's options are one typed struct that its module
//! consumes; `main.rs` only maps outcomes to exit codes (0 clean, 64 usage/config, 1 runtime).

use std::net::SocketAddr;
use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};

pub mod kin;

/// Exit code for a clean exit.
pub const EXIT_OK: u8 = 0;
/// Exit code for a runtime failure.
pub const EXIT_RUNTIME: u8 = 1;
/// Exit code for invalid config or arguments (`EX_USAGE`); systemd does not restart on it.
pub const EXIT_USAGE: u8 = 64;

/// cellguard: safety controller for collaborative robot cells.
#[derive(Debug, Parser)]
#[command(name = "cellguard", version = crate::build_info::VERSION_LINE, about)]
pub struct Cli {
    /// The subcommand to run.
    #[command(subcommand)]
    pub command: Command,
}

/// Every subcommand of the product spec.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run the daemon.
    Run(RunArgs),
    /// Start sim-robot, simulated cameras and the daemon over loopback and print the dashboard URL.
    Demo(DemoArgs),
    /// Run the simulated UR controller alone.
    SimRobot(SimRobotArgs),
    /// Run a simulated camera that streams a scenario in the sensor protocol.
    SimCamera(SimCameraArgs),
    /// Feed a recording through the safety core and print the transcript.
    Replay(ReplayArgs),
    /// Validate a config file and print every problem with its key path.
    CheckConfig(CheckConfigArgs),
    /// Measure whether this host can run the configured cell (scheduling latency at the RTDE
    /// period, a core step, RTDE round trips) and suggest timing lower bounds.
    Selftest(SelftestArgs),
    /// Solve a camera's [cameras.pose] from robot TCP positions and marker positions.
    Calibrate(CalibrateArgs),
    /// Kinematics tools.
    #[command(subcommand)]
    Kin(KinCommand),
}

/// `cellguard run`.
#[derive(Debug, Args)]
pub struct RunArgs {
    /// Config file.
    #[arg(long, default_value = "/etc/cellguard/cellguard.toml")]
    pub config: PathBuf,
}

/// `cellguard demo`.
#[derive(Debug, Args)]
pub struct DemoArgs {
    /// HTTP listen address of the daemon.
    #[arg(long)]
    pub http: Option<SocketAddr>,
    /// Scenario name (from the built-in library) or path to a scenario TOML file.
    #[arg(long)]
    pub scenario: Option<String>,
    /// Exit by itself after this many seconds (robot stopped first).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Cell id to export on `cellguard_build_info` (`[cell] id`; default `demo`), so several
    /// demos can stand in for a fleet behind one Prometheus.
    #[arg(long)]
    pub cell_id: Option<String>,
}

/// `cellguard sim-robot`.
#[derive(Debug, Args)]
pub struct SimRobotArgs {
    /// Robot model name (ur3, ur5, ur10, ur3e, ur5e, ur10e, ur16e).
    #[arg(long, default_value = "ur10")]
    pub model: String,
    /// Controller version reported over RTDE and the dashboard, X.Y.Z.B.
    #[arg(long, default_value = "5.11.0.108249")]
    pub controller_version: String,
    /// Address to bind.
    #[arg(long, default_value = "127.0.0.1")]
    pub bind: std::net::IpAddr,
    /// Move all ports: N dashboard, N+1 primary, N+2 secondary, N+3 realtime, N+4 RTDE.
    #[arg(long)]
    pub port_base: Option<u16>,
    /// Initial joint angles in radians, q1,..,q6.
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    pub q0: Option<Vec<f64>>,
    /// Loopback test-control port (one command per line; docs/robot-link.md). Default: off, or
    /// port base + 5 with --port-base. 0 lets the OS choose (printed in the ready line).
    #[arg(long)]
    pub control_port: Option<u16>,
    /// Start in e-Series local control: the dashboard refuses commands, scripts are dropped.
    #[arg(long)]
    pub local_control: bool,
    /// Refuse dashboard `pause` (`Failed to execute: pause`).
    #[arg(long)]
    pub refuse_pause: bool,
    /// Accept bytes on the script ports and discard them.
    #[arg(long)]
    pub discard_scripts: bool,
    /// Never answer IN_USE: several RTDE clients may write the same input (a fieldbus next to one).
    #[arg(long)]
    pub shared_inputs: bool,
    /// Initial actual_digital_input_bits (standard 0-7, configurable 8-15, tool 16-17).
    #[arg(long, default_value_t = 0)]
    pub digital_inputs: u64,
}

/// `cellguard sim-camera`.
#[derive(Debug, Args)]
pub struct SimCameraArgs {
    /// Scenario TOML file.
    #[arg(long)]
    pub scenario: PathBuf,
    /// Skeleton stream address of the daemon.
    #[arg(long)]
    pub connect: SocketAddr,
    /// Camera id to play from the scenario (default: every camera in it).
    #[arg(long)]
    pub camera_id: Option<String>,
    /// Depth stream address of the daemon; when given, rendered depth frames are sent too.
    #[arg(long)]
    pub depth: Option<SocketAddr>,
}

/// `cellguard replay`.
#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// Recording file (NDJSON).
    pub file: PathBuf,
    /// Use this config instead of the one embedded in the recording.
    #[arg(long)]
    pub config: Option<PathBuf>,
}

/// `cellguard check-config`.
#[derive(Debug, Args)]
pub struct CheckConfigArgs {
    /// Config file to validate.
    pub path: PathBuf,
}

/// `cellguard calibrate`.
#[derive(Debug, Args)]
pub struct CalibrateArgs {
    /// CSV of pairs: tcp_x,tcp_y,tcp_z,cam_x,cam_y,cam_z (metres), one robot pose a line.
    #[arg(long)]
    pub pairs: Option<PathBuf>,
    /// CSV of TCP positions tcp_x,tcp_y,tcp_z (metres, robot base frame), with --markers.
    #[arg(long)]
    pub tcp: Option<PathBuf>,
    /// NDJSON of the bridge's `calib` messages, one per TCP position, in the same order.
    #[arg(long)]
    pub markers: Option<PathBuf>,
    /// Only markers of this camera.
    #[arg(long)]
    pub camera_id: Option<String>,
    /// Config whose [geometry.robot] base pose maps TCP positions into the world frame.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Refuse a solution whose RMS residual is above this (mm).
    #[arg(long, default_value_t = 10.0)]
    pub max_rms_mm: f64,
    /// Live: the controller (host[:rtde_port]) to read actual_TCP_pose from over RTDE.
    #[arg(long)]
    pub robot: Option<String>,
    /// Live: where the bridge sends its `calib` messages (NDJSON over TCP).
    #[arg(long)]
    pub listen: Option<SocketAddr>,
    /// Live: how many robot poses to collect.
    #[arg(long, default_value_t = 6)]
    pub poses: usize,
}

/// `cellguard selftest`.
#[derive(Debug, Args)]
pub struct SelftestArgs {
    /// Config file whose RTDE frequency, model, cameras and core are measured.
    #[arg(long, default_value = "/etc/cellguard/cellguard.toml")]
    pub config: PathBuf,
    /// Seconds of the scheduling-latency loop (default 5).
    #[arg(long)]
    pub duration: Option<f64>,
}

/// `cellguard kin ...`.
#[derive(Debug, Subcommand)]
pub enum KinCommand {
    /// Forward kinematics: flange pose and joint frames as JSON.
    Fk(KinFkArgs),
    /// Inverse kinematics: every closed-form solution as JSON.
    Ik(KinIkArgs),
}

/// `cellguard kin fk`.
#[derive(Debug, Args)]
pub struct KinFkArgs {
    /// Robot model name.
    #[arg(long)]
    pub model: String,
    /// Joint angles in radians, q1,..,q6 (comma separated).
    #[arg(long, allow_hyphen_values = true)]
    pub q: String,
}

/// `cellguard kin ik`.
#[derive(Debug, Args)]
pub struct KinIkArgs {
    /// Robot model name.
    #[arg(long)]
    pub model: String,
    /// Flange pose x,y,z,rx,ry,rz (metres, rotation vector).
    #[arg(long, allow_hyphen_values = true)]
    pub pose: String,
}

/// The outcome of a subcommand, mapped to an exit code by `main`.
#[derive(Debug)]
pub enum Outcome {
    /// Exit 0.
    Ok,
    /// Exit 64 with this message (bad arguments or config).
    Usage(String),
    /// Exit 1 with this message: the command ran and its check failed (`selftest`).
    Failed(String),
}
