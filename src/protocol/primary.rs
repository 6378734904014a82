//! Primary/secondary interface codec (TCP 30001/30002): robot state packages with the robot
//! mode, joint and cartesian sub-packages, and robot messages (version, text, runtime
//! exception) (`ur-protocols.md` §3.2).
//!
//! Framing: `int32 length` (including itself) + `int8 type` + body. Unknown package types and
//! unknown sub-packages are kept as raw bytes rather than rejected, as URCL's parser does, so a
//! newer controller never breaks the decoder. Decoding never panics.
//!
//! The robot-state sub-packages changed with the controller version ([`Layout`]): clients such
//! as python-urx tell the version from the `RobotModeData` length, so an encoder must write the
//! layout of the version it claims. [`Package::decode`] and [`Package::encode`] use the 3.5+
//! layout (every e-Series); [`Package::decode_with`] and [`Package::encode_with`] take one.

/// Package type `ROBOT_STATE`.
pub const ROBOT_STATE: i8 = 16;
/// Package type `ROBOT_MESSAGE`.
pub const ROBOT_MESSAGE: i8 = 20;
/// Largest package accepted (real ones are a few kB).
pub const MAX_PACKAGE_LEN: usize = 1 << 20;

/// Robot message types.
pub mod message_type {
    /// Text.
    pub const TEXT: u8 = 0;
    /// Version (sent once on connect).
    pub const VERSION: u8 = 3;
    /// Runtime exception (script errors).
    pub const RUNTIME_EXCEPTION: u8 = 10;
}

/// Why bytes are not a primary package.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// Length smaller than the header or larger than [`MAX_PACKAGE_LEN`].
    #[error("package length {0} is out of range")]
    BadLength(i64),
    /// A known (sub-)package is shorter than its fields.
    #[error("{0} is truncated")]
    Truncated(&'static str),
}

/// Which robot-state sub-package layout a controller version writes (ur_modern_driver's
/// `RobotModeData_V3_0__1`/`_V3_2`/`_V3_5`; python-urx 0.11 `ursecmon.py` reads the first two
/// by their length). `JointData` is the same in all of them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Layout {
    /// 3.0-3.1: `RobotModeData` 38 bytes (no `target_speed_fraction_limit`), `CartesianInfo`
    /// 53 bytes (no TCP offset).
    V3_0,
    /// 3.2-3.4: `RobotModeData` 46 bytes (adds `target_speed_fraction_limit`), `CartesianInfo`
    /// 101 bytes (adds the TCP offset).
    V3_2,
    /// 3.5 and later, every 5.x: `RobotModeData` 47 bytes (adds one reserved byte).
    #[default]
    V3_5,
}

impl Layout {
    /// Every layout, oldest first.
    pub const ALL: [Layout; 3] = [Layout::V3_0, Layout::V3_2, Layout::V3_5];

    /// The layout of a controller version; `None` before 3.0 (CB2, a different protocol).
    pub fn for_version(major: u32, minor: u32) -> Option<Layout> {
        Some(match (major, minor) {
            (3, 0..=1) => Layout::V3_0,
            (3, 2..=4) => Layout::V3_2,
            (3, 5..) | (4.., _) => Layout::V3_5,
            _ => return None,
        })
    }

    /// The `RobotModeData` sub-package length, header included.
    pub const fn robot_mode_len(self) -> usize {
        match self {
            Layout::V3_0 => 38,
            Layout::V3_2 => 46,
            Layout::V3_5 => 47,
        }
    }

    /// The `CartesianInfo` sub-package length, header included.
    pub const fn cartesian_len(self) -> usize {
        match self {
            Layout::V3_0 => 53,
            Layout::V3_2 | Layout::V3_5 => 101,
        }
    }

    /// The `MasterBoardData` sub-package length, header included, without the Euromap67/IMMI
    /// block (ur_modern_driver's `MasterBoardData_V3_0__1`/`_V3_2`; URCL's for 3.5+, which ends
    /// in one more reserved byte).
    pub const fn master_board_len(self) -> usize {
        match self {
            Layout::V3_0 => 72,
            Layout::V3_2 => 74,
            Layout::V3_5 => 75,
        }
    }

    /// The layout whose `RobotModeData` sub-package has this length (header included), as
    /// python-urx tells versions apart.
    pub fn from_robot_mode_len(len: usize) -> Option<Layout> {
        Layout::ALL.into_iter().find(|l| l.robot_mode_len() == len)
    }
}

