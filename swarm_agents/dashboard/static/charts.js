// Line charts of the per-step history on a canvas. One chart: a title, the current values, one or more series
// (keys of the history rows), an optional danger zone (values at or below a threshold are shaded red).

// Round tick values over [lo, hi], and how many decimals their labels need.
function niceTicks(lo, hi, count = 4, integer = false) {
  const span = hi - lo || Math.abs(hi) || 1;
  const raw = span / count, p = Math.pow(10, Math.floor(Math.log10(raw)));
  let step = 10 * p;
  for (const m of [1, 2, 2.5, 5, 10]) if (m * p >= raw) { step = m * p; break; }
  if (integer) step = Math.max(1, Math.floor(step));
  const out = [];
  for (let v = Math.ceil(lo / step) * step; v <= hi + step * 1e-9; v += step) out.push(Math.abs(v) < step * 1e-9 ? 0 : v);
  const decimals = Math.max(0, Math.min(6, Math.ceil(-Math.log10(step) - 1e-9) + (step / p === 2.5 && step < 10 ? 1 : 0)));
  return { ticks: out, decimals };
}

function tickLabel(v, decimals) {
  const a = Math.abs(v);
  if (a !== 0 && (a < 1e-4 || a >= 1e5)) return v.toExponential(1);
  return v.toFixed(decimals);
}

// A probability as a percentage that keeps the nines: 0.9 -> "90%", 0.999 -> "99.9%", 1 - 1e-5 -> "99.999%".
export function pct(c) {
  const p = (c || 0.9) * 100;
  return `${p >= 99 ? +p.toFixed(4) : Math.round(p)}%`;
}

export function fmt(v, digits = 3) {
  if (v === null || v === undefined || Number.isNaN(v)) return "–";
  const a = Math.abs(v);
  if (a !== 0 && (a < 1e-3 || a >= 1e5)) return v.toExponential(2);
  if (Number.isInteger(v)) return String(v);
  return v.toFixed(a >= 100 ? 1 : digits);
}

export class Chart {
  // spec: {id, title, unit, series: [{key, label, color}], danger: number|undefined, integer: bool, note}
  constructor(parent, spec) {
    this.spec = spec;
    const el = document.createElement("div");
    el.className = "chart";
    el.id = `chart-${spec.id}`;
    el.innerHTML = `<div class="head"><div class="title"></div></div>
      <div class="keys"></div><div class="plot"><canvas></canvas></div>`;
    el.querySelector(".title").textContent = spec.title;
    if (spec.help) el.title = spec.help;
    const keys = el.querySelector(".keys");
    this.values = [];
    for (const s of spec.series) {
      const k = document.createElement("span");
      const sw = document.createElement("i");
      sw.style.background = s.color;
      k.appendChild(sw);
      k.appendChild(document.createTextNode(`${s.label} `));
      const b = document.createElement("b");
      b.style.color = s.color;
      k.appendChild(b);
      keys.appendChild(k);
      this.values.push(b);
    }
    parent.appendChild(el);
    this.el = el;
    this.canvas = el.querySelector("canvas");
    this.ctx = this.canvas.getContext("2d");
  }

