"""tools/dodge_agreement.py's label statistics: side changes of the dodge within one flight."""
from __future__ import annotations

import sys

import numpy as np

from tests.conftest import ROOT

sys.path.insert(0, str(ROOT / "tools"))
from dodge_agreement import side_changes  # noqa: E402


def test_that_a_side_change_counts_only_labels_that_dodge_and_ignores_the_ones_in_between():
    y = np.array([0.5, -0.1, 0.6, -0.4, 0.0, 0.2, -0.8, 0.9, 0.31])
    # dodging labels (|y| > 0.3): + + - - + +  -> two changes; the small ones in between do not count
    assert side_changes(y) == 2
    assert side_changes(y, threshold=0.55) == 2  # 0.6, -0.8, 0.9
    assert side_changes(np.array([0.2, -0.2, 0.25])) == 0
    assert side_changes(np.zeros(0)) == 0
