//! cellguard: a safety-controller daemon for collaborative robot cells.
//!
//! # Layout, in reading order
//! Pure layers (no sockets, clocks, threads, randomness or `HashMap` iteration; enforced by
//! `tests/integration/tidy.rs`):
//! - [`kinematics`]: UR family DH models, forward and inverse kinematics, transforms.
//! - [`geometry`]: robot and human capsule models, minimum separation with witness points.
//! - [`perception`]: joint sets, depth deprojection, background and self filtering.
//! - [`core`]: the deterministic safety state machine (`handle_input` / `poll_output`).
//! - [`protocol`]: sans-IO codecs for RTDE, primary/secondary/realtime, dashboard, URScript
//!   and the sensor protocol.
//! - [`recording`]: the flight-recorder format and the replay of a recording through the core.
//!
//! I/O shell and product parts:
//! - [`config`]: TOML parse, then validate into typed values.
//! - [`metrics`], [`telemetry`]: Prometheus registry and tracing setup.
//! - [`tasks`]: one tokio task per concern (controller, robot link, sensors, HTTP, reload, systemd).
//! - [`sim`]: the simulated UR controller and simulated cameras (never imported by the control path).
//! - [`app`]: wiring of tasks, shutdown order, the `run` and `demo` commands.
//! - [`selftest`]: `cellguard selftest`, the host's timing measured for commissioning.
//! - [`cli`]: the command line as the product spec defines it.
//! - [`calibrate`]: `cellguard calibrate`, camera extrinsics from robot TCP positions.
//! - [`build_info`]: version, git commit and config format of this binary.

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
