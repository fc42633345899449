"""Choosing a training stage's checkpoint by a written rule, inside the recipe (`select:`).

A stage's last weights are not its best: robustness comes early and nominal precision drifts from
one checkpoint to the next (docs/robustness/robust-policy.md).  A recipe stage with a ``select:``
block therefore ends by flying some of its checkpoints - and the policy the stage started from, the
*incumbent* - on **selection seeds** (never the seeds results are reported on): the robustness grid
with runtime assurance off, and the nominal drone in every scenario.  The rule:

1. every grid variant that hovers (the grid's hover check) landed in every trial, with no flip, and
   the nominal drone landed in at least ``min_nominal_success`` of the trials of each scenario;
2. no hovering cell's mean precision above ``max_cell_precision_m``;

   (1) and (2) hold on the *focus grid* too when the rule names one (``focus_grid``): a second grid
   flown with more trials a cell (``focus_grid_trials``, at its own ``focus_grid_seed``), for the
   low-thrust-margin drones where five trials a cell let a flip through (session 13: a selection
   passed on 5 trials, a fresh seed flipped the heavy, weak, slow drone);
3. of the candidates that pass, the best mean of the nominal precisions per scenario; a checkpoint
   replaces an incumbent that passes only if it is better by ``replace_margin`` (a smaller gain is
   within what one checkpoint differs from the next).

A rule with ``grid: null`` flies the nominal drone alone (no grid, no focus grid): test (1) is then
the nominal success alone and (3) the choice, as `ppo-s6` was chosen among its run's checkpoints by
nominal precision (docs/model-provenance/selection.md); for a stage trained on the nominal drone,
whose policies a robustness grid would only rank by the drones they were not trained for.

A rule may name earlier selecting stages (``fallback``): their choices are scored as further
candidates, so a stage that lost what an earlier choice had (a drone it no longer lands) cannot pass
on to the exported file a policy the rule fails while that choice passes.

When no candidate passes, the least bad is taken (fewest failed hovering landings, then flips,
then nominal scenarios below 100 % success, then cells over the precision limit, then the worst
cell, then the nominal mean) and the choice is
marked as not passing: the next stage may still mend it, and the recipe says so at the end.

Everything is written into the stage folder: ``selection/<candidate>.pt`` (the exported policy),
``selection/<candidate>.json`` (its episodes' figures, reused when the same checkpoint is scored again,
so an interrupted selection resumes), and ``selection.json`` (the rule, every score, the choice).
The scoring (`score_candidate`, `choose`) is plain data in, decision out.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import time
from pathlib import Path
from typing import Any, Callable, Sequence

from lander_hil.evaluation.bars import MAX_CELL_PRECISION_M
from lander_hil.provenance import file_sha256

log = logging.getLogger("lander_hil.train")

#: The file a finished selection leaves in its stage folder.
SELECTION_FILE = "selection.json"
#: Label of the policy a stage started from, when it is scored beside the stage's checkpoints.
INCUMBENT = "start"


class SelectionError(ValueError):
    """A selection that cannot be run (names the key or the missing checkpoint)."""


@dataclasses.dataclass(frozen=True)
class SelectionRule:
    """How a stage picks its checkpoint (recipe ``selection:`` defaults, then the stage's ``select:``)."""

    #: The stage's checkpoints to score, by their step counts within the stage.
    checkpoints: tuple[int, ...]
    #: The robustness grid the candidates fly (None: the nominal drone alone, see the module's text).
    grid: str | None = "robustness"
    grid_seed: int = 13
    grid_trials: int = 5
    nominal_seed: int = 3
    nominal_trials: int = 100
    max_cell_precision_m: float = MAX_CELL_PRECISION_M
    min_nominal_success: float = 0.99
    replace_margin: float = 0.10
    #: Score the policy the stage started from as well (it is kept unless beaten by the margin).
    include_start: bool = True
    #: A second grid whose cells must pass (1)-(2) as well, flown with more trials (None: none).
    focus_grid: str | None = None
    focus_grid_seed: int = 19
    focus_grid_trials: int = 10
    #: Earlier selecting stages whose choices are scored beside this stage's candidates (labelled
    #: ``fallback-<stage>``): a later stage that lost what an earlier choice had cannot ship it.
    fallback: tuple[str, ...] = ()

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self) | {"checkpoints": list(self.checkpoints), "fallback": list(self.fallback)}


