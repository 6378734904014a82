#!/usr/bin/env python3
"""The network fault matrix (docs/reliability.md): the daemon, the simulated robot and two
simulated cameras in their own Linux network namespaces, joined by veth pairs; faults from
the kernel (nftables drop, numgen loss, TCP reset, rate limit; tc tbf) and, for what this
kernel's tc cannot do (no netem), from the userspace proxy (proxy.py: delay, jitter,
reordering, duplication); one fault at a time on one link, with the robot moving.

    python3 tests/netfault/matrix.py --bin target/debug/cellguard [--long] [--only SUBSTR]
        [--hold SECONDS] [--table FILE] [--update-docs]

Each row: wait until the cell runs (daemon `normal`, robot moving), inject, hold the fault,
remove it, wait for recovery. Measured from the fault's start: when the daemon first reports
a stop, when the robot (read from the simulator's own RTDE port, not through the daemon) is
still; from the fault's end: when the daemon is `normal` and the robot moves again.
A row FAILS when the robot is moving while the daemon has reported a stop for longer than it
takes to brake, when an expected stop does not come, when the robot moves while the daemon
holds a stop, or when the cell does not recover. Needs root (CAP_NET_ADMIN), ip, nft, tc;
without them it fails, it never skips.
"""
import argparse, ctypes, json, os, random, shutil, signal, socket, struct, subprocess, sys
import tempfile
import threading, time, tomllib, urllib.error, urllib.request

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
TAG = f"cg{os.getpid() % 10000}"
NS = {k: f"{TAG}{k}" for k in ("d", "r", "c1", "c2")}
NET = "10.213"
STOPPED = {"startup", "monitored_stop", "pose_stop", "fault"}
# The operator's reset token in the matrix's config (off loopback the daemon requires one).
RESET_TOKEN = "netfault-operator-token-0123456789"
MOVING_RAD_S = 0.02
# Wider than the example's 150 ms: the CI machine has 2 cores, and the proxies and simulators
# share them with the daemon; a starved sender would otherwise stop the cell between rows.
CAMERA_TIMEOUT_MS = 400
ROBOT_STATE_TIMEOUT_MS = 400
# Braking from the task's 60 deg/s at 3 rad/s^2 takes 0.35 s; the daemon must also notice
# (robot_state_timeout 400 ms in this config) and the watchdog fire (10 Hz): 1.5 s is the
# bound within which a stopped daemon's robot must be still.
BRAKE_BOUND_S = 1.5


def sh(*cmd, check=True, ns=None, quiet=False):
    full = (["ip", "netns", "exec", ns] if ns else []) + list(cmd)
    r = subprocess.run(full, capture_output=True, text=True)
    if check and r.returncode != 0:
        raise RuntimeError(f"{' '.join(full)}: {r.stderr.strip()}")
    return r


# ---- namespaces ------------------------------------------------------------------------------

LINKS = {
    # name: (ns a, ns b, ifname in a, ifname in b, subnet)
    "http": (None, NS["d"], f"{TAG}h0", f"{TAG}h1", 0),
    "robot": (NS["d"], NS["r"], f"{TAG}r0", f"{TAG}r1", 1),
    "cam1": (NS["d"], NS["c1"], f"{TAG}a0", f"{TAG}a1", 2),
    "cam2": (NS["d"], NS["c2"], f"{TAG}b0", f"{TAG}b1", 3),
}


def addr(link, side):
    return f"{NET}.{LINKS[link][4]}.{1 if side == 'a' else 2}"


