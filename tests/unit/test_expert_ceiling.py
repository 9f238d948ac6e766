"""The offline ceiling (policy.experts.ceiling): finds a way where there is one, none where a wall blocks."""
from __future__ import annotations

import numpy as np

from policy.experts.ceiling import CeilingConfig, passable
from sitl.world import Cylinders, Scene, StaticSpheres


def _wall_of_spheres(x_m: float, gap: tuple[float, float] | None = None) -> StaticSpheres:
    """Spheres of radius 0.6 m every 1 m over the course's width and height at ``x_m``: no
    0.3 m vehicle passes between them; ``gap`` = (y, altitude) of one sphere left out."""
    ys, alts = np.arange(-9.5, 10.0, 1.0), np.arange(0.5, 10.0, 1.0)
    pts = [(x_m, y, -alt) for y in ys for alt in alts if gap is None or (y, alt) != gap]
    return StaticSpheres(np.array(pts), np.full(len(pts), 0.6))


def test_that_an_empty_course_is_passable_and_a_wall_is_not():
    cfg = CeilingConfig(speed_m_s=17.0, beam=200)
    found, x = passable(Scene(kind="static", static=_wall_of_spheres(30.0)), cfg)
    # stopped at the wall: the last step that still cleared it ends within one step (1.7 m) of its face
    assert not found and 30.0 - 0.6 - 0.15 - 1.7 - 1e-9 <= x <= 30.0
    found, x = passable(Scene(kind="static"), cfg)
    assert found and x >= 60.0


def test_that_a_hole_in_the_wall_is_found_when_the_vehicle_can_reach_it_in_time():
    # One sphere missing 2.5 m to the side, 0.5 m below the course altitude: a hole whose free
    # core is 0.5 m wide for the vehicle's centre. At 5 m/s there are ~6 s to line up with it; at
    # 17 m/s from a standing start at 10 m/s² it is reached after ~2.6 s, and 2.5 m sideways take
    # ~1 s at 10 m/s²: both find it. With the hole 8.5 m to the side, 17 m/s needs about
    # 4 · 8.5 m / (2.6 s)² = 5 m/s² of lateral acceleration: found at 10, not at 2.
    wall = Scene(kind="static", static=_wall_of_spheres(30.0, gap=(2.5, 2.5)))
    for v in (5.0, 17.0):
        assert passable(wall, CeilingConfig(speed_m_s=v, beam=3000))[0], v
    far = Scene(kind="static", static=_wall_of_spheres(30.0, gap=(8.5, 2.5)))
    assert passable(far, CeilingConfig(speed_m_s=17.0, beam=3000))[0]
    assert not passable(far, CeilingConfig(speed_m_s=17.0, lateral_accel_m_s2=2.0, beam=3000))[0]


def test_that_trunks_block_a_forest_flight_at_any_altitude():
    ys = np.arange(-9.6, 10.0, 0.8)  # radius 0.3 m every 0.8 m: 0.2 m gaps, narrower than the vehicle
    trunks = Cylinders(np.column_stack([np.full(len(ys), 20.0), ys]), np.full(len(ys), 0.3), np.full(len(ys), 14.0))
    found, x = passable(Scene(kind="forest", cylinders=trunks), CeilingConfig(beam=200))
    assert not found and x < 20.0
