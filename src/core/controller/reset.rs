//! The operator reset and the operator start (`Input::OperatorReset`, the reset button):
//! the one decision of the core that releases latches on request. It reads every concern's
//! evidence (raised hands, the separation, the fault condition, plausibility, the inputs'
//! readiness, persons the tracker lost), so it is a part of `Controller` rather than a struct
//! of its own: passing it the dozen fields it reads would hide what it reads. The latches it
//! releases and how each is released are `latch.rs`'s (`Latches`).
//!
//! Hazard: an unexpected restart (IEC 60204-1 §7.5). A reset is all or nothing: accepted only
//! when every latch that waits for one has its cause known to be gone and, for the start,
//! every input is fresh; otherwise refused with the first reason and nothing changes (persons
//! the tracker lost go with the cell in view, whatever the rest of the answer).

use super::Controller;
use super::Phase;
use crate::core::latch::{Evidence, Latch, LatchKind, Release, ResetEvidence, ResetRefusal};
use crate::core::output::{Alarm, Cleared, Output, ResetSource};
use crate::core::reset_button::{ButtonEvent, ButtonTiming};
use crate::core::time::Time;
use crate::core::track;
use crate::core::{eval, faults};

impl Controller {
    /// One sample of the reset button (`reset_button.rs`): a valid press, at its release, is an
    /// operator reset; a stuck button faults (`faults::condition`) until it is released.
    pub(super) fn on_button(&mut self, now: Time, pressed: bool, controller_time_s: f64) {
        let event = self.button.observe(
            pressed,
            now,
            controller_time_s,
            self.cfg.safety.robot_state_timeout,
            &ButtonTiming::STANDARD,
        );
        match event {
            ButtonEvent::None => {}
            ButtonEvent::Press { held_ms } => self.on_reset(now, ResetSource::Button { held_ms }),
            other => self
                .outputs
                .push_back(Output::Alarm(Alarm::ResetButton(other))),
        }
    }

    /// An operator reset (the reset button or `POST /api/reset`): releases every latch that
    /// waits for one, and gives the operator start, all or nothing. Hazard: an unexpected
    /// restart. Accepted only when every such latch's cause is known to be gone (the hand is
    /// down and its camera fresh, the separation clear, the fault gone, the data plausible)
    /// and, for the start, every input is fresh; otherwise refused with the first reason and
    /// nothing changes. Motion then still needs every other rule.
    pub(super) fn on_reset(&mut self, now: Time, source: ResetSource) {
        // Persons the tracker lost go only with the cell in view: every required camera fresh
        // (and some camera at all). The separation latch then still needs its clear delay.
        let mut cleared = Vec::new();
        if track::cell_in_view(&self.cameras, now) && !self.ghosts.list().is_empty() {
            self.ghosts.reset();
            cleared.push(Cleared::LostPersons);
        }
        let started = self.phase != Phase::Startup;
        let mut kinds = Vec::new();
        let mut refusal = None;
        for latch in self.latches.iter() {
            if self.latches.release(latch.kind, &self.cfg.safety) != Release::OperatorReset {
                continue;
            }
            if let ResetEvidence::Refused(reason) = self.reset_evidence(latch, started, now) {
                refusal = Some(reason);
                break;
            }
            kinds.push(latch.kind);
            cleared.push(Cleared::Latch {
                kind: latch.kind,
                cause: latch.cause.clone(),
            });
        }
        if let Some(reason) = refusal {
            self.reject_reset(reason, source);
            return;
        }
        let start = self.awaiting_operator_start();
        if start {
            // A fault that releases by itself (`auto`) must be gone too: an operator start
            // given during it would start the robot later, when nobody is pressing anything.
            let fault_held = |kind| self.latches.get(kind).is_some() && !kinds.contains(&kind);
            if fault_held(LatchKind::Fault) || fault_held(LatchKind::Implausible) {
                self.reject_reset(ResetRefusal::FaultActive, source);
                return;
            }
            if !faults::all_inputs_ready(&self.cfg, &self.cameras, &self.robot, now) {
                self.reject_reset(ResetRefusal::InputsNotReady, source);
                return;
            }
            cleared.push(Cleared::OperatorStart);
        }
        if cleared.is_empty() {
            self.reject_reset(ResetRefusal::NothingLatched, source);
            return;
        }
        for kind in kinds {
            self.latches.release_by_reset(kind);
        }
        if start {
            self.start_given = true;
        }
        self.outputs
            .push_back(Output::Alarm(Alarm::ResetAccepted { cleared, source }));
    }

    fn reject_reset(&mut self, reason: ResetRefusal, source: ResetSource) {
        self.outputs
            .push_back(Output::Alarm(Alarm::ResetRejected { reason, source }));
    }

    /// What a reset of `latch` would see now.
    fn reset_evidence(&self, latch: &Latch, started: bool, now: Time) -> ResetEvidence {
        let refused = |active: bool, why: ResetRefusal| {
            if active {
                ResetEvidence::Refused(why)
            } else {
                ResetEvidence::Clear
            }
        };
        match latch.kind {
            LatchKind::Pose if self.cfg.safety.pose_stop.is_some() => {
                self.raised.reset_evidence(&latch.cause, &self.cameras, now)
            }
            // The rule was switched off since (restored under a config without it).
            LatchKind::Pose => ResetEvidence::Clear,
            LatchKind::Separation => refused(
                eval::separation_evidence(
                    self.eval.as_ref(),
                    &self.cfg.safety.law,
                    &self.cameras,
                    now,
                ) != Evidence::Clear,
                ResetRefusal::SeparationNotClear,
            ),
            LatchKind::Fault => refused(
                faults::condition(
                    &self.cfg,
                    &self.cameras,
                    &self.robot,
                    started,
                    self.stop_supervisor.tripped(),
                    self.button.is_stuck(),
                    now,
                )
                .is_some(),
                ResetRefusal::FaultActive,
            ),
            LatchKind::Implausible => refused(
                faults::implausible(&self.cameras, &self.robot).is_some(),
                ResetRefusal::DataImplausible,
            ),
        }
    }
}
