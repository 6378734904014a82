"""The shared sender over a real loopback socket, and what it does with bad input: a tracker
that stalls, a device that disconnects, cellguard restarting, NaN data."""

import logging
import math
import time

import pytest

from cellguard_bridges.client import EXIT_STALLED, DeviceLost, Frame, Mapping, Runner, RunnerOptions, Source
from cellguard_bridges.protocol import Body


class PointsMapping(Mapping):
    joint_set = "points"

    def bodies(self, native):
        return [Body(b["id"], b["joints"]) for b in native]


class Scripted(Source):
    """Plays a script: a list of frames (native), 'stall' (None from then on), 'lost'
    (DeviceLost once), 'end' (StopIteration)."""

    def __init__(self, script, open_failures=0, rate_hz=100.0):
        self.script = list(script)
        self.open_failures = open_failures
        self.opens = 0
        self.dev = 1_000_000
        self.period = 1.0 / rate_hz

    def open(self):
        self.opens += 1
        if self.open_failures > 0:
            self.open_failures -= 1
            raise DeviceLost("USB device not found")

    def read(self, timeout_s):
        if not self.script:
            raise StopIteration
        item = self.script[0]
        if item == "stall":
            time.sleep(timeout_s)
            return None
        self.script.pop(0)
        if item == "lost":
            raise DeviceLost("device disconnected")
        if item == "end":
            raise StopIteration
        time.sleep(self.period)
        self.dev += int(self.period * 1e9)
        return Frame(device_ns=self.dev, native=item)

    def close(self):
        pass


def person(x):
    return [{"id": 1, "joints": [[x, 0.0, 2.0, 1.0]]}]


def opts(listener, **kw):
    base = dict(camera_id="cam0", connect=("127.0.0.1", listener.port), token="s3cret",
                heartbeat_s=0.05, stall_timeout_s=0.05, stall_exit_s=0.6)
    base.update(kw)
    return RunnerOptions(**base)


def skeletons(msgs):
    return [m for m in msgs if m["type"] == "skeleton"]


def test_hello_first_then_frames_with_increasing_seq_and_empty_frames(listener):
    r = Runner(opts(listener), Scripted([person(0.1), [], person(0.2), "end"]), PointsMapping())
    assert r.run() == 0
    assert listener.wait_for(lambda l: len(l.messages()) >= 4)
    msgs = listener.connections[0]
    assert msgs[0] == {"v": 1, "type": "hello", "camera_id": "cam0", "sender": "cellguard-bridges",
                       "joint_set": "points", "token": "s3cret"}
    sk = skeletons(msgs)
    assert [len(m["bodies"]) for m in sk] == [1, 0, 1]  # nobody seen is still a frame
    seqs = [m["seq"] for m in msgs[1:]]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    # Capture times follow the device clock (10 ms apart), mapped onto realtime.
    t = [m["t_capture_ns"] for m in sk]
    assert abs(t[0] - time.time_ns()) < 2e9
    assert t[2] - t[0] == pytest.approx(20e6, abs=1e3)
    r.close()


def test_a_stalled_tracker_gets_heartbeats_only_then_the_bridge_exits(listener, caplog):
    caplog.set_level(logging.INFO, "cellguard_bridges")
    r = Runner(opts(listener), Scripted([person(0.1), person(0.2), "stall"]), PointsMapping())
    t0 = time.monotonic()
    assert r.run() == EXIT_STALLED
    assert 0.5 <= time.monotonic() - t0 < 5
    listener.wait_for(lambda l: sum(m["type"] == "heartbeat" for m in l.messages()) >= 3)
    msgs = listener.connections[0]
    kinds = [m["type"] for m in msgs]
    first_hb = kinds.index("heartbeat")
    # After the stall: no skeleton frame at all (neither the last one repeated nor an empty one).
    assert "skeleton" not in kinds[first_hb:]
    assert len(skeletons(msgs)) == 2
    assert "tracker stalled" in caplog.text and "exiting" in caplog.text
    r.close()


