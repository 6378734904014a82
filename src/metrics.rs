//! Prometheus metrics: one registry with typed handles, no global state (names: product spec §7).
//!
//! `prometheus-client` (the Prometheus org's crate) rather than the older `prometheus` crate:
//! it is maintained, has no global registry, and its typed label sets make a misspelt label a
//! compile error (ecosystem-notes §5.3). The handles are atomics, so any task may update them
//! without a lock and `/metrics` encodes from `&Registry` without blocking anyone.
//!
//! Histogram buckets put a boundary exactly on every threshold that an alerting rule in
//! `contrib/prometheus/cellguard.rules.yml` uses (for example 2 ms for the decision latency
//! target), so the share of samples under a threshold is exact rather than interpolated.

use std::sync::atomic::AtomicU64;

use prometheus_client::encoding::EncodeLabelSet;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::Histogram;
use prometheus_client::metrics::info::Info;
use prometheus_client::registry::Registry;

use crate::config::CellConfig;

/// The safety state names of product spec §6, in the order the `cellguard_state` family lists them.
pub const STATE_NAMES: [&str; 6] = [
    "startup",
    "normal",
    "reduced_speed",
    "monitored_stop",
    "pose_stop",
    "fault",
];

/// Decision latency buckets (seconds): frame received → robot command written. The 2 ms
/// boundary is the p99 target; 1 ms and 5 ms bracket it for the alerting rule.
pub const DECISION_LATENCY_BUCKETS: [f64; 14] = [
    0.000_05, 0.000_1, 0.000_2, 0.000_3, 0.000_5, 0.000_75, 0.001, 0.001_5, 0.002, 0.003, 0.005,
    0.01, 0.02, 0.05,
];

/// Capture latency buckets (seconds): camera capture → frame received. 0.1 s is the alert
/// threshold; 0.033 s is one frame at 30 Hz.
pub const CAPTURE_LATENCY_BUCKETS: [f64; 12] = [
    0.005, 0.01, 0.02, 0.033, 0.05, 0.075, 0.1, 0.15, 0.2, 0.3, 0.5, 1.0,
];

/// Reaction-time buckets (seconds): capture → robot command written, cellguard's part of T_r.
/// 0.26 s and 0.41 s are the shipped and demo configs' `reaction_time_ms`.
pub const REACTION_TIME_BUCKETS: [f64; 14] = [
    0.01, 0.02, 0.033, 0.05, 0.075, 0.1, 0.15, 0.2, 0.26, 0.3, 0.41, 0.5, 0.75, 1.0,
];

/// Control cycle duration buckets (seconds): time the controller spends on one wake-up.
pub const CYCLE_DURATION_BUCKETS: [f64; 10] = [
    0.000_05, 0.000_1, 0.000_25, 0.000_5, 0.001, 0.002, 0.005, 0.01, 0.033, 0.1,
];

/// Label set `{camera}`.
#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct CameraLabels {
    /// Configured camera id.
    pub camera: String,
}

/// Label set `{camera, reason}`.
#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct RejectLabels {
    /// Configured camera id, or `unknown` when the frame named no configured camera.
    pub camera: String,
    /// Short snake_case reason (`malformed`, `unknown_camera`, `joint_count`, ...).
    pub reason: String,
}

/// Label set `{state}`.
#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct StateLabels {
    /// A safety state name (product spec §6).
    pub state: String,
}

/// Label set `{cause}`.
#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct CauseLabels {
    /// Why the robot was stopped (the core's cause string).
    pub cause: String,
}

/// Label set `{option}` of `cellguard_realtime`: `link_fifo` or `memory_lock`.
#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct RealtimeLabels {
    /// The real-time option (`[realtime]`).
    pub option: String,
}

/// Outcome of a config reload.
#[derive(Debug, Clone, Copy, Hash, PartialEq, Eq)]
pub enum ReloadResult {
    /// The new file validated and was handed to the core.
    Success,
    /// The new file was rejected; the running config was kept.
    Failure,
}

impl ReloadResult {
    /// The label value: `success` or `failure`.
    pub fn as_str(self) -> &'static str {
        match self {
            ReloadResult::Success => "success",
            ReloadResult::Failure => "failure",
        }
    }
}

/// Label set `{result}`.
#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct ReloadLabels {
    /// `success` or `failure`.
    pub result: String,
}

