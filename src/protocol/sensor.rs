//! Sensor protocol v1 codec (product spec §4): NDJSON skeleton messages and length-prefixed
//! depth frames, as pure functions over bytes.
//!
//! Invariants: decoding never panics on any input; a line longer than [`MAX_LINE_BYTES`] is
//! never buffered whole (the [`LineFramer`] discards it as it streams past); a depth frame
//! larger than the configured limit is refused from its length prefix alone, before any of it
//! is buffered. Every refusal carries a [`RejectReason`] whose label is the `reason` of
//! `cellguard_frames_rejected_total{camera,reason}`.

use std::borrow::Cow;

use serde::{Deserialize, Serialize};

/// The only protocol version this codec speaks.
pub const PROTOCOL_VERSION: u64 = 1;
/// Longest skeleton line accepted, in bytes, excluding the newline (spec §4: 64 KiB).
pub const MAX_LINE_BYTES: usize = 64 * 1024;
/// Default limit of one depth frame (the bytes after the 4-byte length prefix).
pub const DEFAULT_MAX_DEPTH_FRAME_BYTES: usize = 8 * 1024 * 1024;
/// Longest depth header JSON accepted, in bytes.
pub const MAX_DEPTH_HEADER_BYTES: usize = 16 * 1024;

/// Why an input was dropped. The label is the `reason` metric label and never changes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum RejectReason {
    /// Not JSON, not an object, or a field of the wrong type.
    MalformedJson,
    /// `v` missing or not 1.
    UnsupportedVersion,
    /// `type` missing or not one of `hello`, `skeleton`, `heartbeat` (`depth` on the depth port).
    UnknownType,
    /// `camera_id` not configured.
    UnknownCamera,
    /// A skeleton line over [`MAX_LINE_BYTES`].
    LineTooLong,
    /// The peer address is not in the camera's `allowed_sources`.
    SourceNotAllowed,
    /// A token is configured and the connection has not presented it in a `hello` yet.
    Unauthenticated,
    /// A `hello` carried the wrong token.
    BadToken,
    /// A message names another camera than the connection's `hello`.
    CameraMismatch,
    /// `joint_set` differs from the camera's configured joint set (or is unknown).
    JointSetMismatch,
    /// A body does not have exactly the joint set's number of joints.
    WrongJointCount,
    /// A coordinate or confidence is NaN or infinite.
    NonFinite,
    /// A coordinate is farther than any camera can see ([`MAX_ABS_COORDINATE_M`]).
    ImplausibleCoordinates,
    /// A confidence outside [0, 1].
    BadConfidence,
    /// `units` not `m` or `mm`, or not the camera's configured units.
    BadUnits,
    /// `frame_id` neither `camera` nor `world`.
    BadFrameId,
    /// More bodies than [`MAX_BODIES`], or two bodies with the same id.
    BadBodies,
    /// `seq` did not increase on this connection (a replayed or duplicated frame).
    SeqNotIncreasing,
    /// The capture time is older than the camera timeout at receipt.
    TooOld,
    /// The capture time is later than the receipt wall time plus the clock tolerance: the
    /// camera's clock is ahead of ours, so its latency cannot be measured.
    FutureTimestamp,
    /// A depth frame whose length prefix exceeds the limit.
    FrameTooLarge,
    /// A depth header that is not valid (JSON, size, encoding, intrinsics).
    BadDepthHeader,
    /// A depth payload whose size does not match its header.
    BadDepthPayload,
    /// More concurrent connections than the configured maximum.
    TooManyConnections,
    /// The tracker is stuck: more than the camera's `max_identical_frames` consecutive frames
    /// with people in view whose joints are bit-identical to the previous frame's.
    Frozen,
}

