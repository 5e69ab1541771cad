// TAR GCS operator page. No framework, no CDN: works offline.
// Talks to the GCS: REST under /api (token in the Authorization header), state and video over WebSockets.
"use strict";

// The token comes in the URL's fragment (#token=..., never sent to the server) or, from older links, its
// query; it is kept in sessionStorage and taken out of the address bar (history, bookmarks, Referer).
const given = new URLSearchParams(location.hash.slice(1)).get("token")
  || new URLSearchParams(location.search).get("token");
if (given) {
  sessionStorage.setItem("tar-token", given);
  history.replaceState(null, "", location.pathname);
}
const TOKEN = sessionStorage.getItem("tar-token") || "";
const $ = (id) => document.getElementById(id);
const video = $("video");
const vctx = video.getContext("2d");
const state = { latest: null, frameW: 640, frameH: 480, drag: null, traj: { drone: [], target: [] },
  dtw: [], dtwT: [], marks: [], lastMarkT: 0, lastAlarmT: Date.now() / 1000 - 60, paint: [], lastFrameAt: 0,
  dashAt: 0, clockSkew: [], skewMs: null, g2g: [] };
window.tarStats = { paintLatencyMs: state.paint, frames: 0 };

// WebSockets carry the token as a subprotocol ("tar-token." + its UTF-8 bytes in hex), never in the URL;
// the server answers with "tar-gcs" and refuses any page but its own (Origin).
function openSocket(path) {
  const proto = location.protocol === "https:" ? "wss:" : "ws:";
  const hex = Array.from(new TextEncoder().encode(TOKEN), (b) => b.toString(16).padStart(2, "0")).join("");
  return new WebSocket(`${proto}//${location.host}${path}`, ["tar-gcs", `tar-token.${hex}`]);
}

async function api(method, path, body, isForm) {
  const headers = { Authorization: `Bearer ${TOKEN}` };
  const init = { method, headers };
  if (body !== undefined) {
    if (isForm) init.body = body;
    else { headers["Content-Type"] = "application/json"; init.body = JSON.stringify(body); }
  }
  let resp;
  try { resp = await fetch(path, init); } catch (err) { say(`GCS unreachable: ${err}`, true); throw err; }
  const text = await resp.text();
  let data = null;
  try { data = text ? JSON.parse(text) : null; } catch (_) { data = { detail: text }; }
  if (!resp.ok) {
    const detail = errorText(resp.status, data);
    say(detail, true);
    throw new Error(detail);
  }
  return data;
}

// A readable one-line reason from an error response (FastAPI: {"detail": str | [{loc, msg}, ...]}).
function errorText(status, data) {
  if (status === 401 || status === 403) return "operator token missing or wrong: open the URL printed by `tar-gcs serve`";
  const d = data && data.detail;
  if (typeof d === "string") return d;
  if (Array.isArray(d)) return d.map((e) => `${(e.loc || []).filter((x) => x !== "body").join(".")}: ${e.msg}`).join("; ");
  return `HTTP ${status}`;
}

function say(text, bad) {
  const m = $("message");
  m.textContent = text;
  m.title = text;
  m.className = bad ? "msg bad" : "msg";
}

function chip(id, text, cls) {
  const el = $(id);
  if (el.textContent !== text) {  // a chip cut by its width shows its whole text (and its help) on hover
    el.textContent = text;
    el.title = el.dataset.help ? `${text}: ${el.dataset.help}` : text;
  }
  el.className = `chip ${cls || ""}`;
}

