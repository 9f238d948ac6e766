"""Many closed-loop flights in parallel over processes, resumable.

Each flight is a :class:`FlightSpec` (policy name + options, scene spec, speed, seed). A worker
process builds the scene from its spec (``sitl.world.scene_from_spec``) and the policy by name
(``policy.experts.make_policy``), flies it with :func:`policy.runner.fly` and returns one flat
result dict. The parent appends every result to a JSON-lines file the moment it arrives (one
object per line, flushed and fsynced), so an interrupted sweep, rerun with the same file, skips
the flights already recorded (key = policy + options + scene + speed + seed) and redoes none.
A truncated last line (killed mid-write) is ignored and that flight is flown again.

Result fields: ``key, policy, policy_kw, scene, speed_m_s, seed`` plus ``FlightResult.summary()``
(``outcome, nav_time_s, final_x_m, min_clearance_m, mean_acc_m_s2, max_acc_m_s2,
mean_plan_time_s, message, max_acc_xy_m_s2, max_acc_z_m_s2``; the acceleration is the
vehicle's, sampled once per decision) and ``sim_s`` (simulated seconds incl. take-off), ``wall_s``
(wall seconds of the flight in its worker), ``n_decisions``, ``record`` (Parquet path or null).
"""
from __future__ import annotations

import json
import math
import multiprocessing as mp
import os
import re
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

from tqdm import tqdm

__all__ = ["FlightSpec", "parse_option", "parse_policy", "SweepSummary", "run_sweep", "run_flight", "load_results", "wilson_interval", "success_cells", "cell_results",
           "policy_label"]


