"""The physics-rate collision monitor agrees with the scene's exact clearance query."""
import numpy as np
import pytest

from sitl.collision import CollisionMonitor
from sitl.world import scene_from_spec


@pytest.mark.parametrize("spec", ["static:1000003", "mixed:1000003", "forest:1000003"])
def test_that_the_monitor_matches_the_exact_clearance_along_a_flight_line(spec):
    scene = scene_from_spec(spec)
    dt = 1 / 300
    mon = CollisionMonitor(scene, 0.15, dt)
    rng = np.random.default_rng(3)
    y0, alt = rng.uniform(-3, 3), rng.uniform(1.5, 4.0)
    vel = (17.0, 0.0, 0.0)
    worst = 0.0
    checked = 0
    for k in range(0, 900):
        t = k * dt
        pos = (vel[0] * t, y0, -alt)
        got = mon.clearance(pos, vel, t)
        want = scene.clearance(pos, t, 0.15, include_bounds=False, include_ground=False)
        if want < 1.0:  # the monitor only promises exactness near obstacles
            checked += 1
            worst = max(worst, abs(got - want))
        else:
            assert got >= min(want, 1.0) - 1e-3
    assert checked > 0
    assert worst < 1e-3  # linear interpolation of dynamic centres inside a 33 ms window
