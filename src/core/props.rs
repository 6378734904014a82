//! Property tests of the core's invariants (issue 3), over random input orders and timings:
//! 1. no speed > 0 command (set_speed, resume) while a required camera is stale or the
//!    separation is at or below the stop distance;
//! 2. the zones law's fraction is monotone non-increasing as the separation decreases;
//! 3. the commanded speed never rises faster than the ramp;
//! 4. the same inputs give the same outputs;
//! 5. after a shutdown request the last output is a stop;
//! 6. no `Resume` from a latched manual stop (a pose stop) without an accepted operator reset,
//!    whatever config changes arrive meanwhile (one disables the pose stop and makes its
//!    restart policy `auto`).
//!
//! The oracles are independent of the core's bookkeeping: staleness from the frame times the
//! test sent, separation from `geometry` on the bodies the test sent.

use proptest::prelude::*;

use super::config::{Law, Zones};
use super::input::{Body, Input, RobotStatus};
use super::law::zones_fraction;
use super::output::{Alarm, Output, ResetSource, RobotCommand};
use super::state::StateName;
use super::tests::{SAFETY_TOML, core_config, frame, robot, standing};
use super::time::Time;
use super::{Controller, CoreConfig, transcript};
use crate::geometry;

const RADII: [f64; 9] = [0.5, 0.9, 1.0, 1.05, 1.2, 1.5, 1.9, 2.1, 3.0];
const AZIMUTHS: [f64; 4] = [0.0, 90.0, 180.0, 270.0];

/// One step of a random run. Between steps the harness streams: robot status every 20 ms
/// while the robot stream is on, a frame every 33 ms from each camera whose stream is on.
#[derive(Debug, Clone)]
enum Op {
    /// Let time pass (streams keep flowing; the core is woken at its deadlines).
    Wait(u64),
    /// Camera 0 (required) or 1 (optional) now sees these grid cells occupied.
    See {
        cam: usize,
        cells: Vec<usize>,
        raised: bool,
    },
    /// Start or stop a camera stream.
    ToggleCamera(usize),
    /// Start or stop the robot status stream.
    ToggleRobot,
    /// Capture latency of camera frames, ms.
    Latency(u64),
    RobotImplausible,
    LinkDown,
    LinkUp,
    Reset,
    /// The reset button is now pressed (true) or released: its level rides on the robot
    /// samples, so presses of every length happen between the other operations.
    Button(bool),
    /// Config change: stop distance 1.0 (base) or 1.3 (tighter).
    Config(bool),
    /// Config change that loosens the pose stop: disabled, restart policy `auto`.
    LoosePose,
}

fn op() -> impl Strategy<Value = Op> {
    prop_oneof![
        6 => (1u64..900).prop_map(Op::Wait),
        4 => (0usize..2, prop::collection::vec(0usize..36, 0..3), prop::bool::weighted(0.15))
            .prop_map(|(cam, cells, raised)| Op::See { cam, cells, raised }),
        2 => (0usize..2).prop_map(Op::ToggleCamera),
        1 => Just(Op::ToggleRobot),
        1 => (0u64..80).prop_map(Op::Latency),
        1 => Just(Op::RobotImplausible),
        1 => Just(Op::LinkDown),
        1 => Just(Op::LinkUp),
        1 => Just(Op::Reset),
        2 => any::<bool>().prop_map(Op::Button),
        1 => any::<bool>().prop_map(Op::Config),
        1 => Just(Op::LoosePose),
    ]
}

fn cell_body(cell: usize, raised: bool) -> Body {
    // Body id = cell: the same id is always at the same place (no teleport).
    let r = RADII[cell % RADII.len()];
    let a = AZIMUTHS[cell / RADII.len() % AZIMUTHS.len()].to_radians();
    standing(cell as u64 + 1, r * a.cos(), r * a.sin(), raised)
}

