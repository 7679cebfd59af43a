// The elbowroom live view: orthographic top, front and side views of a session's arm in its
// world, its outcome and reason, its smallest clearance and a strip of α_E over its safe band.
//
// Live (served by `elbowroom serve --web-addr`): polls /api/live at most 30 times a second
// with the token kept in sessionStorage, and fetches a world again when its version changes.
// Offline (a page written by `elbowroom view`): the robot and world are in the page; a CSV of
// `path`, `resolve` or `demo` is played back with a slider, the arm moved by the DH chain below.
// SI units throughout; world frame.
'use strict';

const POLL_MS = 1000 / 30;
const STRIP_SECONDS = 10;
const SIZE = 400; // pixels of each view's viewBox
const SVGNS = 'http://www.w3.org/2000/svg';
const TOKEN_KEY = 'elbowroom-token';
const HELD = new Set(['unreachable', 'wrist_unsafe', 'no_safe_elbow', 'joint_limits',
  'rate_limited', 'velocity_limited', 'solver_failed', 'invalid_command', 'world_deleted']);

// ---- small vector algebra ----
const add = (a, b) => [a[0] + b[0], a[1] + b[1], a[2] + b[2]];
const sub = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
const mul = (a, s) => [a[0] * s, a[1] * s, a[2] * s];
const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
const norm = (a) => Math.sqrt(dot(a, a));
// A row-major 3×3 rotation times a vector.
const rot = (r, v) => [r[0] * v[0] + r[1] * v[1] + r[2] * v[2],
  r[3] * v[0] + r[4] * v[1] + r[5] * v[2], r[6] * v[0] + r[7] * v[1] + r[8] * v[2]];
const place = (pose, v) => add(rot(pose.rotation, v), pose.translation);

// ---- forward kinematics (offline playback): T_i = Rz(q_i) Tz(d_i) Rx(alpha_i), a_i = 0 ----
// 4×4 as 16 numbers, row-major.
function matmul(a, b) {
  const c = new Array(16).fill(0);
  for (let i = 0; i < 4; i++) for (let j = 0; j < 4; j++) {
    let s = 0;
    for (let k = 0; k < 4; k++) s += a[4 * i + k] * b[4 * k + j];
    c[4 * i + j] = s;
  }
  return c;
}
function dhMatrix(theta, row) {
  const ct = Math.cos(theta), st = Math.sin(theta), ca = Math.cos(row.alpha), sa = Math.sin(row.alpha);
  return [ct, -st * ca, st * sa, row.a * ct,
    st, ct * ca, -ct * sa, row.a * st,
    0, sa, ca, row.d,
    0, 0, 0, 1];
}
function poseMatrix(p) {
  const r = p.rotation, t = p.translation;
  return [r[0], r[1], r[2], t[0], r[3], r[4], r[5], t[1], r[6], r[7], r[8], t[2], 0, 0, 0, 1];
}
const origin = (m) => [m[3], m[7], m[11]];
// S, E, W and the tool point of joint values `q` (robot convention), world frame.
function armPoints(robot, q) {
  const wb = poseMatrix(robot.world_from_base);
  let t = [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1];
  const o = [];
  for (let i = 0; i < 7; i++) {
    const qdh = robot.joint_map.sign[i] * q[i] + robot.joint_map.offset[i];
    t = matmul(t, dhMatrix(qdh, robot.dh[i]));
    o.push(t);
  }
  const tool = matmul(o[6], poseMatrix(robot.flange_from_tool));
  const w = (m) => origin(matmul(wb, m));
  return { shoulder: w(o[0]), elbow: w(o[2]), wrist: w(o[4]), tool: w(tool) };
}

// ---- the three views ----
// Each maps a world point to (u, v): top (x, y), front (x, z), side (y, z); `k` is the axis
// the view looks along.
const VIEWS = [
  { id: 'view-top', u: 0, v: 1, k: 2 },
  { id: 'view-front', u: 0, v: 2, k: 1 },
  { id: 'view-side', u: 1, v: 2, k: 0 },
];

