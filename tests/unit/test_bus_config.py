"""sitl.bus.zenoh_config: a peer that is given no listener listens on loopback only."""
from __future__ import annotations

import os
from pathlib import Path

import zenoh

from sitl.bus import zenoh_config


def _own_listeners() -> list[tuple[str, int]]:
    """(address hex as in /proc/net/tcp[6], port) of this process's listening TCP sockets."""
    inodes = set()
    for fd in Path("/proc/self/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    out = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            f = line.split()
            if f[3] == "0A" and f[9] in inodes:  # state LISTEN, owned by us
                addr, port = f[1].split(":")
                out.append((addr, int(port, 16)))
    return out


def test_that_a_peer_given_no_listener_listens_on_loopback_only():
    before = set(_own_listeners())
    with zenoh.open(zenoh_config(connect=("tcp/127.0.0.1:17492",))):
        new = [x for x in _own_listeners() if x not in before]
    # zenoh's own default would be tcp/[::]:0, all interfaces (address 0...0)
    assert len(new) == 1 and new[0][0] == "0100007F" and new[0][1] > 0, new


def test_that_a_given_listener_is_kept():
    before = set(_own_listeners())
    with zenoh.open(zenoh_config(listen=("tcp/127.0.0.1:17493",))):
        new = [x for x in _own_listeners() if x not in before]
    assert new == [("0100007F", 17493)]


def test_that_the_latency_summary_gives_nearest_rank_percentiles_and_ignores_nan():
    from sitl.bus import latency_summary

    spans = [k / 1000.0 for k in range(1, 101)] + [float("nan")]  # 1 .. 100 ms
    assert latency_summary("x", spans) == "x: p50 51.00 ms, p99 100.00 ms over 100 frames"
    assert latency_summary("x", [float("nan")]) is None
