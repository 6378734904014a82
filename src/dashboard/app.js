// cellguard live dashboard (served by cellguard at GET /, fed by GET /api/events).
//
// Design, in short (details in docs/dashboard.md):
// - Every SSE message is one /api/status snapshot. Messages are only parsed and appended to the
//   plot history; drawing happens on requestAnimationFrame with the latest snapshot, so a fast
//   stream or a slow device coalesces instead of falling behind.
// - Fail safe in the UI too: no message for STALE_MS (or a lost connection) turns the state
//   block grey and hatched and dims the cell views; stale data is never shown green.
// - EventSource reconnects by itself; a watchdog also reconnects when an open stream goes
//   silent (a hung daemon), and a banner says so.
// - Every field may be missing or null; null separation means "nobody seen", not 0.
'use strict';

(function () {
  const STALE_MS = 1000; // data older than this is shown as stale
  const SILENT_RECONNECT_MS = 3000; // an open stream that is silent this long is reopened
  const KEEP_S = 60; // longest selectable plot window
  const PLOT_MIN_INTERVAL_MS = 50; // plot redraws at most 20 Hz; text and views every frame
  const TOKEN_KEY = 'cellguard.token';
  const CAMERA_RANGE_M = 4.5; // drawn depth of a camera's field of view (Kinect v2 max range)

  // Skeleton bone lists (pairs of joint indices) per joint set, product spec §4.
  // Kinect v2 JointType 0..24: SpineBase 0, SpineMid 1, Neck 2, Head 3, ShoulderLeft 4,
  // ElbowLeft 5, WristLeft 6, HandLeft 7, ShoulderRight 8, ElbowRight 9, WristRight 10,
  // HandRight 11, HipLeft 12, KneeLeft 13, AnkleLeft 14, FootLeft 15, HipRight 16, KneeRight 17,
  // AnkleRight 18, FootRight 19, SpineShoulder 20, HandTipLeft 21, ThumbLeft 22,
  // HandTipRight 23, ThumbRight 24.
  const KINECT_V2_BONES = [
    [0, 1], [1, 20], [20, 2], [2, 3],
    [20, 4], [4, 5], [5, 6], [6, 7], [7, 21], [6, 22],
    [20, 8], [8, 9], [9, 10], [10, 11], [11, 23], [10, 24],
    [0, 12], [12, 13], [13, 14], [14, 15],
    [0, 16], [16, 17], [17, 18], [18, 19],
  ];
  // Azure Kinect body tracking (k4abt) 32 joints: the parent of each joint (PELVIS is the root).
  const K4ABT_PARENTS = [
    -1, 0, 1, 2, 2, 4, 5, 6, 7, 8, 7, 2, 11, 12, 13, 14,
    15, 14, 0, 18, 19, 20, 0, 22, 23, 24, 3, 26, 26, 26, 26, 26,
  ];
  const K4ABT_BONES = K4ABT_PARENTS.map((p, i) => [p, i]).filter((b) => b[0] >= 0);
  // MediaPipe Pose 33 (PoseLandmark order) and COCO 17: the bones of the daemon's human model
  // (src/geometry/human.rs), which has no spine for these sets: the shoulder-hip outline.
  const MEDIAPIPE_BONES = [
    [11, 12], [23, 24], [11, 23], [12, 24], [11, 7], [12, 8], [7, 8], [0, 7], [0, 8],
    [11, 13], [13, 15], [15, 17], [15, 19], [15, 21], [17, 19],
    [12, 14], [14, 16], [16, 18], [16, 20], [16, 22], [18, 20],
    [23, 25], [25, 27], [27, 29], [29, 31], [27, 31],
    [24, 26], [26, 28], [28, 30], [30, 32], [28, 32],
  ];
  const COCO_BONES = [
    [5, 6], [11, 12], [5, 11], [6, 12], [5, 3], [6, 4], [3, 4], [0, 1], [0, 2], [1, 3], [2, 4],
    [5, 7], [7, 9], [6, 8], [8, 10], [11, 13], [13, 15], [12, 14], [14, 16],
  ];
  // The generic `points` set has no bones: its points are drawn as dots only.
  const BONES = {
    kinect_v2_25: KINECT_V2_BONES, k4abt_32: K4ABT_BONES,
    mediapipe_33: MEDIAPIPE_BONES, coco_17: COCO_BONES, points: [],
  };
  const BODY_COLOURS = ['#0969da', '#8250df', '#1b7c83', '#bc4c00', '#bf3989', '#116329'];

  const ROBOT_MODES = {
    '-1': 'NO_CONTROLLER', 0: 'DISCONNECTED', 1: 'CONFIRM_SAFETY', 2: 'BOOTING', 3: 'POWER_OFF',
    4: 'POWER_ON', 5: 'IDLE', 6: 'BACKDRIVE', 7: 'RUNNING', 8: 'UPDATING_FIRMWARE',
  };
  const SAFETY_MODES = {
    1: 'NORMAL', 2: 'REDUCED', 3: 'PROTECTIVE_STOP', 4: 'RECOVERY', 5: 'SAFEGUARD_STOP',
    6: 'SYSTEM_EMERGENCY_STOP', 7: 'ROBOT_EMERGENCY_STOP', 8: 'VIOLATION', 9: 'FAULT',
    10: 'VALIDATE_JOINT_ID', 11: 'UNDEFINED_SAFETY_MODE', 12: 'AUTOMATIC_MODE_SAFEGUARD_STOP',
    13: 'SYSTEM_THREE_POSITION_ENABLING_STOP',
  };
  const RUNTIME_STATES = { 0: 'STOPPING', 1: 'STOPPED', 2: 'PLAYING', 3: 'PAUSING', 4: 'PAUSED', 5: 'RESUMING' };

  const $ = (id) => document.getElementById(id);
  const el = {
    conn: $('conn'), config: $('config'), rate: $('rate'),
    banner: $('banner'), bannerTitle: $('banner-title'), bannerDetail: $('banner-detail'),
    stateCard: $('state-card'), state: $('state'), stateName: $('state-name'), cause: $('cause'), since: $('since'),
    speedFraction: $('speed-fraction'), speedScaling: $('speed-scaling'), minSep: $('min-sep'), protSep: $('prot-sep'),
    latches: $('latches'), latchList: $('latch-list'), ghosts: $('ghosts'), ghostList: $('ghost-list'),
    resetBtn: $('reset-btn'), tokenForm: $('token-form'), tokenInput: $('token-input'),
    tokenLabel: $('token-label'), tokenCancel: $('token-cancel'), resetResult: $('reset-result'),
    plot: $('plot'), topView: $('top-view'), sideView: $('side-view'), sideCaption: $('side-caption'),
    legendStop: $('legend-stop'), cameras: $('cameras').tBodies[0], robot: $('robot'), events: $('event-log'),
  };

  // ---- helpers ------------------------------------------------------------------------------

  const isNum = (v) => typeof v === 'number' && Number.isFinite(v);
  const isVec3 = (v) => Array.isArray(v) && v.length >= 3 && isNum(v[0]) && isNum(v[1]) && isNum(v[2]);
  const arr = (v) => (Array.isArray(v) ? v : []);
  const obj = (v) => (v !== null && typeof v === 'object' && !Array.isArray(v) ? v : {});
  const wallMs = () => performance.timeOrigin + performance.now();

  function esc(s) {
    return String(s).replace(/[&<>"']/g, (c) => ({ '&': '&amp;', '<': '&lt;', '>': '&gt;', '"': '&quot;', "'": '&#39;' })[c]);
  }
  function fmtMetres(v) { return isNum(v) ? v.toFixed(2) + ' m' : null; }
  function fmtPercent(v) { return isNum(v) ? Math.round(v * 100) + ' %' : null; }
  function fmtDuration(ms) {
    if (!isNum(ms) || ms < 0) return null;
    const s = ms / 1000;
    if (s < 60) return s.toFixed(1) + ' s';
    if (s < 3600) return Math.floor(s / 60) + ' min ' + Math.floor(s % 60) + ' s';
    return Math.floor(s / 3600) + ' h ' + Math.floor((s % 3600) / 60) + ' min';
  }
  function fmtClock(ms) {
    const d = new Date(ms);
    return d.toLocaleTimeString([], { hour12: false });
  }
  function stateLabel(state) { return String(state).replace(/_/g, ' '); }
  function setText(node, text) { if (node.textContent !== text) node.textContent = text; }
  function setHtml(node, html) { if (node._html !== html) { node._html = html; node.innerHTML = html; } }
  function setValue(node, text, noneText) {
    const none = text === null;
    setText(node, none ? noneText : text);
    node.classList.toggle('none', none);
  }

  // The daemon's clock at the snapshot (monotonic ms), when the snapshot carries it; `since_ms`
  // and event `t_ms` are on the same time line.
  function daemonNow(s) {
    for (const k of ['now_ms', 't_ms', 'uptime_ms']) if (isNum(s[k])) return s[k];
    return null;
  }

  // ---- state ----------------------------------------------------------------------------------

  let latest = null; // the newest valid snapshot
  let latestRx = 0; // performance.now() when it arrived
  let latestRxWall = 0; // wall clock when it arrived
  let everReceived = false;
  let connected = false;
  let es = null;
  let reconnectTimer = null;
  let reconnectDelay = 500;
  let dirty = true;
  let lastPlot = 0;
  let lastText = 0;
  let lastStale = null;
  let windowS = 30;
  let sidePlane = 'xz';
  const stats = { messages: 0, stateEvents: 0, malformed: 0, opens: 0, errors: 0, renders: 0, plotRenders: 0 };
  const rxTimes = []; // receive times of the last second, for the rate display
  let stateSeenAt = { state: null, at: 0 }; // fallback "since" when the daemon gives no clock
  const notes = []; // dashboard-side notes for the event log (connection lost/restored)

  // Plot history: x = wall-clock seconds at receipt.
  const hist = { t: [], sep: [], prot: [], stop: [], slow: [], speed: [], scaling: [] };
  let gapOpen = false;

  // ---- receiving --------------------------------------------------------------------------------

  function handleMessage(data, isStateEvent) {
    let s;
    try {
      s = JSON.parse(data);
    } catch (e) {
      stats.malformed++;
      return;
    }
    if (s === null || typeof s !== 'object' || Array.isArray(s) || typeof s.state !== 'string') {
      stats.malformed++;
      return;
    }
    if (isStateEvent) stats.stateEvents++;
    // A state event may carry only the state change; merge it into the last full snapshot so
    // the state shows at once, the next snapshot fills in the rest.
    // cellguard sends `event: state` as {t_ms, state, cause}: t_ms is when the state began.
    const partial = !('cameras' in s) && !('robot' in s) && !('geometry' in s);
    if (partial) {
      const change = { state: s.state, cause: s.cause ?? null };
      if (isNum(s.t_ms)) { change.since_ms = s.t_ms; change.now_ms = s.t_ms; }
      if (isNum(s.since_ms)) change.since_ms = s.since_ms;
      if (isNum(s.now_ms)) change.now_ms = s.now_ms;
      s = Object.assign({}, latest || {}, change);
    }
    stats.messages++;
    const now = performance.now();
    latest = s;
    latestRx = now;
    latestRxWall = wallMs();
    everReceived = true;
    rxTimes.push(now);
    if (s.state !== stateSeenAt.state) stateSeenAt = { state: s.state, at: latestRxWall };
    if (!partial) appendHistory(s, latestRxWall / 1000);
    dirty = true;
  }

  function appendHistory(s, t) {
    gapOpen = false;
    const z = obj(s.zones);
    const robot = obj(s.robot);
    hist.t.push(t);
    hist.sep.push(isNum(s.min_separation_m) ? s.min_separation_m : null);
    hist.prot.push(isNum(s.protective_separation_m) ? s.protective_separation_m : null);
    hist.stop.push(isNum(z.stop_distance_m) ? z.stop_distance_m : null);
    hist.slow.push(isNum(z.slow_distance_m) ? z.slow_distance_m : null);
    hist.speed.push(isNum(s.speed_fraction) ? s.speed_fraction : null);
    hist.scaling.push(isNum(robot.speed_scaling) ? robot.speed_scaling : null);
  }

  // A row of nulls: the plot's lines break across a time without data instead of bridging it.
  function appendGap(t) {
    if (!hist.t.length || gapOpen) return;
    gapOpen = true;
    for (const k of Object.keys(hist)) hist[k].push(k === 't' ? t : null);
  }

  function trimHistory(tNow) {
    const cut = tNow - KEEP_S - 1;
    let i = 0;
    while (i < hist.t.length && hist.t[i] < cut) i++;
    if (i > 0) for (const k of Object.keys(hist)) hist[k].splice(0, i);
  }

  function connect() {
    clearTimeout(reconnectTimer);
    if (es) es.close();
    es = new EventSource('api/events');
    es.onopen = () => {
      stats.opens++;
      reconnectDelay = 500;
      if (!connected && stats.opens > 1) note('connection restored');
      connected = true;
      dirty = true;
    };
    es.onmessage = (e) => handleMessage(e.data, false);
    es.addEventListener('state', (e) => handleMessage(e.data, true));
    es.addEventListener('status', (e) => handleMessage(e.data, false));
    es.onerror = () => {
      stats.errors++;
      if (connected) note('connection lost');
      connected = false;
      dirty = true;
      // CONNECTING: the browser retries by itself. CLOSED (an HTTP error or a wrong content
      // type): retry ourselves, with backoff.
      if (es.readyState === EventSource.CLOSED) scheduleReconnect();
    };
  }

  function scheduleReconnect() {
    clearTimeout(reconnectTimer);
    reconnectTimer = setTimeout(connect, reconnectDelay);
    reconnectDelay = Math.min(reconnectDelay * 2, 5000);
  }

  // A stream that stays open but silent (a hung daemon) is reopened.
  setInterval(() => {
    const now = performance.now();
    if (connected && everReceived && now - latestRx > SILENT_RECONNECT_MS) {
      note('stream silent, reconnecting');
      connected = false;
      connect();
    }
    if (isStale(now)) appendGap(wallMs() / 1000);
    dirty = true; // staleness and "ago" texts change with time alone
  }, 250);

  function note(text) {
    notes.push({ wall: wallMs(), text });
    if (notes.length > 10) notes.shift();
  }

  // ---- rendering --------------------------------------------------------------------------------

  function isStale(now) {
    return !connected || !latest || now - latestRx > STALE_MS;
  }

  function frame() {
    requestAnimationFrame(frame);
    if (!dirty) return;
    dirty = false;
    const now = performance.now();
    const stale = isStale(now);
    stats.renders++;
    while (rxTimes.length && rxTimes[0] < now - 1000) rxTimes.shift();
    renderHeader(stale, now);
    renderState(stale, now);
    renderViews(stale);
    if (now - lastText > 200 || stale !== lastStale) { // a change of staleness shows at once
      lastText = now;
      lastStale = stale;
      renderHealth(stale);
      renderEvents();
    }
    if (now - lastPlot > PLOT_MIN_INTERVAL_MS) {
      lastPlot = now;
      renderPlot();
    }
  }

  function renderHeader(stale, now) {
    const ok = connected && !stale;
    el.conn.className = 'pill ' + (ok ? 'pill-ok' : 'pill-bad');
    el.conn.dataset.conn = connected ? (stale ? 'stale' : 'live') : 'disconnected';
    setText(el.conn, connected ? (stale ? 'stale' : 'live') : 'disconnected');
    setText(el.rate, connected ? rxTimes.length + ' msg/s' : '');
    const cfg = obj(latest && latest.config);
    const sha = typeof cfg.sha256 === 'string' ? cfg.sha256.slice(0, 12) : '';
    setText(el.config, sha ? 'config ' + sha + (cfg.loaded_at ? ' · ' + cfg.loaded_at : '') : '');

    const ago = everReceived ? fmtDuration(now - latestRx) : null;
    if (!connected) {
      el.banner.hidden = false;
      el.banner.dataset.kind = 'disconnected';
      setText(el.bannerTitle, 'Disconnected from cellguard');
      setText(el.bannerDetail, 'reconnecting… ' + (ago ? 'last data ' + ago + ' ago; shown data is stale' : 'no data yet'));
    } else if (stale) {
      el.banner.hidden = false;
      el.banner.dataset.kind = 'stale';
      setText(el.bannerTitle, everReceived ? 'Data is stale' : 'Waiting for data');
      setText(el.bannerDetail, ago ? 'last status ' + ago + ' ago' : 'connected, no status yet');
    } else {
      el.banner.hidden = true;
      el.banner.dataset.kind = 'ok';
    }
  }

  function sinceMs(s) {
    const now = daemonNow(s);
    if (isNum(s.since_ms) && now !== null) return now - s.since_ms;
    if (isNum(s.since_ms) && s.since_ms > 1e12) return Date.now() - s.since_ms; // epoch ms
    return stateSeenAt.state === s.state ? wallMs() - stateSeenAt.at : null;
  }

  function renderState(stale, now) {
    const s = latest;
    const title = 'cellguard · ' + (!s ? 'no data' : stale ? 'STALE' : stateLabel(s.state));
    if (document.title !== title) document.title = title;
    el.state.dataset.stale = String(stale);
    el.stateCard.classList.toggle('stale-values', stale);
    if (!s) {
      el.state.dataset.state = 'none';
      setText(el.stateName, connected ? 'waiting for data' : 'disconnected');
      setText(el.cause, '');
      setText(el.since, '');
      for (const n of [el.speedFraction, el.speedScaling, el.minSep, el.protSep]) setValue(n, null, '–');
      return;
    }
    el.state.dataset.state = s.state;
    const age = fmtDuration(now - latestRx);
    setText(el.stateName, stale ? 'stale: ' + stateLabel(s.state) : stateLabel(s.state));
    setText(el.cause, s.cause ? String(s.cause) : '');
    const dur = sinceMs(s);
    let since = dur !== null ? 'for ' + fmtDuration(dur) : '';
    if (dur !== null) since += ' (since ' + fmtClock(latestRxWall - dur) + ')';
    if (stale) since = 'last known state, ' + (age || '?') + ' old';
    setText(el.since, since);

    const robot = obj(s.robot);
    setValue(el.speedFraction, fmtPercent(s.speed_fraction), '–');
    setValue(el.speedScaling, robot.connected === false ? null : fmtPercent(robot.speed_scaling), 'robot link down');
    let noneSep = '–';
    if (s.min_separation_m === null || s.min_separation_m === undefined) {
      const cams = arr(s.cameras);
      const allFresh = cams.length > 0 && cams.every((c) => obj(c).fresh === true);
      noneSep = allFresh ? 'nobody seen' : 'not known (camera stale)';
    }
    setValue(el.minSep, fmtMetres(s.min_separation_m), noneSep);
    setValue(el.protSep, fmtMetres(s.protective_separation_m), '–');
    renderLatches(s);
    renderGhosts(s);
  }

  // Persons the tracker lost (issue 12): counted by the law like a person until evidence
  // drops them, so the operator sees why the robot stays stopped with nobody drawn.
  function validGhosts(s) {
    return arr(s.ghosts).filter((g) => g && isVec3(g.last_position) && isNum(g.reach_m));
  }

  function renderGhosts(s) {
    const items = validGhosts(s).map((g) =>
      '<li data-camera="' + esc(g.camera) + '" data-body="' + esc(g.body_id) + '">person ' + esc(g.body_id ?? '?') +
      ' · ' + esc(g.camera ?? '?') + ': lost ' + (isNum(g.lost_ms) ? (g.lost_ms / 1000).toFixed(1) + ' s ago' : '–') +
      ' at (' + g.last_position.slice(0, 2).map((v) => v.toFixed(2)).join(', ') + ') m, may be within ' +
      g.reach_m.toFixed(2) + ' m of it</li>');
    el.ghosts.hidden = items.length === 0;
    setHtml(el.ghostList, items.join(''));
  }

  // The latches (also those restored from the state file after a restart), the start
  // interlock and a deferred config: what an operator reset would release, and what waits.
  function renderLatches(s) {
    const items = [];
    if (s.awaiting_operator_start === true) {
      items.push('<li data-kind="start" data-manual="true">operator start: the daemon (re)started</li>');
    }
    for (const l of arr(s.latches)) {
      const o = obj(l);
      const manual = o.manual === true;
      const phase = stateLabel(o.phase || '');
      items.push('<li data-kind="' + esc(o.kind) + '" data-manual="' + manual + '">' + esc(o.kind) + ': ' + esc(o.cause) +
        ' (' + esc(phase) + (manual ? ', reset needed' : ', releases by itself') + ')</li>');
    }
    if (s.config_deferred === true) {
      items.push('<li data-kind="config" data-manual="false">a config change waits until no stop needs a reset</li>');
    }
    el.latches.hidden = items.length === 0;
    setHtml(el.latchList, items.join(''));
  }

  function renderHealth(stale) {
    const s = latest || {};
    const fovById = {};
    for (const c of arr(obj(s.geometry).cameras)) fovById[obj(c).id] = c;
    let rows = '';
    const cams = arr(s.cameras);
    for (const c0 of cams) {
      const c = obj(c0);
      const bad = stale || c.fresh !== true || c.connected === false;
      const yes = (v) => (v === true ? 'yes' : v === false ? 'no' : '–');
      rows += '<tr class="' + (bad ? 'bad' : '') + '" data-camera="' + esc(c.id) + '">' +
        '<td>' + esc(c.id ?? '?') + (c.required === false ? ' <span class="muted">(optional)</span>' : '') + '</td>' +
        '<td>' + yes(c.connected) + '</td>' +
        '<td>' + (stale ? 'stale' : yes(c.fresh)) + '</td>' +
        '<td>' + (isNum(c.fps) ? c.fps.toFixed(1) : '–') + '</td>' +
        '<td>' + (isNum(c.age_ms) ? Math.round(c.age_ms) + ' ms' : '–') + '</td>' +
        '<td>' + (isNum(c.bodies) ? c.bodies : Array.isArray(c.bodies) ? c.bodies.length : '–') + '</td>' +
        '<td>' + (isNum(c.rejects_total) ? c.rejects_total : '–') + '</td></tr>';
    }
    if (!cams.length) rows = '<tr class="bad"><td colspan="7">no camera reported</td></tr>';
    setHtml(el.cameras, rows);

    const r = obj(s.robot);
    const robotAge = isNum(r.age_ms) ? Math.round(r.age_ms) + ' ms' : '–';
    const modeName = (table, v) => (isNum(v) ? (table[v] || 'mode ' + v) + ' (' + v + ')' : '–');
    const tcp = Array.isArray(r.tcp_pose) && r.tcp_pose.length >= 3 && r.tcp_pose.slice(0, 3).every(isNum)
      ? r.tcp_pose.slice(0, 3).map((v) => v.toFixed(3)).join(', ') + ' m' : '–';
    const q = Array.isArray(r.q) && r.q.every(isNum) ? r.q.map((v) => (v * 180 / Math.PI).toFixed(0) + '°').join(' ') : '–';
    const items = [
      ['link', stale ? 'stale' : r.connected === true ? 'up' : r.connected === false ? 'DOWN' : '–'],
      ['state age', robotAge],
      ['robot mode', modeName(ROBOT_MODES, r.robot_mode)],
      ['safety mode', modeName(SAFETY_MODES, r.safety_mode)],
      ['program', modeName(RUNTIME_STATES, r.runtime_state)],
      ['speed slider', fmtPercent(r.target_speed_fraction) ?? '–'],
      ['speed scaling', fmtPercent(r.speed_scaling) ?? '–'],
      ['TCP xyz', tcp],
      ['joints', q],
    ];
    const linkBad = stale || r.connected !== true;
    setHtml(el.robot, items.map(([k, v], i) =>
      '<dt>' + esc(k) + '</dt><dd' + (i === 0 ? ' id="robot-link" class="' + (linkBad ? 'bad' : 'ok') + '"' : '') + '>' + esc(v) + '</dd>').join(''));
  }

  function renderEvents() {
    const s = latest || {};
    const now = daemonNow(s);
    const events = arr(s.events).filter((e) => e && typeof e.state === 'string');
    let html = '';
    // Newest first; dashboard notes (connection) are listed above the daemon's state changes.
    for (let i = notes.length - 1; i >= 0; i--) {
      html += '<li class="note"><span class="t">' + esc(fmtClock(notes[i].wall)) + '</span><span class="chip">dashboard</span><span class="cause">' + esc(notes[i].text) + '</span></li>';
    }
    for (let i = events.length - 1; i >= 0; i--) {
      const e = events[i];
      let t = '';
      if (isNum(e.t_ms) && now !== null) t = fmtClock(latestRxWall - (now - e.t_ms));
      else if (isNum(e.t_ms) && e.t_ms > 1e12) t = fmtClock(e.t_ms);
      else if (isNum(e.t_ms)) t = 't+' + (e.t_ms / 1000).toFixed(1) + ' s';
      html += '<li data-state="' + esc(e.state) + '"><span class="t">' + esc(t) + '</span><span class="chip" data-state="' +
        esc(e.state) + '">' + esc(stateLabel(e.state)) + '</span><span class="cause">' + esc(e.cause ?? '') + '</span></li>';
    }
    if (!html) html = '<li class="note"><span class="t"></span><span class="chip">–</span><span class="cause">no state changes yet</span></li>';
    setHtml(el.events, html);
  }

  // ---- plot (uPlot) -----------------------------------------------------------------------------

  let plot = null;
  const fmtSeriesM = (u, v) => (v == null ? '–' : v.toFixed(2) + ' m');
  const fmtSeriesP = (u, v) => (v == null ? '–' : Math.round(v * 100) + ' %');

  function makePlot() {
    if (typeof uPlot !== 'function') {
      setText(el.plot, 'plot library failed to load');
      return;
    }
    const w = Math.max(200, el.plot.clientWidth);
    const h = Math.max(120, el.plot.clientHeight - 30);
    plot = new uPlot({
      width: w,
      height: h,
      legend: { live: true },
      cursor: { drag: { x: false, y: false } },
      scales: {
        x: { time: true },
        m: { range: (u, min, max) => [0, Math.max(1, isNum(max) ? max * 1.1 : 1)] },
        frac: { range: [0, 1.05] },
      },
      axes: [
        { stroke: '#57606a', grid: { stroke: '#eaeef2' } },
        { scale: 'm', stroke: '#57606a', grid: { stroke: '#eaeef2' }, size: 52, values: (u, vs) => vs.map((v) => v.toFixed(1) + ' m') },
        { scale: 'frac', side: 1, stroke: '#1a7f37', grid: { show: false }, size: 44, values: (u, vs) => vs.map((v) => Math.round(v * 100) + '%') },
      ],
      series: [
        {},
        { label: 'separation', scale: 'm', stroke: '#0969da', width: 2, value: fmtSeriesM },
        { label: 'S_p', scale: 'm', stroke: '#bc4c00', width: 1.5, value: fmtSeriesM },
        { label: 'stop', scale: 'm', stroke: '#cf222e', width: 1, dash: [6, 4], value: fmtSeriesM },
        { label: 'slow', scale: 'm', stroke: '#bf8700', width: 1, dash: [6, 4], value: fmtSeriesM },
        { label: 'speed (cmd)', scale: 'frac', stroke: '#1a7f37', width: 2, value: fmtSeriesP },
        { label: 'speed scaling', scale: 'frac', stroke: '#2da44e', width: 1, dash: [2, 3], value: fmtSeriesP },
      ],
    }, [[], [], [], [], [], [], []], el.plot);
    new ResizeObserver(() => {
      plot.setSize({ width: Math.max(200, el.plot.clientWidth), height: Math.max(120, el.plot.clientHeight - 30) });
      dirty = true;
    }).observe(el.plot);
  }

  function renderPlot() {
    if (!plot) return;
    const tNow = wallMs() / 1000;
    trimHistory(tNow);
    stats.plotRenders++;
    plot.setData([hist.t, hist.sep, hist.prot, hist.stop, hist.slow, hist.speed, hist.scaling], false);
    plot.setScale('x', { min: tNow - windowS, max: tNow });
  }

  // ---- cell views (canvas) ----------------------------------------------------------------------

  const viewBounds = new Map(); // canvas -> smoothed [u0, v0, u1, v1]

  function project(plane) {
    if (plane === 'xy') return (p) => [p[0], p[1]];
    if (plane === 'yz') return (p) => [p[1], p[2]];
    return (p) => [p[0], p[2]];
  }
  const sub = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
  const add = (a, b) => [a[0] + b[0], a[1] + b[1], a[2] + b[2]];
  const mul = (a, k) => [a[0] * k, a[1] * k, a[2] * k];
  const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
  const norm = (a) => { const l = Math.hypot(a[0], a[1], a[2]); return l > 1e-9 ? mul(a, 1 / l) : null; };

  function jointPos(j) {
    if (Array.isArray(j) && isVec3(j)) return { p: j, conf: isNum(j[3]) ? j[3] : 1 };
    if (j && isVec3(j.position)) return { p: j.position, conf: isNum(j.confidence) ? j.confidence : 1 };
    return null;
  }

  // The four far corners of a camera's view pyramid, world frame (z up).
  function frustum(cam) {
    const f = norm(cam.forward);
    if (!f || !isVec3(cam.position)) return null;
    const fov = Array.isArray(cam.fov_deg) ? cam.fov_deg : [];
    const h = isNum(fov[0]) ? fov[0] : 70;
    const v = isNum(fov[1]) ? fov[1] : 60;
    const right = norm(cross(f, [0, 0, 1])) || norm(cross(f, [0, 1, 0]));
    const up = cross(right, f);
    const th = Math.tan((h * Math.PI) / 360);
    const tv = Math.tan((v * Math.PI) / 360);
    const corners = [];
    for (const [sx, sy] of [[-1, -1], [1, -1], [1, 1], [-1, 1]]) {
      const d = add(add(f, mul(right, sx * th)), mul(up, sy * tv));
      corners.push(add(cam.position, mul(d, CAMERA_RANGE_M)));
    }
    return corners;
  }

  // A colour per tracked person that stays with them while the tracker keeps the id.
  function bodyColour(body, n) {
    const key = String(body.camera ?? '') + ':' + String(isNum(body.id) ? body.id : n);
    let h = 0;
    for (let i = 0; i < key.length; i++) h = (h * 31 + key.charCodeAt(i)) >>> 0;
    return BODY_COLOURS[h % BODY_COLOURS.length];
  }

  function zoneRadii(s) {
    const z = obj(s.zones);
    const iso = z.law === 'iso15066';
    const stop = iso && isNum(s.protective_separation_m) ? s.protective_separation_m : isNum(z.stop_distance_m) ? z.stop_distance_m : null;
    const slow = isNum(z.slow_distance_m) ? z.slow_distance_m : null;
    return { iso, stop, slow: slow !== null && stop !== null && slow <= stop ? null : slow };
  }

  function renderViews(stale) {
    const s = latest || {};
    const radii = zoneRadii(s);
    setText(el.legendStop, radii.iso ? 'S_p envelope' : 'stop zone');
    drawView(el.topView, 'xy', s, radii, stale);
    drawView(el.sideView, sidePlane, s, radii, stale);
  }

  function drawView(canvas, plane, s, radii, stale) {
    const dpr = window.devicePixelRatio || 1;
    const w = canvas.clientWidth;
    const h = canvas.clientHeight;
    if (w < 10 || h < 10) return;
    if (canvas.width !== Math.round(w * dpr) || canvas.height !== Math.round(h * dpr)) {
      canvas.width = Math.round(w * dpr);
      canvas.height = Math.round(h * dpr);
    }
    const ctx = canvas.getContext('2d');
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.clearRect(0, 0, w, h);
    const P = project(plane);
    const g = obj(s.geometry);
    const capsules = arr(g.robot_capsules).filter((c) => c && isVec3(c.a) && isVec3(c.b) && isNum(c.radius));
    const cams = arr(g.cameras).filter((c) => c && isVec3(c.position));
    const bodies = arr(g.bodies).filter((b) => b && Array.isArray(b.joints));
    const ghosts = validGhosts(s);
    const outer = (radii.slow ?? radii.stop ?? 0);

    // Fit the content; grow at once, shrink slowly so the view does not jitter.
    let b = [Infinity, Infinity, -Infinity, -Infinity];
    const grow = (p, r) => { const q = P(p); b = [Math.min(b[0], q[0] - r), Math.min(b[1], q[1] - r), Math.max(b[2], q[0] + r), Math.max(b[3], q[1] + r)]; };
    let lowest = Infinity; // lowest drawn thing other than a zone (zones are clipped at the floor)
    for (const c of capsules) {
      grow(c.a, c.radius + outer); grow(c.b, c.radius + outer);
      lowest = Math.min(lowest, P(c.a)[1] - c.radius, P(c.b)[1] - c.radius);
    }
    for (const c of cams) { grow(c.position, 0.3); lowest = Math.min(lowest, P(c.position)[1] - 0.3); }
    for (const body of bodies) for (const j of body.joints) { const jp = jointPos(j); if (jp) { grow(jp.p, 0.2); lowest = Math.min(lowest, P(jp.p)[1] - 0.2); } }
    // A ghost's reach grows without bound: fit its position and a little of the reach only.
    for (const gh of ghosts) grow(gh.last_position, Math.min(gh.reach_m, 1) + 0.2);
    if (!Number.isFinite(b[0])) b = [-2, -2, 2, 2];
    if (plane !== 'xy') b[1] = Math.min(Number.isFinite(lowest) ? lowest : 0, -0.2);
    const minSpan = 2;
    for (const [i, j] of [[0, 2], [1, 3]]) {
      const span = b[j] - b[i];
      if (span < minSpan) { b[i] -= (minSpan - span) / 2; b[j] += (minSpan - span) / 2; }
    }
    const prev = viewBounds.get(canvas);
    if (prev) {
      const k = 0.03;
      b = [Math.min(b[0], prev[0] + (b[0] - prev[0]) * k), Math.min(b[1], prev[1] + (b[1] - prev[1]) * k),
        Math.max(b[2], prev[2] + (b[2] - prev[2]) * k), Math.max(b[3], prev[3] + (b[3] - prev[3]) * k)];
    }
    viewBounds.set(canvas, b);
    const pad = 14;
    const scale = Math.min((w - 2 * pad) / (b[2] - b[0]), (h - 2 * pad) / (b[3] - b[1]));
    const cu = (b[0] + b[2]) / 2;
    const cv = (b[1] + b[3]) / 2;
    const S = (p) => { const q = P(p); return [w / 2 + (q[0] - cu) * scale, h / 2 - (q[1] - cv) * scale]; };

    // Grid, 1 m.
    ctx.lineWidth = 1;
    ctx.strokeStyle = '#e6e9ed';
    ctx.fillStyle = '#8c959f';
    ctx.font = '10px system-ui, sans-serif';
    const u0 = cu - w / 2 / scale, u1 = cu + w / 2 / scale, v0 = cv - h / 2 / scale, v1 = cv + h / 2 / scale;
    const step = scale >= 28 ? 1 : scale >= 14 ? 2 : 5; // labels at least ~28 px apart
    for (let u = Math.ceil(u0 / step) * step; u <= u1; u += step) {
      const x = w / 2 + (u - cu) * scale;
      ctx.beginPath(); ctx.moveTo(x, 0); ctx.lineTo(x, h); ctx.stroke();
      ctx.fillText(u + ' m', x + 2, h - 3);
    }
    for (let v = Math.ceil(v0 / step) * step; v <= v1; v += step) {
      const y = h / 2 - (v - cv) * scale;
      ctx.beginPath(); ctx.moveTo(0, y); ctx.lineTo(w, y); ctx.stroke();
      ctx.fillText(v + ' m', 2, y - 2);
    }
    if (plane !== 'xy') { // the floor
      const y = h / 2 - (0 - cv) * scale;
      ctx.strokeStyle = '#8c959f'; ctx.lineWidth = 2;
      ctx.beginPath(); ctx.moveTo(0, y); ctx.lineTo(w, y); ctx.stroke();
    }

    ctx.globalAlpha = stale ? 0.35 : 1;
    ctx.lineCap = 'round';
    ctx.lineJoin = 'round';
    // A zone is every point within d of the robot's surface: each capsule grown by d. Its
    // orthographic projection is the 2D capsule of radius r + d; opaque fills give the union.
    const zone = (d, colour) => {
      ctx.strokeStyle = colour;
      for (const c of capsules) {
        const a = S(c.a), e = S(c.b);
        ctx.lineWidth = Math.max(1, 2 * (c.radius + d) * scale);
        ctx.beginPath(); ctx.moveTo(a[0], a[1]); ctx.lineTo(e[0] + 0.01, e[1]); ctx.stroke();
      }
    };
    ctx.save();
    if (plane !== 'xy') { // nobody stands below the floor: clip the zones at z = 0
      ctx.beginPath(); ctx.rect(0, 0, w, h / 2 - (0 - cv) * scale); ctx.clip();
    }
    if (radii.slow !== null) zone(radii.slow, '#fff0b3');
    if (radii.stop !== null) zone(radii.stop, '#ffc1bd');
    ctx.restore();

    // Cameras: position and view pyramid.
    const camStatus = {};
    for (const c of arr(s.cameras)) camStatus[obj(c).id] = obj(c);
    for (const c of cams) {
      const st = camStatus[c.id];
      const bad = !st || st.fresh !== true;
      const corners = frustum(c);
      const p = S(c.position);
      if (corners) {
        const q = corners.map(S);
        ctx.fillStyle = bad ? 'rgba(207,34,46,0.06)' : 'rgba(9,105,218,0.07)';
        ctx.strokeStyle = bad ? 'rgba(207,34,46,0.5)' : 'rgba(9,105,218,0.45)';
        ctx.lineWidth = 1;
        for (let i = 0; i < 4; i++) {
          const a = q[i], e = q[(i + 1) % 4];
          ctx.beginPath(); ctx.moveTo(p[0], p[1]); ctx.lineTo(a[0], a[1]); ctx.lineTo(e[0], e[1]); ctx.closePath(); ctx.fill();
          ctx.beginPath(); ctx.moveTo(p[0], p[1]); ctx.lineTo(a[0], a[1]); ctx.stroke();
        }
        ctx.beginPath(); ctx.moveTo(q[0][0], q[0][1]);
        for (let i = 1; i < 4; i++) ctx.lineTo(q[i][0], q[i][1]);
        ctx.closePath(); ctx.stroke();
      }
      ctx.fillStyle = bad ? '#cf222e' : '#0969da';
      ctx.fillRect(p[0] - 4, p[1] - 4, 8, 8);
      ctx.font = '11px system-ui, sans-serif';
      ctx.fillText(String(c.id ?? '?') + (bad ? ' (stale)' : ''), p[0] + 6, p[1] - 5);
    }

    // Robot capsules: dark outline, then fill.
    for (const [extra, colour] of [[1.5, '#32383f'], [0, '#8c959f']]) {
      ctx.strokeStyle = colour;
      for (const c of capsules) {
        const a = S(c.a), e = S(c.b);
        ctx.lineWidth = Math.max(2, 2 * c.radius * scale + extra * 2);
        ctx.beginPath(); ctx.moveTo(a[0], a[1]); ctx.lineTo(e[0] + 0.01, e[1]); ctx.stroke();
      }
    }

    // Skeletons.
    bodies.forEach((body, n) => {
      const colour = bodyColour(body, n);
      const joints = body.joints.map(jointPos);
      const bones = BONES[body.joint_set] || [];
      ctx.strokeStyle = colour;
      ctx.fillStyle = colour;
      ctx.lineWidth = 3;
      for (const [i, j] of bones) {
        const a = joints[i], e = joints[j];
        if (!a || !e) continue;
        const pa = S(a.p), pe = S(e.p);
        ctx.globalAlpha = (stale ? 0.35 : 1) * (Math.min(a.conf, e.conf) < 0.5 ? 0.45 : 1);
        ctx.beginPath(); ctx.moveTo(pa[0], pa[1]); ctx.lineTo(pe[0], pe[1]); ctx.stroke();
      }
      ctx.globalAlpha = stale ? 0.35 : 1;
      let top = null;
      for (const j of joints) {
        if (!j) continue;
        const p = S(j.p);
        ctx.beginPath(); ctx.arc(p[0], p[1], 2.5, 0, 2 * Math.PI);
        if (j.conf < 0.5) { ctx.lineWidth = 1; ctx.stroke(); } else ctx.fill();
        if (!top || p[1] < top[1]) top = p;
      }
      if (top) {
        ctx.font = '11px system-ui, sans-serif';
        ctx.fillText('person ' + (body.id ?? '?') + (body.camera ? ' · ' + body.camera : ''), top[0] + 6, top[1] - 6);
      }
    });

    // Ghosts: a dashed circle of their reach around the last position, a cross there, and a
    // label; drawn in violet so they never read as a tracked person.
    ctx.globalAlpha = stale ? 0.35 : 1;
    ctx.strokeStyle = '#8250df';
    ctx.fillStyle = '#8250df';
    for (const gh of ghosts) {
      const c = S(gh.last_position);
      const r = Math.max(4, gh.reach_m * scale);
      ctx.lineWidth = 2;
      ctx.setLineDash([5, 4]);
      ctx.beginPath(); ctx.arc(c[0], c[1], r, 0, 2 * Math.PI); ctx.stroke();
      ctx.setLineDash([]);
      ctx.beginPath();
      ctx.moveTo(c[0] - 5, c[1] - 5); ctx.lineTo(c[0] + 5, c[1] + 5);
      ctx.moveTo(c[0] + 5, c[1] - 5); ctx.lineTo(c[0] - 5, c[1] + 5);
      ctx.stroke();
      ctx.font = '11px system-ui, sans-serif';
      ctx.fillText('lost person ' + (gh.body_id ?? '?') + (gh.camera ? ' · ' + gh.camera : ''), c[0] + 8, c[1] - 8);
    }
    canvas.dataset.ghostsDrawn = String(ghosts.length);
    ctx.globalAlpha = 1;

    // The closest pair.
    const cl = obj(s.closest);
    if (isVec3(cl.robot_point) && isVec3(cl.human_point)) {
      const a = S(cl.robot_point), e = S(cl.human_point);
      ctx.strokeStyle = '#cf222e';
      ctx.fillStyle = '#cf222e';
      ctx.lineWidth = 2;
      ctx.setLineDash([4, 3]);
      ctx.beginPath(); ctx.moveTo(a[0], a[1]); ctx.lineTo(e[0], e[1]); ctx.stroke();
      ctx.setLineDash([]);
      for (const p of [a, e]) { ctx.beginPath(); ctx.arc(p[0], p[1], 4, 0, 2 * Math.PI); ctx.fill(); }
      const d = isNum(cl.distance_m) ? cl.distance_m : s.min_separation_m;
      if (isNum(d)) {
        // Label beyond the person's end of the pair, away from the robot, so it stays readable.
        const dx = e[0] - a[0], dy = e[1] - a[1];
        const l = Math.hypot(dx, dy) || 1;
        const label = d.toFixed(2) + ' m';
        ctx.font = 'bold 12px system-ui, sans-serif';
        const tw = ctx.measureText(label).width;
        const lx = Math.min(w - tw - 2, Math.max(2, e[0] + (dx / l) * 16 - tw / 2));
        const ly = Math.min(h - 4, Math.max(12, e[1] + (dy / l) * 16 + 4));
        ctx.fillStyle = 'rgba(255,255,255,0.8)';
        ctx.fillRect(lx - 2, ly - 11, tw + 4, 14);
        ctx.fillStyle = '#cf222e';
        ctx.fillText(label, lx, ly);
      }
    }
    ctx.globalAlpha = 1;

    if (stale) {
      ctx.fillStyle = 'rgba(87,96,106,0.85)';
      ctx.font = 'bold 16px system-ui, sans-serif';
      ctx.fillText(everReceived ? 'STALE' : 'NO DATA', 8, 20);
    } else if (!capsules.length) {
      ctx.fillStyle = '#8c959f';
      ctx.font = '12px system-ui, sans-serif';
      ctx.fillText('no robot geometry', 8, 18);
    }
  }

  // ---- reset ----------------------------------------------------------------------------------

  let confirmTimer = null;

  function storedToken() {
    try { return sessionStorage.getItem(TOKEN_KEY); } catch (e) { return null; }
  }
  function storeToken(t) {
    try { if (t) sessionStorage.setItem(TOKEN_KEY, t); else sessionStorage.removeItem(TOKEN_KEY); } catch (e) { /* private mode */ }
  }
  function showResult(text, cls, status) {
    el.resetResult.className = cls;
    el.resetResult.dataset.status = String(status ?? '');
    setText(el.resetResult, text);
  }
  function askToken(why) {
    setText(el.tokenLabel, why);
    el.tokenForm.hidden = false;
    el.tokenInput.value = '';
    el.tokenInput.focus();
  }

  async function sendReset(token) {
    // cellguard refuses a reset that is not declared JSON (a cross-site form cannot send it
    // without a preflight) or whose Origin is not this page's host.
    const headers = { 'Content-Type': 'application/json' };
    if (token) headers.Authorization = 'Bearer ' + token;
    const abort = new AbortController();
    const timer = setTimeout(() => abort.abort(), 5000);
    showResult('sending reset…', 'muted', '');
    try {
      const r = await fetch('api/reset', { method: 'POST', headers, body: '{}', signal: abort.signal, cache: 'no-store' });
      const body = (await r.text()).slice(0, 200);
      if (r.status === 401) {
        storeToken(null);
        showResult(token ? 'token rejected' : 'a token is required', 'bad', r.status);
        askToken(token ? 'Token rejected, try again' : 'Token required');
        return;
      }
      el.tokenForm.hidden = true;
      // cellguard answers {accepted, state, cause, error}; show the state after the reset.
      let info = body;
      try {
        const j = JSON.parse(body);
        if (j && typeof j === 'object') {
          info = (j.state ? 'state now ' + stateLabel(j.state) : '') + (j.cause ? ' (' + j.cause + ')' : '') + (j.error ? ' ' + j.error : '');
        }
      } catch (e) { /* plain text body */ }
      info = info.trim();
      if (r.ok) {
        if (token) storeToken(token);
        showResult('reset accepted' + (info ? ': ' + info : ''), 'ok', r.status);
      } else {
        showResult('reset refused (HTTP ' + r.status + ')' + (info ? ': ' + info : ''), 'bad', r.status);
      }
    } catch (e) {
      showResult('reset failed: ' + (e.name === 'AbortError' ? 'timeout' : e.message), 'bad', 'error');
    } finally {
      clearTimeout(timer);
    }
  }

  // Two clicks: acknowledging a stop is a deliberate act; the operator confirms the cell is clear.
  el.resetBtn.addEventListener('click', () => {
    if (!el.resetBtn.classList.contains('confirm')) {
      el.resetBtn.classList.add('confirm');
      setText(el.resetBtn, 'Confirm: the cell is clear');
      clearTimeout(confirmTimer);
      confirmTimer = setTimeout(disarm, 5000);
      return;
    }
    disarm();
    sendReset(storedToken());
  });
  function disarm() {
    clearTimeout(confirmTimer);
    el.resetBtn.classList.remove('confirm');
    setText(el.resetBtn, 'Reset (acknowledge stop)');
  }
  el.tokenForm.addEventListener('submit', (e) => {
    e.preventDefault();
    const t = el.tokenInput.value.trim();
    if (t) sendReset(t);
  });
  el.tokenCancel.addEventListener('click', () => { el.tokenForm.hidden = true; showResult('', 'muted', ''); });

  // ---- controls -------------------------------------------------------------------------------

  for (const b of document.querySelectorAll('#window-select button')) {
    b.addEventListener('click', () => {
      windowS = Number(b.dataset.window) || 30;
      for (const o of document.querySelectorAll('#window-select button')) o.classList.toggle('on', o === b);
      lastPlot = 0;
      dirty = true;
    });
  }
  for (const b of document.querySelectorAll('#side-select button')) {
    b.addEventListener('click', () => {
      sidePlane = b.dataset.plane === 'yz' ? 'yz' : 'xz';
      for (const o of document.querySelectorAll('#side-select button')) o.classList.toggle('on', o === b);
      setText(el.sideCaption, sidePlane === 'yz' ? 'side view (Y→, Z↑)' : 'side view (X→, Z↑)');
      viewBounds.delete(el.sideView);
      dirty = true;
    });
  }
  new ResizeObserver(() => { dirty = true; }).observe(document.body);

  // Read-only numbers for the browser test and for debugging from the console.
  window.cellguardDashboard = Object.freeze({
    stats: () => Object.assign({}, stats, {
      connected,
      stale: isStale(performance.now()),
      plotPoints: hist.t.length,
      separationPoints: hist.sep.filter((v) => v !== null).length,
      state: latest ? latest.state : null,
    }),
  });

  makePlot();
  connect();
  requestAnimationFrame(frame);
})();
