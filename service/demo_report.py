"""report.html of `uavscan demo`: trajectory plot, both missions' coverage curves (the mission's planner and the
baseline flown beside it, under the envelope's coverage rule: service.demo_compare), contact sheet,
completed-depth samples, metrics of the mission against the full scan and the reference mesh, and the mesh
preview (all images written beside it)."""

from __future__ import annotations

import html
import json
from pathlib import Path

import numpy as np


def _plots(out: Path, frames: list[dict], scene, shift: np.ndarray, summary: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pts = np.array([f["position_enu"] for f in frames]) - shift if frames else np.zeros((0, 3))
    base = summary.get("baseline") or {}
    bpts = np.array(base.get("positions_enu") or np.zeros((0, 3)))
    lo, hi = scene.target_bbox
    fig, ax = plt.subplots(1, 2, figsize=(10, 4.5))
    for a, (i, j), name in ((ax[0], (0, 1), "top view (E, N)"), (ax[1], (0, 2), "side view (E, U)")):
        a.add_patch(plt.Rectangle((lo[i], lo[j]), hi[i] - lo[i], hi[j] - lo[j], color="tab:gray", alpha=0.5))
        if len(bpts):
            a.plot(bpts[:, i], bpts[:, j], "--s", ms=3, color="tab:orange", alpha=0.8,
                   label=f"{base['planner']} ({base['path_m']:.0f} m)")
        if len(pts):
            a.plot(pts[:, i], pts[:, j], "-o", ms=4, color="tab:blue",
                   label=f"{summary['planner']} ({summary['path_m']:.0f} m)")
            for k, p in enumerate(pts):
                a.annotate(str(k), (p[i], p[j]), fontsize=7)
        a.set_aspect("equal")
        a.set_title(name)
        a.grid(alpha=0.3)
    ax[0].legend(fontsize=8, loc="best")
    fig.tight_layout()
    fig.savefig(out / "trajectory.png", dpi=90)
    plt.close(fig)
    curves = summary.get("coverage_curve") or {}
    if curves:
        fig, a = plt.subplots(figsize=(6, 3.6))
        for name, ys in curves.items():
            a.plot(range(1, len(ys) + 1), ys, "-o" if name == summary["planner"] else "--s", ms=3,
                   color="tab:blue" if name == summary["planner"] else "tab:orange", label=name)
        est = summary.get("coverage_estimate") or []
        if any(e is not None for e in est):
            a.plot([k + 1 for k, e in enumerate(est) if e is not None], [e for e in est if e is not None], ":",
                   color="tab:blue", alpha=0.7, label=f"{summary['planner']}: its own estimate")
        a.set_xlabel("views")
        a.set_ylabel("coverage (share of what the\nfull scan has in sight)")
        a.set_title(summary.get("coverage_rule") or "", fontsize=8)
        a.set_ylim(0, 1.02)
        a.grid(alpha=0.3)
        a.legend()
        fig.tight_layout()
        fig.savefig(out / "coverage_curve.png", dpi=90)
        plt.close(fig)


def _sheet(out: Path, c, mid: str, frames: list[dict]) -> None:
    import cv2

    from conventions.frames import png16_to_depth, write_png

    tiles, depths = [], []
    for f in frames:
        rgb = cv2.imdecode(np.frombuffer(c.get(f"/v1/missions/{mid}/frames/{f['seq']}/rgb.png").content,
                                         np.uint8), cv2.IMREAD_COLOR)
        tiles.append(cv2.cvtColor(cv2.resize(rgb, (160, 120)), cv2.COLOR_BGR2RGB))
    cols = 5
    while len(tiles) % cols:
        tiles.append(np.full((120, 160, 3), 255, np.uint8))
    if tiles:
        rows = [np.hstack(tiles[i:i + cols]) for i in range(0, len(tiles), cols)]
        write_png(out / "contact_sheet.png", np.vstack(rows))
    pick = frames[:: max(1, len(frames) // 4)][:4]
    for f in pick:
        raw = c.get(f"/v1/missions/{mid}/frames/{f['seq']}/completed.png").content
        d = png16_to_depth(cv2.imdecode(np.frombuffer(raw, np.uint8), cv2.IMREAD_UNCHANGED))
        valid = d > 0
        norm = np.zeros_like(d)
        if valid.any():
            lo, hi = np.percentile(d[valid], 2), np.percentile(d[valid], 98)
            norm = np.clip((d - lo) / max(hi - lo, 1e-6), 0, 1)
        col = cv2.applyColorMap((255 - norm * 255).astype(np.uint8), cv2.COLORMAP_TURBO)
        col[~valid] = 0
        depths.append(cv2.cvtColor(col, cv2.COLOR_BGR2RGB))
    if depths:
        write_png(out / "completed_depth.png", np.hstack(depths))
    sig = []
    for f in pick:
        if "uncertainty" not in f.get("files", []):
            continue
        raw = c.get(f"/v1/missions/{mid}/frames/{f['seq']}/uncertainty.png").content
        s_m = png16_to_depth(cv2.imdecode(np.frombuffer(raw, np.uint8), cv2.IMREAD_UNCHANGED))
        hi = max(float(np.percentile(s_m, 99)), 1e-3)
        col = cv2.applyColorMap((np.clip(s_m / hi, 0, 1) * 255).astype(np.uint8), cv2.COLORMAP_MAGMA)
        sig.append(cv2.cvtColor(col, cv2.COLOR_BGR2RGB))
    if sig:
        write_png(out / "uncertainty.png", np.hstack(sig))


def _fmt(v) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return f"{v:.3f}"
    return html.escape(str(v))


EXPORT_NOTES = {  # what each export is for (service.exports; README "Take it further")
    "colmap": "images/ + sparse/0 COLMAP text model (colmap model_converter, point_triangulator)",
    "nerfstudio": "transforms.json + images + depths (ns-train nerfacto --data nerfstudio)",
    "las": "cloud.las in WGS 84 / UTM, georeference.json, ENU mesh PLY/GLB (CloudCompare, QGIS)",
    "geojson": "planned and flown path, photo positions (QGIS, geojson.io)",
    "kml": "planned and flown path, photo positions (Google Earth)",
}


def _exports(summary: dict) -> str:
    items = "".join(f'<li><a href="{html.escape(v)}">{html.escape(v)}</a> — {html.escape(EXPORT_NOTES.get(k, k))}'
                    "</li>" if not v.startswith("unavailable") else f"<li>{html.escape(k)}: {html.escape(v)}</li>"
                    for k, v in (summary.get("exports") or {}).items())
    return f"<h2>Exports</h2><ul>{items}</ul>" if items else ""


def write_report(out: Path, summary: dict, c, mid: str, frames: list[dict], scene, shift: np.ndarray) -> Path:
    _plots(out, frames, scene, shift, summary)
    _sheet(out, c, mid, frames)
    rec = summary["reconstruction"].get("metrics", {})
    full = summary["full_scan"]
    base = summary.get("baseline") or {}
    orec = (base.get("reconstruction") or {}).get("metrics", {})
    curves = summary.get("coverage_curve") or {}
    est = [e for e in summary.get("coverage_estimate") or [] if e is not None]
    keys = ("chamfer_m", "hausdorff_m", "coverage", "chamfer_rel", "fscore")
    ocol = (lambda v: f"<td>{_fmt(v)}</td>") if base else (lambda v: "")
    rows = "".join(f"<tr><td>{k}</td><td>{_fmt(rec.get(k))}</td>{ocol(orec.get(k))}<td>{_fmt(full.get(k))}</td></tr>"
                   for k in keys)
    rows += (f"<tr><td>views</td><td>{summary['frames']}</td>{ocol(base.get('frames'))}<td>{full['views']}</td></tr>"
             f"<tr><td>path (m)</td><td>{summary['path_m']}</td>{ocol(base.get('path_m'))}<td>–</td></tr>"
             f"<tr><td>view coverage after the last view ({html.escape(summary.get('coverage_rule') or '')})</td>"
             f"<td>{_fmt((curves.get(summary['planner']) or [None])[-1])}</td>"
             f"{ocol((curves.get(base.get('planner')) or [None])[-1])}<td>{_fmt(full.get('view_coverage'))}</td></tr>"
             f"<tr><td>the planner's own coverage_estimate after the last view</td><td>{_fmt(est[-1] if est else None)}"
             f"</td>{ocol(None)}<td>–</td></tr>"
             f"<tr><td>azimuth coverage_estimate of the reconstruction (no reference)</td>"
             f"<td>{_fmt(rec.get('coverage_estimate'))}</td>{ocol(orec.get('coverage_estimate'))}<td>–</td></tr>")
    ohead = (f"<th>{html.escape(base['planner'])}, same target, envelope and budget (ground-station mode)</th>"
             if base else "")
    t = summary["target"]
    det = t.get("detection") or {}
    img = "".join(f'<h2>{title}</h2><img src="{name}" style="max-width:100%">'
                  for title, name in (("Trajectory", "trajectory.png"),
                                      ("Coverage after every view (ground truth, share of what the full scan has "
                                       "in line of sight; dotted: the planner's own estimate)", "coverage_curve.png"),
                                      ("Captured views", "contact_sheet.png"),
                                      ("Completed depth (samples)", "completed_depth.png"),
                                      ("MC-dropout depth σ (same samples, 0 … p99)", "uncertainty.png"),
                                      ("Reconstructed mesh", "preview.png")) if (out / name).is_file())
    doc = f"""<!doctype html><html><head><meta charset="utf-8"><title>uavscan demo {html.escape(mid)}</title>
<style>body{{font-family:sans-serif;max-width:1000px;margin:2em auto}}td,th{{padding:2px 10px;border-bottom:1px
solid #ddd}}</style></head><body>
<h1>uavscan demo — {html.escape(summary['scene'])}</h1>
<p>Mission <code>{html.escape(mid)}</code>, planner <b>{html.escape(summary['planner'])}</b>, envelope
{html.escape(str(summary.get('envelope', '–')))} (GSD {_fmt(summary.get('gsd_m'))} m), vehicle:
{html.escape(summary['vehicle'])}, perception: {html.escape(summary['perception'])}.
State <b>{html.escape(summary['state'])}</b> ({html.escape(str(summary['end_reason']))}):
{summary['frames']} frames ({summary['accepted']} accepted by the BoV), path {summary['path_m']} m,
{summary['wall_s']} s wall time.</p>
<p>Target from {html.escape(t['source'])}: box {html.escape(str(det.get('box')))}
({det.get('points', 0)} depth points), radius {t['radius_m']:.1f} m, height {t['height_m']:.1f} m.</p>
<h2>Metrics (against the reference mesh)</h2>
<table><tr><th></th><th>this mission ({html.escape(summary['planner'])})</th>{ohead}<th>full scan (ground-truth depth)</th></tr>{rows}</table>
{img}
{_exports(summary)}
<h2>Summary JSON</h2><pre>{html.escape(json.dumps(summary, indent=2, default=float))}</pre>
</body></html>"""
    path = out / "report.html"
    path.write_text(doc)
    return path