def test_a_disconnected_device_is_reopened_and_nothing_is_invented_meanwhile(listener, caplog):
    caplog.set_level(logging.INFO, "cellguard_bridges")
    src = Scripted([person(0.1), "lost", person(0.3), "end"], open_failures=0)
    r = Runner(opts(listener, stall_exit_s=5.0), src, PointsMapping())

    # The reopen fails twice before the device is back.
    real_open = src.open
    fails = {"n": 2}

    def flaky_open():
        if src.opens >= 1 and fails["n"] > 0:
            fails["n"] -= 1
            src.opens += 1
            raise DeviceLost("USB device not found")
        real_open()

    src.open = flaky_open
    assert r.run() == 0
    listener.wait_for(lambda l: len(skeletons(l.messages())) >= 2)
    sk = skeletons(listener.messages())
    assert [m["bodies"][0]["joints"][0][0] for m in sk] == [0.1, 0.3]
    assert "tracker lost (device disconnected)" in caplog.text
    assert "cannot open the tracker (USB device not found)" in caplog.text
    assert src.opens == 4
    r.close()


def test_cellguard_restarting_means_reconnect_new_hello_and_seq_keeps_rising(listener, caplog):
    caplog.set_level(logging.INFO, "cellguard_bridges")
    script = [person(0.01 * i) for i in range(20)] + ["end"]
    src = Scripted(script, rate_hz=50.0)
    r = Runner(opts(listener), src, PointsMapping())
    r.skeleton.backoff_min_s = 0.02
    import threading

    th = threading.Thread(target=r.run)
    th.start()
    assert listener.wait_for(lambda l: len(skeletons(l.messages())) >= 3)
    listener.drop_peers()  # cellguard restarts
    th.join(10)
    assert listener.wait_for(lambda l: len(l.connections) >= 2)
    second = listener.connections[1]
    assert second[0]["type"] == "hello"
    seqs = [m["seq"] for m in skeletons(listener.messages())]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    # Frames produced while the link was down were dropped, not replayed later. Every frame is
    # either received or counted as dropped, except at most one: a frame that was still unread
    # in the listener's socket when it closed (the sender saw it accepted by TCP).
    assert len(seqs) + r.skeleton.dropped_while_down >= 20 - 1 - 1
    assert "connection to cellguard lost" in caplog.text
    r.close()


def test_cellguard_not_there_yet_backs_off(caplog):
    caplog.set_level(logging.INFO, "cellguard_bridges")
    import socket

    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nothing listens here
    r = Runner(RunnerOptions(camera_id="cam0", connect=("127.0.0.1", port)), Scripted([person(0.1)] * 30 + ["end"]), PointsMapping())
    assert r.run() == 0
    assert r.frames_sent == 0 and r.skeleton.dropped_while_down == 30
    # Backoff: far fewer connection attempts than frames.
    assert caplog.text.count("cannot reach cellguard") < 10
    r.close()


def test_nan_from_a_tracker_is_dropped_with_the_reason_never_sent(listener, caplog):
    caplog.set_level(logging.INFO, "cellguard_bridges")
    bad = [{"id": 1, "joints": [[math.nan, 0.0, 2.0, 1.0]]}]
    r = Runner(opts(listener), Scripted([person(0.1), bad, person(0.2), "end"]), PointsMapping())
    assert r.run() == 0
    listener.wait_for(lambda l: len(skeletons(l.messages())) >= 2)
    sk = skeletons(listener.messages())
    assert [m["bodies"][0]["joints"][0][0] for m in sk] == [0.1, 0.2]
    assert r.frames_dropped == 1
    assert "frame dropped, not sent" in caplog.text and "non-finite" in caplog.text
    r.close()


def test_depth_only_sender_opens_no_skeleton_connection(listener):
    from conftest import Listener
    from cellguard_bridges import protocol
    from cellguard_bridges.depth import FixtureDepth

    depth_listener = Listener()
    src = FixtureDepth(frames=5, rate_hz=200.0)
    r = Runner(opts(listener, depth_connect=("127.0.0.1", depth_listener.port)), src, None)
    assert r.run() == 0
    assert depth_listener.wait_for(lambda l: sum(len(x) for x in l.raw) > 5 * 64 * 48 * 2)
    buf = b"".join(depth_listener.raw)
    hello, payload, buf = protocol.decode_depth_frame(buf)
    assert hello["type"] == "hello" and hello["token"] == "s3cret" and payload == b""
    headers = []
    while buf:
        h, p, buf = protocol.decode_depth_frame(buf)
        headers.append(h)
        import numpy as np

        img = np.frombuffer(p, dtype="<u2").reshape(h["height"], h["width"])
        assert (img[0:2] == 0).all()  # NaN pixels went out as "no measurement"
    assert [h["seq"] for h in headers] == [1, 2, 3, 4, 5]
    assert listener.connections == []  # no skeleton connection: it would claim "nobody there"
    r.close()
    depth_listener.close()
