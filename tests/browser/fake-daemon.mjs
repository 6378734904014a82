// A stand-in for cellguard's HTTP side, for developing the dashboard and for the edge cases the
// real demo does not produce on demand (null fields, malformed messages, a hung stream).
// It serves the dashboard files at the daemon's routes and streams synthetic /api/status
// snapshots in the agreed shape (HELPERS.md) over SSE. It is not a model of the safety core.
//
//   node tests/browser/fake-daemon.mjs [--port N] [--token T] [--hz 20]
//
// Test controls (not part of cellguard's API): POST /_fake/mode?m=normal|nulls|garbage,
// POST /_fake/pause (keep streams open, send nothing), POST /_fake/resume, POST /_fake/drop
// (close every stream). Prints `listening http://127.0.0.1:PORT/` once ready.
import http from 'node:http';
import fs from 'node:fs';
import path from 'node:path';
import { fileURLToPath } from 'node:url';

const here = path.dirname(fileURLToPath(import.meta.url));
const assets = path.resolve(here, '../../src/dashboard');
const args = process.argv.slice(2);
const opt = (name, dflt) => {
  const i = args.indexOf('--' + name);
  return i >= 0 && i + 1 < args.length ? args[i + 1] : dflt;
};
const port = Number(opt('port', '0'));
const token = opt('token', '');
const hz = Number(opt('hz', '20'));

const ROUTES = {
  '/': ['index.html', 'text/html; charset=utf-8'],
  '/app.js': ['app.js', 'text/javascript; charset=utf-8'],
  '/style.css': ['style.css', 'text/css; charset=utf-8'],
  '/vendor/uplot.iife.min.js': ['uplot.iife.min.js', 'text/javascript; charset=utf-8'],
  '/vendor/uplot.min.css': ['uplot.min.css', 'text/css; charset=utf-8'],
};

const t0 = Date.now();
let mode = 'normal';
let paused = false;
let state = 'startup';
let cause = 'waiting for inputs';
let sinceMs = 0;
let latched = false;
const events = [];
const streams = new Set();

const STOP = 1.3;
const SLOW = 1.8;

// A person standing at (x, y), Kinect v2 25 joints, optionally with the right hand raised.
function person(x, y, handUp) {
  const j = [
    [0, 0, 1.0], [0, 0, 1.25], [0, 0, 1.5], [0, 0, 1.65],
    [-0.2, 0, 1.45], [-0.25, 0, 1.2], [-0.27, 0, 0.98], [-0.27, 0, 0.9],
    [0.2, 0, 1.45], [0.25, 0, 1.2], [0.27, 0, 0.98], [0.27, 0, 0.9],
    [-0.1, 0, 0.95], [-0.1, 0, 0.5], [-0.1, 0, 0.08], [-0.1, 0.1, 0.02],
    [0.1, 0, 0.95], [0.1, 0, 0.5], [0.1, 0, 0.08], [0.1, 0.1, 0.02],
    [0, 0, 1.42], [-0.27, 0, 0.83], [-0.24, 0.03, 0.9], [0.27, 0, 0.83], [0.24, 0.03, 0.9],
  ];
  if (handUp) {
    j[9] = [0.25, 0, 1.7]; j[10] = [0.27, 0, 1.9]; j[11] = [0.27, 0, 1.97]; j[23] = [0.27, 0, 2.05]; j[24] = [0.24, 0.03, 1.95];
  }
  return j.map((p, i) => [p[0] + x, p[1] + y, p[2], i === 22 ? 0.3 : 0.9]);
}

// The same standing person in the Azure Kinect (k4abt) 32-joint order, facing -y.
function personK4abt(x, y) {
  const k = person(x, y, false).map((j) => j.slice(0, 3));
  const mid = (a, b) => [(a[0] + b[0]) / 2, (a[1] + b[1]) / 2, (a[2] + b[2]) / 2];
  const head = k[3];
  const off = (dx, dy, dz) => [head[0] + dx, head[1] + dy, head[2] + dz];
  const j = [
    k[0], k[1], k[20], k[2], mid(k[20], k[4]), k[4], k[5], k[6], k[7], k[21], k[22],
    mid(k[20], k[8]), k[8], k[9], k[10], k[11], k[23], k[24],
    k[12], k[13], k[14], k[15], k[16], k[17], k[18], k[19],
    head, off(0, -0.1, -0.02), off(-0.035, -0.08, 0.02), off(-0.08, 0, 0), off(0.035, -0.08, 0.02), off(0.08, 0, 0),
  ];
  return j.map((p) => [p[0], p[1], p[2], 0.8]);
}

