"""RealSense + 2D pose: the lift (pure) and the glue through pyrealsense2's software device."""

import math
import time

import numpy as np
import pytest

from cellguard_bridges import realsense
from cellguard_bridges.realsense import MEDIAPIPE_33, RealSenseMapping, RealSenseSource, lift, window_median

INTR = {"fx": 100.0, "fy": 100.0, "cx": 50.0, "cy": 40.0}


def test_window_median_ignores_invalid_pixels_and_needs_enough_valid_ones():
    d = np.full((80, 100), np.nan)
    d[38:43, 48:53] = 2.0
    d[40, 50] = 9.0  # one outlier: the median does not care
    assert window_median(d, 50, 40, 2, 0.3) == 2.0
    d2 = np.full((80, 100), np.nan)
    d2[40, 50] = 2.0  # 1 of 25 valid
    assert window_median(d2, 50, 40, 2, 0.3) is None
    assert window_median(d, 500, 40, 2, 0.3) is None  # outside the image


def test_lift_deprojects_and_moves_the_surface_point_to_the_joint_centre():
    d = np.full((80, 100), 2.0)
    [j] = lift([(70.0, 40.0, 0.8)], d, INTR, [0.1])
    surface = np.array([0.2 * 2.0, 0.0, 2.0])
    want = surface * (np.linalg.norm(surface) + 0.1) / np.linalg.norm(surface)
    assert j[:3] == pytest.approx(want.tolist())
    assert j[3] == 0.8


def test_lift_sends_null_without_valid_depth_never_a_guess():
    d = np.full((80, 100), 2.0)
    d[30:50, 0:20] = np.nan  # NaN depth
    d[30:50, 80:100] = 0.0  # no measurement
    out = lift([(10, 40, 0.9), (90, 40, 0.9), (50, 40, 0.1), (math.nan, 1, 1), None, (50, 40, 0.9)], d, INTR, [0.0] * 6,
               min_visibility=0.3)
    assert out[:5] == [None, None, None, None, None]
    assert out[5] == pytest.approx([0.0, 0.0, 2.0, 0.9])


def test_parse_offsets():
    o = realsense.parse_offsets(0.05, ["left_wrist=0.03"])
    assert o[MEDIAPIPE_33.index("left_wrist")] == 0.03 and o[0] == 0.05
    with pytest.raises(SystemExit):
        realsense.parse_offsets(0.05, ["wrist=1"])


def test_software_device_frames_lift_to_the_person():
    from synthetic_rs import ProjectedEstimator, SoftwareCamera, person_landmarks

    cam = SoftwareCamera()
    lm = person_landmarks(2.0)
    depth = cam.render(lm, surface_m=0.05)
    color = np.zeros((cam.h, cam.w, 3), dtype=np.uint8)
    src = RealSenseSource(cam.pipeline, send_depth=True)
    src.open()
    for i in range(3):
        cam.push(depth, color)
        time.sleep(0.033)
    frame = src.read(2.0)
    assert frame is not None
    assert frame.device_ns == pytest.approx(frame.native["timestamp_ms"] * 1e6)
    mapping = RealSenseMapping(ProjectedEstimator(cam, lambda ts: lm), [0.05] * 33)
    [body] = mapping.bodies(frame.native)
    nose = body.joints[MEDIAPIPE_33.index("nose")]
    # Surface depth + the 5 cm offset = the landmark, within the depth quantisation (1 mm) and
    # the pixel rounding of the window centre.
    assert nose[:3] == pytest.approx(list(lm["nose"]), abs=0.02)
    assert frame.depth[0]["encoding"] == "u16le_mm"
    assert len(frame.depth[1]) == cam.w * cam.h * 2
    src.close()


def test_software_device_nan_region_gives_null_joints():
    from synthetic_rs import ProjectedEstimator, SoftwareCamera, person_landmarks

    cam = SoftwareCamera()
    lm = person_landmarks(2.0)
    depth = cam.render(lm)
    # The camera cannot measure the left part of the person (0 = no depth, as for IR shadow).
    us = sorted(cam.project(p)[0] for p in lm.values())
    cut = int(us[len(us) // 2])
    depth[:, :cut] = 0
    src = RealSenseSource(cam.pipeline)
    src.open()
    for i in range(3):
        cam.push(depth, np.zeros((cam.h, cam.w, 3), dtype=np.uint8))
        time.sleep(0.033)
    frame = src.read(2.0)
    [body] = RealSenseMapping(ProjectedEstimator(cam, lambda ts: lm), [0.05] * 33).bodies(frame.native)
    for name, j in zip(MEDIAPIPE_33, body.joints):
        u, _ = cam.project(lm[__import__("synthetic_rs").FROM_PERSON[name]])
        if u < cut - 3:
            assert j is None, name
    assert any(j is not None for j in body.joints)
    src.close()


