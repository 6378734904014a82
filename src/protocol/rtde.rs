//! RTDE codec (TCP 30004): package framing, setup, data packages, text messages; protocol versions 1 and 2.
//!
//! Sans-IO: [`decode_frame`] splits a byte stream into packages (`Ok(None)` = need more bytes),
//! [`ClientMessage`] and [`ServerMessage`] give each direction its typed payloads (the same type
//! byte means different payloads per direction and per protocol version, `ur-protocols.md` §1.3),
//! and [`decode_values`] / [`encode_values`] turn a data package's payload into the fields of its
//! recipe. The field table ([`output_type`], [`input_type`]) carries the real UR types of §1.6:
//! `ur-rtde` decodes data with its own table, so a wrong type silently shifts every later field.
//! Decoding never panics: every length is checked before it is read.

use std::fmt;

/// Largest package the codec accepts (the `uint16` size field bounds it anyway).
pub const MAX_PACKAGE_LEN: usize = u16::MAX as usize;
/// Header length: `uint16 size` + `uint8 type`.
pub const HEADER_LEN: usize = 3;
/// The name list of a setup request is limited to this many bytes by the controller.
pub const MAX_NAME_LIST_LEN: usize = 2048;

/// Package type bytes (`ur-protocols.md` §1.2).
pub mod kind {
    /// `V`: request protocol version.
    pub const REQUEST_PROTOCOL_VERSION: u8 = b'V';
    /// `v`: get URControl version.
    pub const GET_URCONTROL_VERSION: u8 = b'v';
    /// `M`: text message.
    pub const TEXT_MESSAGE: u8 = b'M';
    /// `U`: data package.
    pub const DATA_PACKAGE: u8 = b'U';
    /// `O`: control package setup outputs.
    pub const SETUP_OUTPUTS: u8 = b'O';
    /// `I`: control package setup inputs.
    pub const SETUP_INPUTS: u8 = b'I';
    /// `S`: control package start.
    pub const START: u8 = b'S';
    /// `P`: control package pause.
    pub const PAUSE: u8 = b'P';
}

/// Why a byte string is not a valid RTDE package.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// The size field is smaller than the header.
    #[error("package size {0} is smaller than the 3-byte header")]
    BadSize(u16),
    /// The type byte is not an RTDE package type.
    #[error("unknown package type 0x{0:02x}")]
    UnknownPackageType(u8),
    /// The payload is shorter or longer than its package type requires.
    #[error("package 0x{kind:02x} has a {len}-byte payload, expected {expected}")]
    BadPayload {
        /// Package type byte.
        kind: u8,
        /// Payload length seen.
        len: usize,
        /// What was expected, in words.
        expected: &'static str,
    },
    /// A name or type list is not ASCII text.
    #[error("package 0x{0:02x} holds text that is not ASCII")]
    NotAscii(u8),
    /// A type name in a setup reply is not an RTDE type.
    #[error("unknown RTDE type name {0:?}")]
    UnknownTypeName(String),
    /// A data package payload does not match its recipe.
    #[error("data payload is {len} bytes, the recipe needs {expected}")]
    RecipeMismatch {
        /// Payload length seen.
        len: usize,
        /// Length the recipe implies.
        expected: usize,
    },
}

/// Why a message cannot be encoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EncodeError {
    /// The package would exceed the 16-bit size field.
    #[error("package of {0} bytes exceeds the 65535-byte limit")]
    TooLong(usize),
    /// A text field exceeds 255 bytes (text messages use 8-bit lengths).
    #[error("text field of {0} bytes exceeds 255 bytes")]
    TextTooLong(usize),
    /// A value does not have the type its recipe slot requires.
    #[error("value {index} has the wrong type for the recipe")]
    ValueType {
        /// Index in the recipe.
        index: usize,
    },
    /// The number of values differs from the recipe length.
    #[error("{got} values for a recipe of {expected} fields")]
    ValueCount {
        /// Values given.
        got: usize,
        /// Recipe length.
        expected: usize,
    },
}

/// One package split off the stream: its type byte and payload.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Frame<'a> {
    /// Package type byte.
    pub kind: u8,
    /// Payload (after the 3-byte header).
    pub payload: &'a [u8],
}

/// Splits the first package off `buf`: `Ok(None)` when more bytes are needed, otherwise the
/// frame and the number of bytes it occupies.
pub fn decode_frame(buf: &[u8]) -> Result<Option<(Frame<'_>, usize)>, DecodeError> {
    if buf.len() < HEADER_LEN {
        return Ok(None);
    }
    let size = u16::from_be_bytes([buf[0], buf[1]]);
    if usize::from(size) < HEADER_LEN {
        return Err(DecodeError::BadSize(size));
    }
    let size = usize::from(size);
    if buf.len() < size {
        return Ok(None);
    }
    Ok(Some((
        Frame {
            kind: buf[2],
            payload: &buf[HEADER_LEN..size],
        },
        size,
    )))
}

/// Appends one package (header + payload) to `out`.
pub fn encode_frame(kind: u8, payload: &[u8], out: &mut Vec<u8>) -> Result<(), EncodeError> {
    let size = payload.len() + HEADER_LEN;
    let size16 = u16::try_from(size).map_err(|_| EncodeError::TooLong(size))?;
    out.extend_from_slice(&size16.to_be_bytes());
    out.push(kind);
    out.extend_from_slice(payload);
    Ok(())
}