function capsules(t) {
  const a1 = 0.6 * Math.sin(t * 0.8);
  const shoulder = [0, 0, 0.128];
  const elbow = [0.612 * Math.cos(a1), 0.612 * Math.sin(a1), 0.128 + 0.3];
  const wrist = [elbow[0] + 0.57 * Math.cos(a1 + 0.4), elbow[1] + 0.57 * Math.sin(a1 + 0.4), 0.6];
  return [
    { link: 'base', a: [0, 0, 0], b: shoulder, radius: 0.09 },
    { link: 'upper_arm', a: shoulder, b: elbow, radius: 0.07 },
    { link: 'forearm', a: elbow, b: wrist, radius: 0.06 },
    { link: 'tool', a: wrist, b: [wrist[0], wrist[1], wrist[2] - 0.15], radius: 0.05 },
  ];
}

function segDist(p, a, b) {
  const ab = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
  const ap = [p[0] - a[0], p[1] - a[1], p[2] - a[2]];
  const l2 = ab[0] ** 2 + ab[1] ** 2 + ab[2] ** 2;
  const k = l2 > 0 ? Math.max(0, Math.min(1, (ap[0] * ab[0] + ap[1] * ab[1] + ap[2] * ab[2]) / l2)) : 0;
  const q = [a[0] + ab[0] * k, a[1] + ab[1] * k, a[2] + ab[2] * k];
  return [Math.hypot(p[0] - q[0], p[1] - q[1], p[2] - q[2]), q];
}

function setState(next, why, nowMs) {
  if (next === state) return false;
  state = next;
  cause = why;
  sinceMs = nowMs;
  events.push({ t_ms: nowMs, state, cause });
  if (events.length > 50) events.shift();
  return true;
}

function snapshot() {
  const nowMs = Date.now() - t0;
  const t = nowMs / 1000;
  const caps = capsules(t);
  // 24 s loop: absent 3 s, walk in from y = 4 m to 0.9 m, raise a hand, walk out.
  const ph = t % 24;
  let body = null;
  let handUp = false;
  if (ph >= 3 && ph < 11) body = [0.3, 4 - (3.1 * (ph - 3)) / 8];
  else if (ph >= 11 && ph < 15) { body = [0.3, 0.9]; handUp = ph >= 12 && ph < 13.5; }
  else if (ph >= 15 && ph < 22) body = [0.3, 0.9 + (3.1 * (ph - 15)) / 7];
  const bodies = body ? [{ camera: 'cam0', id: 1, joint_set: 'kinect_v2_25', joints: person(body[0], body[1], handUp) }] : [];
  // A second person, seen by the second camera, standing off to the side the whole time.
  bodies.push({ camera: 'cam1', id: 7, joint_set: 'k4abt_32', joints: personK4abt(-2.2, 1.6) });
  let closest = null;
  for (const b of bodies) {
    b.joints.forEach((jp, i) => {
      for (const c of caps) {
        const [d, q] = segDist(jp, c.a, c.b);
        const dist = Math.max(0, d - c.radius - 0.1);
        if (!closest || dist < closest.distance_m) closest = { link: c.link, body_id: b.id, part: 'joint_' + i, robot_point: q, human_point: jp.slice(0, 3), distance_m: dist };
      }
    });
  }
  const sep = closest ? closest.distance_m : null;
  let changed = false;
  if (startupDone(t)) {
    if (!handUp && latched && ph >= 22) latched = false;
    if (handUp) { latched = true; changed = setState('pose_stop', 'hand raised by person 1', nowMs); }
    else if (latched) { /* waits for a reset; released when the person leaves, to keep the loop going */ }
    else if (sep !== null && sep < STOP) changed = setState('monitored_stop', 'person 1 within stop distance', nowMs);
    else if (sep !== null && sep < SLOW) changed = setState('reduced_speed', 'person 1 within slow distance', nowMs);
    else changed = setState('normal', null, nowMs);
  }
  const speed = state === 'normal' ? 1 : state === 'reduced_speed' ? 0.1 + (0.9 * (sep - STOP)) / (SLOW - STOP) : 0;
  const s = {
    state, cause, since_ms: sinceMs, now_ms: nowMs,
    speed_fraction: speed,
    min_separation_m: sep,
    protective_separation_m: 0.9 + 0.6 * speed,
    closest,
    cameras: [
      { id: 'cam0', required: true, connected: true, fresh: true, age_ms: 20 + (nowMs % 17), bodies: body ? 1 : 0, fps: 30, rejects_total: 3 },
      { id: 'cam1', required: false, connected: true, fresh: true, age_ms: 35 + (nowMs % 23), bodies: 1, fps: 15, rejects_total: 0 },
    ],
    robot: {
      connected: true, q: [Math.sin(t * 0.8) * 0.6, -1.2, 1.1, -1.5, -1.57, 0], tcp_pose: [0.8, 0.2, 0.6, 0, 3.14, 0],
      speed_scaling: Math.max(0, speed - 0.02), target_speed_fraction: Math.max(0.01, speed), robot_mode: 7, safety_mode: 1, runtime_state: 2,
    },
    config: { sha256: 'f00dfeedcafe0123456789abcdef', loaded_at: new Date(t0).toISOString() },
    geometry: {
      robot_capsules: caps,
      bodies,
      cameras: [
        { id: 'cam0', position: [0.3, 4.8, 1.9], forward: [0, -0.944, -0.330], fov_deg: [70.6, 60] },
        { id: 'cam1', position: [-3.5, -1.5, 2.2], forward: [0.8, 0.5, -0.33], fov_deg: [90, 59] },
      ],
    },
    zones: { law: 'zones', stop_distance_m: STOP, slow_distance_m: SLOW, resume_hysteresis_m: 0.1 },
    events: events.slice(),
    // A person cam0's tracker lost beside the robot, held as a ghost (its reach grows at
    // 1.6 m/s from the loss, restarting every 4 s).
    ghosts: [{ camera: 'cam0', body_id: 3, last_position: [1.2, -0.9, 0.9], lost_ms: nowMs % 4000, reach_m: 1.6 * (nowMs % 4000) / 1000 }],
  };
  if (mode === 'nulls') {
    s.min_separation_m = null;
    s.closest = null;
    s.cause = null;
    s.protective_separation_m = null;
    s.since_ms = null;
    delete s.geometry;
    delete s.zones;
    s.ghosts = [null, { camera: 'cam0', body_id: 4, last_position: null, reach_m: 'x' }];
    s.robot = { connected: false, speed_scaling: null };
    s.events = [{ t_ms: null, state: 'fault' }, null, 7];
  }
  return { s, changed };
}

