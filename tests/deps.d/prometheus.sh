#!/usr/bin/env bash
# Debian's Prometheus server and promtool for tests/suites.d/50-monitoring.sh (rules unit tests,
# and the Grafana dashboard's queries evaluated against two demo cells).
set -euo pipefail
if command -v promtool >/dev/null 2>&1 && command -v prometheus >/dev/null 2>&1; then
  exit 0
fi
if [ "$(id -u)" != 0 ]; then
  echo "missing Debian package prometheus (run as root or install by hand)" >&2
  exit 1
fi
echo "installing Debian package: prometheus"
apt-get update -qq
# The package's postinst would start the service where systemd runs; the suite starts its own
# server on loopback instead, so keep the packaged one from holding port 9090.
DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends prometheus >/dev/null
if command -v systemctl >/dev/null 2>&1 && systemctl is-active --quiet prometheus 2>/dev/null; then
  systemctl stop prometheus || true
fi
