//! systemd notification: READY, RELOADING, STOPPING and a watchdog fed from the control loop.
//!
//! Every call is a no-op when `$NOTIFY_SOCKET` is unset (a foreground run, a test). The
//! watchdog is deliberately not a task of its own: a free-running timer would keep pinging while
//! the control loop is wedged. [`Watchdog::cycle_completed`] is called by the controller after
//! each completed cycle and pings at half of `WatchdogSec`.

use std::time::Duration;

use sd_notify::NotifyState;
use tokio::time::Instant;

/// Sends `READY=1` with a status line.
pub fn ready(status: &str) {
    notify(&[NotifyState::Ready, NotifyState::Status(status)]);
}

/// Sends `RELOADING=1` with `MONOTONIC_USEC` (needed by `Type=notify-reload`).
pub fn reloading() {
    match NotifyState::monotonic_usec_now() {
        Ok(now) => notify(&[NotifyState::Reloading, now]),
        Err(_) => notify(&[NotifyState::Reloading]),
    }
}

/// Sends `STOPPING=1`.
pub fn stopping() {
    notify(&[NotifyState::Stopping, NotifyState::Status("stopping")]);
}

/// Sends a `STATUS=` line.
pub fn status(line: &str) {
    notify(&[NotifyState::Status(line)]);
}

fn notify(states: &[NotifyState<'_>]) {
    if let Err(err) = sd_notify::notify(states) {
        tracing::debug!(error = %err, "sd_notify failed");
    }
}

/// The systemd watchdog, paced at half of `WatchdogSec`; inert when systemd set none.
#[derive(Debug)]
pub struct Watchdog {
    interval: Option<Duration>,
    last: Option<Instant>,
}

impl Watchdog {
    /// Reads `$WATCHDOG_USEC` / `$WATCHDOG_PID` once.
    pub fn from_env() -> Watchdog {
        Watchdog {
            interval: sd_notify::watchdog_enabled().map(|timeout| timeout / 2),
            last: None,
        }
    }

    /// A watchdog that never pings (tests).
    pub fn disabled() -> Watchdog {
        Watchdog {
            interval: None,
            last: None,
        }
    }

    /// Whether systemd asked for pings.
    pub fn enabled(&self) -> bool {
        self.interval.is_some()
    }

    /// Called by the controller after a completed cycle: pings when half the timeout passed.
    pub fn cycle_completed(&mut self, now: Instant) {
        let Some(interval) = self.interval else {
            return;
        };
        if self
            .last
            .is_none_or(|last| now.duration_since(last) >= interval)
        {
            self.last = Some(now);
            notify(&[NotifyState::Watchdog]);
        }
    }
}
