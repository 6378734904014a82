#!/usr/bin/env python3
"""By-hand check of sim-robot against Universal Robots' own RTDE Python client
(github.com/UniversalRobots/RTDE_Python_Client_Library, not on PyPI).

Usage: pyc_check.py PATH_TO_CLIENT_CHECKOUT HOST RTDE_PORT
Sets up ur-rtde's default output recipe plus the slider inputs, starts, writes the slider
(PYC refuses to send before START) and checks the read-back. Exits 1 on any failure.
"""
import sys

sys.path.insert(0, sys.argv[1])
import rtde.rtde as rtde  # noqa: E402

host, port = sys.argv[2], int(sys.argv[3])
con = rtde.RTDE(host, port)
con.connect()
version = con.get_controller_version()
names = ["timestamp", "actual_q", "actual_TCP_pose", "speed_scaling", "target_speed_fraction",
         "runtime_state", "robot_mode", "safety_mode", "joint_mode", "actual_tool_accelerometer",
         "elbow_position", "payload_cog", "actual_digital_output_bits", "safety_status_bits"]
if not con.send_output_setup(names, frequency=125):
    sys.exit("output setup failed")
slider = con.send_input_setup(["speed_slider_mask", "speed_slider_fraction"])
if not con.send_start():
    sys.exit("start failed")
slider.speed_slider_mask = 1
slider.speed_slider_fraction = 0.75
con.send(slider)
for _ in range(50):
    state = con.receive()
if abs(state.target_speed_fraction - 0.75) > 1e-12:
    sys.exit(f"slider not applied: {state.target_speed_fraction}")
con.send_pause()
con.disconnect()
print(f"UR RTDE client OK: controller {version}, q={state.actual_q}, tcp={state.actual_TCP_pose}, "
      f"runtime_state={state.runtime_state}, joint_mode={state.joint_mode}")
