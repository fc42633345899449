"""The PNG plots of a flight log (`lander-hil replay`): trajectory, height, velocity, observation,
action (a policy only), timing and battery, each with the mission's state changes marked.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from lander_hil import palette
from lander_hil.recording.replay import drone_body, numbered, observation_columns, pad_size_m, touchdown

#: The plots replay writes, by file name (one source of truth for the tests and the README);
#: action.png only for a flight whose controller logged actions (a policy).
PLOT_FILES = ("trajectory_xy.png", "height.png", "velocity.png", "observation.png", "action.png",
              "timing.png", "battery.png")
OPTIONAL_PLOTS = ("action.png",)


def _floats(rows: list[dict[str, Any]], key: str) -> list[float]:
    return [math.nan if r.get(key) is None or isinstance(r.get(key), str) else float(r[key]) for r in rows]


def write_plots(flight_log: Any, folder: Path) -> list[Path]:
    """The flight's PNG plots (PLOT_FILES); a plot with no data says so, action.png only with actions."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    from lander_hil.core.observation import OBSERVATION_GROUP_SIZE, OBSERVATION_GROUPS, OBSERVATION_LAYOUT

    drone_c, pad_c, sp_c = palette.mpl(palette.DRONE), palette.mpl(palette.PAD), palette.mpl(palette.SETPOINT)
    folder.mkdir(parents=True, exist_ok=True)
    meta = flight_log.meta
    body = drone_body(flight_log)
    title = f"{meta.get('flight', 'flight')} - {meta.get('controller', '')}"
    mocap = flight_log.rows("mocap")
    drone = [r for r in mocap if r["body"] == body]
    pad = [r for r in mocap if r["body"] != body]
    est = flight_log.rows("estimate")
    sp = [r for r in flight_log.rows("setpoint") if not r.get("stop")]
    td = touchdown(flight_log)
    written: list[Path] = []

    marks: list[tuple[float, str]] = []       # (t, label): state changes and the motor cut
    for e in flight_log.events:
        if e["kind"] == "state":
            text = (e.get("data") or {}).get("new") or e.get("reason", "").split(":", 1)[0].split("->")[-1].strip()
        elif e["kind"] == "motor_cut":
            text = "motor cut"
        elif "land" in e["kind"] or "stop" in e["kind"]:
            text = e["kind"]
        else:
            continue
        if marks and e["t"] - marks[-1][0] < 0.2:     # one line, both names
            marks[-1] = (marks[-1][0], f"{marks[-1][1]} / {text}")
        else:
            marks.append((e["t"], text))

    def event_lines(ax: Any, labels: bool = True) -> None:
        """State changes and the motor cut as labelled vertical lines."""
        for t, text in marks:
            ax.axvline(t, color="grey", lw=0.6, ls=":")
            if labels:
                ax.text(t, 0.98, text, transform=ax.get_xaxis_transform(), rotation=90, va="top", ha="right",
                        fontsize=7, color="dimgrey", bbox={"fc": "white", "ec": "none", "alpha": 0.7, "pad": 1})

    def save(fig: Any, name: str) -> None:
        fig.suptitle(f"{title}: {name.removesuffix('.png').replace('_', ' ')}")
        fig.tight_layout()
        path = folder / name
        fig.savefig(path, dpi=100)
        plt.close(fig)
        written.append(path)

    def empty(ax: Any, what: str) -> None:
        ax.text(0.5, 0.5, f"no {what} in this log", ha="center", va="center", transform=ax.transAxes)

    fig, ax = plt.subplots(figsize=(6, 6))
    if drone or pad:
        ax.plot(_floats(drone, "x"), _floats(drone, "y"), color=drone_c, label="drone")
        ax.plot(_floats(pad, "x"), _floats(pad, "y"), color=pad_c, label="pad centre")
        if sp:
            ax.plot(_floats(sp, "x"), _floats(sp, "y"), color=sp_c, lw=0.7, ls="--", label="setpoint")
        if drone:
            ax.plot(drone[0]["x"], drone[0]["y"], "o", color=drone_c, ms=5, label="drone start")
        half = pad_size_m(flight_log) / 2.0
        at = td["t"] if td is not None else (pad[-1]["t"] if pad else None)
        pad_then = [r for r in pad if at is not None and r["t"] <= at] or pad[-1:]
        if pad_then:
            px, py = float(pad_then[-1]["x"]), float(pad_then[-1]["y"])
            ax.add_patch(Rectangle((px - half, py - half), 2 * half, 2 * half, fill=False, ec=pad_c, lw=1.2,
                                   label="pad outline" + (" at touchdown" if td is not None else " at the end")))
        if td is not None:
            off = math.hypot(td["x"] - px, td["y"] - py) if pad_then else math.nan
            ax.plot(td["x"], td["y"], "X", color=palette.mpl(palette.TOUCHDOWN), ms=9,
                    label=f"touchdown ({off * 100:.1f} cm from the pad centre)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.legend(fontsize=8, loc="best")
    else:
        empty(ax, "mocap")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    save(fig, "trajectory_xy.png")

    fig, ax = plt.subplots(figsize=(9, 4))
    if drone or pad:
        ax.plot(_floats(drone, "t"), _floats(drone, "z"), color=drone_c, label="drone z")
        ax.plot(_floats(pad, "t"), _floats(pad, "z"), color=pad_c, label="pad top z")
        if sp:
            ax.plot(_floats(sp, "t"), _floats(sp, "z"), color=sp_c, ls="--", lw=0.8, label="setpoint z")
        ax.legend(loc="center right")
        event_lines(ax)
    else:
        empty(ax, "mocap")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("height (m)")
    save(fig, "height.png")

    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    for i, (ax, a) in enumerate(zip(axes, "xyz")):
        if est:
            ax.plot(_floats(est, "t"), _floats(est, f"drone_v{a}"), color=drone_c, label=f"drone v{a}")
            ax.plot(_floats(est, "t"), _floats(est, f"pad_v{a}"), color=pad_c, label=f"pad v{a}")
            ax.legend(loc="upper right")
            event_lines(ax, labels=i == 0)
        else:
            empty(ax, "estimates")
        ax.set_ylabel("m/s")
    axes[-1].set_xlabel("t (s)")
    save(fig, "velocity.png")

    rows = flight_log.rows("observation")
    cols = observation_columns(rows)
    n = OBSERVATION_GROUP_SIZE
    fig, axes = plt.subplots(len(OBSERVATION_GROUPS), 1, figsize=(9, 10), sharex=True)
    for g, (ax, (_key, what)) in enumerate(zip(axes, OBSERVATION_GROUPS)):
        if rows and len(cols) == len(OBSERVATION_LAYOUT):
            for k, label in zip(cols[g * n:(g + 1) * n], OBSERVATION_LAYOUT[g * n:(g + 1) * n]):
                ax.plot(_floats(rows, "t"), _floats(rows, k), lw=0.8, label=label)
            ax.legend(ncol=3, fontsize=7, loc="lower right")
            event_lines(ax, labels=g == 0)
        else:
            empty(ax, "observations")
        ax.set_ylabel("normalised")
        ax.set_title(what, fontsize=9)
        ax.set_ylim(-1.05, 1.05)
    axes[-1].set_xlabel("t (s)")
    save(fig, "observation.png")

    actions = flight_log.rows("action")
    keys = numbered(actions, "a")
    if actions and keys:
        fig, ax = plt.subplots(figsize=(9, 4))
        for k in keys:
            ax.plot(_floats(actions, "t"), _floats(actions, k), lw=0.8, label=k)
        ax.legend(ncol=len(keys), fontsize=7, loc="upper right")
        event_lines(ax)
        ax.set_ylabel("policy action (normalised)")
        ax.set_xlabel("t (s)")
        save(fig, "action.png")

    timing = flight_log.rows("timing")
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    if timing:
        lat = [r for r in timing if r.get("latency_s") is not None]
        axes[0].plot(_floats(lat, "t"), [v * 1e3 for v in _floats(lat, "latency_s")], ".", ms=2,
                     label="mocap->setpoint latency")
        axes[0].plot(_floats(timing, "t"), [v * 1e3 for v in _floats(timing, "drone_age_s")], lw=0.6,
                     label="drone pose age")
        axes[0].set_ylabel("ms")
        axes[0].legend(loc="upper right")
        per = [r for r in timing if r.get("period_s") is not None]
        axes[1].plot(_floats(per, "t"), [v * 1e3 for v in _floats(per, "period_s")], lw=0.6, label="loop period")
        axes[1].set_ylabel("ms")
        axes[1].legend(loc="upper right")
    else:
        empty(axes[0], "timing")
    axes[-1].set_xlabel("t (s)")
    save(fig, "timing.png")

    tel = flight_log.rows("telemetry")
    bat = [r for r in tel if r.get("name") in ("battery_v", "pm.vbat")]
    fig, ax = plt.subplots(figsize=(9, 3))
    if bat:
        ax.plot(_floats(bat, "t"), _floats(bat, "value"), color=drone_c)
        ax.set_ylabel("battery (V)")
        event_lines(ax, labels=False)
    else:
        empty(ax, "battery telemetry")
    ax.set_xlabel("t (s)")
    save(fig, "battery.png")
    return written
