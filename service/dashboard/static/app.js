// uavscan mission dashboard: plain JS, no build step, no third-party code. It calls the /v1 API with the
// operator's key (X-API-Key), reads the mission's Server-Sent Events through fetch() (EventSource cannot send
// headers), and draws the scene, images and charts on canvases by hand.
"use strict";

const KEY_STORE = "uavscan.apiKey";
const FINISHED = ["completed", "aborted", "failed"];
const LIST_POLL_MS = 2000;
const LOG_LINES = 12;
const $ = (id) => document.getElementById(id);

let apiKey = sessionStorage.getItem(KEY_STORE) || "";
let missions = [];
let sel = null; // the selected mission's live state

class ApiError extends Error {
  constructor(status, detail) {
    super(`${status}: ${detail}`);
    this.status = status;
    this.detail = detail;
  }
}

// FastAPI answers {"detail": "text"} or {"detail": [{"loc": [...], "msg": "..."}]}; show its words verbatim
function detailText(detail) {
  if (typeof detail === "string") return detail;
  if (Array.isArray(detail)) {
    return detail.map((d) => (d && d.msg ? `${(d.loc || []).join(".")}: ${d.msg}` : JSON.stringify(d))).join("; ");
  }
  return JSON.stringify(detail);
}

async function api(path, opts = {}) {
  const headers = Object.assign({}, opts.headers || {});
  if (apiKey) headers["X-API-Key"] = apiKey;
  const r = await fetch(path, Object.assign({}, opts, { headers }));
  if (!r.ok) {
    let detail = r.statusText;
    try {
      const j = await r.json();
      if (j && j.detail !== undefined) detail = detailText(j.detail);
    } catch (_) { /* not JSON: keep the status text */ }
    throw new ApiError(r.status, detail);
  }
  return r;
}
const apiJson = async (path, opts) => (await api(path, opts)).json();
const sleep = (ms) => new Promise((res) => setTimeout(res, ms));

function showError(e) {
  const box = $("error");
  if (!e) { box.hidden = true; box.textContent = ""; return; }
  box.hidden = false;
  box.textContent = e instanceof ApiError ? `${e.status} — ${e.detail}` : String(e.message || e);
}

function fmt(x, digits = 2) {
  if (x === null || x === undefined) return "–";
  if (typeof x !== "number") return String(x);
  if (Number.isInteger(x)) return String(x);
  return Math.abs(x) >= 1000 ? x.toFixed(0) : x.toFixed(digits);
}

// ---- API key --------------------------------------------------------------------------------------------
function setKeyStatus(text, bad) {
  const s = $("key-status");
  s.textContent = text;
  s.className = bad ? "bad" : "";
}

function initKey() {
  $("key-input").value = apiKey;
  $("key-form").addEventListener("submit", (ev) => {
    ev.preventDefault();
    apiKey = $("key-input").value.trim();
    if (apiKey) sessionStorage.setItem(KEY_STORE, apiKey); else sessionStorage.removeItem(KEY_STORE);
    deselect();
    refreshMissions();
  });
  $("key-forget").addEventListener("click", () => {
    apiKey = "";
    sessionStorage.removeItem(KEY_STORE);
    $("key-input").value = "";
    deselect();
    missions = [];
    renderMissions();
    refreshMissions();
  });
}

// ---- mission list ---------------------------------------------------------------------------------------
async function refreshMissions() {
  const keyUsed = apiKey;
  try {
    const j = await apiJson("/v1/missions");
    if (keyUsed !== apiKey) return; // the key changed while this was in flight
    missions = j.missions;
    setKeyStatus(apiKey ? "key accepted" : "no key (local server)", false);
  } catch (e) {
    if (keyUsed !== apiKey) return;
    missions = [];
    setKeyStatus(e instanceof ApiError ? e.detail : String(e), true);
  }
  renderMissions();
  if (!sel && location.hash.length > 1 && missions.some((m) => m.id === location.hash.slice(1))) {
    select(location.hash.slice(1));
  }
}

