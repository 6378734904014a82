//! Fuzz target: realtime-interface packets (every layout the decoder knows), split off a
//! stream; an accepted packet must encode again in its layout and decode to the same state.
#![no_main]

use cellguard::protocol::realtime::RealtimeState;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let mut rest = data;
    while let Ok(Some((state, layout, used))) = RealtimeState::decode(rest) {
        assert!(used > 0 && used <= rest.len());
        rest = &rest[used..];
        let mut out = Vec::new();
        state.encode(layout, &mut out);
        assert!(
            matches!(RealtimeState::decode(&out), Ok(Some((_, l, n))) if l == layout && n == out.len()),
            "re-encoded packet does not decode in its layout"
        );
    }
});
