//! The `[safety]` config section (raw TOML mirror and validated form) and `CoreConfig`, the
//! whole configuration the core runs on: the safety section plus the robot model, geometry and
//! camera requirements the daemon composes from the other sections.
//!
//! No safety limit has a default: every distance, speed, time and the separation law must be
//! written in the file. Defaults exist only for knobs that do not loosen safety (see each field).

use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::config_problem::{
    self, ConfigProblem, finite_above, finite_at_least, key_path, millis_positive, required,
};
use crate::geometry::{GeometryConfig, HumanModel, RobotGeometry};
use crate::kinematics::RobotModel;

/// Lowest speed fraction the core ever commands while moving. UR controllers protective-stop
/// when the slider goes to 0 and back, and drivers clamp to [0.01, 1].
pub const MIN_SPEED_FLOOR: f64 = 0.01;

/// `[safety]` as written in TOML.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SafetyConfigRaw {
    /// `"zones"` (thesis: stop / slow distance) or `"iso15066"` (protective separation distance).
    pub law: Option<String>,
    /// Extra clearance the separation must exceed before a monitored stop resumes.
    pub resume_hysteresis_m: Option<f64>,
    /// How long every stop or fault cause must stay cleared before motion resumes.
    pub resume_delay_ms: Option<u64>,
    /// Largest speed-fraction increase per second (slowing down is never rate-limited).
    pub speed_ramp_per_s: Option<f64>,
    /// Lowest commanded speed fraction while moving, at least 0.01.
    pub min_speed_fraction: Option<f64>,
    /// Joint deceleration of the stop command, rad/s².
    pub stop_deceleration_rad_s2: Option<f64>,
    /// Robot state older than this is stale: fault.
    pub robot_state_timeout_ms: Option<u64>,
    /// Plausibility: a person moving faster than this between two frames of one camera is a
    /// tracking error (fault), not a person.
    pub max_human_speed_mps: Option<f64>,
    /// `[safety.zones]`.
    pub zones: Option<ZonesRaw>,
    /// `[safety.iso15066]`.
    pub iso15066: Option<Iso15066Raw>,
    /// `[safety.pose_stop]`.
    pub pose_stop: Option<PoseStopRaw>,
    /// `[safety.persistence]`: persons the tracker lost (optional; defaults below).
    pub persistence: Option<PersistenceRaw>,
    /// `[safety.restart]`.
    pub restart: Option<super::restart::RestartRaw>,
}

/// `[safety.persistence]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PersistenceRaw {
    /// How fast a lost person's reach grows, m/s. Default: `iso15066.human_speed_mps` when that
    /// section is written, else 1.6 (the ISO 13855 walking speed).
    pub human_speed_mps: Option<f64>,
    /// Floor areas where people leave the cell: a body lost inside one leaves no ghost.
    pub exit_areas: Option<Vec<ExitAreaRaw>>,
}

/// One exit area as written: an axis-aligned box of the floor, world frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExitAreaRaw {
    /// Lower x bound, m.
    pub x_min_m: Option<f64>,
    /// Upper x bound, m.
    pub x_max_m: Option<f64>,
    /// Lower y bound, m.
    pub y_min_m: Option<f64>,
    /// Upper y bound, m.
    pub y_max_m: Option<f64>,
}

/// Validated exit area (world frame, any height).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ExitArea {
    /// Lower x bound, m.
    pub x_min_m: f64,
    /// Upper x bound, m.
    pub x_max_m: f64,
    /// Lower y bound, m.
    pub y_min_m: f64,
    /// Upper y bound, m.
    pub y_max_m: f64,
}

impl ExitArea {
    /// Whether a point's floor projection is inside.
    pub fn contains(&self, p: [f64; 3]) -> bool {
        (self.x_min_m..=self.x_max_m).contains(&p[0])
            && (self.y_min_m..=self.y_max_m).contains(&p[1])
    }
}

/// Validated `[safety.persistence]`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Persistence {
    /// Reach growth of a lost person, m/s.
    pub human_speed_mps: f64,
    /// Where people leave.
    pub exit_areas: Vec<ExitArea>,
}

/// `[safety.zones]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ZonesRaw {
    /// Separation at or below which the robot stops.
    pub stop_distance_m: Option<f64>,
    /// Separation at or above which the robot runs at full speed; linear in between.
    pub slow_distance_m: Option<f64>,
}