/// RTDE field types (`ur-protocols.md` §1.4), plus the two failure markers of setup replies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum RtdeType {
    /// `BOOL`, 1 byte.
    Bool,
    /// `UINT8`.
    Uint8,
    /// `UINT32`.
    Uint32,
    /// `UINT64`.
    Uint64,
    /// `INT32`.
    Int32,
    /// `DOUBLE`.
    Double,
    /// `VECTOR3D`: 3 doubles.
    Vector3d,
    /// `VECTOR6D`: 6 doubles.
    Vector6d,
    /// `VECTOR6INT32`: 6 int32.
    Vector6Int32,
    /// `VECTOR6UINT32`: 6 uint32.
    Vector6Uint32,
    /// `NOT_FOUND`: the name is unknown (setup replies only).
    NotFound,
    /// `IN_USE`: the input is owned by another client (setup replies only).
    InUse,
}

impl RtdeType {
    /// The wire name.
    pub fn as_str(self) -> &'static str {
        match self {
            RtdeType::Bool => "BOOL",
            RtdeType::Uint8 => "UINT8",
            RtdeType::Uint32 => "UINT32",
            RtdeType::Uint64 => "UINT64",
            RtdeType::Int32 => "INT32",
            RtdeType::Double => "DOUBLE",
            RtdeType::Vector3d => "VECTOR3D",
            RtdeType::Vector6d => "VECTOR6D",
            RtdeType::Vector6Int32 => "VECTOR6INT32",
            RtdeType::Vector6Uint32 => "VECTOR6UINT32",
            RtdeType::NotFound => "NOT_FOUND",
            RtdeType::InUse => "IN_USE",
        }
    }

    /// Parses a wire name.
    pub fn parse(name: &str) -> Option<RtdeType> {
        Some(match name {
            "BOOL" => RtdeType::Bool,
            "UINT8" => RtdeType::Uint8,
            "UINT32" => RtdeType::Uint32,
            "UINT64" => RtdeType::Uint64,
            "INT32" => RtdeType::Int32,
            "DOUBLE" => RtdeType::Double,
            "VECTOR3D" => RtdeType::Vector3d,
            "VECTOR6D" => RtdeType::Vector6d,
            "VECTOR6INT32" => RtdeType::Vector6Int32,
            "VECTOR6UINT32" => RtdeType::Vector6Uint32,
            "NOT_FOUND" => RtdeType::NotFound,
            "IN_USE" => RtdeType::InUse,
            _ => return None,
        })
    }

    /// Encoded size in bytes (0 for the failure markers, which never appear in data).
    pub fn size(self) -> usize {
        match self {
            RtdeType::Bool | RtdeType::Uint8 => 1,
            RtdeType::Uint32 | RtdeType::Int32 => 4,
            RtdeType::Uint64 | RtdeType::Double => 8,
            RtdeType::Vector3d => 24,
            RtdeType::Vector6d => 48,
            RtdeType::Vector6Int32 | RtdeType::Vector6Uint32 => 24,
            RtdeType::NotFound | RtdeType::InUse => 0,
        }
    }

    /// Whether this is a real data type (not `NOT_FOUND` / `IN_USE`).
    pub fn is_data(self) -> bool {
        !matches!(self, RtdeType::NotFound | RtdeType::InUse)
    }
}

impl fmt::Display for RtdeType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// One field value of a data package.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Value {
    /// `BOOL`.
    Bool(bool),
    /// `UINT8`.
    Uint8(u8),
    /// `UINT32`.
    Uint32(u32),
    /// `UINT64`.
    Uint64(u64),
    /// `INT32`.
    Int32(i32),
    /// `DOUBLE`.
    Double(f64),
    /// `VECTOR3D`.
    Vector3d([f64; 3]),
    /// `VECTOR6D`.
    Vector6d([f64; 6]),
    /// `VECTOR6INT32`.
    Vector6Int32([i32; 6]),
    /// `VECTOR6UINT32`.
    Vector6Uint32([u32; 6]),
}

impl Value {
    /// The RTDE type of this value.
    pub fn rtde_type(&self) -> RtdeType {
        match self {
            Value::Bool(_) => RtdeType::Bool,
            Value::Uint8(_) => RtdeType::Uint8,
            Value::Uint32(_) => RtdeType::Uint32,
            Value::Uint64(_) => RtdeType::Uint64,
            Value::Int32(_) => RtdeType::Int32,
            Value::Double(_) => RtdeType::Double,
            Value::Vector3d(_) => RtdeType::Vector3d,
            Value::Vector6d(_) => RtdeType::Vector6d,
            Value::Vector6Int32(_) => RtdeType::Vector6Int32,
            Value::Vector6Uint32(_) => RtdeType::Vector6Uint32,
        }
    }

    /// The zero value of a data type (`None` for the failure markers).
    pub fn zero(ty: RtdeType) -> Option<Value> {
        Some(match ty {
            RtdeType::Bool => Value::Bool(false),
            RtdeType::Uint8 => Value::Uint8(0),
            RtdeType::Uint32 => Value::Uint32(0),
            RtdeType::Uint64 => Value::Uint64(0),
            RtdeType::Int32 => Value::Int32(0),
            RtdeType::Double => Value::Double(0.0),
            RtdeType::Vector3d => Value::Vector3d([0.0; 3]),
            RtdeType::Vector6d => Value::Vector6d([0.0; 6]),
            RtdeType::Vector6Int32 => Value::Vector6Int32([0; 6]),
            RtdeType::Vector6Uint32 => Value::Vector6Uint32([0; 6]),
            RtdeType::NotFound | RtdeType::InUse => return None,
        })
    }

