#!/usr/bin/env bash
# The Debian package (issue 13; docs/operations.md "Install"): build it with cargo-deb from the
# release binary the monitoring suite already built, install it with dpkg, check what it put
# where (binary, conffile, system user, config readable by that user, the docs the unit's
# Documentation= names), validate the installed config and unit, then remove and purge it.
# Installs packages on this machine, so it needs root: it fails loudly without it.
set -euo pipefail
cd "$(dirname "$0")/../.."
suite_start=$(date +%s)

if [ "$(id -u)" != 0 ]; then
  echo "60-package: must run as root (dpkg -i); CI runs as root" >&2
  exit 1
fi
cargo deb --version >/dev/null 2>&1 || { echo "60-package: cargo-deb missing (tests/deps.d/cargo-deb.sh)" >&2; exit 1; }
if dpkg-query -W -f='${Status}' cellguard 2>/dev/null | grep -q "ok installed"; then
  echo "60-package: a cellguard package is already installed here; refusing to replace it" >&2
  exit 1
fi

source tests/suites.d/lib/release-build.sh
release_build --package

echo "-- cargo deb"
# --no-build: package the release binary built above; the release profile is not stripped,
# so let cargo-deb strip it when binutils are there.
deb=target/debian/cellguard.deb
rm -f "$deb"
cargo deb --no-build --locked --output "$deb"
[ -f "$deb" ] || { echo "60-package: cargo deb did not name a .deb: $deb" >&2; exit 1; }
dpkg-deb --info "$deb"
dpkg-deb --contents "$deb"

fail() { echo "60-package: $*" >&2; exit 1; }
installed=0
cleanup() {
  if [ "$installed" = 1 ]; then dpkg --purge cellguard >/dev/null 2>&1 || true; fi
}
trap cleanup EXIT

echo "-- dpkg -i"
dpkg -i "$deb"
installed=1

/usr/bin/cellguard --version
version=$(/usr/bin/cellguard --version)
case "$version" in
  "cellguard $(sed -n 's/^version = "\(.*\)"/\1/p' Cargo.toml | head -n 1) (commit "*) ;;
  *) fail "unexpected --version: $version" ;;
esac
getent passwd cellguard >/dev/null || fail "no cellguard user"
[ "$(stat -c '%U:%G %a' /etc/cellguard/cellguard.toml)" = "root:cellguard 640" ] \
  || fail "config owner/mode: $(stat -c '%U:%G %a' /etc/cellguard/cellguard.toml)"
dpkg-query --control-show cellguard conffiles | grep -qx '/etc/cellguard/cellguard.toml' \
  || fail "/etc/cellguard/cellguard.toml is not a conffile"

echo "-- check-config as root and as the service user"
/usr/bin/cellguard check-config /etc/cellguard/cellguard.toml
runuser -u cellguard -- /usr/bin/cellguard check-config /etc/cellguard/cellguard.toml

echo "-- the installed unit"
unit=$(dpkg -L cellguard | grep -E '/systemd/system/cellguard\.service$' | head -n 1)
[ -n "$unit" ] || fail "no systemd unit in the package"
for doc in $(sed -n 's/^Documentation=//p' "$unit"); do
  path=${doc#file://}
  [ -f "$path" ] || fail "Documentation=$doc: no such file"
  echo "Documentation= $path exists"
done
cmp -s "$unit" systemd/cellguard.service || fail "installed unit differs from systemd/cellguard.service"
# The unit is installed but not enabled (the config must be edited for the cell first).
verify_out=$(systemd-analyze verify "$unit" 2>&1) || { echo "$verify_out"; fail "systemd-analyze verify failed"; }
# verify exits 0 on some warnings; any line naming our unit is a finding.
if echo "$verify_out" | grep -q 'cellguard'; then echo "$verify_out"; fail "systemd-analyze verify complained"; fi
echo "systemd-analyze verify $unit: clean"

echo "-- dpkg -r, then purge"
dpkg -r cellguard
[ ! -e /usr/bin/cellguard ] || fail "/usr/bin/cellguard left after dpkg -r"
[ -f /etc/cellguard/cellguard.toml ] || fail "dpkg -r removed the conffile (only purge may)"
dpkg --purge cellguard
installed=0
[ ! -e /etc/cellguard/cellguard.toml ] || fail "conffile left after purge"
echo "60-package: ok in $(( $(date +%s) - suite_start )) s"
