"""The sending side every bridge shares: connections to cellguard and the frame loop.

`StreamClient` owns one TCP connection (skeleton NDJSON or depth framing): hello with the
token first, reconnect with exponential backoff, nothing queued while disconnected (a frame
that could not be sent is stale by the time the link is back, so it is dropped, not replayed).

`Runner` drives a `Source` (the tracker or a fixture) through a `Mapping` into the client:

- one skeleton frame per tracker frame, **including empty frames** when nobody is seen (only
  a frame is an observation; heartbeats never renew freshness in cellguard);
- `seq` strictly increasing for the whole process, across reconnects;
- `t_capture_ns` from the device clock through `clock.DeviceClock`;
- a tracker that stalls (no frame within `stall_timeout_s`) gets **heartbeats only**: the
  bridge never repeats the last frame or sends an empty one it did not observe, so cellguard
  sees the camera stale and stops; after `stall_exit_s` the process exits (status 3) so that
  systemd restarts the device;
- a device that disconnects (`DeviceLost`) is reopened with backoff, heartbeats meanwhile;
- a frame the mapping cannot express truthfully (`protocol.ProtocolError`) is dropped and
  logged, never patched up.
"""

from __future__ import annotations

import logging
import select
import socket
import time
from dataclasses import dataclass
from typing import Any, Callable, List, Optional

from . import protocol
from .clock import DeviceClock
from .protocol import Body, ProtocolError

log = logging.getLogger("cellguard_bridges")

EXIT_STALLED = 3


class DeviceLost(RuntimeError):
    """The device or tracker went away; the runner reopens it."""


@dataclass
class Frame:
    """One tracker output: the device's timestamp and the tracker-native frame."""

    device_ns: int
    native: Any
    # Optional depth image for the depth port: (header fields, payload bytes).
    depth: Optional[tuple] = None
    # Receipt time on CLOCK_REALTIME; the runner stamps it when the source does not.
    host_realtime_ns: Optional[int] = None
    # A capture time already on CLOCK_REALTIME (ROS header stamps): sent as it is.
    capture_realtime_ns: Optional[int] = None


class Source:
    """A tracker. `read` returns the next frame, None when none came within `timeout_s`."""

    def open(self) -> None:  # pragma: no cover - interface
        pass

    def read(self, timeout_s: float) -> Optional[Frame]:  # pragma: no cover - interface
        raise NotImplementedError

    def close(self) -> None:  # pragma: no cover - interface
        pass


class Mapping:
    """Tracker-native frame -> bodies in one cellguard joint set (pure)."""

    joint_set = "k4abt_32"
    units = "m"
    frame_id = "camera"

    def bodies(self, native: Any) -> List[Body]:  # pragma: no cover - interface
        raise NotImplementedError


class RateLimitedLog:
    """At most one line a second per key, with the count of what it held back."""

    def __init__(self, now: Callable[[], float] = time.monotonic):
        self.now = now
        self.last = {}
        self.held = {}

    def warn(self, key: str, msg: str) -> None:
        t = self.now()
        if key in self.last and t - self.last[key] < 1.0:
            self.held[key] = self.held.get(key, 0) + 1
            return
        n = self.held.pop(key, 0)
        self.last[key] = t
        log.warning("%s%s", msg, f" ({n} more suppressed)" if n else "")


