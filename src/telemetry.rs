//! Tracing setup: human-readable on a terminal, native journald under systemd.
//!
//! Under systemd (stderr is the journal stream named by `$JOURNAL_STREAM`, systemd.exec(5)) and
//! `format = "auto"`, events go to journald over its native protocol (`tracing-journald`):
//! every field becomes a journal field of its own (`STATE=`, `CAUSE=`, `SEPARATION_M=`,
//! `CAMERA=`, `PEER=`, `AUDIT=`), so `journalctl -u cellguard AUDIT=reset` finds what a flat
//! text line could only grep for. Nothing is written to stderr then, or every line would be in
//! the journal twice. When the journal socket cannot be opened, the text layer takes over.
//! `format = "text"` and `format = "json"` keep their stderr output under systemd too (files,
//! log shippers). The filter is behind a reload handle so a config reload can change the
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

/// The journal identifier (`SYSLOG_IDENTIFIER=`), the same as the unit's default.
pub const SYSLOG_IDENTIFIER: &str = "cellguard";

/// The audit events, as the `audit` field (journald `AUDIT=`) of the log line that records them.
/// `docs/operations.md` "Logs" shows the `journalctl` queries.
pub mod audit {
    /// A safety state change (fields `from`, `to`, `state`, `cause`, `separation_m`).
    pub const STATE_CHANGE: &str = "state_change";
    /// An operator reset attempt, whatever its outcome (fields `peer`, `result`).
    pub const RESET: &str = "reset";
    /// A config reload, applied or rejected (fields `result`, `sha256`, `problem`).
    pub const RELOAD: &str = "reload";
    /// The daemon itself commanding a stop outside the core's decisions (shutdown, lost inputs,
    /// a failed task).
    pub const STOP: &str = "stop";
}

/// The journald layer, fields unprefixed (`CAUSE=`, not `F_CAUSE=`): our field names are
/// lowercase words that never collide with journald's own upper-case or `_`-prefixed ones.
fn journald_layer() -> std::io::Result<tracing_journald::Layer> {
    Ok(tracing_journald::layer()?
        .with_field_prefix(None)
        .with_syslog_identifier(SYSLOG_IDENTIFIER.to_owned()))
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
    let native = match (journal, config.format) {
        (true, LogFormat::Auto) => journald_layer().map_err(|err| {
            // Reported once the fallback subscriber is installed (below).
            format!("journald socket unavailable ({err}); logging text to stderr")
        }),
        _ => Err(String::new()),
    };
    let registry = tracing_subscriber::registry().with(filter);
    let mut fallback_note = None;
    let result = match (config.format, native) {
        (_, Ok(layer)) => registry.with(layer).try_init(),
        (format, Err(note)) => {
            fallback_note = (!note.is_empty()).then_some(note);
            init_stderr(registry, format, journal)
        }
    };
    if let Some(note) = fallback_note {
        tracing::warn!("{note}");
    }
    match result {
        Ok(()) => LogHandle {
            handle: Some(handle),
            env_override,
        },
        Err(_) => LogHandle::inert(),
    }
}

type Filtered = tracing_subscriber::layer::Layered<reload::Layer<EnvFilter, Registry>, Registry>;

/// Text or JSON on stderr; under systemd (journal on stderr) without colour or timestamps.
fn init_stderr(
    registry: Filtered,
    format: LogFormat,
    journal: bool,
) -> Result<(), tracing_subscriber::util::TryInitError> {
    match format {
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
    }
}
