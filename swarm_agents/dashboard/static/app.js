// The dashboard page: one Server-Sent Events stream (/api/events) feeds the arena, the KPI tiles and the charts.
// The first event is a snapshot (everything so far), then updates; a restart of the run arrives as a new snapshot
// with a higher epoch. window.__dashboard exposes a small debug state (read by the browser test).
import { Arena } from "./arena.js";
import { Chart, fmt, pct } from "./charts.js";
import { alpha, groupColor, groupName } from "./colors.js";

const CHARTS = [
  { id: "margin", title: "Safety margin", unit: "m", danger: 0,
    help: "Smallest true clearance over robot pairs and obstacles (m); below 0 is a safety violation",
    series: [{ key: "safety_margin", label: "safety margin", color: "#0f766e" }] },
  { id: "lambda2", title: "Connectivity λ₂", danger: 0, zero: true,
    help: "Algebraic connectivity of the true communication graph: 0 means the swarm (or a subgroup) split",
    series: [{ key: "lambda2", label: "global", color: "#2563eb" },
             { key: "lambda2_min_subgroup", label: "weakest subgroup", color: "#d97706" }] },
  { id: "perturbation", title: "Control perturbation ‖u − u_nom‖", zero: true,
    series: [{ key: "perturbation", label: "perturbation", color: "#7c3aed" }] },
  { id: "task", title: "Task distance", unit: "m", zero: true,
    series: [{ key: "task_distance", label: "task distance", color: "#0891b2" }] },
  { id: "iterations", title: "ADMM iterations · tree rounds", zero: true, integer: true,
    note: "not in this run's telemetry",
    series: [{ key: "admm_iterations", label: "ADMM iterations (max)", color: "#db2777" },
             { key: "tree_rounds", label: "tree rounds", color: "#4b5563" }] },
  { id: "dropped", title: "Dropped messages per step", zero: true, integer: true,
    help: "Commands the sim did not get in time (run telemetry) and malformed telemetry this dashboard dropped",
    series: [{ key: "missing_commands", label: "missing commands", color: "#dc2626" },
             { key: "bad_telemetry", label: "malformed telemetry", color: "#f59e0b" }] },
];
const TRAIL_MAX = 40;

const $ = (id) => document.getElementById(id);
const S = { epoch: -1, seq: 0, scene: {}, frame: null, rows: [], trail: [], info: {}, events: 0, renders: 0,
            offline: false, legendKey: "" };
const arena = new Arena($("arena"), $("tooltip"));
const chartsEl = $("charts");
const charts = CHARTS.map((spec) => new Chart(chartsEl, spec));

for (const [id, key] of [["t-ellipses", "ellipses"], ["t-measured", "measured"], ["t-edges", "edges"],
                         ["t-trails", "trails"], ["t-targets", "targets"]]) {
  $(id).addEventListener("change", (e) => { arena.opts[key] = e.target.checked; arena.draw(); });
}

function mergeByStep(list, items, stepOf, max) {
  for (const it of items) {
    while (list.length && stepOf(list[list.length - 1]) >= stepOf(it)) list.pop();
    list.push(it);
  }
  if (max && list.length > max) list.splice(0, list.length - max);
}

function onSnapshot(doc) {
  const restarted = S.epoch >= 0 && doc.epoch > S.epoch;
  S.epoch = doc.epoch; S.seq = doc.seq; S.scene = doc.scene || {}; S.frame = doc.frame;
  S.rows = doc.rows || []; S.trail = (doc.trail || []).slice(-TRAIL_MAX); S.info = doc.info || {};
  arena.setScene(S.scene);
  arena.reset();
  if (restarted) toast(`Run restarted at step ${doc.frame ? doc.frame.step : 0}: history cleared`);
  schedule();
}

function onUpdate(doc) {
  if (doc.epoch !== S.epoch) return; // a snapshot of the new epoch follows
  S.seq = doc.seq; S.info = doc.info || S.info;
  if (doc.frame) S.frame = doc.frame;
  mergeByStep(S.rows, doc.rows || [], (r) => r.step, 0);
  mergeByStep(S.trail, doc.trail || [], (t) => t[0], TRAIL_MAX);
  schedule();
}

let pending = false;
function schedule() {
  if (pending) return;
  pending = true;
  const run = () => { if (pending) { pending = false; render(); } };
  requestAnimationFrame(run);
  setTimeout(run, 250); // a hidden tab gets no animation frames
}

