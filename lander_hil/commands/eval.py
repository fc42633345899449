"""`lander-hil eval`: many simulated landings in lockstep, the paper's Tables I-III, plots."""

from __future__ import annotations

import argparse
import json
import logging
import os
import shlex
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

from lander_hil.cli import UserError
from lander_hil.commands.firmware_option import add_firmware_argument, check_firmware_argument

HELP = "evaluate a controller over the paper's scenarios in simulation (Tables I-III, plots)"

log = logging.getLogger("lander_hil.eval")

#: Trajectory plots written per scenario (the first trials).
PLOTS_PER_SCENARIO = 3


#: What eval's metrics measure, unlike a flight's or dry run's: printed with the tables.
EVAL_START_NOTE = ("Each episode starts with the drone airborne at the scenario's start point (no takeoff), so "
                   "time to land counts from there; `lander-hil fly --dry-run` takes off from the floor first "
                   "and its figures are not comparable with these.")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--controller", default="tracker", help="tracker | policy (default: tracker)")
    parser.add_argument("--policy", help="policy file (model.pt) for --controller policy, or a shipped one by "
                                         "name: shipped (default; also called robust), ppo-s6")
    parser.add_argument("--scenarios", default="spl,lmpl,cmpl,ctl",
                        help="comma-separated shipped scenario names or flight files (default: all four)")
    parser.add_argument("--trials", type=int, default=None, help="episodes per scenario (default: 10, or the grid's)")
    parser.add_argument("--seed", type=int, default=None, help="base seed; same seed, same numbers (default 0, or the grid's)")
    parser.add_argument("--assurance", choices=("on", "off"), default=None,
                        help="runtime assurance of --controller policy (the tracker takes over outside the flight "
                             "file's controller.assurance envelope); default: the flight file's (on)")
    parser.add_argument("--grid", metavar="FILE", default=None,
                        help="a robustness grid (grids/robustness.yaml): every drone variant x scenario, a table "
                             "(grid.md) and a heatmap (grid.png) of success and precision, and the failure kinds")
    parser.add_argument("--workers", type=int, default=1, help="worker processes (default: 1)")
    parser.add_argument("--out", default="out/eval", help="output folder (results.json, results.md, plots/)")
    parser.add_argument("--plots", type=int, default=PLOTS_PER_SCENARIO,
                        help=f"trajectory plots per scenario (default: {PLOTS_PER_SCENARIO})")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    from lander_hil.config.drone import DRONE_ARG_HELP

    parser.add_argument("--drone", metavar="NAME|FILE", default=None, help=DRONE_ARG_HELP)
    add_firmware_argument(parser)
    _configure_cluster(parser)


def _configure_cluster(parser: argparse.ArgumentParser) -> None:
    """--ray: episodes as tasks on a Ray cluster instead of --workers (lander_hil/cluster)."""
    group = parser.add_argument_group("Ray cluster (pip install 'lander-hil[cluster]')")
    group.add_argument("--ray", metavar="ADDRESS", default=None,
                       help="run the episodes on a Ray cluster, one task per episode, as many at once as it has "
                            "CPUs: auto (a running cluster), local (start one here) or HOST:PORT; same "
                            "numbers as --workers for the same seed")
    group.add_argument("--ray-retries", type=int, default=None, metavar="N",
                       help="times Ray retries an episode lost with its worker or node (default: 3)")


def load_scenarios(spec: str, drone: str | None = None) -> dict:
    """The flights named by a --scenarios spec ("spl,lmpl" or flight files), by label, each with
    `drone` (a drones/ model name or file) applied; UserError naming the bad entry otherwise.
    Shared with tools/episode_trace.py, which must fly exactly what eval flies."""
    from lander_hil.config.drone import DroneConfigError, with_drone
    from lander_hil.config.flight import FlightConfigError, load_flight

    names = [s.strip() for s in spec.split(",") if s.strip()]
    if not names:
        raise UserError("--scenarios is empty; give e.g. spl,lmpl,cmpl,ctl or a flight file")
    flights = {}
    for name in names:
        try:
            flight = load_flight(name)
        except FlightConfigError as exc:
            raise UserError(str(exc)) from None
        try:
            flight = with_drone(flight, drone)
        except DroneConfigError as exc:
            raise UserError(f"{'--drone' if drone else f'{name}: drone.model'}: {exc}") from None
        label = flight.name or Path(name).stem
        if label in flights:
            raise UserError(f"scenario {label!r} is given twice in --scenarios")
        flights[label] = flight
    return flights


