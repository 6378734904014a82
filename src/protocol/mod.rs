//! Sans-IO wire codecs: RTDE, primary/secondary/realtime, dashboard, URScript and the sensor protocol.

#![deny(clippy::disallowed_methods, clippy::disallowed_types)]
pub mod dashboard;
pub mod primary;
pub mod realtime;
pub mod rtde;
pub mod sensor;
pub mod urscript;
