//! The flight recorder (product spec §8): a bounded ring of the core's inputs with their
//! receive times, written as an NDJSON recording on every stop or fault and on request, and
//! `cellguard replay`, which feeds a recording through the pure core and prints a transcript.
//!
//! Format (one JSON object per line):
//! - header: `{"type":"recording_header","v":1,"created":..,"daemon_version":..,
//!   "reason":..,"config_sha256":..,"config":"<the TOML text>","latches":[..]}` (`latches`:
//!   the latches awaiting an operator reset before the first event, e.g. restored from the
//!   state file at start; absent when none)
//! - input: `{"type":"input","t_ns":<receive time, monotonic ns>,"input":<core::Input>}`
//! - config change: `{"type":"config","t_ns":..,"config":"<TOML text>"}`
//!
//! Invariants: the recorder never reads a clock (times are arguments), its memory is bounded
//! by a time window, an event count and a point budget; replay uses no clock, socket or
//! thread, so the same file (and config) gives a byte-identical transcript on every run and
//! machine. The replay starts the core in `startup` at the first event, with the header's
//! latches restored (so a latched stop older than the window, or one restored after a
//! restart, holds in the replay too, until the recorded reset); other state older than the
//! window (a ramp in progress, an auto-release timer) converges only once the recorded inputs
//! have made every required input fresh.

pub mod k4abt;

use std::collections::VecDeque;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::cli::{Outcome, ReplayArgs};
use crate::config::Config;
use crate::core::{Controller, CoreConfig, Input, Output, PersistedLatch, Time, transcript};

/// Recording format version.
pub const RECORDING_VERSION: u32 = 1;
/// Default cap on events kept in memory.
pub const DEFAULT_MAX_EVENTS: usize = 200_000;
/// Default cap on point-cloud points kept in memory (about 24 MB of points).
pub const DEFAULT_MAX_POINTS: usize = 2_000_000;

/// The header line.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordingHeader {
    /// Always `recording_header`.
    #[serde(rename = "type")]
    pub kind: String,
    /// Format version.
    pub v: u32,
    /// Wall-clock label (RFC 3339), informational only.
    #[serde(default)]
    pub created: String,
    /// cellguard version that wrote it.
    #[serde(default)]
    pub daemon_version: String,
    /// Why it was written: `stop`, `fault`, `request`, `shutdown`, `import`.
    #[serde(default)]
    pub reason: String,
    /// sha256 of `config`.
    pub config_sha256: String,
    /// The config text in force at the first event.
    pub config: String,
    /// The latches awaiting an operator reset before the first event (restored from the state
    /// file at the daemon's start, or set before the window); replay restores them.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub latches: Vec<PersistedLatch>,
}

/// One event line.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum RecordedEvent {
    /// A core input and its receive time.
    Input {
        /// Receive time, monotonic ns.
        t_ns: u64,
        /// The input.
        input: Input,
    },
    /// A config change (the core gets `Input::ConfigChanged` built from this text).
    Config {
        /// Time of the change, monotonic ns.
        t_ns: u64,
        /// The new config text.
        config: String,
    },
}

impl RecordedEvent {
    /// The event's time.
    pub fn time(&self) -> Time {
        match self {
            RecordedEvent::Input { t_ns, .. } | RecordedEvent::Config { t_ns, .. } => {
                Time::from_nanos(*t_ns)
            }
        }
    }

    /// Its weight against the point cap: its points, and a range image's cells at six to a
    /// point (2 bytes each against a point's 12).
    fn points(&self) -> usize {
        match self {
            RecordedEvent::Input {
                input: Input::PointCloud(pc),
                ..
            } => {
                let cells = pc.free_space.as_ref().map_or(0, |f| f.nearest_mm.len());
                pc.points.len() + cells.div_ceil(6)
            }
            _ => 0,
        }
    }
}

