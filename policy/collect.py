"""Expert demonstrations with perception on: one shard per flight (``policy.dataset`` layout).

Jobs: scenes from the TRAIN seed range across the three kinds × the four speeds × repeats.
The paper's default is 1000 trajectories from 50 training scenes: 50 scenes × 4 speeds × 5
repeats. Repeats differ by DART-style action noise (decision): the expert labels every state
with its clean command, while the executed command carries seeded Gaussian noise
(``noise_frac`` × v_set per horizontal axis), so the data covers the off-nominal states a
student visits. Repeat 0 is noise free. Workers write shard folders; the main process commits
them to the manifest, so an interrupted collection resumes by skipping committed shards.

DAgger (option, ``dagger_model``): the exported student flies (its commands are executed) while
the expert labels every state it visits; the shards join the same dataset under their own names
(``..._dagger-ID``). One call is one DAgger round: collect, train on the aggregate, export, repeat.
With ``dagger_guard_m`` the expert also intervenes where the student's heading is blocked
(CollectConfig; shards ``..._dagger-ID_guard`` record ``guard_m`` and their ``interventions``).

The round's ID (``CollectConfig.dagger_round``, session 18) is the first 8 hex digits of the
SHA-256 of the DAgger model's bytes and the guard margin, so a second round with a new model
or margin into the same dataset adds its own shards, and rerunning a round resumes it. Before
session 18 the names were ``..._dagger`` and ``..._dagger_guard`` for every round, so a new
round into the same folder skipped every flight that an earlier one had flown.

The labelling expert flies in the student's action space (decision, session 5): the student
outputs a unit *xy* velocity and the altitude is held, so by default
(``CollectConfig.expert_directions = "xy"``) the expert is SPS preset ``student_xy``:
left/right only, course altitude held, a 1.3 rad cone. An expert that dodges a sphere by
climbing over it gives an xy label of "straight on" in front of that sphere, which the student,
who cannot climb, cannot use: sessions 1-4 collected such labels from the 3-D grid expert.
``"paper"`` keeps the expert's own 3-D sampling (default SPS, not the paper-literal SPS preset;
the only choice for ``grid`` and ``vitfly``, which have no xy mode).
"""
from __future__ import annotations

import hashlib
import math
import multiprocessing as mp
import os
import zlib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from perception.sensor_head import SensorHeadConfig
from policy.dataset import Manifest, ShardWriter, load_manifest
from policy.features import state_features
from policy.frames import SensorFrames
from policy.interface import Command, Observation
from policy.runner import FlightConfig, fly
from policy.takeover import heading_clearance

__all__ = ["CollectConfig", "Job", "make_jobs", "collect", "nearest_obstacles"]

SPEEDS_M_S = (5.0, 9.0, 13.0, 17.0)
KINDS = ("static", "mixed", "forest")


