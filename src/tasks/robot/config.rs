//! The `[robot]` config section: `RobotLinkConfigRaw` as written, validated into
//! `RobotLinkConfig` with every problem reported at its key path. Safety-relevant values
//! (watchdog frequency, heartbeat register, task speeds) have no defaults; operational knobs do.

use std::time::Duration;

use serde::Deserialize;

use crate::config_problem::{ConfigProblem, in_zero_to, required};
use crate::kinematics::RobotModel;

/// Standard dashboard port.
pub const DEFAULT_DASHBOARD_PORT: u16 = 29999;
/// Standard secondary port, where cellguard sends its URScript programs.
pub const DEFAULT_SCRIPT_PORT: u16 = 30002;
/// Standard RTDE port.
pub const DEFAULT_RTDE_PORT: u16 = 30004;

/// `[robot]` as written.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotLinkConfigRaw {
    /// `host`: controller address.
    pub host: Option<String>,
    /// `model`: UR model name.
    pub model: Option<String>,
    /// `controller_major`: the controller's major version (3 CB3, 5 e-Series, 10 PolyScope X);
    /// compared at connect when given.
    pub controller_major: Option<i64>,
    /// `tcp_offset_m`: the TCP on the flange as set on the pendant, `[x, y, z]` (default the
    /// flange); FK(q) with it must match `actual_TCP_pose` within 5 mm.
    pub tcp_offset_m: Option<Vec<f64>>,
    /// `port_base`: N dashboard, N+2 script (secondary), N+4 RTDE (sim-robot's `--port-base`).
    pub port_base: Option<u16>,
    /// `rtde_port` (default 30004 or port_base+4).
    pub rtde_port: Option<u16>,
    /// `dashboard_port` (default 29999 or port_base).
    pub dashboard_port: Option<u16>,
    /// `script_port` (default 30002 or port_base+2).
    pub script_port: Option<u16>,
    /// `control_style`: `"task"` or `"supervise"`.
    pub control_style: Option<String>,
    /// `rtde_frequency_hz`: default 125 for a CB3, 500 for an e-Series.
    pub rtde_frequency_hz: Option<f64>,
    /// `heartbeat_register`: N of `input_int_register_N` (24..47).
    pub heartbeat_register: Option<i64>,
    /// `watchdog_min_frequency_hz`: the controller stops cellguard's program below this heartbeat rate.
    pub watchdog_min_frequency_hz: Option<f64>,
    /// `watchdog_action`: `"stop"` (default) or `"pause"`.
    pub watchdog_action: Option<String>,
    /// `supervise_stop`: how supervise style stops: `"pause"` (dashboard, default) or `"stopj"`.
    pub supervise_stop: Option<String>,
    /// `stop_signal_output`: a standard digital output held high while cellguard stops the robot.
    pub stop_signal_output: Option<i64>,
    /// `permit_output`: a standard digital output pulsed while cellguard allows motion, steady
    /// while it stops (for a timing relay or safety PLC).
    pub permit_output: Option<i64>,
    /// `permit_pulse_hz`: the permit output's pulse rate (default 10).
    pub permit_pulse_hz: Option<f64>,
    /// `max_speed_fraction`: cellguard never commands a higher slider (default 1.0).
    pub max_speed_fraction: Option<f64>,
    /// `cap_at_pendant_slider`: read the operator's slider before taking the mask and never
    /// command more than it (default true).
    pub cap_at_pendant_slider: Option<bool>,
    /// `connect_timeout_ms` (default 2000).
    pub connect_timeout_ms: Option<u64>,
    /// `link_timeout_ms`: no RTDE data for this long drops the link (default 500).
    pub link_timeout_ms: Option<u64>,
    /// `reconnect_backoff_max_ms` (default 2000; the backoff starts at 100 ms and doubles).
    pub reconnect_backoff_max_ms: Option<u64>,
    /// `stop_escalation`: the rungs climbed when a stop does not take effect, in order
    /// (`"style"`, `"stopj"`, `"dashboard_stop"`; default all three).
    pub stop_escalation: Option<Vec<String>>,
    /// `[robot.task]`: the waypoint cycle of the task style.
    pub task: Option<TaskConfigRaw>,
    /// `[robot.reset_input]`: the physical reset button, a robot digital input.
    pub reset_input: Option<ResetInputRaw>,
}

/// `[robot.reset_input]` as written.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ResetInputRaw {
    /// `bank`: `"standard"` (DI0-7), `"configurable"` (CI0-7) or `"tool"` (TI0-1).
    pub bank: Option<String>,
    /// `index`: the input's number within its bank.
    pub index: Option<i64>,
}

/// The robot's digital input banks, as `actual_digital_input_bits` lays them out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DigitalInputBank {
    /// DI0-7: bits 0-7.
    Standard,
    /// CI0-7: bits 8-15.
    Configurable,
    /// TI0-1 on the tool flange: bits 16-17.
    Tool,
}

