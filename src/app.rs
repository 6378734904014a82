//! Wiring of the daemon: channels, tasks, supervision and shutdown order (the only file that
//! knows every task), and the `run` command. The demo's wiring is in `demo.rs`.
//!
//! Shape (house style §4.4):
//! - sensors and the robot link feed one bounded `mpsc<Stamped>` into the controller; the
//!   controller feeds `mpsc<Command>` to the robot link and publishes `watch<Status>`; the
//!   reload task publishes `watch<ConfigState>`; HTTP reads the watches only.
//! - One root `CancellationToken` and one `TaskTracker`. The triggers of a shutdown are SIGTERM,
//!   SIGINT, [`Daemon::request_shutdown`] and *any task ending on its own*, which is fatal: the
//!   daemon stops the robot, exits 1, and systemd restarts it.
//! - On shutdown the controller makes the core emit its final stop and drops its command sender;
//!   the robot task is not cancelled, it ends when that channel closes, so the stop is written
//!   before the link closes. Everything must be done within [`SHUTDOWN_GRACE`].

use std::io::Write as _;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context as _;
use tokio::signal::unix::{SignalKind, signal};
use tokio::sync::{mpsc, watch};
use tokio::task::JoinHandle;
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;
use tracing::Instrument as _;

use crate::cli::{Outcome, RunArgs};
use crate::config::Config;
use crate::core::config::ResetPolicy;
use crate::core::{Controller, PersistedLatch};
use crate::metrics::{Metrics, RealtimeLabels, ReloadResult};
use crate::tasks::controller::{
    Clock, Command, ControllerTask, FlightRecorder, Liveness, Request, Stamped,
};
use crate::tasks::http::{self, HttpState};
use crate::tasks::latch_store::{self, LatchStore, Restored};
use crate::tasks::reaction::ReactionCheck;
use crate::tasks::realtime::{self, Applied, LinkEnd, LinkThread};
use crate::tasks::reload::{self, ConfigState, ReloadTriggers, Reloader};
use crate::tasks::robot::{RobotLinkStats, RobotTask};
use crate::tasks::sensors::{self, Sensors, SensorsOptions, SensorsReconfigure};
use crate::tasks::status::{Status, StatusBuilder};
use crate::tasks::systemd::{self, Watchdog};
use crate::telemetry::{self, LogHandle};

/// How long the shutdown may take once requested (final stop written, recordings flushed);
/// `TimeoutStopSec` in the unit is larger.
pub const SHUTDOWN_GRACE: Duration = Duration::from_secs(5);

/// Capacity of the controller's input channel. Sensors deliver latest-wins, so this only
/// absorbs bursts; a full channel makes producers wait, it never drops an input.
const INPUT_CAPACITY: usize = 256;
/// Capacity of the robot command channel.
const COMMAND_CAPACITY: usize = 256;

/// Everything needed to start the daemon in-process.
#[derive(Debug)]
pub struct DaemonOptions {
    /// The validated config.
    pub config: Config,
    /// Where it came from; `None` (the demo's embedded config) disables reloading.
    pub config_path: Option<PathBuf>,
    /// Overrides `http.listen` (the demo's `--http`, tests' port 0).
    pub http_listen: Option<SocketAddr>,
    /// The log filter handle, for reloads.
    pub log: LogHandle,
    /// Feed the systemd watchdog (only `cellguard run` under systemd).
    pub systemd_watchdog: bool,
}

/// A running daemon.
#[derive(Debug)]
pub struct Daemon {
    /// Bound HTTP address.
    pub http_addr: SocketAddr,
    /// Bound skeleton address.
    pub skeleton_addr: SocketAddr,
    /// Bound depth address.
    pub depth_addr: SocketAddr,
    /// The metrics registry.
    pub metrics: Arc<Metrics>,
    /// The latest status snapshot.
    pub status: watch::Receiver<Arc<Status>>,
    requests: mpsc::Sender<Request>,
    shutdown: CancellationToken,
    supervisor: JoinHandle<anyhow::Result<()>>,
    liveness: Liveness,
    robot_stats: Arc<RobotLinkStats>,
}

impl Daemon {
    /// [`Daemon::bind`], then [`Bound::spawn`]: binds every listener, starts every task, waits
    /// for the core's first snapshot and sends `READY=1`.
    pub async fn start(options: DaemonOptions) -> anyhow::Result<Daemon> {
        Ok(Daemon::bind(options).await?.spawn().await)
    }

