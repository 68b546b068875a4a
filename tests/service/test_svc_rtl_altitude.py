"""The way home clears the target: the return altitude the service sets is the target's top above home plus
the standoff, within the mission's altitude limits."""

from types import SimpleNamespace

import numpy as np
import pytest

from conventions.geo import enu_to_geodetic
from service.records import Safety
from service.vehicle import rtl_altitude_m

ORIGIN = {"lat_deg": 47.3977, "lon_deg": 8.5456, "alt_m": 488.0}


def _mission(top_m: float, home_z: float | None, standoff: float = 3.0, max_alt: float = 120.0):
    home = None
    if home_z is not None:
        lat, lon, alt = enu_to_geodetic(np.array([30.0, 0.0, home_z]), ORIGIN)
        home = {"lat_deg": lat, "lon_deg": lon, "alt_m": alt}
    safety = Safety(standoff_m=standoff, min_alt_m=2.0, max_alt_m=max_alt, geofence_radius_m=500.0)
    target = SimpleNamespace(origin=ORIGIN, bbox=np.array([[-4.0, -4.0, 0.0], [4.0, 4.0, top_m]]))
    return SimpleNamespace(spec_rec=SimpleNamespace(home=home, safety=safety), target_rec=target)


def test_return_altitude_clears_the_top_by_the_standoff():
    assert rtl_altitude_m(_mission(11.5, None)) == pytest.approx(14.5)
    # a home 2 m below the target's ground: 2 m more to climb
    assert rtl_altitude_m(_mission(11.5, -2.0)) == pytest.approx(16.5, abs=0.01)
    # a low target still gets the take-off height's floor; a tall one is capped at the altitude limit
    assert rtl_altitude_m(_mission(1.0, None)) == pytest.approx(8.0)
    assert rtl_altitude_m(_mission(200.0, None, max_alt=120.0)) == pytest.approx(120.0)