    /// The value as a double, for scalar numeric types.
    pub fn as_f64(&self) -> Option<f64> {
        match *self {
            Value::Bool(b) => Some(f64::from(u8::from(b))),
            Value::Uint8(v) => Some(f64::from(v)),
            Value::Uint32(v) => Some(f64::from(v)),
            Value::Uint64(v) => Some(v as f64),
            Value::Int32(v) => Some(f64::from(v)),
            Value::Double(v) => Some(v),
            _ => None,
        }
    }

    /// Appends the big-endian encoding.
    pub fn encode(&self, out: &mut Vec<u8>) {
        match *self {
            Value::Bool(b) => out.push(u8::from(b)),
            Value::Uint8(v) => out.push(v),
            Value::Uint32(v) => out.extend_from_slice(&v.to_be_bytes()),
            Value::Uint64(v) => out.extend_from_slice(&v.to_be_bytes()),
            Value::Int32(v) => out.extend_from_slice(&v.to_be_bytes()),
            Value::Double(v) => out.extend_from_slice(&v.to_be_bytes()),
            Value::Vector3d(v) => v
                .iter()
                .for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
            Value::Vector6d(v) => v
                .iter()
                .for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
            Value::Vector6Int32(v) => v
                .iter()
                .for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
            Value::Vector6Uint32(v) => v
                .iter()
                .for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
        }
    }
}

/// A cursor over a payload; every read is bounds-checked.
struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    fn new(buf: &'a [u8]) -> Self {
        Reader { buf, pos: 0 }
    }
    fn take<const N: usize>(&mut self) -> Option<[u8; N]> {
        let end = self.pos.checked_add(N)?;
        let bytes: [u8; N] = self.buf.get(self.pos..end)?.try_into().ok()?;
        self.pos = end;
        Some(bytes)
    }
    fn bytes(&mut self, n: usize) -> Option<&'a [u8]> {
        let end = self.pos.checked_add(n)?;
        let bytes = self.buf.get(self.pos..end)?;
        self.pos = end;
        Some(bytes)
    }
    fn rest(&mut self) -> &'a [u8] {
        let rest = self.buf.get(self.pos..).unwrap_or(&[]);
        self.pos = self.buf.len();
        rest
    }
    fn remaining(&self) -> usize {
        self.buf.len().saturating_sub(self.pos)
    }
    fn u8(&mut self) -> Option<u8> {
        self.take::<1>().map(|b| b[0])
    }
    fn u32(&mut self) -> Option<u32> {
        self.take().map(u32::from_be_bytes)
    }
    fn i32(&mut self) -> Option<i32> {
        self.take().map(i32::from_be_bytes)
    }
    fn u64(&mut self) -> Option<u64> {
        self.take().map(u64::from_be_bytes)
    }
    fn f64(&mut self) -> Option<f64> {
        self.take().map(f64::from_be_bytes)
    }
}

/// Decodes a data payload (after any recipe id byte) into values of the recipe's types.
/// The payload must match the recipe exactly.
pub fn decode_values(types: &[RtdeType], payload: &[u8]) -> Result<Vec<Value>, DecodeError> {
    let expected: usize = types.iter().map(|t| t.size()).sum();
    if payload.len() != expected || types.iter().any(|t| !t.is_data()) {
        return Err(DecodeError::RecipeMismatch {
            len: payload.len(),
            expected,
        });
    }
    let mut r = Reader::new(payload);
    let mismatch = DecodeError::RecipeMismatch {
        len: payload.len(),
        expected,
    };
    let mut values = Vec::with_capacity(types.len());
    for ty in types {
        let value = match ty {
            RtdeType::Bool => r.u8().map(|b| Value::Bool(b != 0)),
            RtdeType::Uint8 => r.u8().map(Value::Uint8),
            RtdeType::Uint32 => r.u32().map(Value::Uint32),
            RtdeType::Uint64 => r.u64().map(Value::Uint64),
            RtdeType::Int32 => r.i32().map(Value::Int32),
            RtdeType::Double => r.f64().map(Value::Double),
            RtdeType::Vector3d => read_array::<3, f64>(&mut r, Reader::f64).map(Value::Vector3d),
            RtdeType::Vector6d => read_array::<6, f64>(&mut r, Reader::f64).map(Value::Vector6d),
            RtdeType::Vector6Int32 => {
                read_array::<6, i32>(&mut r, Reader::i32).map(Value::Vector6Int32)
            }
            RtdeType::Vector6Uint32 => {
                read_array::<6, u32>(&mut r, Reader::u32).map(Value::Vector6Uint32)
            }
            RtdeType::NotFound | RtdeType::InUse => None,
        };
        values.push(value.ok_or_else(|| mismatch.clone())?);
    }
    Ok(values)
}

fn read_array<'a, const N: usize, T: Copy + Default>(
    r: &mut Reader<'a>,
    read: fn(&mut Reader<'a>) -> Option<T>,
) -> Option<[T; N]> {
    let mut out = [T::default(); N];
    for slot in &mut out {
        *slot = read(r)?;
    }
    Some(out)
}

