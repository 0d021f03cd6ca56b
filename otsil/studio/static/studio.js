// otsil studio page: edit a silhouette by dragging, let the mesh follow, download the results.
// Plain browser JavaScript, no build step. Every mask shown is computed by the server
// (otsil.edit); the page only turns gestures into edits and draws what comes back.
// Coordinates sent to the server are otsil pixel units: x right, y down, pixel centres at +0.5.
"use strict";

const studio = {
  session: null, width: 0, height: 0, handles: [], frames: 0, iou: [], regionIou: [],
  tool: "warp", drag: null, selection: null, running: false, source: null, maskVersion: 0,
};
window.studio = studio; // for tests and the curious

const $ = (id) => document.getElementById(id);
const editor = $("editor");
const ctx = editor.getContext("2d");
const images = { original: null, edited: null, preview: null };
const HANDLES = 16;
const PICK_RADIUS = 10; // CSS pixels

function message(text) {
  const el = $("message");
  el.textContent = text || "";
  el.hidden = !text;
}

function url(path, params = {}) {
  const q = new URLSearchParams({ s: studio.session, ...params });
  return `${path}?${q}`;
}

async function call(path, body, type = "application/json") {
  const response = await fetch(url(path), {
    method: "POST",
    headers: { "Content-Type": type },
    body: type === "application/json" ? JSON.stringify(body || {}) : body,
  });
  const ctype = response.headers.get("Content-Type") || "";
  const payload = ctype.startsWith("application/json") ? await response.json() : await response.blob();
  if (!response.ok) {
    const text = payload && payload.error ? payload.error : `${response.status} ${response.statusText}`;
    throw new Error(text);
  }
  message("");
  return payload;
}

function tinted(img, rgba) {
  // the server's masks are grey PNGs (white inside); paint the inside in one colour
  const c = document.createElement("canvas");
  c.width = img.width;
  c.height = img.height;
  const g = c.getContext("2d");
  g.drawImage(img, 0, 0);
  const data = g.getImageData(0, 0, c.width, c.height);
  const d = data.data;
  for (let k = 0; k < d.length; k += 4) {
    const inside = d[k] > 127;
    d[k] = rgba[0]; d[k + 1] = rgba[1]; d[k + 2] = rgba[2];
    d[k + 3] = inside ? rgba[3] : 0;
  }
  g.putImageData(data, 0, 0);
  return c;
}

function loadImage(src) {
  return new Promise((resolve, reject) => {
    const img = new Image();
    img.onload = () => resolve(img);
    img.onerror = () => reject(new Error(`could not load ${src}`));
    img.src = src;
  });
}

const ORIGINAL_RGBA = [120, 120, 130, 90];
const EDITED_RGBA = [47, 95, 179, 200];

async function refreshMask() {
  studio.maskVersion += 1;
  const img = await loadImage(url("/api/mask.png", { which: "edited", v: studio.maskVersion }));
  images.edited = tinted(img, EDITED_RGBA);
  images.preview = null;
  const got = await fetch(url("/api/handles", { n: HANDLES }));
  studio.handles = (await got.json()).handles;
  $("download-mask").href = url("/api/download/mask.png", { v: studio.maskVersion });
  $("frame").src = url("/api/shaded.png", { v: studio.maskVersion });
  draw();
}

function scale() {
  return editor.width / studio.width;
}

function toPixels(event) {
  // mouse position -> otsil pixel coordinates of the silhouette
  const r = editor.getBoundingClientRect();
  return [((event.clientX - r.left) / r.width) * studio.width,
          ((event.clientY - r.top) / r.height) * studio.height];
}