    /// Everything that can fail, before anything runs (linkerd2-proxy's bind-then-spawn): the
    /// listeners, the reload triggers, the latch state (restored, and the directory proven
    /// writable), the channels and the tasks' values. An error here ends the start with
    /// nothing spawned.
    pub async fn bind(options: DaemonOptions) -> anyhow::Result<Bound> {
        let DaemonOptions {
            config,
            config_path,
            http_listen,
            log,
            systemd_watchdog,
        } = options;
        let clock = Clock::start();
        let metrics = Arc::new(Metrics::for_cell(&config.cell));
        for camera in &config.cameras {
            metrics.declare_camera(&camera.id);
        }
        metrics.config_reloaded(ReloadResult::Success);
        metrics.set_config_info(&config.sha256, config.config_version);

        let config_state = ConfigState::initial(
            config,
            config_path
                .as_deref()
                .unwrap_or(std::path::Path::new("(embedded)")),
        );
        let config = Arc::clone(&config_state.config);
        let (config_tx, config_rx) = watch::channel(Arc::new(config_state));
        let (token_tx, token_rx) = watch::channel(config.http.reset_token.clone());
        let (inputs_tx, inputs_rx) = mpsc::channel::<Stamped>(INPUT_CAPACITY);
        let (commands_tx, commands_rx) = mpsc::channel::<Command>(COMMAND_CAPACITY);
        let (requests_tx, requests_rx) = mpsc::channel::<Request>(16);

        // Listeners first: a bind error ends the start with exit 1 before anything runs.
        let http_addr = http_listen.unwrap_or(config.http.listen);
        // The same rule as `http.reset_token`'s validation, for an overridden address.
        if !http_addr.ip().is_loopback() && config.http.reset_token.is_none() {
            anyhow::bail!(
                "http listen address {http_addr} is not loopback and http.reset_token is not set"
            );
        }
        let http_listener = tokio::net::TcpListener::bind(http_addr)
            .await
            .with_context(|| format!("cannot listen on {http_addr} (http.listen)"))?;
        let http_addr = http_listener
            .local_addr()
            .context("http listener address")?;
        let sensors = Sensors::bind(SensorsOptions {
            sensors: config.sensors.clone(),
            cameras: config.cameras.clone(),
            origin: clock.origin(),
            observer: Some(Arc::clone(&metrics) as Arc<dyn sensors::SensorObserver>),
            depth: None,
        })
        .await
        .context("binding the sensor listeners")?;
        // Here, before the controller's and the robot task's values exist: they would otherwise
        // be held across this await and grow every caller's future.
        let link_thread = start_realtime(&config, &metrics).await?;
        let skeleton_addr = sensors.skeleton_addr();
        let depth_addr = sensors.depth_addr();
        let sensor_stats = sensors.stats();
        let sensors_reconfigure = sensors.reconfigure();
        let triggers = match &config_path {
            Some(path) => {
                Some(ReloadTriggers::install(path).context("installing reload triggers")?)
            }
            None => None,
        };

        let status = StatusBuilder::new(Some(Arc::clone(&sensor_stats)));
        let initial = status.initial(&config_rx.borrow());
        let (status_tx, status_rx) = watch::channel(Arc::new(initial));

        // Latch state: restore what the last run latched (F5), before the core sees any input.
        let store = LatchStore::new(&config.state.dir);
        let mut core = Controller::new(config.core.clone(), clock.now());
        match store.restore::<PersistedLatch>() {
            Restored::FirstStart => tracing::info!(
                dir = %config.state.dir.display(),
                "no latch state yet (first start with this state directory)"
            ),
            Restored::Latches(latches) if latches.is_empty() => {}
            Restored::Latches(latches) => {
                let text: Vec<String> = latches
                    .iter()
                    .map(|l| format!("{}: {}", l.kind.as_str(), l.cause))
                    .collect();
                tracing::warn!(
                    latches = %text.join("; "),
                    "restored latched stops from the state file: the robot stays stopped until an operator reset"
                );
                core.restore_latches(latches, false);
            }
            Restored::Lost { reason } => {
                tracing::error!(
                    reason = %reason,
                    "latch state lost: starting latched (fault latch_state_lost); an operator reset is needed"
                );
                core.restore_latches(Vec::new(), true);
            }
        }
        // The state directory must be writable now: a latch that cannot be kept across a
        // restart is not a latch (exit 1 rather than run without it).
        store
            .write(&core.manual_latches(), &reload::wall_clock_now())
            .context("the latch state directory ([state] dir) is not writable")?;
        if config.core.safety.restart.daemon_start == ResetPolicy::Auto {
            tracing::warn!(
                "[safety.restart] daemon_start = \"auto\": the robot will start moving without an operator start as soon as every input is fresh"
            );
        }
        let restored = core.manual_latches();
        let (latches_tx, latches_rx) = watch::channel(restored.clone());
        let liveness = Liveness::new();
        let robot_stats = Arc::new(RobotLinkStats::default());
        let controller = ControllerTask {
            core,
            clock,
            inputs_rx,
            requests_rx,
            config_rx: config_rx.clone(),
            commands_tx,
            status_tx,
            metrics: Arc::clone(&metrics),
            status,
            recorder: config.recording.enabled.then(|| {
                let mut recorder = FlightRecorder::new(config.recording.clone(), &config.source);
                // A recording made before the first reset must hold the restored latches too.
                recorder.recorder.push_latches(clock.now(), &restored);
                recorder
            }),
            liveness: liveness.clone(),
            reaction: ReactionCheck::default(),
            latches_tx: Some(latches_tx),
            reset: None,
            reset_button: config.robot.reset_input.map(|r| r.name()),
            watchdog: if systemd_watchdog {
                Watchdog::from_env()
            } else {
                Watchdog::disabled()
            },
        };
        let robot = RobotTask {
            config: config.robot.clone(),
            clock,
            commands_rx,
            inputs_tx: inputs_tx.clone(),
            metrics: Arc::clone(&metrics),
            stats: Arc::clone(&robot_stats),
            liveness: Some(liveness.clone()),
        };
        Ok(Bound {
            config,
            config_path,
            log,
            clock,
            metrics,
            config_tx,
            config_rx,
            token_tx,
            token_rx,
            inputs_tx,
            requests_tx,
            status_rx,
            http_listener,
            http_addr,
            sensors,
            skeleton_addr,
            depth_addr,
            sensors_reconfigure,
            triggers,
            store,
            latches_rx,
            controller,
            robot,
            link_thread,
            liveness,
            robot_stats,
        })
    }
}