def run(args: argparse.Namespace) -> int:
    from lander_hil.controller_spec import CONTROLLERS, ControllerSpec, build_controller
    from lander_hil.evaluation.runner import EpisodeTask

    grid = None
    if args.grid is not None:
        from lander_hil.evaluation.grid import GridError, load_grid

        try:
            grid = load_grid(args.grid)
        except GridError as exc:
            raise UserError(str(exc)) from None
        if args.drone is None:
            args.drone = grid.drone
        args.scenarios = ",".join(grid.scenarios)
    args.trials = args.trials if args.trials is not None else (grid.trials if grid else 10)
    args.seed = args.seed if args.seed is not None else (grid.seed if grid else 0)
    if args.controller not in CONTROLLERS:
        raise UserError(f"unknown controller {args.controller!r}; choose one of: {', '.join(CONTROLLERS)}")
    if args.trials < 1:
        raise UserError(f"--trials must be at least 1, got {args.trials}")
    if args.workers < 1:
        raise UserError(f"--workers must be at least 1, got {args.workers}")
    if args.ray is not None and args.workers > 1:
        raise UserError("--ray and --workers both say where the episodes run: give one of them")
    if args.ray_retries is not None and (args.ray is None or args.ray_retries < 0):
        raise UserError("--ray-retries needs --ray and a count of at least 0")
    if args.ray is not None:
        from lander_hil.cluster import ClusterError, check_ray
        try:
            check_ray()
        except ClusterError as exc:
            raise UserError(str(exc)) from None
    check_firmware_argument(args.firmware)
    flights = load_scenarios(args.scenarios, args.drone)
    if args.assurance is not None:
        from lander_hil.core.assurance import with_assurance

        flights = {n: with_assurance(f, args.assurance) for n, f in flights.items()}
    policy_path = None
    if args.controller == "policy":
        from lander_hil.policy.model_file import PolicyFileError, load_policy

        policy_path = args.policy or next((f.controller.policy.model_path for f in flights.values()
                                           if f.controller.policy.model_path), None)
        if not policy_path:
            raise UserError("--controller policy needs --policy model.pt")
        try:
            policy = load_policy(policy_path)        # fail here, once, not in every worker
            build_controller("policy", next(iter(flights.values())), policy=policy)
        except (PolicyFileError, ValueError) as exc:
            raise UserError(f"{policy_path}: {exc}") from None
        policy_path = str(Path(policy.path).resolve())    # a shipped name ("robust") becomes its file
    elif args.policy:
        raise UserError("--policy is only used with --controller policy")

    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"cannot create output folder {out}: {exc.strerror}") from None

    spec = ControllerSpec(args.controller, policy_path)
    if grid is not None:
        return _run_grid(args, grid, flights, spec, out)
    tasks = [EpisodeTask(name, trial, args.seed, flight, spec,
                         keep_trajectory=trial < args.plots, firmware=args.firmware)
             for name, flight in flights.items() for trial in range(args.trials)]
    workers = min(args.workers, len(tasks), os.cpu_count() or 1) if args.workers > 1 else 1
    with _episode_backend(args, workers) as backend:
        return _dispatch(args, flights, tasks, backend, out)


