//! `Controller`: the safety state machine. Inputs and timeouts go in, robot commands, state
//! changes and alarms come out. Every decision happens in `step`, once per input or timeout
//! (the "cycle"), in a fixed order: faults, separation law, pose stop, then the state and the
//! speed. See `docs/safety.md` for the rules and the hazards they cover.

use std::collections::{BTreeMap, VecDeque};
use std::time::Duration;

use super::config::{CoreConfig, Law, ResetPolicy};
use super::eval::{self, Evaluation};
use super::input::{CameraObservation, Input};
use super::merge;
use super::output::{Alarm, Output, RobotCommand};
use super::snapshot::{self, CoreSnapshot, EventRecord};
use super::state::{Cause, SafetyState};
use super::time::Time;
use super::track::{CameraTrack, FrameVerdict, RobotTrack};

/// How often the speed ramp advances while speeding up, when no input arrives in between.
pub const RAMP_TICK: Duration = Duration::from_millis(100);

/// Speed increases smaller than this are accumulated, not sent (keeps the slider traffic and
/// the transcripts readable); decreases are always sent. The slack absorbs float rounding of
/// `ramp · tick`.
const SEND_DEADBAND: f64 = 0.05 - 1e-9;

/// Decreases smaller than this are accumulated (see `update_speed`).
const DECREASE_DEADBAND: f64 = 1e-3;

/// How many state changes the snapshot keeps.
pub const EVENT_HISTORY: usize = 50;

/// A latched stop with its clearance timer.
#[derive(Debug, Clone)]
struct Latch {
    cause: Cause,
    since: Time,
    /// When the cause was first seen cleared (continuously since).
    clear_since: Option<Time>,
}

/// The safety core.
#[derive(Debug)]
pub struct Controller {
    cfg: CoreConfig,
    /// A loosening config waiting for a stop or a clear cell.
    pending: Option<Box<CoreConfig>>,
    state: SafetyState,
    state_since: Time,
    now: Time,
    shut_down: bool,
    /// Left `startup` once (never goes back).
    started: bool,
    outputs: VecDeque<Output>,
    cameras: Vec<CameraTrack>,
    robot: RobotTrack,
    fault: Option<Latch>,
    stop_latch: Option<Latch>,
    pose_latch: Option<Latch>,
    /// (camera, body) → since when a hand is seen raised.
    raised: BTreeMap<(String, u64), (Time, Cause)>,
    /// Speed fraction last sent (0 when stopped).
    sent: f64,
    /// The ramp's internal value (>= sent while speeding up).
    ramp: f64,
    last_ramp: Time,
    eval: Option<Evaluation>,
    events: VecDeque<EventRecord>,
    ignored: BTreeMap<&'static str, u64>,
}

