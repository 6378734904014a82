//! Fuzz target: RTDE packages as the simulated controller reads them from a client, in both
//! protocol versions, driving the simulator the way its RTDE session does: version requests,
//! output and input recipes (claiming inputs), input data applied to the controller, replies
//! encoded, and a few controller steps.
#![no_main]

use std::collections::BTreeMap;

use cellguard::protocol::rtde::{self, ClientMessage, ControllerVersion, RtdeType, ServerMessage};
use cellguard::sim::robot::controller::Controller;
use cellguard::sim::robot::model::ArmModel;
use libfuzzer_sys::fuzz_target;

const VERSION: ControllerVersion = ControllerVersion {
    major: 5,
    minor: 11,
    bugfix: 0,
    build: 1,
};

fuzz_target!(|data: &[u8]| {
    let Some(model) = ArmModel::by_name("ur10") else {
        return;
    };
    let mut controller = Controller::new(model, VERSION, [0.0, -1.57, 1.57, -1.57, -1.57, 0.0]);
    let mut version = 1u16;
    let mut inputs: BTreeMap<u8, (Vec<String>, Vec<RtdeType>)> = BTreeMap::new();
    let mut next_in_id = 1u8;
    let mut out = Vec::new();
    let mut rest = data;
    while let Ok(Some((frame, used))) = rtde::decode_frame(rest) {
        rest = &rest[used..];
        let Ok(msg) = ClientMessage::decode(frame, version) else {
            continue;
        };
        let reply = match msg {
            ClientMessage::RequestProtocolVersion(v) => {
                let ok = v == 1 || v == 2;
                if ok {
                    version = v;
                }
                Some(ServerMessage::ProtocolVersionAccepted(ok))
            }
            ClientMessage::GetUrcontrolVersion => Some(ServerMessage::UrcontrolVersion(VERSION)),
            ClientMessage::SetupOutputs { names, .. } => {
                let types = names
                    .iter()
                    .map(|n| rtde::output_type(n).unwrap_or(RtdeType::NotFound))
                    .collect();
                Some(ServerMessage::SetupOutputs {
                    recipe_id: (version >= 2).then_some(1),
                    types,
                })
            }
            ClientMessage::SetupInputs { names } => {
                let (ok, types) = controller.claim_inputs(1, &names);
                let id = if ok {
                    let id = next_in_id;
                    next_in_id = next_in_id.checked_add(1).unwrap_or(1);
                    inputs.insert(id, (names, types.clone()));
                    id
                } else {
                    0
                };
                Some(ServerMessage::SetupInputs {
                    recipe_id: id,
                    types,
                })
            }
            ClientMessage::Start => Some(ServerMessage::StartAccepted(true)),
            ClientMessage::Pause => Some(ServerMessage::PauseAccepted(true)),
            ClientMessage::Data { recipe_id, payload } => {
                if let Some((names, types)) = inputs.get(&recipe_id)
                    && let Ok(values) = rtde::decode_values(types, &payload)
                {
                    controller.apply_inputs(names, &values);
                }
                None
            }
            ClientMessage::Text(_) => None,
        };
        if let Some(reply) = reply {
            out.clear();
            let _ = reply.encode(version, &mut out);
        }
        controller.step(0.002);
    }
    let _ = controller.snapshot();
});
