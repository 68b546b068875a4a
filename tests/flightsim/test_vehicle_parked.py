"""A disarmed F450 on the ground stays where it came down: JSBSim's gear barely grips, and in a 3 m/s wind the
vehicle used to slide 1–3 m a minute, so at speedup 20 a vehicle that landed at home was metres away from it
by the time a ground station looked."""

import numpy as np

from flightsim.vehicle import F450


def test_a_disarmed_vehicle_on_the_ground_does_not_slide_in_the_wind():
    v = F450(wind_enu=(3.0, 1.0, 0.0), turbulence=0.3, seed=2)
    v.arm()
    v.set_target((0.0, 0.0, 5.0), 0.0, 5.0)
    for _ in range(300):
        v.step(0.02)
    v.set_target((0.0, 0.0, 0.0), 0.0, 5.0)
    for _ in range(800):
        v.step(0.02)
    assert v.state.on_ground
    v.disarm()
    for _ in range(100):  # 2 s to settle on the gear
        v.step(0.02)
    p0, t0 = v.state.position.copy(), v.state.time_s
    for _ in range(3000):
        v.step(0.02)
    st = v.state
    assert st.on_ground and st.time_s - t0 > 59.0  # sim time goes on while it is parked
    assert np.linalg.norm(st.position[:2] - p0[:2]) < 0.05
    v.arm()  # and it flies again from where it stands
    v.set_target((p0[0], p0[1], 3.0), 0.0, 5.0)
    for _ in range(400):
        v.step(0.02)
    assert v.state.position[2] > 2.0
