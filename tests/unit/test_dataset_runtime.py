"""Dataset integrity and the onnxruntime wrapper's contract (errors, no torch)."""
from __future__ import annotations

import logging
import subprocess
import sys

import numpy as np
import pytest

from policy.dataset import DatasetError, ShardWriter, _sha256, load_manifest, load_shards
from policy.export import export_onnx
from policy.features import STATE_DIM, state_features
from policy.model import StudentConfig, StudentNet
from policy.runtime import LEGACY_CAMERA, InputError, ModelFileError, OnnxPolicyRuntime
from tests.conftest import ROOT


def _shard(root, name, n=5, size=8):
    m = load_manifest(root, size, 2, create=True)
    w = ShardWriter(size, 2)
    rng = np.random.default_rng(len(name))
    for _ in range(n):
        w.add(rng.random((size, size)), rng.random((size, size)) > 0.5, rng.random(STATE_DIM), np.array([1.0, 0.0]),
              rng.random((2, 5)), rng.random(4))
    files = w.write(root / f".{name}.tmp")
    m.commit(name, root / f".{name}.tmp", len(w), files, {"scene": name, "outcome": "success"})
    return m


def test_that_a_corrupt_shard_is_reported_and_skipped(tmp_path, caplog):
    _shard(tmp_path, "a")
    m = _shard(tmp_path, "b")
    good = load_shards(m)
    assert sorted(good) == ["a", "b"]
    path = tmp_path / "b" / "label.npy"
    raw = bytearray(path.read_bytes())
    raw[-1] ^= 0xFF
    path.write_bytes(bytes(raw))
    with caplog.at_level(logging.ERROR):
        shards = load_shards(load_manifest(tmp_path))
    assert sorted(shards) == ["a"]
    assert "skipping corrupt shard b" in caplog.text and "SHA-256" in caplog.text
    with pytest.raises(DatasetError, match="already in the manifest"):
        _shard(tmp_path, "a")
    with pytest.raises(DatasetError, match="images must be"):
        ShardWriter(8, 2).add(np.zeros((4, 4)), np.zeros((8, 8)), np.zeros(STATE_DIM), np.zeros(2), np.zeros((2, 5)), np.zeros(4))
    with pytest.raises(DatasetError, match=r"state must be \(10,\)"):
        ShardWriter(8, 2).add(np.zeros((8, 8)), np.zeros((8, 8)), np.zeros(9), np.zeros(2), np.zeros((2, 5)), np.zeros(4))
    with pytest.raises(DatasetError, match="no manifest.json"):
        load_manifest(tmp_path / "nothing")


def test_that_a_shard_from_before_the_course_y_feature_gets_it_from_its_recorded_y(tmp_path):
    m = _shard(tmp_path, "old", n=5)
    folder = tmp_path / "old"
    new = np.load(folder / "state.npy")
    meta = np.load(folder / "meta.npy")
    np.save(folder / "state.npy", new[:, :9])  # what sessions 1-5 wrote: 9 features
    m.shards[0]["files"]["state"] = _sha256(folder / "state.npy")
    m.save()
    state = load_shards(load_manifest(tmp_path))["old"]["state"]
    assert state.shape == (5, 10)
    assert np.array_equal(state[:, :9], new[:, :9])
    assert np.allclose(state[:, 9], meta[:, 2] / 10.0)  # course y over the 10 m half-width
    f = state_features((5.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), 5.0, 3.0, 3.0, -4.0)
    assert f.shape == (STATE_DIM,) and f[9] == pytest.approx(-0.4)


@pytest.fixture(scope="module")
def onnx_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("onnx") / "m.onnx"
    return export_onnx(StudentNet(StudentConfig(variant="depth_only", image_size_px=32)), path)