def _option_value(text: str) -> Any:
    """A KEY=VALUE option's value as tools/evaluate and tools/collect read it: a JSON number,
    true/false, or else the text itself."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def parse_option(text: str) -> tuple[str, Any]:
    """``KEY=VALUE`` -> (key, :func:`_option_value` of the value); ValueError when it is not one."""
    key, eq, value = text.partition("=")
    if not (key and eq and value):
        raise ValueError(f"{text!r} is not KEY=VALUE")
    return key, _option_value(value)


def parse_policy(text: str) -> tuple[str, tuple[tuple[str, Any], ...]]:
    """A policy as tools/evaluate's ``--policy`` names it -> (registry name, sorted keywords):
    ``PATH.onnx`` (an exported student: ``("student", (("model", absolute path),))``) or
    ``NAME[:PRESET][,KEY=VALUE...]`` (keywords of policy.experts.make_policy, e.g.
    ``sps:student_xy,w_continuity=0.3``). ValueError on an option that is not KEY=VALUE."""
    if text.endswith(".onnx"):
        return "student", (("model", str(Path(text).resolve())),)
    head, *options = text.split(",")
    name, _, preset = head.partition(":")
    kw = [("preset", preset)] if preset else []
    for opt in options:
        try:
            kw.append(parse_option(opt))
        except ValueError as e:
            raise ValueError(f"policy option {e} (in {text!r})") from None
    return name, tuple(sorted(kw))


def policy_label(policy: str, policy_kw: Mapping[str, Any]) -> str:
    """How tables and plots name a policy: a student by its model file's stem, an expert as
    ``name[:preset][,key=value...]`` (tools/evaluate's ``--policy`` syntax)."""
    kw = dict(policy_kw)
    if policy == "student" and "model" in kw:
        return Path(kw["model"]).stem
    preset = kw.pop("preset", None)
    return (f"{policy}:{preset}" if preset else policy) + "".join(f",{k}={v}" for k, v in sorted(kw.items()))


@dataclass(frozen=True)
class FlightSpec:
    policy: str
    scene: str  # "static:2000000", "forest:3" or a scene file
    speed_m_s: float
    seed: int = 0  # handed to the policy (random tie-breaks); experts here are deterministic
    policy_kw: tuple[tuple[str, Any], ...] = ()  # sorted (name, value) pairs for make_policy

    @property
    def key(self) -> str:
        kw = ",".join(f"{k}={v!r}" for k, v in sorted(self.policy_kw))
        return f"{self.policy}[{kw}]|{self.scene}|{self.speed_m_s:g}|{self.seed}"

    @property
    def label(self) -> str:
        return policy_label(self.policy, dict(self.policy_kw))


@dataclass
class SweepSummary:
    results: list[dict[str, Any]] = field(default_factory=list)  # every flight of the sweep, file order
    n_run: int = 0  # flown in this call
    n_skipped: int = 0  # already in the results file


def wilson_interval(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion (95 % by default); (0, 1) when n = 0."""
    if n < 0 or not 0 <= successes <= n:
        raise ValueError(f"need 0 <= successes <= n, got {successes}/{n}")
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    den = 1.0 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, mid - half), min(1.0, mid + half)


def cell_results(specs: Iterable[FlightSpec], results: Iterable[dict[str, Any]],
                 label: Callable[[FlightSpec], str] = lambda s: s.policy
                 ) -> dict[tuple[str, str, float], list[dict[str, Any]]]:
    """(label, scene kind, speed) -> the results of that cell, from specs and their results in
    the same order (``run_sweep(...).results``)."""
    cells: dict[tuple[str, str, float], list[dict[str, Any]]] = {}
    for spec, r in zip(specs, results):
        cells.setdefault((label(spec), spec.scene.split(":")[0], spec.speed_m_s), []).append(r)
    return cells


def success_cells(specs: Iterable[FlightSpec], results: Iterable[dict[str, Any]],
                  label: Callable[[FlightSpec], str] = lambda s: s.policy
                  ) -> dict[tuple[str, str, float], tuple[int, int, float, float]]:
    """(label, scene kind, speed) -> (successes, flights, Wilson low, high)."""
    out = {}
    for k, rs in cell_results(specs, results, label).items():
        ok = sum(r.get("outcome") == "success" for r in rs)
        out[k] = (ok, len(rs), *wilson_interval(ok, len(rs)))
    return out


def load_results(path: Path) -> list[dict[str, Any]]:
    """Every complete JSON line of a results file (a torn last line is dropped)."""
    path = Path(path)
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        line = line.strip()
        if not line:
            continue
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


_SAFE = re.compile(r"[^A-Za-z0-9_.=-]+")
_scene_cache: dict[str, Any] = {}


def run_flight(spec: FlightSpec, record_dir: str | None = None, flight_cfg: Any = None) -> dict[str, Any]:
    """Fly one spec in this process and return its result dict (see the module doc)."""
    from policy.experts import make_policy
    from policy.runner import FlightConfig, fly
    from sitl.world import scene_from_spec

    scene = _scene_cache.get(spec.scene)
    if scene is None:
        _scene_cache.clear()  # flights are grouped by scene; keep one
        scene = _scene_cache[spec.scene] = scene_from_spec(spec.scene)
    cfg = flight_cfg if flight_cfg is not None else FlightConfig()
    from dataclasses import replace

    cfg = replace(cfg, speed_m_s=float(spec.speed_m_s))
    if spec.policy == "student":  # an exported ONNX model: policy_kw = (("model", path),), see _student
        policy = _student(dict(spec.policy_kw), spec.seed)
    else:
        policy = make_policy(spec.policy, seed=spec.seed, **dict(spec.policy_kw))
    frames = None
    if getattr(policy, "needs_frames", False):  # a student, policy.reactive, view="depth": perception frames
        from perception.sensor_head import SensorHeadConfig
        from policy.frames import SensorFrames

        # a student's frames: its network input's size and its model's native camera (its contract);
        # anything else: the default sensor head
        head = {k: v for k, v in (("network_size_px", getattr(policy, "network_size_px", None)),
                                  ("camera", getattr(policy, "native_camera", None))) if v is not None}
        frames = SensorFrames(scene, SensorHeadConfig(**head),
                              depth_only=getattr(policy, "frames_depth_only", False))  # reactive, view="depth"
    t0 = time.perf_counter()
    res = fly(policy, scene, cfg, frame_source=frames)
    wall = time.perf_counter() - t0
    rec = res.record
    sim_s = float(rec["t_s"].iloc[-1]) + 1.0 / cfg.control_rate_hz if len(rec) else 0.0
    out: dict[str, Any] = {"key": spec.key, "policy": spec.policy, "policy_kw": dict(spec.policy_kw),
                           "scene": spec.scene, "speed_m_s": float(spec.speed_m_s), "seed": spec.seed}
    out.update(res.summary())
    out.update(sim_s=sim_s, wall_s=wall, n_decisions=len(rec), record=None)
    if hasattr(policy, "flight_summary"):  # policy.takeover.Takeover: the switch time and the shadow log
        out.update(policy.flight_summary())
    if record_dir is not None:
        path = Path(record_dir) / (_SAFE.sub("_", spec.key) + ".parquet")
        res.save_record(path)
        out["record"] = str(path)
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in out.items()}


def _student(kw: dict[str, Any], seed: int = 0) -> Any:
    """The policy of a student spec: ``model`` (ONNX path), and optionally
    ``takeover`` (an expert as :func:`parse_policy` reads it) with ``takeover_at_s`` (nav time of
    the switch; default never): the student flies with that expert in its shadow and hands over
    then (policy.takeover)."""
    from policy.runtime import OnnxPolicyRuntime
    from policy.student import StudentPolicy

    kw = dict(kw)
    policy: Any = StudentPolicy(OnnxPolicyRuntime(kw.pop("model")))
    if "takeover" in kw:
        from policy.experts import make_policy
        from policy.takeover import Takeover

        name, ekw = parse_policy(str(kw.pop("takeover")))
        policy = Takeover(policy, make_policy(name, seed=seed, **dict(ekw)), float(kw.pop("takeover_at_s", math.inf)))
    if kw:
        raise ValueError(f"unknown student option(s) {', '.join(sorted(kw))}; known: model, takeover, takeover_at_s")
    return policy


def _worker(args: tuple[dict[str, Any], str | None]) -> dict[str, Any]:
    spec_d, record_dir = args
    spec = FlightSpec(**{**spec_d, "policy_kw": tuple(tuple(x) for x in spec_d["policy_kw"])})
    try:
        return run_flight(spec, record_dir)
    except Exception as e:  # a broken spec ends that flight, not the sweep
        return {"key": spec.key, "policy": spec.policy, "policy_kw": dict(spec.policy_kw), "scene": spec.scene,
                "speed_m_s": float(spec.speed_m_s), "seed": spec.seed, "outcome": "error",
                "message": f"{type(e).__name__}: {e}"}


def _init_worker() -> None:
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")


def run_sweep(specs: Iterable[FlightSpec], results_path: Path, workers: int = 1, record_dir: Path | None = None,
              progress: bool = True, start_method: str = "spawn",
              on_result: Callable[[dict[str, Any]], None] | None = None) -> SweepSummary:
    """Fly every spec not yet in ``results_path``; append each result as it arrives.

    ``workers <= 1`` flies in this process (tests, debugging). ``on_result`` is called after each
    result has been written (a progress hook; an exception from it stops the sweep, which then
    resumes cleanly)."""
    results_path = Path(results_path)
    results_path.parent.mkdir(parents=True, exist_ok=True)
    specs = list(specs)
    keys = [s.key for s in specs]
    if len(set(keys)) != len(keys):
        raise ValueError("run_sweep: duplicate flight specs (same policy, options, scene, speed and seed)")
    done = {r["key"]: r for r in load_results(results_path) if "key" in r}
    todo = [s for s in specs if s.key not in done]
    summary = SweepSummary(n_skipped=len(specs) - len(todo))
    rdir = str(record_dir) if record_dir is not None else None
    if rdir is not None:
        Path(rdir).mkdir(parents=True, exist_ok=True)
    _repair_tail(results_path)
    args = [({**asdict(s), "policy_kw": [list(x) for x in s.policy_kw]}, rdir) for s in todo]
    bar = tqdm(total=len(todo), disable=not progress, desc="flights", unit="flight", smoothing=0.05)
    with results_path.open("a") as fh:
        def write(r: dict[str, Any]) -> None:
            fh.write(json.dumps(r) + "\n")
            fh.flush()
            os.fsync(fh.fileno())
            done[r["key"]] = r
            summary.n_run += 1
            bar.update(1)
            if on_result is not None:
                on_result(r)

        try:
            if workers <= 1 or len(todo) <= 1:
                for a in args:
                    write(_worker(a))
            else:
                ctx = mp.get_context(start_method)
                with ctx.Pool(min(workers, len(todo)), initializer=_init_worker) as pool:
                    for r in pool.imap_unordered(_worker, args, chunksize=1):
                        write(r)
        finally:
            bar.close()
    summary.results = [done[k] for k in keys if k in done]
    return summary


def _repair_tail(path: Path) -> None:
    """Make sure appends start on a fresh line after a torn write."""
    if path.exists() and path.stat().st_size > 0:
        with path.open("rb+") as fh:
            fh.seek(-1, os.SEEK_END)
            if fh.read(1) != b"\n":
                fh.write(b"\n")
