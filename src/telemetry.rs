//! Tracing setup: human-readable on a terminal, journald-friendly under systemd.
//!
//! Under systemd (stderr is the journal stream named by `$JOURNAL_STREAM`) lines carry no
//! colour and no timestamp, because journald stamps them itself; the level prefix stays so
//! `journalctl -p` style filtering by eye works. `format = "json"` gives one JSON object a line
//! for log shippers. The filter is behind a reload handle so a config reload can change the
//! level without a restart; `RUST_LOG`, when set, wins over the config.

use std::os::unix::fs::MetadataExt;

use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::util::SubscriberInitExt;
use tracing_subscriber::{EnvFilter, Registry, reload};

use crate::config::{LogFormat, LoggingConfig};

/// Changes the log filter of the installed subscriber.
#[derive(Debug, Clone)]
pub struct LogHandle {
    handle: Option<reload::Handle<EnvFilter, Registry>>,
    env_override: bool,
}

impl LogHandle {
    /// A handle that changes nothing (tests, or when another subscriber was installed first).
    pub fn inert() -> LogHandle {
        LogHandle {
            handle: None,
            env_override: false,
        }
    }

    /// Applies `level` (EnvFilter directives) unless `RUST_LOG` overrides the config.
    pub fn set_level(&self, level: &str) {
        if self.env_override {
            return;
        }
        if let (Some(handle), Ok(filter)) = (&self.handle, EnvFilter::try_new(level)) {
            let _ = handle.reload(filter);
        }
    }
}

/// Whether stderr is connected to the systemd journal (systemd.exec(5), `$JOURNAL_STREAM`).
pub fn stderr_is_journal() -> bool {
    let Ok(stream) = std::env::var("JOURNAL_STREAM") else {
        return false;
    };
    let Some((dev, ino)) = stream.split_once(':') else {
        return false;
    };
    let Ok(meta) = std::fs::metadata("/proc/self/fd/2") else {
        return false;
    };
    dev.parse::<u64>().is_ok_and(|d| d == meta.dev())
        && ino.parse::<u64>().is_ok_and(|i| i == meta.ino())
}

/// Installs the global subscriber for the daemon. Returns an inert handle when a subscriber
/// is already installed (a second daemon in one test process).
pub fn init(config: &LoggingConfig) -> LogHandle {
    let env = std::env::var("RUST_LOG")
        .ok()
        .filter(|v| !v.trim().is_empty());
    let env_override = env.is_some();
    let directives = env.unwrap_or_else(|| config.level.clone());
    let filter = EnvFilter::try_new(&directives).unwrap_or_else(|_| EnvFilter::new("info"));
    let (filter, handle) = reload::Layer::new(filter);
    let journal = stderr_is_journal();
    let registry = tracing_subscriber::registry().with(filter);
    let result = match config.format {
        LogFormat::Json => registry
            .with(
                tracing_subscriber::fmt::layer()
                    .json()
                    .with_writer(std::io::stderr),
            )
            .try_init(),
        LogFormat::Auto if journal => registry
            .with(
                tracing_subscriber::fmt::layer()
                    .with_ansi(false)
                    .without_time()
                    .with_writer(std::io::stderr),
            )
            .try_init(),
        LogFormat::Auto | LogFormat::Text => registry
            .with(
                tracing_subscriber::fmt::layer()
                    .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
                    .with_writer(std::io::stderr),
            )
            .try_init(),
    };
    match result {
        Ok(()) => LogHandle {
            handle: Some(handle),
            env_override,
        },
        Err(_) => LogHandle::inert(),
    }
}