/// `[safety.iso15066]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Iso15066Raw {
    /// v_h: human approach speed (ISO/TS 15066 assumes 1.6 m/s when not monitored).
    pub human_speed_mps: Option<f64>,
    /// T_r: reaction time of the whole chain (camera latency, processing, command, controller).
    pub reaction_time_ms: Option<u64>,
    /// C: intrusion distance (ISO 13855 detection capability).
    pub intrusion_distance_m: Option<f64>,
    /// Z_d: position uncertainty of the human sensing.
    pub human_uncertainty_m: Option<f64>,
    /// Z_r: position uncertainty of the robot.
    pub robot_uncertainty_m: Option<f64>,
    /// Lower bound on the robot speed toward a person at full slider, whatever the measured
    /// joint speeds say (0 = trust the measured per-link speed; the program's TCP limit = most
    /// conservative).
    pub assumed_robot_speed_mps: Option<f64>,
    /// The program's largest Cartesian acceleration, m/s²: how much faster any robot point can
    /// get during T_r (S_r). Required when `assumed_robot_speed_mps` is 0 (trusting the
    /// measured speed needs a bound on how fast it grows); default 0 otherwise.
    pub robot_acceleration_mps2: Option<f64>,
    /// `"deceleration"` (T_s = v/a, S_s = v²/2a) or `"table"` (interpolated measurements).
    pub stopping: Option<String>,
    /// Cartesian deceleration of the robot when stopping, m/s² (for `stopping = "deceleration"`).
    pub stopping_deceleration_mps2: Option<f64>,
    /// Measured stopping behaviour (for `stopping = "table"`), rows in increasing speed.
    pub stopping_table: Option<Vec<StoppingRowRaw>>,
}

/// One row of a measured stopping table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StoppingRowRaw {
    /// Robot speed at the stop signal.
    pub speed_mps: Option<f64>,
    /// T_s: measured stopping time from that speed.
    pub time_ms: Option<u64>,
    /// S_s: measured stopping distance from that speed.
    pub distance_m: Option<f64>,
}

/// `[safety.pose_stop]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseStopRaw {
    /// Whether a raised hand stops the robot.
    pub enabled: Option<bool>,
    /// A hand joint this far above the same person's head joint counts as raised.
    pub hand_above_head_margin_m: Option<f64>,
    /// The hand must stay raised this long (debounce of tracking glitches).
    pub hold_time_ms: Option<u64>,
    /// Moved to `[safety.restart] pose_stop`; kept only to say so.
    pub reset: Option<String>,
    /// Optional thesis rule: any hand joint above this absolute height (world z) also counts.
    pub absolute_hand_height_m: Option<f64>,
    /// Joints below this tracking confidence are ignored by the pose rule (default 0.5: Kinect
    /// "inferred" and k4abt LOW joints, at exactly 0.5, do raise a hand: a stop request is never
    /// discarded for being a guess). Operational knob: the pose stop is an extra stop,
    /// never the protection against collisions.
    pub min_confidence: Option<f64>,
}

/// The separation law.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub enum Law {
    /// Thesis §6.4/6.5: stop distance, slow distance, linear speed in between.
    Zones(Zones),
    /// ISO/TS 15066 §5.5.4 protective separation distance.
    Iso15066(Iso15066),
}

impl Law {
    /// `"zones"` or `"iso15066"`.
    pub fn name(&self) -> &'static str {
        match self {
            Law::Zones(_) => "zones",
            Law::Iso15066(_) => "iso15066",
        }
    }
}

/// Validated `[safety.zones]`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Zones {
    /// Stop at or below this separation, metres.
    pub stop_distance_m: f64,
    /// Full speed at or beyond this separation, metres (>= stop distance; equal means a pure
    /// safety-rated monitored stop with no slow zone, thesis §6.4).
    pub slow_distance_m: f64,
}

/// How the robot's stopping time and distance depend on its speed.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub enum StoppingModel {
    /// Constant Cartesian deceleration a: T_s = v/a, S_s = v²/(2a).
    Deceleration {
        /// m/s², > 0.
        deceleration_mps2: f64,
    },
    /// Measured rows (speed, T_s, S_s), strictly increasing in speed. Below the first row the
    /// first row applies; beyond the last row the robot may not go.
    Table(Vec<StoppingRow>),
}