/// Encodes values that must match `types` one to one.
pub fn encode_values(
    types: &[RtdeType],
    values: &[Value],
    out: &mut Vec<u8>,
) -> Result<(), EncodeError> {
    if types.len() != values.len() {
        return Err(EncodeError::ValueCount {
            got: values.len(),
            expected: types.len(),
        });
    }
    for (index, (ty, value)) in types.iter().zip(values).enumerate() {
        if value.rtde_type() != *ty {
            return Err(EncodeError::ValueType { index });
        }
        value.encode(out);
    }
    Ok(())
}

/// Text message severity (`ur-protocols.md` §1.3).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MessageLevel {
    /// 0.
    Exception,
    /// 1.
    Error,
    /// 2.
    Warning,
    /// 3.
    Info,
    /// Any other byte, kept so that decoding never loses information.
    Other(u8),
}

impl MessageLevel {
    /// The wire byte.
    pub fn to_u8(self) -> u8 {
        match self {
            MessageLevel::Exception => 0,
            MessageLevel::Error => 1,
            MessageLevel::Warning => 2,
            MessageLevel::Info => 3,
            MessageLevel::Other(b) => b,
        }
    }
    /// From the wire byte.
    pub fn from_u8(b: u8) -> Self {
        match b {
            0 => MessageLevel::Exception,
            1 => MessageLevel::Error,
            2 => MessageLevel::Warning,
            3 => MessageLevel::Info,
            b => MessageLevel::Other(b),
        }
    }
}

/// An `M` package. Protocol v1 carries only level and message (`source` is then empty).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TextMessage {
    /// Message text.
    pub message: String,
    /// Source name (v2 only).
    pub source: String,
    /// Severity.
    pub level: MessageLevel,
}

impl TextMessage {
    fn decode(payload: &[u8], version: u16) -> Result<Self, DecodeError> {
        let bad = DecodeError::BadPayload {
            kind: kind::TEXT_MESSAGE,
            len: payload.len(),
            expected: "a text message",
        };
        let mut r = Reader::new(payload);
        if version >= 2 {
            let len = usize::from(r.u8().ok_or(bad.clone())?);
            let message = lossy(r.bytes(len).ok_or(bad.clone())?);
            let len = usize::from(r.u8().ok_or(bad.clone())?);
            let source = lossy(r.bytes(len).ok_or(bad.clone())?);
            let level = MessageLevel::from_u8(r.u8().ok_or(bad.clone())?);
            if r.remaining() != 0 {
                return Err(bad);
            }
            Ok(TextMessage {
                message,
                source,
                level,
            })
        } else {
            let level = MessageLevel::from_u8(r.u8().ok_or(bad)?);
            Ok(TextMessage {
                message: lossy(r.rest()),
                source: String::new(),
                level,
            })
        }
    }

    fn encode_payload(&self, version: u16, out: &mut Vec<u8>) -> Result<(), EncodeError> {
        if version >= 2 {
            for text in [&self.message, &self.source] {
                let len =
                    u8::try_from(text.len()).map_err(|_| EncodeError::TextTooLong(text.len()))?;
                out.push(len);
                out.extend_from_slice(text.as_bytes());
            }
            out.push(self.level.to_u8());
        } else {
            out.push(self.level.to_u8());
            out.extend_from_slice(self.message.as_bytes());
        }
        Ok(())
    }
}