/// Label set `{result}` of the reset counters.
#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct ResetLabels {
    /// How the attempt ended (`accepted`, `refused`, `forbidden`, `unauthorized`, ...).
    pub result: String,
}

/// Label set of `cellguard_build_info` and `cellguard_config_info`: fixed names first, then the
/// `[cell.labels]` of the config. A plain list because the cell labels are chosen by the user.
pub type InfoLabels = Vec<(String, String)>;

type GaugeF64 = Gauge<f64, AtomicU64>;

/// Every metric of the daemon. Cheap to share as `Arc<Metrics>`; each handle is an atomic.
#[derive(Debug)]
pub struct Metrics {
    registry: Registry,
    /// `cellguard_state{state}`: 1 for the current state, 0 for the others.
    pub state: Family<StateLabels, Gauge>,
    /// `cellguard_speed_fraction`: the commanded speed fraction, 0..1 (0 while stopped).
    pub speed_fraction: GaugeF64,
    /// `cellguard_min_separation_meters`: NaN when nobody is seen.
    pub min_separation_meters: GaugeF64,
    /// `cellguard_protective_separation_meters`: the separation the law requires now.
    pub protective_separation_meters: GaugeF64,
    /// `cellguard_frames_total{camera}`: frames accepted.
    pub frames: Family<CameraLabels, Counter>,
    /// `cellguard_frames_rejected_total{camera,reason}`.
    pub frames_rejected: Family<RejectLabels, Counter>,
    /// `cellguard_camera_frame_age_seconds{camera}`: age of the newest accepted frame.
    pub camera_frame_age_seconds: Family<CameraLabels, GaugeF64>,
    /// `cellguard_camera_bodies{camera}`: bodies in the newest accepted frame.
    pub camera_bodies: Family<CameraLabels, Gauge>,
    /// `cellguard_camera_clock_offset_seconds{camera}`: capture stamp minus receipt wall time of
    /// the newest frame of a synchronised camera (negative by the latency; positive = camera
    /// clock ahead, refused as `future_timestamp` beyond 10 ms).
    pub camera_clock_offset_seconds: Family<CameraLabels, GaugeF64>,
    /// `cellguard_decision_latency_seconds`: frame received → resulting robot command written.
    pub decision_latency_seconds: Histogram,
    /// `cellguard_capture_latency_seconds`: camera capture → frame received.
    pub capture_latency_seconds: Histogram,
    /// `cellguard_control_cycle_duration_seconds`: time spent in one controller wake-up.
    pub control_cycle_duration_seconds: Histogram,
    /// `cellguard_reaction_time_seconds`: capture → the resulting robot command written
    /// (capture latency + decision + command write: cellguard's part of T_r).
    pub reaction_time_seconds: Histogram,
    /// `cellguard_reaction_time_p99_seconds`: p99 of the above over the last minute (NaN
    /// without samples).
    pub reaction_time_p99_seconds: GaugeF64,
    /// `cellguard_reaction_time_exceeded`: 1 while the ISO law's configured `reaction_time_ms`
    /// is below that p99.
    pub reaction_time_exceeded: Gauge,
    /// `cellguard_reaction_time_alarms_total`: times that alarm was raised.
    pub reaction_time_alarms: Counter,
    /// The last minute of reaction times. The one lock among the metrics: taken by the robot
    /// task per command and by the controller task about once a second, never by `/metrics`.
    reaction_window: std::sync::Mutex<crate::tasks::reaction::ReactionWindow>,
    /// `cellguard_robot_connected`: 1 while the robot link is up.
    pub robot_connected: Gauge,
    /// `cellguard_realtime{option}`: 1 when a real-time option asked for in `[realtime]` is in
    /// effect, 0 when the host refused it; absent for options not asked for.
    pub realtime: Family<RealtimeLabels, Gauge>,
    /// `cellguard_robot_state_age_seconds`: age of the newest robot state sample.
    pub robot_state_age_seconds: GaugeF64,
    /// `cellguard_robot_commands_total`: commands written to the robot.
    pub robot_commands: Counter,
    /// `cellguard_robot_speed_scaling`: the controller's reported `speed_scaling` (NaN without
    /// a sample), to set beside the commanded fraction on a dashboard.
    pub robot_speed_scaling: GaugeF64,
    /// `cellguard_robot_target_speed_fraction`: the controller's reported slider value.
    pub robot_target_speed_fraction: GaugeF64,
    /// `cellguard_stops_total{cause}`: entries into a stopping state, by cause.
    pub stops: Family<CauseLabels, Counter>,
    /// `cellguard_config_reloads_total{result}`.
    pub config_reloads: Family<ReloadLabels, Counter>,
    /// `cellguard_config_last_reload_successful`: 1 after a good (re)load, 0 after a rejected one.
    pub config_last_reload_successful: Gauge,
    /// `cellguard_config_last_reload_success_timestamp_seconds`: wall clock of the last good load.
    pub config_last_reload_success_timestamp_seconds: GaugeF64,
    /// `cellguard_config_info{cell,sha256,config_version,...}`: 1 for the running config.
    pub config_info: Family<InfoLabels, Gauge>,
    /// The cell identity, repeated on `cellguard_config_info` at every (re)load.
    cell: CellConfig,
    /// `cellguard_reset_rejected_total`: `POST /api/reset` refused for a missing or wrong token
    /// (kept for existing alert rules; `http_reset_requests` has every outcome).
    pub reset_rejected: Counter,
    /// `cellguard_http_reset_requests_total{result}`: every `POST /api/reset`, by outcome.
    pub http_reset_requests: Family<ResetLabels, Counter>,
    /// `cellguard_button_reset_presses_total{result}`: every press of the reset button
    /// (`[robot.reset_input]`), by outcome.
    pub button_reset_presses: Family<ResetLabels, Counter>,
    /// `cellguard_recordings_written_total`.
    pub recordings_written: Counter,
    /// `cellguard_latch_state_writes_total`: latch state files written.
    pub latch_state_writes: Counter,
    /// `cellguard_latch_state_write_errors_total`: latch state writes that failed.
    pub latch_state_write_errors: Counter,
}

