//! Byte-exact fixtures, round trips and "decode never panics" properties for the RTDE codec.

use super::*;
use proptest::prelude::*;

fn frame(bytes: &[u8]) -> Frame<'_> {
    let (f, used) = decode_frame(bytes).unwrap().unwrap();
    assert_eq!(used, bytes.len());
    f
}

#[test]
fn request_protocol_version_fixture() {
    let mut out = Vec::new();
    ClientMessage::RequestProtocolVersion(2)
        .encode(2, &mut out)
        .unwrap();
    assert_eq!(out, [0x00, 0x05, b'V', 0x00, 0x02]);
    assert_eq!(
        ClientMessage::decode(frame(&out), 1).unwrap(),
        ClientMessage::RequestProtocolVersion(2)
    );
    let mut reply = Vec::new();
    ServerMessage::ProtocolVersionAccepted(true)
        .encode(1, &mut reply)
        .unwrap();
    assert_eq!(reply, [0x00, 0x04, b'V', 0x01]);
}

#[test]
fn urcontrol_version_fixture() {
    let v = ControllerVersion {
        major: 5,
        minor: 11,
        bugfix: 0,
        build: 108249,
    };
    let mut out = Vec::new();
    ServerMessage::UrcontrolVersion(v)
        .encode(2, &mut out)
        .unwrap();
    let mut expected = vec![0x00, 19, b'v', 0, 0, 0, 5, 0, 0, 0, 11, 0, 0, 0, 0];
    expected.extend_from_slice(&108249u32.to_be_bytes());
    assert_eq!(out, expected);
    assert_eq!(
        ServerMessage::decode(frame(&out), 2).unwrap(),
        ServerMessage::UrcontrolVersion(v)
    );
    // PYC rejects any other length, and so do we.
    assert!(
        ServerMessage::decode(
            Frame {
                kind: b'v',
                payload: &[0; 15]
            },
            2
        )
        .is_err()
    );
}

#[test]
fn setup_outputs_v2_with_trailing_comma() {
    // ur-rtde sends a trailing comma; the empty name is dropped.
    let mut bytes = vec![0, 0, b'O'];
    bytes.extend_from_slice(&125.0f64.to_be_bytes());
    bytes.extend_from_slice(b"timestamp,actual_q,");
    let len = bytes.len() as u16;
    bytes[..2].copy_from_slice(&len.to_be_bytes());
    let msg = ClientMessage::decode(frame(&bytes), 2).unwrap();
    assert_eq!(
        msg,
        ClientMessage::SetupOutputs {
            frequency: Some(125.0),
            names: vec!["timestamp".into(), "actual_q".into()]
        }
    );
    // v1 has no frequency: the same bytes would read the double as names and fail as non-ASCII.
    let reply = ServerMessage::SetupOutputs {
        recipe_id: Some(1),
        types: vec![RtdeType::Double, RtdeType::Vector6d, RtdeType::NotFound],
    };
    let mut out = Vec::new();
    reply.encode(2, &mut out).unwrap();
    assert_eq!(&out[..4], &[0, 29, b'O', 1]);
    assert_eq!(&out[4..], b"DOUBLE,VECTOR6D,NOT_FOUND");
    assert_eq!(ServerMessage::decode(frame(&out), 2).unwrap(), reply);
    let mut v1 = Vec::new();
    reply.encode(1, &mut v1).unwrap();
    assert_eq!(&v1[3..], b"DOUBLE,VECTOR6D,NOT_FOUND");
    assert_eq!(
        ServerMessage::decode(frame(&v1), 1).unwrap(),
        ServerMessage::SetupOutputs {
            recipe_id: None,
            types: reply_types(&reply)
        }
    );
}

fn reply_types(m: &ServerMessage) -> Vec<RtdeType> {
    match m {
        ServerMessage::SetupOutputs { types, .. } | ServerMessage::SetupInputs { types, .. } => {
            types.clone()
        }
        _ => Vec::new(),
    }
}

