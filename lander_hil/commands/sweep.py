"""`lander-hil sweep SWEEP.yaml --ray ADDRESS`: training runs over a Ray cluster, ranked by the training gate."""

from __future__ import annotations

import argparse
import shlex
import signal
import sys
import time
from pathlib import Path

from lander_hil.cli import UserError

HELP = "train many runs (seeds, hyperparameters, reward constants, randomisation) on a Ray cluster; resumable"


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("sweep", help="sweep file (YAML; e.g. sweeps/example.yaml)")
    parser.add_argument("--ray", metavar="ADDRESS", default="local",
                        help="Ray cluster: auto (a running cluster), local (start one here; the default) or HOST:PORT")
    parser.add_argument("--out", type=Path, default=None,
                        help="sweep folder (default runs/sweeps/<name>): sweep.json, trials/tNNN run folders, "
                             "results.md/.csv/.json; run the same command again to resume")


def run(args: argparse.Namespace) -> int:
    from lander_hil.cluster import ClusterError, check_ray, connect
    from lander_hil.cluster.sweep import SweepError, describe, load_sweep, prepare_folder, run_sweep, write_results

    try:
        check_ray()
        sweep = load_sweep(args.sweep)
    except (ClusterError, SweepError) as exc:
        raise UserError(str(exc)) from None
    out = (args.out or Path("runs") / "sweeps" / sweep.name).resolve()
    try:
        prepare_folder(sweep, out)
    except SweepError as exc:
        raise UserError(str(exc)) from None
    except OSError as exc:
        raise UserError(f"cannot create sweep folder {out}: {exc.strerror or exc}") from None
    command = "lander-hil " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv[1:2] == ["sweep"] \
        else f"lander-hil sweep {args.sweep}"
    t0 = time.monotonic()
    total = len(sweep.trials)
    count = {"n": 0}

    def report(row: dict, from_disk: bool) -> None:
        count["n"] += 1
        state = "finished earlier" if from_disk else row.get("status", "?")
        extra = ""
        if row.get("status") == "done":
            prec = row.get("mean_precision_m")
            extra = f": success {100 * row['mean_success']:.0f} %" + (f", precision {prec:.4f} m" if prec is not None else "")
        elif row.get("reason"):
            extra = f": {row['reason']}"
        print(f"[{count['n']}/{total}] {row['id']} ({describe(row.get('overrides', {})) or 'base'}) {state}{extra}",
              file=sys.stderr, flush=True)

    try:
        with connect(args.ray) as cluster:
            too_big = [t for t in sweep.trials if sweep.cpus_for(t) > cluster.cpus]
            if too_big:
                raise UserError(f"trial {too_big[0].id} needs {sweep.cpus_for(too_big[0])} CPUs and the cluster has "
                                f"{cluster.cpus}: lower base.envs or set cpus_per_trial in {args.sweep}")
            print(f"sweep {sweep.name}: {total} trial{'s' if total != 1 else ''} on {cluster.description} into {out}", file=sys.stderr, flush=True)
            # SIGTERM stops it as Ctrl-C does (trials save a checkpoint): a sweep started in the
            # background (`... &`, nohup) ignores SIGINT, so `kill` is how it is stopped
            previous = signal.signal(signal.SIGTERM, _interrupt)
            try:
                rows = run_sweep(sweep, out, command, on_result=report)
            except KeyboardInterrupt:
                print(f"lander-hil sweep: interrupted; running trials saved a checkpoint. Resume with: {command}",
                      file=sys.stderr)
                return 130
            finally:
                signal.signal(signal.SIGTERM, previous)
    except ClusterError as exc:
        raise UserError(str(exc)) from None
    except SweepError as exc:
        raise UserError(str(exc)) from None
    table = write_results(sweep, out, rows)
    print(table)
    done = sum(1 for r in rows if r.get("status") == "done")
    print(f"\n{done}/{total} trials done in {time.monotonic() - t0:.0f} s; table in {out}/results.md "
          f"(.csv, .json); run folders in {out}/trials/")
    if done < total:
        print(f"lander-hil sweep: {total - done} trials did not finish (see the table); run the same command "
              "again to resume them", file=sys.stderr)
        return 1
    return 0


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt(f"signal {signum}")
