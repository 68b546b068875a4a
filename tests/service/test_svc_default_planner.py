"""The service's default planner is the one the planner benchmark ranks first: a mission created without a
planner flies it, in the inspection envelope at the default ground sampling distance."""

from svc_helpers import mission_body


def test_default_planner_is_the_measured_winner(client):
    body = client.get("/v1/planners").json()
    assert body["default"] == "nbv" and {"sac", "structure_scan"} <= set(body["planners"])
    spec = mission_body()
    spec.pop("planner", None)
    spec.pop("envelope", None)
    r = client.post("/v1/missions", json=spec)
    assert r.status_code in (200, 201), r.text
    out = r.json()
    assert out["planner"] == "nbv" and out["envelope"] == "inspection" and out["gsd_m"] == 0.05
