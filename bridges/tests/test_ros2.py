"""ROS 2 relay mapping, without ROS: fixture bags written and read with rosbags."""

import math

import pytest

from cellguard_bridges import fixture, k4abt, ros2
from cellguard_bridges.protocol import ProtocolError

rosbags = pytest.importorskip("rosbags")  # a test extra: installed by tests/deps.d/bridges.sh


def header(ts, stamp_ns, frame="depth_camera_link"):
    T = ts.types["builtin_interfaces/msg/Time"]
    H = ts.types["std_msgs/msg/Header"]
    return H(stamp=T(sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000), frame_id=frame)


def marker(ts, stamp_ns, mid, xyz, action=0, frame="depth_camera_link"):
    t = ts.types
    M = t["visualization_msgs/msg/Marker"]
    return M(
        header=header(ts, stamp_ns, frame), ns="", id=mid, type=M.SPHERE, action=action,
        pose=t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=xyz[0], y=xyz[1], z=xyz[2]),
            orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)),
        scale=t["geometry_msgs/msg/Vector3"](x=0.05, y=0.05, z=0.05),
        color=t["std_msgs/msg/ColorRGBA"](r=1.0, g=0.0, b=0.0, a=1.0),
        lifetime=t["builtin_interfaces/msg/Duration"](sec=0, nanosec=250_000_000),
        frame_locked=False, points=[], colors=[], texture_resource="",
        texture=t["sensor_msgs/msg/CompressedImage"](header=header(ts, 0), format="", data=__import__("numpy").zeros(0, dtype="uint8")),
        uv_coordinates=[], text="", mesh_resource="",
        mesh_file=t["visualization_msgs/msg/MeshFile"](filename="", data=__import__("numpy").zeros(0, dtype="uint8")),
        mesh_use_embedded_materials=False,
    )


def marker_array(ts, stamp_ns, bodies):
    """bodies: {body_id: {joint: xyz}} -> MarkerArray as the Azure Kinect ROS driver publishes."""
    MA = ts.types["visualization_msgs/msg/MarkerArray"]
    return MA(markers=[marker(ts, stamp_ns, bid * 100 + j, xyz) for bid, js in bodies.items() for j, xyz in js.items()])


def write_bag(path, topic, msgtype, msgs):
    from rosbags.rosbag2 import Writer

    ts = ros2.typestore()
    with Writer(path, version=8) as w:
        conn = w.add_connection(topic, msgtype, typestore=ts)
        for t_ns, msg in msgs:
            w.write(conn, t_ns, ts.serialize_cdr(msg, msgtype))


def person_marker_bag(path, rate_hz=30.0):
    """The synthetic person as the Azure Kinect ROS driver would publish it (metres)."""
    ts = ros2.typestore()
    msgs = []
    for t in fixture.frames(rate_hz):
        p = fixture.camera_person(t)
        stamp = 1_700_000_000_000_000_000 + int(t * 1e9)
        msgs.append((stamp, marker_array(ts, stamp, {1: {j: p[n] for j, n in enumerate(k4abt.K4ABT_JOINTS)}})))
    write_bag(path, "/body_tracking_data", ros2.MSGTYPES["markers"], msgs)


def read_all(path, topic, kind):
    mapping = ros2.RosMapping(kind)
    src = ros2.BagSource(str(path), topic, mapping, speed=1000.0)
    src.open()
    out = []
    try:
        while True:
            out.append(src.read(1.0))
    except StopIteration:
        pass
    src.close()
    return mapping, out


def test_marker_array_bag_groups_markers_by_body(tmp_path):
    ts = ros2.typestore()
    stamp = 1_700_000_000_123_000_000
    msg = marker_array(ts, stamp, {1: {0: (0.1, 0.2, 2.0), 26: (0.1, -0.5, 2.0)}, 2: {15: (1.0, 0.0, 3.0)}})
    msg.markers.append(marker(ts, stamp, 305, (9.0, 9.0, 9.0), action=ros2.DELETEALL))
    write_bag(tmp_path / "b", "/body_tracking_data", ros2.MSGTYPES["markers"], [(stamp, msg)])
    mapping, frames = read_all(tmp_path / "b", "/body_tracking_data", "markers")
    [f] = frames
    bodies = mapping.bodies(f.native)
    assert [b.id for b in bodies] == [1, 2]
    assert bodies[0].joints[0] == pytest.approx([0.1, 0.2, 2.0, 1.0])
    assert bodies[0].joints[26] == pytest.approx([0.1, -0.5, 2.0, 1.0])
    assert sum(j is not None for j in bodies[0].joints) == 2
    assert bodies[1].joints[15] == pytest.approx([1.0, 0.0, 3.0, 1.0])
    assert mapping.capture_ns(f.native) == stamp
    assert mapping.joint_set == "k4abt_32" and mapping.frame_id == "camera"


