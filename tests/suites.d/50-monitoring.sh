#!/usr/bin/env bash
# Monitoring artifacts against a real Prometheus (issue 13; docs/operations.md "Monitoring"):
#  1. promtool check rules / test rules on contrib/prometheus (alerts fire and stay quiet when
#     they should);
#  2. Debian's Prometheus server scrapes two `cellguard demo` instances with different cell ids
#     on loopback, and every query of every panel in contrib/grafana/cellguard.json, evaluated
#     through the HTTP API with the cell selector set to both cells, returns data for both.
# Needs promtool and prometheus (tests/deps.d/prometheus.sh); fails loudly without them.
set -euo pipefail
cd "$(dirname "$0")/../.."
suite_start=$(date +%s)

for tool in promtool prometheus python3; do
  command -v "$tool" >/dev/null 2>&1 || { echo "50-monitoring: $tool missing (tests/deps.d/prometheus.sh)" >&2; exit 1; }
done

echo "-- promtool check rules / test rules"
promtool check rules contrib/prometheus/cellguard.rules.yml
(cd contrib/prometheus && promtool test rules cellguard.rules.test.yml)

source tests/suites.d/lib/release-build.sh
release_build

work=$(mktemp -d "${TMPDIR:-/tmp}/cellguard-monitoring.XXXXXX")
pids=()
cleanup() {
  for pid in "${pids[@]}"; do kill "$pid" 2>/dev/null || true; done
  for pid in "${pids[@]}"; do wait "$pid" 2>/dev/null || true; done
  rm -rf "$work"
}
trap cleanup EXIT

free_ports() {
  python3 - "$1" <<'PY'
import socket, sys
socks = [socket.socket() for _ in range(int(sys.argv[1]))]
for s in socks:
    s.bind(("127.0.0.1", 0))
print(" ".join(str(s.getsockname()[1]) for s in socks))
PY
}
read -r port_a port_b port_prom < <(free_ports 3)

echo "-- two demo cells on 127.0.0.1:$port_a (cell-a) and :$port_b (cell-b)"
"$CELLGUARD_RELEASE" demo --http "127.0.0.1:$port_a" --cell-id cell-a --duration 300 >"$work/a.log" 2>&1 &
pids+=($!)
"$CELLGUARD_RELEASE" demo --http "127.0.0.1:$port_b" --cell-id cell-b --duration 300 >"$work/b.log" 2>&1 &
pids+=($!)

cat >"$work/prometheus.yml" <<YML
global:
  scrape_interval: 1s
  evaluation_interval: 1s
rule_files:
  - $PWD/contrib/prometheus/cellguard.rules.yml
scrape_configs:
  - job_name: cellguard
    static_configs:
      - targets: ["127.0.0.1:$port_a", "127.0.0.1:$port_b"]
YML
promtool check config "$work/prometheus.yml"
prometheus --config.file="$work/prometheus.yml" --storage.tsdb.path="$work/tsdb" \
  --web.listen-address="127.0.0.1:$port_prom" >"$work/prometheus.log" 2>&1 &
pids+=($!)

echo "-- every dashboard panel query through http://127.0.0.1:$port_prom/api/v1/query"
if ! python3 - "$port_prom" contrib/grafana/cellguard.json <<'PY'; then
import json, sys, time, urllib.parse, urllib.request

port, dashboard_path = sys.argv[1], sys.argv[2]
base = f"http://127.0.0.1:{port}/api/v1"
cells = ["cell-a", "cell-b"]

def get(path, **params):
    url = f"{base}/{path}?{urllib.parse.urlencode(params, doseq=True)}"
    with urllib.request.urlopen(url, timeout=5) as resp:
        body = json.load(resp)
    if body.get("status") != "success":
        raise RuntimeError(f"{path}: {body}")
    return body["data"]

dashboard = json.load(open(dashboard_path))
variables = {v["name"]: v for v in dashboard["templating"]["list"]}
assert "cell" in variables, "the dashboard has no cell selector"
targets = [(p["title"], t) for p in dashboard["panels"] for t in p.get("targets", [])]
assert len(dashboard["panels"]) >= 7 and targets, "panels missing"

def substitute(expr):
    # Grafana's values for a multi-value selector with both cells, and a rate window that
    # holds several 1 s scrapes.
    return (expr.replace("$cell", "(" + "|".join(cells) + ")")
                .replace("$__rate_interval", "15s"))

def missing():
    """Queries (and the cell selector) that do not yet return data for both cells."""
    out = []
    label_query = variables["cell"]["query"]["query"]
    metric = label_query.split("(", 1)[1].split(",", 1)[0].strip()
    values = get("label/cell/values", **{"match[]": metric})
    if sorted(values) != cells:
        out.append(f"cell selector {label_query}: {values}")
    for title, target in targets:
        expr = substitute(target["expr"])
        result = get("query", query=expr)["result"]
        seen = {r["metric"].get("cell") for r in result}
        if not result or ("cell" in target["legendFormat"] and not set(cells) <= seen):
            out.append(f"{title} [{target['refId']}] returned {len(result)} series for cells {sorted(c for c in seen if c)}: {expr}")
    return out

deadline = time.monotonic() + 120
problems = ["no answer yet"]
while time.monotonic() < deadline:
    try:
        problems = missing()
    except (OSError, RuntimeError) as err:
        problems = [f"prometheus: {err}"]
    if not problems:
        break
    time.sleep(2)
if problems:
    print("queries without data after 120 s:", *problems, sep="\n  ", file=sys.stderr)
    sys.exit(1)
print(f"{len(targets)} queries of {len(dashboard['panels'])} panels and the cell selector returned data for {', '.join(cells)}")
# The alert rules loaded and were evaluated by the server too (not only by promtool).
groups = get("rules")["groups"]
rules = [r for g in groups for r in g["rules"]]
bad = [r["name"] for r in rules if r.get("health") != "ok"]
assert rules and not bad, f"rules not healthy on the server: {bad}"
print(f"{len(rules)} alert rules loaded and healthy on the server")
PY
  echo "--- prometheus log"; tail -n 20 "$work/prometheus.log"
  echo "--- demo cell-a log"; tail -n 20 "$work/a.log"
  exit 1
fi
echo "50-monitoring: ok in $(( $(date +%s) - suite_start )) s"
