"""python-urx 0.11 (PyPI `urx`, the real third-party client) against `cellguard sim-robot`.

urx reads the secondary port (30002) only and tells the controller version by the length of the
RobotModeData sub-package: 38 bytes is 3.0, 46 is 3.2, anything else the pre-3.0 layout. Its
`movej(..., wait=True)` sends a one-line URScript program to 30002 and then watches the secondary
stream until the program stops running and the joints are near the target. So this test checks
that the simulator's primary/secondary layouts follow `--controller-version` and that its
URScript interpreter runs what urx sends, seen both by urx and by the simulator itself (its
control port's `state`). urx's realtime monitor (30003) and its digital inputs (MasterBoardData)
are read too. The TCP pose urx reads is checked against an independent UR10 forward
kinematics below (UR's published DH parameters), not against the simulator's own.

Run by tests/suites.d/35-urx.sh with target/urx-venv (tests/deps.d/urx.sh); needs CELLGUARD_BIN.
"""
import math
import os
import socket
import subprocess
import threading
import time

import numpy as np
import pytest
import urx
from urx.urrobot import RobotException, URRobot

# urx always connects to 30002: the simulators take the standard ports on an address of their
# own, so nothing bound on 127.0.0.1 (another test, a developer's simulator) is in the way.
HOST = "127.0.0.13"
Q0 = [0.1, -1.2, 1.1, -1.4, -1.5, 0.2]
TARGET = [0.4, -1.1, 1.0, -1.4, -1.5, 0.3]
# Joint speed of the moves, rad/s: the 0.3 rad move lasts about 1.5 s, longer than the
# simulator's catch-up after a host stall (1 s), so the program's running phase always shows
# in some package of the 10 Hz secondary stream.
MOVE_SPEED = 0.2
# rtde runtime_state values.
STOPPED, PLAYING = 1, 2
DEADLINE_S = 20.0

# UR10 (CB3) DH parameters as UR publishes them: d1, a2, a3, d4, d5, d6.
D1, A2, A3, D4, D5, D6 = 0.1273, -0.612, -0.5723, 0.163941, 0.1157, 0.0922


def ur10_fk(q):
    """The flange pose (the simulator has no tool offset): a 4x4 matrix."""
    dh = [(D1, 0.0, math.pi / 2), (0.0, A2, 0.0), (0.0, A3, 0.0),
          (D4, 0.0, math.pi / 2), (D5, 0.0, -math.pi / 2), (D6, 0.0, 0.0)]
    t = np.eye(4)
    for theta, (d, a, alpha) in zip(q, dh):
        ct, st, ca, sa = math.cos(theta), math.sin(theta), math.cos(alpha), math.sin(alpha)
        t = t @ np.array([[ct, -st * ca, st * sa, a * ct],
                          [st, ct * ca, -ct * sa, a * st],
                          [0.0, sa, ca, d],
                          [0.0, 0.0, 0.0, 1.0]])
    return t


def rotvec_to_matrix(rv):
    angle = np.linalg.norm(rv)
    if angle < 1e-12:
        return np.eye(3)
    k = np.asarray(rv) / angle
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * kx + (1 - math.cos(angle)) * kx @ kx


class Sim:
    """`cellguard sim-robot` on the standard ports of HOST, with an OS-chosen control port."""

    def __init__(self, version):
        binary = os.environ.get("CELLGUARD_BIN")
        assert binary, "CELLGUARD_BIN must name the cellguard binary (tests/suites.d/35-urx.sh sets it)"
        self.proc = subprocess.Popen(
            [binary, "sim-robot", "--model", "ur10", "--controller-version", version,
             "--bind", HOST, "--control-port", "0", "--q0", ",".join(map(str, Q0))],
            stdout=subprocess.PIPE, text=True)
        ready = self.proc.stdout.readline()
        if not ready.startswith("sim-robot ready"):
            self.proc.kill()
            self.proc.wait(timeout=10)
            pytest.fail(f"sim-robot did not start: {ready!r}")
        host, port = ready.split(" control ")[1].split()[0].rsplit(":", 1)
        self.control = socket.create_connection((host, int(port)), timeout=5)
        self.control_rd = self.control.makefile("r")

    def command(self, text):
        self.control.sendall(text.encode() + b"\n")
        line = self.control_rd.readline().strip()
        assert line.startswith("ok"), f"{text}: {line}"
        return line

    def state(self):
        line = self.command("state")
        fields = dict(kv.split("=", 1) for kv in line[3:].split())
        fields["q"] = [float(x) for x in fields["q"].split(",")]
        fields["runtime_state"] = int(fields["runtime_state"])
        return fields

    def close(self):
        self.control.close()
        self.proc.terminate()
        self.proc.wait(timeout=10)


class Recorder(threading.Thread):
    """Records, while a move runs, what urx believes (is_program_running, from the secondary
    stream) and what the simulator says (runtime_state), as sequences without repeats."""

    def __init__(self, robot, sim):
        super().__init__(daemon=True)
        self.robot, self.sim = robot, sim
        self.urx_running, self.sim_runtime = [], []
        self.done = threading.Event()

    def run(self):
        while not self.done.is_set():
            for seq, value in ((self.urx_running, self.robot.is_program_running()),
                               (self.sim_runtime, self.sim.state()["runtime_state"])):
                if not seq or seq[-1] != value:
                    seq.append(value)
            time.sleep(0.02)

    def stop(self):
        self.done.set()
        self.join(timeout=5)