function el(name, attrs, parent) {
  const e = document.createElementNS(SVGNS, name);
  for (const [k, v] of Object.entries(attrs || {})) e.setAttribute(k, v);
  if (parent) parent.appendChild(e);
  return e;
}

// Andrew's monotone chain: the convex hull of 2D points, counter-clockwise.
function hull2(pts) {
  const p = pts.slice().sort((a, b) => a[0] - b[0] || a[1] - b[1]);
  if (p.length < 3) return p;
  const c = (o, a, b) => (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]);
  const lo = [], hi = [];
  for (const q of p) { while (lo.length >= 2 && c(lo[lo.length - 2], lo[lo.length - 1], q) <= 0) lo.pop(); lo.push(q); }
  for (let i = p.length - 1; i >= 0; i--) {
    const q = p[i];
    while (hi.length >= 2 && c(hi[hi.length - 2], hi[hi.length - 1], q) <= 0) hi.pop();
    hi.push(q);
  }
  return lo.slice(0, -1).concat(hi.slice(0, -1));
}

// The convex polygon `poly` cut to { (u, v) : a·u + b·v + c ≤ 0 }.
function clipHalf(poly, a, b, c) {
  const out = [];
  for (let i = 0; i < poly.length; i++) {
    const p = poly[i], q = poly[(i + 1) % poly.length];
    const fp = a * p[0] + b * p[1] + c, fq = a * q[0] + b * q[1] + c;
    if (fp <= 0) out.push(p);
    if ((fp < 0 && fq > 0) || (fp > 0 && fq < 0)) {
      const t = fp / (fp - fq);
      out.push([p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])]);
    }
  }
  return out;
}

// Points on the surface hull of an obstacle, world frame (for its projected outline).
function obstacleOutlinePoints(o) {
  const s = o.shape;
  const w = (v) => place(o.pose, v);
  const ring = (z, r, n) => Array.from({ length: n }, (_, i) => {
    const a = 2 * Math.PI * i / n;
    return w([r * Math.cos(a), r * Math.sin(a), z]);
  });
  switch (o.kind) {
    case 'cuboid': {
      const h = s.half_extents, pts = [];
      for (const x of [-1, 1]) for (const y of [-1, 1]) for (const z of [-1, 1]) pts.push(w([x * h[0], y * h[1], z * h[2]]));
      return pts;
    }
    case 'cylinder': return ring(-s.half_height, s.radius, 32).concat(ring(s.half_height, s.radius, 32));
    case 'convex_hull': return s.points.map(w);
    default: {
      const b = o.aabb;
      if (!b || b.mins.some((x) => x === null) || b.maxs.some((x) => x === null)) return [];
      const pts = [];
      for (const x of [b.mins[0], b.maxs[0]]) for (const y of [b.mins[1], b.maxs[1]]) for (const z of [b.mins[2], b.maxs[2]]) pts.push([x, y, z]);
      return pts;
    }
  }
}

// ---- state ----
const S = {
  offline: null,        // { robot, world } when the page was written by `elbowroom view`
  robots: new Map(),    // name → robot JSON
  worlds: new Map(),    // session id (or 'offline') → world JSON
  sessions: [],         // the last /api/live sessions
  selected: null,       // session id shown
  history: new Map(),   // session id → [{ t, alpha, lo, hi, held }]
  rows: [],             // offline playback rows
  playing: false,
  lastPoll: 0,
};

function token() { return sessionStorage.getItem(TOKEN_KEY) || ''; }

async function api(path) {
  const headers = {};
  const t = token();
  if (t) headers.Authorization = 'Bearer ' + t;
  const r = await fetch(path, { headers, cache: 'no-store' });
  const body = await r.json().catch(() => ({}));
  if (!r.ok) throw new Error(`${r.status}: ${body.error || r.statusText}`);
  return body;
}

function status(text, error) {
  const s = document.getElementById('status');
  s.textContent = text;
  s.classList.toggle('error', !!error);
}

