//! Latches: the memory of a protective rule. A rule that stops the robot (a fault, a person
//! inside the stop distance, a raised hand) does not let go the moment its cause disappears:
//! its latch holds the stop until the evidence says the cause is gone, and then releases it
//! the way its [`Release`] says (after the cause stayed clear for a delay, or only on an
//! operator reset).
//!
//! One type for every latch: a [`Latch`] is a [`LatchKind`], the cause that armed it, when, and
//! its [`LatchPhase`]. Each cycle the owning rule reports an [`Evidence`] and [`Latch::observe`]
//! advances the phase; the rules differ only in the evidence they compute and the release they
//! pass, not in hand-written release code.
//!
//! Invariants:
//! - A latch is released only by `observe` (`Clear` evidence held for the release delay) or by
//!   an accepted operator reset (`Latches::release_by_reset`, after the controller found
//!   every latch that waits for a reset with `Clear` [`ResetEvidence`] at that moment: all or
//!   nothing). Nothing else drops a latch.
//! - `Unknown` evidence (a hysteresis band, or the camera that saw the cause is not fresh)
//!   never advances a release: clearing restarts from the next `Clear`.
//! - A cleared cause that comes back (`Active`) puts the latch back in `Held`.

use std::collections::BTreeSet;
use std::fmt;
use std::time::Duration;

use serde::{Deserialize, Serialize};

use super::config::{ResetPolicy, SafetyConfig};
use super::state::{Cause, SafetyState};
use super::time::Time;

/// Which protective rule a latch belongs to. New latched rules (a start interlock, a stop that
/// was not effective) add a variant here and a slot in `Latches`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LatchKind {
    /// Stale, missing or implausible inputs.
    Fault,
    /// A person at or inside the stop (zones) or protective (ISO) distance.
    Separation,
    /// A raised hand held for the pose stop's hold time.
    Pose,
    /// Implausible camera or robot data (always released by an operator reset).
    Implausible,
}

impl LatchKind {
    /// Every kind, in the order `/api/status` lists latches.
    pub const ALL: [LatchKind; 4] = [
        LatchKind::Implausible,
        LatchKind::Fault,
        LatchKind::Pose,
        LatchKind::Separation,
    ];

    /// snake_case name.
    pub fn as_str(self) -> &'static str {
        match self {
            LatchKind::Fault => "fault",
            LatchKind::Separation => "separation",
            LatchKind::Pose => "pose",
            LatchKind::Implausible => "implausible",
        }
    }

    /// Whether the latch shows the currently active cause rather than the one that armed it.
    /// Faults do: an operator must see what is wrong now, not what went wrong first.
    fn follows_cause(self) -> bool {
        matches!(self, LatchKind::Fault)
    }
}

/// Where a latch is in its release.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LatchPhase {
    /// The cause is active, or nothing is known about it.
    Held,
    /// The cause has been clear continuously since `since`; the latch releases after the
    /// release delay.
    Clearing {
        /// When the cause was first seen clear (continuously since).
        since: Time,
    },
    /// The cause is clear, and only an operator reset releases the latch.
    AwaitingReset,
}

/// What the owning rule saw this cycle.
#[derive(Debug, Clone, PartialEq)]
pub enum Evidence {
    /// The cause is present (arms the latch, or keeps it held).
    Active(Cause),
    /// Evidence that the cause is gone.
    Clear,
    /// Neither: inside a hysteresis band, or the source that saw the cause is not fresh.
    /// Clearing stops; nothing releases.
    Unknown,
}

/// How a latch is released once its cause is clear.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Release {
    /// After the cause stayed clear for this long.
    AfterClear(Duration),
    /// Only by an operator reset.
    OperatorReset,
}

/// One protective rule's memory.
#[derive(Debug, Clone, PartialEq)]
pub struct Latch {
    /// The rule.
    pub kind: LatchKind,
    /// What armed it (for a fault: what is wrong now).
    pub cause: Cause,
    /// When it was armed.
    pub since: Time,
    /// Where it is in its release.
    pub phase: LatchPhase,
}