// ---------- state ----------
function applyState(s) {
  state.latest = s;
  const v = s.vehicle || {};
  chip("link-state", v.connected ? "link: connected" : "link: LOST", v.connected ? "ok" : "bad");
  if (typeof s.t === "number") noteServerTime(s.t);
  const tr = (s.track && s.track.state) || "idle";
  // Without frames the tracker's last word is stale: never show it green as if it were live.
  const blind = tr !== "idle" && performance.now() - state.lastFrameAt > 1000;
  chip("track-state", `${trackText(s.track || {})}${blind ? " (no video)" : ""}`,
    tr === "lost" ? "bad" : blind ? "warn" : tr === "tracking" ? "ok" : tr === "idle" ? "" : "warn");
  chip("armed-state", v.armed ? "ARMED" : "disarmed", v.armed ? "warn" : "");
  chip("flight-mode", `mode: ${v.flight_mode || "-"}`, v.flight_mode === "OFFBOARD" ? "ok" : "");
  const alt = v.relative_alt_m != null ? v.relative_alt_m : (v.position_ned ? -v.position_ned[2] : null);
  chip("altitude", `alt: ${alt != null ? alt.toFixed(1) : "-"} m`);
  const batt = v.battery;
  chip("battery", `batt: ${batt != null ? Math.round(batt) + "%" : "-"}`, batt != null && batt < 25 ? "bad" : "");
  chip("gps", `gps: ${v.gps_fix || "-"}${v.local_position_ok ? " ok" : ""}`, v.local_position_ok ? "ok" : "warn");
  const st = s.stream || {};
  const g2g = glassToGlassMs();
  chip("stream-state", st.connected ? `video: ${(st.fps || 0).toFixed(0)} fps${g2g != null ? ` ${g2g} ms` : ""}`
    : `video: ${st.error ? "down" : "-"}`, st.connected ? "ok" : "bad");
  const ob = s.offboard || {};
  chip("offboard-state", `offboard: ${ob.engaged ? "engaged" : "off"}${ob.reason ? " (" + ob.reason + ")" : ""}`,
    ob.engaged ? (ob.stale ? "warn" : "ok") : "");
  if (st.width && st.height && (st.width !== state.frameW || st.height !== state.frameH)) setFrameSize(st.width, st.height);
  if (s.truth) pushTraj(s.truth);
  else if (v.position_ned) pushTraj({ drone: v.position_ned, target: null });
  (s.events || []).forEach((ev) => {
    if (ev.kind === "reboot" && ev.t > state.lastAlarmT) {  // the vehicle restarted under a live link
      state.lastAlarmT = ev.t;
      say(`VEHICLE: ${ev.message}`, true);
    }
    if ((ev.kind === "loss" || ev.kind === "redetection") && ev.t > state.lastMarkT) {
      state.marks.push({ t: ev.t, kind: ev.kind });
      state.lastMarkT = ev.t;
      if (state.marks.length > 200) state.marks.shift();
    }
  });
  if (s.dtw && s.dtw.mean_m != null) {
    $("dtw-now").textContent = `DTW: ${s.dtw.mean_m.toFixed(2)} m`;
    state.dtw.push(s.dtw.mean_m);
    state.dtwT.push(s.t || Date.now() / 1000);
    if (state.dtw.length > 600) { state.dtw.shift(); state.dtwT.shift(); }
  }
}

function setFrameSize(w, h) {
  state.frameW = w; state.frameH = h;
  video.width = w; video.height = h;
  video.dataset.frameWidth = String(w); video.dataset.frameHeight = String(h);
  document.documentElement.style.setProperty("--frame-aspect", String(w / h));
}

function pushTraj(t) {
  const add = (arr, p) => {
    if (!p) return;
    const last = arr[arr.length - 1];
    if (!last || Math.hypot(last[0] - p[0], last[1] - p[1]) > 0.02) arr.push([p[0], p[1]]);
    if (arr.length > 3000) arr.shift();
  };
  add(state.traj.drone, t.drone);
  add(state.traj.target, t.target);
}

function connectState() {
  const ws = openSocket("/ws/state");
  ws.onmessage = (ev) => { try { applyState(JSON.parse(ev.data)); } catch (err) { console.error(err); } };
  ws.onclose = () => { chip("link-state", "link: GCS unreachable", "bad"); setTimeout(connectState, 1000); };
}