impl DigitalInputBank {
    /// The config and URScript name (`get_standard_digital_in`, ...).
    pub fn as_str(self) -> &'static str {
        match self {
            DigitalInputBank::Standard => "standard",
            DigitalInputBank::Configurable => "configurable",
            DigitalInputBank::Tool => "tool",
        }
    }

    /// How many inputs the bank has.
    pub fn count(self) -> u8 {
        match self {
            DigitalInputBank::Standard | DigitalInputBank::Configurable => 8,
            DigitalInputBank::Tool => 2,
        }
    }

    fn first_bit(self) -> u8 {
        match self {
            DigitalInputBank::Standard => 0,
            DigitalInputBank::Configurable => 8,
            DigitalInputBank::Tool => 16,
        }
    }
}

/// The validated `[robot.reset_input]`: one digital input, high while the button is pressed
/// (a normally open button; a broken wire then never gives a reset).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ResetInput {
    /// The bank.
    pub bank: DigitalInputBank,
    /// Input number within the bank.
    pub index: u8,
}

impl ResetInput {
    /// The input's bit in `actual_digital_input_bits`.
    pub fn bit(&self) -> u8 {
        self.bank.first_bit() + self.index
    }

    /// Whether the button is pressed in this `actual_digital_input_bits` word.
    pub fn pressed(&self, bits: u64) -> bool {
        (bits >> self.bit()) & 1 == 1
    }

    /// The URScript name, e.g. `standard_digital_in[3]` (logs, the reset's source).
    pub fn name(&self) -> String {
        format!("{}_digital_in[{}]", self.bank.as_str(), self.index)
    }
}

/// Validates `[robot.reset_input]` (both keys required).
fn validate_reset_input(
    raw: &ResetInputRaw,
    path: &str,
    problems: &mut Vec<ConfigProblem>,
) -> Option<ResetInput> {
    let key = |k: &str| format!("{path}.{k}");
    let bank = match raw.bank.as_deref() {
        Some("standard") => Some(DigitalInputBank::Standard),
        Some("configurable") => Some(DigitalInputBank::Configurable),
        Some("tool") => Some(DigitalInputBank::Tool),
        Some(other) => {
            problems.push(ConfigProblem::new(
                key("bank"),
                format!("{other:?}: expected \"standard\", \"configurable\" or \"tool\""),
            ));
            None
        }
        None => {
            problems.push(ConfigProblem::new(
                key("bank"),
                "missing (\"standard\", \"configurable\" or \"tool\")",
            ));
            None
        }
    };
    let bank = bank?;
    match raw.index {
        Some(n) if (0..i64::from(bank.count())).contains(&n) => Some(ResetInput {
            bank,
            index: n as u8,
        }),
        Some(_) => {
            problems.push(ConfigProblem::new(
                key("index"),
                format!(
                    "must be 0..{} for the {} inputs",
                    bank.count() - 1,
                    bank.as_str()
                ),
            ));
            None
        }
        None => {
            problems.push(ConfigProblem::new(key("index"), "missing"));
            None
        }
    }
}

/// `[robot.task]` as written.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskConfigRaw {
    /// `waypoints_deg`: joint-space waypoints, degrees, six per waypoint; the cycle loops.
    pub waypoints_deg: Option<Vec<Vec<f64>>>,
    /// `joint_speed_deg_s`: leading-axis speed of every `movej`.
    pub joint_speed_deg_s: Option<f64>,
    /// `joint_acceleration_deg_s2`: leading-axis acceleration of every `movej`.
    pub joint_acceleration_deg_s2: Option<f64>,
}

/// The validated `[robot]` section.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotLinkConfig {
    /// Controller host name or address.
    pub host: String,
    /// Model name (validated against the kinematics table).
    pub model: String,
    /// The controller major version the config expects (`None`: not compared).
    pub controller_major: Option<u32>,
    /// The TCP offset on the flange, m (the pendant's TCP position).
    pub tcp_offset_m: [f64; 3],
    /// RTDE port.
    pub rtde_port: u16,
    /// Dashboard port.
    pub dashboard_port: u16,
    /// Script port (URScript programs).
    pub script_port: u16,
    /// Task or supervise.
    pub control: ControlStyle,
    /// Requested RTDE output frequency; `None` = the controller's maximum.
    pub rtde_frequency_hz: Option<f64>,
    /// `input_int_register_N` used as heartbeat.
    pub heartbeat_register: u8,
    /// Watchdog minimum frequency.
    pub watchdog_min_frequency_hz: f64,
    /// What the controller does when the heartbeat stops.
    pub watchdog_action: WatchdogAction,
    /// Standard digital output held high while stopped.
    pub stop_signal_output: Option<u8>,
    /// Standard digital output pulsed while motion is allowed, and its rate.
    pub permit_output: Option<PermitOutput>,
    /// The highest slider cellguard commands (`max_speed_fraction`).
    pub max_speed_fraction: f64,
    /// Whether the operator's slider, as read at the first connect before cellguard takes the
    /// mask, caps every slider cellguard commands (`cap_at_pendant_slider`).
    pub cap_at_pendant_slider: bool,
    /// The slider every stop drives to and holds (`[safety] min_speed_fraction`, filled in by
    /// `Config`): a second channel beside the stop command.
    pub floor_speed_fraction: f64,
    /// TCP connect timeout.
    pub connect_timeout: Duration,
    /// No data for this long drops the link.
    pub link_timeout: Duration,
    /// Upper bound of the reconnect backoff.
    pub reconnect_backoff_max: Duration,
    /// The physical reset button, when one is wired to a robot input.
    pub reset_input: Option<ResetInput>,
    /// The stop escalation ladder (`stop_escalation`), in order; never empty once validated.
    pub stop_escalation: Vec<Escalation>,
}

