"""Student issue acceptance: tiny collection -> short training -> ONNX export -> parity -> closed-loop flight."""
from __future__ import annotations

import hashlib
import json
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

from policy.features import STATE_DIM
from policy.collect import CollectConfig, collect
from policy.dataset import load_manifest, load_shards
from policy.export import check_parity, export_onnx, load_student
from policy.frames import SensorFrames
from policy.interface import Outcome
from policy.model import StudentConfig
from policy.runner import FlightConfig, fly
from policy.runtime import OnnxPolicyRuntime
from policy.student import StudentPolicy
from policy.sweep import FlightSpec, run_flight
from policy.train import TrainConfig, lr_at_step, train
from perception.sensor_head import SensorHeadConfig
from sitl.world import scene_from_spec

SIZE = 32


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory):
    root = tmp_path_factory.mktemp("student")
    ccfg = CollectConfig(out_dir=root / "data", image_size_px=SIZE, workers=1)
    manifest = collect(ccfg, jobs=[ccfg.job("static:1", 5.0, 0), ccfg.job("forest:2", 5.0, 1)], progress=False)
    tcfg = TrainConfig(dataset_dir=root / "data", out_dir=root / "run",
                       model=StudentConfig(image_size_px=SIZE, state_inputs="speed_alt_y", head="bins"),  # as the cpu preset
                       epochs=2, batch_size=16, max_steps_per_epoch=4, val_fraction=0.5, num_threads=2)
    row = train(tcfg, progress=False)
    model = load_student(root / "run" / "best.pt")
    onnx_path = export_onnx(model, root / "student.onnx")
    return root, manifest, row, model, onnx_path


def test_that_the_collection_wrote_verified_shards_with_labels_of_unit_length(pipeline):
    root, manifest, *_ = pipeline
    assert [s["name"] for s in manifest.shards] == ["static-1_v5_r0", "forest-2_v5_r1"]
    shards = load_shards(load_manifest(root / "data"))
    assert len(shards) == 2
    for arrays in shards.values():
        n = len(arrays["label"])
        assert n > 30  # at least a second of flight at 30 Hz
        assert arrays["depth"].shape == (n, SIZE, SIZE) and arrays["bem"].shape == (n, SIZE, SIZE)
        assert np.allclose(np.linalg.norm(arrays["label"], axis=1), 1.0, atol=1e-5)
        assert 0.0 <= float(np.min(arrays["depth"])) and float(np.max(arrays["depth"])) <= 1.0
        assert set(np.unique(arrays["bem"])) <= {0, 1}
        assert np.asarray(arrays["bem"]).any()  # ego-motion produced events
        # the labelling expert flies the student's xy action space: the altitude stays held at the
        # course altitude (feature 8 = altitude error / 5 m) within 0.5 m, the controller's tracking
        assert 5.0 * float(np.max(np.abs(arrays["state"][:, 8]))) < 0.5
    assert {s["expert_directions"] for s in manifest.shards} == {"xy"}
    # collecting again does nothing: both shards are already there
    same = CollectConfig(out_dir=root / "data", image_size_px=SIZE, workers=1)
    again = collect(same, jobs=[same.job("static:1", 5.0, 0), same.job("forest:2", 5.0, 1)], progress=False)
    assert len(again.shards) == 2


def test_that_training_wrote_metrics_checkpoints_and_a_curve(pipeline):
    root, _, row, *_ = pipeline
    assert row["epoch"] == 2 and np.isfinite(row["train_loss"]) and np.isfinite(row["val_loss"])
    for name in ("checkpoint.pt", "best.pt", "metrics.csv", "loss_curve.png", "train_info.json"):
        assert (root / "run" / name).is_file(), name
    assert len((root / "run" / "metrics.csv").read_text().strip().splitlines()) == 3


def test_that_training_with_late_weighted_draws_and_a_cosine_schedule_records_both(pipeline, tmp_path):
    root, manifest, *_ = pipeline
    cfg = TrainConfig(dataset_dir=root / "data", out_dir=tmp_path / "late",
                      model=StudentConfig(image_size_px=SIZE, state_inputs="speed_alt_y", head="bins"), epochs=2,
                      batch_size=16, max_steps_per_epoch=2, val_fraction=0.5, num_threads=2, late_weight=3.0,
                      lr_min=3e-5)
    row = train(cfg, progress=False)
    assert np.isfinite(row["train_loss"])
    info = json.loads((tmp_path / "late" / "train_info.json").read_text())
    assert info["train_config"]["late_weight"] == "3.0" and info["train_config"]["late_window_s"] == "2.0"
    lr_end = pd.read_csv(tmp_path / "late" / "metrics.csv")["lr_end"].to_numpy()
    # 2 epochs of 2 steps: the first epoch ends at step 1 of 4, the run at lr_min
    assert lr_end == pytest.approx([lr_at_step(cfg, 1, 4), 3e-5], rel=1e-9)


