//! Config reload task: SIGHUP and file changes in the config's parent directory, validate, then hand over.
//!
//! One code path for both triggers ([`Reloader::reload_once`]): read, validate, and either
//! publish the new config on the `watch` (the controller turns it into
//! `Input::ConfigChanged`, and the core decides when loosened limits apply) or keep the running
//! config, log every problem and set `cellguard_config_last_reload_successful 0`. A reload
//! either fully applies or changes nothing. Keys that only take effect at start-up (listen
//! addresses, the robot host) are reported as "requires restart", never silently ignored.
//!
//! The file is watched through its parent directory because editors save by writing a temporary
//! file and renaming it over the original, which blinds a watch on the file's inode
//! (ecosystem-notes §4.2). Events are debounced and a content hash equal to the running one is
//! not a reload.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, SystemTime};

use tokio::signal::unix::{Signal, SignalKind, signal};
use tokio::sync::{mpsc, watch};
use tokio_util::sync::CancellationToken;

use crate::config::{Config, sha256_hex};
use crate::metrics::{Metrics, ReloadResult};
use crate::tasks::systemd;
use crate::telemetry::LogHandle;

/// Quiet time after a file event before the file is read (editors emit bursts).
pub const DEBOUNCE: Duration = Duration::from_millis(300);

/// The running config and what the last reload attempt said about it.
#[derive(Debug, Clone)]
pub struct ConfigState {
    /// The running, validated config.
    pub config: Arc<Config>,
    /// Where it was loaded from.
    pub path: PathBuf,
    /// Wall-clock time the running config was loaded, RFC 3339.
    pub loaded_at: String,
    /// Increments each time a new config is applied (not on a rejected reload).
    pub generation: u64,
    /// Whether the last attempt succeeded.
    pub last_reload_successful: bool,
    /// Problems of the last rejected attempt, `key.path: message`.
    pub last_problems: Vec<String>,
    /// Keys changed by an applied reload that only take effect after a restart.
    pub restart_required: Vec<String>,
}

impl ConfigState {
    /// The state after the initial load at start-up.
    pub fn initial(config: Config, path: &Path) -> ConfigState {
        ConfigState {
            config: Arc::new(config),
            path: path.to_owned(),
            loaded_at: wall_clock_now(),
            generation: 0,
            last_reload_successful: true,
            last_problems: Vec::new(),
            restart_required: Vec::new(),
        }
    }
}

/// The outcome of one reload attempt.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ReloadOutcome {
    /// A new config was published.
    Applied {
        /// Keys that need a restart to take effect.
        restart_required: Vec<String>,
    },
    /// The file is unchanged (file-watch triggers only).
    Unchanged,
    /// The file was rejected; the running config is kept.
    Rejected {
        /// Every problem.
        problems: Vec<String>,
    },
}

/// Errors that end the reload task.
#[derive(Debug, thiserror::Error)]
pub enum ReloadError {
    /// The SIGHUP handler could not be installed.
    #[error("cannot install the SIGHUP handler")]
    Signal(#[source] std::io::Error),
}

/// Loads, validates and publishes configs.
#[derive(Debug)]
pub struct Reloader {
    path: PathBuf,
    state_tx: watch::Sender<Arc<ConfigState>>,
    token_tx: watch::Sender<Option<String>>,
    metrics: Arc<Metrics>,
    log: LogHandle,
}

impl Reloader {
    /// A reloader for the file at `path` publishing on `state_tx` (already holding the
    /// start-up config) and `token_tx` (the HTTP reset token).
    pub fn new(
        path: PathBuf,
        state_tx: watch::Sender<Arc<ConfigState>>,
        token_tx: watch::Sender<Option<String>>,
        metrics: Arc<Metrics>,
        log: LogHandle,
    ) -> Reloader {
        Reloader {
            path,
            state_tx,
            token_tx,
            metrics,
            log,
        }
    }