/// A daemon with every listener bound and every task built, nothing running yet
/// ([`Daemon::bind`]); [`Bound::spawn`] starts it.
pub struct Bound {
    config: Arc<Config>,
    config_path: Option<PathBuf>,
    log: LogHandle,
    clock: Clock,
    metrics: Arc<Metrics>,
    config_tx: watch::Sender<Arc<ConfigState>>,
    config_rx: watch::Receiver<Arc<ConfigState>>,
    token_tx: watch::Sender<Option<String>>,
    token_rx: watch::Receiver<Option<String>>,
    inputs_tx: mpsc::Sender<Stamped>,
    requests_tx: mpsc::Sender<Request>,
    status_rx: watch::Receiver<Arc<Status>>,
    http_listener: tokio::net::TcpListener,
    http_addr: SocketAddr,
    sensors: Sensors,
    skeleton_addr: SocketAddr,
    depth_addr: SocketAddr,
    sensors_reconfigure: SensorsReconfigure,
    triggers: Option<ReloadTriggers>,
    store: LatchStore,
    latches_rx: watch::Receiver<Vec<PersistedLatch>>,
    controller: ControllerTask,
    robot: RobotTask,
    link_thread: LinkThread,
    liveness: Liveness,
    robot_stats: Arc<RobotLinkStats>,
}

impl std::fmt::Debug for Bound {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Bound")
            .field("http_addr", &self.http_addr)
            .field("skeleton_addr", &self.skeleton_addr)
            .field("depth_addr", &self.depth_addr)
            .finish_non_exhaustive()
    }
}