function renderMissions() {
  const body = $("missions").querySelector("tbody");
  body.replaceChildren();
  for (const m of missions) {
    const tr = document.createElement("tr");
    tr.dataset.id = m.id;
    if (sel && sel.id === m.id) tr.className = "selected";
    const cells = [
      [m.name ? `${m.name} ` : "", m.id],
      [m.state],
      [`${m.frames} / ${m.budget.max_views}`],
      [`${m.budget.max_views} views, ${fmt(m.budget.max_path_m, 0)} m`],
      [m.planner],
    ];
    cells.forEach(([a, b], i) => {
      const td = document.createElement("td");
      if (i === 0) {
        td.textContent = a;
        const code = document.createElement("code");
        code.textContent = b;
        td.appendChild(code);
      } else if (i === 1) {
        const s = document.createElement("span");
        s.className = `badge ${a}`;
        s.textContent = a;
        td.appendChild(s);
      } else {
        td.textContent = a;
      }
      td.className = ["name", "state", "views", "budget", "planner"][i];
      tr.appendChild(td);
    });
    tr.addEventListener("click", () => select(m.id));
    body.appendChild(tr);
  }
  $("missions-empty").hidden = missions.length > 0;
}

// ---- one mission ----------------------------------------------------------------------------------------
function deselect() {
  if (sel) sel.ctrl.abort();
  sel = null;
  $("mission").hidden = true;
  $("placeholder").hidden = false;
  showError(null);
}

async function select(id) {
  deselect();
  const s = {
    id, ctrl: new AbortController(), mission: null, frames: [], views: new Map(), rejected: [],
    utilities: new Map(), lastEvent: 0, shownSeq: -1, recon: null, frameTimer: null, missionTimer: null,
  };
  sel = s;
  location.hash = id;
  $("log").replaceChildren();
  clearImages();
  for (const id of ["scene3d", "polar"]) placeholder($(id), "");
  $("recon-metrics").replaceChildren();
  $("recon-preview").hidden = true;
  try {
    s.mission = await apiJson(`/v1/missions/${id}`);
  } catch (e) {
    $("mission").hidden = false;
    $("placeholder").hidden = true;
    $("m-title").textContent = id;
    showError(e);
    return;
  }
  if (sel !== s) return;
  $("mission").hidden = false;
  $("placeholder").hidden = true;
  renderMissions();
  renderHead();
  await Promise.all([refreshFrames(s), refreshRecon(s)]);
  drawScene();
  drawPolar();
  stream(s);
}

function renderHead() {
  const m = sel.mission;
  $("m-title").textContent = m.name || m.id;
  $("m-state").textContent = m.state;
  $("m-state").className = `badge ${m.state}`;
  $("m-meta").textContent = `${m.id} · planner ${m.planner} · target r ${fmt(m.target.radius_m, 1)} m, ` +
    `h ${fmt(m.target.height_m, 1)} m` + (m.vehicle_url ? ` · vehicle ${m.vehicle_url} (${m.link.state})` : " · ground-station flown");
  renderProgress(m.frames, m.budget.max_views, m.accepted, m.path_m);
  $("m-end").textContent = m.end_reason ? `ended: ${m.end_reason}` : "";
}

function renderProgress(frames, maxViews, accepted, pathM) {
  const m = sel.mission;
  const views = $("views");
  views.textContent = String(frames);
  views.dataset.frames = String(frames);
  $("views-max").textContent = String(maxViews);
  $("accepted").textContent = String(accepted);
  $("path").textContent = fmt(pathM, 1);
  $("path-max").textContent = fmt(m.budget.max_path_m, 0);
  $("progress-fill").style.width = `${Math.min(100, (100 * frames) / Math.max(1, maxViews))}%`;
}

// Debounced refetches: events say *that* something changed; the REST resources say what it is now.
function later(s, field, fn, ms = 200) {
  if (s[field]) return;
  s[field] = setTimeout(async () => { s[field] = null; if (sel === s) await fn(s); }, ms);
}

async function refreshMission(s) {
  try {
    s.mission = await apiJson(`/v1/missions/${s.id}`);
  } catch (e) { if (sel === s) showError(e); return; }
  if (sel !== s) return;
  const i = missions.findIndex((m) => m.id === s.id);
  if (i >= 0) { missions[i] = s.mission; renderMissions(); }
  renderHead();
  drawScene();
}

async function refreshFrames(s) {
  let j;
  try {
    j = await apiJson(`/v1/missions/${s.id}/frames`);
  } catch (e) { if (sel === s) showError(e); return; }
  if (sel !== s) return;
  s.frames = j.frames;
  for (const f of s.frames) s.utilities.set(f.seq, f);
  drawScene();
  drawPolar();
  const last = s.frames[s.frames.length - 1];
  if (last && last.seq !== s.shownSeq) {
    s.shownSeq = last.seq;
    showFrame(s, last);
  }
}

