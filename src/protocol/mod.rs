//! Sans-IO wire codecs: RTDE, primary/secondary/realtime, dashboard, URScript and the sensor protocol.

#![deny(clippy::disallowed_methods, clippy::disallowed_types)]