impl Controller {
    /// A core in `startup`. Its first output is a stop: whatever the robot was doing before
    /// cellguard started, it stays stopped until every required input is fresh.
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
            state: SafetyState::Startup,
            state_since: now,
            now,
            shut_down: false,
            started: false,
            outputs: VecDeque::new(),
            cameras,
            robot: RobotTrack::default(),
            fault: None,
            stop_latch: None,
            pose_latch: None,
            raised: BTreeMap::new(),
            sent: 0.0,
            ramp: 0.0,
            last_ramp: now,
            eval: None,
            events: VecDeque::new(),
            ignored: BTreeMap::new(),
        };
        c.push_stop();
        c.record_event(now, None);
        c
    }

    /// The current state.
    pub fn state(&self) -> &SafetyState {
        &self.state
    }

    /// The configuration in force (a deferred loosening change is not in it yet).
    pub fn config(&self) -> &CoreConfig {
        &self.cfg
    }

    /// Whether a loosening config change is waiting.
    pub fn has_pending_config(&self) -> bool {
        self.pending.is_some()
    }

    /// Next output, if any.
    pub fn poll_output(&mut self) -> Option<Output> {
        self.outputs.pop_front()
    }

    /// The earliest time at which the core must be woken with `handle_timeout` even if no
    /// input arrives: staleness deadlines, resume delays, pose hold times, ramp ticks.
    pub fn poll_timeout(&self) -> Option<Time> {
        if self.shut_down {
            return None;
        }
        let now = self.now;
        let delay = self.cfg.safety.resume_delay;
        let mut t: Vec<Time> = Vec::new();
        t.extend(self.cameras.iter().filter_map(|c| c.next_deadline(now)));
        t.extend(self.robot.deadline(self.cfg.safety.robot_state_timeout));
        for l in [&self.fault, &self.stop_latch, &self.pose_latch]
            .into_iter()
            .flatten()
        {
            t.extend(l.clear_since.map(|s| s.saturating_add(delay)));
        }
        if self.pose_latch.is_none()
            && let Some(p) = &self.cfg.safety.pose_stop
        {
            t.extend(
                self.raised
                    .values()
                    .map(|(s, _)| s.saturating_add(p.hold_time)),
            );
        }
        if self.state.is_moving() && self.ramp < self.target() {
            t.push(self.last_ramp.saturating_add(RAMP_TICK));
        }
        t.into_iter().filter(|x| *x > now).min()
    }

    /// Feeds one input.
    pub fn handle_input(&mut self, now: Time, input: Input) {
        if self.shut_down {
            // Hazard: a command after the final stop. Nothing leaves the core after shutdown.
            return;
        }
        let now = now.max(self.now);
        self.now = now;
        match input {
            Input::Camera(obs) => self.on_camera(now, obs),
            Input::PointCloud(obs) => match self.camera_index(&obs.camera_id) {
                Some(i) => {
                    let v = self.cameras[i].offer_cloud(obs, now);
                    self.count_verdict(v);
                }
                None => self.ignore("unknown_camera"),
            },
            Input::RobotStatus(st) => {
                let (model, geom) = (&self.cfg.robot, &self.cfg.geometry);
                if self.robot.offer(st, now, model, geom).is_err() {
                    self.ignore("implausible_robot_status");
                }
            }
            Input::RobotLinkUp => {
                self.robot.connected = true;
                self.robot.ever_connected = true;
            }
            Input::RobotLinkDown => self.robot.link_down(),
            Input::ConfigChanged(cfg) => self.on_config(*cfg),
            Input::OperatorReset => self.on_reset(now),
            Input::ShutdownRequested => {
                self.shutdown(now);
                return;
            }
        }
        self.step(now);
    }

    /// Advances time without input (called at or after `poll_timeout`).
    pub fn handle_timeout(&mut self, now: Time) {
        if self.shut_down {
            return;
        }
        let now = now.max(self.now);
        self.now = now;
        self.step(now);
    }

    /// Everything `/api/status` needs from the core.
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
            speed_fraction: self.sent,
            eval: self.eval.as_ref(),
            cameras: &self.cameras,
            robot: &self.robot,
            events: &self.events,
            ignored: &self.ignored,
        }
    }

    // ---- inputs ------------------------------------------------------------------------

    fn camera_index(&self, id: &str) -> Option<usize> {
        self.cameras.iter().position(|c| c.req.id == id)
    }

    fn ignore(&mut self, why: &'static str) {
        *self.ignored.entry(why).or_insert(0) += 1;
    }

    fn count_verdict(&mut self, v: FrameVerdict) {
        match v {
            FrameVerdict::Accepted => {}
            FrameVerdict::OutOfOrder => self.ignore("out_of_order_frame"),
            FrameVerdict::Implausible(_) => self.ignore("implausible_frame"),
        }
    }

    fn on_camera(&mut self, now: Time, obs: CameraObservation) {
        let Some(i) = self.camera_index(&obs.camera_id) else {
            // Hazard: trusting a camera nobody configured (wrong extrinsics, wrong cell).
            self.ignore("unknown_camera");
            return;
        };
        let human = &self.cfg.human;
        let bound = self.cfg.safety.max_human_speed_mps;
        let v = self.cameras[i].offer_skeleton(obs, now, human, bound);
        self.count_verdict(v);
        if v == FrameVerdict::Accepted {
            self.update_raised(i, now);
        } else if matches!(v, FrameVerdict::Implausible(_)) {
            let id = self.cameras[i].req.id.clone();
            self.raised.retain(|(cam, _), _| *cam != id);
        }
    }

    /// Pose stop detection on a new frame of camera `i`. Hazard: a person signalling "stop"
    /// (a raised hand) is ignored. Rule: any hand joint (wrist, hand, hand tip) above the same
    /// person's head joint by the margin; optionally the thesis's absolute height.
    fn update_raised(&mut self, i: usize, now: Time) {
        let Some(pose) = self.cfg.safety.pose_stop.clone() else {
            return;
        };
        let cam = &self.cameras[i];
        let id = cam.req.id.clone();
        let Some(frame) = cam.skeleton.as_ref() else {
            return;
        };
        let js = frame.obs.joint_set;
        let mut seen: Vec<(u64, Option<Cause>)> = Vec::with_capacity(frame.obs.bodies.len());
        for body in &frame.obs.bodies {
            let ok = |k: usize| {
                body.joints
                    .get(k)
                    .copied()
                    .flatten()
                    .filter(|j| j.confidence >= pose.min_confidence)
            };
            let head = js.head().and_then(ok);
            let hands = js.hand_joints().iter().filter_map(|k| ok(*k));
            let mut cause = None;
            for h in hands {
                if head.is_some_and(|hd| h.position[2] > hd.position[2] + pose.margin_m) {
                    cause = Some(Cause::HandAboveHead {
                        camera_id: id.clone(),
                        body_id: body.id,
                    });
                    break;
                }
                if pose
                    .absolute_hand_height_m
                    .is_some_and(|z| h.position[2] > z)
                    && cause.is_none()
                {
                    cause = Some(Cause::HandAboveAbsoluteHeight {
                        camera_id: id.clone(),
                        body_id: body.id,
                    });
                }
            }
            seen.push((body.id, cause));
        }
        self.raised.retain(|(cam, body), _| {
            *cam != id || seen.iter().any(|(b, c)| b == body && c.is_some())
        });
        for (body, cause) in seen {
            if let Some(cause) = cause {
                self.raised
                    .entry((id.clone(), body))
                    .or_insert((now, cause));
            }
        }
    }

    fn on_reset(&mut self, now: Time) {
        let reason = match &self.pose_latch {
            None => "nothing is latched",
            Some(_) if self.pose_present(now) => "a hand is still raised",
            Some(l) if !self.latch_camera_fresh(&l.cause, now) => {
                "the camera that saw the pose is not fresh"
            }
            Some(_) => {
                // Hazard: an unexpected restart. Manual reset is a separate, explicit action and
                // only accepted once the pose is gone; motion then still needs every other rule.
                self.pose_latch = None;
                return;
            }
        };
        self.outputs.push_back(Output::Alarm(Alarm::ResetRejected {
            reason: reason.to_string(),
        }));
    }

    fn on_config(&mut self, new: CoreConfig) {
        let merged = merge::most_restrictive(&self.cfg, &new);
        let tighter_or_equal = merge::same(&merged, &new);
        self.install(merged);
        if tighter_or_equal {
            self.pending = None;
            self.outputs
                .push_back(Output::Alarm(Alarm::ConfigAccepted { deferred: false }));
        } else {
            // Hazard: a looser limit taking effect while someone is inside the old one.
            self.pending = Some(Box::new(new));
            self.outputs
                .push_back(Output::Alarm(Alarm::ConfigAccepted { deferred: true }));
        }
    }

    /// Installs a config at a cycle boundary: camera tracks are kept by id.
    fn install(&mut self, cfg: CoreConfig) {
        let mut old: Vec<CameraTrack> = std::mem::take(&mut self.cameras);
        self.cameras = cfg
            .cameras
            .iter()
            .map(|req| match old.iter().position(|t| t.req.id == req.id) {
                Some(i) => {
                    let mut t = old.swap_remove(i);
                    t.req = req.clone();
                    t
                }
                None => CameraTrack::new(req.clone()),
            })
            .collect();
        let geometry_changed = cfg.robot != self.cfg.robot || cfg.geometry != self.cfg.geometry;
        let ids: Vec<String> = self.cameras.iter().map(|c| c.req.id.clone()).collect();
        self.raised.retain(|(cam, _), _| ids.contains(cam));
        self.cfg = cfg;
        if geometry_changed {
            self.robot.recompute(&self.cfg.robot, &self.cfg.geometry);
        }
    }

    fn shutdown(&mut self, now: Time) {
        self.shut_down = true;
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
            self.push_stop();
        }
    }

    // ---- the cycle ---------------------------------------------------------------------

    fn step(&mut self, now: Time) {
        self.maybe_apply_pending();
        let fault = self.fault_condition(now);
        self.eval = match (&self.robot.capsules, &self.robot.status) {
            (Some(caps), Some((st, _)))
                if self
                    .robot
                    .is_fresh(now, self.cfg.safety.robot_state_timeout) =>
            {
                Some(eval::evaluate(
                    now,
                    &self.cfg.safety,
                    self.cfg.cloud_self_filter_margin_m,
                    &self.cameras,
                    caps,
                    st,
                    self.sent,
                ))
            }
            _ => None,
        };
        let delay = self.cfg.safety.resume_delay;
        update_latch(&mut self.fault, fault, now, delay, true);
        let sep = self.eval.as_ref().map(|e| (e.stop, e.clear));
        let stop_cause = match self.cfg.safety.law {
            Law::Zones(_) => Cause::SeparationBelowStopDistance,
            Law::Iso15066(_) => Cause::SeparationBelowProtectiveDistance,
        };
        match sep {
            Some((true, _)) => {
                update_latch(&mut self.stop_latch, Some(stop_cause), now, delay, false)
            }
            Some((false, true)) => update_latch(&mut self.stop_latch, None, now, delay, false),
            // Not clear (inside the hysteresis band) or nothing known: no progress to resume.
            _ => {
                if let Some(l) = &mut self.stop_latch {
                    l.clear_since = None;
                }
            }
        }
        self.update_pose_latch(now);
        let next = self.decide(now);
        self.transition(now, next);
        self.update_speed(now);
        let sent = self.sent;
        if let Some(e) = &mut self.eval {
            e.refresh_protective(&self.cfg.safety.law, sent);
        }
    }

    /// The first active fault condition, in priority order.
    fn fault_condition(&self, now: Time) -> Option<Cause> {
        if let Some(reason) = self.robot.implausible {
            return Some(Cause::ImplausibleRobot { reason });
        }
        if let Some(c) = self.cameras.iter().find(|c| c.implausible.is_some()) {
            return Some(Cause::ImplausibleCamera {
                camera_id: c.req.id.clone(),
                reason: c.implausible?,
            });
        }
        if !self.started {
            // Missing inputs before the first start are `startup`, not a fault.
            return None;
        }
        // Hazard: moving on a robot state that no longer describes the robot.
        if !self.robot.connected {
            return Some(Cause::RobotLinkDown);
        }
        if !self
            .robot
            .is_fresh(now, self.cfg.safety.robot_state_timeout)
        {
            return Some(Cause::RobotStateStale);
        }
        // Hazard: a blind camera read as an empty cell (the thesis's fail-unsafe path).
        if let Some(c) = self
            .cameras
            .iter()
            .find(|c| c.req.required && !c.is_fresh(now))
        {
            return Some(Cause::CameraStale {
                camera_id: c.req.id.clone(),
            });
        }
        if !self.cameras.iter().any(|c| c.is_fresh(now)) {
            return Some(Cause::NoFreshCamera);
        }
        None
    }

    fn all_inputs_ready(&self, now: Time) -> bool {
        self.robot.connected
            && self
                .robot
                .is_fresh(now, self.cfg.safety.robot_state_timeout)
            && self
                .cameras
                .iter()
                .all(|c| !c.req.required || c.is_fresh(now))
            && self.cameras.iter().any(|c| c.is_fresh(now))
    }

    fn pose_present(&self, now: Time) -> bool {
        let fresh = |cam: &String| {
            self.cameras
                .iter()
                .any(|c| c.req.id == *cam && c.fresh_skeleton(now).is_some())
        };
        self.raised.keys().any(|(cam, _)| fresh(cam))
    }

    fn latch_camera_fresh(&self, cause: &Cause, now: Time) -> bool {
        match cause {
            Cause::HandAboveHead { camera_id, .. }
            | Cause::HandAboveAbsoluteHeight { camera_id, .. } => self
                .cameras
                .iter()
                .any(|c| c.req.id == *camera_id && c.fresh_skeleton(now).is_some()),
            _ => true,
        }
    }

    fn update_pose_latch(&mut self, now: Time) {
        // Raised hands seen only by a camera that went stale no longer count as seen.
        let stale: Vec<String> = self
            .cameras
            .iter()
            .filter(|c| c.fresh_skeleton(now).is_none())
            .map(|c| c.req.id.clone())
            .collect();
        self.raised.retain(|(cam, _), _| !stale.contains(cam));
        let Some(pose) = self.cfg.safety.pose_stop.clone() else {
            self.pose_latch = None;
            return;
        };
        if self.pose_latch.is_none() {
            let held = self
                .raised
                .values()
                .filter(|(since, _)| now >= since.saturating_add(pose.hold_time))
                .min_by_key(|(since, _)| *since);
            if let Some((_, cause)) = held {
                self.pose_latch = Some(Latch {
                    cause: cause.clone(),
                    since: now,
                    clear_since: None,
                });
            }
            return;
        }
        if pose.reset == ResetPolicy::Auto {
            let present = self.pose_present(now);
            let cam_fresh = self
                .pose_latch
                .as_ref()
                .is_some_and(|l| self.latch_camera_fresh(&l.cause, now));
            let delay = self.cfg.safety.resume_delay;
            if let Some(l) = &mut self.pose_latch {
                if present || !cam_fresh {
                    // Evidence that the hand is down needs the camera that saw it up.
                    l.clear_since = None;
                } else {
                    let since = *l.clear_since.get_or_insert(now);
                    if now >= since.saturating_add(delay) {
                        self.pose_latch = None;
                    }
                }
            }
        }
    }

    fn decide(&mut self, now: Time) -> SafetyState {
        if let Some(f) = &self.fault {
            return SafetyState::Fault {
                cause: f.cause.clone(),
                since: f.since,
            };
        }
        if !self.started {
            if !self.all_inputs_ready(now) {
                return SafetyState::Startup;
            }
            self.started = true;
        }
        if let Some(p) = &self.pose_latch {
            return SafetyState::PoseStop {
                cause: p.cause.clone(),
                since: p.since,
            };
        }
        if let Some(s) = &self.stop_latch {
            return SafetyState::MonitoredStop {
                cause: s.cause.clone(),
                since: s.since,
            };
        }
        match &self.eval {
            Some(e) if e.allowed >= 1.0 => SafetyState::Normal,
            Some(e) => SafetyState::ReducedSpeed {
                fraction: e.allowed,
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

    fn transition(&mut self, now: Time, to: SafetyState) {
        let from = std::mem::replace(&mut self.state, to);
        let changed = from.name() != self.state.name() || from.cause() != self.state.cause();
        if from.name() != self.state.name() {
            self.state_since = now;
        }
        if changed {
            self.outputs.push_back(Output::StateChanged {
                at: now,
                from: from.name().to_string(),
                to: self.state.name().to_string(),
                cause: self.state.cause().cloned(),
            });
            if let SafetyState::Fault { cause, .. } = &self.state
                && *cause != Cause::Shutdown
            {
                self.outputs
                    .push_back(Output::Alarm(Alarm::Fault(cause.clone())));
            }
            self.record_event(now, self.state.cause().cloned());
        }
        if from.is_moving() && !self.state.is_moving() {
            self.push_stop();
        }
    }

    fn update_speed(&mut self, now: Time) {
        if !self.state.is_moving() {
            return;
        }
        let target = self.target();
        let floor = self.cfg.safety.min_speed_fraction;
        if self.sent <= 0.0 {
            // Leaving a stop: start at the floor (never at 0: the UR slider protective-stops on
            // 0) and let the ramp take it up. Set the slider before resuming.
            let start = floor.min(target);
            self.sent = start;
            self.ramp = start;
            self.last_ramp = now;
            self.outputs
                .push_back(Output::Robot(RobotCommand::SetSpeedFraction(start)));
            self.outputs.push_back(Output::Robot(RobotCommand::Resume));
            return;
        }
        let dt = now.saturating_duration_since(self.last_ramp).as_secs_f64();
        self.last_ramp = now;
        if target < self.ramp {
            // Hazard: a late slowdown. Slowing down is immediate and never rate-limited.
            self.ramp = target;
        } else {
            // Hazard: a sudden speed-up next to a person. Increases follow the ramp.
            self.ramp = (self.ramp + self.cfg.safety.speed_ramp_per_s * dt).min(target);
        }
        let send = if self.ramp < self.sent {
            // Sub-permille decreases (float noise of the ISO law's finite differences) are
            // accumulated rather than sent each cycle; the commanded speed never exceeds the
            // allowed one by more than that.
            self.sent - self.ramp >= DECREASE_DEADBAND
        } else {
            self.ramp - self.sent >= SEND_DEADBAND || (self.ramp == target && self.ramp > self.sent)
        };
        if send {
            self.sent = self.ramp;
            self.outputs
                .push_back(Output::Robot(RobotCommand::SetSpeedFraction(self.ramp)));
        }
    }

    fn push_stop(&mut self) {
        self.sent = 0.0;
        self.ramp = 0.0;
        self.outputs.push_back(Output::Robot(RobotCommand::Stop {
            deceleration: self.cfg.safety.stop_deceleration_rad_s2,
        }));
    }

    fn record_event(&mut self, now: Time, cause: Option<Cause>) {
        if self.events.len() == EVENT_HISTORY {
            self.events.pop_front();
        }
        self.events.push_back(EventRecord {
            t_ms: now.as_nanos() / 1_000_000,
            state: self.state.name().to_string(),
            cause: cause.map(|c| c.to_string()),
        });
    }

    /// A deferred (loosening) config applies once the robot is stopped or the hazard is gone.
    fn maybe_apply_pending(&mut self) {
        let safe_now = !self.state.is_moving() || matches!(self.state, SafetyState::Normal);
        if safe_now && let Some(cfg) = self.pending.take() {
            self.install(*cfg);
            self.outputs.push_back(Output::Alarm(Alarm::ConfigApplied));
        }
    }
}

/// Advances a latch: an active cause (re)arms it, a cleared cause starts the resume timer, and
/// the latch releases after the cause has stayed clear for `delay`. `follow` makes the latch's
/// cause track the currently active one (faults show what is wrong now).
fn update_latch(
    latch: &mut Option<Latch>,
    active: Option<Cause>,
    now: Time,
    delay: Duration,
    follow: bool,
) {
    match (latch.as_mut(), active) {
        (None, Some(cause)) => {
            *latch = Some(Latch {
                cause,
                since: now,
                clear_since: None,
            })
        }
        (Some(l), Some(cause)) => {
            l.clear_since = None;
            if follow {
                l.cause = cause;
            }
        }
        (Some(l), None) => {
            let since = *l.clear_since.get_or_insert(now);
            if now >= since.saturating_add(delay) {
                *latch = None;
            }
        }
        (None, None) => {}
    }
}
