// uwrange view: the page. Plain JavaScript, no build step, no libraries.
// Pixels follow docs/conventions.md: (u, v) = (column, row), the centre of the top-left
// pixel is (0, 0), so pixel i covers [i - 0.5, i + 0.5] and a view maps u to
// screen x = ox + (u + 0.5) * scale.
"use strict";

const TOKEN = document.querySelector('meta[name="uwrange-token"]').content;
const $ = (id) => document.getElementById(id);

const state = {
  info: null, position: 0, mode: "length", pending: [], hover: null, epipolar: null,
  measurements: [], current: null, busy: false, drag: null, target: null,
};
// Click-to-number times (ms) of this page, and the server's share of each (measurement and
// save, from its Server-Timing header), for the latency bench and the browser test.
window.uwrangeLatencies = [];
window.uwrangeServerMs = [];

// ------------------------------------------------------------------ requests
async function api(path, options = {}) {
  const headers = Object.assign({"X-Uwrange-Token": TOKEN}, options.headers || {});
  if (options.body !== undefined) headers["Content-Type"] = "application/json";
  const res = await fetch(path, Object.assign({}, options, {headers}));
  const type = res.headers.get("Content-Type") || "";
  const timing = res.headers.get("Server-Timing");
  if (timing) {  // "measure;dur=61.2, save;dur=24.0, request;dur=86.0"
    const parts = {};
    for (const m of timing.matchAll(/(\w+);dur=([0-9.]+)/g)) parts[m[1]] = parseFloat(m[2]);
    window.uwrangeServerMs.push(parts);
  }
  if (!res.ok) {
    let message = res.status + " " + res.statusText;
    if (type.startsWith("application/json")) message = (await res.json()).error || message;
    throw new Error(message);
  }
  return type.startsWith("application/json") ? res.json() : res.blob();
}
const post = (path, doc, method = "POST") => api(path, {method, body: JSON.stringify(doc)});

function setStatus(text, kind = "") {
  const el = $("status");
  el.textContent = text;
  el.className = "status " + kind;
}

// ------------------------------------------------------------------ views (zoom and pan)
class View {
  constructor(canvas, draw) {
    this.canvas = canvas; this.ctx = canvas.getContext("2d"); this.draw = draw;
    this.image = null; this.scale = 1; this.ox = 0; this.oy = 0; this.fitted = false;
    new ResizeObserver(() => this.resize()).observe(canvas.parentElement);
  }
  resize() {
    const r = this.canvas.parentElement.getBoundingClientRect(), dpr = window.devicePixelRatio || 1;
    this.canvas.width = Math.max(1, Math.round(r.width * dpr));
    this.canvas.height = Math.max(1, Math.round(r.height * dpr));
    this.cssW = r.width; this.cssH = r.height;
    if (!this.fitted) this.fit();
    this.render();
  }
  fit() {
    if (!this.image || !this.cssW) return;
    const w = this.image.width, h = this.image.height;
    this.scale = Math.min(this.cssW / w, this.cssH / h);
    this.ox = (this.cssW - w * this.scale) / 2; this.oy = (this.cssH - h * this.scale) / 2;
    this.fitted = true;
    this.render();
  }
  toImage(x, y) { return [(x - this.ox) / this.scale - 0.5, (y - this.oy) / this.scale - 0.5]; }
  toScreen(u, v) { return [this.ox + (u + 0.5) * this.scale, this.oy + (v + 0.5) * this.scale]; }
  zoomAt(x, y, factor) {
    const fitScale = this.image ? Math.min(this.cssW / this.image.width, this.cssH / this.image.height) : 1;
    const s = Math.min(48, Math.max(fitScale / 2, this.scale * factor));
    this.ox = x - (x - this.ox) * s / this.scale; this.oy = y - (y - this.oy) * s / this.scale;
    this.scale = s; this.render();
  }
  centreOn(u, v, scale) {
    if (scale) this.scale = scale;
    this.ox = this.cssW / 2 - (u + 0.5) * this.scale; this.oy = this.cssH / 2 - (v + 0.5) * this.scale;
    this.render();
  }
  render() {
    const c = this.ctx, dpr = window.devicePixelRatio || 1;
    c.setTransform(dpr, 0, 0, dpr, 0, 0);
    c.fillStyle = "#05090d"; c.fillRect(0, 0, this.cssW, this.cssH);
    if (!this.image) return;
    c.imageSmoothingEnabled = this.scale < 2;  // from 2x on, each pixel is a square
    c.drawImage(this.image, this.ox, this.oy, this.image.width * this.scale, this.image.height * this.scale);
    this.draw(c, this);
  }
}