/// One validated stopping-table row.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StoppingRow {
    /// m/s.
    pub speed_mps: f64,
    /// Seconds.
    pub time_s: f64,
    /// Metres.
    pub distance_m: f64,
}

/// Validated `[safety.iso15066]`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Iso15066 {
    /// v_h, m/s.
    pub human_speed_mps: f64,
    /// T_r, seconds.
    pub reaction_time_s: f64,
    /// C, metres.
    pub intrusion_distance_m: f64,
    /// Z_d, metres.
    pub human_uncertainty_m: f64,
    /// Z_r, metres.
    pub robot_uncertainty_m: f64,
    /// Lower bound on the robot speed toward the person at full slider, m/s.
    pub assumed_robot_speed_mps: f64,
    /// The program's acceleration bound during T_r, m/s² (0: the assumed speed bounds it).
    pub robot_acceleration_mps2: f64,
    /// T_s and S_s as functions of the robot speed.
    pub stopping: StoppingModel,
}

/// How a stop is released (`[safety.restart]`, per cause class).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum ResetPolicy {
    /// Only by an operator reset, accepted only once the cause has cleared.
    Manual,
    /// By itself, once the cause has stayed clear for the resume delay.
    Auto,
}

/// Validated `[safety.pose_stop]`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PoseStop {
    /// Hand above head by this much counts as raised, metres.
    pub margin_m: f64,
    /// Debounce time.
    pub hold_time: Duration,
    /// Optional absolute hand height rule (thesis: 1.8 m).
    pub absolute_hand_height_m: Option<f64>,
    /// Joints below this confidence are ignored by the pose rule.
    pub min_confidence: f64,
}

/// Validated `[safety]`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SafetyConfig {
    /// The separation law in force.
    pub law: Law,
    /// The zones section when written (kept even under the ISO law, for reloads).
    pub zones: Option<Zones>,
    /// The ISO section when written.
    pub iso15066: Option<Iso15066>,
    /// Resume hysteresis, metres.
    pub resume_hysteresis_m: f64,
    /// Resume delay.
    pub resume_delay: Duration,
    /// Speed ramp, fraction per second.
    pub speed_ramp_per_s: f64,
    /// Speed floor while moving, in [0.01, 1].
    pub min_speed_fraction: f64,
    /// Stop deceleration, rad/s².
    pub stop_deceleration_rad_s2: f64,
    /// Robot state timeout.
    pub robot_state_timeout: Duration,
    /// Plausibility bound on human speed between frames, m/s.
    pub max_human_speed_mps: f64,
    /// Pose stop, `None` when disabled.
    pub pose_stop: Option<PoseStop>,
    /// Persons the tracker lost (ghosts).
    pub persistence: Persistence,
    /// `[safety.restart]`: how each class of stop is released.
    pub restart: super::restart::RestartPolicy,
}

/// What the core needs to know about one configured camera.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraRequirement {
    /// Camera id as in `[[cameras]]`.
    pub id: String,
    /// A required camera that goes stale faults the core; an optional one just stops counting.
    pub required: bool,
    /// A frame older than this is stale (spec default: 3 frame periods, set by the cameras section).
    pub timeout: Duration,
    /// Where the camera looks, when its side edges are where people leave
    /// (`[[cameras]] fov_edge_margin_deg`): a body it loses there leaves no ghost. Not
    /// serialised: a deserialised requirement has none (no loss is at an edge: the safe side).
    #[serde(skip)]
    pub view: Option<CameraView>,
    /// Its depth frames' free-space evidence may drop ghosts (`[cameras.depth] clears_ghosts`,
    /// `free_space.rs`); off by default.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub clears_ghosts: bool,
}

/// A camera's field of view in the world frame, for the ghost rule "lost where people leave:
/// at the edge of that camera's field of view" (`ghosts.rs`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraView {
    /// Camera-to-world pose (optical axis camera +z).
    pub extrinsics: crate::perception::extrinsics::Extrinsics,
    /// Horizontal field of view, degrees (full angle).
    pub horizontal_fov_deg: f64,
    /// A body whose joint centroid was within this angle of a side edge of the view (or
    /// beyond it) when the tracker lost it walked out of the view.
    pub edge_margin_deg: f64,
}

