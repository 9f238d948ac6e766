"""Flight plots a person would rather look at than read: top and side view through the obstacles."""
from __future__ import annotations

from pathlib import Path

import pandas as pd

__all__ = ["plot_flight"]


def plot_flight(scene, record: pd.DataFrame, path: Path, title: str = "", label: str = "flight") -> Path:
    """Top (x-y) and side (x-altitude) views of ``record`` (columns x_m, y_m, z_m) in ``scene``.

    The top view draws the spheres that reach the flight's altitude band, the side view those that
    reach its lateral band; trunks are drawn in both."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Rectangle

    fig, (top, side) = plt.subplots(2, 1, figsize=(11, 6), sharex=True, gridspec_kw={"height_ratios": [2, 1]})
    t0 = float(record["t_s"].iloc[0]) if len(record) and "t_s" in record else 0.0
    snap = scene.obstacles_at(t0)
    flown = len(record) > 0
    alt_lo, alt_hi = ((-record["z_m"]).min(), (-record["z_m"]).max()) if flown else (0.0, 10.0)
    y_lo, y_hi = (record["y_m"].min(), record["y_m"].max()) if flown else (-10.0, 10.0)
    for c, r in zip(snap.sphere_centers_ned_m, snap.sphere_radii_m):
        # each view shows only the spheres that reach into the band the flight occupied, so the
        # picture shows what the vehicle could actually have hit
        alt = -c[2]
        if abs(alt - min(max(alt, alt_lo), alt_hi)) < r:
            top.add_patch(Circle((c[0], c[1]), r, color="0.55", alpha=0.45, lw=0))
        if abs(c[1] - min(max(c[1], y_lo), y_hi)) < r:
            side.add_patch(Circle((c[0], alt), r, color="0.55", alpha=0.45, lw=0))
    for c, r, h in zip(snap.cylinder_centers_xy_m, snap.cylinder_radii_m, snap.cylinder_heights_m):
        top.add_patch(Circle((c[0], c[1]), r, color="saddlebrown", alpha=0.6, lw=0))
        side.add_patch(Rectangle((c[0] - r, 0.0), 2 * r, h, color="saddlebrown", alpha=0.25, lw=0))
    if len(record):
        x, y, alt = record["x_m"].to_numpy(), record["y_m"].to_numpy(), -record["z_m"].to_numpy()
        top.plot(x, y, "-", color="tab:blue", lw=1.8, label=label)
        side.plot(x, alt, "-", color="tab:blue", lw=1.8)
        top.plot(x[-1:], y[-1:], "o", color="tab:red")
    c = scene.course
    for ax, lo, hi, name in ((top, c.y_min_m, c.y_max_m, "y (east), m"), (side, c.alt_min_m, c.alt_max_m, "altitude, m")):
        ax.set_xlim(c.x_min_m, c.x_max_m)
        ax.set_ylim(lo, hi)
        ax.set_ylabel(name)
        ax.axvline(60.0, color="tab:green", ls="--", lw=1)
        ax.set_aspect("equal")
        ax.grid(alpha=0.2)
    top.set_title(title)
    top.legend(loc="upper right")
    side.set_xlabel("x (north, course direction), m")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


