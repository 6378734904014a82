//! RTDE codec (TCP 30004): package framing, setup, data packages, text messages; protocol versions 1 and 2.