fn lossy(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

fn ascii(kind: u8, bytes: &[u8]) -> Result<&str, DecodeError> {
    if !bytes.is_ascii() {
        return Err(DecodeError::NotAscii(kind));
    }
    std::str::from_utf8(bytes).map_err(|_| DecodeError::NotAscii(kind))
}

/// Splits a comma-separated name list, dropping empty names (ur-rtde ends every list with a
/// trailing comma, `ur-protocols.md` §1.3).
pub fn split_names(list: &str) -> Vec<String> {
    list.split(',')
        .map(str::trim)
        .filter(|n| !n.is_empty())
        .map(str::to_owned)
        .collect()
}

fn parse_types(kind: u8, bytes: &[u8]) -> Result<Vec<RtdeType>, DecodeError> {
    let text = ascii(kind, bytes)?;
    split_names(text)
        .into_iter()
        .map(|t| RtdeType::parse(&t).ok_or(DecodeError::UnknownTypeName(t)))
        .collect()
}

fn join_types(types: &[RtdeType]) -> String {
    types
        .iter()
        .map(|t| t.as_str())
        .collect::<Vec<_>>()
        .join(",")
}

/// A package sent by a client to the controller.
#[derive(Debug, Clone, PartialEq)]
pub enum ClientMessage {
    /// `V`: the protocol version the client wants.
    RequestProtocolVersion(u16),
    /// `v`.
    GetUrcontrolVersion,
    /// `O`: output recipe; `frequency` is present in protocol v2 only.
    SetupOutputs {
        /// Requested output frequency in Hz (v2).
        frequency: Option<f64>,
        /// Field names, empty names dropped.
        names: Vec<String>,
    },
    /// `I`: input recipe.
    SetupInputs {
        /// Field names, empty names dropped.
        names: Vec<String>,
    },
    /// `S`.
    Start,
    /// `P`.
    Pause,
    /// `U`: input data for a recipe; decode `payload` with [`decode_values`].
    Data {
        /// Input recipe id.
        recipe_id: u8,
        /// Field bytes after the recipe id.
        payload: Vec<u8>,
    },
    /// `M`.
    Text(TextMessage),
}

impl ClientMessage {
    /// Decodes one client package; `version` is the protocol version negotiated so far (1
    /// before a `V` was accepted).
    pub fn decode(frame: Frame<'_>, version: u16) -> Result<Self, DecodeError> {
        let p = frame.payload;
        let bad = |expected| DecodeError::BadPayload {
            kind: frame.kind,
            len: p.len(),
            expected,
        };
        match frame.kind {
            kind::REQUEST_PROTOCOL_VERSION => {
                let v: [u8; 2] = p.try_into().map_err(|_| bad("2 bytes"))?;
                Ok(ClientMessage::RequestProtocolVersion(u16::from_be_bytes(v)))
            }
            kind::GET_URCONTROL_VERSION => {
                empty(p, bad).map(|()| ClientMessage::GetUrcontrolVersion)
            }
            kind::START => empty(p, bad).map(|()| ClientMessage::Start),
            kind::PAUSE => empty(p, bad).map(|()| ClientMessage::Pause),
            kind::SETUP_OUTPUTS => {
                let (frequency, names) = if version >= 2 {
                    let mut r = Reader::new(p);
                    let f = r.f64().ok_or(bad("a frequency and names"))?;
                    (Some(f), r.rest())
                } else {
                    (None, p)
                };
                let names = split_names(ascii(frame.kind, names)?);
                Ok(ClientMessage::SetupOutputs { frequency, names })
            }
            kind::SETUP_INPUTS => Ok(ClientMessage::SetupInputs {
                names: split_names(ascii(frame.kind, p)?),
            }),
            kind::DATA_PACKAGE => {
                let (&recipe_id, payload) = p.split_first().ok_or(bad("a recipe id"))?;
                Ok(ClientMessage::Data {
                    recipe_id,
                    payload: payload.to_vec(),
                })
            }
            kind::TEXT_MESSAGE => TextMessage::decode(p, version).map(ClientMessage::Text),
            other => Err(DecodeError::UnknownPackageType(other)),
        }
    }

    /// Appends the encoded package.
    pub fn encode(&self, version: u16, out: &mut Vec<u8>) -> Result<(), EncodeError> {
        let mut p = Vec::new();
        let kind = match self {
            ClientMessage::RequestProtocolVersion(v) => {
                p.extend_from_slice(&v.to_be_bytes());
                kind::REQUEST_PROTOCOL_VERSION
            }
            ClientMessage::GetUrcontrolVersion => kind::GET_URCONTROL_VERSION,
            ClientMessage::SetupOutputs { frequency, names } => {
                if version >= 2 {
                    p.extend_from_slice(&frequency.unwrap_or(0.0).to_be_bytes());
                }
                p.extend_from_slice(names.join(",").as_bytes());
                kind::SETUP_OUTPUTS
            }
            ClientMessage::SetupInputs { names } => {
                p.extend_from_slice(names.join(",").as_bytes());
                kind::SETUP_INPUTS
            }
            ClientMessage::Start => kind::START,
            ClientMessage::Pause => kind::PAUSE,
            ClientMessage::Data { recipe_id, payload } => {
                p.push(*recipe_id);
                p.extend_from_slice(payload);
                kind::DATA_PACKAGE
            }
            ClientMessage::Text(t) => {
                t.encode_payload(version, &mut p)?;
                kind::TEXT_MESSAGE
            }
        };
        encode_frame(kind, &p, out)
    }
}

fn empty(p: &[u8], bad: impl Fn(&'static str) -> DecodeError) -> Result<(), DecodeError> {
    if p.is_empty() {
        Ok(())
    } else {
        Err(bad("no payload"))
    }
}

/// The controller's software version (`v` reply).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub struct ControllerVersion {
    /// Major (3 = CB3, 5 = e-Series).
    pub major: u32,
    /// Minor.
    pub minor: u32,
    /// Bugfix.
    pub bugfix: u32,
    /// Build.
    pub build: u32,
}

impl ControllerVersion {
    /// The highest RTDE output frequency this controller offers: 125 Hz before 5.x, 500 Hz from 5.x.
    pub fn max_frequency_hz(&self) -> f64 {
        if self.major < 5 { 125.0 } else { 500.0 }
    }

    /// Parses `X.Y.Z.B` (missing trailing parts are 0).
    pub fn parse(text: &str) -> Option<ControllerVersion> {
        let mut parts = [0u32; 4];
        let mut n = 0;
        for (slot, part) in parts.iter_mut().zip(text.trim().split('.')) {
            *slot = part.parse().ok()?;
            n += 1;
        }
        if n == 0 || text.trim().split('.').count() > 4 {
            return None;
        }
        let [major, minor, bugfix, build] = parts;
        Some(ControllerVersion {
            major,
            minor,
            bugfix,
            build,
        })
    }
}

impl fmt::Display for ControllerVersion {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}.{}.{}.{}",
            self.major, self.minor, self.bugfix, self.build
        )
    }
}

