"""ROS 2 relay: skeleton topics -> cellguard, with the mapping pure and ROS-free.

Inputs (`--input`):
- `markers`: `visualization_msgs/MarkerArray` from the Azure Kinect ROS driver's
  `body_tracking_data`: one marker per joint, `marker.id = body_id * 100 + joint` (k4abt
  joint order), positions in metres in the marker's `header.frame_id` -> `k4abt_32`. The
  driver publishes no per-joint confidence, so a reported joint gets `--confidence`
  (default 1.0) and a missing one is `null`.
- `posearray`: `geometry_msgs/PoseArray` (the ssm_safety convention): one point per pose,
  one body -> the generic `points` set.
- `zed`: `zed_msgs/ObjectsStamped`: each tracked person with a skeleton sends its finite 3D
  keypoints, one without sends its position -> `points`, confidence `object.confidence / 100`.

Frames: messages must be in one `header.frame_id` (`--expect-frame`, refused otherwise, so a
misconfigured tf tree cannot mix frames silently). With `--world` the relay says
`frame_id = "world"` (the tracker, or tf2 upstream, already transformed into cellguard's world
frame); otherwise `"camera"` and cellguard applies the camera's configured pose.

Clock: `header.stamp` is ROS time, which is CLOCK_REALTIME on a host without `use_sim_time`;
it goes out as `t_capture_ns` unchanged.

`rclpy` is imported only in `main` (it comes with ROS, not from PyPI). `--bag` replays a
ROS 2 bag read with `rosbags` instead, which is how the mapping is tested without ROS.
"""

from __future__ import annotations

import math
import time
from typing import Any, Dict, List, Optional, Sequence

from . import cli
from .client import Frame, Mapping, Source
from .protocol import MAX_POINTS, Body, ProtocolError

DELETE, DELETEALL = 2, 3


