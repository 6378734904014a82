//! What the robot task does with each command and each state sample, per control style; no
//! I/O (the task executes the returned actions). The safety decisions are the core's: this only
//! maps `RobotCommand`s onto URScript programs, dashboard calls and slider writes, and runs
//! the task style's waypoint cycle (advance when a waypoint is reached, never re-send while moving).

use crate::core::{RobotCommand, RobotFinding};
use crate::protocol::rtde::runtime_state;
use crate::protocol::urscript::{format_joints, format_number, quote, write_def};

use super::config::{ControlStyle, RobotLinkConfig, SuperviseStop};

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
/// Joint speed below which the arm counts as standing still (rad/s).
pub const STANDSTILL_RAD_S: f64 = 0.01;
/// What a stop is allowed on top of `v0 / a` before it counts as not taking effect (s): the
/// controller's reaction plus the dashboard pause ramp (0.3 s on the simulator) plus margin.
pub const STOP_REACTION_ALLOWANCE_S: f64 = 0.5;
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

/// One rung of the stop escalation ladder (`docs/robot-link.md` "What cellguard verifies").
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Escalation {
    /// The style's own stop channel again (dashboard `pause` or a `stopj` program).
    StyleChannel,
    /// A `stopj(a)` program on the script port (replaces any program).
    StopjProgram,
    /// Dashboard `stop`.
    DashboardStop,
}

/// The ladder, in order; the last two rungs repeat while the arm keeps moving.
pub const ESCALATION_LADDER: [Escalation; 3] = [
    Escalation::StyleChannel,
    Escalation::StopjProgram,
    Escalation::DashboardStop,
];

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
    /// cellguard's task program ended by someone else's hand, and whether the core has been
    /// told. Held until the core has stopped (its `Stop` after the fault), so the restart goes
    /// through the core's restart policy and its `Resume`.
    program_ended: Option<(RobotFinding, bool)>,
    /// `is in remote control` answered false.
    pub local_mode: bool,
    /// Identity differences found at connect (model, controller, TCP).
    pub identity: Vec<RobotFinding>,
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
            asserted: Some(Asserted {
                since: None,
                v0: 0.0,
                last_resend: None,
                rung: 0,
                settled: false,
            }),
            own_pause: None,
            escalations: 0,
            period_s: 0.008,
            cap_at_pendant_slider: cfg.cap_at_pendant_slider,
            pendant_slider: None,
            mask_taken: false,
            slider_check: SliderCheck::default(),
            slider_finding: None,
            refusal: None,
            program_ended: None,
            local_mode: false,
            identity: Vec::new(),
        }
    }

    /// A new session at `frequency_hz`: the readback check starts afresh (the controller may
    /// have restarted; its registers with it).
    pub fn session_started(&mut self, frequency_hz: f64) {
        self.period_s = 1.0 / frequency_hz.max(1.0);
        self.slider_check = SliderCheck::default();
        self.slider_finding = None;
        self.refusal = None;
        self.program_ended = None;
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

    /// Everything found wrong now, in a fixed order (identity first: it explains the rest).
    pub fn findings(&self) -> Vec<RobotFinding> {
        let mut v = self.identity.clone();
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

    /// The stop command just sent was refused outright (a `pause` answered `Failed to
    /// execute`, or UR's local-control refusal): skip re-sending it and take the next rung.
    pub fn escalate_after_refusal(&mut self) -> Vec<Action> {
        if let Some(asserted) = &mut self.asserted {
            asserted.rung = asserted.rung.max(1);
        }
        self.escalate(None)
    }

    /// The next rung of the escalation ladder, as actions.
    pub fn escalate(&mut self, now: Option<f64>) -> Vec<Action> {
        let a = self.deceleration();
        let Some(asserted) = &mut self.asserted else {
            return Vec::new();
        };
        let rung = ESCALATION_LADDER[asserted.rung.min(ESCALATION_LADDER.len() - 1)];
        // After the last rung, alternate the two that do not depend on the style.
        asserted.rung = if asserted.rung + 1 < ESCALATION_LADDER.len() {
            asserted.rung + 1
        } else {
            1
        };
        if now.is_some() {
            asserted.last_resend = now;
        }
        self.escalations += 1;
        tracing::warn!(?rung, "stop not taking effect: escalating");
        match rung {
            Escalation::StyleChannel => vec![self.style_stop(a), Action::WriteInputs],
            Escalation::StopjProgram => vec![Action::Program(self.stop_program(a))],
            Escalation::DashboardStop => vec![Action::DashboardStop],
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
                    self.asserted = Some(Asserted {
                        since: None,
                        v0: 0.0,
                        last_resend: None,
                        rung: 0,
                        settled: false,
                    });
                }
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

    /// The last word on shutdown: a stop, whatever came before.
    pub fn final_stop(&mut self) -> Vec<Action> {
        let a = self
            .last_deceleration
            .unwrap_or(DEFAULT_FINAL_STOP_DECELERATION);
        self.on_command(&RobotCommand::Stop { deceleration: a }, None)
    }

    /// Follows the task cycle on each new sample.
    pub fn on_sample(&mut self, s: &Sample) -> Vec<Action> {
        self.last_timestamp = Some(s.timestamp);
        self.check_slider(s);
        let still = s.qd.iter().all(|v| v.abs() <= STANDSTILL_RAD_S);
        if still && self.refusal.as_ref().is_some_and(|(_, told)| *told) {
            // The refused command's job is done by the ladder (or was not needed).
            self.refusal = None;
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
        if age > PROGRAM_START_GRACE_S && (sent.seen_playing || age > 1.0) {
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
        Sample {
            timestamp: t,
            q: [q0, 0.0, 0.0, 0.0, 0.0, 0.0],
            qd: [0.0; 6],
            tcp_pose: [0.0; 6],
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
    fn the_startup_stop_is_supervised_too() {
        let mut c = Control::new(&task_cfg());
        assert!(c.on_sample(&moving(1.0, 0.0)).is_empty());
        // A foreign program starts moving the arm before cellguard ever resumed.
        let a = c.on_sample(&moving(5.0, 0.4));
        assert!(matches!(&a[0], Action::Program(p) if p.contains("stopj(3.0)")));
    }
}
