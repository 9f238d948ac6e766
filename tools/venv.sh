# Sourced by the tools/ scripts: create or reuse .venv at the repo root from the pinned locks.
set -e
# Re-installs only when requirements*.lock or pyproject.toml changed (stamp in .venv/).
# FUSIONFLY_EXTRAS="train" also installs requirements-train.lock (torch, torchvision, onnx).
_ff_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
_ff_venv="$_ff_root/.venv"
_ff_locks=("$_ff_root/requirements.lock")
if [[ " ${FUSIONFLY_EXTRAS:-} " == *" train "* ]]; then _ff_locks+=("$_ff_root/requirements-train.lock"); fi
_ff_stamp="$(cat "${_ff_locks[@]}" "$_ff_root/pyproject.toml" | sha256sum | cut -c1-16)"
if [[ ! -x "$_ff_venv/bin/python" ]]; then
  echo "fusionfly: creating $_ff_venv" >&2
  python3 -m venv "$_ff_venv"
fi
if [[ ! -f "$_ff_venv/.stamp-$_ff_stamp" ]]; then
  echo "fusionfly: installing pinned dependencies into .venv (first run takes a few minutes)" >&2
  "$_ff_venv/bin/python" -m pip install -q --upgrade pip >&2
  for _ff_lock in "${_ff_locks[@]}"; do
    "$_ff_venv/bin/python" -m pip install -q -r "$_ff_lock" >&2
  done
  # The repo root on sys.path through a .pth file: an editable install without build tools.
  "$_ff_venv/bin/python" -c "import site,sys; open(site.getsitepackages()[0]+'/fusionfly-src.pth','w').write(sys.argv[1]+'\n')" "$_ff_root"
  rm -f "$_ff_venv"/.stamp-*
  touch "$_ff_venv/.stamp-$_ff_stamp"
fi
unset _ff_locks _ff_lock _ff_stamp
