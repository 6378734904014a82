#!/usr/bin/env bash
# The camera bridges' test environment: a virtual environment in target/bridges-venv with the
# bridges package (bridges/, editable) and its test extras from PyPI: pytest, rosbags (ROS 2
# fixture bags without ROS) and pyrealsense2 (its software device stands in for a camera;
# the wheel needs Debian's libusb-1.0-0). Not installed, because they do not install on
# Linux x86_64 from PyPI or need hardware: pykinect-azure (needs Microsoft's k4a/k4abt
# libraries), pykinect2 (Windows only), rclpy (ROS's apt), mediapipe (its wheel carries no
# pose model, so it adds nothing the tests can run without one).
set -euo pipefail
cd "$(dirname "$0")/../.."

venv=target/bridges-venv
need_apt=()
python3 -c 'import venv, ensurepip' >/dev/null 2>&1 || need_apt+=(python3-venv)
ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0' || need_apt+=(libusb-1.0-0)
if [ "${#need_apt[@]}" -gt 0 ]; then
  if [ "$(id -u)" = 0 ]; then
    echo "installing Debian packages: ${need_apt[*]}"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${need_apt[@]}" >/dev/null
  else
    echo "missing Debian packages (run as root or install by hand): ${need_apt[*]}" >&2
    exit 1
  fi
fi

if [ -x "$venv/bin/python" ] && "$venv/bin/python" -c 'import cellguard_bridges, pytest, rosbags, pyrealsense2' >/dev/null 2>&1; then
  exit 0
fi
echo "installing the bridges' test environment in $venv"
mkdir -p target
python3 -m venv "$venv"
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check -e 'bridges[test]' pyrealsense2