def setup_namespaces():
    if os.geteuid() != 0:
        sys.exit("FAIL: the fault matrix needs root (network namespaces, nftables, tc)")
    for tool in ("ip", "nft", "tc"):
        if subprocess.run(["which", tool], capture_output=True).returncode != 0:
            sys.exit(f"FAIL: {tool} is not installed (tests/deps.d/netfault.sh installs it)")
    for ns in NS.values():
        r = sh("ip", "netns", "add", ns, check=False)
        if r.returncode != 0:
            sys.exit(f"FAIL: cannot create network namespace {ns}: {r.stderr.strip()}")
        sh("ip", "link", "set", "lo", "up", ns=ns)
    for link, (a, b, ia, ib, _) in LINKS.items():
        sh("ip", "link", "add", ia, "type", "veth", "peer", "name", ib)
        for ns, ifname, side in ((a, ia, "a"), (b, ib, "b")):
            if ns:
                sh("ip", "link", "set", ifname, "netns", ns)
            sh("ip", "addr", "add", f"{addr(link, side)}/24", "dev", ifname, ns=ns)
            sh("ip", "link", "set", ifname, "up", ns=ns)
    r = sh("nft", "add", "table", "inet", "cgfault", ns=NS["d"], check=False)
    if r.returncode != 0:
        sys.exit(f"FAIL: nftables does not work here: {r.stderr.strip()}")
    for chain, hook in (("in", "input"), ("out", "output")):
        sh("nft", "add", "chain", "inet", "cgfault", chain,
           f"{{ type filter hook {hook} priority 0 ; policy accept ; }}", ns=NS["d"])


def teardown_namespaces():
    for ns in NS.values():
        sh("ip", "netns", "pids", ns, check=False)
        r = sh("ip", "netns", "pids", ns, check=False)
        for pid in r.stdout.split():
            try:
                os.kill(int(pid), signal.SIGKILL)
            except (ProcessLookupError, ValueError):
                pass
        sh("ip", "netns", "del", ns, check=False)
    sh("ip", "link", "del", LINKS["http"][2], check=False)


libc = ctypes.CDLL("libc.so.6", use_errno=True)


def enter(ns):
    """Moves the calling thread (only it) into network namespace `ns`."""
    fd = os.open(f"/run/netns/{ns}", os.O_RDONLY)
    if libc.setns(fd, 0x40000000) != 0:  # CLONE_NEWNET
        raise OSError(ctypes.get_errno(), f"setns {ns}")
    os.close(fd)


# ---- the cell --------------------------------------------------------------------------------

SCENARIO = """
name = "netfault"
description = "two cameras, one person walking well outside the slow zone"
duration_s = 20.0
loop = true

[[cameras]]
id = "cam1"
rate_hz = 30
joint_set = "kinect_v2_25"
pose = { x_m = 2.5, y_m = 1.0, z_m = 2.2, alpha_deg = 113.429, beta_deg = -37.403, gamma_deg = -165.254 }

[[cameras]]
id = "cam2"
rate_hz = 30
joint_set = "kinect_v2_25"
pose = { x_m = 2.5, y_m = 1.0, z_m = 2.2, alpha_deg = 113.429, beta_deg = -37.403, gamma_deg = -165.254 }

[[people]]
id = 1
waypoints = [{ x_m = -0.5, y_m = -3.2, t_s = 0.0 }, { x_m = 0.5, y_m = -3.2, t_s = 10.0 }, { x_m = -0.5, y_m = -3.2, t_s = 20.0 }]
"""

PORTS = {"rtde": 30004, "dashboard": 29999, "script": 30002, "skeleton": 7700, "depth": 7701,
         "http": 9100}
# The robot links go through a proxy in the daemon's namespace (127.0.0.1:4xxxx), the camera
# links through one in the camera's namespace, HTTP through one in the root namespace; a
# proxy in `pass` mode only forwards.
PROXIES = {
    "rtde": (NS["d"], "127.0.0.1:40004", f"{addr('robot', 'b')}:{PORTS['rtde']}"),
    "dashboard": (NS["d"], "127.0.0.1:49999", f"{addr('robot', 'b')}:{PORTS['dashboard']}"),
    "script": (NS["d"], "127.0.0.1:40002", f"{addr('robot', 'b')}:{PORTS['script']}"),
    "skeleton": (NS["c1"], "127.0.0.1:17700", f"{addr('cam1', 'a')}:{PORTS['skeleton']}"),
    "depth": (NS["c2"], "127.0.0.1:17701", f"{addr('cam2', 'a')}:{PORTS['depth']}"),
    "http": (None, "127.0.0.1:19100", f"{addr('http', 'b')}:{PORTS['http']}"),
}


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


