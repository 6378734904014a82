"""Sensor protocol v1 messages (docs/cameras.md §1), pure: no sockets, no clocks.

Every function takes its inputs (sequence numbers, capture times) as arguments, so the
encoders are tested byte for byte. A value that cellguard would refuse is refused here first,
with the reason, so a bridge never puts invented or non-finite data on the wire.
"""

from __future__ import annotations

import json
import math
import struct
from dataclasses import dataclass, field
from typing import List, Optional, Sequence

PROTOCOL_VERSION = 1
# cellguard refuses a frame with more than 16 bodies (`bad_bodies`).
MAX_BODIES = 16
# cellguard refuses a line over 64 KiB (`line_too_long`).
MAX_LINE_BYTES = 64 * 1024
JOINT_COUNTS = {
    "kinect_v2_25": 25,
    "k4abt_32": 32,
    "mediapipe_33": 33,
    "coco_17": 17,
}
# The `points` set carries any number of named points, up to this many per body.
MAX_POINTS = 64


class ProtocolError(ValueError):
    """A message that cellguard would refuse; the bridge drops it and logs why."""


Joint = Optional[Sequence[float]]  # [x, y, z, conf] or None (not reported)


@dataclass
class Body:
    """One person: tracker id and joints in the joint set's wire order."""

    id: int
    joints: List[Joint] = field(default_factory=list)


def hello(camera_id: str, sender: str, joint_set: Optional[str], token: Optional[str]) -> dict:
    """The first message of a connection; binds it to one camera and carries the token."""
    msg = {"v": PROTOCOL_VERSION, "type": "hello", "camera_id": camera_id, "sender": sender}
    if joint_set is not None:
        msg["joint_set"] = joint_set
    if token is not None:
        msg["token"] = token
    return msg


def heartbeat(camera_id: str, seq: int) -> dict:
    """Says the sender is alive; never renews freshness in cellguard (not an observation)."""
    return {"v": PROTOCOL_VERSION, "type": "heartbeat", "camera_id": camera_id, "seq": seq}


def check_joint(joint: Joint, where: str) -> Optional[List[float]]:
    """A joint as it goes on the wire, or ProtocolError: finite coordinates, conf in [0, 1]."""
    if joint is None:
        return None
    if len(joint) != 4:
        raise ProtocolError(f"{where}: a joint is [x, y, z, conf], got {len(joint)} values")
    out = [float(v) for v in joint]
    if not all(math.isfinite(v) for v in out):
        raise ProtocolError(f"{where}: non-finite value {out}")
    if not 0.0 <= out[3] <= 1.0:
        raise ProtocolError(f"{where}: confidence {out[3]} outside [0, 1]")
    return out


def skeleton(
    camera_id: str,
    seq: int,
    t_capture_ns: int,
    joint_set: str,
    bodies: Sequence[Body],
    units: str = "m",
    frame_id: str = "camera",
) -> dict:
    """One tracker frame; `bodies` empty means "seen, nobody there"."""
    if units not in ("m", "mm"):
        raise ProtocolError(f"units {units!r}: m or mm")
    if frame_id not in ("camera", "world"):
        raise ProtocolError(f"frame_id {frame_id!r}: camera or world")
    if len(bodies) > MAX_BODIES:
        raise ProtocolError(f"{len(bodies)} bodies, at most {MAX_BODIES}")
    ids = [b.id for b in bodies]
    if len(set(ids)) != len(ids):
        raise ProtocolError(f"two bodies with one id: {ids}")
    want = JOINT_COUNTS.get(joint_set)
    out_bodies = []
    for b in bodies:
        n = len(b.joints)
        if want is not None and n != want:
            raise ProtocolError(f"body {b.id}: {n} joints, {joint_set} has {want}")
        if want is None and not 1 <= n <= MAX_POINTS:
            raise ProtocolError(f"body {b.id}: {n} points, 1..{MAX_POINTS}")
        joints = [check_joint(j, f"body {b.id} joint {i}") for i, j in enumerate(b.joints)]
        out_bodies.append({"id": int(b.id), "joints": joints})
    return {
        "v": PROTOCOL_VERSION,
        "type": "skeleton",
        "camera_id": camera_id,
        "seq": int(seq),
        "t_capture_ns": int(t_capture_ns),
        "frame_id": frame_id,
        "units": units,
        "joint_set": joint_set,
        "bodies": out_bodies,
    }