/// A whole recording.
#[derive(Debug, Clone, PartialEq)]
pub struct Recording {
    /// The header.
    pub header: RecordingHeader,
    /// The events in time order.
    pub events: Vec<RecordedEvent>,
}

/// Failures reading or replaying a recording.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    /// A line is not valid JSON of the format.
    #[error("line {line}: not a recording line")]
    Line {
        /// 1-based line number.
        line: usize,
        /// The cause.
        #[source]
        source: serde_json::Error,
    },
    /// The first line is not a header.
    #[error("the first line is not a recording_header")]
    NoHeader,
    /// Unsupported version.
    #[error("recording version {0} is not supported (expected {RECORDING_VERSION})")]
    Version(u32),
    /// The embedded (or given) config does not validate.
    #[error("the recording's config is invalid: {0}")]
    Config(String),
    /// The k4abt export could not be converted.
    #[error("k4abt export: {0}")]
    K4abt(String),
}

/// The in-memory ring of recent inputs.
#[derive(Debug, Clone)]
pub struct Recorder {
    window: Duration,
    max_events: usize,
    max_points: usize,
    points: usize,
    /// Config text in force before the first kept event, and its hash.
    base_config: (String, String),
    events: VecDeque<RecordedEvent>,
    /// The latches awaiting a reset before the first kept event.
    base_latches: Vec<PersistedLatch>,
    /// Later changes of that list (the core's `LatchesChanged`), oldest first.
    latch_changes: VecDeque<(Time, Vec<PersistedLatch>)>,
}

impl Recorder {
    /// A recorder keeping `window` of inputs, starting under this config.
    pub fn new(window: Duration, config_text: &str) -> Self {
        Recorder {
            window,
            max_events: DEFAULT_MAX_EVENTS,
            max_points: DEFAULT_MAX_POINTS,
            points: 0,
            base_config: (
                config_text.to_owned(),
                crate::config::sha256_hex(config_text.as_bytes()),
            ),
            events: VecDeque::new(),
            base_latches: Vec::new(),
            latch_changes: VecDeque::new(),
        }
    }

    /// The list of latches awaiting an operator reset changed at `now` (the core's
    /// `Output::LatchesChanged`; at start, what `Controller::restore_latches` restored). Kept
    /// so that the header names the list in force before the first recorded event.
    pub fn push_latches(&mut self, now: Time, latches: &[PersistedLatch]) {
        if self.events.is_empty() {
            self.base_latches = latches.to_vec();
            self.latch_changes.clear();
        } else {
            self.latch_changes.push_back((now, latches.to_vec()));
        }
    }

    /// Overrides the memory caps.
    pub fn with_limits(mut self, max_events: usize, max_points: usize) -> Self {
        self.max_events = max_events.max(1);
        self.max_points = max_points;
        self
    }

    /// Records an input. Call it in the order the inputs are given to the core, with the same
    /// `now` the core is given, so that a replay feeds the core exactly what it saw live.
    /// `ConfigChanged` is not recorded here (it carries no text); call
    /// [`Recorder::push_config`] with the new config text instead.
    pub fn push(&mut self, now: Time, input: &Input) {
        if matches!(input, Input::ConfigChanged(_)) {
            return;
        }
        self.push_event(
            now,
            RecordedEvent::Input {
                t_ns: now.as_nanos(),
                input: input.clone(),
            },
        );
    }

    /// Records a config change at `now`.
    pub fn push_config(&mut self, now: Time, config_text: &str) {
        self.push_event(
            now,
            RecordedEvent::Config {
                t_ns: now.as_nanos(),
                config: config_text.to_owned(),
            },
        );
    }