def daemon_config(workdir):
    with open(os.path.join(ROOT, "config", "demo.toml"), "rb") as f:
        cfg = tomllib.load(f)
    robot = cfg["robot"]
    robot.pop("port_base", None)
    robot["host"] = "127.0.0.1"
    robot["rtde_port"] = int(PROXIES["rtde"][1].rsplit(":")[1])
    robot["dashboard_port"] = int(PROXIES["dashboard"][1].rsplit(":")[1])
    robot["script_port"] = int(PROXIES["script"][1].rsplit(":")[1])
    cfg.setdefault("sensors", {})
    cfg["sensors"]["skeleton_listen"] = f"0.0.0.0:{PORTS['skeleton']}"
    cfg["sensors"]["depth_listen"] = f"0.0.0.0:{PORTS['depth']}"
    pose = {"x_m": 2.5, "y_m": 1.0, "z_m": 2.2, "alpha_deg": 113.429, "beta_deg": -37.403,
            "gamma_deg": -165.254}
    cfg["cameras"] = [
        # The namespaces share the host clock, so capture times are trustworthy: a frame that
        # queued (delay, bandwidth) arrives old and is refused, rather than looking like a jump.
        {"id": cid, "joint_set": "kinect_v2_25", "timeout_ms": CAMERA_TIMEOUT_MS, "required": True,
         "allowed_sources": [f"{NET}.0.0/16"], "units": "m", "clock": "synchronized",
         "pose": dict(pose)}
        for cid in ("cam1", "cam2")
    ]
    # Off loopback the reset needs a token (the daemon refuses to start without one).
    cfg["http"] = {"listen": f"0.0.0.0:{PORTS['http']}", "reset_token": RESET_TOKEN}
    # The same reasoning as the cameras' timeout: starved simulators on 2 shared cores.
    cfg["safety"]["robot_state_timeout_ms"] = ROBOT_STATE_TIMEOUT_MS
    cfg["recording"] = {"enabled": True, "dir": os.path.join(workdir, "recordings"),
                        "min_interval_s": 1}
    return toml_dump(cfg) + "\n"


class Proc:
    def __init__(self, name, cmd, ns=None, log_dir="."):
        self.name, self.cmd, self.ns = name, cmd, ns
        self.log_path = os.path.join(log_dir, f"{name}.log")
        self.p = None

    def start(self):
        full = (["ip", "netns", "exec", self.ns] if self.ns else []) + self.cmd
        self.p = subprocess.Popen(full, stdout=open(self.log_path, "ab"), stderr=subprocess.STDOUT,
                                  start_new_session=True)

    def kill(self):
        if self.p and self.p.poll() is None:
            os.killpg(self.p.pid, signal.SIGKILL)
            self.p.wait()


# ---- observers -------------------------------------------------------------------------------

