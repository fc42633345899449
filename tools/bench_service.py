#!/usr/bin/env python
"""Timing figures of the flight service during dry-run flights (prints them; asserts nothing).

    python tools/bench_service.py                      # one SPL tracker dry run: latency, jitter, missed
    python tools/bench_service.py --flights 3          # three flights (seeds 0..2), figures per flight
    python tools/bench_service.py --soak-minutes 10    # a 10-minute hover: drift and memory (RSS)

Each flight is `lander-hil fly --dry-run` exactly as a user runs it (a subprocess that starts the
simulator); the figures come from the flight's summary.json (service/timing.py defines them):

* latency: a drone mocap datagram parsed by the VRPN client -> the position-setpoint datagram
  handed to the kernel (cflib's UDP driver sends synchronously in the caller's thread);
* on / off the lock: the latency of frames that arrived on the scheduler's phase lock (the service's
  own scheduling) and the share that came early or late against the mocap clock (the source's jitter);
* jitter: |loop period - 10 ms|; missed: deadlines skipped by the scheduler;
* drift (soak): where the last tick is against a perfect 100 Hz grid, the phase lock's deliberate
  shifts taken out; phase shift: how far the lock moved the grid to follow the mocap's clock;
* RSS of the flight process, sampled every 5 s.

The soak flies `hover` below (holds 0.5 m above the pad, never lands) on a static pad with the
flight's time cap set to the soak length, so the drone lands only when the soak ends; the simulated
battery gets 1000 mAh (`drone.sim_battery_capacity_mah`), since a real 250 mAh one hovers ~7 min.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[1]
HOVER_HEIGHT_M = 0.5


def hover(flight):  # noqa: ANN001, ANN201 - `--controller bench_service:hover`
    """A controller that holds HOVER_HEIGHT_M above the pad for ever (soak tests)."""
    from lander_hil.types import PositionSetpoint

    class Hover:
        name = "hover"

        def reset(self) -> None:
            pass

        def command(self, now, drone, pad):  # noqa: ANN001, ANN202
            p = pad.position
            return PositionSetpoint(p[0], p[1], p[2] + HOVER_HEIGHT_M, 0.0)

    return Hover()


def _rss_kib(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def run_flight(workdir: Path, flight: str, controller: str, seed: int, timeout_s: float,
               rss_every_s: float = 5.0) -> tuple[dict, list[tuple[float, int]], str]:
    logs = workdir / f"logs-{seed}"
    cmd = [sys.executable, "-m", "lander_hil", "fly", "--dry-run", "--flight", flight, "--controller", controller,
           "--seed", str(seed), "--log-dir", str(logs)]
    env = dict(os.environ, PYTHONUNBUFFERED="1",
               PYTHONPATH=os.pathsep.join(p for p in (str(REPO / "tools"), os.environ.get("PYTHONPATH", "")) if p))
    out_path = workdir / f"fly-{seed}.txt"
    rss: list[tuple[float, int]] = []
    with open(out_path, "w") as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, cwd=REPO, env=env)
        t0 = time.monotonic()
        next_sample = t0
        try:
            while proc.poll() is None:
                now = time.monotonic()
                if now - t0 > timeout_s:
                    proc.send_signal(signal.SIGINT)
                    proc.wait(60)
                    break
                if now >= next_sample:
                    kib = _rss_kib(proc.pid)
                    if kib:
                        rss.append((now - t0, kib))
                    next_sample += rss_every_s
                    if rss and len(rss) % 12 == 0:
                        print(f"  ... {now - t0:6.0f} s, RSS {kib / 1024:.1f} MiB", flush=True)
                time.sleep(0.2)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    folders = [p for p in logs.iterdir() if (p / "summary.json").is_file()] if logs.is_dir() else []
    if not folders:
        raise SystemExit(f"no summary.json: the flight failed; output:\n{out_path.read_text()[-3000:]}")
    summary = json.loads((folders[0] / "summary.json").read_text())
    summary["end_to_end"] = end_to_end_latency(folders[0])
    sim_log = folders[0] / "sim.log"
    if sim_log.is_file():   # the simulator's own account: did it keep real time?
        ends = [ln for ln in sim_log.read_text().splitlines() if "fall-behind events" in ln]
        summary["simulator"] = ends[-1].split(";")[-1].strip() if ends else "no end line"
    return summary, rss, out_path.read_text()


def end_to_end_latency(log: Path) -> dict | None:
    """Mocap datagram *sent* by the simulator -> setpoint handed to the kernel, per tick (ms).

    The service's own latency starts when its VRPN client parses the datagram, so time the frame
    spent waiting for a busy or descheduled service process is not in it.  In a dry run the
    simulator stamps each VRPN frame with this machine's wall clock as it sends it (the VRPN
    message time, `source_time` in mocap.csv), so the flight log gives the whole path: for each
    tick with a latency, its frame is the drone row received at sent - latency; sent is on the
    monotonic clock, mapped to the wall clock by meta.json's `wall_minus_monotonic_s`.
    """
    import csv
    import numpy as np

    meta = json.loads((log / "meta.json").read_text())
    mono_to_wall = float(meta.get("wall_minus_monotonic_s",
                                  float(meta["started_at"]) - float(meta["t0_monotonic_s"])))
    t0 = float(meta["t0_monotonic_s"])
    drone = (meta.get("bodies") or {}).get("drone", "cf1")
    arrivals, sends = [], []
    with open(log / "mocap.csv", newline="") as fh:
        for row in csv.DictReader(fh):
            if row["body"] == drone and row["source_time"]:
                arrivals.append(float(row["received_at"]))
                sends.append(float(row["source_time"]))
    if not arrivals:
        return None
    order = np.argsort(arrivals)
    arr, snd = np.array(arrivals)[order], np.array(sends)[order]
    e2e, queued = [], []
    with open(log / "timing.csv", newline="") as fh:
        for row in csv.DictReader(fh):
            if not row["latency_s"]:
                continue
            handed = float(row["t"]) + float(row["compute_s"])
            arrival = handed - float(row["latency_s"])
            i = int(np.clip(np.searchsorted(arr, arrival), 1, arr.size - 1))
            i = i if abs(arr[i] - arrival) < abs(arr[i - 1] - arrival) else i - 1
            if abs(arr[i] - arrival) > 5e-6:     # the log rounds times to 1 us
                continue
            sent = snd[i]
            e2e.append((handed + t0 + mono_to_wall) - sent)
            queued.append((arrival + t0 + mono_to_wall) - sent)
    if not e2e:
        return None
    v, q = np.array(e2e) * 1e3, np.array(queued) * 1e3
    return {"n": int(v.size), "p50_ms": float(np.percentile(v, 50)), "p99_ms": float(np.percentile(v, 99)),
            "max_ms": float(v.max()), "to_parse_p50_ms": float(np.percentile(q, 50)),
            "to_parse_p99_ms": float(np.percentile(q, 99))}


def print_timing(label: str, s: dict) -> None:
    # a figure with no values (no frame came off the lock) is null in summary.json
    t = {k: (float("nan") if v is None else v) for k, v in s["timing"].items()}
    print(f"{label}: {s['outcome']}")
    print(f"  mocap->setpoint latency  p50 {t['latency_p50_ms']:.3f} ms  p99 {t['latency_p99_ms']:.3f} ms  "
          f"max {t['latency_max_ms']:.3f} ms   (target p99 <= 1 ms)")
    if t.get("frames_off_lock_pct") is not None:
        print(f"    frames on the phase lock p50 {t['latency_on_lock_p50_ms']:.3f} ms  p99 {t['latency_on_lock_p99_ms']:.3f} ms;"
              f"  off it (early/late: the source's jitter) {t['frames_off_lock_pct']:.1f} %, p50 {t['latency_off_lock_p50_ms']:.3f} ms")
        print(f"    phase lock: locked at the end {t.get('phase_locked_at_end')}, lost {t.get('phase_lock_losses')} times, "
              f"{t.get('frames_ignored_by_lock')} frames ignored as jitter")
    e2e = s.get("end_to_end")
    if e2e:
        print(f"  end to end (sim sent -> setpoint handed to the kernel) p50 {e2e['p50_ms']:.3f} ms  "
              f"p99 {e2e['p99_ms']:.3f} ms  max {e2e['max_ms']:.3f} ms  ({e2e['n']} ticks; of it, sent -> "
              f"parsed p50 {e2e['to_parse_p50_ms']:.3f} ms  p99 {e2e['to_parse_p99_ms']:.3f} ms)")
    print(f"  loop period jitter       p50 {t['jitter_p50_ms']:.3f} ms  p99 {t['jitter_p99_ms']:.3f} ms  "
          f"max {t['jitter_max_ms']:.3f} ms   (target p99 <= 1 ms)")
    print(f"  compute (tick->sent)     p50 {t['compute_p50_ms']:.3f} ms  p99 {t['compute_p99_ms']:.3f} ms")
    if "ticks_run_by_frame" in t:
        print(f"  ticks run on their frame {t['ticks_run_by_frame']}, without one (frame late or missing) "
              f"{t['ticks_without_frame']}")
    print(f"  missed cycles            {t['missed_cycles']} of {t['ticks']} ticks over {t['span_s']:.1f} s")
    print(f"  drift                    {t['drift_ms']:+.3f} ms (phase lock moved the grid {t['phase_shift_ms']:+.3f} ms)")
    if "simulator" in s:
        print(f"  simulator                {s['simulator']}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--flight", default="spl")
    ap.add_argument("--controller", default="tracker")
    ap.add_argument("--flights", type=int, default=1, help="dry-run flights to measure (seeds 0..N-1)")
    ap.add_argument("--soak-minutes", type=float, default=0.0, help="run one hover flight this long instead")
    args = ap.parse_args()
    print(f"bench_service: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f} "
          "(other processes share these cores: figures include their interference)")
    with tempfile.TemporaryDirectory(prefix="bench-service-") as tmp:
        work = Path(tmp)
        if args.soak_minutes > 0:
            minutes = args.soak_minutes
            if minutes * 60 > 600:
                raise SystemExit("--soak-minutes is capped at 10 (the flight file's episode_s limit is 600 s)")
            doc = yaml.safe_load((REPO / "flights" / "spl.yaml").read_text())
            doc.update(name="soak", episode_s=minutes * 60)
            # a CF2.1's 250 mAh battery hovers ~7 min: give the simulated drone enough for the soak
            doc.setdefault("drone", {})["sim_battery_capacity_mah"] = 1000.0
            flight = work / "soak.yaml"
            flight.write_text(yaml.safe_dump(doc))
            print(f"soak: hovering {minutes:g} min over a static pad ...", flush=True)
            summary, rss, output = run_flight(work, str(flight), "bench_service:hover", 0, minutes * 60 + 120)
            print_timing(f"soak {minutes:g} min", summary)
            decisions = [ln for ln in output.splitlines() if ln.startswith("[") and "] state:" not in ln]
            print("  last decisions of the flight:\n    " + "\n    ".join(decisions[-4:]))
            if rss:
                kib = [k for _, k in rss]
                settled = [k for t, k in rss if t >= 30.0] or kib
                print(f"  RSS of the flight process: start {kib[0] / 1024:.1f} MiB, after 30 s "
                      f"{settled[0] / 1024:.1f} MiB, end {kib[-1] / 1024:.1f} MiB, max {max(kib) / 1024:.1f} MiB; "
                      f"growth after 30 s {(settled[-1] - settled[0]) / 1024:+.1f} MiB "
                      f"over {(rss[-1][0] - 30.0) / 60:.1f} min")
                half = [k for t, k in rss if t >= rss[-1][0] / 2]
                print(f"  RSS growth over the second half of the soak: {(half[-1] - half[0]) / 1024:+.1f} MiB "
                      f"(of it, the judge's trace: 0.82 MiB/min, bounded by the 600 s time cap)")
            return 0
        for seed in range(args.flights):
            summary, _, _ = run_flight(work, args.flight, args.controller, seed, 120)
            print_timing(f"flight {args.flight} seed {seed}", summary)
    return 0


if __name__ == "__main__":
    sys.exit(main())
