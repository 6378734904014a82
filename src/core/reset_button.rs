//! The physical reset button (`[robot.reset_input]`): a press of the right length, acted on at release, is an operator reset; a held button is a fault.
//!
//! Hazard: a reset nobody gave. A button is read from the robot's digital inputs in every
//! robot state sample, so its edges are timed on the core's time line, like every other input.
//! The rules (ISO 13849-1 §5.2.2: a reset is a separate, deliberate manual action):
//! - A press counts only when it is released after at least `min_press` and at most
//!   `max_press` (0.1-5 s by default). It is acted on at the release (a "falling edge" reset,
//!   as safety relays do), so a button that sticks never resets anything.
//! - A button held longer than `max_press` is stuck: [`ButtonEvent::Stuck`], a fault until it is
//!   released.
//! - A button already pressed at start, or pressed while the robot link was down, has no known
//!   press time: it must be released (and pressed again) before it counts.

use std::time::Duration;

use super::time::Time;

/// How a press is judged.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ButtonTiming {
    /// Shorter presses are ignored (contact bounce, a brush against the button).
    pub min_press: Duration,
    /// Longer presses are a stuck button: a fault, never a reset.
    pub max_press: Duration,
}

/// What one sample of the button said.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ButtonEvent {
    /// Nothing to act on.
    None,
    /// A valid press was released now: an operator reset.
    Press {
        /// How long it was held.
        held: Duration,
    },
    /// A press shorter than `min_press` was released (ignored, counted).
    TooShort {
        /// How long it was held.
        held: Duration,
    },
    /// The button has now been held longer than `max_press`.
    Stuck,
    /// A stuck button was released (the fault's cause is gone).
    Released,
}

/// The button's state between samples.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct ResetButton {
    /// When the button was first seen pressed in the current press; `None` when released.
    pressed_since: Option<Time>,
    /// The current press started after a seen release, so its length is known and it may count.
    counts: bool,
    /// A release has been seen since start (or since the link came back).
    armed: bool,
    /// Held longer than `max_press` and not released since.
    stuck: bool,
}

impl ResetButton {
    /// Whether the button is stuck now.
    pub fn is_stuck(&self) -> bool {
        self.stuck
    }

    /// When the current press becomes stuck (for the core's timer), if a press is running.
    pub fn stuck_deadline(&self, timing: &ButtonTiming) -> Option<Time> {
        match (self.pressed_since, self.stuck) {
            (Some(since), false) => Some(since.saturating_add(timing.max_press)),
            _ => None,
        }
    }

    /// The robot link went down: a running press has no known end, so it does not count (a
    /// button seen pressed again after the link is back must be released first).
    pub fn link_lost(&mut self) {
        self.counts = false;
        self.armed = false;
    }

    /// One sample of the input (`pressed` as the robot reported it) at `now`; also called
    /// without a new sample (`pressed = None`) from a timeout, to notice a stuck button.
    pub fn observe(
        &mut self,
        pressed: Option<bool>,
        now: Time,
        timing: &ButtonTiming,
    ) -> ButtonEvent {
        match pressed {
            None => self.check_stuck(now, timing),
            Some(true) => {
                if self.pressed_since.is_none() {
                    self.pressed_since = Some(now);
                    self.counts = self.armed;
                }
                // A button stuck since start is a fault too, although its press never counts.
                self.check_stuck(now, timing)
            }
            Some(false) => {
                let since = self.pressed_since.take();
                let counts = std::mem::take(&mut self.counts);
                self.armed = true;
                if std::mem::take(&mut self.stuck) {
                    return ButtonEvent::Released;
                }
                match since {
                    Some(since) if counts => {
                        let held = now.saturating_duration_since(since);
                        if held > timing.max_press {
                            // Released in the very sample that makes it stuck: not a reset.
                            ButtonEvent::Released
                        } else if held < timing.min_press {
                            ButtonEvent::TooShort { held }
                        } else {
                            ButtonEvent::Press { held }
                        }
                    }
                    _ => ButtonEvent::None,
                }
            }
        }
    }