_RULE_KEYS = {f.name for f in dataclasses.fields(SelectionRule)}


def selection_rule(defaults: dict[str, Any], stage: dict[str, Any], where: str, stage_steps: int) -> SelectionRule:
    """The rule from the recipe's ``selection:`` mapping and a stage's ``select:`` mapping."""
    for doc, what in ((defaults, "selection"), (stage, "select")):
        bad = sorted(set(doc) - _RULE_KEYS)
        if bad:
            raise SelectionError(f"{where}: {what}: unknown key(s) {bad}; known: {sorted(_RULE_KEYS)}")
    doc = {**defaults, **stage}
    steps = doc.get("checkpoints")
    if (not isinstance(steps, list) or not steps
            or not all(isinstance(s, int) and not isinstance(s, bool) and 0 < s <= stage_steps for s in steps)):
        raise SelectionError(f"{where}: select.checkpoints must be a non-empty list of step counts within the "
                             f"stage's {stage_steps} steps, got {steps!r}")
    doc["checkpoints"] = tuple(sorted(set(steps)))
    for key in ("grid_seed", "nominal_seed", "focus_grid_seed"):
        if key in doc and (isinstance(doc[key], bool) or not isinstance(doc[key], int)):
            raise SelectionError(f"{where}: {key} must be an integer, got {doc[key]!r}")
    for key in ("grid_trials", "nominal_trials", "focus_grid_trials"):
        if key in doc and (isinstance(doc[key], bool) or not isinstance(doc[key], int) or doc[key] < 1):
            raise SelectionError(f"{where}: {key} must be a positive integer, got {doc[key]!r}")
    for key, lo, hi in (("max_cell_precision_m", 0.0, 1.0), ("min_nominal_success", 0.0, 1.0),
                        ("replace_margin", 0.0, 0.9)):
        v = doc.get(key, getattr(SelectionRule, key))
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not lo <= v <= hi:
            raise SelectionError(f"{where}: {key} must be a number in [{lo:g}, {hi:g}], got {v!r}")
    if doc.get("grid") is not None:
        doc["grid"] = str(doc["grid"])
    if doc.get("focus_grid") is not None:
        if "grid" in doc and doc["grid"] is None:
            raise SelectionError(f"{where}: grid: null flies the nominal drone alone; a focus_grid "
                                 f"({doc['focus_grid']}) needs a grid (give one, or focus_grid: null)")
        doc["focus_grid"] = str(doc["focus_grid"])
    fallback = doc.get("fallback", [])
    if not isinstance(fallback, list) or not all(isinstance(n, str) and n for n in fallback):
        raise SelectionError(f"{where}: fallback must be a list of stage names, got {fallback!r}")
    doc["fallback"] = tuple(fallback)
    if "include_start" in doc and not isinstance(doc["include_start"], bool):
        raise SelectionError(f"{where}: include_start must be true or false")
    return SelectionRule(**doc)


@dataclasses.dataclass(frozen=True)
class CandidateScore:
    """One candidate's figures on the selection seeds, and whether it passes the rule."""

    label: str
    policy_file: str
    hovering_trials: int
    hovering_failures: int
    flips: int
    worst_cell: str
    worst_cell_success: float
    cells_over_limit: int
    worst_precision_cell: str
    worst_precision_m: float
    nominal_precision_m: dict[str, float | None]
    nominal_success: dict[str, float]
    nominal_mean_m: float
    passes: bool
    why_not: str

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def describe(self) -> str:
        nominal = " / ".join("-" if p is None else f"{p:.4f}" for p in self.nominal_precision_m.values())
        verdict = "passes" if self.passes else f"fails ({self.why_not})"
        grid = (f"worst hovering cell {self.worst_cell_success:.0%} ({self.worst_cell}), {self.flips} flips, "
                f"worst precision {self.worst_precision_m:.3f} m ({self.worst_precision_cell})"
                if self.hovering_trials else "no grid flown")
        return f"{self.label}: {verdict}; {grid}; nominal {nominal} (mean {self.nominal_mean_m:.4f} m)"