/// A package sent by the controller to a client.
#[derive(Debug, Clone, PartialEq)]
pub enum ServerMessage {
    /// `V` reply.
    ProtocolVersionAccepted(bool),
    /// `v` reply.
    UrcontrolVersion(ControllerVersion),
    /// `O` reply; `recipe_id` is present in protocol v2 only.
    SetupOutputs {
        /// Output recipe id (v2).
        recipe_id: Option<u8>,
        /// One type per requested name (`NOT_FOUND` for unknown names).
        types: Vec<RtdeType>,
    },
    /// `I` reply.
    SetupInputs {
        /// Input recipe id (0 when the recipe failed).
        recipe_id: u8,
        /// One type per requested name (`NOT_FOUND`, `IN_USE` on failure).
        types: Vec<RtdeType>,
    },
    /// `S` reply.
    StartAccepted(bool),
    /// `P` reply.
    PauseAccepted(bool),
    /// `U`: output data; decode `payload` with [`decode_values`].
    Data {
        /// Output recipe id (v2).
        recipe_id: Option<u8>,
        /// Field bytes after any recipe id.
        payload: Vec<u8>,
    },
    /// `M`.
    Text(TextMessage),
}

impl ServerMessage {
    /// Decodes one controller package; `version` is the negotiated protocol version.
    pub fn decode(frame: Frame<'_>, version: u16) -> Result<Self, DecodeError> {
        let p = frame.payload;
        let bad = |expected| DecodeError::BadPayload {
            kind: frame.kind,
            len: p.len(),
            expected,
        };
        let flag = |p: &[u8]| -> Result<bool, DecodeError> {
            match p {
                [b] => Ok(*b != 0),
                _ => Err(bad("1 byte")),
            }
        };
        match frame.kind {
            kind::REQUEST_PROTOCOL_VERSION => flag(p).map(ServerMessage::ProtocolVersionAccepted),
            kind::START => flag(p).map(ServerMessage::StartAccepted),
            kind::PAUSE => flag(p).map(ServerMessage::PauseAccepted),
            kind::GET_URCONTROL_VERSION => {
                if p.len() != 16 {
                    return Err(bad("16 bytes"));
                }
                let mut r = Reader::new(p);
                let mut next = || r.u32().ok_or(bad("16 bytes"));
                Ok(ServerMessage::UrcontrolVersion(ControllerVersion {
                    major: next()?,
                    minor: next()?,
                    bugfix: next()?,
                    build: next()?,
                }))
            }
            kind::SETUP_OUTPUTS => {
                let (recipe_id, types) = if version >= 2 {
                    let (&id, rest) = p.split_first().ok_or(bad("a recipe id"))?;
                    (Some(id), rest)
                } else {
                    (None, p)
                };
                Ok(ServerMessage::SetupOutputs {
                    recipe_id,
                    types: parse_types(frame.kind, types)?,
                })
            }
            kind::SETUP_INPUTS => {
                let (&recipe_id, types) = p.split_first().ok_or(bad("a recipe id"))?;
                Ok(ServerMessage::SetupInputs {
                    recipe_id,
                    types: parse_types(frame.kind, types)?,
                })
            }
            kind::DATA_PACKAGE => {
                if version >= 2 {
                    let (&id, rest) = p.split_first().ok_or(bad("a recipe id"))?;
                    Ok(ServerMessage::Data {
                        recipe_id: Some(id),
                        payload: rest.to_vec(),
                    })
                } else {
                    Ok(ServerMessage::Data {
                        recipe_id: None,
                        payload: p.to_vec(),
                    })
                }
            }
            kind::TEXT_MESSAGE => TextMessage::decode(p, version).map(ServerMessage::Text),
            other => Err(DecodeError::UnknownPackageType(other)),
        }
    }

    /// Appends the encoded package.
    pub fn encode(&self, version: u16, out: &mut Vec<u8>) -> Result<(), EncodeError> {
        let mut p = Vec::new();
        let kind = match self {
            ServerMessage::ProtocolVersionAccepted(ok) => {
                p.push(u8::from(*ok));
                kind::REQUEST_PROTOCOL_VERSION
            }
            ServerMessage::StartAccepted(ok) => {
                p.push(u8::from(*ok));
                kind::START
            }
            ServerMessage::PauseAccepted(ok) => {
                p.push(u8::from(*ok));
                kind::PAUSE
            }
            ServerMessage::UrcontrolVersion(v) => {
                for x in [v.major, v.minor, v.bugfix, v.build] {
                    p.extend_from_slice(&x.to_be_bytes());
                }
                kind::GET_URCONTROL_VERSION
            }
            ServerMessage::SetupOutputs { recipe_id, types } => {
                if version >= 2 {
                    p.push(recipe_id.unwrap_or(0));
                }
                p.extend_from_slice(join_types(types).as_bytes());
                kind::SETUP_OUTPUTS
            }
            ServerMessage::SetupInputs { recipe_id, types } => {
                p.push(*recipe_id);
                p.extend_from_slice(join_types(types).as_bytes());
                kind::SETUP_INPUTS
            }
            ServerMessage::Data { recipe_id, payload } => {
                if version >= 2 {
                    p.push(recipe_id.unwrap_or(0));
                }
                p.extend_from_slice(payload);
                kind::DATA_PACKAGE
            }
            ServerMessage::Text(t) => {
                t.encode_payload(version, &mut p)?;
                kind::TEXT_MESSAGE
            }
        };
        encode_frame(kind, &p, out)
    }
}

