"""Imported first by every Python tool in tools/: run it inside the project's .venv.

If the interpreter is not .venv's, create/refresh .venv from the pinned locks (tools/venv.sh,
with the extras the tool names) and re-execute the tool there. Also puts the repo root on
sys.path so ``import sitl`` works from any working directory.
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
VENV_PY = ROOT / ".venv" / "bin" / "python"


def ensure_venv(extras: str = "") -> None:
    if Path(sys.prefix).resolve() != (ROOT / ".venv").resolve():
        env = dict(os.environ, FUSIONFLY_EXTRAS=extras)
        subprocess.run(["bash", "-c", f'set -e; source "{ROOT}/tools/venv.sh"'], check=True, env=env)
        os.execv(str(VENV_PY), [str(VENV_PY), *sys.argv])
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