def score_candidate(label: str, policy_file: str, cells: dict[str, dict[str, dict[str, Any]]],
                    hovers: dict[str, bool], nominal: dict[str, dict[str, Any]], rule: SelectionRule) -> CandidateScore:
    """Apply the rule's tests (1) and (2) to a candidate's grid cells (`grid.grid_cells`) and nominal
    summary (`report.summarise_scenario` per scenario); `hovers`: variant -> its hover check passed."""
    trials = failures = flips = over = 0
    worst_rate, worst_cell = 1.0, "-"
    worst_p, worst_p_cell = 0.0, "-"
    for variant, per in cells.items():
        if not hovers.get(variant, True):
            continue        # beyond what the firmware's PID flies: no controller can land it
        for scenario, cell in per.items():
            trials += cell["trials"]
            failures += cell["trials"] - cell["successes"]
            flips += int(cell.get("failures", {}).get("flip", 0))
            rate = cell["successes"] / cell["trials"] if cell["trials"] else 0.0
            if rate < worst_rate:
                worst_rate, worst_cell = rate, f"{variant} {scenario}"
            p = cell.get("precision_mean_m")
            if p is not None and p > worst_p:
                worst_p, worst_p_cell = p, f"{variant} {scenario}"
            if p is not None and p > rule.max_cell_precision_m:
                over += 1
    precision = {s: (v["precision_m"] or {}).get("mean") for s, v in nominal.items()}
    success = {s: v["successes"] / v["trials"] if v["trials"] else 0.0 for s, v in nominal.items()}
    known = [p for p in precision.values() if p is not None]
    mean = sum(known) / len(known) if len(known) == len(precision) and known else math.inf
    why = []
    if failures:
        why.append(f"{failures} of {trials} hovering landings failed")
    if flips:
        why.append(f"{flips} flips")
    low = [s for s, r in success.items() if r < rule.min_nominal_success]
    if low:
        why.append("nominal " + ", ".join(f"{s} {success[s]:.0%}" for s in low))
    if over:
        why.append(f"{over} cells over {rule.max_cell_precision_m:g} m")
    return CandidateScore(label, policy_file, trials, failures, flips, worst_cell, worst_rate, over, worst_p_cell,
                          worst_p, precision, success, mean, not why, "; ".join(why))


def _least_bad(score: CandidateScore) -> tuple[float, ...]:
    return (score.hovering_failures, score.flips, sum(r < 1.0 for r in score.nominal_success.values()),
            score.cells_over_limit, score.worst_precision_m, score.nominal_mean_m)


def choose(scores: Sequence[CandidateScore], rule: SelectionRule) -> tuple[CandidateScore, str]:
    """The rule's choice among `scores` (the incumbent labelled INCUMBENT, if scored), and why."""
    if not scores:
        raise SelectionError("no candidate to choose from")
    passing = [s for s in scores if s.passes]
    start = next((s for s in scores if s.label == INCUMBENT), None)
    if start is not None and start.passes:
        bar = start.nominal_mean_m * (1.0 - rule.replace_margin)
        better = [s for s in passing if s is not start and s.nominal_mean_m <= bar]
        if not better:
            return start, (f"the stage's starting policy passes and no checkpoint beats its nominal mean "
                           f"{start.nominal_mean_m:.4f} m by {rule.replace_margin:.0%} (<= {bar:.4f} m)")
        best = min(better, key=lambda s: s.nominal_mean_m)
        return best, (f"passes and beats the starting policy's nominal mean {start.nominal_mean_m:.4f} m by "
                      f"{1.0 - best.nominal_mean_m / start.nominal_mean_m:.0%}; best of {len(better)} that do")
    if passing:
        best = min(passing, key=lambda s: s.nominal_mean_m)
        return best, f"the best nominal mean of the {len(passing)} candidates that pass"
    best = min(scores, key=_least_bad)
    return best, ("no candidate passes the rule: the least bad (fewest failed hovering landings, then flips, "
                  "nominal scenarios below 100 %, cells over the limit, worst cell, nominal mean)")


@dataclasses.dataclass(frozen=True)
class Candidate:
    """Something to score: a label, the checkpoint (or policy file) it is, and the run.json it belongs to."""

    label: str
    source: Path
    run_file: Path | None