// ---------- video ----------
function connectVideo() {
  const ws = openSocket("/ws/video");
  ws.binaryType = "arraybuffer";
  let busy = false;
  ws.onmessage = async (ev) => {
    if (busy) return;  // latest frame wins: drop frames while one is being decoded
    busy = true;
    try {
      const buf = ev.data;
      const hlen = new DataView(buf).getUint32(0, true);
      const header = JSON.parse(new TextDecoder().decode(new Uint8Array(buf, 4, hlen)));
      const bmp = await createImageBitmap(new Blob([new Uint8Array(buf, 4 + hlen)], { type: "image/jpeg" }));
      if (bmp.width !== state.frameW || bmp.height !== state.frameH) setFrameSize(bmp.width, bmp.height);
      vctx.drawImage(bmp, 0, 0);
      bmp.close();
      drawOverlay(header);
      video.dataset.frameIndex = String(header.frame);
      state.lastFrameAt = performance.now();
      requestAnimationFrame(() => {
        if (header.capture_wall_ms) {
          state.paint.push(Date.now() - header.capture_wall_ms);
          if (state.paint.length > 2000) state.paint.shift();
        }
        notePaint(header);
        window.tarStats.frames += 1;
        window.tarStats.lastHeader = header;
        if (window.tarOnPaint) window.tarOnPaint(header);  // measurement hook (benchmarks/bench_browser.py)
      });
    } catch (err) { console.error(err); } finally { busy = false; }
  };
  ws.onclose = () => setTimeout(connectVideo, 1000);
}

// A frozen picture must not look live: after 1 s without frames here, or when the GCS says its stream is
// stale (no frame from the camera for 1 s), grey it out and say why.
function watchVideo() {
  const st = (state.latest && state.latest.stream) || {};
  const stale = performance.now() - state.lastFrameAt > 1000 || st.stale === true;
  const el = $("video-stale");
  if (stale) {
    const text = st.error ? `NO VIDEO: ${st.error}` : "NO VIDEO";
    if (el.textContent !== text) el.textContent = text;
  }
  if (el.hidden === stale) el.hidden = !stale;
}

function drawOverlay(header) {
  const s = state.latest;
  const tr = header.track || (s && s.track) || {};
  const k = state.frameW / 640;
  vctx.lineWidth = Math.max(2, 2 * k);
  if (tr.outline && tr.outline.length > 2) {
    vctx.strokeStyle = "rgba(88,166,255,0.9)";
    vctx.beginPath();
    tr.outline.forEach(([x, y], i) => (i ? vctx.lineTo(x, y) : vctx.moveTo(x, y)));
    vctx.closePath(); vctx.stroke();
  }
  if (tr.box) {
    const [x0, y0, x1, y1] = tr.box;
    vctx.strokeStyle = tr.state === "tracking" ? "#2ea043" : "#d29922";
    vctx.strokeRect(x0, y0, x1 - x0, y1 - y0);
    const label = `${tr.state}${tr.score != null ? " " + tr.score.toFixed(2) : ""}`;
    vctx.font = `${Math.round(14 * k)}px system-ui`;
    vctx.fillStyle = "rgba(0,0,0,0.6)";
    vctx.fillRect(x0, Math.max(0, y0 - 18 * k), vctx.measureText(label).width + 8, 18 * k);
    vctx.fillStyle = "#fff";
    vctx.fillText(label, x0 + 4, Math.max(14 * k, y0 - 4 * k));
  }
  if (!tr.box && tr.state && tr.state !== "idle") {
    // No box to label (acquiring, lost, redetecting): say it in the corner, where it never covers the target.
    const label = s && s.track && s.track.state === tr.state ? trackText(s.track) : tr.state.toUpperCase();
    vctx.font = `600 ${Math.round(16 * k)}px system-ui`;
    vctx.fillStyle = "rgba(0,0,0,0.6)";
    vctx.fillRect(8 * k, 8 * k, vctx.measureText(label).width + 12 * k, 24 * k);
    vctx.fillStyle = tr.state === "lost" ? "#f85149" : "#d29922";
    vctx.fillText(label, 14 * k, 26 * k);
  }
  if (state.drag) {
    const d = state.drag;
    vctx.strokeStyle = "#58a6ff"; vctx.setLineDash([6, 4]);
    vctx.strokeRect(d.x0, d.y0, d.x1 - d.x0, d.y1 - d.y0);
    vctx.setLineDash([]);
  }
}

