"""Student network: shapes, unit output, gradient flow per variant, penalty, ImageNet-format weights."""
from __future__ import annotations

import math

import pytest
import torch
from torchvision.models import mobilenet_v3_small

from policy.features import STATE_DIM
from policy.loss import imitation_loss, path_obstacle_distance, penalty
from policy.model import BACKBONE_STRIDE_PX, BACKBONES, VARIANTS, BackboneSpec, StudentConfig, StudentNet, load_backbone_weights

S = 64  # small images keep the suite fast; the architecture is resolution-agnostic (multiple of 32)


def _inputs(b: int = 3, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(b, 3, S, S, generator=g), (torch.rand(b, 3, S, S, generator=g) > 0.8).float(),
            torch.rand(b, STATE_DIM, generator=g))


@pytest.mark.parametrize("backbone", sorted(BACKBONES))
@pytest.mark.parametrize("variant", VARIANTS)
def test_that_every_variant_outputs_a_unit_xy_velocity(variant, backbone):
    torch.manual_seed(0)
    net = StudentNet(StudentConfig(variant=variant, image_size_px=S, backbone=backbone)).eval()
    out = net(*_inputs())
    assert out.shape == (3, 2)
    assert torch.allclose(out.norm(dim=1), torch.ones(3), atol=1e-5)


@pytest.mark.parametrize("variant, depth_matters, events_matter", [
    ("fusion", True, True), ("depth2event", True, True), ("event2depth", True, True),
    ("depth_only", True, False), ("event_only", False, True)])
@pytest.mark.parametrize("backbone", sorted(BACKBONES))
def test_that_gradients_flow_only_through_the_paths_a_variant_has(variant, depth_matters, events_matter, backbone):
    torch.manual_seed(0)
    net = StudentNet(StudentConfig(variant=variant, image_size_px=S, backbone=backbone)).eval()
    d, b, s = _inputs()
    d.requires_grad_(True)
    b.requires_grad_(True)
    net(d, b, s)[:, 0].sum().backward()
    grad = lambda t: 0.0 if t.grad is None else t.grad.abs().sum().item()  # noqa: E731  (None: never used)
    assert (grad(d) > 0) == depth_matters
    assert (grad(b) > 0) == events_matter
    # depth2event has no event->depth attention at all, and vice versa
    assert (net.event2depth is None) == (variant in ("depth2event", "depth_only", "event_only"))
    assert (net.depth2event is None) == (variant in ("event2depth", "depth_only", "event_only"))


def test_that_depth2event_attends_with_depth_queries_over_event_keys():
    """Attention(Q=depth, K=V=events): permuting the *event* tokens' order leaves each depth query's
    result unchanged, which is the signature of events being the key/value side."""
    torch.manual_seed(0)
    att = StudentNet(StudentConfig(variant="depth2event", image_size_px=S)).depth2event
    q_tokens, kv_tokens = torch.rand(1, 4, 576), torch.rand(1, 4, 576)
    perm = torch.tensor([2, 0, 3, 1])
    a = att(q_tokens, kv_tokens)
    b = att(q_tokens, kv_tokens[:, perm])
    assert torch.allclose(a, b, atol=1e-6)
    assert not torch.allclose(att(q_tokens[:, perm], kv_tokens), a, atol=1e-3)


def test_that_the_penalty_is_2exp_minus_3d_below_half_a_metre_and_zero_above():
    d = torch.tensor([-3.0, -0.1, 0.0, 0.2, 0.5, 0.5001, 1.0, 5.0])
    # a path into an obstacle is at distance 0: the contact value 2, never more
    expect = [2.0, 2.0, 2.0, 2 * math.exp(-0.6), 2 * math.exp(-1.5), 0.0, 0.0, 0.0]
    assert penalty(d).tolist() == pytest.approx(expect, rel=1e-6)


