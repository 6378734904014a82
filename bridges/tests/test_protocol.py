import json
import math
import struct

import pytest

from cellguard_bridges import protocol
from cellguard_bridges.clock import DeviceClock, monotonic_to_realtime_offset
from cellguard_bridges.protocol import Body, ProtocolError


def test_skeleton_line_is_compact_ndjson_with_every_field():
    msg = protocol.skeleton("cam0", 7, 123, "coco_17", [Body(3, [[1, 2, 3, 0.5]] + [None] * 16)], units="mm")
    line = protocol.encode_line(msg)
    assert line.endswith(b"\n") and line.count(b"\n") == 1
    back = json.loads(line)
    assert back == {
        "v": 1, "type": "skeleton", "camera_id": "cam0", "seq": 7, "t_capture_ns": 123,
        "frame_id": "camera", "units": "mm", "joint_set": "coco_17",
        "bodies": [{"id": 3, "joints": [[1.0, 2.0, 3.0, 0.5]] + [None] * 16}],
    }


def test_empty_frame_means_nobody_seen():
    msg = protocol.skeleton("cam0", 1, 5, "k4abt_32", [])
    assert msg["bodies"] == []


@pytest.mark.parametrize(
    "joints, why",
    [
        ([[math.nan, 0, 0, 1]] + [None] * 31, "non-finite"),
        ([[0, 0, 0, 1.5]] + [None] * 31, "confidence"),
        ([[0, 0, 0]] + [None] * 31, "[x, y, z, conf]"),
        ([None] * 31, "31 joints"),
    ],
)
def test_values_cellguard_would_refuse_are_refused_here(joints, why):
    with pytest.raises(ProtocolError, match=why.replace("[", r"\[").replace("]", r"\]")):
        protocol.skeleton("cam0", 1, 5, "k4abt_32", [Body(1, joints)])


def test_points_set_takes_any_count_up_to_the_limit():
    protocol.skeleton("cam0", 1, 5, "points", [Body(1, [[0, 0, 1, 1]] * 3)])
    with pytest.raises(ProtocolError):
        protocol.skeleton("cam0", 1, 5, "points", [Body(1, [[0, 0, 1, 1]] * 65)])
    with pytest.raises(ProtocolError):
        protocol.skeleton("cam0", 1, 5, "points", [Body(1, [])])


def test_duplicate_body_ids_and_too_many_bodies_are_refused():
    with pytest.raises(ProtocolError, match="one id"):
        protocol.skeleton("c", 1, 1, "points", [Body(1, [[0, 0, 1, 1]]), Body(1, [[0, 0, 1, 1]])])
    with pytest.raises(ProtocolError, match="bodies"):
        protocol.skeleton("c", 1, 1, "points", [Body(i, [[0, 0, 1, 1]]) for i in range(17)])


def test_hello_carries_token_and_joint_set():
    assert protocol.hello("cam0", "x", "k4abt_32", "s3cret") == {
        "v": 1, "type": "hello", "camera_id": "cam0", "sender": "x", "joint_set": "k4abt_32", "token": "s3cret",
    }
    assert "token" not in protocol.hello("cam0", "x", None, None)


def test_depth_frame_length_counts_every_byte_after_itself():
    h = protocol.depth_header("cam0", 1, 9, 2, 1, {"fx": 1, "fy": 1, "cx": 0.5, "cy": 0.5})
    payload = struct.pack("<HH", 1000, 0)
    frame = protocol.encode_depth_frame(h, payload)
    frame_len, header_len = struct.unpack_from("<II", frame)
    assert frame_len == len(frame) - 4 == 4 + header_len + len(payload)
    back, body, rest = protocol.decode_depth_frame(frame + b"xyz")
    assert back == h and body == payload and rest == b"xyz"
    with pytest.raises(ProtocolError, match="payload"):
        protocol.encode_depth_frame(h, b"\0\0")


def test_line_too_long_is_refused():
    with pytest.raises(ProtocolError, match="line"):
        protocol.encode_line({"pad": "x" * 70000})


def test_device_clock_uses_the_smallest_delay_and_subtracts_latency():
    c = DeviceClock(window=3, latency_ns=2)
    # device 100 seen at 1100 (delay 0 + offset 1000), then 200 seen late at 1250.
    assert c.observe(100, 1100) == 100 + 1000 - 2
    assert c.observe(200, 1250) == 200 + 1000 - 2
    assert c.offset_ns == 1000
    # The best frame leaves the window: the estimate follows.
    c.observe(300, 1320)
    c.observe(400, 1420)
    assert c.offset_ns == 1020


def test_device_clock_restarts_when_the_device_clock_goes_back():
    c = DeviceClock()
    c.observe(10_000, 50_000)
    assert c.observe(5, 60_000) == 60_000 - 5 + 5
    assert c.resets == 1


def test_monotonic_offset_takes_the_tightest_bracket():
    rt = iter([100, 140, 200, 202, 300, 390])
    mono = iter([10, 51, 70])
    off, width = monotonic_to_realtime_offset(lambda: next(rt), lambda: next(mono), samples=3)
    assert width == 2 and off == 201 - 51
