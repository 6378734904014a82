"""Depth-only senders (cellguard's depth port, `u16le_mm`) for cameras without a skeleton
tracker: Intel RealSense (`pyrealsense2`), Orbbec (`pyorbbecsdk`), Kinect v2 through
libfreenect2 (`pylibfreenect2`, Linux, where installed).

The depth path gives cellguard point clouds (`[sensors.pointcloud]`): separation, but **no
pose stop and no body ids**. No skeleton connection is opened at all: an empty skeleton
frame would claim "nobody there", which a depth camera cannot know.

Every source delivers undistorted depth in millimetres (0 = no measurement; NaN and
negative values become 0) with its intrinsics, and the device timestamp for
`clock.DeviceClock`. The SDKs are imported in `open`, only when used.
"""

from __future__ import annotations

import time
from typing import Any, Optional, Sequence

import numpy as np

from . import cli
from .client import DeviceLost, Frame, Source


def depth_frame(depth_mm: np.ndarray, intrinsics: dict) -> tuple:
    """(header fields, payload) of one `u16le_mm` frame; invalid pixels become 0."""
    d = np.asarray(depth_mm, dtype=np.float64)
    d = np.where(np.isfinite(d) & (d > 0), d, 0.0).clip(0, 65535).round().astype("<u2")
    h, w = d.shape
    fields = {"width": w, "height": h, "encoding": "u16le_mm",
              "intrinsics": {k: float(intrinsics[k]) for k in ("fx", "fy", "cx", "cy")}}
    return fields, d.tobytes()


class RealSenseDepth(Source):  # pragma: no cover - hardware
    def __init__(self, width: int, height: int, fps: int):
        self.size = (width, height, fps)

    def open(self) -> None:
        import pyrealsense2 as rs

        try:
            self.pipe = rs.pipeline()
            cfg = rs.config()
            w, h, fps = self.size
            cfg.enable_stream(rs.stream.depth, w, h, rs.format.z16, fps)
            prof = self.pipe.start(cfg)
        except RuntimeError as e:
            raise DeviceLost(f"RealSense: {e}")
        self.scale_mm = prof.get_device().first_depth_sensor().get_depth_scale() * 1000.0
        i = prof.get_stream(rs.stream.depth).as_video_stream_profile().get_intrinsics()
        self.intr = {"fx": i.fx, "fy": i.fy, "cx": i.ppx, "cy": i.ppy}

    def read(self, timeout_s: float) -> Optional[Frame]:
        try:
            ok, frames = self.pipe.try_wait_for_frames(int(timeout_s * 1000))
        except RuntimeError as e:
            raise DeviceLost(f"RealSense: {e}")
        if not ok:
            return None
        d = frames.get_depth_frame()
        if not d:
            return None
        mm = np.asanyarray(d.get_data()).astype(np.float64) * self.scale_mm
        return Frame(device_ns=int(d.get_timestamp() * 1e6), native=None, depth=depth_frame(mm, self.intr))

    def close(self) -> None:
        try:
            self.pipe.stop()
        except Exception:
            pass


class OrbbecDepth(Source):  # pragma: no cover - hardware
    def open(self) -> None:
        try:
            from pyorbbecsdk import Config, OBSensorType, Pipeline
        except ImportError as e:
            raise SystemExit(f"pyorbbecsdk not installed ({e})")
        try:
            self.pipe = Pipeline()
            cfg = Config()
            prof = self.pipe.get_stream_profile_list(OBSensorType.DEPTH_SENSOR).get_default_video_stream_profile()
            cfg.enable_stream(prof)
            self.pipe.start(cfg)
            i = self.pipe.get_camera_param().depth_intrinsic
            self.intr = {"fx": i.fx, "fy": i.fy, "cx": i.cx, "cy": i.cy}
        except Exception as e:
            raise DeviceLost(f"Orbbec: {e}")

    def read(self, timeout_s: float) -> Optional[Frame]:
        try:
            frames = self.pipe.wait_for_frames(int(timeout_s * 1000))
        except Exception as e:
            raise DeviceLost(f"Orbbec: {e}")
        if frames is None or frames.get_depth_frame() is None:
            return None
        d = frames.get_depth_frame()
        raw = np.frombuffer(d.get_data(), dtype="<u2").reshape(d.get_height(), d.get_width())
        mm = raw.astype(np.float64) * d.get_depth_scale()
        return Frame(device_ns=int(d.get_timestamp_us()) * 1000, native=None, depth=depth_frame(mm, self.intr))

    def close(self) -> None:
        try:
            self.pipe.stop()
        except Exception:
            pass