impl Metrics {
    /// A fresh registry for an unnamed cell (tests and tools that have no config).
    pub fn new() -> Metrics {
        Metrics::for_cell(&CellConfig {
            id: crate::config::DEFAULT_CELL_ID.to_owned(),
            labels: Vec::new(),
        })
    }

    /// A fresh registry with every metric registered (zeroes, NaN separation), and
    /// `cellguard_build_info` carrying `cell`'s identity.
    pub fn for_cell(cell: &CellConfig) -> Metrics {
        let mut registry = Registry::with_prefix("cellguard");
        let state = Family::<StateLabels, Gauge>::default();
        registry.register(
            "state",
            "1 for the current safety state (product spec section 6), 0 for the others",
            state.clone(),
        );
        for name in STATE_NAMES {
            state
                .get_or_create(&StateLabels {
                    state: name.to_owned(),
                })
                .set(0);
        }
        let speed_fraction = GaugeF64::default();
        registry.register(
            "speed_fraction",
            "Commanded speed fraction, 0..1 (0 while stopped)",
            speed_fraction.clone(),
        );
        let min_separation_meters = GaugeF64::default();
        min_separation_meters.set(f64::NAN);
        registry.register(
            "min_separation_meters",
            "Minimum surface separation between any person and the robot (NaN when nobody is seen)",
            min_separation_meters.clone(),
        );
        let protective_separation_meters = GaugeF64::default();
        protective_separation_meters.set(f64::NAN);
        registry.register(
            "protective_separation_meters",
            "Separation the active law requires at the current speed",
            protective_separation_meters.clone(),
        );
        let frames = Family::<CameraLabels, Counter>::default();
        registry.register("frames", "Camera frames accepted", frames.clone());
        let frames_rejected = Family::<RejectLabels, Counter>::default();
        registry.register(
            "frames_rejected",
            "Camera frames dropped, by camera and reason",
            frames_rejected.clone(),
        );
        let camera_frame_age_seconds = Family::<CameraLabels, GaugeF64>::default();
        registry.register(
            "camera_frame_age_seconds",
            "Age of the newest accepted frame of each camera",
            camera_frame_age_seconds.clone(),
        );
        let camera_bodies = Family::<CameraLabels, Gauge>::default();
        registry.register(
            "camera_bodies",
            "Bodies in the newest accepted frame of each camera",
            camera_bodies.clone(),
        );
        let camera_clock_offset_seconds = Family::<CameraLabels, GaugeF64>::default();
        registry.register(
            "camera_clock_offset_seconds",
            "Capture timestamp minus receipt wall time of the newest frame (synchronised cameras)",
            camera_clock_offset_seconds.clone(),
        );
        let decision_latency_seconds = Histogram::new(DECISION_LATENCY_BUCKETS);
        registry.register(
            "decision_latency_seconds",
            "Frame received on the socket to the resulting robot command written",
            decision_latency_seconds.clone(),
        );
        let capture_latency_seconds = Histogram::new(CAPTURE_LATENCY_BUCKETS);
        registry.register(
            "capture_latency_seconds",
            "Camera capture time to frame received",
            capture_latency_seconds.clone(),
        );
        let reaction_time_seconds = Histogram::new(REACTION_TIME_BUCKETS);
        registry.register(
            "reaction_time_seconds",
            "Camera capture to the resulting robot command written (cellguard's part of the reaction time)",
            reaction_time_seconds.clone(),
        );
        let reaction_time_p99_seconds = GaugeF64::default();
        reaction_time_p99_seconds.set(f64::NAN);
        registry.register(
            "reaction_time_p99_seconds",
            "p99 of cellguard_reaction_time_seconds over the last minute",
            reaction_time_p99_seconds.clone(),
        );
        let reaction_time_exceeded = Gauge::default();
        registry.register(
            "reaction_time_exceeded",
            "1 while the ISO law's configured reaction_time_ms is below the measured p99",
            reaction_time_exceeded.clone(),
        );
        let reaction_time_alarms = Counter::default();
        registry.register(
            "reaction_time_alarms",
            "Times the configured reaction time fell below the measured p99",
            reaction_time_alarms.clone(),
        );
        let control_cycle_duration_seconds = Histogram::new(CYCLE_DURATION_BUCKETS);
        registry.register(
            "control_cycle_duration_seconds",
            "Time the controller spends handling one wake-up",
            control_cycle_duration_seconds.clone(),
        );
        let robot_connected = Gauge::default();
        registry.register(
            "robot_connected",
            "1 while the robot link is up",
            robot_connected.clone(),
        );
        let realtime = Family::<RealtimeLabels, Gauge>::default();
        registry.register(
            "realtime",
            "1 when a real-time option asked for in [realtime] is in effect, 0 when the host refused it",
            realtime.clone(),
        );
        let robot_state_age_seconds = GaugeF64::default();
        robot_state_age_seconds.set(f64::NAN);
        registry.register(
            "robot_state_age_seconds",
            "Age of the newest robot state sample",
            robot_state_age_seconds.clone(),
        );
        let robot_commands = Counter::default();
        registry.register(
            "robot_commands",
            "Commands the controller sent to the robot link",
            robot_commands.clone(),
        );
        let robot_speed_scaling = GaugeF64::default();
        robot_speed_scaling.set(f64::NAN);
        registry.register(
            "robot_speed_scaling",
            "speed_scaling the robot controller reports, 0..1 (NaN before the first sample)",
            robot_speed_scaling.clone(),
        );
        let robot_target_speed_fraction = GaugeF64::default();
        robot_target_speed_fraction.set(f64::NAN);
        registry.register(
            "robot_target_speed_fraction",
            "target_speed_fraction (the speed slider) the robot controller reports, 0..1",
            robot_target_speed_fraction.clone(),
        );
        let stops = Family::<CauseLabels, Counter>::default();
        registry.register(
            "stops",
            "Entries into a stopping state, by cause",
            stops.clone(),
        );
        let config_reloads = Family::<ReloadLabels, Counter>::default();
        registry.register(
            "config_reloads",
            "Config reload attempts, by result",
            config_reloads.clone(),
        );
        for result in [ReloadResult::Success, ReloadResult::Failure] {
            let _ = config_reloads.get_or_create(&ReloadLabels {
                result: result.as_str().to_owned(),
            });
        }
        let config_last_reload_successful = Gauge::default();
        registry.register(
            "config_last_reload_successful",
            "1 when the last config (re)load succeeded, 0 when it was rejected",
            config_last_reload_successful.clone(),
        );
        let config_last_reload_success_timestamp_seconds = GaugeF64::default();
        registry.register(
            "config_last_reload_success_timestamp_seconds",
            "Unix time of the last successful config (re)load",
            config_last_reload_success_timestamp_seconds.clone(),
        );
        let config_info = Family::<InfoLabels, Gauge>::default();
        registry.register(
            "config_info",
            "1 for the running config: its sha256 and config_version, and the cell",
            config_info.clone(),
        );
        let reset_rejected = Counter::default();
        registry.register(
            "reset_rejected",
            "POST /api/reset requests rejected for a missing or wrong token",
            reset_rejected.clone(),
        );
        let http_reset_requests = Family::<ResetLabels, Counter>::default();
        registry.register(
            "http_reset_requests",
            "POST /api/reset requests by outcome (forbidden: wrong origin or content type; unauthorized: token; unavailable: controller busy; accepted/refused: the core's answer; queued: no answer in time)",
            http_reset_requests.clone(),
        );
        let button_reset_presses = Family::<ResetLabels, Counter>::default();
        registry.register(
            "button_reset_presses",
            "Reset button presses by outcome (accepted/refused: the core's answer to a press of 0.1-5 s; too_short: under 0.1 s, ignored; stuck: held over 5 s, a fault)",
            button_reset_presses.clone(),
        );
        let recordings_written = Counter::default();
        registry.register(
            "recordings_written",
            "Flight recordings written to disk",
            recordings_written.clone(),
        );
        let latch_state_writes = Counter::default();
        registry.register(
            "latch_state_writes",
            "Latch state files written (atomic write, fsync, rename, directory fsync)",
            latch_state_writes.clone(),
        );
        let latch_state_write_errors = Counter::default();
        registry.register(
            "latch_state_write_errors",
            "Latch state writes that failed (a restart would not restore the current latches)",
            latch_state_write_errors.clone(),
        );
        // An info metric: the registry appends `_info`, giving the documented
        // `cellguard_build_info`, and the value is always 1. Fixed for the life of the process,
        // which is why `[cell]` is a restart-only key.
        let mut build_labels = vec![
            ("cell".to_owned(), cell.id.clone()),
            ("version".to_owned(), crate::build_info::VERSION.to_owned()),
            (
                "git_commit".to_owned(),
                crate::build_info::GIT_COMMIT.to_owned(),
            ),
        ];
        build_labels.extend(cell.labels.iter().cloned());
        registry.register(
            "build",
            "Build and cell identity: version, git commit, cell id and the cell's labels",
            Info::new(build_labels),
        );
        Metrics {
            registry,
            state,
            speed_fraction,
            min_separation_meters,
            protective_separation_meters,
            frames,
            frames_rejected,
            camera_frame_age_seconds,
            camera_bodies,
            camera_clock_offset_seconds,
            decision_latency_seconds,
            capture_latency_seconds,
            control_cycle_duration_seconds,
            reaction_time_seconds,
            reaction_time_p99_seconds,
            reaction_time_exceeded,
            reaction_time_alarms,
            reaction_window: std::sync::Mutex::default(),
            robot_connected,
            realtime,
            robot_state_age_seconds,
            robot_commands,
            robot_speed_scaling,
            robot_target_speed_fraction,
            stops,
            config_reloads,
            config_last_reload_successful,
            config_last_reload_success_timestamp_seconds,
            config_info,
            cell: cell.clone(),
            reset_rejected,
            http_reset_requests,
            button_reset_presses,
            recordings_written,
            latch_state_writes,
            latch_state_write_errors,
        }
    }

