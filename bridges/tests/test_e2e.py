"""End to end: each bridge's fixture stream into `cellguard run` with the simulated robot.

For every bridge a fresh `cellguard sim-robot` and `cellguard run` (the demo config with the
camera's joint set and free ports) are started, the bridge replays its fixture of the
synthetic person (far away, walks in, stops close, backs off, raises the right hand, lowers
it), and `/api/status` is polled: the state must go through `reduced_speed`,
`monitored_stop` and (for the anatomical joint sets) `pose_stop`; the generic `points` set
has no pose stop and must never reach it. When the fixture ends the camera goes stale and
cellguard must fault: the bridge sends nothing it did not see.

Needs the daemon binary in $CELLGUARD_BIN (tests/suites.d/30-bridges.sh sets it).
"""

import json
import os
import pathlib
import socket
import subprocess
import sys
import threading
import time
import urllib.request

import pytest

from cellguard_bridges import fixture, k4abt, kinect2
from cellguard_bridges.client import Runner, RunnerOptions

REPO = pathlib.Path(__file__).resolve().parents[2]
BIN = os.environ.get("CELLGUARD_BIN")
pytestmark = pytest.mark.skipif(not BIN, reason="CELLGUARD_BIN not set (run tests/suites.d/30-bridges.sh)")

ANATOMICAL = ["reduced_speed", "monitored_stop", "pose_stop"]


def free_ports(n):
    socks = [socket.socket() for _ in range(n)]
    for s in socks:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


def free_port_base():
    # sim-robot binds base .. base+4; find five consecutive free ports.
    for _ in range(50):
        (base,) = free_ports(1)
        base = base - base % 8
        try:
            socks = []
            for p in range(base, base + 5):
                s = socket.socket()
                s.bind(("127.0.0.1", p))
                socks.append(s)
            for s in socks:
                s.close()
            return base
        except OSError:
            for s in socks:
                s.close()
    raise RuntimeError("no free port range")


class Cell:
    """sim-robot + cellguard run with one camera of the given joint set."""

    def __init__(self, tmp, joint_set):
        self.tmp = tmp
        base = free_port_base()
        self.skeleton_port, self.depth_port, self.http_port = free_ports(3)
        text = (REPO / "config/demo.toml").read_text()
        text = text.replace('host = "127.0.0.1"', f'host = "127.0.0.1"\nport_base = {base}', 1)
        text = text.replace('skeleton_listen = "127.0.0.1:0"', f'skeleton_listen = "127.0.0.1:{self.skeleton_port}"')
        text = text.replace('depth_listen = "127.0.0.1:0"', f'depth_listen = "127.0.0.1:{self.depth_port}"')
        text = text.replace('listen = "127.0.0.1:9100"', f'listen = "127.0.0.1:{self.http_port}"')
        text = text.replace('joint_set = "kinect_v2_25"', f'joint_set = "{joint_set}"')
        # Fixture units differ per tracker (k4abt sends mm): let the camera take either.
        text = text.replace('units = "m"\nclock', 'clock')
        # A loaded CI machine: a little more slack than the demo's 150 ms before "stale".
        text = text.replace("timeout_ms = 150", "timeout_ms = 300")
        if joint_set == "points":
            text = text.replace("[geometry.human]", "[geometry.human]\npoint_radius_m = 0.20", 1)
        self.config = tmp / "cell.toml"
        self.config.write_text(text)
        check = subprocess.run([BIN, "check-config", str(self.config)], capture_output=True, text=True)
        assert check.returncode == 0, check.stdout + check.stderr
        self.check_output = check.stdout
        self.log = open(tmp / "cellguard.log", "w")
        self.robot = subprocess.Popen([BIN, "sim-robot", "--port-base", str(base)], stdout=self.log, stderr=self.log)
        time.sleep(0.3)
        self.daemon = subprocess.Popen([BIN, "run", "--config", str(self.config)], stdout=self.log, stderr=self.log)
        self.states = []
        self.stop = False
        self.poller = threading.Thread(target=self._poll, daemon=True)
        self._wait_http()
        self.poller.start()

    def _status(self):
        with urllib.request.urlopen(f"http://127.0.0.1:{self.http_port}/api/status", timeout=1) as r:
            return json.load(r)

    def _wait_http(self):
        end = time.monotonic() + 15
        while time.monotonic() < end:
            try:
                self._status()
                return
            except OSError:
                time.sleep(0.1)
        raise AssertionError("cellguard's HTTP never came up: " + (self.tmp / "cellguard.log").read_text()[-3000:])

    def _poll(self):
        while not self.stop:
            try:
                s = self._status()["state"]
                if not self.states or self.states[-1] != s:
                    self.states.append(s)
            except OSError:
                pass
            time.sleep(0.05)

    def close(self):
        self.stop = True
        for p in (self.daemon, self.robot):
            p.terminate()
        for p in (self.daemon, self.robot):
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
        self.log.close()

    def wait_for(self, state, timeout):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if state in self.states:
                return True
            time.sleep(0.05)
        return False


def run_bridge(cmd):
    env = dict(os.environ)
    env.pop("CELLGUARD_SENSOR_TOKEN", None)
    return subprocess.run([sys.executable, "-m"] + cmd, capture_output=True, text=True, env=env, timeout=60)