def test_that_the_runtime_refuses_bad_inputs_and_files_clearly(onnx_file, tmp_path):
    rt = OnnxPolicyRuntime(onnx_file)
    assert rt.variant == "depth_only" and rt.image_size_px == 32
    d = np.zeros((3, 32, 32), np.float32)
    s = np.zeros(STATE_DIM, np.float32)
    u = rt.predict(d, d, s)
    assert u.shape == (2,) and np.hypot(*u) == pytest.approx(1.0, abs=1e-5)
    with pytest.raises(InputError, match=r"depth must have shape \(B, 3, 32, 32\)"):
        rt.predict(np.zeros((3, 64, 64), np.float32), d, s)
    with pytest.raises(InputError, match="float32"):
        rt.predict(d.astype(np.float64), d, s)
    with pytest.raises(InputError, match="NaN"):
        rt.predict(d, d, np.full(STATE_DIM, np.nan, np.float32))
    # a model takes the first fusionfly.state_dim of the features (they are only appended)
    rt.state_dim = 9  # as a 9-feature model of session 5 declares
    full = np.arange(STATE_DIM, dtype=np.float32)
    np.testing.assert_array_equal(rt.model_state(full), full[:9])
    with pytest.raises(InputError, match=r"at least 9 \(this model's fusionfly.state_dim\), got shape \(8,\)"):
        rt.model_state(full[:8])
    with pytest.raises(ModelFileError, match="expected 'fusion'"):
        OnnxPolicyRuntime(onnx_file, expected_variant="fusion")
    with pytest.raises(ModelFileError, match="not found"):
        OnnxPolicyRuntime(tmp_path / "missing.onnx")
    (tmp_path / "junk.onnx").write_bytes(b"not a model")
    with pytest.raises(ModelFileError, match="not a loadable ONNX model"):
        OnnxPolicyRuntime(tmp_path / "junk.onnx")


