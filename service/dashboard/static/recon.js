"use strict";
// The dashboard's reconstruction panel: downloads through the authenticated API, the job's state, metrics,
// preview and export links. Loaded before app.js (classic scripts: one shared scope with api(), $, fmt).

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
  const ready = j && j.state === "completed";  // mesh, preview and metrics are there
  // exports (service/exports): the LAS needs the fused cloud, the others only frames or nothing
  for (const a of document.querySelectorAll("a[data-export]")) {
    a.dataset.path = `${base}/export?format=${a.dataset.export}`;
    a.href = a.dataset.path;
    if (a.dataset.needs === "recon") a.hidden = !ready;
  }
  for (const [id, name] of [["dl-ply", "ply"], ["dl-glb", "glb"]]) {
    const a = $(id);
    a.hidden = !ready || !j.downloads[name];
    if (ready && j.downloads[name]) { a.dataset.path = j.downloads[name]; a.href = j.downloads[name]; }
  }
  const img = $("recon-preview");
  if (ready && j.downloads.preview && !(prev && prev.id === j.id && prev.state === "completed" && !img.hidden)) {
    api(j.downloads.preview).then((r) => r.blob()).then((b) => {
      if (sel !== s) return;
      img.src = URL.createObjectURL(b);
      img.hidden = false;
    }).catch(showError);
  } else if (!ready) {
    img.hidden = true;
  }
}
