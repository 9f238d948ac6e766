"""The clearance head (policy.clearance, head="clearance"): its decision is the labeller's, it is
mirror-equivariant, it trains on recorded candidate clearances and exports with parity."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from policy.clearance import CandidateGeometry, blocked_share, decide, decide_index, mirror_candidates
from policy.collect import CollectConfig, collect
from policy.dataset import ShardWriter, load_manifest, load_shards
from policy.experts.common import FeasibilityConfig, ScoreConfig, relax_horizon_and_select, score_candidates
from policy.features import MIRROR_SIGNS, STATE_DIM, state_features
from policy.model import StudentConfig, StudentNet

S = 64
GOAL_X_M = 60.0  # FlightConfig's goal (policy.runner)
LABELLER = (("n_per_direction", 8), ("phi_max_rad", 0.75), ("view", "depth"))  # the depth labeller of policy.collect


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    """One depth-labelled flight through a static scene at 5 m/s, as tools/collect records it."""
    root = tmp_path_factory.mktemp("cand")
    cfg = CollectConfig(out_dir=root / "data", image_size_px=S, workers=1, expert_options=LABELLER)
    m = collect(cfg, jobs=[cfg.job("static:1", 5.0, 0)], progress=False)
    return root / "data", m, next(iter(load_shards(m).values()))


def _reference(pieces: np.ndarray, y_m: float, alt_m: float, hold_alt_m: float, v_set: float, geom: CandidateGeometry,
               x_m: float = 10.0) -> np.ndarray:
    """The expert's own rule (policy.experts.common) for level candidates at the geometry's headings."""
    psi = geom.headings_rad().double().numpy()
    d = np.stack([np.cos(psi), np.sin(psi), np.zeros_like(psi)], axis=1)
    r = max(v_set * geom.radius_time_s, geom.radius_min_m)
    p = np.array([x_m, y_m, -alt_m])
    length = np.full(len(psi), r)
    goal = np.array([max(GOAL_X_M, x_m + r), 0.0, -hold_alt_m])
    axis = np.array([1.0, 0.0, 0.0])

    def score_of(c):
        return score_candidates(p, d, length, c, axis, goal, hold_alt_m, ScoreConfig())

    i, *_ = relax_horizon_and_select(pieces, score_of(pieces.min(axis=1)), score_of, FeasibilityConfig())
    return d[i, :2]


def _state(y_m: float, alt_m: float, hold_alt_m: float, v_set: float) -> np.ndarray:
    return state_features((v_set, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), v_set, alt_m, hold_alt_m, y_m)


def test_that_the_decision_on_random_clearances_is_the_experts_rule_with_its_relaxation_and_shorter_horizon():
    geom = CandidateGeometry()
    rng = np.random.default_rng(26)
    cases, relaxed, shortened = [], 0, 0
    for _ in range(400):
        scale = rng.choice([1.0, 0.4, 0.15])  # small scales: every candidate blocked, margins relaxed
        pieces = rng.uniform(-0.5, 3.0, (geom.n_candidates, geom.pieces)) * scale
        if rng.random() < 0.3:  # late pieces blocked for every candidate: the horizon rule shortens
            pieces[:, rng.integers(2, geom.pieces):] = rng.uniform(-0.5, 0.1, 1)
        y, alt, v = rng.uniform(-8, 8), rng.uniform(1.5, 2.5), rng.choice([5.0, 9.0, 13.0, 17.0])
        cases.append((pieces, y, alt, 2.0, v))
        whole = pieces.min(axis=1).max()
        relaxed += whole <= FeasibilityConfig().d_safety_m
        shortened += whole <= FeasibilityConfig().horizon_margin_m
    assert relaxed > 50 and shortened > 50  # the cases exercise both rules
    x_m = 10.0
    st = torch.from_numpy(np.stack([_state(y, a, h, v) for _, y, a, h, v in cases]))
    out = decide(torch.from_numpy(np.stack([c[0] for c in cases])).float(), st, geom.headings_rad(), geom,
                 torch.full((len(cases),), GOAL_X_M - x_m)).numpy()
    ref = np.stack([_reference(p, y, a, h, v, geom, x_m) for p, y, a, h, v in cases])
    np.testing.assert_allclose(out, ref, atol=1e-6)


def test_that_the_decision_on_a_recorded_flights_candidate_clearances_is_its_label(flight):
    _, manifest, a = flight
    geom = CandidateGeometry()
    cand = np.asarray(a["cand"])
    assert cand.shape == (len(a["label"]), geom.n_candidates, geom.pieces)
    # the student's candidate set is the labeller's: its headings and the feasibility check's path pieces
    assert geom == StudentConfig().candidates() and geom.pieces == FeasibilityConfig().path_samples
    assert manifest.shards[0]["files"].keys() >= {"cand", "label"}
    st, c = torch.from_numpy(np.array(a["state"])), torch.from_numpy(cand.copy())
    exact = decide(c, st, geom.headings_rad(), geom, torch.from_numpy(GOAL_X_M - np.array(a["meta"][:, 1]))).numpy()
    np.testing.assert_allclose(exact, a["label"], atol=1e-5)  # every decision of the flight, bit for bit in effect
    # without x, the goal assumed 30 m ahead: its direction is off by atan(y / D) - atan(y / 30 m),
    # so only near-ties change (docstring); here fewer than 5 % of the decisions
    assumed = decide(c, st, geom.headings_rad(), geom).numpy()
    assert np.mean(np.abs(assumed - a["label"]).max(axis=1) > 1e-5) < 0.05


def test_that_the_blocked_share_counts_the_chosen_candidates_with_a_piece_at_or_below_zero(flight):
    pieces = torch.tensor([[[1.0, 0.5], [1.0, -0.1]],
                           [[0.0, 2.0], [3.0, 3.0]],
                           [[0.2, 0.3], [0.4, 0.01]]])  # (B=3, C=2, J=2)
    assert blocked_share(torch.tensor([0, 0, 1]), pieces) == pytest.approx(1 / 3)  # sample 1: a piece at exactly 0
    assert blocked_share(torch.tensor([1, 1, 0]), pieces) == pytest.approx(1 / 3)  # sample 0: -0.1
    # on a recorded flight: the rule's own choice is the label's heading, and its blocked share
    # is that of the candidates nearest the labels, counted by hand
    _, _, a = flight
    geom, cand = CandidateGeometry(), np.asarray(a["cand"])
    st, c = torch.from_numpy(np.array(a["state"])), torch.from_numpy(cand.copy())
    i = decide_index(c, st, geom.headings_rad(), geom, torch.from_numpy(GOAL_X_M - np.array(a["meta"][:, 1])))
    psi = geom.headings_rad().numpy()
    label_i = np.argmin(np.abs(np.arctan2(a["label"][:, 1], a["label"][:, 0])[:, None] - psi[None]), axis=1)
    np.testing.assert_allclose(psi[i.numpy()], psi[label_i], atol=1e-6)
    by_hand = np.mean(cand[np.arange(len(cand)), label_i].min(axis=1) <= 0.0)
    assert blocked_share(i, c) == pytest.approx(by_hand)


def test_that_the_decision_of_the_mirror_image_is_the_mirror_image_of_the_decision():
    geom = CandidateGeometry()
    g = torch.Generator().manual_seed(3)
    pieces = torch.rand(64, geom.n_candidates, geom.pieces, generator=g) * 1.5 - 0.3
    pieces[:, geom.n_per_side] = pieces[:, 0]  # the straight-on candidate is on both sides
    st = torch.from_numpy(np.stack([_state(float(y), 2.0, 2.0, 5.0) for y in np.linspace(-6, 6, 64)]))
    out = decide(pieces, st, geom.headings_rad(), geom)
    out_m = decide(mirror_candidates(pieces, geom.n_per_side), st * torch.from_numpy(MIRROR_SIGNS), geom.headings_rad(), geom)
    torch.testing.assert_close(out_m, out * torch.tensor([1.0, -1.0]), atol=1e-6, rtol=0)
    assert (out[:, 1].abs() > 0.1).sum() > 10  # the cases include dodges to both sides, not only straight on


def test_that_the_clearance_student_gives_unit_velocities_and_refuses_a_cut_state():
    net = StudentNet(StudentConfig(image_size_px=S, backbone="small_cnn", head="clearance", state_inputs="vel_speed_alt_y")).eval()
    g = torch.Generator().manual_seed(0)
    x = (torch.rand(5, 3, S, S, generator=g), torch.rand(5, 3, S, S, generator=g), torch.randn(5, STATE_DIM, generator=g))
    with torch.no_grad():
        out = net(*x)
        raw = net.head_output(*x)
    assert out.shape == (5, 2) and raw.shape == (5, 16 * 6)
    torch.testing.assert_close(out.norm(dim=1), torch.ones(5))
    psi = torch.atan2(out[:, 1], out[:, 0]).abs()
    assert bool((psi <= 0.75 + 1e-6).all())  # one of the labeller's headings
    with pytest.raises(ValueError, match="state_dim must be 10"):
        StudentConfig(head="clearance", state_dim=9)


def test_that_each_candidate_looks_through_the_image_column_of_its_heading():
    from perception.camera import DEFAULT_CAMERA
    from policy.model import candidate_column_weights
    from sitl.frames import R_CAM_FROM_BODY

    # the default camera (86 deg across), and a square one of 70 deg given through the config
    for cam in (DEFAULT_CAMERA, DEFAULT_CAMERA.with_size(240, 240)):
        cfg = StudentConfig(image_size_px=96, backbone="small_cnn_s16", head="clearance", clearance_head="columns",
                            camera_hfov_deg=cam.hfov_deg)
        w = candidate_column_weights(cfg)  # (16, 6): 6 token columns of 16 px
        psi = cfg.candidates().headings_rad().double().numpy()
        assert w.shape == (16, 6) and torch.allclose(w.sum(1), torch.ones(16)) and bool((w >= 0).all())
        assert int((w > 0).sum(1).max()) <= 2  # at most two neighbouring columns each
        centre = (w.double() * torch.arange(6)).sum(1).numpy()  # the interpolated token index
        # the camera's own projection of a point 10 m along each heading (body frame: x forward, y right)
        p_body = np.stack([np.cos(psi), np.sin(psi), np.zeros_like(psi)], 1) * 10.0
        u_96 = cam.project((R_CAM_FROM_BODY @ p_body.T).T)[:, 0] * 96 / cam.width_px
        # token j of the stride-16 map is centred on pixel 16 j (u = 16 j + 0.5): measured below
        np.testing.assert_allclose(centre, np.clip((u_96 - 0.5) / 16, 0, 5), atol=1e-6)
    assert DEFAULT_CAMERA.with_size(240, 240).hfov_deg == pytest.approx(70.0)  # 0.75 rad lies outside it: the edges
    cfg = StudentConfig(image_size_px=96, backbone="small_cnn_s16", head="clearance", clearance_head="columns")
    assert cfg.camera_hfov_deg == DEFAULT_CAMERA.hfov_deg  # the default: the contract's camera
    centre = (candidate_column_weights(cfg).double() * torch.arange(6)).sum(1).numpy()
    assert bool((np.diff(centre[:8]) >= 0).all()) and bool((np.diff(centre[8:]) <= 0).all())  # right is right
    assert centre[4] > centre[0] + 1 and centre[12] < centre[0] - 1  # 0.4 rad: a token or more off the middle
    assert centre[7] == 5.0 and centre[15] == 0.0  # 0.75 rad is just inside the image's edges: the outer columns
    # where the backbone really centres its tokens: the centroid of the input columns' gradient on
    # token column j (the receptive field, 63 px wide, lies inside the image for j = 2, 3, 4)
    net = StudentNet(StudentConfig(image_size_px=96, backbone="small_cnn_s16")).eval()
    for m in net.depth_backbone.modules():  # a smooth, sign-free response: no ReLU dead zones, BN as identity
        if isinstance(m, torch.nn.ReLU):
            m.forward = lambda x: x  # type: ignore[method-assign]
        if isinstance(m, torch.nn.Conv2d):
            torch.nn.init.constant_(m.weight, 1.0)
    img = torch.zeros(1, 3, 96, 96, requires_grad=True)
    f = net.depth_backbone(img)  # (1, 64, 6, 6)
    for j in (2, 3, 4):
        (g,) = torch.autograd.grad(f[0, :, :, j].sum(), img, retain_graph=True)
        col = g[0].sum(dim=(0, 1)).double()  # (96,) per input column
        assert float((col * torch.arange(96)).sum() / col.sum()) == pytest.approx(16 * j, abs=1e-6), j


def test_that_a_column_head_reads_each_candidates_column_and_shares_one_mlp():
    from policy.model import ColumnClearanceHead

    cfg = StudentConfig(image_size_px=96, backbone="small_cnn_s16", head="clearance", clearance_head="columns",
                        state_inputs="vel_speed_alt_y")
    head = ColumnClearanceHead(cfg).eval()
    side, d = 6, cfg.attn_dim
    with torch.no_grad():  # silence the tokens' mean and the state, so only the candidate's column reaches it
        head.mlp[0].weight[:, side * d:side * d + d + cfg.state_hidden] = 0.0
    g = torch.Generator().manual_seed(1)
    x = torch.randn(2, side * side * d + cfg.state_hidden, generator=g)
    tok = x[:, :side * side * d].reshape(2, side, side, d)
    for j in range(side):
        t2 = tok.clone()
        t2[:, :, j] += torch.randn(2, side, d, generator=g)  # every row of token column j
        x2 = torch.cat([t2.flatten(1), x[:, side * side * d:]], 1)
        with torch.no_grad():
            changed = (head(x2) - head(x)).reshape(2, 16, 6).abs().amax(dim=(0, 2)) > 1e-6
        assert changed.tolist() == (head.col_weights[:, j] > 0).tolist(), j
    # one MLP for all: two candidates given the same column and heading features answer alike
    with torch.no_grad():
        head.col_weights[3] = head.col_weights[10]
        head.heading_feat[3] = head.heading_feat[10]
        out = head(x).reshape(2, 16, 6)
    torch.testing.assert_close(out[:, 3], out[:, 10])
    with pytest.raises(ValueError, match="clearance_head='columns'.*head='clearance'"):
        StudentConfig(head="bins", clearance_head="columns")
    with pytest.raises(ValueError, match="clearance_head must be"):
        StudentConfig(head="clearance", clearance_head="rows")
    with pytest.raises(ValueError, match=r"camera_hfov_deg must be in \(0, 180\)"):
        StudentConfig(head="clearance", clearance_head="columns", camera_hfov_deg=180.0)


def test_that_a_column_head_built_for_another_camera_is_not_exported_under_the_contracts(tmp_path):
    from perception.camera import DEFAULT_CAMERA
    from policy.export import export_onnx

    cfg = StudentConfig(image_size_px=32, backbone="small_cnn", head="clearance", clearance_head="columns",
                        camera_hfov_deg=70.0)
    with pytest.raises(ValueError, match=rf"built for a 70.000 deg camera, .* is {DEFAULT_CAMERA.hfov_deg:.3f} deg across"):
        export_onnx(StudentNet(cfg), tmp_path / "c.onnx")
    assert not (tmp_path / "c.onnx").exists()
    export_onnx(StudentNet(StudentConfig(image_size_px=32, backbone="small_cnn", head="clearance", camera_hfov_deg=70.0)),
                tmp_path / "m.onnx")  # the mlp head reads no columns: any camera


@pytest.mark.parametrize("clearance_head", ["mlp", "columns"])
def test_that_a_clearance_student_trains_exports_with_parity_and_a_dataset_without_clearances_is_refused(flight, tmp_path,
                                                                                                        clearance_head):
    from policy.export import check_parity, export_onnx, load_student
    from policy.train import TrainConfig, train

    data, _, a = flight
    cfg = TrainConfig(dataset_dir=data, out_dir=tmp_path / "run", epochs=2, batch_size=16, max_steps_per_epoch=6,
                      val_fraction=0.0, num_threads=2,
                      model=StudentConfig(image_size_px=S, backbone="small_cnn", head="clearance", state_inputs="vel_speed_alt_y",
                                          clearance_head=clearance_head))
    row = train(cfg, progress=False)
    assert math.isfinite(row["train_loss"]) and row["train_loss"] > 0
    model = load_student(tmp_path / "run" / "checkpoint.pt")
    # the validation metrics of the clearance head, here on the training flight itself: how often
    # the decided candidate is blocked, and how often the rule on the recorded clearances is
    # (the goal assumed 30 m ahead: within the < 5 % of decisions that differ from the labels)
    from policy.train import InMemorySamples, _evaluate

    val = _evaluate(model, InMemorySamples({"f": a}), cfg, torch.device("cpu"))
    geom, cand = CandidateGeometry(), np.asarray(a["cand"])
    psi = geom.headings_rad().numpy()
    label_i = np.argmin(np.abs(np.arctan2(a["label"][:, 1], a["label"][:, 0])[:, None] - psi[None]), axis=1)
    assert abs(val["val_label_blocked"] - np.mean(cand[np.arange(len(cand)), label_i].min(axis=1) <= 0.0)) < 0.05
    with torch.no_grad():
        d3 = lambda x: torch.from_numpy(np.repeat(np.asarray(x, np.float32)[:, None], 3, 1))  # noqa: E731
        st = torch.from_numpy(np.array(a["state"], np.float32))
        pred = model.clearances(model.head_output(d3(a["depth"]), d3(a["bem"]), st))
    chosen = decide_index(pred, st, geom.headings_rad(), geom)
    assert val["val_chosen_blocked"] == pytest.approx(blocked_share(chosen, torch.from_numpy(cand.copy())), abs=1e-9)
    onnx_path = export_onnx(model, tmp_path / "clear.onnx")
    n = 16
    d = np.repeat(np.asarray(a["depth"][:n], np.float32)[:, None], 3, 1)
    b = np.repeat(np.asarray(a["bem"][:n], np.float32)[:, None], 3, 1)
    assert check_parity(model, onnx_path, d, b, np.asarray(a["state"][:n], np.float32)) <= 1e-4

    # a dataset whose shards have no candidate clearances: a clear error naming them
    bare = load_manifest(tmp_path / "bare", S, 8, create=True)
    w = ShardWriter(S, 8)
    for i in range(20):
        w.add(np.asarray(a["depth"][i]), np.asarray(a["bem"][i]), np.asarray(a["state"][i]), np.asarray(a["label"][i]),
              np.asarray(a["obstacles"][i]), np.asarray(a["meta"][i]))
    files = w.write(tmp_path / "bare" / ".tmp")
    bare.commit("static-9_v5_r0", tmp_path / "bare" / ".tmp", len(w), files, {"scene": "static:9", "split": "train"})
    with pytest.raises(ValueError, match="cand.npy"):
        train(TrainConfig(dataset_dir=tmp_path / "bare", out_dir=tmp_path / "run2", epochs=1, batch_size=8, val_fraction=0.0,
                          model=cfg.model), progress=False)
    assert not (tmp_path / "run2" / "checkpoint.pt").exists()


def test_that_the_datasets_camera_goes_through_training_into_the_models_contract(flight, tmp_path):
    """A dataset from a 240 x 240 camera (70 deg across; its manifest says so, policy.dataset):
    the column head trains for that field of view, every checkpoint keeps the record, and the
    export writes it into the contract, by which the runtime then checks frames. (The arrays are
    the recorded 320 x 240 flight's: what is tested is the record's path, not the frames.)"""
    import json

    from perception.camera import DEFAULT_CAMERA
    from policy.export import checkpoints_camera, export_onnx, load_student
    from policy.runtime import InputError, OnnxPolicyRuntime
    from policy.train import TrainConfig, train

    _, recorded, a = flight
    info = {k: v for k, v in recorded.shards[0].items() if k not in ("name", "n", "files")}  # its labeller's
    cam = DEFAULT_CAMERA.with_size(240, 240)
    m = load_manifest(tmp_path / "sq", S, 8, create=True, camera=cam)
    w = ShardWriter(S, 8)
    for i in range(40):
        w.add(*(np.asarray(a[k][i]) for k in ("depth", "bem", "state", "label", "obstacles", "meta", "cand")))
    m.commit("static-1_v5_r0", tmp_path / "sq" / ".tmp", len(w), w.write(tmp_path / "sq" / ".tmp"), info)
    model_cfg = StudentConfig(image_size_px=S, backbone="small_cnn", head="clearance", state_inputs="vel_speed_alt_y",
                              clearance_head="columns")
    cfg = TrainConfig(dataset_dir=tmp_path / "sq", out_dir=tmp_path / "run", epochs=1, batch_size=8, max_steps_per_epoch=2,
                      val_fraction=0.0, num_threads=2, model=model_cfg, keep_epochs=True)
    train(cfg, progress=False)
    ckpts = [tmp_path / "run" / n for n in ("checkpoint.pt", "best.pt", "epoch_001.pt")]
    for c in ckpts:
        ck = torch.load(c, map_location="cpu", weights_only=False)
        assert ck["camera"] == m.camera and ck["model_config"]["camera_hfov_deg"] == pytest.approx(70.0, abs=1e-9), c
    assert json.loads((tmp_path / "run" / "train_info.json").read_text())["camera"] == m.camera
    net = load_student(ckpts[0])
    assert checkpoints_camera(ckpts) == m.camera
    with pytest.raises(ValueError, match=r"built for a 70.000 deg camera, .*\(320x240\) is 86.067 deg across"):
        export_onnx(net, tmp_path / "legacy.onnx")  # no camera given: LEGACY_CAMERA's contract
    rt = OnnxPolicyRuntime(export_onnx(net, tmp_path / "sq.onnx", camera=checkpoints_camera(ckpts[:1])))
    assert rt.camera == m.camera
    rt.check_camera(480, 480)  # the same angles at twice the resolution
    with pytest.raises(InputError, match=r"frames come from a 320x240 camera \(86.1 deg across\)"):
        rt.check_camera(320, 240)
    # tools/evaluate renders a student's frames with its model's camera: the flight is flown (a
    # 1 s timeout after take-off), not refused at its first decision (Outcome.POLICY_ERROR)
    from policy.runner import FlightConfig
    from policy.sweep import FlightSpec, run_flight

    r = run_flight(FlightSpec("student", "static:1", 5.0, policy_kw=(("model", str(tmp_path / "sq.onnx")),)),
                   flight_cfg=FlightConfig(timeout_s=1.0))
    assert r["outcome"] == "timeout" and r["n_decisions"] >= 25, r
    # a config that names another field of view than the dataset's is refused, before any checkpoint
    with pytest.raises(ValueError, match=r"240x240 camera, 70.000 deg across, but the model config names camera_hfov_deg 60.000"):
        train(TrainConfig(dataset_dir=tmp_path / "sq", out_dir=tmp_path / "run60", epochs=1, batch_size=8,
                          model=StudentConfig(**{**model_cfg.to_dict(), "camera_hfov_deg": 60.0})), progress=False)
    assert not (tmp_path / "run60").exists()


@pytest.mark.parametrize("q", [0.2, 0.5, 0.8])
def test_that_the_pinball_loss_is_least_at_the_targets_quantile(q):
    from policy.train import clearance_loss

    net = StudentNet(StudentConfig(image_size_px=S, backbone="small_cnn", head="clearance"))
    targets = torch.from_numpy(np.random.default_rng(1).uniform(-0.4, 2.9, (200, 16, 6)).astype(np.float32))
    lab = torch.tensor([[1.0, 0.0]]).expand(200, 2)
    grid = np.linspace(-0.5, 3.0, 351)  # 0.01 m steps
    losses = [clearance_loss(net, torch.full((200, 96), float(c)), lab, targets, q)[0].item() for c in grid]
    # a constant prediction's pinball loss is least at the q-quantile of the targets, to the grid's step
    assert abs(grid[int(np.argmin(losses))] - float(np.quantile(targets.numpy(), q))) <= 0.011


def test_that_a_training_step_skips_the_decision_and_validation_reports_its_velocity_error():
    from policy.train import clearance_loss

    net = StudentNet(StudentConfig(image_size_px=S, backbone="small_cnn", head="clearance"))
    rng = np.random.default_rng(3)
    out = torch.from_numpy(rng.uniform(-0.4, 2.9, (8, 96)).astype(np.float32))
    targets = torch.from_numpy(rng.uniform(-0.4, 2.9, (8, 16, 6)).astype(np.float32))
    st = torch.from_numpy(np.stack([_state(0.0, 2.0, 2.0, 5.0)] * 8))
    lab = torch.tensor([[1.0, 0.0]]).expand(8, 2)
    loss_train, vel_train, _ = clearance_loss(net, out, lab, targets)  # a training step: no decision
    chosen = decide_index(net.clearances(out), st, net.cand_headings, net.cand_geom)
    loss_eval, vel_eval, _ = clearance_loss(net, out, lab, targets, decided=chosen)  # validation's
    assert math.isnan(vel_train.item()) and loss_train.item() == loss_eval.item()  # the loss is the same either way
    decided = net.decode_clearance(out, st)  # unit headings: the squared error of two is at most 4
    assert vel_eval.item() == pytest.approx(((decided - lab) ** 2).sum(dim=1).mean().item()) and 0.0 <= vel_eval.item() <= 4.0
    assert vel_eval.item() > 0.01  # these random clearances decide some dodges (0.073 here): the error is not trivially 0


def test_that_the_margin_relaxes_as_the_experts_loop_does_at_a_steps_edge():
    """A best clearance of float32(0.1), a hair above the margin 0.1 of two relaxation steps: the
    expert stops there, so the nearer-to-goal candidate at 0.05 m stays infeasible."""
    geom = CandidateGeometry()
    pieces = np.full((geom.n_candidates, geom.pieces), -0.3)
    pieces[geom.n_per_side - 1] = np.float32(0.1)  # the widest right dodge keeps 0.1 m
    pieces[0] = pieces[geom.n_per_side] = 0.05  # straight on: better score, 0.05 m
    ref = _reference(pieces.astype(np.float32).astype(np.float64), 0.0, 2.0, 2.0, 5.0, geom)
    st = torch.from_numpy(_state(0.0, 2.0, 2.0, 5.0)[None])
    out = decide(torch.from_numpy(pieces[None].astype(np.float32)), st, geom.headings_rad(), geom,
                 torch.full((1,), GOAL_X_M - 10.0)).numpy()[0]
    np.testing.assert_allclose(out, ref, atol=1e-6)
    assert ref[1] > 0.5  # the expert dodged to the 0.1 m candidate, not straight on


def test_that_clearance_training_refuses_another_labellers_data_and_a_quantile_for_another_head(flight, tmp_path):
    import json
    import shutil

    from policy.train import TrainConfig, train

    data, _, _ = flight
    other = tmp_path / "other"
    shutil.copytree(data, other)
    doc = json.loads((other / "manifest.json").read_text())
    doc["shards"][0]["expert_options"] = {"n_per_direction": 8, "view": "depth"}  # the 1.3 rad cone of student_xy
    (other / "manifest.json").write_text(json.dumps(doc))
    model = StudentConfig(image_size_px=S, backbone="small_cnn", head="clearance")
    with pytest.raises(ValueError, match="phi_max_rad=0.75"):
        train(TrainConfig(dataset_dir=other, out_dir=tmp_path / "run", epochs=1, val_fraction=0.0, model=model), progress=False)
    assert not (tmp_path / "run" / "checkpoint.pt").exists()
    with pytest.raises(ValueError, match="clearance_quantile is for head='clearance'"):
        TrainConfig(dataset_dir=data, out_dir=tmp_path / "r", clearance_quantile=0.25,
                    model=StudentConfig(image_size_px=S, head="bins"))
