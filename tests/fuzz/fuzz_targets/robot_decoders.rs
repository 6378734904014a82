//! Fuzz target: every robot-link decoder on arbitrary bytes, in both directions and both RTDE
//! protocol versions. None may panic; bad bytes are typed errors.
#![no_main]

use cellguard::protocol::{dashboard, primary, realtime, rtde, urscript};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let mut rest = data;
    while let Ok(Some((frame, used))) = rtde::decode_frame(rest) {
        for version in [1, 2] {
            let _ = rtde::ClientMessage::decode(frame, version);
            let _ = rtde::ServerMessage::decode(frame, version);
        }
        let _ = rtde::decode_values(
            &[
                rtde::RtdeType::Double,
                rtde::RtdeType::Vector6d,
                rtde::RtdeType::Uint32,
            ],
            frame.payload,
        );
        rest = &rest[used..];
    }
    let _ = primary::Package::decode(data);
    let _ = realtime::RealtimeState::decode(data);
    if let Ok(Some((line, _))) = dashboard::split_line(data) {
        let _ = dashboard::Command::parse(&line);
        let _ = dashboard::parse_program_state_reply(&line);
    }
    let mut splitter = urscript::ScriptSplitter::new();
    if let Ok(programs) = splitter.push(data) {
        for p in programs {
            if let Ok(program) = urscript::parse_program(&p) {
                for stmt in &program.body {
                    if let urscript::Stmt::Call { call, .. } = stmt {
                        for arg in &call.args {
                            let _ = arg.value.eval();
                        }
                    }
                }
            }
        }
    }
});
