//! Configuration: `RawConfig` (serde, deny_unknown_fields) validated into `Config`, every problem reported with its key path.
//!
//! Parsing goes in two steps so that one bad section does not hide the problems of the others:
//! the text is first read as a TOML table (a syntax error is the only thing that stops
//! everything), then each section is deserialized into its owner's `XxxRaw` type on its own and
//! validated by its owner's `validate(raw, path, problems)`. Every problem lands in one
//! [`ConfigError`] with its full key path. There are no defaults for safety limits; operational
//! knobs (HTTP address, log level, recording directory) have documented defaults.

use std::io::Write;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::Deserialize;
use serde::de::DeserializeOwned;
use sha2::{Digest, Sha256};

use crate::cli::{CheckConfigArgs, Outcome};
pub use crate::config_problem::ConfigProblem;
use crate::config_problem::seconds_in;
use crate::core::{CoreConfig, SafetyConfig, SafetyConfigRaw};
use crate::geometry::{GeometryConfig, GeometryConfigRaw};
use crate::kinematics::RobotModel;
use crate::tasks::realtime::{RealtimeConfig, RealtimeRaw};
use crate::tasks::robot::{RobotLinkConfig, RobotLinkConfigRaw};
use crate::tasks::sensors::{CameraConfig, CameraConfigRaw, SensorsConfig, SensorsConfigRaw};

/// Why a config could not be used: every problem found, at once.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read config file {path}")]
    Read {
        /// The path.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The file was read but is not a valid config.
    #[error("invalid config: {} problem(s)", problems.len())]
    Invalid {
        /// Every problem, in file order as far as possible.
        problems: Vec<ConfigProblem>,
    },
}

impl ConfigError {
    /// Every problem as a `key.path: message` line (the read error for an unreadable file).
    pub fn problem_lines(&self) -> Vec<String> {
        match self {
            ConfigError::Read { path, source } => {
                vec![format!("{}: cannot read: {source}", path.display())]
            }
            ConfigError::Invalid { problems } => problems.iter().map(|p| p.to_string()).collect(),
        }
    }
}

/// The validated config of the whole daemon.
#[derive(Debug, Clone)]
pub struct Config {
    /// `[safety]`.
    pub safety: SafetyConfig,
    /// `[robot]`: the robot link.
    pub robot: RobotLinkConfig,
    /// The robot's kinematic model (`robot.model`).
    pub robot_model: RobotModel,
    /// `robot.model` as written.
    pub robot_model_name: String,
    /// What the core runs on, composed from `[safety]`, the model, `[geometry]` and the cameras.
    pub core: CoreConfig,
    /// `[geometry]`.
    pub geometry: GeometryConfig,
    /// `[sensors]`.
    pub sensors: SensorsConfig,
    /// `[[cameras]]`.
    pub cameras: Vec<CameraConfig>,
    /// `[http]`.
    pub http: HttpConfig,
    /// `[recording]`.
    pub recording: RecordingConfig,
    /// `[state]`.
    pub state: StateConfig,
    /// `[logging]`.
    pub logging: LoggingConfig,
    /// `[cell]`: which cell of the fleet this daemon guards.
    pub cell: CellConfig,
    /// `[realtime]`: the robot link thread's scheduling and memory locking.
    pub realtime: RealtimeConfig,
    /// `config_version` as written (1 when absent, the first versioned format).
    pub config_version: u32,
    /// sha256 of the source text, hex.
    pub sha256: String,
    /// The source text (embedded in recordings).
    pub source: String,
}

/// `[http]`: the status, metrics and dashboard server.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HttpConfig {
    /// Listen address (restart-only). Default `127.0.0.1:9100`.
    pub listen: SocketAddr,
    /// Bearer token `POST /api/reset` requires; `None` (allowed only on a loopback `listen`)
    /// lets any local client that passes the origin and content-type checks reset.
    pub reset_token: Option<String>,
}

/// `[recording]`: the flight recorder.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordingConfig {
    /// Write recordings at all.
    pub enabled: bool,
    /// Directory recordings are written to.
    pub dir: PathBuf,
    /// How much input history is kept in memory and written.
    pub window: Duration,
    /// Oldest recordings beyond this count are deleted.
    pub max_files: usize,
    /// At most one automatic recording per this interval (stops come in bursts).
    pub min_interval: Duration,
}

/// `[state]`: where the daemon keeps what must survive a restart (the latch state file).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StateConfig {
    /// The state directory (restart-only). Default [`DEFAULT_STATE_DIR`].
    pub dir: PathBuf,
}

/// `[logging]`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LoggingConfig {
    /// `tracing_subscriber::EnvFilter` directives, e.g. `info` or `info,cellguard::tasks=debug`.
    pub level: String,
    /// Output format.
    pub format: LogFormat,
}

/// `[cell]`: the identity of this cell in a fleet, exported on `cellguard_build_info` and
/// `cellguard_config_info` so one Prometheus can scrape every cell and a dashboard can pick one.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CellConfig {
    /// `id`: the `cell` label. Default [`DEFAULT_CELL_ID`].
    pub id: String,
    /// `labels`: further labels (site, line, ...), sorted by name.
    pub labels: Vec<(String, String)>,
}

/// The cell id when `[cell]` does not set one: visible in Grafana as a cell nobody named.
pub const DEFAULT_CELL_ID: &str = "unnamed";

/// Label names `[cell.labels]` may not use: the info metrics' own labels and Prometheus'
/// target labels, which a scrape would overwrite or rename.
const RESERVED_LABELS: &[&str] = &[
    "cell",
    "version",
    "git_commit",
    "sha256",
    "config_version",
    "instance",
    "job",
];

/// `[cell]` as written.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CellRaw {
    /// `id`.
    pub id: Option<String>,
    /// `labels`: a table of string values.
    pub labels: Option<std::collections::BTreeMap<String, String>>,
}

/// Log output format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LogFormat {
    /// Human-readable on a terminal, journald-friendly (no colour, no timestamp) under systemd.
    Auto,
    /// Human-readable text.
    Text,
    /// One JSON object per line.
    Json,
}