#[test]
fn set_speed_slider_fixture_matches_ur_rtde() {
    // ur-protocols.md §2.3: recipe 4, int32 22, uint32 mask 1, double 0.3 = 20 bytes.
    let mut out = Vec::new();
    encode_input_data(
        4,
        &[Value::Int32(22), Value::Uint32(1), Value::Double(0.3)],
        &mut out,
    )
    .unwrap();
    assert_eq!(out.len(), 20);
    assert_eq!(&out[..4], &[0, 20, b'U', 4]);
    assert_eq!(&out[4..8], &22i32.to_be_bytes());
    assert_eq!(&out[8..12], &1u32.to_be_bytes());
    assert_eq!(&out[12..], &0.3f64.to_be_bytes());
    let ClientMessage::Data { recipe_id, payload } = ClientMessage::decode(frame(&out), 2).unwrap()
    else {
        panic!("not data")
    };
    assert_eq!(recipe_id, 4);
    let types = [
        "input_int_register_23",
        "speed_slider_mask",
        "speed_slider_fraction",
    ]
    .map(|n| input_type(n).unwrap());
    assert_eq!(
        decode_values(&types, &payload).unwrap(),
        vec![Value::Int32(22), Value::Uint32(1), Value::Double(0.3)]
    );
}

#[test]
fn text_message_v1_and_v2() {
    let t = TextMessage {
        message: "hi".into(),
        source: "sim".into(),
        level: MessageLevel::Warning,
    };
    let mut v2 = Vec::new();
    ServerMessage::Text(t.clone()).encode(2, &mut v2).unwrap();
    assert_eq!(v2, [0, 11, b'M', 2, b'h', b'i', 3, b's', b'i', b'm', 2]);
    assert_eq!(
        ServerMessage::decode(frame(&v2), 2).unwrap(),
        ServerMessage::Text(t.clone())
    );
    let mut v1 = Vec::new();
    ServerMessage::Text(t).encode(1, &mut v1).unwrap();
    assert_eq!(v1, [0, 6, b'M', 2, b'h', b'i']);
}

#[test]
fn field_table_has_real_types() {
    for name in UR_RTDE_DEFAULT_RECIPE {
        assert!(output_type(name).is_some(), "{name} missing");
    }
    assert_eq!(output_type("runtime_state"), Some(RtdeType::Uint32));
    assert_eq!(output_type("robot_mode"), Some(RtdeType::Int32));
    assert_eq!(output_type("joint_mode"), Some(RtdeType::Vector6Int32));
    assert_eq!(
        output_type("actual_tool_accelerometer"),
        Some(RtdeType::Vector3d)
    );
    assert_eq!(
        output_type("actual_digital_input_bits"),
        Some(RtdeType::Uint64)
    );
    assert_eq!(input_type("speed_slider_mask"), Some(RtdeType::Uint32));
    assert_eq!(input_type("input_int_register_47"), Some(RtdeType::Int32));
    assert_eq!(input_type("input_int_register_48"), None);
    assert_eq!(input_type("input_int_register_01"), None);
    assert_eq!(input_type("input_bit_register_64"), Some(RtdeType::Bool));
    assert_eq!(input_type("input_bit_register_63"), None);
    // Inputs read back as outputs.
    assert_eq!(output_type("speed_slider_fraction"), Some(RtdeType::Double));
    assert_eq!(output_type("no_such_field"), None);
}

#[test]
fn bad_size_is_an_error_and_short_input_needs_more() {
    assert_eq!(decode_frame(&[0, 2, b'V']), Err(DecodeError::BadSize(2)));
    assert_eq!(decode_frame(&[0, 5, b'V', 0]), Ok(None));
    assert_eq!(decode_frame(&[0]), Ok(None));
}