@contextmanager
def _episode_backend(args: argparse.Namespace, workers: int) -> Iterator[Any]:
    """Where the episodes run: `--workers` processes here, or Ray tasks on the `--ray` cluster
    (connected for the block).  Both fly the same EpisodeTasks (evaluation.runner.run_episodes)."""
    from lander_hil.evaluation.runner import ProcessBackend

    if args.ray is None:
        yield ProcessBackend(workers)
        return
    from lander_hil.cluster import ClusterError, connect
    from lander_hil.cluster.episodes import DEFAULT_RETRIES, RayBackend

    try:
        with connect(args.ray) as cluster:
            yield RayBackend(cluster.cpus, cluster.description,
                             DEFAULT_RETRIES if args.ray_retries is None else args.ray_retries)
    except ClusterError as exc:
        raise UserError(str(exc)) from None


def _dispatch(args: argparse.Namespace, flights, tasks, backend, out: Path) -> int:
    """Fly the tasks on `backend` (local workers or Ray) with a progress bar; write the outputs."""
    from tqdm import tqdm

    from lander_hil.evaluation.runner import run_episodes

    bar = tqdm(total=len(tasks), unit="ep", desc=f"eval {args.controller}", disable=args.no_progress,
               file=sys.stderr)
    successes = {"n": 0}

    def done(r):
        successes["n"] += int(r["result"]["success"])
        bar.update(1)
        bar.set_postfix(landed=f"{successes['n']}/{bar.n}")

    t0 = time.perf_counter()
    try:
        ran = run_episodes(tasks, backend, on_done=done)
    finally:
        bar.close()
    if args.plots > 0:
        _refly_worst(tasks, ran.results, backend)
    wall = time.perf_counter() - t0
    rc = _write_outputs(args, flights, ran.results, wall, backend, out, ran.missing)
    if ran.missing:
        listed = ", ".join(f"{m.scenario}#{m.trial}" for m in ran.missing[:20])
        more = f" and {len(ran.missing) - 20} more" if len(ran.missing) > 20 else ""
        reasons = sorted({m.reason for m in ran.missing})
        print(f"lander-hil eval: {len(ran.missing)} of {len(tasks)} episodes are missing (their tasks were lost "
              f"past the retries): {listed}{more}; reason: {'; '.join(reasons[:3])}. The tables above are "
              f"over the {len(ran.results)} that came back; results.json lists the missing ones.", file=sys.stderr)
        return 1
    return rc


def _refly_worst(tasks, episodes: list[dict[str, Any]], backend) -> None:
    """Fly each scenario's worst episodes (report.worst_landings) again, keeping their trajectory
    this time, so they are plotted beside the first trials.  Episodes are deterministic (seeded,
    lockstep); one whose second flight differs is not plotted, and a warning says so."""
    import dataclasses

    from lander_hil.evaluation.runner import run_episodes

    by_key = {(t.scenario, t.trial): t for t in tasks}
    first = {(e["scenario"], e["trial"]): e for e in episodes}
    again = [dataclasses.replace(by_key[(e["scenario"], e["trial"])], keep_trajectory=True)
             for worst in _worst_by_scenario(episodes).values() for e in worst if "trajectory" not in e]
    if not again:
        return
    for e in run_episodes(again, backend).results:
        orig = first[(e["scenario"], e["trial"])]
        if e["result"] == orig["result"]:
            orig["trajectory"] = e["trajectory"]
        else:
            log.warning("%s trial %d flew differently the second time (%s, first %s): not plotted",
                        e["scenario"], e["trial"], e["result"]["outcome"], orig["result"]["outcome"])


def _worst_by_scenario(episodes: list[dict[str, Any]]) -> dict[str, list[dict[str, Any]]]:
    """scenario -> its worst episodes (report.worst_landings), scenarios in episode order."""
    from lander_hil.evaluation.report import worst_landings

    names = dict.fromkeys(e["scenario"] for e in episodes)
    return {name: worst_landings([e for e in episodes if e["scenario"] == name]) for name in names}


#: The rerun recording of the plotted trials, overlaid in one scene (world/flights/<scenario>-<trial>).
TRIALS_RRD = "trials.rrd"


