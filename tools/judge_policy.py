"""Fly a policy's judging set and print the issue's three bars (issue #13, section 4).

A training run's file is judged on seeds no one used to choose it: the nominal drone's four
scenarios x 100, LMPL x 1000, the robustness grid x 5 at one or more seeds and the low-thrust-margin
grid x 10, runtime assurance off (the policy alone).  This script flies that set for every
controller named (a folder already flown is kept, so a stopped judging resumes), then prints, per
controller, the bars the sessions' rules use (docs/robustness/session-14-rules.md):

1. nominal: >= 99.5 % landed in each scenario (100 trials: all; LMPL x 1000: >= 995);
2. nominal mean precision in each scenario no worse than the `--no-worse-than` controller's
   (`ppo-s6`, the shipped file when the issue was written) and better than the `--better-than`
   one's (the EKF-PID tracker), LMPL judged on its 1000 trials;
3. every grid, every seed: each variant the firmware can hover landed >= 98 % of its trials in
   every cell, no flip, every cell's mean precision <= 0.05 m.

    python tools/judge_policy.py --out runs/judge --nominal-seed 229 --lmpl-seed 907 \\
        --grid-seeds 233,239 --low-margin-seed 241 mine=runs/scratch-s1/model.pt shipped ppo-s6 tracker

A controller is NAME=POLICY (a policy file), a shipped policy's name (`shipped`, `ppo-s6`) or
`tracker`.  The paired comparison to the shipped file is `tools/compare_precision.py` on the same
folders (the script prints the command).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

from lander_hil.config.flight import SCENARIOS
from lander_hil.evaluation.bars import MAX_CELL_PRECISION_M, MIN_CELL_SUCCESS, MIN_NOMINAL_SUCCESS
from lander_hil.evaluation.grid import variant_hovers


@dataclass
class Verdict:
    """One bar's outcome: passed, and the reasons it did not (empty when it did)."""
    passed: bool = True
    reasons: list[str] = field(default_factory=list)

    def fail(self, reason: str) -> None:
        self.passed = False
        self.reasons.append(reason)

    def describe(self) -> str:
        return "passes" if self.passed else "FAILS: " + "; ".join(self.reasons)


def nominal_figures(nominal: dict, lmpl_long: dict | None) -> dict[str, tuple[int, int, float | None]]:
    """scenario -> (landed, trials, mean precision m) from `eval` results.json documents; LMPL from the
    long run when there is one."""
    out = {}
    for sc in SCENARIOS:
        s = (lmpl_long if sc == "lmpl" and lmpl_long is not None else nominal)["summary"].get(sc)
        if s is not None:
            out[sc] = (int(s["successes"]), int(s["trials"]), s["precision_m"]["mean"])
    return out


def bar_success(figures: dict[str, tuple[int, int, float | None]]) -> Verdict:
    v = Verdict()
    for sc, (landed, trials, _) in figures.items():
        if trials == 0 or landed / trials < MIN_NOMINAL_SUCCESS:
            v.fail(f"{sc.upper()} landed {landed}/{trials}")
    if not figures:
        v.fail("no nominal results")
    return v


def bar_precision(mine: dict, no_worse_than: dict | None, better_than: dict | None,
                  names: tuple[str, str]) -> Verdict:
    v = Verdict()
    for sc, (_, _, mean) in mine.items():
        if mean is None:
            v.fail(f"{sc.upper()}: no landing")
            continue
        ref = no_worse_than.get(sc) if no_worse_than else None
        if ref is not None and ref[2] is not None and mean > ref[2]:
            v.fail(f"{sc.upper()} {mean:.4f} m worse than {names[0]}'s {ref[2]:.4f}")
        base = better_than.get(sc) if better_than else None
        if base is not None and base[2] is not None and mean >= base[2]:
            v.fail(f"{sc.upper()} {mean:.4f} m not better than {names[1]}'s {base[2]:.4f}")
    return v


