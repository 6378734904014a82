//! `Controller`: the safety state machine, and the map of one decision cycle. Inputs and
//! timeouts go in; robot commands, state changes and alarms come out. Every decision happens
//! in `step`, once per input or timeout (the "cycle"), in a fixed order:
//!
//! 1. a deferred config change applies, if it may (`reconfig.rs`);
//! 2. stop supervision: while stopped, the robot's latest report (judged at the moment it
//!    describes) must stay inside the stop's envelope (`supervise.rs`), then the fault
//!    condition of the inputs, a stop that is not effective first (`faults.rs`);
//! 3. the separation law over the fresh data (`eval.rs`, `fusion.rs`, `law.rs`);
//! 4. the latches (`latch.rs`: `Latches`) advance with this cycle's evidence: implausible
//!    data, the fault, the separation (`eval.rs`), the pose (raised hands: `pose.rs`);
//! 5. the lifecycle [`Phase`] (the first start);
//! 6. [`decide`](Controller::decide) the state (pure priority) and
//!    [`transition`](Controller::transition) to it (outputs, the stop);
//! 7. the speed ramp (`ramp.rs`).
//!
//! Deadlines are derived from the state on each call and named ([`Timer`], `timer.rs`).
//!
//! The contract with the shell (quinn-proto's shape), in calling order:
//! - [`new`](Controller::new), then [`restore_latches`](Controller::restore_latches) with what
//!   the state file kept (when there is one), then drain [`poll_output`](Controller::poll_output);
//! - for each input, [`handle_input`](Controller::handle_input); when nothing arrives by
//!   [`poll_timeout`](Controller::poll_timeout), [`handle_timeout`](Controller::handle_timeout);
//!   after either, drain `poll_output` and re-read `poll_timeout`;
//! - the queries ([`state`](Controller::state), [`snapshot`](Controller::snapshot), ...) show
//!   the last cycle; `Input::ShutdownRequested` ends it, every call after is a no-op.
//!
//! What each input does before the cycle is `controller/intake.rs`; the operator reset and
//! start, `controller/reset.rs`. See `docs/safety.md` for the rules and the hazards they
//! cover, and `docs/ARCHITECTURE.md` for where new rules plug in.

use std::collections::{BTreeMap, VecDeque};

use super::config::{CoreConfig, Law, ResetPolicy};
use super::eval::{self, Evaluation};
use super::faults::{self, IgnoreReason};
use super::ghosts::Ghosts;
use super::input::Input;
use super::latch::{Evidence, LatchKind, Latches, PersistedLatch};
use super::output::{Alarm, Output, ResetSource, RobotCommand};
use super::pose::RaisedHands;
use super::ramp::SpeedRamp;
use super::reset_button::ResetButton;
use super::snapshot::{self, CoreSnapshot, EventRecord};
use super::state::{Cause, SafetyState, SpeedLimit, StateName};
use super::supervise::StopSupervisor;
use super::time::Time;
use super::timer::Timer;
use super::track::{CameraTrack, RobotTrack};

mod intake;
mod reset;

/// How many state changes the snapshot keeps.
pub const EVENT_HISTORY: usize = 50;

/// The core's lifecycle. The phase changes inside `step` (data decides when), so it is a state
/// enum, not a typestate: the shell holds one `Controller` across the change.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Stopped until every required input is there for the first time.
    Startup,
    /// Started once (never goes back to `Startup`: later input problems are faults).
    Running,
    /// Shut down: the final stop was the last output; every entry point is a no-op.
    Finished,
}

/// The safety core.
#[derive(Debug)]
pub struct Controller {
    cfg: CoreConfig,
    /// A loosening config waiting for a stop or a clear cell.
    pending: Option<Box<CoreConfig>>,
    phase: Phase,
    state: SafetyState,
    state_since: Time,
    now: Time,
    outputs: VecDeque<Output>,
    cameras: Vec<CameraTrack>,
    robot: RobotTrack,
    latches: Latches,
    /// The start interlock: an operator start was given (or `daemon_start = "auto"`).
    start_given: bool,
    raised: RaisedHands,
    /// Persons the tracker lost.
    ghosts: Ghosts,
    ramp: SpeedRamp,
    stop_supervisor: StopSupervisor,
    /// The reset button (`[robot.reset_input]`), timed from the robot state samples.
    button: ResetButton,
    eval: Option<Evaluation>,
    events: VecDeque<EventRecord>,
    ignored: BTreeMap<IgnoreReason, u64>,
}

