import math

import numpy as np
import pytest

from flightsim.vehicle import F450, GEAR_HEIGHT_M


def test_starts_disarmed_on_the_ground_and_stays_put():
    v = F450(start_position=(5.0, -3.0, 0.0), start_yaw=math.pi / 2)
    st = v.step(3.0)
    assert st.on_ground and not st.armed
    assert np.allclose(st.position, [5.0, -3.0, GEAR_HEIGHT_M], atol=0.02)
    assert st.yaw == pytest.approx(math.pi / 2, abs=0.01)
    v.set_target((5.0, -3.0, 10.0), 0.0)  # a target alone does not start the motors
    assert v.step(2.0).on_ground


def test_arm_take_off_fly_and_land():
    v = F450()
    v.arm()
    assert v.fly_to((0.0, 0.0, 8.0), 0.0, acceptance_m=0.5, timeout_s=20.0)
    assert not v.state.on_ground
    assert v.fly_to((6.0, 4.0, 8.0), 0.5, acceptance_m=0.5, timeout_s=20.0)
    v.set_target((6.0, 4.0, 0.0), 0.5)
    st = v.step(15.0)
    assert st.on_ground and np.linalg.norm(st.position[:2] - [6.0, 4.0]) < 0.5
    v.disarm()
    assert v.step(1.0).throttle == 0.0


def test_fly_to_times_out_on_unreachable_acceptance():
    v = F450(start_position=(0.0, 0.0, 10.0))
    assert not v.fly_to((200.0, 0.0, 10.0), 0.0, timeout_s=3.0)
    assert v.state.time_s == pytest.approx(3.0, abs=0.11)


def test_small_steps_add_up_to_sim_time():
    v = F450(start_position=(0.0, 0.0, 10.0))
    for _ in range(100):
        v.step(0.0037)
    assert v.state.time_s == pytest.approx(0.37, abs=0.011)


def test_fly_to_requires_arming():
    with pytest.raises(RuntimeError, match="disarmed"):
        F450().fly_to((0.0, 0.0, 5.0), 0.0)


@pytest.mark.parametrize("bad", [(0.0, float("nan"), 5.0), (1.0, 2.0), (0.0, 0.0, float("inf"))])
def test_rejects_bad_targets(bad):
    with pytest.raises(ValueError, match="target"):
        F450().set_target(bad, 0.0)


def test_rejects_bad_construction():
    with pytest.raises(ValueError, match="dt"):
        F450(dt=0.1)
    with pytest.raises(ValueError, match="wind"):
        F450(wind_enu=(1.0, float("nan"), 0.0))
    with pytest.raises(ValueError, match="turbulence"):
        F450(turbulence=-1.0)


def test_turbulence_is_seeded():
    def track(seed):
        v = F450(start_position=(0.0, 0.0, 10.0), turbulence=5.0, seed=seed)
        return np.array([v.step(0.5).position for _ in range(10)])

    a, b, c = track(1), track(1), track(2)
    assert np.allclose(a, b)
    assert not np.allclose(a, c, atol=1e-3)