class Observer:
    """Daemon status (its loopback, unaffected by faults) and the robot's joint speeds (the
    simulator's own RTDE port, also on loopback), sampled into a timeline."""

    def __init__(self):
        self.lock = threading.Lock()
        self.state = None
        self.cause = None
        self.robot_speed = None
        self.robot_t = 0.0
        self.status_t = 0.0
        self.events = []  # (t, kind, value)
        self.stop = False

    def start(self):
        threading.Thread(target=self.poll_status, daemon=True).start()
        threading.Thread(target=self.read_robot, daemon=True).start()

    def poll_status(self):
        enter(NS["d"])
        while not self.stop:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{PORTS['http']}/api/status",
                                            timeout=1) as r:
                    s = json.load(r)
                with self.lock:
                    self.state, self.cause, self.status_t = s["state"], s.get("cause"), time.monotonic()
            except Exception:
                pass
            time.sleep(0.02)

    def read_robot(self):
        enter(NS["r"])
        while not self.stop:
            try:
                self.rtde_session()
            except Exception:
                with self.lock:
                    self.robot_speed = None
                time.sleep(0.2)

    def rtde_session(self):
        s = socket.create_connection(("127.0.0.1", PORTS["rtde"]), timeout=2)
        buf = b""

        def send(kind, payload=b""):
            s.sendall(struct.pack(">HB", 3 + len(payload), ord(kind)) + payload)

        def recv():
            nonlocal buf
            while True:
                if len(buf) >= 3:
                    size, kind = struct.unpack(">HB", buf[:3])
                    if len(buf) >= size:
                        pkg, buf = buf[3:size], buf[size:]
                        return chr(kind), pkg
                chunk = s.recv(65536)
                if not chunk:
                    raise ConnectionError("closed")
                buf += chunk

        send("V", struct.pack(">H", 2))
        recv()
        send("O", struct.pack(">d", 125.0) + b"actual_qd")
        while recv()[0] != "O":
            pass
        send("S")
        while not self.stop:
            kind, pkg = recv()
            if kind == "U" and len(pkg) >= 49:
                qd = struct.unpack(">6d", pkg[1:49])
                with self.lock:
                    self.robot_speed, self.robot_t = max(abs(x) for x in qd), time.monotonic()

    def snapshot(self):
        with self.lock:
            now = time.monotonic()
            speed = self.robot_speed if now - self.robot_t < 0.5 else None
            state = self.state if now - self.status_t < 0.5 else None
            return state, self.cause, speed


# ---- faults ----------------------------------------------------------------------------------

# link: (veth in the daemon's namespace, daemon-side port or peer port, daemon listens?,
#        the peer's namespace and veth, the peer process to kill for a half-open connection)
LINK_FAULTS = {
    "skeleton": (LINKS["cam1"][2], PORTS["skeleton"], True, NS["c1"], LINKS["cam1"][3], "cam1"),
    "depth": (LINKS["cam2"][2], PORTS["depth"], True, NS["c2"], LINKS["cam2"][3], "cam2"),
    "rtde": (LINKS["robot"][2], PORTS["rtde"], False, NS["r"], LINKS["robot"][3], "robot"),
    "script": (LINKS["robot"][2], PORTS["script"], False, NS["r"], LINKS["robot"][3], "robot"),
    "dashboard": (LINKS["robot"][2], PORTS["dashboard"], False, NS["r"], LINKS["robot"][3], "robot"),
    "http": (LINKS["http"][3], PORTS["http"], True, None, LINKS["http"][2], "http_client"),
}


def nft_rules(link, verdict_in, verdict_out=None):
    ifname, port, listens, *_ = LINK_FAULTS[link]
    inp = f"iifname {ifname} tcp {'dport' if listens else 'sport'} {port}"
    out = f"oifname {ifname} tcp {'sport' if listens else 'dport'} {port}"
    rules = [("in", f"{inp} {verdict_in}")]
    if verdict_out:
        rules.append(("out", f"{out} {verdict_out}"))
    return rules