def stamp_ns(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _finite(*v: float) -> bool:
    return all(math.isfinite(x) for x in v)


def _check_frame(header: Any, expect: Optional[str]) -> None:
    if expect is not None and header.frame_id != expect:
        raise ProtocolError(f"message in frame {header.frame_id!r}, expected {expect!r}")


def markers_to_bodies(msg: Any, confidence: float = 1.0, expect_frame: Optional[str] = None) -> List[Body]:
    """MarkerArray (Azure Kinect ROS driver) -> k4abt_32 bodies."""
    bodies: Dict[int, List[Optional[list]]] = {}
    for m in msg.markers:
        if m.action in (DELETE, DELETEALL):
            continue
        _check_frame(m.header, expect_frame)
        body_id, joint = divmod(int(m.id), 100)
        if joint >= 32:
            raise ProtocolError(f"marker id {m.id}: joint {joint} is not a k4abt joint")
        p = m.pose.position
        joints = bodies.setdefault(body_id, [None] * 32)
        joints[joint] = [p.x, p.y, p.z, confidence] if _finite(p.x, p.y, p.z) else None
    return [Body(id=k, joints=v) for k, v in sorted(bodies.items())]


def posearray_to_bodies(msg: Any, expect_frame: Optional[str] = None) -> List[Body]:
    """PoseArray -> one `points` body (none when the array is empty: nobody seen)."""
    _check_frame(msg.header, expect_frame)
    pts = [[p.position.x, p.position.y, p.position.z, 1.0] for p in msg.poses]
    if any(not _finite(*q[:3]) for q in pts):
        raise ProtocolError("a pose with a non-finite position")
    if not pts:
        return []
    if len(pts) > MAX_POINTS:
        raise ProtocolError(f"{len(pts)} poses, at most {MAX_POINTS}")
    return [Body(id=0, joints=pts)]


def zed_to_bodies(msg: Any, expect_frame: Optional[str] = None) -> List[Body]:
    """zed_msgs/ObjectsStamped -> `points` bodies, one per tracked person."""
    _check_frame(msg.header, expect_frame)
    out = []
    for o in msg.objects:
        if str(o.label).lower() != "person":
            continue
        conf = max(0.0, min(1.0, float(o.confidence) / 100.0))
        pts: List[list] = []
        if getattr(o, "skeleton_available", False):
            for kp in o.skeleton_3d.keypoints:
                x, y, z = (float(v) for v in kp.kp)
                if _finite(x, y, z) and not (x == 0.0 and y == 0.0 and z == 0.0):
                    pts.append([x, y, z, conf])
        if not pts:
            x, y, z = (float(v) for v in o.position)
            if not _finite(x, y, z):
                # A person the SDK lists without a usable position: refuse the frame rather
                # than send a scene without them.
                raise ProtocolError(f"person {o.label_id} without a finite position")
            pts = [[x, y, z, conf]]
        out.append(Body(id=int(o.label_id), joints=pts[:MAX_POINTS]))
    return out


class RosMapping(Mapping):
    def __init__(self, kind: str, world: bool = False, confidence: float = 1.0, expect_frame: Optional[str] = None):
        self.kind = kind
        self.joint_set = "k4abt_32" if kind == "markers" else "points"
        self.units = "m"
        self.frame_id = "world" if world else "camera"
        self.confidence = confidence
        self.expect_frame = expect_frame

    def bodies(self, native: Any) -> List[Body]:
        if self.kind == "markers":
            return markers_to_bodies(native, self.confidence, self.expect_frame)
        if self.kind == "posearray":
            return posearray_to_bodies(native, self.expect_frame)
        return zed_to_bodies(native, self.expect_frame)

    def capture_ns(self, native: Any) -> int:
        if self.kind == "markers":
            live = [m for m in native.markers if m.action not in (DELETE, DELETEALL)]
            if live:
                return stamp_ns(live[0].header)
            # An empty MarkerArray carries no stamp: it was published now.
            return time.time_ns()
        return stamp_ns(native.header)


MSGTYPES = {
    "markers": "visualization_msgs/msg/MarkerArray",
    "posearray": "geometry_msgs/msg/PoseArray",
    "zed": "zed_msgs/msg/ObjectsStamped",
}

# The parts of zed_msgs (zed-ros2-interfaces) the relay reads, for rosbags' type store.
ZED_MSGS = {
    "zed_msgs/msg/Keypoint3D": "float32[3] kp\n",
    "zed_msgs/msg/Skeleton3D": "zed_msgs/Keypoint3D[70] keypoints\n",
    "zed_msgs/msg/Object": (
        "string label\nint16 label_id\nstring sublabel\nfloat32 confidence\nfloat32[3] position\n"
        "float32[6] position_covariance\nfloat32[3] velocity\nbool tracking_available\n"
        "int8 tracking_state\nint8 action_state\nbool skeleton_available\nint8 body_format\n"
        "zed_msgs/Skeleton3D skeleton_3d\n"
    ),
    "zed_msgs/msg/ObjectsStamped": "std_msgs/Header header\nzed_msgs/Object[] objects\n",
}


def typestore():
    """A rosbags type store with the ROS 2 Humble messages and the zed_msgs subset."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    types = {}
    for name, text in ZED_MSGS.items():
        types.update(get_types_from_msg(text, name))
    ts.register(types)
    return ts


class BagSource(Source):
    """Replays one topic of a ROS 2 bag (read with rosbags) at its recorded pace, with
    header stamps shifted to now (a recording is old; cellguard would refuse it as too_old)."""

    def __init__(self, path: str, topic: str, mapping: RosMapping, speed: float = 1.0):
        self.path, self.topic, self.mapping, self.speed = path, topic, mapping, speed

    def open(self) -> None:
        from rosbags.rosbag2 import Reader

        self.ts = typestore()
        self.reader = Reader(self.path)
        self.reader.open()
        conns = [c for c in self.reader.connections if c.topic == self.topic]
        if not conns:
            raise SystemExit(f"{self.path}: no topic {self.topic}")
        self.it = self.reader.messages(connections=conns)
        self.t0: Optional[tuple] = None

    def read(self, timeout_s: float) -> Optional[Frame]:
        conn, bag_ns, raw = next(self.it)
        msg = self.ts.deserialize_cdr(raw, conn.msgtype)
        now_mono, now_rt = time.monotonic(), time.time_ns()
        if self.t0 is None:
            self.t0 = (now_mono, now_rt, bag_ns)
        due = self.t0[0] + (bag_ns - self.t0[2]) / 1e9 / self.speed
        if due > now_mono:
            time.sleep(due - now_mono)
        stamp = self.mapping.capture_ns(msg)
        # Shift the recorded stamp by the same amount as the bag clock.
        capture = self.t0[1] + (stamp - self.t0[2])
        return Frame(device_ns=stamp, native=msg, capture_realtime_ns=capture)

    def close(self) -> None:
        try:
            self.reader.close()
        except Exception:
            pass


class LiveSource(Source):  # pragma: no cover - needs ROS 2
    """Messages pushed by the rclpy subscription (`main`), one per read."""

    def __init__(self, mapping: RosMapping):
        import queue

        self.mapping = mapping
        self.q: "queue.Queue" = queue.Queue(maxsize=4)

    def push(self, msg: Any) -> None:
        import queue

        try:
            self.q.put_nowait(msg)
        except queue.Full:
            # Latest wins: an older message is stale by now.
            try:
                self.q.get_nowait()
            except queue.Empty:
                pass
            self.q.put_nowait(msg)

    def read(self, timeout_s: float) -> Optional[Frame]:
        import queue

        try:
            msg = self.q.get(timeout=timeout_s)
        except queue.Empty:
            return None
        stamp = self.mapping.capture_ns(msg)
        return Frame(device_ns=stamp, native=msg, capture_realtime_ns=stamp)


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = cli.parser("cellguard-ros2", "ROS 2 skeleton topics to cellguard")
    ap.add_argument("--input", choices=sorted(MSGTYPES), default="markers")
    ap.add_argument("--topic", default="/body_tracking_data")
    ap.add_argument("--world", action="store_true", help="positions are already in cellguard's world frame")
    ap.add_argument("--expect-frame", default=None, help="refuse messages in another header.frame_id")
    ap.add_argument("--confidence", type=float, default=1.0, help="confidence for MarkerArray joints")
    ap.add_argument("--bag", default=None, help="replay this ROS 2 bag (rosbags) instead of subscribing")
    args = ap.parse_args(argv)
    cli.setup_logging(args.log_level)
    mapping = RosMapping(args.input, args.world, args.confidence, args.expect_frame)
    if args.bag:
        return cli.run(args, "cellguard-ros2 0.1", BagSource(args.bag, args.topic, mapping, args.speed), mapping)
    import threading

    try:
        import rclpy  # noqa: F401  (ROS 2's apt packages; not on PyPI)
        from rclpy.node import Node
        from rclpy.qos import qos_profile_sensor_data
    except ImportError as e:
        raise SystemExit(f"rclpy not found ({e}): source /opt/ros/<distro>/setup.bash first")
    if args.input == "markers":
        from visualization_msgs.msg import MarkerArray as Msg
    elif args.input == "posearray":
        from geometry_msgs.msg import PoseArray as Msg
    else:
        from zed_msgs.msg import ObjectsStamped as Msg
    source = LiveSource(mapping)
    rclpy.init()
    node = Node("cellguard_relay")
    node.create_subscription(Msg, args.topic, source.push, qos_profile_sensor_data)
    threading.Thread(target=rclpy.spin, args=(node,), daemon=True).start()
    try:
        return cli.run(args, "cellguard-ros2 0.1", source, mapping)
    finally:
        rclpy.shutdown()


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