// CSS pixels on the canvas -> frame pixels (the canvas shows the whole frame, scaled, no letterboxing).
function framePoint(ev) {
  const r = video.getBoundingClientRect();
  const clamp = (v, hi) => Math.min(Math.max(v, 0), hi - 1);
  return { x: clamp(((ev.clientX - r.left) * state.frameW) / r.width, state.frameW),
    y: clamp(((ev.clientY - r.top) * state.frameH) / r.height, state.frameH) };
}

video.addEventListener("mousedown", (ev) => {
  if (ev.button !== 0) return;
  ev.preventDefault();
  const p = framePoint(ev);
  state.drag = { x0: p.x, y0: p.y, x1: p.x, y1: p.y, sx: ev.clientX, sy: ev.clientY };
});
video.addEventListener("mousemove", (ev) => {
  if (!state.drag) return;
  const p = framePoint(ev);
  state.drag.x1 = p.x; state.drag.y1 = p.y;
});
// The frame the operator saw when letting go: the GCS applies the query there and tracks it to now.
const shown = () => (video.dataset.frameIndex ? { frame: Number(video.dataset.frameIndex) } : {});
window.addEventListener("mouseup", async (ev) => {
  const d = state.drag;
  if (!d) return;
  state.drag = null;
  const moved = Math.hypot(ev.clientX - d.sx, ev.clientY - d.sy);
  try {
    if (moved < 6) {
      const x = Math.round(d.x0 * 10) / 10, y = Math.round(d.y0 * 10) / 10;
      await api("POST", "/api/target/click", { x, y, ...shown() });
      say(`click query at ${Math.round(x)}, ${Math.round(y)} px`);
    } else {
      const box = [Math.min(d.x0, d.x1), Math.min(d.y0, d.y1), Math.max(d.x0, d.x1), Math.max(d.y0, d.y1)]
        .map((v) => Math.round(v * 10) / 10);
      await api("POST", "/api/target/box", { box, ...shown() });
      say(`box query ${box.map(Math.round).join(", ")} px`);
    }
  } catch (_) { /* said */ }
});

$("template-input").addEventListener("change", async (ev) => {
  const file = ev.target.files[0];
  if (!file) return;
  const form = new FormData();
  form.append("image", file);
  try { await api("POST", "/api/target/template", form, true); say(`template query: ${file.name}`); } catch (_) { /* said */ }
  ev.target.value = "";
});
document.body.addEventListener("dragover", (ev) => ev.preventDefault());
document.body.addEventListener("drop", async (ev) => {
  ev.preventDefault();
  const file = ev.dataTransfer.files[0];
  if (!file) return;
  const form = new FormData();
  form.append("image", file);
  try { await api("POST", "/api/target/template", form, true); say(`template query: ${file.name}`); } catch (_) { /* said */ }
});
$("clear-target").addEventListener("click", async () => {
  try { await api("DELETE", "/api/target"); say("target cleared"); } catch (_) { /* said */ }
});

// ---------- flight ----------
const CONFIRM = { arm: "Arm the motors?", takeoff: "Take off to the configured altitude?",
  engage: "Engage offboard follow of the tracked target?", land: "Land now?", rtl: "Return to launch?" };
let pendingAction = null;
async function flight(action) {
  try { await api("POST", `/api/flight/${action}`); say(`${action}: sent`); } catch (_) { /* said */ }
}
document.querySelectorAll("[data-action]").forEach((btn) => btn.addEventListener("click", () => {
  const action = btn.dataset.action;
  if (CONFIRM[action]) {
    pendingAction = action;
    $("confirm-text").textContent = CONFIRM[action];
    $("confirm-dialog").showModal();
  } else flight(action);
}));
$("confirm-yes").addEventListener("click", () => {
  const action = pendingAction;
  pendingAction = null;
  $("confirm-dialog").close();
  if (action) flight(action);
});
$("confirm-no").addEventListener("click", () => $("confirm-dialog").close());
$("confirm-dialog").addEventListener("close", () => { pendingAction = null; });  // Esc and Cancel: nothing sent