    /// The Prometheus text exposition (format 0.0.4) of every metric.
    pub fn encode(&self) -> String {
        let mut out = String::with_capacity(8 * 1024);
        // Writing into a String cannot fail; an encoder error would be a bug in the crate and
        // an empty scrape is the honest result.
        if prometheus_client::encoding::prometheus_text::encode(&mut out, &self.registry).is_err() {
            out.clear();
        }
        out
    }

    /// The content type of [`Metrics::encode`].
    pub const CONTENT_TYPE: &'static str =
        prometheus_client::encoding::prometheus_text::CONTENT_TYPE;

    /// Counts one accepted frame of `camera`.
    pub fn frame_accepted(&self, camera: &str) {
        self.frames.get_or_create(&camera_labels(camera)).inc();
    }

    /// Counts one rejected frame.
    pub fn frame_rejected(&self, camera: &str, reason: &str) {
        self.frames_rejected
            .get_or_create(&RejectLabels {
                camera: camera.to_owned(),
                reason: reason.to_owned(),
            })
            .inc();
    }

    /// Registers a configured camera so its series exist (at 0) before its first frame.
    pub fn declare_camera(&self, camera: &str) {
        let labels = camera_labels(camera);
        let _ = self.frames.get_or_create(&labels);
        self.camera_frame_age_seconds
            .get_or_create(&labels)
            .set(f64::NAN);
        let _ = self.camera_bodies.get_or_create(&labels);
    }