function cursorIn(canvas, ev) {
  const r = canvas.getBoundingClientRect();
  return [ev.clientX - r.left, ev.clientY - r.top];
}

function attachPanZoom(view, handlers) {
  const canvas = view.canvas;
  let down = null;
  canvas.addEventListener("wheel", (ev) => {
    ev.preventDefault();
    const [x, y] = cursorIn(canvas, ev);
    view.zoomAt(x, y, Math.pow(1.0015, -ev.deltaY));
    handlers.move && handlers.move(x, y);
  }, {passive: false});
  canvas.addEventListener("mousedown", (ev) => {
    if (ev.button !== 0) return;
    const [x, y] = cursorIn(canvas, ev);
    if (handlers.grab && handlers.grab(x, y)) { down = {grab: true}; return; }
    down = {x, y, ox: view.ox, oy: view.oy, moved: false};
  });
  window.addEventListener("mousemove", (ev) => {
    const [x, y] = cursorIn(canvas, ev);
    if (down && down.grab) { handlers.dragTo(x, y); return; }
    if (down) {
      if (Math.hypot(x - down.x, y - down.y) > 4) down.moved = true;
      if (down.moved) {
        view.ox = down.ox + x - down.x; view.oy = down.oy + y - down.y;
        canvas.style.cursor = "grabbing"; view.render();
      }
    }
    if (ev.target === canvas) handlers.move && handlers.move(x, y);
  });
  window.addEventListener("mouseup", (ev) => {
    if (!down) return;
    const d = down; down = null; canvas.style.cursor = "";
    const [x, y] = cursorIn(canvas, ev);
    if (d.grab) { handlers.drop(x, y); return; }
    if (!d.moved && ev.target === canvas && handlers.click) handlers.click(x, y);
  });
  canvas.addEventListener("mouseleave", () => handlers.leave && handlers.leave());
}

// ------------------------------------------------------------------ drawing
const COLORS = {accent: "#4fd1c5", found: "#ffd166", given: "#ff8fab", epi: "#5aa9ff",
                old: "#9fb3c8", bad: "#ff6b6b"};

function cross(c, x, y, color, size = 9) {
  c.strokeStyle = "#000b"; c.lineWidth = 3.5;
  c.beginPath(); c.moveTo(x - size, y); c.lineTo(x + size, y); c.moveTo(x, y - size); c.lineTo(x, y + size); c.stroke();
  c.strokeStyle = color; c.lineWidth = 1.5;
  c.beginPath(); c.moveTo(x - size, y); c.lineTo(x + size, y); c.moveTo(x, y - size); c.lineTo(x, y + size); c.stroke();
}
function ring(c, x, y, color, r = 7) {
  c.strokeStyle = "#000b"; c.lineWidth = 4; c.beginPath(); c.arc(x, y, r, 0, 2 * Math.PI); c.stroke();
  c.strokeStyle = color; c.lineWidth = 2; c.beginPath(); c.arc(x, y, r, 0, 2 * Math.PI); c.stroke();
}
function segment(c, a, b, color, width = 2, dash = []) {
  c.setLineDash(dash);
  c.strokeStyle = "#000a"; c.lineWidth = width + 2.5;
  c.beginPath(); c.moveTo(a[0], a[1]); c.lineTo(b[0], b[1]); c.stroke();
  c.strokeStyle = color; c.lineWidth = width;
  c.beginPath(); c.moveTo(a[0], a[1]); c.lineTo(b[0], b[1]); c.stroke();
  c.setLineDash([]);
}
function tag(c, x, y, text, color) {
  c.font = "600 13px system-ui, sans-serif";
  const w = c.measureText(text).width + 12;
  c.fillStyle = "#0f1720e6"; c.strokeStyle = color; c.lineWidth = 1.2;
  c.beginPath(); c.roundRect(x, y - 11, w, 22, 5); c.fill(); c.stroke();
  c.fillStyle = color; c.fillText(text, x + 6, y + 4.5);
}

