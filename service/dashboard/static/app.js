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
  // rows are keyed by mission id and updated in place: rebuilding them every poll would swap the element under a
  // pending click (and a user's text selection) for a new one
  const body = $("missions").querySelector("tbody");
  const old = new Map([...body.querySelectorAll("tr")].map((tr) => [tr.dataset.id, tr]));
  for (const m of missions) {
    let tr = old.get(m.id);
    old.delete(m.id);
    if (!tr) tr = missionRow(m.id);
    tr.className = sel && sel.id === m.id ? "selected" : "";
    const td = tr.children;
    td[0].firstChild.textContent = m.name ? `${m.name} ` : "";
    td[0].lastChild.textContent = m.id;
    const badge = td[1].firstChild;
    badge.className = `badge ${m.state}`;
    badge.textContent = m.state;
    td[2].textContent = `${m.frames} / ${m.budget.max_views}`;
    td[3].textContent = `${m.budget.max_views} views, ${fmt(m.budget.max_path_m, 0)} m`;
    td[4].textContent = m.planner;
    body.appendChild(tr); // moves an existing row into the list's order
  }
  for (const tr of old.values()) tr.remove();
  $("missions-empty").hidden = missions.length > 0;
}

function missionRow(id) {
  const tr = document.createElement("tr");
  tr.dataset.id = id;
  for (const cls of ["name", "state", "views", "budget", "planner"]) {
    const td = document.createElement("td");
    td.className = cls;
    if (cls === "name") td.append(document.createTextNode(""), document.createElement("code"));
    if (cls === "state") td.appendChild(document.createElement("span"));
    tr.appendChild(td);
  }
  tr.addEventListener("click", () => select(id));
  return tr;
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
  const est = m.coverage_estimate;  // null: the planner keeps no model to estimate from
  $("cov-est").textContent = est == null ? "–" : `${fmt(100 * est, 0)} %`;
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
      if (d.coverage_estimate != null) {
        m.coverage_estimate = d.coverage_estimate;
        renderProgress(m.frames, m.budget.max_views, m.accepted, m.path_m);
      }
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

// ---- start ----------------------------------------------------------------------------------------------
document.addEventListener("DOMContentLoaded", () => {
  initKey();
  initButtons();
  initScene();
  window.addEventListener("resize", drawScene);
  refreshMissions();
  setInterval(() => { refreshMissions(); }, LIST_POLL_MS);
});
