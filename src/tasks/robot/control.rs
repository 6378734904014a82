//! What the robot task does with each command and each state sample, per control style; no
//! I/O (the task executes the returned actions). The safety decisions are the core's: this only
//! maps `RobotCommand`s onto URScript programs, dashboard calls and slider writes, and runs
//! the task style's waypoint cycle (advance when a waypoint is reached, never re-send while moving).

use crate::core::{RobotCommand, RobotFinding};
use crate::protocol::rtde::runtime_state;
use crate::protocol::urscript::{format_joints, format_number, quote, write_def};

use super::config::{ControlStyle, Escalation, PermitOutput, RobotLinkConfig, SuperviseStop};
use super::identity::TcpCheck;
use super::secondary::Seen;

/// Deceleration of the final stop when the core never sent a `Stop` (rad/s²): a moderate
/// value every UR model reaches.
pub const DEFAULT_FINAL_STOP_DECELERATION: f64 = 3.0;
/// A waypoint counts as reached within this joint distance (rad).
pub const WAYPOINT_TOLERANCE_RAD: f64 = 1e-3;
/// Controller time after sending a task program before a `STOPPED` away from the waypoint
/// means the program failed (covers packets already in flight when it was sent).
pub const PROGRAM_START_GRACE_S: f64 = 0.1;
/// The name of the program cellguard runs in task style (also what the robot reports).
pub const TASK_PROGRAM: &str = "cellguard_task";
/// Controller time after sending a task program by which it must be seen running (RTDE
/// `runtime_state` PLAYING, or the script socket's `program_running`), unless the arm already
/// stands at the program's target: ten periods of the 10 Hz secondary stream. A real
/// controller starts a program within a few ms; the margin is for a loaded host running
/// cellguard beside a simulator (a false fault stops a healthy cell), and nothing moves while
/// the program is missing, so a longer wait costs no safety.
pub const PROGRAM_RUNNING_DEADLINE_S: f64 = 1.0;
/// A script-socket robot state counts as evidence for a program only when it arrives this
/// long (controller time) after the send: two periods of the 10 Hz stream, so it was written
/// after the program arrived, not before.
pub const SECONDARY_EVIDENCE_AFTER_S: f64 = 0.2;
/// Joint speed below which the arm counts as standing still (rad/s).
pub const STANDSTILL_RAD_S: f64 = 0.01;
/// What a stop is allowed on top of `v0 / a` before it counts as not taking effect (s): the
/// controller's reaction plus the dashboard pause ramp (0.3 s on the simulator) plus margin.
pub const STOP_REACTION_ALLOWANCE_S: f64 = 0.5;
/// Controller time, from the first sample after cellguard's own stop program (or an
/// escalation) went out, during which a playing program may still be that one: samples
/// stamped earlier do not show the stop as taken effect. A `stopj` from standstill runs a few
/// ms; the margin is for a loaded host, where the controller may start it late (a program
/// cellguard did not start that moves the arm in this window is found by its motion).
pub const OWN_PROGRAM_GRACE_S: f64 = 0.5;
/// The program of a [`RobotFinding::ForeignMotion`]: RTDE reports no program name.
pub const FOREIGN_PROGRAM_UNNAMED: &str = "unknown (RTDE reports no program name)";
/// Shortest spacing of re-sent stops (controller time, s).
pub const STOP_RESEND_SPACING_S: f64 = 0.1;
/// RTDE periods within which `target_speed_fraction` must show the slider cellguard wrote,
/// counted from the first sample that reflects the write (issue 10).
pub const SLIDER_READBACK_PERIODS: f64 = 3.0;
/// Difference between the written and the reported slider that counts as equal (the
/// controller reports the double it was sent; this only absorbs rounding).
pub const SLIDER_TOLERANCE: f64 = 1e-4;

/// A slider fraction for a cause: three decimals, trailing zeros dropped (`1`, `0.05`).
pub fn fraction_text(f: f64) -> String {
    let t = format!("{f:.3}");
    let t = t.trim_end_matches('0').trim_end_matches('.');
    t.to_owned()
}

/// The slider readback check: what was written, from which heartbeat on, and since when the
/// robot reports something else.
#[derive(Debug, Clone, Default, PartialEq)]
struct SliderCheck {
    /// The fraction written and the heartbeat of the first package that carried it.
    written: Option<(f64, i32)>,
    /// Controller time of the first sample reflecting the write that showed another value.
    mismatch_since: Option<f64>,
}

/// One state sample as the task reads it from RTDE.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// Controller timestamp, s.
    pub timestamp: f64,
    /// `actual_q`.
    pub q: [f64; 6],
    /// `actual_qd`.
    pub qd: [f64; 6],
    /// `actual_TCP_pose`.
    pub tcp_pose: [f64; 6],
    /// `actual_TCP_speed`.
    pub tcp_speed: [f64; 6],
    /// `speed_scaling`.
    pub speed_scaling: f64,
    /// `target_speed_fraction`.
    pub target_speed_fraction: f64,
    /// `robot_mode`.
    pub robot_mode: i32,
    /// `safety_mode`.
    pub safety_mode: i32,
    /// `runtime_state`.
    pub runtime_state: u32,
    /// `robot_status_bits`.
    pub robot_status_bits: u32,
    /// `safety_status_bits`.
    pub safety_status_bits: u32,
    /// `actual_digital_input_bits`, when the recipe has it (a reset button is configured).
    pub digital_inputs: Option<u64>,
    /// The heartbeat register read back: the newest of cellguard's input packages the
    /// controller had applied when it sampled this (`None` if the recipe lacks it).
    pub heartbeat_echo: Option<i32>,
}

/// Something the task must do on the wire.
#[derive(Debug, Clone, PartialEq)]
pub enum Action {
    /// Send this program on the script port.
    Program(String),
    /// Dashboard `pause`.
    DashboardPause,
    /// Dashboard `play`.
    DashboardPlay,
    /// Dashboard `stop` (an escalation step: ends whatever program runs).
    DashboardStop,
    /// Write the RTDE inputs now (slider or stop signal changed).
    WriteInputs,
}

/// A stop in force: when it was asserted and what the arm was doing then.
#[derive(Debug, Clone, PartialEq)]
struct Asserted {
    /// Controller time of the first sample after the stop (None until one arrives).
    since: Option<f64>,
    /// Fastest joint speed at that moment, rad/s.
    v0: f64,
    /// Last time a stop was re-sent, controller s.
    last_resend: Option<f64>,
    /// Next rung of the ladder.
    rung: usize,
    /// The arm has been seen standing still since the stop: any motion now is new motion,
    /// outside every envelope at once.
    settled: bool,
    /// The stop has taken effect: the arm seen still with no program playing, on a sample
    /// stamped [`OWN_PROGRAM_GRACE_S`] after the first sample that followed cellguard's last
    /// stop program. From
    /// then on a playing program is someone else's ([`RobotFinding::ForeignMotion`]).
    quiet: bool,
    /// The arm seen still with no program playing since the stop (no grace: cellguard's own
    /// stop programs never move a still arm). From then on any motion is someone else's.
    idle: bool,
    /// Controller time of the first sample after cellguard's last stop program or escalation
    /// went out (`None`: none sent; `Some(None)`: sent, no sample since). Not the sample
    /// before the send: that may be old (a stop sent while the link was down).
    own_sent: Option<Option<f64>>,
}