/// `[http]` as written.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HttpRaw {
    /// `listen`: "ip:port".
    pub listen: Option<String>,
    /// `reset_token`.
    pub reset_token: Option<String>,
}

/// `[recording]` as written.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordingRaw {
    /// `enabled`.
    pub enabled: Option<bool>,
    /// `dir`.
    pub dir: Option<PathBuf>,
    /// `window_s`.
    pub window_s: Option<f64>,
    /// `max_files`.
    pub max_files: Option<usize>,
    /// `min_interval_s`.
    pub min_interval_s: Option<f64>,
}

/// `[state]` as written.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StateRaw {
    /// `dir`.
    pub dir: Option<PathBuf>,
}

/// `[logging]` as written.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LoggingRaw {
    /// `level`.
    pub level: Option<String>,
    /// `format`.
    pub format: Option<LogFormat>,
}

/// Default HTTP listen address (product spec §5).
pub const DEFAULT_HTTP_LISTEN: &str = "127.0.0.1:9100";
/// Default recording directory (the unit's `StateDirectory`).
pub const DEFAULT_RECORDING_DIR: &str = "/var/lib/cellguard/recordings";
/// Default state directory (the unit's `StateDirectory`).
pub const DEFAULT_STATE_DIR: &str = "/var/lib/cellguard";

/// Every top-level section a config may have, and whether it must be present.
const SECTIONS: &[(&str, bool)] = &[
    ("robot", true),
    ("safety", true),
    ("geometry", true),
    ("sensors", false),
    ("cameras", true),
    ("http", false),
    ("recording", false),
    ("state", false),
    ("logging", false),
    ("cell", false),
    ("realtime", false),
];

/// Top-level keys that are plain values rather than sections.
const TOP_LEVEL_KEYS: &[&str] = &["config_version"];

impl Config {
    /// Parses and validates `text`; pure (no file, clock or environment access).
    pub fn from_toml_str(text: &str) -> Result<Config, ConfigError> {
        let mut problems = Vec::new();
        let table: toml::Table = match toml::from_str(text) {
            Ok(table) => table,
            Err(err) => {
                problems.push(syntax_problem(text, &err));
                return Err(ConfigError::Invalid { problems });
            }
        };
        let config_version = validate_config_version(&table, &mut problems);
        for key in table.keys() {
            if !SECTIONS.iter().any(|(name, _)| name == key)
                && !TOP_LEVEL_KEYS.contains(&key.as_str())
            {
                let known: Vec<&str> = SECTIONS.iter().map(|(name, _)| *name).collect();
                problems.push(ConfigProblem::new(
                    key.as_str(),
                    format!("unknown section, expected one of {}", known.join(", ")),
                ));
            }
        }
        for (name, required) in SECTIONS {
            if *required && !table.contains_key(*name) {
                problems.push(ConfigProblem::new(*name, "missing section"));
            }
        }

        let robot_raw: Option<RobotLinkConfigRaw> = present_section(&table, "robot", &mut problems);
        let robot =
            robot_raw.and_then(|raw| crate::tasks::robot::validate(&raw, "robot", &mut problems));
        let robot_model = robot.as_ref().and_then(|robot| {
            RobotModel::by_name(&robot.model).map(|model| (robot.model.clone(), model))
        });
        let safety_raw: Option<SafetyConfigRaw> = present_section(&table, "safety", &mut problems);
        let geometry_raw: Option<GeometryConfigRaw> =
            present_section(&table, "geometry", &mut problems);
        let sensors_raw: Option<SensorsConfigRaw> = section(&table, "sensors", &mut problems);
        let cameras_raw: Option<Vec<CameraConfigRaw>> =
            present_section(&table, "cameras", &mut problems);
        let http_raw: Option<HttpRaw> = section(&table, "http", &mut problems);
        let recording_raw: Option<RecordingRaw> = section(&table, "recording", &mut problems);
        let state_raw: Option<StateRaw> = section(&table, "state", &mut problems);
        let logging_raw: Option<LoggingRaw> = section(&table, "logging", &mut problems);

        let safety =
            safety_raw.and_then(|raw| crate::core::config::validate(&raw, "safety", &mut problems));
        let geometry =
            geometry_raw.and_then(|raw| GeometryConfig::validate(&raw, "geometry", &mut problems));
        let sensors = sensors_raw
            .and_then(|raw| crate::tasks::sensors::validate(&raw, "sensors", &mut problems));
        let cameras = cameras_raw.and_then(|raw| {
            crate::tasks::sensors::validate_cameras(&raw, "cameras", &mut problems)
        });
        if let (Some(geometry), Some(cameras)) = (&geometry, &cameras) {
            points_need_a_radius(geometry, cameras, &mut problems);
        }
        if let (Some(sensors), Some(cameras)) = (&sensors, &cameras) {
            clearing_needs_the_pipeline(sensors, cameras, &mut problems);
        }
        let http = http_raw.and_then(|raw| validate_http(&raw, "http", &mut problems));
        let recording =
            recording_raw.and_then(|raw| validate_recording(&raw, "recording", &mut problems));
        let state = state_raw.and_then(|raw| validate_state(&raw, "state", &mut problems));
        let logging = logging_raw.and_then(|raw| validate_logging(&raw, "logging", &mut problems));
        let cell_raw: Option<CellRaw> = section(&table, "cell", &mut problems);
        let cell = cell_raw.and_then(|raw| validate_cell(&raw, "cell", &mut problems));
        let realtime_raw: Option<RealtimeRaw> = section(&table, "realtime", &mut problems);
        let realtime = realtime_raw
            .and_then(|raw| crate::tasks::realtime::validate(&raw, "realtime", &mut problems));
        if let Some(version) = config_version {
            check_key_versions(
                &table,
                version,
                crate::build_info::KEYS_INTRODUCED,
                &mut problems,
            );
        }

        if let (Some(safety), Some(cameras), Some(robot)) = (&safety, &cameras, &robot) {
            check_reaction_time(safety, cameras, robot, &mut problems);
        }
        match (
            robot,
            robot_model,
            safety,
            geometry,
            sensors,
            cameras,
            http,
            recording,
            state,
            logging,
            cell,
            realtime,
            config_version,
        ) {
            (
                Some(robot),
                Some((robot_model_name, robot_model)),
                Some(safety),
                Some(geometry),
                Some(sensors),
                Some(cameras),
                Some(http),
                Some(recording),
                Some(state),
                Some(logging),
                Some(cell),
                Some(realtime),
                Some(config_version),
            ) if problems.is_empty() => Ok(Config {
                core: CoreConfig::compose(
                    safety.clone(),
                    robot_model.clone(),
                    &geometry,
                    cameras.iter().map(CameraConfig::requirement).collect(),
                    sensors.cloud_self_filter_margin_m(),
                ),
                robot: RobotLinkConfig {
                    floor_speed_fraction: safety.min_speed_fraction,
                    ..robot
                },
                safety,
                robot_model,
                robot_model_name,
                geometry,
                sensors,
                cameras,
                http,
                recording,
                state,
                logging,
                cell,
                realtime,
                config_version,
                sha256: sha256_hex(text.as_bytes()),
                source: text.to_owned(),
            }),
            _ => {
                if problems.is_empty() {
                    // A validator returned None without saying why: still refuse the file.
                    problems.push(ConfigProblem::new("", "invalid config"));
                }
                let declared = table
                    .get("config_version")
                    .and_then(toml::Value::as_integer);
                annotate_unknown_keys(declared, &mut problems);
                Err(ConfigError::Invalid { problems })
            }
        }
    }