def test_that_the_path_distance_is_the_segment_distance_to_the_nearest_obstacle():
    unit = torch.tensor([[1.0, 0.0], [0.0, 1.0]])
    v = torch.tensor([5.0, 5.0])
    # a sphere 3 m ahead, 1 m to the right, 0.5 m below, radius 0.4; a cylinder far away
    obs = torch.tensor([[[3.0, 1.0, 0.5, 0.4, 0.0], [50.0, 0.0, 0.0, 0.3, 1.0]]] * 2)
    d = path_obstacle_distance(unit, v, obs, horizon_s=1.0)
    assert d[0].item() == pytest.approx(math.sqrt(1.0 + 0.25) - 0.4, abs=1e-5)  # flies past it
    # along +y for 5 m: closest point to (3, 1, 0.5) is (0, 1): distance sqrt(9 + 0.25) - 0.4
    assert d[1].item() == pytest.approx(math.sqrt(9.0 + 0.25) - 0.4, abs=1e-5)
    total, vel, pen = imitation_loss(unit, unit, v, obs)
    assert vel.item() == 0.0 and total.item() == pytest.approx(0.3 * pen.item())
    # a 0.5 s horizon ends 2.5 m ahead, short of the sphere: the distance is from (2.5, 0) then
    _, _, pen_short = imitation_loss(unit[:1], unit[:1], v[:1], obs[:1], horizon_s=0.5)
    assert pen_short.item() == pytest.approx(penalty(torch.tensor(math.sqrt(0.25 + 1.0 + 0.25) - 0.4)).item(), rel=1e-5)
    # the weight scales the penalty term only (0: velocity MSE alone, the cpu preset)
    wrong = torch.tensor([[0.0, 1.0]])
    t0, v0, _ = imitation_loss(wrong, unit[:1], v[:1], obs[:1], w_penalty=0.0)
    assert t0.item() == pytest.approx(0.7 * v0.item()) and v0.item() == pytest.approx(2.0)


def _assert_backbones_hold(net: StudentNet, reference) -> None:
    """Both of ``net``'s backbones hold every tensor of ``reference.features``, by name and value."""
    want = reference.features.state_dict()
    for bb in (net.depth_backbone, net.event_backbone):
        got = bb.state_dict()
        assert list(got) == list(want) and all(torch.equal(got[k], want[k]) for k in want)


def test_that_imagenet_format_weights_load_from_a_local_file(tmp_path):
    torch.manual_seed(1)
    reference = mobilenet_v3_small(weights=None)
    path = tmp_path / "mobilenet_v3_small.pth"
    torch.save(reference.state_dict(), path)
    net = StudentNet(StudentConfig(image_size_px=S))
    n = load_backbone_weights(net, path)
    assert n == len([k for k in reference.state_dict() if k.startswith("features.")])
    _assert_backbones_hold(net, reference)
    with pytest.raises(FileNotFoundError, match="not found"):
        load_backbone_weights(net, tmp_path / "missing.pth")
    torch.save({"classifier.0.weight": torch.zeros(1)}, tmp_path / "bad.pth")
    with pytest.raises(ValueError, match="features"):
        load_backbone_weights(net, tmp_path / "bad.pth")


