"""tools/blocked_probe.py's targets: each heading's straight-path clearance, against geometry."""
from __future__ import annotations

import math
import sys

import numpy as np
import torch

from tests.conftest import ROOT

sys.path.insert(0, str(ROOT / "tools"))
from blocked_probe import path_clearance_m  # noqa: E402


def test_that_each_headings_clearance_is_the_distance_from_the_obstacle_to_its_straight_path():
    # one sphere (r 1 m) 3 m ahead, 0.5 m above the path; padding rows far away (tools/collect)
    obstacles = np.full((1, 3, 5), 0.0, np.float32)
    obstacles[0, 0] = [3.0, 0.0, -0.5, 1.0, 0.0]
    obstacles[0, 1:, 0] = 1000.0
    headings = torch.tensor([0.0, 0.47, -0.47, 1.3])
    d = path_clearance_m(obstacles, np.array([5.0], np.float32), headings, 1.0)[0]
    # the 5 m segment passes the centre at 3·sin(h) sideways (its foot lies within the segment)
    expect = [math.hypot(3.0 * math.sin(h), 0.5) - 1.0 for h in headings.tolist()]
    np.testing.assert_allclose(d, expect, atol=1e-5)
    assert d[0] < 0 < d[1] and abs(d[1] - d[2]) < 1e-6  # straight on enters it; the mirror headings agree
    # a 0.2 s path (1 m) ends 2 m short of the centre: the clearance is from the path's end
    short = path_clearance_m(obstacles, np.array([5.0], np.float32), headings[:1], 0.2)[0, 0]
    assert abs(short - (math.hypot(2.0, 0.5) - 1.0)) < 1e-5


def test_that_a_cylinder_ignores_height():
    obstacles = np.zeros((1, 1, 5), np.float32)
    obstacles[0, 0] = [2.0, 1.5, -4.0, 0.5, 1.0]  # a tree 2 m ahead, 1.5 m to the right; dz is not used
    d = path_clearance_m(obstacles, np.array([5.0], np.float32), torch.tensor([0.0]), 1.0)[0, 0]
    assert abs(d - 1.0) < 1e-5
