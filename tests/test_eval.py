"""`lander-hil eval` and the lockstep runner on the real SimRig (short runs)."""

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from lander_hil.cli import main
from lander_hil.config.flight import load_flight
from lander_hil.core.observation import OBSERVATION_LAYOUT
from lander_hil.evaluation.judge import WorldFacts, judge_episode
from lander_hil.controller_spec import build_controller
from lander_hil.evaluation.runner import episode_seed, run_episode_in_rig


def test_tracker_lands_on_a_moving_pad_in_the_simulator():
    from lander_hil.sim.rig import SimRig
    flight = load_flight("lmpl")
    rig = SimRig(flight, episode_seed(1, "lmpl", 0), airborne_start=True)
    try:
        run = run_episode_in_rig(rig, flight, build_controller("tracker", flight))
        result = judge_episode(run.trace, WorldFacts(rig.world.pad_half_size_m, flight.episode_s))
    finally:
        rig.close()
    assert result.success, result.outcome
    assert result.precision_m < 0.2 and result.time_to_land_s < flight.episode_s


class TowardsPad:
    """A stand-in for a learned policy: step towards the pad, down once above it."""

    metadata = SimpleNamespace(action_scale_m=0.1, control_rate_hz=50.0, observation_layout=list(OBSERVATION_LAYOUT))

    def act(self, obs):
        d = obs[9:12] * np.array([3.0, 3.0, 2.0])
        a = np.clip(d * 4.0, -1, 1)
        if np.hypot(d[0], d[1]) > 0.05:
            a[2] = 0.0
        return a


def test_a_policy_controller_flies_the_same_loop_and_is_judged():
    from lander_hil.sim.rig import SimRig
    flight = load_flight("spl")
    rig = SimRig(flight, 7, airborne_start=True)
    try:
        run = run_episode_in_rig(rig, flight, build_controller("policy", flight, policy=TowardsPad()))
        result = judge_episode(run.trace, WorldFacts(rig.world.pad_half_size_m, flight.episode_s))
    finally:
        rig.close()
    assert run.ticks > 10
    assert result.outcome                      # judged either way; this toy usually lands
    assert any(e["kind"] == "state" for e in run.events)


def test_episode_seeds_are_stable_and_distinct():
    assert episode_seed(1, "spl", 0) == episode_seed(1, "spl", 0)
    assert len({episode_seed(1, s, t) for s in ("spl", "lmpl") for t in range(50)}) == 100


def _eval(tmp_path, *extra):
    return main(["eval", "--no-progress", "--out", str(tmp_path), *extra])


def test_eval_writes_tables_and_same_seed_gives_same_numbers(tmp_path, capsys):
    args = ("--scenarios", "spl,lmpl", "--trials", "2", "--seed", "3", "--plots", "1")
    assert _eval(tmp_path / "a", *args) == 0
    out = capsys.readouterr().out
    assert "Table I" in out and "Table III" in out and "LMPL" in out
    assert _eval(tmp_path / "b", *args, "--workers", "2") == 0
    a = json.loads((tmp_path / "a" / "results.json").read_text())
    b = json.loads((tmp_path / "b" / "results.json").read_text())
    assert a["summary"] == b["summary"]
    assert [e["result"] for e in a["episodes"]] == [e["result"] for e in b["episodes"]]
    md = (tmp_path / "a" / "results.md").read_text()
    assert md.startswith("# Evaluation") and "1 worker," in md and "| Median | p95 |" in md
    assert "starts with the drone airborne" in out
    p95 = a["summary"]["spl"]["precision_m"]["p95"]
    assert a["summary"]["spl"]["precision_m"]["median"] <= p95 <= a["summary"]["spl"]["precision_m"]["max"]
    # the first trial of each scenario is plotted, and so is each scenario's least precise landing,
    # flown again for its trajectory (the same episode: its plot is listed beside it in results.md)
    worst = {n: s["worst"] for n, s in a["summary"].items()}
    assert all(len(w) == 1 and w[0]["success"] for w in worst.values())
    for name in ("spl", "lmpl"):
        eps = [e for e in a["episodes"] if e["scenario"] == name]
        assert worst[name][0]["precision_m"] == max(e["result"]["precision_m"] for e in eps)
        assert worst[name][0]["plot"] == f"plots/{name}-{worst[name][0]['trial']:03d}.png"
        assert f"- {name.upper()} trial {worst[name][0]['trial']} (episode seed {worst[name][0]['episode_seed']})" in md
    assert sorted(p.name for p in (tmp_path / "a" / "plots").iterdir()) == sorted(
        {"lmpl-000.png", "spl-000.png", "precision_cdf.png", "touchdowns.png"}
        | {Path(w[0]["plot"]).name for w in worst.values()})
    # the plotted trials overlaid in one recording
    from lander_hil.recording.viewer import read_recording
    trials = read_recording(tmp_path / "a" / "trials.rrd")
    assert trials["world/flights/spl-000/drone"] and trials["world/flights/lmpl-000/pad"]


def test_worst_landings_are_the_failures_then_the_least_precise() -> None:
    from lander_hil.evaluation.report import worst_landings

    def ep(trial, precision):
        return {"trial": trial, "result": {"success": precision is not None, "precision_m": precision}}
    eps = [ep(0, 0.01), ep(1, None), ep(2, 0.2), ep(3, 0.05), ep(4, None)]
    assert [e["trial"] for e in worst_landings(eps)] == [1, 4, 2]
    assert [e["trial"] for e in worst_landings(eps, failures=1, landed=2)] == [1, 2, 3]
    assert worst_landings([]) == []


@pytest.mark.parametrize("args, message", [
    (("--scenarios", "nowhere"), "no flight file 'nowhere'"),
    (("--controller", "magic"), "unknown controller 'magic'"),
    (("--controller", "policy"), "needs --policy"),
    (("--controller", "policy", "--policy", "missing.pt"), "missing.pt"),
    (("--trials", "0"), "--trials"),
])
def test_bad_input_is_one_clear_error_and_exit_2(tmp_path, capsys, args, message):
    assert _eval(tmp_path, *args) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_bad_flight_file_names_the_key(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("scenario: spl\npad:\n  path:\n    kind: circle\n")
    assert _eval(tmp_path / "o", "--scenarios", str(bad)) == 2
    assert "pad.path.kind" in capsys.readouterr().err
