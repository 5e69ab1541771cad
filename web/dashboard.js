// TAR GCS operator page: the dashboard (XY trajectories, DTW over time, runs table).
// Loaded before app.js; uses its globals (state, $, api) only when called.
"use strict";

// Size a canvas's backing store to its CSS box (crisp lines at any window size / pixel ratio).
function fitCanvas(c) {
  const r = c.getBoundingClientRect(), k = window.devicePixelRatio || 1;
  const w = Math.max(1, Math.round(r.width * k)), h = Math.max(1, Math.round(r.height * k));
  if (c.width !== w || c.height !== h) { c.width = w; c.height = h; }
  return k;
}

function drawTraj() {
  requestAnimationFrame(drawTraj);
  watchVideo();
  const c = $("traj"), g = c.getContext("2d");
  const now = performance.now();
  if (now - state.dashAt < 200) return;  // 5 Hz is plenty for the dashboard; the video gets the CPU
  state.dashAt = now;
  const k = fitCanvas(c); fitCanvas($("dtw-plot"));
  g.clearRect(0, 0, c.width, c.height);
  const pts = state.traj.drone.concat(state.traj.target);
  if (pts.length) {
    let [minN, maxN, minE, maxE] = [Infinity, -Infinity, Infinity, -Infinity];
    pts.forEach(([n, e]) => { minN = Math.min(minN, n); maxN = Math.max(maxN, n); minE = Math.min(minE, e); maxE = Math.max(maxE, e); });
    const span = Math.max(maxN - minN, maxE - minE, 2) * 1.15;
    const cn = (minN + maxN) / 2, ce = (minE + maxE) / 2;
    const sc = Math.min(c.width, c.height) / span;
    // East to the right, north up.
    const xy = ([n, e]) => [c.width / 2 + (e - ce) * sc, c.height / 2 - (n - cn) * sc];
    const line = (arr, color) => {
      if (!arr.length) return;
      g.strokeStyle = color; g.lineWidth = 2 * k; g.beginPath();
      arr.forEach((p, i) => { const [x, y] = xy(p); if (i) g.lineTo(x, y); else g.moveTo(x, y); });
      g.stroke();
      const [x, y] = xy(arr[arr.length - 1]);  // where it is now
      g.fillStyle = color; g.beginPath(); g.arc(x, y, 4 * k, 0, 2 * Math.PI); g.fill();
    };
    line(state.traj.target, "#d29922");
    line(state.traj.drone, "#58a6ff");
    g.fillStyle = "#8b949e"; g.font = `${11 * k}px system-ui`;
    g.fillText(`${span.toFixed(1)} m across  N\u2191 E\u2192`, 6 * k, c.height - 6 * k);
  }
  const d = $("dtw-plot"), h = d.getContext("2d");
  h.clearRect(0, 0, d.width, d.height);
  if (state.dtw.length > 1) {
    // DTW of the running follow over time, with target losses (red) and re-detections (green) marked.
    const mx = Math.max(...state.dtw, 0.1);
    const t0 = state.dtwT[0], t1 = Math.max(state.dtwT[state.dtwT.length - 1], t0 + 1);
    const tx = (t) => ((t - t0) / (t1 - t0)) * d.width;
    state.marks.filter((m) => m.t >= t0).forEach((m) => {
      h.strokeStyle = m.kind === "loss" ? "#f85149" : "#2ea043"; h.lineWidth = 1 * k;
      h.setLineDash([3 * k, 3 * k]); h.beginPath(); h.moveTo(tx(m.t), 0); h.lineTo(tx(m.t), d.height); h.stroke();
    });
    h.setLineDash([]);
    h.strokeStyle = "#58a6ff"; h.lineWidth = 1.5 * k; h.beginPath();
    state.dtw.forEach((v, i) => {
      const x = tx(state.dtwT[i]), y = d.height - (v / mx) * (d.height - 10);
      if (i) h.lineTo(x, y); else h.moveTo(x, y);
    });
    h.stroke();
    h.fillStyle = "#8b949e"; h.font = `${11 * k}px system-ui`;
    h.fillText(`DTW over time, max ${mx.toFixed(2)} m  (red: lost, green: re-detected)`, 6 * k, 12 * k);
  }
}

async function loadRuns() {
  try {
    const runs = await api("GET", "/api/runs");
    const body = $("runs-body");
    const key = JSON.stringify(runs.runs || []);
    if (body.dataset.key === key) return;  // unchanged: no re-render, no flicker
    body.dataset.key = key;
    body.innerHTML = "";
    (runs.runs || []).slice(0, 20).forEach((r) => {
      const tr = document.createElement("tr");
      // start as MM-DD HH:MM (the year is in the run id, and in the cell's title)
      const cells = [r.id, (r.started || "").replace("T", " ").slice(5, 16), r.duration_s != null ? r.duration_s.toFixed(0) : "",
        r.mean_dtw_m != null ? r.mean_dtw_m.toFixed(2) : "-", r.redetections != null ? r.redetections : "-"];
      cells.forEach((c, i) => {
        const td = document.createElement("td");
        td.textContent = c;
        td.title = i === 1 ? (r.started || "") : String(c);  // a cell cut by the fixed layout shows it whole
        tr.appendChild(td);
      });
      const td = document.createElement("td");
      const btn = document.createElement("button");
      btn.textContent = "3D"; btn.className = "small"; btn.title = "replay this run in the 3D view";
      btn.dataset.testid = "replay"; btn.setAttribute("data-testid", "replay");
      btn.addEventListener("click", async () => {
        try {
          const res = await api("POST", `/api/runs/${encodeURIComponent(r.id)}/replay`);
          say(res.replayed ? `run ${r.id} shown in the 3D view` : `run ${r.id}: ${res.detail}`, !res.replayed);
        } catch (_) { /* said */ }
      });
      td.appendChild(btn); tr.appendChild(td);
      body.appendChild(tr);
    });
  } catch (_) { /* said */ }
}

