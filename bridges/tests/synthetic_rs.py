"""A RealSense without hardware: pyrealsense2's software device fed synthetic frames, and the
synthetic person drawn into its depth image (the stand-in for a camera looking at a person)."""

import time

import numpy as np

from cellguard_bridges import fixture
from cellguard_bridges.realsense import MEDIAPIPE_33, Estimator

rs = __import__("pytest").importorskip("pyrealsense2")

# Synthetic landmark for each MediaPipe landmark.
FROM_PERSON = {
    "nose": "nose", "left_eye_inner": "eye_left", "left_eye": "eye_left", "left_eye_outer": "eye_left",
    "right_eye_inner": "eye_right", "right_eye": "eye_right", "right_eye_outer": "eye_right",
    "left_ear": "ear_left", "right_ear": "ear_right", "mouth_left": "mouth_left", "mouth_right": "mouth_right",
}
for side in ("left", "right"):
    for a, b in (("shoulder", "shoulder"), ("elbow", "elbow"), ("wrist", "wrist"), ("pinky", "hand"),
                 ("index", "handtip"), ("thumb", "thumb"), ("hip", "hip"), ("knee", "knee"), ("ankle", "ankle"),
                 ("heel", "heel"), ("foot_index", "foot")):
        FROM_PERSON[f"{side}_{a}"] = f"{b}_{side}"
assert set(FROM_PERSON) == set(MEDIAPIPE_33)


class SoftwareCamera:
    """Depth (z16, 1 mm units) and colour (rgb8) streams with identical intrinsics and identity
    extrinsics, synchronised by an rs.syncer that the bridge reads like a pipeline."""

    def __init__(self, width=320, height=240, fx=190.0):
        self.w, self.h = width, height
        self.intr = {"fx": fx, "fy": fx, "cx": width / 2, "cy": height / 2}
        self.dev = rs.software_device()
        self.ds = self.dev.add_sensor("Depth")
        self.cs = self.dev.add_sensor("Color")
        self.dp = self.ds.add_video_stream(self._stream(rs.stream.depth, rs.format.z16, 2, 1))
        self.cp = self.cs.add_video_stream(self._stream(rs.stream.color, rs.format.rgb8, 3, 2))
        self.ds.add_read_only_option(rs.option.depth_units, 0.001)
        ext = rs.extrinsics()
        ext.rotation = [1, 0, 0, 0, 1, 0, 0, 0, 1]
        ext.translation = [0, 0, 0]
        self.dp.register_extrinsics_to(self.cp, ext)
        self.dev.create_matcher(rs.matchers.default)
        self.sync = rs.syncer(16)
        self.ds.open(self.dp)
        self.cs.open(self.cp)
        self.ds.start(self.sync)
        self.cs.start(self.sync)
        self.n = 0

    def _stream(self, kind, fmt, bpp, uid):
        i = rs.intrinsics()
        i.width, i.height = self.w, self.h
        i.ppx, i.ppy, i.fx, i.fy = self.intr["cx"], self.intr["cy"], self.intr["fx"], self.intr["fy"]
        i.model = rs.distortion.none
        i.coeffs = [0.0] * 5
        s = rs.video_stream()
        s.type, s.width, s.height, s.fps, s.bpp, s.fmt, s.intrinsics, s.index, s.uid = kind, self.w, self.h, 30, bpp, fmt, i, 0, uid
        return s

    def push(self, depth_mm_u16, color, ts_ms=None):
        ts_ms = time.time() * 1000.0 if ts_ms is None else ts_ms
        for sensor, prof, pix, bpp in ((self.ds, self.dp, depth_mm_u16, 2), (self.cs, self.cp, color, 3)):
            f = rs.software_video_frame()
            f.pixels = np.ascontiguousarray(pix)
            f.bpp = bpp
            f.stride = self.w * bpp
            f.timestamp = ts_ms
            # librealsense's syncer pairs software frames reliably only with system-time
            # stamps near the host's clock (found by trying; hardware-clock stamps from 0 pair
            # once and then never), so the tests stamp frames with the wall clock.
            f.domain = rs.timestamp_domain.system_time
            f.frame_number = self.n
            f.profile = prof.as_video_stream_profile()
            sensor.on_video_frame(f)
        self.n += 1

    def pipeline(self):
        """What RealSenseSource's factory returns: (something with try_wait_for_frames, scale)."""
        return _Pipe(self.sync), 0.001

    def project(self, p):
        x, y, z = p
        return (self.intr["fx"] * x / z + self.intr["cx"], self.intr["fy"] * y / z + self.intr["cy"])

    def render(self, landmarks_cam, surface_m=0.05, radius_px=4):
        """Depth image of the person: a small disc at each landmark, `surface_m` in front of it
        (the body surface the camera sees); everything else is background at 6 m, except a
        band of invalid pixels (0) along the top."""
        depth = np.full((self.h, self.w), 6000, dtype=np.uint16)
        depth[:3, :] = 0
        yy, xx = np.mgrid[0 : self.h, 0 : self.w]
        for p in sorted(landmarks_cam.values(), key=lambda q: -q[2]):  # far first, near on top
            u, v = self.project(p)
            r = np.sqrt(((p[0]) ** 2) + p[1] ** 2 + p[2] ** 2)
            z_surface = p[2] * (r - surface_m) / r
            mask = (xx - u) ** 2 + (yy - v) ** 2 <= radius_px**2
            depth[mask] = int(round(z_surface * 1000))
        return depth


class _Pipe:
    def __init__(self, sync):
        self.sync = sync

    def try_wait_for_frames(self, ms):
        return self.sync.try_wait_for_frames(ms)

    def stop(self):
        pass


class ProjectedEstimator(Estimator):
    """The 2D stage of a pose estimator, from ground truth: the synthetic person's landmarks
    projected into the image (what a perfect MediaPipe would return), visibility 0.9."""

    def __init__(self, camera, landmarks_at):
        self.camera = camera
        self.landmarks_at = landmarks_at  # timestamp_ms -> {synthetic name: camera xyz} or None

    def estimate(self, rgb, timestamp_ms):
        lm = self.landmarks_at(timestamp_ms)
        if lm is None:
            return []
        out = []
        for name in MEDIAPIPE_33:
            u, v = self.camera.project(lm[FROM_PERSON[name]])
            out.append((u, v, 0.9))
        return [out]


def person_landmarks(t):
    return fixture.camera_person(t)
