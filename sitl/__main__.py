"""``python -m sitl``: the fusionfly SITL autopilot (JSBSim quadrotor, PX4-compatible MAVLink)."""
from __future__ import annotations

import argparse
import logging
import math
import signal
import sys
from dataclasses import replace
from pathlib import Path

from sitl.config import SitlConfig
from sitl.sim import SimConfig
from sitl.vehicle import VehicleConfig

__all__ = ["main", "cli", "parse_args"]


def main(cfg: SitlConfig) -> int:
    """Run the SITL until SIGINT/SIGTERM (or ``cfg.duration_s`` of simulated time); returns 0."""
    from sitl.server import SitlServer

    world, scene_json = None, None
    if cfg.scene:
        from sitl.world import scene_from_spec, scene_to_json

        scene = scene_from_spec(cfg.scene)
        world, scene_json = scene, scene_to_json(scene)
    server = SitlServer(cfg, world=world, scene_json=scene_json)
    previous = {s: signal.signal(s, lambda *_: server.request_stop()) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        pacing = "lockstep" if cfg.lockstep else f"{cfg.speed_factor:g}x real time"
        print(f"fusionfly SITL instance {cfg.instance} (MAV_SYS_ID {cfg.sysid}), {pacing}", flush=True)
        for line in server.describe():
            print(line, flush=True)
        return server.run()
    finally:
        server.close()
        for s, h in previous.items():
            signal.signal(s, h)
        print("SITL stopped", flush=True)


def _latlonalt(text: str) -> tuple[float, float, float]:
    try:
        lat, lon, alt = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--home expects LAT,LON,ALT in degrees and metres, got {text!r}") from None
    if not (-90 <= lat <= 90 and -180 <= lon <= 180 and math.isfinite(alt)):
        raise argparse.ArgumentTypeError(f"--home {text!r}: latitude must be in [-90, 90], longitude in [-180, 180]")
    return lat, lon, alt


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (v > 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return v


def _param(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    try:
        return name.strip(), float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--param expects NAME=VALUE, got {text!r}") from None


def parse_args(argv: list[str] | None = None) -> SitlConfig:
    ap = argparse.ArgumentParser(prog="launch_sitl", description=__doc__)
    ap.add_argument("--instance", type=int, default=0, help="PX4-style instance N: API link 14540+N, MAV_SYS_ID N+1")
    ap.add_argument("--speed", type=_positive, default=1.0, help="simulated seconds per wall second (free running)")
    ap.add_argument("--lockstep", action="store_true", help="advance one control period per stamped setpoint")
    ap.add_argument("--lockstep-rate", type=_positive, default=30.0, help="lockstep control rate, Hz")
    ap.add_argument("--home", type=_latlonalt, default=None, help="home LAT,LON,ALT (deg, deg, m AMSL)")
    ap.add_argument("--log-dir", type=Path, default=None, help="write a MAVLink .tlog here")
    ap.add_argument("--scene", default=None, help="scene: KIND:SEED (static:17, mixed:3, forest:5) or a scene file")
    ap.add_argument("--vehicle", default=None, help="Zenoh vehicle name (default quad<instance>)")
    ap.add_argument("--no-zenoh", action="store_true", help="do not open a Zenoh session")
    ap.add_argument("--zenoh-listen", action="append", default=[], help="Zenoh listen endpoint, e.g. tcp/127.0.0.1:7447")
    ap.add_argument("--zenoh-connect", action="append", default=[], help="Zenoh connect endpoint")
    ap.add_argument("--state-rate", type=_positive, default=300.0, help="Zenoh state publication rate, Hz (sim time; default every physics step)")
    ap.add_argument("--bind", default="127.0.0.1", help="local address the MAVLink links bind (0.0.0.0 for a LAN)")
    ap.add_argument("--param", type=_param, action="append", default=[], help="PX4 parameter override NAME=VALUE")
    ap.add_argument("--duration", type=_positive, default=math.inf, help="stop after this many simulated seconds")
    ap.add_argument("--latency-log", type=Path, default=None, help="write setpoint latency CSV here at exit")
    ap.add_argument("-v", "--verbose", action="store_true")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO if a.verbose else logging.WARNING, format="%(name)s: %(message)s")
    vehicle = VehicleConfig() if a.home is None else VehicleConfig(home_lat_deg=a.home[0], home_lon_deg=a.home[1], home_alt_m=a.home[2])
    try:
        from sitl.params import Params

        Params(dict(a.param))  # validate names and ranges now, with a clear message
        return SitlConfig(
            instance=a.instance,
            sim=replace(SimConfig(), vehicle=vehicle, params=tuple(a.param)),
            speed_factor=a.speed,
            lockstep=a.lockstep,
            lockstep_rate_hz=a.lockstep_rate,
            bind_host=a.bind,
            log_dir=a.log_dir,
            scene=a.scene,
            vehicle_name=a.vehicle,
            zenoh=not a.no_zenoh,
            zenoh_connect=tuple(a.zenoh_connect),
            zenoh_listen=tuple(a.zenoh_listen),
            state_rate_hz=a.state_rate,
            duration_s=a.duration,
            latency_log=a.latency_log,
        )
    except ValueError as e:
        ap.error(str(e))


def cli(argv: list[str] | None = None) -> int:
    cfg = parse_args(argv)
    try:
        return main(cfg)
    except OSError as e:
        print(f"launch_sitl: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(cli())
