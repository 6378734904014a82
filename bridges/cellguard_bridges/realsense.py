"""Intel RealSense + a 2D pose estimator (MediaPipe Pose Landmarker) -> `mediapipe_33`.

Each colour frame goes through the estimator (33 landmarks in pixels, with a visibility);
each landmark is lifted to 3D with the depth image aligned to the colour stream
(`rs.align`): the **median** of the valid depths in a small window around the pixel (one
depth pixel is noisy, and a landmark on an edge may fall on the background), deprojected
through the colour intrinsics (`rs2_deproject_pixel_to_point`).

What the lift cannot know, and how it is handled:
- no valid depth in the window (too close, too far, IR shadow, NaN): the joint is `null`,
  never a guessed depth;
- the depth lands on the body's **surface** facing the camera, not the joint centre: a
  per-joint depth offset (`--depth-offset-m`, default 0.05 m; `--joint-offset NAME=M`)
  moves the point away from the camera along its viewing ray;
- a landmark outside the image, or with visibility below `--min-visibility`, is `null`;
  otherwise the visibility is the confidence (MediaPipe's occlusion estimate: a low value is
  still a person, cellguard inflates it);
- MediaPipe has no body ids: a person is identified by its index in the result, stable only
  with `--num-poses 1` (the default).

The estimator's model: the `mediapipe` wheel on PyPI (1.2.x) ships the runtime but **no pose
model** (no `.task`/`.tflite` inside the package), and the bridge never downloads one at run
time, so `--model` is required: the `pose_landmarker_{lite,full,heavy}.task` file, copied
onto the machine with the bridge.

Clock: librealsense stamps frames in milliseconds (`get_timestamp`); `clock.DeviceClock`
maps them onto CLOCK_REALTIME whatever the timestamp domain.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Dict, List, Optional, Sequence

import numpy as np

from . import cli
from .client import DeviceLost, Frame, Mapping, Source
from .protocol import Body

# MediaPipe Pose landmark order (PoseLandmark enum).
MEDIAPIPE_33 = [
    "nose", "left_eye_inner", "left_eye", "left_eye_outer", "right_eye_inner", "right_eye",
    "right_eye_outer", "left_ear", "right_ear", "mouth_left", "mouth_right", "left_shoulder",
    "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_pinky",
    "right_pinky", "left_index", "right_index", "left_thumb", "right_thumb", "left_hip",
    "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle", "left_heel",
    "right_heel", "left_foot_index", "right_foot_index",
]


def intrinsics_dict(intr: Any) -> dict:
    """pyrealsense2 intrinsics -> the plain dict the lift and the depth header use."""
    return {
        "width": intr.width, "height": intr.height, "fx": intr.fx, "fy": intr.fy,
        "cx": intr.ppx, "cy": intr.ppy, "model": str(intr.model), "coeffs": list(intr.coeffs),
    }


def window_median(depth_m: np.ndarray, u: float, v: float, half: int, min_valid: float) -> Optional[float]:
    """Median of the valid (finite, > 0) depths in the (2 half + 1)² window at pixel (u, v);
    None when fewer than `min_valid` of the window's pixels are valid."""
    h, w = depth_m.shape
    ui, vi = int(round(u)), int(round(v))
    if not (0 <= ui < w and 0 <= vi < h):
        return None
    win = depth_m[max(0, vi - half) : vi + half + 1, max(0, ui - half) : ui + half + 1]
    valid = win[np.isfinite(win) & (win > 0)]
    if valid.size == 0 or valid.size < min_valid * win.size:
        return None
    return float(np.median(valid))


def deproject(intr: dict, u: float, v: float, z: float) -> List[float]:
    """Pixel + depth -> camera point (x right, y down, z forward), RealSense convention
    (pixel (0, 0)'s centre at (0, 0)); lens distortion is not applied (D4xx colour streams
    report zero coefficients; the live source uses librealsense's own deprojection)."""
    return [(u - intr["cx"]) / intr["fx"] * z, (v - intr["cy"]) / intr["fy"] * z, z]