def stage_candidates(folder: Path, rule: SelectionRule, start: Path | None, start_run_file: Path | None) -> list[Candidate]:
    """The stage's checkpoints the rule names (checkpoints/step_N.zip), and the incumbent."""
    ckpts = {}
    for p in (folder / "checkpoints").glob("step_*.zip"):
        try:
            ckpts[int(p.stem[len("step_"):])] = p
        except ValueError:
            continue
    out: list[Candidate] = []
    if rule.include_start and start is not None:
        out.append(Candidate(INCUMBENT, start, start_run_file))
    for steps in rule.checkpoints:
        # a checkpoint is saved at the first env step past each multiple of checkpoint_every
        found = sorted(n for n in ckpts if steps <= n < steps + 4096)
        if not found:
            raise SelectionError(f"{folder}: no checkpoint at {steps} steps for select.checkpoints (has: "
                                 f"{', '.join(str(n) for n in sorted(ckpts)) or 'none'}); checkpoint_every must "
                                 "divide the steps selected")
        out.append(Candidate(f"step_{steps}", ckpts[found[0]], folder / "run.json"))
    return out


@dataclasses.dataclass(frozen=True)
class Selection:
    """What a stage's selection chose: the checkpoint the next stage starts from."""

    label: str
    checkpoint: Path
    run_file: Path | None
    policy_file: Path
    passed: bool
    reason: str

    @property
    def is_start(self) -> bool:
        return self.label == INCUMBENT


def read_selection(folder: Path) -> Selection | None:
    """A finished selection in a stage folder (None when there is none)."""
    path = folder / SELECTION_FILE
    if not path.exists():
        return None
    doc = json.loads(path.read_text(encoding="utf-8"))
    c = doc["chosen"]
    return Selection(c["label"], Path(c["checkpoint"]), Path(c["run_file"]) if c.get("run_file") else None,
                     Path(c["policy_file"]), bool(c["passed"]), str(doc["reason"]))


def _grid_flights(name: str, what: str, prefix: str = ""):
    """A selection grid and its scenarios' flights on its drone, the policy alone; `prefix` renames
    its variants (``focus/heavy``) so that a second grid's cells stay apart from the first's."""
    from lander_hil.evaluation.grid import GridError, load_grid

    try:
        grid = load_grid(name)
    except GridError as exc:
        raise SelectionError(f"{what}: {exc}") from None
    if prefix:
        grid = dataclasses.replace(grid, variants=tuple(dataclasses.replace(v, name=f"{prefix}{v.name}")
                                                        for v in grid.variants))
    return grid, _policy_alone_flights(grid.scenarios, grid.drone)


#: What the focus grid's variants are called in the scores (``focus/heavy-weak-slow``).
FOCUS_PREFIX = "focus/"


def _policy_alone_flights(scenarios: Sequence[str], drone: str | None) -> dict[str, Any]:
    """The scenarios' flights on `drone` (None: the flight files' own, the nominal drone), runtime
    assurance off: a selection scores the policy alone."""
    from lander_hil.config.drone import with_drone
    from lander_hil.config.flight import load_flight
    from lander_hil.core.assurance import with_assurance

    flights = {}
    for scenario in scenarios:
        flight = with_assurance(with_drone(load_flight(scenario), drone), "off")
        flights[flight.name or scenario] = flight
    return flights


def _flights(rule: SelectionRule):
    """The selection grid (None for ``grid: null``), its flights (the nominal scenarios too), and
    the focus grid with its flights or None."""
    if rule.grid is None:
        from lander_hil.config.flight import SCENARIOS

        return None, _policy_alone_flights(SCENARIOS, None), None
    grid, flights = _grid_flights(rule.grid, "selection grid")
    focus = None
    if rule.focus_grid is not None:
        focus = _grid_flights(rule.focus_grid, "selection focus_grid", FOCUS_PREFIX)
    return grid, flights, focus


