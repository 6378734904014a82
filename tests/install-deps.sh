#!/usr/bin/env bash
# Installs the non-Rust test dependencies when they are missing: Debian packages (systemd for
# systemd-analyze, chromium for the dashboard browser test), PyPI `ur-rtde` for the interop
# test, and the npm packages of the browser test. Only package registries are used.
set -euo pipefail
cd "$(dirname "$0")/.."

need_apt=()
command -v systemd-analyze >/dev/null 2>&1 || need_apt+=(systemd)
# The dashboard's browser test: Debian's chromium, driven from node by playwright-core.
[ -x /usr/bin/chromium ] || need_apt+=(chromium)
command -v node >/dev/null 2>&1 || need_apt+=(nodejs)
command -v npm >/dev/null 2>&1 || need_apt+=(npm)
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

# playwright-core for the dashboard's browser test, at the version package-lock.json pins.
if [ ! -d tests/browser/node_modules/playwright-core ]; then
  echo "installing npm packages of tests/browser"
  (cd tests/browser && npm ci --no-audit --no-fund --loglevel=error)
fi

# The interop test drives sim-robot with the real ur-rtde client (PyPI `ur-rtde`, wheels bundle Boost).
if ! python3 -c 'import rtde_receive, rtde_io' >/dev/null 2>&1; then
  echo "installing PyPI ur-rtde"
  # A Debian system python refuses plain installs (PEP 668); a CI machine may override that.
  python3 -m pip install --quiet ur-rtde || python3 -m pip install --quiet --break-system-packages ur-rtde
fi

# Further dependencies, one drop-in per test suite (each checks first, like the steps above).
for dep in tests/deps.d/*.sh; do
  [ -e "$dep" ] || continue
  bash "$dep"
done
