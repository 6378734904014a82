//! Fuzz target: RTDE packages as the daemon reads them from a controller, in both protocol
//! versions: frames split off a stream, decoded as server messages, and data packages decoded
//! against the output recipe the controller last answered (or ur-rtde's default recipe).
#![no_main]

use cellguard::protocol::rtde::{self, RtdeType, ServerMessage};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let default_types: Vec<RtdeType> = rtde::UR_RTDE_DEFAULT_RECIPE
        .iter()
        .filter_map(|n| rtde::output_type(n))
        .collect();
    for version in [1, 2] {
        let mut types = default_types.clone();
        let mut rest = data;
        while let Ok(Some((frame, used))) = rtde::decode_frame(rest) {
            assert!(used >= rtde::HEADER_LEN && used <= rest.len());
            rest = &rest[used..];
            match ServerMessage::decode(frame, version) {
                Ok(ServerMessage::SetupOutputs { types: t, .. }) => types = t,
                Ok(ServerMessage::Data { payload, .. }) => {
                    let _ = rtde::decode_values(&types, &payload);
                }
                Ok(_) | Err(_) => {}
            }
        }
    }
});