    /// Reads and validates the file at `path`.
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_owned(),
            source,
        })?;
        Config::from_toml_str(&text)
    }

    /// Key paths whose change needs a restart to take effect, comparing `self` (running)
    /// with `new` (just loaded).
    pub fn restart_only_changes(&self, new: &Config) -> Vec<String> {
        let mut changed = Vec::new();
        if self.http.listen != new.http.listen {
            changed.push("http.listen".to_owned());
        }
        let (old_robot, new_robot) = (&self.robot, &new.robot);
        for (key, differs) in [
            ("robot.host", old_robot.host != new_robot.host),
            ("robot.model", old_robot.model != new_robot.model),
            (
                "robot.rtde_port",
                old_robot.rtde_port != new_robot.rtde_port,
            ),
            (
                "robot.dashboard_port",
                old_robot.dashboard_port != new_robot.dashboard_port,
            ),
            (
                "robot.script_port",
                old_robot.script_port != new_robot.script_port,
            ),
            (
                "robot.control_style",
                old_robot.control != new_robot.control,
            ),
            (
                "robot.rtde_frequency_hz",
                old_robot.rtde_frequency_hz != new_robot.rtde_frequency_hz,
            ),
            (
                "robot.heartbeat_register",
                old_robot.heartbeat_register != new_robot.heartbeat_register,
            ),
            (
                "robot.watchdog_min_frequency_hz",
                old_robot.watchdog_min_frequency_hz != new_robot.watchdog_min_frequency_hz,
            ),
            (
                "robot.watchdog_action",
                old_robot.watchdog_action != new_robot.watchdog_action,
            ),
            (
                "robot.stop_signal_output",
                old_robot.stop_signal_output != new_robot.stop_signal_output,
            ),
            (
                "robot.reset_input",
                old_robot.reset_input != new_robot.reset_input,
            ),
            (
                "robot.controller_major",
                old_robot.controller_major != new_robot.controller_major,
            ),
            (
                "robot.tcp_offset_m",
                old_robot.tcp_offset_m != new_robot.tcp_offset_m,
            ),
            (
                "robot.permit_output / permit_pulse_hz",
                old_robot.permit_output != new_robot.permit_output,
            ),
            (
                "robot.stop_escalation",
                old_robot.stop_escalation != new_robot.stop_escalation,
            ),
            (
                "robot.connect_timeout_ms / link_timeout_ms / reconnect_backoff_max_ms",
                old_robot.connect_timeout != new_robot.connect_timeout
                    || old_robot.link_timeout != new_robot.link_timeout
                    || old_robot.reconnect_backoff_max != new_robot.reconnect_backoff_max,
            ),
        ] {
            if differs {
                changed.push(key.to_owned());
            }
        }
        if self.sensors.skeleton_listen != new.sensors.skeleton_listen {
            changed.push("sensors.skeleton_listen".to_owned());
        }
        if self.sensors.depth_listen != new.sensors.depth_listen {
            changed.push("sensors.depth_listen".to_owned());
        }
        if self.sensors != new.sensors
            && (self.sensors.token != new.sensors.token
                || self.sensors.max_connections != new.sensors.max_connections
                || self.sensors.max_depth_frame_bytes != new.sensors.max_depth_frame_bytes
                || self.sensors.idle_timeout != new.sensors.idle_timeout)
        {
            changed.push("sensors".to_owned());
        }
        changed.extend(crate::tasks::sensors::config::restart_only_camera_changes(
            &self.cameras,
            &new.cameras,
        ));
        if self.state.dir != new.state.dir {
            changed.push("state.dir".to_owned());
        }
        if self.logging.format != new.logging.format {
            changed.push("logging.format".to_owned());
        }
        // The cell identity is on cellguard_build_info, an info metric fixed at start.
        if self.cell != new.cell {
            changed.push("cell".to_owned());
        }
        // Thread scheduling and memory locking are set up once, at start.
        if self.realtime != new.realtime {
            changed.push("realtime".to_owned());
        }
        changed
    }
}