def lift(
    landmarks: Sequence[Optional[Sequence[float]]],
    depth_m: np.ndarray,
    intr: dict,
    offsets_m: Sequence[float],
    half_window: int = 2,
    min_valid: float = 0.3,
    min_visibility: float = 0.0,
    deproject_fn: Callable[[dict, float, float, float], Sequence[float]] = deproject,
) -> List[Optional[List[float]]]:
    """2D landmarks `(u_px, v_px, visibility)` -> `[x, y, z, conf]` in metres, or None."""
    out: List[Optional[List[float]]] = []
    for i, lm in enumerate(landmarks):
        if lm is None:
            out.append(None)
            continue
        u, v, vis = float(lm[0]), float(lm[1]), float(lm[2])
        if not (math.isfinite(u) and math.isfinite(v) and math.isfinite(vis)) or vis < min_visibility:
            out.append(None)
            continue
        z = window_median(depth_m, u, v, half_window, min_valid)
        if z is None:
            out.append(None)
            continue
        p = list(deproject_fn(intr, u, v, z))
        r = math.sqrt(sum(c * c for c in p))
        if not math.isfinite(r) or r <= 0:
            out.append(None)
            continue
        s = (r + offsets_m[i]) / r  # from the surface to the joint centre, along the ray
        out.append([p[0] * s, p[1] * s, p[2] * s, max(0.0, min(1.0, vis))])
    return out


class Estimator:
    """2D pose estimator: RGB image -> people, each 33 `(u_px, v_px, visibility)` or None."""

    def estimate(self, rgb: np.ndarray, timestamp_ms: int) -> List[List[Optional[Sequence[float]]]]:  # pragma: no cover
        raise NotImplementedError


class MediaPipeEstimator(Estimator):
    """MediaPipe Tasks Pose Landmarker in VIDEO mode, model from a local `.task` file."""

    def __init__(self, model_path: str, num_poses: int = 1):
        import mediapipe as mp
        from mediapipe.tasks.python import BaseOptions
        from mediapipe.tasks.python import vision

        self.mp = mp
        opts = vision.PoseLandmarkerOptions(
            base_options=BaseOptions(model_asset_path=model_path),
            running_mode=vision.RunningMode.VIDEO,
            num_poses=num_poses,
        )
        self.landmarker = vision.PoseLandmarker.create_from_options(opts)
        self.last_ts = -1

    def estimate(self, rgb: np.ndarray, timestamp_ms: int) -> List[List[Optional[Sequence[float]]]]:
        # VIDEO mode needs strictly increasing timestamps.
        ts = max(int(timestamp_ms), self.last_ts + 1)
        self.last_ts = ts
        image = self.mp.Image(image_format=self.mp.ImageFormat.SRGB, data=np.ascontiguousarray(rgb))
        result = self.landmarker.detect_for_video(image, ts)
        h, w = rgb.shape[:2]
        people = []
        for pose in result.pose_landmarks:
            people.append([(lm.x * w, lm.y * h, lm.visibility if lm.visibility is not None else 1.0) for lm in pose])
        return people


class RealSenseMapping(Mapping):
    joint_set = "mediapipe_33"
    units = "m"
    frame_id = "camera"

    def __init__(self, estimator: Estimator, offsets_m: Sequence[float], half_window: int = 2,
                 min_visibility: float = 0.3, deproject_fn=None):
        if len(offsets_m) != 33:
            raise ValueError("33 depth offsets")
        self.estimator = estimator
        self.offsets_m = list(offsets_m)
        self.half_window = half_window
        self.min_visibility = min_visibility
        self.deproject_fn = deproject_fn

    def bodies(self, native: Any) -> List[Body]:
        people = self.estimator.estimate(native["color"], int(native["timestamp_ms"]))
        fn = self.deproject_fn
        if fn is None:
            # A live frame carries librealsense's intrinsics: use its deprojection (with the
            # stream's distortion model); plain dicts (tests) use the pinhole formula.
            fn = rs_deproject(native["intrinsics_obj"]) if "intrinsics_obj" in native else deproject
        out = []
        for i, lms in enumerate(people):
            joints = lift(lms, native["depth_m"], native["intrinsics"], self.offsets_m,
                          self.half_window, min_visibility=self.min_visibility, deproject_fn=fn)
            if any(j is not None for j in joints):
                out.append(Body(id=i, joints=joints))
        return out


def rs_deproject(intr_obj: Any) -> Callable[[dict, float, float, float], Sequence[float]]:
    """librealsense's own deprojection (applies the stream's distortion model)."""
    import pyrealsense2 as rs

    return lambda _intr, u, v, z: rs.rs2_deproject_pixel_to_point(intr_obj, [u, v], z)


def frameset_to_native(frames: Any, align: Any, depth_scale: float) -> Optional[dict]:
    """An rs frameset -> `{color, depth_m, intrinsics, timestamp_ms, depth_raw}` with the
    depth aligned to colour; None when either stream is missing from the set."""
    aligned = align.process(frames)
    color = aligned.get_color_frame()
    depth = aligned.get_depth_frame()
    if not color or not depth:
        return None
    raw = np.asanyarray(depth.get_data()).copy()
    depth_m = raw.astype(np.float32) * depth_scale
    depth_m[raw == 0] = np.nan  # 0 = no measurement
    intr = color.profile.as_video_stream_profile().get_intrinsics()
    return {
        "color": np.asanyarray(color.get_data()).copy(),
        "depth_m": depth_m,
        "depth_raw": raw,
        "intrinsics": intrinsics_dict(intr),
        "intrinsics_obj": intr,
        "timestamp_ms": float(color.get_timestamp()),
    }


