"""tools/judge_policy.py: a training run's file is shipped or not by its three bars, so each bar must
catch what it is for (a lost nominal landing, a worse mean, a flip or an off-centre cell of a drone
the firmware hovers) and ignore what it is not for (a variant the firmware cannot hover); and "the
same quality as the shipped file" must see a small paired gap and one flip more."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("judge_policy", REPO / "tools" / "judge_policy.py")
assert _spec is not None and _spec.loader is not None
judge = importlib.util.module_from_spec(_spec)
sys.modules["judge_policy"] = judge          # its dataclasses look their module up
_spec.loader.exec_module(judge)


def _nominal(means: dict[str, float], landed: dict[str, int] | None = None, trials: int = 100) -> dict:
    landed = landed or {}
    return {"summary": {sc: {"trials": trials, "successes": landed.get(sc, trials), "precision_m": {"mean": m}}
                        for sc, m in means.items()}}


def _grid(cells: dict[str, dict[str, tuple[int, int, dict, float | None]]], not_hovering: tuple[str, ...] = ()) -> dict:
    return {"meta": {"variants": {v: {"hover_check": {"hovers": v not in not_hovering}} for v in cells}},
            "cells": {v: {sc: {"successes": ok, "trials": n, "failures": f, "precision_mean_m": m}
                          for sc, (ok, n, f, m) in cs.items()} for v, cs in cells.items()}}


MEANS = {"spl": 0.005, "lmpl": 0.015, "cmpl": 0.010, "ctl": 0.012}


def test_bar_1_wants_every_nominal_trial_of_100_and_995_of_1000_lmpl() -> None:
    ok = judge.nominal_figures(_nominal(MEANS), _nominal({"lmpl": 0.016}, {"lmpl": 995}, trials=1000))
    assert ok["lmpl"] == (995, 1000, 0.016)                  # LMPL judged on the long run
    assert judge.bar_success(ok).passed
    one_lost = judge.nominal_figures(_nominal(MEANS, {"cmpl": 99}), None)
    v = judge.bar_success(one_lost)
    assert not v.passed and v.reasons == ["CMPL landed 99/100"]
    long_short = judge.nominal_figures(_nominal(MEANS), _nominal({"lmpl": 0.016}, {"lmpl": 994}, trials=1000))
    assert not judge.bar_success(long_short).passed


def test_bar_2_no_worse_than_the_reference_and_better_than_the_tracker() -> None:
    mine = judge.nominal_figures(_nominal(MEANS), None)
    ref = judge.nominal_figures(_nominal({**MEANS, "spl": 0.0051}), None)
    tracker = judge.nominal_figures(_nominal({sc: m * 2 for sc, m in MEANS.items()}), None)
    assert judge.bar_precision(mine, ref, tracker, ("ppo-s6", "tracker")).passed
    worse_spl = judge.nominal_figures(_nominal({**MEANS, "spl": 0.0052}), None)
    v = judge.bar_precision(worse_spl, ref, tracker, ("ppo-s6", "tracker"))
    assert not v.passed and len(v.reasons) == 1 and v.reasons[0].startswith("SPL 0.0052 m worse than ppo-s6")
    level_with_tracker = judge.nominal_figures(_nominal({**MEANS, "ctl": 0.024}), None)
    v = judge.bar_precision(level_with_tracker, None, tracker, ("ppo-s6", "tracker"))
    assert not v.passed and "CTL" in v.reasons[0] and "tracker" in v.reasons[0]


def test_bar_3_catches_a_flip_a_lost_landing_and_an_off_centre_cell_but_not_a_drone_that_cannot_hover() -> None:
    clean = {"nominal": {"spl": (5, 5, {}, 0.006), "lmpl": (5, 5, {}, 0.049)},
             "cannot-hover": {"spl": (0, 5, {"crash": 5}, None)}}
    v, lines = judge.bar_grid({"grid7": _grid(clean, not_hovering=("cannot-hover",))})
    assert v.passed, v.reasons
    assert lines["grid7"].startswith("10/10 hovering landed, 0 flips, 0 cells over")
    # the same variant hovering: its crashes count
    v, _ = judge.bar_grid({"grid7": _grid(clean)})
    assert not v.passed and "cannot-hover SPL landed 0/5" in v.reasons[0]
    # 98 % of 10 trials is all 10; a flip fails even where the cell's rate would pass (50 trials)
    flip = {"heavy": {"cmpl": (49, 50, {"flip": 1}, 0.02)}}
    v, _ = judge.bar_grid({"lm19": _grid(flip)})
    assert not v.passed and v.reasons == ["lm19 heavy CMPL: 1 flip(s)"]
    off = {"light": {"lmpl": (5, 5, {}, 0.0501)}}
    v, lines = judge.bar_grid({"a": _grid(clean, not_hovering=("cannot-hover",)), "b": _grid(off)})
    assert not v.passed and v.reasons == ["b light LMPL mean 0.0501 m"]
    assert "1 cells over" in lines["b"]
    assert not judge.bar_grid({})[0].passed                # nothing flown is not a pass


def test_the_command_reads_flown_folders_and_names_the_failing_bar(tmp_path: Path,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    """--no-fly over folders laid out as the script flies them: a policy with one flip on the grid
    passes bars 1 and 2 and fails bar 3 by that cell; an unflown controller is said to be unflown."""
    def write(name: str, tag: str, doc: dict, grid: bool = False) -> None:
        folder = tmp_path / f"{name}-{tag}"
        folder.mkdir()
        (folder / ("grid.json" if grid else "results.json")).write_text(json.dumps(doc))
    write("mine", "nom5", _nominal(MEANS))
    write("mine", "grid7", _grid({"heavy": {"spl": (4, 5, {"flip": 1}, 0.01)}}), grid=True)
    write("ppo-s6", "nom5", _nominal({sc: m * 1.1 for sc, m in MEANS.items()}))
    write("tracker", "nom5", _nominal({sc: m * 2 for sc, m in MEANS.items()}))
    rc = judge.main(["--no-fly", "--out", str(tmp_path), "--nominal-seed", "5", "--grid-seeds", "7",
                     "mine=unused.pt", "ppo-s6", "tracker", "shipped"])
    out = capsys.readouterr().out
    assert rc == 0
    mine = out.split("== mine")[1].split("==")[0]
    assert "bar 1 (>= 99.5% landed each): passes" in mine
    assert "bar 2 (precision no worse than ppo-s6, better than tracker): passes" in mine
    assert "bar 3" in mine and "FAILS: grid7 heavy SPL landed 4/5" in mine
    assert "not flown" in out.split("== shipped")[1]


def test_a_controller_spec_becomes_eval_arguments() -> None:
    assert judge.controller_args("tracker") == ("tracker", ["--controller", "tracker"])
    assert judge.controller_args("shipped")[1] == ["--controller", "policy", "--policy", "shipped", "--assurance", "off"]
    assert judge.controller_args("s1=runs/s1/model.pt")[1][3] == "runs/s1/model.pt"
    with pytest.raises(SystemExit, match="expected NAME=POLICY"):
        judge.controller_args("runs/x.pt")


def _episodes(precisions: dict[str, list[float | None]]) -> dict:
    """A results.json with episodes (episode seed = trial) and its summary; None: a failed landing."""
    eps = [{"scenario": sc, "trial": i, "episode_seed": i,
            "result": {"success": p is not None, "precision_m": p}}
           for sc, ps in precisions.items() for i, p in enumerate(ps)]
    summary = {sc: {"trials": len(ps), "successes": sum(p is not None for p in ps),
                    "precision_m": {"mean": sum(p for p in ps if p is not None) / max(1, sum(p is not None for p in ps))}}
               for sc, ps in precisions.items()}
    return {"episodes": eps, "summary": summary}


def _grid_episodes(outcomes: list[tuple[str, str, float | None, float]]) -> dict:
    """A grid.json with episodes: (variant, scenario, precision or None, peak tilt rad)."""
    from lander_hil.evaluation.grid import summarise_cell

    variants = {v for v, _, _, _ in outcomes}
    episodes = [{"variant": v, "scenario": s, "trial": i, "episode_seed": i,
                 "result": {"success": p is not None, "precision_m": p, "outcome": "landed" if p else "crash",
                            "peak_tilt_rad": tilt, "crashed": p is None}}
                for i, (v, s, p, tilt) in enumerate(outcomes)]
    cells = {v: {s: summarise_cell([e for e in episodes if e["variant"] == v and e["scenario"] == s])
                 for s in {e["scenario"] for e in episodes if e["variant"] == v}} for v in variants}
    return {"meta": {"variants": {v: {"hover_check": {"hovers": True}} for v in variants}},
            "cells": cells, "episodes": episodes}


def test_same_quality_as_the_shipped_file_pairs_episodes_and_pools_the_grids(tmp_path: Path,
                                                                            capsys: pytest.CaptureFixture[str]) -> None:
    """Q1 fails a file 2 mm worse on every SPL episode (a small mean gap the pairing settles) and
    passes one level within the noise; Q2 fails a file with one flip more than the shipped file."""
    rng = __import__("numpy").random.default_rng(3)
    base = {sc: list(rng.uniform(0.003, 0.03, 40)) for sc in ("spl", "lmpl", "cmpl", "ctl")}
    noisy = {sc: [p + (0.001 if i % 2 else -0.001) for i, p in enumerate(ps)] for sc, ps in base.items()}  # level: +-1 mm
    worse_spl = {**noisy, "spl": [p + 0.002 for p in base["spl"]]}
    clean = [("heavy", "spl", 0.01, 0.2)] * 5 + [("light", "lmpl", 0.02, 0.2)] * 5
    flipped = clean[:4] + [("heavy", "spl", None, 2.5)] + clean[5:]

    def write(name: str, tag: str, doc: dict, grid: bool = False) -> None:
        folder = tmp_path / f"{name}-{tag}"
        folder.mkdir()
        (folder / ("grid.json" if grid else "results.json")).write_text(json.dumps(doc))
    for name, nominal, grid in (("shipped", base, clean), ("level", noisy, clean), ("worse", worse_spl, clean),
                                ("flips", noisy, flipped)):
        write(name, "nom5", _episodes(nominal))
        write(name, "grid7", _grid_episodes(grid), grid=True)
        write(name, "lm9", _grid_episodes(clean), grid=True)
    assert judge.main(["--no-fly", "--out", str(tmp_path), "--nominal-seed", "5", "--grid-seeds", "7",
                       "--low-margin-seed", "9", "shipped", "level", "worse", "flips"]) == 0
    out = capsys.readouterr().out.split("the same quality as the shipped file?")[1]
    section = {name: out.split(f"== {name}\n")[1].split("==")[0] for name in ("level", "worse", "flips")}
    assert "Q1 (bar 1, no paired precision significantly worse): passes" in section["level"]
    assert "Q2 (no more failed landings, flips, cells over): passes" in section["level"]
    assert "the same quality: yes" in section["level"]
    assert "FAILS: SPL +2.0 mm (+2.0 to +2.0), 40 pairs: significantly worse" in section["worse"]
    assert "the same quality: no" in section["worse"]
    assert "Q1 (bar 1, no paired precision significantly worse): passes" in section["flips"]
    assert "FAILS: 1 failed hovering landings against the shipped file's 0; 1 flips against the shipped file's 0" \
        in section["flips"]
    assert "pooled: failed 1 / 20, flips 1" in section["flips"]


def test_the_arrival_line_takes_the_landings_that_record_a_touchdown_speed_and_says_when_none_do() -> None:
    def ep(success: bool, speed: float | None) -> dict:
        result = {"success": success}
        if speed is not None:
            result["touchdown_speed_mps"] = speed
        return {"result": result}

    docs = [{"episodes": [ep(True, 0.4), ep(True, 0.6), ep(False, 1.3)]}, {"episodes": [ep(True, 0.5), ep(True, None)]}]
    assert judge.arrival_median(docs) == pytest.approx(0.5)      # the failed 1.3 m/s arrival is not a landing
    assert judge.arrival_median([{"episodes": [ep(True, None)]}]) is None   # flown before the judge recorded it
