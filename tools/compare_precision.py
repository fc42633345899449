"""Compare controllers' landing precision over the same episodes, pooled across eval seeds.

One seed of 100 trials does not settle a difference of a millimetre: the moving pads' means are
carried by a few reversal landings 0.07-0.17 m off.  `lander-hil eval` draws every episode (pad
path, start, wind, noise) from (seed, scenario, trial), so two controllers flown with the same
`--seed` and `--trials` meet the same episodes; this script pairs them by episode seed and prints,
per scenario, each controller's landed count and pooled mean precision (m) with a bootstrap 95 %
interval, and each controller's paired difference to the first one (m; < 0: more precise), with
its interval, over the episodes both landed.

    python tools/compare_precision.py robust=runs/r1,runs/r17 ppo-s6=runs/p1,runs/p17 [--boot 4000]

Each DIR is an `eval --out` folder (its results.json).  Episodes one controller has and the
other lacks are reported, not silently dropped.  With `--grid`, each DIR is a `eval --grid --out`
folder (its grid.json) and the table is per controller over the pooled cells of the variants the
firmware can hover: landed, flips, the worst cells' pooled mean precision and how many are above
`--max-cell-m` (0.05 m, the issue's bar).  Five trials of a cell do not settle a mean either.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from lander_hil.config.flight import SCENARIOS
from lander_hil.evaluation.bars import MAX_CELL_PRECISION_M
from lander_hil.evaluation.paired import Episodes, bootstrap_interval, episodes_of, paired_difference, pool_grids


def load(dirs: list[str]) -> Episodes:
    """(scenario, episode seed) -> the episode's result, over every results.json named."""
    episodes: Episodes = {}
    for d in dirs:
        path = Path(d) / "results.json" if Path(d).is_dir() else Path(d)
        if not path.exists():
            sys.exit(f"compare_precision: {path} not found (an `lander-hil eval --out` folder or its results.json)")
        episodes |= episodes_of(json.loads(path.read_text()))
    return episodes


def grid_summary(name: str, dirs: list[str], max_cell_m: float) -> str:
    """One table row: the pooled cells of the hovering variants over every grid.json named."""
    docs = []
    for d in dirs:
        path = Path(d) / "grid.json" if Path(d).is_dir() else Path(d)
        if not path.exists():
            sys.exit(f"compare_precision: {path} not found (an `lander-hil eval --grid --out` folder or its grid.json)")
        docs.append(json.loads(path.read_text()))
    pooled = pool_grids(docs)
    worst = "; ".join(f"{label} {m:.4f} ({k})" for m, label, k in pooled.cell_means[:3])
    rate = f"{pooled.worst_rate:.0%} ({pooled.worst_rate_cell})" if pooled.worst_rate_cell else "100 %"
    return (f"| {name} | {pooled.landed}/{pooled.trials} | {rate} | {pooled.flips} | {worst} | "
            f"{pooled.cells_over(max_cell_m)} |")


def _specs(parser: argparse.ArgumentParser, specs: list[str]) -> list[tuple[str, list[str]]]:
    """NAME=DIR[,DIR...] arguments as (name, folders)."""
    out = []
    for spec in specs:
        name, sep, dirs = spec.partition("=")
        if not sep or not dirs:
            parser.error(f"{spec!r}: expected NAME=DIR[,DIR...]")
        out.append((name, dirs.split(",")))
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("controllers", nargs="+", metavar="NAME=DIR[,DIR...]",
                        help="a label and its eval folders; the first is the reference for the paired differences")
    parser.add_argument("--boot", type=int, default=4000, help="bootstrap resamples (default 4000)")
    parser.add_argument("--seed", type=int, default=0, help="the bootstrap's random seed")
    parser.add_argument("--grid", action="store_true", help="the folders are grid evaluations (grid.json)")
    parser.add_argument("--max-cell-m", type=float, default=MAX_CELL_PRECISION_M,
                        help=f"a cell's mean precision bar (m; default {MAX_CELL_PRECISION_M}, the issue's)")
    args = parser.parse_args(argv)
    if args.grid:
        print("| controller | hovering landings | worst cell's landed rate | flips | worst cells' pooled mean, m (trials) "
              f"| cells above {args.max_cell_m} m |")
        print("|---|---|---|---|---|---|")
        for name, dirs in _specs(parser, args.controllers):
            print(grid_summary(name, dirs, args.max_cell_m))
        return 0
    runs = [(name, load(dirs)) for name, dirs in _specs(parser, args.controllers)]
    rng = np.random.default_rng(args.seed)
    ref_name, ref = runs[0]
    print(f"| scenario | controller | landed | mean precision (95 % interval), m | paired vs {ref_name} (95 %), m |")
    print("|---|---|---|---|---|")
    for scenario in SCENARIOS:
        for name, eps in runs:
            mine = {k: r for k, r in eps.items() if k[0] == scenario}
            if not mine:
                continue
            landed = np.array([r["precision_m"] for r in mine.values() if r["success"]], dtype=float)
            lo, hi = bootstrap_interval(landed, rng, args.boot)
            mean = f"{landed.mean():.4f} ({lo:.4f}-{hi:.4f})" if len(landed) else "-"
            paired = ""
            if name != ref_name:
                d = paired_difference(ref, eps, scenario, rng, args.boot)
                if d is not None:
                    paired = f"{d.mean_m:+.4f} ({d.low_m:+.4f} to {d.high_m:+.4f}), {d.pairs} pairs"
                    if d.unpaired:
                        paired += f", {d.unpaired} episodes not in {ref_name}"
                else:
                    missing = sum(1 for k in mine if k not in ref)
                    paired = f"no common landed episodes ({missing} not in {ref_name})"
            print(f"| {scenario.upper()} | {name} | {len(landed)}/{len(mine)} | {mean} | {paired} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
