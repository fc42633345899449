"""Robustness grids: `lander-hil eval --grid grids/robustness.yaml`, drone variants x scenarios.

A grid file names a base drone model, the scenarios, the trials per cell and the seed, and a list
of drone variants: how each differs from the model file (`sim.variation.AirframeVariation`: mass,
thrust, motor time constants, rotor drag, per-motor thrust) and from the flight's mocap (latency,
noise, dropped frames).  Every cell flies the same episode seeds (`runner.episode_seed(seed,
scenario, trial)`), so two cells differ only by the drone, and two controllers evaluated on one
grid fly the same pads, winds and start poses.

Failure kinds per cell, from the judge's verdict and peak tilt: ``flip`` (tilted past 90 deg),
``crash`` (past the judge's crash angle, 60 deg, but not 90), ``missed pad`` (came to rest off the
pad), ``timeout`` (no touchdown within the episode), ``other`` (e.g. not at rest on the pad).
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence


from lander_hil.sim.variation import NO_ASYMMETRY, AirframeVariation

#: Tilt (rad) past which a failed episode counts as a flip (upside down), not just a crash.
FLIP_TILT_RAD = math.radians(90.0)
FAILURE_KINDS = ("flip", "crash", "missed pad", "timeout", "other")
_GRID_KEYS = {"name", "description", "drone", "scenarios", "trials", "seed", "variants"}
_VARIANT_KEYS = {"name", "description", "mass_factor", "thrust_factor", "motor_tau_s", "rotor_drag_factor",
                 "motor_thrust_factors", "mocap_latency_s", "mocap_noise_m", "mocap_drop_probability"}


class GridError(ValueError):
    """A grid file that cannot be evaluated (names the key)."""


@dataclass(frozen=True)
class Variant:
    name: str
    description: str
    airframe: AirframeVariation
    mocap: dict[str, float]          # FlightConfig.mocap overrides (latency_s, position_noise_m, drop_probability)

    def flight(self, flight: Any) -> Any:
        """`flight` (a FlightConfig) with this variant's mocap overrides (the airframe is applied to
        the rig's world, not to the flight)."""
        if not self.mocap:
            return flight
        return flight.model_copy(update={"mocap": flight.mocap.model_copy(update=self.mocap)})


@dataclass(frozen=True)
class Grid:
    name: str
    drone: str | None
    scenarios: tuple[str, ...]
    trials: int
    seed: int
    variants: tuple[Variant, ...]


def _number(doc: dict[str, Any], key: str, where: str, lo: float, hi: float, default: float) -> float:
    v = doc.get(key, default)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not lo <= v <= hi:
        raise GridError(f"{where}: {key} must be a number in [{lo:g}, {hi:g}], got {v!r}")
    return float(v)


def _variant(doc: Any, where: str) -> Variant:
    if not isinstance(doc, dict):
        raise GridError(f"{where}: a variant must be a mapping")
    bad = sorted(set(doc) - _VARIANT_KEYS)
    if bad:
        raise GridError(f"{where}: unknown key(s) {bad}; known: {sorted(_VARIANT_KEYS)}")
    name = str(doc.get("name", "")).strip()
    if not name:
        raise GridError(f"{where}: name is missing")
    tau = doc.get("motor_tau_s")
    up = down = None
    if tau is not None:
        pair = tau if isinstance(tau, list) else [tau, tau]
        if len(pair) != 2 or not all(isinstance(t, (int, float)) and not isinstance(t, bool) and 0.005 <= t <= 1.0
                                     for t in pair):
            raise GridError(f"{where}: motor_tau_s must be one time constant or [spin_up, spin_down] in "
                            f"[0.005, 1] s, got {tau!r}")
        up, down = float(pair[0]), float(pair[1])
    factors = doc.get("motor_thrust_factors", list(NO_ASYMMETRY))
    if not (isinstance(factors, list) and len(factors) == 4 and all(
            isinstance(f, (int, float)) and not isinstance(f, bool) and 0.3 <= f <= 1.5 for f in factors)):
        raise GridError(f"{where}: motor_thrust_factors must be four numbers in [0.3, 1.5] (M1..M4), got {factors!r}")
    airframe = AirframeVariation(
        mass_factor=_number(doc, "mass_factor", where, 0.5, 2.0, 1.0),
        kf_factor=_number(doc, "thrust_factor", where, 0.5, 2.0, 1.0),
        motor_tau_up_s=up, motor_tau_down_s=down,
        rotor_drag_factor=_number(doc, "rotor_drag_factor", where, 0.0, 10.0, 1.0),
        motor_thrust_factors=tuple(float(f) for f in factors))  # type: ignore[arg-type]
    mocap = {}
    for key, field, hi in (("mocap_latency_s", "latency_s", 0.5), ("mocap_noise_m", "position_noise_m", 0.1),
                           ("mocap_drop_probability", "drop_probability", 1.0)):
        if key in doc:
            mocap[field] = _number(doc, key, where, 0.0, hi, 0.0)
    return Variant(name, str(doc.get("description", "")), airframe, mocap)