impl CameraView {
    /// Whether world point `p` is at (or beyond) a side edge of the view. Only the side edges
    /// count: people walk out sideways; the top and bottom edges of a camera looking down at a
    /// cell cut through the floor and the robot, where a crouching or occluded person is lost
    /// without leaving. A point behind the camera is not at an edge.
    pub fn at_side_edge(&self, p: [f64; 3]) -> bool {
        let c = self.extrinsics.to_camera(p);
        // NaN (a non-finite point) is not at an edge either.
        if c[2].is_nan() || c[2] <= 0.0 {
            return false;
        }
        let azimuth = c[0].abs().atan2(c[2]).to_degrees();
        azimuth >= 0.5 * self.horizontal_fov_deg - self.edge_margin_deg
    }
}

/// Everything the core runs on. Built by the daemon from the validated sections.
#[derive(Debug, Clone, PartialEq)]
pub struct CoreConfig {
    /// `[safety]`.
    pub safety: SafetyConfig,
    /// The robot's kinematic model (joint limits, speed limits).
    pub robot: RobotModel,
    /// Robot link capsules.
    pub geometry: RobotGeometry,
    /// Human capsule radii.
    pub human: HumanModel,
    /// Configured cameras, in config order.
    pub cameras: Vec<CameraRequirement>,
    /// Point clouds: points within this distance of a robot capsule's surface are the robot
    /// itself (`[sensors.pointcloud] self_filter_margin_m`). `None`: no self-filter, every
    /// point counts (a robot seen in the cloud then stops itself: safe, not useful).
    pub cloud_self_filter_margin_m: Option<f64>,
}

impl CoreConfig {
    /// The one place a `CoreConfig` is composed. Every part arrives validated by the layer that
    /// owns its section: `[safety]` by this module ([`validate`]), `robot.model` by
    /// `kinematics::RobotModel::by_name`, `[geometry]` by `geometry::GeometryConfig::validate`,
    /// and what each `[[cameras]]` entry and `[sensors.pointcloud]` ask of the core by the
    /// sensors layer (`CameraConfig::requirement`, `SensorsConfig::cloud_self_filter_margin_m`).
    /// `config.rs` calls it for the daemon; tests and benches call it with their own parts.
    pub fn compose(
        safety: SafetyConfig,
        robot: RobotModel,
        geometry: &GeometryConfig,
        cameras: Vec<CameraRequirement>,
        cloud_self_filter_margin_m: Option<f64>,
    ) -> CoreConfig {
        CoreConfig {
            safety,
            robot,
            geometry: geometry.robot.clone(),
            human: geometry.human,
            cameras,
            cloud_self_filter_margin_m,
        }
    }
}

/// Why a missing `[safety]` key is an error (house style: no defaults for safety limits).
const MISSING: &str = "missing (safety limits have no default)";

fn need<T: Clone>(
    v: &Option<T>,
    path: &str,
    key: &str,
    problems: &mut Vec<ConfigProblem>,
) -> Option<T> {
    required(v.clone(), &key_path(path, key), MISSING, problems)
}

fn check(
    ok: bool,
    path: &str,
    key: &str,
    message: &str,
    problems: &mut Vec<ConfigProblem>,
) -> bool {
    config_problem::check(ok, &key_path(path, key), message, problems)
}

/// A required finite value `>= lo`.
fn at_least(
    v: &Option<f64>,
    path: &str,
    key: &str,
    lo: f64,
    problems: &mut Vec<ConfigProblem>,
) -> Option<f64> {
    let x = need(v, path, key, problems)?;
    finite_at_least(x, lo, &key_path(path, key), problems)
}

/// A required finite value `> lo`.
fn above(
    v: &Option<f64>,
    path: &str,
    key: &str,
    lo: f64,
    problems: &mut Vec<ConfigProblem>,
) -> Option<f64> {
    let x = need(v, path, key, problems)?;
    finite_above(x, lo, &key_path(path, key), problems)
}

/// A required milliseconds value (0 allowed).
fn millis(
    v: &Option<u64>,
    path: &str,
    key: &str,
    problems: &mut Vec<ConfigProblem>,
) -> Option<Duration> {
    need(v, path, key, problems).map(Duration::from_millis)
}

