"""Trajectory plots like the paper's Fig. 7: the pad's path in red, the drone's in blue (PNG)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

__all__ = ["plot_trajectory"]


def plot_trajectory(traj: dict[str, Any], title: str, path: Path) -> Path:
    """A 3-D view and a top view of one episode; written with the Agg backend (no display)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    drone = np.asarray(traj["drone"], float)
    pad = np.asarray(traj["pad"], float)
    fig = plt.figure(figsize=(10, 4.5))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    ax.plot(pad[:, 0], pad[:, 1], pad[:, 2], color="red", label="landing pad (top centre)")
    ax.plot(drone[:, 0], drone[:, 1], drone[:, 2], color="blue", label="drone")
    ax.scatter(*drone[0], color="blue", marker="o", s=15)
    ax.scatter(*drone[-1], color="blue", marker="x", s=30)
    ax.set_xlabel("x (m)"); ax.set_ylabel("y (m)"); ax.set_zlabel("z (m)")
    ax.legend(loc="upper left", fontsize=7)
    ax2 = fig.add_subplot(1, 2, 2)
    ax2.plot(pad[:, 0], pad[:, 1], color="red")
    ax2.plot(drone[:, 0], drone[:, 1], color="blue")
    ax2.plot(drone[-1, 0], drone[-1, 1], "bx")
    ax2.set_aspect("equal", adjustable="datalim")
    ax2.set_xlabel("x (m)"); ax2.set_ylabel("y (m)"); ax2.set_title("top view", fontsize=9)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