function frameMeasurements() {
  const index = state.info ? state.info.frames[state.position] : 0;
  return state.measurements.filter((m) => m.frame === index);
}

function endsOf(m) {
  const r = m.result || {};
  return r.ends ? r.ends : [r];
}

function drawTarget(c, view) {
  const t = state.target;
  if (!t || t.frame !== state.info.frames[state.position]) return;
  c.beginPath();
  for (const poly of t.outline) {
    poly.forEach((p, i) => { const s = view.toScreen(p[0], p[1]); i ? c.lineTo(s[0], s[1]) : c.moveTo(s[0], s[1]); });
    c.closePath();
  }
  c.fillStyle = "#4fd1c533"; c.fill("evenodd");
  c.strokeStyle = "#000a"; c.lineWidth = 3.5; c.stroke();
  c.strokeStyle = COLORS.accent; c.lineWidth = 1.5; c.stroke();
  const s = view.toScreen(t.at[0], t.at[1]);
  cross(c, s[0], s[1], COLORS.accent, 8);
  const d = t.target;
  tag(c, s[0] + 12, s[1] + 2, `${fmt(d.depth_m, 3, " m")} ± ${mm(d.uncertainty_m)} mm`, d.reliable ? COLORS.accent : COLORS.bad);
}

function drawLeft(c, view) {
  drawTarget(c, view);
  for (const m of frameMeasurements()) {
    const current = state.current && m.id === state.current.id;
    const color = current ? COLORS.accent : COLORS.old;
    const pts = m.left.map((p) => view.toScreen(p[0], p[1]));
    if (pts.length === 2) segment(c, pts[0], pts[1], color, current ? 2.5 : 1.5);
    pts.forEach((p) => cross(c, p[0], p[1], color, current ? 9 : 6));
    if (current || view.scale > 0.3) {
      // beside the right-most end: lengths that cross keep their tags apart
      const p = pts.length === 2 && pts[0][0] > pts[1][0] ? pts[0] : pts[pts.length - 1];
      tag(c, p[0] + 12, p[1] + 2, shortValue(m), m.result && !accepted(m) ? COLORS.bad : color);
    }
  }
  const pend = state.pending.map((p) => view.toScreen(p[0], p[1]));
  if (pend.length === 1 && state.hover && state.mode === "length") {
    segment(c, pend[0], view.toScreen(state.hover[0], state.hover[1]), COLORS.found, 1.5, [6, 5]);
  }
  pend.forEach((p) => cross(c, p[0], p[1], COLORS.found, 11));
}

function drawRight(c, view) {
  const epi = state.epipolar;
  if (epi && epi.right_uv.length > 1) {
    c.setLineDash([]);
    c.strokeStyle = "#000a"; c.lineWidth = 4; c.beginPath();
    epi.right_uv.forEach((p, i) => { const s = view.toScreen(p[0], p[1]); i ? c.lineTo(s[0], s[1]) : c.moveTo(s[0], s[1]); });
    c.stroke();
    c.strokeStyle = COLORS.epi; c.lineWidth = 1.6; c.stroke();
    // depth ticks along the curve, labelled in metres
    c.font = "11px system-ui, sans-serif";
    let last = null;
    for (const z of [0.5, 1, 2, 3, 5]) {
      let best = -1, err = Infinity;
      epi.depth_m.forEach((d, i) => { const e = Math.abs(Math.log(d / z)); if (e < err) { err = e; best = i; } });
      if (best < 0 || err > 0.08) continue;
      const s = view.toScreen(epi.right_uv[best][0], epi.right_uv[best][1]);
      if (last && Math.hypot(s[0] - last[0], s[1] - last[1]) < 34) continue;  // no overlapping labels
      last = s;
      c.fillStyle = COLORS.epi; c.beginPath(); c.arc(s[0], s[1], 3, 0, 2 * Math.PI); c.fill();
      c.fillStyle = "#dce6ee"; c.fillText(z + " m", s[0] + 5, s[1] - 6);
    }
  }
  for (const m of frameMeasurements()) {
    const current = state.current && m.id === state.current.id;
    const ends = endsOf(m).map((e, i) => {
      const uv = dragged(m, i) || e.right_uv;
      return uv && uv[0] !== null ? {s: view.toScreen(uv[0], uv[1]), found: e.right_found !== false} : null;
    });
    if (ends.length === 2 && ends[0] && ends[1]) segment(c, ends[0].s, ends[1].s, current ? COLORS.accent : COLORS.old, current ? 2 : 1.2);
    ends.forEach((e) => {
      if (!e) return;
      if (current) ring(c, e.s[0], e.s[1], e.found ? COLORS.found : COLORS.given, 8);
      cross(c, e.s[0], e.s[1], current ? (e.found ? COLORS.found : COLORS.given) : COLORS.old, current ? 6 : 5);
    });
  }
}