impl RejectReason {
    /// Every reason, in label order; the index is stable for counters.
    pub const ALL: [RejectReason; 25] = [
        RejectReason::MalformedJson,
        RejectReason::UnsupportedVersion,
        RejectReason::UnknownType,
        RejectReason::UnknownCamera,
        RejectReason::LineTooLong,
        RejectReason::SourceNotAllowed,
        RejectReason::Unauthenticated,
        RejectReason::BadToken,
        RejectReason::CameraMismatch,
        RejectReason::JointSetMismatch,
        RejectReason::WrongJointCount,
        RejectReason::NonFinite,
        RejectReason::ImplausibleCoordinates,
        RejectReason::BadConfidence,
        RejectReason::BadUnits,
        RejectReason::BadFrameId,
        RejectReason::BadBodies,
        RejectReason::SeqNotIncreasing,
        RejectReason::TooOld,
        RejectReason::FrameTooLarge,
        RejectReason::BadDepthHeader,
        RejectReason::BadDepthPayload,
        RejectReason::TooManyConnections,
        RejectReason::Frozen,
        RejectReason::FutureTimestamp,
    ];

    /// The metric label.
    pub fn as_str(self) -> &'static str {
        match self {
            RejectReason::MalformedJson => "malformed_json",
            RejectReason::UnsupportedVersion => "unsupported_version",
            RejectReason::UnknownType => "unknown_type",
            RejectReason::UnknownCamera => "unknown_camera",
            RejectReason::LineTooLong => "line_too_long",
            RejectReason::SourceNotAllowed => "source_not_allowed",
            RejectReason::Unauthenticated => "unauthenticated",
            RejectReason::BadToken => "bad_token",
            RejectReason::CameraMismatch => "camera_mismatch",
            RejectReason::JointSetMismatch => "joint_set_mismatch",
            RejectReason::WrongJointCount => "wrong_joint_count",
            RejectReason::NonFinite => "non_finite",
            RejectReason::ImplausibleCoordinates => "implausible_coordinates",
            RejectReason::BadConfidence => "bad_confidence",
            RejectReason::BadUnits => "bad_units",
            RejectReason::BadFrameId => "bad_frame_id",
            RejectReason::BadBodies => "bad_bodies",
            RejectReason::SeqNotIncreasing => "seq_not_increasing",
            RejectReason::TooOld => "too_old",
            RejectReason::FrameTooLarge => "frame_too_large",
            RejectReason::BadDepthHeader => "bad_depth_header",
            RejectReason::BadDepthPayload => "bad_depth_payload",
            RejectReason::TooManyConnections => "too_many_connections",
            RejectReason::Frozen => "frozen",
            RejectReason::FutureTimestamp => "future_timestamp",
        }
    }

    /// Position in [`RejectReason::ALL`].
    pub fn index(self) -> usize {
        RejectReason::ALL
            .iter()
            .position(|r| *r == self)
            .unwrap_or(0)
    }
}

impl std::fmt::Display for RejectReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Most bodies one frame may carry; more is implausible for one camera and bounds the work.
pub const MAX_BODIES: usize = 16;
/// Largest absolute coordinate accepted in metres, in the frame the sender used; no depth
/// camera used for cells sees beyond ~10 m, so anything past this is corrupt data.
pub const MAX_ABS_COORDINATE_M: f64 = 20.0;

/// A decoding failure: the reason label, the camera it names if it could be read, a detail.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{reason}: {detail}")]
pub struct DecodeError {
    /// The reject reason.
    pub reason: RejectReason,
    /// `camera_id` of the message, when it could be read.
    pub camera_id: Option<String>,
    /// Human-readable detail for the log line.
    pub detail: String,
}

impl DecodeError {
    fn new(reason: RejectReason, camera_id: Option<String>, detail: impl Into<String>) -> Self {
        DecodeError {
            reason,
            camera_id,
            detail: detail.into(),
        }
    }
}

/// Pinhole intrinsics in pixels (optional distortion is accepted and ignored on the wire:
/// senders must send undistorted depth, see `docs/cameras.md`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Focal length in x, pixels.
    pub fx: f64,
    /// Focal length in y, pixels.
    pub fy: f64,
    /// Principal point x, pixels.
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
}

impl Intrinsics {
    /// True when every value is finite and the focal lengths are positive.
    pub fn is_valid(&self) -> bool {
        [self.fx, self.fy, self.cx, self.cy]
            .iter()
            .all(|v| v.is_finite())
            && self.fx > 0.0
            && self.fy > 0.0
    }
}