/// One rung of the stop escalation ladder (`docs/robot-link.md` "What cellguard verifies").
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Escalation {
    /// `"style"`: the style's own stop channel again (dashboard `pause` in supervise style
    /// with `supervise_stop = "pause"`, else a `stopj` program).
    Style,
    /// `"stopj"`: a `stopj(a)` program on the script port (replaces any program).
    Stopj,
    /// `"dashboard_stop"`: dashboard `stop` (ends whatever program runs; where no dashboard
    /// server answers, task style sends `stopj` again).
    DashboardStop,
}

impl Escalation {
    /// The config name.
    pub fn as_str(self) -> &'static str {
        match self {
            Escalation::Style => "style",
            Escalation::Stopj => "stopj",
            Escalation::DashboardStop => "dashboard_stop",
        }
    }

    /// By config name.
    pub fn from_name(name: &str) -> Option<Escalation> {
        [
            Escalation::Style,
            Escalation::Stopj,
            Escalation::DashboardStop,
        ]
        .into_iter()
        .find(|e| e.as_str() == name)
    }
}

/// The default ladder: the style's channel, a `stopj` program, dashboard `stop`; after the
/// last rung the rungs after the first repeat while the arm keeps moving.
pub const DEFAULT_ESCALATION_LADDER: [Escalation; 3] = [
    Escalation::Style,
    Escalation::Stopj,
    Escalation::DashboardStop,
];

impl RobotLinkConfig {
    /// The heartbeat register's RTDE name.
    pub fn heartbeat_input(&self) -> String {
        format!("input_int_register_{}", self.heartbeat_register)
    }

    /// A config for a controller at `host` with the ports of `sim-robot --port-base N`
    /// (tests and the demo).
    pub fn for_sim(host: &str, port_base: u16, control: ControlStyle) -> RobotLinkConfig {
        RobotLinkConfig {
            host: host.to_owned(),
            model: "ur10".to_owned(),
            controller_major: None,
            tcp_offset_m: [0.0; 3],
            rtde_port: port_base.saturating_add(4),
            dashboard_port: port_base,
            script_port: port_base.saturating_add(2),
            control,
            rtde_frequency_hz: None,
            heartbeat_register: 24,
            watchdog_min_frequency_hz: 10.0,
            watchdog_action: WatchdogAction::Stop,
            stop_signal_output: None,
            permit_output: None,
            max_speed_fraction: 1.0,
            cap_at_pendant_slider: true,
            floor_speed_fraction: 0.05,
            connect_timeout: Duration::from_secs(2),
            link_timeout: Duration::from_millis(500),
            reconnect_backoff_max: Duration::from_secs(2),
            reset_input: None,
            stop_escalation: DEFAULT_ESCALATION_LADDER.to_vec(),
        }
    }
}

/// The two control styles (`docs/robot-link.md`).
#[derive(Debug, Clone, PartialEq)]
pub enum ControlStyle {
    /// cellguard runs the cell's waypoint cycle with `movej` programs.
    Task(TaskConfig),
    /// A pendant program runs; cellguard scales the slider, stops and resumes it.
    Supervise {
        /// How to stop.
        stop: SuperviseStop,
    },
}

/// How supervise style stops the pendant program.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SuperviseStop {
    /// Dashboard `pause`; `play` resumes where it paused.
    Pause,
    /// A `stopj(a)` program (replaces the pendant program; `play` restarts it from the top).
    Stopj,
}

/// The task style's waypoint cycle.
#[derive(Debug, Clone, PartialEq)]
pub struct TaskConfig {
    /// Waypoints, radians.
    pub waypoints: Vec<[f64; 6]>,
    /// Leading-axis speed, rad/s.
    pub joint_speed_rad_s: f64,
    /// Leading-axis acceleration, rad/s².
    pub joint_acceleration_rad_s2: f64,
}

/// `rtde_set_watchdog` action.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WatchdogAction {
    /// `"stop"`.
    Stop,
    /// `"pause"`.
    Pause,
}

impl WatchdogAction {
    /// The URScript string.
    pub fn as_str(self) -> &'static str {
        match self {
            WatchdogAction::Stop => "stop",
            WatchdogAction::Pause => "pause",
        }
    }
}