/// Every field of UR's own RTDE client's `examples/record_configuration.xml` (registers aside),
/// with the type that file gives (UniversalRobots/RTDE_Python_Client_Library @647788cc).
const UR_RECORD_CONFIGURATION: &[(&str, &str)] = &[
    ("actual_TCP_force", "VECTOR6D"),
    ("actual_TCP_pose", "VECTOR6D"),
    ("actual_TCP_speed", "VECTOR6D"),
    ("actual_configurable_digital_input_bits", "UINT64"),
    ("actual_configurable_digital_output_bits", "UINT64"),
    ("actual_current", "VECTOR6D"),
    ("actual_current_window", "VECTOR6D"),
    ("actual_digital_input_bits", "UINT64"),
    ("actual_digital_output_bits", "UINT64"),
    ("actual_execution_time", "DOUBLE"),
    ("actual_joint_voltage", "VECTOR6D"),
    ("actual_main_voltage", "DOUBLE"),
    ("actual_momentum", "DOUBLE"),
    ("actual_q", "VECTOR6D"),
    ("actual_qd", "VECTOR6D"),
    ("actual_robot_current", "DOUBLE"),
    ("actual_robot_voltage", "DOUBLE"),
    ("actual_tool_accelerometer", "VECTOR3D"),
    ("analog_io_types", "UINT32"),
    ("configurable_digital_output", "UINT8"),
    ("configurable_digital_output_mask", "UINT8"),
    ("elbow_position", "VECTOR3D"),
    ("elbow_velocity", "VECTOR3D"),
    ("encoder0_raw", "INT32"),
    ("encoder1_raw", "INT32"),
    ("euromap67_24V_current", "DOUBLE"),
    ("euromap67_24V_voltage", "DOUBLE"),
    ("euromap67_input_bits", "UINT32"),
    ("euromap67_output_bits", "UINT32"),
    ("external_force_torque", "VECTOR6D"),
    ("ft_raw_wrench", "VECTOR6D"),
    ("input_bit_registers0_to_31", "UINT32"),
    ("input_bit_registers32_to_63", "UINT32"),
    ("io_current", "DOUBLE"),
    ("joint_control_output", "VECTOR6D"),
    ("joint_mode", "VECTOR6INT32"),
    ("joint_position_deviation_ratio", "DOUBLE"),
    ("joint_temperatures", "VECTOR6D"),
    ("output_bit_registers0_to_31", "UINT32"),
    ("output_bit_registers32_to_63", "UINT32"),
    ("payload", "DOUBLE"),
    ("payload_cog", "VECTOR3D"),
    ("payload_inertia", "VECTOR6D"),
    ("robot_mode", "INT32"),
    ("robot_status_bits", "UINT32"),
    ("runtime_state", "UINT32"),
    ("safety_mode", "INT32"),
    ("safety_status", "INT32"),
    ("safety_status_bits", "UINT32"),
    ("script_control_line", "UINT32"),
    ("speed_scaling", "DOUBLE"),
    ("speed_slider_fraction", "DOUBLE"),
    ("speed_slider_mask", "UINT32"),
    ("standard_analog_input0", "DOUBLE"),
    ("standard_analog_input1", "DOUBLE"),
    ("standard_analog_output0", "DOUBLE"),
    ("standard_analog_output1", "DOUBLE"),
    ("standard_analog_output_0", "DOUBLE"),
    ("standard_analog_output_1", "DOUBLE"),
    ("standard_analog_output_mask", "UINT8"),
    ("standard_analog_output_type", "UINT8"),
    ("standard_digital_output", "UINT8"),
    ("standard_digital_output_mask", "UINT8"),
    ("target_TCP_pose", "VECTOR6D"),
    ("target_TCP_speed", "VECTOR6D"),
    ("target_current", "VECTOR6D"),
    ("target_moment", "VECTOR6D"),
    ("target_q", "VECTOR6D"),
    ("target_qd", "VECTOR6D"),
    ("target_qdd", "VECTOR6D"),
    ("target_speed_fraction", "DOUBLE"),
    ("tcp_force_scalar", "DOUBLE"),
    ("tcp_offset", "VECTOR6D"),
    ("timestamp", "DOUBLE"),
    ("tool_analog_input0", "DOUBLE"),
    ("tool_analog_input1", "DOUBLE"),
    ("tool_analog_input_types", "UINT32"),
    ("tool_digital_output", "UINT8"),
    ("tool_digital_output0_mode", "UINT8"),
    ("tool_digital_output1_mode", "UINT8"),
    ("tool_digital_output_mask", "UINT8"),
    ("tool_mode", "UINT32"),
    ("tool_output_current", "DOUBLE"),
    ("tool_output_mode", "UINT8"),
    ("tool_output_voltage", "INT32"),
    ("tool_temperature", "DOUBLE"),
];