// The box every view shows: the robot's reach around its shoulder and every finite obstacle box.
function sceneBounds(robots, world) {
  const lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
  const grow = (p, r) => { for (let i = 0; i < 3; i++) { lo[i] = Math.min(lo[i], p[i] - r); hi[i] = Math.max(hi[i], p[i] + r); } };
  let floor = Infinity;
  for (const r of robots) {
    // Everything the arm can reach: a ball about its shoulder, and its base.
    const d = r.dh.map((row) => Math.abs(row.d));
    const reach = d[2] + d[4] + d[6] + norm(r.flange_from_tool.translation);
    const base = r.world_from_base.translation;
    const shoulder = place(r.world_from_base, [0, 0, d[0]]);
    grow(shoulder, reach);
    grow(base, 0.05);
    floor = Math.min(floor, base[2]);
  }
  for (const o of (world && world.obstacles) || []) {
    const b = o.aabb;
    if (b && b.mins.every((x) => x !== null) && b.maxs.every((x) => x !== null)) {
      grow(b.mins, 0); grow(b.maxs, 0);
    }
  }
  if (!isFinite(lo[0])) { grow([0, 0, 0], 1); }
  // Nothing below the lowest base needs room unless an obstacle is there.
  let lowest = floor;
  for (const o of (world && world.obstacles) || []) if (o.aabb && o.aabb.mins[2] !== null) lowest = Math.min(lowest, o.aabb.mins[2]);
  if (isFinite(lowest)) lo[2] = Math.max(lo[2], lowest - 0.05);
  return { lo, hi };
}

