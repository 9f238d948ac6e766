"""Test-time averaging of students (policy.ensemble): symmetry, the averaging rule, export, errors."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from policy.ensemble import StudentEnsemble
from policy.features import MIRROR_SIGNS, STATE_DIM
from policy.model import StudentConfig, StudentNet

S = 64
ROOT = Path(__file__).resolve().parents[2]


def _net(seed: int, **kw) -> StudentNet:
    torch.manual_seed(seed)
    return StudentNet(StudentConfig(image_size_px=S, backbone="small_cnn", **{"head": "bins", **kw})).eval()


def _inputs(b: int = 4, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(b, 3, S, S, generator=g), (torch.rand(b, 3, S, S, generator=g) > 0.8).float(),
            torch.randn(b, STATE_DIM, generator=g))


def _mirrored(depth, bem, state):
    return depth.flip(-1), bem.flip(-1), state * torch.from_numpy(MIRROR_SIGNS[:STATE_DIM])


@pytest.mark.parametrize("head", ["bins", "regression", "clearance"])
def test_that_the_mirror_average_is_exactly_left_right_symmetric_and_a_lone_student_is_not(head):
    nets = [_net(0, head=head), _net(1, head=head)]
    x = _inputs()
    with torch.no_grad():
        ens = StudentEnsemble(nets, mirror=True)
        out, out_m = ens(*x), ens(*_mirrored(*x))
        lone, lone_m = nets[0](*x), nets[0](*_mirrored(*x))
    # the mirror image's command is this command with vy negated, to float precision
    torch.testing.assert_close(out_m, out * torch.tensor([1.0, -1.0]), atol=2e-6, rtol=0)
    assert torch.allclose(out.norm(dim=1), torch.ones(len(out)), atol=1e-5)
    # an untrained student is not symmetric by itself, so the equality above is the averaging's doing
    if head == "clearance":  # its decision can be symmetric by chance (the score's own terms are); its clearances are not
        from policy.clearance import mirror_candidates

        with torch.no_grad():
            c, c_m = (nets[0].clearances(nets[0].head_output(*xx)) for xx in (x, _mirrored(*x)))
        assert (mirror_candidates(c_m, nets[0].cfg.cand_per_side) - c).abs().max() > 1e-3
    else:
        assert (lone_m - lone * torch.tensor([1.0, -1.0])).abs().max() > 1e-3


def test_that_the_ensemble_decodes_the_mean_of_its_members_heading_probabilities():
    nets = [_net(0), _net(1), _net(2)]
    x = _inputs()
    with torch.no_grad():
        p = torch.stack([torch.softmax(n.head_output(*x), dim=1) for n in nets]).mean(0)  # (B, 23)
        want = nets[0].decode_bins(torch.log(p))
        got = StudentEnsemble(nets)(*x)
        alone = StudentEnsemble(nets[:1])(*x)
        torch.testing.assert_close(got, want, atol=1e-6, rtol=0)
        torch.testing.assert_close(alone, nets[0](*x), atol=1e-6, rtol=0)  # one member, no mirror: that student
        # the mode is one of the headings: never the mean of a left and a right dodge
        heading = torch.atan2(got[:, 1], got[:, 0])
        k = p.argmax(dim=1)
        a = nets[0].bin_angles
        assert torch.all(heading >= a[(k - 1).clamp(min=0)] - 1e-6) and torch.all(heading <= a[(k + 1).clamp(max=22)] + 1e-6)


def test_that_members_that_read_their_inputs_differently_are_refused():
    with pytest.raises(ValueError, match="image_size_px"):
        StudentEnsemble([_net(0), StudentNet(StudentConfig(image_size_px=96, backbone="small_cnn", head="bins"))])
    with pytest.raises(ValueError, match="head"):
        StudentEnsemble([_net(0), _net(1, head="regression")])
    with pytest.raises(ValueError, match="n_bins"):
        StudentEnsemble([_net(0), _net(1, n_bins=21)])
    with pytest.raises(ValueError, match="at least one"):
        StudentEnsemble([])
    # variants may differ: the model says which
    assert StudentEnsemble([_net(0), _net(1, variant="depth_only")]).variant == "fusion+depth_only"


def test_that_tools_export_writes_an_ensemble_with_its_mirror_that_the_runtime_flies_with_parity(tmp_path):
    from policy.runtime import OnnxPolicyRuntime

    for i, variant in enumerate(("fusion", "depth2event")):
        n = _net(i, variant=variant)
        torch.save({"model": n.state_dict(), "model_config": n.cfg.to_dict()}, tmp_path / f"{variant}.pt")
    out = tmp_path / "ens.onnx"
    r = subprocess.run([sys.executable, str(ROOT / "tools" / "export"), "--checkpoint", str(tmp_path / "fusion.pt"),
                        "--checkpoint", str(tmp_path / "depth2event.pt"), "--mirror", "--out", str(out)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    parity = float(r.stdout.split("max |torch - onnxruntime| = ")[1].split()[0])
    assert parity <= 1e-4
    assert "2 students, with their mirror images" in r.stdout
    rt = OnnxPolicyRuntime(out, expected_variant="fusion+depth2event")
    meta = rt.session.get_modelmeta().custom_metadata_map
    assert json.loads(meta["fusionfly.mirror"]) is True
    assert len(json.loads(meta["fusionfly.model_config"])["ensemble_members"]) == 2
    rng = np.random.default_rng(0)
    d, b = rng.random((3, S, S), dtype=np.float32), (rng.random((3, S, S)) > 0.8).astype(np.float32)
    st = rng.normal(0, 0.5, STATE_DIM).astype(np.float32)
    u = rt.predict(d, b, st)
    u_m = rt.predict(np.ascontiguousarray(d[..., ::-1]), np.ascontiguousarray(b[..., ::-1]), st * MIRROR_SIGNS[:STATE_DIM])
    np.testing.assert_allclose(u_m, u * np.array([1.0, -1.0], np.float32), atol=1e-5)
    # a bad member is a clear error, and nothing is written
    bad = tmp_path / "bad.onnx"
    r = subprocess.run([sys.executable, str(ROOT / "tools" / "export"), "--checkpoint", str(tmp_path / "fusion.pt"),
                        "--checkpoint", str(tmp_path / "missing.pt"), "--out", str(bad)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "missing.pt" in r.stderr and not bad.exists()
    # the students of an ensemble see one camera (the one in the contract): a member trained on
    # another is refused, by name; the checkpoints above name none, LEGACY_CAMERA (320 x 240)
    from policy.camera_contract import camera_record

    ck = torch.load(tmp_path / "depth2event.pt", weights_only=False)
    torch.save({**ck, "camera": camera_record({"width_px": 224, "height_px": 224, "vfov_deg": 70.0})}, tmp_path / "sq.pt")
    r = subprocess.run([sys.executable, str(ROOT / "tools" / "export"), "--checkpoint", str(tmp_path / "fusion.pt"),
                        "--checkpoint", str(tmp_path / "sq.pt"), "--out", str(bad)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and not bad.exists(), r.stderr
    assert "trained on different cameras" in r.stderr and "fusion.pt: 320x240, 70 deg" in r.stderr and "sq.pt: 224x224" in r.stderr
    # alone, its checkpoint's camera is its model's
    sq = tmp_path / "sq.onnx"
    r = subprocess.run([sys.executable, str(ROOT / "tools" / "export"), "--checkpoint", str(tmp_path / "sq.pt"), "--out", str(sq)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and "from a 224x224 camera" in r.stdout, r.stderr
    assert OnnxPolicyRuntime(sq).camera == camera_record({"width_px": 224, "height_px": 224, "vfov_deg": 70.0})


def test_that_an_export_failing_its_parity_check_leaves_the_model_already_at_out_as_it_was(tmp_path):
    import importlib.machinery
    import importlib.util

    loader = importlib.machinery.SourceFileLoader("export_tool", str(ROOT / "tools" / "export"))
    tool = importlib.util.module_from_spec(importlib.util.spec_from_loader("export_tool", loader))
    loader.exec_module(tool)
    n = _net(0)
    torch.save({"model": n.state_dict(), "model_config": n.cfg.to_dict()}, tmp_path / "a.pt")
    out = tmp_path / "model.onnx"
    assert tool.main([tmp_path / "a.pt"], out, None) == 0
    good = out.read_bytes()
    # the same export against a tolerance no parity can meet: refused, the file and folder untouched
    assert tool.main([tmp_path / "a.pt"], out, None, mirror=True, tolerance=-1.0) == 1
    assert out.read_bytes() == good
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.pt", "model.onnx"]
    # and with a tolerance it meets, the new graph (here: with the mirror) replaces it
    assert tool.main([tmp_path / "a.pt"], out, None, mirror=True) == 0
    assert out.read_bytes() != good


def test_that_a_model_with_nan_outputs_or_an_export_that_raises_leaves_the_folder_as_it_was(tmp_path, monkeypatch):
    import importlib.machinery
    import importlib.util

    import policy.export as export

    loader = importlib.machinery.SourceFileLoader("export_tool", str(ROOT / "tools" / "export"))
    tool = importlib.util.module_from_spec(importlib.util.spec_from_loader("export_tool", loader))
    loader.exec_module(tool)
    n = _net(0)
    torch.save({"model": n.state_dict(), "model_config": n.cfg.to_dict()}, tmp_path / "a.pt")
    with torch.no_grad():
        n.head[-1].weight.fill_(float("nan"))  # a diverged run: every output NaN, in torch and in onnxruntime
    torch.save({"model": n.state_dict(), "model_config": n.cfg.to_dict()}, tmp_path / "nan.pt")
    out = tmp_path / "model.onnx"
    assert tool.main([tmp_path / "a.pt"], out, None) == 0
    good = out.read_bytes()
    assert tool.main([tmp_path / "nan.pt"], out, None) == 1  # NaN parity is not within the tolerance
    assert out.read_bytes() == good

    def broken(model, args, tmp):
        tmp.write_bytes(b"partial")
        raise RuntimeError("exporter failed")

    monkeypatch.setattr(export, "_export", broken)
    with pytest.raises(RuntimeError, match="exporter failed"):
        export.export_onnx(_net(1), out)
    assert out.read_bytes() == good
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.pt", "model.onnx", "nan.pt"]
