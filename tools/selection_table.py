"""Print a recipe run's checkpoint selections as markdown tables (one per stage that selects).

    python tools/selection_table.py runs/lander

Reads OUT/NN-stage/selection.json (written by `lander-hil train --recipe`, policy/selection.py):
each candidate's verdict, its worst hovering grid cell and the nominal precision per scenario on
the selection seeds, and the choice with its reason.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def stage_table(doc: dict) -> str:
    rule = doc["rule"]
    scenarios = list(doc["scores"][0]["nominal_precision_m"]) if doc["scores"] else []
    flown = (f"grid {rule['grid']} seed {rule['grid_seed']} x {rule['grid_trials']}" if rule.get("grid")
             else "no grid (the nominal drone alone)")
    lines = [f"Selection seeds: {flown}, nominal seed "
             f"{rule['nominal_seed']} x {rule['nominal_trials']}; cell limit {rule['max_cell_precision_m']} m, "
             f"replace margin {rule['replace_margin']:.0%}"
             + (f"; focus grid {rule['focus_grid']} seed {rule['focus_grid_seed']} x {rule['focus_grid_trials']}"
                if rule.get("focus_grid") else "") + ".", "",
             "| candidate | rule | worst hovering cell | nominal " + " / ".join(s.upper() for s in scenarios)
             + " (mean) |", "|---|---|---|---|"]
    chosen = doc["chosen"]["label"]
    for s in doc["scores"]:
        nominal = " / ".join("-" if p is None else f"{p:.4f}" for p in s["nominal_precision_m"].values())
        verdict = "passes" if s["passes"] else f"fails: {s['why_not']}"
        label = f"**{s['label']}**" if s["label"] == chosen else s["label"]
        worst = f"{s['worst_precision_m']:.3f} m ({s['worst_precision_cell']})" if s["hovering_trials"] else "- (no grid)"
        lines.append(f"| {label} | {verdict} | {worst} | {nominal} ({s['nominal_mean_m']:.4f}) |")
    lines += ["", f"Chosen: {chosen} - {doc['reason']}" + ("" if doc["chosen"]["passed"] else " (does not pass)")]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="a recipe's output folder (lander-hil train --recipe ... --out RUN)")
    args = parser.parse_args(argv)
    found = sorted(args.run.glob("*/selection.json"))
    if not found:
        print(f"{args.run}: no stage has a selection.json (no stage with a select: block has finished)",
              file=sys.stderr)
        return 1
    for path in found:
        print(f"### {path.parent.name}\n\n{stage_table(json.loads(path.read_text(encoding='utf-8')))}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