function startupDone(t) { return t > 1; }

function send(res, ev, data) {
  res.write((ev ? 'event: ' + ev + '\n' : '') + 'data: ' + data + '\n\n');
}

setInterval(() => {
  const { s, changed } = snapshot();
  if (paused) return;
  for (const res of streams) {
    if (mode === 'garbage') { send(res, null, '{"state": oops'); send(res, null, '[1,2]'); continue; }
    // Like cellguard: a named `state` event with just the change, then the full snapshot.
    if (changed) send(res, 'state', JSON.stringify({ t_ms: s.since_ms, state: s.state, cause: s.cause }));
    send(res, null, JSON.stringify(s));
  }
}, 1000 / hz);

const server = http.createServer((req, res) => {
  const url = new URL(req.url, 'http://x');
  if (req.method === 'GET' && ROUTES[url.pathname]) {
    const [file, type] = ROUTES[url.pathname];
    res.writeHead(200, { 'content-type': type, 'cache-control': 'no-cache' });
    res.end(fs.readFileSync(path.join(assets, file)));
  } else if (req.method === 'GET' && url.pathname === '/api/status') {
    res.writeHead(200, { 'content-type': 'application/json' });
    res.end(JSON.stringify(snapshot().s));
  } else if (req.method === 'GET' && url.pathname === '/api/events') {
    res.writeHead(200, { 'content-type': 'text/event-stream', 'cache-control': 'no-cache', connection: 'keep-alive' });
    res.write(': hello\n\n');
    streams.add(res);
    req.on('close', () => streams.delete(res));
  } else if (req.method === 'POST' && url.pathname === '/api/reset') {
    // The same browser-side checks as cellguard (src/tasks/http.rs), so the dashboard test
    // fails if the page stops sending them.
    const ctype = (req.headers['content-type'] || '').split(';')[0].trim().toLowerCase();
    const origin = req.headers.origin;
    if (ctype !== 'application/json' || (origin !== undefined && origin.replace(/^https?:\/\//, '') !== req.headers.host)) {
      res.writeHead(403, { 'content-type': 'application/json' });
      res.end('{"accepted":false,"error":"cross-origin or not application/json"}');
      return;
    }
    if (token && req.headers.authorization !== 'Bearer ' + token) {
      res.writeHead(401, { 'content-type': 'application/json', 'www-authenticate': 'Bearer' });
      res.end('{"error":"unauthorized"}');
      return;
    }
    latched = false;
    res.writeHead(200, { 'content-type': 'application/json' });
    res.end(JSON.stringify({ accepted: true, state, cause, error: null }));
  } else if (req.method === 'POST' && url.pathname.startsWith('/_fake/')) {
    const what = url.pathname.slice(7);
    if (what === 'mode') mode = url.searchParams.get('m') || 'normal';
    else if (what === 'pause') paused = true;
    else if (what === 'resume') paused = false;
    else if (what === 'drop') { for (const r of streams) r.destroy(); streams.clear(); }
    res.writeHead(204);
    res.end();
  } else {
    res.writeHead(404);
    res.end('not found');
  }
});
server.listen(port, '127.0.0.1', () => {
  process.stdout.write('listening http://127.0.0.1:' + server.address().port + '/\n');
});