def test_that_the_runtime_refuses_frames_of_another_camera_than_the_models(onnx_file, tmp_path):
    """The model names its native camera (policy.export's contract); frames of another size,
    hence another field of view, are an InputError naming both; a model without one passes."""
    import json

    import onnx

    from perception.camera import DEFAULT_CAMERA

    rt = OnnxPolicyRuntime(onnx_file)
    cam = DEFAULT_CAMERA
    assert (rt.camera["width_px"], rt.camera["height_px"]) == (cam.width_px, cam.height_px)
    assert rt.camera["hfov_deg"] == pytest.approx(cam.hfov_deg, abs=1e-9)
    rt.check_camera(cam.width_px, cam.height_px)
    rt.check_camera(cam.width_px // 2, cam.height_px // 2)  # another size, the same field of view
    square = cam.with_size(224, 224).hfov_deg  # 70 deg: the vertical field of view
    with pytest.raises(InputError, match=rf"224x224 camera \({square:.1f} deg across\), .* trained on "
                                         rf"{cam.width_px}x{cam.height_px} frames \({cam.hfov_deg:.1f} deg across\); "
                                         r"render them at that aspect ratio \(perception: --width 320 --height 240\)"):
        rt.check_camera(224, 224)
    with pytest.raises(InputError, match="bad native camera size 320x0"):
        rt.check_camera(320, 0)
    m = onnx.load(str(onnx_file))

    def with_camera(name: str, camera: dict | None):
        for p in m.metadata_props:
            if p.key == "fusionfly.preprocessing":
                pre = {k: v for k, v in json.loads(p.value).items() if k != "camera"}
                p.value = json.dumps(pre if camera is None else {**pre, "camera": camera})
        onnx.save(m, str(tmp_path / name))
        return tmp_path / name

    # a model exported before session 30 names no camera: it had DEFAULT_CAMERA's, LEGACY_CAMERA
    old = OnnxPolicyRuntime(with_camera("old.onnx", None))
    assert old.camera == rt.camera and LEGACY_CAMERA == {"width_px": cam.width_px, "height_px": cam.height_px,
                                                         "vfov_deg": cam.vfov_deg}
    with pytest.raises(InputError, match="224x224 camera"):
        old.check_camera(224, 224)
    for bad, why in (({"hfov_deg": 86.0}, "width_px"), ({"width_px": 320, "height_px": 240, "vfov_deg": None}, "vfov_deg"),
                     ({"width_px": 0, "height_px": 240, "vfov_deg": 70.0}, "sizes must be positive"),
                     ({"width_px": 320, "height_px": 240, "vfov_deg": 70.0, "hfov_deg": 90.0}, "hfov_deg is not the 86.0")):
        with pytest.raises(ModelFileError, match=f"bad camera in its preprocessing metadata: .*{why}"):
            OnnxPolicyRuntime(with_camera("bad.onnx", bad))


def test_that_a_dagger_collection_refuses_a_model_of_another_size_or_camera_before_flying(onnx_file, tmp_path):
    from dataclasses import replace

    from perception.camera import DEFAULT_CAMERA
    from perception.sensor_head import SensorHeadConfig
    from policy.collect import CollectConfig, collect

    cfg = CollectConfig(out_dir=tmp_path / "d", image_size_px=64, workers=1, dagger_model=onnx_file)
    with pytest.raises(ValueError, match="DAgger model is 32 px, the dataset 64 px"):
        collect(cfg, progress=False)
    square = SensorHeadConfig(camera=DEFAULT_CAMERA.with_size(224, 224))
    with pytest.raises(InputError, match="frames come from a 224x224 camera"):
        collect(replace(cfg, out_dir=tmp_path / "e", image_size_px=32, sensor=square), progress=False)
    assert load_manifest(tmp_path / "e", 32, 8).shards == []  # nothing flown, nothing written


def test_that_a_dataset_records_its_camera_and_refuses_frames_of_another(tmp_path):
    """The manifest keeps the native camera (policy.camera_contract); one dataset holds one: a
    collection with another camera is refused before it flies, and nothing saved changes."""
    import json
    from dataclasses import replace

    from perception.camera import DEFAULT_CAMERA
    from perception.sensor_head import SensorHeadConfig
    from policy.collect import CollectConfig, collect

    square = DEFAULT_CAMERA.with_size(224, 224)
    m = load_manifest(tmp_path / "sq", 32, 8, create=True, camera=square)
    doc = json.loads((tmp_path / "sq" / "manifest.json").read_text())
    # 224 x 224 with a 70 deg vertical field of view is 70 deg across
    assert doc["camera"] == m.camera == {"width_px": 224, "height_px": 224, "vfov_deg": 70.0, "hfov_deg": pytest.approx(70.0)}
    assert load_manifest(tmp_path / "sq").camera == m.camera  # read back as written
    with pytest.raises(DatasetError, match=r"224x224, 70 deg vertical camera, asked for 320x240, 70 deg vertical"):
        load_manifest(tmp_path / "sq", camera=DEFAULT_CAMERA)
    before = (tmp_path / "sq" / "manifest.json").read_bytes()
    with pytest.raises(DatasetError, match="224x224, 70 deg vertical camera, asked for 320x240"):
        collect(CollectConfig(out_dir=tmp_path / "sq", image_size_px=32, workers=1), progress=False)
    assert (tmp_path / "sq" / "manifest.json").read_bytes() == before and sorted(p.name for p in (tmp_path / "sq").iterdir()) == ["manifest.json"]
    cfg = CollectConfig(out_dir=tmp_path / "sq", image_size_px=32, workers=1, sensor=SensorHeadConfig(camera=square))
    assert collect(cfg, jobs=[], progress=False).camera == m.camera  # the same camera appends

    # a manifest from before session 31 names none: its frames came from LEGACY_CAMERA (the default)
    old = load_manifest(tmp_path / "old", 32, 8, create=True)
    doc = json.loads((tmp_path / "old" / "manifest.json").read_text())
    del doc["camera"]
    (tmp_path / "old" / "manifest.json").write_text(json.dumps(doc))
    assert load_manifest(tmp_path / "old", camera=DEFAULT_CAMERA).camera == old.camera == {
        **LEGACY_CAMERA, "hfov_deg": pytest.approx(DEFAULT_CAMERA.hfov_deg, abs=1e-9)}
    with pytest.raises(DatasetError, match="320x240, 70 deg vertical camera, asked for 224x224"):
        collect(replace(cfg, out_dir=tmp_path / "old"), progress=False)
    load_manifest(tmp_path / "old").save()  # the next write (Manifest.commit saves) states the camera it read
    assert json.loads((tmp_path / "old" / "manifest.json").read_text())["camera"] == old.camera
    # a view-limited labeller sees the collection's camera, not the default one
    labeller = replace(cfg, expert_options=(("view", "depth"),)).make_expert()
    assert labeller.camera == square and labeller.view == "depth"
    from policy.experts import make_policy

    with pytest.raises(ValueError, match="camera needs a view"):
        make_policy("sps", camera=square)
    for bad, why in (({"width_px": 320, "height_px": 0, "vfov_deg": 70.0}, "sizes must be positive"),
                     ({"width_px": 320.5, "height_px": 240, "vfov_deg": 70.0}, "sizes must be integers"),
                     ({"width_px": float("inf"), "height_px": 240, "vfov_deg": 70.0}, "OverflowError"),
                     ({"width_px": 320, "height_px": 240, "vfov_deg": "70"}, "vfov_deg a number"),
                     ({"width_px": 320, "height_px": 240, "vfov_deg": 70.0, "hfov_deg": 70.0}, "hfov_deg is not the 86.0")):
        (tmp_path / "old" / "manifest.json").write_text(json.dumps({**doc, "camera": bad}))
        with pytest.raises(DatasetError, match=rf"manifest.json: bad camera: .*{why}"):
            load_manifest(tmp_path / "old")


def test_that_the_runtime_imports_without_torch():
    code = "import sys, policy.runtime, policy.features; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"


def test_that_the_mirror_augmentation_is_the_state_features_of_the_mirrored_flight(tmp_path):
    """Flipping a sample left/right must give what policy.features computes for the mirror-image
    flight (y -> -y): velocity y, quaternion (w, -x, y, -z), course y, label y, obstacle dy."""
    import torch

    from policy.train import InMemorySamples

    vel, q, y = np.array([4.0, 1.5, -0.3]), np.array([0.95, 0.1, 0.2, 0.2]), 3.5
    q /= np.linalg.norm(q)
    w = ShardWriter(8, 2)
    rng = np.random.default_rng(5)
    img = rng.random((8, 8))
    w.add(img, img > 0.5, state_features(vel, q, 5.0, 2.9, 3.0, y), np.array([0.8, 0.6]),
          np.array([[3.0, 1.0, 0.2, 0.5, 0.0], [9.0, -2.0, 0.0, 0.4, 1.0]]), np.array([1.0, 10.0, y, 5.0]))
    files = w.write(tmp_path / ".s.tmp")
    m = load_manifest(tmp_path, 8, 2, create=True)
    m.commit("s", tmp_path / ".s.tmp", 1, files, {"scene": "s", "outcome": "success"})
    data = InMemorySamples(load_shards(m))
    d, b, st, lab, obs, _ = data.batch(np.array([0]), np.array([True]), torch.device("cpu"))
    mirrored = state_features(vel * [1, -1, 1], q * [1, -1, 1, -1], 5.0, 2.9, 3.0, -y)
    assert np.allclose(st[0].numpy(), mirrored, atol=1e-6)
    assert lab[0].tolist() == pytest.approx([0.8, -0.6])
    assert obs[0, :, 1].tolist() == pytest.approx([-1.0, 2.0])
    assert torch.equal(d[0, 0], torch.from_numpy(img.astype(np.float16).astype(np.float32)).flip(-1))


def test_that_a_first_seed_continues_a_collection_where_a_smaller_one_ended(tmp_path):
    from policy.collect import CollectConfig, make_jobs

    def scenes(n: int, first: int = 0) -> list[str]:
        return [j.scene for j in make_jobs(CollectConfig(out_dir=tmp_path, n_scenes=n, first_seed=first, repeats=1,
                                                                speeds_m_s=(5.0,)))]

    assert scenes(6, first=1) == scenes(9)[3:]  # one seed per cycle of the 3 kinds
    assert not set(scenes(3)) & set(scenes(6, first=1))
    r = subprocess.run([sys.executable, str(ROOT / "tools" / "collect"), "--out",
                        str(tmp_path / "d"), "--first-seed", "-1", "--scenes", "3"], capture_output=True, text=True)
    assert r.returncode == 2 and "first_seed is an index into the training seeds, >= 0; got -1" in r.stderr


def test_that_the_collection_summary_counts_the_experts_and_the_dagger_students_goals_apart():
    from policy.collect import CollectConfig, Job, summary_line

    cfg = CollectConfig(out_dir="d")
    expert = [cfg.job("static:1", 5.0, 0), cfg.job("forest:2", 5.0, 0)]
    student = [Job("static:1", 5.0, 0, dagger=True, round_id="7ec33d39"),
               Job("static:1", 5.0, 0, dagger=True, guarded=True, round_id="58551501")]
    shards = [{"name": j.name, "n": n, "outcome": o} for j, n, o in
              zip(expert + student, (30, 40, 12, 50), ("success", "collision", "collision", "success"))]
    assert summary_line(shards, "d") == ("4 flights (2 flown by the expert, 1 reached the goal; 2 by DAgger students, "
                                         "1 reached the goal), 132 samples in d")
    assert summary_line(shards[:2], "d") == "2 flights (2 flown by the expert, 1 reached the goal), 70 samples in d"