/// `config_version`: absent reads as 1 (the first versioned format, which every file written
/// before the key existed follows). A newer version than this binary reads is refused, since
/// keys may have changed meaning; unknown-key problems then say which version they may come from.
fn validate_config_version(table: &toml::Table, problems: &mut Vec<ConfigProblem>) -> Option<u32> {
    use crate::build_info::{CONFIG_VERSION, VERSION};
    let Some(value) = table.get("config_version") else {
        return Some(1);
    };
    let Some(version) = value
        .as_integer()
        .and_then(|v| u32::try_from(v).ok())
        .filter(|v| *v >= 1)
    else {
        problems.push(ConfigProblem::new(
            "config_version",
            format!("must be an integer >= 1 (this cellguard reads 1..={CONFIG_VERSION})"),
        ));
        return None;
    };
    if version > CONFIG_VERSION {
        problems.push(ConfigProblem::new(
            "config_version",
            format!(
                "{version} is newer than this cellguard {VERSION} reads (up to {CONFIG_VERSION}): \
                 upgrade cellguard, or follow CHANGELOG.md \"Config changes\" back to {CONFIG_VERSION}"
            ),
        ));
        return None;
    }
    Some(version)
}

/// Keys of `table` that a newer config format introduced than the file declares: each is a
/// problem that names the version and release, so a file cannot silently claim an older
/// format (and pass an older cellguard's review) while relying on newer keys.
fn check_key_versions(
    table: &toml::Table,
    declared: u32,
    introduced: &[(&str, u32)],
    problems: &mut Vec<ConfigProblem>,
) {
    for (key, version) in introduced {
        if *version <= declared {
            continue;
        }
        let mut node = Some(table);
        let mut found = false;
        let parts: Vec<&str> = key.split('.').collect();
        for (i, part) in parts.iter().enumerate() {
            let Some(value) = node.and_then(|t| t.get(*part)) else {
                break;
            };
            if i + 1 == parts.len() {
                found = true;
            }
            node = value.as_table();
        }
        if found {
            let release = crate::build_info::release_of_config_version(*version)
                .map_or_else(String::new, |r| format!(" (cellguard {r})"));
            problems.push(ConfigProblem::new(
                *key,
                format!(
                    "introduced in config_version {version}{release}, but the file declares \
                     config_version = {declared}: raise it to {version}"
                ),
            ));
        }
    }
}

/// Adds to every unknown-key problem the hint that a newer config format than this binary's
/// may have introduced the key (the file declares one, or it is simply from a newer release).
fn annotate_unknown_keys(text_version: Option<i64>, problems: &mut [ConfigProblem]) {
    use crate::build_info::{CONFIG_VERSION, VERSION};
    let hint = match text_version {
        Some(v) if v > i64::from(CONFIG_VERSION) => format!(
            " (the file declares config_version {v}; this cellguard {VERSION} reads up to \
             {CONFIG_VERSION}, so the key was likely introduced in config_version {v})"
        ),
        _ => return,
    };
    for problem in problems.iter_mut() {
        if problem.message.contains("unknown field")
            || problem.message.starts_with("unknown section")
        {
            problem.message.push_str(&hint);
        }
    }
}

fn validate_cell(
    raw: &CellRaw,
    path: &str,
    problems: &mut Vec<ConfigProblem>,
) -> Option<CellConfig> {
    let id = raw.id.clone().unwrap_or_else(|| DEFAULT_CELL_ID.to_owned());
    let id_ok = !id.is_empty()
        && id.len() <= 64
        && id
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'));
    if !id_ok {
        problems.push(ConfigProblem::new(
            format!("{path}.id"),
            format!("{id:?}: 1 to 64 characters of A-Z a-z 0-9 - _ ."),
        ));
    }
    let mut labels = Vec::new();
    for (name, value) in raw.labels.iter().flatten() {
        let key = format!("{path}.labels.{name}");
        let name_ok = name
            .chars()
            .next()
            .is_some_and(|c| c.is_ascii_alphabetic() || c == '_')
            && name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
            && !name.starts_with("__");
        if !name_ok {
            problems.push(ConfigProblem::new(
                key,
                "not a Prometheus label name ([a-zA-Z_][a-zA-Z0-9_]*, no leading __)",
            ));
        } else if RESERVED_LABELS.contains(&name.as_str()) {
            problems.push(ConfigProblem::new(
                key,
                format!(
                    "reserved label name (used by cellguard or Prometheus: {})",
                    RESERVED_LABELS.join(", ")
                ),
            ));
        } else if value.len() > 128 {
            problems.push(ConfigProblem::new(key, "value longer than 128 characters"));
        } else {
            labels.push((name.clone(), value.clone()));
        }
    }
    if labels.len() > 8 {
        problems.push(ConfigProblem::new(
            format!("{path}.labels"),
            "at most 8 labels (each becomes a label on the info metrics)",
        ));
    }
    id_ok.then_some(CellConfig { id, labels })
}

/// RTDE period assumed when `robot.rtde_frequency_hz` is not set: a CB3's 125 Hz, the slower
/// of the controllers' maxima.
const DEFAULT_COMMAND_PERIOD_S: f64 = 1.0 / 125.0;

/// The oldest data the ISO law may act on, seconds: a camera frame can be as old as the
/// largest camera timeout when it is used, the robot state as old as its timeout, and the
/// command then takes one RTDE period to reach the robot.
pub fn worst_data_age_s(
    safety: &crate::core::config::SafetyConfig,
    cameras: &[crate::tasks::sensors::CameraConfig],
    robot: &crate::tasks::robot::RobotLinkConfig,
) -> f64 {
    let camera = cameras
        .iter()
        .map(|c| c.timeout.as_secs_f64())
        .fold(0.0, f64::max);
    let period = robot
        .rtde_frequency_hz
        .filter(|hz| *hz > 0.0)
        .map_or(DEFAULT_COMMAND_PERIOD_S, |hz| 1.0 / hz);
    camera + safety.robot_state_timeout.as_secs_f64() + period
}

/// Hazard: T_r shorter than the data the law acts on can be old, so S_p is computed for a
/// person who may already be closer by v_h times the difference (review m7).
fn check_reaction_time(
    safety: &crate::core::config::SafetyConfig,
    cameras: &[crate::tasks::sensors::CameraConfig],
    robot: &crate::tasks::robot::RobotLinkConfig,
    problems: &mut Vec<ConfigProblem>,
) {
    let crate::core::config::Law::Iso15066(iso) = &safety.law else {
        return;
    };
    let worst = worst_data_age_s(safety, cameras, robot);
    if iso.reaction_time_s + 1e-9 < worst {
        problems.push(ConfigProblem::new(
            "safety.iso15066.reaction_time_ms",
            format!(
                "{:.0} ms is shorter than the oldest data the config allows ({:.0} ms: the \
                 largest cameras timeout_ms + safety.robot_state_timeout_ms + one RTDE period)",
                iso.reaction_time_s * 1e3,
                (worst * 1e3).ceil()
            ),
        ));
    }
}