impl Controller {
    /// A core in `startup` at `now` (the shell's monotonic clock). Its first output is a stop:
    /// whatever the robot was doing before cellguard started, it stays stopped until every
    /// required input is fresh. Drain `poll_output` before feeding the first input.
    #[must_use]
    pub fn new(config: CoreConfig, now: Time) -> Controller {
        let cameras = config
            .cameras
            .iter()
            .cloned()
            .map(CameraTrack::new)
            .collect();
        let mut c = Controller {
            cfg: config,
            pending: None,
            phase: Phase::Startup,
            state: SafetyState::Startup,
            state_since: now,
            now,
            outputs: VecDeque::new(),
            cameras,
            robot: RobotTrack::default(),
            latches: Latches::default(),
            start_given: false,
            raised: RaisedHands::default(),
            ghosts: Ghosts::default(),
            ramp: SpeedRamp::stopped(now),
            stop_supervisor: StopSupervisor::default(),
            button: ResetButton::default(),
            eval: None,
            events: VecDeque::new(),
            ignored: BTreeMap::new(),
        };
        c.push_stop(now);
        c.record_event(now, None);
        c
    }

    /// Restores the latches the state file kept. Call it once, right after `new` and before
    /// any input (a latch restored later is armed at that later time), then drain
    /// `poll_output`: it announces the restored list (`Output::LatchesChanged`).
    /// Hazard (F5): a crash or restart releasing a latched stop. Every restored latch is held
    /// and released only by an operator reset, whatever the policy. `lost` (the state file of
    /// a host that had one is missing, unreadable or corrupt) latches a fault of its own.
    pub fn restore_latches(&mut self, latches: Vec<PersistedLatch>, lost: bool) {
        self.latches.restore(latches, lost, self.now);
        self.announce_latches();
    }

    /// The latches that need an operator reset now (what the state file must hold). The
    /// shell need not poll it: every change of this list is an `Output::LatchesChanged`.
    #[must_use]
    pub fn manual_latches(&self) -> Vec<PersistedLatch> {
        self.latches.manual(&self.cfg.safety)
    }

    /// Whether the robot waits for an operator start (the start interlock): an operator reset
    /// now would give it. As of the last cycle, like every query.
    #[must_use]
    pub fn awaiting_operator_start(&self) -> bool {
        self.phase == Phase::Startup && !self.start_permitted()
    }

    fn start_permitted(&self) -> bool {
        self.start_given || self.cfg.safety.restart.daemon_start == ResetPolicy::Auto
    }

    /// The state the last cycle entered. It changes only inside `handle_input` /
    /// `handle_timeout`, and each change is also an `Output::StateChanged`.
    #[must_use]
    pub fn state(&self) -> &SafetyState {
        &self.state
    }

    /// The lifecycle phase.
    #[must_use]
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// The configuration in force (a deferred loosening change is not in it yet; it enters at
    /// the start of a cycle, with `Alarm::ConfigApplied`).
    #[must_use]
    pub fn config(&self) -> &CoreConfig {
        &self.cfg
    }

    /// Whether a loosening config change is waiting.
    #[must_use]
    pub fn has_pending_config(&self) -> bool {
        self.pending.is_some()
    }

    /// The next output, oldest first. Call until it returns `None` after every
    /// `handle_input` / `handle_timeout` (and after `new`), and forward robot commands in this
    /// order: a `SetSpeedFraction` before a `Resume` is what keeps a resume at the floor
    /// speed. Outputs are not dropped if not polled; they queue.
    #[must_use]
    pub fn poll_output(&mut self) -> Option<Output> {
        self.outputs.pop_front()
    }

    /// The next time at which `handle_timeout` must be called even if no input arrives
    /// (staleness, latch releases, pose hold times, ramp ticks; [`poll_timer`] says which).
    ///
    /// The value may change after any `handle_input` or `handle_timeout`: re-read it after
    /// each. `None` when nothing is due (and always after shutdown).
    ///
    /// [`poll_timer`]: Controller::poll_timer
    #[must_use]
    pub fn poll_timeout(&self) -> Option<Time> {
        self.poll_timer().map(|(_, t)| t)
    }