/// The optional first message of a connection.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Hello {
    /// Protocol version, 1.
    pub v: u64,
    /// The camera this connection speaks for.
    pub camera_id: String,
    /// Free-form sender name and version, logged.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sender: Option<String>,
    /// The joint set the sender will use; checked against config.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub joint_set: Option<String>,
    /// The shared token, when cellguard is configured with one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub token: Option<String>,
}

/// One wire joint: `[x, y, z, conf]` in the message's units and frame.
pub type WireJoint = [f64; 4];

/// One body on the wire.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WireBody {
    /// Tracker body id.
    pub id: u64,
    /// Joints in joint-set order, `null` for a missing joint.
    pub joints: Vec<Option<WireJoint>>,
}

/// A skeleton frame as it is on the wire (strings not yet checked against config).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Skeleton {
    /// Protocol version, 1.
    pub v: u64,
    /// Configured camera id.
    pub camera_id: String,
    /// Increases by one per frame per camera.
    pub seq: u64,
    /// Sensor acquisition time, CLOCK_REALTIME ns since the Unix epoch.
    pub t_capture_ns: u64,
    /// Sender wall clock at send time, informational.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub t_sent_ns: Option<u64>,
    /// `camera` or `world`.
    pub frame_id: String,
    /// `m` or `mm`.
    pub units: String,
    /// `kinect_v2_25` or `k4abt_32`.
    pub joint_set: String,
    /// Tracked people; empty means "seen, nobody there".
    pub bodies: Vec<WireBody>,
}

/// A liveness message; it never counts as an observation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Heartbeat {
    /// Protocol version, 1.
    pub v: u64,
    /// Camera id.
    pub camera_id: String,
    /// Sequence number, informational.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seq: Option<u64>,
    /// Sender wall clock, informational.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub t_sent_ns: Option<u64>,
}

/// A decoded skeleton-port message.
#[derive(Debug, Clone, PartialEq)]
pub enum SensorMessage {
    /// `hello`.
    Hello(Hello),
    /// `skeleton`.
    Skeleton(Skeleton),
    /// `heartbeat`.
    Heartbeat(Heartbeat),
}

impl SensorMessage {
    /// The camera the message names.
    pub fn camera_id(&self) -> &str {
        match self {
            SensorMessage::Hello(m) => &m.camera_id,
            SensorMessage::Skeleton(m) => &m.camera_id,
            SensorMessage::Heartbeat(m) => &m.camera_id,
        }
    }
}

/// The fields every message has, read first so that a reject can name the camera.
#[derive(Deserialize)]
struct Envelope<'a> {
    #[serde(default)]
    v: Option<u64>,
    #[serde(default, rename = "type", borrow)]
    kind: Option<Cow<'a, str>>,
    #[serde(default, borrow)]
    camera_id: Option<Cow<'a, str>>,
}

/// Decodes one skeleton-port line (without its newline).
pub fn decode_line(line: &[u8]) -> Result<SensorMessage, DecodeError> {
    if line.len() > MAX_LINE_BYTES {
        return Err(DecodeError::new(
            RejectReason::LineTooLong,
            None,
            format!("{} bytes", line.len()),
        ));
    }
    let envelope: Envelope<'_> = serde_json::from_slice(line)
        .map_err(|e| DecodeError::new(RejectReason::MalformedJson, None, e.to_string()))?;
    let camera_id = envelope.camera_id.as_deref().map(str::to_owned);
    if envelope.v != Some(PROTOCOL_VERSION) {
        return Err(DecodeError::new(
            RejectReason::UnsupportedVersion,
            camera_id,
            format!("v = {:?}", envelope.v),
        ));
    }
    let malformed = |e: serde_json::Error, camera_id: Option<String>| {
        DecodeError::new(RejectReason::MalformedJson, camera_id, e.to_string())
    };
    match envelope.kind.as_deref() {
        Some("hello") => serde_json::from_slice(line)
            .map(SensorMessage::Hello)
            .map_err(|e| malformed(e, camera_id)),
        Some("skeleton") => serde_json::from_slice(line)
            .map(SensorMessage::Skeleton)
            .map_err(|e| malformed(e, camera_id)),
        Some("heartbeat") => serde_json::from_slice(line)
            .map(SensorMessage::Heartbeat)
            .map_err(|e| malformed(e, camera_id)),
        other => Err(DecodeError::new(
            RejectReason::UnknownType,
            camera_id,
            format!("type = {other:?}"),
        )),
    }
}