fn config(tight: bool) -> CoreConfig {
    let text = if tight {
        SAFETY_TOML.replace("stop_distance_m = 1.0", "stop_distance_m = 1.3")
    } else {
        SAFETY_TOML.to_string()
    };
    let mut cfg = core_config(&text);
    cfg.cameras.push(super::CameraRequirement {
        id: "cam1".into(),
        required: false,
        timeout: std::time::Duration::from_millis(100),
        view: None,
        clears_ghosts: false,
    });
    cfg
}

/// One output with the time it was produced and what the test knew at that moment.
#[derive(Debug, Clone, PartialEq)]
struct Logged {
    t: Time,
    out: Output,
    required_stale: bool,
    separation: Option<f64>,
    stop_distance: f64,
}

struct Harness {
    core: Controller,
    now: Time,
    seq: [u64; 2],
    /// Latest frame per camera: capture time and bodies.
    last: [Option<(Time, Vec<Body>)>; 2],
    log: Vec<Logged>,
    robot_caps: geometry::RobotCapsules,
    cells: [(Vec<usize>, bool); 2],
    camera_on: [bool; 2],
    robot_on: bool,
    latency_ms: u64,
    next_robot: Time,
    next_frame: [Time; 2],
    button: bool,
}

/// Logs each output with what the test knew when it was produced (the oracle).
struct Observer<'a> {
    /// Latest frame per camera: capture time and bodies.
    last: &'a [Option<(Time, Vec<Body>)>; 2],
    robot_caps: &'a geometry::RobotCapsules,
    log: &'a mut Vec<Logged>,
}

impl Observer<'_> {
    /// Whether the required camera is stale at `now`, and the true separation over the fresh
    /// cameras' bodies.
    fn oracle(&self, core: &Controller, now: Time) -> (bool, Option<f64>) {
        let timeouts = core
            .config()
            .cameras
            .iter()
            .map(|c| c.timeout)
            .collect::<Vec<_>>();
        let fresh = |i: usize| {
            self.last[i]
                .as_ref()
                .is_some_and(|(t, _)| now < t.saturating_add(timeouts[i]))
        };
        let human = &core.config().human;
        let mut sep: Option<f64> = None;
        for i in 0..2 {
            if !fresh(i) {
                continue;
            }
            if let Some((_, bodies)) = &self.last[i] {
                let caps: Vec<_> = bodies
                    .iter()
                    .map(|b| geometry::body_capsules(human, super::JointSet::KinectV2_25, b))
                    .collect();
                if let Some(c) = geometry::min_separation(self.robot_caps, &caps) {
                    sep = Some(sep.map_or(c.distance_m, |s: f64| s.min(c.distance_m)));
                }
            }
        }
        (!fresh(0), sep)
    }
}

impl transcript::Sink for Observer<'_> {
    fn output(&mut self, core: &Controller, at: Time, out: Output) {
        let (required_stale, separation) = self.oracle(core, at);
        let stop_distance = match &core.config().safety.law {
            Law::Zones(z) => z.stop_distance_m,
            Law::Iso15066(_) => 0.0,
        };
        self.log.push(Logged {
            t: at,
            out,
            required_stale,
            separation,
            stop_distance,
        });
    }
}

const ROBOT_PERIOD: std::time::Duration = std::time::Duration::from_millis(20);
const FRAME_PERIOD: std::time::Duration = std::time::Duration::from_millis(33);

impl Harness {
    fn new() -> Harness {
        let cfg = config(false);
        let q = match robot() {
            Input::RobotStatus(s) => s.q,
            _ => [0.0; 6],
        };
        let robot_caps = geometry::robot_capsules(&cfg.robot, &cfg.geometry, &q);
        let mut h = Harness {
            core: Controller::new(cfg, Time::ZERO),
            now: Time::ZERO,
            seq: [0, 0],
            last: [None, None],
            log: Vec::new(),
            robot_caps,
            cells: [(vec![], false), (vec![], false)],
            camera_on: [true, true],
            robot_on: true,
            latency_ms: 0,
            next_robot: Time::ZERO,
            next_frame: [Time::ZERO, Time::from_millis(7)],
            button: false,
        };
        h.drain();
        h
    }

