//! systemd notification: READY, RELOADING, STOPPING and a watchdog fed from the control loop.