/// A required milliseconds value `> 0`.
fn positive_millis(
    v: &Option<u64>,
    path: &str,
    key: &str,
    problems: &mut Vec<ConfigProblem>,
) -> Option<Duration> {
    let x = need(v, path, key, problems)?;
    millis_positive(x, &key_path(path, key), problems)
}

/// Validates `[safety]`, pushing every problem with its full key path (`path` is the section
/// path, normally `"safety"`).
pub fn validate(
    raw: &SafetyConfigRaw,
    path: &str,
    problems: &mut Vec<ConfigProblem>,
) -> Option<SafetyConfig> {
    let before = problems.len();
    let law_name = need(&raw.law, path, "law", problems);
    let hyst = at_least(
        &raw.resume_hysteresis_m,
        path,
        "resume_hysteresis_m",
        0.0,
        problems,
    );
    let delay = millis(&raw.resume_delay_ms, path, "resume_delay_ms", problems);
    let ramp = above(
        &raw.speed_ramp_per_s,
        path,
        "speed_ramp_per_s",
        0.0,
        problems,
    );
    let floor = at_least(
        &raw.min_speed_fraction,
        path,
        "min_speed_fraction",
        MIN_SPEED_FLOOR,
        problems,
    )
    .filter(|f| {
        check(
            *f <= 1.0,
            path,
            "min_speed_fraction",
            "must be <= 1",
            problems,
        )
    });
    let decel = above(
        &raw.stop_deceleration_rad_s2,
        path,
        "stop_deceleration_rad_s2",
        0.0,
        problems,
    );
    let robot_timeout = positive_millis(
        &raw.robot_state_timeout_ms,
        path,
        "robot_state_timeout_ms",
        problems,
    );
    let max_human = above(
        &raw.max_human_speed_mps,
        path,
        "max_human_speed_mps",
        0.0,
        problems,
    );

    let zones = raw
        .zones
        .as_ref()
        .and_then(|z| validate_zones(z, &format!("{path}.zones"), problems));
    let iso = raw
        .iso15066
        .as_ref()
        .and_then(|i| validate_iso(i, &format!("{path}.iso15066"), problems));

    let law = match law_name.as_deref() {
        Some("zones") => {
            if raw.zones.is_none() {
                need::<()>(&None, path, "zones", problems);
            }
            zones.clone().map(Law::Zones)
        }
        Some("iso15066") => {
            if raw.iso15066.is_none() {
                need::<()>(&None, path, "iso15066", problems);
            }
            iso.clone().map(Law::Iso15066)
        }
        Some(other) => {
            check(
                false,
                path,
                "law",
                &format!("unknown law {other:?} (expected \"zones\" or \"iso15066\")"),
                problems,
            );
            None
        }
        None => None,
    };

    let pose_stop = match &raw.pose_stop {
        None => {
            need::<()>(&None, path, "pose_stop", problems);
            None
        }
        Some(p) => validate_pose(p, &format!("{path}.pose_stop"), problems),
    };
    let restart = super::restart::validate(raw.restart.as_ref(), path, problems);

    let persistence = validate_persistence(
        raw.persistence.as_ref(),
        iso.as_ref().map(|i| i.human_speed_mps),
        &format!("{path}.persistence"),
        problems,
    );

    if problems.len() != before {
        return None;
    }
    Some(SafetyConfig {
        law: law?,
        zones,
        iso15066: iso,
        resume_hysteresis_m: hyst?,
        resume_delay: delay?,
        speed_ramp_per_s: ramp?,
        min_speed_fraction: floor?,
        stop_deceleration_rad_s2: decel?,
        robot_state_timeout: robot_timeout?,
        max_human_speed_mps: max_human?,
        pose_stop: pose_stop.flatten(),
        persistence: persistence?,
        restart: restart?,
    })
}

/// The ISO 13855 walking speed: the reach growth of a lost person when nothing else is written.
pub const DEFAULT_GHOST_SPEED_MPS: f64 = 1.6;

