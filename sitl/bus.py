"""Zenoh side of the SITL: ground-truth state publisher and the scene queryable.

Defaults follow DESIGN.md: peer mode, and when endpoints are given (tests, the full stack),
multicast scouting off with explicit loopback endpoints. Payload layouts live in ``sitl.msgs``.
"""
from __future__ import annotations

import json
import logging
from typing import Callable

import zenoh

from sitl.msgs import VehicleState, scene_key, state_key

__all__ = ["zenoh_config", "StateBus", "latency_summary"]

log = logging.getLogger("sitl.bus")


LOOPBACK_LISTEN = "tcp/127.0.0.1:0"  # a peer's listener when none is given: loopback, any free port


def latency_summary(what: str, spans_s) -> str | None:
    """``"what: p50 X ms, p99 Y ms over N frames"`` of wall-clock spans in seconds along the
    bus path (NaN ignored, nearest-rank percentiles), as perception and the companion print
    their share of the frame-to-setpoint latency at exit; None when there is none."""
    d = sorted(x for x in spans_s if x == x)
    if not d:
        return None
    return (f"{what}: p50 {1e3 * d[len(d) // 2]:.2f} ms, p99 {1e3 * d[min(len(d) - 1, int(0.99 * len(d)))]:.2f} ms "
            f"over {len(d)} frames")


def zenoh_config(connect: tuple[str, ...] = (), listen: tuple[str, ...] = ()) -> zenoh.Config:
    """A peer-mode config; with explicit endpoints, multicast scouting is switched off.

    Without ``listen``, the peer listens on :data:`LOOPBACK_LISTEN`. Why (session 9): a
    zenoh peer's own default is ``tcp/[::]:0``, every interface, so a companion or perception
    process that only meant to connect opened a port to the network. On loopback the peers of
    one machine still reach each other directly (gossip tells them the listener), so frames go
    perception -> companion, not through the SITL's session. Give ``listen`` for a peer on
    another machine (README "Deployment").
    """
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    if connect or listen:
        conf.insert_json5("scouting/multicast/enabled", "false")
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    conf.insert_json5("listen/endpoints", json.dumps(list(listen) or [LOOPBACK_LISTEN]))
    return conf


class StateBus:
    def __init__(self, vehicle: str, conf: zenoh.Config, scene_json: Callable[[], str] | None = None) -> None:
        self.session = zenoh.open(conf)
        self._pub = self.session.declare_publisher(
            state_key(vehicle), congestion_control=zenoh.CongestionControl.DROP
        )
        self._scene_json = scene_json
        self._queryable = self.session.declare_queryable(scene_key(vehicle), self._on_scene_query)
        self.seq = 0

    def _on_scene_query(self, query: zenoh.Query) -> None:
        if self._scene_json is None:
            query.reply_err(b"no scene loaded in this SITL")
            return
        query.reply(query.key_expr, self._scene_json().encode())

    def publish(self, state: VehicleState) -> None:
        self._pub.put(state.encode())
        self.seq += 1

    def close(self) -> None:
        try:
            self._queryable.undeclare()
            self._pub.undeclare()
        finally:
            self.session.close()
