"""The live mission dashboard, driven in headless Chromium against a real `uavscan serve` while a ground
station flies a mission over HTTP with rendered frames.

The README image is this test's screenshot:
    UAVSCAN_DASHBOARD_SCREENSHOT=docs/img/dashboard.png .venv/bin/python -m pytest tests/service/test_dashboard_e2e.py
"""

from __future__ import annotations

import base64
import os
import threading
from pathlib import Path

import cv2
import httpx
import numpy as np
import pytest
from dashboard_helpers import (
    CHROMEDRIVER,
    CHROMIUM,
    TARGET,
    GroundStation,
    Server,
    chrome,
    create_keys,
    page_errors,
    quit_chrome,
)
from dashboard_helpers import wait_for as wait

needs_chromium = pytest.mark.skipif(not (CHROMIUM.exists() and CHROMEDRIVER.exists()),
                                    reason=f"{CHROMIUM} / {CHROMEDRIVER} absent: install Debian's chromium and "
                                    "chromium-driver (scripts/setup.sh does)")

VIEWS = 8


def _text(d, css: str) -> str:
    return d.find_element("css selector", css).text


def _attr(d, css: str, name: str) -> str:
    return d.find_element("css selector", css).get_attribute(name) or ""


def _use_key(d, key: str) -> None:
    box = d.find_element("id", "key-input")
    box.clear()
    box.send_keys(key)
    d.find_element("id", "key-save").click()


def _screenshot(d, path: Path) -> None:
    """Full-page PNG through the DevTools protocol (the window's viewport alone may cut the page)."""
    shot = d.execute_cdp_cmd("Page.captureScreenshot", {"format": "png", "captureBeyondViewport": True})
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(base64.b64decode(shot["data"]))


def test_dashboard_routes():
    """The page and its two assets, with a restrictive CSP; nothing else is reachable under /dashboard/static."""
    from fastapi import FastAPI
    from fastapi.testclient import TestClient

    from service import dashboard

    app = FastAPI()
    app.include_router(dashboard.router)
    c = TestClient(app)
    r = c.get("/dashboard")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    assert "default-src 'self'" in r.headers["content-security-policy"]
    assert '<script src="/dashboard/static/app.js"' in r.text
    assert c.get("/dashboard/static/app.js").headers["content-type"].startswith("text/javascript")
    assert c.get("/dashboard/static/style.css").headers["content-type"].startswith("text/css")
    for bad in ("index.html", "..%2Froutes.py", "__init__.py"):
        assert c.get(f"/dashboard/static/{bad}").status_code == 404
    r = c.get("/dashboard/", follow_redirects=False)
    assert r.status_code == 308 and r.headers["location"] == "/dashboard"
    assert not any(p.startswith("/dashboard") for p in app.openapi()["paths"])