function draw() {
  const s = scale();
  ctx.setTransform(1, 0, 0, 1, 0, 0);
  ctx.clearRect(0, 0, editor.width, editor.height);
  ctx.imageSmoothingEnabled = false;
  if (images.original) ctx.drawImage(images.original, 0, 0, editor.width, editor.height);
  const shown = images.preview || images.edited;
  if (shown) ctx.drawImage(shown, 0, 0, editor.width, editor.height);
  ctx.setTransform(s, 0, 0, s, 0, 0);
  ctx.lineWidth = 1.5 / s;
  if (studio.tool === "warp") {
    studio.handles.forEach((p, k) => {
      const moved = studio.drag && studio.drag.kind === "point" && studio.drag.index === k;
      const q = moved ? studio.drag.to : p;
      if (moved) {
        ctx.strokeStyle = "#d9622b";
        ctx.beginPath(); ctx.moveTo(p[0], p[1]); ctx.lineTo(q[0], q[1]); ctx.stroke();
      }
      ctx.fillStyle = moved ? "#d9622b" : "#ffffff";
      ctx.strokeStyle = "#1d2230";
      ctx.beginPath(); ctx.arc(q[0], q[1], 4 / s, 0, 2 * Math.PI); ctx.fill(); ctx.stroke();
    });
  }
  const sel = studio.selection;
  if (sel && sel.box) {
    const [x0, y0, x1, y1] = sel.box;
    ctx.setLineDash([4 / s, 3 / s]);
    ctx.strokeStyle = "#d9622b";
    ctx.strokeRect(x0, y0, x1 - x0, y1 - y0);
    ctx.setLineDash([]);
    if (sel.pivot) {
      const [px, py] = sel.pivot;
      const [hx, hy] = handlePosition(sel);
      ctx.strokeStyle = "#d9622b";
      ctx.beginPath(); ctx.moveTo(px, py); ctx.lineTo(hx, hy); ctx.stroke();
      ctx.beginPath(); ctx.moveTo(px - 6 / s, py); ctx.lineTo(px + 6 / s, py);
      ctx.moveTo(px, py - 6 / s); ctx.lineTo(px, py + 6 / s); ctx.stroke();
      ctx.fillStyle = "#d9622b";
      ctx.beginPath(); ctx.arc(hx, hy, 5 / s, 0, 2 * Math.PI); ctx.fill();
      ctx.fillStyle = "#1d2230";
      ctx.font = `${12 / s}px system-ui`;
      ctx.fillText(`${sel.angle.toFixed(0)}°`, hx + 8 / s, hy - 8 / s);
    }
  }
}

function handlePosition(sel) {
  // the rotation handle: the selection's far end, turned by the current angle about the pivot
  const [px, py] = sel.pivot;
  const a = (-sel.angle * Math.PI) / 180; // counter-clockwise on screen is a negative angle in y-down
  const dx = sel.arm[0], dy = sel.arm[1];
  return [px + dx * Math.cos(a) - dy * Math.sin(a), py + dx * Math.sin(a) + dy * Math.cos(a)];
}

function near(p, q) {
  const s = scale() * (editor.getBoundingClientRect().width / editor.width);
  return Math.hypot(p[0] - q[0], p[1] - q[1]) * s <= PICK_RADIUS;
}

// ------------------------------------------------------------------ live preview, throttled

let previewBusy = false;
let previewNext = null;

function preview(edit) {
  previewNext = edit;
  if (previewBusy) return;
  previewBusy = true;
  const next = previewNext;
  previewNext = null;
  let address = null;
  call("/api/preview", next)
    .then((blob) => loadImage((address = URL.createObjectURL(blob))))
    .then((img) => {
      if (studio.drag) images.preview = tinted(img, EDITED_RGBA);
      draw();
    })
    .catch((err) => message(err.message))
    .finally(() => {
      if (address) URL.revokeObjectURL(address);
      previewBusy = false;
      if (previewNext && studio.drag) preview(previewNext);
    });
}

function currentEdit() {
  const d = studio.drag;
  if (!d) return null;
  if (d.kind === "point") {
    const src = studio.handles.map((p) => [p[0], p[1]]);
    const dst = src.map((p, k) => (k === d.index ? clampPoint(d.to) : p));
    return { kind: "warp", src, dst, method: $("method").value };
  }
  if (d.kind === "turn") {
    const sel = studio.selection;
    return { kind: "rotate", box: sel.box, pivot: sel.pivot, angle: sel.angle };
  }
  return null;
}

function clampPoint(p) {
  return [Math.min(Math.max(p[0], 0), studio.width), Math.min(Math.max(p[1], 0), studio.height)];
}

async function commit(edit) {
  try {
    const stats = await call("/api/edit", edit);
    showStats(stats);
  } catch (err) {
    message(err.message);
  }
  await refreshMask();
}

function showStats(stats) {
  $("edit-status").textContent =
    `${stats.changed} pixels changed by ${stats.edits} edit${stats.edits === 1 ? "" : "s"}`;
  studio.changed = stats.changed;
}

// ------------------------------------------------------------------ gestures

editor.addEventListener("pointerdown", (event) => {
  if (studio.running) return;
  const p = toPixels(event);
  editor.setPointerCapture(event.pointerId);
  if (studio.tool === "warp") {
    const index = studio.handles.findIndex((q) => near(p, q));
    if (index >= 0) studio.drag = { kind: "point", index, to: p };
  } else {
    const sel = studio.selection;
    if (sel && sel.pivot && near(p, handlePosition(sel))) {
      studio.drag = { kind: "turn", start: Math.atan2(p[1] - sel.pivot[1], p[0] - sel.pivot[0]),
                      angle0: sel.angle };
    } else if (sel && sel.pivot && near(p, sel.pivot)) {
      studio.drag = { kind: "pivot" };
    } else {
      studio.selection = { box: [p[0], p[1], p[0], p[1]], pivot: null, angle: 0 };
      studio.drag = { kind: "box" };
    }
  }
  draw();
});

