"""tools/clearance_diag.py's parts: R² per piece, the first blocked piece, the neighbour minimum."""
from __future__ import annotations

import sys

import numpy as np
import pytest
import torch

from tests.conftest import ROOT

sys.path.insert(0, str(ROOT / "tools"))
from clearance_diag import first_blocked_piece, neighbour_min, r2_per_piece  # noqa: E402


def test_that_r2_is_one_for_the_targets_zero_for_their_mean_and_negative_for_worse():
    rng = np.random.default_rng(0)
    true = rng.normal(size=(50, 4, 3))
    assert r2_per_piece(true, true) == pytest.approx([1.0] * 3)
    mean = np.broadcast_to(true.mean(axis=(0, 1), keepdims=True), true.shape)
    assert r2_per_piece(mean, true) == pytest.approx([0.0] * 3, abs=1e-12)
    # the mean shifted by one standard deviation: SSE = SST + N·sd² = 2·SST, so R² = 1 - 2 = -1
    sd = true.std(axis=(0, 1), keepdims=True)
    assert r2_per_piece(mean + sd, true) == pytest.approx([-1.0] * 3)


def test_that_the_first_blocked_piece_is_the_first_at_or_below_zero_and_minus_one_when_clear():
    t = torch.tensor([[0.5, 0.2, 0.1], [0.5, 0.0, -0.3], [-0.1, 0.4, 0.4], [0.3, 0.3, -0.01]])
    assert first_blocked_piece(t).tolist() == [-1, 1, 0, 2]


def test_that_the_neighbour_minimum_runs_over_headings_across_the_straight_candidate():
    n = 3  # right: 0 (straight), 1, 2; left: 3 (straight), 4, 5; heading order 5 4 [0] 1 2
    c = torch.tensor([1.0, 2.0, 3.0, 1.0, 0.5, 4.0])[None, :, None]  # (1, 6, 1)
    got = neighbour_min(c, n)[0, :, 0].tolist()
    # left far (5): min(4, 0.5); left near (4): min(4, 0.5, 1); straight: min(0.5, 1, 2);
    # right near (1): min(1, 2, 3); right far (2): min(2, 3); the left straight copy = straight
    assert got == [0.5, 1.0, 2.0, 0.5, 0.5, 0.5]