// Draws one view of `arms` (each { robot, frame, main }) in `world`.
function drawView(view, bounds, world, arms, closest) {
  const svg = document.getElementById(view.id);
  svg.setAttribute('viewBox', `0 0 ${SIZE} ${SIZE}`);
  while (svg.firstChild) svg.removeChild(svg.firstChild);
  const { u, v, k } = view;
  const span = Math.max(bounds.hi[u] - bounds.lo[u], bounds.hi[v] - bounds.lo[v]) * 1.08;
  const scale = SIZE / span;
  const cu = (bounds.hi[u] + bounds.lo[u]) / 2, cv = (bounds.hi[v] + bounds.lo[v]) / 2;
  const px = (p) => [SIZE / 2 + (p[u] - cu) * scale, SIZE / 2 - (p[v] - cv) * scale];
  const box = [[0, 0], [SIZE, 0], [SIZE, SIZE], [0, SIZE]];
  const polyAttr = (pts) => pts.map((p) => p.map((x) => x.toFixed(2)).join(',')).join(' ');
  // The ground (world z = 0) in the side views.
  if (k !== 2) {
    const y = px([0, 0, 0])[1];
    el('line', { x1: 0, y1: y, x2: SIZE, y2: y, class: 'floor' }, svg);
  }
  // A plane n·x + d ≥ 0 (safe) cut by the view plane through `through`: its unsafe side
  // shaded, its trace dashed.
  const main = arms.find((a) => a.main) || arms[0];
  const through = main && main.points ? main.points.elbow : bounds.lo.map((x, i) => (x + bounds.hi[i]) / 2);
  const planeTrace = (n, d, label) => {
    // In pixels: n_u·(cu + (X − S/2)/scale) + n_v·(cv − (Y − S/2)/scale) + n_k·x_k + d.
    const a = n[u] / scale, b = -n[v] / scale;
    const c = n[u] * (cu - SIZE / 2 / scale) + n[v] * (cv + SIZE / 2 / scale) + n[k] * through[k] + d;
    // Unsafe: n·x + d < 0, i.e. a·X + b·Y + c ≤ 0.
    const unsafe = clipHalf(box, a, b, c);
    if (unsafe.length >= 3) el('polygon', { points: polyAttr(unsafe), class: 'plane-unsafe' }, svg);
    if (Math.hypot(a, b) > 1e-12) {
      const edge = clipHalf(clipHalf(box, a, b, c), -a, -b, -c);
      if (edge.length >= 2) {
        el('polyline', { points: polyAttr(edge), class: 'plane-line' }, svg);
        const t = el('text', { x: edge[0][0] + 4, y: Math.min(SIZE - 4, Math.max(12, edge[0][1] - 4)), class: 'label' }, svg);
        t.textContent = label;
      }
    }
  };
  let drawn = 0;
  if (world) {
    for (const p of world.planes) planeTrace(p.normal, p.offset, `plane ${p.index}`);
    for (const o of world.obstacles) {
      const cls = 'obstacle' + (closest === o.index ? ' closest' : '');
      let g;
      if (o.kind === 'half_space') {
        // Solid where n_w·(x − p) ≤ 0: the same drawing as a plane whose safe side is free.
        const n = rot(o.pose.rotation, o.shape.normal);
        planeTrace(n, -dot(n, o.pose.translation), o.name);
        g = el('g', { class: cls, 'data-obstacle': o.index }, svg);
      } else if (o.kind === 'ball') {
        const c = px(o.pose.translation);
        g = el('circle', { cx: c[0], cy: c[1], r: o.shape.radius * scale, class: cls, 'data-obstacle': o.index }, svg);
      } else if (o.kind === 'capsule') {
        const a = px(place(o.pose, [0, 0, -o.shape.half_height])), b = px(place(o.pose, [0, 0, o.shape.half_height]));
        g = el('line', { x1: a[0], y1: a[1], x2: b[0], y2: b[1], class: cls + ' link', 'stroke-width': 2 * o.shape.radius * scale, 'data-obstacle': o.index }, svg);
      } else if (o.kind === 'point_cloud') {
        g = el('g', { class: cls, 'data-obstacle': o.index }, svg);
        for (const p of o.shape.points) {
          const c = px(place(o.pose, p));
          el('circle', { cx: c[0], cy: c[1], r: Math.max(0.8, o.shape.radius * scale) }, g);
        }
      } else if (o.kind === 'tri_mesh' && o.shape.indices) {
        g = el('g', { class: cls, 'data-obstacle': o.index }, svg);
        const vs = o.shape.vertices.map((p) => px(place(o.pose, p)));
        for (const t of o.shape.indices) el('polygon', { points: polyAttr(t.map((i) => vs[i])) }, g);
      } else {
        const outline = hull2(obstacleOutlinePoints(o).map(px));
        g = el('polygon', { points: polyAttr(outline), class: cls, 'data-obstacle': o.index }, svg);
      }
      drawn++;
      if (o.kind !== 'half_space') {
        const b = o.aabb;
        const c = b && b.mins.every((x) => x !== null) ? px(mul(add(b.mins, b.maxs), 0.5)) : px(o.pose.translation);
        const t = el('text', { x: c[0], y: c[1], 'text-anchor': 'middle', class: 'label' }, svg);
        t.textContent = o.name;
      }
    }
  }
  for (const a of arms) {
    if (!a.points) continue;
    const P = a.points, r = a.robot.link_radii;
    const links = [['upper_arm', P.shoulder, P.elbow, r.upper_arm], ['forearm', P.elbow, P.wrist, r.forearm], ['hand', P.wrist, P.tool, r.hand]];
    for (const [name, p, q, radius] of links) {
      const A = px(p), B = px(q);
      const cls = 'link' + (a.main ? (a.closestLink === name ? ' closest' : '') : ' other');
      el('line', { x1: A[0], y1: A[1], x2: B[0], y2: B[1], 'stroke-width': Math.max(1, 2 * radius * scale), class: cls, 'data-link': name }, svg);
    }
    // The base to the shoulder, the skeleton, the shoulder–wrist line and the elbow circle.
    const base = px(a.robot.world_from_base.translation);
    const sk = [base, px(P.shoulder), px(P.elbow), px(P.wrist), px(P.tool)];
    el('polyline', { points: polyAttr(sk), class: 'skeleton' }, svg);
    const s = px(P.shoulder), w = px(P.wrist);
    el('line', { x1: s[0], y1: s[1], x2: w[0], y2: w[1], class: 'sw-line' }, svg);
    const axis = sub(P.wrist, P.shoulder), len = norm(axis);
    if (len > 1e-9) {
      const n = mul(axis, 1 / len);
      const c = add(P.shoulder, mul(n, dot(sub(P.elbow, P.shoulder), n)));
      const x = sub(P.elbow, c), radius = norm(x);
      if (radius > 1e-9) {
        const y = cross(n, x);
        const ring = Array.from({ length: 73 }, (_, i) => {
          const t = 2 * Math.PI * i / 72;
          return px(add(c, add(mul(x, Math.cos(t)), mul(y, Math.sin(t)))));
        });
        el('polyline', { points: polyAttr(ring), class: 'elbow-circle' }, svg);
      }
    }
    for (const p of sk.slice(1)) el('circle', { cx: p[0], cy: p[1], r: 2.5, class: 'joint' }, svg);
  }
  return drawn;
}