    fn check_stuck(&mut self, now: Time, timing: &ButtonTiming) -> ButtonEvent {
        match self.pressed_since {
            Some(since) if !self.stuck && now > since.saturating_add(timing.max_press) => {
                self.stuck = true;
                ButtonEvent::Stuck
            }
            _ => ButtonEvent::None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TIMING: ButtonTiming = ButtonTiming {
        min_press: Duration::from_millis(100),
        max_press: Duration::from_secs(5),
    };

    fn ms(t: u64) -> Time {
        Time::from_millis(t)
    }

    /// Feeds `(t_ms, pressed)` samples and returns the non-`None` events.
    fn run(samples: &[(u64, bool)]) -> Vec<(u64, ButtonEvent)> {
        let mut b = ResetButton::default();
        samples
            .iter()
            .map(|(t, p)| (*t, b.observe(Some(*p), ms(*t), &TIMING)))
            .filter(|(_, e)| *e != ButtonEvent::None)
            .collect()
    }

    #[test]
    fn a_press_counts_at_release_within_the_window() {
        let events = run(&[(0, false), (1000, true), (1300, true), (1500, false)]);
        assert_eq!(
            events,
            vec![(
                1500,
                ButtonEvent::Press {
                    held: Duration::from_millis(500)
                }
            )]
        );
    }

    #[test]
    fn a_short_press_is_ignored() {
        let events = run(&[(0, false), (1000, true), (1050, false)]);
        assert_eq!(
            events,
            vec![(
                1050,
                ButtonEvent::TooShort {
                    held: Duration::from_millis(50)
                }
            )]
        );
    }

    #[test]
    fn a_held_button_is_stuck_and_its_release_resets_nothing() {
        let events = run(&[
            (0, false),
            (1000, true),
            (5000, true),
            (6001, true),
            (9000, true),
            (9500, false),
        ]);
        assert_eq!(
            events,
            vec![(6001, ButtonEvent::Stuck), (9500, ButtonEvent::Released)]
        );
    }

    #[test]
    fn a_timeout_notices_a_stuck_button_without_a_new_sample() {
        let mut b = ResetButton::default();
        b.observe(Some(false), ms(0), &TIMING);
        b.observe(Some(true), ms(100), &TIMING);
        assert_eq!(b.stuck_deadline(&TIMING), Some(ms(5100)));
        assert_eq!(b.observe(None, ms(5100), &TIMING), ButtonEvent::None);
        assert_eq!(b.observe(None, ms(5101), &TIMING), ButtonEvent::Stuck);
        assert!(b.is_stuck());
    }

    #[test]
    fn a_button_pressed_at_start_must_be_released_first() {
        let events = run(&[
            (0, true),
            (500, true),
            (800, false),
            (2000, true),
            (2300, false),
        ]);
        assert_eq!(
            events,
            vec![(
                2300,
                ButtonEvent::Press {
                    held: Duration::from_millis(300)
                }
            )]
        );
    }

    #[test]
    fn a_button_stuck_since_start_is_a_fault() {
        let events = run(&[(0, true), (5001, true), (7000, false)]);
        assert_eq!(
            events,
            vec![(5001, ButtonEvent::Stuck), (7000, ButtonEvent::Released)]
        );
    }

    #[test]
    fn a_press_across_a_lost_link_does_not_count() {
        let mut b = ResetButton::default();
        b.observe(Some(false), ms(0), &TIMING);
        b.observe(Some(true), ms(100), &TIMING);
        b.link_lost();
        b.observe(Some(true), ms(400), &TIMING);
        assert_eq!(b.observe(Some(false), ms(600), &TIMING), ButtonEvent::None);
        b.observe(Some(true), ms(1000), &TIMING);
        assert_eq!(
            b.observe(Some(false), ms(1200), &TIMING),
            ButtonEvent::Press {
                held: Duration::from_millis(200)
            }
        );
    }
}