fn validate_persistence(
    raw: Option<&PersistenceRaw>,
    iso_speed: Option<f64>,
    path: &str,
    problems: &mut Vec<ConfigProblem>,
) -> Option<Persistence> {
    let default_speed = iso_speed.unwrap_or(DEFAULT_GHOST_SPEED_MPS);
    let Some(raw) = raw else {
        return Some(Persistence {
            human_speed_mps: default_speed,
            exit_areas: Vec::new(),
        });
    };
    let speed = match raw.human_speed_mps {
        None => Some(default_speed),
        Some(_) => above(&raw.human_speed_mps, path, "human_speed_mps", 0.0, problems),
    };
    let mut areas = Vec::new();
    let mut ok = true;
    for (i, a) in raw.exit_areas.iter().flatten().enumerate() {
        let p = format!("{path}.exit_areas[{i}]");
        let v = [
            finite(&a.x_min_m, &p, "x_min_m", problems),
            finite(&a.x_max_m, &p, "x_max_m", problems),
            finite(&a.y_min_m, &p, "y_min_m", problems),
            finite(&a.y_max_m, &p, "y_max_m", problems),
        ];
        match v {
            [Some(x0), Some(x1), Some(y0), Some(y1)] => {
                ok &= check(
                    x0 < x1 && y0 < y1,
                    &p,
                    "x_max_m",
                    "needs x_min_m < x_max_m and y_min_m < y_max_m",
                    problems,
                );
                areas.push(ExitArea {
                    x_min_m: x0,
                    x_max_m: x1,
                    y_min_m: y0,
                    y_max_m: y1,
                });
            }
            _ => ok = false,
        }
    }
    ok.then_some(())?;
    Some(Persistence {
        human_speed_mps: speed?,
        exit_areas: areas,
    })
}

/// A required finite number.
fn finite(
    v: &Option<f64>,
    path: &str,
    key: &str,
    problems: &mut Vec<ConfigProblem>,
) -> Option<f64> {
    let x = need(v, path, key, problems)?;
    check(
        x.is_finite(),
        path,
        key,
        "must be a finite number",
        problems,
    )
    .then_some(x)
}

fn validate_zones(raw: &ZonesRaw, path: &str, problems: &mut Vec<ConfigProblem>) -> Option<Zones> {
    let stop = at_least(&raw.stop_distance_m, path, "stop_distance_m", 0.0, problems);
    let slow = at_least(&raw.slow_distance_m, path, "slow_distance_m", 0.0, problems);
    let (stop, slow) = (stop?, slow?);
    check(
        slow >= stop,
        path,
        "slow_distance_m",
        "must be >= stop_distance_m (equal: stop/go only, no slow zone)",
        problems,
    )
    .then_some(Zones {
        stop_distance_m: stop,
        slow_distance_m: slow,
    })
}

fn validate_iso(
    raw: &Iso15066Raw,
    path: &str,
    problems: &mut Vec<ConfigProblem>,
) -> Option<Iso15066> {
    let vh = above(&raw.human_speed_mps, path, "human_speed_mps", 0.0, problems);
    let tr = positive_millis(&raw.reaction_time_ms, path, "reaction_time_ms", problems);
    let c = at_least(
        &raw.intrusion_distance_m,
        path,
        "intrusion_distance_m",
        0.0,
        problems,
    );
    let zd = at_least(
        &raw.human_uncertainty_m,
        path,
        "human_uncertainty_m",
        0.0,
        problems,
    );
    let zr = at_least(
        &raw.robot_uncertainty_m,
        path,
        "robot_uncertainty_m",
        0.0,
        problems,
    );
    let vr = at_least(
        &raw.assumed_robot_speed_mps,
        path,
        "assumed_robot_speed_mps",
        0.0,
        problems,
    );
    let accel = match (raw.robot_acceleration_mps2, vr) {
        // Hazard: a robot at rest (or sweeping sideways) that accelerates toward the person
        // during T_r. With no assumed speed, only the acceleration bound covers it.
        (None, Some(v)) if v <= 0.0 => {
            check(
                false,
                path,
                "robot_acceleration_mps2",
                "required when assumed_robot_speed_mps is 0 (the measured speed can grow during T_r)",
                problems,
            );
            None
        }
        (None, _) => Some(0.0),
        (Some(_), _) => at_least(
            &raw.robot_acceleration_mps2,
            path,
            "robot_acceleration_mps2",
            0.0,
            problems,
        ),
    };
    let stopping = match need(&raw.stopping, path, "stopping", problems).as_deref() {
        Some("deceleration") => above(
            &raw.stopping_deceleration_mps2,
            path,
            "stopping_deceleration_mps2",
            0.0,
            problems,
        )
        .map(|a| StoppingModel::Deceleration {
            deceleration_mps2: a,
        }),
        Some("table") => validate_table(raw.stopping_table.as_deref(), path, problems),
        Some(other) => {
            check(
                false,
                path,
                "stopping",
                &format!(
                    "unknown stopping model {other:?} (expected \"deceleration\" or \"table\")"
                ),
                problems,
            );
            None
        }
        None => None,
    };
    Some(Iso15066 {
        human_speed_mps: vh?,
        reaction_time_s: tr?.as_secs_f64(),
        intrusion_distance_m: c?,
        human_uncertainty_m: zd?,
        robot_uncertainty_m: zr?,
        assumed_robot_speed_mps: vr?,
        robot_acceleration_mps2: accel?,
        stopping: stopping?,
    })
}