// The α_E strip: the band and α over the last STRIP_SECONDS, held stretches shaded.
function drawStrip(hist, now) {
  const svg = document.getElementById('strip');
  const W = 400, H = 140;
  svg.setAttribute('viewBox', `0 0 ${W} ${H}`);
  svg.setAttribute('preserveAspectRatio', 'none');
  while (svg.firstChild) svg.removeChild(svg.firstChild);
  const pts = hist.filter((h) => h.t >= now - STRIP_SECONDS);
  if (!pts.length) return;
  let lo = Infinity, hi = -Infinity;
  for (const h of pts) {
    if (h.alpha !== null) { lo = Math.min(lo, h.alpha); hi = Math.max(hi, h.alpha); }
    if (h.lo !== null) { lo = Math.min(lo, Math.max(h.lo, h.alpha - Math.PI)); hi = Math.max(hi, Math.min(h.hi, h.alpha + Math.PI)); }
  }
  if (!isFinite(lo)) return;
  if (hi - lo < 0.2) { lo -= 0.1; hi += 0.1; }
  const X = (t) => W * (1 - (now - t) / STRIP_SECONDS);
  const Y = (a) => H - 14 - (H - 24) * (a - lo) / (hi - lo);
  el('line', { x1: 0, y1: H - 14, x2: W, y2: H - 14, class: 'strip-axis' }, svg);
  // Held stretches.
  for (let i = 0; i < pts.length; i++) {
    if (!pts[i].held) continue;
    const x0 = X(pts[i].t), x1 = i + 1 < pts.length ? X(pts[i + 1].t) : W;
    el('rect', { x: x0, y: 0, width: Math.max(1, x1 - x0), height: H - 14, class: 'strip-hold' }, svg);
  }
  // The band as a polygon per run of samples that have one; α as a polyline per run.
  const runs = (pred) => {
    const out = [];
    let cur = [];
    for (const h of pts) { if (pred(h)) cur.push(h); else if (cur.length) { out.push(cur); cur = []; } }
    if (cur.length) out.push(cur);
    return out;
  };
  for (const run of runs((h) => h.lo !== null && !h.held)) {
    const top = run.map((h) => [X(h.t), Y(Math.min(h.hi, hi + 1))]);
    const bottom = run.slice().reverse().map((h) => [X(h.t), Y(Math.max(h.lo, lo - 1))]);
    el('polygon', { points: top.concat(bottom).map((p) => p.join(',')).join(' '), class: 'strip-band' }, svg);
  }
  for (const run of runs((h) => h.alpha !== null && !h.held)) {
    el('polyline', { points: run.map((h) => `${X(h.t)},${Y(h.alpha)}`).join(' '), class: 'strip-alpha' }, svg);
  }
  const label = (y, text) => { const t = el('text', { x: 2, y, class: 'strip-text' }, svg); t.textContent = text; };
  label(10, `${hi.toFixed(3)} rad`);
  label(H - 16, `${lo.toFixed(3)} rad`);
  label(H - 2, `−${STRIP_SECONDS} s`);
}