def _evaluate(policy_file: Path, grid, flights, focus, rule: SelectionRule, workers: int, label: str) -> dict[str, Any]:
    """Fly one candidate on the selection seeds: its grid cells and nominal summary (plain data)."""
    from lander_hil.controller_spec import ControllerSpec
    from lander_hil.evaluation.grid import grid_cells, grid_tasks
    from lander_hil.evaluation.report import summarise_scenario
    from lander_hil.evaluation.runner import EpisodeTask, ProcessBackend, run_episodes

    spec = ControllerSpec("policy", str(policy_file))
    tasks = grid_tasks(grid, flights, spec, seed=rule.grid_seed, trials=rule.grid_trials) if grid is not None else []
    if focus is not None:
        tasks += grid_tasks(focus[0], focus[1], spec, seed=rule.focus_grid_seed, trials=rule.focus_grid_trials)
    n_grid = len(tasks)
    tasks += [EpisodeTask(name, trial, rule.nominal_seed, flight, spec, keep_trajectory=False)
              for name, flight in flights.items() for trial in range(rule.nominal_trials)]
    t0 = time.monotonic()
    done = {"n": 0, "next": time.monotonic() + 60.0}

    def progress(_result: dict[str, Any]) -> None:
        done["n"] += 1
        if time.monotonic() >= done["next"]:
            done["next"] += 60.0
            log.info("selection %s: %d/%d episodes (%.0f s)", label, done["n"], len(tasks), time.monotonic() - t0)

    ran = run_episodes(tasks, ProcessBackend(workers), on_done=progress)
    if ran.missing:
        raise SelectionError(f"selection {label}: {len(ran.missing)} episodes did not come back (a worker died); "
                             "run the same command again")
    grid_eps = [r for r in ran.results if r.get("variant")]
    nominal_eps = [r for r in ran.results if not r.get("variant")]
    assert len(grid_eps) == n_grid
    cells = grid_cells(grid, list(flights), grid_eps) if grid is not None else {}
    if focus is not None:
        cells |= grid_cells(focus[0], list(focus[1]), grid_eps)
    return {"grid_cells": cells,
            "nominal": {s: summarise_scenario([e for e in nominal_eps if e["scenario"] == s]) for s in flights},
            "wall_s": round(time.monotonic() - t0, 1)}


#: Label of an earlier stage's choice scored as a fallback (``fallback-narrow``).
FALLBACK_PREFIX = "fallback-"


