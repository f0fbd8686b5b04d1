"""PNG plots of a campaign (matplotlib, Agg backend: no display needed)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np


def plot_all(out: Path, rows: list[dict[str, Any]], summary: dict[str, Any]) -> list[Path]:
    """dispersion.png, touchdown.png, propellant.png; returns the files written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Ellipse as MplEllipse

    files = []
    landed = [r for r in rows if r.get("landed")]
    fig, ax = plt.subplots(figsize=(6.5, 6))
    if landed:
        e = np.array([r["east_m"] for r in landed])
        n = np.array([r["north_m"] for r in landed])
        ok = np.array([bool(r.get("success")) for r in landed])
        ax.scatter(e[ok], n[ok], s=6, c="tab:blue", label="success")
        if (~ok).any():
            ax.scatter(e[~ok], n[~ok], s=12, c="tab:red", marker="x", label="failed")
        for el, col in zip(summary.get("ellipses", []), ("tab:green", "tab:orange", "tab:red")):
            ax.add_patch(MplEllipse(el["centre_en_m"], 2 * el["semi_axes_m"][0],
                                    2 * el["semi_axes_m"][1], angle=el["angle_deg"],
                                    fill=False, color=col, lw=1.5,
                                    label=f"{100 * el['p']:.2f} % (k = {el['k']:.3f}): "
                                          f"{100 * el['fraction']:.1f} % inside"))
    miss_max = summary.get("campaign", {}).get("criteria", {}).get("miss_max_m")
    if miss_max:
        from matplotlib.patches import Circle

        ax.add_patch(Circle((0.0, 0.0), miss_max, fill=False, color="0.4", ls="--", lw=1,
                            label=f"{miss_max:.0f} m from the target (criterion)"))
    ax.plot([0], [0], "k+", ms=14, label="target")
    ax.set_xlabel("east of target, m")
    ax.set_ylabel("north of target, m")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper right")
    interim = " (finished so far)" if "finished_runs" in summary else ""
    ax.set_title(f"Landing dispersion, {len(landed)} of {len(rows)} runs landed{interim}")
    files.append(_save(fig, out / "dispersion.png"))
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4.5))
    if landed:
        vv = [r["v_vertical_mps"] for r in landed]
        vh = [r["v_lateral_mps"] for r in landed]
        rt = [r["rate_dps"] for r in landed]
        a1.scatter(vh, vv, s=6)
        a1.axvline(0.5, color="r", lw=1)
        a1.axhline(1.0, color="r", lw=1)
        a2.hist(rt, bins=max(5, int(math.sqrt(len(rt)))))
        a2.axvline(1.0, color="r", lw=1)
    a1.set_xlabel("lateral speed at touchdown, m/s")
    a1.set_ylabel("vertical speed at touchdown, m/s")
    a2.set_xlabel("body rate at touchdown, deg/s")
    a2.set_ylabel("runs")
    for a in (a1, a2):
        a.grid(alpha=0.3)
    files.append(_save(fig, out / "touchdown.png"))
    # Beside the histogram, propellant left against the start mass: the start-mass dispersion
    # is propellant (the onboard book-keeping keeps the nominal), the main driver of the margin.
    fig, (ax, a2) = plt.subplots(1, 2, figsize=(11, 4))
    have = [r for r in rows if r.get("prop_end_kg") is not None]
    prop = [r["prop_end_kg"] for r in have]
    if prop:
        ax.hist(prop, bins=max(5, int(math.sqrt(len(prop)))))
        ok = np.array([bool(r.get("success")) for r in have])
        mass = np.array([r.get("mass_kg", np.nan) for r in have], float)
        p = np.array(prop)
        a2.scatter(mass[ok], p[ok], s=6, c="tab:blue", label="success")
        if (~ok).any():
            a2.scatter(mass[~ok], p[~ok], s=12, c="tab:red", marker="x", label="failed")
        a2.axhline(0.0, color="r", lw=1)
        a2.legend(loc="upper left", fontsize=8)
    ax.set_xlabel("propellant left at the end, kg")
    ax.set_ylabel("runs")
    a2.set_xlabel("mass at the start, kg")
    a2.set_ylabel("propellant left at the end, kg")
    for a in (ax, a2):
        a.grid(alpha=0.3)
    files.append(_save(fig, out / "propellant.png"))
    return files


def _save(fig: Any, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path
