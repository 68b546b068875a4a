import math

import numpy as np
import pytest

from flightsim.controller import Gains, PositionController, wrap_pi
from flightsim.vehicle import F450

HOVER = Gains().hover_collective


def _cmd(target, yaw=0.0, target_yaw=0.0, vel=(0.0, 0.0, 0.0)):
    return PositionController().update(0.01, (0.0, 0.0, 10.0), vel, 0.0, 0.0, yaw, target, target_yaw, 5.0)


def test_signs_of_the_cascade():
    east = _cmd((10.0, 0.0, 10.0))  # facing east: fly forward → nose down
    assert east.elevator < 0 and abs(east.aileron) < 1e-9
    north = _cmd((0.0, 10.0, 10.0))  # facing east, north is to the left → roll left
    assert north.aileron < 0 and abs(north.elevator) < 1e-9
    assert _cmd((0.0, 0.0, 15.0)).throttle > HOVER > _cmd((0.0, 0.0, 5.0)).throttle
    assert _cmd((0.0, 0.0, 10.0), target_yaw=1.0).rudder < 0  # CCW (ENU) = heading decreases = yaw left
    hold = _cmd((0.0, 0.0, 10.0))
    assert hold.throttle == pytest.approx(HOVER) and hold.aileron == hold.elevator == hold.rudder == 0.0


def test_outputs_stay_in_fcs_range_and_speed_is_limited():
    c = PositionController()
    cmd = c.update(0.01, (0, 0, 10), (0, 0, 0), 0.0, 0.0, 0.0, (1e4, -1e4, 1e4), math.pi, 3.0)
    assert all(-1.0 <= v <= 1.0 for v in (cmd.aileron, cmd.elevator, cmd.rudder)) and 0 <= cmd.throttle <= 1
    # already moving at the speed limit towards a far target: the velocity loop asks for no more
    moving = PositionController().update(0.01, (0, 0, 10), (3.0, 0, 0), 0.0, 0.0, 0.0, (1e3, 0, 10), 0.0, 3.0)
    assert moving.elevator == pytest.approx(0.0, abs=1e-9)


def test_wrap_pi():
    assert wrap_pi(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert wrap_pi(-3 * math.pi / 2) == pytest.approx(math.pi / 2)


def test_hover_holds_within_half_a_metre_for_10_s():
    v = F450(start_position=(3.0, -2.0, 10.0), start_yaw=0.7)
    v.step(3.0)
    errs = [np.linalg.norm(v.step(0.05).position - [3.0, -2.0, 10.0]) for _ in range(200)]
    assert max(errs) < 0.5
    assert abs(wrap_pi(v.state.yaw - 0.7)) < 0.02


def test_step_response_converges_and_turns_to_commanded_yaw():
    v = F450(start_position=(0.0, 0.0, 10.0))
    v.set_target((12.0, 0.0, 10.0), yaw=1.2)
    st = v.step(20.0)
    assert np.linalg.norm(st.position - [12.0, 0.0, 10.0]) < 0.3
    assert abs(wrap_pi(st.yaw - 1.2)) < 0.02
    assert np.linalg.norm(st.velocity) < 0.2
    assert abs(st.roll) < 0.02 and abs(st.pitch) < 0.02


def test_holds_position_against_steady_wind():
    v = F450(start_position=(0.0, 0.0, 10.0), wind_enu=(3.0, -2.0, 0.0))
    st = v.step(20.0)  # the velocity integrators absorb the drag
    assert np.linalg.norm(st.position - [0.0, 0.0, 10.0]) < 0.5


@pytest.mark.parametrize("start, target, max_over_m", [(None, (10.0, 0.0, 8.0), 0.7), ((0.0, 0.0, 8.0), (10.0, 0.0, 8.0), 0.35)])
def test_a_stop_waypoint_is_not_overshot_by_more_than_the_photo_tolerance(start, target, max_over_m):
    """A photo is taken once the vehicle is within the 1 m acceptance radius and has held there: an approach that
    sails 0.8–1.4 m past the view (the old gains) puts the frame off its view by more than the radius."""
    v = F450()
    v.arm()
    if start is not None:
        v.set_target(start, 0.0, 5.0)
        for _ in range(600):
            v.step(0.02)
    p0, tg = v.state.position.copy(), np.array(target)
    along = (tg - p0) / np.linalg.norm(tg - p0)
    v.set_target(target, 0.0, 5.0)
    over = max(float((v.step(0.02).position - tg) @ along) for _ in range(500))
    assert over <= max_over_m
    assert np.linalg.norm(v.state.position - tg) < 0.3