def calib(camera_id: str, seq: int, t_capture_ns: int, marker: Sequence[float], units: str = "m") -> dict:
    """A calibration marker's position in the camera frame (`cellguard calibrate` reads it)."""
    pos = [float(v) for v in marker]
    if len(pos) != 3 or not all(math.isfinite(v) for v in pos):
        raise ProtocolError(f"marker {marker}: three finite coordinates")
    return {
        "v": PROTOCOL_VERSION,
        "type": "calib",
        "camera_id": camera_id,
        "seq": int(seq),
        "t_capture_ns": int(t_capture_ns),
        "units": units,
        "marker": pos,
    }


def encode_line(msg: dict) -> bytes:
    """NDJSON: one compact JSON object and a newline. NaN is refused (JSON has none)."""
    try:
        line = json.dumps(msg, separators=(",", ":"), allow_nan=False).encode() + b"\n"
    except ValueError as e:
        raise ProtocolError(f"not encodable: {e}") from None
    if len(line) > MAX_LINE_BYTES:
        raise ProtocolError(f"line of {len(line)} bytes, at most {MAX_LINE_BYTES}")
    return line


def depth_header(
    camera_id: str,
    seq: int,
    t_capture_ns: int,
    width: int,
    height: int,
    intrinsics: dict,
    encoding: str = "u16le_mm",
) -> dict:
    """Header of a depth frame (the image must already be undistorted)."""
    if encoding not in ("u16le_mm", "f32le_mm", "xyz_f32le_m"):
        raise ProtocolError(f"encoding {encoding!r}")
    for k in ("fx", "fy", "cx", "cy"):
        v = float(intrinsics[k])
        if not math.isfinite(v):
            raise ProtocolError(f"intrinsics.{k} not finite")
    return {
        "v": PROTOCOL_VERSION,
        "type": "depth",
        "camera_id": camera_id,
        "seq": int(seq),
        "t_capture_ns": int(t_capture_ns),
        "width": int(width),
        "height": int(height),
        "encoding": encoding,
        "intrinsics": {k: float(intrinsics[k]) for k in ("fx", "fy", "cx", "cy")},
    }


def depth_payload_len(header: dict) -> int:
    """Bytes the payload of a depth header must have."""
    per = {"u16le_mm": 2, "f32le_mm": 4, "xyz_f32le_m": 12}[header.get("encoding", "u16le_mm")]
    return header["width"] * header["height"] * per


def encode_depth_frame(header: dict, payload: bytes) -> bytes:
    """`[u32 frame_len][u32 header_len][header][payload]`; frame_len counts every byte after
    itself (4 + header_len + payload_len), the framing cellguard's depth port reads."""
    head = json.dumps(header, separators=(",", ":"), allow_nan=False).encode()
    if header.get("type") == "depth" and len(payload) != depth_payload_len(header):
        raise ProtocolError(
            f"depth payload of {len(payload)} bytes, header says {depth_payload_len(header)}"
        )
    return struct.pack("<II", 4 + len(head) + len(payload), len(head)) + head + payload


def decode_depth_frame(buf: bytes) -> tuple:
    """Inverse of `encode_depth_frame` (tests and the fixture tools): (header, payload, rest)."""
    if len(buf) < 8:
        raise ProtocolError("short depth frame")
    frame_len, header_len = struct.unpack_from("<II", buf, 0)
    end = 4 + frame_len
    if len(buf) < end or header_len > frame_len - 4:
        raise ProtocolError("truncated depth frame")
    header = json.loads(buf[8 : 8 + header_len])
    return header, bytes(buf[8 + header_len : end]), bytes(buf[end:])