@dataclass(frozen=True)
class CollectConfig:
    out_dir: Path
    n_scenes: int = 50
    repeats: int = 5
    speeds_m_s: tuple[float, ...] = SPEEDS_M_S
    kinds: tuple[str, ...] = KINDS
    image_size_px: int = 224
    k_obstacles: int = 8
    expert: str = "sps"
    expert_directions: str = "xy"  # "xy": the labels live in the student's xy action space (docstring)
    noise_frac: float = 0.15
    first_seed: int = 0
    workers: int = max(1, (os.cpu_count() or 1))
    dagger_model: Path | None = None  # an exported student that drives while the expert labels
    # with dagger_model: the expert's own command is flown instead of the student's at every
    # decision where the expert's path check gives the student's heading a clearance <= this
    # (m; policy.takeover.heading_clearance), so a flight goes on past the student's mistakes
    # and its later states are labelled too (an intervention round, as in HG-DAgger; not in the
    # paper). None: the student flies every decision (plain DAgger). Shards: ``..._dagger_guard``.
    dagger_guard_m: float | None = None
    # more keywords of policy.experts.make_policy for the labeller, sorted (name, value) pairs,
    # e.g. (("view", "camera"),): the view-limited expert (policy.experts.visible)
    expert_options: tuple[tuple[str, Any], ...] = ()
    sensor: SensorHeadConfig = field(default_factory=SensorHeadConfig)

    def __post_init__(self) -> None:
        if self.n_scenes < 1 or self.repeats < 1 or not self.speeds_m_s:
            raise ValueError("need at least one scene, repeat and speed")
        if self.first_seed < 0:
            raise ValueError(f"first_seed is an index into the training seeds, >= 0; got {self.first_seed}")
        if self.expert_directions not in ("xy", "paper"):
            raise ValueError(f"expert_directions must be 'xy' or 'paper', got {self.expert_directions!r}")
        if self.dagger_guard_m is not None and (self.dagger_model is None or not math.isfinite(self.dagger_guard_m)):
            raise ValueError(f"dagger_guard_m needs a dagger_model (the student the expert guards) and a finite "
                             f"value, got {self.dagger_guard_m!r}")
        if self.expert_directions == "xy" and self.expert != "sps":
            raise ValueError(f"expert {self.expert!r} has no xy-only mode; use expert_directions='paper' "
                             "(--expert-directions paper) or the sps expert")

    def dagger_round(self) -> str:
        """The DAgger round's ID in shard names ("" without a DAgger model): the first 8 hex
        digits of SHA-256 over the model's bytes and the guard margin (module docstring)."""
        if self.dagger_model is None:
            return ""
        try:
            data = Path(self.dagger_model).read_bytes()
        except OSError as e:
            raise ValueError(f"DAgger model {self.dagger_model}: {e.strerror or e}") from None
        return hashlib.sha256(data + repr(self.dagger_guard_m).encode()).hexdigest()[:8]

    def job(self, scene: str, speed_m_s: float, repeat: int, round_id: str | None = None) -> "Job":
        """One flight of this collection (a DAgger one when it has a DAgger model); ``round_id``:
        :meth:`dagger_round` when the caller has it (it hashes the model file)."""
        rid = self.dagger_round() if round_id is None else round_id
        return Job(scene, speed_m_s, repeat, dagger=self.dagger_model is not None,
                   guarded=self.dagger_guard_m is not None, round_id=rid)

    def make_expert(self):
        from policy.experts import make_policy

        kw = dict(self.expert_options)
        if "view" in kw:  # a view-limited labeller sees the sensor's frames, not the default camera's
            kw["camera"] = self.sensor.camera
        if self.expert == "sps":
            return make_policy("sps", preset="student_xy", **kw) if self.expert_directions == "xy" else make_policy("sps", **kw)
        return make_policy(self.expert, **kw)

    def labeller(self) -> dict[str, Any]:
        """Who labels this collection, as each shard records it (one dataset, one labeller).
        The 3-D SPS labeller also records its sphere's look-ahead, whose default changed from 1 s
        to 2.5 s in session 15 (the xy labeller, ``student_xy``, kept 1 s), so that a dataset of
        the old labels is not extended with new ones."""
        out = {"policy": self.expert, "expert_directions": self.expert_directions,
               "expert_options": {k: v for k, v in self.expert_options}}
        if self.expert == "sps" and self.expert_directions == "paper":
            from policy.experts import config_options, sps_config

            out["sps_radius_time_s"] = sps_config(**config_options("sps", dict(self.expert_options))).radius_time_s
        return out


@dataclass(frozen=True)
class Job:
    scene: str
    speed_m_s: float
    repeat: int

    dagger: bool = False
    guarded: bool = False  # a DAgger flight with the expert's interventions (CollectConfig.dagger_guard_m)
    round_id: str = ""  # CollectConfig.dagger_round() of a DAgger job's collection

    @property
    def name(self) -> str:
        dagger = ("_dagger" + (f"-{self.round_id}" if self.round_id else "")) if self.dagger else ""
        return f"{self.scene.replace(':', '-')}_v{self.speed_m_s:g}_r{self.repeat}" + dagger + ("_guard" if self.guarded else "")


def summary_line(shards: list[dict[str, Any]], out_dir: str | Path) -> str:
    """The dataset in one line: its flights, who flew them and how many reached the goal. A DAgger
    flight (``_dagger`` in the shard's name, policy.collect.Job.name) is flown by the student."""
    n = sum(s["n"] for s in shards)
    dagger = [s for s in shards if "_dagger" in s["name"]]
    expert = [s for s in shards if "_dagger" not in s["name"]]

    def ok(group: list[dict]) -> int:
        return sum(s["outcome"] == "success" for s in group)

    line = f"{len(shards)} flights ({len(expert)} flown by the expert, {ok(expert)} reached the goal"
    if dagger:
        line += f"; {len(dagger)} by DAgger students, {ok(dagger)} reached the goal"
    return line + f"), {n} samples in {out_dir}"