    /// Sets `cellguard_state{state}`: 1 for `current`, 0 for the rest.
    pub fn set_state(&self, current: &str) {
        for name in STATE_NAMES {
            let value = i64::from(name == current);
            self.state
                .get_or_create(&StateLabels {
                    state: name.to_owned(),
                })
                .set(value);
        }
    }

    /// Counts one entry into a stopping state.
    pub fn stopped(&self, cause: &str) {
        self.stops
            .get_or_create(&CauseLabels {
                cause: cause.to_owned(),
            })
            .inc();
    }

    /// Records a config (re)load outcome.
    pub fn config_reloaded(&self, result: ReloadResult) {
        self.config_reloads
            .get_or_create(&ReloadLabels {
                result: result.as_str().to_owned(),
            })
            .inc();
        self.config_last_reload_successful
            .set(i64::from(result == ReloadResult::Success));
    }

    /// Counts one `POST /api/reset` with its outcome.
    pub fn http_reset(&self, result: &str) {
        self.http_reset_requests
            .get_or_create(&ResetLabels {
                result: result.to_owned(),
            })
            .inc();
    }

    /// Counts one press of the reset button with its outcome.
    pub fn button_reset(&self, result: &str) {
        self.button_reset_presses
            .get_or_create(&ResetLabels {
                result: result.to_owned(),
            })
            .inc();
    }