const fmt = (x, digits) => (x === null || x === undefined || Number.isNaN(x)) ? '–' : x.toFixed(digits);

// Fills the panel and draws everything for the selected session (or the offline row).
function render(sel, arms, world, now) {
  const f = sel.frame;
  const robot = sel.robot;
  document.getElementById('robot').textContent = robot.name;
  document.getElementById('world').textContent = world ? `${world.name || '(private)'} v${world.version}` : '(none)';
  const out = document.getElementById('outcome');
  out.textContent = f ? f.outcome : '–';
  out.dataset.outcome = f ? f.outcome : '';
  out.className = !f ? '' : f.outcome === 'ok' ? 'ok' : f.outcome === 'tracking' ? 'tracking' : 'held';
  const reason = [];
  if (f && f.binding) reason.push(f.binding.text + (f.binding.obstacle_name ? ` (${f.binding.obstacle_name})` : ''));
  if (f && f.error) reason.push(f.error);
  document.getElementById('reason').textContent = reason.length ? reason.join('; ') : (f ? 'nothing binds' : '–');
  const al = document.getElementById('alpha');
  // Full precision in the attribute (shortest round-trip digits), rounded on screen.
  al.dataset.alpha = f && f.alpha !== null && f.alpha !== undefined ? String(f.alpha) : '';
  al.textContent = f && f.alpha !== null && f.alpha !== undefined
    ? `${f.alpha.toFixed(4)} rad` + (f.band ? `  in [${fmt(f.band[0], 3)}, ${fmt(f.band[1], 3)}]` : '') : '–';
  const mc = f && f.min_clearance;
  document.getElementById('clearance').textContent = !mc ? (f && f.clearance_value !== undefined && f.clearance_value !== null ? `${(f.clearance_value * 1000).toFixed(1)} mm` : '–')
    : `${(mc.value * 1000).toFixed(1)} mm, ${mc.link} – ${mc.obstacle_name || 'obstacle ' + mc.obstacle}`
      // A refused step reports the clearance its check found; the arm drawn holds its last
      // safe configuration.
      + (HELD.has(f.outcome) ? ' (as checked this step; the arm holds)' : '');
  const seq = document.getElementById('seq');
  seq.dataset.seq = f ? String(f.seq) : '';
  seq.textContent = f ? (f.seq !== undefined ? `seq ${f.seq}, ${f.replies} replies` : `row ${f.row}`) : '–';
  document.getElementById('errors').textContent = f && f.position_error !== null && f.position_error !== undefined
    ? `${(f.position_error * 1000).toFixed(3)} mm, ${fmt(f.orientation_error, 5)} rad` : '–';
  const bounds = sceneBounds(arms.map((a) => a.robot), world);
  const closest = mc ? mc.obstacle : null;
  let drawn = 0;
  for (const v of VIEWS) drawn = drawView(v, bounds, world, arms, closest);
  document.getElementById('views').dataset.obstacles = String(drawn);
  drawStrip(sel.history || [], now);
}

// ---- live ----
async function ensureRobots() {
  if (S.robots.size) return;
  const r = await api('api/robots');
  for (const robot of r.robots) S.robots.set(robot.name, robot);
}

async function ensureWorld(s) {
  const have = S.worlds.get(s.id);
  if (have && have.version === s.world_version) return have;
  const w = await api(`api/sessions/${s.id}/world`);
  S.worlds.set(s.id, w);
  return w;
}

function sessionButtons() {
  const nav = document.getElementById('sessions');
  const ids = S.sessions.map((s) => s.id).join(',');
  if (nav.dataset.ids === ids) {
    for (const b of nav.children) b.classList.toggle('selected', Number(b.dataset.id) === S.selected);
    return;
  }
  nav.dataset.ids = ids;
  while (nav.firstChild) nav.removeChild(nav.firstChild);
  for (const s of S.sessions) {
    const b = document.createElement('button');
    b.type = 'button';
    b.dataset.id = s.id;
    b.textContent = `${s.robot} · ${s.world || 'private world'} · #${s.id}`;
    b.classList.toggle('selected', s.id === S.selected);
    b.addEventListener('click', () => { S.selected = s.id; });
    nav.appendChild(b);
  }
}