def test_marker_frames_must_match_the_expected_frame():
    ts = ros2.typestore()
    msg = marker_array(ts, 1, {1: {0: (0.0, 0.0, 1.0)}})
    assert ros2.markers_to_bodies(msg, expect_frame="depth_camera_link")
    with pytest.raises(ProtocolError, match="frame"):
        ros2.markers_to_bodies(msg, expect_frame="world")


def test_marker_with_a_bad_joint_index_is_refused():
    ts = ros2.typestore()
    msg = ros2_msg = marker_array(ts, 1, {1: {0: (0.0, 0.0, 1.0)}})
    ros2_msg.markers[0].id = 140
    with pytest.raises(ProtocolError, match="joint 40"):
        ros2.markers_to_bodies(msg)


def test_nan_marker_position_is_null_not_invented():
    ts = ros2.typestore()
    msg = marker_array(ts, 1, {1: {0: (math.nan, 0.0, 1.0), 1: (0.0, 0.0, 1.0)}})
    [b] = ros2.markers_to_bodies(msg)
    assert b.joints[0] is None and b.joints[1] is not None


def test_pose_array_bag_is_one_points_body(tmp_path):
    ts = ros2.typestore()
    t = ts.types
    poses = [t["geometry_msgs/msg/Pose"](position=t["geometry_msgs/msg/Point"](x=float(i), y=0.0, z=1.0),
                                         orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)) for i in range(3)]
    msgs = [(5, t["geometry_msgs/msg/PoseArray"](header=header(ts, 5, "world"), poses=poses)),
            (6, t["geometry_msgs/msg/PoseArray"](header=header(ts, 6, "world"), poses=[]))]
    write_bag(tmp_path / "p", "/human_points", ros2.MSGTYPES["posearray"], msgs)
    mapping, frames = read_all(tmp_path / "p", "/human_points", "posearray")
    [b] = mapping.bodies(frames[0].native)
    assert b.joints == [[0.0, 0.0, 1.0, 1.0], [1.0, 0.0, 1.0, 1.0], [2.0, 0.0, 1.0, 1.0]]
    assert mapping.bodies(frames[1].native) == []  # nobody seen
    assert mapping.joint_set == "points"


def zed_objects(ts, stamp, objects):
    t = ts.types
    O = t["zed_msgs/msg/Object"]
    KP = t["zed_msgs/msg/Keypoint3D"]
    SK = t["zed_msgs/msg/Skeleton3D"]
    np = __import__("numpy")
    out = []
    for label, lid, conf, pos, kps in objects:
        keypoints = [KP(kp=np.array(k, dtype=np.float32)) for k in kps] + [KP(kp=np.full(3, np.nan, dtype=np.float32))] * (70 - len(kps))
        out.append(O(label=label, label_id=lid, sublabel="", confidence=conf, position=np.array(pos, dtype=np.float32),
                     position_covariance=np.zeros(6, dtype=np.float32), velocity=np.zeros(3, dtype=np.float32),
                     tracking_available=True, tracking_state=1, action_state=0, skeleton_available=bool(kps),
                     body_format=1, skeleton_3d=SK(keypoints=keypoints)))
    return t["zed_msgs/msg/ObjectsStamped"](header=header(ts, stamp, "zed_left_camera_frame"), objects=out)


def test_zed_objects_bag_maps_people_to_points(tmp_path):
    ts = ros2.typestore()
    msg = zed_objects(ts, 7, [
        ("Person", 4, 80.0, (2.0, 0.0, 0.0), [(2.0, 0.1, 0.5), (2.0, -0.1, 1.5)]),
        ("Person", 5, 50.0, (3.0, 1.0, 0.0), []),
        ("Vehicle", 6, 99.0, (1.0, 1.0, 1.0), []),
    ])
    write_bag(tmp_path / "z", "/zed/obj_det/objects", ros2.MSGTYPES["zed"], [(7, msg)])
    mapping, [f] = read_all(tmp_path / "z", "/zed/obj_det/objects", "zed")
    a, b = mapping.bodies(f.native)
    assert a.id == 4 and len(a.joints) == 2 and a.joints[0][3] == pytest.approx(0.8)
    assert b.id == 5 and b.joints == [[3.0, 1.0, 0.0, 0.5]]


def test_zed_person_without_position_refuses_the_frame():
    ts = ros2.typestore()
    msg = zed_objects(ts, 7, [("Person", 4, 80.0, (math.nan, 0.0, 0.0), [])])
    with pytest.raises(ProtocolError, match="position"):
        ros2.zed_to_bodies(msg)


def test_bag_replay_shifts_stamps_to_now(tmp_path):
    import time

    person_marker_bag(tmp_path / "person")
    mapping, frames = read_all(tmp_path / "person", "/body_tracking_data", "markers")
    assert len(frames) == int(fixture.DURATION_S * 30)
    now = time.time_ns()
    assert abs(frames[0].capture_realtime_ns - now) < 5e9
    assert frames[1].capture_realtime_ns - frames[0].capture_realtime_ns == pytest.approx(1e9 / 30, abs=2)
    [b] = mapping.bodies(frames[0].native)
    assert all(j is not None for j in b.joints)
