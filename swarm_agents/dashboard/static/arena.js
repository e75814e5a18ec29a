// The arena view: obstacles, trails, the enforced tree, uncertainty ellipses, the robots' estimates (or the
// measurements), true positions, task targets. When the telemetry carries the robots' own estimates, each robot's
// hollow marker is its estimate with the confidence ellipse of its posterior covariance (axes computed by the
// dashboard server, frame.est_ellipses); otherwise the marker is the measurement with the sensor covariance's
// ellipse (scene.sensor_ellipse). World coordinates in metres, y up; equal scale on both axes; the view only grows within a run
// (so the picture does not jump), and starts over when the run restarts.
import { pct } from "./charts.js";
import { alpha, groupColor, groupName } from "./colors.js";

const MARGIN_M = 0.18;
const PAD_PX = 28;

function niceStep(span) {
  const raw = span / 8;
  const p = Math.pow(10, Math.floor(Math.log10(raw)));
  for (const m of [1, 2, 2.5, 5, 10]) if (m * p >= raw) return m * p;
  return 10 * p;
}

// Semi-axes and angle of the `confidence` ellipse of a 2-D Gaussian (chi-square, 2 degrees of freedom).
export function ellipseOf(cov, confidence) {
  if (!cov) return null;
  const [[a, b], [, d]] = cov;
  const k = Math.sqrt(-2 * Math.log(1 - confidence));
  const mean = (a + d) / 2, diff = (a - d) / 2, root = Math.hypot(diff, b);
  return { major: k * Math.sqrt(Math.max(mean + root, 0)), minor: k * Math.sqrt(Math.max(mean - root, 0)),
           theta: 0.5 * Math.atan2(2 * b, a - d) };
}

export class Arena {
  constructor(canvas, tooltip) {
    this.canvas = canvas;
    this.tooltip = tooltip;
    this.ctx = canvas.getContext("2d");
    this.scene = {};
    this.bounds = null;
    this.frame = null;
    this.trail = [];
    this.opts = { ellipses: true, measured: true, edges: true, trails: true, targets: true };
    this.hover = -1;
    this.robotsDrawn = 0;
    canvas.addEventListener("mousemove", (e) => this._onMove(e));
    canvas.addEventListener("mouseleave", () => { this.hover = -1; this.tooltip.hidden = true; this.draw(); });
  }

  setScene(scene) {
    this.scene = scene || {};
    const e = this.scene.sensor_ellipse;
    this.ellipse = e ? { major: e[0], minor: e[1], theta: e[2] }
                     : ellipseOf(this.scene.sensor_cov, this.scene.confidence || 0.9);
  }

  // True when the latest frame has the robots' own estimates (then markers and ellipses are the estimates').
  hasEstimates() { return Boolean(this.frame && this.frame.estimates && this.frame.est_ellipses); }

  reset() { this.bounds = null; }

  _grow(x, y, r = 0) {
    const b = this.bounds || { x0: Infinity, x1: -Infinity, y0: Infinity, y1: -Infinity };
    b.x0 = Math.min(b.x0, x - r); b.x1 = Math.max(b.x1, x + r);
    b.y0 = Math.min(b.y0, y - r); b.y1 = Math.max(b.y1, y + r);
    this.bounds = b;
  }

  _fit(frame) {
    const r = this.scene.obstacle_radius_m || 0.2;
    for (const [x, y] of this.scene.obstacles || []) this._grow(x, y, r);
    if (frame) {
      for (const [x, y] of frame.truth) this._grow(x, y, MARGIN_M);
      for (const [x, y] of frame.targets) this._grow(x, y, MARGIN_M);
    }
  }

