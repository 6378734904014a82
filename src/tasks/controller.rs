//! Controller task: owns the pure core; select on inputs, the core's timer and cancellation; publishes snapshots.
//!
//! The loop is "wait for an input, a request, a config change, the core's deadline or
//! cancellation → call the core → drain `poll_output` → dispatch" and holds no policy: what
//! to command, when a timeout fires and when a new config applies are all the core's
//! decisions. Invariants:
//! - Deadlines come only from `Controller::poll_timeout`; there is no `tokio::time::timeout`
//!   around safety logic here.
//! - On cancellation the core gets `Input::ShutdownRequested` and its outputs (the final stop)
//!   are sent before this task drops its command sender; the robot task exits only when that
//!   channel closes, so the stop is written first.
//! - The systemd watchdog is pinged only after a completed cycle, so a wedged loop stops the
//!   pings.
//! - Snapshots for HTTP are published through a `watch` (≥ 20 Hz and on every state change);
//!   nobody else can make this loop wait.

use std::sync::Arc;
use std::time::Duration;

use tokio::sync::{mpsc, oneshot, watch};
use tokio::time::Instant;
use tokio_util::sync::CancellationToken;

use crate::config::RecordingConfig;
use crate::core::config::Law;
use crate::core::{
    Alarm, ButtonEvent, Controller, Input, Output, PersistedLatch, ResetSource, RobotCommand, Time,
};
use crate::metrics::Metrics;
use crate::recording::Recorder;
use crate::tasks::reaction::{ReactionChange, ReactionCheck};
use crate::tasks::reload::ConfigState;
use crate::tasks::status::{Status, StatusBuilder};
use crate::tasks::systemd::Watchdog;

/// Interval of status publication and metric updates when nothing else wakes the loop.
pub const PUBLISH_INTERVAL: Duration = Duration::from_millis(50);

/// The shell's monotonic clock: `Time` is nanoseconds since `origin`. Every task that stamps an
/// input (sensors, robot link, controller) shares one `Clock` so their times are comparable.
#[derive(Debug, Clone, Copy)]
pub struct Clock {
    origin: Instant,
}

impl Clock {
    /// A clock whose origin is now.
    pub fn start() -> Clock {
        Clock {
            origin: Instant::now(),
        }
    }

    /// A clock whose origin is `origin` (tests use an origin in the past).
    pub fn with_origin(origin: Instant) -> Clock {
        Clock { origin }
    }

    /// The origin (`Time::ZERO`).
    pub fn origin(&self) -> Instant {
        self.origin
    }

    /// Now on the shell's time line.
    pub fn now(&self) -> Time {
        self.at(Instant::now())
    }

    /// `instant` on the shell's time line (the origin for instants before it).
    pub fn at(&self, instant: Instant) -> Time {
        let ns = instant.saturating_duration_since(self.origin).as_nanos();
        Time::from_nanos(u64::try_from(ns).unwrap_or(u64::MAX))
    }

    /// The instant of `time`.
    pub fn instant(&self, time: Time) -> Instant {
        self.origin + Duration::from_nanos(time.as_nanos())
    }
}

/// A request to the controller from the operator side (HTTP, reload), as opposed to the data
/// inputs that the sensors and the robot link send.
#[derive(Debug)]
pub enum Request {
    /// Operator acknowledge of a latched stop, or the operator start (`POST /api/reset`). The
    /// core decides whether it clears anything; it never resumes while the stop cause is
    /// present.
    OperatorReset {
        /// Who asked, for the log: `http <peer address>`.
        source: String,
        /// Where the controller sends the core's answer, once the core has handled the reset
        /// (mini-redis's request/reply shape); `None` when nobody waits for it.
        reply: Option<oneshot::Sender<ResetReply>>,
    },
    /// Write the flight recorder to disk now.
    WriteRecording,
}

/// The controller's answer to [`Request::OperatorReset`]: what the core decided and the
/// status right after it (published before the reply is sent).
#[derive(Debug, Clone, PartialEq)]
pub struct ResetReply {
    /// The core's verdict.
    pub verdict: ResetVerdict,
    /// The state after the core handled the reset (spec name).
    pub state: String,
    /// The cause after it.
    pub cause: Option<String>,
}

/// What the core said to one operator reset.
#[derive(Debug, Clone, PartialEq)]
pub enum ResetVerdict {
    /// Accepted: what it released, each as `core::Cleared` displays it (`kind: cause`,
    /// `persons the tracker lost`, `operator start`).
    Accepted {
        /// The released latches.
        cleared: Vec<String>,
    },
    /// Refused, with the core's reason (its operator-facing sentence).
    Refused {
        /// Why.
        reason: String,
    },
    /// The core said nothing (it had already shut down).
    None,
}