    fn push_event(&mut self, now: Time, event: RecordedEvent) {
        self.points += event.points();
        self.events.push_back(event);
        let horizon = Time::from_nanos(
            now.as_nanos()
                .saturating_sub(u64::try_from(self.window.as_nanos()).unwrap_or(u64::MAX)),
        );
        while let Some(front) = self.events.front() {
            let over = self.events.len() > self.max_events || self.points > self.max_points;
            if front.time() >= horizon && !over {
                break;
            }
            if let Some(old) = self.events.pop_front() {
                self.points -= old.points();
                if let RecordedEvent::Config { config, .. } = old {
                    // The evicted change is now the config in force at the start.
                    let sha = crate::config::sha256_hex(config.as_bytes());
                    self.base_config = (config, sha);
                }
            }
        }
        // Latch changes before the first kept event become the list in force at the start.
        let first = self.events.front().map(RecordedEvent::time);
        while let Some((t, _)) = self.latch_changes.front() {
            if first.is_some_and(|f| *t >= f) {
                break;
            }
            if let Some((_, latches)) = self.latch_changes.pop_front() {
                self.base_latches = latches;
            }
        }
    }

    /// Events currently held.
    pub fn len(&self) -> usize {
        self.events.len()
    }

    /// Whether nothing is held.
    pub fn is_empty(&self) -> bool {
        self.events.is_empty()
    }

    /// A recording of everything held. `created` is a wall-clock label from the shell.
    pub fn snapshot(&self, reason: &str, created: &str) -> Recording {
        Recording {
            header: RecordingHeader {
                kind: "recording_header".into(),
                v: RECORDING_VERSION,
                created: created.to_owned(),
                daemon_version: env!("CARGO_PKG_VERSION").to_owned(),
                reason: reason.to_owned(),
                config_sha256: self.base_config.1.clone(),
                config: self.base_config.0.clone(),
                latches: self.base_latches.clone(),
            },
            events: self.events.iter().cloned().collect(),
        }
    }
}

impl Recording {
    /// The NDJSON bytes.
    pub fn to_ndjson(&self) -> Vec<u8> {
        let mut out = Vec::new();
        // Serializing these types cannot fail: no maps with non-string keys, and
        // `ConfigChanged` (the one skipped variant) is never stored.
        if let Ok(line) = serde_json::to_vec(&self.header) {
            out.extend_from_slice(&line);
            out.push(b'\n');
        }
        for e in &self.events {
            if let Ok(line) = serde_json::to_vec(e) {
                out.extend_from_slice(&line);
                out.push(b'\n');
            }
        }
        out
    }

    /// Parses NDJSON text.
    pub fn parse(text: &str) -> Result<Recording, RecordingError> {
        let mut lines = text
            .lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty());
        let Some((_, first)) = lines.next() else {
            return Err(RecordingError::NoHeader);
        };
        let header: RecordingHeader =
            serde_json::from_str(first).map_err(|_| RecordingError::NoHeader)?;
        if header.kind != "recording_header" {
            return Err(RecordingError::NoHeader);
        }
        if header.v != RECORDING_VERSION {
            return Err(RecordingError::Version(header.v));
        }
        let mut events = Vec::new();
        for (i, line) in lines {
            let e: RecordedEvent =
                serde_json::from_str(line).map_err(|source| RecordingError::Line {
                    line: i + 1,
                    source,
                })?;
            events.push(e);
        }
        // File order is the order the core was fed; it is kept as is (the core itself treats
        // a time earlier than its last one as that last one, in replay as live).
        Ok(Recording { header, events })
    }

    /// Writes the recording atomically: a temporary file in the same directory, flushed to
    /// disk, renamed over `path`, then the directory flushed. A process killed at any moment
    /// leaves `path` complete or absent (its old content, if any); at worst a temporary
    /// `.cellguard-*.tmp` remains, which [`remove_stale_temporaries`] deletes at the next start.
    pub fn write(&self, path: &Path) -> std::io::Result<()> {
        static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
        let dir = path
            .parent()
            .filter(|d| !d.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        let name = path
            .file_name()
            .and_then(|n| n.to_str())
            .unwrap_or("recording");
        // Unique per process and write, so two writers never share a temporary file.
        let tmp = dir.join(format!(
            ".{name}.{}.{}.tmp",
            std::process::id(),
            NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
        ));
        let result = (|| {
            let mut f = std::fs::File::create(&tmp)?;
            f.write_all(&self.to_ndjson())?;
            f.sync_all()?;
            drop(f);
            std::fs::rename(&tmp, path)?;
            // The rename itself is durable only once the directory is flushed (power loss).
            std::fs::File::open(dir)?.sync_all()
        })();
        if result.is_err() {
            let _ = std::fs::remove_file(&tmp);
        }
        result
    }

    /// Writes into `dir` as `cellguard-<label>-<reason>.ndjson` and returns the path.
    pub fn write_to_dir(&self, dir: &Path, label: &str) -> std::io::Result<PathBuf> {
        std::fs::create_dir_all(dir)?;
        let safe: String = format!("cellguard-{label}-{}", self.header.reason)
            .chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                    c
                } else {
                    '-'
                }
            })
            .collect();
        let path = dir.join(format!("{safe}.ndjson"));
        self.write(&path)?;
        Ok(path)
    }
}