def _write_trials_recording(kept, flight, path: Path) -> None:
    """Every plotted trial's drone and pad paths and its touchdown, in one recording to compare them."""
    from lander_hil.recording.viewer import FlightViewer

    viewer = FlightViewer(rrd_path=path, recording_name=f"eval trials ({len(kept)})")
    try:
        viewer.scene(volume_min_m=flight.volume.min_m, volume_max_m=flight.volume.max_m, pad_size_m=flight.pad.size_m)
        for name, traj in kept:
            drone = [list(p) for p in traj["drone"]]
            viewer.overlay(name, drone, [list(p) for p in traj["pad"]], drone[-1] if drone else None)
    finally:
        viewer.close()


def _write_outputs(args, flights, episodes, wall, backend, out: Path, missing=()) -> int:
    from lander_hil.evaluation.plots import plot_precision_cdf, plot_touchdowns, plot_trajectory, trial_title
    from lander_hil.evaluation.report import format_tables, markdown_report, summarise_scenario

    label = "EKF-PID tracker" if args.controller == "tracker" else f"policy {Path(args.policy or '').name}"
    # a scenario whose every episode is missing (lost on the cluster) has no row: stderr names them
    summary = {name: summarise_scenario([e for e in episodes if e["scenario"] == name]) for name in flights
               if any(e["scenario"] == name for e in episodes)}
    for name, s in summary.items():   # runtime-assurance hand-overs (policy -> tracker) per scenario
        eps = [e for e in episodes if e["scenario"] == name]
        s["assurance_handovers"] = sum(1 for e in eps if any(ev["kind"] == "assurance_handover" for ev in e["events"]))
    sim_s = sum(e["sim_time_s"] for e in episodes)
    command = "lander-hil eval " + " ".join(shlex.quote(a) for a in sys.argv[2:]) \
        if len(sys.argv) > 1 and sys.argv[1] == "eval" else "lander-hil eval"
    meta = {"command": command, "controller": args.controller, "policy": args.policy,
            "scenarios": {n: f.model_dump(mode="json") for n, f in flights.items()},
            "drones": {n: f.drone.model or "cf2" for n, f in flights.items()},
            "trials": args.trials, "seed": args.seed, "workers": backend.slots, "ran_on": backend.description,
            "wall_s": wall, "simulated_s": sim_s,
            "missing": [{"scenario": m.scenario, "trial": m.trial, "reason": m.reason} for m in missing]}
    plots = []
    kept = []
    plotted: dict[tuple[str, int], str] = {}
    for e in episodes:
        traj = e.pop("trajectory", None)
        if traj is not None:
            p = plot_trajectory(traj, trial_title(e["scenario"], e["trial"], e["result"]),
                                out / "plots" / f"{e['scenario']}-{e['trial']:03d}.png")
            plots.append(str(p.relative_to(out)))
            plotted[(e["scenario"], e["trial"])] = plots[-1]
            kept.append((f"{e['scenario']}-{e['trial']:03d}", traj))
    for name, worst in _worst_by_scenario(episodes).items():
        summary[name]["worst"] = [{"trial": e["trial"], "episode_seed": e["episode_seed"],
                                   "success": e["result"]["success"], "outcome": e["result"]["outcome"],
                                   "precision_m": e["result"]["precision_m"], "plot": plotted.get((name, e["trial"]))}
                                  for e in worst]
    if kept:
        _write_trials_recording(kept, next(iter(flights.values())), out / TRIALS_RRD)
    if args.plots > 0:
        plots.append(str(plot_touchdowns(episodes, {n: f.pad.size_m / 2.0 for n, f in flights.items()}, label,
                                         out / "plots" / "touchdowns.png").relative_to(out)))
        plots.append(str(plot_precision_cdf(episodes, list(flights), label,
                                            out / "plots" / "precision_cdf.png").relative_to(out)))
    doc = {"meta": meta, "summary": summary, "episodes": episodes, "plots": plots}
    (out / "results.json").write_text(json.dumps(doc, indent=1, allow_nan=False, default=str) + "\n",
                                      encoding="utf-8")
    (out / "results.md").write_text(markdown_report(summary, label, meta), encoding="utf-8")
    print(format_tables(summary, label))
    print(f"\n{EVAL_START_NOTE}")
    print(f"\n{len(episodes)} episodes, {sim_s:.0f} s simulated in {wall:.1f} s wall "
          f"({backend.description}); results in {out}/results.json, "
          f"{out}/results.md, {len(plots)} plots in {out}/plots/"
          + (f", the plotted trials overlaid in {out}/{TRIALS_RRD}" if kept else ""))
    return 0


