"""Azure Kinect / Orbbec Femto body tracking (k4abt) -> `k4abt_32`.

Native frame (what the SDK glue extracts, and what fixtures hold):
`{"bodies": [{"id": 3, "joints": [[x_mm, y_mm, z_mm, confidence_level], ... 32]}]}` in the
depth camera's frame (x right, y down, z forward), k4abt_joint_id_t order.

Confidence: `min(level, 2) / 2`: NONE 0 -> 0.0 (out of range: the position is the tracker's
estimate, kept as a person part, inflated and ignored by the pose rule), LOW 1 -> 0.5
(occluded, predicted: still a person), MEDIUM 2 -> 1.0, HIGH 3 ("placeholder for future
SDK") -> 1.0, so no frame is refused as `bad_confidence`. A joint with a non-finite position
or a level the SDK does not define is sent as `null`, never guessed.

Clock: k4abt stamps each body frame with the device timestamp of its capture (microseconds
since the device started); `clock.DeviceClock` maps it onto CLOCK_REALTIME. The tracker's
processing delay (tens of ms on a GPU) is inside the measured offset; pass it as
`--latency-ms` (docs/cameras.md).

The SDK (`pykinect_azure`, or Orbbec's fork with the K4A wrapper) is imported only in `main`.
"""

from __future__ import annotations

import math
from typing import Any, List, Optional, Sequence

from . import cli
from .client import DeviceLost, Frame, Mapping, Source
from .fixture import camera_person, frames
from .protocol import Body

# k4abt_joint_id_t order (k4abttypes.h), the same names as cellguard's table.
K4ABT_JOINTS = [
    "pelvis", "spine_navel", "spine_chest", "neck", "clavicle_left", "shoulder_left",
    "elbow_left", "wrist_left", "hand_left", "handtip_left", "thumb_left", "clavicle_right",
    "shoulder_right", "elbow_right", "wrist_right", "hand_right", "handtip_right",
    "thumb_right", "hip_left", "knee_left", "ankle_left", "foot_left", "hip_right",
    "knee_right", "ankle_right", "foot_right", "head", "nose", "eye_left", "ear_left",
    "eye_right", "ear_right",
]


def confidence(level: Any) -> Optional[float]:
    """k4abt confidence level -> cellguard confidence, None for a level the SDK never sends."""
    if isinstance(level, bool) or not isinstance(level, int) or level < 0:
        return None
    return min(level, 2) / 2.0


class K4abtMapping(Mapping):
    joint_set = "k4abt_32"
    units = "mm"
    frame_id = "camera"

    def bodies(self, native: Any) -> List[Body]:
        out = []
        for b in native.get("bodies", []):
            joints = b["joints"]
            if len(joints) != 32:
                # Older 26-joint SDKs: refuse rather than misplace joints.
                from .protocol import ProtocolError

                raise ProtocolError(f"k4abt body with {len(joints)} joints, the SDK 1.x has 32")
            mapped: List[Optional[Sequence[float]]] = []
            for x, y, z, level in joints:
                conf = confidence(level)
                if conf is None or not all(math.isfinite(v) for v in (x, y, z)):
                    mapped.append(None)
                else:
                    mapped.append([x, y, z, conf])
            out.append(Body(id=int(b["id"]), joints=mapped))
        return out


def fixture_rows(rate_hz: float = 30.0) -> List[dict]:
    """The synthetic person as k4abt would report it (mm, MEDIUM; the left hand LOW)."""
    rows = []
    for t in frames(rate_hz):
        p = camera_person(t)
        joints = []
        for name in K4ABT_JOINTS:
            x, y, z = p[name]
            level = 1 if name in ("hand_left", "handtip_left", "thumb_left") else 2
            joints.append([x * 1000.0, y * 1000.0, z * 1000.0, level])
        rows.append({"device_ns": 1_000_000_000 + int(t * 1e9), "native": {"bodies": [{"id": 1, "joints": joints}]}})
    return rows


class K4abtSource(Source):  # pragma: no cover - needs the device and the SDK
    """pykinect_azure glue: device + body tracker, one body frame per read."""

    def __init__(self, depth: bool):
        self.want_depth = depth
        self.device = None
        self.tracker = None

    def open(self) -> None:
        try:
            import pykinect_azure as pykinect
        except ImportError as e:
            raise SystemExit(f"pykinect_azure is not installed ({e}); pip install 'cellguard-bridges[k4abt]'")
        self.pk = pykinect
        try:
            pykinect.initialize_libraries(track_body=True)
            cfg = pykinect.default_configuration
            cfg.color_resolution = pykinect.K4A_COLOR_RESOLUTION_OFF
            cfg.depth_mode = pykinect.K4A_DEPTH_MODE_NFOV_UNBINNED
            self.device = pykinect.start_device(config=cfg)
            self.tracker = pykinect.start_body_tracker()
            calib = self.device.get_calibration(cfg.depth_mode, cfg.color_resolution)
            p = calib.depth_params
            self.intrinsics = {"fx": p.fx, "fy": p.fy, "cx": p.cx, "cy": p.cy}
        except Exception as e:  # the SDK raises bare Exceptions
            raise DeviceLost(f"k4a open failed: {e}")

    def read(self, timeout_s: float) -> Optional[Frame]:
        from pykinect_azure.k4abt import _k4abt

        try:
            capture = self.device.update()
            frame = self.tracker.update()
        except Exception as e:
            raise DeviceLost(f"k4a read failed: {e}")
        if not frame.is_valid():
            return None
        bodies = []
        for i in range(frame.get_num_bodies()):
            sk = frame.get_body_skeleton(i)
            joints = [
                [j.position.xyz.x, j.position.xyz.y, j.position.xyz.z, int(j.confidence_level)]
                for j in sk.joints
            ]
            bodies.append({"id": int(frame.get_body_id(i)), "joints": joints})
        dev_ns = int(_k4abt.k4abt_frame_get_device_timestamp_usec(frame.handle())) * 1000
        depth = None
        if self.want_depth:
            # The raw DEPTH16 image is not undistorted, and cellguard's depth path wants
            # undistorted images; the SDK's own point cloud applies the lens model, so send
            # that (xyz_f32le_m, metres, camera frame) instead. 0 = no measurement.
            ok, pts = capture.get_pointcloud()
            if ok:
                import numpy as np

                pts = pts[np.any(pts != 0, axis=1)].astype("<f4") / np.float32(1000.0)
                depth = ({"width": int(pts.shape[0]), "height": 1, "intrinsics": self.intrinsics,
                          "encoding": "xyz_f32le_m"}, pts.astype("<f4").tobytes())
        return Frame(device_ns=dev_ns, native={"bodies": bodies}, depth=depth)

    def close(self) -> None:
        for o in (self.tracker, self.device):
            try:
                if o is not None:
                    o.close()
            except Exception:
                pass
        self.tracker = self.device = None


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = cli.parser("cellguard-k4abt", "Azure Kinect / Orbbec Femto body tracking to cellguard (k4abt_32)")
    args = ap.parse_args(argv)
    cli.setup_logging(args.log_level)
    source = cli.fixture_or(args, None if args.fixture else K4abtSource(depth=args.depth is not None))
    return cli.run(args, "cellguard-k4abt 0.1", source, K4abtMapping())


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
