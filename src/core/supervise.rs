//! Stop supervision (issue 10; ISO 10218-1 5.10.2: a monitored stop is one whose standstill is
//! monitored). In every stopped state the robot's reported joint speeds must stay inside an
//! envelope derived from the commanded deceleration: during the reaction time the robot is
//! still doing what it did before the stop reached it (an arm that was accelerating goes on
//! accelerating, and the core's last report may be a few periods old), so the envelope's start
//! speed is the highest speed reported until the reaction time ends; from then on the speed
//! must fall at the commanded deceleration, plus a speed tolerance. Motion outside it (a stop
//! that does not bite, motion starting again, a program someone else started) trips the
//! supervisor, and the core faults with `stop_not_effective` until the arm stands still.
//!
//! A report is judged at the moment it describes the arm (its controller timestamp on the
//! core's clock, [`ControllerClock`]), not at the moment it is read: a report that queued on a
//! saturated link shows the arm as it was, still moving, and judged "now" it would look like a
//! stop that does not bite. That leniency is bounded: no report counts as older than the robot
//! state timeout, the data age the core tolerates anyway.
//! Pure: time and reports come in as arguments.

use std::time::Duration;

use super::input::RobotStatus;
use super::time::Time;
use super::track::ControllerClock;

/// What the robot may take to react to a stop before it decelerates (s): the controller's
/// reaction plus the dashboard pause ramp (0.3 s on UR and on the simulator).
pub const STOP_REACTION_S: f64 = 0.3;
/// Joint speed tolerance above the envelope (rad/s): measurement noise and rounding; also the
/// speed below which the arm counts as standing still.
pub const STOP_SPEED_TOLERANCE_RAD_S: f64 = 0.05;

/// The stop in force: when it was commanded, the fastest joint speed then, and the commanded
/// deceleration.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Envelope {
    at: Time,
    v0: f64,
    deceleration: f64,
}

/// The supervisor's state: armed while the core holds a stop.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StopSupervisor {
    envelope: Option<Envelope>,
    tripped: bool,
}

impl StopSupervisor {
    /// A stop was commanded at `now`, with the arm's fastest joint at `v0` rad/s.
    pub fn arm(&mut self, now: Time, v0: f64, deceleration: f64) {
        self.envelope = Some(Envelope {
            at: now,
            v0: if v0.is_finite() { v0.abs() } else { 0.0 },
            deceleration: deceleration.max(1e-3),
        });
    }

    /// The core lets the robot move again: nothing to supervise.
    pub fn disarm(&mut self) {
        self.envelope = None;
        self.tripped = false;
    }

    /// The highest joint speed the stop allows at `now` (rad/s), tolerance included. Without a
    /// commanded stop (the startup stop) the arm must stand still.
    pub fn allowed_speed(&self, now: Time) -> f64 {
        let base = match self.envelope {
            None => 0.0,
            Some(e) => {
                let t = now.saturating_duration_since(e.at).as_secs_f64();
                if t <= STOP_REACTION_S {
                    e.v0
                } else {
                    (e.v0 - e.deceleration * (t - STOP_REACTION_S)).max(0.0)
                }
            }
        };
        base + STOP_SPEED_TOLERANCE_RAD_S
    }

    /// One cycle while stopped, with the latest fresh robot report (if any), the controller's
    /// clock and the robot state timeout (the oldest a report may be judged as). Returns
    /// whether the stop is not effective. A trip holds until the arm is seen standing still.
    pub fn observe(
        &mut self,
        now: Time,
        status: Option<&RobotStatus>,
        clock: &ControllerClock,
        max_age: Duration,
    ) -> bool {
        let Some(s) = status else {
            return self.tripped;
        };
        let at = described_at(now, s, clock, max_age);
        let v = s.qd.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        let v = if v.is_finite() { v } else { f64::INFINITY };
        if let Some(e) = &mut self.envelope
            && v.is_finite()
            && at.saturating_duration_since(e.at).as_secs_f64() <= STOP_REACTION_S
        {
            // The stop has not reached the arm yet: whatever it does now is where the
            // deceleration starts from. (Before this, an arm accelerating out of a ramp tripped
            // the supervisor a few milliseconds after the stop, on a loaded host.)
            e.v0 = e.v0.max(v);
        }
        if v > self.allowed_speed(at) {
            self.tripped = true;
        } else if v <= STOP_SPEED_TOLERANCE_RAD_S {
            self.tripped = false;
            // At standstill the stop has done its work: any new motion is outside at once.
            if let Some(e) = &mut self.envelope {
                e.v0 = 0.0;
            }
        }
        self.tripped
    }