class Freenect2Depth(Source):  # pragma: no cover - hardware
    """Kinect v2 through libfreenect2: depth only (libfreenect2 has no skeleton)."""

    def open(self) -> None:
        try:
            from pylibfreenect2 import Freenect2, FrameType, Registration, SyncMultiFrameListener
        except ImportError as e:
            raise SystemExit(f"pylibfreenect2 not installed ({e})")
        self.FrameType = FrameType
        fn = Freenect2()
        if fn.enumerateDevices() == 0:
            raise DeviceLost("no Kinect v2 found")
        self.dev = fn.openDevice(fn.getDeviceSerialNumber(0))
        self.listener = SyncMultiFrameListener(FrameType.Depth)
        self.dev.setIrAndDepthFrameListener(self.listener)
        self.dev.startStreams(rgb=False, depth=True)
        p = self.dev.getIrCameraParams()
        self.intr = {"fx": p.fx, "fy": p.fy, "cx": p.cx, "cy": p.cy}

    def read(self, timeout_s: float) -> Optional[Frame]:
        frames = self.listener.waitForNewFrame(int(timeout_s * 1000)) if hasattr(self.listener, "hasNewFrame") else self.listener.waitForNewFrame()
        if frames is None:
            return None
        d = frames["depth"]
        mm = d.asarray(np.float32).copy()  # libfreenect2 depth is float mm, 0 = none
        ts = int(d.timestamp) * 125_000  # 0.125 ms ticks
        self.listener.release(frames)
        return Frame(device_ns=ts, native=None, depth=depth_frame(mm, self.intr))

    def close(self) -> None:
        try:
            self.dev.stop()
            self.dev.close()
        except Exception:
            pass


class FixtureDepth(Source):
    """A synthetic depth scene for tests: a floor-like gradient and a box that comes closer,
    with a band of NaN pixels (a camera's invalid region)."""

    def __init__(self, width: int = 64, height: int = 48, frames: int = 30, rate_hz: float = 30.0):
        self.w, self.h, self.n, self.rate = width, height, frames, rate_hz
        self.intr = {"fx": 50.0, "fy": 50.0, "cx": width / 2, "cy": height / 2}

    def open(self) -> None:
        self.i = 0
        self.t0 = time.monotonic()

    def read(self, timeout_s: float) -> Optional[Frame]:
        if self.i >= self.n:
            raise StopIteration
        due = self.t0 + self.i / self.rate
        if due > time.monotonic():
            time.sleep(due - time.monotonic())
        img = np.full((self.h, self.w), 3000.0)
        z = 2500.0 - 40.0 * self.i
        img[10:30, 20:40] = z
        img[0:2, :] = np.nan
        ts = 1_000_000_000 + int(self.i / self.rate * 1e9)
        self.i += 1
        return Frame(device_ns=ts, native=None, depth=depth_frame(img, self.intr))


def main(argv: Optional[Sequence[str]] = None) -> int:  # pragma: no cover - hardware
    ap = cli.parser("cellguard-depth", "Depth-only sender to cellguard's depth port")
    ap.add_argument("--device", choices=["realsense", "orbbec", "freenect2", "fixture"], required=True)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--fps", type=int, default=30)
    args = ap.parse_args(argv)
    if args.depth is None:
        args.depth = ("127.0.0.1", 7701)
    cli.setup_logging(args.log_level)
    source: Any = {
        "realsense": lambda: RealSenseDepth(args.width, args.height, args.fps),
        "orbbec": OrbbecDepth,
        "freenect2": Freenect2Depth,
        "fixture": FixtureDepth,
    }[args.device]()
    return cli.run(args, "cellguard-depth 0.1", source, None)


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
