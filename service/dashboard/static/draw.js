"use strict";
// Drawing for the dashboard (app.js holds the state, the API calls and the events): frame images, depth
// and uncertainty colour maps, the 3D scene of the mission and the Bag-of-Views polar chart. Loaded before
// app.js; both are classic scripts, so these functions and app.js's globals (sel, $) share one scope.
// ---- images ---------------------------------------------------------------------------------------------
function clearImages() {
  for (const id of ["img-rgb", "img-depth", "img-unc"]) {
    const c = $(id);
    const g = c.getContext("2d");
    g.fillStyle = "#10151c";
    g.fillRect(0, 0, c.width, c.height);
    delete c.dataset.seq;
  }
  $("cap-rgb").textContent = "no frame yet";
  $("cap-depth").textContent = "";
  $("cap-unc").textContent = "";
}

function placeholder(canvas, text) {
  const g = canvas.getContext("2d");
  g.fillStyle = "#10151c";
  g.fillRect(0, 0, canvas.width, canvas.height);
  g.fillStyle = "#6b7785";
  g.font = "13px sans-serif";
  g.textAlign = "center";
  g.fillText(text, canvas.width / 2, canvas.height / 2);
}

async function showFrame(s, f) {
  const base = `/v1/missions/${s.id}/frames/${f.seq}`;
  const tag = `#${f.seq} · ${f.accepted ? "accepted" : "rejected"} · utility ${fmt(f.utility, 1)}`;
  try {
    const blob = await (await api(`${base}/rgb.png`)).blob();
    const bmp = await createImageBitmap(blob);
    if (sel !== s || s.shownSeq !== f.seq) return;
    const c = $("img-rgb");
    c.width = bmp.width; c.height = bmp.height;
    c.getContext("2d").drawImage(bmp, 0, 0);
    c.dataset.seq = String(f.seq);
    $("cap-rgb").textContent = tag;
  } catch (e) { showError(e); }
  await showDepth(s, f, "completed", $("img-depth"), $("cap-depth"), TURBO, "depth");
  if (f.files.includes("uncertainty")) {
    await showDepth(s, f, "uncertainty", $("img-unc"), $("cap-unc"), MAGMA, "σ");
  } else {
    placeholder($("img-unc"), `no uncertainty image (perception: ${f.perception || "?"})`);
    $("cap-unc").textContent = "";
  }
}

async function showDepth(s, f, kind, canvas, cap, cmap, label) {
  try {
    const buf = await (await api(`/v1/missions/${s.id}/frames/${f.seq}/${kind}.png`)).arrayBuffer();
    const img = await decodePng16(buf);
    if (sel !== s || s.shownSeq !== f.seq) return;
    const { lo, hi } = colorize(canvas, img, cmap);
    canvas.dataset.seq = String(f.seq);
    cap.textContent = Number.isFinite(lo) ? `${label} ${fmt(lo / 1000, 2)}–${fmt(hi / 1000, 2)} m` : "no returns";
  } catch (e) {
    placeholder(canvas, `cannot show ${kind}: ${e.message || e}`);
  }
}

// Depth is a 16-bit PNG in millimetres; canvas would quantise it to 8 bits, so decode the PNG here
// (zlib via the browser's DecompressionStream, then the five PNG row filters).
async function decodePng16(buf) {
  const b = new Uint8Array(buf);
  const dv = new DataView(buf);
  let p = 8;
  let w = 0, h = 0, depth = 0, ctype = 0;
  const idat = [];
  while (p < b.length) {
    const len = dv.getUint32(p);
    const type = String.fromCharCode(b[p + 4], b[p + 5], b[p + 6], b[p + 7]);
    const body = b.subarray(p + 8, p + 8 + len);
    if (type === "IHDR") {
      w = dv.getUint32(p + 8); h = dv.getUint32(p + 12); depth = b[p + 16]; ctype = b[p + 17];
      if (b[p + 20] !== 0) throw new Error("interlaced PNG");
    } else if (type === "IDAT") idat.push(body);
    else if (type === "IEND") break;
    p += 12 + len;
  }
  const channels = { 0: 1, 2: 3, 4: 2, 6: 4 }[ctype];
  if (!channels) throw new Error(`PNG colour type ${ctype}`);
  const raw = new Uint8Array(await new Response(new Blob(idat).stream()
    .pipeThrough(new DecompressionStream("deflate"))).arrayBuffer());
  const bpp = Math.max(1, (channels * depth) >> 3);
  const stride = (w * channels * depth + 7) >> 3;
  const out = new Uint8Array(stride * h);
  for (let y = 0; y < h; y++) {
    const f = raw[y * (stride + 1)];
    const src = raw.subarray(y * (stride + 1) + 1, (y + 1) * (stride + 1));
    const row = out.subarray(y * stride, (y + 1) * stride);
    const up = y > 0 ? out.subarray((y - 1) * stride, y * stride) : null;
    for (let x = 0; x < stride; x++) {
      const a = x >= bpp ? row[x - bpp] : 0;
      const u = up ? up[x] : 0;
      const c = up && x >= bpp ? up[x - bpp] : 0;
      let v = src[x];
      if (f === 1) v += a;
      else if (f === 2) v += u;
      else if (f === 3) v += (a + u) >> 1;
      else if (f === 4) {
        const pa = Math.abs(u - c), pb = Math.abs(a - c), pc = Math.abs(a + u - 2 * c);
        v += pa <= pb && pa <= pc ? a : pb <= pc ? u : c;
      }
      row[x] = v & 255;
    }
  }
  const values = new Float32Array(w * h);
  for (let i = 0; i < w * h; i++) {
    values[i] = depth === 16 ? (out[i * channels * 2] << 8) | out[i * channels * 2 + 1] : out[i * channels];
  }
  return { width: w, height: h, values };
}