#[test]
fn field_types_match_ur_record_configuration() {
    for (name, ty) in UR_RECORD_CONFIGURATION {
        assert_eq!(output_type(name).map(RtdeType::as_str), Some(*ty), "{name}");
    }
    for n in [0, 23, 24, 47] {
        assert_eq!(
            output_type(&format!("output_int_register_{n}")),
            Some(RtdeType::Int32)
        );
        assert_eq!(
            output_type(&format!("output_double_register_{n}")),
            Some(RtdeType::Double)
        );
    }
    assert_eq!(output_type("output_bit_register_127"), Some(RtdeType::Bool));
}

fn arb_type() -> impl Strategy<Value = RtdeType> {
    prop_oneof![
        Just(RtdeType::Bool),
        Just(RtdeType::Uint8),
        Just(RtdeType::Uint32),
        Just(RtdeType::Uint64),
        Just(RtdeType::Int32),
        Just(RtdeType::Double),
        Just(RtdeType::Vector3d),
        Just(RtdeType::Vector6d),
        Just(RtdeType::Vector6Int32),
        Just(RtdeType::Vector6Uint32),
    ]
}

fn arb_value(ty: RtdeType) -> BoxedStrategy<Value> {
    let f = -1e6f64..1e6;
    match ty {
        RtdeType::Bool => any::<bool>().prop_map(Value::Bool).boxed(),
        RtdeType::Uint8 => any::<u8>().prop_map(Value::Uint8).boxed(),
        RtdeType::Uint32 => any::<u32>().prop_map(Value::Uint32).boxed(),
        RtdeType::Uint64 => any::<u64>().prop_map(Value::Uint64).boxed(),
        RtdeType::Int32 => any::<i32>().prop_map(Value::Int32).boxed(),
        RtdeType::Double => f.prop_map(Value::Double).boxed(),
        RtdeType::Vector3d => [f.clone(), f.clone(), f].prop_map(Value::Vector3d).boxed(),
        RtdeType::Vector6d => proptest::array::uniform6(f)
            .prop_map(Value::Vector6d)
            .boxed(),
        RtdeType::Vector6Int32 => any::<[i32; 6]>().prop_map(Value::Vector6Int32).boxed(),
        _ => any::<[u32; 6]>().prop_map(Value::Vector6Uint32).boxed(),
    }
}

proptest! {
    #[test]
    fn decode_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..300), version in 1u16..3) {
        let mut rest = &bytes[..];
        while let Ok(Some((f, used))) = decode_frame(rest) {
            let _ = ClientMessage::decode(f, version);
            let _ = ServerMessage::decode(f, version);
            let _ = decode_values(&[RtdeType::Double, RtdeType::Vector6d], f.payload);
            rest = &rest[used..];
        }
    }

    #[test]
    fn values_round_trip(values in proptest::collection::vec(arb_type(), 0..12)
        .prop_flat_map(|types| types.into_iter().map(arb_value).collect::<Vec<_>>()))
    {
        let types: Vec<_> = values.iter().map(Value::rtde_type).collect();
        let mut out = Vec::new();
        encode_output_data(2, 7, &values, &mut out).unwrap();
        let (f, used) = decode_frame(&out).unwrap().unwrap();
        prop_assert_eq!(used, out.len());
        let ServerMessage::Data { recipe_id, payload } = ServerMessage::decode(f, 2).unwrap() else {
            return Err(TestCaseError::fail("not data"));
        };
        prop_assert_eq!(recipe_id, Some(7));
        prop_assert_eq!(decode_values(&types, &payload).unwrap(), values);
    }

    #[test]
    fn setup_round_trip(names in proptest::collection::vec("[a-z_]{1,20}", 0..20), f in 1.0f64..500.0, v in 1u16..3) {
        let msg = ClientMessage::SetupOutputs { frequency: (v >= 2).then_some(f), names };
        let mut out = Vec::new();
        msg.encode(v, &mut out).unwrap();
        let (fr, _) = decode_frame(&out).unwrap().unwrap();
        prop_assert_eq!(ClientMessage::decode(fr, v).unwrap(), msg);
    }
}