def test_that_the_dilated_mobilenet_has_the_papers_tensors_a_6x6_token_grid_at_96_px_and_takes_imagenet_weights(tmp_path):
    """mobilenet_v3_small_s16 is torchvision's dilated MobileNet-V3-Small: the same tensors, so the
    same ImageNet file loads; the same activations up to the last stage (where the plain one
    goes to stride 32); there it stays at stride 16, 6 x 6 tokens at 96 px instead of 3 x 3."""
    from policy.export import check_parity, export_onnx

    torch.manual_seed(2)
    reference = mobilenet_v3_small(weights=None)
    torch.save(reference.state_dict(), tmp_path / "imagenet.pth")
    net = StudentNet(StudentConfig(image_size_px=96, backbone="mobilenet_v3_small_s16", head="clearance")).eval()
    load_backbone_weights(net, tmp_path / "imagenet.pth")
    _assert_backbones_hold(net, reference)  # every tensor, the last stage's too
    plain, dilated = reference.features.eval(), net.depth_backbone
    last_stage = 9  # features[9:13]: the three 96-channel blocks and the 576-channel conv
    depthwise = lambda f: f[last_stage].block[1][0]  # noqa: E731  (the stage's first depthwise conv)
    assert (depthwise(dilated).stride, depthwise(dilated).dilation) == ((1, 1), (2, 2))
    assert (depthwise(plain).stride, depthwise(plain).dilation) == ((2, 2), (1, 1))
    x = torch.rand(2, 3, 96, 96)
    assert torch.equal(plain[:last_stage](x), dilated[:last_stage](x))  # stride 16 so far, 6 x 6
    assert plain(x).shape == (2, 576, 3, 3) and dilated(x).shape == (2, 576, 6, 6)
    tokens = net._tokens(net.depth_backbone, x, net.depth_pos)
    assert tokens.shape == (2, 36, 576) and net.cfg.n_tokens == 36
    d, b, s = x, (torch.rand(2, 3, 96, 96) > 0.8).float(), torch.rand(2, STATE_DIM)
    assert check_parity(net, export_onnx(net, tmp_path / "mn16.onnx"), d.numpy(), b.numpy(), s.numpy()) <= 1e-4
    assert [BACKBONE_STRIDE_PX[k] for k in ("mobilenet_v3_small", "mobilenet_v3_small_s16", "small_cnn_s16")] == [32, 16, 16]
    for bad in (dict(family="small_cnn", channels=64), dict(family="mobilenet_v3_small", channels=576, layer_strides=(2,)),
                dict(family="small_cnn", channels=64, layer_strides=(2,), dilated=True), dict(family="resnet", channels=512)):
        with pytest.raises(ValueError, match="a backbone is a mobilenet_v3_small"):
            BackboneSpec(**bad)


def test_that_wrong_shapes_and_variants_are_refused():
    with pytest.raises(ValueError, match="unknown variant"):
        StudentConfig(variant="late_fusion")
    net = StudentNet(StudentConfig(image_size_px=S))
    d, b, s = _inputs()
    with pytest.raises(ValueError, match=r"depth must have shape \(B, 3, 64, 64\)"):
        net(d[:, :1], b, s)
    with pytest.raises(ValueError, match="state must have shape"):
        net(d, b, s[:, :5])


@pytest.mark.parametrize("state_inputs, used", [("speed_alt", (7, 8)), ("speed_alt_y", (7, 8, 9)),
                                                     ("vel_speed_alt_y", (0, 1, 2, 7, 8, 9))])
def test_that_state_inputs_hide_the_features_they_do_not_keep_from_the_network(state_inputs, used):
    torch.manual_seed(0)
    net = StudentNet(StudentConfig(image_size_px=S, state_inputs=state_inputs)).eval()
    d, b, s = _inputs()
    s.requires_grad_(True)
    net(d, b, s)[:, 1].sum().backward()
    g = s.grad.abs().sum(dim=0)
    hidden = [i for i in range(STATE_DIM) if i not in used]
    assert torch.all(g[hidden] == 0)  # the attitude (the velocity, and y for speed_alt): exactly no influence
    assert torch.all(g[list(used)] > 0)  # v_set, the altitude error (and the course y): used
    full = StudentNet(StudentConfig(image_size_px=S)).eval()
    s2 = s.detach().clone().requires_grad_(True)
    full(d, b, s2)[:, 1].sum().backward()
    assert torch.all(s2.grad.abs().sum(dim=0) > 0)
    with pytest.raises(ValueError, match="state_inputs"):
        StudentConfig(state_inputs="velocity")