/// Deserializes `table[name]`, which must be present (its absence was already reported).
fn present_section<T: DeserializeOwned>(
    table: &toml::Table,
    name: &str,
    problems: &mut Vec<ConfigProblem>,
) -> Option<T> {
    let value = table.get(name)?.clone();
    deserialize_value(value, name, problems)
}

/// Deserializes `table[name]` (an absent optional section reads as an empty table, so that
/// the section's own defaults and "missing key" problems apply).
fn section<T: DeserializeOwned>(
    table: &toml::Table,
    name: &str,
    problems: &mut Vec<ConfigProblem>,
) -> Option<T> {
    let value = table
        .get(name)
        .cloned()
        .unwrap_or_else(|| toml::Value::Table(toml::Table::new()));
    deserialize_value(value, name, problems)
}

/// Deserializes one TOML value into `T`, turning a serde error into a problem whose key path is
/// `path` plus the inner path the error names.
pub fn deserialize_value<T: DeserializeOwned>(
    value: toml::Value,
    path: &str,
    problems: &mut Vec<ConfigProblem>,
) -> Option<T> {
    match value.try_into::<T>() {
        Ok(raw) => Some(raw),
        Err(err) => {
            problems.push(serde_problem(path, &err.to_string()));
            None
        }
    }
}

/// toml's value deserializer ends its message with "in `a.b`" when the error is nested.
fn serde_problem(path: &str, message: &str) -> ConfigProblem {
    let message = message.trim();
    if let Some((head, tail)) = message.rsplit_once("\nin `") {
        let inner = tail.trim_end_matches('`');
        let key_path = if path.is_empty() {
            inner.to_owned()
        } else {
            format!("{path}.{inner}")
        };
        return ConfigProblem::new(key_path, head.trim());
    }
    ConfigProblem::new(path, message)
}

fn syntax_problem(text: &str, err: &toml::de::Error) -> ConfigProblem {
    let location = err.span().map(|span| {
        let before = &text[..span.start.min(text.len())];
        let line = before.matches('\n').count() + 1;
        let column = before.rsplit('\n').next().map_or(0, str::len) + 1;
        format!("line {line}, column {column}")
    });
    ConfigProblem::new(
        location.unwrap_or_else(|| "(file)".to_owned()),
        format!("toml syntax: {}", err.message()),
    )
}

/// Hex sha256 of `bytes`.
pub fn sha256_hex(bytes: &[u8]) -> String {
    let digest = Sha256::digest(bytes);
    let mut out = String::with_capacity(64);
    for byte in digest {
        out.push_str(&format!("{byte:02x}"));
    }
    out
}

fn validate_http(
    raw: &HttpRaw,
    path: &str,
    problems: &mut Vec<ConfigProblem>,
) -> Option<HttpConfig> {
    let listen_text = raw.listen.as_deref().unwrap_or(DEFAULT_HTTP_LISTEN);
    let listen = match listen_text.parse::<SocketAddr>() {
        Ok(addr) => Some(addr),
        Err(_) => {
            problems.push(ConfigProblem::new(
                format!("{path}.listen"),
                format!("{listen_text:?} is not an ip:port address"),
            ));
            None
        }
    };
    let reset_token = match raw.reset_token.as_deref() {
        Some(token) if token.trim().is_empty() => {
            problems.push(ConfigProblem::new(
                format!("{path}.reset_token"),
                "empty token; remove the key to disable the token check",
            ));
            None
        }
        Some(token) if token.len() < 8 => {
            problems.push(ConfigProblem::new(
                format!("{path}.reset_token"),
                "token shorter than 8 characters",
            ));
            None
        }
        Some(token) => Some(token.to_owned()),
        None => None,
    };
    let listen = listen?;
    // Hazard (F9): anyone on the network acknowledging a stop. Off loopback the reset is only
    // as private as its token; `check-config` and `run` refuse the file (exit 64).
    if reset_token.is_none() && raw.reset_token.is_none() && !listen.ip().is_loopback() {
        problems.push(ConfigProblem::new(
            format!("{path}.reset_token"),
            format!(
                "required when listen ({listen}) is not a loopback address: without it anyone who reaches the port can acknowledge a stop"
            ),
        ));
    }
    Some(HttpConfig {
        listen,
        reset_token,
    })
}

fn validate_recording(
    raw: &RecordingRaw,
    path: &str,
    problems: &mut Vec<ConfigProblem>,
) -> Option<RecordingConfig> {
    let window = seconds_in(
        raw.window_s.unwrap_or(30.0),
        1.0,
        600.0,
        &format!("{path}.window_s"),
        problems,
    );
    let min_interval = seconds_in(
        raw.min_interval_s.unwrap_or(5.0),
        0.0,
        3600.0,
        &format!("{path}.min_interval_s"),
        problems,
    );
    let max_files = raw.max_files.unwrap_or(200);
    if max_files == 0 {
        problems.push(ConfigProblem::new(
            format!("{path}.max_files"),
            "must be at least 1 (set enabled = false to disable recordings)",
        ));
    }
    let dir = raw
        .dir
        .clone()
        .unwrap_or_else(|| PathBuf::from(DEFAULT_RECORDING_DIR));
    if dir.as_os_str().is_empty() {
        problems.push(ConfigProblem::new(format!("{path}.dir"), "empty path"));
    }
    Some(RecordingConfig {
        enabled: raw.enabled.unwrap_or(true),
        dir,
        window: window?,
        max_files,
        min_interval: min_interval?,
    })
}