/// Deletes the temporary files an interrupted [`Recording::write`] left in `dir` (a process
/// killed between create and rename). Only for startup, when no writer of this daemon runs.
pub fn remove_stale_temporaries(dir: &Path) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let stale = entry
            .file_name()
            .to_str()
            .is_some_and(|n| n.starts_with(".cellguard-") && n.ends_with(".tmp"));
        if stale {
            let _ = std::fs::remove_file(entry.path());
        }
    }
}

/// Builds the core config from a config text.
pub fn core_config_from_text(text: &str) -> Result<CoreConfig, RecordingError> {
    Config::from_toml_str(text)
        .map(|c| c.core)
        .map_err(|e| RecordingError::Config(e.problem_lines().join("; ")))
}

/// Feeds a recording through the core and returns the transcript (one JSON line per output,
/// then a summary line). With `config_override`, that text is used instead of the embedded
/// config (and config-change events are still applied).
pub fn replay(
    recording: &Recording,
    config_override: Option<&str>,
) -> Result<String, RecordingError> {
    let config_text = config_override.unwrap_or(&recording.header.config);
    let cfg = core_config_from_text(config_text)?;
    let start = recording
        .events
        .first()
        .map_or(Time::ZERO, RecordedEvent::time);
    let mut core = Controller::new(cfg, start);
    if !recording.header.latches.is_empty() {
        core.restore_latches(recording.header.latches.clone(), false);
    }
    let mut lines = JsonLines {
        start,
        out: String::new(),
        n_outputs: 0,
    };
    transcript::drain(&mut core, start, &mut lines);
    let mut last = start;
    let mut n_inputs = 0u64;
    for event in &recording.events {
        let t = event.time();
        let input = match event {
            RecordedEvent::Input { input, .. } => input.clone(),
            RecordedEvent::Config { config, .. } => {
                Input::ConfigChanged(Box::new(core_config_from_text(config)?))
            }
        };
        transcript::feed(&mut core, t, input, &mut lines);
        n_inputs += 1;
        last = t;
    }
    // Let the timers the last inputs armed play out (staleness, resume delays).
    transcript::run_until(
        &mut core,
        last.saturating_add(Duration::from_secs(2)),
        &mut lines,
    );
    let n_outputs = lines.n_outputs;
    let mut out = lines.out;
    let snap = core.snapshot();
    let summary = serde_json::json!({
        "summary": {
            "inputs": n_inputs,
            "outputs": n_outputs,
            "duration_ms": last.saturating_duration_since(start).as_nanos() as f64 / 1e6,
            "final_state": core.state().name(),
            "speed_fraction": snap.speed_fraction,
        }
    });
    out.push_str(&summary.to_string());
    out.push('\n');
    Ok(out)
}

/// `cellguard replay`'s line format: one JSON object per output, `t_ms` since the first event.
struct JsonLines {
    start: Time,
    out: String,
    n_outputs: u64,
}