/// `RobotModeData` (sub-package 0). Controllers before 3.2 do not send
/// `target_speed_fraction_limit`: it decodes as 1.0 there (no limit reported).
#[derive(Debug, Clone, PartialEq, Default)]
#[allow(missing_docs)]
pub struct RobotModeData {
    pub timestamp: u64,
    pub real_robot_connected: bool,
    pub real_robot_enabled: bool,
    pub robot_power_on: bool,
    pub emergency_stopped: bool,
    pub protective_stopped: bool,
    pub program_running: bool,
    pub program_paused: bool,
    pub robot_mode: i8,
    pub control_mode: u8,
    pub target_speed_fraction: f64,
    pub speed_scaling: f64,
    pub target_speed_fraction_limit: f64,
}

/// One joint of `JointData` (41 bytes).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[allow(missing_docs)]
pub struct JointState {
    pub q_actual: f64,
    pub q_target: f64,
    pub qd_actual: f64,
    pub i_actual: f32,
    pub v_actual: f32,
    pub t_motor: f32,
    pub t_micro: f32,
    pub joint_mode: u8,
}

/// `CartesianInfo` (sub-package 4), 3.2+ layout.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CartesianInfo {
    /// TCP pose x, y, z, rx, ry, rz.
    pub tcp: [f64; 6],
    /// TCP offset from the flange.
    pub tcp_offset: [f64; 6],
}

/// `MasterBoardData` (sub-package 3), the fields cellguard's simulator fills. It travels as a
/// [`SubPackage::Unknown`] with subtype 3 ([`MasterBoardData::to_sub_package`],
/// [`MasterBoardData::decode`]): the daemon does not read it, and python-urx does (its digital
/// I/O getters). Analog I/O, the IMMI (Euromap67) block and the reserved fields are zero.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MasterBoardData {
    /// Digital inputs: bits 0-7 standard, 8-15 configurable, 16-17 tool.
    pub digital_input_bits: u32,
    /// Digital outputs, the same bit layout.
    pub digital_output_bits: u32,
    /// Master board temperature, °C.
    pub temperature: f32,
    /// Robot voltage, V.
    pub robot_voltage_48v: f32,
    /// Robot current, A.
    pub robot_current: f32,
    /// Safety mode (the RTDE `safety_mode` values).
    pub safety_mode: u8,
    /// Reduced mode active.
    pub in_reduced_mode: bool,
}

/// `MasterBoardData`'s sub-package type.
pub const MASTER_BOARD_DATA: u8 = 3;

impl MasterBoardData {
    /// The sub-package in `layout`.
    pub fn to_sub_package(&self, layout: Layout) -> SubPackage {
        let mut d = Vec::with_capacity(layout.master_board_len() - 5);
        d.extend_from_slice(&self.digital_input_bits.to_be_bytes());
        d.extend_from_slice(&self.digital_output_bits.to_be_bytes());
        // Analog input ranges 0/1, inputs 0/1, output domains 0/1, outputs 0/1.
        d.extend_from_slice(&[0, 0]);
        d.extend_from_slice(&[0; 16]);
        d.extend_from_slice(&[0, 0]);
        d.extend_from_slice(&[0; 16]);
        for v in [
            self.temperature,
            self.robot_voltage_48v,
            self.robot_current,
            0.0, // master I/O current
        ] {
            d.extend_from_slice(&v.to_be_bytes());
        }
        d.push(self.safety_mode);
        d.push(u8::from(self.in_reduced_mode));
        d.push(0); // no IMMI (Euromap67) interface, so its block is absent
        d.extend_from_slice(&[0; 4]); // reserved (UR internal)
        if layout != Layout::V3_0 {
            // Operational mode selector and three-position enabling device inputs.
            d.extend_from_slice(&[0, 0]);
        }
        if layout == Layout::V3_5 {
            d.push(0); // reserved
        }
        SubPackage::Unknown {
            subtype: MASTER_BOARD_DATA,
            data: d,
        }
    }