  _transform() {
    const c = this.canvas, dpr = window.devicePixelRatio || 1;
    const w = c.clientWidth, h = c.clientHeight;
    if (c.width !== Math.round(w * dpr) || c.height !== Math.round(h * dpr)) {
      c.width = Math.round(w * dpr); c.height = Math.round(h * dpr);
    }
    const b = this.bounds || { x0: -1, x1: 1, y0: -1, y1: 1 };
    const sx = (w - 2 * PAD_PX) / Math.max(b.x1 - b.x0, 1e-6), sy = (h - 2 * PAD_PX) / Math.max(b.y1 - b.y0, 1e-6);
    const s = Math.max(1e-6, Math.min(sx, sy));
    const cx = (b.x0 + b.x1) / 2, cy = (b.y0 + b.y1) / 2;
    return { w, h, dpr, s, px: (x) => w / 2 + (x - cx) * s, py: (y) => h / 2 - (y - cy) * s,
             wx: (px) => cx + (px - w / 2) / s, wy: (py) => cy - (py - h / 2) / s };
  }

  update(frame, trail) {
    this.frame = frame;
    this.trail = trail || [];
    this._fit(frame);
    this.draw();
  }

  draw() {
    const ctx = this.ctx, T = this._transform(), frame = this.frame, sc = this.scene;
    this.T = T;
    ctx.setTransform(T.dpr, 0, 0, T.dpr, 0, 0);
    ctx.clearRect(0, 0, T.w, T.h);
    ctx.fillStyle = "#fbfcfd";
    ctx.fillRect(0, 0, T.w, T.h);
    this._grid(T);
    const names = sc.group_names || [];
    // obstacles
    const r = sc.obstacle_radius_m || 0.2;
    for (const [x, y] of sc.obstacles || []) {
      ctx.beginPath(); ctx.arc(T.px(x), T.py(y), r * T.s, 0, 2 * Math.PI);
      ctx.fillStyle = "rgba(100, 110, 128, 0.28)"; ctx.fill();
      ctx.lineWidth = 1.5; ctx.strokeStyle = "rgba(75, 85, 99, 0.75)"; ctx.stroke();
      ctx.save(); ctx.clip();
      ctx.strokeStyle = "rgba(75, 85, 99, 0.25)"; ctx.lineWidth = 1;
      for (let k = -2 * r; k <= 2 * r; k += r / 3) {
        ctx.beginPath(); ctx.moveTo(T.px(x + k - r), T.py(y - r)); ctx.lineTo(T.px(x + k + r), T.py(y + r)); ctx.stroke();
      }
      ctx.restore();
    }
    if (!frame) { this.robotsDrawn = 0; return; }
    const groups = frame.groups, n = frame.truth.length;
    const colors = groups.map((g) => groupColor(g, names));
    // trails
    if (this.opts.trails && this.trail.length > 1) {
      ctx.lineWidth = 1.6; ctx.lineJoin = "round";
      for (let i = 0; i < n; i++) {
        ctx.beginPath();
        let started = false;
        for (const [, pts] of this.trail) {
          if (!pts[i]) continue;
          const X = T.px(pts[i][0]), Y = T.py(pts[i][1]);
          if (!started) { ctx.moveTo(X, Y); started = true; } else ctx.lineTo(X, Y);
        }
        ctx.strokeStyle = alpha(colors[i], 0.28); ctx.stroke();
      }
    }
    // targets
    if (this.opts.targets) {
      const t = 4.5;
      ctx.lineWidth = 2;
      for (let i = 0; i < n; i++) {
        const X = T.px(frame.targets[i][0]), Y = T.py(frame.targets[i][1]);
        ctx.strokeStyle = alpha(colors[i], 0.7);
        ctx.beginPath(); ctx.moveTo(X - t, Y - t); ctx.lineTo(X + t, Y + t); ctx.moveTo(X - t, Y + t); ctx.lineTo(X + t, Y - t);
        ctx.stroke();
      }
    }
    // uncertainty ellipses: around each robot's estimate (its posterior), else around the measurement (sensor)
    const useEst = this.hasEstimates();
    const marks = useEst ? frame.estimates : frame.measured;
    this.ellipsesDrawn = 0;
    if (this.opts.ellipses && (useEst || this.ellipse)) {
      for (let i = 0; i < n; i++) {
        const p = marks[i], e = useEst ? frame.est_ellipses[i] : [this.ellipse.major, this.ellipse.minor, this.ellipse.theta];
        if (!p || !e) continue;
        ctx.beginPath();
        ctx.ellipse(T.px(p[0]), T.py(p[1]), Math.max(e[0] * T.s, 0.5), Math.max(e[1] * T.s, 0.5), -e[2], 0, 2 * Math.PI);
        ctx.fillStyle = alpha(colors[i], 0.08); ctx.fill();
        ctx.lineWidth = 1.1; ctx.strokeStyle = alpha(colors[i], 0.5); ctx.stroke();
        this.ellipsesDrawn += 1;
      }
    }
    // the enforced tree
    if (this.opts.edges) {
      ctx.lineWidth = 2.2; ctx.strokeStyle = "rgba(31, 41, 55, 0.82)"; ctx.lineCap = "round";
      ctx.beginPath();
      for (const [a, b] of frame.edges) {
        if (a >= n || b >= n) continue;
        ctx.moveTo(T.px(frame.truth[a][0]), T.py(frame.truth[a][1]));
        ctx.lineTo(T.px(frame.truth[b][0]), T.py(frame.truth[b][1]));
      }
      ctx.stroke();
    }
    // estimates (or measurements): a hollow marker joined to the true position by its error
    if (this.opts.measured) {
      if (useEst) { // the raw measurements as small dots, for comparison
        for (let i = 0; i < n; i++) {
          const [mx, my] = frame.measured[i];
          ctx.beginPath(); ctx.arc(T.px(mx), T.py(my), 1.6, 0, 2 * Math.PI);
          ctx.fillStyle = alpha(colors[i], 0.6); ctx.fill();
        }
      }
      for (let i = 0; i < n; i++) {
        const p = marks[i];
        if (!p) continue;
        const [tx, ty] = frame.truth[i];
        ctx.beginPath(); ctx.moveTo(T.px(tx), T.py(ty)); ctx.lineTo(T.px(p[0]), T.py(p[1]));
        ctx.lineWidth = 1; ctx.strokeStyle = alpha(colors[i], 0.55); ctx.stroke();
        ctx.beginPath(); ctx.arc(T.px(p[0]), T.py(p[1]), 3, 0, 2 * Math.PI);
        ctx.fillStyle = "#ffffff"; ctx.fill();
        ctx.lineWidth = 1.6; ctx.strokeStyle = colors[i]; ctx.stroke();
      }
    }
    // robots at their true positions
    const rr = Math.max(5.5, ((sc.robot_diameter_m || 0.03) / 2) * T.s);
    for (let i = 0; i < n; i++) {
      const X = T.px(frame.truth[i][0]), Y = T.py(frame.truth[i][1]);
      ctx.beginPath(); ctx.arc(X, Y, i === this.hover ? rr + 2.5 : rr, 0, 2 * Math.PI);
      ctx.fillStyle = colors[i]; ctx.fill();
      ctx.lineWidth = 1.8; ctx.strokeStyle = "#ffffff"; ctx.stroke();
    }
    if (this.hover >= 0 && this.hover < n) {
      const X = T.px(frame.truth[this.hover][0]), Y = T.py(frame.truth[this.hover][1]);
      ctx.beginPath(); ctx.arc(X, Y, rr + 5, 0, 2 * Math.PI);
      ctx.lineWidth = 2; ctx.strokeStyle = "#111827"; ctx.stroke();
    }
    this.robotsDrawn = n;
    this._scaleBar(T);
  }

