"""tools/view_frames: PNG strips of depth / grayscale / BEM for a flight line or a flight record."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

TOOL = Path(__file__).resolve().parents[2] / "tools" / "view_frames"


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(TOOL), *args], capture_output=True, text=True, timeout=120)


def test_that_view_frames_writes_depth_gray_bem_panels_for_a_line(tmp_path):
    r = _run("--scene", "static:5", "--out", str(tmp_path), "--line", "1,3", "--duration", "0.4", "--every", "4", "--rows", "2")
    assert r.returncode == 0, r.stderr
    windows = sorted(tmp_path.glob("window_*.png"))
    assert [p.name for p in windows] == ["window_0004.png", "window_0008.png", "window_0012.png"]
    img = cv2.imread(str(windows[-1]), cv2.IMREAD_GRAYSCALE)
    assert img.shape == (240, 3 * 320 + 8)
    bem = img[20:, -320:]
    assert set(np.unique(bem).tolist()) <= {0, 255} and bem.any()  # ego-motion made events
    assert len(list(tmp_path.glob("strip_*.png"))) == 2 and (tmp_path / "network_input.png").exists()


def test_that_view_frames_follows_a_flight_record_and_rejects_a_bad_one(tmp_path):
    t = np.arange(0, 0.3, 1 / 30)
    rec = pd.DataFrame({"t_s": t, "x_m": 3 + 8 * t, "y_m": 0.0, "z_m": -2.0, "qw": 1.0, "qx": 0.0, "qy": 0.0, "qz": 0.0,
                        "vx_m_s": 8.0, "vy_m_s": 0.0, "vz_m_s": 0.0})
    rec.to_parquet(tmp_path / "flight.parquet", index=False)
    r = _run("--scene", "forest:5", "--out", str(tmp_path / "o"), "--record", str(tmp_path / "flight.parquet"), "--every", "2")
    assert r.returncode == 0, r.stderr
    assert len(list((tmp_path / "o").glob("window_*.png"))) == 4
    rec.drop(columns=["qw"]).to_csv(tmp_path / "bad.csv", index=False)
    r = _run("--scene", "forest:5", "--out", str(tmp_path / "o2"), "--record", str(tmp_path / "bad.csv"))
    assert r.returncode == 2 and "lacks the columns ['qw']" in r.stderr