    /// Reads the data of a subtype-3 sub-package (the bytes after its header) in `layout`; a
    /// present IMMI block is skipped.
    pub fn decode(data: &[u8], layout: Layout) -> Result<MasterBoardData, DecodeError> {
        let mut r = Reader {
            buf: data,
            pos: 0,
            what: "master board data",
        };
        let digital_input_bits = r.u32()?;
        let digital_output_bits = r.u32()?;
        r.bytes(2 + 16 + 2 + 16)?;
        let temperature = r.f32()?;
        let robot_voltage_48v = r.f32()?;
        let robot_current = r.f32()?;
        r.f32()?;
        let safety_mode = r.u8()?;
        let in_reduced_mode = r.bool()?;
        if r.bool()? {
            r.bytes(16)?;
        }
        r.bytes(4)?;
        // The mode selector and enabling device inputs (3.2+), a reserved byte (3.5+).
        r.bytes(match layout {
            Layout::V3_0 => 0,
            Layout::V3_2 => 2,
            Layout::V3_5 => 3,
        })?;
        Ok(MasterBoardData {
            digital_input_bits,
            digital_output_bits,
            temperature,
            robot_voltage_48v,
            robot_current,
            safety_mode,
            in_reduced_mode,
        })
    }
}

/// A robot-state sub-package.
#[derive(Debug, Clone, PartialEq)]
pub enum SubPackage {
    /// 0.
    RobotMode(RobotModeData),
    /// 1.
    Joint([JointState; 6]),
    /// 4.
    Cartesian(CartesianInfo),
    /// Anything else, kept raw.
    Unknown {
        /// Sub-package type.
        subtype: u8,
        /// Bytes after the 5-byte header.
        data: Vec<u8>,
    },
}

/// A robot message.
#[derive(Debug, Clone, PartialEq)]
pub enum RobotMessage {
    /// Version message.
    Version {
        /// Controller timestamp.
        timestamp: u64,
        /// Source id.
        source: i8,
        /// e.g. "URControl".
        project_name: String,
        /// Major version.
        major: u8,
        /// Minor version.
        minor: u8,
        /// Bugfix (svn revision).
        bugfix: i32,
        /// Build.
        build: i32,
        /// Build date text.
        build_date: String,
    },
    /// Text message (e.g. `textmsg`).
    Text {
        /// Controller timestamp.
        timestamp: u64,
        /// Source id.
        source: i8,
        /// The text.
        text: String,
    },
    /// A script syntax or runtime error.
    RuntimeException {
        /// Controller timestamp.
        timestamp: u64,
        /// Source id.
        source: i8,
        /// Script line.
        line: u32,
        /// Script column.
        column: u32,
        /// Error text.
        text: String,
    },
    /// Any other message type, kept raw.
    Other {
        /// Controller timestamp.
        timestamp: u64,
        /// Source id.
        source: i8,
        /// Message type.
        message_type: u8,
        /// Bytes after the message header.
        data: Vec<u8>,
    },
}

/// A primary/secondary package.
#[derive(Debug, Clone, PartialEq)]
pub enum Package {
    /// 16.
    RobotState(Vec<SubPackage>),
    /// 20.
    RobotMessage(RobotMessage),
    /// Any other type, kept raw.
    Other {
        /// Package type.
        kind: i8,
        /// Body after the 5-byte header.
        body: Vec<u8>,
    },
}

struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
    what: &'static str,
}

impl<'a> Reader<'a> {
    fn take<const N: usize>(&mut self) -> Result<[u8; N], DecodeError> {
        let end = self
            .pos
            .checked_add(N)
            .ok_or(DecodeError::Truncated(self.what))?;
        let bytes = self
            .buf
            .get(self.pos..end)
            .and_then(|b| <[u8; N]>::try_from(b).ok())
            .ok_or(DecodeError::Truncated(self.what))?;
        self.pos = end;
        Ok(bytes)
    }
    fn bytes(&mut self, n: usize) -> Result<&'a [u8], DecodeError> {
        let end = self
            .pos
            .checked_add(n)
            .ok_or(DecodeError::Truncated(self.what))?;
        let b = self
            .buf
            .get(self.pos..end)
            .ok_or(DecodeError::Truncated(self.what))?;
        self.pos = end;
        Ok(b)
    }
    fn rest(&mut self) -> &'a [u8] {
        let r = self.buf.get(self.pos..).unwrap_or(&[]);
        self.pos = self.buf.len();
        r
    }
    fn u8(&mut self) -> Result<u8, DecodeError> {
        self.take::<1>().map(|b| b[0])
    }
    fn i8(&mut self) -> Result<i8, DecodeError> {
        self.take::<1>().map(i8::from_be_bytes)
    }
    fn bool(&mut self) -> Result<bool, DecodeError> {
        self.u8().map(|b| b != 0)
    }
    fn u32(&mut self) -> Result<u32, DecodeError> {
        self.take().map(u32::from_be_bytes)
    }
    fn i32(&mut self) -> Result<i32, DecodeError> {
        self.take().map(i32::from_be_bytes)
    }
    fn u64(&mut self) -> Result<u64, DecodeError> {
        self.take().map(u64::from_be_bytes)
    }
    fn f32(&mut self) -> Result<f32, DecodeError> {
        self.take().map(f32::from_be_bytes)
    }
    fn f64(&mut self) -> Result<f64, DecodeError> {
        self.take().map(f64::from_be_bytes)
    }
    fn v6(&mut self) -> Result<[f64; 6], DecodeError> {
        let mut v = [0.0; 6];
        for x in &mut v {
            *x = self.f64()?;
        }
        Ok(v)
    }
}

