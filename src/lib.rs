//! cellguard: a safety-controller daemon for collaborative robot cells.
//!
//! # Layout, in reading order
//! The layers and what each may import are a table in `tests/integration/tidy.rs`, which also
//! keeps the pure layers free of sockets, files, clocks, threads, randomness, `HashMap`
//! iteration and stdout.
//!
//! Leaves (import nothing from the crate):
//! - [`body`]: tracked people (`Body`, `Joint`, `JointSet`), shared by geometry, perception
//!   and the core.
//! - [`config_problem`]: `ConfigProblem` and the shared field validators.
//! - [`build_info`]: version, git commit and config format of this binary.
//!
//! Pure layers, each importing only the ones above it:
//! - [`kinematics`]: UR family DH models, forward and inverse kinematics, transforms.
//! - [`protocol`]: sans-IO codecs for RTDE, primary/secondary/realtime, dashboard, URScript
//!   and the sensor protocol.
//! - [`geometry`]: robot and human capsule models, minimum separation with witness points.
//! - [`perception`]: joint sets, depth deprojection, background and self filtering.
//! - [`core`]: the deterministic safety state machine (`handle_input` / `poll_output`).
//!
//! The I/O shell (may import each other and every pure layer):
//! - [`config`]: TOML parse, then validate into typed values; composes `CoreConfig`.
//! - [`metrics`], [`telemetry`]: Prometheus registry and tracing setup.
//! - [`recording`]: the flight-recorder format and the replay of a recording through the core.
//! - [`tasks`]: one tokio task per concern (controller, robot link, sensors, HTTP, reload, systemd).
//! - [`cli`]: the command line as the product spec defines it, and the `kin` commands.
//! - [`calibrate`]: `cellguard calibrate`, camera extrinsics from robot TCP positions.
//!
//! On top:
//! - [`app`]: wiring of tasks, shutdown order, the `run` command.
//! - [`sim`]: the simulated UR controller and simulated cameras (off the control path).
//! - [`demo`]: the `demo` command, the only library module that wires `sim` to the daemon.
//! - [`selftest`]: `cellguard selftest`, the host's timing measured for commissioning (against
//!   the simulated robot; off the control path).

pub mod app;
pub mod body;
pub mod build_info;
pub mod calibrate;
pub mod cli;
pub mod config;
pub mod config_problem;
pub mod core;
pub mod demo;
pub mod geometry;
pub mod kinematics;
pub mod metrics;
pub mod perception;
pub mod protocol;
pub mod recording;
pub mod selftest;
pub mod sim;
pub mod tasks;
pub mod telemetry;
