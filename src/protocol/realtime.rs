//! Realtime interface codec (TCP 30003): the fixed-layout state packet in its 1044, 1060, 1108,
//! 1116, 1140 and 1220-byte versions (`ur-protocols.md` §3.4). Each layout is the one before it
//! with slots appended, so one slot table serves them all.
//!
//! The packet is `int32 message_size` followed by big-endian 8-byte slots. All slots are
//! doubles except the two digital I/O words, which carry the raw `u64` bit pattern (as
//! sawUniversalRobot reads them). Decoding picks the layout from the size field and never panics.

/// The packet layouts by controller software version.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Layout {
    /// 3.0–3.1: 1044 bytes (up to `v_actual` and the slots after it).
    V1044,
    /// 3.2–3.4: 1060 bytes (digital outputs and program state added).
    V1060,
    /// 3.5–3.9, 5.0–5.3: 1108 bytes (elbow position and velocity added).
    V1108,
    /// 3.10–3.13, 5.4–5.8: 1116 bytes (safety status added).
    V1116,
    /// 3.14–3.15, 5.9: 1140 bytes (three unused doubles added).
    V1140,
    /// 5.10+: 1220 bytes (payload mass, centre of gravity and inertia added).
    V1220,
}

impl Layout {
    /// Total packet length in bytes, size field included.
    pub fn len(self) -> usize {
        4 + 8 * self.slots()
    }

    /// Whether the layout is empty (never; present for the `len` convention).
    pub fn is_empty(self) -> bool {
        false
    }

    fn slots(self) -> usize {
        match self {
            Layout::V1044 => 130,
            Layout::V1060 => 132,
            Layout::V1108 => 138,
            Layout::V1116 => 139,
            Layout::V1140 => 142,
            Layout::V1220 => 152,
        }
    }

    /// The layout a controller of this version sends; `None` before 3.0.
    pub fn for_version(major: u32, minor: u32) -> Option<Layout> {
        Some(match (major, minor) {
            (3, 0..=1) => Layout::V1044,
            (3, 2..=4) => Layout::V1060,
            (3, 5..=9) | (5, 0..=3) => Layout::V1108,
            (3, 10..=13) | (5, 4..=8) => Layout::V1116,
            (3, 14..) | (5, 9) => Layout::V1140,
            (5, 10..) | (6.., _) => Layout::V1220,
            _ => return None,
        })
    }

    /// The layout with this total length.
    pub fn from_len(len: usize) -> Option<Layout> {
        Layout::ALL.into_iter().find(|l| l.len() == len)
    }

    /// Every layout, oldest first.
    pub const ALL: [Layout; 6] = [
        Layout::V1044,
        Layout::V1060,
        Layout::V1108,
        Layout::V1116,
        Layout::V1140,
        Layout::V1220,
    ];
}

/// Why bytes are not a realtime packet.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// The size field names no known layout.
    #[error("realtime packet size {0} matches no known layout")]
    UnknownSize(i32),
}

/// The realtime state (SI units: rad, rad/s, m, A, V, °C).
#[derive(Debug, Clone, PartialEq, Default)]
#[allow(missing_docs)]
pub struct RealtimeState {
    pub time: f64,
    pub q_target: [f64; 6],
    pub qd_target: [f64; 6],
    pub qdd_target: [f64; 6],
    pub i_target: [f64; 6],
    pub m_target: [f64; 6],
    pub q_actual: [f64; 6],
    pub qd_actual: [f64; 6],
    pub i_actual: [f64; 6],
    pub i_control: [f64; 6],
    pub tool_vector_actual: [f64; 6],
    pub tcp_speed_actual: [f64; 6],
    pub tcp_force: [f64; 6],
    pub tool_vector_target: [f64; 6],
    pub tcp_speed_target: [f64; 6],
    pub digital_input_bits: u64,
    pub motor_temperatures: [f64; 6],
    pub controller_timer: f64,
    pub robot_mode: f64,
    pub joint_modes: [f64; 6],
    pub safety_mode: f64,
    pub tool_accelerometer: [f64; 3],
    pub speed_scaling: f64,
    pub linear_momentum_norm: f64,
    pub v_main: f64,
    pub v_robot: f64,
    pub i_robot: f64,
    pub v_actual: [f64; 6],
    pub digital_outputs: u64,
    pub program_state: f64,
    pub elbow_position: [f64; 3],
    pub elbow_velocity: [f64; 3],
    /// 1116 and later.
    pub safety_status: f64,
    /// 1220 only.
    pub payload_mass: f64,
    /// 1220 only.
    pub payload_cog: [f64; 3],
    /// 1220 only.
    pub payload_inertia: [f64; 6],
}

