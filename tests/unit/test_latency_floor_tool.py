"""tools/latency_floor.py: the Zenoh hop's two-process protocol and the frame-sized payload.

No timing is asserted (tests never assert wall time); what is checked is that every sample put
reaches the other process and is counted once, and that the payload is a real frame's size.
"""
from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tools"))

import latency_floor  # noqa: E402

from perception.msgs import FRAME_HEADER, PerceptionFrame  # noqa: E402


def test_that_the_payload_is_the_size_of_an_encoded_frame():
    for s in (96, 224, 7):
        frame = PerceptionFrame.from_network_input(3, 1000, (1.0, 2.0, -3.0), (1.0, 0.0, 0.0, 0.0),
                                                   np.zeros((3, s, s), np.float32), np.ones((3, s, s), np.float32),
                                                   width_px=320, height_px=240, n_subframes=4,
                                                   depth_min_m=0.1, depth_max_m=20.0)
        assert latency_floor.frame_payload_bytes(s) == len(frame.encode())
        # and that is the wire layout of perception.msgs: header, float16 depth, BEM 8 pixels a byte
        assert len(frame.encode()) == FRAME_HEADER.size + 2 * s * s + math.ceil(s * s / 8)


def test_that_every_zenoh_sample_reaches_the_other_process_once():
    hop = latency_floor.zenoh_floor(port=17498, n=15, payload_bytes=latency_floor.frame_payload_bytes(96))
    # the warm-up puts are left out by their sequence number; on loopback at 30 Hz none is lost
    assert (hop["n"], hop["lost"]) == (15, 0)
    assert 0 < hop["p50_ms"] <= hop["p99_ms"]  # after the put, on one system-wide clock


def test_that_paced_calls_are_counted_and_spaced():
    calls = []
    t0 = latency_floor.time.perf_counter()
    out = latency_floor.timed(lambda: calls.append(latency_floor.time.perf_counter()), 12, 0.01)
    assert out["n"] == 12 and len(calls) == 12
    # the schedule is absolute: call k comes no earlier than k + 1 periods after the start
    # (a lower bound that sleeping guarantees, not a timing assertion)
    assert all(c - t0 >= (k + 1) * 0.01 for k, c in enumerate(calls))
