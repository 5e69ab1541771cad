// TAR GCS operator page: the live video, its overlay, and the operator's box or click on it.
// Loaded before app.js; uses app.js's globals ($, video, vctx, state, api, say, openSocket) only inside
// functions, which app.js's init() starts (connectVideo, initVideoInput).
"use strict";

// While the operator draws, the picture holds still: the box is drawn on one frame and sent with that
// frame's index, so the GCS applies it where the target was in the picture the operator saw (it tracks
// the box from there to now). Frames keep arriving and count as live (the stale notice stays off).
const held = { header: null, bmp: null };
let lastShown = { header: null, bmp: null };  // the newest painted frame (its bitmap kept for a hold)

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
      state.lastFrameAt = performance.now();
      if (held.header) return;  // the operator is drawing on a held frame
      const bmp = await createImageBitmap(new Blob([new Uint8Array(buf, 4 + hlen)], { type: "image/jpeg" }));
      if (held.header) { bmp.close(); return; }
      if (bmp.width !== state.frameW || bmp.height !== state.frameH) setFrameSize(bmp.width, bmp.height);
      paintFrame(header, bmp);
      if (lastShown.bmp) lastShown.bmp.close();
      lastShown = { header, bmp };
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

// One frame and its overlay on the canvas; the frame's index is what a query drawn on it refers to.
function paintFrame(header, bmp) {
  vctx.drawImage(bmp, 0, 0);
  drawOverlay(header);
  video.dataset.frameIndex = String(header.frame);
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

// Hold the newest painted frame for a drag; let go of it (the next frame paints as usual).
function holdFrame() {
  if (!lastShown.bmp) return;
  held.header = lastShown.header; held.bmp = lastShown.bmp;
  window.tarStats.held = { frame: held.header.frame, capture_wall_ms: held.header.capture_wall_ms || null };
}
function releaseFrame() {
  held.header = null; held.bmp = null;
  window.tarStats.held = null;
}

function initVideoInput() {
  video.addEventListener("mousedown", (ev) => {
    if (ev.button !== 0) return;
    ev.preventDefault();
    holdFrame();
    const p = framePoint(ev);
    state.drag = { x0: p.x, y0: p.y, x1: p.x, y1: p.y, sx: ev.clientX, sy: ev.clientY };
  });
  video.addEventListener("mousemove", (ev) => {
    if (!state.drag) return;
    const p = framePoint(ev);
    state.drag.x1 = p.x; state.drag.y1 = p.y;
    if (held.bmp) paintFrame(held.header, held.bmp);  // the dashed box on the held picture
  });
  // The frame the operator drew on (held since mouse-down): the GCS applies the query there.
  const shown = () => (video.dataset.frameIndex ? { frame: Number(video.dataset.frameIndex) } : {});
  window.addEventListener("mouseup", async (ev) => {
    const d = state.drag;
    if (!d) return;
    state.drag = null;
    const where = shown();
    if (held.bmp) paintFrame(held.header, held.bmp);  // without the dashed box
    releaseFrame();
    const moved = Math.hypot(ev.clientX - d.sx, ev.clientY - d.sy);
    try {
      if (moved < 6) {
        const x = Math.round(d.x0 * 10) / 10, y = Math.round(d.y0 * 10) / 10;
        await api("POST", "/api/target/click", { x, y, ...where });
        say(`click query at ${Math.round(x)}, ${Math.round(y)} px`);
      } else {
        const box = [Math.min(d.x0, d.x1), Math.min(d.y0, d.y1), Math.max(d.x0, d.x1), Math.max(d.y0, d.y1)]
          .map((v) => Math.round(v * 10) / 10);
        await api("POST", "/api/target/box", { box, ...where });
        say(`box query ${box.map(Math.round).join(", ")} px`);
      }
    } catch (_) { /* said */ }
  });
}