// Space = STOP from anywhere but a text field; it also cancels a pending confirmation.
const typing = (el) => el && (el.tagName === "INPUT" && el.type !== "checkbox" && el.type !== "file"
  || el.tagName === "SELECT" || el.tagName === "TEXTAREA");
window.addEventListener("keydown", (ev) => {
  if (ev.key !== " " || typing(ev.target) || ev.repeat) return;
  ev.preventDefault();
  if ($("confirm-dialog").open) $("confirm-dialog").close();
  flight("hold");
}, true);
window.addEventListener("keyup", (ev) => { if (ev.key === " " && !typing(ev.target)) ev.preventDefault(); }, true);

// ---------- settings ----------
async function loadSettings() {
  try { renderSettings(await api("GET", "/api/settings")); } catch (_) { /* said */ }
}

// One label + input per scalar field of each editable section; enum fields become selects.
function renderSettings(data) {
  const form = $("settings-form");
  form.innerHTML = "";
  for (const [section, fields] of Object.entries(data.values || {})) {
    const h = document.createElement("div");
    h.className = "sect"; h.textContent = section;
    form.appendChild(h);
    for (const [name, value] of Object.entries(fields)) {
      if (value !== null && typeof value === "object") continue;
      const label = document.createElement("label");
      label.textContent = name; label.htmlFor = `set-${section}-${name}`;
      const choices = (data.choices || {})[`${section}.${name}`];
      let input;
      if (choices) {
        input = document.createElement("select");
        choices.forEach((c) => { const o = document.createElement("option"); o.value = c; o.textContent = c; input.appendChild(o); });
        input.value = value;
      } else if (typeof value === "boolean") {
        input = document.createElement("input"); input.type = "checkbox"; input.checked = value;
      } else {
        input = document.createElement("input");
        input.type = typeof value === "number" ? "number" : "text";
        if (typeof value === "number") input.step = "any";
        input.value = value === null ? "" : value;
      }
      input.id = `set-${section}-${name}`; input.dataset.section = section; input.dataset.field = name;
      input.dataset.kind = typeof value;
      input.dataset.orig = JSON.stringify(value);
      form.appendChild(label); form.appendChild(input);
    }
  }
}
$("settings-save").addEventListener("click", async (ev) => {
  ev.preventDefault();
  const body = {};
  // Send only what the operator changed.
  $("settings-form").querySelectorAll("[data-field]").forEach((el) => {
    const value = el.type === "checkbox" ? el.checked : el.dataset.kind === "number" ? Number(el.value) : el.value;
    if (JSON.stringify(value) === el.dataset.orig) return;
    (body[el.dataset.section] = body[el.dataset.section] || {})[el.dataset.field] = value;
  });
  const msg = $("settings-msg");
  if (!Object.keys(body).length) { msg.textContent = "nothing changed"; msg.className = "msg"; return; }
  try {
    renderSettings(await api("PUT", "/api/settings", body));
    msg.textContent = `applied: ${Object.values(body).flatMap(Object.keys).join(", ")}`; msg.className = "msg";
  }
  catch (err) { msg.textContent = `refused: ${err.message}`; msg.className = "msg bad"; }
});

// The picture fits the window's height: tell the CSS how tall the bar and the rows under the video are.
function fitLayout() {
  const root = document.documentElement.style;
  root.setProperty("--bar-h", `${document.querySelector(".bar").offsetHeight}px`);
  const below = [...document.querySelectorAll(".video-col > .row")].reduce((h, el) => h + el.offsetHeight + 8, 0);
  root.setProperty("--below-video", `${below}px`);
}

async function init() {
  fitLayout();
  window.addEventListener("resize", fitLayout);
  try {
    const st = await (await fetch("/api/status")).json();
    setupViser(st.viser_url);
    if (st.stream && st.stream.width) setFrameSize(st.stream.width, st.stream.height);
  } catch (_) { say("GCS unreachable", true); }
  if (!TOKEN) say("no operator token: open the URL printed by `tar-gcs serve` (…#token=…)", true);
  connectState();
  connectVideo();
  loadSettings();
  loadRuns();
  setInterval(loadRuns, 5000);
  requestAnimationFrame(drawTraj);
}
init();
