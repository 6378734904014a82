//! Scenario transcripts for the safety core: every `tests/scenarios/*.toml` is a list of timed
//! inputs (camera streams with people or a separation profile, robot status, link events,
//! resets, config changes, shutdown). The runner feeds them to `core::Controller` through the
//! library's one driver (`core::transcript`: every `poll_timeout` deadline fired at its time),
//! and writes one line per output. The transcript must equal the golden `*.expected` next to
//! it; `UPDATE_EXPECT=1` rewrites them.
//!
//! The runner also plays a minimal robot: the status it reports echoes the commanded slider
//! (`target_speed_fraction`) and scales the nominal joint speeds by it (0 while stopped), as a
//! UR controller does.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Duration;

use cellguard::core::config::{self, CameraRequirement, CameraView, CoreConfig, SafetyConfigRaw};
use cellguard::core::{
    Alarm, Body, CameraObservation, Controller, Input, Joint, JointSet, Output,
    PointCloudObservation, ResetSource, RobotCommand, RobotFinding, RobotStatus, Time, transcript,
};
use cellguard::geometry::{self, GeometryConfig, GeometryConfigRaw, HumanModel, RobotGeometry};
use cellguard::kinematics::RobotModel;
use cellguard::perception::extrinsics::Extrinsics;
use cellguard::perception::range_image::RangeImage;
use cellguard::protocol::sensor::Intrinsics;
use serde::Deserialize;

// ---- scenario file format ---------------------------------------------------------------

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Scenario {
    description: String,
    end_ms: u64,
    safety: SafetyConfigRaw,
    cameras: Vec<CameraSpec>,
    geometry: Option<GeometryConfigRaw>,
    robot: RobotSpec,
    /// `[sensors.pointcloud] self_filter_margin_m` (default 0.05).
    #[serde(default = "default_margin")]
    cloud_self_filter_margin_m: f64,
    #[serde(default)]
    stream: Vec<StreamSpec>,
    #[serde(default)]
    event: Vec<EventSpec>,
    /// What the latch state file held at this (re)start.
    #[serde(default)]
    restore: Option<RestoreSpec>,
}

