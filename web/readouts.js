// TAR GCS operator page: the top bar's derived readouts (track chip text, glass-to-glass video delay).
// Loaded before app.js; uses its global `state` only when called.
"use strict";

// The track chip: TRACKING with its calibrated confidence; while it has no verified box (acquiring,
// re-detecting, lost), how long it has been so (phase_s).
function trackText(t) {
  const st = t.state || "idle";
  if (st === "idle") return "track: idle";
  const word = st.toUpperCase();
  if (st === "tracking") return t.score != null ? `${word} ${t.score.toFixed(2)}` : word;
  return t.phase_s != null ? `${word} ${t.phase_s.toFixed(1)} s` : word;
}

// The page's clock against the GCS's: each state message carries the GCS's time.time() (t); its receipt
// here minus t is the clocks' offset plus that message's delivery delay, so the least of the last ~10 s
// is the offset to within the fastest delivery (a millisecond or so on one machine).
function noteServerTime(tS) {
  state.clockSkew.push(Date.now() - tS * 1000);
  if (state.clockSkew.length > 150) state.clockSkew.shift();
  state.skewMs = Math.min(...state.clockSkew);
}

// Glass-to-glass estimate, ms: a frame's receipt by the GCS (capture_wall_ms, GCS clock) to its paint
// here, median of the last 30 painted frames of the last 2 s; null (the chip shows none) without them.
// It leaves out the camera's own encode and link delay before the GCS receives the frame.
function notePaint(header) {
  if (!header.capture_wall_ms || state.skewMs == null) return;
  state.g2g.push([performance.now(), Date.now() - header.capture_wall_ms - state.skewMs]);
  if (state.g2g.length > 30) state.g2g.shift();
}
function glassToGlassMs() {
  const recent = state.g2g.filter(([at]) => performance.now() - at < 2000).map(([, ms]) => ms).sort((a, b) => a - b);
  if (recent.length < 5) return null;
  const med = recent[recent.length >> 1];
  return med >= 1 ? Math.round(med) : null;
}