editor.addEventListener("pointermove", (event) => {
  const d = studio.drag;
  if (!d) return;
  const p = toPixels(event);
  const sel = studio.selection;
  if (d.kind === "point") {
    d.to = p;
    preview(currentEdit());
  } else if (d.kind === "box") {
    sel.box[2] = p[0];
    sel.box[3] = p[1];
  } else if (d.kind === "pivot") {
    sel.pivot = clampPoint(p);
  } else if (d.kind === "turn") {
    const now = Math.atan2(p[1] - sel.pivot[1], p[0] - sel.pivot[0]);
    let turn = (-(now - d.start) * 180) / Math.PI; // y is down: counter-clockwise is negative
    turn = ((turn + 540) % 360) - 180;
    sel.angle = d.angle0 + turn;
    preview(currentEdit());
  }
  draw();
});

async function endDrag() {
  const d = studio.drag;
  if (!d) return;
  const edit = currentEdit();
  studio.drag = null;
  const sel = studio.selection;
  if (d.kind === "point") {
    if (edit && !near(edit.src[d.index], edit.dst[d.index])) await commit(edit);
    else { images.preview = null; draw(); }
  } else if (d.kind === "box") {
    const [x0, y0, x1, y1] = sel.box;
    sel.box = [Math.min(x0, x1), Math.min(y0, y1), Math.max(x0, x1), Math.max(y0, y1)];
    if (sel.box[2] - sel.box[0] < 2 || sel.box[3] - sel.box[1] < 2) {
      studio.selection = null;
    } else {
      try {
        sel.pivot = (await call("/api/pivot", { box: sel.box })).pivot;
        const cx = (sel.box[0] + sel.box[2]) / 2, cy = (sel.box[1] + sel.box[3]) / 2;
        sel.arm = [cx - sel.pivot[0], cy - sel.pivot[1]];
        if (Math.hypot(sel.arm[0], sel.arm[1]) < 8) sel.arm = [24, 0];
        $("hint").textContent = "Drag the orange dot around the cross to turn the part "
          + "(drag the cross to move the pivot).";
      } catch (err) {
        message(err.message);
        studio.selection = null;
      }
    }
  } else if (d.kind === "turn") {
    if (Math.abs(sel.angle) >= 0.5) {
      await commit(edit);
      studio.selection = null;
      setHint();
    }
  }
  draw();
}

editor.addEventListener("pointerup", endDrag);
editor.addEventListener("pointercancel", endDrag);

function setHint() {
  $("hint").textContent = studio.tool === "warp"
    ? "Drag a white point on the outline; the other points stay pinned."
    : "Drag a box around a part (a limb); it turns about the cross where it joins the rest.";
}

document.querySelectorAll("input[name=tool]").forEach((el) => {
  el.addEventListener("change", () => {
    studio.tool = el.value;
    studio.selection = null;
    setHint();
    draw();
  });
});

$("undo").addEventListener("click", async () => {
  try { showStats(await call("/api/undo")); } catch (err) { message(err.message); }
  await refreshMask();
});

$("reset").addEventListener("click", async () => {
  try { showStats(await call("/api/reset")); } catch (err) { message(err.message); }
  await refreshMask();
});

const MAX_UPLOAD = 4 * 1024 * 1024;

$("upload").addEventListener("change", async (event) => {
  const file = event.target.files[0];
  event.target.value = "";
  if (!file) return;
  if (file.size > MAX_UPLOAD) {
    message(`${file.name} is ${(file.size / 1048576).toFixed(1)} MiB; the limit is 4 MiB`);
    return;
  }
  try {
    showStats(await call("/api/upload", file, "image/png"));
    await refreshMask();
  } catch (err) {
    message(`${file.name}: ${err.message}`);
  }
});

// ------------------------------------------------------------------ following