def bar_grid(grids: dict[str, dict]) -> tuple[Verdict, dict[str, str]]:
    """Bar 3 over every grid.json document (label -> doc), and a one-line summary per grid."""
    v = Verdict()
    lines = {}
    for label, doc in grids.items():
        hovering = {name for name, hovers in variant_hovers(doc).items() if hovers}
        landed = trials = flips = over = 0
        worst = (0.0, "-")
        for variant, cells in doc["cells"].items():
            if variant not in hovering:
                continue
            for sc, cell in cells.items():
                where = f"{label} {variant} {sc.upper()}"
                landed += cell["successes"]
                trials += cell["trials"]
                flip = int(cell["failures"].get("flip", 0))
                flips += flip
                if cell["trials"] and cell["successes"] / cell["trials"] < MIN_CELL_SUCCESS:
                    v.fail(f"{where} landed {cell['successes']}/{cell['trials']} {cell['failures']}")
                elif flip:
                    v.fail(f"{where}: {flip} flip(s)")
                mean = cell.get("precision_mean_m")
                if mean is not None and mean > worst[0]:
                    worst = (mean, f"{variant} {sc.upper()}")
                if mean is not None and mean > MAX_CELL_PRECISION_M:
                    over += 1
                    v.fail(f"{where} mean {mean:.4f} m")
        lines[label] = (f"{landed}/{trials} hovering landed, {flips} flips, {over} cells over "
                        f"{MAX_CELL_PRECISION_M} m, worst {worst[0]:.3f} m ({worst[1]})")
    if not grids:
        v.fail("no grid results")
    return v, lines


@dataclass(frozen=True)
class Flight:
    """One `lander-hil eval` of the judging set: its folder's suffix and its arguments."""
    tag: str
    args: tuple[str, ...]
    grid: bool


def judging_set(args: argparse.Namespace) -> list[Flight]:
    flights = [Flight(f"nom{args.nominal_seed}", ("--trials", str(args.nominal_trials), "--seed", str(args.nominal_seed)), False)]
    if args.lmpl_seed is not None:
        flights.append(Flight(f"lmpl{args.lmpl_seed}", ("--scenarios", "lmpl", "--trials", str(args.lmpl_trials),
                                                          "--seed", str(args.lmpl_seed)), False))
    for seed in args.grid_seeds:
        flights.append(Flight(f"grid{seed}", ("--grid", "grids/robustness.yaml", "--trials", str(args.grid_trials),
                                              "--seed", str(seed)), True))
    if args.low_margin_seed is not None:
        flights.append(Flight(f"lm{args.low_margin_seed}", ("--grid", "grids/low-margin.yaml", "--trials",
                                                             str(args.low_margin_trials), "--seed",
                                                             str(args.low_margin_seed)), True))
    return flights


def controller_args(spec: str) -> tuple[str, list[str]]:
    name, sep, policy = spec.partition("=")
    if not name or "/" in name:
        raise SystemExit(f"judge_policy: {spec!r}: expected NAME=POLICY, a shipped policy's name or 'tracker'")
    if name == "tracker" and not sep:
        return name, ["--controller", "tracker"]
    return name, ["--controller", "policy", "--policy", policy if sep else name, "--assurance", "off"]


def result_file(folder: Path, grid: bool) -> Path:
    return folder / ("grid.json" if grid else "results.json")


def fly(out: Path, name: str, ctrl: list[str], flights: list[Flight], workers: int) -> None:
    root = Path(__file__).resolve().parents[1]
    for i, f in enumerate(flights):
        folder = out / f"{name}-{f.tag}"
        if result_file(folder, f.grid).exists():
            print(f"[{name}] {f.tag}: flown before ({folder})", flush=True)
            continue
        cmd = [sys.executable, "-m", "lander_hil", "eval", "--no-progress", "--plots", "0",
               "--workers", str(workers), *ctrl, *f.args, "--out", str(folder)]
        print(f"[{name}] {i + 1}/{len(flights)} {f.tag}: {' '.join(cmd[1:])}", flush=True)
        log = out / f"{name}-{f.tag}.log"
        with log.open("w") as fh:
            rc = subprocess.call(cmd, cwd=root, stdout=fh, stderr=subprocess.STDOUT)
        if rc != 0:
            raise SystemExit(f"judge_policy: {name} {f.tag} failed (exit {rc}); its output: {log}")