    /// The next deadline and which one it is (see `poll_timeout`).
    #[must_use]
    pub fn poll_timer(&self) -> Option<(Timer, Time)> {
        if self.phase == Phase::Finished {
            return None;
        }
        let now = self.now;
        let mut next: Option<(Timer, Time)> = None;
        let mut consider = |timer: Timer, t: Time| {
            if t > now && next.is_none_or(|(_, n)| t < n) {
                next = Some((timer, t));
            }
        };
        for (i, c) in self.cameras.iter().enumerate() {
            if let Some(t) = c.next_deadline(now) {
                consider(Timer::CameraStale(i), t);
            }
        }
        if let Some(t) = self.robot.deadline(self.cfg.safety.robot_state_timeout) {
            consider(Timer::RobotStale, t);
        }
        for (kind, t) in self.latches.release_deadlines(&self.cfg.safety) {
            consider(Timer::LatchRelease(kind), t);
        }
        if self.latches.get(LatchKind::Pose).is_none()
            && let Some(pose) = &self.cfg.safety.pose_stop
        {
            for t in self.raised.hold_deadlines(pose) {
                consider(Timer::PoseHold, t);
            }
        }
        if self.state.is_moving()
            && let Some(t) = self.ramp.tick_deadline(self.target())
        {
            consider(Timer::RampTick, t);
        }
        next
    }

    /// Feeds one input received at `now` (the shell's monotonic clock when it arrived) and
    /// runs one full decision cycle. Afterwards drain `poll_output` and re-read
    /// `poll_timeout`: both may have changed.
    ///
    /// `now` earlier than a previous call is clamped to it: time never runs backwards in the
    /// core. After `Input::ShutdownRequested` every call is a no-op.
    pub fn handle_input(&mut self, now: Time, input: Input) {
        if self.phase == Phase::Finished {
            // Hazard: a command after the final stop. Nothing leaves the core after shutdown.
            return;
        }
        let now = now.max(self.now);
        self.now = now;
        match input {
            Input::Camera(obs) => self.on_camera(now, obs),
            Input::PointCloud(obs) => self.on_cloud(now, obs),
            Input::RobotStatus(st) => self.on_robot_status(now, st),
            Input::RobotLinkUp => self.robot.link_up(),
            Input::RobotLinkDown => {
                self.robot.link_down();
                // A running press has no known end now: it does not count.
                self.button.interrupted();
            }
            Input::RobotFindings(findings) => self.robot.findings = findings,
            Input::ConfigChanged(cfg) => self.on_config(*cfg),
            Input::OperatorReset => self.on_reset(now, ResetSource::Request),
            Input::ShutdownRequested => {
                self.shutdown(now);
                return;
            }
        }
        self.step(now);
    }

    /// Advances time to `now` without input and runs one decision cycle. Call it at (or
    /// after) the time `poll_timeout` returned; a spurious early call is safe (the cycle finds
    /// nothing due and changes nothing unsafe). Afterwards drain `poll_output` and re-read
    /// `poll_timeout`. `now` is clamped as in `handle_input`; a no-op after shutdown.
    pub fn handle_timeout(&mut self, now: Time) {
        if self.phase == Phase::Finished {
            return;
        }
        let now = now.max(self.now);
        tracing::trace!(timer = ?self.poll_timer(), "core timeout");
        self.now = now;
        self.step(now);
    }

    /// Everything `/api/status` needs from the core, as of the last cycle (building it
    /// changes nothing in the core).
    #[must_use]
    pub fn snapshot(&self) -> CoreSnapshot {
        snapshot::build(self.view())
    }

