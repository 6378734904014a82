//! The physical reset button (`[robot.reset_input]`): a press of the right length, acted on at release, is an operator reset; a held button is a fault.
//!
//! Hazard: a reset nobody gave. A button is read from the robot's digital inputs in every
//! robot state sample, so its edges are timed on the core's time line, like every other input.
//! The rules (ISO 13849-1 §5.2.2: a reset is a separate, deliberate manual action):
//! - A press counts only when it is released after at least `min_press` and at most
//!   `max_press` (0.1-5 s). It is acted on at the release (a "falling edge" reset, as safety
//!   relays do), so a button that sticks never resets anything.
//! - Debounced: a release is taken only once the button has read released for `debounce`
//!   (contact bounce on letting go is not a new press); a shorter dip while held is bounce and
//!   the press goes on. The press length ends at the first released sample.
//! - A button held longer than `max_press` is stuck: [`ButtonEvent::Stuck`], a fault until it is
//!   released.
//! - Stale data never makes a press: a press whose samples have a gap longer than the robot
//!   state timeout, or that spans a lost link, has no known length and does not count; a
//!   sample whose controller timestamp does not advance is not new (a repeated package). A
//!   button already pressed at start has no known press time either: it must be released (and
//!   pressed again) before it counts.
//!
//! There is no timer of its own: the robot state arrives every 2-8 ms, and without it the
//! robot state is stale, which stops the robot anyway and voids the press.

use std::time::Duration;

use serde::{Deserialize, Serialize};

use super::time::Time;

/// How a press is judged.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ButtonTiming {
    /// Shorter presses are ignored (a brush against the button).
    pub min_press: Duration,
    /// Longer presses are a stuck button: a fault, never a reset.
    pub max_press: Duration,
    /// A release is taken once the button has read released this long.
    pub debounce: Duration,
}

impl ButtonTiming {
    /// The rule of issue 11 / `docs/safety.md`: 0.1-5 s, 20 ms debounce (mechanical buttons
    /// bounce for 1-10 ms; two or more samples at 125 Hz).
    pub const STANDARD: ButtonTiming = ButtonTiming {
        min_press: Duration::from_millis(100),
        max_press: Duration::from_secs(5),
        debounce: Duration::from_millis(20),
    };
}

/// What one sample of the button said.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ButtonEvent {
    /// Nothing to act on.
    None,
    /// A valid press was released: an operator reset.
    Press {
        /// How long it was held, ms.
        held_ms: u64,
    },
    /// A press shorter than `min_press` was released (ignored, counted).
    TooShort {
        /// How long it was held, ms.
        held_ms: u64,
    },
    /// The button has now been held longer than `max_press`.
    Stuck,
    /// A stuck button was released (the fault's cause is gone); not a reset.
    Released,
}

/// The button's state between samples.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ResetButton {
    /// When the button was first seen pressed in the current press; `None` when released.
    pressed_since: Option<Time>,
    /// The first released sample of a release not yet confirmed by the debounce time.
    releasing: Option<Time>,
    /// The current press started after a seen release, and its samples were continuous, so
    /// its length is known and it may count.
    counts: bool,
    /// A release has been seen since start (or since the data was last interrupted).
    armed: bool,
    /// Held longer than `max_press` and not released since.
    stuck: bool,
    /// The last sample taken: receive time and controller timestamp.
    last: Option<(Time, f64)>,
}

impl ResetButton {
    /// Whether the button is stuck now.
    pub fn is_stuck(&self) -> bool {
        self.stuck
    }

    /// The data was interrupted (the link went down, or a gap in the samples): a running
    /// press has no known end, so it does not count, and a button seen pressed afterwards must
    /// be released first.
    pub fn interrupted(&mut self) {
        self.counts = false;
        self.armed = false;
        self.releasing = None;
        self.last = None;
    }

