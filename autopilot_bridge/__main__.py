"""``python -m autopilot_bridge``: the companion computer. numpy, onnxruntime, pymavlink, zenoh only."""
from __future__ import annotations

import argparse
import logging
import signal
import sys
from pathlib import Path

from autopilot_bridge.config import CompanionConfig
from sitl.bus import latency_summary

__all__ = ["main", "cli"]


def main(cfg: CompanionConfig) -> int:
    from autopilot_bridge.companion import Companion
    from policy.runtime import ModelFileError

    try:
        comp = Companion(cfg)
    except ModelFileError as e:
        print(f"companion: {e}", file=sys.stderr)
        return 2
    previous = {s: signal.signal(s, lambda *_: comp.request_stop()) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        print(f"companion: model {cfg.model} (variant {comp.runtime.variant}, {comp.runtime.image_size_px} px), "
              f"MAVLink {cfg.mavlink_url}, frames fusionfly/{cfg.vehicle}/perception/frame, {cfg.speed_m_s:g} m/s", flush=True)
        rc = comp.run()
        ms = 1000.0 * comp.decision_cpu_s / max(comp.decisions, 1)
        print(f"companion: {comp.exit_reason or 'stopped'}; {comp.decisions} decisions, {ms:.2f} ms CPU each", flush=True)
        if comp.keep_warm_runs:
            print(f"companion: keep-warm: {comp.keep_warm_runs} dropped decisions, "
                  f"{1000.0 * comp.keep_warm_cpu_s / comp.keep_warm_runs:.2f} ms CPU each", flush=True)
        for what, xs in (("frame arrival -> setpoint sent", comp.frame_to_setpoint_s),
                         ("  of which arrival -> taken by the loop", comp.frame_to_loop_s),
                         ("  of which the policy (wall)", comp.policy_wall_s)):
            line = latency_summary(what, xs)
            if line:
                print(f"companion: {line}", flush=True)
        return rc
    finally:
        comp.close()
        for s, h in previous.items():
            signal.signal(s, h)


def parse_args(argv: list[str] | None = None) -> CompanionConfig:
    ap = argparse.ArgumentParser(prog="autopilot_bridge", description=__doc__)
    ap.add_argument("--model", type=Path, required=True, help="exported student (.onnx)")
    ap.add_argument("--mavlink", default="udpin:127.0.0.1:14540",
                    help="pymavlink URL: udpin:0.0.0.0:14540, udpout:HOST:14580, /dev/ttyAMA0,921600")
    ap.add_argument("--vehicle", default="quad0", help="Zenoh vehicle name")
    ap.add_argument("--zenoh-connect", action="append", default=[])
    ap.add_argument("--zenoh-listen", action="append", default=[])
    ap.add_argument("--speed-mps", type=float, default=5.0)
    ap.add_argument("--alt", type=float, default=3.0, help="course altitude, m")
    ap.add_argument("--goal-x", type=float, default=60.0)
    ap.add_argument("--wait-for-offboard", action="store_true", help="never arm; fly only while a GCS holds OFFBOARD")
    ap.add_argument("--end", choices=("hold", "land"), default="hold")
    ap.add_argument("--max-frame-age", type=float, default=0.1, help="s of simulated time")
    ap.add_argument("--rate", type=float, default=30.0, help="setpoint rate, Hz (>= 20)")
    ap.add_argument("--keep-warm-ms", type=float, default=CompanionConfig.keep_warm_lead_ms,
                    help="while flying, a dropped policy run this many ms before the next frame is due (0: off; "
                         "use 0 in lockstep)")
    ap.add_argument("-v", "--verbose", action="store_true")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO if a.verbose else logging.WARNING, format="%(name)s: %(message)s")
    try:
        return CompanionConfig(
            model=a.model, mavlink_url=a.mavlink, vehicle=a.vehicle, zenoh_connect=tuple(a.zenoh_connect),
            zenoh_listen=tuple(a.zenoh_listen), speed_m_s=a.speed_mps, course_alt_m=a.alt, goal_x_m=a.goal_x,
            mission="wait" if a.wait_for_offboard else "auto", end_action=a.end, max_frame_age_s=a.max_frame_age,
            setpoint_rate_hz=a.rate, keep_warm_lead_ms=a.keep_warm_ms,
        )
    except ValueError as e:
        ap.error(str(e))


def cli(argv: list[str] | None = None) -> int:
    return main(parse_args(argv))


if __name__ == "__main__":
    code = cli()
    # the flight is over and everything is printed: a SIGINT from a supervisor that stops the
    # stack (tools/stack.py) while the interpreter shuts down is not a failure
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)
    sys.exit(code)