class RealSenseSource(Source):
    """Frames from a pipeline (a camera) or anything with `wait_for_frames`/`try_wait_for_frames`
    (the tests feed a software device through a syncer)."""

    def __init__(self, make_pipeline: Callable[[], Any], depth_scale: Optional[float] = None, send_depth: bool = False):
        self.make_pipeline = make_pipeline
        self.depth_scale = depth_scale
        self.send_depth = send_depth
        self.pipe = None

    def open(self) -> None:
        import pyrealsense2 as rs

        try:
            self.pipe, scale = self.make_pipeline()
        except RuntimeError as e:
            raise DeviceLost(f"RealSense: {e}")
        self.depth_scale = self.depth_scale or scale
        self.align = rs.align(rs.stream.color)

    def read(self, timeout_s: float) -> Optional[Frame]:
        import time as _t

        end = _t.monotonic() + timeout_s
        native = None
        while native is None:
            left_ms = int((end - _t.monotonic()) * 1000)
            if left_ms <= 0:
                return None
            try:
                ok, frames = self.pipe.try_wait_for_frames(left_ms)
            except RuntimeError as e:
                raise DeviceLost(f"RealSense: {e}")
            if not ok:
                return None
            # A set without both streams (the syncer found no partner yet): wait for the next.
            native = frameset_to_native(frames, self.align, self.depth_scale)
        depth = None
        if self.send_depth:
            i = native["intrinsics"]
            h, w = native["depth_raw"].shape
            mm = np.nan_to_num(native["depth_m"] * 1000.0, nan=0.0).clip(0, 65535).astype("<u2")
            depth = ({"width": w, "height": h, "intrinsics": i, "encoding": "u16le_mm"}, mm.tobytes())
        return Frame(device_ns=int(native["timestamp_ms"] * 1e6), native=native, depth=depth)

    def close(self) -> None:
        if self.pipe is not None:
            try:
                self.pipe.stop()
            except Exception:
                pass
            self.pipe = None


def camera_pipeline(width: int = 640, height: int = 480, fps: int = 30):  # pragma: no cover - hardware
    import pyrealsense2 as rs

    pipe = rs.pipeline()
    cfg = rs.config()
    cfg.enable_stream(rs.stream.depth, width, height, rs.format.z16, fps)
    cfg.enable_stream(rs.stream.color, width, height, rs.format.rgb8, fps)
    profile = pipe.start(cfg)
    scale = profile.get_device().first_depth_sensor().get_depth_scale()
    return pipe, scale


def parse_offsets(default_m: float, overrides: Sequence[str]) -> List[float]:
    offsets = [default_m] * 33
    for o in overrides:
        name, _, val = o.partition("=")
        if name not in MEDIAPIPE_33:
            raise SystemExit(f"--joint-offset {o}: unknown landmark {name!r}")
        offsets[MEDIAPIPE_33.index(name)] = float(val)
    return offsets


def main(argv: Optional[Sequence[str]] = None) -> int:  # pragma: no cover - hardware
    ap = cli.parser("cellguard-realsense", "RealSense + MediaPipe pose to cellguard (mediapipe_33)")
    ap.add_argument("--model", required=True, help="pose_landmarker_*.task (not shipped by mediapipe; no download)")
    ap.add_argument("--num-poses", type=int, default=1)
    ap.add_argument("--depth-offset-m", type=float, default=0.05, help="surface-to-joint-centre offset, every joint")
    ap.add_argument("--joint-offset", action="append", default=[], metavar="NAME=M", help="per-landmark offset")
    ap.add_argument("--window", type=int, default=5, help="depth median window, pixels (odd)")
    ap.add_argument("--min-visibility", type=float, default=0.3)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--fps", type=int, default=30)
    args = ap.parse_args(argv)
    cli.setup_logging(args.log_level)
    estimator = MediaPipeEstimator(args.model, args.num_poses)
    mapping = RealSenseMapping(estimator, parse_offsets(args.depth_offset_m, args.joint_offset),
                               half_window=args.window // 2, min_visibility=args.min_visibility)
    source = RealSenseSource(lambda: camera_pipeline(args.width, args.height, args.fps), send_depth=args.depth is not None)
    return cli.run(args, "cellguard-realsense 0.1", source, mapping)


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
