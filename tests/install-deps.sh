#!/usr/bin/env bash
# Installs the non-Rust test dependencies when they are missing: Debian packages (systemd for
# systemd-analyze, chromium for the dashboard browser test), PyPI `ur-rtde` for the interop
# test, and the npm packages of the browser test. Only package registries are used.
set -euo pipefail
cd "$(dirname "$0")/.."

need_apt=()
command -v systemd-analyze >/dev/null 2>&1 || need_apt+=(systemd)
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