impl Bound {
    /// Spawns every task on one `TaskTracker` under the supervisor, waits for the core's first
    /// snapshot (at most 5 s) and sends `READY=1`. Nothing here can fail: what could, did in
    /// [`Daemon::bind`].
    pub async fn spawn(self) -> Daemon {
        let Bound {
            config,
            config_path,
            log,
            clock,
            metrics,
            config_tx,
            config_rx,
            token_tx,
            token_rx,
            inputs_tx,
            requests_tx,
            status_rx,
            http_listener,
            http_addr,
            sensors,
            skeleton_addr,
            depth_addr,
            sensors_reconfigure,
            triggers,
            store,
            latches_rx,
            controller,
            robot,
            link_thread,
            liveness,
            robot_stats,
        } = self;
        let root = CancellationToken::new();
        let shutdown = CancellationToken::new();
        let tracker = TaskTracker::new();
        let (exit_tx, exit_rx) = mpsc::unbounded_channel::<TaskExit>();

        // The latch state writer ends after the controller (it writes the last list first);
        // it is tracked, so shutdown waits for it.
        tracker.spawn(latch_store::run_writer(
            store,
            latches_rx,
            Arc::clone(&metrics),
        ));
        spawn(&tracker, &exit_tx, "controller", {
            let token = root.child_token();
            async move { controller.run(token).await.map_err(anyhow::Error::from) }
                .instrument(tracing::info_span!("controller"))
        });

        // Robot link: not cancelled; it ends when the controller drops the command sender. It
        // runs on its own thread ([realtime] may raise that thread's scheduling) and is
        // reported to the supervisor like every other task, a panic included.
        let link = link_thread.run(Box::pin(
            async move { robot.run().await.map_err(anyhow::Error::from) }
                .instrument(tracing::info_span!("robot", host = %config.robot.host)),
        ));
        report(&tracker, &exit_tx, "robot", async move {
            match link.await {
                Ok(result) => result,
                Err(LinkEnd::Join(err)) => joined(Err(err)),
                Err(LinkEnd::Gone) => Err(anyhow::anyhow!("its thread ended without a result")),
            }
        });

        // Sensors.
        spawn(&tracker, &exit_tx, "sensors", {
            let token = root.child_token();
            let inputs_tx = inputs_tx.clone();
            async move {
                sensors
                    .run(
                        inputs_tx,
                        |received, input| Stamped { received, input },
                        token,
                    )
                    .await
                    .map_err(anyhow::Error::from)
            }
            .instrument(tracing::info_span!("sensors", skeleton = %skeleton_addr))
        });
        drop(inputs_tx);

        // Config fan-out to the tasks that take live changes outside the core.
        spawn(
            &tracker,
            &exit_tx,
            "config-fanout",
            fan_out_cameras(config_rx.clone(), sensors_reconfigure, root.child_token()),
        );

        // Reload.
        match (triggers, config_path) {
            (Some(triggers), Some(path)) => {
                let reloader = Reloader::new(path, config_tx, token_tx, Arc::clone(&metrics), log);
                let token = root.child_token();
                spawn(&tracker, &exit_tx, "reload", async move {
                    reload::run(reloader, triggers, token)
                        .await
                        .map_err(anyhow::Error::from)
                });
            }
            _ => {
                spawn(
                    &tracker,
                    &exit_tx,
                    "reload",
                    reload_disabled(config_tx, token_tx, root.child_token()),
                );
            }
        }

        // HTTP.
        let http_state = HttpState {
            status: status_rx.clone(),
            metrics: Arc::clone(&metrics),
            requests: requests_tx.clone(),
            reset_token: token_rx,
            clock,
            shutdown: root.child_token(),
        };
        spawn(&tracker, &exit_tx, "http", {
            let token = root.child_token();
            async move {
                http::run(http_listener, http_state, token)
                    .await
                    .context("http server")
            }
            .instrument(tracing::info_span!("http", addr = %http_addr))
        });
        tracker.close();

        // READY only once the core has produced its first snapshot (it is in `startup`, robot
        // stopped): listeners are bound and every task is running.
        let mut first = status_rx.clone();
        let _ = tokio::time::timeout(Duration::from_secs(5), first.changed()).await;
        tracing::info!(
            http = %http_addr,
            skeleton = %skeleton_addr,
            depth = %depth_addr,
            sha256 = %config.sha256,
            "cellguard ready"
        );
        systemd::ready(&format!("running config {}", &config.sha256[..12]));

        let supervisor = tokio::spawn(supervise(shutdown.clone(), root, tracker, exit_rx));
        Daemon {
            http_addr,
            skeleton_addr,
            depth_addr,
            metrics,
            status: status_rx,
            requests: requests_tx,
            shutdown,
            supervisor,
            liveness,
            robot_stats,
        }
    }
}