/// A data input with the time it was received on its socket.
#[derive(Debug)]
pub struct Stamped {
    /// Receive time on the shell's time line.
    pub received: Time,
    /// The input.
    pub input: Input,
}

/// A command for the robot task, with the times of the camera input that caused it (for
/// `cellguard_decision_latency_seconds` and `cellguard_reaction_time_seconds`, observed when
/// the bytes are written).
#[derive(Debug, Clone)]
pub struct Command {
    /// What to do.
    pub command: RobotCommand,
    /// The camera input whose handling produced this command; `None` for commands produced by
    /// a timer or a robot sample.
    pub decided_from: Option<Origin>,
}

/// When the camera data behind a command was captured and received, on the shell's
/// monotonic time line.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Origin {
    /// Receive time on the socket (decision latency starts here, product spec §7).
    pub received: Time,
    /// Capture time (`t_capture`, the receive time minus the measured capture latency): the
    /// reaction time cellguard contributes starts here.
    pub captured: Time,
}

/// Why the controller task ended abnormally.
#[derive(Debug, thiserror::Error)]
pub enum ControllerError {
    /// Every input sender is gone (the sensors and robot tasks ended).
    #[error("input channel closed")]
    InputsClosed,
    /// The robot task is not taking commands.
    #[error("robot command channel closed or full")]
    RobotChannel,
}

/// Everything the controller task owns.
#[derive(Debug)]
pub struct ControllerTask {
    /// The pure core.
    pub core: Controller,
    /// The shared clock.
    pub clock: Clock,
    /// Data inputs from the sensors and the robot link.
    pub inputs_rx: mpsc::Receiver<Stamped>,
    /// Operator requests.
    pub requests_rx: mpsc::Receiver<Request>,
    /// The running config (a change is handed to the core).
    pub config_rx: watch::Receiver<Arc<ConfigState>>,
    /// Commands to the robot task.
    pub commands_tx: mpsc::Sender<Command>,
    /// Snapshots for HTTP.
    pub status_tx: watch::Sender<Arc<Status>>,
    /// Metrics.
    pub metrics: Arc<Metrics>,
    /// Builds the status document (the core's snapshot plus the sensors' counters).
    pub status: StatusBuilder,
    /// The systemd watchdog.
    pub watchdog: Watchdog,
    /// The flight recorder, when `[recording] enabled`.
    pub recorder: Option<FlightRecorder>,
    /// Where the latches needing a reset go to be persisted (the latch state writer).
    pub latches_tx: Option<watch::Sender<Vec<PersistedLatch>>>,
    /// The reset request being handled: its source for the log, and the core's verdict once
    /// `drain` has seen it. `None` outside a reset; start with `None`.
    pub reset: Option<(String, ResetVerdict)>,
    /// The reset button's input name (`[robot.reset_input]`), for the log: `input:<name>`.
    pub reset_button: Option<String>,
    /// Renewed after every completed cycle; the robot task writes the RTDE heartbeat only
    /// while it is fresh.
    pub liveness: Liveness,
    /// The measured reaction time against the ISO law's configured one (`reaction.rs`).
    pub reaction: ReactionCheck,
}

/// How old the controller's liveness token may be before the robot task withholds the RTDE
/// heartbeat: two expected cycle times (the loop completes a cycle at least every
/// [`PUBLISH_INTERVAL`], and on every robot sample).
pub const LIVENESS_MAX_AGE: Duration =
    Duration::from_millis(2 * PUBLISH_INTERVAL.as_millis() as u64);

/// The controller task's liveness token (safety review F6): the controller renews it after each
/// completed cycle, and the robot task writes its heartbeat only while it is fresh, so a wedged
/// controller stops the heartbeat and the robot's own watchdog stops the arm. Cloning shares it.
#[derive(Debug, Clone, Default)]
pub struct Liveness {
    /// Time of the last completed cycle in µs since the clock's origin, plus one (0 = never).
    last_us: Arc<std::sync::atomic::AtomicU64>,
    /// Test-only hook: when set, the controller stops cycling (as a deadlocked await would)
    /// while every other task runs on.
    wedged: Arc<std::sync::atomic::AtomicBool>,
}

impl Liveness {
    /// A token never renewed (stale until the first cycle).
    pub fn new() -> Liveness {
        Liveness::default()
    }