  _grid(T) {
    const ctx = this.ctx, x0 = T.wx(0), x1 = T.wx(T.w), y0 = T.wy(T.h), y1 = T.wy(0);
    const step = niceStep(Math.max(x1 - x0, y1 - y0));
    ctx.lineWidth = 1;
    ctx.font = "11px system-ui, sans-serif";
    ctx.fillStyle = "#9aa3b2";
    for (let x = Math.ceil(x0 / step) * step; x <= x1; x += step) {
      const X = Math.round(T.px(x)) + 0.5;
      ctx.strokeStyle = Math.abs(x) < 1e-9 ? "#cfd5df" : "#eceff4";
      ctx.beginPath(); ctx.moveTo(X, 0); ctx.lineTo(X, T.h); ctx.stroke();
      ctx.fillText(`${+x.toFixed(2)}`, X + 3, T.h - 6);
    }
    for (let y = Math.ceil(y0 / step) * step; y <= y1; y += step) {
      const Y = Math.round(T.py(y)) + 0.5;
      ctx.strokeStyle = Math.abs(y) < 1e-9 ? "#cfd5df" : "#eceff4";
      ctx.beginPath(); ctx.moveTo(0, Y); ctx.lineTo(T.w, Y); ctx.stroke();
      ctx.fillText(`${+y.toFixed(2)}`, 4, Y - 3);
    }
  }

