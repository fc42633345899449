"""Inference latency of a policy file on one CPU thread: p50/p99/p99.9 of `LoadedPolicy.act`.

    python tools/bench_policy.py [MODEL.pt] [--calls 20000] [--env-steps 5000]

With --env-steps N it also runs the training env (policy/env.py, all four scenarios, domain
randomisation, random actions) for N steps in this one process and prints env steps/s and the
simulated-time speed-up: the figure that sizes a training run.

Without MODEL it exports a randomly initialised paper network (512-512-256-128, 3 outputs) to a
temporary file, so the figure is the network's cost, not a trained model's.  Target: p99 <= 100 us.
It also times the TorchScript graph itself, the pad feedforward's fit (one 100 Hz tick's work:
core/feedforward.py, the file's window or 0.4 s), and a pure-Python loop of similar length: on a shared
or virtual machine the loop's own p99/p50 ratio shows how much of the tail is the machine; and
`act` with the caches flushed before each call (EVICT_BYTES): the network's 1.7 MB of weights
then come from memory, which is what a flight sees between two policy steps.
"""

from __future__ import annotations

import argparse
import gc
import os
import sys
import tempfile
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # one CPU thread, before numpy loads BLAS
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402


#: Bytes touched before each "cold" call: more than this VM's caches hold, so the weights
#: (1.7 MB of float32 for the paper's network) come from memory, as after 40 ms of other work
#: between two 25 Hz policy steps in a flight.
EVICT_BYTES = 64 << 20


def _percentiles(fn, calls: int, before=None) -> tuple[float, float, float]:
    for _ in range(min(1000, calls)):
        fn()
    samples = np.empty(calls)
    clock = time.perf_counter_ns
    gc.disable()
    try:
        for i in range(calls):
            if before is not None:
                before()
            t0 = clock()
            fn()
            samples[i] = clock() - t0
    finally:
        gc.enable()
    us = samples / 1000.0
    return tuple(float(np.percentile(us, q)) for q in (50, 99, 99.9))  # type: ignore[return-value]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("model", nargs="?", help="policy file (default: a fresh paper network)")
    ap.add_argument("--calls", type=int, default=20000)
    ap.add_argument("--env-steps", type=int, default=0, help="also time the training env for this many steps")
    args = ap.parse_args()
    torch.set_num_threads(1)
    from lander_hil.policy.model_file import PolicyMetadata, TrainingInfo, load_policy, save_policy
    from lander_hil.policy.network import PolicyNetwork

    if args.model:
        policy = load_policy(args.model)
    else:
        tmp = tempfile.mkdtemp()
        from lander_hil.policy.env import DEFAULT_ACTION_SCALE_M, DEFAULT_POLICY_RATE_HZ

        meta = PolicyMetadata(action_scale_m=DEFAULT_ACTION_SCALE_M, control_rate_hz=DEFAULT_POLICY_RATE_HZ,
                              training=TrainingInfo("none", "tools/bench_policy.py", 0, 0))
        policy = load_policy(save_policy(PolicyNetwork(), os.path.join(tmp, "bench.pt"), meta))
    obs = np.random.default_rng(0).uniform(-1, 1, len(policy.metadata.observation_layout)).astype(np.float32)
    print(f"policy: {policy!r}; numpy fast path: {policy.uses_fast_path}; torch threads: "
          f"{torch.get_num_threads()}; {args.calls} calls each")
    rows = [("LoadedPolicy.act", lambda: policy.act(obs))]
    batch = obs[None, :]
    rows.append(("TorchScript graph (same file)", lambda: policy._graph_forward(batch)))

    def spin() -> int:
        s = 0
        for i in range(1200):
            s += i
        return s

    rows.append(("pure-Python loop (machine jitter)", spin))
    from lander_hil.core.feedforward import PadAccelerationEstimator, PadFeedforward

    lead = policy.metadata.pad_feedforward or PadFeedforward(0.45, 0.4)   # the robust file's, if it has none
    fit = PadAccelerationEstimator(lead.window_s, lead.max_accel_mps2)
    pose = {"t": 0.0}

    def feedforward_tick() -> None:   # a new 100 Hz pad pose and the fit over the window (every tick's work)
        pose["t"] += 0.01
        t = pose["t"]
        fit.observe(t, 0.3 * t + 0.1 * t * t, 0.05 * t * t)
        fit.acceleration(t)

    rows.append((f"pad feedforward fit ({lead.window_s:g} s)", feedforward_tick))
    print(f"{'what':36s} {'p50 us':>8s} {'p99 us':>8s} {'p99.9 us':>9s}")
    for name, fn in rows:
        p50, p99, p999 = _percentiles(fn, args.calls)
        print(f"{name:36s} {p50:8.1f} {p99:8.1f} {p999:9.1f}")
    evict = np.ones(EVICT_BYTES // 8)

    def flush_caches() -> None:
        evict.sum()   # reads every cache line of the buffer

    cold_calls = max(200, args.calls // 20)
    p50, p99, p999 = _percentiles(lambda: policy.act(obs), cold_calls, before=flush_caches)
    print(f"{'LoadedPolicy.act, caches flushed':36s} {p50:8.1f} {p99:8.1f} {p999:9.1f}   "
          f"({cold_calls} calls; weights read from memory)")
    print("target: LoadedPolicy.act p99 <= 100 us on one CPU thread")
    if args.env_steps > 0:
        _bench_env(args.env_steps)
    return 0


def _bench_env(steps: int) -> None:
    from lander_hil.policy.env import LanderEnv

    env = LanderEnv()
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    episodes, sim_s = 0, 0.0
    t0 = time.perf_counter()
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(rng.uniform(-1, 1, 3).astype(np.float32))
        sim_s += env.step_dt
        if term or trunc:
            episodes += 1
            env.reset()
    wall = time.perf_counter() - t0
    env.close()
    print(f"training env: {steps} steps ({episodes} episodes ended) in {wall:.1f} s = {steps / wall:.0f} steps/s "
          f"at {env.config.policy_rate_hz:g} Hz, {sim_s / wall:.0f}x real time, one process")


if __name__ == "__main__":
    sys.exit(main())