impl Daemon {
    /// Test hook: wedges the controller task (it stops cycling; every other task runs on), to
    /// show that the robot's watchdog then stops the arm.
    #[doc(hidden)]
    pub fn wedge_controller_for_tests(&self) {
        self.liveness.wedge_for_tests();
    }

    /// The robot link's counters (packets, refusals, escalations, withheld heartbeats).
    pub fn robot_stats(&self) -> Arc<RobotLinkStats> {
        Arc::clone(&self.robot_stats)
    }

    /// Asks for an orderly shutdown (robot stopped first).
    pub fn request_shutdown(&self) {
        self.shutdown.cancel();
    }

    /// Asks the controller to write a flight recording now (the spec's "on demand"; `cellguard
    /// run` does this on SIGUSR1). Dropped when the request queue is full: a recording is
    /// never worth delaying a safety request for.
    pub fn request_recording(&self) {
        let _ = self.requests.try_send(Request::WriteRecording);
    }

    /// The token that [`Daemon::request_shutdown`] cancels.
    pub fn shutdown_token(&self) -> CancellationToken {
        self.shutdown.clone()
    }

    /// Waits until the daemon has shut down: `Ok` after a requested shutdown, `Err` when a task
    /// ended on its own (the robot was still told to stop).
    pub async fn wait(self) -> anyhow::Result<()> {
        match self.supervisor.await {
            Ok(result) => result,
            Err(err) => Err(anyhow::anyhow!("supervisor ended abnormally: {err}")),
        }
    }

    /// Like [`Daemon::wait`] but without consuming the daemon (for `select!`).
    pub async fn finished(&mut self) -> anyhow::Result<()> {
        match (&mut self.supervisor).await {
            Ok(result) => result,
            Err(err) => Err(anyhow::anyhow!("supervisor ended abnormally: {err}")),
        }
    }
}

#[derive(Debug)]
struct TaskExit {
    name: &'static str,
    result: anyhow::Result<()>,
}

fn spawn<F>(
    tracker: &TaskTracker,
    exit_tx: &mpsc::UnboundedSender<TaskExit>,
    name: &'static str,
    future: F,
) where
    F: std::future::Future<Output = anyhow::Result<()>> + Send + 'static,
{
    // The task runs in a task of its own so that its panic ends up in a `JoinError` here
    // instead of unwinding past the exit report: with `panic = "unwind"` (debug builds, the
    // tests, `cargo run`) a panicked task is then still a task exit, and the supervisor stops
    // the robot and ends the daemon exactly as in release builds (`panic = "abort"`).
    let task = tokio::spawn(future);
    report(tracker, exit_tx, name, async move { joined(task.await) });
}

/// Tracks `ended` (a task's end, already turned into its result) and sends the supervisor its
/// exit report.
fn report<F>(
    tracker: &TaskTracker,
    exit_tx: &mpsc::UnboundedSender<TaskExit>,
    name: &'static str,
    ended: F,
) where
    F: std::future::Future<Output = anyhow::Result<()>> + Send + 'static,
{
    let exit_tx = exit_tx.clone();
    tracker.spawn(async move {
        let result = ended.await;
        let _ = exit_tx.send(TaskExit { name, result });
    });
}

/// A task's result from its join: a panic or a cancellation becomes an error with its message.
fn joined(result: Result<anyhow::Result<()>, tokio::task::JoinError>) -> anyhow::Result<()> {
    match result {
        Ok(result) => result,
        Err(err) if err.is_panic() => Err(anyhow::anyhow!(
            "panicked: {}",
            panic_message(err.into_panic().as_ref())
        )),
        Err(err) => Err(anyhow::anyhow!("was cancelled: {err}")),
    }
}

