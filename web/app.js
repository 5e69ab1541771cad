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
  // engaged: who engaged it is in the tooltip; off: why it stopped is the news ("watchdog: ...")
  // engaged on stale target data: the watchdog streams zero velocity, the drone holds its place
  const held = ob.engaged && ob.stale ? `, holding: data ${(ob.data_age_s || 0).toFixed(1)} s old` : "";
  chip("offboard-state", ob.engaged ? `offboard: engaged${held}` : `offboard: off${ob.reason ? " (" + ob.reason + ")" : ""}`,
    ob.engaged ? (ob.stale ? "warn" : "ok") : "");
  if (ob.engaged && ob.reason) $("offboard-state").title = `offboard: engaged (${ob.reason})`;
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
// A text query (Enter or "find"): the GCS strips it and says why when it cannot search by words.
$("text-form").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  const text = $("text-query").value.trim();
  if (!text) { say("type what the target looks like, e.g. a red car", true); return; }
  $("text-query").blur();  // sent: Space means STOP again (it types only while the field has the focus)
  try { await api("POST", "/api/target/text", { text }); say(`text query: ${text}`); } catch (_) { /* said */ }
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
  initVideoInput();
  loadSettings();
  loadRuns();
  setInterval(loadRuns, 5000);
  requestAnimationFrame(drawTraj);
}
init();