/// Highest heartbeat watchdog frequency accepted: the heartbeat is sent at up to 125 Hz, and
/// the watchdog needs a margin of at least two heartbeats.
pub const MAX_WATCHDOG_FREQUENCY_HZ: f64 = 50.0;
/// Lowest `watchdog_min_frequency_hz`: a dead-man slower than 200 ms is not one.
pub const MIN_WATCHDOG_FREQUENCY_HZ: f64 = 5.0;

/// A required value in `(0, max]`.
fn positive(
    value: Option<f64>,
    path: String,
    max: f64,
    problems: &mut Vec<ConfigProblem>,
) -> Option<f64> {
    let v = required(
        value,
        &path,
        "missing (no default for a safety limit)",
        problems,
    )?;
    in_zero_to(v, max, &path, problems)
}

/// Validates `[robot]`; pushes every problem with its full key path.
pub fn validate(
    raw: &RobotLinkConfigRaw,
    path: &str,
    problems: &mut Vec<ConfigProblem>,
) -> Option<RobotLinkConfig> {
    let start = problems.len();
    let key = |k: &str| format!("{path}.{k}");
    let host = match raw.host.as_deref().map(str::trim) {
        Some(h) if !h.is_empty() => h.to_owned(),
        Some(_) => {
            problems.push(ConfigProblem::new(key("host"), "must not be empty"));
            String::new()
        }
        None => {
            problems.push(ConfigProblem::new(key("host"), "missing"));
            String::new()
        }
    };
    let model = match raw.model.as_deref() {
        Some(m) if RobotModel::by_name(m).is_some() => m.to_owned(),
        Some(m) => {
            problems.push(ConfigProblem::new(
                key("model"),
                format!("unknown model {m:?}"),
            ));
            String::new()
        }
        None => {
            problems.push(ConfigProblem::new(key("model"), "missing"));
            String::new()
        }
    };
    let controller_major = match raw.controller_major {
        None => None,
        Some(m)
            if super::identity::CONTROLLER_MAJORS
                .iter()
                .any(|k| i64::from(*k) == m) =>
        {
            u32::try_from(m).ok()
        }
        Some(_) => {
            problems.push(ConfigProblem::new(
                key("controller_major"),
                "must be 3 (CB3), 5 (e-Series) or 10 (PolyScope X)",
            ));
            None
        }
    };
    let tcp_offset_m = match raw.tcp_offset_m.as_deref() {
        None => [0.0; 3],
        Some(&[x, y, z]) if [x, y, z].iter().all(|v| v.is_finite() && v.abs() <= 2.0) => [x, y, z],
        Some(_) => {
            problems.push(ConfigProblem::new(
                key("tcp_offset_m"),
                "must be [x, y, z] in metres, each within 2 m of the flange",
            ));
            [0.0; 3]
        }
    };
    let base = |offset: u16, standard: u16| {
        raw.port_base
            .map_or(Some(standard), |b| b.checked_add(offset))
    };
    let mut port = |explicit: Option<u16>, offset: u16, standard: u16, name: &str| -> u16 {
        match explicit.or_else(|| base(offset, standard)) {
            Some(0) | None => {
                problems.push(ConfigProblem::new(
                    key(name),
                    "must be a port number 1..65535",
                ));
                0
            }
            Some(p) => p,
        }
    };
    let rtde_port = port(raw.rtde_port, 4, DEFAULT_RTDE_PORT, "rtde_port");
    let dashboard_port = port(
        raw.dashboard_port,
        0,
        DEFAULT_DASHBOARD_PORT,
        "dashboard_port",
    );
    let script_port = port(raw.script_port, 2, DEFAULT_SCRIPT_PORT, "script_port");

    let rtde_frequency_hz = match raw.rtde_frequency_hz {
        Some(f) if !(f.is_finite() && f > 0.0 && f <= 500.0) => {
            problems.push(ConfigProblem::new(
                key("rtde_frequency_hz"),
                "must be in (0, 500]",
            ));
            None
        }
        f => f,
    };
    let heartbeat_register = match raw.heartbeat_register {
        None => {
            problems.push(ConfigProblem::new(
                key("heartbeat_register"),
                "missing (input_int_register number 24..47)",
            ));
            0
        }
        Some(n @ 24..=47) => n as u8,
        Some(_) => {
            problems.push(ConfigProblem::new(
                key("heartbeat_register"),
                "must be 24..47 (the input_int_register range for external RTDE clients)",
            ));
            0
        }
    };
    let watchdog_min_frequency_hz = positive(
        raw.watchdog_min_frequency_hz,
        key("watchdog_min_frequency_hz"),
        MAX_WATCHDOG_FREQUENCY_HZ,
        problems,
    );
    let watchdog_min_frequency_hz = match watchdog_min_frequency_hz {
        Some(f) if f < MIN_WATCHDOG_FREQUENCY_HZ => {
            problems.push(ConfigProblem::new(
                key("watchdog_min_frequency_hz"),
                format!(
                    "{f} Hz is too slow: at least {MIN_WATCHDOG_FREQUENCY_HZ} Hz (a dead-man slower than 200 ms is not one)"
                ),
            ));
            None
        }
        f => f,
    };
    let max_speed_fraction = match raw.max_speed_fraction {
        None => 1.0,
        Some(f) if f.is_finite() && f > 0.0 && f <= 1.0 => f,
        Some(_) => {
            problems.push(ConfigProblem::new(
                key("max_speed_fraction"),
                "must be in (0, 1]",
            ));
            1.0
        }
    };
    let watchdog_action = match raw.watchdog_action.as_deref() {
        None | Some("stop") => WatchdogAction::Stop,
        Some("pause") => WatchdogAction::Pause,
        Some(other) => {
            problems.push(ConfigProblem::new(
                key("watchdog_action"),
                format!("{other:?}: expected \"stop\" or \"pause\""),
            ));
            WatchdogAction::Stop
        }
    };
    let stop_signal_output = match raw.stop_signal_output {
        None => None,
        Some(n @ 0..=7) => Some(n as u8),
        Some(_) => {
            problems.push(ConfigProblem::new(
                key("stop_signal_output"),
                "must be a standard digital output 0..7",
            ));
            None
        }
    };
    let permit_output = validate_permit(raw, stop_signal_output, path, problems);
    let control = match raw.control_style.as_deref() {
        Some("task") => {
            if raw.supervise_stop.is_some() {
                problems.push(ConfigProblem::new(
                    key("supervise_stop"),
                    "only applies to control_style = \"supervise\"",
                ));
            }
            validate_task(raw.task.as_ref(), &key("task"), problems).map(ControlStyle::Task)
        }
        Some("supervise") => {
            if raw.task.is_some() {
                problems.push(ConfigProblem::new(
                    key("task"),
                    "only applies to control_style = \"task\"",
                ));
            }
            let stop = match raw.supervise_stop.as_deref() {
                None | Some("pause") => SuperviseStop::Pause,
                Some("stopj") => SuperviseStop::Stopj,
                Some(other) => {
                    problems.push(ConfigProblem::new(
                        key("supervise_stop"),
                        format!("{other:?}: expected \"pause\" or \"stopj\""),
                    ));
                    SuperviseStop::Pause
                }
            };
            Some(ControlStyle::Supervise { stop })
        }
        Some(other) => {
            problems.push(ConfigProblem::new(
                key("control_style"),
                format!("{other:?}: expected \"task\" or \"supervise\""),
            ));
            None
        }
        None => {
            problems.push(ConfigProblem::new(
                key("control_style"),
                "missing (\"task\" or \"supervise\")",
            ));
            None
        }
    };
    let ms =
        |v: Option<u64>, default: u64, name: &str, problems: &mut Vec<ConfigProblem>| -> Duration {
            let v = v.unwrap_or(default);
            if v == 0 || v > 600_000 {
                problems.push(ConfigProblem::new(key(name), "must be 1..600000 ms"));
            }
            Duration::from_millis(v)
        };
    let connect_timeout = ms(raw.connect_timeout_ms, 2000, "connect_timeout_ms", problems);
    let link_timeout = ms(raw.link_timeout_ms, 500, "link_timeout_ms", problems);
    let reconnect_backoff_max = ms(
        raw.reconnect_backoff_max_ms,
        2000,
        "reconnect_backoff_max_ms",
        problems,
    );
    let reset_input = raw
        .reset_input
        .as_ref()
        .and_then(|r| validate_reset_input(r, &key("reset_input"), problems));
    let stop_escalation = match &raw.stop_escalation {
        None => DEFAULT_ESCALATION_LADDER.to_vec(),
        Some(names) => validate_ladder(names, &key("stop_escalation"), problems),
    };

    if problems.len() != start {
        return None;
    }
    Some(RobotLinkConfig {
        host,
        model,
        controller_major,
        tcp_offset_m,
        rtde_port,
        dashboard_port,
        script_port,
        control: control?,
        rtde_frequency_hz,
        heartbeat_register,
        watchdog_min_frequency_hz: watchdog_min_frequency_hz?,
        watchdog_action,
        stop_signal_output,
        permit_output,
        max_speed_fraction,
        cap_at_pendant_slider: raw.cap_at_pendant_slider.unwrap_or(true),
        // Filled in from `[safety] min_speed_fraction` by `Config`.
        floor_speed_fraction: 0.0,
        connect_timeout,
        link_timeout,
        reconnect_backoff_max,
        reset_input,
        stop_escalation,
    })
}