@pytest.fixture
def connect():
    sims, robots = [], []

    def start(version):
        sims.append(Sim(version))
        # use_rt: urx also reads the realtime port (30003) for its *_rt methods and forces.
        robots.append(urx.Robot(HOST, use_rt=True))
        return sims[-1], robots[-1]

    yield start
    # The simulator goes even when urx failed to connect, so its ports are free again.
    for robot in robots:
        robot.close()
    for sim in sims:
        sim.close()


def check_reads(robot):
    q = robot.getj()
    assert q == pytest.approx(Q0, abs=1e-12)
    # URRobot.getl is the plain secondary read; urx.Robot.getl needs math3d < 4 (deps.d/urx.sh).
    pose = URRobot.getl(robot)
    fk = ur10_fk(Q0)
    assert pose[:3] == pytest.approx(list(fk[:3, 3]), abs=1e-9)
    assert rotvec_to_matrix(pose[3:]) == pytest.approx(fk[:3, :3], abs=1e-9)
    # get_pose: the same pose as a math3d Transform in urx's base csys (identity).
    t = robot.get_pose()
    assert list(t.pos) == pytest.approx(list(fk[:3, 3]), abs=1e-9)
    assert np.asarray(t.orient.array) == pytest.approx(fk[:3, :3], abs=1e-9)
    # The realtime port: joints and the tool vector, as urx's URRTMonitor unpacks them.
    assert list(robot.rtmon.q_actual(wait=True)) == pytest.approx(Q0, abs=1e-12)
    rt_pose = robot.rtmon.tcf_pose(wait=True)
    assert list(rt_pose[:3]) == pytest.approx(list(fk[:3, 3]), abs=1e-9)
    assert rotvec_to_matrix(rt_pose[3:]) == pytest.approx(fk[:3, :3], abs=1e-9)


@pytest.mark.parametrize("version, mode_len, urx_version", [
    ("3.1.18024.0", 38, (3, 0)),
    ("3.4.5.100", 46, (3, 2)),
])
def test_urx_reads_and_completes_movej_on_cb3(connect, version, mode_len, urx_version):
    sim, robot = connect(version)
    data = robot.secmon.get_all_data(wait=True)
    assert data["RobotModeData"]["size"] == mode_len
    assert robot.secmon._parser.version == urx_version
    assert robot.is_running(), data["RobotModeData"]
    check_reads(robot)

    # The digital input bank, through urx's MasterBoardData reading (10 Hz, so wait for it).
    assert robot.get_digital_in(3, wait=True) == 0
    sim.command("input standard 3 on")
    deadline = time.monotonic() + DEADLINE_S
    while robot.get_digital_in(3, wait=True) != 1:
        assert time.monotonic() < deadline, "urx never saw standard input 3"
    assert robot.get_digital_in(2) == 0
    assert robot.get_digital_in_bits() == 1 << 3

    rec = Recorder(robot, sim)
    rec.start()
    t0 = time.monotonic()
    q = robot.movej(TARGET, acc=1.0, vel=MOVE_SPEED, wait=True)
    elapsed = time.monotonic() - t0
    time.sleep(0.3)  # let the recorder see the stopped program in both views
    rec.stop()

    assert q == pytest.approx(TARGET, abs=1e-3)
    assert sim.state()["q"] == pytest.approx(TARGET, abs=1e-6)
    # The program was seen running and then stopped, by urx and by the simulator.
    assert rec.urx_running[-2:] == [True, False], rec.urx_running
    assert PLAYING in rec.sim_runtime and rec.sim_runtime[-1] == STOPPED, rec.sim_runtime
    assert elapsed < DEADLINE_S
    # The pose follows the joints: the cartesian info is the FK of the target.
    pose = URRobot.getl(robot, wait=True)
    assert pose[:3] == pytest.approx(list(ur10_fk(TARGET)[:3, 3]), abs=1e-6)


def test_urx_reads_e_series_but_cannot_wait_for_a_move(connect):
    """urx 0.11 knows no 47-byte RobotModeData (3.5+, every e-Series): it falls back to the
    pre-3.0 layout, where "running" means robot mode 0, so a waiting move raises "Robot
    stopped" at once, as users report against real controllers (SintefManufacturing/python-urx
    issues #41 and #109). Reads work, and the program it sent does run."""
    sim, robot = connect("5.11.0.108249")
    data = robot.secmon.get_all_data(wait=True)
    assert data["RobotModeData"]["size"] == 47
    assert data["RobotModeData"]["robotMode"] == 7
    assert robot.secmon._parser.version == (0, 0)
    check_reads(robot)

    with pytest.raises(RobotException, match="Robot stopped"):
        robot.movej(TARGET, acc=1.0, vel=MOVE_SPEED, wait=True)
    deadline = time.monotonic() + DEADLINE_S
    seen_playing = False
    while True:
        s = sim.state()
        seen_playing |= s["runtime_state"] == PLAYING
        if s["runtime_state"] == STOPPED and robot.getj(wait=True) == pytest.approx(TARGET, abs=1e-6):
            break
        assert time.monotonic() < deadline, f"the move never ended: {s}"
        time.sleep(0.02)
    assert seen_playing
