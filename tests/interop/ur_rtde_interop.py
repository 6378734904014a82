#!/usr/bin/env python3
"""Interop check of cellguard's sim-robot against the real ur-rtde client (PyPI `ur-rtde`).

Usage: ur_rtde_interop.py HOST EXPECTED_FREQUENCY_HZ

ur-rtde's RTDEReceiveInterface and RTDEIOInterface connect to the standard RTDE port 30004 (they
take no port argument), so the simulator must listen on the standard ports. Prints one JSON
object with what the client read; exits 1 with a message on any failure, 2 when ur_rtde is missing.
"""
import json
import sys
import time

try:
    import rtde_io
    import rtde_receive
except ImportError as exc:  # the cargo test turns this into a failure with install advice
    print(f"ur_rtde is not importable ({exc}); run tests/install-deps.sh", file=sys.stderr)
    sys.exit(2)


def fail(msg):
    print(f"interop failure: {msg}", file=sys.stderr)
    sys.exit(1)


def main():
    host = sys.argv[1]
    expected_hz = float(sys.argv[2])
    recv = rtde_receive.RTDEReceiveInterface(host)
    if not recv.isConnected():
        fail("RTDEReceiveInterface did not connect")
    deadline = time.monotonic() + 5.0
    while recv.getTimestamp() <= 0.0:
        if time.monotonic() > deadline:
            fail("no data package within 5 s")
        time.sleep(0.01)
    q = list(recv.getActualQ())
    tcp = list(recv.getActualTCPPose())
    scaling = recv.getSpeedScaling()
    runtime_state = recv.getRuntimeState()
    robot_mode = recv.getRobotMode()
    safety_mode = recv.getSafetyMode()
    fraction_before = recv.getTargetSpeedFraction()
    # Frequency: controller timestamps advance by one period per package.
    t0 = recv.getTimestamp()
    time.sleep(1.0)
    t1 = recv.getTimestamp()

    io = rtde_io.RTDEIOInterface(host)
    if not io.setSpeedSlider(0.3):
        fail("setSpeedSlider returned false")
    deadline = time.monotonic() + 5.0
    while abs(recv.getTargetSpeedFraction() - 0.3) > 1e-9:
        if time.monotonic() > deadline:
            fail(f"target_speed_fraction stayed {recv.getTargetSpeedFraction()} after setSpeedSlider(0.3)")
        time.sleep(0.01)
    fraction_after = recv.getTargetSpeedFraction()
    scaling_after = recv.getSpeedScaling()
    io.disconnect()
    recv.disconnect()
    print(json.dumps({
        "actual_q": q,
        "actual_tcp_pose": tcp,
        "speed_scaling": scaling,
        "runtime_state": runtime_state,
        "robot_mode": robot_mode,
        "safety_mode": safety_mode,
        "target_speed_fraction_before": fraction_before,
        "target_speed_fraction_after": fraction_after,
        "speed_scaling_after": scaling_after,
        "timestamp_advance_1s": t1 - t0,
        "expected_hz": expected_hz,
    }))


if __name__ == "__main__":
    main()
