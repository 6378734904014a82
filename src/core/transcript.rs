//! The one driver that plays timed inputs through a [`Controller`] on simulated time: used by
//! `cellguard replay` (`recording::replay`), the scenario transcripts
//! (`tests/integration/scenarios.rs`) and the property tests (`core/props.rs`), so all three
//! honour the core's contract the same way (quinn-proto's `Pair::drive` idea: one harness,
//! many tests).
//!
//! The contract it encodes: after `new`, every `handle_input` and every `handle_timeout`, drain
//! `poll_output`; before an input at `t`, fire every deadline `poll_timeout` names up to and
//! including `t`, each at its own time and in order, draining after each. What a caller does
//! with an output (a JSON line, a human-readable line, an oracle check) is its [`Sink`].

use super::controller::Controller;
use super::input::Input;
use super::output::Output;
use super::time::Time;

/// At most this many deadlines are fired by one [`run_until`]: each deadline is strictly later
/// than the core's `now` (core contract), so only a core bug could reach it; the cap turns that
/// bug into a short transcript instead of a hang.
pub const MAX_DEADLINES_PER_RUN: u32 = 10_000_000;

/// Receives each output with the time it was produced and the core that produced it (for
/// callers that print the core's snapshot next to the output).
pub trait Sink {
    /// One output, in the order the core queued it.
    fn output(&mut self, core: &Controller, at: Time, output: Output);
}

impl<F: FnMut(&Controller, Time, Output)> Sink for F {
    fn output(&mut self, core: &Controller, at: Time, output: Output) {
        self(core, at, output)
    }
}

/// Hands every queued output to `sink`, stamped `at`.
pub fn drain(core: &mut Controller, at: Time, sink: &mut impl Sink) {
    while let Some(output) = core.poll_output() {
        sink.output(core, at, output);
    }
}

/// Fires every deadline up to and including `until` at its own time, draining after each.
/// Returns how many fired.
pub fn run_until(core: &mut Controller, until: Time, sink: &mut impl Sink) -> u32 {
    let mut fired = 0;
    while fired < MAX_DEADLINES_PER_RUN {
        match core.poll_timeout() {
            Some(deadline) if deadline <= until => {
                core.handle_timeout(deadline);
                drain(core, deadline, sink);
                fired += 1;
            }
            _ => break,
        }
    }
    fired
}

/// One timed input: the deadlines up to `at` first, then the input, then its outputs.
pub fn feed(core: &mut Controller, at: Time, input: Input, sink: &mut impl Sink) {
    run_until(core, at, sink);
    core.handle_input(at, input);
    drain(core, at, sink);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::tests::{SAFETY_TOML, core_config, frame, robot};

    #[test]
    fn deadlines_fire_at_their_own_time_before_a_later_input() {
        let mut core = Controller::new(core_config(SAFETY_TOML), Time::ZERO);
        let mut log: Vec<(Time, Output)> = Vec::new();
        let mut sink = |_: &Controller, at: Time, o: Output| log.push((at, o));
        drain(&mut core, Time::ZERO, &mut sink);
        feed(&mut core, Time::ZERO, robot(), &mut sink);
        feed(
            &mut core,
            Time::ZERO,
            frame(1, Time::ZERO, vec![]),
            &mut sink,
        );
        let mut late: Vec<(Time, Output)> = Vec::new();
        let mut sink = |_: &Controller, at: Time, o: Output| late.push((at, o));
        // Nothing more arrives: the camera (timeout 100 ms) and the robot state go stale at
        // their deadlines, which the driver fires at their own times, not at `until`.
        let fired = run_until(&mut core, Time::from_millis(1000), &mut sink);
        assert!(fired >= 1, "no deadline fired");
        assert!(!late.is_empty(), "staleness produced no output");
        assert!(
            late.iter().all(|(t, _)| *t <= Time::from_millis(200)),
            "{log:?} then {late:?}"
        );
        assert!(
            core.poll_timeout()
                .is_none_or(|t| t > Time::from_millis(1000))
        );
    }
}