/// Default pulse rate of the permit output, Hz: a 50 ms half period, well inside what a
/// timing relay or a PLC input filter resolves, and a dozen heartbeat writes per half period.
pub const DEFAULT_PERMIT_PULSE_HZ: f64 = 10.0;
/// Fastest permit pulse, Hz: a half period of 10 ms still spans an input package written
/// every 8 ms (`HEARTBEAT_SPACING`).
pub const MAX_PERMIT_PULSE_HZ: f64 = 50.0;

/// The permit output: a standard digital output cellguard toggles from the heartbeat loop
/// while the core allows motion; steady (low) means stop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PermitOutput {
    /// Standard digital output 0..7.
    pub index: u8,
    /// Pulse rate, Hz (one high and one low half per period).
    pub pulse_hz: f64,
}

fn validate_permit(
    raw: &RobotLinkConfigRaw,
    stop_signal_output: Option<u8>,
    path: &str,
    problems: &mut Vec<ConfigProblem>,
) -> Option<PermitOutput> {
    let key = |k: &str| format!("{path}.{k}");
    let Some(n) = raw.permit_output else {
        if raw.permit_pulse_hz.is_some() {
            problems.push(ConfigProblem::new(
                key("permit_pulse_hz"),
                "only applies with permit_output",
            ));
        }
        return None;
    };
    let index = match u8::try_from(n) {
        Ok(i @ 0..=7) if Some(i) == stop_signal_output => {
            problems.push(ConfigProblem::new(
                key("permit_output"),
                "must not be the stop_signal_output (keep the lamp separate)",
            ));
            return None;
        }
        Ok(i @ 0..=7) => i,
        _ => {
            problems.push(ConfigProblem::new(
                key("permit_output"),
                "must be a standard digital output 0..7",
            ));
            return None;
        }
    };
    let pulse_hz = raw.permit_pulse_hz.unwrap_or(DEFAULT_PERMIT_PULSE_HZ);
    if !(pulse_hz.is_finite() && (1.0..=MAX_PERMIT_PULSE_HZ).contains(&pulse_hz)) {
        problems.push(ConfigProblem::new(
            key("permit_pulse_hz"),
            format!("must be in [1, {MAX_PERMIT_PULSE_HZ}] Hz"),
        ));
        return None;
    }
    Some(PermitOutput { index, pulse_hz })
}

