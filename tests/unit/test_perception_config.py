"""The perception process's derived settings: sub-frame cap and render threads per pacing mode."""
from __future__ import annotations

import pytest

from perception.__main__ import REALTIME_MAX_SUBFRAMES, PerceptionConfig
from perception.subframes import SubframeConfig, subframe_count


def test_that_free_running_caps_the_sub_frames_and_lockstep_keeps_the_training_cap():
    lock, free = PerceptionConfig(lockstep=True), PerceptionConfig(lockstep=False)
    assert lock.head_subframes.max_count == SubframeConfig().max_count == 48
    assert free.head_subframes.max_count == REALTIME_MAX_SUBFRAMES < 48
    assert PerceptionConfig(lockstep=True, max_subframes=5).head_subframes.max_count == 5
    # the cap is what a fast window gets: a flow of 1e5 px/s over one 1/30 s window
    assert subframe_count(free.head_subframes, 1e5, 1 / 30) == REALTIME_MAX_SUBFRAMES
    assert subframe_count(lock.head_subframes, 1e5, 1 / 30) == 48
    assert (lock.threads, free.threads, PerceptionConfig(render_threads=3).threads) == (2, 1, 3)
    for bad in (dict(max_subframes=-1), dict(render_threads=-1)):
        with pytest.raises(ValueError, match=next(iter(bad))):
            PerceptionConfig(**bad)


def test_that_free_running_renders_one_sub_frame_per_span_and_lockstep_plans_them():
    assert PerceptionConfig(lockstep=True).span_n is None  # planned: the training frames
    assert PerceptionConfig(lockstep=False).span_n == 1
    assert PerceptionConfig(lockstep=False, span_subframes=-1).span_n is None
    assert PerceptionConfig(lockstep=True, span_subframes=3).span_n == 3
    with pytest.raises(ValueError, match="span_subframes"):
        PerceptionConfig(span_subframes=-2)