function toast(text) {
  const t = $("toast");
  t.textContent = text; t.hidden = false;
  clearTimeout(toast.timer);
  toast.timer = setTimeout(() => { t.hidden = true; }, 4000);
}

function statusOf() { return S.offline ? "offline" : (S.info.status || "no data"); }

function setKpi(id, value, sub, level) {
  const el = $(id);
  el.querySelector(".v").textContent = value;
  el.querySelector(".s").textContent = sub;
  el.className = `kpi${level ? " " + level : ""}`;
}

function minOf(key) {
  let m = null;
  for (const r of S.rows) { const v = r[key]; if (v !== null && v !== undefined && (m === null || v < m)) m = v; }
  return m;
}

function renderHeader() {
  const sc = S.scene, st = statusOf(), f = S.frame;
  const parts = [sc.scenario, sc.method, sc.seed !== null && sc.seed !== undefined ? `seed ${sc.seed}` : null,
                 sc.namespace ? `namespace ${sc.namespace}` : null].filter(Boolean);
  $("runid").textContent = parts.join(" · ") || "unknown run";
  const pill = $("status");
  pill.dataset.status = st;
  $("status-text").textContent = st === "offline" ? "dashboard offline" : st;
  $("step").textContent = f ? String(f.step) : "–";
  $("step-of").textContent = f && sc.steps && f.step < sc.steps ? ` / ${sc.steps - 1}` : "";
  $("time").textContent = f && sc.dt_s ? `t = ${(f.step * sc.dt_s).toFixed(2)} s` : "";
  document.title = f ? `${st === "running" ? "▶" : "■"} step ${f.step} · Dec-LCT swarm` : "Dec-LCT swarm dashboard";
}

function renderKpis() {
  const f = S.frame, m = (f && f.metrics) || {}, last = S.rows.length ? S.rows[S.rows.length - 1] : {};
  const val = (k) => (m[k] !== undefined && m[k] !== null ? m[k] : last[k]);
  const margin = val("safety_margin"), mm = minOf("safety_margin");
  setKpi("kpi-margin", margin === undefined || margin === null ? "–" : `${fmt(margin)} m`,
         `run min ${fmt(mm)} m`,
         margin === undefined || margin === null ? "" : margin < 0 ? "bad" : mm !== null && mm < 0 ? "warn" : "ok");
  for (const [id, key] of [["kpi-l2", "lambda2"], ["kpi-l2s", "lambda2_min_subgroup"]]) {
    const v = val(key), mn = minOf(key);
    const dead = v !== undefined && v !== null && v <= 1e-9;
    setKpi(id, v === undefined || v === null ? "–" : dead ? "disconnected" : fmt(v),
           `${key === "lambda2" ? "" : "weakest · "}run min ${fmt(mn)}`,
           v === undefined || v === null ? "" : dead ? "bad" : mn !== null && mn <= 1e-9 ? "warn" : "ok");
  }
  const coll = val("collisions");
  let total = 0;
  for (const r of S.rows) total += r.collisions || 0;
  setKpi("kpi-coll", coll === undefined || coll === null ? "–" : String(coll), `${total} over the run`,
         coll === undefined || coll === null ? "" : coll > 0 ? "bad" : total > 0 ? "warn" : "ok");
  const task = val("task_distance");
  const first = S.rows.length ? S.rows[0].task_distance : null;
  setKpi("kpi-task", task === undefined || task === null ? "–" : `${fmt(task)} m`,
         first !== null && first !== undefined ? `from ${fmt(first)} m` : "mean to target", "");
  const n = f ? f.n : 0;
  setKpi("kpi-tree", f ? String(f.edges.length) : "–", f ? `spanning needs ${Math.max(n - 1, 0)}` : "enforced",
         f ? (f.edges.length >= n - 1 ? "ok" : "warn") : "");
  const alive = S.info.alive;
  if (alive && f) {
    const live = alive.filter((i) => i < n).length;
    setKpi("kpi-agents", `${live}/${n}`, "agents alive (liveliness)", live < n ? "warn" : "ok");
  } else {
    setKpi("kpi-agents", f ? String(n) : "–", "in telemetry", "");
  }
  const bad = S.info.dropped || 0, reasons = S.info.dropped_by_reason || {};
  const top = Object.entries(reasons).sort((a, b) => b[1] - a[1]).slice(0, 2).map(([k, v]) => `${k} ${v}`).join(", ");
  setKpi("kpi-bad", String(bad), bad ? top : "malformed, dropped", bad ? "warn" : "ok");
}

