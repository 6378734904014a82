"""Kinect v2 on Windows (Kinect for Windows SDK 2.0 through `pykinect2`) -> `kinect_v2_25`.

The Kinect v2 skeleton exists only in the Windows SDK (libfreenect2 has depth, no skeleton),
so this bridge runs on the Windows PC the camera is plugged into and sends over the cell
network to cellguard's port 7700 (add the PC to the camera's `allowed_sources`).

Native frame (what the SDK glue extracts, and what fixtures hold):
`{"bodies": [{"id": tracking_id, "joints": [[x, y, z, tracking_state], ... 25]}]}`, metres,
the SDK's camera space, `JointType` order (the thesis's §2.6 order, SpineBase = 0 ...
ThumbRight = 24). Tracking state: `Tracked` (2) -> 1.0, `Inferred` (1) -> 0.5,
`NotTracked` (0) -> null.

Clock: `BodyFrame.RelativeTime` is in 100 ns ticks on the SDK's own clock;
`clock.DeviceClock` maps it onto CLOCK_REALTIME (Windows' clock must be synchronised, e.g.
w32time against the cell's NTP server, or configure the camera `clock = "unsynchronized"`).
"""

from __future__ import annotations

import math
from typing import Any, List, Optional, Sequence

from . import cli
from .client import DeviceLost, Frame, Mapping, Source
from .fixture import camera_person, frames
from .protocol import Body, ProtocolError

# JointType order, thesis §2.6.
KINECT_V2_JOINTS = [
    "spine_base", "spine_mid", "neck", "head", "shoulder_left", "elbow_left", "wrist_left",
    "hand_left", "shoulder_right", "elbow_right", "wrist_right", "hand_right", "hip_left",
    "knee_left", "ankle_left", "foot_left", "hip_right", "knee_right", "ankle_right",
    "foot_right", "spine_shoulder", "hand_tip_left", "thumb_left", "hand_tip_right", "thumb_right",
]
NOT_TRACKED, INFERRED, TRACKED = 0, 1, 2
STATE_CONFIDENCE = {TRACKED: 1.0, INFERRED: 0.5}
# Synthetic-person landmark for each Kinect v2 joint.
FROM_PERSON = {
    "spine_base": "pelvis", "spine_mid": "spine_navel", "spine_shoulder": "spine_chest",
    "hand_tip_left": "handtip_left", "hand_tip_right": "handtip_right",
}


class Kinect2Mapping(Mapping):
    joint_set = "kinect_v2_25"
    units = "m"
    frame_id = "camera"

    def bodies(self, native: Any) -> List[Body]:
        out = []
        for b in native.get("bodies", []):
            joints = b["joints"]
            if len(joints) != 25:
                raise ProtocolError(f"Kinect v2 body with {len(joints)} joints, the SDK has 25")
            mapped = []
            for x, y, z, state in joints:
                conf = STATE_CONFIDENCE.get(state)
                ok = conf is not None and all(math.isfinite(v) for v in (x, y, z))
                mapped.append([x, y, z, conf] if ok else None)
            out.append(Body(id=int(b["id"]), joints=mapped))
        return out


def fixture_rows(rate_hz: float = 30.0) -> List[dict]:
    """The synthetic person as the SDK would report it: Tracked, the left foot Inferred, the
    left thumb NotTracked."""
    rows = []
    for t in frames(rate_hz):
        p = camera_person(t)
        joints = []
        for name in KINECT_V2_JOINTS:
            x, y, z = p[FROM_PERSON.get(name, name)]
            state = {"foot_left": INFERRED, "thumb_left": NOT_TRACKED}.get(name, TRACKED)
            joints.append([x, y, z, state])
        # RelativeTime: 100 ns ticks.
        rows.append({"device_ns": 5_000_000_000 + int(t * 1e9), "native": {"bodies": [{"id": 72057594037930000, "joints": joints}]}})
    return rows


class Kinect2Source(Source):  # pragma: no cover - Windows, needs the SDK and the camera
    """pykinect2 glue: the body frame source, one frame per read."""

    def open(self) -> None:
        try:
            from pykinect2 import PyKinectRuntime, PyKinectV2
        except ImportError as e:
            raise SystemExit(f"pykinect2 is not installed ({e}); see docs/cameras.md (Windows)")
        self.v2 = PyKinectV2
        try:
            self.rt = PyKinectRuntime.PyKinectRuntime(PyKinectV2.FrameSourceTypes_Body)
        except Exception as e:
            raise DeviceLost(f"Kinect runtime: {e}")

    def read(self, timeout_s: float) -> Optional[Frame]:
        import time as _t

        end = _t.monotonic() + timeout_s
        while _t.monotonic() < end:
            if self.rt.has_new_body_frame():
                bf = self.rt.get_last_body_frame()
                if bf is None:
                    raise DeviceLost("body frame source returned nothing")
                bodies = []
                for i in range(self.rt.max_body_count):
                    body = bf.bodies[i]
                    if not body.is_tracked:
                        continue
                    joints = [
                        [body.joints[j].Position.x, body.joints[j].Position.y, body.joints[j].Position.z,
                         int(body.joints[j].TrackingState)]
                        for j in range(25)
                    ]
                    bodies.append({"id": int(body.tracking_id), "joints": joints})
                ticks = int(getattr(bf, "relative_time", 0))
                return Frame(device_ns=ticks * 100, native={"bodies": bodies})
            _t.sleep(0.002)
        return None

    def close(self) -> None:
        try:
            self.rt.close()
        except Exception:
            pass


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = cli.parser("cellguard-kinect2", "Kinect v2 (Windows SDK 2.0) body tracking to cellguard (kinect_v2_25)")
    args = ap.parse_args(argv)
    cli.setup_logging(args.log_level)
    source = cli.fixture_or(args, None if args.fixture else Kinect2Source())
    return cli.run(args, "cellguard-kinect2 0.1", source, Kinect2Mapping())


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