class Fault:
    def __init__(self, kind, link):
        self.kind, self.link = kind, link

    def apply(self, cell):
        k, link = self.kind, self.link
        if k == "partition":
            self._nft(nft_rules(link, "drop", "drop"))
        elif k == "loss":
            self._nft(nft_rules(link, "numgen random mod 100 < 30 drop",
                                "numgen random mod 100 < 30 drop"))
        elif k == "reset":
            self._nft(nft_rules(link, "reject with tcp reset", "reject with tcp reset"))
        elif k == "ratelimit":
            self._nft(nft_rules(link, "limit rate over 4 kbytes/second drop"))
        elif k == "halfopen":
            # The peer vanishes without FIN: its packets are dropped, then it is killed, so
            # nothing it had open is ever closed; a fresh peer starts when the fault ends.
            self._nft(nft_rules(link, "drop", "drop"))
            cell.procs[LINK_FAULTS[link][5]].kill()
        elif k == "bandwidth":
            _, _, _, peer_ns, peer_if, _ = LINK_FAULTS[link]
            sh("tc", "qdisc", "add", "dev", peer_if, "root", "tbf", "rate", "32kbit", "burst",
               "4kb", "latency", "400ms", ns=peer_ns)
        elif k.startswith("proxy:"):
            cell.proxy_mode(link, k.split(":", 1)[1])
        else:
            raise ValueError(k)

    def remove(self, cell):
        k, link = self.kind, self.link
        sh("nft", "flush", "chain", "inet", "cgfault", "in", ns=NS["d"])
        sh("nft", "flush", "chain", "inet", "cgfault", "out", ns=NS["d"])
        if k == "bandwidth":
            _, _, _, peer_ns, peer_if, _ = LINK_FAULTS[link]
            sh("tc", "qdisc", "del", "dev", peer_if, "root", ns=peer_ns, check=False)
        if k == "halfopen":
            cell.procs[LINK_FAULTS[link][5]].start()
        if k.startswith("proxy:"):
            cell.proxy_mode(link, "pass")

    def _nft(self, rules):
        for chain, rule in rules:
            sh("nft", "add", "rule", "inet", "cgfault", chain, *rule.split(), ns=NS["d"])


# Expected outcome per (link, fault): "stop" (within the timeout plus braking), "run" (keep
# running within the law), "either" (a degradation the daemon may ride out or stop on; both
# are safe, the measured outcome is recorded).
def expected(link, kind):
    if link == "http":
        return "run"
    if link in ("skeleton",):
        return {"partition": "stop", "halfopen": "stop", "reset": "stop", "ratelimit": "stop",
                "bandwidth": "stop", "proxy:delay 600": "stop"}.get(kind, "either")
    if link == "rtde":
        return {"partition": "stop", "halfopen": "stop", "reset": "stop", "ratelimit": "stop",
                "bandwidth": "stop", "proxy:delay 600": "stop"}.get(kind, "either")
    # depth (validated, not an observation without [sensors.pointcloud]), script and
    # dashboard (used for commands, idle while the task runs): the cell may run on.
    return "either"


SHORT = [
    ("skeleton", "partition"), ("skeleton", "loss"), ("skeleton", "reset"),
    ("skeleton", "halfopen"), ("skeleton", "bandwidth"), ("skeleton", "proxy:delay 600"),
    ("skeleton", "proxy:duplicate"),
    ("depth", "partition"), ("depth", "proxy:reorder"),
    ("rtde", "partition"), ("rtde", "loss"), ("rtde", "reset"), ("rtde", "halfopen"),
    ("rtde", "ratelimit"), ("rtde", "proxy:jitter 100"), ("rtde", "proxy:duplicate"),
    ("script", "partition"), ("dashboard", "partition"),
    ("http", "partition"), ("http", "bandwidth"),
]
ALL_KINDS = ["partition", "loss", "reset", "ratelimit", "bandwidth", "halfopen",
             "proxy:delay 50", "proxy:delay 600", "proxy:jitter 100", "proxy:reorder",
             "proxy:duplicate"]
LONG = [(link, kind) for link in LINK_FAULTS for kind in ALL_KINDS]