/// Why an operator reset was refused. `Display` gives the operator-facing sentence.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ResetRefusal {
    /// No latch that a reset releases is set.
    NothingLatched,
    /// The raised hand that latched the stop is still seen.
    HandStillRaised,
    /// The camera that saw the pose is not fresh, so "the hand is down" cannot be known.
    CameraNotFresh,
    /// Someone is still inside the stop (or protective) distance, or the separation is not
    /// known to be clear (inside the hysteresis band, no fresh data).
    SeparationNotClear,
    /// The fault's cause is still present (an input is stale or missing).
    FaultActive,
    /// Implausible data is still being received.
    DataImplausible,
    /// The operator start: not every required input is fresh yet.
    InputsNotReady,
}

impl ResetRefusal {
    /// The sentence shown to operators and in transcripts.
    pub fn as_str(self) -> &'static str {
        match self {
            ResetRefusal::NothingLatched => "nothing is latched",
            ResetRefusal::HandStillRaised => "a hand is still raised",
            ResetRefusal::CameraNotFresh => "the camera that saw the pose is not fresh",
            ResetRefusal::SeparationNotClear => {
                "the separation is not clear (someone is inside the stop distance or its hysteresis)"
            }
            ResetRefusal::FaultActive => "the fault is still present",
            ResetRefusal::DataImplausible => "implausible data is still being received",
            ResetRefusal::InputsNotReady => "not every required input is fresh yet",
        }
    }
}

impl fmt::Display for ResetRefusal {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl LatchPhase {
    /// snake_case name (`held`, `clearing`, `awaiting_reset`).
    pub fn as_str(self) -> &'static str {
        match self {
            LatchPhase::Held => "held",
            LatchPhase::Clearing { .. } => "clearing",
            LatchPhase::AwaitingReset => "awaiting_reset",
        }
    }
}

/// A latch as the state file keeps it: what rule, and why. Restored latches are released only
/// by an operator reset, whatever the policy in force.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PersistedLatch {
    /// The rule.
    pub kind: LatchKind,
    /// What armed it.
    pub cause: Cause,
}

impl Latch {
    /// Advances the latch in `slot` with this cycle's evidence: `Active` arms or re-holds it,
    /// `Clear` moves it towards its release, `Unknown` stops the clearing. Returns the latch
    /// that was released this cycle, if any.
    pub fn observe(
        slot: &mut Option<Latch>,
        kind: LatchKind,
        evidence: Evidence,
        now: Time,
        release: Release,
    ) -> Option<Latch> {
        let Some(latch) = slot.as_mut() else {
            if let Evidence::Active(cause) = evidence {
                *slot = Some(Latch {
                    kind,
                    cause,
                    since: now,
                    phase: LatchPhase::Held,
                });
            }
            return None;
        };
        match evidence {
            Evidence::Active(cause) => {
                latch.phase = LatchPhase::Held;
                if kind.follows_cause() {
                    latch.cause = cause;
                }
            }
            Evidence::Unknown => latch.phase = LatchPhase::Held,
            Evidence::Clear => match release {
                Release::AfterClear(delay) => {
                    let since = match latch.phase {
                        LatchPhase::Clearing { since } => since,
                        LatchPhase::Held | LatchPhase::AwaitingReset => now,
                    };
                    latch.phase = LatchPhase::Clearing { since };
                    if now >= since.saturating_add(delay) {
                        return slot.take();
                    }
                }
                Release::OperatorReset => latch.phase = LatchPhase::AwaitingReset,
            },
        }
        None
    }

    /// The state this latch holds the core in: `fault` for implausible data and faults,
    /// `pose_stop`, `monitored_stop`; since the latch was armed, with its cause.
    #[must_use]
    pub fn state(&self) -> SafetyState {
        let (cause, since) = (self.cause.clone(), self.since);
        match self.kind {
            LatchKind::Implausible | LatchKind::Fault => SafetyState::Fault { cause, since },
            LatchKind::Pose => SafetyState::PoseStop { cause, since },
            LatchKind::Separation => SafetyState::MonitoredStop { cause, since },
        }
    }