function colorize(canvas, img, cmap) {
  const valid = [];
  for (let i = 0; i < img.values.length; i += 7) if (img.values[i] > 0) valid.push(img.values[i]);
  valid.sort((a, b) => a - b);
  const lo = valid.length ? valid[Math.floor(valid.length * 0.02)] : NaN;
  const hi = valid.length ? valid[Math.floor(valid.length * 0.98)] : NaN;
  canvas.width = img.width; canvas.height = img.height;
  const g = canvas.getContext("2d");
  const px = g.createImageData(img.width, img.height);
  const span = Math.max(1e-6, hi - lo);
  for (let i = 0; i < img.values.length; i++) {
    const v = img.values[i];
    const o = i * 4;
    if (!(v > 0)) { px.data[o] = 16; px.data[o + 1] = 21; px.data[o + 2] = 28; }
    else {
      const [r, gg, b] = cmap(Math.min(1, Math.max(0, (v - lo) / span)));
      px.data[o] = r; px.data[o + 1] = gg; px.data[o + 2] = b;
    }
    px.data[o + 3] = 255;
  }
  g.putImageData(px, 0, 0);
  return { lo, hi };
}

// small piecewise-linear colour maps (anchors sampled from turbo and magma)
function ramp(stops) {
  return (t) => {
    const x = t * (stops.length - 1);
    const i = Math.min(stops.length - 2, Math.floor(x));
    const f = x - i;
    return [0, 1, 2].map((k) => Math.round(stops[i][k] + f * (stops[i + 1][k] - stops[i][k])));
  };
}
const TURBO = ramp([[48, 18, 59], [70, 107, 227], [40, 187, 236], [49, 241, 153], [163, 253, 61],
  [237, 208, 58], [251, 128, 34], [210, 49, 5], [122, 4, 3]]);
const MAGMA = ramp([[0, 0, 4], [59, 15, 112], [140, 41, 129], [222, 73, 104], [254, 159, 109], [252, 253, 191]]);

// ---- 3D scene (hand-written projection: a few hundred points and lines need no 3D library) ---------------
const view3d = { yaw: -0.6, pitch: 0.45, zoom: 1.0 };

function initScene() {
  const c = $("scene3d");
  let drag = null;
  c.addEventListener("pointerdown", (e) => { drag = [e.clientX, e.clientY]; c.setPointerCapture(e.pointerId); });
  c.addEventListener("pointerup", () => { drag = null; });
  c.addEventListener("pointermove", (e) => {
    if (!drag) return;
    view3d.yaw -= (e.clientX - drag[0]) * 0.01;
    view3d.pitch = Math.max(-0.1, Math.min(1.5, view3d.pitch + (e.clientY - drag[1]) * 0.01));
    drag = [e.clientX, e.clientY];
    drawScene();
  });
  c.addEventListener("wheel", (e) => {
    e.preventDefault();
    view3d.zoom = Math.max(0.3, Math.min(5, view3d.zoom * (e.deltaY < 0 ? 1.1 : 1 / 1.1)));
    drawScene();
  }, { passive: false });
}

function sphericalToEnu(c, r, az, el) {
  return [c[0] + r * Math.cos(el) * Math.cos(az), c[1] + r * Math.cos(el) * Math.sin(az), c[2] + r * Math.sin(el)];
}