def make_jobs(cfg: CollectConfig, round_id: str | None = None) -> list[Job]:
    """The collection's jobs; ``round_id``: ``cfg.dagger_round()`` when the caller has it (it
    hashes the model file), else computed here."""
    from sitl.world import seeds_for_split

    k = len(cfg.kinds)
    seeds = seeds_for_split("train", -(-cfg.n_scenes // k), first=cfg.first_seed)  # one seed per kind cycle
    rid = cfg.dagger_round() if round_id is None else round_id
    return [cfg.job(f"{cfg.kinds[i % k]}:{seeds[i // k]}", v, r, rid)
            for i in range(cfg.n_scenes) for v in cfg.speeds_m_s for r in range(cfg.repeats)]


def nearest_obstacles(scene, pos_ned_m, t_s: float, k: int) -> np.ndarray:
    """(k, 5) [dx, dy, dz, r, kind] of the k obstacles with the smallest surface distance."""
    snap = scene.obstacles_at(t_s)
    p = np.asarray(pos_ned_m)
    rows = []
    if len(snap.sphere_radii_m):
        d = snap.sphere_centers_ned_m - p
        rows.append(np.column_stack([d, snap.sphere_radii_m, np.zeros(len(d))]))
    if len(snap.cylinder_radii_m):
        dxy = snap.cylinder_centers_xy_m - p[:2]
        rows.append(np.column_stack([dxy, np.zeros(len(dxy)), snap.cylinder_radii_m, np.ones(len(dxy))]))
    out = np.zeros((k, 5), np.float32)
    out[:, 0] = 1000.0  # padding: far away, radius 0
    if rows:
        allr = np.concatenate(rows)
        dist = np.where(allr[:, 4] > 0.5, np.hypot(allr[:, 0], allr[:, 1]), np.linalg.norm(allr[:, :3], axis=1)) - allr[:, 3]
        idx = np.argsort(dist)[:k]
        out[: len(idx)] = allr[idx]
    return out


class _Recorder:
    """Wraps the expert: records (frame, state, clean label, obstacles), executes a noisy command,
    or, with a ``driver`` (DAgger), executes the driver's command instead."""

    def __init__(self, expert, scene, writer: ShardWriter, noise_m_s: float, rng: np.random.Generator, k: int,
                 driver=None, guard_m: float | None = None) -> None:
        self.expert, self.scene, self.writer, self.noise, self.rng, self.k = expert, scene, writer, noise_m_s, rng, k
        self.driver, self.guard_m = driver, guard_m
        self.interventions = 0  # decisions the expert flew instead of the driver (guard_m)
        self.name = f"recorder({expert.name})"

    def reset(self, scene, v_set_m_s: float) -> None:
        self.expert.reset(scene, v_set_m_s)
        if self.driver is not None:
            self.driver.reset(scene, v_set_m_s)

    def _candidates(self) -> np.ndarray | None:
        """The labeller's piece clearances (C, J) of the decision just made, where it has them
        (SPS and the grid, with or without a view); the clearance head's target (policy.model)."""
        ev = getattr(self.expert, "last", None)
        pieces = getattr(ev, "piece_clearance_m", None)
        return None if pieces is None else np.asarray(pieces, np.float32)

    def act(self, obs: Observation) -> Command:
        cmd = self.expert.act(obs)
        st = obs.state
        vx, vy = cmd.vel_ned_m_s[0], cmd.vel_ned_m_s[1]
        n = math.hypot(vx, vy)
        label = np.array([vx / n, vy / n] if n > 1e-6 else [1.0, 0.0], np.float32)
        f = obs.frame
        self.writer.add(
            f.net_depth[0], f.net_bem[0],
            state_features(st.vel_ned_m_s, st.q_frd_to_ned, obs.v_set_m_s, -st.pos_ned_m[2], obs.hold_alt_m, st.pos_ned_m[1]),
            label, nearest_obstacles(self.scene, st.pos_ned_m, obs.t_s, self.k),
            np.array([obs.t_s, st.pos_ned_m[0], st.pos_ned_m[1], obs.v_set_m_s], np.float32),
            cand=self._candidates(),
        )
        if self.driver is not None:
            mine = self.driver.act(obs)
            if self.guard_m is not None:
                if heading_clearance(self.expert, obs, mine)[0] <= self.guard_m:
                    self.interventions += 1
                    return cmd
            return mine
        if self.noise > 0:
            e = self.rng.normal(0.0, self.noise, 2)
            cmd = replace(cmd, vel_ned_m_s=(vx + e[0], vy + e[1], cmd.vel_ned_m_s[2]))
        return cmd


def _run_job(args: tuple[CollectConfig, Job]) -> tuple[Job, str, int, dict, str, dict]:
    cfg, job = args
    from sitl.world import scene_from_spec

    scene = scene_from_spec(job.scene)
    rng = np.random.default_rng(zlib.crc32(job.name.encode()))  # stable across processes and runs
    writer = ShardWriter(cfg.image_size_px, cfg.k_obstacles)
    noise = 0.0 if job.repeat == 0 else cfg.noise_frac * job.speed_m_s
    sensor = replace(cfg.sensor, network_size_px=cfg.image_size_px)
    driver = None
    if cfg.dagger_model is not None:
        from policy.runtime import OnnxPolicyRuntime
        from policy.student import StudentPolicy

        driver = StudentPolicy(OnnxPolicyRuntime(cfg.dagger_model))  # collect() checked its size and camera
    rec = _Recorder(cfg.make_expert(), scene, writer, noise, rng, cfg.k_obstacles, driver=driver,
                    guard_m=cfg.dagger_guard_m if job.guarded else None)
    result = fly(rec, scene, FlightConfig(speed_m_s=job.speed_m_s), frame_source=SensorFrames(scene, sensor))
    tmp = cfg.out_dir / f".{job.name}.{os.getpid()}.tmp"
    files = writer.write(tmp)
    extra = {"guard_m": cfg.dagger_guard_m, "interventions": rec.interventions} if job.guarded else {}
    return job, str(tmp), len(writer), files, result.outcome.value, extra


def collect(cfg: CollectConfig, jobs: list[Job] | None = None, progress: bool = True) -> Manifest:
    # the sensor's camera is the dataset's (policy.dataset): a new dataset records it, an existing
    # one from another camera is refused here, before anything flies
    manifest = load_manifest(cfg.out_dir, cfg.image_size_px, cfg.k_obstacles, create=True, camera=cfg.sensor.camera)
    if manifest.image_size_px != cfg.image_size_px:
        raise ValueError(f"{cfg.out_dir} holds {manifest.image_size_px} px data; asked for {cfg.image_size_px} px")
    expert = cfg.make_expert()  # a bad option is an error now, not in a worker
    if cfg.dagger_model is not None:  # so is a DAgger model that cannot fly these frames
        from policy.runtime import OnnxPolicyRuntime

        rt = OnnxPolicyRuntime(cfg.dagger_model)
        if rt.image_size_px != cfg.image_size_px:
            raise ValueError(f"DAgger model is {rt.image_size_px} px, the dataset {cfg.image_size_px} px")
        rt.check_camera(cfg.sensor.camera.width_px, cfg.sensor.camera.height_px)
    if cfg.dagger_guard_m is not None and not hasattr(getattr(expert, "inner", expert), "evaluate"):
        raise ValueError(f"dagger_guard_m needs an expert that can check a heading (sps, grid), not {cfg.expert!r}")
    mine = cfg.labeller()
    for shard in manifest.shards:  # resuming skips shards by name: they must have the same labeller
        theirs = {k: shard.get(k, {} if k == "expert_options" else None) for k in mine}
        if theirs != mine:
            raise ValueError(f"{cfg.out_dir} was labelled by {theirs} (shard {shard['name']}), not by {mine}: "
                             "collect into a new --out")
    rid = cfg.dagger_round()
    jobs = make_jobs(cfg, rid) if jobs is None else jobs
    for j in jobs:
        if j.dagger != (cfg.dagger_model is not None) or j.guarded != (cfg.dagger_guard_m is not None) or j.round_id != rid:
            raise ValueError(f"job {j.name} does not belong to this collection (DAgger model {cfg.dagger_model}, "
                             f"guard {cfg.dagger_guard_m}, round {rid or 'none'})")
    todo = [j for j in jobs if j.name not in manifest.names()]
    bar = tqdm(total=len(todo), desc="collect", unit="flight", disable=not progress)

    def commit(res) -> None:
        job, tmp, n, files, outcome, extra = res
        info = {"scene": job.scene, "split": "train", "speed_m_s": job.speed_m_s, "repeat": job.repeat, **mine,
                "driver": str(cfg.dagger_model) if job.dagger else cfg.expert, "outcome": outcome, **extra}
        if job.dagger:
            info["dagger_round"] = job.round_id
        manifest.commit(job.name, Path(tmp), n, files, info)
        bar.update(1)

    if cfg.workers <= 1 or len(todo) <= 1:
        for job in todo:
            commit(_run_job((cfg, job)))
    else:
        ctx = mp.get_context("spawn")
        with ctx.Pool(cfg.workers) as pool:
            for res in pool.imap_unordered(_run_job, [(cfg, j) for j in todo]):
                commit(res)
    bar.close()
    return manifest
