"""tools/make_scenes: seed ranges to files, clear errors on bad arguments."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from sitl.world import TEST_SEEDS, generate_scene, load_scene

TOOL = Path(__file__).resolve().parents[2] / "tools" / "make_scenes"


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(TOOL), *args], capture_output=True, text=True, timeout=60)


def test_that_make_scenes_writes_the_split_seed_range(tmp_path):
    r = _run("--kind", "forest", "--split", "test", "--count", "3", "--first", "2", "--out-dir", str(tmp_path / "o"))
    assert r.returncode == 0, r.stderr
    seeds = [TEST_SEEDS.start + i for i in (2, 3, 4)]
    manifest = json.loads((tmp_path / "o" / "manifest.json").read_text())
    assert manifest["files"] == [f"forest_{s}.json" for s in seeds]
    for s in seeds:
        assert load_scene(tmp_path / "o" / f"forest_{s}.json") == generate_scene("forest", s)


def test_that_make_scenes_rejects_bad_arguments(tmp_path):
    r = _run("--kind", "lake", "--split", "test", "--count", "3", "--out-dir", str(tmp_path))
    assert r.returncode == 2 and "invalid choice: 'lake'" in r.stderr
    r = _run("--kind", "static", "--split", "test", "--count", "0", "--out-dir", str(tmp_path))
    assert r.returncode == 2 and "--count must be >= 1" in r.stderr
    r = _run("--kind", "static", "--split", "train", "--count", "5", "--first", "999998", "--out-dir", str(tmp_path))
    assert r.returncode == 2 and "cannot take 5" in r.stderr
    (tmp_path / "file").write_text("x")
    r = _run("--kind", "static", "--split", "train", "--count", "1", "--out-dir", str(tmp_path / "file"))
    assert r.returncode == 2 and "not a directory" in r.stderr