function dragged(m, i) {
  return state.drag && state.drag.id === m.id && state.drag.end === i ? state.drag.uv : null;
}

function drawMagnifier(x, y) {
  const mag = $("magnifier"), view = leftView;
  if (!view.image || x === null) { mag.hidden = true; return; }
  const [u, v] = view.toImage(x, y);
  if (u < -0.5 || v < -0.5 || u > view.image.width - 0.5 || v > view.image.height - 0.5) { mag.hidden = true; return; }
  mag.hidden = false;
  const size = mag.width, zoom = Math.max(8, view.scale * 3), half = size / 2 / zoom;
  const c = mag.getContext("2d");
  c.imageSmoothingEnabled = false;
  c.fillStyle = "#000"; c.fillRect(0, 0, size, size);
  // source rectangle in image pixels, centred on the cursor's sub-pixel position
  c.drawImage(view.image, u + 0.5 - half, v + 0.5 - half, 2 * half, 2 * half, 0, 0, size, size);
  c.strokeStyle = "#ffd166"; c.lineWidth = 1;
  c.beginPath(); c.moveTo(size / 2, 0); c.lineTo(size / 2, size / 2 - 6); c.moveTo(size / 2, size / 2 + 6); c.lineTo(size / 2, size);
  c.moveTo(0, size / 2); c.lineTo(size / 2 - 6, size / 2); c.moveTo(size / 2 + 6, size / 2); c.lineTo(size, size / 2); c.stroke();
  const pane = view.canvas.parentElement.getBoundingClientRect();
  let mx = x + 24, my = y - size - 24;
  if (mx + size > pane.width) mx = x - size - 24;
  if (my < 0) my = y + 24;
  mag.style.left = mx + "px"; mag.style.top = my + "px";
}

// ------------------------------------------------------------------ numbers for people
const known = (x) => x !== null && x !== undefined && Number.isFinite(x);
const mm = (m) => (known(m) ? (1000 * m).toFixed(1) : "–");
function accepted(m) { return m.result && m.result.checks ? m.result.checks.accepted : false; }
function lengthOf(m) { return m.result.length_m; }
function shortValue(m) {
  if (!m.result) return "?";
  if (m.kind === "length") {
    return known(lengthOf(m)) ? `${mm(lengthOf(m))} ± ${mm(m.result.length_uncertainty_m)} mm` : "no length";
  }
  return known(m.result.range_m) ? `${m.result.range_m.toFixed(3)} m` : "no match";
}
function fmt(x, digits, unit) { return known(x) ? x.toFixed(digits) + unit : "–"; }
const score = (e) => (e.right_found === false
  ? "placed" + (known(e.epipolar_residual_px) ? ` (${e.epipolar_residual_px.toFixed(2)} px off the line)` : "")
  : known(e.match_score) ? e.match_score.toFixed(3) : "–");