const SLOTS: usize = 152;
const DIGITAL_IN: usize = 85;
const DIGITAL_OUT: usize = 130;

impl RealtimeState {
    fn to_slots(&self) -> [f64; SLOTS] {
        let mut s = [0.0; SLOTS];
        let mut put = |at: usize, v: &[f64]| s[at..at + v.len()].copy_from_slice(v);
        put(0, &[self.time]);
        put(1, &self.q_target);
        put(7, &self.qd_target);
        put(13, &self.qdd_target);
        put(19, &self.i_target);
        put(25, &self.m_target);
        put(31, &self.q_actual);
        put(37, &self.qd_actual);
        put(43, &self.i_actual);
        put(49, &self.i_control);
        put(55, &self.tool_vector_actual);
        put(61, &self.tcp_speed_actual);
        put(67, &self.tcp_force);
        put(73, &self.tool_vector_target);
        put(79, &self.tcp_speed_target);
        put(86, &self.motor_temperatures);
        put(92, &[self.controller_timer, 0.0, self.robot_mode]);
        put(95, &self.joint_modes);
        put(101, &[self.safety_mode]);
        put(108, &self.tool_accelerometer);
        put(117, &[self.speed_scaling, self.linear_momentum_norm]);
        put(121, &[self.v_main, self.v_robot, self.i_robot]);
        put(124, &self.v_actual);
        put(131, &[self.program_state]);
        put(132, &self.elbow_position);
        put(135, &self.elbow_velocity);
        put(138, &[self.safety_status]);
        put(142, &[self.payload_mass]);
        put(143, &self.payload_cog);
        put(146, &self.payload_inertia);
        s
    }

    fn from_slots(s: &[f64; SLOTS], din: u64, dout: u64) -> RealtimeState {
        let v6 = |at: usize| -> [f64; 6] { std::array::from_fn(|i| s[at + i]) };
        let v3 = |at: usize| -> [f64; 3] { std::array::from_fn(|i| s[at + i]) };
        RealtimeState {
            time: s[0],
            q_target: v6(1),
            qd_target: v6(7),
            qdd_target: v6(13),
            i_target: v6(19),
            m_target: v6(25),
            q_actual: v6(31),
            qd_actual: v6(37),
            i_actual: v6(43),
            i_control: v6(49),
            tool_vector_actual: v6(55),
            tcp_speed_actual: v6(61),
            tcp_force: v6(67),
            tool_vector_target: v6(73),
            tcp_speed_target: v6(79),
            digital_input_bits: din,
            motor_temperatures: v6(86),
            controller_timer: s[92],
            robot_mode: s[94],
            joint_modes: v6(95),
            safety_mode: s[101],
            tool_accelerometer: v3(108),
            speed_scaling: s[117],
            linear_momentum_norm: s[118],
            v_main: s[121],
            v_robot: s[122],
            i_robot: s[123],
            v_actual: v6(124),
            digital_outputs: dout,
            program_state: s[131],
            elbow_position: v3(132),
            elbow_velocity: v3(135),
            safety_status: s[138],
            payload_mass: s[142],
            payload_cog: v3(143),
            payload_inertia: v6(146),
        }
    }

    /// Appends the packet in `layout`; fields the layout lacks are left out.
    pub fn encode(&self, layout: Layout, out: &mut Vec<u8>) {
        let slots = self.to_slots();
        let len = layout.len();
        out.reserve(len);
        out.extend_from_slice(&i32::try_from(len).unwrap_or(i32::MAX).to_be_bytes());
        for (i, v) in slots.iter().take(layout.slots()).enumerate() {
            match i {
                DIGITAL_IN => out.extend_from_slice(&self.digital_input_bits.to_be_bytes()),
                DIGITAL_OUT => out.extend_from_slice(&self.digital_outputs.to_be_bytes()),
                _ => out.extend_from_slice(&v.to_be_bytes()),
            }
        }
    }