    /// A cycle completed at `now`.
    pub fn renew(&self, now: Time) {
        let us = (now.as_secs_f64() * 1e6) as u64;
        self.last_us
            .store(us.saturating_add(1), std::sync::atomic::Ordering::Release);
    }

    /// Whether a cycle completed within `max_age` before `now`.
    pub fn is_fresh(&self, now: Time, max_age: Duration) -> bool {
        match self.last_us.load(std::sync::atomic::Ordering::Acquire) {
            0 => false,
            stamp => {
                let now_us = (now.as_secs_f64() * 1e6) as u64;
                now_us.saturating_sub(stamp - 1) <= max_age.as_micros() as u64
            }
        }
    }

    /// Test hook: wedges the controller loop (it completes no more cycles until shutdown).
    #[doc(hidden)]
    pub fn wedge_for_tests(&self) {
        self.wedged
            .store(true, std::sync::atomic::Ordering::Release);
    }

    fn is_wedged(&self) -> bool {
        self.wedged.load(std::sync::atomic::Ordering::Acquire)
    }
}

/// The flight recorder and where its recordings go.
#[derive(Debug)]
pub struct FlightRecorder {
    /// The in-memory ring.
    pub recorder: Recorder,
    /// `[recording]`.
    pub config: RecordingConfig,
    last_written: Option<Instant>,
}

impl FlightRecorder {
    /// A recorder keeping `config.window` of inputs, starting under `config_text`.
    pub fn new(config: RecordingConfig, config_text: &str) -> FlightRecorder {
        crate::recording::remove_stale_temporaries(&config.dir);
        FlightRecorder {
            recorder: Recorder::new(config.window, config_text),
            config,
            last_written: None,
        }
    }

    /// Writes what is held, off the control loop (a blocking file write must not delay a
    /// decision). Automatic writes are rate-limited by `min_interval`; `forced` ones are not.
    /// Returns the writer so that shutdown can wait for it.
    fn write(
        &mut self,
        reason: &str,
        forced: bool,
        metrics: &Arc<Metrics>,
    ) -> Option<tokio::task::JoinHandle<()>> {
        let now = Instant::now();
        if !forced
            && self
                .last_written
                .is_some_and(|last| now.duration_since(last) < self.config.min_interval)
        {
            return None;
        }
        if self.recorder.is_empty() {
            return None;
        }
        self.last_written = Some(now);
        let created = crate::tasks::reload::wall_clock_now();
        let recording = self.recorder.snapshot(reason, &created);
        let dir = self.config.dir.clone();
        let max_files = self.config.max_files;
        let metrics = Arc::clone(metrics);
        let label = created.replace([':', '.'], "-");
        Some(tokio::task::spawn_blocking(move || {
            match recording.write_to_dir(&dir, &label) {
                Ok(path) => {
                    metrics.recordings_written.inc();
                    tracing::info!(path = %path.display(), "flight recording written");
                    prune(&dir, max_files);
                }
                Err(err) => {
                    tracing::error!(dir = %dir.display(), error = %err, "cannot write the flight recording");
                }
            }
        }))
    }
}

/// Deletes the oldest `cellguard-*.ndjson` files beyond `max_files` (names start with the
/// RFC 3339 creation time, so name order is age order).
fn prune(dir: &std::path::Path, max_files: usize) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    let mut files: Vec<std::path::PathBuf> = entries
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("cellguard-") && n.ends_with(".ndjson"))
        })
        .collect();
    files.sort();
    let excess = files.len().saturating_sub(max_files);
    for old in files.into_iter().take(excess) {
        let _ = std::fs::remove_file(old);
    }
}