def load_grid(path: str | Path) -> Grid:
    """Read and validate a grid file; every problem names the file and the key."""
    from lander_hil.config.yaml_file import YamlFileError, load_yaml_file

    from lander_hil.shipped import resolve_user_or_shipped

    path = resolve_user_or_shipped("grids", str(path)) or Path(path)  # a file, or a shipped grid by name
    try:
        doc = load_yaml_file(path, "grid file")  # UTF-8, no YAML aliases, not empty
    except YamlFileError as exc:
        raise GridError(str(exc)) from None
    if not isinstance(doc, dict):
        raise GridError(f"{path}: a grid file must be a YAML mapping")
    bad = sorted(set(doc) - _GRID_KEYS)
    if bad:
        raise GridError(f"{path}: unknown key(s) {bad}; known: {sorted(_GRID_KEYS)}")
    variants_doc = doc.get("variants")
    if not isinstance(variants_doc, list) or not variants_doc:
        raise GridError(f"{path}: variants must be a non-empty list")
    variants = tuple(_variant(v, f"{path}: variants[{i}]") for i, v in enumerate(variants_doc))
    names = [v.name for v in variants]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise GridError(f"{path}: variant name(s) {dup} given twice")
    scen = doc.get("scenarios", ["spl", "lmpl", "cmpl", "ctl"])
    if not isinstance(scen, list) or not scen or not all(isinstance(s, str) for s in scen):
        raise GridError(f"{path}: scenarios must be a list of scenario names")
    trials, seed = doc.get("trials", 10), doc.get("seed", 0)
    if isinstance(trials, bool) or not isinstance(trials, int) or trials < 1:
        raise GridError(f"{path}: trials must be a positive integer, got {trials!r}")
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise GridError(f"{path}: seed must be an integer, got {seed!r}")
    drone = doc.get("drone")
    return Grid(str(doc.get("name") or path.stem), None if drone is None else str(drone), tuple(scen),
                trials, seed, variants)


def failure_kind(result: dict[str, Any]) -> str | None:
    """The kind of a failed landing (None for a success); see the module docstring."""
    if result["success"]:
        return None
    outcome = str(result["outcome"])
    if result.get("peak_tilt_rad", 0.0) > FLIP_TILT_RAD:
        return "flip"
    if result.get("crashed") or outcome.startswith("crash"):
        return "crash"
    if outcome.startswith("missed the pad"):
        return "missed pad"
    if outcome.startswith("motors never cut") or "time cap" in outcome:
        return "timeout"
    return "other"


