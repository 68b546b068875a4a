"""The service's default planner is the one the planner benchmark ranks first (issue 14's rule while the
learned policy loses): a mission created without a planner flies it."""

from svc_helpers import mission_body


def test_default_planner_is_the_measured_winner(client):
    body = client.get("/v1/planners").json()
    assert body["default"] == "structure_scan" and "sac" in body["planners"]
    spec = mission_body()
    spec.pop("planner", None)
    r = client.post("/v1/missions", json=spec)
    assert r.status_code in (200, 201), r.text
    assert r.json()["planner"] == "structure_scan"
