"""Re-fly one evaluated episode and show, tick by tick, how it ended: why did this landing fail?

An eval or a robustness grid names each failed landing by its cell and trial (grid.md's "failed
landings", grid.json's episodes).  Episodes are seeded from (seed, scenario, trial) alone, so the
same arguments fly the same episode again, here with a row per 100 Hz control tick: the Pilot's
state, the true height above the pad's top and offset from its centre, the tilt, the setpoint's
offset from the drone, the firmware's thrust and its four motor commands (the `stabilizer.thrust`
and `motor.m1..m4` log variables a real flight would log).  It then says which of the failure
mechanisms found in session 20 (docs/robustness/failure-mechanisms.md) the episode shows:

- attitude lost in the air: tilted past 60 deg before the drone touched the pad;
- a hard touchdown that bounced: it touched the pad descending fast, with the motors still on after
  (the touchdown detector waits for the drone to be still), and tilted past 60 deg after;
- still rocking or sliding when judged: the motors were cut, the drone had not come to rest on the
  pad half a second later.

    python tools/episode_trace.py --grid grids/low-margin.yaml --seed 307 --variant heavy-weak-slow \\
        --scenario ctl --trial 0 --policy runs/scratch-v2/model.pt --from 2.2 --to 3.5
    python tools/episode_trace.py --scenario lmpl --seed 1 --trial 4 --controller tracker --json out.json

Assurance is off unless `--assurance on` (judging sets fly the policy alone).  Rows are printed every
`--every` ticks between `--from` and `--to` (s); `--json` keeps every tick.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lander_hil.evaluation.judge import CONTACT_HEIGHT_M, CRASH_TILT_RAD
from lander_hil.evaluation.trace import TraceRecorder, WorldTruth
from lander_hil.types import tilt_from_quat

#: Tilt (deg) past which the drone counts as lost: the judge's crash tilt (the firmware's tumble limit).
LOST_TILT_DEG = math.degrees(CRASH_TILT_RAD)
#: A touchdown this fast (m/s, downwards relative to the pad) is hard.
HARD_TOUCHDOWN_MPS = 0.3
#: Ticks before contact over which the thrust's saturation is counted.
SATURATION_WINDOW_TICKS = 30
#: stabilizer.thrust at or above this counts as saturated (UINT16 command).
THRUST_SATURATED = 65000


@dataclass
class TickRow:
    """One control tick of the re-flown episode (world frame, m, m/s, deg)."""

    t: float
    state: str
    drone: tuple[float, float, float]
    pad: tuple[float, float, float]
    tilt_deg: float
    setpoint_offset: tuple[float, float, float] | None
    thrust: float
    motors: tuple[int, int, int, int]
    motors_off: bool

    @property
    def height_m(self) -> float:
        return self.drone[2] - self.pad[2]

    @property
    def offset_m(self) -> float:
        return math.hypot(self.drone[0] - self.pad[0], self.drone[1] - self.pad[1])


class TickRecorder(TraceRecorder):
    """The judge's rows (the world's truth) and a TickRow per tick from the rig and the Pilot."""

    def __init__(self, rig: Any, pilot: Any) -> None:
        super().__init__(WorldTruth(rig.world))
        self.rig, self.pilot, self.ticks = rig, pilot, []

    def record(self, now: float, motors_off: bool) -> None:
        super().record(now, motors_off)
        world, fw, pilot = self.rig.world, self.rig.firmware, self.pilot
        pos, orn, _, _ = world.drone_raw()
        pad, _ = world.pad_raw()
        sp = pilot.last_setpoint if not motors_off else None
        self.ticks.append(TickRow(
            now, pilot.state.value, tuple(pos), tuple(pad), math.degrees(tilt_from_quat(orn)),
            None if sp is None else (sp.x - pos[0], sp.y - pos[1], sp.z - pos[2]),
            fw.log_value("stabilizer.thrust"),
            tuple(int(fw.log_value(f"motor.m{i}")) for i in range(1, 5)), motors_off))


def failure_mechanism(ticks: list[TickRow], result: dict[str, Any], dt_s: float) -> str:
    """Which of the session-20 mechanisms the episode shows, in words (or what it did instead)."""
    if result.get("success"):
        return "landed: no failure to explain"
    contact = next((i for i, r in enumerate(ticks) if r.height_m < CONTACT_HEIGHT_M), None)
    lost = next((i for i, r in enumerate(ticks) if r.tilt_deg > LOST_TILT_DEG), None)
    if lost is not None and (contact is None or lost < contact):
        r = ticks[lost]
        return (f"attitude lost in the air: tilted past {LOST_TILT_DEG:g} deg at {r.t:.2f} s, "
                f"{r.height_m:.2f} m above the pad top, before touching it")
    if contact is None:
        return f"never came down to the pad ({result.get('outcome', '')})"
    c = ticks[contact]
    back = ticks[max(0, contact - 5)]
    vz = (c.drone[2] - c.pad[2] - back.height_m) / max(c.t - back.t, dt_s)
    window = ticks[max(0, contact - SATURATION_WINDOW_TICKS):contact]
    saturated = sum(1 for r in window if r.thrust >= THRUST_SATURATED)
    where = f"{c.offset_m:.3f} m from the centre"
    if lost is not None:
        cut = next((r.t for r in ticks if r.motors_off), None)
        on = "motors still on" if cut is None or cut > ticks[lost].t else f"motors cut at {cut:.2f} s"
        hard = "hard " if -vz >= HARD_TOUCHDOWN_MPS else ""
        return (f"a {hard}touchdown that did not stay down: touched the pad at {c.t:.2f} s {where}, "
                f"{-vz:.2f} m/s down, thrust saturated {saturated} of the {len(window)} ticks before; "
                f"{on}; tilted past {LOST_TILT_DEG:g} deg at {ticks[lost].t:.2f} s")
    end = ticks[-int(round(0.3 / dt_s)):]
    tilts = [r.tilt_deg for r in end]
    return (f"touched the pad at {c.t:.2f} s {where}, {-vz:.2f} m/s down; {result.get('outcome', '')}; "
            f"tilt over the last 0.3 s {min(tilts):.0f}-{max(tilts):.0f} deg")


def _bad(message: str) -> None:
    """Bad input: one line that names it, exit status 2 (as lander-hil's commands)."""
    print(f"episode_trace: {message}", file=sys.stderr)
    raise SystemExit(2)


def _task(args: argparse.Namespace):
    from lander_hil.commands.eval import load_scenarios
    from lander_hil.controller_spec import ControllerSpec
    from lander_hil.core.assurance import with_assurance
    from lander_hil.evaluation.runner import EpisodeTask

    policy = None
    if args.controller == "policy":
        from lander_hil.policy.model_file import PolicyFileError, load_policy
        try:
            policy = str(Path(load_policy(args.policy).path).resolve())
        except PolicyFileError as exc:
            _bad(f"--policy {args.policy}: {exc}")
    spec = ControllerSpec(args.controller, policy)
    if args.grid:
        from lander_hil.evaluation.grid import grid_tasks, load_grid
        grid = load_grid(args.grid)
        if args.variant not in [v.name for v in grid.variants]:
            _bad(f"{args.grid}: no variant {args.variant!r}; it has {', '.join(v.name for v in grid.variants)}")
        flights = {n: with_assurance(f, args.assurance)
                   for n, f in load_scenarios(",".join(grid.scenarios), args.drone or grid.drone).items()}
        if args.scenario not in flights:
            _bad(f"{args.grid}: no scenario {args.scenario!r}; it flies {', '.join(flights)}")
        seed = grid.seed if args.seed is None else args.seed
        for task in grid_tasks(grid, {args.scenario: flights[args.scenario]}, spec, seed=seed,
                               trials=args.trial + 1):
            if task.variant == args.variant and task.trial == args.trial:
                return task
        raise AssertionError("grid_tasks lists every trial")
    if args.variant:
        _bad("--variant needs --grid")
    flights = load_scenarios(args.scenario, args.drone)
    (name, flight), = flights.items()
    return EpisodeTask(name, args.trial, 0 if args.seed is None else args.seed, with_assurance(flight, args.assurance),
                       spec, keep_trajectory=False)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", required=True, help="spl | lmpl | cmpl | ctl, or a flight file")
    ap.add_argument("--trial", type=int, required=True, help="the trial's index in its cell (from 0)")
    ap.add_argument("--seed", type=int, help="the eval's --seed (default: the grid's, else 0)")
    ap.add_argument("--grid", help="the robustness grid the episode was flown in (grids/*.yaml)")
    ap.add_argument("--variant", help="the grid's drone variant")
    ap.add_argument("--drone", help="drone model (default: the grid's or the flight file's)")
    ap.add_argument("--controller", default="policy", choices=("policy", "tracker"))
    ap.add_argument("--policy", default="shipped", help="policy file or shipped name (default: shipped)")
    ap.add_argument("--assurance", choices=("on", "off"), default="off")
    ap.add_argument("--from", dest="t_from", type=float, default=0.0, help="first row printed (s)")
    ap.add_argument("--to", dest="t_to", type=float, default=math.inf, help="last row printed (s)")
    ap.add_argument("--every", type=int, default=3, help="print every n-th tick (default 3)")
    ap.add_argument("--json", help="write every tick, the result and the events here")
    args = ap.parse_args(argv)
    if args.trial < 0 or args.every < 1:
        ap.error("--trial must be >= 0 and --every >= 1")

    from lander_hil.evaluation.runner import run_episode_task

    task = _task(args)
    recorders: list[TickRecorder] = []

    def recorder(rig: Any, pilot: Any) -> TickRecorder:
        recorders.append(TickRecorder(rig, pilot))
        return recorders[-1]

    out = run_episode_task(task, recorder=recorder)
    ticks, result = recorders[0].ticks, out["result"]
    dt = 1.0 / task.flight.control_rate_hz
    where = f"{task.variant} " if task.variant else ""
    print(f"{where}{task.scenario} trial {task.trial} (episode seed {out['episode_seed']}): {result['outcome']}")
    for e in out["events"]:
        if e["kind"] in ("state", "motor_cut", "drone_crashed", "handover"):
            print(f"  {e['t']:6.2f} s  {e['reason']}")
    print(f"mechanism: {failure_mechanism(ticks, result, dt)}")
    print(f"{'t s':>6} {'state':<11} {'height':>7} {'offset':>7} {'tilt':>6} {'setpoint - drone (m)':>24} "
          f"{'thrust':>6}  motors")
    for i, r in enumerate(ticks):
        if args.t_from <= r.t <= args.t_to and i % args.every == 0:
            sp = "" if r.setpoint_offset is None else "({:+.3f},{:+.3f},{:+.3f})".format(*r.setpoint_offset)
            print(f"{r.t:6.2f} {r.state:<11} {r.height_m:7.3f} {r.offset_m:7.3f} {r.tilt_deg:6.1f} {sp:>24} "
                  f"{r.thrust:6.0f}  {' '.join(f'{m:5d}' for m in r.motors)}")
    if args.json:
        Path(args.json).write_text(json.dumps({
            "episode_seed": out["episode_seed"], "result": result, "events": out["events"],
            "mechanism": failure_mechanism(ticks, result, dt),
            "ticks": [r.__dict__ for r in ticks]}))
        print(f"every tick: {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