function drawScene() {
  if (!sel || !sel.mission) return;
  const m = sel.mission;
  const c = $("scene3d");
  const g = c.getContext("2d");
  const W = c.width, H = c.height;
  g.fillStyle = "#0d1218";
  g.fillRect(0, 0, W, H);
  const [lo, hi] = m.target.bbox_enu;
  const ctr = m.target.center_enu;
  const flown = sel.frames.map((f) => f.position_enu);
  const proposed = [...sel.views.values()];
  const next = m.next_view;
  const rejected = sel.rejected.map((v) => sphericalToEnu(ctr, v.r, v.azimuth, v.elevation));
  const pts = [lo, hi, ...flown, ...proposed.map((v) => v.enu), ...rejected];
  let extent = 1;
  for (const p of pts) extent = Math.max(extent, Math.hypot(p[0] - ctr[0], p[1] - ctr[1], p[2] - ctr[2]));
  const cy = Math.cos(view3d.yaw), sy = Math.sin(view3d.yaw), cp = Math.cos(view3d.pitch), sp = Math.sin(view3d.pitch);
  const scale = (0.42 * Math.min(W, H) * view3d.zoom) / extent;
  const dist = 3.2 * extent;
  const proj = (p) => {
    const x = p[0] - ctr[0], y = p[1] - ctr[1], z = p[2] - ctr[2];
    const xr = cy * x - sy * y; // screen right
    const yr = sy * x + cy * y; // into the screen before tilting
    const zc = cp * yr + sp * z; // depth after tilting
    const up = -sp * yr + cp * z;
    const k = dist / (dist + zc);
    return [W / 2 + scale * k * xr, H / 2 - scale * k * up, zc];
  };
  const line = (a, b, style, width = 1) => {
    const [x0, y0] = proj(a), [x1, y1] = proj(b);
    g.strokeStyle = style; g.lineWidth = width;
    g.beginPath(); g.moveTo(x0, y0); g.lineTo(x1, y1); g.stroke();
  };
  // ground grid at the box's floor
  const gz = lo[2];
  const half = Math.ceil(extent / 5) * 5;
  for (let v = -half; v <= half; v += half / 5) {
    line([ctr[0] + v, ctr[1] - half, gz], [ctr[0] + v, ctr[1] + half, gz], "#1d2833");
    line([ctr[0] - half, ctr[1] + v, gz], [ctr[0] + half, ctr[1] + v, gz], "#1d2833");
  }
  line([ctr[0], ctr[1], gz], [ctr[0] + half, ctr[1], gz], "#7a3b3b", 2); // east
  line([ctr[0], ctr[1], gz], [ctr[0], ctr[1] + half, gz], "#3b7a48", 2); // north
  const [ex, ey] = proj([ctr[0] + half * 1.08, ctr[1], gz]);
  const [nx, ny] = proj([ctr[0], ctr[1] + half * 1.08, gz]);
  g.fillStyle = "#8a96a3"; g.font = "11px sans-serif";
  g.fillText("E", ex, ey); g.fillText("N", nx, ny);
  // target bounding box
  const corner = (i) => [i & 1 ? hi[0] : lo[0], i & 2 ? hi[1] : lo[1], i & 4 ? hi[2] : lo[2]];
  for (let i = 0; i < 8; i++) {
    for (const bit of [1, 2, 4]) if (!(i & bit)) line(corner(i), corner(i | bit), "#e8c547", 1.5);
  }
  const dot = (p, r, fill, stroke) => {
    const [x, y] = proj(p);
    g.beginPath(); g.arc(x, y, r, 0, 2 * Math.PI);
    if (fill) { g.fillStyle = fill; g.fill(); }
    if (stroke) { g.strokeStyle = stroke; g.lineWidth = 1.5; g.stroke(); }
  };
  const sight = (p, style) => line(p, ctr, style, 0.6);
  // proposed views (every proposal the planner made)
  for (const v of proposed) dot(v.enu, 2.5, null, "#c98a3d");
  for (const p of rejected) {
    const [x, y] = proj(p);
    g.strokeStyle = "#e05757"; g.lineWidth = 1.5;
    g.beginPath(); g.moveTo(x - 4, y - 4); g.lineTo(x + 4, y + 4); g.moveTo(x + 4, y - 4); g.lineTo(x - 4, y + 4); g.stroke();
  }
  // flown path
  for (let i = 1; i < flown.length; i++) line(flown[i - 1], flown[i], "#3f8fd8", 1.5);
  sel.frames.forEach((f) => { sight(f.position_enu, "rgba(63,143,216,0.25)"); dot(f.position_enu, 4, f.accepted ? "#3f8fd8" : null, "#3f8fd8"); });
  // vehicle: the link's live position when a vehicle is connected, else where the last frame was taken
  let vehicle = null;
  if (m.link && m.link.position_enu) vehicle = m.link.position_enu;  // the server converts (conventions.geo)
  else if (flown.length) vehicle = flown[flown.length - 1];
  if (next) {
    sight(next.enu, "rgba(255,159,67,0.6)");
    if (vehicle) line(vehicle, next.enu, "rgba(255,159,67,0.8)", 1);
    dot(next.enu, 6, "#ff9f43", "#ffffff");
  }
  if (vehicle) {
    const [x, y] = proj(vehicle);
    g.fillStyle = "#4cd97b";
    g.beginPath(); g.moveTo(x, y - 8); g.lineTo(x + 7, y + 6); g.lineTo(x - 7, y + 6); g.closePath(); g.fill();
  }
  c.dataset.flown = String(flown.length);
  c.dataset.proposed = String(proposed.length);
}