/// Applies `[realtime]`: locks memory when asked, starts the robot link's thread (with
/// `SCHED_FIFO` when asked) and reports each option asked for on `cellguard_realtime{option}`
/// and in the log. A refused option is a warning, or with `required = true` an error that
/// ends the start before any task runs.
async fn start_realtime(config: &Config, metrics: &Metrics) -> anyhow::Result<LinkThread> {
    let options = config.realtime;
    let memory_lock = if options.lock_memory {
        realtime::lock_memory()
    } else {
        Applied::NotRequested
    };
    let (link_thread, link_fifo) = LinkThread::start(options.link_fifo_priority).await?;
    for (option, applied) in [("link_fifo", &link_fifo), ("memory_lock", &memory_lock)] {
        if let Some(value) = applied.gauge() {
            metrics
                .realtime
                .get_or_create(&RealtimeLabels {
                    option: option.to_owned(),
                })
                .set(value);
        }
        match applied {
            Applied::NotRequested => {}
            Applied::Applied => tracing::info!(
                option,
                link_fifo_priority = options.link_fifo_priority,
                "real-time option in effect"
            ),
            Applied::Refused(reason) if options.required => anyhow::bail!(
                "[realtime] {option} was refused by the host and required = true: {reason}"
            ),
            Applied::Refused(reason) => tracing::warn!(
                option,
                reason = %reason,
                "real-time option asked for in [realtime] was refused by the host; running without it (cellguard_realtime{{option}} = 0)"
            ),
        }
    }
    Ok(link_thread)
}

/// The text of a panic payload (`panic!` with a literal or a format string), else a placeholder.
fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    if let Some(text) = payload.downcast_ref::<&str>() {
        (*text).to_owned()
    } else if let Some(text) = payload.downcast_ref::<String>() {
        text.clone()
    } else {
        "(no message)".to_owned()
    }
}

async fn supervise(
    shutdown: CancellationToken,
    root: CancellationToken,
    tracker: TaskTracker,
    mut exit_rx: mpsc::UnboundedReceiver<TaskExit>,
) -> anyhow::Result<()> {
    let failure = tokio::select! {
        () = shutdown.cancelled() => {
            tracing::info!("shutdown requested");
            None
        }
        exit = exit_rx.recv() => {
            match exit {
                Some(TaskExit { name, result }) => {
                    let reason = match &result {
                        Ok(()) => "ended".to_owned(),
                        Err(err) => format!("failed: {err:#}"),
                    };
                    tracing::error!(audit = %crate::telemetry::audit::STOP, cause = "task_ended", task = name, reason = %reason, "a task ended unexpectedly; stopping the robot and exiting");
                    Some(anyhow::anyhow!("task {name} {reason}"))
                }
                None => Some(anyhow::anyhow!("every task ended")),
            }
        }
    };
    systemd::stopping();
    root.cancel();
    let waited = tokio::time::timeout(SHUTDOWN_GRACE, async {
        tracker.wait().await;
    })
    .await;
    // Report later task failures during shutdown too (the robot task's last write, say).
    while let Ok(TaskExit { name, result }) = exit_rx.try_recv() {
        if let Err(err) = result {
            tracing::warn!(task = name, error = %format!("{err:#}"), "task failed during shutdown");
        }
    }
    if waited.is_err() {
        tracing::error!(
            grace_s = SHUTDOWN_GRACE.as_secs_f64(),
            "shutdown grace period exceeded; exiting with tasks still running"
        );
    } else {
        tracing::info!("shutdown complete");
    }
    match failure {
        Some(err) => Err(err),
        None if waited.is_err() => Err(anyhow::anyhow!("shutdown grace period exceeded")),
        None => Ok(()),
    }
}

/// The config fan-out task: hands each newly applied camera table to the sensors (keeping the
/// restart-only keys they started with); the core gets its config from the controller task.
async fn fan_out_cameras(
    mut rx: watch::Receiver<Arc<ConfigState>>,
    sensors: SensorsReconfigure,
    token: CancellationToken,
) -> anyhow::Result<()> {
    let mut generation = rx.borrow_and_update().generation;
    // The camera table the sensors task started with: its restart-only keys stay.
    let started_with = rx.borrow().config.cameras.clone();
    loop {
        tokio::select! {
            () = token.cancelled() => return Ok(()),
            changed = rx.changed() => {
                if changed.is_err() {
                    // The reload task is gone (demo: never started); nothing to fan out.
                    token.cancelled().await;
                    return Ok(());
                }
                let state = Arc::clone(&rx.borrow_and_update());
                if state.generation != generation {
                    generation = state.generation;
                    sensors.set_cameras(crate::tasks::sensors::config::keep_restart_only(
                        &started_with,
                        &state.config.cameras,
                    ));
                }
            }
        }
    }
}