// ---- events (SSE over fetch) ----------------------------------------------------------------------------
async function stream(s) {
  setLive(true);
  while (sel === s && !s.ctrl.signal.aborted) {
    try {
      const r = await api(`/v1/missions/${s.id}/events?after=${s.lastEvent}`,
        { signal: s.ctrl.signal, headers: { Accept: "text/event-stream" } });
      const reader = r.body.pipeThrough(new TextDecoderStream()).getReader();
      let buf = "";
      for (;;) {
        const { value, done } = await reader.read();
        if (done) break;
        buf += value.replace(/\r\n?/g, "\n");
        let cut;
        while ((cut = buf.indexOf("\n\n")) >= 0) {
          const block = buf.slice(0, cut);
          buf = buf.slice(cut + 2);
          parseBlock(s, block);
        }
      }
    } catch (e) {
      if (s.ctrl.signal.aborted) return;
      if (e instanceof ApiError) { showError(e); setLive(false); return; }
    }
    // the server closes the stream once the mission is finished and every event is out
    if (sel !== s || (s.mission && FINISHED.includes(s.mission.state))) break;
    await sleep(1000);
  }
  if (sel === s) setLive(false);
}

function setLive(on) { $("m-live").className = on ? "live on" : "live"; }

function parseBlock(s, block) {
  let type = "message";
  let id = null;
  const data = [];
  for (const line of block.split("\n")) {
    if (!line || line.startsWith(":")) continue; // comment (keep-alive)
    const c = line.indexOf(":");
    const field = c < 0 ? line : line.slice(0, c);
    const value = c < 0 ? "" : line.slice(c + 1).replace(/^ /, "");
    if (field === "event") type = value;
    else if (field === "data") data.push(value);
    else if (field === "id") id = value;
  }
  if (id !== null) s.lastEvent = Math.max(s.lastEvent, Number(id) || 0);
  if (!data.length) return;
  let payload;
  try { payload = JSON.parse(data.join("\n")); } catch (_) { payload = data.join("\n"); }
  onEvent(s, type, payload);
}

function onEvent(s, type, d) {
  if (sel !== s) return;
  logEvent(type, d);
  const m = s.mission;
  switch (type) {
    case "state":
      m.state = d.state;
      if (d.reason && FINISHED.includes(d.state)) m.end_reason = d.reason;
      if (FINISHED.includes(d.state)) m.next_view = null;
      renderHead();
      later(s, "missionTimer", refreshMission);
      break;
    case "view":
      s.views.set(d.seq, d);
      m.next_view = d;
      m.views_proposed = Math.max(m.views_proposed, d.seq + 1);
      drawScene();
      break;
    case "view_rejected":
      s.rejected.push(d);
      drawScene();
      break;
    case "frame":
      s.utilities.set(d.seq, Object.assign(s.utilities.get(d.seq) || {}, d));
      later(s, "frameTimer", refreshFrames);
      break;
    case "progress":
      m.frames = d.frames;
      m.accepted = d.accepted;
      m.path_m = d.path_m;
      renderProgress(d.frames, d.max_views, d.accepted, d.path_m);
      break;
    case "link":
      m.link = d;  // events carry the geodetic position only: the mission resource has its ENU
      drawScene();
      later(s, "missionTimer", refreshMission);
      break;
    case "reconstruction":
      later(s, "reconTimer", refreshRecon);
      break;
    default:
      break;
  }
}

function logEvent(type, d) {
  const li = document.createElement("li");
  const t = d && d.ts ? new Date(d.ts * 1000).toLocaleTimeString() : "";
  const brief = Object.entries(d || {}).filter(([k]) => k !== "ts")
    .filter(([, v]) => typeof v !== "object" || v === null)
    .slice(0, 5).map(([k, v]) => `${k}=${fmt(v)}`).join(" ");
  li.textContent = `${t} ${type} ${brief}`;
  const log = $("log");
  log.prepend(li);
  while (log.children.length > LOG_LINES) log.lastChild.remove();
}

// ---- buttons --------------------------------------------------------------------------------------------
async function command(label, path, body) {
  if (!sel) return;
  const s = sel;
  showError(null);
  try {
    const opts = { method: "POST" };
    if (body !== undefined) { opts.body = JSON.stringify(body); opts.headers = { "Content-Type": "application/json" }; }
    await api(path, opts);
  } catch (e) {
    if (sel === s) showError(e);
    return;
  }
  if (sel !== s) return;
  await refreshMission(s);
  if (label === "recon") await refreshRecon(s);
  if (!FINISHED.includes(s.mission.state) && !$("m-live").classList.contains("on")) stream(s);
}