def _run_grid(args: argparse.Namespace, grid, flights, spec, out: Path) -> int:
    """Every variant x scenario x trial on the same seeds; grid.json, grid.md, grid.png."""
    from tqdm import tqdm

    from lander_hil.evaluation.grid import (failed_landings, grid_cells, grid_table, grid_tasks, hover_checks,
                                            plot_heatmap)
    from lander_hil.evaluation.runner import run_episodes

    tasks = grid_tasks(grid, flights, spec, seed=args.seed, trials=args.trials, firmware=args.firmware)
    workers = min(args.workers, len(tasks), os.cpu_count() or 1) if args.workers > 1 else 1
    bar = tqdm(total=len(tasks), unit="ep", desc=f"grid {args.controller}", disable=args.no_progress, file=sys.stderr)
    t0 = time.perf_counter()
    try:
        with _episode_backend(args, workers) as backend:
            ran = run_episodes(tasks, backend, on_done=lambda r: bar.update(1))
    finally:
        bar.close()
    wall = time.perf_counter() - t0
    policy_path = spec.policy_path
    hovers = hover_checks(grid, flights, seed=args.seed, firmware=args.firmware)
    cells = grid_cells(grid, list(flights), ran.results)
    label = "EKF-PID tracker" if args.controller == "tracker" else f"policy {Path(policy_path or '').name}"
    command = "lander-hil eval " + " ".join(shlex.quote(a) for a in sys.argv[2:]) \
        if len(sys.argv) > 1 and sys.argv[1] == "eval" else "lander-hil eval"
    meta = {"command": command, "grid": str(args.grid), "controller": args.controller, "policy": policy_path,
            "drone": args.drone or "cf2", "trials": args.trials, "seed": args.seed, "wall_s": wall,
            "variants": {v.name: {"description": v.description, "airframe": v.airframe.as_dict(), "mocap": v.mocap,
                                  "hover_check": hovers[v.name].as_dict()}
                         for v in grid.variants},
            "missing": [{"scenario": m.scenario, "trial": m.trial, "reason": m.reason} for m in ran.missing]}
    doc = {"meta": meta, "cells": cells,
           "episodes": [{k: e[k] for k in ("variant", "scenario", "trial", "episode_seed", "result")}
                        | {"handovers": [ev for ev in e["events"] if ev.get("kind") == "assurance_handover"]}
                        for e in ran.results]}
    (out / "grid.json").write_text(json.dumps(doc, indent=1, default=str) + "\n", encoding="utf-8")
    table = grid_table(cells, list(flights), label, hovers={k: h.describe() for k, h in hovers.items()})
    table += "\n" + failed_landings(ran.results)
    (out / "grid.md").write_text(f"`{command}`\n\n{args.trials} trials per cell, seed {args.seed}, "
                                 f"wall {wall:.0f} s.\n\n" + table, encoding="utf-8")
    plot_heatmap(cells, list(flights), f"{grid.name}: {label}, {args.trials} trials per cell, seed {args.seed}",
                 out / "grid.png")
    print(table)
    print(f"{len(ran.results)} episodes in {wall:.0f} s; {out}/grid.md, {out}/grid.png, {out}/grid.json")
    if ran.missing:
        print(f"lander-hil eval: {len(ran.missing)} episodes are missing", file=sys.stderr)
        return 1
    return 0