// ---- polar chart of the BoV utility per view range ------------------------------------------------------
// ranges are azimuth sectors, id = ⌊az / (2π/N)⌋; the API does not say N, so take the service's default (8)
// unless the frames contradict it, then the smallest N consistent with every (azimuth, range id) seen
function rangeCount(frames) {
  const two = 2 * Math.PI;
  const fits = (n) => frames.every((f) => {
    const az = ((f.viewpoint[1] % two) + two) % two;
    return Math.min(n - 1, Math.floor(az / (two / n) + 1e-9)) === f.range_id;
  });
  if (fits(8)) return 8;
  const maxId = Math.max(0, ...frames.map((f) => f.range_id));
  for (let n = maxId + 1; n <= 64; n++) if (fits(n)) return n;
  return maxId + 1;
}

function drawPolar() {
  if (!sel) return;
  const c = $("polar");
  const g = c.getContext("2d");
  const W = c.width, H = c.height, cx = W / 2, cy = H / 2, R = Math.min(W, H) / 2 - 26;
  g.fillStyle = "#0d1218";
  g.fillRect(0, 0, W, H);
  const frames = sel.frames.filter((f) => Array.isArray(f.viewpoint));
  const n = rangeCount(frames);
  const latest = new Array(n).fill(null);
  const count = new Array(n).fill(0);
  for (const f of frames) {
    const k = f.range_id % n;
    latest[k] = f.utility;
    count[k] += 1;
  }
  let maxAbs = 1e-9;
  for (const f of frames) maxAbs = Math.max(maxAbs, Math.abs(f.utility));
  // rings and sector borders
  g.strokeStyle = "#1f2a36"; g.lineWidth = 1;
  for (const f of [0.25, 0.5, 0.75, 1]) { g.beginPath(); g.arc(cx, cy, R * f, 0, 2 * Math.PI); g.stroke(); }
  for (let k = 0; k < n; k++) {
    const a = (2 * Math.PI * k) / n;
    g.beginPath(); g.moveTo(cx, cy); g.lineTo(cx + R * Math.cos(a), cy - R * Math.sin(a)); g.stroke();
  }
  // screen angle = −azimuth: east to the right, north up, counter-clockwise like the azimuth
  for (let k = 0; k < n; k++) {
    if (latest[k] === null) continue;
    const a0 = (2 * Math.PI * k) / n, a1 = (2 * Math.PI * (k + 1)) / n;
    const r = (R * Math.abs(latest[k])) / maxAbs;
    g.beginPath(); g.moveTo(cx, cy); g.arc(cx, cy, r, -a0, -a1, true); g.closePath();
    g.fillStyle = latest[k] >= 0 ? "rgba(46,196,182,0.55)" : "rgba(224,87,87,0.45)";
    g.fill();
    g.strokeStyle = latest[k] >= 0 ? "#2ec4b6" : "#e05757"; g.stroke();
    const am = -(a0 + a1) / 2;
    g.fillStyle = "#8a96a3"; g.font = "10px sans-serif"; g.textAlign = "center";
    g.fillText(`${count[k]}×`, cx + (R + 14) * Math.cos(am), cy + (R + 14) * Math.sin(am) + 3);
  }
  for (const f of frames) {
    const az = f.viewpoint[1];
    const r = (R * Math.abs(f.utility)) / maxAbs;
    g.beginPath(); g.arc(cx + r * Math.cos(-az), cy + r * Math.sin(-az), 2.5, 0, 2 * Math.PI);
    g.fillStyle = f.utility >= 0 ? "#d8f3f0" : "#f3b1b1"; g.fill();
  }
  g.fillStyle = "#8a96a3"; g.font = "11px sans-serif"; g.textAlign = "left";
  g.fillText(`|utility| max ${fmt(maxAbs, 1)}`, 6, 14);
  g.fillText(`${n} ranges`, 6, H - 6);
  g.textAlign = "center";
  g.fillText("E", cx + R + 14, cy + 4); g.fillText("N", cx, cy - R - 8);
  c.dataset.ranges = String(n);
  c.dataset.views = String(frames.length);
}