/// A calibration marker as a bridge saw it: `{"v":1,"type":"calib","camera_id":..,"seq":..,
/// "t_capture_ns":..,"units":"m"|"mm","marker":[x,y,z]}`, in the camera's frame. Read by
/// `cellguard calibrate`; the daemon's skeleton port does not take it (`unknown_type`), since
/// a marker is not an observation of the cell.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Calib {
    /// Protocol version, 1.
    pub v: u64,
    /// Camera id.
    pub camera_id: String,
    /// Sequence number, informational.
    #[serde(default)]
    pub seq: Option<u64>,
    /// Capture time, CLOCK_REALTIME ns, informational.
    #[serde(default)]
    pub t_capture_ns: Option<u64>,
    /// `m` (default) or `mm`.
    #[serde(default)]
    pub units: Option<String>,
    /// Marker position in the camera frame, in `units`.
    pub marker: [f64; 3],
}

impl Calib {
    /// The marker in metres.
    pub fn marker_m(&self) -> [f64; 3] {
        let s = if self.units.as_deref() == Some("mm") {
            1e-3
        } else {
            1.0
        };
        self.marker.map(|v| v * s)
    }
}

/// Decodes a `calib` line: `Ok(None)` for any other valid message type (a bridge's stream
/// mixes them), an error for a malformed line, bad units or a non-finite marker.
pub fn decode_calib(line: &[u8]) -> Result<Option<Calib>, DecodeError> {
    let envelope: Envelope<'_> = serde_json::from_slice(line)
        .map_err(|e| DecodeError::new(RejectReason::MalformedJson, None, e.to_string()))?;
    let camera_id = envelope.camera_id.as_deref().map(str::to_owned);
    if envelope.v != Some(PROTOCOL_VERSION) {
        return Err(DecodeError::new(
            RejectReason::UnsupportedVersion,
            camera_id,
            format!("v = {:?}", envelope.v),
        ));
    }
    if envelope.kind.as_deref() != Some("calib") {
        return Ok(None);
    }
    let calib: Calib = serde_json::from_slice(line).map_err(|e| {
        DecodeError::new(
            RejectReason::MalformedJson,
            camera_id.clone(),
            e.to_string(),
        )
    })?;
    if !matches!(calib.units.as_deref(), None | Some("m") | Some("mm")) {
        return Err(DecodeError::new(
            RejectReason::BadUnits,
            camera_id,
            format!("units {:?}", calib.units),
        ));
    }
    if !calib.marker.iter().all(|v| v.is_finite()) {
        return Err(DecodeError::new(
            RejectReason::NonFinite,
            camera_id,
            "marker",
        ));
    }
    Ok(Some(calib))
}

/// Encodes a skeleton-port message as one line, newline included.
pub fn encode_line(message: &SensorMessage) -> Vec<u8> {
    #[derive(Serialize)]
    struct Tagged<'a, T: Serialize> {
        #[serde(rename = "type")]
        kind: &'a str,
        #[serde(flatten)]
        body: &'a T,
    }
    let result = match message {
        SensorMessage::Hello(m) => serde_json::to_vec(&Tagged {
            kind: "hello",
            body: m,
        }),
        SensorMessage::Skeleton(m) => serde_json::to_vec(&Tagged {
            kind: "skeleton",
            body: m,
        }),
        SensorMessage::Heartbeat(m) => serde_json::to_vec(&Tagged {
            kind: "heartbeat",
            body: m,
        }),
    };
    // Serializing these plain structs cannot fail (no maps with non-string keys); an empty
    // line would be rejected by the receiver as malformed, which is the safe outcome anyway.
    let mut bytes = result.unwrap_or_default();
    bytes.push(b'\n');
    bytes
}