    /// When the latch releases if its cause stays clear (`None` unless it is clearing).
    #[must_use]
    pub fn release_deadline(&self, release: Release) -> Option<Time> {
        match (self.phase, release) {
            (LatchPhase::Clearing { since }, Release::AfterClear(delay)) => {
                Some(since.saturating_add(delay))
            }
            _ => None,
        }
    }
}

/// What the owning rule knows when an operator asks for a reset.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ResetEvidence {
    /// The cause is known to be gone: the reset is accepted.
    Clear,
    /// The reset is refused for this reason.
    Refused(ResetRefusal),
}

/// Every latch of the core, one slot per rule, and the restart side's bookkeeping: which
/// were restored from the state file, and the list last announced to the shell. How each is
/// released comes from `[safety.restart]` in the config in force, passed in (a config change
/// may tighten it at any cycle). A new latched rule adds a [`LatchKind`] and a slot here.
#[derive(Debug, Default)]
pub(super) struct Latches {
    implausible: Option<Latch>,
    fault: Option<Latch>,
    separation: Option<Latch>,
    pose: Option<Latch>,
    /// Kinds whose latch was restored from the state file (or stands for a lost one): released
    /// only by an operator reset, whatever the policy in force.
    restored: BTreeSet<LatchKind>,
    /// The latches needing an operator reset as last announced (`Output::LatchesChanged`).
    announced: Vec<PersistedLatch>,
}

impl Latches {
    /// The latch of `kind`, if it is set.
    pub(super) fn get(&self, kind: LatchKind) -> Option<&Latch> {
        match kind {
            LatchKind::Implausible => self.implausible.as_ref(),
            LatchKind::Fault => self.fault.as_ref(),
            LatchKind::Separation => self.separation.as_ref(),
            LatchKind::Pose => self.pose.as_ref(),
        }
    }

    fn slot(&mut self, kind: LatchKind) -> &mut Option<Latch> {
        match kind {
            LatchKind::Implausible => &mut self.implausible,
            LatchKind::Fault => &mut self.fault,
            LatchKind::Separation => &mut self.separation,
            LatchKind::Pose => &mut self.pose,
        }
    }

    /// The latches set now, in slot order (implausible, fault, separation, pose).
    pub(super) fn iter(&self) -> impl Iterator<Item = &Latch> {
        [&self.implausible, &self.fault, &self.separation, &self.pose]
            .into_iter()
            .flatten()
    }

    /// How the latch of `kind` is released under `safety.restart`. A restored latch always
    /// needs an operator reset. A fault latch follows its current cause, so its class is that
    /// cause's (camera or robot fault).
    #[must_use]
    pub(super) fn release(&self, kind: LatchKind, safety: &SafetyConfig) -> Release {
        if self.restored.contains(&kind) {
            return Release::OperatorReset;
        }
        let policy = &safety.restart;
        let manual = match kind {
            LatchKind::Pose => policy.pose_stop,
            LatchKind::Separation => policy.monitored_stop,
            LatchKind::Implausible => policy.implausible_data,
            LatchKind::Fault => match &self.fault {
                Some(l) => policy.for_cause(&l.cause),
                None => ResetPolicy::Auto,
            },
        };
        match manual {
            ResetPolicy::Manual => Release::OperatorReset,
            ResetPolicy::Auto => Release::AfterClear(safety.resume_delay),
        }
    }

    /// Advances the latch of `kind` with this cycle's evidence ([`Latch::observe`] under the
    /// release in force before the evidence).
    pub(super) fn observe(
        &mut self,
        kind: LatchKind,
        evidence: Evidence,
        now: Time,
        safety: &SafetyConfig,
    ) {
        let release = self.release(kind, safety);
        Latch::observe(self.slot(kind), kind, evidence, now, release);
    }