class StreamClient:
    """One connection to cellguard's skeleton (NDJSON) or depth (length-prefixed) port."""

    def __init__(
        self,
        addr: tuple,
        hello: bytes,
        connect_timeout_s: float = 1.0,
        backoff_min_s: float = 0.1,
        backoff_max_s: float = 2.0,
        now: Callable[[], float] = time.monotonic,
        name: str = "skeleton",
    ):
        self.addr = addr
        self.hello = hello
        self.connect_timeout_s = connect_timeout_s
        self.backoff_min_s = backoff_min_s
        self.backoff_max_s = backoff_max_s
        self.now = now
        self.name = name
        self.sock: Optional[socket.socket] = None
        self.backoff_s = backoff_min_s
        self.next_attempt = 0.0
        self.connects = 0
        self.dropped_while_down = 0

    @property
    def connected(self) -> bool:
        return self.sock is not None

    def ensure(self) -> bool:
        """Connects when due (backoff); True when connected."""
        if self.sock is not None:
            return True
        t = self.now()
        if t < self.next_attempt:
            return False
        try:
            s = socket.create_connection(self.addr, timeout=self.connect_timeout_s)
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            s.settimeout(self.connect_timeout_s)
            s.sendall(self.hello)
        except OSError as e:
            self.next_attempt = t + self.backoff_s
            log.warning(
                "%s: cannot reach cellguard at %s:%s (%s); retrying in %.1f s",
                self.name, self.addr[0], self.addr[1], e, self.backoff_s,
            )
            self.backoff_s = min(self.backoff_s * 2, self.backoff_max_s)
            return False
        self.sock = s
        self.connects += 1
        self.backoff_s = self.backoff_min_s
        log.info("%s: connected to cellguard at %s:%s", self.name, self.addr[0], self.addr[1])
        return True

    def send(self, data: bytes) -> bool:
        """Sends bytes now or drops them (never queued); False when not sent."""
        if not self.ensure():
            self.dropped_while_down += 1
            return False
        assert self.sock is not None
        try:
            if self._peer_closed():
                # cellguard closed (a restart): this frame would vanish into a dead socket,
                # since TCP accepts one write after the peer's FIN. Count it and reconnect.
                raise ConnectionResetError("cellguard closed the connection")
            self.sock.sendall(data)
            return True
        except OSError as e:
            log.warning("%s: connection to cellguard lost (%s); reconnecting", self.name, e)
            self.close()
            self.next_attempt = self.now() + self.backoff_s
            self.dropped_while_down += 1
            return False

    def _peer_closed(self) -> bool:
        """True when cellguard has closed its end: a non-blocking peek reads end-of-stream."""
        assert self.sock is not None
        # select first: a socket with a timeout would otherwise wait that long in recv.
        readable, _, _ = select.select([self.sock], [], [], 0)
        if not readable:
            return False
        try:
            return self.sock.recv(1, socket.MSG_PEEK | socket.MSG_DONTWAIT) == b""
        except (BlockingIOError, InterruptedError, TimeoutError):
            return False

    def close(self) -> None:
        if self.sock is not None:
            try:
                self.sock.close()
            except OSError:
                pass
            self.sock = None


def depth_hello(camera_id: str, token: Optional[str]) -> bytes:
    """The header-only hello a depth connection starts with (only needed with a token)."""
    if token is None:
        return b""
    head = {"v": 1, "type": "hello", "camera_id": camera_id, "token": token}
    return protocol.encode_depth_frame(head, b"")


@dataclass
class RunnerOptions:
    camera_id: str
    connect: tuple
    depth_connect: Optional[tuple] = None
    token: Optional[str] = None
    sender: str = "cellguard-bridges"
    heartbeat_s: float = 1.0
    stall_timeout_s: float = 0.5
    stall_exit_s: float = 30.0
    reopen_backoff_max_s: float = 5.0
    latency_ms: float = 0.0
    # Stop after this many frames (fixtures, tests); None runs until the source ends.
    max_frames: Optional[int] = None


