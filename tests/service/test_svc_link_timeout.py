"""A vehicle that vanishes fails its mission after ``link_lost_timeout_s`` (paused until then, running again if it
comes back in time); the event stream of a finished mission stays open until its vehicle is on the ground, so a
follower sees `returning` and `landed`. The vehicle link here is a scripted stand-in for service.vehicle.run_link
(the same Link calls, no MAVLink): tests/service/test_svc_vehicle.py flies the real one."""

from __future__ import annotations

import asyncio
import json
import logging
import time

import numpy as np
from fastapi.testclient import TestClient
from svc_helpers import TARGET, mission_body

from conventions.geo import enu_to_geodetic
from service.app import create_app
from service.records import FINISHED_STATES, LinkState, MissionState
from service.vehicle import Link

LAT, LON, ALT = enu_to_geodetic(np.array([-25.0, 0.0, 0.0]), TARGET)
HOME = {"lat_deg": float(LAT), "lon_deg": float(LON), "alt_m": float(ALT)}


def scripted_link(lost_for_s: float | None, land_after_s: float = 1.0):
    """A link factory: connects, flies, loses the vehicle (for ``lost_for_s``, None = for good), and once the
    mission is finished reports the return to launch and, ``land_after_s`` later, the landing."""

    async def run(manager, rt, url: str) -> None:
        link = Link(manager, rt, url)
        await link.set(LinkState.CONNECTING)
        await manager.set_home_if_unset(rt.id, HOME)
        await link.set(LinkState.CONNECTED, "autopilot found", position=HOME)
        await rt.ready.wait()
        await link.set(LinkState.FLYING, "flying to view 0")
        await asyncio.sleep(0.3)
        if lost_for_s != 0:  # 0: never lost
            await link.set(LinkState.LOST, "no heartbeat", MissionState.PAUSED)
            if lost_for_s is not None:
                await asyncio.sleep(lost_for_s)
                await link.set(LinkState.FLYING, "reconnected; airborne", MissionState.RUNNING)
        while (m := await manager.mission(rt.id)) is not None and m.state not in FINISHED_STATES:
            await asyncio.sleep(0.05)
        await link.set(LinkState.RETURNING, "return to launch")
        await asyncio.sleep(land_after_s)
        await link.set(LinkState.LANDED, "landed and disarmed")

    return run


def _until(pred, timeout_s: float):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if v := pred():
            return v
        time.sleep(0.05)
    return None


def _vehicle_mission(c) -> str:
    body = mission_body(vehicle_url="udpin://127.0.0.1:1")
    mid = c.post("/v1/missions", json=body).json()["id"]
    assert c.post(f"/v1/missions/{mid}/start").status_code == 200
    return mid


def test_a_vanished_vehicle_fails_the_mission_after_the_timeout(settings, caplog):
    caplog.set_level(logging.INFO, logger="service")
    settings.link_lost_timeout_s = 1.0
    with TestClient(create_app(settings, link_factory=scripted_link(None))) as c:
        mid = _vehicle_mission(c)
        get = lambda: c.get(f"/v1/missions/{mid}").json()  # noqa: E731
        assert _until(lambda: get()["state"] == "paused", 20), get()
        m = _until(lambda: (m := get())["state"] == "failed" and m, 10)
        assert m, get()
        assert "link_lost_timeout_s" in m["end_reason"] and "1 s" in m["end_reason"], m["end_reason"]
        assert m["next_view"] is None
        # the reason is in the event stream too, and the stream ends once the vehicle is down
        states = [json.loads(ln[6:]) for ln in c.get(f"/v1/missions/{mid}/events").text.splitlines()
                  if ln.startswith("data: ") and '"state": "failed"' in ln]
        assert states and "link_lost_timeout_s" in states[0]["reason"]
    story = [(r.levelname, r.getMessage()) for r in caplog.records if mid in r.getMessage()]
    assert ("WARNING", f"mission {mid}: vehicle link lost (no heartbeat); mission paused") in story, story
    assert any(lv == "WARNING" and msg.startswith(f"mission {mid} failed: vehicle link lost for 1 s")
               for lv, msg in story), story


def test_a_vehicle_back_in_time_keeps_the_mission(settings):
    settings.link_lost_timeout_s = 1.5
    with TestClient(create_app(settings, link_factory=scripted_link(0.5))) as c:
        mid = _vehicle_mission(c)
        get = lambda: c.get(f"/v1/missions/{mid}").json()  # noqa: E731
        assert _until(lambda: get()["link"].get("detail", "").startswith("reconnected"), 20), get()
        time.sleep(2.0)  # past the timeout counted from the loss
        assert get()["state"] == "running", get()
        assert c.post(f"/v1/missions/{mid}/abort").status_code == 200


def test_link_lost_timeout_is_a_setting(monkeypatch):
    from service.config import Settings

    assert 20.0 < Settings().link_lost_timeout_s <= 60.0  # past the vehicle's COM_DL_LOSS_T (20 s)
    monkeypatch.setenv("UAVSCAN_LINK_LOST_TIMEOUT_S", "7.5")
    assert Settings().link_lost_timeout_s == 7.5


def test_the_event_stream_stays_open_until_the_vehicle_lands(settings, caplog):
    caplog.set_level(logging.INFO, logger="service")
    with TestClient(create_app(settings, link_factory=scripted_link(0, land_after_s=1.5))) as c:
        mid = _vehicle_mission(c)
        assert _until(lambda: c.get(f"/v1/missions/{mid}").json()["link"]["state"] == "flying", 20)
        assert c.post(f"/v1/missions/{mid}/abort").status_code == 200
        t0 = time.monotonic()
        text = c.get(f"/v1/missions/{mid}/events").text  # follows: returns when the stream ends
        assert time.monotonic() - t0 < 30
    events = [(b.split("\n")[0], b) for b in text.split("event: ")[1:]]
    kinds = [k for k, _ in events]
    assert kinds.index("state") < len(kinds) - 1
    link_states = [json.loads(b.split("data: ", 1)[1].split("\n")[0])["state"] for k, b in events if k == "link"]
    assert link_states[-2:] == ["returning", "landed"], link_states
    assert kinds[-1] == "link", kinds  # the landing is the stream's last event
    story = [r.getMessage() for r in caplog.records if mid in r.getMessage()]
    assert f"mission {mid} aborted: aborted by client" in story, story
    assert story[-2:] == [f"mission {mid}: vehicle returning to launch", f"mission {mid}: vehicle landed and disarmed"]