function showResult(m, error) {
  const el = $("result");
  el.classList.remove("empty");
  if (error) {
    el.innerHTML = `<div class="kind">measurement failed</div><div class="failed big-reason"></div>`;
    el.querySelector(".failed").textContent = error;
    return;
  }
  const r = m.result, ends = endsOf(m);
  const checks = r.checks || {accepted: false, reasons: []};
  let head, rows;
  if (m.kind === "length") {
    head = `<div class="kind">length${m.label ? " · " + escapeHtml(m.label) : ""}</div>
      <div class="big" id="value">${mm(r.length_m)} <small>± ${mm(r.length_uncertainty_m)} mm (${Math.round(100 * (r.uncertainty_confidence || 0.95))} %)</small></div>`;
    rows = [
      ["range", ends.map((e) => fmt(e.range_m, 3, " m")).join(" / ")],
      ["rays' miss", ends.map((e) => (known(e.miss_m) ? (1000 * e.miss_m).toFixed(2) + " mm" : "–")).join(" / ")],
      ["direction", fmt(r.direction_deg, 1, "° to the image plane")],
      ["match score", ends.map(score).join(" / ")],
    ];
  } else {
    const p = ends[0];
    head = `<div class="kind">3D point${m.label ? " · " + escapeHtml(m.label) : ""}</div>
      <div class="big" id="value">${fmt(p.range_m, 3, "")} <small>m range ± ${mm(p.uncertainty_m)} mm (95 %)</small></div>`;
    rows = [
      ["x, y, z", p.xyz_m.map((c) => fmt(c, 4, "")).join(", ") + " m"],
      ["depth", fmt(p.depth_m, 4, " m")],
      ["rays' miss", known(p.miss_m) ? (1000 * p.miss_m).toFixed(2) + " mm" : "–"],
      ["match score", score(p)],
    ];
  }
  // Where the calibration was fitted (its boards' depths): shown when the file records them.
  if (ends.some((e) => e.calibrated_depths)) {
    rows.push(["calibrated depths", ends.map((e) => !e.calibrated_depths ? "–"
      : e.calibrated_depths === "inside" ? "inside" : e.calibrated_depths + " than the boards")
      .join(" / ")]);
  }
  const verdict = checks.accepted ? `<span class="verdict ok">accepted</span>`
    : `<span class="verdict bad">rejected</span>`;
  const missing = ends.findIndex((e) => !e.right_uv || !known(e.right_uv[0]));
  const hint = missing < 0 ? "" : `<div class="dim">Click on the right image to place the ${
    ends.length === 2 ? (missing === 0 ? "first" : "second") + " end's" : "point's"} match by hand.</div>`;
  el.innerHTML = head + `<dl>${rows.map(([k, v]) => `<dt>${k}</dt><dd>${v}</dd>`).join("")}</dl>` + verdict +
    (checks.reasons && checks.reasons.length ? `<ul class="reasons">${checks.reasons.map((s) => `<li>${escapeHtml(s)}</li>`).join("")}</ul>` : "") + hint;
}