class Runner:
    """Tracker -> mapping -> cellguard, with the failure behaviour in the module docs."""

    def __init__(
        self,
        opts: RunnerOptions,
        source: Source,
        mapping: Optional[Mapping],
        realtime_ns: Callable[[], int] = time.time_ns,
        monotonic: Callable[[], float] = time.monotonic,
    ):
        self.opts = opts
        self.source = source
        self.mapping = mapping
        self.realtime_ns = realtime_ns
        self.monotonic = monotonic
        self.clock = DeviceClock(latency_ns=int(opts.latency_ms * 1e6))
        # A depth-only sender (no mapping) has no skeleton connection at all: an empty
        # skeleton frame would claim "nobody there", which a depth camera cannot know.
        self.skeleton: Optional[StreamClient] = None
        if mapping is not None:
            hello = protocol.encode_line(
                protocol.hello(opts.camera_id, opts.sender, mapping.joint_set, opts.token)
            )
            self.skeleton = StreamClient(opts.connect, hello, now=monotonic)
        self.depth = (
            StreamClient(
                opts.depth_connect, depth_hello(opts.camera_id, opts.token), now=monotonic, name="depth"
            )
            if opts.depth_connect
            else None
        )
        self.seq = 0
        self.depth_seq = 0
        self.frames_sent = 0
        self.frames_dropped = 0
        self.heartbeats_sent = 0
        self.limited = RateLimitedLog(monotonic)
        self.stopped = False

    def _next_seq(self) -> int:
        self.seq += 1
        return self.seq

    def heartbeat(self) -> None:
        if self.skeleton is None:
            return
        line = protocol.encode_line(protocol.heartbeat(self.opts.camera_id, self._next_seq()))
        if self.skeleton.send(line):
            self.heartbeats_sent += 1

    def send_frame(self, frame: Frame) -> bool:
        """Maps and sends one frame; False (logged) when it was dropped."""
        if frame.capture_realtime_ns is not None:
            t_capture = frame.capture_realtime_ns
        else:
            host = frame.host_realtime_ns if frame.host_realtime_ns is not None else self.realtime_ns()
            t_capture = self.clock.observe(frame.device_ns, host)
        sent = False
        if self.mapping is not None and self.skeleton is not None:
            sent = self._send_skeleton(frame, t_capture)
        if self.depth is not None and frame.depth is not None:
            fields, payload = frame.depth
            self.depth_seq += 1
            try:
                header = protocol.depth_header(
                    self.opts.camera_id, self.depth_seq, t_capture, **fields
                )
                if self.depth.send(protocol.encode_depth_frame(header, payload)) and self.mapping is None:
                    sent = True
                    self.frames_sent += 1
            except ProtocolError as e:
                self.limited.warn("depth", f"depth frame dropped: {e}")
        return sent

    def _send_skeleton(self, frame: Frame, t_capture: int) -> bool:
        assert self.mapping is not None and self.skeleton is not None
        try:
            bodies = self.mapping.bodies(frame.native)
            msg = protocol.skeleton(
                self.opts.camera_id,
                self._next_seq(),
                t_capture,
                self.mapping.joint_set,
                bodies,
                units=self.mapping.units,
                frame_id=self.mapping.frame_id,
            )
            line = protocol.encode_line(msg)
        except ProtocolError as e:
            self.frames_dropped += 1
            self.limited.warn("protocol", f"frame dropped, not sent: {e}")
            return False
        sent = self.skeleton.send(line)
        if sent:
            self.frames_sent += 1
        return sent

    def run(self) -> int:
        """Runs until the source ends (returns 0), or stalls for good (returns 3)."""
        o = self.opts
        opened = False
        reopen_at = 0.0
        reopen_backoff = 0.2
        last_frame = self.monotonic()
        last_send = 0.0
        stalled_logged = False
        while not self.stopped:
            now = self.monotonic()
            if not opened:
                if now >= reopen_at:
                    try:
                        self.source.open()
                        opened = True
                        reopen_backoff = 0.2
                        last_frame = now
                        log.info("tracker opened")
                    except DeviceLost as e:
                        reopen_at = now + reopen_backoff
                        log.warning("cannot open the tracker (%s); retrying in %.1f s", e, reopen_backoff)
                        reopen_backoff = min(reopen_backoff * 2, o.reopen_backoff_max_s)
                if not opened:
                    if now - last_send >= o.heartbeat_s:
                        self.heartbeat()
                        last_send = now
                    if now - last_frame >= o.stall_exit_s:
                        log.error("no tracker for %.0f s; exiting so the service restarts", o.stall_exit_s)
                        return EXIT_STALLED
                    time.sleep(min(0.05, max(0.0, reopen_at - now)))
                    continue
            try:
                frame = self.source.read(o.stall_timeout_s)
            except DeviceLost as e:
                log.warning(
                    "tracker lost (%s): sending heartbeats only until it is back, "
                    "so cellguard sees this camera stale", e,
                )
                self.source.close()
                opened = False
                reopen_at = self.monotonic() + reopen_backoff
                continue
            except StopIteration:
                log.info("source ended after %d frames", self.frames_sent)
                return 0
            now = self.monotonic()
            if frame is None:
                if not stalled_logged:
                    log.warning(
                        "tracker stalled: no frame for %.0f ms; sending heartbeats only "
                        "(no invented frames), cellguard sees this camera stale",
                        (now - last_frame) * 1e3,
                    )
                    stalled_logged = True
                if now - last_send >= o.heartbeat_s:
                    self.heartbeat()
                    last_send = now
                if now - last_frame >= o.stall_exit_s:
                    log.error("tracker stalled for %.0f s; exiting so the service restarts", o.stall_exit_s)
                    return EXIT_STALLED
                continue
            if stalled_logged:
                log.info("tracker delivers frames again after %.1f s", now - last_frame)
                stalled_logged = False
            last_frame = now
            self.send_frame(frame)
            last_send = now
            if o.max_frames is not None and self.frames_sent >= o.max_frames:
                return 0
        return 0

    def close(self) -> None:
        if self.skeleton is not None:
            self.skeleton.close()
        if self.depth is not None:
            self.depth.close()
        self.source.close()
