"""Fixtures without hardware: a synthetic person, fixture files, and their replay source.

`person(t)` is a deterministic walk towards the robot at the world origin, a stop, a step
back and a raised right hand (the story the end-to-end tests check), as named world-frame
landmarks. `to_camera` puts them in a camera frame with the same pose convention as
cellguard's `[cameras.pose]` (`p_world = R p_camera + t`, `R = Rx(a) Ry(b) Rz(g)`).
Every coordinate jitters by at most 1 mm (a hash of time and landmark, no randomness), as
real trackers do, so cellguard's frozen-tracker check does not refuse a person standing still.

A fixture file is NDJSON, one tracker-native frame a line: `{"device_ns": ..., "native": ...}`.
`FileSource` replays one at its own pace, the way the device would deliver it.

`cellguard-fixture write --tracker k4abt|kinect2|posearray --out FILE` writes one.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from typing import Dict, Iterator, List, Optional, Sequence, Tuple

from .client import Frame, Source

Vec = Tuple[float, float, float]

# The demo camera: at (2.5, 1.0, 2.2) m looking at (0, -2, 0.9), optical frame.
DEMO_POSE = {"x_m": 2.5, "y_m": 1.0, "z_m": 2.2, "alpha_deg": 113.429, "beta_deg": -37.403, "gamma_deg": -165.254}

# Floor waypoints (t_s, y_m) on the line x = 0, and the time the right hand is up: 2 s far
# away (cellguard starts up and runs normally), in to 0.75 m from the base (slow, then stop),
# back to 1.8 m (slow zone), the right hand up for 2 s (pose stop), down again.
WALK = [(0.0, -3.5), (2.0, -3.5), (5.0, -0.75), (6.0, -0.75), (7.0, -1.8), (11.0, -1.8)]
HAND_UP = (7.5, 9.5)
DURATION_S = 11.0


def _lerp_walk(t: float) -> float:
    if t <= WALK[0][0]:
        return WALK[0][1]
    for (t0, y0), (t1, y1) in zip(WALK, WALK[1:]):
        if t <= t1:
            return y0 + (y1 - y0) * (t - t0) / (t1 - t0)
    return WALK[-1][1]


def _jitter(t: float, key: str, axis: int) -> float:
    h = 0
    for c in f"{t:.4f}/{key}/{axis}":
        h = (h * 131 + ord(c)) % 1_000_003
    return (h / 1_000_003 - 0.5) * 0.002  # +-1 mm


def person(t: float, hand_up: Optional[bool] = None) -> Dict[str, Vec]:
    """World-frame landmarks (metres) of the synthetic person at time t."""
    y = _lerp_walk(t)
    px, py = 0.0, y
    d = math.hypot(px, py) or 1.0
    f = (-px / d, -py / d)  # facing the robot
    lv = (-f[1], f[0])  # the person's left, seen from above (z up)
    # How far the right arm is raised, 0..1: blended over 0.6 s each way, because a real hand
    # cannot jump (cellguard refuses a joint faster than max_human_speed_mps as a teleport).
    if hand_up is not None:
        up = 1.0 if hand_up else 0.0
    else:
        up = max(0.0, min(1.0, (t - HAND_UP[0]) / 0.6, (HAND_UP[1] + 0.6 - t) / 0.6))

    def at(lat: float, fwd: float, z: float) -> Vec:
        return (px + lat * lv[0] + fwd * f[0], py + lat * lv[1] + fwd * f[1], z)

    p: Dict[str, Vec] = {
        "pelvis": at(0, 0, 0.95),
        "spine_navel": at(0, 0, 1.10),
        "spine_chest": at(0, 0, 1.30),
        "neck": at(0, 0, 1.50),
        "head": at(0, 0, 1.62),
        "nose": at(0, 0.10, 1.62),
        "eye_left": at(0.03, 0.08, 1.66),
        "eye_right": at(-0.03, 0.08, 1.66),
        "ear_left": at(0.08, 0, 1.64),
        "ear_right": at(-0.08, 0, 1.64),
        "mouth_left": at(0.025, 0.09, 1.57),
        "mouth_right": at(-0.025, 0.09, 1.57),
    }
    for side, s in (("left", 1.0), ("right", -1.0)):
        p[f"clavicle_{side}"] = at(0.08 * s, 0, 1.42)
        p[f"shoulder_{side}"] = at(0.19 * s, 0, 1.42)
        f_up = up if side == "right" else 0.0
        for joint, fwd, z_down, z_up in (
            ("elbow", 0.0, 1.12, 1.70), ("wrist", 0.0, 0.87, 1.94), ("hand", 0.0, 0.80, 2.02),
            ("handtip", 0.0, 0.72, 2.10), ("thumb", 0.04, 0.80, 2.00),
        ):
            p[f"{joint}_{side}"] = at(0.21 * s, fwd, z_down + (z_up - z_down) * f_up)
        p[f"hip_{side}"] = at(0.10 * s, 0, 0.92)
        p[f"knee_{side}"] = at(0.10 * s, 0.02, 0.50)
        p[f"ankle_{side}"] = at(0.10 * s, 0, 0.08)
        p[f"foot_{side}"] = at(0.10 * s, 0.12, 0.03)
        p[f"heel_{side}"] = at(0.10 * s, -0.04, 0.03)
    return {
        k: tuple(v[i] + _jitter(t, k, i) for i in range(3))  # type: ignore[misc]
        for k, v in p.items()
    }


def rotation(pose: dict) -> List[List[float]]:
    """R = Rx(alpha) Ry(beta) Rz(gamma), degrees in, row-major 3x3 out."""
    a, b, g = (math.radians(pose[k]) for k in ("alpha_deg", "beta_deg", "gamma_deg"))
    ca, sa, cb, sb, cg, sg = math.cos(a), math.sin(a), math.cos(b), math.sin(b), math.cos(g), math.sin(g)
    rx = [[1, 0, 0], [0, ca, -sa], [0, sa, ca]]
    ry = [[cb, 0, sb], [0, 1, 0], [-sb, 0, cb]]
    rz = [[cg, -sg, 0], [sg, cg, 0], [0, 0, 1]]

    def mul(m, n):
        return [[sum(m[i][k] * n[k][j] for k in range(3)) for j in range(3)] for i in range(3)]

    return mul(mul(rx, ry), rz)


def to_camera(p: Vec, pose: dict = DEMO_POSE) -> Vec:
    """World point -> camera frame: p_camera = R^T (p_world - t)."""
    r = rotation(pose)
    d = (p[0] - pose["x_m"], p[1] - pose["y_m"], p[2] - pose["z_m"])
    return tuple(sum(r[k][i] * d[k] for k in range(3)) for i in range(3))  # type: ignore[return-value]


def camera_person(t: float, pose: dict = DEMO_POSE, **kw) -> Dict[str, Vec]:
    return {k: to_camera(v, pose) for k, v in person(t, **kw).items()}


def frames(rate_hz: float = 30.0, duration_s: float = DURATION_S) -> Iterator[float]:
    n = int(duration_s * rate_hz)
    for i in range(n):
        yield i / rate_hz


class FileSource(Source):
    """Replays a fixture file at the pace of its device timestamps (optionally faster)."""

    def __init__(self, path: str, speed: float = 1.0, sleep=time.sleep, monotonic=time.monotonic):
        self.path = path
        self.speed = speed
        self.sleep = sleep
        self.monotonic = monotonic
        self._it: Optional[Iterator[dict]] = None
        self._t0: Optional[Tuple[float, int]] = None

    def open(self) -> None:
        with open(self.path, encoding="utf-8") as f:
            rows = [json.loads(line) for line in f if line.strip()]
        self._it = iter(rows)
        self._t0 = None

    def read(self, timeout_s: float) -> Optional[Frame]:
        assert self._it is not None, "open() first"
        row = next(self._it)  # StopIteration ends the run
        dev = int(row["device_ns"])
        now = self.monotonic()
        if self._t0 is None:
            self._t0 = (now, dev)
        due = self._t0[0] + (dev - self._t0[1]) / 1e9 / self.speed
        if due > now:
            self.sleep(due - now)
        return Frame(device_ns=dev, native=row["native"])

    def close(self) -> None:
        self._it = None


def write_rows(path: str, rows: Sequence[dict]) -> None:
    with open(path, "w", encoding="utf-8") as f:
        for r in rows:
            f.write(json.dumps(r, separators=(",", ":")) + "\n")


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(prog="cellguard-fixture", description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    w = sub.add_parser("write", help="write a tracker-native fixture of the synthetic person")
    w.add_argument("--tracker", required=True, choices=["k4abt", "kinect2"])
    w.add_argument("--out", required=True)
    w.add_argument("--rate-hz", type=float, default=30.0)
    args = ap.parse_args(argv)
    if args.tracker == "k4abt":
        from .k4abt import fixture_rows
    else:
        from .kinect2 import fixture_rows
    write_rows(args.out, fixture_rows(args.rate_hz))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