/// The reload task when reloading is off (the demo's embedded config): it only keeps the
/// senders alive so the config and token watches stay open for the daemon's lifetime.
async fn reload_disabled(
    config_tx: watch::Sender<Arc<ConfigState>>,
    token_tx: watch::Sender<Option<String>>,
    token: CancellationToken,
) -> anyhow::Result<()> {
    token.cancelled().await;
    drop((config_tx, token_tx));
    Ok(())
}

/// Builds the daemon's tokio runtime: two workers (the machine has few cores and the control
/// path is light; more threads only add contention).
pub(crate) fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .thread_name("cellguard")
        .enable_all()
        .build()
        .context("building the tokio runtime")
}

/// `cellguard run`.
pub fn run_daemon(args: &RunArgs) -> anyhow::Result<Outcome> {
    let config = match Config::load(&args.config) {
        Ok(config) => config,
        Err(err) => {
            let mut stderr = std::io::stderr().lock();
            for line in err.problem_lines() {
                let _ = writeln!(stderr, "{line}");
            }
            return Ok(Outcome::Usage(format!(
                "{}: invalid config ({})",
                args.config.display(),
                err
            )));
        }
    };
    let log = telemetry::init(&config.logging);
    let runtime = runtime()?;
    runtime.block_on(async {
        let mut sigterm = signal(SignalKind::terminate()).context("installing SIGTERM handler")?;
        let mut sigint = signal(SignalKind::interrupt()).context("installing SIGINT handler")?;
        let mut daemon = Daemon::start(DaemonOptions {
            config,
            config_path: Some(args.config.clone()),
            http_listen: None,
            log,
            systemd_watchdog: true,
        })
        .await?;
        let mut sigusr1 =
            signal(SignalKind::user_defined1()).context("installing SIGUSR1 handler")?;
        loop {
            tokio::select! {
                _ = sigterm.recv() => tracing::info!("SIGTERM"),
                _ = sigint.recv() => tracing::info!("SIGINT"),
                _ = sigusr1.recv() => {
                    tracing::info!("SIGUSR1: writing a flight recording");
                    daemon.request_recording();
                    continue;
                }
                result = daemon.finished() => return result.map(|()| Outcome::Ok),
            }
            break;
        }
        daemon.request_shutdown();
        daemon.finished().await.map(|()| Outcome::Ok)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Debug builds and the tests unwind on panic (only release aborts): a panicking task
    /// must still reach the supervisor as a task exit, so the daemon stops and exits 1.
    #[tokio::test]
    async fn a_task_that_panics_is_a_task_exit_in_every_build() {
        let tracker = TaskTracker::new();
        let (exit_tx, exit_rx) = mpsc::unbounded_channel::<TaskExit>();
        let root = CancellationToken::new();
        let steady = root.child_token();
        spawn(&tracker, &exit_tx, "steady", async move {
            steady.cancelled().await;
            Ok(())
        });
        spawn(&tracker, &exit_tx, "faulty", async {
            tokio::task::yield_now().await;
            panic!("injected fault");
        });
        tracker.close();
        // Bounded only so that a regression fails instead of hanging the test run.
        let result = tokio::time::timeout(
            Duration::from_secs(60),
            supervise(CancellationToken::new(), root.clone(), tracker, exit_rx),
        )
        .await
        .expect("the supervisor never heard of the panicked task");
        let err = result.expect_err("a panicked task must end the daemon with an error");
        assert_eq!(
            format!("{err:#}"),
            "task faulty failed: panicked: injected fault"
        );
        assert!(root.is_cancelled(), "the other tasks were not cancelled");
    }

    #[tokio::test]
    async fn a_requested_shutdown_is_not_a_failure() {
        let tracker = TaskTracker::new();
        let (exit_tx, exit_rx) = mpsc::unbounded_channel::<TaskExit>();
        let root = CancellationToken::new();
        let steady = root.child_token();
        spawn(&tracker, &exit_tx, "steady", async move {
            steady.cancelled().await;
            Ok(())
        });
        tracker.close();
        let shutdown = CancellationToken::new();
        shutdown.cancel();
        let result = supervise(shutdown, root, tracker, exit_rx).await;
        assert!(result.is_ok(), "{result:?}");
    }
}