/// What the [`LineFramer`] yields.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Line {
    /// A complete line, newline stripped (and a trailing `\r`).
    Complete(Vec<u8>),
    /// A line exceeded [`MAX_LINE_BYTES`]; its bytes were discarded up to its newline.
    TooLong,
}

/// Splits a byte stream into lines with bounded memory: a line over the limit is discarded as
/// it streams past, and reading resumes at the next newline.
#[derive(Debug, Default)]
pub struct LineFramer {
    buf: Vec<u8>,
    discarding: bool,
    max: usize,
}

impl LineFramer {
    /// A framer with the protocol's line limit.
    pub fn new() -> Self {
        Self::with_max(MAX_LINE_BYTES)
    }

    /// A framer with a custom limit (tests).
    pub fn with_max(max: usize) -> Self {
        LineFramer {
            buf: Vec::new(),
            discarding: false,
            max,
        }
    }

    /// Feeds received bytes; complete lines (and too-long events) are appended to `out`.
    pub fn push(&mut self, mut bytes: &[u8], out: &mut Vec<Line>) {
        while !bytes.is_empty() {
            match bytes.iter().position(|b| *b == b'\n') {
                Some(nl) => {
                    let (head, rest) = bytes.split_at(nl);
                    bytes = &rest[1..];
                    if self.discarding {
                        self.discarding = false;
                        self.buf.clear();
                        continue;
                    }
                    if self.buf.len() + head.len() > self.max {
                        self.buf.clear();
                        out.push(Line::TooLong);
                        continue;
                    }
                    self.buf.extend_from_slice(head);
                    let mut line = std::mem::take(&mut self.buf);
                    if line.last() == Some(&b'\r') {
                        line.pop();
                    }
                    // Blank lines are keep-alives of some senders, not messages.
                    if !line.is_empty() {
                        out.push(Line::Complete(line));
                    }
                }
                None => {
                    if !self.discarding {
                        if self.buf.len() + bytes.len() > self.max {
                            self.buf.clear();
                            self.discarding = true;
                            out.push(Line::TooLong);
                        } else {
                            self.buf.extend_from_slice(bytes);
                        }
                    }
                    bytes = &[];
                }
            }
        }
    }

    /// Bytes currently buffered (bounded by the limit).
    pub fn buffered(&self) -> usize {
        self.buf.len()
    }
}

/// Depth payload encodings.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DepthEncoding {
    /// Little-endian u16 millimetres per pixel, 0 = no measurement.
    U16leMm,
    /// Little-endian f32 millimetres per pixel, 0 or NaN = no measurement.
    F32leMm,
    /// An already-computed point cloud, N × 3 little-endian f32 metres (camera frame).
    XyzF32leM,
}

impl DepthEncoding {
    /// Bytes per pixel (per point for `xyz_f32le_m`).
    pub fn bytes_per_element(self) -> usize {
        match self {
            DepthEncoding::U16leMm => 2,
            DepthEncoding::F32leMm => 4,
            DepthEncoding::XyzF32leM => 12,
        }
    }
}

/// The JSON header of a depth-port frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DepthHeader {
    /// Protocol version, 1.
    pub v: u64,
    /// `depth` for a frame, `hello` for the (optional) first frame carrying the token.
    #[serde(rename = "type")]
    pub kind: String,
    /// Camera id.
    pub camera_id: String,
    /// Sequence number (0 for `hello`).
    #[serde(default)]
    pub seq: u64,
    /// Capture time, CLOCK_REALTIME ns (0 for `hello`).
    #[serde(default)]
    pub t_capture_ns: u64,
    /// Image width in pixels (number of points for `xyz_f32le_m`).
    #[serde(default)]
    pub width: u32,
    /// Image height in pixels (1 for `xyz_f32le_m`).
    #[serde(default)]
    pub height: u32,
    /// Payload encoding.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub encoding: Option<DepthEncoding>,
    /// Pinhole intrinsics of the (undistorted) depth image.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub intrinsics: Option<Intrinsics>,
    /// The shared token (`hello` only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub token: Option<String>,
}