def select_checkpoint(folder: Path, rule: SelectionRule, *, start: Path | None, start_run_file: Path | None,
                      export: Callable[[Path, Path, Path | None], Path], workers: int,
                      flown_with: dict[str, Any] | None = None,
                      fallbacks: Sequence[Candidate] = ()) -> Selection:
    """Score the stage's candidates on the selection seeds, apply the rule, write selection.json.

    `export(checkpoint, out_pt, run_file)` turns a checkpoint into a policy file (a policy file is
    scored as it is, unless `flown_with` says the stage flies its candidates with more: e.g. its
    pad feedforward, which `export` then adds).  Candidates already scored (same checkpoint bytes,
    same seeds and trials, same `flown_with`) are not flown again.  `fallbacks`: earlier stages'
    choices (rule.fallback, labelled FALLBACK_PREFIX + stage) scored as further candidates."""
    from lander_hil.evaluation.grid import hover_checks

    done = read_selection(folder)
    if done is not None:
        return done
    sel_dir = folder / "selection"
    sel_dir.mkdir(parents=True, exist_ok=True)
    grid, flights, focus = _flights(rule)
    hover_file = sel_dir / "hover.json"
    hovers = json.loads(hover_file.read_text(encoding="utf-8")) if hover_file.exists() else {}
    grids = [(grid, flights, rule.grid_seed)] if grid is not None else []
    for g, fl, seed in grids + ([(*focus, rule.focus_grid_seed)] if focus else []):
        if all(v.name in hovers for v in g.variants):
            continue
        log.info("selection: hover checks of the %d variants of grid %s (seed %d)", len(g.variants), g.name, seed)
        hovers |= {k: h.hovers for k, h in hover_checks(g, fl, seed=seed).items()}
        hover_file.write_text(json.dumps(hovers, indent=1), encoding="utf-8")
    candidates = stage_candidates(folder, rule, start, start_run_file) + list(fallbacks)
    scores: list[CandidateScore] = []
    policy_files: dict[str, Path] = {}
    per_ep = len(flights) * rule.nominal_trials
    if grid is not None:
        per_ep += len(grid.variants) * len(flights) * rule.grid_trials
    if focus is not None:
        per_ep += len(focus[0].variants) * len(focus[1]) * rule.focus_grid_trials
    for i, cand in enumerate(candidates):
        digest = file_sha256(cand.source)   # the checkpoint's bytes: an exported file carries its export time
        cache = sel_dir / f"{cand.label}.json"
        pt = cand.source if cand.source.suffix == ".pt" and flown_with is None else sel_dir / f"{cand.label}.pt"
        figures = _scored_before(folder, cache, digest, rule, flown_with)
        if figures is not None:
            log.info("selection %d/%d: %s (%s) was flown on these seeds before (%s)", i + 1, len(candidates),
                     cand.label, cand.source, figures.get("source"))
            if not pt.exists():
                export(cand.source, pt, cand.run_file)
        if figures is None:
            if pt != cand.source:
                export(cand.source, pt, cand.run_file)
            log.info("selection %d/%d: %s (%s): %d episodes on the selection seeds (%snominal %d%s)",
                     i + 1, len(candidates), cand.label, cand.source, per_ep,
                     f"grid {rule.grid_seed}, " if grid is not None else "no grid, ", rule.nominal_seed,
                     f", focus grid {focus[0].name} {rule.focus_grid_seed}" if focus is not None else "")
            figures = _evaluate(pt, grid, flights, focus, rule, workers, cand.label)
            figures |= {"source_sha256": digest, "rule": _flown_by(rule), "source": str(cand.source)}
            if flown_with is not None:
                figures["flown_with"] = flown_with
            tmp = cache.with_suffix(".tmp")
            tmp.write_text(json.dumps(figures, indent=1, default=str), encoding="utf-8")
            os.replace(tmp, cache)
        policy_files[cand.label] = pt
        score = score_candidate(cand.label, str(pt), figures["grid_cells"], hovers, figures["nominal"], rule)
        log.info("selection %s", score.describe())
        scores.append(score)
    chosen, reason = choose(scores, rule)
    cand = next(c for c in candidates if c.label == chosen.label)
    doc = {"rule": rule.as_dict(), "grid_variants_hovering": hovers,
           "scores": [s.as_dict() for s in scores], "reason": reason,
           "chosen": {"label": chosen.label, "checkpoint": str(cand.source),
                      "run_file": str(cand.run_file) if cand.run_file else None,
                      "policy_file": str(policy_files[chosen.label]), "passed": chosen.passes}}
    tmp = folder / (SELECTION_FILE + ".tmp")
    tmp.write_text(json.dumps(doc, indent=1, default=str), encoding="utf-8")
    os.replace(tmp, folder / SELECTION_FILE)
    log.info("selection of %s: %s (%s)%s", folder.name, chosen.label, reason,
             "" if chosen.passes else " - NOT passing the rule")
    return read_selection(folder)  # type: ignore[return-value]


def _scored_before(folder: Path, cache: Path, digest: str, rule: SelectionRule,
                   flown_with: dict[str, Any] | None = None) -> dict[str, Any] | None:
    """Figures of the same checkpoint flown on the same seeds, the same way, before: this candidate's
    own file (a selection stopped half way), or any selection of the run's other stages (the policy a
    stage starts from is the stage before's choice, flown there already)."""
    for path in [cache, *sorted(folder.parent.glob("*/selection/*.json"))]:
        try:
            doc = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue
        if isinstance(doc, dict) and doc.get("source_sha256") == digest and doc.get("rule") == _flown_by(rule) \
                and doc.get("flown_with") == flown_with:
            return doc
    return None


def _flown_by(rule: SelectionRule) -> dict[str, Any]:
    """The settings a cached candidate's episodes depend on (not the thresholds: those only score);
    the focus grid's only when there is one (figures flown before it existed stay valid)."""
    keys = ["grid", "grid_seed", "grid_trials", "nominal_seed", "nominal_trials"]
    if rule.focus_grid is not None:
        keys += ["focus_grid", "focus_grid_seed", "focus_grid_trials"]
    return {k: getattr(rule, k) for k in keys}