@pytest.mark.parametrize("variant", ("fusion", "depth_only"))
def test_that_the_fused_feature_tells_a_mirrored_scene_from_the_original(variant):
    """Mirror the backbones' token grids left/right. Averaged tokens without positions (sessions
    1-4) give the same feature for both, so the network cannot know which side to dodge to; the
    positional, flattened feature differs."""
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(3)
    fmap_d = torch.rand(2, 576, 2, 2, generator=g)  # what the backbones would output at 64 px
    fmap_e = torch.rand(2, 576, 2, 2, generator=g)
    features = {}
    for pooling, positional in (("mean", False), ("flatten", True)):
        net = StudentNet(StudentConfig(variant=variant, image_size_px=S, pooling=pooling, positional=positional)).eval()
        net.depth_backbone = torch.nn.Identity()
        if net.event_backbone is not None:
            net.event_backbone = torch.nn.Identity()
        with torch.no_grad():
            features[pooling] = (net.fused_feature(fmap_d, fmap_e), net.fused_feature(fmap_d.flip(-1), fmap_e.flip(-1)))
    same, mirrored = features["mean"]
    assert torch.allclose(same, mirrored, atol=1e-5)
    same, mirrored = features["flatten"]
    assert (same - mirrored).abs().max() > 1e-2
    assert same.shape == (2, 4 * 128)  # 2 x 2 tokens of attn_dim 128, in order


def test_that_a_checkpoint_from_before_the_pooling_field_loads_as_averaged_tokens(tmp_path):
    from policy.export import load_student

    torch.manual_seed(0)
    old = StudentNet(StudentConfig(image_size_px=S, pooling="mean", positional=False)).eval()
    cfg = old.cfg.to_dict()
    del cfg["pooling"], cfg["positional"]
    torch.save({"model": old.state_dict(), "model_config": cfg}, tmp_path / "old.pt")
    loaded = load_student(tmp_path / "old.pt")
    assert (loaded.cfg.pooling, loaded.cfg.positional) == ("mean", False)
    x = _inputs()
    assert torch.allclose(loaded(*x), old(*x), atol=1e-6)
    with pytest.raises(ValueError, match="pooling must be"):
        StudentConfig(pooling="max")


def test_that_the_small_cnn_backbones_have_their_token_grids_export_with_parity_and_refuse_imagenet_weights(tmp_path):
    import numpy as np

    from policy.export import check_parity, export_onnx

    torch.manual_seed(0)
    net = StudentNet(StudentConfig(image_size_px=96, backbone="small_cnn", head="bins")).eval()
    d, b, s = (torch.rand(2, 3, 96, 96), (torch.rand(2, 3, 96, 96) > 0.8).float(), torch.rand(2, STATE_DIM))
    tokens = net._tokens(net.depth_backbone, d, net.depth_pos)
    assert tokens.shape == (2, (96 // 32) ** 2, BACKBONES["small_cnn"])  # stride 32, as the MobileNet's
    fine = StudentNet(StudentConfig(image_size_px=96, backbone="small_cnn_s16", head="clearance")).eval()
    assert fine._tokens(fine.depth_backbone, d, fine.depth_pos).shape == (2, (96 // 16) ** 2, 64)  # 6 x 6 tokens
    assert check_parity(fine, export_onnx(fine, tmp_path / "fine.onnx"), d.numpy(), b.numpy(), s.numpy()) <= 1e-4
    finer = StudentNet(StudentConfig(image_size_px=96, backbone="small_cnn_s8", head="bins")).eval()
    assert finer._tokens(finer.depth_backbone, d, finer.depth_pos).shape == (2, (96 // 8) ** 2, 64)  # 12 x 12 tokens
    assert sum(p.numel() for p in net.depth_backbone.parameters()) < 0.15 * sum(
        p.numel() for p in StudentNet(StudentConfig(image_size_px=96)).depth_backbone.parameters())
    path = export_onnx(net, tmp_path / "small.onnx")
    assert check_parity(net, path, d.numpy(), b.numpy(), s.numpy()) <= 1e-4
    torch.save(mobilenet_v3_small(weights=None).state_dict(), tmp_path / "imagenet.pth")
    with pytest.raises(ValueError, match="MobileNet-V3-Small backbone; this model has 'small_cnn'"):
        load_backbone_weights(net, tmp_path / "imagenet.pth")
    with pytest.raises(ValueError, match="unknown backbone 'resnet18'"):
        StudentConfig(backbone="resnet18")
    assert np.isfinite(tokens.detach().numpy()).all()