function escapeHtml(s) {
  return String(s).replace(/[&<>"']/g, (ch) => ({"&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;"}[ch]));
}

function renderList() {
  const body = $("rows");
  body.innerHTML = "";
  for (const m of state.measurements.slice().reverse()) {
    const tr = document.createElement("tr");
    if (state.current && state.current.id === m.id) tr.className = "current";
    const r = m.result || {}, ends = endsOf(m);
    const value = m.kind === "length" ? mm(r.length_m) + " mm" : fmt(ends[0].range_m, 3, " m") + " range";
    const pm = m.kind === "length" ? mm(r.length_uncertainty_m) + " mm" : mm(ends[0].uncertainty_m) + " mm";
    const range = ends.map((e) => fmt(e.range_m, 2, "")).join(" / ") + " m";
    const miss = ends.map((e) => (known(e.miss_m) ? (1000 * e.miss_m).toFixed(2) : "–")).join(" / ") + " mm";
    const dir = m.kind === "length" ? fmt(r.direction_deg, 0, "°") : "";
    const ok = accepted(m);
    tr.innerHTML = `<td>${m.id}</td><td>${m.frame}</td><td><input value="" aria-label="label"></td>
      <td>${value}</td><td>${pm}</td><td>${range}</td><td>${miss}</td><td>${dir}</td>
      <td><span class="${ok ? "ok" : "bad"}" title="${escapeHtml(((r.checks || {}).reasons || []).join("; "))}">${ok ? "✓ accepted" : "✗ rejected"}</span></td>
      <td><button class="del" title="delete">✕</button></td>`;
    const input = tr.querySelector("input");
    input.value = m.label || "";
    input.addEventListener("change", async () => {
      try { replace(await post(`/api/measurements/${m.id}`, {label: input.value}, "PATCH")); setStatus("label saved"); }
      catch (e) { setStatus(e.message, "error"); }
    });
    tr.querySelector("button.del").addEventListener("click", async () => {
      try {
        await api(`/api/measurements/${m.id}`, {method: "DELETE"});
        state.measurements = state.measurements.filter((x) => x.id !== m.id);
        if (state.current && state.current.id === m.id) state.current = null;
        renderList(); leftView.render(); rightView.render(); setStatus(`deleted #${m.id}`);
      } catch (e) { setStatus(e.message, "error"); }
    });
    tr.addEventListener("click", (ev) => {
      if (ev.target.tagName === "INPUT" || ev.target.tagName === "BUTTON") return;
      select(m);
    });
    body.appendChild(tr);
  }
}

function replace(m) {
  state.measurements = state.measurements.map((x) => (x.id === m.id ? m : x));
  if (state.current && state.current.id === m.id) state.current = m;
  renderList(); leftView.render(); rightView.render();
  if (state.current && state.current.id === m.id) showResult(m);
}

async function select(m) {
  const pos = state.info.frames.indexOf(m.frame);
  if (pos >= 0 && pos !== state.position) await loadFrame(pos);
  state.current = m; showResult(m); renderList(); leftView.render(); rightView.render();
}

// ------------------------------------------------------------------ measuring
async function measure() {
  const left = state.pending.slice(), started = performance.now();
  state.busy = true; setStatus("measuring…", "busy");
  try {
    const m = await post("/api/measure", {frame: state.position, left, right: left.map(() => null),
                                          label: $("label").value});
    state.measurements.push(m); state.current = m; state.pending = [];
    showResult(m);
    window.uwrangeLatencies.push(performance.now() - started);
    setStatus(`#${m.id} saved`);
    renderList();
  } catch (e) {
    state.pending = [];
    showResult(null, e.message); setStatus("measurement failed", "error");
  } finally {
    state.busy = false; leftView.render(); rightView.render();
  }
}

async function measureTarget(uv) {
  const started = performance.now();
  state.busy = true; setStatus("finding the target…", "busy");
  try {
    state.target = await post("/api/target", {frame: state.position, at: [+uv[0].toFixed(2), +uv[1].toFixed(2)]});
    state.current = null;
    showTarget(state.target);
    setStatus(`target measured in ${Math.round(performance.now() - started)} ms (not saved: lengths and points are)`);
  } catch (e) {
    state.target = null;
    showResult(null, e.message); setStatus("no target there", "error");
  } finally {
    state.pending = []; state.busy = false; leftView.render(); renderList();
  }
}

function showTarget(t) {
  const el = $("result"), d = t.target;
  el.classList.remove("empty");
  const rows = [
    ["range", fmt(d.range_m, 3, " m") + ` (nearest ${fmt(d.nearest_m, 3, " m")})`],
    ["size w × h", `${mm(d.size_m[0])} × ${mm(d.size_m[1])} mm`],
    ["centre x, y, z", d.centroid_m.map((c) => fmt(c, 3, "")).join(", ") + " m"],
    ["valid pixels", `${fmt(100 * d.valid_fraction, 1, " %")} of ${d.target_px}`],
  ];
  el.innerHTML = `<div class="kind">target at (${t.at[0].toFixed(0)}, ${t.at[1].toFixed(0)}) · measure --target-at</div>
    <div class="big" id="value">${fmt(d.depth_m, 3, "")} <small>m distance ± ${mm(d.uncertainty_m)} mm (${Math.round(100 * d.uncertainty_confidence)} %)</small></div>
    <dl>${rows.map(([k, v]) => `<dt>${k}</dt><dd>${v}</dd>`).join("")}</dl>` +
    (d.reliable ? `<span class="verdict ok">reliable</span>`
      : `<span class="verdict bad">unreliable</span><ul class="reasons"><li>${escapeHtml(d.reason)}</li></ul>`);
}

let epiToken = 0, epiInFlight = false, epiWanted = null;
async function requestEpipolar(uv) {
  epiWanted = uv;
  if (epiInFlight) return;
  epiInFlight = true;
  try {
    while (epiWanted) {
      const want = epiWanted; epiWanted = null;
      const id = ++epiToken;
      try {
        const e = await api(`/api/epipolar?frame=${state.position}&u=${want[0].toFixed(2)}&v=${want[1].toFixed(2)}`);
        if (id === epiToken) { state.epipolar = e; rightView.render(); }
      } catch (err) { state.epipolar = null; rightView.render(); }
    }
  } finally { epiInFlight = false; }
}

// ------------------------------------------------------------------ frames
const leftView = new View($("left"), drawLeft);
const rightView = new View($("right"), drawRight);

async function bitmap(path) { return createImageBitmap(await api(path)); }

async function loadFrame(position) {
  setStatus("loading frame…", "busy");
  const [l, r] = await Promise.all([bitmap(`/api/frame/${position}/left.png`), bitmap(`/api/frame/${position}/right.png`)]);
  state.position = position; state.pending = []; state.epipolar = null;
  leftView.image = l; rightView.image = r;
  if (!leftView.fitted) leftView.fit(); else leftView.render();
  if (!rightView.fitted) rightView.fit(); else rightView.render();
  const n = state.info.frames.length;
  $("frame-label").textContent = `frame ${state.info.frames[position]} (${position + 1}/${n})`;
  setStatus("ready");
  document.body.dataset.ready = "1";
}

async function step(delta) {
  const n = state.info.frames.length, pos = state.position + delta;
  if (pos < 0 || pos >= n) return;
  state.current = null; state.target = null;
  try { await loadFrame(pos); renderList(); } catch (e) { setStatus(e.message, "error"); }
}

function setMode(mode) {
  state.mode = mode; state.pending = [];
  $("mode-length").classList.toggle("on", mode === "length");
  $("mode-point").classList.toggle("on", mode === "point");
  $("mode-target").classList.toggle("on", mode === "target");
  leftView.render();
}

// ------------------------------------------------------------------ wiring
attachPanZoom(leftView, {
  move(x, y) {
    const uv = leftView.toImage(x, y);
    state.hover = uv;
    $("cursor").textContent = `u ${uv[0].toFixed(1)}  v ${uv[1].toFixed(1)}`;
    drawMagnifier(x, y);
    leftView.render();
    if (state.pending.length === 0 && inside(uv)) requestEpipolar(uv);
  },
  leave() { state.hover = null; drawMagnifier(null, null); leftView.render(); },
  click(x, y) {
    if (state.busy) return;
    const uv = leftView.toImage(x, y);
    if (!inside(uv)) return;
    if (state.mode === "target") { measureTarget(uv); return; }
    state.pending.push([+uv[0].toFixed(2), +uv[1].toFixed(2)]);
    requestEpipolar(uv);
    leftView.render();
    if (state.pending.length === (state.mode === "length" ? 2 : 1)) measure();
  },
});
attachPanZoom(rightView, {
  grab(x, y) {  // a match of the current measurement, within 10 px: drag it
    const m = state.current;
    if (!m || m.frame !== state.info.frames[state.position]) return false;
    const ends = endsOf(m);
    for (let i = 0; i < ends.length; i++) {
      const uv = ends[i].right_uv;
      if (!uv || !known(uv[0])) continue;
      const s = rightView.toScreen(uv[0], uv[1]);
      if (Math.hypot(s[0] - x, s[1] - y) < 10) { state.drag = {id: m.id, end: i, uv: uv.slice()}; return true; }
    }
    return false;
  },
  dragTo(x, y) { state.drag.uv = rightView.toImage(x, y); rightView.render(); },
  async drop(x, y) {
    const d = state.drag;
    await placeRight(state.measurements.find((q) => q.id === d.id), d.end, d.uv);
    state.drag = null; rightView.render();
  },
  click(x, y) {  // an end without a match: the user places it
    const m = state.current;
    if (!m || m.frame !== state.info.frames[state.position] || state.busy) return;
    const end = endsOf(m).findIndex((e) => !e.right_uv || !known(e.right_uv[0]));
    if (end >= 0) placeRight(m, end, rightView.toImage(x, y));
  },
  move(x, y) {
    const m = state.current;
    let near = false;
    if (m && m.frame === state.info.frames[state.position]) {
      for (const e of endsOf(m)) {
        if (!e.right_uv || !known(e.right_uv[0])) continue;
        const s = rightView.toScreen(e.right_uv[0], e.right_uv[1]);
        if (Math.hypot(s[0] - x, s[1] - y) < 10) near = true;
      }
    }
    rightView.canvas.style.cursor = near ? "move" : "";
  },
});

async function placeRight(m, end, uv) {
  const right = endsOf(m).map((e, i) => (i === end ? [+uv[0].toFixed(2), +uv[1].toFixed(2)]
    : (e.right_found === false ? e.right_uv : null)));
  setStatus("measuring…", "busy");
  try { replace(await post(`/api/measurements/${m.id}`, {right}, "PATCH")); setStatus(`#${m.id} measured again`); }
  catch (e) { setStatus(e.message, "error"); }
}

function inside(uv) {
  const [w, h] = state.info.image_size;
  return uv[0] >= -0.5 && uv[1] >= -0.5 && uv[0] <= w - 0.5 && uv[1] <= h - 0.5;
}

$("mode-length").addEventListener("click", () => setMode("length"));
$("mode-point").addEventListener("click", () => setMode("point"));
$("mode-target").addEventListener("click", () => setMode("target"));
$("prev").addEventListener("click", () => step(-1));
$("next").addEventListener("click", () => step(1));
window.addEventListener("keydown", (ev) => {
  if (ev.target.tagName === "INPUT") { if (ev.key === "Enter" || ev.key === "Escape") ev.target.blur(); return; }
  const k = ev.key;
  if (k === "l" || k === "L") setMode("length");
  else if (k === "p" || k === "P") setMode("point");
  else if (k === "t" || k === "T") setMode("target");
  else if (k === "Escape") { state.pending = []; leftView.render(); }
  else if (k === "f" || k === "F" || k === "0") { leftView.fit(); rightView.fit(); }
  else if (k === "ArrowRight" || k === "." || k === "PageDown") step(1);
  else if (k === "ArrowLeft" || k === "," || k === "PageUp") step(-1);
  else if (k === "+" || k === "=") leftView.zoomAt(leftView.cssW / 2, leftView.cssH / 2, 1.5);
  else if (k === "-") leftView.zoomAt(leftView.cssW / 2, leftView.cssH / 2, 1 / 1.5);
  else return;
  ev.preventDefault();
});

(async function start() {
  try {
    state.info = await api("/api/info");
    $("files").textContent = `${state.info.calibration} (${state.info.refraction_model}) · matches searched ${state.info.min_distance_m}–${state.info.max_distance_m} m`;
    $("files").title = state.info.source;
    $("left-name").textContent = state.info.files[0];
    $("right-name").textContent = state.info.files[1];
    $("store").textContent = "saved to " + state.info.store;
    $("frames").hidden = state.info.frames.length < 2;
    state.measurements = (await api("/api/measurements")).measurements;
    renderList();
    await loadFrame(0);
  } catch (e) { setStatus(e.message, "error"); }
})();

// For the browser test and the latency bench: put raw pixel (u, v) of one view exactly under
// the viewport point (clientX, clientY) at the given scale, so that a real click there sends
// exactly (u, v).
window.uwrangeTest = {
  pin(side, scale, u, v, clientX, clientY) {
    const view = side === "left" ? leftView : rightView;
    const r = view.canvas.getBoundingClientRect();
    view.scale = scale; view.fitted = true;
    view.ox = clientX - r.left - (u + 0.5) * scale; view.oy = clientY - r.top - (v + 0.5) * scale;
    view.render();
  },
  rect(side) { const r = $(side).getBoundingClientRect(); return [r.left, r.top, r.width, r.height]; },
};