/// One decoded depth-port frame, borrowing its payload from the input buffer.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthFrame<'a> {
    /// The header.
    pub header: DepthHeader,
    /// The payload bytes.
    pub payload: &'a [u8],
}

/// Decodes one depth-port frame from the start of `buf`.
///
/// Framing: `[u32 LE frame_len][u32 LE header_len][header JSON][payload]`, where `frame_len`
/// counts every byte after itself (`4 + header_len + payload_len`). Returns `Ok(None)` when
/// more bytes are needed, `Ok(Some((frame, consumed)))` otherwise. A `FrameTooLarge` error
/// means the stream cannot be resynchronised and the connection must be closed; other errors
/// consumed the whole frame (`DecodeErrorAt::consumed`) and reading may continue.
pub fn decode_depth_frame(
    buf: &[u8],
    max_frame_bytes: usize,
) -> Result<Option<(DepthFrame<'_>, usize)>, DepthDecodeError> {
    let Some(frame_len) = read_u32_le(buf, 0) else {
        return Ok(None);
    };
    let frame_len = frame_len as usize;
    if frame_len > max_frame_bytes {
        return Err(DepthDecodeError {
            error: DecodeError::new(
                RejectReason::FrameTooLarge,
                None,
                format!("frame of {frame_len} bytes, limit {max_frame_bytes}"),
            ),
            consumed: None,
        });
    }
    let total = 4 + frame_len;
    if buf.len() < total {
        return Ok(None);
    }
    let frame = &buf[4..total];
    let bad = |reason, camera_id, detail: String| DepthDecodeError {
        error: DecodeError::new(reason, camera_id, detail),
        consumed: Some(total),
    };
    let Some(header_len) = read_u32_le(frame, 0) else {
        return Err(bad(
            RejectReason::BadDepthHeader,
            None,
            "frame shorter than its header length".into(),
        ));
    };
    let header_len = header_len as usize;
    if header_len > MAX_DEPTH_HEADER_BYTES || 4 + header_len > frame.len() {
        return Err(bad(
            RejectReason::BadDepthHeader,
            None,
            format!("header length {header_len} in a frame of {frame_len}"),
        ));
    }
    let header_bytes = &frame[4..4 + header_len];
    let payload = &frame[4 + header_len..];
    let header: DepthHeader = match serde_json::from_slice(header_bytes) {
        Ok(h) => h,
        Err(e) => {
            let camera_id = serde_json::from_slice::<Envelope<'_>>(header_bytes)
                .ok()
                .and_then(|env| env.camera_id.map(|c| c.into_owned()));
            return Err(bad(RejectReason::BadDepthHeader, camera_id, e.to_string()));
        }
    };
    let camera_id = Some(header.camera_id.clone());
    if header.v != PROTOCOL_VERSION {
        return Err(bad(
            RejectReason::UnsupportedVersion,
            camera_id,
            format!("v = {}", header.v),
        ));
    }
    match header.kind.as_str() {
        "hello" => {}
        "depth" => {
            let Some(encoding) = header.encoding else {
                return Err(bad(
                    RejectReason::BadDepthHeader,
                    camera_id,
                    "no encoding".into(),
                ));
            };
            if encoding != DepthEncoding::XyzF32leM
                && !header.intrinsics.is_some_and(|i| i.is_valid())
            {
                return Err(bad(
                    RejectReason::BadDepthHeader,
                    camera_id,
                    "missing or invalid intrinsics".into(),
                ));
            }
            let expected = (header.width as usize)
                .saturating_mul(header.height as usize)
                .saturating_mul(encoding.bytes_per_element());
            if header.width == 0 || header.height == 0 || expected != payload.len() {
                return Err(bad(
                    RejectReason::BadDepthPayload,
                    camera_id,
                    format!(
                        "{}x{} {:?} needs {expected} bytes, got {}",
                        header.width,
                        header.height,
                        encoding,
                        payload.len()
                    ),
                ));
            }
        }
        other => {
            return Err(bad(
                RejectReason::UnknownType,
                camera_id,
                format!("type = {other:?}"),
            ));
        }
    }
    Ok(Some((DepthFrame { header, payload }, total)))
}