/// `[restore]`: the daemon restarts with these latches from its state file, or with the state
/// file lost.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RestoreSpec {
    #[serde(default)]
    latches: Vec<cellguard::core::PersistedLatch>,
    #[serde(default)]
    lost: bool,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct CameraSpec {
    id: String,
    required: bool,
    timeout_ms: u64,
    /// The camera's view for the ghost rule "lost at the side edge of that camera's view"
    /// (`[[cameras]] fov_edge_margin_deg` in a daemon config); frames stay world-frame.
    view: Option<ViewSpec>,
    /// Its depth frames' free space may drop ghosts (`[cameras.depth] clears_ghosts`).
    #[serde(default)]
    clears_ghosts: bool,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct ViewSpec {
    /// Camera position, m.
    at: [f64; 3],
    /// Intrinsic XYZ Euler angles, degrees (as `[cameras.pose]`).
    euler_deg: [f64; 3],
    horizontal_fov_deg: f64,
    edge_margin_deg: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RobotSpec {
    #[serde(default = "default_model")]
    model: String,
    q: [f64; 6],
    /// Joint speeds at full slider.
    #[serde(default)]
    qd: [f64; 6],
    period_ms: u64,
    #[serde(default)]
    from_ms: u64,
    /// Stop sending at this time (default: end).
    to_ms: Option<u64>,
    /// Windows with no robot status at all.
    #[serde(default)]
    gaps: Vec<[u64; 2]>,
    /// The reset button: windows in which it reads pressed. Giving the key wires a button
    /// (every robot status carries its level); without it there is none.
    button: Option<Vec<[u64; 2]>>,
}

fn default_profile_id() -> u64 {
    1
}

fn default_margin() -> f64 {
    0.05
}

fn default_model() -> String {
    "ur10".into()
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct Person {
    id: u64,
    /// Floor position (x, y); ignored when the stream has a profile.
    #[serde(default)]
    at: [f64; 2],
    /// Piecewise-linear path `[t_ms, x, y]`, overrides `at`.
    #[serde(default)]
    path: Vec<[f64; 3]>,
    #[serde(default = "default_head")]
    head_z: f64,
    /// Height of the hands when down.
    #[serde(default = "default_hand")]
    hand_z: f64,
    /// Height of the right hand tip while raised.
    #[serde(default)]
    raised_hand_z: Option<f64>,
    /// Windows `[from_ms, to_ms)` with the right hand raised.
    #[serde(default)]
    hand_up: Vec<[u64; 2]>,
    /// Windows `[from_ms, to_ms)` in which the person is in view (empty: always).
    #[serde(default)]
    present: Vec<[u64; 2]>,
}

fn default_head() -> f64 {
    1.7
}

fn default_hand() -> f64 {
    1.0
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct StreamSpec {
    camera: String,
    period_ms: u64,
    #[serde(default)]
    from_ms: u64,
    to_ms: Option<u64>,
    /// Capture time = send time - latency.
    #[serde(default)]
    latency_ms: u64,
    #[serde(default)]
    people: Vec<Person>,
    /// Piecewise-linear separation `[t_ms, metres]`: one person (id 1) is placed along
    /// `profile_azimuth_deg` so that its minimum separation from the robot is this value.
    #[serde(default)]
    profile: Vec<[f64; 2]>,
    #[serde(default)]
    profile_azimuth_deg: f64,
    /// Body id of the profile person (default 1).
    #[serde(default = "default_profile_id")]
    profile_body_id: u64,
    /// Windows in which this stream sends nothing.
    #[serde(default)]
    gaps: Vec<[u64; 2]>,
    /// Sequence epoch (a restarted sender's new connection). A stream with an epoch above 0
    /// numbers its frames from 0 at its start, as a restarted sender does.
    #[serde(default)]
    epoch: u64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct EventSpec {
    t_ms: u64,
    kind: String,
    camera: Option<String>,
    /// Sequence epoch of a frame (a restarted sender's new connection); default 0.
    epoch: Option<u64>,
    seq: Option<u64>,
    capture_ms: Option<u64>,
    #[serde(default)]
    people: Vec<Person>,
    /// `frame`: replace joint `[body index, joint index]` coordinates with these.
    #[serde(default)]
    poke: Vec<Poke>,
    /// `robot`: a single status with these joint angles.
    q: Option<[f64; 6]>,
    qd: Option<[f64; 6]>,
    /// `cloud`: points.
    #[serde(default)]
    points: Vec<[f32; 3]>,
    /// `cloud`: the frame's free-space evidence (a camera with `clears_ghosts`).
    free_space: Option<FreeSpaceSpec>,
    /// `config`: the new `[safety]` section (and optionally new cameras).
    safety: Option<SafetyConfigRaw>,
    /// `findings`: what the robot link finds wrong (replaces the previous set).
    findings: Option<Vec<RobotFinding>>,
    cameras: Option<Vec<CameraSpec>>,
}

/// A depth frame's range image as a Kinect v2 (512 × 424, 16-pixel cells) at a pose would
/// make it: every ray returns at `far_mm` (0: no return), except where `returns` (world points:
/// the arm, a person) are nearer.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct FreeSpaceSpec {
    /// Camera position, m.
    at: [f64; 3],
    /// Intrinsic XYZ Euler angles, degrees (as `[cameras.pose]`).
    euler_deg: [f64; 3],
    far_mm: u16,
    #[serde(default)]
    returns: Vec<[f64; 3]>,
}

impl FreeSpaceSpec {
    fn image(&self) -> Result<RangeImage, String> {
        let [a, b, g] = self.euler_deg;
        let pose = Extrinsics::from_euler_xyz_deg(self.at, a, b, g).map_err(|e| e.to_string())?;
        let k = Intrinsics {
            fx: 365.46 / 16.0,
            fy: 365.46 / 16.0,
            cx: 254.88 / 16.0,
            cy: 205.40 / 16.0,
        };
        let mut img = RangeImage::filled(&pose, &k, 32, 26, self.far_mm);
        for p in &self.returns {
            img.add_return(*p);
        }
        Ok(img)
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct Poke {
    body: usize,
    joint: usize,
    position: [f64; 3],
}

// ---- building inputs ----------------------------------------------------------------------

fn core_config(
    safety: &SafetyConfigRaw,
    cameras: &[CameraSpec],
    model: &RobotModel,
    geom: &GeometryConfig,
    margin: f64,
) -> Result<CoreConfig, String> {
    let mut problems = Vec::new();
    let safety = config::validate(safety, "safety", &mut problems);
    match safety {
        Some(safety) if problems.is_empty() => Ok(CoreConfig::compose(
            safety,
            model.clone(),
            geom,
            cameras
                .iter()
                .map(|c| CameraRequirement {
                    id: c.id.clone(),
                    required: c.required,
                    timeout: Duration::from_millis(c.timeout_ms),
                    view: c.view.as_ref().map(|v| CameraView {
                        extrinsics: Extrinsics::from_euler_xyz_deg(
                            v.at,
                            v.euler_deg[0],
                            v.euler_deg[1],
                            v.euler_deg[2],
                        )
                        .expect("finite view pose"),
                        horizontal_fov_deg: v.horizontal_fov_deg,
                        edge_margin_deg: v.edge_margin_deg,
                    }),
                    clears_ghosts: c.clears_ghosts,
                })
                .collect(),
            Some(margin),
        )),
        _ => Err(format!("{problems:?}")),
    }
}

fn lerp_path(path: &[[f64; 3]], t: f64) -> [f64; 2] {
    let Some(first) = path.first() else {
        return [0.0, 0.0];
    };
    if t <= first[0] {
        return [first[1], first[2]];
    }
    for w in path.windows(2) {
        if t <= w[1][0] {
            let s = (t - w[0][0]) / (w[1][0] - w[0][0]);
            return [
                w[0][1] + s * (w[1][1] - w[0][1]),
                w[0][2] + s * (w[1][2] - w[0][2]),
            ];
        }
    }
    let last = path[path.len() - 1];
    [last[1], last[2]]
}

fn lerp_profile(profile: &[[f64; 2]], t: f64) -> f64 {
    let path: Vec<[f64; 3]> = profile.iter().map(|p| [p[0], p[1], 0.0]).collect();
    lerp_path(&path, t)[0]
}

fn in_windows(windows: &[[u64; 2]], t: u64) -> bool {
    windows.iter().any(|w| t >= w[0] && t < w[1])
}

/// A person as a Kinect v2 skeleton: a vertical column of joints at (x, y), head at `head_z`,
/// hands (wrist, hand, tip) at `hand_z`, the right hand tip raised when asked.
fn skeleton(p: &Person, x: f64, y: f64, raised: bool) -> Body {
    let mut joints: Vec<Option<Joint>> = (0..25)
        .map(|i| {
            Some(Joint {
                position: [x, y, 0.1 + (p.head_z - 0.5) * (i as f64 / 24.0)],
                confidence: 1.0,
            })
        })
        .collect();
    let set = |joints: &mut Vec<Option<Joint>>, k: usize, z: f64| {
        joints[k] = Some(Joint {
            position: [x, y, z],
            confidence: 1.0,
        });
    };
    set(&mut joints, 3, p.head_z); // Kinect v2 Head
    for k in JointSet::KinectV2_25.hand_joints() {
        set(&mut joints, *k, p.hand_z);
    }
    if raised {
        let z = p.raised_hand_z.unwrap_or(p.head_z + 0.3);
        // Right wrist, hand, tip (Kinect v2 10, 11, 23) all go up.
        for (k, dz) in [(10, -0.2), (11, -0.1), (23, 0.0)] {
            set(&mut joints, k, z + dz);
        }
    }
    Body { id: p.id, joints }
}

fn person_at(p: &Person, t: u64) -> Body {
    let [x, y] = if p.path.is_empty() {
        p.at
    } else {
        lerp_path(&p.path, t as f64)
    };
    skeleton(p, x, y, in_windows(&p.hand_up, t))
}

/// Places a standing person along the azimuth so that the separation equals `d` (bisection on
/// the radial distance; separation grows with it once outside the robot).
fn profile_body(
    id: u64,
    d: f64,
    azimuth_deg: f64,
    robot: &geometry::RobotCapsules,
    human: &HumanModel,
) -> Body {
    let p = Person {
        id,
        at: [0.0, 0.0],
        path: vec![],
        head_z: 1.7,
        hand_z: 1.0,
        raised_hand_z: None,
        hand_up: vec![],
        present: vec![],
    };
    let (c, s) = (
        azimuth_deg.to_radians().cos(),
        azimuth_deg.to_radians().sin(),
    );
    let sep = |r: f64| {
        let b = skeleton(&p, r * c, r * s, false);
        let caps = geometry::body_capsules(human, JointSet::KinectV2_25, &b);
        geometry::min_separation(robot, &[caps]).map_or(f64::INFINITY, |x| x.distance_m)
    };
    let (mut lo, mut hi) = (0.0, 20.0);
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if sep(mid) < d {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    skeleton(&p, hi * c, hi * s, false)
}

/// One timed input, sorted by (time, order of kind, order in file).
#[derive(Debug)]
enum Timed {
    Robot,
    Frame { stream: usize, seq: u64 },
    Event(usize),
}

// ---- the runner ---------------------------------------------------------------------------

fn fmt_time(t: Time) -> String {
    let ns = t.as_nanos();
    let (ms, rest) = (ns / 1_000_000, ns % 1_000_000);
    if rest == 0 {
        format!("{ms:>6}")
    } else {
        format!("{ms:>6}.{:03}", rest / 1000)
    }
}

/// Three decimals, with values that round to zero printed as `0.000` (never `-0.000`).
fn f3(x: f64) -> String {
    if x.abs() < 0.0005 {
        "0.000".to_string()
    } else {
        format!("{x:.3}")
    }
}

fn fmt_sep(c: &Controller) -> String {
    let s = c.snapshot();
    let sep = s
        .min_separation_m
        .map_or("none".to_string(), |d| format!("{d:.3}"));
    match (s.protective_separation_m, s.protective_margin_m) {
        (Some(sp), Some(m)) => format!("sep={sep} S_p={sp:.3} margin={}", f3(m)),
        (Some(sp), None) => format!("sep={sep} S_p={sp:.3}"),
        _ => format!("sep={sep}"),
    }
}

/// ` (button, held N ms)` for a button reset; nothing for a request (older transcripts).
fn fmt_source(source: &ResetSource) -> String {
    match source {
        ResetSource::Request => String::new(),
        ResetSource::Button { held_ms } => format!(" (button, held {held_ms} ms)"),
    }
}

struct EchoRobot {
    slider: f64,
    stopped: bool,
}

/// The transcript being written and the robot that echoes its commands: the driver's sink.
struct Lines {
    out: String,
    echo: EchoRobot,
}

impl transcript::Sink for Lines {
    fn output(&mut self, core: &Controller, at: Time, o: Output) {
        let line = fmt_output(&o, core, &mut self.echo);
        writeln!(self.out, "{} {line}", fmt_time(at)).ok();
    }
}

fn fmt_output(o: &Output, c: &Controller, robot: &mut EchoRobot) -> String {
    match o {
        Output::Robot(RobotCommand::SetSpeedFraction(f)) => {
            robot.slider = *f;
            format!("robot set_speed {f:.3}  [{}]", fmt_sep(c))
        }
        Output::Robot(RobotCommand::Stop { deceleration }) => {
            robot.stopped = true;
            format!("robot stop decel={deceleration:.2}")
        }
        Output::Robot(RobotCommand::Resume) => {
            robot.stopped = false;
            "robot resume".to_string()
        }
        Output::StateChanged {
            from,
            to,
            cause,
            limit,
            ..
        } => match (cause, limit) {
            (Some(cause), _) => format!("state {from} -> {to} ({cause})  [{}]", fmt_sep(c)),
            (None, Some(limit)) => format!("state {from} -> {to} ({limit})  [{}]", fmt_sep(c)),
            (None, None) => format!("state {from} -> {to}  [{}]", fmt_sep(c)),
        },
        Output::Alarm(Alarm::Fault(cause)) => format!("alarm fault {cause}"),
        Output::Alarm(Alarm::ResetRejected { reason, source }) => {
            format!("alarm reset rejected{}: {reason}", fmt_source(source))
        }
        Output::Alarm(Alarm::ResetButton(event)) => format!("alarm reset button {event:?}"),
        Output::Alarm(Alarm::ConfigAccepted { deferred }) => {
            format!(
                "alarm config accepted{}",
                if *deferred {
                    " (loosening deferred)"
                } else {
                    ""
                }
            )
        }
        Output::Alarm(Alarm::ConfigApplied) => "alarm config applied in full".to_string(),
        Output::Alarm(Alarm::ResetAccepted { cleared, source }) => {
            format!(
                "alarm reset accepted{}: {}",
                fmt_source(source),
                cleared
                    .iter()
                    .map(ToString::to_string)
                    .collect::<Vec<_>>()
                    .join("; ")
            )
        }
        Output::Alarm(Alarm::AutoStart) => "alarm auto start (daemon_start = auto)".to_string(),
        Output::LatchesChanged(latches) => {
            let list: Vec<String> = latches
                .iter()
                .map(|l| format!("{}: {}", l.kind.as_str(), l.cause))
                .collect();
            format!("latches awaiting reset [{}]", list.join("; "))
        }
    }
}

fn run(sc: &Scenario) -> Result<String, String> {
    let model = RobotModel::by_name(&sc.robot.model).ok_or("unknown model")?;
    let geom = match &sc.geometry {
        Some(raw) => {
            let mut problems = Vec::new();
            GeometryConfig::validate(raw, "geometry", &mut problems)
                .ok_or(format!("{problems:?}"))?
        }
        None => GeometryConfig {
            robot: RobotGeometry::example_ur10(),
            human: HumanModel::example(),
        },
    };
    let cfg = core_config(
        &sc.safety,
        &sc.cameras,
        &model,
        &geom,
        sc.cloud_self_filter_margin_m,
    )?;
    let robot_caps = geometry::robot_capsules(&model, &geom.robot, &sc.robot.q);

    // Timeline.
    let mut timeline: Vec<(u64, u8, usize, Timed)> = Vec::new();
    let mut n = 0usize;
    let robot_end = sc.robot.to_ms.unwrap_or(sc.end_ms);
    let mut t = sc.robot.from_ms;
    while t <= robot_end {
        if !in_windows(&sc.robot.gaps, t) {
            timeline.push((t, 0, n, Timed::Robot));
            n += 1;
        }
        t += sc.robot.period_ms;
    }
    for (i, s) in sc.stream.iter().enumerate() {
        let mut t = s.from_ms;
        while t <= s.to_ms.unwrap_or(sc.end_ms) {
            if !in_windows(&s.gaps, t) {
                // Sequence numbers from the send time: several streams of one camera (one
                // after the other) stay in order.
                timeline.push((
                    t,
                    1,
                    n,
                    Timed::Frame {
                        stream: i,
                        seq: if s.epoch > 0 {
                            (t - s.from_ms) / s.period_ms.max(1)
                        } else {
                            t + 1
                        },
                    },
                ));
                n += 1;
            }
            t += s.period_ms;
        }
    }
    for (i, e) in sc.event.iter().enumerate() {
        timeline.push((e.t_ms, 2, n, Timed::Event(i)));
        n += 1;
    }
    timeline.sort_by_key(|(t, k, n, _)| (*t, *k, *n));

    let mut lines = Lines {
        out: String::new(),
        echo: EchoRobot {
            slider: 1.0,
            stopped: true,
        },
    };
    for line in sc.description.trim().lines() {
        writeln!(lines.out, "# {line}").ok();
    }
    let mut core = Controller::new(cfg, Time::ZERO);
    if let Some(restore) = &sc.restore {
        core.restore_latches(restore.latches.clone(), restore.lost);
    }
    transcript::drain(&mut core, Time::ZERO, &mut lines);
    for (t_ms, _, _, item) in &timeline {
        let now = Time::from_millis(*t_ms);
        // Deadlines first, then the event's own line, then its input: the driver's steps one
        // by one because the `> event` line sits between them.
        transcript::run_until(&mut core, now, &mut lines);
        let echo = &lines.echo;
        let input = match item {
            Timed::Robot => {
                let f = if echo.stopped { 0.0 } else { echo.slider };
                let mut st = status(sc.robot.q, sc.robot.qd.map(|v| v * f), echo.slider);
                // The controller clock advances with every sample (the button needs new ones).
                st.controller_time_s = *t_ms as f64 / 1e3;
                st.reset_input = sc.robot.button.as_ref().map(|w| in_windows(w, *t_ms));
                Input::RobotStatus(st)
            }
            Timed::Frame { stream, seq } => {
                let s = &sc.stream[*stream];
                let bodies = if s.profile.is_empty() {
                    s.people
                        .iter()
                        .filter(|p| p.present.is_empty() || in_windows(&p.present, *t_ms))
                        .map(|p| person_at(p, *t_ms))
                        .collect()
                } else {
                    let d = lerp_profile(&s.profile, *t_ms as f64);
                    vec![profile_body(
                        s.profile_body_id,
                        d,
                        s.profile_azimuth_deg,
                        &robot_caps,
                        &geom.human,
                    )]
                };
                Input::Camera(CameraObservation {
                    camera_id: s.camera.clone(),
                    epoch: s.epoch,
                    seq: *seq,
                    t_capture: Time::from_millis(t_ms.saturating_sub(s.latency_ms)),
                    joint_set: JointSet::KinectV2_25,
                    bodies,
                })
            }
            Timed::Event(i) => {
                let e = &sc.event[*i];
                let slider = echo.slider;
                writeln!(lines.out, "{} > {}", fmt_time(now), e.kind).ok();
                match event_input(e, sc, &model, &geom, slider)? {
                    Some(input) => input,
                    None => continue,
                }
            }
        };
        core.handle_input(now, input);
        transcript::drain(&mut core, now, &mut lines);
    }
    transcript::run_until(&mut core, Time::from_millis(sc.end_ms), &mut lines);
    let Lines { mut out, .. } = lines;
    let s = core.snapshot();
    writeln!(
        out,
        "# end: state {} cause {} speed {:.3} ignored {:?}",
        s.state,
        s.cause.as_deref().unwrap_or("none"),
        s.speed_fraction,
        s.ignored_inputs
    )
    .ok();
    Ok(out)
}

fn status(q: [f64; 6], qd: [f64; 6], slider: f64) -> RobotStatus {
    RobotStatus {
        q,
        qd,
        tcp_pose: [0.0; 6],
        speed_scaling: 1.0,
        target_speed_fraction: slider,
        robot_mode: 7,
        safety_mode: 1,
        runtime_state: 2,
        controller_time_s: 0.0,
        reset_input: None,
    }
}

fn event_input(
    e: &EventSpec,
    sc: &Scenario,
    model: &RobotModel,
    geom: &GeometryConfig,
    slider: f64,
) -> Result<Option<Input>, String> {
    Ok(Some(match e.kind.as_str() {
        "link_down" => Input::RobotLinkDown,
        "link_up" => Input::RobotLinkUp,
        "reset" => Input::OperatorReset,
        "shutdown" => Input::ShutdownRequested,
        "robot" => {
            let mut st = status(e.q.unwrap_or(sc.robot.q), e.qd.unwrap_or([0.0; 6]), slider);
            // Stamped at its send time like the periodic status (the stop supervision judges
            // a report at the moment it describes).
            st.controller_time_s = e.t_ms as f64 / 1e3;
            Input::RobotStatus(st)
        }
        "frame" => {
            let mut bodies: Vec<Body> = e.people.iter().map(|p| person_at(p, e.t_ms)).collect();
            for poke in &e.poke {
                if let Some(Some(j)) = bodies
                    .get_mut(poke.body)
                    .and_then(|b| b.joints.get_mut(poke.joint))
                {
                    j.position = poke.position;
                }
            }
            Input::Camera(CameraObservation {
                camera_id: e.camera.clone().ok_or("frame needs camera")?,
                epoch: e.epoch.unwrap_or(0),
                seq: e.seq.ok_or("frame needs seq")?,
                t_capture: Time::from_millis(e.capture_ms.unwrap_or(e.t_ms)),
                joint_set: JointSet::KinectV2_25,
                bodies,
            })
        }
        "cloud" => Input::PointCloud(PointCloudObservation {
            camera_id: e.camera.clone().ok_or("cloud needs camera")?,
            epoch: e.epoch.unwrap_or(0),
            seq: e.seq.ok_or("cloud needs seq")?,
            t_capture: Time::from_millis(e.capture_ms.unwrap_or(e.t_ms)),
            points: e.points.clone(),
            free_space: match &e.free_space {
                Some(spec) => Some(Box::new(spec.image()?)),
                None => None,
            },
        }),
        "config" => {
            let safety = e.safety.as_ref().ok_or("config needs safety")?;
            let cameras = e.cameras.as_deref().unwrap_or(&sc.cameras);
            Input::ConfigChanged(Box::new(core_config(
                safety,
                cameras,
                model,
                geom,
                sc.cloud_self_filter_margin_m,
            )?))
        }
        "findings" => Input::RobotFindings(e.findings.clone().unwrap_or_default()),
        "note" => return Ok(None),
        other => return Err(format!("unknown event kind {other:?}")),
    }))
}

// ---- the test -----------------------------------------------------------------------------

fn scenario_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/scenarios")
}

fn check(path: &Path) -> Result<(), String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let sc: Scenario = toml::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
    let got = run(&sc).map_err(|e| format!("{}: {e}", path.display()))?;
    // Determinism: a second run gives byte-identical output.
    let again = run(&sc).map_err(|e| format!("{}: {e}", path.display()))?;
    if got != again {
        return Err(format!("{}: two runs differ", path.display()));
    }
    let expected_path = path.with_extension("expected");
    if std::env::var_os("UPDATE_EXPECT").is_some() {
        std::fs::write(&expected_path, &got).map_err(|e| e.to_string())?;
        return Ok(());
    }
    let want = std::fs::read_to_string(&expected_path).map_err(|e| {
        format!(
            "{}: {e} (run with UPDATE_EXPECT=1)",
            expected_path.display()
        )
    })?;
    if want != got {
        let diff: Vec<String> = want
            .lines()
            .zip(got.lines())
            .enumerate()
            .filter(|(_, (a, b))| a != b)
            .take(5)
            .map(|(i, (a, b))| format!("line {}:\n  want {a}\n  got  {b}", i + 1))
            .collect();
        return Err(format!(
            "{}: transcript differs ({} vs {} lines)\n{}",
            path.display(),
            want.lines().count(),
            got.lines().count(),
            diff.join("\n")
        ));
    }
    Ok(())
}

#[test]
fn scenario_transcripts_match_golden_files() {
    let mut files: Vec<PathBuf> = std::fs::read_dir(scenario_dir())
        .map(|d| {
            d.flatten()
                .map(|e| e.path())
                .filter(|p| p.extension().is_some_and(|x| x == "toml"))
                .collect()
        })
        .unwrap_or_default();
    files.sort();
    assert!(
        files.len() >= 20,
        "expected a scenario per rule, found {}",
        files.len()
    );
    let failures: BTreeMap<String, String> = files
        .iter()
        .filter_map(|f| check(f).err().map(|e| (f.display().to_string(), e)))
        .collect();
    assert!(
        failures.is_empty(),
        "{}",
        failures.values().cloned().collect::<Vec<_>>().join("\n\n")
    );
}
