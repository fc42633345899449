"""Ray against the multiprocessing workers for `lander-hil eval`: dispatch overhead and throughput.

    python tools/bench_ray.py [--episodes 24] [--scenario spl] [--noop 400]

Starts a local Ray cluster on this machine (`cluster.connect("local")`, as `eval --ray local`)
and prints, with the load average before and after (the machine may be shared):

* dispatch cost of an empty task: Ray task round trip vs the --workers pool's (a spawned
  ProcessPoolExecutor, as evaluation.runner.ProcessBackend) (ms/task);
* episodes (tracker, one scenario) over warm workers: wall per episode, the episode's own compute
  (`wall_s` measured inside the task), and the per-episode overhead = wall * slots / N - compute;
* throughput at 1 and 2 CPUs (Ray tasks reserving 2 CPUs run one at a time on the 2-CPU cluster);
* the expected time of a 10,000-episode grid on a 64-CPU cluster from these figures.

On a shared machine read the CPU-time figures (measured inside each task); the wall-time
throughput at 2 CPUs is only meaningful when nothing else runs (compare the load average).
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from lander_hil.config.flight import load_flight  # noqa: E402
from lander_hil.controller_spec import ControllerSpec  # noqa: E402
from lander_hil.evaluation.runner import EpisodeTask, run_episode_task  # noqa: E402


def _noop(x):
    return x


def _timed_episode(task: EpisodeTask, flight=None, blob=None) -> dict:
    """An episode with its CPU time (s) measured inside the worker (wall time is inflated by load)."""
    import dataclasses

    from lander_hil.cluster.episodes import fly_episode

    c = time.process_time()
    r = fly_episode(dataclasses.replace(task, flight=None), flight or task.flight, blob)
    r["cpu_s"] = time.process_time() - c
    return r


_FLIGHTS: dict[str, object] = {}


def _tasks(scenarios: str, n: int, first_trial: int) -> list[EpisodeTask]:
    """n tracker episodes, the scenarios taken in turn (one flight object per scenario)."""
    names = [s.strip() for s in scenarios.split(",") if s.strip()]
    for name in names:
        _FLIGHTS.setdefault(name, load_flight(name))
    return [EpisodeTask(names[i % len(names)], first_trial + i, 1, _FLIGHTS[names[i % len(names)]],
                        ControllerSpec("tracker"), keep_trajectory=False) for i in range(n)]


def _load() -> str:
    one, five, _ = os.getloadavg()
    return f"load average {one:.2f} (1 min) / {five:.2f} (5 min) on {os.cpu_count()} CPUs"


def _summary(results: list[dict], wall: float, slots: int) -> dict[str, float]:
    return {"wall_s": wall, "n": len(results), "slots": slots,
            "cpu_s": statistics.mean(r["cpu_s"] for r in results),
            "compute_s": statistics.mean(r["wall_s"] for r in results)}


def _pool_map(pool, fn, items) -> list:
    """Submit everything, collect as finished: what `ProcessBackend` (eval --workers) does."""
    from concurrent.futures import as_completed

    return [f.result() for f in as_completed([pool.submit(fn, x) for x in items])]


def bench_pool(scenario: str, n: int, noop: int, sample: dict) -> dict[str, dict[str, float]]:
    """The --workers pool: a ProcessPoolExecutor of spawned processes (evaluation.runner.ProcessBackend)."""
    from concurrent.futures import ProcessPoolExecutor

    ctx = mp.get_context("spawn")
    out: dict[str, dict[str, float]] = {}
    with ProcessPoolExecutor(2, mp_context=ctx) as pool:
        _pool_map(pool, _noop, range(4))
        t = time.perf_counter()
        _pool_map(pool, _noop, range(noop))
        out["dispatch"] = {"empty_ms": (time.perf_counter() - t) * 1000 / noop}
        t = time.perf_counter()
        _pool_map(pool, _noop, [sample] * noop)
        out["dispatch"]["episode_result_ms"] = (time.perf_counter() - t) * 1000 / noop
    for workers in (1, 2):
        with ProcessPoolExecutor(workers, mp_context=ctx) as pool:
            _pool_map(pool, _timed_episode, _tasks(scenario, workers, 10_000))       # warm-up
            t = time.perf_counter()
            results = _pool_map(pool, _timed_episode, _tasks(scenario, n, 0))
            out[f"{workers} CPU" + ("s" if workers > 1 else "")] = _summary(results, time.perf_counter() - t, workers)
    return out


def bench_ray(scenario: str, n: int, noop: int, sample: dict) -> dict[str, dict[str, float]]:
    from lander_hil.cluster import connect

    import ray

    out: dict[str, dict[str, float]] = {}
    t0 = time.perf_counter()
    with connect("local") as cluster:
        connect_s = time.perf_counter() - t0
        noop_remote = ray.remote(_noop).options(num_cpus=1)
        ray.get([noop_remote.remote(i) for i in range(4)])
        t = time.perf_counter()
        ray.get([noop_remote.remote(i) for i in range(noop)])
        empty_ms = (time.perf_counter() - t) * 1000 / noop
        t = time.perf_counter()
        ray.get([noop_remote.remote(sample) for _ in range(noop)])
        out["dispatch"] = {"empty_ms": empty_ms, "episode_result_ms": (time.perf_counter() - t) * 1000 / noop,
                           "connect_s": connect_s, "cpus": cluster.cpus}
        episode = ray.remote(_timed_episode)
        for cpus_per_task, label in ((2, "1 CPU"), (1, "2 CPUs")):
            remote = episode.options(num_cpus=cpus_per_task)
            ray.get([remote.remote(t_) for t_ in _tasks(scenario, 2, 10_000)])             # warm-up
            tasks = _tasks(scenario, n, 0)
            refs = {id(f): ray.put(f) for f in _FLIGHTS.values()}
            t = time.perf_counter()
            results = ray.get([remote.remote(t_, refs[id(t_.flight)]) for t_ in tasks])
            out[label] = _summary(results, time.perf_counter() - t, cluster.cpus // cpus_per_task)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=24, help="episodes per measurement (default 24)")
    ap.add_argument("--scenario", default="spl,lmpl,cmpl,ctl", help="scenarios taken in turn (default: all four)")
    ap.add_argument("--noop", type=int, default=400, help="tasks for the dispatch cost (default 400)")
    args = ap.parse_args()
    print(f"before: {_load()}", flush=True)
    sample = run_episode_task(_tasks(args.scenario, 1, 20_000)[0])      # an episode's result, as shipped back
    pool = bench_pool(args.scenario, args.episodes, args.noop, sample)
    ray_res = bench_ray(args.scenario, args.episodes, args.noop, sample)
    print(f"after:  {_load()}\n")
    rd, pd = ray_res.pop("dispatch"), pool.pop("dispatch")
    print("dispatch cost per task (round trip, tasks submitted together, warm workers):")
    print(f"  empty task:                       Ray {rd['empty_ms']:.2f} ms   --workers pool (2) {pd['empty_ms']:.3f} ms")
    print(f"  task returning an episode result: Ray {rd['episode_result_ms']:.2f} ms   "
          f"--workers pool (2) {pd['episode_result_ms']:.3f} ms")
    print(f"Ray local cluster start + connect (job code shipped): {rd['connect_s']:.1f} s\n")
    print(f"{args.episodes} tracker episodes ({args.scenario.upper()} in turn) over warm workers:")
    rows = [(f"multiprocessing, {k}", v) for k, v in pool.items()] + [(f"Ray, {k}", v) for k, v in ray_res.items()]
    for label, r in rows:
        print(f"  {label:28s} {r['wall_s']:6.2f} s wall, {r['n'] / r['wall_s']:5.2f} episodes/s; per episode "
              f"{1000 * r['cpu_s']:5.0f} ms CPU, {1000 * r['compute_s']:5.0f} ms wall inside the worker")
    for name, res in (("multiprocessing", pool), ("Ray", ray_res)):
        one, two = res["1 CPU"], res["2 CPUs"]
        print(f"  {name} throughput 1 -> 2 CPUs: x{(two['n'] / two['wall_s']) / (one['n'] / one['wall_s']):.2f}")
    c = statistics.mean(r["cpu_s"] for r in ray_res.values())
    d = rd["episode_result_ms"] / 1000
    n, cpus = 10_000, 64
    t = n * (c + d) / cpus
    print(f"\n10,000-episode grid on 64 CPUs, on paper: 10,000 x ({1000 * c:.0f} ms CPU per episode + "
          f"{1000 * d:.1f} ms Ray dispatch) / 64 = {t:.0f} s of episodes, plus the cluster's start, one "
          f"episode's tail and the driver's tables and plots ({args.scenario.upper()} episodes; the driver "
          f"dispatches {1000 / rd['episode_result_ms']:.0f} tasks/s, {64 / (c + d):.0f}/s are needed).")
    return 0


if __name__ == "__main__":
    sys.exit(main())