function initButtons() {
  $("btn-start").addEventListener("click", () => command("start", `/v1/missions/${sel.id}/start`));
  $("btn-abort").addEventListener("click", () => command("abort", `/v1/missions/${sel.id}/abort`));
  $("btn-recon").addEventListener("click", () => command("recon", `/v1/missions/${sel.id}/reconstruction`, {}));
  for (const a of document.querySelectorAll("a[data-download]")) {
    a.addEventListener("click", (ev) => { ev.preventDefault(); download(a); });
  }
}

// a plain link cannot carry X-API-Key: fetch the file, then hand the browser a blob URL to save
async function download(a) {
  if (!sel) return;
  try {
    const r = await api(a.dataset.path);
    const blob = await r.blob();
    const url = URL.createObjectURL(blob);
    const tmp = document.createElement("a");
    tmp.href = url;
    tmp.download = `${sel.id}-${a.dataset.download}`;
    document.body.appendChild(tmp);
    tmp.click();
    tmp.remove();
    setTimeout(() => URL.revokeObjectURL(url), 10000);
    a.dataset.bytes = String(blob.size);
  } catch (e) { showError(e); }
}

// ---- reconstruction -------------------------------------------------------------------------------------
async function refreshRecon(s) {
  let j = null;
  try {
    j = await apiJson(`/v1/missions/${s.id}/reconstruction`);
  } catch (e) {
    if (!(e instanceof ApiError && e.status === 404)) { if (sel === s) showError(e); return; }
  }
  if (sel !== s) return;
  if (j && j.state === "none") j = null;  // the mission has no reconstruction yet
  const prev = s.recon;
  s.recon = j;
  renderRecon(s, prev);
  if (j && (j.state === "queued" || j.state === "running")) later(s, "reconTimer", refreshRecon, 1000);
}

function renderRecon(s, prev) {
  const j = s.recon;
  const base = `/v1/missions/${s.id}`;
  $("dl-plan").dataset.path = `${base}/plan`;
  $("dl-plan").href = `${base}/plan`;
  $("recon-none").hidden = !!j;
  $("recon-state").textContent = j ? j.state : "";
  $("recon-state").className = j ? `badge ${j.state}` : "badge";
  const dl = $("recon-metrics");
  dl.replaceChildren();
  if (j && j.error) {
    const dt = document.createElement("dt"); dt.textContent = "error";
    const dd = document.createElement("dd"); dd.textContent = j.error; dd.className = "bad";
    dl.append(dt, dd);
  }
  for (const [k, v] of Object.entries((j && j.metrics) || {})) {
    if (typeof v === "object" && v !== null) continue;
    const dt = document.createElement("dt"); dt.textContent = k;
    const dd = document.createElement("dd"); dd.textContent = fmt(v, 3);
    dd.dataset.metric = k;
    dl.append(dt, dd);
  }
  const done = j && j.state === "done";
  // exports (service/exports): the LAS needs the fused cloud, the others only frames or nothing
  for (const a of document.querySelectorAll("a[data-export]")) {
    a.dataset.path = `${base}/export?format=${a.dataset.export}`;
    a.href = a.dataset.path;
    if (a.dataset.needs === "recon") a.hidden = !done;
  }
  for (const [id, name] of [["dl-ply", "ply"], ["dl-glb", "glb"]]) {
    const a = $(id);
    a.hidden = !done || !j.downloads[name];
    if (done && j.downloads[name]) { a.dataset.path = j.downloads[name]; a.href = j.downloads[name]; }
  }
  const img = $("recon-preview");
  if (done && j.downloads.preview && !(prev && prev.id === j.id && prev.state === "done" && !img.hidden)) {
    api(j.downloads.preview).then((r) => r.blob()).then((b) => {
      if (sel !== s) return;
      img.src = URL.createObjectURL(b);
      img.hidden = false;
    }).catch(showError);
  } else if (!done) {
    img.hidden = true;
  }
}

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

// ---- start ----------------------------------------------------------------------------------------------
document.addEventListener("DOMContentLoaded", () => {
  initKey();
  initButtons();
  initScene();
  window.addEventListener("resize", drawScene);
  refreshMissions();
  setInterval(() => { refreshMissions(); }, LIST_POLL_MS);
});
