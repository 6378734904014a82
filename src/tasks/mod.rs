//! The I/O shell: one tokio task per concern, each a thin driver around a pure part; no policy here.
pub mod controller;
pub mod http;
pub mod latch_store;
pub mod reaction;
pub mod realtime;
pub mod reload;
pub mod robot;
pub mod sensors;
pub mod status;
pub mod systemd;
