//! Primary/secondary interface codec (TCP 30001/30002): robot state packages with the robot
//! mode, joint and cartesian sub-packages, and robot messages (version, text, runtime
//! exception) (`ur-protocols.md` §3.2).
//!
//! Framing: `int32 length` (including itself) + `int8 type` + body. Unknown package types and
//! unknown sub-packages are kept as raw bytes rather than rejected, as URCL's parser does, so a
//! newer controller never breaks the decoder. Decoding never panics.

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

/// `RobotModeData` (sub-package 0), 3.5+ layout (47 bytes with the header).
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
    /// Splits one package off `buf`: `Ok(None)` when more bytes are needed.
    pub fn decode(buf: &[u8]) -> Result<Option<(Package, usize)>, DecodeError> {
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
            ROBOT_STATE => Package::RobotState(decode_state(body)?),
            ROBOT_MESSAGE => Package::RobotMessage(decode_message(body)?),
            _ => Package::Other {
                kind,
                body: body.to_vec(),
            },
        };
        Ok(Some((package, ulen)))
    }

    /// Appends the encoded package.
    pub fn encode(&self, out: &mut Vec<u8>) {
        let start = out.len();
        out.extend_from_slice(&[0; 4]);
        match self {
            Package::RobotState(subs) => {
                out.push(ROBOT_STATE as u8);
                subs.iter().for_each(|s| encode_sub(s, out));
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

fn decode_state(body: &[u8]) -> Result<Vec<SubPackage>, DecodeError> {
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
            0 => SubPackage::RobotMode(decode_mode(data)?),
            1 => SubPackage::Joint(decode_joints(data)?),
            4 => {
                let mut r = Reader {
                    buf: data,
                    pos: 0,
                    what: "cartesian info",
                };
                let tcp = r.v6()?;
                // The TCP offset exists from 3.2 on; older controllers end here.
                let tcp_offset = if r.buf.len() >= 96 { r.v6()? } else { [0.0; 6] };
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

fn decode_mode(data: &[u8]) -> Result<RobotModeData, DecodeError> {
    let mut r = Reader {
        buf: data,
        pos: 0,
        what: "robot mode data",
    };
    Ok(RobotModeData {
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
        target_speed_fraction_limit: r.f64()?,
    })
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

fn encode_sub(sub: &SubPackage, out: &mut Vec<u8>) {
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
            for v in [
                m.target_speed_fraction,
                m.speed_scaling,
                m.target_speed_fraction_limit,
            ] {
                out.extend_from_slice(&v.to_be_bytes());
            }
            // The reserved byte of the 3.5+ layout (47 bytes in all).
            out.push(0);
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
            for v in c.tcp.iter().chain(&c.tcp_offset) {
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
            framed[4] = 20;
            let _ = Package::decode(&framed);
        }
    }
}
