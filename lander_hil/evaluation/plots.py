"""Evaluation plots: per-trial trajectories like the paper's Fig. 7 (pad red, drone blue) and the
overall touchdown map and precision distribution per scenario (PNG, Agg backend: no display).
Colours come from lander_hil.palette, shared with replay's plots and the rerun scene."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Sequence

from lander_hil import palette

__all__ = ["plot_trajectory", "plot_touchdowns", "plot_precision_cdf", "trial_title", "OVERALL_PLOTS"]

#: The overall plots eval writes into plots/, by file name.
OVERALL_PLOTS = ("touchdowns.png", "precision_cdf.png")


def _plt() -> Any:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def trial_title(scenario: str, trial: int, result: dict[str, Any]) -> str:
    """'SPL trial 0: landed 0.8 cm from the pad centre' / 'LMPL trial 3: failed - missed the pad: ...'."""
    if result.get("success") and result.get("precision_m") is not None:
        return f"{scenario.upper()} trial {trial}: landed {100 * result['precision_m']:.1f} cm from the pad centre"
    return f"{scenario.upper()} trial {trial}: failed - {result.get('outcome', '')}"


def plot_trajectory(traj: dict[str, Any], title: str, path: Path) -> Path:
    """A 3-D view and a top view of one episode."""
    plt = _plt()
    import numpy as np

    drone_c, pad_c = palette.mpl(palette.DRONE), palette.mpl(palette.PAD)
    drone = np.asarray(traj["drone"], float)
    pad = np.asarray(traj["pad"], float)
    fig = plt.figure(figsize=(10, 4.5))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    ax.plot(pad[:, 0], pad[:, 1], pad[:, 2], color=pad_c, label="landing pad (top centre)")
    ax.plot(drone[:, 0], drone[:, 1], drone[:, 2], color=drone_c, label="drone")
    ax.scatter(*drone[0], color=drone_c, marker="o", s=15)
    ax.scatter(*drone[-1], color=drone_c, marker="x", s=30)
    ax.set_xlabel("x (m)"); ax.set_ylabel("y (m)"); ax.set_zlabel("z (m)")
    ax.legend(loc="upper left", fontsize=7)
    ax2 = fig.add_subplot(1, 2, 2)
    ax2.plot(pad[:, 0], pad[:, 1], color=pad_c)
    ax2.plot(drone[:, 0], drone[:, 1], color=drone_c)
    ax2.plot(drone[-1, 0], drone[-1, 1], "x", color=drone_c)
    ax2.set_aspect("equal", adjustable="datalim")
    ax2.set_xlabel("x (m)"); ax2.set_ylabel("y (m)"); ax2.set_title("top view", fontsize=9)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _grid(n: int) -> tuple[int, int]:
    cols = min(n, 4)
    return math.ceil(n / cols), cols


def plot_touchdowns(episodes: Sequence[dict[str, Any]], pad_half_m: dict[str, float], title: str,
                    path: Path) -> Path:
    """Each scenario's touchdown points (drone minus pad centre at the motor cut) on the pad outline."""
    plt = _plt()
    from matplotlib.patches import Rectangle

    names = list(pad_half_m)
    rows, cols = _grid(len(names))
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 3.8 * rows), squeeze=False)
    for ax, name in zip(axes.flat, names):
        half = pad_half_m[name]
        ax.add_patch(Rectangle((-half, -half), 2 * half, 2 * half, fill=False, ec=palette.mpl(palette.PAD), lw=1.5,
                               label="pad outline"))
        res = [e["result"] for e in episodes if e["scenario"] == name]
        for ok, marker, label in ((True, ".", "landed"), (False, "x", "failed")):
            pts = [r["touchdown_offset_m"] for r in res if bool(r["success"]) == ok and r.get("touchdown_offset_m")]
            if pts:
                ax.plot([p[0] for p in pts], [p[1] for p in pts], marker, ls="none", ms=5 if ok else 7,
                        color=palette.mpl(palette.DRONE if ok else palette.TOUCHDOWN), alpha=0.7,
                        label=f"{label} ({len(pts)})")
        never = sum(1 for r in res if not r.get("touchdown_offset_m"))
        ax.set_title(f"{name.upper()}: {sum(r['success'] for r in res)}/{len(res)} landed"
                     + (f", {never} never touched down" if never else ""), fontsize=9)
        lim = half * 1.25
        ax.set_xlim(-lim, lim)
        ax.set_ylim(-lim, lim)
        ax.set_aspect("equal")
        ax.axhline(0, color="grey", lw=0.4)
        ax.axvline(0, color="grey", lw=0.4)
        ax.set_xlabel("x offset from pad centre (m)")
        ax.set_ylabel("y offset (m)")
        ax.legend(fontsize=7, loc="upper right")
    for ax in list(axes.flat)[len(names):]:
        ax.set_visible(False)
    fig.suptitle(f"{title}: touchdown points at the motor cut", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def plot_precision_cdf(episodes: Sequence[dict[str, Any]], names: Sequence[str], title: str, path: Path) -> Path:
    """Cumulative distribution of landing precision per scenario (successful landings), median and p95 marked."""
    plt = _plt()
    import numpy as np

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for name in names:
        vals = np.sort([100 * e["result"]["precision_m"] for e in episodes
                        if e["scenario"] == name and e["result"]["success"] and e["result"]["precision_m"] is not None])
        if vals.size == 0:
            continue
        frac = np.arange(1, vals.size + 1) / vals.size
        line, = ax.step(vals, frac, where="post",
                        label=f"{name.upper()} (n={vals.size}; median {np.median(vals):.1f}, "
                              f"p95 {np.percentile(vals, 95):.1f} cm)")
        ax.plot([np.percentile(vals, 95)], [0.95], "o", color=line.get_color(), ms=4)
    ax.axhline(0.5, color="grey", lw=0.5, ls=":")
    ax.axhline(0.95, color="grey", lw=0.5, ls=":")
    ax.set_xlabel("landing precision: touchdown distance to the pad centre (cm)")
    ax.set_ylabel("fraction of successful landings")
    ax.set_ylim(0, 1.02)
    ax.set_xlim(left=0)
    ax.legend(fontsize=8, loc="lower right")
    ax.set_title(f"{title}: precision distribution", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