function legendIcon(kind, color) {
  const c = document.createElement("canvas"), dpr = window.devicePixelRatio || 1;
  c.width = 22 * dpr; c.height = 14 * dpr; c.style.width = "22px"; c.style.height = "14px";
  const g = c.getContext("2d");
  g.scale(dpr, dpr);
  if (kind === "robot") { g.beginPath(); g.arc(11, 7, 5, 0, 7); g.fillStyle = color; g.fill(); g.strokeStyle = "#fff"; g.lineWidth = 1.5; g.stroke(); }
  if (kind === "measured") {
    g.beginPath(); g.ellipse(11, 7, 10, 6, 0, 0, 7); g.fillStyle = alpha(color, 0.1); g.fill();
    g.strokeStyle = alpha(color, 0.5); g.lineWidth = 1; g.stroke();
    g.beginPath(); g.arc(11, 7, 2.6, 0, 7); g.fillStyle = "#fff"; g.fill(); g.strokeStyle = color; g.lineWidth = 1.5; g.stroke();
  }
  if (kind === "dot") { g.beginPath(); g.arc(11, 7, 2, 0, 7); g.fillStyle = alpha(color, 0.7); g.fill(); }
  if (kind === "edge") { g.beginPath(); g.moveTo(2, 10); g.lineTo(20, 4); g.strokeStyle = "rgba(31,41,55,0.85)"; g.lineWidth = 2.2; g.stroke(); }
  if (kind === "target") { g.beginPath(); g.moveTo(7, 3); g.lineTo(15, 11); g.moveTo(7, 11); g.lineTo(15, 3); g.strokeStyle = color; g.lineWidth = 2; g.stroke(); }
  if (kind === "obstacle") { g.beginPath(); g.arc(11, 7, 6, 0, 7); g.fillStyle = "rgba(100,110,128,0.3)"; g.fill(); g.strokeStyle = "rgba(75,85,99,0.8)"; g.lineWidth = 1.3; g.stroke(); }
  if (kind === "trail") { g.beginPath(); g.moveTo(2, 11); g.quadraticCurveTo(11, -2, 20, 9); g.strokeStyle = alpha(color, 0.4); g.lineWidth = 1.6; g.stroke(); }
  return c;
}

function renderLegend() {
  const f = S.frame, names = S.scene.group_names || [];
  const counts = new Map();
  if (f) for (const g of f.groups) counts.set(g, (counts.get(g) || 0) + 1);
  const est = arena.hasEstimates();
  // the raw estimator's estimate is the measurement itself: then say so instead of listing both
  const raw = est && f.estimates.every((e, i) => !e || (Math.abs(e[0] - f.measured[i][0]) < 1e-4 &&
                                                         Math.abs(e[1] - f.measured[i][1]) < 1e-4));
  const key = JSON.stringify([...counts.entries()].sort()) + names.join(",") + (arena.ellipse ? "e" : "") +
    (est ? "E" : "") + (raw ? "R" : "") + (S.scene.estimator || "");
  if (key === S.legendKey) return;
  S.legendKey = key;
  const el = $("legend");
  el.innerHTML = "";
  const item = (node, label, cls) => {
    const s = document.createElement("span"); s.className = "item";
    s.appendChild(node);
    const t = document.createElement("span"); t.textContent = label; if (cls) t.className = cls;
    s.appendChild(t); el.appendChild(s);
  };
  for (const [g, c] of [...counts.entries()].sort((a, b) => a[0] - b[0])) {
    const sw = document.createElement("span"); sw.className = "sw"; sw.style.background = groupColor(g, names);
    item(sw, `${groupName(g, names)} (${c})`, "name");
  }
  const sep = document.createElement("span"); sep.className = "sep"; el.appendChild(sep);
  const grey = "#4b5563";
  item(legendIcon("robot", grey), "true position");
  const conf = `${pct(S.scene.confidence)} (σ_s)`;
  if (raw) {
    item(legendIcon("measured", grey), `estimate = measurement, ${conf} ellipse of its covariance`);
  } else if (est) {
    const kf = S.scene.estimator === "kalman";
    item(legendIcon("measured", grey), `${kf ? "Kalman estimate" : "estimate"}, ${conf} ellipse of its ${kf ? "posterior " : ""}covariance`);
    item(legendIcon("dot", grey), "raw measurement");
  } else {
    item(legendIcon("measured", grey), arena.ellipse ? `measured, ${conf} ellipse of the sensor covariance` : "measured (covariance unknown)");
  }
  $("t-measured-label").textContent = est ? "estimates" : "measured";
  item(legendIcon("edge", grey), "enforced tree edge");
  item(legendIcon("target", grey), "task target");
  item(legendIcon("trail", grey), `last ${TRAIL_MAX} steps`);
  if ((S.scene.obstacles || []).length) item(legendIcon("obstacle", grey), "obstacle");
}