impl Package {
    /// Splits one package off `buf` (3.5+ layout, every e-Series): `Ok(None)` when more bytes
    /// are needed.
    pub fn decode(buf: &[u8]) -> Result<Option<(Package, usize)>, DecodeError> {
        Package::decode_with(buf, Layout::V3_5)
    }

    /// Splits one package off `buf`, reading robot-state sub-packages in `layout`: `Ok(None)`
    /// when more bytes are needed. A sub-package shorter than the layout's is an error; a
    /// longer one is read as far as the layout goes (a newer controller may append fields).
    pub fn decode_with(
        buf: &[u8],
        layout: Layout,
    ) -> Result<Option<(Package, usize)>, DecodeError> {
        let (Some(len), Some(&kind)) = (buf.get(..4), buf.get(4)) else {
            return Ok(None);
        };
        let len = i32::from_be_bytes([len[0], len[1], len[2], len[3]]);
        let ulen = usize::try_from(len).map_err(|_| DecodeError::BadLength(len.into()))?;
        if !(5..=MAX_PACKAGE_LEN).contains(&ulen) {
            return Err(DecodeError::BadLength(len.into()));
        }
        let Some(body) = buf.get(5..ulen) else {
            return Ok(None);
        };
        let kind = kind as i8;
        let package = match kind {
            ROBOT_STATE => Package::RobotState(decode_state(body, layout)?),
            ROBOT_MESSAGE => Package::RobotMessage(decode_message(body)?),
            _ => Package::Other {
                kind,
                body: body.to_vec(),
            },
        };
        Ok(Some((package, ulen)))
    }

    /// Appends the encoded package (3.5+ layout).
    pub fn encode(&self, out: &mut Vec<u8>) {
        self.encode_with(Layout::V3_5, out);
    }

    /// Appends the encoded package, robot-state sub-packages in `layout` (fields the layout
    /// lacks are left out).
    pub fn encode_with(&self, layout: Layout, out: &mut Vec<u8>) {
        let start = out.len();
        out.extend_from_slice(&[0; 4]);
        match self {
            Package::RobotState(subs) => {
                out.push(ROBOT_STATE as u8);
                subs.iter().for_each(|s| encode_sub(s, layout, out));
            }
            Package::RobotMessage(m) => {
                out.push(ROBOT_MESSAGE as u8);
                encode_message(m, out);
            }
            Package::Other { kind, body } => {
                out.push(*kind as u8);
                out.extend_from_slice(body);
            }
        }
        let len = u32::try_from(out.len() - start).unwrap_or(u32::MAX);
        out[start..start + 4].copy_from_slice(&len.to_be_bytes());
    }
}

fn decode_state(body: &[u8], layout: Layout) -> Result<Vec<SubPackage>, DecodeError> {
    let mut subs = Vec::new();
    let mut rest = body;
    while !rest.is_empty() {
        let (Some(len), Some(&subtype)) = (rest.get(..4), rest.get(4)) else {
            return Err(DecodeError::Truncated("robot state sub-package header"));
        };
        let len = u32::from_be_bytes([len[0], len[1], len[2], len[3]]);
        let ulen = usize::try_from(len).unwrap_or(usize::MAX);
        if ulen < 5 || ulen > rest.len() {
            return Err(DecodeError::BadLength(len.into()));
        }
        let data = &rest[5..ulen];
        // Known sub-packages may carry extra trailing bytes in newer versions: read what we know.
        subs.push(match subtype {
            0 => SubPackage::RobotMode(decode_mode(data, layout)?),
            1 => SubPackage::Joint(decode_joints(data)?),
            4 => {
                let mut r = Reader {
                    buf: data,
                    pos: 0,
                    what: "cartesian info",
                };
                let tcp = r.v6()?;
                // The TCP offset exists from 3.2 on; older controllers end here.
                let tcp_offset = match layout {
                    Layout::V3_0 => [0.0; 6],
                    Layout::V3_2 | Layout::V3_5 => r.v6()?,
                };
                SubPackage::Cartesian(CartesianInfo { tcp, tcp_offset })
            }
            _ => SubPackage::Unknown {
                subtype,
                data: data.to_vec(),
            },
        });
        rest = &rest[ulen..];
    }
    Ok(subs)
}