    /// Splits one packet off `buf`: `Ok(None)` when more bytes are needed.
    pub fn decode(buf: &[u8]) -> Result<Option<(RealtimeState, Layout, usize)>, DecodeError> {
        let Some(size) = buf.get(..4) else {
            return Ok(None);
        };
        let size = i32::from_be_bytes([size[0], size[1], size[2], size[3]]);
        let layout = usize::try_from(size)
            .ok()
            .and_then(Layout::from_len)
            .ok_or(DecodeError::UnknownSize(size))?;
        let Some(body) = buf.get(4..layout.len()) else {
            return Ok(None);
        };
        let mut slots = [0.0; SLOTS];
        let (mut din, mut dout) = (0, 0);
        for (i, chunk) in body.chunks_exact(8).enumerate() {
            let raw: [u8; 8] = chunk.try_into().unwrap_or([0; 8]);
            match i {
                DIGITAL_IN => din = u64::from_be_bytes(raw),
                DIGITAL_OUT => dout = u64::from_be_bytes(raw),
                _ => slots[i] = f64::from_be_bytes(raw),
            }
        }
        Ok(Some((
            RealtimeState::from_slots(&slots, din, dout),
            layout,
            layout.len(),
        )))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn sample() -> RealtimeState {
        RealtimeState {
            time: 12.5,
            q_actual: [0.1, -1.2, 1.3, -1.4, -1.5, 0.6],
            qd_actual: [0.01; 6],
            tool_vector_actual: [0.5, 0.2, 0.3, 0.0, 3.1, 0.0],
            digital_input_bits: 0x8000_0000_0000_0001,
            digital_outputs: 0b101,
            robot_mode: 7.0,
            safety_mode: 1.0,
            speed_scaling: 0.3,
            program_state: 2.0,
            elbow_position: [0.1, 0.2, 0.3],
            safety_status: 1.0,
            payload_mass: 1.5,
            ..RealtimeState::default()
        }
    }

    #[test]
    fn sizes_and_slot_positions() {
        for (layout, len) in [
            (Layout::V1044, 1044),
            (Layout::V1060, 1060),
            (Layout::V1108, 1108),
            (Layout::V1116, 1116),
            (Layout::V1140, 1140),
            (Layout::V1220, 1220),
        ] {
            let mut out = Vec::new();
            sample().encode(layout, &mut out);
            assert_eq!(out.len(), len);
            assert_eq!(&out[..4], &(len as i32).to_be_bytes());
            // URX indices: q_actual at [31], robot_mode at [94], safety_mode at [101].
            let slot =
                |i: usize| f64::from_be_bytes(out[4 + 8 * i..12 + 8 * i].try_into().unwrap());
            assert_eq!(slot(31), 0.1);
            assert_eq!(slot(94), 7.0);
            assert_eq!(slot(101), 1.0);
            assert_eq!(slot(117), 0.3);
            assert_eq!(
                &out[4 + 8 * 85..12 + 8 * 85],
                &0x8000_0000_0000_0001u64.to_be_bytes()
            );
        }
        assert_eq!(Layout::for_version(3, 15), Some(Layout::V1140));
        assert_eq!(Layout::for_version(5, 11), Some(Layout::V1220));
        assert_eq!(Layout::for_version(3, 13), Some(Layout::V1116));
        assert_eq!(Layout::for_version(5, 2), Some(Layout::V1108));
        assert_eq!(Layout::for_version(3, 5), Some(Layout::V1108));
        assert_eq!(Layout::for_version(3, 4), Some(Layout::V1060));
        assert_eq!(Layout::for_version(3, 2), Some(Layout::V1060));
        assert_eq!(Layout::for_version(3, 1), Some(Layout::V1044));
        assert_eq!(Layout::for_version(3, 0), Some(Layout::V1044));
        assert_eq!(Layout::for_version(1, 8), None);
    }

    #[test]
    fn round_trip_keeps_what_the_layout_holds() {
        for layout in Layout::ALL {
            let mut out = Vec::new();
            sample().encode(layout, &mut out);
            out.extend_from_slice(&[1, 2]);
            let (back, l, used) = RealtimeState::decode(&out).unwrap().unwrap();
            assert_eq!((l, used), (layout, layout.len()));
            let mut expected = sample();
            if layout < Layout::V1060 {
                expected.digital_outputs = 0;
                expected.program_state = 0.0;
            }
            if layout < Layout::V1108 {
                expected.elbow_position = [0.0; 3];
            }
            if layout < Layout::V1116 {
                expected.safety_status = 0.0;
            }
            if layout < Layout::V1220 {
                expected.payload_mass = 0.0;
            }
            assert_eq!(back, expected);
        }
        assert_eq!(RealtimeState::decode(&[0, 0, 4]), Ok(None));
        assert_eq!(
            RealtimeState::decode(&[0, 0, 0, 9]),
            Err(DecodeError::UnknownSize(9))
        );
    }

    proptest! {
        #[test]
        fn decode_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..1300)) {
            let _ = RealtimeState::decode(&bytes);
        }
    }
}