fn validate_state(
    raw: &StateRaw,
    path: &str,
    problems: &mut Vec<ConfigProblem>,
) -> Option<StateConfig> {
    let dir = raw
        .dir
        .clone()
        .unwrap_or_else(|| PathBuf::from(DEFAULT_STATE_DIR));
    if dir.as_os_str().is_empty() {
        problems.push(ConfigProblem::new(format!("{path}.dir"), "empty path"));
        return None;
    }
    Some(StateConfig { dir })
}

fn validate_logging(
    raw: &LoggingRaw,
    path: &str,
    problems: &mut Vec<ConfigProblem>,
) -> Option<LoggingConfig> {
    let level = raw.level.clone().unwrap_or_else(|| "info".to_owned());
    if tracing_subscriber::EnvFilter::try_new(&level).is_err() {
        problems.push(ConfigProblem::new(
            format!("{path}.level"),
            format!("{level:?} is not a valid filter (e.g. \"info\" or \"info,cellguard=debug\")"),
        ));
        return None;
    }
    Some(LoggingConfig {
        level,
        format: raw.format.unwrap_or(LogFormat::Auto),
    })
}

/// A camera on the generic `points` set needs `[geometry.human] point_radius_m`: the set has no
/// bones, so that radius is all the body model there is.
fn points_need_a_radius(
    geometry: &GeometryConfig,
    cameras: &[CameraConfig],
    problems: &mut Vec<ConfigProblem>,
) {
    if geometry.human.point_radius_m.is_some() {
        return;
    }
    for (i, c) in cameras.iter().enumerate() {
        if c.joint_set() == crate::core::JointSet::Points {
            problems.push(ConfigProblem::new(
                "geometry.human.point_radius_m",
                format!(
                    "missing: cameras[{i}] ({}) uses joint_set = \"points\", whose points are spheres of this radius",
                    c.id
                ),
            ));
        }
    }
}

/// `[cameras.depth] clears_ghosts` needs `[sensors.pointcloud]`: without the pipeline no depth
/// frame reaches the core, so the key would promise what never happens.
fn clearing_needs_the_pipeline(
    sensors: &crate::tasks::sensors::SensorsConfig,
    cameras: &[CameraConfig],
    problems: &mut Vec<ConfigProblem>,
) {
    if sensors.pointcloud.is_some() {
        return;
    }
    for (i, c) in cameras.iter().enumerate() {
        if c.depth.clears_ghosts {
            problems.push(ConfigProblem::new(
                format!("cameras[{i}].depth.clears_ghosts"),
                "needs [sensors.pointcloud]: without it depth frames never reach the core",
            ));
        }
    }
}

/// What a valid config cannot do that its author may not expect, for `check-config`: a
/// camera whose joint set has no head or hands gives the pose stop nothing to evaluate; an
/// operator's slider that no longer caps cellguard's.
pub fn notes(config: &Config) -> Vec<String> {
    let mut out = Vec::new();
    if !config.robot.cap_at_pendant_slider {
        out.push(format!(
            "note: robot.cap_at_pendant_slider = false: cellguard commands up to max_speed_fraction = {} whatever the operator set on the pendant",
            config.robot.max_speed_fraction
        ));
    }
    for (i, c) in config.cameras.iter().enumerate() {
        let set = c.joint_set();
        if !set.has_pose_landmarks() {
            out.push(format!(
                "note: cameras[{i}] ({}) uses joint_set = \"{}\": no pose stop from this camera (the set has no head or hands); its points count for separation only",
                c.id,
                set.as_str()
            ));
        }
    }
    out
}