    /// One reaction time (capture → command written), observed at `now`.
    pub fn observe_reaction_time(&self, now: crate::core::Time, reaction: std::time::Duration) {
        self.reaction_time_seconds.observe(reaction.as_secs_f64());
        if let Ok(mut w) = self.reaction_window.lock() {
            w.push(now, reaction);
        }
    }

    /// The p99 reaction time over the last minute before `now` (also exported as
    /// `cellguard_reaction_time_p99_seconds`).
    pub fn reaction_time_p99(&self, now: crate::core::Time) -> Option<std::time::Duration> {
        let p99 = self
            .reaction_window
            .lock()
            .ok()
            .and_then(|mut w| w.p99(now));
        self.reaction_time_p99_seconds
            .set(p99.map_or(f64::NAN, |d| d.as_secs_f64()));
        p99
    }

    /// Marks the config with `sha256` and format `config_version` as the running one (and no
    /// other), labelled with this process's cell.
    pub fn set_config_info(&self, sha256: &str, config_version: u32) {
        let mut labels = vec![
            ("cell".to_owned(), self.cell.id.clone()),
            ("sha256".to_owned(), sha256.to_owned()),
            ("config_version".to_owned(), config_version.to_string()),
        ];
        labels.extend(self.cell.labels.iter().cloned());
        self.config_info.clear();
        self.config_info.get_or_create(&labels).set(1);
    }
}

/// The sensors task reports accepted and rejected frames through this hook, as they happen.
impl crate::tasks::sensors::SensorObserver for Metrics {
    fn frame_accepted(
        &self,
        camera: &str,
        capture_latency: Option<std::time::Duration>,
        _seq_gap: u64,
    ) {
        Metrics::frame_accepted(self, camera);
        if let Some(latency) = capture_latency {
            self.capture_latency_seconds.observe(latency.as_secs_f64());
        }
    }

    fn frame_rejected(&self, camera: &str, reason: crate::protocol::sensor::RejectReason) {
        Metrics::frame_rejected(self, camera, reason.as_str());
    }

    fn clock_offset(&self, camera: &str, offset_s: f64) {
        self.camera_clock_offset_seconds
            .get_or_create(&camera_labels(camera))
            .set(offset_s);
    }
}

impl Default for Metrics {
    fn default() -> Self {
        Metrics::new()
    }
}