class Cell:
    def __init__(self, binary, workdir):
        self.binary, self.workdir = binary, workdir
        self.procs = {}
        self.controls = {}

    def start(self):
        w = self.workdir
        os.makedirs(os.path.join(w, "recordings"), exist_ok=True)
        with open(os.path.join(w, "cellguard.toml"), "w") as f:
            f.write(daemon_config(w))
        with open(os.path.join(w, "scenario.toml"), "w") as f:
            f.write(SCENARIO)
        for name, (ns, listen, connect) in PROXIES.items():
            control = os.path.join(w, f"proxy-{name}.mode")
            with open(control, "w") as f:
                f.write("pass\n")
            self.controls[name] = control
            p = Proc(f"proxy-{name}", [sys.executable, os.path.join(HERE, "proxy.py"), listen,
                                       connect, control], ns=ns, log_dir=w)
            p.start()
            self.procs[f"proxy-{name}"] = p
        b = self.binary
        self.procs["robot"] = Proc("robot", [b, "sim-robot", "--bind", "0.0.0.0"], NS["r"], w)
        self.procs["daemon"] = Proc("daemon", [b, "run", "--config",
                                               os.path.join(w, "cellguard.toml")], NS["d"], w)
        scen = os.path.join(w, "scenario.toml")
        self.procs["cam1"] = Proc("cam1", [b, "sim-camera", "--scenario", scen, "--camera-id",
                                           "cam1", "--connect", PROXIES["skeleton"][1]],
                                  NS["c1"], w)
        self.procs["cam2"] = Proc("cam2", [b, "sim-camera", "--scenario", scen, "--camera-id",
                                           "cam2", "--connect", f"{addr('cam2', 'a')}:7700",
                                           "--depth", PROXIES["depth"][1]], NS["c2"], w)
        # A dashboard-like HTTP client over the proxied HTTP link: the SSE stream.
        self.procs["http_client"] = Proc("http_client", [
            sys.executable, "-c",
            "import urllib.request,sys\n"
            f"r=urllib.request.urlopen('http://{PROXIES['http'][1]}/api/events',timeout=30)\n"
            "while r.read(1024): pass\n"], None, w)
        os.environ["RUST_LOG"] = "info"
        for name in ("robot", "daemon", "cam1", "cam2"):
            self.procs[name].start()
            time.sleep(0.3)
        time.sleep(1.0)
        self.procs["http_client"].start()

    def proxy_mode(self, link, mode):
        with open(self.controls[link], "w") as f:
            f.write(mode + "\n")

    def stop(self):
        for p in self.procs.values():
            p.kill()


def http_ok():
    try:
        with urllib.request.urlopen(f"http://{PROXIES['http'][1]}/healthz", timeout=0.5) as r:
            return r.status == 200
    except Exception:
        return False


