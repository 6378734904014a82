"""Capture times: a device's own clock mapped onto CLOCK_REALTIME, pure (times are arguments).

cellguard wants `t_capture_ns` in CLOCK_REALTIME (the host runs chrony or PTP), and measures
each frame's age against it. Trackers stamp frames with their own clock: the Azure Kinect's
device microseconds, the Kinect v2 SDK's relative 100 ns ticks, the RealSense's
milliseconds. A frame reaches the host some time after capture, never before it, so

    offset = min over recent frames of (host_realtime_at_receipt - device_time)

is the device-to-realtime offset plus the *smallest* transport delay seen. Using the minimum
(not the mean) keeps one late frame from shifting every other frame's time; a sliding window
lets the estimate follow the two clocks' drift. What the minimum still contains (the smallest
transport delay, and the tracker's processing time when the device stamps the exposure but the
bridge only sees the tracker's output) makes frames look younger than they are, so a bridge
subtracts a configured `latency_ms` (measured once, docs/cameras.md) on top.
"""

from __future__ import annotations

from collections import deque
from typing import Callable, Deque, Optional, Tuple


class DeviceClock:
    """Maps a device timestamp (ns, any epoch) to CLOCK_REALTIME ns."""

    def __init__(self, window: int = 300, latency_ns: int = 0):
        if window < 1:
            raise ValueError("window must be at least 1")
        self.window = window
        self.latency_ns = int(latency_ns)
        self._offsets: Deque[int] = deque()
        self._last_device: Optional[int] = None
        self.resets = 0

    def observe(self, device_ns: int, host_realtime_ns: int) -> int:
        """Records one frame's device time and receipt time, returns its capture time."""
        if self._last_device is not None and device_ns <= self._last_device:
            # The device clock went backwards or stood still: the device restarted (or a
            # recording looped). Old offsets describe another epoch; start again.
            self._offsets.clear()
            self.resets += 1
        self._last_device = device_ns
        self._offsets.append(host_realtime_ns - device_ns)
        while len(self._offsets) > self.window:
            self._offsets.popleft()
        return device_ns + min(self._offsets) - self.latency_ns

    @property
    def offset_ns(self) -> Optional[int]:
        """The current offset estimate (device + offset = realtime), None before any frame."""
        return min(self._offsets) if self._offsets else None


def monotonic_to_realtime_offset(
    realtime_ns: Callable[[], int], monotonic_ns: Callable[[], int], samples: int = 7
) -> Tuple[int, int]:
    """Offset CLOCK_REALTIME - CLOCK_MONOTONIC, from the tightest of a few bracketed reads.

    For SDKs that stamp frames with the host's monotonic clock (k4a's system timestamp,
    librealsense's `time_of_arrival`). Returns (offset_ns, uncertainty_ns)."""
    best = None
    for _ in range(max(1, samples)):
        a = realtime_ns()
        m = monotonic_ns()
        b = realtime_ns()
        width = b - a
        if best is None or width < best[1]:
            best = ((a + b) // 2 - m, width)
    assert best is not None
    return best