    fn view(&self) -> snapshot::View<'_> {
        snapshot::View {
            now: self.now,
            cfg: &self.cfg,
            pending: self.pending.is_some(),
            state: &self.state,
            since: self.state_since,
            speed_fraction: self.ramp.commanded(),
            eval: self.eval.as_ref(),
            cameras: &self.cameras,
            robot: &self.robot,
            events: &self.events,
            ignored: &self.ignored,
            latches: &self.latches,
            awaiting_operator_start: self.awaiting_operator_start(),
            ghosts: self.ghosts.list(),
        }
    }

    fn shutdown(&mut self, now: Time) {
        self.phase = Phase::Finished;
        let to = SafetyState::Fault {
            cause: Cause::Shutdown,
            since: now,
        };
        self.transition(now, to);
        // Hazard: cellguard exits and the robot keeps going. The last output is a stop.
        if !matches!(
            self.outputs.back(),
            Some(Output::Robot(RobotCommand::Stop { .. }))
        ) {
            self.push_stop(now);
        }
    }

    // ---- the cycle ---------------------------------------------------------------------

    /// One decision cycle, in the order of the module docs.
    fn step(&mut self, now: Time) {
        self.maybe_apply_pending();
        let started = self.phase != Phase::Startup;
        // Stop supervision: in every stopped state the robot's report must stay inside the
        // stop's envelope (`supervise.rs`).
        let fresh = self
            .robot
            .is_fresh(now, self.cfg.safety.robot_state_timeout)
            .then(|| self.robot.status.as_ref().map(|(s, _)| s))
            .flatten();
        let not_effective = !self.state.is_moving()
            && self.stop_supervisor.observe(
                now,
                fresh,
                &self.robot.clock,
                self.cfg.safety.robot_state_timeout,
            );
        let fault = faults::condition(
            &self.cfg,
            &self.cameras,
            &self.robot,
            started,
            not_effective,
            self.button.is_stuck(),
            now,
        );
        // Persons the tracker lost (issue 12) join the fresh bodies inside `evaluate`, as
        // extra bodies per camera; the latches below then see them like any other person.
        self.eval = self.evaluate(now);

        let safety = &self.cfg.safety;
        let implausible = faults::implausible(&self.cameras, &self.robot);
        let implausible = implausible.map_or(Evidence::Clear, Evidence::Active);
        self.latches
            .observe(LatchKind::Implausible, implausible, now, safety);
        let fault = self.latches.fault_evidence(fault, safety);
        self.latches.observe(LatchKind::Fault, fault, now, safety);
        let separation =
            eval::separation_evidence(self.eval.as_ref(), &safety.law, &self.cameras, now);
        self.latches
            .observe(LatchKind::Separation, separation, now, safety);
        let pose = self.raised.latch_evidence(
            self.cfg.safety.pose_stop.as_ref(),
            self.latches.get(LatchKind::Pose),
            &self.cameras,
            now,
        );
        self.latches
            .observe(LatchKind::Pose, pose, now, &self.cfg.safety);

        // The first start: the only place `Startup` is left. Missing inputs before it are
        // `startup`, not a fault (`faults::condition` with `started` false).
        // The start interlock (IEC 60204-1 §7.5): after every daemon start the robot stays in
        // `startup` until an operator start, unless `daemon_start = "auto"`.
        if self.phase == Phase::Startup
            && self.latches.get(LatchKind::Fault).is_none()
            && self.latches.get(LatchKind::Implausible).is_none()
            && self.start_permitted()
            && faults::all_inputs_ready(&self.cfg, &self.cameras, &self.robot, now)
        {
            self.phase = Phase::Running;
            if !self.start_given {
                self.outputs.push_back(Output::Alarm(Alarm::AutoStart));
            }
        }

        let next = self.decide(now);
        self.transition(now, next);
        self.update_speed(now);
        self.announce_latches();
        // The protective distance follows this cycle's commanded speed (the ramp's output).
        let commanded = self.ramp.commanded();
        if let Some(e) = &mut self.eval {
            e.refresh_protective(&self.cfg.safety.law, commanded);
        }
    }

    /// The separation law over the latest data, when the robot state is fresh. Outside
    /// `normal` the law is evaluated with its hysteresis (`eval::evaluate`'s `slowed`): the
    /// way back to full speed needs the hysteresis margin beyond the boundary that slowed it.
    fn evaluate(&self, now: Time) -> Option<Evaluation> {
        let timeout = self.cfg.safety.robot_state_timeout;
        match (&self.robot.capsules, &self.robot.status) {
            (Some(caps), Some((st, _))) if self.robot.is_fresh(now, timeout) => {
                Some(eval::evaluate(
                    now,
                    &self.cfg.safety,
                    self.cfg.cloud_self_filter_margin_m,
                    &self.cameras,
                    &self.ghosts.bodies(now, &self.cfg.safety.persistence),
                    caps,
                    st,
                    self.ramp.commanded(),
                    self.state.kind() != StateName::Normal,
                ))
            }
            _ => None,
        }
    }

    /// Emits `LatchesChanged` when the set of latches needing a reset changed.
    fn announce_latches(&mut self) {
        if let Some(latches) = self.latches.announce(&self.cfg.safety) {
            self.outputs.push_back(Output::LatchesChanged(latches));
        }
    }

    /// The state the latches and the law call for: pure priority, no side effects. A fault
    /// outranks everything (the data cannot be trusted); `startup` holds until the first
    /// start; then the latched stops (pose before separation: the person asked for it); then
    /// the law's speed.
    fn decide(&self, now: Time) -> SafetyState {
        for kind in [LatchKind::Implausible, LatchKind::Fault] {
            if let Some(latch) = self.latches.get(kind) {
                return latch.state();
            }
        }
        if self.phase == Phase::Startup {
            return SafetyState::Startup;
        }
        for kind in [LatchKind::Pose, LatchKind::Separation] {
            if let Some(latch) = self.latches.get(kind) {
                return latch.state();
            }
        }
        match &self.eval {
            Some(e) if e.allowed >= 1.0 => SafetyState::Normal,
            Some(e) => SafetyState::ReducedSpeed {
                fraction: e.allowed,
                limit: match self.cfg.safety.law {
                    Law::Zones(_) => SpeedLimit::SeparationInSlowZone,
                    Law::Iso15066(_) => SpeedLimit::ProtectiveSeparationLimitsSpeed,
                },
            },
            None => {
                // No fault yet no evaluation cannot happen (a fresh robot state is a precondition
                // of "no fault"); fall back to stopping.
                debug_assert!(false, "no evaluation without a fault");
                SafetyState::Fault {
                    cause: Cause::RobotStateStale,
                    since: now,
                }
            }
        }
    }

    /// The speed the law allows now (0 when not moving).
    fn target(&self) -> f64 {
        match (&self.state, &self.eval) {
            (s, Some(e)) if s.is_moving() => e.allowed,
            _ => 0.0,
        }
    }

    /// Enters `to`: announces a change of name or cause, raises the fault alarm, and stops the
    /// robot when leaving a moving state.
    fn transition(&mut self, now: Time, to: SafetyState) {
        let from = std::mem::replace(&mut self.state, to);
        let renamed = from.kind() != self.state.kind();
        let changed = renamed
            || from.cause() != self.state.cause()
            || from.speed_limit() != self.state.speed_limit();
        if renamed {
            self.state_since = now;
        }
        if changed {
            self.outputs.push_back(Output::StateChanged {
                at: now,
                from: from.kind(),
                to: self.state.kind(),
                cause: self.state.cause().cloned(),
                limit: self.state.speed_limit(),
            });
            if let SafetyState::Fault { cause, .. } = &self.state
                && *cause != Cause::Shutdown
            {
                self.outputs
                    .push_back(Output::Alarm(Alarm::Fault(cause.clone())));
            }
            self.record_event(now, self.state.reason());
        }
        if from.is_moving() && !self.state.is_moving() {
            self.push_stop(now);
        }
        if !from.is_moving() && self.state.is_moving() {
            self.stop_supervisor.disarm();
        }
    }

    fn update_speed(&mut self, now: Time) {
        if !self.state.is_moving() {
            return;
        }
        let target = self.target();
        let s = &self.cfg.safety;
        let step = self
            .ramp
            .advance(now, target, s.min_speed_fraction, s.speed_ramp_per_s);
        self.outputs.extend(step.commands().map(Output::Robot));
    }

    fn push_stop(&mut self, now: Time) {
        self.ramp.stop();
        let v0 = self.robot.status.as_ref().map_or(0.0, |(s, _)| {
            s.qd.iter().fold(0.0f64, |m, x| m.max(x.abs()))
        });
        self.stop_supervisor
            .arm(now, v0, self.cfg.safety.stop_deceleration_rad_s2);
        self.outputs.push_back(Output::Robot(RobotCommand::Stop {
            deceleration: self.cfg.safety.stop_deceleration_rad_s2,
        }));
    }

    fn record_event(&mut self, now: Time, cause: Option<String>) {
        if self.events.len() == EVENT_HISTORY {
            self.events.pop_front();
        }
        self.events.push_back(EventRecord {
            t_ms: now.as_nanos() / 1_000_000,
            state: self.state.name().to_string(),
            cause,
        });
    }
}