  _scaleBar(T) {
    const ctx = this.ctx, len = niceStep((T.w / T.s) * 0.8);
    const X1 = T.w - 16, X0 = X1 - len * T.s, Y = T.h - 16;
    ctx.strokeStyle = "#374151"; ctx.lineWidth = 2;
    ctx.beginPath(); ctx.moveTo(X0, Y - 4); ctx.lineTo(X0, Y); ctx.lineTo(X1, Y); ctx.lineTo(X1, Y - 4); ctx.stroke();
    ctx.fillStyle = "#374151"; ctx.font = "11px system-ui, sans-serif"; ctx.textAlign = "center";
    ctx.fillText(`${+len.toFixed(2)} m`, (X0 + X1) / 2, Y - 6);
    ctx.textAlign = "left";
  }

  _onMove(e) {
    const frame = this.frame, T = this.T;
    if (!frame || !T) return;
    const rect = this.canvas.getBoundingClientRect();
    const mx = e.clientX - rect.left, my = e.clientY - rect.top;
    let best = -1, bestD = 14;
    frame.truth.forEach(([x, y], i) => {
      const d = Math.hypot(T.px(x) - mx, T.py(y) - my);
      if (d < bestD) { bestD = d; best = i; }
    });
    if (best !== this.hover) { this.hover = best; this.draw(); }
    const tip = this.tooltip;
    if (best < 0) { tip.hidden = true; return; }
    const [tx, ty] = frame.truth[best], [qx, qy] = frame.measured[best], [cx, cy] = frame.targets[best];
    const deg = frame.edges.filter(([a, b]) => a === best || b === best).length;
    tip.innerHTML = "";
    const cm = (x, y) => `${(Math.hypot(x - tx, y - ty) * 100).toFixed(1)} cm`;
    const lines = [
      `robot ${best} · ${groupName(frame.groups[best], this.scene.group_names)}`,
      `true (${tx.toFixed(3)}, ${ty.toFixed(3)}) m`,
      `measured (${qx.toFixed(3)}, ${qy.toFixed(3)}) · error ${cm(qx, qy)}`,
    ];
    const est = this.hasEstimates() ? frame.estimates[best] : null, el = est ? frame.est_ellipses[best] : null;
    if (est) lines.push(`estimate (${est[0].toFixed(3)}, ${est[1].toFixed(3)}) · error ${cm(est[0], est[1])}`);
    if (el) lines.push(`${pct(this.scene.confidence)} ellipse ${(el[0] * 100).toFixed(1)} × ${(el[1] * 100).toFixed(1)} cm (semi-axes)`);
    lines.push(`target ${(Math.hypot(cx - tx, cy - ty)).toFixed(3)} m away · ${deg} tree edge${deg === 1 ? "" : "s"}`);
    lines.forEach((t, k) => { const d = document.createElement("div"); d.textContent = t; if (!k) d.style.fontWeight = "650"; tip.appendChild(d); });
    tip.hidden = false;
    tip.style.left = `${Math.min(mx + 14, rect.width - 250)}px`;
    tip.style.top = `${Math.max(4, my - 10)}px`;
  }
}
