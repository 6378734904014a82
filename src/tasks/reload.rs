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
        let loaded = Config::load(&self.path).and_then(|new| {
            // `http.listen` changes only at a restart, so the running address is the exposed
            // one: a file moving to loopback and dropping the token in one save must not leave
            // the running listener without a token.
            let listen = running.config.http.listen;
            if new.http.reset_token.is_none() && !listen.ip().is_loopback() {
                return Err(crate::config::ConfigError::Invalid {
                    problems: vec![crate::config::ConfigProblem::new(
                        "http.reset_token",
                        format!("required while the running http.listen ({listen}) is not loopback; a listen change needs a restart"),
                    )],
                });
            }
            Ok(new)
        });
        match loaded {
            Ok(mut new) => {
                let restart_required = running.config.restart_only_changes(&new);
                // Every reader of the published config (the sensors, the core's camera views
                // for the field-of-view rule, the dashboard's camera poses) sees the running
                // cameras' restart-only keys, not the file's pending ones.
                new.cameras = crate::tasks::sensors::config::keep_restart_only(
                    &running.config.cameras,
                    &new.cameras,
                );
                let sha256 = new.sha256.clone();
                let config_version = new.config_version;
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
                self.metrics.set_config_info(&sha256, config_version);
                self.metrics
                    .config_last_reload_success_timestamp_seconds
                    .set(unix_seconds_now());
                tracing::info!(
                    audit = %crate::telemetry::audit::RELOAD,
                    result = "applied",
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
                    audit = %crate::telemetry::audit::RELOAD,
                    result = "rejected",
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

#[cfg(test)]
mod tests {
    use super::*;

    const EXAMPLE: &str = include_str!("../../config/cellguard.toml");

    struct Fixture {
        dir: PathBuf,
        path: PathBuf,
        reloader: Reloader,
        state_rx: watch::Receiver<Arc<ConfigState>>,
        token_rx: watch::Receiver<Option<String>>,
        metrics: Arc<Metrics>,
    }

    impl Drop for Fixture {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }

    fn fixture(tag: &str) -> Fixture {
        let dir =
            std::env::temp_dir().join(format!("cellguard-reload-{tag}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let path = dir.join("cellguard.toml");
        std::fs::write(&path, EXAMPLE).expect("write");
        let config = Config::load(&path).expect("example is valid");
        let (state_tx, state_rx) = watch::channel(Arc::new(ConfigState::initial(config, &path)));
        let (token_tx, token_rx) = watch::channel(None);
        let metrics = Arc::new(Metrics::new());
        let reloader = Reloader::new(
            path.clone(),
            state_tx,
            token_tx,
            Arc::clone(&metrics),
            LogHandle::inert(),
        );
        Fixture {
            dir,
            path,
            reloader,
            state_rx,
            token_rx,
            metrics,
        }
    }

    /// Replaces the file the way editors do: write a temporary file, rename it over.
    fn save(path: &Path, text: &str) {
        let tmp = path.with_extension("toml.tmp");
        std::fs::write(&tmp, text).expect("write tmp");
        std::fs::rename(&tmp, path).expect("rename");
    }

    #[test]
    fn an_invalid_file_keeps_the_running_config_and_says_so() {
        let f = fixture("invalid");
        let before = Arc::clone(&f.state_rx.borrow());
        save(
            &f.path,
            &EXAMPLE.replace("stop_distance_m = 0.5", "stop_distance_m = -2"),
        );
        let outcome = f.reloader.reload_once("sighup", false);
        let ReloadOutcome::Rejected { problems } = outcome else {
            panic!("expected a rejection, got {outcome:?}");
        };
        assert!(
            problems
                .iter()
                .any(|p| p.starts_with("safety.zones.stop_distance_m")),
            "{problems:?}"
        );
        let after = Arc::clone(&f.state_rx.borrow());
        assert!(
            Arc::ptr_eq(&before.config, &after.config),
            "the running config was replaced"
        );
        assert_eq!(after.generation, before.generation);
        assert!(!after.last_reload_successful);
        assert_eq!(after.last_problems, problems);
        assert_eq!(f.metrics.config_last_reload_successful.get(), 0);
        let text = f.metrics.encode();
        assert!(
            text.contains("cellguard_config_reloads_total{result=\"failure\"} 1"),
            "{text}"
        );
    }

    #[test]
    fn a_valid_file_is_published_with_a_new_generation() {
        let f = fixture("valid");
        let text = EXAMPLE
            .replace("stop_distance_m = 0.5", "stop_distance_m = 0.8")
            .replace(
                "# reset_token = \"change-me-operator-token\"",
                "reset_token = \"operator-token-1\"",
            );
        save(&f.path, &text);
        let outcome = f.reloader.reload_once("sighup", false);
        assert_eq!(
            outcome,
            ReloadOutcome::Applied {
                restart_required: Vec::new()
            }
        );
        let state = Arc::clone(&f.state_rx.borrow());
        assert_eq!(state.generation, 1);
        assert!(state.last_reload_successful);
        assert_eq!(state.config.sha256, sha256_hex(text.as_bytes()));
        assert_eq!(f.token_rx.borrow().as_deref(), Some("operator-token-1"));
        assert_eq!(f.metrics.config_last_reload_successful.get(), 1);
    }

    #[test]
    fn restart_only_changes_are_applied_around_and_reported() {
        let f = fixture("restart");
        save(
            &f.path,
            &EXAMPLE.replace("127.0.0.1:9100", "127.0.0.1:9101"),
        );
        let outcome = f.reloader.reload_once("sighup", false);
        assert_eq!(
            outcome,
            ReloadOutcome::Applied {
                restart_required: vec!["http.listen".to_owned()]
            }
        );
        assert_eq!(
            f.state_rx.borrow().restart_required,
            vec!["http.listen".to_owned()]
        );
    }

    #[test]
    fn an_unchanged_file_is_not_a_reload_for_file_events() {
        let f = fixture("unchanged");
        assert_eq!(
            f.reloader.reload_once("file change", true),
            ReloadOutcome::Unchanged
        );
        std::fs::remove_file(&f.path).expect("remove");
        // Between an editor's delete and create: wait for the create.
        assert_eq!(
            f.reloader.reload_once("file change", true),
            ReloadOutcome::Unchanged
        );
        assert_eq!(f.state_rx.borrow().generation, 0);
    }

    #[tokio::test]
    async fn saving_by_rename_is_seen_through_the_directory_watch() {
        let mut f = fixture("watch");
        let triggers = ReloadTriggers::install(&f.path).expect("triggers");
        assert!(triggers.watcher.is_some(), "no directory watch");
        let token = CancellationToken::new();
        let reloader = Reloader::new(
            f.path.clone(),
            // Take over the fixture's reloader: swap in a fresh one bound to the same watch.
            std::mem::replace(&mut f.reloader, dummy_reloader()).state_tx,
            watch::channel(None).0,
            Arc::clone(&f.metrics),
            LogHandle::inert(),
        );
        let task = tokio::spawn(run(reloader, triggers, token.clone()));
        for (i, distance) in ["0.6", "0.7"].iter().enumerate() {
            save(
                &f.path,
                &EXAMPLE.replace(
                    "stop_distance_m = 0.5",
                    &format!("stop_distance_m = {distance}"),
                ),
            );
            let wanted = u64::try_from(i + 1).unwrap_or(u64::MAX);
            let seen = tokio::time::timeout(Duration::from_secs(10), async {
                loop {
                    if f.state_rx.borrow_and_update().generation >= wanted {
                        return;
                    }
                    if f.state_rx.changed().await.is_err() {
                        return;
                    }
                }
            })
            .await;
            assert!(seen.is_ok(), "save {} was not picked up", i + 1);
        }
        token.cancel();
        let _ = task.await;
    }

    fn dummy_reloader() -> Reloader {
        let config = Config::from_toml_str(EXAMPLE).expect("example");
        Reloader::new(
            PathBuf::from("/nonexistent"),
            watch::channel(Arc::new(ConfigState::initial(
                config,
                Path::new("/nonexistent"),
            )))
            .0,
            watch::channel(None).0,
            Arc::new(Metrics::new()),
            LogHandle::inert(),
        )
    }
}
