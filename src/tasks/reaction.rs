//! cellguard's own contribution to the reaction time T_r, measured: capture latency, decision
//! and command write (`cellguard_reaction_time_seconds`), its p99 over the last minute, and the
//! check against the configured `[safety.iso15066] reaction_time_ms`.
//!
//! Hazard: the ISO law's S_p assumes the whole system reacts within T_r. A configured T_r
//! shorter than what cellguard alone already takes (a slow camera pipeline, a loaded host)
//! makes every protective distance too short. cellguard cannot measure the robot's part, but it
//! can refuse to stay quiet about its own: a configured T_r below the measured p99 raises an
//! alarm (log + `cellguard_reaction_time_exceeded` + `cellguard_reaction_time_alarms_total`).
//!
//! Pure parts: both types take time as an argument; the robot task feeds the window when it
//! writes a command caused by a camera frame, the controller task runs the check about once a
//! second.

use std::collections::VecDeque;
use std::time::Duration;

use crate::core::Time;

/// How far back the p99 looks.
pub const WINDOW: Duration = Duration::from_secs(60);

/// At most this many samples are kept (a command rate far above any camera's frame rate for a
/// minute); beyond it the oldest go first, so memory is bounded whatever the rate.
pub const MAX_SAMPLES: usize = 16_384;

/// The reaction times of the last minute.
#[derive(Debug, Clone, Default)]
pub struct ReactionWindow {
    samples: VecDeque<(Time, Duration)>,
}

impl ReactionWindow {
    /// Records one reaction time observed at `now`.
    pub fn push(&mut self, now: Time, reaction: Duration) {
        if self.samples.len() == MAX_SAMPLES {
            self.samples.pop_front();
        }
        self.samples.push_back((now, reaction));
    }

    /// Drops samples older than [`WINDOW`] before `now`.
    fn expire(&mut self, now: Time) {
        while let Some((t, _)) = self.samples.front() {
            if now.saturating_duration_since(*t) > WINDOW {
                self.samples.pop_front();
            } else {
                break;
            }
        }
    }

    /// The 99th percentile (nearest rank) of the last minute's samples; `None` without any.
    pub fn p99(&mut self, now: Time) -> Option<Duration> {
        self.expire(now);
        if self.samples.is_empty() {
            return None;
        }
        let mut v: Vec<Duration> = self.samples.iter().map(|(_, d)| *d).collect();
        v.sort_unstable();
        // Nearest rank: the smallest value with at least 99 % of the samples at or below it.
        let rank = (v.len() * 99).div_ceil(100).max(1);
        v.get(rank - 1).copied()
    }

    /// Samples in the window (after the last expiry).
    pub fn len(&self) -> usize {
        self.samples.len()
    }

    /// Whether the window holds no sample.
    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }
}

/// What a check found, when it changed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ReactionChange {
    /// The configured T_r is now below the measured p99.
    Raised {
        /// Configured T_r.
        configured: Duration,
        /// Measured p99 over the last minute.
        p99: Duration,
    },
    /// It no longer is (or the law is no longer ISO, or no sample is left).
    Cleared,
}

/// How often the controller task runs the check (the p99 sorts the window).
pub const CHECK_EVERY: Duration = Duration::from_secs(1);

/// The alarm's state between checks.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ReactionCheck {
    exceeded: bool,
    last: Option<Time>,
}

impl ReactionCheck {
    /// Whether a check is due at `now` (at most one per [`CHECK_EVERY`]); marks it done.
    pub fn due(&mut self, now: Time) -> bool {
        let due = self
            .last
            .is_none_or(|t| now.saturating_duration_since(t) >= CHECK_EVERY);
        if due {
            self.last = Some(now);
        }
        due
    }

    /// Whether the alarm is raised.
    pub fn exceeded(&self) -> bool {
        self.exceeded
    }

    /// One check: `configured` is the ISO law's T_r (`None` under the zones law, which has no
    /// reaction time to hold), `p99` the window's. Returns the change, if any.
    pub fn update(
        &mut self,
        configured: Option<Duration>,
        p99: Option<Duration>,
    ) -> Option<ReactionChange> {
        let now = match (configured, p99) {
            (Some(c), Some(p)) => (c < p).then_some((c, p)),
            _ => None,
        };
        match (self.exceeded, now) {
            (false, Some((configured, p99))) => {
                self.exceeded = true;
                Some(ReactionChange::Raised { configured, p99 })
            }
            (true, None) => {
                self.exceeded = false;
                Some(ReactionChange::Cleared)
            }
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ms(v: u64) -> Duration {
        Duration::from_millis(v)
    }

    #[test]
    fn p99_is_the_nearest_rank_of_the_last_minute() {
        let mut w = ReactionWindow::default();
        assert_eq!(w.p99(Time::ZERO), None);
        // 100 samples 1..=100 ms: p99 is the 99th.
        for i in 1..=100u64 {
            w.push(Time::from_millis(i), ms(i));
        }
        assert_eq!(w.p99(Time::from_millis(100)), Some(ms(99)));
        // One slow outlier among 100 does not move the p99 above the 99th value.
        w.push(Time::from_millis(200), ms(900));
        assert_eq!(w.p99(Time::from_millis(200)), Some(ms(100)));
        // A minute later the old samples are gone; only the outlier is left.
        assert_eq!(w.p99(Time::from_millis(60_150)), Some(ms(900)));
        assert_eq!(w.len(), 1);
        assert_eq!(w.p99(Time::from_millis(60_201)), None);
        assert!(w.is_empty());
    }

    #[test]
    fn the_window_is_bounded() {
        let mut w = ReactionWindow::default();
        for i in 0..(MAX_SAMPLES as u64 + 10) {
            w.push(Time::from_nanos(i), ms(1));
        }
        assert_eq!(w.len(), MAX_SAMPLES);
    }

    #[test]
    fn the_alarm_rises_when_the_configured_reaction_time_is_below_the_p99_and_clears() {
        let mut c = ReactionCheck::default();
        // Zones law: nothing to check.
        assert_eq!(c.update(None, Some(ms(500))), None);
        // T_r 260 ms, p99 120 ms: fine.
        assert_eq!(c.update(Some(ms(260)), Some(ms(120))), None);
        assert!(!c.exceeded());
        // p99 300 ms: raised once, not again while it holds.
        assert_eq!(
            c.update(Some(ms(260)), Some(ms(300))),
            Some(ReactionChange::Raised {
                configured: ms(260),
                p99: ms(300)
            })
        );
        assert!(c.exceeded());
        assert_eq!(c.update(Some(ms(260)), Some(ms(310))), None);
        // Equal is not below.
        assert_eq!(
            c.update(Some(ms(260)), Some(ms(260))),
            Some(ReactionChange::Cleared)
        );
        assert!(c.update(Some(ms(260)), Some(ms(261))).is_some());
        // No samples left: cleared (nothing measured, nothing claimed).
        assert_eq!(c.update(Some(ms(260)), None), Some(ReactionChange::Cleared));
    }
}
