# Sourced by the tools/ scripts: create or reuse .venv at the repo root from the pinned locks.
# Each lock is installed once per content hash (stamp files in .venv/), so re-runs cost nothing.
# requirements-gcs.lock (MAVProxy) is installed with --no-deps (see its header).
# FUSIONFLY_EXTRAS="train" also installs requirements-train.lock (torch, torchvision, onnx).
set -e
_ff_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
_ff_venv="$_ff_root/.venv"
_ff_locks=(requirements.lock requirements-gcs.lock)
if [[ " ${FUSIONFLY_EXTRAS:-} " == *" train "* ]]; then _ff_locks+=(requirements-train.lock); fi
if [[ ! -x "$_ff_venv/bin/python" ]]; then
  echo "fusionfly: creating $_ff_venv" >&2
  python3 -m venv "$_ff_venv"
  "$_ff_venv/bin/python" -m pip install -q --upgrade pip >&2
fi
for _ff_lock in "${_ff_locks[@]}"; do
  _ff_stamp="$_ff_venv/.stamp.$_ff_lock.$(sha256sum "$_ff_root/$_ff_lock" | cut -c1-16)"
  if [[ ! -f "$_ff_stamp" ]]; then
    echo "fusionfly: installing $_ff_lock into .venv (first run takes a few minutes)" >&2
    _ff_flags=()
    [[ "$_ff_lock" == requirements-gcs.lock ]] && _ff_flags=(--no-deps)  # see the lock's header
    "$_ff_venv/bin/python" -m pip install -q "${_ff_flags[@]}" -r "$_ff_root/$_ff_lock" >&2
    rm -f "$_ff_venv/.stamp.$_ff_lock."*
    touch "$_ff_stamp"
  fi
done
# The repo root on sys.path through a .pth file: an editable install without build tools.
"$_ff_venv/bin/python" -c "import site,sys; open(site.getsitepackages()[0]+'/fusionfly-src.pth','w').write(sys.argv[1]+'\n')" "$_ff_root"
unset _ff_locks _ff_lock _ff_stamp _ff_flags
