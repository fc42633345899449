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

Then, for each controller but the shipped file and the tracker, whether it is **of the same quality
as the shipped file** on the same episodes (docs/robustness/session-16-rules.md, section 1):

- Q1: bar 1, and none of the five paired precision differences to the shipped file (SPL, LMPL, CMPL,
  CTL x 100, LMPL x 1000; `lander_hil/evaluation/paired.py`) significantly worse: each 95 %
  bootstrap interval reaches 0 or below;
- Q2: pooled over the robustness grid seeds (cell by cell) and the low-margin grid, no more failed
  hovering landings than the shipped file, no more flips, no more cells over 0.05 m.

A controller is NAME=POLICY (a policy file), a shipped policy's name (`shipped`, `ppo-s6`) or
`tracker`.  The full tables behind Q1 and Q2 are `tools/compare_precision.py` on the same folders
(the script prints the commands; its intervals come from one bootstrap stream over all rows, Q1's
from one per comparison, so a last digit may differ).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lander_hil.config.flight import SCENARIOS
from lander_hil.evaluation.bars import MAX_CELL_PRECISION_M, MIN_CELL_SUCCESS, MIN_NOMINAL_SUCCESS
from lander_hil.evaluation.grid import variant_hovers
from lander_hil.evaluation.paired import episodes_of, paired_difference, pool_grids

#: Bootstrap resamples of Q1's paired intervals (compare_precision.py's default).
BOOTSTRAP_RESAMPLES = 4000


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


def same_precision(mine: dict[str, dict], shipped: dict[str, dict], nominal_tag: str,
                   lmpl_tag: str | None) -> tuple[Verdict, list[str]]:
    """Q1's paired half: `mine` / `shipped`: flight tag -> results.json document. Each comparison
    bootstraps from its own stream (seed 0), so its verdict does not depend on what else is compared."""
    v, lines = Verdict(), []
    pairs = [(sc.upper(), nominal_tag, sc) for sc in SCENARIOS]
    if lmpl_tag is not None:
        pairs.append(("LMPL x 1000", lmpl_tag, "lmpl"))
    for label, tag, sc in pairs:
        if tag not in mine or tag not in shipped:
            v.fail(f"{label}: not flown")
            continue
        d = paired_difference(episodes_of(shipped[tag]), episodes_of(mine[tag]), sc,
                              np.random.default_rng(0), BOOTSTRAP_RESAMPLES)
        if d is None:
            v.fail(f"{label}: no episode both landed")
            continue
        lines.append(f"{label} {d.describe()}")
        if d.significantly_worse:
            v.fail(f"{label} {d.describe()}: significantly worse")
    return v, lines


def same_robustness(mine: dict[str, dict], shipped: dict[str, dict], grid_tags: list[str],
                    low_margin_tag: str | None) -> tuple[Verdict, str]:
    """Q2: flight tag -> grid.json document; the robustness grid's seeds pooled cell by cell, the
    low-margin grid's cells on their own; failed hovering landings, flips and cells over the bar
    summed over both, each no more than the shipped file's."""
    def totals(docs: dict[str, dict]) -> tuple[int, int, int, int]:
        groups = [[docs[t] for t in grid_tags if t in docs]]
        if low_margin_tag is not None and low_margin_tag in docs:
            groups.append([docs[low_margin_tag]])
        pooled = [pool_grids(g) for g in groups if g]
        return (sum(p.failed for p in pooled), sum(p.flips for p in pooled),
                sum(p.cells_over(MAX_CELL_PRECISION_M) for p in pooled), sum(p.trials for p in pooled))

    v = Verdict()
    wanted = grid_tags + ([low_margin_tag] if low_margin_tag else [])
    missing = [t for t in wanted if t not in mine or t not in shipped]
    if missing or not wanted:
        v.fail("not flown: " + (", ".join(missing) or "no grid"))
        return v, ""
    m, r = totals(mine), totals(shipped)
    for i, what in enumerate(("failed hovering landings", "flips", f"cells over {MAX_CELL_PRECISION_M} m")):
        if m[i] > r[i]:
            v.fail(f"{m[i]} {what} against the shipped file's {r[i]}")
    line = (f"failed {m[0]} / {m[3]}, flips {m[1]}, cells over {m[2]}; "
            f"shipped failed {r[0]} / {r[3]}, flips {r[1]}, cells over {r[2]}")
    return v, line


@dataclass(frozen=True)
class Flight:
    """One `lander-hil eval` of the judging set: its folder's suffix and its arguments."""
    tag: str
    args: tuple[str, ...]
    grid: bool


def arrival_median(docs: list[dict]) -> float | None:
    """Median touchdown speed (m/s) of the landed episodes of eval results (results.json or grid.json
    documents); None where none records it (folders flown before session 20).  Informational: the
    learned files' hard arrivals are how their low-margin landings fail (failure-mechanisms.md)."""
    speeds = [e["result"]["touchdown_speed_mps"] for d in docs for e in d.get("episodes", [])
              if e["result"].get("success") and e["result"].get("touchdown_speed_mps") is not None]
    return float(np.median(speeds)) if speeds else None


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
        nominal_docs = [d for f in flights if not f.grid
                        for d in [_load(result_file(args.out / f"{name}-{f.tag}", False))] if d is not None]
        arrivals = {"nominal": arrival_median(nominal_docs), "grids": arrival_median(list(grids.values()))}
        print("  arrival (median touchdown speed of the landings, informational): " + ", ".join(
            f"{k} {v:.2f} m/s" if v is not None else f"{k} not recorded" for k, v in arrivals.items()))
    others = [n for n, _ in ctrls if n not in ("shipped", "tracker")]
    if "shipped" in nominal and others:
        tags = {f.tag: f.grid for f in flights}
        docs = {name: {t: doc for t, grid in tags.items()
                       for doc in [_load(result_file(args.out / f"{name}-{t}", grid))] if doc is not None}
                for name in ["shipped", *others]}
        lm_tag = f"lm{args.low_margin_seed}" if args.low_margin_seed is not None else None
        grid_tags = [f.tag for f in flights if f.grid and f.tag != lm_tag]
        print("\nthe same quality as the shipped file? (the same episodes; session-16 rules, section 1)")
        for name in others:
            if nominal[name] is None:
                continue
            q1, lines = same_precision(docs[name], docs["shipped"], flights[0].tag,
                                       f"lmpl{args.lmpl_seed}" if args.lmpl_seed is not None else None)
            b1 = bar_success(nominal[name])
            if not b1.passed:
                q1.fail("bar 1: " + "; ".join(b1.reasons))
            q2, line = same_robustness(docs[name], docs["shipped"], grid_tags, lm_tag)
            print(f"== {name}\n  paired vs shipped: {'; '.join(lines)}\n  Q1 (bar 1, no paired precision "
                  f"significantly worse): {q1.describe()}\n  pooled: {line}\n  Q2 (no more failed landings, "
                  f"flips, cells over): {q2.describe()}\n  the same quality: {'yes' if q1.passed and q2.passed else 'no'}")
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