impl Asserted {
    fn new() -> Asserted {
        Asserted {
            since: None,
            v0: 0.0,
            last_resend: None,
            rung: 0,
            settled: false,
            quiet: false,
            idle: false,
            own_sent: None,
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
struct Sent {
    waypoint: usize,
    sent_after: Option<f64>,
    seen_playing: bool,
}

/// The robot task's command state.
#[derive(Debug, Clone)]
pub struct Control {
    style: ControlStyle,
    heartbeat_input: String,
    watchdog_hz: f64,
    watchdog_action: &'static str,
    /// The slider fraction to hold, once the core has set one.
    pub slider: Option<f64>,
    /// Whether the core's last word was a stop (true until the first `Resume`).
    pub stopped: bool,
    last_deceleration: Option<f64>,
    waypoint: usize,
    sent: Option<Sent>,
    last_timestamp: Option<f64>,
    max_speed_fraction: f64,
    floor_speed_fraction: f64,
    asserted: Option<Asserted>,
    /// The program cellguard paused itself (supervise style), by its dashboard name: the only
    /// one `play` may resume.
    pub own_pause: Option<String>,
    /// Stops re-sent because the arm kept moving (every rung counts).
    pub escalations: u64,
    /// The stop escalation ladder (`robot.stop_escalation`), never empty.
    ladder: Vec<Escalation>,
    /// RTDE period of the session, s.
    period_s: f64,
    cap_at_pendant_slider: bool,
    /// The operator's slider as read before cellguard first took the mask.
    pendant_slider: Option<f64>,
    /// Whether a package with the slider mask set has been written (the pendant's value is
    /// no longer the operator's after that).
    mask_taken: bool,
    slider_check: SliderCheck,
    slider_finding: Option<RobotFinding>,
    /// A refused dashboard command, and whether the core has been told.
    refusal: Option<(RobotFinding, bool)>,
    /// Motion or a program cellguard did not start while the stop had taken effect, and
    /// whether the core has been told. Held until the core has been told and the arm stands
    /// still with no program playing (the ladder did its job).
    foreign: Option<(RobotFinding, bool)>,
    /// cellguard's task program ended by someone else's hand (or never seen running), and
    /// whether the core has been told. Held until the core has stopped (its `Stop` after the fault), so the restart goes
    /// through the core's restart policy and its `Resume`.
    program_ended: Option<(RobotFinding, bool)>,
    /// `is in remote control` answered false.
    pub local_mode: bool,
    /// Identity differences found at connect (model, controller, TCP).
    pub identity: Vec<RobotFinding>,
    /// The heartbeat counter of the last input package written (it runs on across
    /// reconnects).
    heartbeat: i32,
    /// FK with the configured model and tool, against `actual_TCP_pose`.
    tcp_check: Option<TcpCheck>,
    stop_signal_output: Option<u8>,
    permit_output: Option<PermitOutput>,
    /// Whether this session's TCP has been checked (on its first finite sample).
    tcp_checked: bool,
}

impl Control {
    /// Starts stopped, slider untouched, at the first waypoint.
    pub fn new(cfg: &RobotLinkConfig) -> Control {
        Control {
            style: cfg.control.clone(),
            heartbeat_input: cfg.heartbeat_input(),
            watchdog_hz: cfg.watchdog_min_frequency_hz,
            watchdog_action: cfg.watchdog_action.as_str(),
            slider: None,
            stopped: true,
            last_deceleration: None,
            waypoint: 0,
            sent: None,
            last_timestamp: None,
            max_speed_fraction: cfg.max_speed_fraction,
            floor_speed_fraction: cfg.floor_speed_fraction.min(cfg.max_speed_fraction),
            // cellguard starts stopped, and supervises that stop from the first sample.
            asserted: Some(Asserted::new()),
            own_pause: None,
            escalations: 0,
            ladder: if cfg.stop_escalation.is_empty() {
                super::config::DEFAULT_ESCALATION_LADDER.to_vec()
            } else {
                cfg.stop_escalation.clone()
            },
            period_s: 0.008,
            cap_at_pendant_slider: cfg.cap_at_pendant_slider,
            pendant_slider: None,
            mask_taken: false,
            slider_check: SliderCheck::default(),
            slider_finding: None,
            refusal: None,
            foreign: None,
            program_ended: None,
            local_mode: false,
            identity: Vec::new(),
            heartbeat: 0,
            tcp_check: TcpCheck::new(&cfg.model, cfg.tcp_offset_m),
            stop_signal_output: cfg.stop_signal_output,
            permit_output: cfg.permit_output,
            tcp_checked: false,
        }
    }

    /// The standard digital outputs cellguard drives, as RTDE `(mask, value)`; `None` when
    /// none is configured (the input recipe then does not claim them). The stop signal is
    /// high while stopped. The permit output toggles every half period of controller time
    /// while the core allows motion and is low while it stops; since it is written only with
    /// the heartbeat, a withheld heartbeat (a wedged controller task) or a dead cellguard
    /// leaves it steady too, which the relay or PLC behind it reads as stop.
    pub fn digital_outputs(&self) -> Option<(u8, u8)> {
        let mut mask = 0u8;
        let mut value = 0u8;
        if let Some(n) = self.stop_signal_output {
            mask |= 1 << n;
            if self.stopped {
                value |= 1 << n;
            }
        }
        if let Some(p) = self.permit_output {
            mask |= 1 << p.index;
            if self.permit_level(p.pulse_hz) {
                value |= 1 << p.index;
            }
        }
        (mask != 0).then_some((mask, value))
    }

    /// The permit output's level now: the half period of the newest controller timestamp,
    /// high in even halves, while the core allows motion.
    fn permit_level(&self, pulse_hz: f64) -> bool {
        if self.stopped {
            return false;
        }
        let Some(t) = self.last_timestamp else {
            return false;
        };
        let half = (t * 2.0 * pulse_hz).floor();
        half.is_finite() && half.rem_euclid(2.0) == 0.0
    }

    /// The heartbeat for the next input package (one more than the last, wrapping).
    pub fn next_heartbeat(&mut self) -> i32 {
        self.heartbeat = self.heartbeat.wrapping_add(1);
        self.heartbeat
    }

    /// A new session at `frequency_hz`: the readback check starts afresh (the controller may
    /// have restarted; its registers with it).
    pub fn session_started(&mut self, frequency_hz: f64) {
        self.period_s = 1.0 / frequency_hz.max(1.0);
        self.slider_check = SliderCheck::default();
        self.slider_finding = None;
        self.refusal = None;
        self.program_ended = None;
        self.tcp_checked = false;
    }

    /// The identity check's TCP half, on the session's first sample with finite values (the
    /// core faults on non-finite ones by itself): FK(q)·tool against `actual_TCP_pose`. A
    /// mismatch joins [`identity`](Control::identity) until the next session.
    fn check_tcp(&mut self, s: &Sample) {
        if self.tcp_checked || !s.q.iter().chain(&s.tcp_pose).all(|v| v.is_finite()) {
            return;
        }
        self.tcp_checked = true;
        let Some(check) = &self.tcp_check else {
            return;
        };
        if let Some(f) = check.check(&s.q, &s.tcp_pose) {
            tracing::error!(finding = ?f, "the robot's TCP is not the config's model and tool");
            self.identity.push(f);
        }
    }

    /// Whether the operator's slider still needs reading (nothing written with the mask yet).
    pub fn needs_pendant_slider(&self) -> bool {
        self.cap_at_pendant_slider && !self.mask_taken && self.pendant_slider.is_none()
    }

    /// The operator's slider, read before cellguard takes the mask: with
    /// `cap_at_pendant_slider` cellguard never commands more. A slider below the floor is
    /// taken as the floor (a zero slider would protective-stop the robot on the next move).
    pub fn set_pendant_slider(&mut self, fraction: f64) {
        if !fraction.is_finite() {
            return;
        }
        let f = fraction.clamp(0.0, 1.0);
        tracing::info!(
            pendant_slider = f,
            "operator's speed slider read before taking the mask"
        );
        self.pendant_slider = Some(f);
        let ceiling = self.ceiling();
        if let Some(v) = &mut self.slider {
            *v = v.min(ceiling);
        }
    }

    /// The highest slider cellguard commands: `max_speed_fraction`, and the operator's
    /// slider when it caps (never below the floor).
    pub fn ceiling(&self) -> f64 {
        let pendant = self
            .pendant_slider
            .filter(|_| self.cap_at_pendant_slider)
            .unwrap_or(1.0);
        self.max_speed_fraction
            .min(pendant.max(self.floor_speed_fraction))
    }

    /// An input package carrying heartbeat `heartbeat` was written.
    pub fn wrote_inputs(&mut self, heartbeat: i32) {
        match self.slider {
            Some(v) => {
                self.mask_taken = true;
                if self.slider_check.written.map(|(w, _)| w) != Some(v) {
                    self.slider_check = SliderCheck {
                        written: Some((v, heartbeat)),
                        mismatch_since: None,
                    };
                }
            }
            None => self.slider_check = SliderCheck::default(),
        }
    }

    /// The readback check on one sample: a sample that reflects the write (its heartbeat echo
    /// at or after the package that carried the value) must show the value; a difference
    /// that lasts [`SLIDER_READBACK_PERIODS`] is `slider_not_effective`, cleared by the
    /// next sample that agrees.
    fn check_slider(&mut self, s: &Sample) {
        let (Some((v, h0)), Some(echo)) = (self.slider_check.written, s.heartbeat_echo) else {
            return;
        };
        if echo.wrapping_sub(h0) < 0 {
            return; // the controller has not applied the write yet
        }
        let reported = s.target_speed_fraction;
        if (reported - v).abs() <= SLIDER_TOLERANCE {
            self.slider_check.mismatch_since = None;
            if self.slider_finding.take().is_some() {
                tracing::info!(slider = v, "the robot's slider follows cellguard again");
            }
            return;
        }
        let since = *self.slider_check.mismatch_since.get_or_insert(s.timestamp);
        // The first differing sample is period 0; the fourth (three periods later) trips.
        let periods = (s.timestamp - since) / self.period_s;
        if periods >= SLIDER_READBACK_PERIODS - 0.5 && self.slider_finding.is_none() {
            tracing::error!(
                commanded = v,
                reported,
                "the robot's slider does not follow cellguard's: another RTDE client, a fieldbus or the pendant overrides it"
            );
            self.slider_finding = Some(RobotFinding::SliderNotEffective {
                commanded: fraction_text(v),
                reported: fraction_text(reported),
            });
        }
    }

    /// The remote-control mode as last queried: local mode is a finding while it lasts.
    pub fn set_local_mode(&mut self, local: bool) {
        if local && !self.local_mode {
            tracing::error!(
                "robot in local control: the dashboard and script ports refuse cellguard's stops; holding the robot stopped"
            );
        }
        self.local_mode = local;
    }

    /// The controller refused a dashboard command: a fault whose cause carries the reply.
    /// Held until the core has been told and the arm is seen standing still.
    pub fn refused(&mut self, command: &str, reply: &str) {
        self.refusal = Some((
            RobotFinding::CommandRefused {
                command: command.to_owned(),
                reply: reply.to_owned(),
            },
            false,
        ));
    }

    /// Everything found wrong now, in a fixed order (a foreign motion first: the hazard; then
    /// identity: it explains the rest).
    pub fn findings(&self) -> Vec<RobotFinding> {
        let mut v: Vec<RobotFinding> = self.foreign.iter().map(|(f, _)| f.clone()).collect();
        v.extend(self.identity.iter().cloned());
        if self.local_mode {
            v.push(RobotFinding::NotInRemoteControl);
        }
        v.extend(self.refusal.iter().map(|(f, _)| f.clone()));
        v.extend(self.program_ended.iter().map(|(f, _)| f.clone()));
        v.extend(self.slider_finding.iter().cloned());
        v
    }

    /// The core now knows [`findings`](Control::findings).
    pub fn findings_delivered(&mut self) {
        if let Some((_, told)) = &mut self.refusal {
            *told = true;
        }
        if let Some((_, told)) = &mut self.foreign {
            *told = true;
        }
        if let Some((_, told)) = &mut self.program_ended {
            *told = true;
        }
    }

    fn style_stop(&self, a: f64) -> Action {
        match &self.style {
            ControlStyle::Supervise {
                stop: SuperviseStop::Pause,
            } => Action::DashboardPause,
            _ => Action::Program(self.stop_program(a)),
        }
    }

    /// The deceleration of the stop in force (the last `Stop`'s, or the default).
    pub fn last_deceleration(&self) -> f64 {
        self.deceleration()
    }

    fn deceleration(&self) -> f64 {
        self.last_deceleration
            .unwrap_or(DEFAULT_FINAL_STOP_DECELERATION)
    }

    /// The rungs of the escalation ladder, in order.
    pub fn ladder(&self) -> &[Escalation] {
        &self.ladder
    }

    /// What one rung sends.
    fn rung_actions(&self, rung: Escalation) -> Vec<Action> {
        let a = self.deceleration();
        match rung {
            Escalation::Style => vec![self.style_stop(a), Action::WriteInputs],
            Escalation::Stopj => vec![Action::Program(self.stop_program(a))],
            Escalation::DashboardStop => vec![Action::DashboardStop],
        }
    }

    /// The stop command `refused` was refused outright (a `pause` answered `Failed to
    /// execute`, or UR's local-control refusal): skip the rungs that would only send it again
    /// and take the next one.
    pub fn escalate_after_refusal(&mut self, refused: &Action) -> Vec<Action> {
        for _ in 0..self.ladder.len() {
            let Some(asserted) = &self.asserted else {
                return Vec::new();
            };
            let rung = self.ladder[asserted.rung.min(self.ladder.len() - 1)];
            if !self.rung_actions(rung).contains(refused) {
                break;
            }
            self.advance_rung();
        }
        self.escalate(None)
    }

    /// Moves to the next rung; after the last, the rungs after the first repeat (the first
    /// is the gentlest, usually the style's own channel), or the only one does.
    fn advance_rung(&mut self) {
        let len = self.ladder.len();
        if let Some(asserted) = &mut self.asserted {
            asserted.rung = if asserted.rung + 1 < len {
                asserted.rung + 1
            } else {
                usize::from(len > 1)
            };
        }
    }

    /// The next rung of the escalation ladder, as actions.
    pub fn escalate(&mut self, now: Option<f64>) -> Vec<Action> {
        let Some(asserted) = &mut self.asserted else {
            return Vec::new();
        };
        if now.is_some() {
            asserted.last_resend = now;
        }
        let rung = self.ladder[asserted.rung.min(self.ladder.len() - 1)];
        self.advance_rung();
        self.own_stop_sent();
        self.escalations += 1;
        tracing::warn!(?rung, "stop not taking effect: escalating");
        self.rung_actions(rung)
    }

    /// cellguard sent (or is about to send) a stop of its own: its program may be the one
    /// playing until a sample stamped [`OWN_PROGRAM_GRACE_S`] after the next one shows none.
    fn own_stop_sent(&mut self) {
        if let Some(asserted) = &mut self.asserted {
            asserted.quiet = false;
            asserted.own_sent = Some(None);
        }
    }

    /// While stopped: after the stop took effect (still, nothing playing), motion, or a
    /// program playing that cannot be cellguard's own stop (later than
    /// [`OWN_PROGRAM_GRACE_S`] after it went out), is [`RobotFinding::ForeignMotion`].
    /// Called before this sample's ladder step (an escalation on it starts a new grace).
    fn check_foreign(&mut self, s: &Sample) {
        let Some(asserted) = &mut self.asserted else {
            return;
        };
        if let Some(sent) = &mut asserted.own_sent {
            match sent {
                None => *sent = Some(s.timestamp),
                // The controller's clock went back (it restarted): from this sample on.
                Some(t) if s.timestamp < *t => *sent = Some(s.timestamp),
                Some(_) => {}
            }
        }
        let v = s.qd.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        let moving = v > STANDSTILL_RAD_S || !v.is_finite();
        let playing = s.runtime_state == runtime_state::PLAYING;
        let foreign_playing = asserted.quiet && playing;
        let foreign_motion = asserted.idle && moving;
        if self.foreign.is_none() && (foreign_playing || foreign_motion) {
            let seen = if foreign_playing {
                "runtime_state PLAYING"
            } else {
                "joint motion"
            };
            tracing::error!(
                seen,
                speed_rad_s = v,
                "while cellguard holds a stop, the robot moves or runs a program cellguard did not start"
            );
            self.foreign = Some((
                RobotFinding::ForeignMotion {
                    program: FOREIGN_PROGRAM_UNNAMED.to_owned(),
                    seen: seen.to_owned(),
                },
                false,
            ));
        }
        let after_own = asserted
            .own_sent
            .flatten()
            .is_none_or(|t| s.timestamp > t + OWN_PROGRAM_GRACE_S);
        if !moving && !playing {
            asserted.idle = true;
            asserted.quiet |= after_own;
        }
    }

    /// While stopped: re-assert the stop when the arm moves outside what the stop allows
    /// (`v0 / a` plus [`STOP_REACTION_ALLOWANCE_S`]), at most every [`STOP_RESEND_SPACING_S`].
    fn supervise_stop(&mut self, s: &Sample) -> Vec<Action> {
        let a = self.deceleration();
        let v = s.qd.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        let Some(asserted) = &mut self.asserted else {
            return Vec::new();
        };
        if asserted.since.is_some_and(|t| s.timestamp < t) {
            // The controller's clock went back (it restarted while the link was down): the
            // envelope starts again from this sample, with the speed seen at the stop.
            asserted.since = Some(s.timestamp);
        }
        if asserted.last_resend.is_some_and(|t| s.timestamp < t) {
            asserted.last_resend = None;
        }
        let since = *asserted.since.get_or_insert_with(|| {
            asserted.v0 = v;
            s.timestamp
        });
        let moving = v > STANDSTILL_RAD_S || !v.is_finite();
        if !moving {
            // Standing still: a later motion starts the ladder from the bottom.
            asserted.rung = 0;
            asserted.settled = true;
            return Vec::new();
        }
        let allowed = asserted.v0 / a + STOP_REACTION_ALLOWANCE_S;
        let late = asserted.settled || s.timestamp - since > allowed;
        let spaced = asserted
            .last_resend
            .is_none_or(|t| s.timestamp - t >= STOP_RESEND_SPACING_S);
        if late && spaced {
            return self.escalate(Some(s.timestamp));
        }
        Vec::new()
    }

    /// The waypoint the task cycle is heading for.
    pub fn waypoint(&self) -> usize {
        self.waypoint
    }

    fn watchdog_line(&self) -> String {
        format!(
            "rtde_set_watchdog({}, {}, {})",
            quote(&self.heartbeat_input),
            format_number(self.watchdog_hz),
            quote(self.watchdog_action)
        )
    }

    /// `def cellguard_stop(): rtde_set_watchdog(..) stopj(a) end`.
    pub fn stop_program(&self, deceleration: f64) -> String {
        write_def(
            "cellguard_stop",
            &[
                self.watchdog_line(),
                format!("stopj({})", format_number(deceleration)),
            ],
        )
    }

    /// `def cellguard_task(): rtde_set_watchdog(..) movej(waypoint, a, v) end`.
    pub fn task_program(&self, q: &[f64; 6], a: f64, v: f64) -> String {
        write_def(
            TASK_PROGRAM,
            &[
                self.watchdog_line(),
                format!(
                    "movej({}, a={}, v={})",
                    format_joints(q),
                    format_number(a),
                    format_number(v)
                ),
            ],
        )
    }

    fn send_waypoint(&mut self) -> Vec<Action> {
        let ControlStyle::Task(task) = &self.style else {
            return Vec::new();
        };
        let Some(q) = task.waypoints.get(self.waypoint) else {
            return Vec::new();
        };
        let program = self.task_program(q, task.joint_acceleration_rad_s2, task.joint_speed_rad_s);
        self.sent = Some(Sent {
            waypoint: self.waypoint,
            sent_after: self.last_timestamp,
            seen_playing: false,
        });
        vec![Action::Program(program)]
    }

    /// Maps a core command to actions; `latest` is the newest sample, if any.
    pub fn on_command(&mut self, cmd: &RobotCommand, latest: Option<&Sample>) -> Vec<Action> {
        match cmd {
            RobotCommand::SetSpeedFraction(f) => {
                if f.is_finite() {
                    // Never above the cap; while stopped the slider stays at the floor.
                    let ceiling = if self.stopped {
                        self.floor_speed_fraction.min(self.ceiling())
                    } else {
                        self.ceiling()
                    };
                    self.slider = Some(f.clamp(0.0, ceiling));
                }
                vec![Action::WriteInputs]
            }
            RobotCommand::Stop { deceleration } => {
                let a = if deceleration.is_finite() && *deceleration > 0.0 {
                    *deceleration
                } else {
                    DEFAULT_FINAL_STOP_DECELERATION
                };
                self.last_deceleration = Some(a);
                self.stopped = true;
                self.sent = None;
                // The slider is a second channel: down to the floor with every stop.
                self.slider = Some(self.floor_speed_fraction.min(self.ceiling()));
                // A stop while stopped keeps the running supervision (its start time).
                if self.asserted.is_none() {
                    self.asserted = Some(Asserted::new());
                }
                self.own_stop_sent();
                vec![self.style_stop(a), Action::WriteInputs]
            }
            RobotCommand::Resume => {
                let was_stopped = std::mem::replace(&mut self.stopped, false);
                self.asserted = None;
                let mut actions = vec![Action::WriteInputs];
                match &self.style {
                    ControlStyle::Supervise { .. } => actions.push(Action::DashboardPlay),
                    ControlStyle::Task(_) => {
                        // Never re-send while our program is already moving the arm.
                        let moving = !was_stopped
                            && self.sent.is_some()
                            && latest.is_some_and(|s| s.runtime_state == runtime_state::PLAYING);
                        if !moving {
                            actions.extend(self.send_waypoint());
                        }
                    }
                }
                actions
            }
        }
    }

    /// What a new session sends before anything else (issue 10: commands that arrived while
    /// the link was down apply on reconnect, the stop first): the style's stop while the core
    /// holds one (the robot may have moved on while nobody watched: a pendant program, a
    /// second client), then the inputs (the slider at the floor, the outputs).
    pub fn on_connect(&mut self) -> Vec<Action> {
        let mut actions = Vec::new();
        if self.stopped {
            self.own_stop_sent();
            actions.push(self.style_stop(self.deceleration()));
        }
        actions.push(Action::WriteInputs);
        actions
    }

    /// The last word on shutdown: a stop, whatever came before.
    pub fn final_stop(&mut self) -> Vec<Action> {
        let a = self
            .last_deceleration
            .unwrap_or(DEFAULT_FINAL_STOP_DECELERATION);
        self.on_command(&RobotCommand::Stop { deceleration: a }, None)
    }

    /// A fact from the script socket's stream ([`super::secondary`]): a robot state showing a
    /// program running, written after cellguard's program was sent, is evidence that it took
    /// effect; a runtime exception before it was seen running means it did not (the core
    /// faults; the link never re-sends it by itself).
    pub fn on_secondary(&mut self, seen: &Seen) {
        match seen {
            Seen::ProgramRunning { running, .. } => {
                let (Some(sent), Some(now)) = (&mut self.sent, self.last_timestamp) else {
                    return;
                };
                if *running
                    && sent
                        .sent_after
                        .is_some_and(|t0| now - t0 >= SECONDARY_EVIDENCE_AFTER_S)
                {
                    sent.seen_playing = true;
                }
            }
            Seen::RuntimeException { line, column, text } => {
                // Only an exception before cellguard's program was seen running is its own
                // refusal (a program that fails to load never runs); one after that ends the
                // program, which the waypoint check reports as ended.
                if self.sent.as_ref().is_none_or(|s| s.seen_playing) {
                    tracing::warn!(line, column, %text, "runtime exception (not of a program cellguard is starting)");
                    return;
                }
                self.sent = None;
                tracing::error!(line, column, %text, "cellguard's program was refused by the controller");
                self.program_ended = Some((
                    RobotFinding::ProgramNotRunning {
                        program: TASK_PROGRAM.to_owned(),
                        reason: format!("runtime exception at {line}:{column}: {text:?}"),
                    },
                    false,
                ));
            }
        }
    }

    /// Follows the task cycle on each new sample.
    pub fn on_sample(&mut self, s: &Sample) -> Vec<Action> {
        self.last_timestamp = Some(s.timestamp);
        self.check_tcp(s);
        self.check_slider(s);
        let still = s.qd.iter().all(|v| v.abs() <= STANDSTILL_RAD_S);
        if still && self.refusal.as_ref().is_some_and(|(_, told)| *told) {
            // The refused command's job is done by the ladder (or was not needed).
            self.refusal = None;
        }
        if still
            && s.runtime_state != runtime_state::PLAYING
            && self.foreign.as_ref().is_some_and(|(_, told)| *told)
        {
            // The core has faulted (its latch holds it); the ladder stopped the intruder.
            self.foreign = None;
        }
        if self.stopped {
            self.check_foreign(s);
        }
        if self.stopped && self.program_ended.as_ref().is_some_and(|(_, told)| *told) {
            // The core has faulted and stopped; its next Resume (as its restart policy
            // allows) sends the program again.
            self.program_ended = None;
        }
        if self.stopped {
            return self.supervise_stop(s);
        }
        let ControlStyle::Task(task) = &self.style else {
            return Vec::new();
        };
        let Some(sent) = &mut self.sent else {
            return Vec::new();
        };
        if self.stopped {
            return Vec::new();
        }
        // Samples stamped before the program was sent say nothing about it. Without a sample
        // before the send, the first one after it is the reference.
        let Some(sent_after) = sent.sent_after else {
            sent.sent_after = Some(s.timestamp);
            return Vec::new();
        };
        if s.timestamp <= sent_after {
            return Vec::new();
        }
        if s.runtime_state == runtime_state::PLAYING {
            sent.seen_playing = true;
            return Vec::new();
        }
        if s.runtime_state != runtime_state::STOPPED {
            return Vec::new();
        }
        let target = task.waypoints.get(sent.waypoint).copied().unwrap_or(s.q);
        let reached =
            s.q.iter()
                .zip(&target)
                .all(|(a, b)| (a - b).abs() < WAYPOINT_TOLERANCE_RAD)
                && s.qd.iter().all(|v| v.abs() < 1e-6);
        let age = s.timestamp - sent_after;
        if reached && (sent.seen_playing || age > PROGRAM_START_GRACE_S) {
            self.waypoint = (sent.waypoint + 1) % task.waypoints.len().max(1);
            return self.send_waypoint();
        }
        if !sent.seen_playing && age > PROGRAM_RUNNING_DEADLINE_S {
            // Sent, never seen running, and the arm is not where it would take it: the
            // controller discarded it (or never got it). Not re-sent by the link: the core
            // faults, stops, and its restart policy decides when the next Resume sends it.
            tracing::error!(
                waypoint = sent.waypoint,
                "task program not seen running {PROGRAM_RUNNING_DEADLINE_S} s after it was sent"
            );
            self.sent = None;
            self.program_ended = Some((
                RobotFinding::ProgramNotRunning {
                    program: TASK_PROGRAM.to_owned(),
                    reason: format!(
                        "not seen running {} s after it was sent",
                        format_number(PROGRAM_RUNNING_DEADLINE_S)
                    ),
                },
                false,
            ));
            return Vec::new();
        }
        if age > PROGRAM_START_GRACE_S && sent.seen_playing {
            // Someone else stopped our program (a watchdog, the pendant, a runtime error). The
            // link never restarts it by itself (that would be a start): the core is told, faults
            // and stops, and its restart policy decides when the next Resume sends it again.
            tracing::warn!(
                waypoint = sent.waypoint,
                "task program ended away from its waypoint; the core decides the restart"
            );
            self.sent = None;
            self.program_ended = Some((
                RobotFinding::ProgramEnded {
                    program: TASK_PROGRAM.to_owned(),
                },
                false,
            ));
        }
        Vec::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tasks::robot::config::TaskConfig;

    fn task_cfg() -> RobotLinkConfig {
        RobotLinkConfig::for_sim(
            "127.0.0.1",
            30000,
            ControlStyle::Task(TaskConfig {
                waypoints: vec![[0.0; 6], [0.5, 0.0, 0.0, 0.0, 0.0, 0.0]],
                joint_speed_rad_s: 1.0,
                joint_acceleration_rad_s2: 2.0,
            }),
        )
    }

    fn sample(t: f64, q0: f64, state: u32) -> Sample {
        let q = [q0, 0.0, 0.0, 0.0, 0.0, 0.0];
        // The controller's TCP: FK of the config's model (ur10) without a tool.
        let ur10 = crate::kinematics::RobotModel::by_name("ur10").unwrap();
        Sample {
            timestamp: t,
            q,
            qd: [0.0; 6],
            tcp_pose: crate::kinematics::pose_to_ur(&ur10.fk(&q).tcp),
            tcp_speed: [0.0; 6],
            speed_scaling: 1.0,
            target_speed_fraction: 1.0,
            robot_mode: 7,
            safety_mode: 1,
            runtime_state: state,
            robot_status_bits: 3,
            safety_status_bits: 1,
            digital_inputs: None,
            heartbeat_echo: None,
        }
    }

    #[test]
    fn programs_start_with_the_watchdog_and_parse() {
        let c = Control::new(&task_cfg());
        let stop = c.stop_program(2.5);
        assert_eq!(
            stop,
            "def cellguard_stop():\n  rtde_set_watchdog(\"input_int_register_24\", 10.0, \"stop\")\n  stopj(2.5)\nend\n"
        );
        let task = c.task_program(&[0.5, -1.0, 1.0, 0.0, 0.0, 0.25], 2.0, 1.0);
        assert!(crate::protocol::urscript::parse_program(&task).is_ok());
        assert!(task.contains("movej([0.5, -1.0, 1.0, 0.0, 0.0, 0.25], a=2.0, v=1.0)"));
    }

    #[test]
    fn task_cycle_advances_and_never_resends_while_moving() {
        let mut c = Control::new(&task_cfg());
        assert!(
            c.on_sample(&sample(1.0, 0.3, 1)).is_empty(),
            "nothing before a resume"
        );
        let a = c.on_command(&RobotCommand::Resume, None);
        assert!(matches!(&a[1], Action::Program(p) if p.contains("movej([0.0, 0.0")));
        assert!(
            c.on_sample(&sample(1.002, 0.3, runtime_state::PLAYING))
                .is_empty()
        );
        let again = c.on_command(
            &RobotCommand::Resume,
            Some(&sample(1.004, 0.2, runtime_state::PLAYING)),
        );
        assert_eq!(
            again,
            vec![Action::WriteInputs],
            "already moving: not re-sent"
        );
        let next = c.on_sample(&sample(1.5, 0.0, runtime_state::STOPPED));
        assert!(matches!(&next[0], Action::Program(p) if p.contains("movej([0.5, 0.0")));
        assert_eq!(c.waypoint(), 1);
        // A stop keeps the target; a resume re-sends it.
        let stop = c.on_command(&RobotCommand::Stop { deceleration: 2.0 }, None);
        assert!(matches!(&stop[0], Action::Program(p) if p.contains("stopj(2.0)")));
        let resume = c.on_command(
            &RobotCommand::Resume,
            Some(&sample(2.0, 0.2, runtime_state::STOPPED)),
        );
        assert!(matches!(&resume[1], Action::Program(p) if p.contains("movej([0.5, 0.0")));
    }

    #[test]
    fn a_task_program_ended_by_someone_else_is_a_finding_until_the_core_has_stopped() {
        let mut c = Control::new(&task_cfg());
        c.on_sample(&sample(1.0, 0.3, runtime_state::STOPPED));
        c.on_command(&RobotCommand::Resume, None);
        c.on_sample(&sample(1.002, 0.3, runtime_state::PLAYING));
        assert!(c.findings().is_empty());
        // The watchdog (or the pendant) stopped it halfway: never restarted by the link.
        let after = c.on_sample(&sample(1.5, 0.2, runtime_state::STOPPED));
        assert!(
            after.is_empty(),
            "the link restarted the program itself: {after:?}"
        );
        let ended = vec![RobotFinding::ProgramEnded {
            program: TASK_PROGRAM.to_owned(),
        }];
        assert_eq!(c.findings(), ended);
        assert!(
            c.on_sample(&sample(1.6, 0.2, runtime_state::STOPPED))
                .is_empty()
        );
        // Delivered, but the core has not stopped yet: still reported.
        c.findings_delivered();
        c.on_sample(&sample(1.7, 0.2, runtime_state::STOPPED));
        assert_eq!(c.findings(), ended);
        // The core's fault stop; then the finding clears and the core's Resume sends it again.
        c.on_command(&RobotCommand::Stop { deceleration: 2.0 }, None);
        c.on_sample(&sample(1.8, 0.2, runtime_state::STOPPED));
        assert!(c.findings().is_empty());
        let resume = c.on_command(
            &RobotCommand::Resume,
            Some(&sample(3.0, 0.2, runtime_state::STOPPED)),
        );
        assert!(matches!(&resume[1], Action::Program(p) if p.contains("movej([0.0, 0.0")));
    }

    #[test]
    fn a_resume_before_any_sample_is_not_mistaken_for_a_failed_program() {
        let mut c = Control::new(&task_cfg());
        assert!(matches!(
            &c.on_command(&RobotCommand::Resume, None)[1],
            Action::Program(_)
        ));
        // Packets from before the program arrived: stopped, away from the waypoint.
        assert!(
            c.on_sample(&sample(5.0, 0.3, runtime_state::STOPPED))
                .is_empty()
        );
        assert!(
            c.on_sample(&sample(5.002, 0.3, runtime_state::STOPPED))
                .is_empty()
        );
        assert!(
            c.on_sample(&sample(5.004, 0.2, runtime_state::PLAYING))
                .is_empty()
        );
        let next = c.on_sample(&sample(5.5, 0.0, runtime_state::STOPPED));
        assert!(
            matches!(&next[0], Action::Program(p) if p.contains("movej([0.5, 0.0")),
            "{next:?}"
        );
    }

    #[test]
    fn supervise_uses_the_dashboard_and_final_stop_is_a_stop() {
        let mut c = Control::new(&RobotLinkConfig::for_sim(
            "h",
            1,
            ControlStyle::Supervise {
                stop: SuperviseStop::Pause,
            },
        ));
        assert_eq!(
            c.on_command(&RobotCommand::Resume, None),
            vec![Action::WriteInputs, Action::DashboardPlay]
        );
        assert_eq!(
            c.on_command(&RobotCommand::Stop { deceleration: 2.0 }, None)[0],
            Action::DashboardPause
        );
        let mut t = Control::new(&task_cfg());
        assert!(matches!(&t.final_stop()[0], Action::Program(p) if p.contains("stopj(3.0)")));
        assert!(t.stopped);
    }
    fn moving(t: f64, qd: f64) -> Sample {
        let mut s = sample(t, 0.0, runtime_state::PLAYING);
        s.qd[0] = qd;
        s
    }

    #[test]
    fn every_stop_drives_the_slider_to_the_floor_and_holds_it_there() {
        let mut cfg = task_cfg();
        cfg.max_speed_fraction = 0.8;
        cfg.floor_speed_fraction = 0.05;
        let mut c = Control::new(&cfg);
        c.on_command(&RobotCommand::Resume, None);
        c.on_command(&RobotCommand::SetSpeedFraction(1.0), None);
        assert_eq!(c.slider, Some(0.8), "never above max_speed_fraction");
        c.on_command(&RobotCommand::Stop { deceleration: 2.0 }, None);
        assert_eq!(c.slider, Some(0.05));
        c.on_command(&RobotCommand::SetSpeedFraction(0.6), None);
        assert_eq!(c.slider, Some(0.05), "held at the floor while stopped");
        c.on_command(&RobotCommand::Resume, None);
        c.on_command(&RobotCommand::SetSpeedFraction(0.6), None);
        assert_eq!(c.slider, Some(0.6));
    }

    #[test]
    fn a_stop_that_does_not_take_effect_climbs_the_ladder_at_most_every_100_ms() {
        let mut c = Control::new(&RobotLinkConfig::for_sim(
            "h",
            1,
            ControlStyle::Supervise {
                stop: SuperviseStop::Pause,
            },
        ));
        c.on_command(&RobotCommand::Resume, None);
        c.on_command(&RobotCommand::Stop { deceleration: 2.0 }, None);
        // 1 rad/s at the stop: allowed 1/2 + 0.5 = 1 s of deceleration.
        assert!(c.on_sample(&moving(10.0, 1.0)).is_empty());
        assert!(
            c.on_sample(&moving(10.9, 0.2)).is_empty(),
            "inside the envelope"
        );
        let first = c.on_sample(&moving(11.1, 0.2));
        assert_eq!(
            first[0],
            Action::DashboardPause,
            "the style's channel first"
        );
        assert!(
            c.on_sample(&moving(11.15, 0.2)).is_empty(),
            "100 ms spacing"
        );
        let second = c.on_sample(&moving(11.21, 0.2));
        assert!(matches!(&second[0], Action::Program(p) if p.contains("stopj(2.0)")));
        let third = c.on_sample(&moving(11.32, 0.2));
        assert_eq!(third, vec![Action::DashboardStop]);
        let fourth = c.on_sample(&moving(11.43, 0.2));
        assert!(
            matches!(&fourth[0], Action::Program(_)),
            "the top rungs repeat"
        );
        assert_eq!(c.escalations, 4);
        // Standstill resets the ladder; new motion later starts it again from the bottom.
        assert!(c.on_sample(&moving(12.0, 0.0)).is_empty());
        assert_eq!(c.on_sample(&moving(20.0, 0.5))[0], Action::DashboardPause);
    }

    #[test]
    fn the_first_finite_sample_of_each_session_checks_the_tcp() {
        let mut cfg = task_cfg();
        cfg.tcp_offset_m = [0.0, 0.0, 0.1];
        let mut c = Control::new(&cfg);
        c.session_started(500.0);
        let mut bad = sample(1.0, 0.3, runtime_state::STOPPED);
        bad.q[2] = f64::NAN;
        c.on_sample(&bad);
        assert!(c.findings().is_empty(), "a non-finite sample is the core's");
        // The sim's TCP is the flange: 10 cm from what the config's tool says.
        c.on_sample(&sample(1.002, 0.3, runtime_state::STOPPED));
        let tcp = |c: &Control| {
            c.findings()
                .iter()
                .filter(|f| matches!(f, RobotFinding::Mismatch { what, .. } if what == "tcp"))
                .count()
        };
        assert_eq!(tcp(&c), 1, "{:?}", c.findings());
        c.on_sample(&sample(1.004, 0.3, runtime_state::STOPPED));
        assert_eq!(tcp(&c), 1, "checked once a session");
        // A new session replaces the identity (the connect check) and checks again.
        c.session_started(500.0);
        c.identity = Vec::new();
        assert_eq!(tcp(&c), 0);
        c.on_sample(&sample(2.0, 0.3, runtime_state::STOPPED));
        assert_eq!(tcp(&c), 1);
        // With the tool the controller has, nothing is found.
        let mut ok = Control::new(&task_cfg());
        ok.session_started(500.0);
        ok.on_sample(&sample(1.0, 0.3, runtime_state::STOPPED));
        assert!(ok.findings().is_empty(), "{:?}", ok.findings());
    }

    fn not_running(c: &Control) -> Option<String> {
        c.findings().iter().find_map(|f| match f {
            RobotFinding::ProgramNotRunning { program, reason } => {
                assert_eq!(program, TASK_PROGRAM);
                Some(reason.clone())
            }
            _ => None,
        })
    }

    #[test]
    fn a_task_program_never_seen_running_is_a_finding_after_its_deadline() {
        let mut c = Control::new(&task_cfg());
        c.on_sample(&sample(1.0, 0.3, runtime_state::STOPPED));
        c.on_command(&RobotCommand::Resume, None);
        // Discarded: the robot stays STOPPED away from the waypoint.
        assert!(
            c.on_sample(&sample(1.5, 0.3, runtime_state::STOPPED))
                .is_empty()
        );
        assert!(
            c.on_sample(&sample(1.99, 0.3, runtime_state::STOPPED))
                .is_empty()
        );
        assert_eq!(not_running(&c), None, "inside the deadline");
        let after = c.on_sample(&sample(2.01, 0.3, runtime_state::STOPPED));
        assert!(after.is_empty(), "never re-sent by the link: {after:?}");
        assert_eq!(
            not_running(&c).as_deref(),
            Some("not seen running 1.0 s after it was sent")
        );
        // Held until the core has been told and has stopped; its Resume sends it again.
        c.findings_delivered();
        c.on_command(&RobotCommand::Stop { deceleration: 2.0 }, None);
        c.on_sample(&sample(2.1, 0.3, runtime_state::STOPPED));
        assert!(c.findings().is_empty());
        let resume = c.on_command(&RobotCommand::Resume, None);
        assert!(matches!(&resume[1], Action::Program(p) if p.contains("movej([0.0, 0.0")));
    }

    #[test]
    fn the_script_sockets_robot_state_counts_only_when_written_after_the_send() {
        let running = Seen::ProgramRunning {
            running: true,
            paused: false,
        };
        let mut c = Control::new(&task_cfg());
        c.on_sample(&sample(1.0, 0.3, runtime_state::STOPPED));
        c.on_command(&RobotCommand::Resume, None);
        // A package from before the program arrived (another program's) is no evidence.
        c.on_sample(&sample(1.1, 0.3, runtime_state::STOPPED));
        c.on_secondary(&running);
        // Then the 10 Hz stream shows it running (RTDE missed the PLAYING samples) ...
        c.on_sample(&sample(1.3, 0.3, runtime_state::STOPPED));
        c.on_secondary(&running);
        // ... so a STOPPED away from the waypoint later is an ended program, not a missing one.
        c.on_sample(&sample(2.5, 0.2, runtime_state::STOPPED));
        assert_eq!(
            c.findings(),
            vec![RobotFinding::ProgramEnded {
                program: TASK_PROGRAM.to_owned()
            }]
        );
        // Without the later evidence the same samples are a missing program.
        let mut d = Control::new(&task_cfg());
        d.on_sample(&sample(1.0, 0.3, runtime_state::STOPPED));
        d.on_command(&RobotCommand::Resume, None);
        d.on_sample(&sample(1.1, 0.3, runtime_state::STOPPED));
        d.on_secondary(&running);
        d.on_sample(&sample(2.5, 0.2, runtime_state::STOPPED));
        assert!(not_running(&d).is_some(), "{:?}", d.findings());
    }

    #[test]
    fn a_runtime_exception_before_the_program_runs_is_its_refusal() {
        let exception = Seen::RuntimeException {
            line: 3,
            column: 5,
            text: "compile_error_name_not_found:movez:".into(),
        };
        let mut c = Control::new(&task_cfg());
        c.on_sample(&sample(1.0, 0.3, runtime_state::STOPPED));
        c.on_secondary(&exception);
        assert!(c.findings().is_empty(), "nothing of cellguard's in flight");
        c.on_command(&RobotCommand::Resume, None);
        c.on_sample(&sample(1.002, 0.3, runtime_state::STOPPED));
        c.on_secondary(&exception);
        assert_eq!(
            not_running(&c).as_deref(),
            Some("runtime exception at 3:5: \"compile_error_name_not_found:movez:\"")
        );
        // Once running, an exception is not the start's refusal.
        let mut d = Control::new(&task_cfg());
        d.on_sample(&sample(1.0, 0.3, runtime_state::STOPPED));
        d.on_command(&RobotCommand::Resume, None);
        d.on_sample(&sample(1.002, 0.3, runtime_state::PLAYING));
        d.on_secondary(&exception);
        assert!(d.findings().is_empty(), "{:?}", d.findings());
    }

    #[test]
    fn a_configured_ladder_is_climbed_in_its_order_and_its_tail_repeats() {
        let mut cfg = RobotLinkConfig::for_sim(
            "h",
            1,
            ControlStyle::Supervise {
                stop: SuperviseStop::Pause,
            },
        );
        cfg.stop_escalation = vec![Escalation::DashboardStop, Escalation::Stopj];
        let mut c = Control::new(&cfg);
        c.on_command(&RobotCommand::Resume, None);
        c.on_command(&RobotCommand::Stop { deceleration: 2.0 }, None);
        c.on_sample(&moving(10.0, 1.0));
        assert_eq!(c.on_sample(&moving(11.1, 0.2)), vec![Action::DashboardStop]);
        assert!(
            matches!(&c.on_sample(&moving(11.21, 0.2))[0], Action::Program(p) if p.contains("stopj(2.0)"))
        );
        // Past the end the rungs after the first repeat: stopj, stopj, ...
        assert!(matches!(
            &c.on_sample(&moving(11.32, 0.2))[0],
            Action::Program(_)
        ));
        assert!(matches!(
            &c.on_sample(&moving(11.43, 0.2))[0],
            Action::Program(_)
        ));
        // A refused dashboard stop skips the rungs that would only send it again.
        let mut d = Control::new(&cfg);
        d.on_command(&RobotCommand::Resume, None);
        d.on_command(&RobotCommand::Stop { deceleration: 2.0 }, None);
        assert!(matches!(
            &d.escalate_after_refusal(&Action::DashboardStop)[0],
            Action::Program(_)
        ));
        // A one-rung ladder repeats that rung.
        cfg.stop_escalation = vec![Escalation::Style];
        let mut e = Control::new(&cfg);
        e.on_command(&RobotCommand::Resume, None);
        e.on_command(&RobotCommand::Stop { deceleration: 2.0 }, None);
        e.on_sample(&moving(10.0, 1.0));
        for t in [11.1, 11.21, 11.32] {
            assert_eq!(e.on_sample(&moving(t, 0.2))[0], Action::DashboardPause);
        }
        assert_eq!(e.escalations, 3);
    }

    #[test]
    fn the_permit_output_pulses_only_while_motion_is_allowed() {
        let mut cfg = task_cfg();
        cfg.stop_signal_output = Some(0);
        cfg.permit_output = Some(PermitOutput {
            index: 3,
            pulse_hz: 10.0,
        });
        let mut c = Control::new(&cfg);
        let permit = |c: &Control| c.digital_outputs().map(|(m, v)| (m, v & 0b1000 != 0));
        // Stopped from the start: steady low, the stop signal high, both claimed.
        for t in [1.0, 1.06, 1.12] {
            c.on_sample(&sample(t, 0.0, runtime_state::STOPPED));
            assert_eq!(c.digital_outputs(), Some((0b1001, 0b0001)));
        }
        c.on_command(&RobotCommand::Resume, None);
        // Allowed: high in even 50 ms halves of controller time, low in odd ones.
        let mut levels = Vec::new();
        for i in 0..8 {
            c.on_sample(&sample(
                2.0 + 0.025 + 0.05 * f64::from(i),
                0.0,
                runtime_state::PLAYING,
            ));
            levels.push(permit(&c).expect("claimed").1);
        }
        assert_eq!(
            levels,
            vec![true, false, true, false, true, false, true, false]
        );
        assert_eq!(c.digital_outputs().map(|(_, v)| v & 1), Some(0), "lamp off");
        // A stop: steady low at once, whatever the phase.
        c.on_command(&RobotCommand::Stop { deceleration: 2.0 }, None);
        for i in 0..6 {
            c.on_sample(&sample(
                3.0 + 0.025 * f64::from(i),
                0.0,
                runtime_state::STOPPED,
            ));
            assert_eq!(permit(&c), Some((0b1001, false)));
        }
        // Nothing configured: nothing claimed.
        assert_eq!(Control::new(&task_cfg()).digital_outputs(), None);
    }

    #[test]
    fn a_new_session_sends_the_stop_in_force_first_then_the_inputs() {
        let mut c = Control::new(&task_cfg());
        // Startup (stopped): the stop program, then the inputs.
        let a = c.on_connect();
        assert!(
            matches!(&a[0], Action::Program(p) if p.contains("stopj(3.0)")),
            "{a:?}"
        );
        assert_eq!(a[1..], [Action::WriteInputs]);
        // A stop that came while the link was down is the one re-sent (its deceleration).
        c.on_command(&RobotCommand::Resume, None);
        c.on_command(&RobotCommand::Stop { deceleration: 2.5 }, None);
        assert!(matches!(&c.on_connect()[0], Action::Program(p) if p.contains("stopj(2.5)")));
        // Moving allowed: only the inputs.
        c.on_command(&RobotCommand::Resume, None);
        assert_eq!(c.on_connect(), vec![Action::WriteInputs]);
        let mut s = Control::new(&RobotLinkConfig::for_sim(
            "h",
            1,
            ControlStyle::Supervise {
                stop: SuperviseStop::Pause,
            },
        ));
        assert_eq!(
            s.on_connect(),
            vec![Action::DashboardPause, Action::WriteInputs]
        );
    }

    #[test]
    fn a_controller_clock_that_went_back_does_not_blind_the_stop_supervision() {
        let mut c = Control::new(&task_cfg());
        c.on_command(&RobotCommand::Resume, None);
        c.on_command(&RobotCommand::Stop { deceleration: 2.0 }, None);
        // 1 rad/s at the stop: allowed 1/2 + 0.5 = 1 s, then re-sent.
        assert!(c.on_sample(&moving(5000.0, 1.0)).is_empty());
        assert!(!c.on_sample(&moving(5001.1, 0.5)).is_empty());
        // The controller restarted while the link was down: its clock starts near zero.
        c.session_started(500.0);
        assert!(
            c.on_sample(&moving(3.0, 0.5)).is_empty(),
            "the envelope starts again"
        );
        let late = c.on_sample(&moving(4.1, 0.5));
        assert!(
            matches!(&late[0], Action::Program(p) if p.contains("stopj(2.0)")),
            "re-sent, not held off by the old clock: {late:?}"
        );
    }

    fn foreign(seen: &str) -> Vec<RobotFinding> {
        vec![RobotFinding::ForeignMotion {
            program: FOREIGN_PROGRAM_UNNAMED.to_owned(),
            seen: seen.to_owned(),
        }]
    }

    #[test]
    fn a_program_or_motion_after_the_stop_took_effect_is_foreign_until_told_and_still() {
        let mut c = Control::new(&task_cfg());
        c.on_connect();
        // cellguard's own stop program plays right after it went out: not foreign.
        c.on_sample(&sample(1.0, 0.0, runtime_state::STOPPED));
        c.on_sample(&sample(1.05, 0.0, runtime_state::PLAYING));
        assert!(c.findings().is_empty(), "{:?}", c.findings());
        // Still, nothing playing, 0.5 s after the first sample that followed it: the stop has
        // taken effect.
        c.on_sample(&sample(1.6, 0.0, runtime_state::STOPPED));
        // Someone else's program plays: a finding at once, and the ladder acts (unchanged).
        let a = c.on_sample(&moving(1.7, 0.02));
        assert_eq!(c.findings(), foreign("runtime_state PLAYING"));
        assert!(
            matches!(&a[0], Action::Program(p) if p.contains("stopj(3.0)")),
            "{a:?}"
        );
        // Still again, but the core has not been told: held.
        c.on_sample(&sample(1.8, 0.0, runtime_state::STOPPED));
        assert_eq!(c.findings(), foreign("runtime_state PLAYING"));
        c.findings_delivered();
        // Told, but a program still plays: held.
        c.on_sample(&sample(1.9, 0.0, runtime_state::PLAYING));
        assert_eq!(c.findings(), foreign("runtime_state PLAYING"));
        c.on_sample(&sample(2.0, 0.0, runtime_state::STOPPED));
        assert!(c.findings().is_empty(), "told and still: cleared");
        // Motion without a program (hand guiding) after the stop took effect again.
        c.on_sample(&sample(2.05, 0.0, runtime_state::STOPPED));
        let mut pushed = sample(2.1, 0.0, runtime_state::STOPPED);
        pushed.qd[1] = 0.3;
        c.on_sample(&pushed);
        assert_eq!(c.findings(), foreign("joint motion"));
        // Within the grace after cellguard's own stop program a program playing may be that
        // one; one that moves the still arm is someone else's all the same.
        let mut g = Control::new(&task_cfg());
        g.on_connect();
        g.on_sample(&sample(1.0, 0.0, runtime_state::STOPPED));
        g.on_sample(&sample(1.02, 0.0, runtime_state::PLAYING));
        assert!(g.findings().is_empty(), "{:?}", g.findings());
        g.on_sample(&moving(1.04, 0.05));
        assert_eq!(g.findings(), foreign("joint motion"));
        // The core's repeated stop while stopped: its own program is not foreign.
        let mut d = Control::new(&task_cfg());
        d.on_sample(&sample(1.0, 0.0, runtime_state::STOPPED));
        d.on_sample(&sample(1.2, 0.0, runtime_state::STOPPED));
        d.on_command(&RobotCommand::Stop { deceleration: 2.0 }, None);
        d.on_sample(&sample(1.21, 0.0, runtime_state::STOPPED));
        d.on_sample(&sample(1.25, 0.0, runtime_state::PLAYING));
        d.on_sample(&sample(1.4, 0.0, runtime_state::STOPPED));
        assert!(d.findings().is_empty(), "{:?}", d.findings());
        // After the grace a program that plays without moving the arm is found by its state.
        d.on_sample(&sample(1.8, 0.0, runtime_state::STOPPED));
        d.on_sample(&sample(1.9, 0.0, runtime_state::PLAYING));
        assert_eq!(d.findings(), foreign("runtime_state PLAYING"));
        // The grace runs from the first sample after the send, not from an old one (a stop
        // sent while no samples came: the link down).
        let mut h = Control::new(&task_cfg());
        h.on_sample(&sample(1.0, 0.0, runtime_state::STOPPED));
        h.on_command(&RobotCommand::Stop { deceleration: 2.0 }, None);
        h.on_sample(&sample(9.0, 0.0, runtime_state::STOPPED));
        h.on_sample(&sample(9.01, 0.0, runtime_state::PLAYING));
        assert!(h.findings().is_empty(), "{:?}", h.findings());
        // A program playing at connect (the stop has not taken effect yet) is the
        // envelope's, not foreign; nor is anything while motion is allowed.
        let mut e = Control::new(&task_cfg());
        e.on_connect();
        e.on_sample(&moving(1.0, 0.005));
        e.on_sample(&moving(1.2, 0.3));
        assert!(e.findings().is_empty(), "{:?}", e.findings());
        e.on_command(&RobotCommand::Resume, None);
        e.on_sample(&moving(2.0, 0.5));
        assert!(e.findings().is_empty());
    }

    #[test]
    fn the_startup_stop_is_supervised_too() {
        let mut c = Control::new(&task_cfg());
        assert!(c.on_sample(&moving(1.0, 0.0)).is_empty());
        // A foreign program starts moving the arm before cellguard ever resumed.
        let a = c.on_sample(&moving(5.0, 0.4));
        assert!(matches!(&a[0], Action::Program(p) if p.contains("stopj(3.0)")));
    }
}