    /// One reload attempt. With `only_if_changed`, a file whose content hash equals the
    /// running config's is left alone (file events fire on saves that change nothing), and so
    /// is a file that is momentarily absent (an editor between delete and create).
    pub fn reload_once(&self, trigger: &str, only_if_changed: bool) -> ReloadOutcome {
        let running = Arc::clone(&self.state_tx.borrow());
        if only_if_changed {
            match std::fs::read(&self.path) {
                Ok(bytes) => {
                    if sha256_hex(&bytes) == running.config.sha256 && running.last_reload_successful
                    {
                        return ReloadOutcome::Unchanged;
                    }
                }
                Err(err) if err.kind() == std::io::ErrorKind::NotFound => {
                    return ReloadOutcome::Unchanged;
                }
                Err(_) => {}
            }
        }
        systemd::reloading();
        match Config::load(&self.path) {
            Ok(new) => {
                let restart_required = running.config.restart_only_changes(&new);
                let sha256 = new.sha256.clone();
                let level = new.logging.level.clone();
                let token = new.http.reset_token.clone();
                let state = ConfigState {
                    config: Arc::new(new),
                    path: self.path.clone(),
                    loaded_at: wall_clock_now(),
                    generation: running.generation.wrapping_add(1),
                    last_reload_successful: true,
                    last_problems: Vec::new(),
                    restart_required: restart_required.clone(),
                };
                self.state_tx.send_replace(Arc::new(state));
                self.token_tx.send_replace(token);
                self.log.set_level(&level);
                self.metrics.config_reloaded(ReloadResult::Success);
                self.metrics.set_config_sha256(&sha256);
                self.metrics
                    .config_last_reload_success_timestamp_seconds
                    .set(unix_seconds_now());
                tracing::info!(
                    trigger,
                    path = %self.path.display(),
                    sha256 = %sha256,
                    "config reloaded"
                );
                for key in &restart_required {
                    tracing::warn!(
                        key = %key,
                        "config key changed but requires a restart to take effect; running value kept"
                    );
                }
                systemd::ready(&format!("running config {}", short(&sha256)));
                ReloadOutcome::Applied { restart_required }
            }
            Err(err) => {
                let problems = err.problem_lines();
                for problem in &problems {
                    tracing::error!(trigger, problem = %problem, "config reload rejected");
                }
                tracing::error!(
                    trigger,
                    path = %self.path.display(),
                    problems = problems.len(),
                    running_sha256 = %running.config.sha256,
                    "config reload rejected; keeping the running config"
                );
                let mut state = (*running).clone();
                state.last_reload_successful = false;
                state.last_problems = problems.clone();
                self.state_tx.send_replace(Arc::new(state));
                self.metrics.config_reloaded(ReloadResult::Failure);
                let first = problems.first().cloned().unwrap_or_default();
                systemd::ready("");
                systemd::status(&format!(
                    "reload failed: {first}; running config {}",
                    short(&running.config.sha256)
                ));
                ReloadOutcome::Rejected { problems }
            }
        }
    }

    /// The path this reloader reads.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

/// The reload task's listeners, created synchronously at start-up so that a SIGHUP that
/// arrives before the task first runs is not fatal (SIGHUP's default action ends the process).
#[derive(Debug)]
pub struct ReloadTriggers {
    hangup: Signal,
    watcher: Option<notify::RecommendedWatcher>,
    file_events: mpsc::Receiver<()>,
}

impl ReloadTriggers {
    /// Installs the SIGHUP handler and the parent-directory watch of `path` (a failing watch
    /// is logged and leaves SIGHUP as the only trigger).
    pub fn install(path: &Path) -> Result<ReloadTriggers, ReloadError> {
        let hangup = signal(SignalKind::hangup()).map_err(ReloadError::Signal)?;
        let (events_tx, file_events) = mpsc::channel(16);
        let watcher = match watch_parent(path, events_tx) {
            Ok(watcher) => Some(watcher),
            Err(err) => {
                tracing::warn!(error = %err, path = %path.display(),
                    "cannot watch the config directory; reload on SIGHUP only");
                None
            }
        };
        Ok(ReloadTriggers {
            hangup,
            watcher,
            file_events,
        })
    }
}

fn watch_parent(
    path: &Path,
    events_tx: mpsc::Sender<()>,
) -> notify::Result<notify::RecommendedWatcher> {
    use notify::Watcher;
    let file_name = path.file_name().map(|n| n.to_owned());
    let parent = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_owned(),
        _ => PathBuf::from("."),
    };
    let mut watcher = notify::recommended_watcher(move |event: notify::Result<notify::Event>| {
        let Ok(event) = event else {
            return;
        };
        if event.kind.is_access() {
            return;
        }
        // A rename event can carry both the old and the new name: check every path.
        let ours = event.paths.iter().any(|p| {
            p.file_name()
                .is_some_and(|n| Some(n) == file_name.as_deref())
        });
        if ours {
            // Full channel: a reload is already pending, which will read the newest file.
            let _ = events_tx.try_send(());
        }
    })?;
    watcher.watch(&parent, notify::RecursiveMode::NonRecursive)?;
    Ok(watcher)
}

/// Runs until `shutdown`: SIGHUP reloads unconditionally, file events after [`DEBOUNCE`] and
/// only when the content changed.
pub async fn run(
    reloader: Reloader,
    mut triggers: ReloadTriggers,
    shutdown: CancellationToken,
) -> Result<(), ReloadError> {
    let _watcher = triggers.watcher.take();
    let mut watching = true;
    loop {
        tokio::select! {
            () = shutdown.cancelled() => return Ok(()),
            hup = triggers.hangup.recv() => {
                if hup.is_none() {
                    return Ok(());
                }
                reloader.reload_once("sighup", false);
            }
            event = triggers.file_events.recv(), if watching => {
                if event.is_none() {
                    // The watcher is gone; SIGHUP still works.
                    watching = false;
                    continue;
                }
                // Debounce: wait until the directory has been quiet for DEBOUNCE.
                loop {
                    tokio::select! {
                        () = shutdown.cancelled() => return Ok(()),
                        more = tokio::time::timeout(DEBOUNCE, triggers.file_events.recv()) => {
                            if !matches!(more, Ok(Some(()))) {
                                break;
                            }
                        }
                    }
                }
                reloader.reload_once("file change", true);
            }
        }
    }
}

fn short(sha256: &str) -> &str {
    sha256.get(..12).unwrap_or(sha256)
}

/// Wall-clock now as RFC 3339 with milliseconds (a label only; never used for timing).
pub fn wall_clock_now() -> String {
    humantime::format_rfc3339_millis(SystemTime::now()).to_string()
}

fn unix_seconds_now() -> f64 {
    SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}