/// `stop_escalation`: at least one rung, each known, none twice (a rung listed twice would
/// only delay the next one).
fn validate_ladder(
    names: &[String],
    path: &str,
    problems: &mut Vec<ConfigProblem>,
) -> Vec<Escalation> {
    if names.is_empty() {
        problems.push(ConfigProblem::new(
            path,
            "needs at least one rung (\"style\", \"stopj\", \"dashboard_stop\")",
        ));
    }
    let mut ladder = Vec::new();
    for (i, name) in names.iter().enumerate() {
        match Escalation::from_name(name) {
            Some(e) if ladder.contains(&e) => problems.push(ConfigProblem::new(
                format!("{path}[{i}]"),
                format!("{name:?} is listed twice"),
            )),
            Some(e) => ladder.push(e),
            None => problems.push(ConfigProblem::new(
                format!("{path}[{i}]"),
                format!("{name:?}: expected \"style\", \"stopj\" or \"dashboard_stop\""),
            )),
        }
    }
    ladder
}

fn validate_task(
    raw: Option<&TaskConfigRaw>,
    path: &str,
    problems: &mut Vec<ConfigProblem>,
) -> Option<TaskConfig> {
    let Some(raw) = raw else {
        problems.push(ConfigProblem::new(
            path,
            "missing (control_style = \"task\" needs [robot.task])",
        ));
        return None;
    };
    let key = |k: &str| format!("{path}.{k}");
    let mut waypoints = Vec::new();
    match &raw.waypoints_deg {
        None => problems.push(ConfigProblem::new(key("waypoints_deg"), "missing")),
        Some(list) if list.is_empty() => problems.push(ConfigProblem::new(
            key("waypoints_deg"),
            "needs at least one waypoint",
        )),
        Some(list) => {
            for (i, wp) in list.iter().enumerate() {
                match <[f64; 6]>::try_from(wp.as_slice()) {
                    Ok(q) if q.iter().all(|x| x.is_finite() && x.abs() <= 360.0) => {
                        waypoints.push(q.map(f64::to_radians))
                    }
                    _ => problems.push(ConfigProblem::new(
                        format!("{}[{i}]", key("waypoints_deg")),
                        "must be six joint angles in degrees within [-360, 360]",
                    )),
                }
            }
        }
    }
    let speed = positive(
        raw.joint_speed_deg_s,
        key("joint_speed_deg_s"),
        360.0,
        problems,
    );
    let accel = positive(
        raw.joint_acceleration_deg_s2,
        key("joint_acceleration_deg_s2"),
        2000.0,
        problems,
    );
    Some(TaskConfig {
        waypoints,
        joint_speed_rad_s: speed?.to_radians(),
        joint_acceleration_rad_s2: accel?.to_radians(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> (Option<RobotLinkConfig>, Vec<ConfigProblem>) {
        let raw: RobotLinkConfigRaw = toml::from_str(text).unwrap();
        let mut problems = Vec::new();
        (validate(&raw, "robot", &mut problems), problems)
    }

    #[test]
    fn a_full_task_section_validates() {
        let (cfg, problems) = parse(
            "host = \"10.0.0.2\"\nmodel = \"ur10\"\ncontrol_style = \"task\"\nheartbeat_register = 24\n\
             watchdog_min_frequency_hz = 10\nport_base = 40000\nrtde_port = 41000\n\
             [task]\nwaypoints_deg = [[0, -90, 90, -90, -90, 0], [45, -80, 80, -90, -90, 0]]\n\
             joint_speed_deg_s = 60\njoint_acceleration_deg_s2 = 120\n",
        );
        assert!(problems.is_empty(), "{problems:?}");
        let cfg = cfg.unwrap();
        assert_eq!(
            (cfg.rtde_port, cfg.dashboard_port, cfg.script_port),
            (41000, 40000, 40002)
        );
        let ControlStyle::Task(task) = &cfg.control else {
            panic!("task style")
        };
        assert!((task.waypoints[1][0] - std::f64::consts::FRAC_PI_4).abs() < 1e-12);
        assert_eq!(cfg.heartbeat_input(), "input_int_register_24");
        assert_eq!(cfg.watchdog_action, WatchdogAction::Stop);
    }

    #[test]
    fn every_problem_is_reported_with_its_path() {
        let (cfg, problems) = parse(
            "model = \"ur99\"\ncontrol_style = \"task\"\nheartbeat_register = 3\nwatchdog_action = \"explode\"\n\
             [task]\nwaypoints_deg = [[0, 0, 0]]\n",
        );
        assert!(cfg.is_none());
        let paths: Vec<&str> = problems.iter().map(|p| p.key_path.as_str()).collect();
        for expected in [
            "robot.host",
            "robot.model",
            "robot.heartbeat_register",
            "robot.watchdog_min_frequency_hz",
            "robot.watchdog_action",
            "robot.task.waypoints_deg[0]",
            "robot.task.joint_speed_deg_s",
            "robot.task.joint_acceleration_deg_s2",
        ] {
            assert!(
                paths.contains(&expected),
                "{expected} missing from {paths:?}"
            );
        }
    }

    #[test]
    fn supervise_style_and_unknown_keys() {
        let (cfg, problems) = parse(
            "host = \"r\"\nmodel = \"ur5e\"\ncontrol_style = \"supervise\"\nsupervise_stop = \"stopj\"\n\
             heartbeat_register = 47\nwatchdog_min_frequency_hz = 60\n",
        );
        assert!(cfg.is_none());
        assert_eq!(problems.len(), 1, "{problems:?}");
        assert_eq!(problems[0].key_path, "robot.watchdog_min_frequency_hz");
        assert!(toml::from_str::<RobotLinkConfigRaw>("hots = \"x\"").is_err());
    }

    #[test]
    fn the_watchdog_must_run_at_5_hz_or_faster() {
        let with = |hz: &str| {
            parse(&format!(
                "host = \"r\"\nmodel = \"ur10\"\ncontrol_style = \"supervise\"\n\
                 heartbeat_register = 24\nwatchdog_min_frequency_hz = {hz}\n"
            ))
        };
        for slow in ["4.9", "1", "0.5"] {
            let (cfg, problems) = with(slow);
            assert!(cfg.is_none(), "{slow} Hz accepted");
            assert_eq!(problems.len(), 1, "{problems:?}");
            assert_eq!(problems[0].key_path, "robot.watchdog_min_frequency_hz");
            assert!(
                problems[0].message.contains("at least 5 Hz"),
                "{}",
                problems[0].message
            );
        }
        for ok in ["5", "10", "50"] {
            let (cfg, problems) = with(ok);
            assert!(cfg.is_some() && problems.is_empty(), "{ok}: {problems:?}");
        }
    }

    const SUPERVISE: &str = "host = \"r\"\nmodel = \"ur10\"\ncontrol_style = \"supervise\"\n\
                             heartbeat_register = 24\nwatchdog_min_frequency_hz = 10\n";

    #[test]
    fn identity_keys_default_to_not_compared_and_the_flange_and_are_validated() {
        let (cfg, problems) = parse(SUPERVISE);
        assert!(problems.is_empty(), "{problems:?}");
        let cfg = cfg.expect("valid");
        assert_eq!((cfg.controller_major, cfg.tcp_offset_m), (None, [0.0; 3]));
        let (cfg, problems) = parse(&format!(
            "{SUPERVISE}controller_major = 5\ntcp_offset_m = [0.0, 0.0, 0.12]\n"
        ));
        assert!(problems.is_empty(), "{problems:?}");
        let cfg = cfg.expect("valid");
        assert_eq!(
            (cfg.controller_major, cfg.tcp_offset_m),
            (Some(5), [0.0, 0.0, 0.12])
        );
        for (bad, path) in [
            ("controller_major = 4\n", "robot.controller_major"),
            ("tcp_offset_m = [0.0, 0.1]\n", "robot.tcp_offset_m"),
            ("tcp_offset_m = [0.0, 0.0, 3.0]\n", "robot.tcp_offset_m"),
        ] {
            let (cfg, problems) = parse(&format!("{SUPERVISE}{bad}"));
            assert!(cfg.is_none(), "{bad} accepted");
            let paths: Vec<&str> = problems.iter().map(|p| p.key_path.as_str()).collect();
            assert_eq!(paths, vec![path], "{bad}");
        }
    }

    #[test]
    fn the_stop_escalation_ladder_defaults_to_all_three_and_is_validated() {
        let (cfg, _) = parse(SUPERVISE);
        assert_eq!(
            cfg.expect("valid").stop_escalation,
            DEFAULT_ESCALATION_LADDER.to_vec()
        );
        let (cfg, problems) = parse(&format!(
            "{SUPERVISE}stop_escalation = [\"stopj\", \"dashboard_stop\"]\n"
        ));
        assert!(problems.is_empty(), "{problems:?}");
        assert_eq!(
            cfg.expect("valid").stop_escalation,
            vec![Escalation::Stopj, Escalation::DashboardStop]
        );
        for (bad, path) in [
            ("stop_escalation = []\n", "robot.stop_escalation"),
            (
                "stop_escalation = [\"stopj\", \"permit\"]\n",
                "robot.stop_escalation[1]",
            ),
            (
                "stop_escalation = [\"stopj\", \"stopj\"]\n",
                "robot.stop_escalation[1]",
            ),
        ] {
            let (cfg, problems) = parse(&format!("{SUPERVISE}{bad}"));
            assert!(cfg.is_none(), "{bad} accepted");
            let paths: Vec<&str> = problems.iter().map(|p| p.key_path.as_str()).collect();
            assert_eq!(paths, vec![path], "{bad}");
        }
    }

    #[test]
    fn the_permit_output_is_a_standard_output_apart_from_the_lamp_with_a_sane_rate() {
        let (cfg, problems) = parse(&format!("{SUPERVISE}permit_output = 2\n"));
        assert!(problems.is_empty(), "{problems:?}");
        assert_eq!(
            cfg.expect("valid").permit_output,
            Some(PermitOutput {
                index: 2,
                pulse_hz: DEFAULT_PERMIT_PULSE_HZ
            })
        );
        for (bad, path) in [
            ("permit_output = 8\n", "robot.permit_output"),
            (
                "permit_output = 1\nstop_signal_output = 1\n",
                "robot.permit_output",
            ),
            (
                "permit_output = 1\npermit_pulse_hz = 80\n",
                "robot.permit_pulse_hz",
            ),
            ("permit_pulse_hz = 10\n", "robot.permit_pulse_hz"),
        ] {
            let (cfg, problems) = parse(&format!("{SUPERVISE}{bad}"));
            assert!(cfg.is_none(), "{bad} accepted");
            let paths: Vec<&str> = problems.iter().map(|p| p.key_path.as_str()).collect();
            assert_eq!(paths, vec![path], "{bad}");
        }
    }

    #[test]
    fn the_reset_input_names_a_bit_of_the_digital_input_word() {
        for (bank, index, bit, name) in [
            ("standard", 3, 3, "standard_digital_in[3]"),
            ("configurable", 7, 15, "configurable_digital_in[7]"),
            ("tool", 1, 17, "tool_digital_in[1]"),
        ] {
            let (cfg, problems) = parse(&format!(
                "{SUPERVISE}[reset_input]\nbank = \"{bank}\"\nindex = {index}\n"
            ));
            assert!(problems.is_empty(), "{problems:?}");
            let input = cfg.and_then(|c| c.reset_input).expect("reset input");
            assert_eq!((input.bit(), input.name().as_str()), (bit, name));
            assert!(input.pressed(1 << bit) && !input.pressed(!(1u64 << bit)));
        }
        let (cfg, _) = parse(SUPERVISE);
        assert_eq!(cfg.map(|c| c.reset_input), Some(None));
    }

    #[test]
    fn a_bad_reset_input_is_refused_with_its_path() {
        for (body, path) in [
            ("bank = \"tool\"\nindex = 2\n", "robot.reset_input.index"),
            (
                "bank = \"standard\"\nindex = -1\n",
                "robot.reset_input.index",
            ),
            ("bank = \"analog\"\nindex = 0\n", "robot.reset_input.bank"),
            ("index = 0\n", "robot.reset_input.bank"),
            ("bank = \"standard\"\n", "robot.reset_input.index"),
        ] {
            let (cfg, problems) = parse(&format!("{SUPERVISE}[reset_input]\n{body}"));
            assert!(cfg.is_none(), "{body}");
            assert_eq!(problems.len(), 1, "{body}: {problems:?}");
            assert_eq!(problems[0].key_path, path, "{body}");
        }
        assert!(
            toml::from_str::<RobotLinkConfigRaw>("[reset_input]\nbank = \"tool\"\npin = 1\n")
                .is_err()
        );
    }
}
