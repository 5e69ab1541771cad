// TAR GCS operator page: the embedded viser 3D view, paused where WebGL runs on the CPU.
// Loaded before app.js; uses its globals ($, say) only when called.
"use strict";

// Below 576 CSS px viser shows its phone layout, whose control sheet starts open and cannot be collapsed
// from the server; the iframe is laid out this wide and scaled down to its box instead.
const VISER_LAYOUT_PX = 600;
const SOFTWARE_GL = /swiftshader|llvmpipe|softpipe|software/i;

// Which renderer WebGL runs on here. A software one (SwiftShader, llvmpipe) draws on the CPU that the
// GCS's tracking needs: the viser view then starts paused.
function webglInfo() {
  let gl = null;
  try {
    const c = document.createElement("canvas");
    gl = c.getContext("webgl2") || c.getContext("webgl");
  } catch (_) { gl = null; }
  if (!gl) return { renderer: null, software: false, available: false };
  const ext = gl.getExtension("WEBGL_debug_renderer_info");
  const renderer = String(gl.getParameter(ext ? ext.UNMASKED_RENDERER_WEBGL : gl.RENDERER));
  const lose = gl.getExtension("WEBGL_lose_context");
  if (lose) lose.loseContext();  // this probe's context only; the viser page makes its own
  return { renderer, software: SOFTWARE_GL.test(renderer), available: true };
}

const view3d = { url: null, loaded: false, running: false, gl: null, noticesHidden: 0 };

// Lay the iframe out >= VISER_LAYOUT_PX wide, scaled to the box; returns the scale (<= 1).
function fitViser() {
  const box = $("viser-box"), f = $("viser");
  const w = box.clientWidth || 1, h = box.clientHeight || 1;
  const k = Math.min(1, w / VISER_LAYOUT_PX);
  f.style.width = `${w / k}px`;
  f.style.height = `${h / k}px`;
  f.style.transform = k < 1 ? `scale(${k})` : "";
  return k;
}

// viser's own "Software WebGL rendering detected" notice would cover a third of the small view and says
// what the panel's header already says: hidden in the (same-origin, relayed) viser page as it appears.
const VISER_SOFTWARE_NOTICE = "Software WebGL rendering detected";

function hideViserSoftwareNotice(f) {
  let doc = null;
  try { doc = f.contentDocument; } catch (_) { doc = null; }
  if (!doc || !doc.body) return;
  const sweep = () => {
    doc.querySelectorAll('[role="alert"]').forEach((n) => {
      if (n.textContent.includes(VISER_SOFTWARE_NOTICE) && n.style.display !== "none") {
        n.style.display = "none";
        view3d.noticesHidden += 1;
        window.tarStats.view3d.noticesHidden = view3d.noticesHidden;
      }
    });
  };
  new MutationObserver(sweep).observe(doc.body, { childList: true, subtree: true });
  sweep();
}

// Run: load viser once (after the GCS set this browser's 3D view cookie: the view is behind the operator
// token), later runs only show it again. Pause: hide it; Chromium does not render a hidden iframe, and
// the GCS sends it at most a few small updates a second.
async function setViserRunning(run) {
  const f = $("viser");
  view3d.running = run;
  if (run && !view3d.loaded) {
    view3d.loaded = true;  // before the await: a second click meanwhile loads nothing twice
    try {
      await api("POST", "/api/view3d/session");
    } catch (_) {  // api() said why
      view3d.loaded = view3d.running = false;
      return;
    }
    // Draw at the scaled size: at the layout size the software renderer would fill 1/k^2 more pixels.
    const dpr = Math.round(fitViser() * (window.devicePixelRatio || 1) * 100) / 100;
    f.addEventListener("load", () => hideViserSoftwareNotice(f), { once: true });
    f.src = `${view3d.url}/?fixedDpr=${dpr}`;
  }
  f.hidden = !run;
  $("viser-none").hidden = run;
  $("viser-run").hidden = run;
  $("viser-toggle").hidden = !run;
  const soft = view3d.gl && view3d.gl.software ? view3d.gl.renderer.match(SOFTWARE_GL)[0] : null;
  $("viser-soft").hidden = !(run && soft);
  $("viser-soft").textContent = soft ? `software WebGL (${soft}): costs CPU` : "";
  if (!run) {
    $("viser-why").textContent = soft
      ? `3D view paused: WebGL is software here (${soft}) and would take CPU from tracking`
      : "3D view paused";
  }
  window.tarStats.view3d = { running: run, loaded: view3d.loaded, noticesHidden: view3d.noticesHidden, ...view3d.gl };
}

// Called once from app.js's init with /api/status's viser_url (null: no 3D view on this GCS).
function setupViser(url) {
  view3d.gl = webglInfo();
  window.tarStats.view3d = { running: false, loaded: false, ...view3d.gl };
  if (!url || !view3d.gl.available) {
    $("viser-why").textContent = url ? "3D view not available: this browser has no WebGL" : "3D view not available";
    return;
  }
  view3d.url = url;
  fitViser();
  window.addEventListener("resize", fitViser);
  $("viser-run").addEventListener("click", () => setViserRunning(true));
  $("viser-toggle").addEventListener("click", () => setViserRunning(false));
  setViserRunning(!view3d.gl.software);
}