    /// The core and what the test knows, borrowed apart so the driver can run the one while
    /// the other logs.
    fn parts(&mut self) -> (&mut Controller, Observer<'_>) {
        (
            &mut self.core,
            Observer {
                last: &self.last,
                robot_caps: &self.robot_caps,
                log: &mut self.log,
            },
        )
    }

    fn drain(&mut self) {
        let now = self.now;
        let (core, mut observer) = self.parts();
        transcript::drain(core, now, &mut observer);
    }

    fn input(&mut self, input: Input) {
        let now = self.now;
        let (core, mut observer) = self.parts();
        transcript::feed(core, now, input, &mut observer);
    }

    fn send_frame(&mut self, cam: usize) {
        self.seq[cam] += 1;
        let capture = Time::from_nanos(
            self.now
                .as_nanos()
                .saturating_sub(self.latency_ms * 1_000_000)
                .max(self.last[cam].as_ref().map_or(0, |(t, _)| t.as_nanos())),
        );
        let (cells, raised) = self.cells[cam].clone();
        let bodies: Vec<Body> = cells.iter().map(|c| cell_body(*c, raised)).collect();
        let Input::Camera(mut obs) = frame(self.seq[cam], capture, bodies.clone()) else {
            return;
        };
        obs.camera_id = if cam == 0 {
            "cam0".into()
        } else {
            "cam1".into()
        };
        self.last[cam] = Some((capture, bodies));
        self.input(Input::Camera(obs));
    }

    /// The next robot status or camera frame of the streams that are on.
    fn next_stream(&self) -> Option<Time> {
        let robot = self.robot_on.then_some(self.next_robot);
        let cameras = (0..2).filter_map(|cam| self.camera_on[cam].then_some(self.next_frame[cam]));
        robot.into_iter().chain(cameras).min()
    }

    /// Advances to `until`: the streams' inputs before `until` at their times, the core's
    /// deadlines (up to and including `until`) fired by the shared driver in between.
    fn advance_to(&mut self, until: Time) {
        loop {
            let Some(next) = self.next_stream().filter(|t| *t < until) else {
                let (core, mut observer) = self.parts();
                transcript::run_until(core, until, &mut observer);
                self.now = until.max(self.now);
                return;
            };
            let (core, mut observer) = self.parts();
            transcript::run_until(core, next, &mut observer);
            self.now = next.max(self.now);
            if self.robot_on && self.next_robot <= self.now {
                self.next_robot = self.now.saturating_add(ROBOT_PERIOD);
                if let Input::RobotStatus(s) = robot() {
                    self.input(Input::RobotStatus(RobotStatus {
                        reset_input: Some(self.button),
                        controller_time_s: self.now.as_secs_f64(),
                        ..s
                    }));
                }
            }
            for cam in 0..2 {
                if self.camera_on[cam] && self.next_frame[cam] <= self.now {
                    self.next_frame[cam] = self.now.saturating_add(FRAME_PERIOD);
                    self.send_frame(cam);
                }
            }
        }
    }

    fn apply(&mut self, op: &Op) {
        match op {
            Op::Wait(ms) => {
                let until = self
                    .now
                    .saturating_add(std::time::Duration::from_millis(*ms));
                self.advance_to(until);
                // A spurious wake-up is allowed and must change nothing unsafe.
                self.core.handle_timeout(self.now);
                self.drain();
            }
            Op::See { cam, cells, raised } => {
                let mut cells = cells.clone();
                cells.sort_unstable();
                cells.dedup();
                self.cells[*cam] = (cells, *raised);
            }
            Op::ToggleCamera(cam) => {
                self.camera_on[*cam] = !self.camera_on[*cam];
                self.next_frame[*cam] = self.now;
            }
            Op::ToggleRobot => {
                self.robot_on = !self.robot_on;
                self.next_robot = self.now;
            }
            Op::Latency(ms) => self.latency_ms = *ms,
            Op::RobotImplausible => {
                if let Input::RobotStatus(s) = robot() {
                    self.input(Input::RobotStatus(RobotStatus { q: [7.0; 6], ..s }));
                }
            }
            Op::LinkDown => self.input(Input::RobotLinkDown),
            Op::LinkUp => self.input(Input::RobotLinkUp),
            Op::Reset => self.input(Input::OperatorReset),
            Op::Button(pressed) => self.button = *pressed,
            Op::Config(tight) => self.input(Input::ConfigChanged(Box::new(config(*tight)))),
            Op::LoosePose => {
                let text = SAFETY_TOML
                    .replace("enabled = true", "enabled = false")
                    .replace("pose_stop = \"manual\"", "pose_stop = \"auto\"");
                let mut cfg = config(false);
                cfg.safety = core_config(&text).safety;
                self.input(Input::ConfigChanged(Box::new(cfg)));
            }
        }
    }
}