async function poll() {
  try {
    await ensureRobots();
    const live = await api('api/live');
    S.sessions = live.sessions;
    for (const s of live.sessions) {
      if (!s.frame) continue;
      const h = S.history.get(s.id) || [];
      const f = s.frame;
      if (!h.length || h[h.length - 1].replies !== f.replies) {
        h.push({ t: f.time, replies: f.replies, alpha: f.alpha, lo: f.band ? f.band[0] : null, hi: f.band ? f.band[1] : null, held: HELD.has(f.outcome) });
        while (h.length && h[0].t < f.time - STRIP_SECONDS - 1) h.shift();
      }
      S.history.set(s.id, h);
    }
    for (const id of S.history.keys()) if (!live.sessions.some((s) => s.id === id)) S.history.delete(id);
    if (!live.sessions.some((s) => s.id === S.selected)) S.selected = live.sessions.length ? live.sessions[0].id : null;
    sessionButtons();
    const sel = live.sessions.find((s) => s.id === S.selected);
    if (!sel) {
      status('no open session on the robots this token may use; waiting');
      document.body.dataset.state = 'waiting';
      return;
    }
    const world = await ensureWorld(sel);
    // Every session in the same named world is one scene (the robots of a cell).
    const together = live.sessions.filter((s) => s.id === sel.id || (sel.world && s.world === sel.world));
    const arms = together.filter((s) => S.robots.has(s.robot)).map((s) => ({
      robot: S.robots.get(s.robot), points: s.frame && s.frame.points, main: s.id === sel.id,
      closestLink: s.frame && s.frame.min_clearance ? s.frame.min_clearance.link : null,
    }));
    const robot = S.robots.get(sel.robot);
    render({ frame: sel.frame, robot, history: S.history.get(sel.id) }, arms, world, sel.frame ? sel.frame.time : live.time);
    status(`live · ${live.sessions.length} session(s) · ${new Date().toLocaleTimeString()}`);
    document.body.dataset.state = sel.frame ? 'live' : 'waiting';
  } catch (e) {
    status(String(e.message || e), true);
    document.body.dataset.state = 'error';
    if (String(e.message).startsWith('401')) S.robots.clear();
  }
}

function liveLoop() {
  // At most 30 polls a second, one in flight at a time.
  const tick = async () => {
    const began = performance.now();
    await poll();
    setTimeout(tick, Math.max(0, POLL_MS - (performance.now() - began)));
  };
  tick();
}

// ---- offline ----
function parseCsv(text) {
  const lines = text.split(/\r?\n/).filter((l) => l.trim().length);
  if (!lines.length) throw new Error('empty file');
  const head = lines[0].split(',').map((h) => h.trim());
  const col = (n) => head.indexOf(n);
  const qi = [1, 2, 3, 4, 5, 6, 7].map((i) => col('q' + i));
  if (qi.some((i) => i < 0) || col('outcome') < 0 || col('alpha') < 0) {
    throw new Error('not a path, resolve or demo CSV: needs a header with outcome, alpha and q1..q7');
  }
  const num = (s) => (s === undefined || s.trim() === '' ? null : Number(s));
  const dt = Number(document.getElementById('dt').value) || 0.01;
  const rows = [];
  for (let i = 1; i < lines.length; i++) {
    const c = lines[i].split(',');
    const q = qi.map((j) => num(c[j]));
    const t = col('t') >= 0 ? num(c[col('t')]) : (i - 1) * dt;
    const lo = col('arc_lo') >= 0 ? num(c[col('arc_lo')]) : null;
    const hi = col('arc_hi') >= 0 ? num(c[col('arc_hi')]) : null;
    rows.push({
      t, row: col('row') >= 0 ? num(c[col('row')]) : i - 1,
      outcome: c[col('outcome')], alpha: num(c[col('alpha')]),
      q: q.every((x) => x !== null) ? q : null,
      band: lo !== null && hi !== null ? [lo, hi] : null,
      clearance_value: col('min_clearance') >= 0 ? num(c[col('min_clearance')]) : null,
      position_error: col('position_error') >= 0 ? num(c[col('position_error')]) : null,
      orientation_error: col('orientation_error') >= 0 ? num(c[col('orientation_error')]) : null,
      binding: col('binding') >= 0 && c.slice(col('binding')).join(',').trim() ? { text: c.slice(col('binding')).join(',').trim() } : null,
    });
  }
  return rows;
}