    /// The fault latch's evidence for this cycle's fault condition. A fault latch follows its
    /// current cause, except that one held for a cause that needs an operator reset keeps
    /// that cause while a later one would be released automatically: a stop that did not
    /// bite, followed by the robot state going stale, must not become a fault that clears by
    /// itself once the data is back (no latched stop is released by a timeout).
    #[must_use]
    pub(super) fn fault_evidence(&self, fault: Option<Cause>, safety: &SafetyConfig) -> Evidence {
        let policy = &safety.restart;
        match (&self.fault, fault) {
            (Some(held), Some(new))
                if policy.for_cause(&held.cause) == ResetPolicy::Manual
                    && policy.for_cause(&new) == ResetPolicy::Auto =>
            {
                Evidence::Active(held.cause.clone())
            }
            (_, fault) => fault.map_or(Evidence::Clear, Evidence::Active),
        }
    }

    /// When each clearing latch releases if its cause stays clear.
    pub(super) fn release_deadlines<'a>(
        &'a self,
        safety: &'a SafetyConfig,
    ) -> impl Iterator<Item = (LatchKind, Time)> + 'a {
        self.iter().filter_map(|l| {
            l.release_deadline(self.release(l.kind, safety))
                .map(|t| (l.kind, t))
        })
    }

    /// The latches that need an operator reset now (what the state file must hold).
    #[must_use]
    pub(super) fn manual(&self, safety: &SafetyConfig) -> Vec<PersistedLatch> {
        self.iter()
            .filter(|l| self.release(l.kind, safety) == Release::OperatorReset)
            .map(|l| PersistedLatch {
                kind: l.kind,
                cause: l.cause.clone(),
            })
            .collect()
    }

    /// Restores the latches the state file kept, each held at `now` and released only by an
    /// operator reset. `lost` (the state file is missing, unreadable or corrupt) latches a
    /// fault of its own, or makes the restored fault latch stand for it.
    pub(super) fn restore(&mut self, latches: Vec<PersistedLatch>, lost: bool, now: Time) {
        for p in latches {
            self.arm_restored(p.kind, p.cause, now);
        }
        if lost && self.fault.is_none() {
            self.arm_restored(LatchKind::Fault, Cause::LatchStateLost, now);
        } else if lost {
            self.restored.insert(LatchKind::Fault);
        }
    }

    fn arm_restored(&mut self, kind: LatchKind, cause: Cause, now: Time) {
        *self.slot(kind) = Some(Latch {
            kind,
            cause,
            since: now,
            phase: LatchPhase::Held,
        });
        self.restored.insert(kind);
    }

    /// The latches needing an operator reset, when that list changed since it was last
    /// announced (the shell persists it: `Output::LatchesChanged`).
    #[must_use]
    pub(super) fn announce(&mut self, safety: &SafetyConfig) -> Option<Vec<PersistedLatch>> {
        let now = self.manual(safety);
        (now != self.announced).then(|| {
            self.announced = now.clone();
            now
        })
    }

    /// An accepted operator reset releases the latch of `kind` (restored or not).
    pub(super) fn release_by_reset(&mut self, kind: LatchKind) {
        *self.slot(kind) = None;
        self.restored.remove(&kind);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DELAY: Release = Release::AfterClear(Duration::from_millis(500));

    fn ms(t: u64) -> Time {
        Time::from_millis(t)
    }

    #[test]
    fn clear_evidence_releases_after_the_delay_and_unknown_restarts_it() {
        let mut slot = None;
        let kind = LatchKind::Separation;
        let cause = Cause::SeparationBelowStopDistance;
        Latch::observe(&mut slot, kind, Evidence::Active(cause), ms(0), DELAY);
        assert_eq!(slot.as_ref().map(|l| l.phase), Some(LatchPhase::Held));
        Latch::observe(&mut slot, kind, Evidence::Clear, ms(100), DELAY);
        assert_eq!(
            slot.as_ref().map(|l| l.phase),
            Some(LatchPhase::Clearing { since: ms(100) })
        );
        Latch::observe(&mut slot, kind, Evidence::Unknown, ms(400), DELAY);
        Latch::observe(&mut slot, kind, Evidence::Clear, ms(500), DELAY);
        assert!(Latch::observe(&mut slot, kind, Evidence::Clear, ms(999), DELAY).is_none());
        let released = Latch::observe(&mut slot, kind, Evidence::Clear, ms(1000), DELAY);
        assert_eq!(released.map(|l| l.since), Some(ms(0)));
        assert!(slot.is_none());
    }

    #[test]
    fn an_operator_latch_waits_for_a_reset_however_long_its_cause_stays_clear() {
        let mut slot = None;
        let kind = LatchKind::Pose;
        let cause = Cause::HandAboveHead {
            camera_id: "cam0".into(),
            body_id: 1,
        };
        let manual = Release::OperatorReset;
        Latch::observe(&mut slot, kind, Evidence::Active(cause), ms(0), manual);
        Latch::observe(&mut slot, kind, Evidence::Clear, ms(60_000), manual);
        assert_eq!(
            slot.as_ref().map(|l| l.phase),
            Some(LatchPhase::AwaitingReset)
        );
        let hour = ms(3_600_000);
        assert!(Latch::observe(&mut slot, kind, Evidence::Clear, hour, manual).is_none());
        assert_eq!(
            slot.as_ref().map(|l| l.phase),
            Some(LatchPhase::AwaitingReset)
        );
    }

    #[test]
    fn the_set_releases_by_policy_restored_latches_need_a_reset_and_announces_only_changes() {
        use crate::core::tests::{SAFETY_TOML, core_config};
        // SAFETY_TOML: monitored_stop and camera/robot faults auto, pose manual.
        let safety = core_config(SAFETY_TOML).safety;
        let auto = Release::AfterClear(safety.resume_delay);
        let mut set = Latches::default();
        let separation = Evidence::Active(Cause::SeparationBelowStopDistance);
        set.observe(LatchKind::Separation, separation, ms(0), &safety);
        assert_eq!(set.release(LatchKind::Separation, &safety), auto);
        assert_eq!(
            set.announce(&safety),
            None,
            "an auto latch is not persisted"
        );

        // A fault latch's release is its current cause's class.
        let stale = Evidence::Active(Cause::RobotStateStale);
        set.observe(LatchKind::Fault, stale, ms(0), &safety);
        assert_eq!(set.release(LatchKind::Fault, &safety), auto);
        let not_effective = Evidence::Active(Cause::StopNotEffective);
        set.observe(LatchKind::Fault, not_effective, ms(10), &safety);
        assert_eq!(
            set.release(LatchKind::Fault, &safety),
            Release::OperatorReset
        );
        // ... and keeps that cause while a later one would release by itself.
        assert_eq!(
            set.fault_evidence(Some(Cause::RobotStateStale), &safety),
            Evidence::Active(Cause::StopNotEffective)
        );
        let persisted = PersistedLatch {
            kind: LatchKind::Fault,
            cause: Cause::StopNotEffective,
        };
        assert_eq!(set.announce(&safety), Some(vec![persisted.clone()]));
        assert_eq!(set.announce(&safety), None, "unchanged: announced once");

        // Restored (even a kind whose policy is auto): only a reset releases it.
        let mut restored = Latches::default();
        let kept = PersistedLatch {
            kind: LatchKind::Separation,
            cause: Cause::SeparationBelowStopDistance,
        };
        restored.restore(vec![kept.clone()], true, ms(5));
        assert_eq!(
            restored.release(LatchKind::Separation, &safety),
            Release::OperatorReset
        );
        assert_eq!(
            restored.get(LatchKind::Fault).map(|l| l.cause.clone()),
            Some(Cause::LatchStateLost)
        );
        restored.observe(LatchKind::Separation, Evidence::Clear, ms(60_000), &safety);
        assert_eq!(
            restored.get(LatchKind::Separation).map(|l| l.phase),
            Some(LatchPhase::AwaitingReset)
        );
        restored.release_by_reset(LatchKind::Separation);
        assert!(restored.get(LatchKind::Separation).is_none());
        assert_eq!(
            restored.manual(&safety).len(),
            1,
            "the lost-state fault stays"
        );
    }
}
