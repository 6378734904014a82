"""Tracker mappings on fixture body frames: k4abt (Azure Kinect / Orbbec), Kinect v2."""

import math
import pathlib
import re

import pytest

from cellguard_bridges import fixture, k4abt, kinect2, protocol
from cellguard_bridges.protocol import ProtocolError

REPO = pathlib.Path(__file__).resolve().parents[2]


def rust_table(name):
    """A joint-name table as cellguard's Rust source defines it (src/geometry/human.rs)."""
    src = (REPO / "src/geometry/human.rs").read_text()
    m = re.search(rf"pub const {name}: \[&str; \d+\] = \[(.*?)\];", src, re.S)
    assert m, name
    return re.findall(r'"([a-z_]+)"', m.group(1))


def test_joint_orders_match_the_daemon_tables():
    # The daemon's Kinect v2 table is the thesis's §2.6 order (SpineBase = 0 ... ThumbRight).
    assert k4abt.K4ABT_JOINTS == rust_table("K4ABT_JOINTS")
    assert kinect2.KINECT_V2_JOINTS == rust_table("KINECT_V2_JOINTS")


@pytest.mark.parametrize("level, conf", [(0, 0.0), (1, 0.5), (2, 1.0), (3, 1.0)])
def test_k4abt_confidence_is_min_level_2_over_2(level, conf):
    assert k4abt.confidence(level) == conf


def test_k4abt_body_maps_mm_and_nulls_what_the_sdk_did_not_give():
    joints = [[10.0 * i, -5.0, 2000.0, 2] for i in range(32)]
    joints[3] = [math.nan, 0.0, 1.0, 2]  # a NaN position
    joints[4][3] = -1  # not an SDK level
    joints[5][3] = 3  # HIGH
    [b] = k4abt.K4abtMapping().bodies({"bodies": [{"id": 9, "joints": joints}]})
    assert b.id == 9 and len(b.joints) == 32
    assert b.joints[0] == [0.0, -5.0, 2000.0, 1.0]
    assert b.joints[3] is None and b.joints[4] is None
    assert b.joints[5][3] == 1.0
    msg = protocol.skeleton("cam0", 1, 1, "k4abt_32", [b], units="mm")
    assert msg["units"] == "mm"


def test_k4abt_26_joint_bodies_are_refused():
    with pytest.raises(ProtocolError, match="26"):
        k4abt.K4abtMapping().bodies({"bodies": [{"id": 1, "joints": [[0, 0, 1, 2]] * 26}]})


def test_kinect2_states_map_to_1_05_null():
    joints = [[0.1, 0.2, 2.0, kinect2.TRACKED]] * 25
    joints = list(joints)
    joints[1] = [0.1, 0.2, 2.0, kinect2.INFERRED]
    joints[2] = [0.1, 0.2, 2.0, kinect2.NOT_TRACKED]
    joints[3] = [math.inf, 0.2, 2.0, kinect2.TRACKED]
    [b] = kinect2.Kinect2Mapping().bodies({"bodies": [{"id": 72057594037930000, "joints": joints}]})
    assert [j[3] if j else None for j in b.joints[:4]] == [1.0, 0.5, None, None]


def test_fixtures_are_the_synthetic_person_in_the_camera_frame():
    rows = k4abt.fixture_rows()
    assert len(rows) == int(fixture.DURATION_S * 30)
    [b] = k4abt.K4abtMapping().bodies(rows[0]["native"])
    # Pelvis back in the world frame: the walk's start at (0, -3.5), 0.95 m up.
    r = fixture.rotation(fixture.DEMO_POSE)
    pc = [v / 1000 for v in b.joints[0][:3]]
    pw = [sum(r[i][k] * pc[k] for k in range(3)) + fixture.DEMO_POSE[a] for i, a in enumerate(("x_m", "y_m", "z_m"))]
    assert pw == pytest.approx([0.0, -3.5, 0.95], abs=0.003)
    # In front of the camera (optical z forward).
    assert pc[2] > 1.0
    rows2 = kinect2.fixture_rows()
    [b2] = kinect2.Kinect2Mapping().bodies(rows2[0]["native"])
    assert b2.joints[kinect2.KINECT_V2_JOINTS.index("thumb_left")] is None
    assert b2.joints[kinect2.KINECT_V2_JOINTS.index("foot_left")][3] == 0.5


def test_synthetic_person_raises_the_right_hand_above_the_head():
    up = fixture.person(8.5)
    down = fixture.person(2.0)
    assert up["hand_right"][2] > up["head"][2] + 0.3
    assert down["hand_right"][2] < down["head"][2]
    # Jitter: no two frames are bit-identical, even standing still.
    assert fixture.person(3.5) != fixture.person(3.5 + 1 / 30)