impl ControllerTask {
    /// Runs until `shutdown`, then makes the core stop the robot and returns (dropping the
    /// command sender).
    pub async fn run(mut self, shutdown: CancellationToken) -> Result<(), ControllerError> {
        let mut publish = tokio::time::interval(PUBLISH_INTERVAL);
        publish.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let mut generation = self.config_rx.borrow().generation;
        // Closed request or config channels (their tasks ended) must not spin the loop.
        let mut requests_open = true;
        let mut config_open = true;
        self.config_rx.mark_unchanged();
        self.metrics.set_state(self.core.state().name());
        self.drain(None)?;
        self.publish();
        self.liveness.renew(self.clock.now());
        loop {
            if self.liveness.is_wedged() {
                tracing::error!("controller wedged by the test hook: no more cycles");
                shutdown.cancelled().await;
                return Ok(());
            }
            let deadline = self.core.poll_timeout().map(|t| self.clock.instant(t));
            let timer = async {
                match deadline {
                    Some(at) => tokio::time::sleep_until(at).await,
                    None => std::future::pending().await,
                }
            };
            let started;
            let mut state_changed = false;
            tokio::select! {
                biased;
                () = shutdown.cancelled() => {
                    let now = self.clock.now();
                    tracing::info!(audit = %crate::telemetry::audit::STOP, cause = "shutdown", "shutdown: stopping the robot");
                    self.record(now, &Input::ShutdownRequested);
                    self.core.handle_input(now, Input::ShutdownRequested);
                    let drained = self.drain(None);
                    self.publish();
                    // The final stop is queued for the robot; now flush the recorder.
                    if let Some(writer) = self.recorder.as_mut().and_then(|r| r.write("shutdown", true, &self.metrics)) {
                        let _ = writer.await;
                    }
                    drained?;
                    return Ok(());
                }
                stamped = self.inputs_rx.recv() => {
                    started = Instant::now();
                    let Some(stamped) = stamped else {
                        let now = self.clock.now();
                        tracing::error!(audit = %crate::telemetry::audit::STOP, cause = "inputs_gone", "every input source is gone; stopping the robot");
                        self.core.handle_input(now, Input::ShutdownRequested);
                        let _ = self.drain(None);
                        return Err(ControllerError::InputsClosed);
                    };
                    // Decision latency is defined from a camera frame's arrival (product spec
                    // §7); commands caused by robot samples or timers carry no start time.
                    let from_frame = match &stamped.input {
                        Input::Camera(obs) => Some(obs.t_capture),
                        Input::PointCloud(obs) => Some(obs.t_capture),
                        _ => None,
                    }
                    .map(|captured| Origin {
                        received: stamped.received,
                        captured: captured.min(stamped.received),
                    });
                    let now = self.clock.now();
                    // Recorded with the time the core sees, so a replay reproduces the decisions exactly.
                    self.record(now, &stamped.input);
                    self.core.handle_input(now, stamped.input);
                    state_changed = self.drain(from_frame)?;
                }
                request = self.requests_rx.recv(), if requests_open => {
                    started = Instant::now();
                    match request {
                        Some(Request::OperatorReset { source, reply }) => {
                            let now = self.clock.now();
                            tracing::info!(audit = %crate::telemetry::audit::RESET, result = "handed_to_core", "operator reset");
                            self.record(now, &Input::OperatorReset);
                            self.reset = Some((source, ResetVerdict::None));
                            self.core.handle_input(now, Input::OperatorReset);
                            let drained = self.drain(None);
                            let verdict = self.reset.take().map_or(ResetVerdict::None, |(_, v)| v);
                            drained?;
                            // Publish first, so the reply and the status agree.
                            self.publish();
                            if let Some(reply) = reply {
                                let status = Arc::clone(&self.status_tx.borrow());
                                // The asker may have given up (its own bound): nothing to do.
                                let _ = reply.send(ResetReply {
                                    verdict,
                                    state: status.state.clone(),
                                    cause: status.cause.clone(),
                                });
                            }
                        }
                        Some(Request::WriteRecording) => {
                            if let Some(recorder) = self.recorder.as_mut() {
                                let _ = recorder.write("request", true, &self.metrics);
                            }
                        }
                        None => requests_open = false,
                    }
                }
                changed = self.config_rx.changed(), if config_open => {
                    started = Instant::now();
                    if changed.is_ok() {
                        let state = Arc::clone(&self.config_rx.borrow_and_update());
                        if state.generation != generation {
                            generation = state.generation;
                            let now = self.clock.now();
                            tracing::info!(sha256 = %state.config.sha256, "handing the new config to the core");
                            if let Some(recorder) = self.recorder.as_mut() {
                                recorder.recorder.push_config(now, &state.config.source);
                            }
                            self.core.handle_input(now, Input::ConfigChanged(Box::new(state.config.core.clone())));
                            self.drain(None)?;
                        }
                        // A rejected reload changes only the status document.
                        state_changed = true;
                    } else {
                        config_open = false;
                    }
                }
                () = timer => {
                    started = Instant::now();
                    let now = self.clock.now();
                    self.core.handle_timeout(now);
                    state_changed = self.drain(None)?;
                }
                _ = publish.tick() => {
                    started = Instant::now();
                    self.publish();
                }
            }
            if state_changed {
                self.publish();
            }
            self.metrics
                .control_cycle_duration_seconds
                .observe(started.elapsed().as_secs_f64());
            self.watchdog.cycle_completed(Instant::now());
            self.liveness.renew(self.clock.now());
        }
    }