/// `cellguard check-config`.
pub fn run_check_cli(args: &CheckConfigArgs) -> anyhow::Result<Outcome> {
    let mut out = std::io::stdout().lock();
    match Config::load(&args.path) {
        Ok(config) => {
            writeln!(
                out,
                "{}: ok (sha256 {})",
                args.path.display(),
                config.sha256
            )?;
            for note in notes(&config) {
                writeln!(out, "{note}")?;
            }
            Ok(Outcome::Ok)
        }
        Err(err) => {
            let lines = err.problem_lines();
            for line in &lines {
                writeln!(out, "{line}")?;
            }
            Ok(Outcome::Usage(format!(
                "{}: {} problem(s)",
                args.path.display(),
                lines.len()
            )))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const EXAMPLE: &str = include_str!("../config/cellguard.toml");

    fn problems(text: &str) -> Vec<String> {
        match Config::from_toml_str(text) {
            Ok(_) => Vec::new(),
            Err(err) => err.problem_lines(),
        }
    }

    #[test]
    fn the_example_validates_and_composes_the_core_config() {
        let config =
            Config::from_toml_str(EXAMPLE).unwrap_or_else(|e| panic!("{:?}", e.problem_lines()));
        assert_eq!(config.sha256, sha256_hex(EXAMPLE.as_bytes()));
        assert_eq!(config.core.cameras.len(), config.cameras.len());
        assert_eq!(config.core.cameras[0].id, "cam0");
    }

    #[test]
    fn every_problem_is_reported_with_its_key_path() {
        let text = EXAMPLE
            .replace(
                "listen = \"127.0.0.1:9100\"",
                "listen = \"nonsense\"\nreset_token = \"short\"",
            )
            .replace("window_s = 30", "window_s = -1\nbogus = 1")
            + "\n[extra]\n";
        let lines = problems(&text);
        assert!(
            lines.iter().any(|l| l.starts_with("http.listen: ")),
            "{lines:?}"
        );
        assert!(
            lines.iter().any(|l| l.starts_with("http.reset_token: ")),
            "{lines:?}"
        );
        assert!(
            lines
                .iter()
                .any(|l| l.starts_with("recording: unknown field `bogus`")),
            "{lines:?}"
        );
        assert!(
            lines
                .iter()
                .any(|l| l.starts_with("extra: unknown section")),
            "{lines:?}"
        );
    }

    #[test]
    fn the_iso_law_refuses_a_reaction_time_shorter_than_the_oldest_data() {
        let iso = EXAMPLE.replace("law = \"zones\"", "law = \"iso15066\"");
        assert!(problems(&iso).is_empty(), "{:?}", problems(&iso));
        // 150 ms camera timeout + 100 ms robot state timeout + 2 ms at 500 Hz = 252 ms.
        let short = iso.replace("reaction_time_ms = 260", "reaction_time_ms = 251");
        let lines = problems(&short);
        assert!(
            lines
                .iter()
                .any(|l| l.starts_with("safety.iso15066.reaction_time_ms: 251 ms is shorter")),
            "{lines:?}"
        );
        assert!(
            problems(&iso.replace("reaction_time_ms = 260", "reaction_time_ms = 252")).is_empty()
        );
        // The zones law does not use T_r: the same value is accepted there.
        let zones = EXAMPLE.replace("reaction_time_ms = 260", "reaction_time_ms = 100");
        assert!(problems(&zones).is_empty(), "{:?}", problems(&zones));
    }

    #[test]
    fn nested_type_errors_name_the_inner_key() {
        let text = EXAMPLE.replace("window_s = 30", "window_s = \"thirty\"");
        let lines = problems(&text);
        assert!(
            lines.iter().any(|l| l.starts_with("recording.window_s: ")),
            "{lines:?}"
        );
    }

    #[test]
    fn missing_sections_are_named() {
        let lines = problems("");
        for section in ["robot", "safety", "geometry", "cameras"] {
            assert!(
                lines
                    .iter()
                    .any(|l| l == &format!("{section}: missing section")),
                "{lines:?}"
            );
        }
    }

    #[test]
    fn syntax_errors_carry_line_and_column() {
        let lines = problems("[http]\nlisten = \n");
        assert_eq!(lines.len(), 1, "{lines:?}");
        assert!(lines[0].starts_with("line 2, column"), "{lines:?}");
    }

    #[test]
    fn a_non_loopback_listen_needs_a_reset_token() {
        for listen in ["0.0.0.0:9100", "192.168.1.20:9100", "[::]:9100"] {
            let text = EXAMPLE.replace("127.0.0.1:9100", listen);
            let lines = problems(&text);
            assert!(
                lines
                    .iter()
                    .any(|l| l.starts_with("http.reset_token: required when listen")),
                "{listen}: {lines:?}"
            );
            let with_token = text.replace(
                "# reset_token = \"change-me-operator-token\"",
                "reset_token = \"a-long-operator-token\"",
            );
            assert_eq!(problems(&with_token), Vec::<String>::new(), "{listen}");
        }
        let loopback = EXAMPLE.replace("127.0.0.1:9100", "[::1]:9100");
        assert_eq!(problems(&loopback), Vec::<String>::new());
    }

    #[test]
    fn restart_only_keys_are_reported() {
        let old =
            Config::from_toml_str(EXAMPLE).unwrap_or_else(|e| panic!("{:?}", e.problem_lines()));
        let text = EXAMPLE
            .replace("127.0.0.1:9100", "127.0.0.1:9200")
            .replace("level = \"info\"", "level = \"debug\"");
        let new =
            Config::from_toml_str(&text).unwrap_or_else(|e| panic!("{:?}", e.problem_lines()));
        assert_eq!(
            old.restart_only_changes(&new),
            vec!["http.listen".to_owned()]
        );
    }

    #[test]
    fn camera_pose_units_and_clock_are_restart_only() {
        // Review F11: a saved pose typo would move everyone that camera sees at once.
        let old =
            Config::from_toml_str(EXAMPLE).unwrap_or_else(|e| panic!("{:?}", e.problem_lines()));
        let text = EXAMPLE
            .replace("x_m = 3.0", "x_m = 4.0")
            .replace("clock = \"synchronized\"", "clock = \"unsynchronized\"")
            .replace("timeout_ms = 150", "timeout_ms = 120");
        let new =
            Config::from_toml_str(&text).unwrap_or_else(|e| panic!("{:?}", e.problem_lines()));
        assert_eq!(
            old.restart_only_changes(&new),
            vec![
                "cameras[cam0] pose / units / joint_set".to_owned(),
                "cameras[cam0].clock".to_owned()
            ]
        );
        // What the sensors task gets on reload: the running pose and clock, the new timeout.
        let applied = crate::tasks::sensors::config::keep_restart_only(&old.cameras, &new.cameras);
        assert_eq!(applied[0].spec, old.cameras[0].spec);
        assert_eq!(applied[0].clock, old.cameras[0].clock);
        assert_eq!(applied[0].timeout, new.cameras[0].timeout);
        assert_ne!(new.cameras[0].spec, old.cameras[0].spec);
    }

    #[test]
    fn cell_identity_is_read_and_checked() {
        let config =
            Config::from_toml_str(EXAMPLE).unwrap_or_else(|e| panic!("{:?}", e.problem_lines()));
        assert_eq!(config.cell.id, "cell-01");
        assert_eq!(config.config_version, 1);
        let text = EXAMPLE.replace(
            "id = \"cell-01\"",
            "id = \"press 7\"\nlabels = { line = \"B\", job = \"x\", \"9bad\" = \"y\" }",
        );
        let lines = problems(&text);
        for prefix in [
            "cell.id: ",
            "cell.labels.job: reserved",
            "cell.labels.9bad: not a",
        ] {
            assert!(
                lines.iter().any(|l| l.starts_with(prefix)),
                "{prefix}: {lines:?}"
            );
        }
        let text = EXAMPLE.replace(
            "id = \"cell-01\"",
            "labels = { site = \"p2\", line = \"B\" }",
        );
        let config =
            Config::from_toml_str(&text).unwrap_or_else(|e| panic!("{:?}", e.problem_lines()));
        assert_eq!(config.cell.id, DEFAULT_CELL_ID);
        assert_eq!(
            config.cell.labels,
            vec![
                ("line".to_owned(), "B".to_owned()),
                ("site".to_owned(), "p2".to_owned())
            ]
        );
    }

    #[test]
    fn cell_changes_need_a_restart() {
        let old =
            Config::from_toml_str(EXAMPLE).unwrap_or_else(|e| panic!("{:?}", e.problem_lines()));
        let new = Config::from_toml_str(&EXAMPLE.replace("cell-01", "cell-02"))
            .unwrap_or_else(|e| panic!("{:?}", e.problem_lines()));
        assert_eq!(old.restart_only_changes(&new), vec!["cell".to_owned()]);
    }

    #[test]
    fn a_newer_config_version_is_refused_and_unknown_keys_name_it() {
        let newer = crate::build_info::CONFIG_VERSION + 1;
        let text = EXAMPLE
            .replace("config_version = 1", &format!("config_version = {newer}"))
            .replace("window_s = 30", "window_s = 30\nrotate_daily = true");
        let lines = problems(&text);
        assert!(
            lines
                .iter()
                .any(|l| l.starts_with(&format!("config_version: {newer} is newer"))),
            "{lines:?}"
        );
        let unknown = lines
            .iter()
            .find(|l| l.starts_with("recording: unknown field `rotate_daily`"))
            .unwrap_or_else(|| panic!("{lines:?}"));
        assert!(
            unknown.contains(&format!("likely introduced in config_version {newer}")),
            "{unknown}"
        );
        // Without a newer declared version an unknown key is just unknown (a typo).
        let lines = problems(&EXAMPLE.replace("window_s = 30", "window_s = 30\nrotate_daily = 1"));
        assert!(
            lines
                .iter()
                .any(|l| l.starts_with("recording: unknown field") && !l.contains("introduced")),
            "{lines:?}"
        );
        for bad in ["0", "\"1\"", "-3", "1.5"] {
            let lines = problems(
                &EXAMPLE.replace("config_version = 1", &format!("config_version = {bad}")),
            );
            assert!(
                lines
                    .iter()
                    .any(|l| l.starts_with("config_version: must be an integer")),
                "{bad}: {lines:?}"
            );
        }
        let lines = problems(&EXAMPLE.replace("config_version = 1", ""));
        assert!(
            lines.is_empty(),
            "absent config_version reads as 1: {lines:?}"
        );
    }

    #[test]
    fn keys_newer_than_the_declared_version_name_the_version_that_introduced_them() {
        let table: toml::Table = toml::from_str(EXAMPLE).unwrap_or_else(|e| panic!("{e}"));
        let mut found = Vec::new();
        check_key_versions(
            &table,
            1,
            &[
                ("cell", 2),
                ("recording.window_s", 3),
                ("recording.not_there", 2),
                ("http.listen", 1),
            ],
            &mut found,
        );
        let lines: Vec<String> = found.iter().map(ToString::to_string).collect();
        assert_eq!(lines.len(), 2, "{lines:?}");
        assert!(
            lines[0].starts_with("cell: introduced in config_version 2"),
            "{lines:?}"
        );
        assert!(
            lines[1].starts_with("recording.window_s: introduced in config_version 3")
                && lines[1].ends_with("raise it to 3"),
            "{lines:?}"
        );
        let mut none = Vec::new();
        check_key_versions(
            &table,
            3,
            &[("cell", 2), ("recording.window_s", 3)],
            &mut none,
        );
        assert!(none.is_empty(), "{none:?}");
    }

    #[test]
    fn a_points_camera_needs_a_point_radius_and_is_noted_as_without_pose_stop() {
        let points = EXAMPLE.replacen("joint_set = \"kinect_v2_25\"", "joint_set = \"points\"", 1);
        assert_ne!(points, EXAMPLE);
        let p = problems(&points);
        assert!(
            p.iter()
                .any(|l| l.contains("geometry.human.point_radius_m") && l.contains("points")),
            "{p:?}"
        );
        let with_radius = points.replacen(
            "[geometry.human]",
            "[geometry.human]\npoint_radius_m = 0.25",
            1,
        );
        let config = Config::from_toml_str(&with_radius)
            .unwrap_or_else(|e| panic!("{:?}", e.problem_lines()));
        assert_eq!(config.geometry.human.point_radius_m, Some(0.25));
        let said = notes(&config);
        assert_eq!(said.len(), 1, "{said:?}");
        assert!(said[0].contains("no pose stop"), "{said:?}");
        // The anatomical sets need no radius and get no note.
        for set in ["mediapipe_33", "coco_17", "k4abt_32"] {
            let text = EXAMPLE.replacen(
                "joint_set = \"kinect_v2_25\"",
                &format!("joint_set = \"{set}\""),
                1,
            );
            let config =
                Config::from_toml_str(&text).unwrap_or_else(|e| panic!("{:?}", e.problem_lines()));
            assert!(notes(&config).is_empty());
        }
        let bad = with_radius.replace("point_radius_m = 0.25", "point_radius_m = -1.0");
        assert!(problems(&bad).iter().any(|l| l.contains("point_radius_m")),);
    }

    #[test]
    fn a_camera_clearing_ghosts_needs_the_point_cloud_pipeline() {
        let clearing = EXAMPLE.replacen(
            "[cameras.pose]",
            "[cameras.depth]\nclears_ghosts = true\n\n[cameras.pose]",
            1,
        );
        assert_ne!(clearing, EXAMPLE);
        let p = problems(&clearing);
        assert!(
            p.iter()
                .any(|l| l.contains("cameras[0].depth.clears_ghosts") && l.contains("pointcloud")),
            "{p:?}"
        );
        let with_pipeline = clearing.replacen(
            "# [sensors.pointcloud]",
            "[sensors.pointcloud]\ncrop_min_m = [-3.0, -3.0, 0.05]\ncrop_max_m = [3.0, 3.0, 2.5]\nvoxel_m = 0.05\nmin_neighbors = 3\nself_filter_margin_m = 0.05",
            1,
        );
        let config = Config::from_toml_str(&with_pipeline)
            .unwrap_or_else(|e| panic!("{:?}", e.problem_lines()));
        assert!(config.cameras[0].depth.clears_ghosts);
        let config =
            Config::from_toml_str(EXAMPLE).unwrap_or_else(|e| panic!("{:?}", e.problem_lines()));
        assert!(!config.cameras[0].depth.clears_ghosts, "off by default");
    }
}
