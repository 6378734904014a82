#!/usr/bin/env python3
"""The load run (docs/benchmarks.md, "Load"): the daemon with 8 skeleton cameras at 30 Hz, 2
depth cameras at 30 Hz (skeleton and depth), the simulated robot at 500 Hz over RTDE (its own
process), 20 SSE clients on /api/events and one /metrics scrape a second.

    python3 tests/load/load.py --bin target/release/cellguard [--secs 600] [--walk]

Reports, from the daemon's own /metrics at the end: the decision latency p50/p99 (from the
histogram buckets, so an upper bound at bucket resolution), frames accepted and rejected per
camera, and from /proc: the daemon's CPU time per second (per core of the machine), the
machine's CPU per core, and its RSS every 10 s after a 60 s warm-up (flat means growth under
1 MiB). Every process here runs on the same machine: the figures include the simulators' load.
"""
import argparse, json, os, re, signal, subprocess, sys, tempfile, threading, time, tomllib
import urllib.request

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
POSE = {"x_m": 2.5, "y_m": 1.0, "z_m": 2.2, "alpha_deg": 113.429, "beta_deg": -37.403,
        "gamma_deg": -165.254}
HTTP = "127.0.0.1:19300"


def toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(v)


def toml_dump(d, prefix=""):
    out = []
    for k, v in d.items():
        if not isinstance(v, dict) and not (isinstance(v, list) and v and isinstance(v[0], dict)):
            out.append(f"{k} = {toml_value(v)}")
    for k, v in d.items():
        if isinstance(v, dict):
            out.append(f"\n[{prefix}{k}]")
            out.append(toml_dump(v, f"{prefix}{k}."))
        elif isinstance(v, list) and v and isinstance(v[0], dict):
            for item in v:
                out.append(f"\n[[{prefix}{k}]]")
                out.append(toml_dump(item, f"{prefix}{k}."))
    return "\n".join(out)


def scenario(ids, near):
    cams = "\n".join(f'[[cameras]]\nid = "{i}"\nrate_hz = 30\njoint_set = "kinect_v2_25"\n'
                     f"pose = {toml_value(POSE)}\n" for i in ids)
    return f'''name = "load"
description = "load run"
duration_s = 20.0
loop = true

{cams}
[[people]]
id = 1
waypoints = [{{ x_m = -0.5, y_m = -3.2, t_s = 0.0 }}, {{ x_m = 0.5, y_m = {near}, t_s = 10.0 }}, {{ x_m = -0.5, y_m = -3.2, t_s = 20.0 }}]
'''


def get(path, timeout=2):
    with urllib.request.urlopen(f"http://{HTTP}{path}", timeout=timeout) as r:
        return r.read().decode()


def quantile(buckets, q):
    """Upper bucket bound holding quantile q of a cumulative histogram [(le, count)]."""
    total = buckets[-1][1]
    for le, c in buckets:
        if total and c >= q * total:
            return le
    return float("inf")


def cpu_times():
    out = {}
    for line in open("/proc/stat"):
        if re.match(r"cpu\d", line):
            f = line.split()
            vals = list(map(int, f[1:8]))
            out[f[0]] = (sum(vals), vals[3] + vals[4])
    return out


def proc_cpu(pid):
    f = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")