    /// Dispatches every pending output. Returns whether the state changed.
    fn drain(&mut self, decided_from: Option<Origin>) -> Result<bool, ControllerError> {
        let mut state_changed = false;
        while let Some(output) = self.core.poll_output() {
            match output {
                Output::Robot(command) => {
                    self.metrics.robot_commands.inc();
                    let command = Command {
                        command,
                        decided_from,
                    };
                    if let Err(err) = self.commands_tx.try_send(command) {
                        tracing::error!(error = %err, "robot task is not taking commands");
                        return Err(ControllerError::RobotChannel);
                    }
                }
                Output::StateChanged {
                    from,
                    to,
                    cause,
                    limit,
                    ..
                } => {
                    state_changed = true;
                    let snapshot = self.core.snapshot();
                    let cause_text = cause
                        .as_ref()
                        .map(|c| c.to_string())
                        .or_else(|| limit.map(|l| l.as_str().to_owned()));
                    tracing::info!(
                        audit = %crate::telemetry::audit::STATE_CHANGE,
                        state = %to,
                        from = %from,
                        to = %to,
                        cause = cause_text.as_deref().unwrap_or("none"),
                        separation_m = snapshot.min_separation_m.map(|d| format!("{d:.3}")).as_deref().unwrap_or("none"),
                        "safety state changed"
                    );
                    self.metrics.set_state(to.as_str());
                    if let Some(cause) = &cause
                        && to.is_protective_stop()
                    {
                        self.metrics.stopped(cause.kind());
                        if let Some(recorder) = self.recorder.as_mut() {
                            let _ = recorder.write(cause.kind(), false, &self.metrics);
                        }
                    }
                }
                Output::Alarm(Alarm::ResetAccepted { cleared, source }) => {
                    let from = self.count_reset(source, "accepted");
                    let cleared: Vec<String> = cleared.iter().map(ToString::to_string).collect();
                    tracing::info!(
                        audit = %crate::telemetry::audit::RESET,
                        source = %from,
                        held_ms = held_ms(source),
                        result = "accepted",
                        cleared = %cleared.join("; "),
                        "operator reset accepted"
                    );
                    if let (ResetSource::Request, Some((_, verdict))) = (source, &mut self.reset) {
                        *verdict = ResetVerdict::Accepted { cleared };
                    }
                }
                Output::Alarm(Alarm::ResetRejected { reason, source }) => {
                    let from = self.count_reset(source, "refused");
                    if let (ResetSource::Request, Some((_, verdict))) = (source, &mut self.reset) {
                        *verdict = ResetVerdict::Refused {
                            reason: reason.to_string(),
                        };
                    }
                    tracing::warn!(
                        audit = %crate::telemetry::audit::RESET,
                        source = %from,
                        held_ms = held_ms(source),
                        result = "refused",
                        reason = %reason,
                        cleared = "none",
                        "operator reset refused"
                    );
                }
                Output::Alarm(Alarm::ResetButton(event)) => self.log_button(event),
                Output::Alarm(Alarm::AutoStart) => {
                    tracing::warn!(
                        "starting motion without an operator start ([safety.restart] daemon_start = \"auto\")"
                    );
                }
                Output::Alarm(alarm) => {
                    tracing::warn!(alarm = ?alarm, "safety alarm");
                }
                Output::LatchesChanged(latches) => {
                    let text: Vec<String> = latches
                        .iter()
                        .map(|l| format!("{}: {}", l.kind.as_str(), l.cause))
                        .collect();
                    tracing::info!(latches = %text.join("; "), "latches waiting for an operator reset changed");
                    if let Some(recorder) = self.recorder.as_mut() {
                        recorder.recorder.push_latches(self.clock.now(), &latches);
                    }
                    if let Some(tx) = &self.latches_tx {
                        tx.send_replace(latches);
                    }
                }
            }
        }
        Ok(state_changed)
    }

    /// Counts the core's answer to a reset by its source; returns the source for the log
    /// (`http <peer>` or `input:<name>`).
    fn count_reset(&self, source: ResetSource, result: &str) -> String {
        match source {
            ResetSource::Request => {
                let from = self
                    .reset
                    .as_ref()
                    .map_or("unknown", |(from, _)| from.as_str());
                if from.starts_with("http") {
                    self.metrics.http_reset(result);
                }
                from.to_owned()
            }
            ResetSource::Button { .. } => {
                self.metrics.button_reset(result);
                self.button_source()
            }
        }
    }