fn decode_mode(data: &[u8], layout: Layout) -> Result<RobotModeData, DecodeError> {
    let mut r = Reader {
        buf: data,
        pos: 0,
        what: "robot mode data",
    };
    let mode = RobotModeData {
        timestamp: r.u64()?,
        real_robot_connected: r.bool()?,
        real_robot_enabled: r.bool()?,
        robot_power_on: r.bool()?,
        emergency_stopped: r.bool()?,
        protective_stopped: r.bool()?,
        program_running: r.bool()?,
        program_paused: r.bool()?,
        robot_mode: r.i8()?,
        control_mode: r.u8()?,
        target_speed_fraction: r.f64()?,
        speed_scaling: r.f64()?,
        target_speed_fraction_limit: match layout {
            Layout::V3_0 => 1.0,
            Layout::V3_2 | Layout::V3_5 => r.f64()?,
        },
    };
    if layout == Layout::V3_5 {
        // The reserved byte: without it this is not the 3.5+ layout.
        r.u8()?;
    }
    Ok(mode)
}

fn decode_joints(data: &[u8]) -> Result<[JointState; 6], DecodeError> {
    let mut r = Reader {
        buf: data,
        pos: 0,
        what: "joint data",
    };
    let mut joints = [JointState::default(); 6];
    for j in &mut joints {
        *j = JointState {
            q_actual: r.f64()?,
            q_target: r.f64()?,
            qd_actual: r.f64()?,
            i_actual: r.f32()?,
            v_actual: r.f32()?,
            t_motor: r.f32()?,
            t_micro: r.f32()?,
            joint_mode: r.u8()?,
        };
    }
    Ok(joints)
}

fn decode_message(body: &[u8]) -> Result<RobotMessage, DecodeError> {
    let mut r = Reader {
        buf: body,
        pos: 0,
        what: "robot message",
    };
    let timestamp = r.u64()?;
    let source = r.i8()?;
    let message_type = r.u8()?;
    let text = |b: &[u8]| String::from_utf8_lossy(b).into_owned();
    Ok(match message_type {
        message_type::VERSION => {
            let n = r.u8()?;
            let project_name = text(r.bytes(usize::from(n))?);
            RobotMessage::Version {
                timestamp,
                source,
                project_name,
                major: r.u8()?,
                minor: r.u8()?,
                bugfix: r.i32()?,
                build: r.i32()?,
                build_date: text(r.rest()),
            }
        }
        message_type::TEXT => RobotMessage::Text {
            timestamp,
            source,
            text: text(r.rest()),
        },
        message_type::RUNTIME_EXCEPTION => RobotMessage::RuntimeException {
            timestamp,
            source,
            line: r.u32()?,
            column: r.u32()?,
            text: text(r.rest()),
        },
        _ => RobotMessage::Other {
            timestamp,
            source,
            message_type,
            data: r.rest().to_vec(),
        },
    })
}

fn encode_sub(sub: &SubPackage, layout: Layout, out: &mut Vec<u8>) {
    let start = out.len();
    out.extend_from_slice(&[0; 4]);
    match sub {
        SubPackage::RobotMode(m) => {
            out.push(0);
            out.extend_from_slice(&m.timestamp.to_be_bytes());
            for b in [
                m.real_robot_connected,
                m.real_robot_enabled,
                m.robot_power_on,
                m.emergency_stopped,
                m.protective_stopped,
                m.program_running,
                m.program_paused,
            ] {
                out.push(u8::from(b));
            }
            out.push(m.robot_mode as u8);
            out.push(m.control_mode);
            for v in [m.target_speed_fraction, m.speed_scaling] {
                out.extend_from_slice(&v.to_be_bytes());
            }
            if layout != Layout::V3_0 {
                out.extend_from_slice(&m.target_speed_fraction_limit.to_be_bytes());
            }
            if layout == Layout::V3_5 {
                // The reserved byte of the 3.5+ layout (47 bytes in all).
                out.push(0);
            }
        }
        SubPackage::Joint(joints) => {
            out.push(1);
            for j in joints {
                for v in [j.q_actual, j.q_target, j.qd_actual] {
                    out.extend_from_slice(&v.to_be_bytes());
                }
                for v in [j.i_actual, j.v_actual, j.t_motor, j.t_micro] {
                    out.extend_from_slice(&v.to_be_bytes());
                }
                out.push(j.joint_mode);
            }
        }
        SubPackage::Cartesian(c) => {
            out.push(4);
            let offset: &[f64] = match layout {
                Layout::V3_0 => &[],
                Layout::V3_2 | Layout::V3_5 => &c.tcp_offset,
            };
            for v in c.tcp.iter().chain(offset) {
                out.extend_from_slice(&v.to_be_bytes());
            }
        }
        SubPackage::Unknown { subtype, data } => {
            out.push(*subtype);
            out.extend_from_slice(data);
        }
    }
    let len = u32::try_from(out.len() - start).unwrap_or(u32::MAX);
    out[start..start + 4].copy_from_slice(&len.to_be_bytes());
}