/// Appends an output data package for `values` directly (the hot path of a server: no
/// intermediate payload vector).
pub fn encode_output_data(
    version: u16,
    recipe_id: u8,
    values: &[Value],
    out: &mut Vec<u8>,
) -> Result<(), EncodeError> {
    let start = out.len();
    out.extend_from_slice(&[0, 0, kind::DATA_PACKAGE]);
    if version >= 2 {
        out.push(recipe_id);
    }
    values.iter().for_each(|v| v.encode(out));
    let size = out.len() - start;
    let Ok(size16) = u16::try_from(size) else {
        out.truncate(start);
        return Err(EncodeError::TooLong(size));
    };
    out[start..start + 2].copy_from_slice(&size16.to_be_bytes());
    Ok(())
}

/// Appends an input data package (client → controller) for `values`.
pub fn encode_input_data(
    recipe_id: u8,
    values: &[Value],
    out: &mut Vec<u8>,
) -> Result<(), EncodeError> {
    encode_output_data(2, recipe_id, values, out)
}

const NUMBERED_REGISTERS: u8 = 48;

fn register_index(name: &str, prefix: &str) -> Option<u8> {
    let n: u8 = name.strip_prefix(prefix)?.parse().ok()?;
    // Reject "01" style spellings: the controller only knows canonical numbers.
    (n < NUMBERED_REGISTERS && n.to_string().len() == name.len() - prefix.len()).then_some(n)
}

fn bit_register_index(name: &str, prefix: &str) -> Option<u8> {
    let n: u8 = name.strip_prefix(prefix)?.parse().ok()?;
    ((64..=127).contains(&n) && n.to_string().len() == name.len() - prefix.len()).then_some(n)
}

/// The type of an input field (`ur-protocols.md` §1.6), `None` when the controller does not know it.
pub fn input_type(name: &str) -> Option<RtdeType> {
    use RtdeType::*;
    Some(match name {
        "speed_slider_mask" => Uint32,
        "speed_slider_fraction" => Double,
        "standard_digital_output_mask"
        | "standard_digital_output"
        | "configurable_digital_output_mask"
        | "configurable_digital_output"
        | "tool_digital_output_mask"
        | "tool_digital_output"
        | "standard_analog_output_mask"
        | "standard_analog_output_type" => Uint8,
        "standard_analog_output_0" | "standard_analog_output_1" => Double,
        "input_bit_registers0_to_31" | "input_bit_registers32_to_63" => Uint32,
        "external_force_torque" => Vector6d,
        _ => {
            if register_index(name, "input_int_register_").is_some() {
                Int32
            } else if register_index(name, "input_double_register_").is_some() {
                Double
            } else if bit_register_index(name, "input_bit_register_").is_some() {
                Bool
            } else {
                return None;
            }
        }
    })
}

/// The type of an output field (`ur-protocols.md` §1.6 and every name of ur-rtde's default
/// receive recipe, §2.2), `None` when the controller does not know it. Inputs can be read
/// back as outputs under the same names.
pub fn output_type(name: &str) -> Option<RtdeType> {
    use RtdeType::*;
    Some(match name {
        "timestamp" => Double,
        "target_q"
        | "target_qd"
        | "target_qdd"
        | "target_current"
        | "target_moment"
        | "actual_q"
        | "actual_qd"
        | "actual_current"
        | "joint_control_output"
        | "actual_TCP_pose"
        | "actual_TCP_speed"
        | "actual_TCP_force"
        | "target_TCP_pose"
        | "target_TCP_speed"
        | "joint_temperatures"
        | "actual_joint_voltage"
        | "payload_inertia"
        | "ft_raw_wrench"
        | "actual_current_window"
        | "actual_current_as_torque"
        | "tcp_offset" => Vector6d,
        "actual_execution_time"
        | "speed_scaling"
        | "target_speed_fraction"
        | "actual_momentum"
        | "actual_main_voltage"
        | "actual_robot_voltage"
        | "actual_robot_current"
        | "standard_analog_input0"
        | "standard_analog_input1"
        | "standard_analog_output0"
        | "standard_analog_output1"
        | "payload"
        | "tool_analog_input0"
        | "tool_analog_input1"
        | "tool_output_current"
        | "tool_temperature"
        | "tcp_force_scalar"
        | "io_current"
        | "euromap67_24V_voltage"
        | "euromap67_24V_current"
        | "joint_position_deviation_ratio" => Double,
        "actual_digital_input_bits"
        | "actual_digital_output_bits"
        | "actual_configurable_digital_input_bits"
        | "actual_configurable_digital_output_bits" => Uint64,
        "robot_mode"
        | "safety_mode"
        | "safety_status"
        | "tool_output_voltage"
        | "encoder0_raw"
        | "encoder1_raw" => Int32,
        "runtime_state"
        | "robot_status_bits"
        | "safety_status_bits"
        | "analog_io_types"
        | "tool_mode"
        | "tool_analog_input_types"
        | "euromap67_input_bits"
        | "euromap67_output_bits"
        | "output_bit_registers0_to_31"
        | "output_bit_registers32_to_63"
        | "script_control_line" => Uint32,
        "joint_mode" => Vector6Int32,
        "actual_tool_accelerometer" | "elbow_position" | "elbow_velocity" | "payload_cog" => {
            Vector3d
        }
        "tool_output_mode" | "tool_digital_output0_mode" | "tool_digital_output1_mode" => Uint8,
        _ => {
            if register_index(name, "output_int_register_").is_some() {
                Int32
            } else if register_index(name, "output_double_register_").is_some() {
                Double
            } else if bit_register_index(name, "output_bit_register_").is_some() {
                Bool
            } else {
                return input_type(name);
            }
        }
    })
}

