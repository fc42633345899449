"""tools/episode_trace.py: a failed landing re-flown tick by tick must be the same episode eval flew,
and the mechanism it names must be the one the ticks show (in the air, a touchdown that did not stay
down with the motors on, or a cut drone not yet at rest)."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("episode_trace", REPO / "tools" / "episode_trace.py")
assert _spec is not None and _spec.loader is not None
trace_tool = importlib.util.module_from_spec(_spec)
sys.modules["episode_trace"] = trace_tool
_spec.loader.exec_module(trace_tool)
TickRow = trace_tool.TickRow
DT = 0.01


def _ticks(heights, tilts, cut_at=None, thrust=40000.0):
    """A straight descent over the pad centre: heights (m above the pad top) and tilts (deg) per tick."""
    return [TickRow(k * DT, "descend", (0.0, 0.0, 0.5 + h), (0.0, 0.0, 0.5), tilt, None, thrust, (0, 0, 0, 0),
                    cut_at is not None and k >= cut_at) for k, (h, tilt) in enumerate(zip(heights, tilts))]


FAILED = {"success": False, "outcome": "crash: tilted 150 deg in flight"}


def test_tilting_over_before_touching_the_pad_is_attitude_lost_in_the_air():
    heights = [0.5 - 0.005 * k for k in range(60)]
    tilts = [0.0] * 40 + [70.0] * 20
    said = trace_tool.failure_mechanism(_ticks(heights, tilts), FAILED, DT)
    assert said.startswith("attitude lost in the air") and "0.40 s" in said


def test_a_fast_arrival_then_a_flip_with_the_motors_on_is_a_touchdown_that_did_not_stay_down():
    heights = [0.2 - 0.008 * k for k in range(24)] + [0.015, 0.03, 0.05, 0.06] + [0.06] * 20   # 0.8 m/s, bounce
    tilts = [5.0] * 32 + [90.0] * 16
    said = trace_tool.failure_mechanism(_ticks(heights, tilts, thrust=65535.0), FAILED, DT)
    assert said.startswith("a hard touchdown that did not stay down") and "motors still on" in said
    assert "0.80 m/s down" in said and "saturated 22 of the 22" in said


def test_a_cut_drone_still_rocking_when_judged_says_so():
    heights = [0.1 - 0.005 * k for k in range(18)] + [0.015] * 60
    tilts = [2.0] * 18 + [5.0, 20.0] * 30
    said = trace_tool.failure_mechanism(_ticks(heights, tilts, cut_at=20),
                                        {"success": False, "outcome": "still moving relative to the pad (0.19 m/s)"}, DT)
    assert said.startswith("touched the pad") and "still moving" in said and "5-20 deg" in said


def test_the_tool_re_flies_the_episode_eval_flew(tmp_path, capsys):
    from lander_hil.commands.eval import load_scenarios
    from lander_hil.controller_spec import ControllerSpec
    from lander_hil.core.assurance import with_assurance
    from lander_hil.evaluation.runner import EpisodeTask, run_episode_task

    flight = with_assurance(load_scenarios("lmpl")["lmpl"], "off")
    evaluated = run_episode_task(EpisodeTask("lmpl", 2, 5, flight, ControllerSpec("tracker", None), keep_trajectory=False))
    out = tmp_path / "ticks.json"
    assert trace_tool.main(["--scenario", "lmpl", "--seed", "5", "--trial", "2", "--controller", "tracker",
                            "--every", "50", "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert f"episode seed {evaluated['episode_seed']}" in printed and evaluated["result"]["outcome"] in printed
    doc = json.loads(out.read_text())
    assert doc["result"] == json.loads(json.dumps(evaluated["result"]))   # the same episode, to the last digit
    ticks = doc["ticks"]
    assert len(ticks) > 100 and all(len(t["motors"]) == 4 for t in ticks)
    assert ticks[0]["thrust"] > 0 and ticks[-1]["motors_off"]


def test_a_grid_episode_is_named_as_grid_md_names_it_and_a_wrong_name_says_what_there_is(capsys):
    import argparse

    import pytest

    from lander_hil.evaluation.runner import episode_seed

    def task(**kw):
        args = dict(grid=str(REPO / "grids" / "low-margin.yaml"), seed=7, variant="corner", scenario="ctl", trial=3,
                    drone=None, controller="tracker", policy="shipped", assurance="off")
        return trace_tool._task(argparse.Namespace(**{**args, **kw}))

    t = task()
    assert (t.variant, t.scenario, t.trial, t.seed) == ("corner", "ctl", 3, 7)
    assert t.airframe is not None and t.airframe.mass_factor == pytest.approx(1.35)
    assert episode_seed(t.seed, t.scenario, t.trial) == episode_seed(7, "ctl", 3)
    assert task(seed=None).seed == 19                       # the grid's own seed, as eval takes it
    for bad, said in ((dict(variant="cornr"), "no variant 'cornr'; it has heavy-weak-slow, corner"),
                      (dict(grid=None), "--variant needs --grid"),
                      (dict(controller="policy", policy="/nonexistent/model.pt"), "no policy file at /nonexistent")):
        with pytest.raises(SystemExit) as stop:
            task(**bad)
        assert stop.value.code == 2 and said in capsys.readouterr().err