def _load(path: Path) -> dict | None:
    return json.loads(path.read_text()) if path.exists() else None


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("controllers", nargs="+", metavar="NAME=POLICY|NAME",
                   help="policy files to judge (NAME=PATH), shipped policies by name, 'tracker'")
    p.add_argument("--out", type=Path, required=True, help="folder for the eval folders (kept: reruns resume)")
    p.add_argument("--nominal-seed", type=int, required=True)
    p.add_argument("--nominal-trials", type=int, default=100)
    p.add_argument("--lmpl-seed", type=int, help="LMPL x --lmpl-trials at this seed (bar 2's LMPL)")
    p.add_argument("--lmpl-trials", type=int, default=1000)
    p.add_argument("--grid-seeds", type=lambda s: [int(x) for x in s.split(",")], default=[],
                   help="robustness grid seeds, comma-separated")
    p.add_argument("--grid-trials", type=int, default=5)
    p.add_argument("--low-margin-seed", type=int, help="grids/low-margin.yaml at this seed")
    p.add_argument("--low-margin-trials", type=int, default=10)
    p.add_argument("--no-worse-than", default="ppo-s6", help="bar 2's reference controller (default ppo-s6)")
    p.add_argument("--better-than", default="tracker", help="bar 2's baseline (default tracker)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--no-fly", action="store_true", help="only read what is flown")
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    flights = judging_set(args)
    ctrls = [controller_args(spec) for spec in args.controllers]
    if not args.no_fly:
        for name, ctrl in ctrls:
            fly(args.out, name, ctrl, flights, args.workers)
    nominal = {}
    for name, _ in ctrls:
        nom = _load(result_file(args.out / f"{name}-{flights[0].tag}", False))
        lm = _load(result_file(args.out / f"{name}-lmpl{args.lmpl_seed}", False)) if args.lmpl_seed else None
        nominal[name] = nominal_figures(nom, lm) if nom else None
    for name, _ in ctrls:
        print(f"\n== {name}")
        if nominal[name] is None:
            print(f"  not flown: {args.out / (name + '-' + flights[0].tag)}")
            continue
        print("  nominal: " + " / ".join(f"{sc.upper()} {a}/{b} {m:.4f} m" if m is not None else f"{sc.upper()} {a}/{b}"
                                         for sc, (a, b, m) in nominal[name].items()))
        print(f"  bar 1 (>= {MIN_NOMINAL_SUCCESS:.1%} landed each): {bar_success(nominal[name]).describe()}")
        if name not in (args.no_worse_than, args.better_than):
            b2 = bar_precision(nominal[name], nominal.get(args.no_worse_than), nominal.get(args.better_than),
                               (args.no_worse_than, args.better_than))
            missing = [n for n in (args.no_worse_than, args.better_than) if nominal.get(n) is None]
            print(f"  bar 2 (precision no worse than {args.no_worse_than}, better than {args.better_than}): "
                  f"{b2.describe()}" + (f" (not flown: {', '.join(missing)})" if missing else ""))
        grids = {f.tag: doc for f in flights if f.grid
                 for doc in [_load(result_file(args.out / f"{name}-{f.tag}", True))] if doc is not None}
        b3, lines = bar_grid(grids)
        for label, line in lines.items():
            print(f"  {label}: {line}")
        print(f"  bar 3 (every hovering cell >= {MIN_CELL_SUCCESS:.0%}, no flip, mean <= {MAX_CELL_PRECISION_M} m): "
              f"{b3.describe()}")
    others = [n for n, _ in ctrls if n not in ("shipped", "tracker")]
    if "shipped" in nominal and others:
        print("\npaired against the shipped file (the same episodes):")
        for f in flights:
            if not f.grid:
                print("  python tools/compare_precision.py " + " ".join(
                    f"{n}={args.out / (n + '-' + f.tag)}" for n in ["shipped", *others]))
        grid_tags = [f.tag for f in flights if f.grid]
        if grid_tags:
            print("  python tools/compare_precision.py --grid " + " ".join(
                f"{n}=" + ",".join(str(args.out / (n + '-' + t)) for t in grid_tags) for n in ["shipped", *others]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