/// ur-rtde 1.6.5's default `RTDEReceiveInterface` output recipe (`ur-protocols.md` §2.2).
pub const UR_RTDE_DEFAULT_RECIPE: &[&str] = &[
    "timestamp",
    "target_q",
    "target_qd",
    "target_qdd",
    "target_current",
    "target_moment",
    "actual_q",
    "actual_qd",
    "actual_current",
    "joint_control_output",
    "actual_TCP_pose",
    "actual_TCP_speed",
    "actual_TCP_force",
    "target_TCP_pose",
    "target_TCP_speed",
    "actual_digital_input_bits",
    "joint_temperatures",
    "actual_execution_time",
    "robot_mode",
    "joint_mode",
    "safety_mode",
    "actual_tool_accelerometer",
    "speed_scaling",
    "target_speed_fraction",
    "actual_momentum",
    "actual_main_voltage",
    "actual_robot_voltage",
    "actual_robot_current",
    "actual_joint_voltage",
    "actual_digital_output_bits",
    "runtime_state",
    "standard_analog_input0",
    "standard_analog_input1",
    "standard_analog_output0",
    "standard_analog_output1",
    "robot_status_bits",
    "safety_status_bits",
];

/// `runtime_state` values.
pub mod runtime_state {
    /// 0.
    pub const STOPPING: u32 = 0;
    /// 1.
    pub const STOPPED: u32 = 1;
    /// 2.
    pub const PLAYING: u32 = 2;
    /// 3.
    pub const PAUSING: u32 = 3;
    /// 4.
    pub const PAUSED: u32 = 4;
    /// 5.
    pub const RESUMING: u32 = 5;
}

/// `robot_mode` values.
pub mod robot_mode {
    /// -1.
    pub const NO_CONTROLLER: i32 = -1;
    /// 0.
    pub const DISCONNECTED: i32 = 0;
    /// 1.
    pub const CONFIRM_SAFETY: i32 = 1;
    /// 2.
    pub const BOOTING: i32 = 2;
    /// 3.
    pub const POWER_OFF: i32 = 3;
    /// 4.
    pub const POWER_ON: i32 = 4;
    /// 5.
    pub const IDLE: i32 = 5;
    /// 6.
    pub const BACKDRIVE: i32 = 6;
    /// 7.
    pub const RUNNING: i32 = 7;
    /// 8.
    pub const UPDATING_FIRMWARE: i32 = 8;

    /// The dashboard name of a mode.
    pub fn name(mode: i32) -> &'static str {
        match mode {
            NO_CONTROLLER => "NO_CONTROLLER",
            DISCONNECTED => "DISCONNECTED",
            CONFIRM_SAFETY => "CONFIRM_SAFETY",
            BOOTING => "BOOTING",
            POWER_OFF => "POWER_OFF",
            POWER_ON => "POWER_ON",
            IDLE => "IDLE",
            BACKDRIVE => "BACKDRIVE",
            RUNNING => "RUNNING",
            UPDATING_FIRMWARE => "UPDATING_FIRMWARE",
            _ => "NO_CONTROLLER",
        }
    }

    /// Inverse of [`name`].
    pub fn from_name(name: &str) -> Option<i32> {
        (-1..=8).find(|&m| self::name(m) == name)
    }
}

/// `safety_mode` / `safety_status` values.
pub mod safety_mode {
    /// 1.
    pub const NORMAL: i32 = 1;
    /// 2.
    pub const REDUCED: i32 = 2;
    /// 3.
    pub const PROTECTIVE_STOP: i32 = 3;
    /// 4.
    pub const RECOVERY: i32 = 4;
    /// 5.
    pub const SAFEGUARD_STOP: i32 = 5;
    /// 6.
    pub const SYSTEM_EMERGENCY_STOP: i32 = 6;
    /// 7.
    pub const ROBOT_EMERGENCY_STOP: i32 = 7;
    /// 8.
    pub const VIOLATION: i32 = 8;
    /// 9.
    pub const FAULT: i32 = 9;

    /// The dashboard name of a mode.
    pub fn name(mode: i32) -> &'static str {
        match mode {
            NORMAL => "NORMAL",
            REDUCED => "REDUCED",
            PROTECTIVE_STOP => "PROTECTIVE_STOP",
            RECOVERY => "RECOVERY",
            SAFEGUARD_STOP => "SAFEGUARD_STOP",
            SYSTEM_EMERGENCY_STOP => "SYSTEM_EMERGENCY_STOP",
            ROBOT_EMERGENCY_STOP => "ROBOT_EMERGENCY_STOP",
            VIOLATION => "VIOLATION",
            FAULT => "FAULT",
            10 => "VALIDATE_JOINT_ID",
            12 => "AUTOMATIC_MODE_SAFEGUARD_STOP",
            13 => "SYSTEM_THREE_POSITION_ENABLING_STOP",
            _ => "UNDEFINED_SAFETY_MODE",
        }
    }

    /// Inverse of [`name`].
    pub fn from_name(name: &str) -> Option<i32> {
        (1..=13).find(|&m| self::name(m) == name)
    }
}

#[cfg(test)]
mod tests;