impl transcript::Sink for JsonLines {
    fn output(&mut self, _core: &Controller, t: Time, output: Output) {
        #[derive(Serialize)]
        struct Line<'a> {
            t_ms: f64,
            output: &'a Output,
        }
        let line = Line {
            t_ms: t.saturating_duration_since(self.start).as_nanos() as f64 / 1e6,
            output: &output,
        };
        if let Ok(s) = serde_json::to_string(&line) {
            self.out.push_str(&s);
            self.out.push('\n');
        }
        self.n_outputs += 1;
    }
}

/// `cellguard replay FILE [--config PATH]`. A file that is an Azure Kinect
/// `offline_processor` JSON export (detected by its `k4abt_sdk_version`/`frames` keys) is
/// converted first (see [`k4abt`]); it needs `--config`.
pub fn run_cli(args: &ReplayArgs) -> anyhow::Result<Outcome> {
    let text = match std::fs::read_to_string(&args.file) {
        Ok(t) => t,
        Err(e) => {
            return Ok(Outcome::Usage(format!(
                "cannot read {}: {e}",
                args.file.display()
            )));
        }
    };
    let override_text = match &args.config {
        Some(p) => match std::fs::read_to_string(p) {
            Ok(t) => Some(t),
            Err(e) => return Ok(Outcome::Usage(format!("cannot read {}: {e}", p.display()))),
        },
        None => None,
    };
    let recording = if k4abt::looks_like_export(&text) {
        let Some(config) = &override_text else {
            return Ok(Outcome::Usage(
                "an Azure Kinect offline_processor export needs --config (camera pose and safety)"
                    .into(),
            ));
        };
        match k4abt::convert(&text, config, &k4abt::ConvertOptions::default()) {
            Ok(r) => r,
            Err(e) => return Ok(Outcome::Usage(e.to_string())),
        }
    } else {
        match Recording::parse(&text) {
            Ok(r) => r,
            Err(e) => return Ok(Outcome::Usage(format!("{}: {e}", args.file.display()))),
        }
    };
    match replay(&recording, override_text.as_deref()) {
        Ok(transcript) => {
            let mut stdout = std::io::stdout().lock();
            stdout.write_all(transcript.as_bytes())?;
            stdout.flush()?;
            Ok(Outcome::Ok)
        }
        Err(e) => Ok(Outcome::Usage(e.to_string())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::{CameraObservation, JointSet};

    fn obs(seq: u64) -> Input {
        Input::Camera(CameraObservation {
            camera_id: "cam0".into(),
            epoch: 0,
            seq,
            t_capture: Time::from_millis(seq),
            joint_set: JointSet::KinectV2_25,
            bodies: Vec::new(),
        })
    }

    #[test]
    fn the_ring_keeps_the_window_and_the_config_in_force() {
        let mut r = Recorder::new(Duration::from_secs(1), "a = 1");
        r.push(Time::from_millis(0), &obs(0));
        r.push_config(Time::from_millis(100), "a = 2");
        r.push(Time::from_millis(500), &obs(1));
        assert_eq!(r.len(), 3);
        r.push(Time::from_millis(1200), &obs(2));
        // 0 and the config change at 100 ms fell out; the change is now the base config.
        let rec = r.snapshot("request", "label");
        assert_eq!(rec.events.len(), 2);
        assert_eq!(rec.header.config, "a = 2");
        assert_eq!(
            rec.header.config_sha256,
            crate::config::sha256_hex(b"a = 2")
        );
        let text = String::from_utf8(rec.to_ndjson()).unwrap();
        assert_eq!(Recording::parse(&text).unwrap(), rec);
    }

    #[test]
    fn the_ring_is_bounded_by_count_and_points() {
        let mut r = Recorder::new(Duration::from_secs(3600), "").with_limits(10, 100);
        for i in 0..50 {
            r.push(Time::from_millis(i), &obs(i));
        }
        assert_eq!(r.len(), 10);
        let cloud = Input::PointCloud(crate::core::PointCloudObservation {
            camera_id: "cam0".into(),
            epoch: 0,
            seq: 1,
            t_capture: Time::ZERO,
            points: vec![[0.0; 3]; 60],
            free_space: None,
        });
        r.push(Time::from_millis(60), &cloud);
        r.push(Time::from_millis(61), &cloud);
        // 120 points > 100: everything up to and including the first cloud is dropped.
        assert_eq!(r.len(), 1);
        // A range image weighs its cells at six to a point: 600 cells, 100 points.
        let Input::PointCloud(mut pc) = cloud else {
            unreachable!("a cloud")
        };
        pc.points.clear();
        pc.free_space = Some(Box::new(
            crate::perception::range_image::RangeImage::filled(
                &crate::perception::extrinsics::Extrinsics::identity(),
                &crate::protocol::sensor::Intrinsics {
                    fx: 1.0,
                    fy: 1.0,
                    cx: 0.0,
                    cy: 0.0,
                },
                30,
                20,
                1000,
            ),
        ));
        let mut r = Recorder::new(Duration::from_secs(3600), "").with_limits(10, 100);
        r.push(Time::from_millis(70), &Input::PointCloud(pc.clone()));
        assert_eq!(r.len(), 1);
        r.push(Time::from_millis(71), &Input::PointCloud(pc));
        assert_eq!(r.len(), 1, "200 points' weight > 100");
    }

    #[test]
    fn the_latches_awaiting_a_reset_before_the_window_are_in_the_header_and_replayed() {
        use crate::core::{Cause, LatchKind};
        let pose = PersistedLatch {
            kind: LatchKind::Pose,
            cause: Cause::HandAboveHead {
                camera_id: "cam0".into(),
                body_id: 1,
            },
        };
        let config = include_str!("../config/demo.toml");
        let mut r = Recorder::new(Duration::from_secs(1), config);
        // Restored from the state file at start, before any input.
        r.push_latches(Time::ZERO, std::slice::from_ref(&pose));
        r.push(Time::from_millis(10), &obs(10));
        let rec = r.snapshot("request", "label");
        assert_eq!(rec.header.latches, vec![pose.clone()]);
        let text = String::from_utf8(rec.to_ndjson()).unwrap();
        let parsed = Recording::parse(&text).unwrap();
        assert_eq!(parsed, rec);
        let transcript = replay(&parsed, None).unwrap();
        assert!(
            transcript
                .lines()
                .next()
                .is_some_and(|l| l.contains("\"Robot\""))
                && transcript.contains("LatchesChanged")
                && transcript.contains("hand_above_head"),
            "{transcript}"
        );
        // Released at 20 ms (a reset): once the window has passed that change, the header
        // says nothing is latched.
        r.push_latches(Time::from_millis(20), &[]);
        r.push(Time::from_millis(500), &obs(500));
        assert_eq!(r.snapshot("request", "label").header.latches, vec![pose]);
        r.push(Time::from_millis(1100), &obs(1100));
        let later = r.snapshot("request", "label");
        assert!(later.header.latches.is_empty());
        let text = String::from_utf8(later.to_ndjson()).unwrap();
        assert!(!text.lines().next().unwrap_or("").contains("latches"));
    }

    #[test]
    fn parse_rejects_what_is_not_a_recording() {
        assert!(matches!(
            Recording::parse(""),
            Err(RecordingError::NoHeader)
        ));
        assert!(matches!(
            Recording::parse("{\"type\":\"input\"}"),
            Err(RecordingError::NoHeader)
        ));
        let header = r#"{"type":"recording_header","v":1,"config_sha256":"x","config":""}"#;
        assert!(matches!(
            Recording::parse(&format!("{header}\n{{\"type\":\"input\",\"t_ns\":\"x\"}}")),
            Err(RecordingError::Line { line: 2, .. })
        ));
    }
}