def check_story(cell, anatomical=True):
    states = cell.states
    log = (cell.tmp / "cellguard.log").read_text()[-4000:]
    assert "normal" in states, f"{states}\n{log}"
    after = states[states.index("normal"):]
    assert "reduced_speed" in after, f"{states}\n{log}"
    assert "monitored_stop" in after, f"{states}\n{log}"
    if anatomical:
        assert "pose_stop" in after, f"{states}\n{log}"
        # In order: slowed and stopped on the way in, the pose stop later.
        assert after.index("monitored_stop") < after.index("pose_stop"), states
    else:
        assert "pose_stop" not in states, states
    # The fixture is over: stale camera, fault (not "nobody there").
    end = time.monotonic() + 5
    while time.monotonic() < end and cell.states[-1] != "fault":
        time.sleep(0.05)
    assert cell.states[-1] == "fault", f"{cell.states}\n{log}"


@pytest.fixture
def cell_factory(tmp_path):
    cells = []

    def make(joint_set):
        c = Cell(tmp_path, joint_set)
        cells.append(c)
        return c

    yield make
    for c in cells:
        c.close()


def bridge_args(cell):
    return ["--connect", f"127.0.0.1:{cell.skeleton_port}", "--camera-id", "cam0", "--stall-exit-s", "2"]


@pytest.mark.parametrize("tracker, module, joint_set", [
    ("k4abt", "cellguard_bridges.k4abt", "k4abt_32"),
    ("kinect2", "cellguard_bridges.kinect2", "kinect_v2_25"),
])
def test_tracker_fixture_drives_cellguard(tmp_path, cell_factory, tracker, module, joint_set):
    rows = (k4abt if tracker == "k4abt" else kinect2).fixture_rows()
    path = tmp_path / f"{tracker}.ndjson"
    fixture.write_rows(str(path), rows)
    cell = cell_factory(joint_set)
    r = run_bridge([module, "--fixture", str(path)] + bridge_args(cell))
    assert r.returncode == 0, r.stderr
    check_story(cell)


def test_ros2_marker_array_bag_drives_cellguard(tmp_path, cell_factory):
    from test_ros2 import person_marker_bag

    person_marker_bag(tmp_path / "bag")
    cell = cell_factory("k4abt_32")
    r = run_bridge(["cellguard_bridges.ros2", "--input", "markers", "--topic", "/body_tracking_data",
                    "--bag", str(tmp_path / "bag")] + bridge_args(cell))
    assert r.returncode == 0, r.stderr
    check_story(cell)


def test_ros2_pose_array_in_world_frame_drives_cellguard_without_pose_stop(tmp_path, cell_factory):
    from test_ros2 import header, write_bag
    from cellguard_bridges import ros2

    ts = ros2.typestore()
    t = ts.types
    names = ["head", "shoulder_left", "shoulder_right", "elbow_left", "elbow_right", "hand_left", "hand_right",
             "spine_chest", "pelvis", "knee_left", "knee_right", "foot_left", "foot_right"]
    msgs = []
    for tt in fixture.frames():
        p = fixture.person(tt)
        stamp = 1_700_000_000_000_000_000 + int(tt * 1e9)
        poses = [t["geometry_msgs/msg/Pose"](position=t["geometry_msgs/msg/Point"](x=p[n][0], y=p[n][1], z=p[n][2]),
                                             orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0))
                 for n in names]
        msgs.append((stamp, t["geometry_msgs/msg/PoseArray"](header=header(ts, stamp, "world"), poses=poses)))
    write_bag(tmp_path / "bag", "/human_points", ros2.MSGTYPES["posearray"], msgs)
    cell = cell_factory("points")
    assert "no pose stop" in cell.check_output
    r = run_bridge(["cellguard_bridges.ros2", "--input", "posearray", "--topic", "/human_points", "--world",
                    "--expect-frame", "world", "--bag", str(tmp_path / "bag")] + bridge_args(cell))
    assert r.returncode == 0, r.stderr
    check_story(cell, anatomical=False)


def test_realsense_software_device_drives_cellguard(cell_factory):
    from synthetic_rs import ProjectedEstimator, SoftwareCamera
    from cellguard_bridges.realsense import RealSenseMapping, RealSenseSource

    cam = SoftwareCamera()
    cell = cell_factory("mediapipe_33")
    scene = {}

    def landmarks_at(ts_ms):
        # The scene drawn into the frame with this timestamp (the estimator's "image").
        keys = list(scene)  # the feeding thread adds entries meanwhile
        if not keys:
            return None
        return scene[min(keys, key=lambda k: abs(k - ts_ms))]

    times = list(fixture.frames())
    done = threading.Event()

    def feed():
        start = time.monotonic()
        for i, t in enumerate(times):
            due = start + t
            if due > time.monotonic():
                time.sleep(due - time.monotonic())
            lm = fixture.camera_person(t)
            ts = time.time() * 1000.0
            scene[ts] = lm
            cam.push(cam.render(lm), __import__("numpy").zeros((cam.h, cam.w, 3), dtype="uint8"), ts)
        done.set()

    source = RealSenseSource(cam.pipeline)
    mapping = RealSenseMapping(ProjectedEstimator(cam, landmarks_at), [0.05] * 33)
    opts = RunnerOptions(camera_id="cam0", connect=("127.0.0.1", cell.skeleton_port), stall_timeout_s=0.3,
                         stall_exit_s=1.5, sender="cellguard-realsense test")
    runner = Runner(opts, source, mapping)
    th = threading.Thread(target=feed, daemon=True)
    th.start()
    rc = runner.run()  # ends when the software camera stops: stalled, exit 3
    runner.close()
    assert done.is_set()
    assert rc == 3
    # The software device's syncer pairs about half of the frames: enough for 15 Hz.
    assert runner.frames_sent > 0.3 * len(times), runner.frames_sent
    check_story(cell)