  draw(rows) {
    const { spec, canvas, ctx } = this;
    const dpr = window.devicePixelRatio || 1, w = canvas.clientWidth, h = canvas.clientHeight;
    if (canvas.width !== Math.round(w * dpr) || canvas.height !== Math.round(h * dpr)) {
      canvas.width = Math.round(w * dpr); canvas.height = Math.round(h * dpr);
    }
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.clearRect(0, 0, w, h);
    const last = rows.length ? rows[rows.length - 1] : null;
    const present = spec.series.filter((s) => rows.some((r) => r[s.key] !== null && r[s.key] !== undefined));
    // current values beside the series names
    spec.series.forEach((s, k) => {
      const v = last ? last[s.key] : null;
      this.values[k].textContent = v === null || v === undefined ? "" : `${fmt(v)}${spec.unit ? " " + spec.unit : ""}`;
    });
    this.el.dataset.points = String(rows.length);
    const L = 44, R = 8, Tp = 6, B = 18;
    const pw = w - L - R, ph = h - Tp - B;
    ctx.font = "10.5px system-ui, sans-serif";
    if (!rows.length || !present.length) {
      ctx.fillStyle = "#9aa3b2"; ctx.textAlign = "center";
      ctx.fillText(rows.length ? (spec.note || "not reported by this run") : "waiting for telemetry", w / 2, h / 2);
      ctx.textAlign = "left";
      return;
    }
    const x0 = rows[0].step, x1 = Math.max(rows[rows.length - 1].step, x0 + 1);
    let lo = Infinity, hi = -Infinity;
    for (const r of rows) for (const s of present) {
      const v = r[s.key];
      if (v !== null && v !== undefined) { lo = Math.min(lo, v); hi = Math.max(hi, v); }
    }
    if (spec.danger !== undefined) { lo = Math.min(lo, spec.danger); hi = Math.max(hi, spec.danger); }
    if (spec.zero) lo = Math.min(lo, 0);
    if (hi - lo < 1e-12) { // a flat series: centre it (or sit it on zero) in a readable range
      const pad = Math.abs(hi) > 0 ? Math.abs(hi) * 0.25 : 1;
      lo -= pad; hi += pad;
      if (spec.zero && lo < 0 && hi - pad >= 0) lo = 0;
    }
    const padY = (hi - lo) * 0.08; lo -= spec.zero && lo >= 0 ? 0 : padY; hi += padY;
    const X = (s) => L + ((s - x0) / (x1 - x0)) * pw, Y = (v) => Tp + (1 - (v - lo) / (hi - lo)) * ph;
    // danger zone
    if (spec.danger !== undefined && lo < spec.danger) {
      ctx.fillStyle = "rgba(220, 38, 38, 0.08)";
      ctx.fillRect(L, Y(spec.danger), pw, Tp + ph - Y(spec.danger));
      ctx.strokeStyle = "rgba(220, 38, 38, 0.55)"; ctx.setLineDash([4, 3]); ctx.lineWidth = 1;
      ctx.beginPath(); ctx.moveTo(L, Y(spec.danger) + 0.5); ctx.lineTo(L + pw, Y(spec.danger) + 0.5); ctx.stroke();
      ctx.setLineDash([]);
    }
    // axes and ticks
    ctx.strokeStyle = "#e6e9ef"; ctx.fillStyle = "#8a93a3"; ctx.lineWidth = 1;
    ctx.textAlign = "right";
    const yt = niceTicks(lo, hi, 3, spec.integer);
    for (const v of yt.ticks) {
      const yy = Math.round(Y(v)) + 0.5;
      ctx.beginPath(); ctx.moveTo(L, yy); ctx.lineTo(L + pw, yy); ctx.stroke();
      ctx.fillText(tickLabel(v, yt.decimals), L - 5, yy + 3.5);
    }
    ctx.textAlign = "center";
    for (const s of niceTicks(x0, x1, 5, true).ticks) {
      if (s < x0 || s > x1) continue;
      ctx.fillText(String(Math.round(s)), X(s), h - 5);
    }
    ctx.textAlign = "left";
    // series: min/max per pixel column when there are more steps than pixels
    for (const s of present) {
      ctx.strokeStyle = s.color; ctx.lineWidth = s.width || 1.8; ctx.lineJoin = "round";
      ctx.beginPath();
      let pen = false, col = -1, cmin = 0, cmax = 0;
      const flush = () => { if (col >= 0) { ctx.lineTo(col, Y(cmin)); ctx.lineTo(col, Y(cmax)); } };
      for (const r of rows) {
        const v = r[s.key];
        if (v === null || v === undefined) { flush(); col = -1; pen = false; continue; }
        const px = Math.round(X(r.step));
        if (!pen) { ctx.moveTo(px, Y(v)); pen = true; col = px; cmin = cmax = v; continue; }
        if (px === col) { cmin = Math.min(cmin, v); cmax = Math.max(cmax, v); continue; }
        flush();
        ctx.lineTo(px, Y(v)); col = px; cmin = cmax = v;
      }
      flush();
      ctx.stroke();
      // the latest point
      const lastV = last[s.key];
      if (lastV !== null && lastV !== undefined) {
        ctx.beginPath(); ctx.arc(X(last.step), Y(lastV), 3, 0, 2 * Math.PI); ctx.fillStyle = s.color; ctx.fill();
      }
    }
  }
}