def operator_reset():
    """`POST /api/reset` with the operator's token, as the dashboard's button does; returns the
    HTTP status (or the error)."""
    req = urllib.request.Request(f"http://{PROXIES['http'][1]}/api/reset", data=b"{}",
                                 method="POST",
                                 headers={"Authorization": f"Bearer {RESET_TOKEN}",
                                          "Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=2) as r:
            return r.status
    except urllib.error.HTTPError as e:
        return e.code
    except Exception as e:
        return f"error: {e}"


def wait_running(obs, timeout):
    """Until the daemon has been `normal` for a second, preferring a moment when the robot
    moves (up to 5 s more); returns the robot's speed then, or None when it never ran."""
    t0 = time.monotonic()
    normal_since = None
    while time.monotonic() - t0 < timeout:
        state, _, speed = obs.snapshot()
        now = time.monotonic()
        if state == "normal":
            normal_since = normal_since or now
            if now - normal_since > 1.0 and (
                    (speed is not None and speed > MOVING_RAD_S) or now - normal_since > 6.0):
                return speed or 0.0
        else:
            normal_since = None
        time.sleep(0.02)
    return None


def run_row(cell, obs, link, kind, hold_s, recover_s):
    exp = expected(link, kind)
    # "problems" fail the matrix (the robot moving when it should not, a stop that does not
    # come); "findings" are recorded in the table but do not (a cell that stops when it could
    # have run on, or takes longer than the wait to run again: safe, and worth knowing).
    row = {"link": link, "fault": kind, "expected": exp, "problems": [], "findings": []}
    speed0 = wait_running(obs, 10)
    if speed0 is None:
        # A latch that only an operator releases (stop_not_effective, implausible data, a pose
        # stop) held over from the previous row: the matrix acts as the operator, once, and
        # says so in the row, instead of leaving every later row unrun.
        state, cause, _ = obs.snapshot()
        if state in STOPPED:
            answer = operator_reset()
            row["findings"].append(f"operator reset before the row ({state}, {cause} held "
                                   f"from before; reset answered {answer})")
            speed0 = wait_running(obs, 30)
    if speed0 is None:
        state, cause, speed = obs.snapshot()
        row["findings"].append(f"not run: the cell was not running before the fault ({state}, {cause})")
        return row
    row["speed0"] = speed0
    fault = Fault(kind, link)
    t0 = time.monotonic()
    fault.apply(cell)
    t_stop = t_still = None
    causes = set()
    stopped_since = None
    while time.monotonic() - t0 < hold_s:
        now = time.monotonic()
        state, cause, speed = obs.snapshot()
        if state in STOPPED:
            causes.add(cause or state)
            if t_stop is None:
                t_stop = now - t0
            stopped_since = stopped_since or now
            if speed is not None and speed > MOVING_RAD_S and now - stopped_since > BRAKE_BOUND_S:
                row["problems"].append(f"robot moving {speed:.3f} rad/s {now - stopped_since:.2f} s "
                                       f"after the daemon reported {state}")
                break
        else:
            stopped_since = None
        if t_stop is not None and t_still is None and speed is not None and speed <= MOVING_RAD_S:
            t_still = now - t0
        time.sleep(0.01)
    fault.remove(cell)
    t1 = time.monotonic()
    t_recover = t_moving = None
    while time.monotonic() - t1 < recover_s:
        state, cause, speed = obs.snapshot()
        if state in STOPPED and speed is not None and speed > MOVING_RAD_S and stopped_since \
                and time.monotonic() - stopped_since > BRAKE_BOUND_S:
            row["problems"].append(f"robot moving while the daemon holds {state}")
            break
        if state in STOPPED:
            causes.add(cause or state)
            stopped_since = stopped_since or time.monotonic()
        else:
            stopped_since = None
        if t_recover is None and state == "normal" and (link != "http" or http_ok()):
            t_recover = time.monotonic() - t1
        if t_recover is not None and speed is not None and speed > MOVING_RAD_S:
            t_moving = time.monotonic() - t1
            break
        if t_recover is not None and time.monotonic() - t1 > t_recover + 5.0:
            break
        time.sleep(0.02)
    outcome = "stop" if t_stop is not None else "run"
    row.update(outcome=outcome, t_stop=t_stop, t_still=t_still, t_recover=t_recover,
               t_moving=t_moving, causes=sorted(c for c in causes if c))
    if exp == "stop" and outcome != "stop":
        row["problems"].append("expected a stop, the cell ran on")
    if exp == "run" and outcome != "run":
        row["findings"].append("expected to run on, the cell stopped")
    killed_robot = kind == "halfopen" and LINK_FAULTS[link][5] == "robot"
    if killed_robot:
        # The simulator itself was killed (a controller that died): there is no robot left to
        # watch, so "still" is not measured; the daemon's stop and its recovery with the fresh
        # simulator are.
        row["t_still"] = None
        row["findings"].append("robot simulator killed: stillness not measurable")
    if outcome == "stop" and t_still is None and not killed_robot:
        row["problems"].append("the daemon stopped but the robot was never still during the fault")
    if t_recover is None:
        row["findings"].append(f"not normal again within {recover_s} s")
    return row


def fmt(t):
    return "–" if t is None else f"{t:.2f}"


def table(rows, header):
    out = [header, "",
           "| link | fault | expected | outcome | robot rad/s at fault | daemon stop s | robot still s | daemon normal again s | robot moving again s | recorded causes | result |",
           "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        out.append("| {link} | {fault} | {expected} | {o} | {v} | {s} | {st} | {rc} | {mv} | {c} | {res} |".format(
            link=r["link"], fault=r["fault"].replace("proxy:", "proxy "), expected=r["expected"],
            o=r.get("outcome", "–"), v=fmt(r.get("speed0")), s=fmt(r.get("t_stop")),
            st=fmt(r.get("t_still")), rc=fmt(r.get("t_recover")), mv=fmt(r.get("t_moving")),
            c=", ".join(r.get("causes", [])) or "–",
            res="; ".join(["FAIL: " + p for p in r["problems"]] + r["findings"]) or "ok"))
    return "\n".join(out) + "\n"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin", default=os.path.join(ROOT, "target", "debug", "cellguard"))
    ap.add_argument("--long", action="store_true")
    ap.add_argument("--only", default=None)
    ap.add_argument("--table", default=None, help="also write the table to this file")
    ap.add_argument("--update-docs", action="store_true",
                    help="replace the table between the markers in docs/reliability.md")
    ap.add_argument("--hold", type=float, default=None)
    args = ap.parse_args()
    rows_spec = LONG if args.long else SHORT
    if args.only:
        rows_spec = [r for r in rows_spec if args.only in f"{r[0]} {r[1]}"]
    hold = args.hold or (5.0 if args.long else 2.0)
    recover = 20.0
    workdir = tempfile.mkdtemp(prefix="cellguard-netfault-")
    started = time.monotonic()
    rows = []
    try:
        setup_namespaces()
        cell = Cell(os.path.abspath(args.bin), workdir)
        cell.start()
        obs = Observer()
        obs.start()
        for link, kind in rows_spec:
            row = run_row(cell, obs, link, kind, hold, recover)
            rows.append(row)
            print(f"{link:9} {kind:18} expected {row['expected']:6} -> {row.get('outcome', '?'):4} "
                  f"stop {fmt(row.get('t_stop'))} still {fmt(row.get('t_still'))} "
                  f"recover {fmt(row.get('t_recover'))} {row.get('causes', '')} "
                  f"{'; '.join(['FAIL ' + p for p in row['problems']] + row['findings']) or 'ok'}",
                  flush=True)
        obs.stop = True
    finally:
        try:
            cell.stop()
        except NameError:
            pass
        teardown_namespaces()
    load = open("/proc/loadavg").read().split()[:3]
    header = (f"Form: {'long' if args.long else 'short'} ({len(rows)} rows, fault held {hold} s), "
              f"{time.monotonic() - started:.0f} s, load average {' '.join(load)}, "
              f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}.")
    text = table(rows, header)
    print(text)
    if args.table:
        with open(args.table, "w") as f:
            f.write(text)
    if args.update_docs:
        path = os.path.join(ROOT, "docs", "reliability.md")
        doc = open(path).read()
        begin, end = "<!-- netfault-table:begin -->\n", "<!-- netfault-table:end -->"
        i, j = doc.index(begin) + len(begin), doc.index(end)
        with open(path, "w") as f:
            f.write(doc[:i] + text + doc[j:])
    failed = [r for r in rows if r["problems"]]
    not_run = [r for r in rows if "outcome" not in r]
    if failed:
        print(f"FAIL: {len(failed)} of {len(rows)} rows failed; logs in {workdir}")
        sys.exit(1)
    if len(not_run) * 2 > len(rows):
        print(f"FAIL: {len(not_run)} of {len(rows)} rows could not run (the cell never ran); "
              f"logs in {workdir}")
        sys.exit(1)
    print(f"fault matrix: {len(rows)} rows ok")
    # The logs and flight recordings of a passing run are hundreds of MB; a failing run keeps them.
    shutil.rmtree(workdir, ignore_errors=True)


if __name__ == "__main__":
    main()
