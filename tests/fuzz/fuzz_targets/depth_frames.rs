//! Fuzz target: the depth port's framing (`[u32 frame_len][u32 header_len][JSON][payload]`),
//! read the way the sensor task reads it: frame after frame, skipping a bad frame by its
//! `consumed` count and stopping where the length prefix cannot be trusted.
#![no_main]

use cellguard::protocol::sensor::decode_depth_frame;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    // A small limit as well as a large one, so that "frame too large" is reachable.
    for max in [1 << 20, 256] {
        let mut start = 0;
        loop {
            match decode_depth_frame(&data[start..], max) {
                Ok(None) => break,
                Ok(Some((_frame, used))) => {
                    assert!(used > 0 && start + used <= data.len());
                    start += used;
                }
                Err(e) => match e.consumed {
                    Some(used) => {
                        assert!(used > 0 && start + used <= data.len());
                        start += used;
                    }
                    None => break,
                },
            }
        }
    }
});