    /// Whether the stop is currently not effective.
    pub fn tripped(&self) -> bool {
        self.tripped
    }
}

/// The core time a report describes: its controller timestamp on the core's clock, never later
/// than `now` and never earlier than `now - max_age`; `now` while the clock is not known.
fn described_at(now: Time, s: &RobotStatus, clock: &ControllerClock, max_age: Duration) -> Time {
    let earliest = now.as_secs_f64() - max_age.as_secs_f64();
    match clock.describes(s.controller_time_s) {
        Some(t) if t < now.as_secs_f64() => {
            let t = t.max(earliest).max(0.0);
            Time::ZERO.saturating_add(Duration::from_secs_f64(t))
        }
        _ => now,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::time::Duration;

    fn status(v: f64) -> RobotStatus {
        let mut s = RobotStatus::at_rest([0.0; 6], [0.0; 6], 0.0);
        s.qd[2] = v;
        s
    }

    fn at(s: f64) -> Time {
        Time::ZERO.saturating_add(Duration::from_secs_f64(s))
    }

    /// The robot state timeout the tests judge with.
    const MAX_AGE: Duration = Duration::from_millis(400);

    /// Reports judged when they are read (no controller clock known yet).
    trait ObserveNow {
        fn observe_now(&mut self, now: Time, s: Option<&RobotStatus>) -> bool;
    }

    impl ObserveNow for StopSupervisor {
        fn observe_now(&mut self, now: Time, s: Option<&RobotStatus>) -> bool {
            self.observe(now, s, &ControllerClock::default(), MAX_AGE)
        }
    }

    /// A report of speed `v` taken at controller time `ct` (the controller clock is the core's
    /// plus 1000 s).
    fn report(v: f64, ct: f64) -> RobotStatus {
        let mut s = status(v);
        s.controller_time_s = ct + 1000.0;
        s
    }

    /// The arm decelerating as commanded from 1 rad/s (stop at 10 s, 2 rad/s²), as a function
    /// of the time it describes.
    fn braking(t: f64) -> f64 {
        if t < 10.3 {
            1.0
        } else {
            (1.0 - 2.0 * (t - 10.3)).max(0.0)
        }
    }

    #[test]
    fn a_report_that_queued_is_judged_at_the_moment_it_describes() {
        // Reports flowed without delay until the stop, so the clock knows the offset.
        let mut clock = ControllerClock::default();
        for i in 0..100 {
            let t = 9.0 + f64::from(i) * 0.01;
            clock.observe(t + 1000.0, at(t));
        }
        let mut sup = StopSupervisor::default();
        sup.arm(at(10.0), 1.0, 2.0);
        // From the stop on the link is saturated: every report arrives 300 ms after it was
        // taken (a queue; what a bandwidth limit on the robot's link does). The arm brakes as
        // commanded, so no report is outside the envelope at the moment it describes.
        for i in 0..=150 {
            let taken = 10.0 + f64::from(i) * 0.01;
            let read = taken + 0.3;
            clock.observe(taken + 1000.0, at(read));
            let r = report(braking(taken), taken);
            assert!(
                !sup.observe(at(read), Some(&r), &clock, MAX_AGE),
                "a late picture of a braking arm tripped (taken {taken}, read {read})"
            );
        }
        // Judged when read instead, the same late reports look like a stop that does not bite.
        let mut naive = StopSupervisor::default();
        naive.arm(at(10.0), 1.0, 2.0);
        let tripped = (0..=150).any(|i| {
            let taken = 10.0 + f64::from(i) * 0.01;
            naive.observe_now(at(taken + 0.3), Some(&report(braking(taken), taken)))
        });
        assert!(
            tripped,
            "the case must be one that reading-time judgement gets wrong"
        );
    }

    #[test]
    fn no_report_is_judged_older_than_the_robot_state_timeout() {
        let mut clock = ControllerClock::default();
        clock.observe(1009.0, at(9.0));
        let mut sup = StopSupervisor::default();
        sup.arm(at(10.0), 1.0, 2.0);
        // A report claiming to describe the moment of the stop, read 2 s later, moving at the
        // stop's speed (a frozen timestamp, or a queue far beyond any timeout): judged as at
        // most MAX_AGE old, i.e. at 11.6 s, where the envelope allows 0.05 rad/s.
        let r = report(1.0, 10.0);
        assert!(sup.observe(at(12.0), Some(&r), &clock, MAX_AGE));
    }

    #[test]
    fn a_stop_decelerating_as_commanded_passes_and_new_motion_trips() {
        let mut sup = StopSupervisor::default();
        sup.arm(at(10.0), 1.0, 2.0);
        // Decelerating at the commanded 2 rad/s² after the reaction time.
        for i in 0..=100 {
            let t = 10.0 + f64::from(i) * 0.01;
            let v = if t < 10.3 {
                1.0
            } else {
                (1.0 - 2.0 * (t - 10.3)).max(0.0)
            };
            assert!(!sup.observe_now(at(t), Some(&status(v))), "t={t}");
        }
        assert!(
            sup.observe_now(at(12.0), Some(&status(0.2))),
            "moving again"
        );
        assert!(sup.tripped());
        assert!(
            !sup.observe_now(at(12.5), Some(&status(0.0))),
            "standstill clears"
        );
    }

    #[test]
    fn an_arm_still_accelerating_when_the_stop_reaches_it_decelerates_from_its_peak() {
        let mut sup = StopSupervisor::default();
        // The core's last report said 0.2 rad/s; the arm was accelerating at 2 rad/s².
        sup.arm(at(10.0), 0.2, 3.0);
        for i in 0..=30 {
            let t = 10.0 + f64::from(i) * 0.01;
            assert!(
                !sup.observe_now(at(t), Some(&status(0.2 + 2.0 * (t - 10.0)))),
                "t={t}"
            );
        }
        // Peak 0.8 rad/s at the end of the reaction time; then 3 rad/s² down from it.
        assert!(!sup.observe_now(at(10.4), Some(&status(0.5))));
        assert!(
            sup.observe_now(at(10.45), Some(&status(0.8))),
            "still at its peak after the reaction time"
        );
        assert!(sup.tripped());
        assert!(
            !sup.observe_now(at(11.0), Some(&status(0.0))),
            "standstill clears"
        );
    }

    #[test]
    fn a_foreign_motion_at_the_stop_trips_right_after_the_reaction_time() {
        let mut sup = StopSupervisor::default();
        sup.arm(at(10.0), 1.0, 3.0);
        assert!(!sup.observe_now(at(10.2), Some(&status(1.0))));
        assert!(
            sup.observe_now(at(10.33), Some(&status(1.0))),
            "never slowed"
        );
    }

    #[test]
    fn the_startup_stop_allows_no_motion() {
        let mut sup = StopSupervisor::default();
        assert!(!sup.observe_now(at(0.0), Some(&status(0.01))));
        assert!(sup.observe_now(at(0.1), Some(&status(0.2))));
    }

    proptest! {
        /// In a stopped state, a robot moving beyond the envelope (by more than the tolerance)
        /// always trips the supervisor, whatever the stop's speed, deceleration and timing.
        #[test]
        fn motion_beyond_the_envelope_always_trips(
            v0 in 0.0f64..3.0,
            a in 0.5f64..10.0,
            t in (STOP_REACTION_S + 0.001)..5.0,
            excess in 0.001f64..2.0,
        ) {
            // (During the reaction time the arm's own speed raises the envelope's start: it
            // is still doing what it did before the stop reached it.)
            let mut sup = StopSupervisor::default();
            sup.arm(at(1.0), v0, a);
            let now = at(1.0 + t);
            let v = sup.allowed_speed(now) + excess;
            prop_assert!(sup.observe_now(now, Some(&status(v))));
        }

        /// And a robot inside the envelope never does.
        #[test]
        fn motion_inside_the_envelope_never_trips(
            v0 in 0.0f64..3.0,
            a in 0.5f64..10.0,
            t in 0.0f64..5.0,
            frac in 0.0f64..1.0,
        ) {
            let mut sup = StopSupervisor::default();
            sup.arm(at(1.0), v0, a);
            let now = at(1.0 + t);
            let v = sup.allowed_speed(now) * frac;
            prop_assert!(!sup.observe_now(now, Some(&status(v))));
        }
    }
}
