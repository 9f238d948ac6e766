"""The heading-classifier head (StudentConfig.head="bins"): decoding, its loss, fine-tuning, export."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from policy.features import STATE_DIM
from policy.loss import binned_imitation_loss, path_obstacle_distance, penalty
from policy.model import VARIANTS, StudentConfig, StudentNet

S = 64


def _inputs(b: int = 3, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(b, 3, S, S, generator=g), (torch.rand(b, 3, S, S, generator=g) > 0.8).float(),
            torch.rand(b, STATE_DIM, generator=g))


def _bins_net(**kw) -> StudentNet:
    torch.manual_seed(0)
    return StudentNet(StudentConfig(image_size_px=S, head="bins", **kw)).eval()


@pytest.mark.parametrize("variant", VARIANTS)
def test_that_every_variant_with_bins_outputs_a_unit_xy_velocity_from_n_bins_logits(variant):
    net = _bins_net(variant=variant)
    x = _inputs()
    logits = net.head_output(*x)
    assert logits.shape == (3, 23)
    out = net(*x)
    assert out.shape == (3, 2)
    assert torch.allclose(out.norm(dim=1), torch.ones(3), atol=1e-5)
    # the output is the decoded heading of these logits: within the most likely bin's neighbours
    torch.testing.assert_close(out, net.decode_bins(logits))
    heading, k, a = torch.atan2(out[:, 1], out[:, 0]), logits.argmax(dim=1), net.bin_angles
    assert torch.all(heading >= a[(k - 1).clamp(min=0)] - 1e-6) and torch.all(heading <= a[(k + 1).clamp(max=22)] + 1e-6)


def test_that_the_bins_are_the_xy_labellers_candidate_headings():
    # SPS preset student_xy: 12 samples per side from 0 to 1.3 rad, so a step of 1.3 / 11
    from policy.experts.sps import SPS_PRESETS

    xy = SPS_PRESETS["student_xy"]
    a = StudentConfig(head="bins").bin_angles_rad()
    assert len(a) == 2 * xy["n_per_direction"] - 1
    assert a[-1].item() == pytest.approx(xy["phi_max_rad"])
    assert torch.allclose(a[1:] - a[:-1], torch.full((22,), xy["phi_max_rad"] / 11))


def test_that_decoding_picks_one_mode_not_the_average_of_a_left_and_a_right_dodge():
    net = _bins_net()
    a = net.bin_angles
    k_left, k_right = 6, 16  # headings -0.59 and +0.59 rad, symmetric about straight on (bin 11)
    logits = torch.full((3, 23), -10.0)
    logits[0, k_right] = 5.0  # one clear mode: exactly its heading
    logits[1, k_left], logits[1, k_right] = 5.0, 4.9  # two modes, left slightly likelier
    logits[2, k_right], logits[2, k_right + 1] = 3.0, 3.0  # two neighbours equally likely: halfway
    heading = torch.atan2(*net.decode_bins(logits).T.flip(0))
    assert heading[0].item() == pytest.approx(a[k_right].item(), abs=1e-4)
    assert heading[1].item() == pytest.approx(a[k_left].item(), abs=1e-3)  # not ~0 (straight on)
    assert heading[2].item() == pytest.approx(0.5 * (a[k_right] + a[k_right + 1]).item(), abs=1e-4)


def test_that_the_bins_loss_is_smallest_at_the_labels_bin_and_its_penalty_is_the_expected_one():
    a = StudentConfig(head="bins").bin_angles_rad()
    label = torch.tensor([[math.cos(a[14]), math.sin(a[14])]])
    v_set = torch.tensor([5.0])
    far = torch.tensor([[[100.0, 0.0, 0.0, 0.5, 0.0]]])  # nothing within reach: no penalty
    net = _bins_net()

    def loss_at(k: int, obstacles=far):
        logits = torch.full((1, 23), -10.0)
        logits[0, k] = 10.0
        return binned_imitation_loss(logits, net.decode_bins(logits), a, label, v_set, obstacles)

    totals = [loss_at(k)[0].item() for k in range(23)]
    assert int(np.argmin(totals)) == 14
    assert loss_at(14)[1].item() == pytest.approx(0.0, abs=1e-8)  # decoded direction = label
    assert loss_at(14)[2].item() == 0.0
    # a sphere of 1 m radius 3 m straight ahead: the straight bin's 5 m path passes through it
    # (penalty 2, contact) and a bin at 0.71 rad clears it by more than 0.5 m (penalty 0)
    ahead = torch.tensor([[[3.0, 0.0, 0.0, 1.0, 0.0]]])
    assert loss_at(11, ahead)[2].item() == pytest.approx(2.0, rel=1e-6)
    assert loss_at(17, ahead)[2].item() == pytest.approx(0.0, abs=1e-6)
    assert penalty(torch.tensor(3.0 * math.sin(a[17].item()) - 1.0)).item() == 0.0
    # uniform probabilities: the penalty is the mean of the bins' penalties
    logits = torch.zeros(1, 23, requires_grad=True)
    _, _, pen = binned_imitation_loss(logits, net.decode_bins(logits), a, label, v_set, ahead)
    dirs = torch.stack([torch.cos(a), torch.sin(a)], dim=1)
    per_bin = penalty(path_obstacle_distance(dirs, v_set.repeat(23), ahead.repeat(23, 1, 1)))
    assert pen.item() == pytest.approx(per_bin.mean().item(), rel=1e-5)
    pen.backward()
    assert logits.grad[0, 11] > 0  # descent takes probability off straight on ...
    assert logits.grad[0, 0] < 0  # ... and puts it on a heading that clears the sphere


def test_that_a_bins_student_starts_from_a_regression_checkpoint_except_its_last_layer(tmp_path):
    from policy.train import init_from_checkpoint

    torch.manual_seed(1)
    reg = StudentNet(StudentConfig(image_size_px=S))
    torch.save({"model": reg.state_dict(), "model_config": reg.cfg.to_dict()}, tmp_path / "reg.pt")
    net = _bins_net()
    copied, of = init_from_checkpoint(net, tmp_path / "reg.pt")
    assert (copied, of) == (of - 2, len(net.state_dict()))  # all but the last Linear's weight and bias
    assert torch.equal(net.depth_backbone[0][0].weight, reg.depth_backbone[0][0].weight)
    assert torch.equal(net.head[0].weight, reg.head[0].weight)
    with pytest.raises(FileNotFoundError, match="init-from"):
        init_from_checkpoint(net, tmp_path / "missing.pt")
    torch.save({"weights": 1}, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match="not a fusionfly student checkpoint"):
        init_from_checkpoint(net, tmp_path / "bad.pt")


def test_that_a_bins_student_exports_with_onnxruntime_parity_and_old_checkpoints_load_as_regression(tmp_path):
    from policy.export import check_parity, export_onnx, load_student

    net = _bins_net()
    path = export_onnx(net, tmp_path / "bins.onnx")
    rng = np.random.default_rng(0)
    d, b, s = (rng.random((8, 3, S, S), dtype=np.float32), (rng.random((8, 3, S, S)) > 0.8).astype(np.float32),
               rng.random((8, STATE_DIM), dtype=np.float32))
    assert check_parity(net, path, d, b, s) <= 1e-4
    cfg = StudentNet(StudentConfig(image_size_px=S)).cfg.to_dict()
    for k in ("head", "n_bins", "bin_max_rad"):
        del cfg[k]
    torch.save({"model": StudentNet(StudentConfig(image_size_px=S)).state_dict(), "model_config": cfg}, tmp_path / "old.pt")
    assert load_student(tmp_path / "old.pt").cfg.head == "regression"
    with pytest.raises(ValueError, match="odd n_bins"):
        StudentConfig(head="bins", n_bins=22)
    with pytest.raises(ValueError, match="head must be"):
        StudentConfig(head="softmax")


def test_that_a_student_fed_an_appended_state_feature_starts_as_the_checkpoint_it_grew_from(tmp_path):
    """policy.features appends course y (feature 9): a 9-feature checkpoint's state MLP keeps its
    columns and the new one starts at zero, so the grown network computes what the old one did."""
    from policy.train import init_from_checkpoint

    torch.manual_seed(2)
    old = StudentNet(StudentConfig(image_size_px=S, state_dim=9, state_inputs="full")).eval()
    torch.save({"model": old.state_dict(), "model_config": old.cfg.to_dict()}, tmp_path / "old.pt")
    grown = StudentNet(StudentConfig(image_size_px=S, state_dim=10, state_inputs="full")).eval()
    copied, of = init_from_checkpoint(grown, tmp_path / "old.pt")
    assert copied == of
    d, b, s = _inputs()
    s10 = torch.cat([s[:, :9], torch.tensor([[-0.9], [0.0], [0.7]])], dim=1)
    with torch.no_grad():
        assert torch.allclose(grown(d, b, s10), old(d, b, s[:, :9]), atol=1e-6)
        assert torch.count_nonzero(grown.state_mlp[0].weight[:, 9]) == 0