def rss_kib(pid):
    for line in open(f"/proc/{pid}/status"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin", default=os.path.join(ROOT, "target", "release", "cellguard"))
    ap.add_argument("--secs", type=int, default=600)
    ap.add_argument("--walk", action="store_true", help="people walk in to 1.2 m and out again")
    args = ap.parse_args()
    w = tempfile.mkdtemp(prefix="cellguard-load-")
    skel = [f"cam{i}" for i in range(8)]
    depth = ["depth0", "depth1"]
    with open(os.path.join(ROOT, "config", "demo.toml"), "rb") as f:
        cfg = tomllib.load(f)
    cfg["robot"].pop("port_base", None)
    cfg["robot"].update(host="127.0.0.1", rtde_port=39304, dashboard_port=39300, script_port=39302)
    cfg.setdefault("sensors", {}).update(skeleton_listen="127.0.0.1:19301",
                                         depth_listen="127.0.0.1:19302")
    cfg["cameras"] = [{"id": c, "joint_set": "kinect_v2_25", "timeout_ms": 400, "required": True,
                       "units": "m", "clock": "synchronized", "pose": dict(POSE)}
                      for c in skel + depth]
    cfg["http"] = {"listen": HTTP}
    cfg["recording"] = {"enabled": False}
    cfg["safety"]["robot_state_timeout_ms"] = 400
    open(os.path.join(w, "cellguard.toml"), "w").write(toml_dump(cfg) + "\n")
    # --walk: the person comes to 1.2 m of the base and back every 20 s (normal, reduced_speed,
    # the speed ramps), so most seconds hold new robot commands and the decision latency is
    # timed many times; without it they stay at 3.2 m (the state stays normal).
    near = -1.2 if args.walk else -3.2
    open(os.path.join(w, "skel.toml"), "w").write(scenario(skel, near))
    open(os.path.join(w, "depth.toml"), "w").write(scenario(depth, near))
    log = lambda n: open(os.path.join(w, f"{n}.log"), "ab")
    b = os.path.abspath(args.bin)
    procs = []
    procs.append(subprocess.Popen([b, "sim-robot", "--port-base", "39300"], stdout=log("robot"),
                                  stderr=subprocess.STDOUT))
    time.sleep(1)
    daemon = subprocess.Popen([b, "run", "--config", os.path.join(w, "cellguard.toml")],
                              stdout=log("daemon"), stderr=subprocess.STDOUT)
    procs.append(daemon)
    time.sleep(2)
    procs.append(subprocess.Popen([b, "sim-camera", "--scenario", os.path.join(w, "skel.toml"),
                                   "--connect", "127.0.0.1:19301"], stdout=log("skel"),
                                  stderr=subprocess.STDOUT))
    procs.append(subprocess.Popen([b, "sim-camera", "--scenario", os.path.join(w, "depth.toml"),
                                   "--connect", "127.0.0.1:19301", "--depth", "127.0.0.1:19302"],
                                  stdout=log("depth"), stderr=subprocess.STDOUT))
    stop = threading.Event()
    sse_bytes = [0] * 20

    def sse(i):
        while not stop.is_set():
            try:
                r = urllib.request.urlopen(f"http://{HTTP}/api/events", timeout=10)
                while not stop.is_set():
                    chunk = r.read1(65536)
                    if not chunk:
                        break
                    sse_bytes[i] += len(chunk)
            except Exception:
                time.sleep(0.5)

    for i in range(20):
        threading.Thread(target=sse, args=(i,), daemon=True).start()
    scrapes = [0, 0]

    def scrape():
        while not stop.is_set():
            t = time.monotonic()
            try:
                get("/metrics")
                scrapes[0] += 1
            except Exception:
                scrapes[1] += 1
            time.sleep(max(0, 1 - (time.monotonic() - t)))

    threading.Thread(target=scrape, daemon=True).start()
    t0 = time.monotonic()
    rss = []
    cpu0, dcpu0 = cpu_times(), proc_cpu(daemon.pid)
    states = {}
    try:
        while time.monotonic() - t0 < args.secs:
            time.sleep(10)
            el = time.monotonic() - t0
            rss.append((round(el), rss_kib(daemon.pid)))
            try:
                s = json.loads(get("/api/status"))
                states[s["state"]] = states.get(s["state"], 0) + 1
            except Exception:
                states["unreachable"] = states.get("unreachable", 0) + 1
            print(f"{el:5.0f} s rss {rss[-1][1]} KiB state {s.get('state') if 's' in dir() else '?'}",
                  flush=True)
        cpu1, dcpu1 = cpu_times(), proc_cpu(daemon.pid)
        metrics = get("/metrics", timeout=5)
        status = json.loads(get("/api/status", timeout=5))
    finally:
        stop.set()
        for p in procs:
            p.send_signal(signal.SIGTERM)
        for p in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
    elapsed = time.monotonic() - t0
    buckets = []
    for m in re.finditer(r'cellguard_decision_latency_seconds_bucket\{le="([^"]+)"\} (\d+)', metrics):
        buckets.append((float(m.group(1)), int(m.group(2))))
    buckets.sort()
    frames = sum(int(v) for v in re.findall(r"cellguard_frames_total\{[^}]*\} (\d+)", metrics))
    rejected = re.findall(r'cellguard_frames_rejected_total\{([^}]*)\} (\d+)', metrics)
    per_core = {c: 100.0 * (1 - (cpu1[c][1] - cpu0[c][1]) / max(1, cpu1[c][0] - cpu0[c][0]))
                for c in cpu0}
    warm = [r for t, r in rss if t >= 60]
    load = open("/proc/loadavg").read().split()[:3]
    print(f"load run: {elapsed:.0f} s, load average {' '.join(load)}, "
          f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}")
    print(f"decisions observed: {buckets[-1][1] if buckets else 0}; decision latency p50 <= "
          f"{quantile(buckets, 0.5) * 1000 if buckets else float('nan'):.2f} ms, p99 <= "
          f"{quantile(buckets, 0.99) * 1000 if buckets else float('nan'):.2f} ms (bucket bounds)")
    print(f"frames accepted {frames}, rejected {sum(int(v) for _, v in rejected)} "
          f"({', '.join(f'{k}={v}' for k, v in rejected if int(v)) or 'none'})")
    print(f"daemon CPU {100 * (dcpu1 - dcpu0) / elapsed:.1f} % of one core; machine per core: "
          + ", ".join(f"{c} {v:.0f} %" for c, v in sorted(per_core.items())))
    if warm:
        print(f"RSS after warm-up: min {min(warm)} KiB, max {max(warm)} KiB, first {warm[0]}, "
              f"last {warm[-1]} (growth {warm[-1] - warm[0]} KiB)")
    print(f"SSE bytes per client: min {min(sse_bytes)}, max {max(sse_bytes)}; scrapes ok "
          f"{scrapes[0]}, failed {scrapes[1]}; state samples {states}")
    # Accepted frames a newer one replaced before the controller took them: decisions not made.
    superseded = sum(c.get("superseded_total", 0) for c in status.get("cameras", []))
    print(f"frames superseded before the controller took them (decisions not made): {superseded}")
    print(f"logs in {w}")


if __name__ == "__main__":
    main()