fn validate_table(
    rows: Option<&[StoppingRowRaw]>,
    path: &str,
    problems: &mut Vec<ConfigProblem>,
) -> Option<StoppingModel> {
    let Some(rows) = rows else {
        need::<()>(&None, path, "stopping_table", problems);
        return None;
    };
    if !check(
        !rows.is_empty(),
        path,
        "stopping_table",
        "needs at least one row",
        problems,
    ) {
        return None;
    }
    let mut out = Vec::with_capacity(rows.len());
    let mut ok = true;
    for (i, r) in rows.iter().enumerate() {
        let p = format!("{path}.stopping_table[{i}]");
        let v = above(&r.speed_mps, &p, "speed_mps", 0.0, problems);
        let t = millis(&r.time_ms, &p, "time_ms", problems);
        let d = at_least(&r.distance_m, &p, "distance_m", 0.0, problems);
        match (v, t, d) {
            (Some(v), Some(t), Some(d)) => {
                if let Some(prev) = out.last().copied() {
                    let prev: StoppingRow = prev;
                    ok &= check(
                        v > prev.speed_mps,
                        &p,
                        "speed_mps",
                        "rows must be in strictly increasing speed",
                        problems,
                    );
                    ok &= check(
                        t.as_secs_f64() >= prev.time_s && d >= prev.distance_m,
                        &p,
                        "time_ms",
                        "stopping time and distance must not decrease with speed",
                        problems,
                    );
                }
                out.push(StoppingRow {
                    speed_mps: v,
                    time_s: t.as_secs_f64(),
                    distance_m: d,
                });
            }
            _ => ok = false,
        }
    }
    ok.then_some(StoppingModel::Table(out))
}

fn validate_pose(
    raw: &PoseStopRaw,
    path: &str,
    problems: &mut Vec<ConfigProblem>,
) -> Option<Option<PoseStop>> {
    let enabled = need(&raw.enabled, path, "enabled", problems)?;
    if !enabled {
        return Some(None);
    }
    let margin = at_least(
        &raw.hand_above_head_margin_m,
        path,
        "hand_above_head_margin_m",
        0.0,
        problems,
    );
    let hold = millis(&raw.hold_time_ms, path, "hold_time_ms", problems);
    check(
        raw.reset.is_none(),
        path,
        "reset",
        "moved: set [safety.restart] pose_stop = \"manual\" or \"auto\" instead",
        problems,
    );
    let abs = match raw.absolute_hand_height_m {
        None => Some(None),
        Some(h) => check(
            h.is_finite() && h > 0.0,
            path,
            "absolute_hand_height_m",
            "must be a finite number > 0",
            problems,
        )
        .then_some(Some(h)),
    };
    let conf = raw.min_confidence.unwrap_or(0.5);
    let conf_ok = check(
        (0.0..=1.0).contains(&conf),
        path,
        "min_confidence",
        "must be in [0, 1]",
        problems,
    );
    Some(Some(PoseStop {
        margin_m: margin?,
        hold_time: hold?,
        absolute_hand_height_m: abs?,
        min_confidence: conf_ok.then_some(conf)?,
    }))
}

impl SafetyConfig {
    /// The stop distance of the zones law (for the dashboard), if that section is written.
    pub fn stop_distance_m(&self) -> Option<f64> {
        match &self.law {
            Law::Zones(z) => Some(z.stop_distance_m),
            Law::Iso15066(_) => None,
        }
    }
}