fn encode_message(m: &RobotMessage, out: &mut Vec<u8>) {
    let head = |out: &mut Vec<u8>, timestamp: u64, source: i8, kind: u8| {
        out.extend_from_slice(&timestamp.to_be_bytes());
        out.push(source as u8);
        out.push(kind);
    };
    match m {
        RobotMessage::Version {
            timestamp,
            source,
            project_name,
            major,
            minor,
            bugfix,
            build,
            build_date,
        } => {
            head(out, *timestamp, *source, message_type::VERSION);
            let name = &project_name.as_bytes()[..project_name.len().min(255)];
            out.push(name.len() as u8);
            out.extend_from_slice(name);
            out.push(*major);
            out.push(*minor);
            out.extend_from_slice(&bugfix.to_be_bytes());
            out.extend_from_slice(&build.to_be_bytes());
            out.extend_from_slice(build_date.as_bytes());
        }
        RobotMessage::Text {
            timestamp,
            source,
            text,
        } => {
            head(out, *timestamp, *source, message_type::TEXT);
            out.extend_from_slice(text.as_bytes());
        }
        RobotMessage::RuntimeException {
            timestamp,
            source,
            line,
            column,
            text,
        } => {
            head(out, *timestamp, *source, message_type::RUNTIME_EXCEPTION);
            out.extend_from_slice(&line.to_be_bytes());
            out.extend_from_slice(&column.to_be_bytes());
            out.extend_from_slice(text.as_bytes());
        }
        RobotMessage::Other {
            timestamp,
            source,
            message_type,
            data,
        } => {
            head(out, *timestamp, *source, *message_type);
            out.extend_from_slice(data);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn round_trip(p: &Package) -> Vec<u8> {
        let mut out = Vec::new();
        p.encode(&mut out);
        let (back, used) = Package::decode(&out).unwrap().unwrap();
        assert_eq!(used, out.len());
        assert_eq!(&back, p);
        out
    }

    #[test]
    fn robot_state_fixture_sizes() {
        let mode = RobotModeData {
            robot_mode: 7,
            robot_power_on: true,
            speed_scaling: 0.5,
            ..Default::default()
        };
        let p = Package::RobotState(vec![
            SubPackage::RobotMode(mode),
            SubPackage::Joint(
                [JointState {
                    q_actual: 1.0,
                    joint_mode: 253,
                    ..Default::default()
                }; 6],
            ),
            SubPackage::Cartesian(CartesianInfo {
                tcp: [0.1, 0.2, 0.3, 0.0, 3.0, 0.0],
                tcp_offset: [0.0; 6],
            }),
            SubPackage::Unknown {
                subtype: 9,
                data: vec![1, 2, 3],
            },
        ]);
        let out = round_trip(&p);
        // 5 header + 47 mode + 251 joint + 101 cartesian + 8 unknown.
        assert_eq!(out.len(), 5 + 47 + 251 + 101 + 8);
        assert_eq!(&out[..5], &[0, 0, 1, 156, 16]);
        assert_eq!(&out[5..10], &[0, 0, 0, 47, 0]);
        assert_eq!(
            out[5 + 5 + 8 + 7],
            7,
            "robot_mode after timestamp and seven flags"
        );
    }

    fn state(limit: f64, tcp_offset: [f64; 6]) -> Package {
        Package::RobotState(vec![
            SubPackage::RobotMode(RobotModeData {
                timestamp: 123_456,
                real_robot_connected: true,
                real_robot_enabled: true,
                robot_power_on: true,
                program_running: true,
                robot_mode: 7,
                control_mode: 1,
                target_speed_fraction: 0.25,
                speed_scaling: 0.5,
                target_speed_fraction_limit: limit,
                ..Default::default()
            }),
            SubPackage::Cartesian(CartesianInfo {
                tcp: [0.1, 0.2, 0.3, 0.0, 3.0, 0.0],
                tcp_offset,
            }),
        ])
    }

    #[test]
    fn each_layout_has_its_sizes_and_round_trips() {
        let offset = [0.0, 0.0, 0.15, 0.0, 0.0, 0.0];
        for (layout, mode_len, cart_len) in [
            (Layout::V3_0, 38, 53),
            (Layout::V3_2, 46, 101),
            (Layout::V3_5, 47, 101),
        ] {
            assert_eq!(layout.robot_mode_len(), mode_len);
            assert_eq!(layout.cartesian_len(), cart_len);
            assert_eq!(Layout::from_robot_mode_len(mode_len), Some(layout));
            // 3.0-3.1 carry neither the limit nor the TCP offset: they decode as 1.0 and zero.
            let p = if layout == Layout::V3_0 {
                state(1.0, [0.0; 6])
            } else {
                state(0.75, offset)
            };
            let mut out = Vec::new();
            p.encode_with(layout, &mut out);
            assert_eq!(out.len(), 5 + mode_len + cart_len, "{layout:?}");
            assert_eq!(&out[5..10], &[0, 0, 0, mode_len as u8, 0], "{layout:?}");
            assert_eq!(
                &out[5 + mode_len..10 + mode_len],
                &[0, 0, 0, cart_len as u8, 4],
                "{layout:?}"
            );
            // program_running, the sixth flag after the timestamp.
            assert_eq!(out[5 + 5 + 8 + 5], 1, "{layout:?}");
            let (back, used) = Package::decode_with(&out, layout).unwrap().unwrap();
            assert_eq!(used, out.len());
            assert_eq!(back, p, "{layout:?}");
        }
        assert_eq!(Layout::from_robot_mode_len(41), None);
    }

    #[test]
    fn master_board_data_has_each_layouts_length_and_round_trips() {
        let m = MasterBoardData {
            digital_input_bits: 0b10_0000_0001_0000_1000,
            digital_output_bits: 0b101,
            temperature: 35.0,
            robot_voltage_48v: 48.0,
            robot_current: 1.5,
            safety_mode: 1,
            in_reduced_mode: true,
        };
        for layout in Layout::ALL {
            let sub = m.to_sub_package(layout);
            let p = Package::RobotState(vec![sub.clone()]);
            let mut out = Vec::new();
            p.encode_with(layout, &mut out);
            assert_eq!(out.len(), 5 + layout.master_board_len(), "{layout:?}");
            // python-urx reads the two words as big-endian int32 right after the header.
            assert_eq!(&out[10..14], &m.digital_input_bits.to_be_bytes());
            let (back, _) = Package::decode_with(&out, layout).unwrap().unwrap();
            assert_eq!(back, p);
            let SubPackage::Unknown { subtype: 3, data } = sub else {
                panic!("not a raw subtype 3");
            };
            assert_eq!(MasterBoardData::decode(&data, layout), Ok(m), "{layout:?}");
            if layout != Layout::V3_0 {
                assert!(MasterBoardData::decode(&data[..data.len() - 1], layout).is_err());
            }
        }
    }

    #[test]
    fn layouts_follow_the_controller_version() {
        for ((major, minor), layout) in [
            ((3, 0), Some(Layout::V3_0)),
            ((3, 1), Some(Layout::V3_0)),
            ((3, 2), Some(Layout::V3_2)),
            ((3, 4), Some(Layout::V3_2)),
            ((3, 5), Some(Layout::V3_5)),
            ((3, 15), Some(Layout::V3_5)),
            ((5, 0), Some(Layout::V3_5)),
            ((5, 11), Some(Layout::V3_5)),
            ((10, 1), Some(Layout::V3_5)),
            ((1, 8), None),
            ((2, 0), None),
        ] {
            assert_eq!(Layout::for_version(major, minor), layout, "{major}.{minor}");
        }
    }

    #[test]
    fn an_older_layout_is_truncated_for_a_newer_decoder_and_a_newer_one_reads_as_older() {
        let p = state(1.0, [0.0; 6]);
        let mut v30 = Vec::new();
        p.encode_with(Layout::V3_0, &mut v30);
        for newer in [Layout::V3_2, Layout::V3_5] {
            assert_eq!(
                Package::decode_with(&v30, newer),
                Err(DecodeError::Truncated("robot mode data")),
                "{newer:?}"
            );
        }
        // The default decoder is the 3.5+ one, as before layouts existed.
        assert!(Package::decode(&v30).is_err());
        let mut v32 = Vec::new();
        p.encode_with(Layout::V3_2, &mut v32);
        assert_eq!(
            Package::decode(&v32),
            Err(DecodeError::Truncated("robot mode data")),
            "46 bytes lack the 3.5+ reserved byte"
        );
        // Extra trailing bytes (a newer controller's fields) are skipped, not an error.
        let p = state(0.5, [0.0, 0.0, 0.1, 0.0, 0.0, 0.0]);
        let mut v35 = Vec::new();
        p.encode_with(Layout::V3_5, &mut v35);
        let Package::RobotState(subs) =
            Package::decode_with(&v35, Layout::V3_0).unwrap().unwrap().0
        else {
            panic!("not a robot state");
        };
        let SubPackage::RobotMode(m) = &subs[0] else {
            panic!("no robot mode");
        };
        assert_eq!((m.speed_scaling, m.target_speed_fraction_limit), (0.5, 1.0));
        assert_eq!(
            Package::decode_with(&v35, Layout::V3_2).unwrap().unwrap().0,
            p
        );
    }

    #[test]
    fn messages_round_trip() {
        round_trip(&Package::RobotMessage(RobotMessage::Version {
            timestamp: 1,
            source: -2,
            project_name: "URControl".into(),
            major: 5,
            minor: 11,
            bugfix: 0,
            build: 108249,
            build_date: "13-12-2026, 10:00:00".into(),
        }));
        let out = round_trip(&Package::RobotMessage(RobotMessage::RuntimeException {
            timestamp: 5,
            source: -2,
            line: 3,
            column: 7,
            text: "compile_error_name_not_found:fly:".into(),
        }));
        assert_eq!(&out[13..15], &[0xfe, 10]);
        round_trip(&Package::RobotMessage(RobotMessage::Text {
            timestamp: 0,
            source: 1,
            text: "hi".into(),
        }));
        round_trip(&Package::Other {
            kind: 25,
            body: vec![9, 9],
        });
    }

    #[test]
    fn truncated_and_bad_lengths() {
        assert_eq!(
            Package::decode(&[0, 0, 0, 3, 16]),
            Err(DecodeError::BadLength(3))
        );
        assert_eq!(Package::decode(&[0, 0, 0, 9, 16]), Ok(None));
        assert!(Package::decode(&[0, 0, 0, 10, 16, 0, 0, 0, 5, 0]).is_err());
    }

    proptest! {
        #[test]
        fn decode_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..400)) {
            let _ = Package::decode(&bytes);
            let mut framed = ((bytes.len() + 5) as u32).to_be_bytes().to_vec();
            framed.push(16);
            framed.extend_from_slice(&bytes);
            let _ = Package::decode(&framed);
            for layout in Layout::ALL {
                let _ = Package::decode_with(&framed, layout);
            }
            framed[4] = 20;
            let _ = Package::decode(&framed);
            for layout in Layout::ALL {
                let _ = MasterBoardData::decode(&bytes, layout);
            }
        }

        #[test]
        fn every_layout_round_trips(
            running in any::<bool>(),
            mode in -1i8..=9,
            fraction in 0.0f64..=1.0,
            limit in 0.0f64..=1.0,
            tcp in proptest::array::uniform6(-2.0f64..2.0),
            offset in proptest::array::uniform6(-0.5f64..0.5),
            layout in proptest::sample::select(Layout::ALL.to_vec()),
        ) {
            let (limit, offset) = if layout == Layout::V3_0 { (1.0, [0.0; 6]) } else { (limit, offset) };
            let p = Package::RobotState(vec![
                SubPackage::RobotMode(RobotModeData {
                    program_running: running,
                    robot_mode: mode,
                    target_speed_fraction: fraction,
                    target_speed_fraction_limit: limit,
                    ..Default::default()
                }),
                SubPackage::Cartesian(CartesianInfo { tcp, tcp_offset: offset }),
            ]);
            let mut out = Vec::new();
            p.encode_with(layout, &mut out);
            prop_assert_eq!(out.len(), 5 + layout.robot_mode_len() + layout.cartesian_len());
            let (back, used) = Package::decode_with(&out, layout).unwrap().unwrap();
            prop_assert_eq!(used, out.len());
            prop_assert_eq!(back, p);
        }
    }
}
