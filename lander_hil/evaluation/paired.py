"""Two controllers over the same episodes: paired precision differences and pooled grid figures.

`lander-hil eval` draws every episode (pad path, start, wind, noise) from (seed, scenario, trial),
so two controllers flown with the same `--seed` and `--trials` meet the same episodes. One seed of
100 trials does not settle a millimetre between two means (the moving pads' means are carried by a
few reversal landings far off), but the difference episode by episode does: this module pairs
episodes by their seed and bootstraps the mean difference. It also pools a controller's grid
evaluations cell by cell, over the variants the firmware can hover. `tools/compare_precision.py`
prints these; `tools/judge_policy.py` decides "the same quality as the shipped file" with them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Iterable

import numpy as np

from lander_hil.evaluation.grid import summarise_cell, variant_hovers

#: (scenario, episode seed) -> an episode's result (`results.json` "result").
Episodes = dict[tuple[str, int], dict[str, Any]]


def episodes_of(results_doc: dict[str, Any]) -> Episodes:
    """The episodes of one `eval --out` results.json document, keyed for pairing."""
    return {(e["scenario"], int(e["episode_seed"])): e["result"] for e in results_doc.get("episodes", [])}


def bootstrap_interval(values: np.ndarray, rng: np.random.Generator, boot: int) -> tuple[float, float]:
    """Bootstrap 95 % interval of the mean (nan, nan for fewer than two values)."""
    if len(values) < 2:
        return float("nan"), float("nan")
    means = rng.choice(values, size=(boot, len(values)), replace=True).mean(axis=1)
    lo, hi = np.percentile(means, [2.5, 97.5])
    return float(lo), float(hi)


@dataclass(frozen=True)
class PairedDifference:
    """Mean of (other - reference) precision (m) over the episodes both landed, with its 95 % interval;
    `unpaired`: the other's episodes of the scenario the reference did not fly."""

    mean_m: float
    low_m: float
    high_m: float
    pairs: int
    unpaired: int

    @property
    def significantly_worse(self) -> bool:
        """The whole interval above zero: the other controller lands further off, beyond the noise."""
        return self.low_m > 0.0

    def describe(self) -> str:
        return f"{self.mean_m * 1000:+.1f} mm ({self.low_m * 1000:+.1f} to {self.high_m * 1000:+.1f}), {self.pairs} pairs"


def paired_difference(reference: Episodes, other: Episodes, scenario: str, rng: np.random.Generator,
                      boot: int) -> PairedDifference | None:
    """`other` - `reference` in `scenario`, episode by episode (None: no episode both landed)."""
    mine = {k: r for k, r in other.items() if k[0] == scenario}
    keys = sorted(set(mine) & {k for k in reference if k[0] == scenario})
    both = [(reference[k]["precision_m"], mine[k]["precision_m"]) for k in keys
            if reference[k]["success"] and mine[k]["success"]]
    if not both:
        return None
    diff = np.array([b - a for a, b in both])
    lo, hi = bootstrap_interval(diff, rng, boot)
    return PairedDifference(float(diff.mean()), lo, hi, len(both), len(mine) - len(keys))


@dataclass(frozen=True)
class PooledGrid:
    """A controller's grid evaluations pooled cell by cell ((variant, scenario) over every document),
    the variants the firmware cannot hover left out."""

    trials: int
    landed: int
    flips: int
    #: (pooled mean precision m, "variant SCENARIO", trials), worst first; cells with a landing only.
    cell_means: tuple[tuple[float, str, int], ...]
    worst_rate: float
    worst_rate_cell: str

    @property
    def failed(self) -> int:
        return self.trials - self.landed

    def cells_over(self, max_cell_m: float) -> int:
        return sum(1 for m, _, _ in self.cell_means if m > max_cell_m)


def pool_grids(grid_docs: Iterable[dict[str, Any]]) -> PooledGrid:
    """Pool `eval --grid` grid.json documents; a variant counts as hovering only if every check says so."""
    cells: dict[tuple[str, str], list[dict[str, Any]]] = {}
    hovers: dict[str, bool] = {}
    for doc in grid_docs:
        for variant, hovered in variant_hovers(doc).items():
            hovers[variant] = hovers.get(variant, True) and hovered
        for e in doc["episodes"]:
            cells.setdefault((e["variant"], e["scenario"]), []).append(e)
    trials = landed = flips = 0
    means: list[tuple[float, str, int]] = []
    worst = (1.0, "")
    for (variant, scenario), episodes in sorted(cells.items()):
        if not hovers.get(variant, True):
            continue
        cell = summarise_cell(episodes)          # the same summary `eval --grid` writes per cell
        trials += cell["trials"]
        landed += cell["successes"]
        flips += cell["failures"].get("flip", 0)
        if cell["success_rate"] < worst[0]:
            worst = (cell["success_rate"], f"{variant} {scenario.upper()}")
        if cell["precision_mean_m"] is not None:
            means.append((cell["precision_mean_m"], f"{variant} {scenario.upper()}", cell["trials"]))
    means.sort(reverse=True)
    return PooledGrid(trials, landed, flips, tuple(means), worst[0], worst[1])