function renderBanner() {
  const b = $("banner"), st = statusOf(), f = S.frame, sc = S.scene;
  let text = "", cls = "";
  if (st === "finished") text = f ? `Run finished · last step ${f.step}` : "Run finished";
  else if (st === "disconnected") {
    const to = (S.info.endpoints || []).join(", ");
    text = `No Zenoh link${to ? " to " + to : ""} · waiting for the run`; cls = "bad";
  }
  else if (st === "offline") { text = "Dashboard server unreachable · retrying"; cls = "bad"; }
  else if (st === "no data") { text = `Waiting for telemetry on ${sc.namespace || "?"}/telemetry/step`; cls = "idle"; }
  b.hidden = !text;
  b.textContent = text;
  b.className = `banner${cls ? " " + cls : ""}`;
}

function renderFoot() {
  const i = S.info, sc = S.scene, el = $("foot");
  const conf = pct(sc.confidence);
  const cov = arena.hasEstimates() ? `${conf} of each robot's ${sc.estimator === "kalman" ? "Kalman posterior" : "estimate"} covariance`
    : sc.sensor_cov ? `${conf} of sensor covariance [[${sc.sensor_cov[0].join(", ")}], [${sc.sensor_cov[1].join(", ")}]] m²` : "sensor covariance unknown";
  const items = [
    ["zenoh links", i.links === null || i.links === undefined ? "n/a" : String(i.links)],
    ["last telemetry", i.since_last_s === null || i.since_last_s === undefined ? "never" : `${i.since_last_s.toFixed(1)} s ago`],
    ["steps received", String(i.received || 0)],
    ["restarts", String(i.restarts || 0)],
    ["history", `${S.rows.length} steps`],
    ["scene from", (sc.sources || []).join(", ") || "telemetry only"],
    ["ellipses", cov],
  ];
  el.innerHTML = "";
  for (const [k, v] of items) {
    const s = document.createElement("span"); s.append(`${k} `);
    const b = document.createElement("b"); b.textContent = v; s.appendChild(b); el.appendChild(s);
  }
}

function render() {
  S.renders += 1;
  renderHeader();
  renderKpis();
  arena.update(S.frame, S.trail);
  renderLegend();
  renderBanner();
  for (const c of charts) c.draw(S.rows);
  renderFoot();
  const st = statusOf();
  document.body.dataset.status = st;
  document.body.dataset.step = S.frame ? String(S.frame.step) : "";
  document.body.dataset.robots = String(arena.robotsDrawn);
  window.__dashboard = { status: st, step: S.frame ? S.frame.step : null, epoch: S.epoch, seq: S.seq,
                         robotsDrawn: arena.robotsDrawn, rows: S.rows.length, events: S.events,
                         renders: S.renders, dropped: S.info.dropped || 0, restarts: S.info.restarts || 0,
                         edges: S.frame ? S.frame.edges.length : 0,
                         ellipses: Boolean(arena.ellipse) || arena.hasEstimates(), estimates: arena.hasEstimates(),
                         ellipsesDrawn: arena.ellipsesDrawn || 0,
                         obstacles: (S.scene.obstacles || []).length };
}

function connect() {
  const es = new EventSource("/api/events");
  es.addEventListener("snapshot", (e) => { S.events += 1; S.offline = false; onSnapshot(JSON.parse(e.data)); });
  es.addEventListener("update", (e) => { S.events += 1; S.offline = false; onUpdate(JSON.parse(e.data)); });
  es.onerror = () => { S.offline = true; schedule(); };
}

new ResizeObserver(() => schedule()).observe(document.querySelector(".grid"));
render();
connect();
