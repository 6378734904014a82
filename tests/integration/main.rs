//! cellguard's integration tests, one test binary (ripgrep's shape): each module was once its
//! own binary, and each linked the whole library (axum, parry3d, nalgebra, notify) on its own.
//! One binary links it once, which is most of `cargo test`'s cost on a 2-core machine.
//!
//! Run one module with `cargo test --test integration <module>::`, e.g.
//! `cargo test --test integration scenarios::`. Shared helpers live in [`util`].
//!
//! Tests here run in parallel threads of one process: a module that needs a fixed resource (the
//! standard RTDE ports in `robot_interop`) keeps a single test, and every other test uses
//! ephemeral ports and its own temporary directory.

mod util;

mod calibrate;
mod config_files;
mod daemon;
mod dashboard;
mod http;
mod journald;
mod kill_during_write;
mod kinematics;
mod latches;
mod realtime;
mod replay;
mod robot_interop;
mod robot_link;
mod scenarios;
mod sensors;
mod sim_primary;
mod tidy;