function plotIou() {
  const c = $("iou");
  const g = c.getContext("2d");
  const w = c.width, h = c.height, left = 34, bottom = 20, top = 8, right = 8;
  g.clearRect(0, 0, w, h);
  const n = Math.max(1, Number($("iterations").value) || 1);
  const all = studio.iou.concat(studio.regionIou).map((p) => p[1]);
  const lo = all.length ? Math.max(0, Math.floor(Math.min(...all) * 10) / 10) : 0;
  const x = (it) => left + ((w - left - right) * it) / n;
  const y = (v) => top + (h - top - bottom) * (1 - (v - lo) / (1 - lo || 1));
  g.strokeStyle = "#ccd";
  g.fillStyle = "#667";
  g.font = "11px system-ui";
  for (let k = 0; k <= 4; k += 1) {
    const v = lo + ((1 - lo) * k) / 4;
    g.beginPath(); g.moveTo(left, y(v)); g.lineTo(w - right, y(v)); g.stroke();
    g.fillText(v.toFixed(2), 2, y(v) + 4);
  }
  g.fillStyle = "#667";
  g.fillText(`iterations 0 to ${n}`, w - right - 100, h - 4);
  const line = (pts, colour) => {
    g.strokeStyle = colour;
    g.lineWidth = 2;
    g.beginPath();
    pts.forEach(([it, v], k) => (k ? g.lineTo(x(it), y(v)) : g.moveTo(x(it), y(v))));
    g.stroke();
    g.lineWidth = 1;
  };
  line(studio.iou, "#2f5fb3");
  line(studio.regionIou, "#d9622b");
  g.fillStyle = "#2f5fb3"; g.fillText("IoU", left + 6, h - 4);
  g.fillStyle = "#d9622b"; g.fillText("IoU in the edited region", left + 36, h - 4);
}

function record(data) {
  studio.iou.push([data.iteration, data.iou]);
  studio.regionIou.push([data.iteration, data.region_iou]);
  $("run-status").textContent = `iteration ${data.iteration}: IoU ${data.iou.toFixed(3)}, `
    + `in the edited region ${data.region_iou.toFixed(3)}; ${studio.frames} frames`;
  plotIou();
}

function setRunning(running) {
  studio.running = running;
  $("follow").disabled = running;
  $("stop").disabled = !running;
  ["download-obj", "download-gif"].forEach((id) => $(id).classList.toggle("disabled", running));
}

$("follow").addEventListener("click", async () => {
  const options = {
    strategy: $("strategy").value,
    lr: Number($("lr").value),
    iterations: Number($("iterations").value),
  };
  try {
    await call("/api/follow", options);
  } catch (err) {
    message(err.message);
    return;
  }
  studio.frames = 0;
  studio.iou = [];
  studio.regionIou = [];
  studio.done = null;
  setRunning(true);
  $("run-status").textContent = "starting…";
  plotIou();
  const source = new EventSource(url("/api/events"));
  studio.source = source;
  source.addEventListener("frame", (event) => {
    const data = JSON.parse(event.data);
    studio.frames += 1;
    $("frame").src = `data:image/png;base64,${data.png}`;
    record(data);
  });
  source.addEventListener("progress", (event) => record(JSON.parse(event.data)));
  source.addEventListener("done", (event) => {
    const data = JSON.parse(event.data);
    source.close();
    studio.done = data;
    setRunning(false);
    const v = Date.now();
    $("download-obj").href = url("/api/download/final.obj", { v });
    $("download-gif").href = url("/api/download/animation.gif", { v });
    $("run-status").textContent = `${data.stopped === "stopped" ? "stopped" : "done"} after `
      + `iteration ${data.iteration}: IoU ${data.iou.toFixed(3)}; ${data.frames} frames`;
  });
  source.addEventListener("failed", (event) => {
    source.close();
    setRunning(false);
    message(JSON.parse(event.data).message);
  }); // a dropped connection ("error") reconnects by itself and resumes from the last event
});

$("stop").addEventListener("click", async () => {
  try { await call("/api/stop"); } catch (err) { message(err.message); }
});

// ------------------------------------------------------------------ start

async function start() {
  try {
    const info = await call("/api/session");
    Object.assign(studio, { session: info.session, width: info.width, height: info.height });
    $("mesh-name").textContent = `${info.name}, ${info.width}×${info.height} pixels`;
    for (const name of info.strategies) $("strategy").add(new Option(name, name));
    for (const name of info.methods) $("method").add(new Option(name, name));
    $("strategy").value = info.defaults.strategy;
    $("lr").value = info.defaults.lr;
    // each strategy has its own default step size: choosing one shows it (type over it after)
    $("strategy").addEventListener("change", () => {
      $("lr").value = info.step_sizes[$("strategy").value];
    });
    $("iterations").value = info.defaults.iterations;
    const img = await loadImage(url("/api/mask.png", { which: "original" }));
    images.original = tinted(img, ORIGINAL_RGBA);
    await refreshMask();
    setHint();
    plotIou();
    studio.ready = true;
  } catch (err) {
    message(`could not start: ${err.message}`);
  }
}

start();
