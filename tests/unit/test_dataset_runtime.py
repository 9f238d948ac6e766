"""Dataset integrity and the onnxruntime wrapper's contract (errors, no torch)."""
from __future__ import annotations

import logging
import subprocess
import sys

import numpy as np
import pytest

from policy.dataset import DatasetError, ShardWriter, load_manifest, load_shards
from policy.export import export_onnx
from policy.model import StudentConfig, StudentNet
from policy.runtime import InputError, ModelFileError, OnnxPolicyRuntime
from tests.conftest import ROOT


def _shard(root, name, n=5, size=8):
    m = load_manifest(root, size, 2, create=True)
    w = ShardWriter(size, 2)
    rng = np.random.default_rng(len(name))
    for _ in range(n):
        w.add(rng.random((size, size)), rng.random((size, size)) > 0.5, rng.random(9), np.array([1.0, 0.0]),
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
        ShardWriter(8, 2).add(np.zeros((4, 4)), np.zeros((8, 8)), np.zeros(9), np.zeros(2), np.zeros((2, 5)), np.zeros(4))
    with pytest.raises(DatasetError, match="no manifest.json"):
        load_manifest(tmp_path / "nothing")


@pytest.fixture(scope="module")
def onnx_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("onnx") / "m.onnx"
    return export_onnx(StudentNet(StudentConfig(variant="depth_only", image_size_px=32)), path)


def test_that_the_runtime_refuses_bad_inputs_and_files_clearly(onnx_file, tmp_path):
    rt = OnnxPolicyRuntime(onnx_file)
    assert rt.variant == "depth_only" and rt.image_size_px == 32
    d = np.zeros((3, 32, 32), np.float32)
    s = np.zeros(9, np.float32)
    u = rt.predict(d, d, s)
    assert u.shape == (2,) and np.hypot(*u) == pytest.approx(1.0, abs=1e-5)
    with pytest.raises(InputError, match=r"depth must have shape \(B, 3, 32, 32\)"):
        rt.predict(np.zeros((3, 64, 64), np.float32), d, s)
    with pytest.raises(InputError, match="float32"):
        rt.predict(d.astype(np.float64), d, s)
    with pytest.raises(InputError, match="NaN"):
        rt.predict(d, d, np.full(9, np.nan, np.float32))
    with pytest.raises(ModelFileError, match="expected 'fusion'"):
        OnnxPolicyRuntime(onnx_file, expected_variant="fusion")
    with pytest.raises(ModelFileError, match="not found"):
        OnnxPolicyRuntime(tmp_path / "missing.onnx")
    (tmp_path / "junk.onnx").write_bytes(b"not a model")
    with pytest.raises(ModelFileError, match="not a loadable ONNX model"):
        OnnxPolicyRuntime(tmp_path / "junk.onnx")


def test_that_the_runtime_imports_without_torch():
    code = "import sys, policy.runtime, policy.features; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"