function showRow(i) {
  const robot = S.offline.robot, world = S.offline.world;
  const r = S.rows[i];
  if (!r) return;
  const points = r.q ? armPoints(robot, r.q) : null;
  const history = S.rows.slice(0, i + 1).map((x) => ({ t: x.t, alpha: x.alpha, lo: x.band ? x.band[0] : null, hi: x.band ? x.band[1] : null, held: HELD.has(x.outcome) }));
  render({ frame: r, robot, history }, [{ robot, points, main: true }], world, r.t);
  document.getElementById('time').textContent = `t = ${fmt(r.t, 3)} s, row ${r.row} of ${S.rows.length}`;
  document.body.dataset.state = 'playback';
}

function offlineSetup() {
  document.getElementById('offline-controls').hidden = false;
  document.getElementById('auth').hidden = true;
  document.getElementById('mode').textContent = `offline · ${S.offline.robot.name}` + (S.offline.world ? ` · world ${S.offline.world.name}` : '');
  const slider = document.getElementById('slider');
  slider.addEventListener('input', () => showRow(Number(slider.value)));
  document.getElementById('csv').addEventListener('change', async (e) => {
    const file = e.target.files[0];
    if (!file) return;
    try {
      S.rows = parseCsv(await file.text());
      slider.max = String(Math.max(0, S.rows.length - 1));
      slider.value = '0';
      showRow(0);
      status(`${file.name}: ${S.rows.length} rows`);
    } catch (err) { status(String(err.message || err), true); }
  });
  const play = document.getElementById('play');
  play.addEventListener('click', () => {
    S.playing = !S.playing;
    play.textContent = S.playing ? 'pause' : 'play';
    let last = performance.now();
    const step = (now) => {
      if (!S.playing || !S.rows.length) return;
      // Real time: advance to the row whose t has been reached.
      let i = Number(slider.value);
      const target = S.rows[i].t + (now - last) / 1000;
      last = now;
      while (i + 1 < S.rows.length && S.rows[i + 1].t <= target) i++;
      if (i + 1 >= S.rows.length) { S.playing = false; play.textContent = 'play'; }
      slider.value = String(i);
      showRow(i);
      requestAnimationFrame(step);
    };
    requestAnimationFrame(step);
  });
  render({ frame: null, robot: S.offline.robot, history: [] }, [{ robot: S.offline.robot, points: armPoints(S.offline.robot, [0, 0, 0, 0, 0, 0, 0]), main: true }], S.offline.world, 0);
  status('open a CSV to play it back');
  document.body.dataset.state = 'offline';
}

function main() {
  const data = document.getElementById('offline');
  if (data) {
    S.offline = JSON.parse(data.textContent);
    offlineSetup();
    return;
  }
  document.getElementById('mode').textContent = 'live';
  const input = document.getElementById('token');
  input.value = token();
  document.getElementById('auth').addEventListener('submit', (e) => {
    e.preventDefault();
    sessionStorage.setItem(TOKEN_KEY, input.value.trim());
    S.robots.clear();
    S.worlds.clear();
  });
  liveLoop();
}

// For tests and the console: the DH chain the offline page moves the arm with.
window.elbowroom = { armPoints, state: S };
main();