fn camera_labels(camera: &str) -> CameraLabels {
    CameraLabels {
        camera: camera.to_owned(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exposition_carries_the_spec_names() {
        let metrics = Metrics::new();
        metrics.declare_camera("cam0");
        metrics.frame_accepted("cam0");
        metrics.frame_rejected("cam0", "malformed");
        metrics.stopped("person_in_stop_zone");
        metrics.set_state("normal");
        metrics.decision_latency_seconds.observe(0.0012);
        let text = metrics.encode();
        for name in [
            "cellguard_state{state=\"normal\"} 1",
            "cellguard_state{state=\"fault\"} 0",
            "cellguard_speed_fraction ",
            "cellguard_min_separation_meters ",
            "cellguard_protective_separation_meters ",
            "cellguard_frames_total{camera=\"cam0\"} 1",
            "cellguard_frames_rejected_total{camera=\"cam0\",reason=\"malformed\"} 1",
            "cellguard_camera_frame_age_seconds{camera=\"cam0\"}",
            "cellguard_decision_latency_seconds_bucket{le=\"0.002\"} 1",
            "cellguard_decision_latency_seconds_bucket{le=\"0.001\"} 0",
            "cellguard_capture_latency_seconds_bucket{le=\"0.1\"} 0",
            "cellguard_robot_connected 0",
            "cellguard_robot_state_age_seconds ",
            "cellguard_stops_total{cause=\"person_in_stop_zone\"} 1",
            "cellguard_config_reloads_total{result=\"failure\"} 0",
            "cellguard_config_last_reload_successful 0",
        ] {
            assert!(text.contains(name), "missing {name:?} in:\n{text}");
        }
    }

    #[test]
    fn reaction_times_feed_the_histogram_and_the_last_minute_p99() {
        use crate::core::Time;
        use std::time::Duration;
        let metrics = Metrics::new();
        assert_eq!(metrics.reaction_time_p99(Time::ZERO), None);
        assert!(
            metrics
                .encode()
                .contains("cellguard_reaction_time_p99_seconds NaN")
        );
        for i in 0..100u64 {
            metrics.observe_reaction_time(Time::from_millis(i), Duration::from_millis(40 + i));
        }
        let p99 = metrics.reaction_time_p99(Time::from_millis(100));
        assert_eq!(p99, Some(Duration::from_millis(138)));
        let text = metrics.encode();
        for name in [
            "cellguard_reaction_time_seconds_count 100",
            "cellguard_reaction_time_seconds_bucket{le=\"0.1\"} 61",
            "cellguard_reaction_time_p99_seconds 0.138",
            "cellguard_reaction_time_exceeded 0",
            "cellguard_reaction_time_alarms_total 0",
        ] {
            assert!(text.contains(name), "missing {name:?} in:\n{text}");
        }
    }

    #[test]
    fn build_and_config_info_carry_the_cell_identity() {
        let metrics = Metrics::for_cell(&CellConfig {
            id: "press-7".to_owned(),
            labels: vec![("line".to_owned(), "B".to_owned())],
        });
        metrics.set_config_info("abc", 1);
        metrics.set_config_info("def", 1);
        let text = metrics.encode();
        assert!(text.contains("# TYPE cellguard_build_info gauge"), "{text}");
        let build = format!(
            "cellguard_build_info{{cell=\"press-7\",version=\"{}\",git_commit=\"{}\",line=\"B\"}} 1",
            crate::build_info::VERSION,
            crate::build_info::GIT_COMMIT
        );
        assert!(text.contains(&build), "missing {build:?} in:\n{text}");
        assert!(
            text.contains(
                "cellguard_config_info{cell=\"press-7\",sha256=\"def\",config_version=\"1\",line=\"B\"} 1"
            ),
            "{text}"
        );
        assert!(
            !text.contains("sha256=\"abc\""),
            "old config still exported:\n{text}"
        );
        assert!(!text.contains("cellguard_build{"), "{text}");
    }

    #[test]
    fn reload_outcome_moves_the_success_gauge_both_ways() {
        let metrics = Metrics::new();
        metrics.config_reloaded(ReloadResult::Success);
        assert_eq!(metrics.config_last_reload_successful.get(), 1);
        metrics.config_reloaded(ReloadResult::Failure);
        assert_eq!(metrics.config_last_reload_successful.get(), 0);
        let text = metrics.encode();
        assert!(text.contains("cellguard_config_reloads_total{result=\"success\"} 1"));
        assert!(text.contains("cellguard_config_reloads_total{result=\"failure\"} 1"));
    }
}