def summarise_cell(episodes: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Success rate, precision (successful landings), failure kinds and hand-overs of one cell."""
    res = [e["result"] for e in episodes]
    ok = [r["precision_m"] for r in res if r["success"]]
    kinds = Counter(k for k in (failure_kind(r) for r in res) if k)
    handovers = [sum(1 for ev in e.get("events", []) if ev.get("kind") == "assurance_handover") for e in episodes]
    return {"trials": len(res), "successes": len(ok), "success_rate": len(ok) / len(res) if res else math.nan,
            "precision_mean_m": float(sum(ok) / len(ok)) if ok else None,
            "failures": {k: kinds[k] for k in FAILURE_KINDS if kinds[k]},
            "episodes_with_handover": sum(1 for h in handovers if h), "handovers": sum(handovers)}


def grid_tasks(grid: Grid, flights: dict[str, Any], controller: Any, *, seed: int, trials: int,
               firmware: str = "emulator") -> list[Any]:
    """Every variant x scenario x trial as episode tasks (`flights`: scenario name -> FlightConfig,
    already on the grid's drone; `controller`: a ControllerSpec).  Every cell flies the same seeds."""
    from lander_hil.evaluation.runner import EpisodeTask

    return [EpisodeTask(name, trial, seed, variant.flight(flight), controller, keep_trajectory=False,
                        airframe=None if variant.airframe.is_nominal else variant.airframe,
                        variant=variant.name, firmware=firmware)
            for variant in grid.variants for name, flight in flights.items() for trial in range(trials)]


def grid_cells(grid: Grid, scenarios: Sequence[str],
               episodes: Sequence[dict[str, Any]]) -> dict[str, dict[str, dict[str, Any]]]:
    """variant -> scenario -> `summarise_cell` of the grid's episodes (results of `grid_tasks`)."""
    return {v.name: {s: summarise_cell([e for e in episodes if e.get("variant") == v.name and e["scenario"] == s])
                     for s in scenarios} for v in grid.variants}


def hover_checks(grid: Grid, flights: dict[str, Any], *, seed: int, firmware: str = "emulator") -> dict[str, Any]:
    """Each variant's controller-free hover check (evaluation/hover_check.py) in the grid's first
    scenario, with the variant's mocap: does the firmware's PID fly this drone at all?"""
    from lander_hil.evaluation.hover_check import hover_check

    first = next(iter(flights.values()))
    return {v.name: hover_check(v.flight(first), v.airframe, seed=seed, firmware=firmware) for v in grid.variants}


def variant_hovers(grid_doc: dict[str, Any]) -> dict[str, bool]:
    """Variant -> whether its hover check passed, from a `grid.json` document that `eval --grid`
    wrote; a variant without a check counts as hovering. Judging keeps only the variants that hover:
    the others measure the firmware's gains, not the controller."""
    return {name: bool(meta.get("hover_check", {}).get("hovers", True))
            for name, meta in grid_doc["meta"]["variants"].items()}


#: Said under a grid table that has hover checks (evaluation/hover_check.py).
HOVER_NOTE = ("hovers: the firmware's own PID holding a fixed setpoint, then a 0.2 m step, with no ground-station "
              "controller (evaluation/hover_check.py). A variant that does not hover is beyond what its firmware "
              "gains fly: no setpoint controller can land it, its cells measure the firmware.")


def grid_table(cells: dict[str, dict[str, dict[str, Any]]], scenarios: Sequence[str], label: str,
               hovers: dict[str, str] | None = None) -> str:
    """Markdown: one row per variant, per scenario 'success % / precision m', then failure kinds,
    hand-overs and (given `hovers`: variant -> one line) whether the firmware's PID hovers it."""
    head = ["variant"] + [s.upper() for s in scenarios] + ["failures", "hand-overs"] + (["hovers"] if hovers else [])
    lines = [f"Robustness grid, {label}: success rate / mean precision (m) of the successful landings", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for variant, per in cells.items():
        row = [variant]
        fails: Counter = Counter()
        ho = eps = trials = 0
        for s in scenarios:
            c = per[s]
            prec = "n/a" if c["precision_mean_m"] is None else f"{c['precision_mean_m']:.3f}"
            row.append(f"{100 * c['success_rate']:.0f}% / {prec}")
            fails.update(c["failures"])
            ho += c["handovers"]
            eps += c["episodes_with_handover"]
            trials += c["trials"]
        row.append(", ".join(f"{k} {fails[k]}" for k in FAILURE_KINDS if fails[k]) or "none")
        row.append(f"{eps}/{trials} episodes ({ho})")
        if hovers:
            row.append(hovers.get(variant, "not checked"))
        lines.append("| " + " | ".join(row) + " |")
    if hovers:
        lines += ["", HOVER_NOTE]
    return "\n".join(lines) + "\n"


#: At most this many failed landings are listed under a grid table (the rest are counted).
FAILED_LANDINGS_LISTED = 40


def failed_landings(episodes: Sequence[dict[str, Any]], limit: int = FAILED_LANDINGS_LISTED) -> str:
    """Markdown: every failed landing of a grid (variant, scenario, trial, episode seed, kind and the
    judge's words), so a cell's "other 1" can be read and the episode flown again alone."""
    failed = [e for e in episodes if not e["result"]["success"]]
    if not failed:
        return "Failed landings: none.\n"
    failed.sort(key=lambda e: (str(e.get("variant")), e["scenario"], e["trial"]))
    lines = [f"Failed landings ({len(failed)}):", ""]
    for e in failed[:limit]:
        r = e["result"]
        lines.append(f"- {e.get('variant')} {e['scenario'].upper()} trial {e['trial']} (episode seed "
                     f"{e.get('episode_seed')}): {failure_kind(r)} - {r['outcome']}")
    if len(failed) > limit:
        lines.append(f"- and {len(failed) - limit} more (grid.json, `episodes`)")
    return "\n".join(lines) + "\n"


def plot_heatmap(cells: dict[str, dict[str, dict[str, Any]]], scenarios: Sequence[str], title: str,
                 path: Path) -> Path:
    """Two heatmaps side by side (variants x scenarios): success rate and mean precision, annotated."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    variants = list(cells)
    succ = np.array([[100 * cells[v][s]["success_rate"] for s in scenarios] for v in variants])
    prec = np.array([[np.nan if cells[v][s]["precision_mean_m"] is None else 100 * cells[v][s]["precision_mean_m"]
                      for s in scenarios] for v in variants])
    fig, axes = plt.subplots(1, 2, figsize=(10, 0.45 * len(variants) + 1.8))
    panels = ((axes[0], succ, "landing success (%)", "RdYlGn", (0, 100), "{:.0f}"),
              (axes[1], prec, "mean precision (cm), successful landings", "RdYlGn_r", (0, 10), "{:.1f}"))
    for ax, data, name, cmap, (lo, hi), fmt in panels:
        im = ax.imshow(data, cmap=cmap, vmin=lo, vmax=hi, aspect="auto")
        ax.set_xticks(range(len(scenarios)), [s.upper() for s in scenarios])
        ax.set_yticks(range(len(variants)), variants if ax is axes[0] else [""] * len(variants))
        ax.set_title(name, fontsize=9)
        for i in range(len(variants)):
            for j in range(len(scenarios)):
                v = data[i, j]
                ax.text(j, i, "n/a" if not np.isfinite(v) else fmt.format(v), ha="center", va="center", fontsize=7)
        fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