def test_that_a_run_stopped_after_an_epoch_resumes_on_the_same_cosine_curve(pipeline, tmp_path, monkeypatch):
    """lr_at_step takes the global step, so a run stopped after its first epoch and resumed
    (train(..., resume=True)) must set the same learning rates as one that ran straight through:
    the same lr_end per epoch, on the analytic curve, and the same weights at the end (same
    seed, RNG states restored from the checkpoint)."""
    import torch

    import policy.train as train_mod

    root, *_ = pipeline
    kw = dict(dataset_dir=root / "data", model=StudentConfig(image_size_px=SIZE, state_inputs="speed_alt_y", head="bins"),
              epochs=3, batch_size=16, max_steps_per_epoch=2, val_fraction=0.5, num_threads=2, lr_min=3e-5)
    straight = TrainConfig(out_dir=tmp_path / "straight", **kw)
    train(straight, progress=False)
    stopped = TrainConfig(out_dir=tmp_path / "stopped", **kw)
    plot = train_mod._plot

    def stop_after_first_epoch(*a):  # called after the epoch's checkpoint is written
        plot(*a)
        raise KeyboardInterrupt

    monkeypatch.setattr(train_mod, "_plot", stop_after_first_epoch)
    with pytest.raises(KeyboardInterrupt):
        train(stopped, progress=False)
    monkeypatch.setattr(train_mod, "_plot", plot)
    assert len(pd.read_csv(tmp_path / "stopped" / "metrics.csv")) == 1
    train(stopped, resume=True, progress=False)
    a = pd.read_csv(tmp_path / "straight" / "metrics.csv")
    b = pd.read_csv(tmp_path / "stopped" / "metrics.csv")
    assert b["epoch"].tolist() == [1, 2, 3]
    np.testing.assert_array_equal(b["lr_end"].to_numpy(), a["lr_end"].to_numpy())
    assert b["lr_end"].tolist() == pytest.approx([lr_at_step(straight, 1, 6), lr_at_step(straight, 3, 6), 3e-5], rel=1e-12)
    np.testing.assert_allclose(b["train_loss"].to_numpy(), a["train_loss"].to_numpy(), rtol=1e-5)
    wa = torch.load(tmp_path / "straight" / "checkpoint.pt", weights_only=False)["model"]
    wb = torch.load(tmp_path / "stopped" / "checkpoint.pt", weights_only=False)["model"]
    for name in wa:
        torch.testing.assert_close(wb[name], wa[name], rtol=1e-5, atol=1e-6)


def test_that_onnxruntime_matches_torch_on_random_and_recorded_inputs(pipeline):
    root, _, _, model, onnx_path = pipeline
    rng = np.random.default_rng(0)
    d = rng.random((4, 3, SIZE, SIZE), dtype=np.float32)
    b = (rng.random((4, 3, SIZE, SIZE)) > 0.7).astype(np.float32)
    s = rng.normal(0, 0.5, (4, STATE_DIM)).astype(np.float32)
    assert check_parity(model, onnx_path, d, b, s) <= 1e-4
    arr = next(iter(load_shards(load_manifest(root / "data")).values()))
    rep = lambda x: np.repeat(np.asarray(x[:8], np.float32)[:, None], 3, axis=1)  # noqa: E731
    assert check_parity(model, onnx_path, rep(arr["depth"]), rep(arr["bem"]), np.asarray(arr["state"][:8])) <= 1e-4