/// A depth decoding failure and how many bytes it consumed (`None`: close the connection).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{error}")]
pub struct DepthDecodeError {
    /// The failure.
    pub error: DecodeError,
    /// Bytes to skip to reach the next frame, or `None` when the stream cannot continue.
    pub consumed: Option<usize>,
}

/// Encodes one depth-port frame.
pub fn encode_depth_frame(header: &DepthHeader, payload: &[u8], out: &mut Vec<u8>) {
    let header_json = serde_json::to_vec(header).unwrap_or_default();
    let frame_len = 4 + header_json.len() + payload.len();
    out.reserve(4 + frame_len);
    out.extend_from_slice(&u32::try_from(frame_len).unwrap_or(u32::MAX).to_le_bytes());
    out.extend_from_slice(
        &u32::try_from(header_json.len())
            .unwrap_or(u32::MAX)
            .to_le_bytes(),
    );
    out.extend_from_slice(&header_json);
    out.extend_from_slice(payload);
}

fn read_u32_le(buf: &[u8], at: usize) -> Option<u32> {
    let bytes: [u8; 4] = buf.get(at..at + 4)?.try_into().ok()?;
    Some(u32::from_le_bytes(bytes))
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"{"v":1,"type":"skeleton","camera_id":"cam0","seq":42,"t_capture_ns":7,"frame_id":"camera","units":"m","joint_set":"kinect_v2_25","bodies":[{"id":1,"joints":[[0.1,0.2,2.0,1.0],null]}]}"#;

    #[test]
    fn decodes_the_spec_example_shape() {
        let msg = decode_line(GOOD.as_bytes()).unwrap();
        let SensorMessage::Skeleton(s) = msg else {
            panic!("not a skeleton: {msg:?}");
        };
        assert_eq!(s.camera_id, "cam0");
        assert_eq!(s.seq, 42);
        assert_eq!(s.bodies[0].joints[0], Some([0.1, 0.2, 2.0, 1.0]));
        assert_eq!(s.bodies[0].joints[1], None);
    }

    #[test]
    fn round_trips_every_message_type() {
        let messages = [
            SensorMessage::Hello(Hello {
                v: 1,
                camera_id: "c".into(),
                sender: Some("x".into()),
                joint_set: None,
                token: Some("t".into()),
            }),
            decode_line(GOOD.as_bytes()).unwrap(),
            SensorMessage::Heartbeat(Heartbeat {
                v: 1,
                camera_id: "c".into(),
                seq: Some(3),
                t_sent_ns: None,
            }),
        ];
        for m in messages {
            let line = encode_line(&m);
            assert_eq!(line.last(), Some(&b'\n'));
            assert_eq!(decode_line(&line[..line.len() - 1]).unwrap(), m);
        }
    }

    #[test]
    fn reasons_name_the_camera_when_readable() {
        let e = decode_line(br#"{"v":2,"type":"skeleton","camera_id":"cam9"}"#).unwrap_err();
        assert_eq!(e.reason, RejectReason::UnsupportedVersion);
        assert_eq!(e.camera_id.as_deref(), Some("cam9"));
        let e =
            decode_line(br#"{"v":1,"type":"skeleton","camera_id":"cam9","seq":"x"}"#).unwrap_err();
        assert_eq!(e.reason, RejectReason::MalformedJson);
        assert_eq!(e.camera_id.as_deref(), Some("cam9"));
        let e = decode_line(br#"{"v":1,"type":"dance","camera_id":"c"}"#).unwrap_err();
        assert_eq!(e.reason, RejectReason::UnknownType);
        let e = decode_line(b"not json").unwrap_err();
        assert_eq!(e.reason, RejectReason::MalformedJson);
        assert_eq!(e.camera_id, None);
        // JSON has no NaN; an overflowing number is malformed, never infinity.
        let e = decode_line(GOOD.replace("0.1,0.2", "1e999,0.2").as_bytes()).unwrap_err();
        assert_eq!(e.reason, RejectReason::MalformedJson);
    }

    #[test]
    fn line_framer_discards_overlong_lines_and_resyncs() {
        let mut framer = LineFramer::with_max(8);
        let mut out = Vec::new();
        framer.push(b"abc\r\n0123456789", &mut out);
        framer.push(b"0123456789", &mut out);
        assert!(framer.buffered() <= 8);
        framer.push(b"xx\nok\n\n1234", &mut out);
        framer.push(b"56789\nfin", &mut out);
        assert_eq!(
            out,
            vec![
                Line::Complete(b"abc".to_vec()),
                Line::TooLong,
                Line::Complete(b"ok".to_vec()),
                Line::TooLong,
            ]
        );
        assert_eq!(framer.buffered(), 3);
    }

    fn header(kind: &str) -> DepthHeader {
        DepthHeader {
            v: 1,
            kind: kind.into(),
            camera_id: "cam0".into(),
            seq: 1,
            t_capture_ns: 5,
            width: 2,
            height: 2,
            encoding: Some(DepthEncoding::U16leMm),
            intrinsics: Some(Intrinsics {
                fx: 1.0,
                fy: 1.0,
                cx: 1.0,
                cy: 1.0,
            }),
            token: None,
        }
    }

    #[test]
    fn depth_frames_round_trip_and_need_more_bytes() {
        let mut bytes = Vec::new();
        encode_depth_frame(&header("depth"), &[1, 0, 2, 0, 3, 0, 4, 0], &mut bytes);
        for cut in 0..bytes.len() {
            assert_eq!(decode_depth_frame(&bytes[..cut], 1 << 20), Ok(None));
        }
        let (frame, used) = decode_depth_frame(&bytes, 1 << 20).unwrap().unwrap();
        assert_eq!(used, bytes.len());
        assert_eq!(frame.header, header("depth"));
        assert_eq!(frame.payload, &[1, 0, 2, 0, 3, 0, 4, 0]);
    }

    #[test]
    fn depth_frames_are_refused_with_reasons() {
        let mut big = Vec::new();
        big.extend_from_slice(&(10_000_000u32).to_le_bytes());
        let e = decode_depth_frame(&big, 1 << 20).unwrap_err();
        assert_eq!(e.error.reason, RejectReason::FrameTooLarge);
        assert_eq!(e.consumed, None);

        let mut short = Vec::new();
        encode_depth_frame(&header("depth"), &[1, 0, 2, 0], &mut short);
        let e = decode_depth_frame(&short, 1 << 20).unwrap_err();
        assert_eq!(e.error.reason, RejectReason::BadDepthPayload);
        assert_eq!(e.consumed, Some(short.len()));
        assert_eq!(e.error.camera_id.as_deref(), Some("cam0"));

        let mut no_intrinsics = header("depth");
        no_intrinsics.intrinsics = None;
        let mut bytes = Vec::new();
        encode_depth_frame(&no_intrinsics, &[0; 8], &mut bytes);
        let e = decode_depth_frame(&bytes, 1 << 20).unwrap_err();
        assert_eq!(e.error.reason, RejectReason::BadDepthHeader);
    }

    proptest::proptest! {
        #[test]
        fn arbitrary_bytes_never_panic_the_decoders(bytes in proptest::collection::vec(proptest::prelude::any::<u8>(), 0..512)) {
            let _ = decode_line(&bytes);
            let _ = decode_depth_frame(&bytes, 1 << 16);
            let mut framer = LineFramer::with_max(64);
            let mut out = Vec::new();
            framer.push(&bytes, &mut out);
            proptest::prop_assert!(framer.buffered() <= 64);
        }

        #[test]
        fn mutated_valid_lines_never_panic(cut in 0usize..300, byte in proptest::prelude::any::<u8>()) {
            let mut line = GOOD.as_bytes().to_vec();
            let at = cut % line.len();
            line[at] = byte;
            let _ = decode_line(&line);
            let _ = decode_line(&line[..at]);
        }
    }

    #[test]
    fn reason_labels_are_unique_and_indexed() {
        for (i, r) in RejectReason::ALL.iter().enumerate() {
            assert_eq!(r.index(), i);
            for other in &RejectReason::ALL[i + 1..] {
                assert_ne!(r.as_str(), other.as_str());
            }
        }
    }
}