    fn button_source(&self) -> String {
        format!(
            "input:{}",
            self.reset_button.as_deref().unwrap_or("reset_input")
        )
    }

    /// Logs and counts what the reset button did that is not a reset.
    fn log_button(&self, event: ButtonEvent) {
        let source = self.button_source();
        let audit = crate::telemetry::audit::RESET;
        match event {
            ButtonEvent::TooShort { held_ms } => {
                self.metrics.button_reset("too_short");
                tracing::info!(audit = %audit, source, held_ms, result = "too_short", cleared = "none", "reset button press shorter than 0.1 s: ignored");
            }
            ButtonEvent::Stuck => {
                self.metrics.button_reset("stuck");
                tracing::error!(audit = %audit, source, result = "stuck", cleared = "none", "reset button held longer than 5 s: stuck or miswired; a fault, not a reset");
            }
            ButtonEvent::Released => {
                tracing::warn!(audit = %audit, source, result = "released", cleared = "none", "the stuck reset button was released (not a reset)");
            }
            ButtonEvent::None | ButtonEvent::Press { .. } => {}
        }
    }

    fn record(&mut self, received: Time, input: &Input) {
        if let Some(recorder) = self.recorder.as_mut() {
            recorder.recorder.push(received, input);
        }
    }

    /// Hazard: a configured T_r shorter than cellguard's own measured reaction time makes
    /// every S_p too short. Raises (and clears) the alarm; about once a second.
    fn check_reaction_time(&mut self, now: Time) {
        if !self.reaction.due(now) {
            return;
        }
        let p99 = self.metrics.reaction_time_p99(now);
        let configured = match &self.core.config().safety.law {
            Law::Iso15066(iso) => Some(Duration::from_secs_f64(iso.reaction_time_s)),
            Law::Zones(_) => None,
        };
        match self.reaction.update(configured, p99) {
            Some(ReactionChange::Raised { configured, p99 }) => {
                self.metrics.reaction_time_alarms.inc();
                tracing::warn!(
                    configured_ms = configured.as_millis() as u64,
                    measured_p99_ms = format!("{:.1}", p99.as_secs_f64() * 1e3),
                    "safety alarm: [safety.iso15066] reaction_time_ms is below cellguard's own measured p99 reaction time over the last minute (capture + decision + command write); every protective distance is too short"
                );
            }
            Some(ReactionChange::Cleared) => {
                tracing::info!("reaction time alarm cleared");
            }
            None => {}
        }
        self.metrics
            .reaction_time_exceeded
            .set(i64::from(self.reaction.exceeded()));
    }

    fn publish(&mut self) {
        let now = self.clock.now();
        self.check_reaction_time(now);
        let config = Arc::clone(&self.config_rx.borrow());
        let status = self.status.build(&self.core.snapshot(), now, &config);
        self.metrics.speed_fraction.set(status.speed_fraction);
        self.metrics
            .min_separation_meters
            .set(status.min_separation_m.unwrap_or(f64::NAN));
        self.metrics
            .protective_separation_meters
            .set(status.protective_separation_m.unwrap_or(f64::NAN));
        self.metrics
            .robot_connected
            .set(i64::from(status.robot.connected));
        self.metrics
            .robot_speed_scaling
            .set(status.robot.speed_scaling.unwrap_or(f64::NAN));
        self.metrics
            .robot_target_speed_fraction
            .set(status.robot.target_speed_fraction.unwrap_or(f64::NAN));
        self.metrics
            .robot_state_age_seconds
            .set(status.robot.age_ms.map_or(f64::NAN, |ms| ms / 1e3));
        for camera in &status.cameras {
            let labels = crate::metrics::CameraLabels {
                camera: camera.id.clone(),
            };
            self.metrics
                .camera_frame_age_seconds
                .get_or_create(&labels)
                .set(camera.age_ms.map_or(f64::NAN, |ms| ms / 1e3));
            self.metrics
                .camera_bodies
                .get_or_create(&labels)
                .set(i64::try_from(camera.bodies).unwrap_or(i64::MAX));
        }
        self.status_tx.send_replace(Arc::new(status));
    }
}

/// The press length of a button reset, for the log (0 for a request).
fn held_ms(source: ResetSource) -> u64 {
    match source {
        ResetSource::Button { held_ms } => held_ms,
        ResetSource::Request => 0,
    }
}