def test_that_the_exported_student_flies_a_closed_loop_course(pipeline):
    *_, onnx_path = pipeline
    scene = scene_from_spec("static:2000001")
    policy = StudentPolicy(OnnxPolicyRuntime(onnx_path, expected_variant="fusion"))
    frames = SensorFrames(scene, SensorHeadConfig(network_size_px=SIZE))
    result = fly(policy, scene, FlightConfig(speed_m_s=5.0, timeout_s=8.0), frame_source=frames)
    assert result.outcome in (Outcome.SUCCESS, Outcome.COLLISION, Outcome.OUT_OF_BOUNDS, Outcome.TIMEOUT), result.message
    assert len(result.record) > 10
    speeds = np.hypot(result.record.cmd_vx_m_s, result.record.cmd_vy_m_s)
    assert np.allclose(speeds, 5.0, atol=1e-4)  # unit xy output scaled by v_set


def test_that_a_student_spec_hands_over_to_its_expert_at_the_set_time_and_logs_the_shadow(pipeline):
    *_, onnx_path = pipeline
    kw = {"model": str(onnx_path), "takeover": "sps:student_xy", "takeover_at_s": 1.0}
    r = run_flight(FlightSpec("student", "static:2000001", 5.0, policy_kw=tuple(sorted(kw.items()))))
    assert r["outcome"] in ("success", "collision", "out_of_bounds", "timeout"), r.get("message")
    assert 1.0 <= r["switched_at_s"] < 1.0 + 1.0 / 30 + 1e-9
    sh = r["shadow"]
    assert len(sh["t_s"]) == len(sh["student_xy"]) == len(sh["expert_xy"]) == 30  # decisions at 0, 1/30, ..., 29/30 s
    assert np.allclose(np.linalg.norm(sh["student_xy"], axis=1), 1.0, atol=1e-4)
    with pytest.raises(ValueError, match="unknown student option.*bogus"):
        run_flight(FlightSpec("student", "static:2000001", 5.0, policy_kw=(("bogus", 1), ("model", str(onnx_path)))))


def test_that_a_dagger_round_lets_the_student_fly_while_the_expert_labels(pipeline):
    root, *_, onnx_path = pipeline
    cfg = CollectConfig(out_dir=root / "data", image_size_px=SIZE, workers=1, dagger_model=onnx_path)
    m = collect(cfg, jobs=[cfg.job("static:1", 5.0, 0)], progress=False)
    rid = cfg.dagger_round()
    assert rid == hashlib.sha256(onnx_path.read_bytes() + b"None").hexdigest()[:8]
    shard = next(s for s in m.shards if s["name"] == f"static-1_v5_r0_dagger-{rid}")
    assert shard["driver"] == str(onnx_path) and shard["dagger_round"] == rid
    arrays = load_shards(m, names=[shard["name"]])[shard["name"]]
    assert len(arrays["label"]) > 10
    assert np.allclose(np.linalg.norm(arrays["label"], axis=1), 1.0, atol=1e-5)


def test_that_a_guarded_dagger_round_lets_the_expert_fly_where_the_students_heading_is_blocked(pipeline):
    root, *_, onnx_path = pipeline
    cfg = CollectConfig(out_dir=root / "data", image_size_px=SIZE, workers=1, dagger_model=onnx_path, dagger_guard_m=0.0)
    m = collect(cfg, jobs=[cfg.job("static:1", 5.0, 0)], progress=False)
    shard = next(s for s in m.shards if s["name"] == f"static-1_v5_r0_dagger-{cfg.dagger_round()}_guard")
    assert shard["driver"] == str(onnx_path) and shard["guard_m"] == 0.0
    # a barely trained student keeps flying into the static scene's spheres (flying straight ends
    # about 10 m in), so the expert must have flown some of the decisions, never all of them
    assert 0 < shard["interventions"] < shard["n"]
    arrays = load_shards(m, names=[shard["name"]])[shard["name"]]
    assert np.allclose(np.linalg.norm(arrays["label"], axis=1), 1.0, atol=1e-5)
    with pytest.raises(ValueError, match="dagger_guard_m needs a dagger_model"):
        CollectConfig(out_dir=root / "x", dagger_guard_m=0.0)


