"""`uavscan sim vehicle`'s home: a pad at a standoff from the target, never the target's centre."""

import numpy as np
from typer.testing import CliRunner

from flightsim.autopilot import standoff_home_enu


def test_standoff_home_is_south_of_the_target_box():
    bbox = np.array([[-6.5, -8.0, 0.0], [6.5, 8.0, 11.5]])
    pad = standoff_home_enu(bbox)
    assert pad == (0.0, -38.0, 0.0)
    lo, hi = bbox
    outside = not (lo[0] <= pad[0] <= hi[0] and lo[1] <= pad[1] <= hi[1])
    assert outside and lo[1] - pad[1] == 30.0


def test_sim_vehicle_help_documents_the_home_default():
    from service.cli import app

    res = CliRunner().invoke(app, ["sim", "vehicle", "--help"], env={"COLUMNS": "200"})
    assert res.exit_code == 0
    text = " ".join(res.output.split())
    assert "30 m south of the target" in text and "--link-loss-s" in text