@needs_chromium
def test_dashboard_live_mission(tmp_path):
    pytest.importorskip("selenium", reason="selenium is a dev extra: pip install -e '.[dev]'")
    gs = GroundStation()  # the scene builds while the server and the browser start
    data = tmp_path / "data"
    key_a, key_b = create_keys(data, ["operator-a", "operator-b"])
    srv = Server(data, tmp_path / "server.log")
    driver = None
    try:
        # `uavscan serve` starts in ~5 s idle; on a loaded machine its imports (torch) took over 40 s
        srv.wait(timeout=240)
        ha = {"X-API-Key": key_a}
        body = {"name": "tavern survey", "planner": "orbit", "budget": {"max_views": VIEWS, "max_path_m": 2000},
                "target": TARGET}
        mission = httpx.post(f"{srv.base}/v1/missions", json=body, headers=ha).raise_for_status().json()
        mid = mission["id"]
        other = httpx.post(f"{srv.base}/v1/missions", json={**body, "name": "b's mission"},
                           headers={"X-API-Key": key_b}).raise_for_status().json()
        driver = chrome()
        d = driver
        d.get(f"{srv.base}/dashboard")
        assert d.title.startswith("uavscan")
        # no key yet: the API's own refusal is shown, and no mission
        wait(lambda: "X-API-Key" in _text(d, "#key-status"), what="401 text")
        _use_key(d, key_a)
        row = wait(lambda: d.find_element("css selector", f'tr[data-id="{mid}"]'), what="mission row")
        assert not d.find_elements("css selector", f'tr[data-id="{other["id"]}"]')
        assert "created" in row.text and "orbit" in row.text and f"0 / {VIEWS}" in row.text
        row.click()
        wait(lambda: _text(d, "#m-state") == "created", what="mission selected")
        assert d.execute_script("return sessionStorage.getItem('uavscan.apiKey')") == key_a

        # Start through the page's button, then fly while the page watches the SSE stream
        d.find_element("id", "btn-start").click()
        wait(lambda: _text(d, "#m-state") == "running", what="running after Start")
        wait(lambda: int(_attr(d, "#scene3d", "data-proposed")) >= 1, what="first proposed view drawn")
        posted: list[dict] = []
        flight = threading.Thread(target=gs.fly, args=(srv.base, mission, key_a, VIEWS, 0.25, posted), daemon=True)
        flight.start()
        seen = []
        while flight.is_alive() or int(_attr(d, "#views", "data-frames")) < len(posted):
            n = int(_attr(d, "#views", "data-frames"))
            if not seen or n != seen[-1]:
                seen.append(n)
            if n >= VIEWS // 2 and not (tmp_path / "dashboard-live.png").exists():
                _screenshot(d, tmp_path / "dashboard-live.png")  # mid-flight: the next view is on screen
            if n >= VIEWS:
                break
            wait(lambda n=n: int(_attr(d, "#views", "data-frames")) != n or not flight.is_alive(), timeout=30,
                 interval=0.05, what="views count to move")
        flight.join(timeout=60)
        assert len(posted) == VIEWS and posted[-1]["done"]
        wait(lambda: int(_attr(d, "#views", "data-frames")) == VIEWS, what="all views counted")
        seen.append(VIEWS)
        assert seen == sorted(seen) and len(set(seen)) >= 3, f"the count should rise step by step: {seen}"
        wait(lambda: _text(d, "#m-state") == "completed", what="completed state from SSE")
        assert "max_views" in _text(d, "#m-end")
        assert _attr(d, "#progress-fill", "style").strip().startswith("width: 100%")
        assert _text(d, "#cov-est") == "–"  # orbit keeps no surface model: no estimate to show
        wait(lambda: _attr(d, "#scene3d", "data-flown") == str(VIEWS), what="flown views in 3D")
        wait(lambda: _attr(d, "#polar", "data-views") == str(VIEWS), what="polar chart")
        assert _attr(d, "#polar", "data-ranges") == "8"
        wait(lambda: _attr(d, "#img-rgb", "data-seq") == str(VIEWS - 1), what="latest RGB frame")
        wait(lambda: _attr(d, "#img-depth", "data-seq") == str(VIEWS - 1), what="latest completed depth")
        assert " m" in _text(d, "#cap-depth")
        # the RGB canvas really holds the rendered frame (not the blank fill)
        assert d.execute_script(
            "const c=document.getElementById('img-rgb'), p=c.getContext('2d').getImageData(0,0,c.width,c.height)"
            ".data; let s=new Set(); for (let i=0;i<p.length;i+=4*97) s.add(p[i]); return s.size;") > 20

        # the page's own 16-bit PNG decoder reads the completed depth exactly as the server wrote it
        path = f"/v1/missions/{mid}/frames/{VIEWS - 1}/completed.png"
        got = d.execute_async_script(
            "const done = arguments[arguments.length - 1];"
            "api(arguments[0]).then((r) => r.arrayBuffer()).then(decodePng16)"
            ".then((im) => done([im.width, im.height, Array.from(im.values.filter((_, i) => i % 101 === 0))]))"
            ".catch((e) => done(String(e)));", path)
        png = cv2.imdecode(np.frombuffer(httpx.get(srv.base + path, headers=ha).content, np.uint8),
                           cv2.IMREAD_UNCHANGED)
        assert png.dtype == np.uint16 and got[:2] == [png.shape[1], png.shape[0]], got
        assert np.array_equal(np.asarray(got[2]), png.ravel()[::101].astype(float))

        # API errors in the API's words: a finished mission cannot be aborted
        d.find_element("id", "btn-abort").click()
        wait(lambda: "409 — mission is already completed" in _text(d, "#error"), what="409 shown")

        # reconstruction through the button: state, metrics, preview and downloads appear
        d.find_element("id", "btn-recon").click()
        wait(lambda: _text(d, "#recon-state") == "completed", timeout=40, what="reconstruction completed")
        wait(lambda: d.find_element("id", "recon-preview").is_displayed(), what="mesh preview")
        frames_fused = _text(d, 'dd[data-metric="frames_integrated"]')
        assert int(frames_fused) >= 1
        assert d.find_element("id", "dl-ply").is_displayed() and d.find_element("id", "dl-glb").is_displayed()
        d.find_element("id", "dl-plan").click()
        plan_bytes = wait(lambda: int(_attr(d, "#dl-plan", "data-bytes") or 0), what="plan download")
        plan = httpx.get(f"{srv.base}/v1/missions/{mid}/plan", headers=ha)
        assert plan_bytes == len(plan.content)

        _screenshot(d, tmp_path / "dashboard.png")
        assert (tmp_path / "dashboard.png").stat().st_size > 20_000
        assert (tmp_path / "dashboard-live.png").stat().st_size > 20_000
        if os.environ.get("UAVSCAN_DASHBOARD_SCREENSHOT"):
            _screenshot(d, Path(os.environ["UAVSCAN_DASHBOARD_SCREENSHOT"]))

        assert page_errors(d) == []
        # a model-based planner's estimate arrives with each proposed view and shows as a percentage
        d.execute_script("onEvent(sel, 'view', Object.assign({}, [...sel.views.values()].pop(), "
                         "{coverage_estimate: 0.426}))")
        wait(lambda: _text(d, "#cov-est") == "43 %", what="coverage estimate shown")

        # a second key sees its own mission only, and cannot open the first key's by its id
        _use_key(d, key_b)
        wait(lambda: d.find_elements("css selector", f'tr[data-id="{other["id"]}"]'), what="b's mission row")
        assert not d.find_elements("css selector", f'tr[data-id="{mid}"]')
        assert mid not in d.find_element("id", "missions").text
        d.get(f"{srv.base}/dashboard#{mid}")
        wait(lambda: d.find_element("id", "missions-empty").is_displayed() is False, what="list loaded")
        d.execute_script(f"select('{mid}')")
        wait(lambda: f"404 — mission {mid} not found" in _text(d, "#error"), what="404 for another key's mission")
        assert not d.find_elements("css selector", f'tr[data-id="{mid}"]')
        assert page_errors(d) == []
    finally:
        if driver is not None:
            quit_chrome(driver)
        srv.stop()