    /// One sample of the input (`pressed` as the robot reported it) received at `now`, with
    /// the controller's timestamp of the sample; `max_gap` is the robot state timeout.
    pub fn observe(
        &mut self,
        pressed: bool,
        now: Time,
        controller_time_s: f64,
        max_gap: Duration,
        timing: &ButtonTiming,
    ) -> ButtonEvent {
        match self.last {
            // A repeated package says nothing new about the button.
            Some((_, ct)) if controller_time_s <= ct => return ButtonEvent::None,
            Some((t, _)) if now.saturating_duration_since(t) > max_gap => self.interrupted(),
            _ => {}
        }
        self.last = Some((now, controller_time_s));
        if pressed {
            // A dip shorter than the debounce time was bounce: the press goes on.
            self.releasing = None;
            if self.pressed_since.is_none() {
                self.pressed_since = Some(now);
                self.counts = self.armed;
            }
            // A button stuck since start is a fault too, although its press never counts.
            return self.check_stuck(now, timing);
        }
        let Some(since) = self.pressed_since else {
            self.armed = true;
            return ButtonEvent::None;
        };
        let released_at = *self.releasing.get_or_insert(now);
        if now.saturating_duration_since(released_at) < timing.debounce {
            return ButtonEvent::None;
        }
        self.pressed_since = None;
        self.releasing = None;
        let counts = std::mem::take(&mut self.counts);
        self.armed = true;
        if std::mem::take(&mut self.stuck) {
            return ButtonEvent::Released;
        }
        if !counts {
            return ButtonEvent::None;
        }
        let held = released_at.saturating_duration_since(since);
        let held_ms = u64::try_from(held.as_millis()).unwrap_or(u64::MAX);
        if held > timing.max_press {
            // Samples too sparse to see it stuck while held: still not a reset.
            ButtonEvent::Released
        } else if held < timing.min_press {
            ButtonEvent::TooShort { held_ms }
        } else {
            ButtonEvent::Press { held_ms }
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

    const TIMING: ButtonTiming = ButtonTiming::STANDARD;
    const GAP: Duration = Duration::from_millis(100);

    fn ms(t: u64) -> Time {
        Time::from_millis(t)
    }

    /// Feeds `(t_ms, pressed)` samples (controller time = receive time) and returns the
    /// non-`None` events.
    fn feed(b: &mut ResetButton, samples: &[(u64, bool)]) -> Vec<(u64, ButtonEvent)> {
        samples
            .iter()
            .map(|(t, p)| (*t, b.observe(*p, ms(*t), *t as f64 / 1e3, GAP, &TIMING)))
            .filter(|(_, e)| *e != ButtonEvent::None)
            .collect()
    }

    /// Samples every 8 ms from `from` to `to` (inclusive of `from`, exclusive of `to`).
    fn level(from: u64, to: u64, pressed: bool) -> Vec<(u64, bool)> {
        (from..to).step_by(8).map(|t| (t, pressed)).collect()
    }

    fn run(segments: &[(u64, u64, bool)]) -> Vec<(u64, ButtonEvent)> {
        let mut b = ResetButton::default();
        let samples: Vec<(u64, bool)> = segments
            .iter()
            .flat_map(|(f, t, p)| level(*f, *t, *p))
            .collect();
        feed(&mut b, &samples)
    }

    #[test]
    fn a_press_counts_at_release_within_the_window() {
        // Pressed 1000..1504 (first released sample at 1504), confirmed 20 ms later.
        let events = run(&[(0, 1000, false), (1000, 1504, true), (1504, 2000, false)]);
        assert_eq!(events, vec![(1528, ButtonEvent::Press { held_ms: 504 })]);
    }

    #[test]
    fn a_short_press_is_ignored() {
        let events = run(&[(0, 1000, false), (1000, 1048, true), (1048, 1200, false)]);
        assert_eq!(events, vec![(1072, ButtonEvent::TooShort { held_ms: 48 })]);
    }

    #[test]
    fn bounce_on_release_is_one_press_and_bounce_while_held_does_not_end_it() {
        let events = run(&[
            (0, 1000, false),
            (1000, 1200, true),
            (1200, 1208, false), // an 8 ms dip while held: bounce
            (1208, 1400, true),
            (1400, 1416, false), // letting go bounces once
            (1416, 1424, true),
            (1424, 1800, false),
        ]);
        assert_eq!(events, vec![(1448, ButtonEvent::Press { held_ms: 424 })]);
    }

    #[test]
    fn a_held_button_is_stuck_and_its_release_resets_nothing() {
        let events = run(&[(0, 1000, false), (1000, 9000, true), (9000, 9200, false)]);
        assert_eq!(
            events,
            vec![(6008, ButtonEvent::Stuck), (9024, ButtonEvent::Released)]
        );
    }

    #[test]
    fn a_button_pressed_at_start_must_be_released_first() {
        let events = run(&[
            (0, 800, true),
            (800, 2000, false),
            (2000, 2304, true),
            (2304, 2500, false),
        ]);
        assert_eq!(events, vec![(2328, ButtonEvent::Press { held_ms: 304 })]);
    }

    #[test]
    fn a_button_stuck_since_start_is_a_fault() {
        let events = run(&[(0, 7000, true), (7000, 7100, false)]);
        assert_eq!(
            events,
            vec![(5008, ButtonEvent::Stuck), (7024, ButtonEvent::Released)]
        );
    }

    #[test]
    fn a_press_across_a_lost_link_does_not_count() {
        let mut b = ResetButton::default();
        feed(&mut b, &level(0, 96, false));
        feed(&mut b, &level(96, 400, true));
        b.interrupted();
        assert_eq!(feed(&mut b, &level(400, 600, true)), vec![]);
        assert_eq!(feed(&mut b, &level(600, 1000, false)), vec![]);
        assert_eq!(
            feed(
                &mut b,
                &[level(1000, 1200, true), level(1200, 1300, false)].concat()
            ),
            vec![(1224, ButtonEvent::Press { held_ms: 200 })]
        );
    }

    #[test]
    fn a_gap_in_the_samples_voids_the_press() {
        // Pressed at 1000, then nothing for 500 ms (longer than the robot state timeout),
        // released after: the press's length is unknown.
        let mut b = ResetButton::default();
        let mut samples = level(0, 1000, false);
        samples.extend(level(1000, 1100, true));
        samples.extend(level(1600, 1700, true));
        samples.extend(level(1700, 1800, false));
        assert_eq!(feed(&mut b, &samples), vec![]);
        // The next press after a seen release counts again.
        let again = [
            level(1800, 2000, false),
            level(2000, 2200, true),
            level(2200, 2300, false),
        ]
        .concat();
        assert_eq!(
            feed(&mut b, &again),
            vec![(2224, ButtonEvent::Press { held_ms: 200 })]
        );
    }

    #[test]
    fn a_repeated_package_is_not_a_new_sample() {
        // The controller timestamp stands still while the release "arrives": a repeated
        // package does not confirm it; the release counts only with new samples.
        let mut b = ResetButton::default();
        feed(&mut b, &level(0, 200, false));
        feed(&mut b, &level(200, 600, true));
        assert_eq!(feed(&mut b, &level(600, 608, false)), vec![]);
        let frozen: Vec<ButtonEvent> = (608..680)
            .step_by(8)
            .map(|t| b.observe(false, ms(t), 0.6, GAP, &TIMING))
            .filter(|e| *e != ButtonEvent::None)
            .collect();
        assert_eq!(frozen, vec![]);
        assert_eq!(
            feed(&mut b, &level(680, 760, false)),
            vec![(680, ButtonEvent::Press { held_ms: 400 })]
        );
    }
}
