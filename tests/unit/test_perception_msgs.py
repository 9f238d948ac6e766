"""Frame message schema (perception/msgs.py) and the perception process's state queue."""
from __future__ import annotations

import struct
from unittest.mock import MagicMock

import numpy as np
import pytest
import zenoh

from perception.__main__ import PerceptionConfig, _StateQueue
from perception.bem import network_input
from perception.msgs import FRAME_HEADER, FrameDecodeError, PerceptionFrame, frame_key, payload_size
from sitl.msgs import VehicleState


def _frame(size: int = 224, seed: int = 0) -> PerceptionFrame:
    rng = np.random.default_rng(seed)
    depth = rng.uniform(0.0, 1.0, (size, size)).astype(np.float16)
    bem = (rng.uniform(size=(size, size)) < 0.1).astype(np.uint8)
    return PerceptionFrame(seq=7, t_us=123_456_789, pos_ned_m=(1.5, -2.25, -3.0), q_frd_to_ned=(0.9, 0.1, -0.2, 0.3),
                           depth=depth, bem=bem, n_subframes=17)


def test_that_a_frame_round_trips_bit_for_bit():
    # Fixture
    f = _frame(size=224)
    # Test
    payload = f.encode()
    g = PerceptionFrame.decode(payload)
    # Assert
    assert len(payload) == payload_size(224) == 88 + 2 * 224 * 224 + 224 * 224 // 8
    assert (g.seq, g.t_us, g.pos_ned_m, g.q_frd_to_ned, g.n_subframes) == (7, 123_456_789, f.pos_ned_m, f.q_frd_to_ned, 17)
    assert (g.size_px, g.width_px, g.height_px) == (224, 320, 240)
    assert g.depth.dtype == np.float16 and np.array_equal(g.depth, f.depth)
    assert g.bem.dtype == np.uint8 and np.array_equal(g.bem, f.bem)
    assert g.depth_min_m == pytest.approx(0.1) and g.depth_max_m == pytest.approx(20.0)


def test_that_odd_sizes_pad_the_packed_bem_and_still_round_trip():
    f = _frame(size=13, seed=3)
    g = PerceptionFrame.decode(f.encode())
    assert len(f.encode()) == 88 + 2 * 169 + 22
    assert np.array_equal(g.bem, f.bem) and np.array_equal(g.depth, f.depth)


def test_that_the_network_inputs_match_the_sensor_heads_network_input():
    rng = np.random.default_rng(1)
    depth_m = rng.uniform(0.1, 25.0, (240, 320)).astype(np.float32)
    bem = (rng.uniform(size=(240, 320)) < 0.2).astype(np.uint8)
    nd, nb = network_input(depth_m, bem, size_px=64)
    f = PerceptionFrame.decode(PerceptionFrame.from_network_input(
        0, 1000, (0, 0, -1), (1, 0, 0, 0), nd, nb, width_px=320, height_px=240, n_subframes=3,
        depth_min_m=0.1, depth_max_m=20.0).encode())
    d3, b3 = f.network_inputs()
    assert d3.shape == b3.shape == (3, 64, 64) and d3.dtype == np.float32
    np.testing.assert_allclose(d3, nd, rtol=0, atol=2.5e-4)  # float16 of [0, 1]
    assert np.array_equal(b3, nb)
    np.testing.assert_allclose(f.depth_m(), 0.1 + nd[0] * 19.9, atol=0.01)


@pytest.mark.parametrize("mutate, message", [
    (lambda b: b[:50], "shorter than its 88-byte header"),
    (lambda b: b[:-1], "expected 6752 for size_px=56"),
    (lambda b: b + b"\0", "expected 6752 for size_px=56"),
    (lambda b: struct.pack("<H", 0xFF51) + b[2:], "bad perception frame magic 0xff51"),
    (lambda b: b[:2] + struct.pack("<H", 2) + b[4:], "version 2, this decoder reads version 1"),
    (lambda b: b[:72] + struct.pack("<H", 0) + b[74:], "size_px is 0"),
    (lambda b: b[:80] + struct.pack("<ff", 5.0, 1.0) + b[88:], "clip range 5.0..1.0 m is invalid"),
])
def test_that_bad_payloads_get_a_clear_error(mutate, message):
    payload = _frame(size=56).encode()
    with pytest.raises(FrameDecodeError, match=message):
        PerceptionFrame.decode(mutate(payload))


def test_that_the_key_and_header_are_declared_once():
    assert frame_key("quad3") == "fusionfly/quad3/perception/frame"
    assert FRAME_HEADER.format == "<HHIQ3d4dHHHHff" and FRAME_HEADER.size == 88
    with pytest.raises(ValueError, match="must both be"):
        PerceptionFrame(0, 0, (0, 0, 0), (1, 0, 0, 0), np.zeros((4, 4), np.float16), np.zeros((4, 5), np.uint8)).encode()


def _sample(t_us: int) -> MagicMock:
    s = MagicMock(spec=zenoh.Sample)
    s.payload.to_bytes.return_value = VehicleState(t_us, (0, 0, 0), (0, 0, 0), (1, 0, 0, 0), (0, 0, 0)).encode()
    return s


def test_that_free_running_keeps_only_the_latest_state_and_lockstep_keeps_all_in_order():
    latest, fifo = _StateQueue(lockstep=False), _StateQueue(lockstep=True)
    for t in (10, 20, 30):
        latest.on_sample(_sample(t))
        fifo.on_sample(_sample(t))
    assert latest.get(0.0).t_us == 30 and latest.get(0.0) is None
    assert [fifo.get(0.0).t_us for _ in range(3)] == [10, 20, 30] and fifo.get(0.0) is None
    bad = MagicMock(spec=zenoh.Sample)
    bad.payload.to_bytes.return_value = b"nonsense"
    fifo.on_sample(bad)
    assert fifo.bad == 1 and fifo.get(0.0) is None


def test_that_the_config_validates_its_fields():
    assert PerceptionConfig().network_size_px == 224 and not PerceptionConfig().lockstep
    with pytest.raises(ValueError, match="vehicle name"):
        PerceptionConfig(vehicle="a/b")
    with pytest.raises(ValueError, match="network size"):
        PerceptionConfig(network_size_px=4)