def test_that_a_dagger_round_with_another_margin_adds_its_own_shards_and_a_rerun_resumes(pipeline):
    root, *_, onnx_path = pipeline
    out = root / "rounds"
    first = CollectConfig(out_dir=out, image_size_px=SIZE, workers=1, dagger_model=onnx_path, dagger_guard_m=0.0)
    job = first.job("static:1", 5.0, 0)
    assert job.dagger and job.guarded and job.round_id == first.dagger_round()
    names = collect(first, jobs=[job], progress=False).names()
    assert len(names) == 1
    again = collect(first, jobs=[job], progress=False)  # the same round: resumed, nothing flown
    assert again.names() == names
    second = replace(first, dagger_guard_m=0.5)  # a new round: before session 18 its flight was skipped
    m = collect(second, jobs=[second.job("static:1", 5.0, 0)], progress=False)
    assert len(m.names()) == 2 and first.dagger_round() != second.dagger_round()
    assert {s["guard_m"] for s in m.shards} == {0.0, 0.5}
    with pytest.raises(ValueError, match="does not belong to this collection"):
        collect(replace(first, dagger_model=None, dagger_guard_m=None), jobs=[job], progress=False)
    with pytest.raises(ValueError, match="DAgger model .*missing.onnx"):
        replace(first, dagger_model=root / "missing.onnx").dagger_round()


def test_that_an_expert_without_an_xy_mode_is_refused_for_xy_labels(tmp_path):
    with pytest.raises(ValueError, match="no xy-only mode"):
        CollectConfig(out_dir=tmp_path, expert="grid")
    assert CollectConfig(out_dir=tmp_path, expert="grid", expert_directions="paper").make_expert().name == "grid"
    sps = CollectConfig(out_dir=tmp_path).make_expert()
    assert (sps.cfg.directions, sps.cfg.phi_max_rad, sps.cfg.radius_time_s) == ("xy", 1.3, 1.0)
    # the 3-D SPS labeller records its sphere's look-ahead (2.5 s since session 15), the xy one does not
    assert "sps_radius_time_s" not in CollectConfig(out_dir=tmp_path).labeller()
    assert CollectConfig(out_dir=tmp_path, expert_directions="paper").labeller()["sps_radius_time_s"] == 2.5
    seen = CollectConfig(out_dir=tmp_path, expert_directions="paper", expert_options=(("view", "camera"),))
    assert seen.labeller()["sps_radius_time_s"] == 2.5
    for opts, t_s in (((("preset", "paper"),), 1.0), ((("radius_time_s", 1.5), ("view", "camera")), 1.5),
                      ((("seed", 3),), 2.5)):  # make_policy takes seed (and drops it for SPS)
        cfg = CollectConfig(out_dir=tmp_path, expert_directions="paper", expert_options=opts)
        expert = cfg.make_expert()  # the labeller's record is what the expert it builds flies
        assert cfg.labeller()["sps_radius_time_s"] == t_s == getattr(expert, "inner", expert).cfg.radius_time_s


def test_that_expert_options_reach_the_labeller_and_a_dataset_keeps_one_labeller(tmp_path):
    from policy.dataset import load_manifest
    from policy.experts.visible import ViewLimited

    view = CollectConfig(out_dir=tmp_path, expert_options=(("phi_max_rad", 0.75), ("view", "camera")))
    labeller = view.make_expert()
    assert isinstance(labeller, ViewLimited) and labeller.inner.cfg.phi_max_rad == 0.75
    assert labeller.inner.cfg.directions == "xy"  # still the xy preset underneath
    tied = CollectConfig(out_dir=tmp_path, expert_options=(("w_continuity", 1.0), ("continuity_ref", "velocity")))
    score = tied.make_expert().score_cfg
    assert (score.w_continuity, score.continuity_ref) == (1.0, "velocity")
    assert tied.labeller()["expert_options"] == {"w_continuity": 1.0, "continuity_ref": "velocity"}
    with pytest.raises(ValueError, match="has no option 'cone'"):
        collect(CollectConfig(out_dir=tmp_path / "bad", expert_options=(("cone", 1.0),)), jobs=[], progress=False)
    # a dataset of the default labeller (a shard recorded as tools/collect records it, without options)
    m = load_manifest(tmp_path / "data", 32, 8, create=True)
    m.shards.append({"name": "static-1_v5_r0", "n": 1, "scene": "static:1", "policy": "sps", "expert_directions": "xy",
                     "files": {}})
    m.save()
    with pytest.raises(ValueError, match=r"was labelled by .*'expert_options': \{\}.*collect into a new --out"):
        collect(CollectConfig(out_dir=tmp_path / "data", image_size_px=32, expert_options=view.expert_options), jobs=[],
                progress=False)
    again = collect(CollectConfig(out_dir=tmp_path / "data", image_size_px=32), jobs=[], progress=False)
    assert again.names() == {"static-1_v5_r0"}  # the same labeller resumes