fn run(ops: &[Op], shutdown: bool) -> Harness {
    let mut h = Harness::new();
    for op in ops {
        h.apply(op);
    }
    if shutdown {
        h.input(Input::ShutdownRequested);
        for op in ops.iter().take(5) {
            h.apply(op);
        }
    }
    h
}

fn speeds_up(o: &Output) -> bool {
    matches!(
        o,
        Output::Robot(RobotCommand::Resume) | Output::Robot(RobotCommand::SetSpeedFraction(_))
    )
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    #[test]
    fn no_motion_while_stale_or_inside_stop_distance(ops in prop::collection::vec(op(), 1..80)) {
        let h = run(&ops, false);
        for l in &h.log {
            if speeds_up(&l.out) {
                prop_assert!(!l.required_stale, "{:?} at {:?} with the required camera stale", l.out, l.t);
                if let Some(d) = l.separation {
                    prop_assert!(d > l.stop_distance, "{:?} at {:?} with separation {d} <= {}", l.out, l.t, l.stop_distance);
                }
            }
        }
    }

    #[test]
    fn no_resume_from_a_latched_manual_stop_without_an_accepted_reset(ops in prop::collection::vec(op(), 1..80)) {
        // Every pose stop here is manual: the only config with an `auto` pose policy also
        // disables the pose stop, and re-enabling merges to `manual`.
        let h = run(&ops, false);
        let mut latched = false;
        for l in &h.log {
            match &l.out {
                Output::StateChanged { to: StateName::PoseStop, .. } => latched = true,
                Output::Alarm(Alarm::ResetAccepted { .. }) => latched = false,
                Output::Robot(RobotCommand::Resume) => {
                    prop_assert!(!latched, "resume at {:?} from a latched pose stop without an accepted reset", l.t);
                }
                _ => {}
            }
        }
    }

    #[test]
    fn a_button_reset_is_only_a_released_press_of_the_allowed_length(ops in prop::collection::vec(op(), 1..80)) {
        let h = run(&ops, false);
        let timing = super::reset_button::ButtonTiming::STANDARD;
        let (min, max) = (timing.min_press.as_millis() as u64, timing.max_press.as_millis() as u64);
        for l in &h.log {
            if let Output::Alarm(Alarm::ResetAccepted { source: ResetSource::Button { held_ms }, .. }
                | Alarm::ResetRejected { source: ResetSource::Button { held_ms }, .. }) = &l.out
            {
                prop_assert!((min..=max).contains(held_ms), "a button reset at {:?} after a press of {held_ms} ms", l.t);
            }
        }
    }

    #[test]
    fn speed_never_rises_faster_than_the_ramp(ops in prop::collection::vec(op(), 1..80)) {
        let h = run(&ops, false);
        let cfg = config(false);
        let (ramp, floor) = (cfg.safety.speed_ramp_per_s, cfg.safety.min_speed_fraction);
        let mut prev: Option<(Time, f64)> = None;
        for l in &h.log {
            match &l.out {
                Output::Robot(RobotCommand::Stop { .. }) => prev = None,
                Output::Robot(RobotCommand::SetSpeedFraction(f)) => {
                    prop_assert!(*f >= floor - 1e-12 && *f <= 1.0, "fraction {f} outside [floor, 1]");
                    match prev {
                        // The first command after a stop is at most the floor.
                        None => prop_assert!(*f <= floor + 1e-12, "restart at {f} above the floor"),
                        Some((t0, f0)) => {
                            let dt = l.t.saturating_duration_since(t0).as_secs_f64();
                            prop_assert!(*f - f0 <= ramp * dt + 1e-9, "rose {f0} -> {f} in {dt} s");
                        }
                    }
                    prev = Some((l.t, *f));
                }
                _ => {}
            }
        }
    }

    #[test]
    fn same_inputs_same_outputs(ops in prop::collection::vec(op(), 1..60)) {
        let a = run(&ops, true);
        let b = run(&ops, true);
        prop_assert_eq!(&a.log, &b.log);
        prop_assert_eq!(a.core.snapshot(), b.core.snapshot());
        let ja = serde_json::to_string(&a.core.snapshot()).unwrap_or_default();
        let jb = serde_json::to_string(&b.core.snapshot()).unwrap_or_default();
        prop_assert_eq!(ja, jb);
    }

    #[test]
    fn last_output_after_shutdown_is_a_stop(ops in prop::collection::vec(op(), 0..60)) {
        let h = run(&ops, true);
        let last = h.log.last().map(|l| &l.out);
        prop_assert!(matches!(last, Some(Output::Robot(RobotCommand::Stop { .. }))), "last output {last:?}");
        prop_assert_eq!(h.core.poll_timeout(), None);
    }

    #[test]
    fn zones_fraction_is_monotone_in_separation(
        stop in 0.0f64..3.0,
        extra in 0.0f64..2.0,
        d1 in -1.0f64..6.0,
        d2 in -1.0f64..6.0,
    ) {
        let z = Zones { stop_distance_m: stop, slow_distance_m: stop + extra };
        let (near, far) = if d1 <= d2 { (d1, d2) } else { (d2, d1) };
        let f = |d| zones_fraction(&z, d).unwrap_or(0.0);
        prop_assert!(f(near) <= f(far), "f({near}) = {} > f({far}) = {}", f(near), f(far));
    }

    #[test]
    fn allowed_speed_is_monotone_in_the_person_distance(cell_a in 0usize..36, cell_b in 0usize..36) {
        // The controller's own verdict for one person: closer never allows more.
        let allowed = |cell: usize| {
            let mut c = Controller::new(config(false), Time::ZERO);
            c.handle_input(Time::from_millis(1), robot());
            c.handle_input(
                Time::from_millis(2),
                frame(1, Time::from_millis(2), vec![cell_body(cell, false)]),
            );
            let s = c.snapshot();
            (s.min_separation_m.unwrap_or(f64::INFINITY), s.allowed_fraction)
        };
        let (sa, fa) = allowed(cell_a);
        let (sb, fb) = allowed(cell_b);
        if sa <= sb {
            prop_assert!(fa <= fb, "separation {sa} allows {fa} > {fb} at {sb}");
        } else {
            prop_assert!(fb <= fa, "separation {sb} allows {fb} > {fa} at {sa}");
        }
    }

    #[test]
    fn pruned_fusion_equals_the_exhaustive_minimum(
        cells0 in prop::collection::vec(0usize..36, 0..6),
        cells1 in prop::collection::vec(0usize..36, 0..6),
    ) {
        // The core's pruned search must find exactly what an exhaustive search finds.
        let mut h = Harness::new();
        h.input(robot());
        for (cam, cells) in [(0, &cells0), (1, &cells1)] {
            h.apply(&Op::See { cam, cells: cells.clone(), raised: false });
            h.send_frame(cam);
        }
        let now = h.now;
        let (core, observer) = h.parts();
        let (_, oracle) = observer.oracle(core, now);
        let got = h.core.snapshot().min_separation_m;
        match (got, oracle) {
            (Some(a), Some(b)) => prop_assert!((a - b).abs() < 1e-12, "core {a} vs exhaustive {b}"),
            (a, b) => prop_assert_eq!(a, b),
        }
    }
}
