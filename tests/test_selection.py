"""A recipe stage's checkpoint selection: the written rule decides (robust first, then precise, an
incumbent kept unless clearly beaten, the least bad when nothing passes), and bad select blocks are
refused with the key named."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from lander_hil.policy.recipe import RecipeError, load_recipe
from lander_hil.policy.selection import INCUMBENT, SelectionRule, choose, score_candidate

ROOT = Path(__file__).resolve().parents[1]
RULE = SelectionRule(checkpoints=(100,))
SCENARIOS = ("spl", "lmpl")


def _cell(trials: int = 5, successes: int = 5, precision: float | None = 0.02, flips: int = 0) -> dict:
    return {"trials": trials, "successes": successes, "precision_mean_m": precision,
            "failures": {"flip": flips} if flips else {}}


def _nominal(precisions=(0.01, 0.02), successes=(100, 100)) -> dict:
    return {s: {"trials": 100, "successes": n, "precision_m": {"mean": p}}
            for s, p, n in zip(SCENARIOS, precisions, successes)}


def _score(label="step_100", cells=None, hovers=None, nominal=None):
    cells = cells or {"nominal": {s: _cell() for s in SCENARIOS}, "heavy": {s: _cell() for s in SCENARIOS}}
    return score_candidate(label, f"{label}.pt", cells, hovers or {"nominal": True, "heavy": True},
                           nominal or _nominal(), RULE)


def test_a_candidate_passes_only_when_every_hovering_landing_lands_precisely_and_the_nominal_drone_lands() -> None:
    ok = _score()
    assert ok.passes and ok.hovering_trials == 20 and ok.nominal_mean_m == pytest.approx(0.015)
    one_miss = _score(cells={"nominal": {"spl": _cell(successes=4), "lmpl": _cell()}})
    assert not one_miss.passes and "1 of 10 hovering landings failed" in one_miss.why_not
    assert one_miss.worst_cell == "nominal spl" and one_miss.worst_cell_success == 0.8
    flipped = _score(cells={"nominal": {"spl": _cell(successes=4, flips=1), "lmpl": _cell()}})
    assert "1 flips" in flipped.why_not
    loose = _score(cells={"heavy": {"spl": _cell(precision=0.051), "lmpl": _cell()}})
    assert not loose.passes and loose.cells_over_limit == 1 and loose.worst_precision_cell == "heavy spl"
    nominal_miss = _score(nominal=_nominal(successes=(100, 98)))
    assert not nominal_miss.passes and "nominal lmpl 98%" in nominal_miss.why_not


def test_a_variant_the_firmware_cannot_hover_does_not_count() -> None:
    cells = {"nominal": {s: _cell() for s in SCENARIOS},
             "beyond": {s: _cell(successes=0, precision=None, flips=5) for s in SCENARIOS}}
    assert _score(cells=cells, hovers={"nominal": True, "beyond": False}).passes
    assert not _score(cells=cells, hovers={"nominal": True, "beyond": True}).passes


def test_the_most_precise_passing_candidate_is_chosen_and_a_passing_start_needs_the_margin() -> None:
    start = _score(INCUMBENT, nominal=_nominal((0.020, 0.020)))
    slightly = _score("step_100", nominal=_nominal((0.019, 0.019)))     # 5 % better: within the noise
    clearly = _score("step_200", nominal=_nominal((0.017, 0.018)))      # 12.5 % better
    robust_but_loose = _score("step_300", nominal=_nominal((0.005, 0.005)),
                              cells={"heavy": {"spl": _cell(precision=0.08), "lmpl": _cell()}})
    assert choose([start, slightly], RULE)[0] is start
    chosen, why = choose([start, slightly, clearly, robust_but_loose], RULE)
    assert chosen is clearly and "beats the starting policy" in why
    # a start that fails the rule is no bar: the best passing checkpoint
    failing_start = _score(INCUMBENT, cells={"heavy": {"spl": _cell(successes=3), "lmpl": _cell()}})
    assert choose([failing_start, slightly, clearly], RULE)[0] is clearly


def test_when_nothing_passes_the_least_bad_is_chosen_and_said() -> None:
    flips = _score("step_100", cells={"heavy": {"spl": _cell(successes=3, flips=2), "lmpl": _cell()}})
    loose = _score("step_200", cells={"heavy": {"spl": _cell(precision=0.07), "lmpl": _cell()}})
    looser = _score("step_300", cells={"heavy": {"spl": _cell(precision=0.09), "lmpl": _cell()}})
    chosen, why = choose([flips, looser, loose], RULE)
    assert chosen is loose and not chosen.passes and "no candidate passes" in why


def _recipe_with(tmp_path: Path, **changes) -> Path:
    doc = yaml.safe_load((ROOT / "recipes" / "lander.yaml").read_text())
    for key, value in changes.items():
        if key.startswith("stage_"):
            doc["stages"][int(key[len("stage_"):])].update(value)
        else:
            doc[key] = value
    path = tmp_path / "r.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def test_the_shipped_recipe_selects_precise_polish_narrow_and_the_file_it_exports() -> None:
    recipe = load_recipe(ROOT / "recipes" / "lander.yaml")
    rules = {s.name: s.select for s in recipe.stages}
    steps = {s.name: s.steps for s in recipe.stages}
    assert rules["value-warmup"] is None and rules["robust"] is None
    # time and time-precise go on from their last weights; the last stage's choice is what ships
    assert rules["time"] is None and rules["time-precise"] is None
    assert recipe.doc["export"] == "selected"
    assert rules["precise"].checkpoints == (100_000, 200_000, 300_000, 400_000)
    assert rules["polish"].checkpoints[-1] <= steps["polish"] and rules["narrow"].checkpoints[-1] <= steps["narrow"]
    assert rules["time-margin"].checkpoints[-1] == steps["time-margin"]
    # every selection flies the low-thrust-margin drones with more trials a cell, and the last one
    # may fall back to the narrow stage's choice
    last = rules["time-margin"]
    for rule in (rules["precise"], rules["polish"], rules["narrow"], last):
        assert rule.focus_grid == "low-margin" and rule.focus_grid_trials >= 2 * rule.grid_trials
    assert last.fallback == ("narrow",)
    # the selection seeds are not the seeds the README reports (grid 7 and 29, nominal 1)
    for rule in (rules["precise"], rules["polish"], rules["narrow"], last):
        assert rule.grid_seed not in (7, 29) and rule.nominal_seed != 1
    assert last.focus_grid_seed not in (7, 29)


@pytest.mark.parametrize(("changes", "message"), [
    ({"stage_3": {"select": {"checkpoints": [100000, 900000]}}}, "within the stage's 300000 steps"),
    ({"stage_3": {"select": {"checkpoints": [125000]}}}, "not multiples of checkpoint_every (50000)"),
    ({"stage_3": {"select": {"checkpoints": [100000], "grid_seeds": 4}}}, "select: unknown key(s) ['grid_seeds']"),
    ({"selection": {"max_cell_precision": 0.05}}, "selection: unknown key(s) ['max_cell_precision']"),
    ({"selection": {"replace_margin": 2}}, "replace_margin must be a number in [0, 0.9]"),
    # the recipe's last stages go on from the last weights (export: latest): asking for the last
    # stage's selection without one, or giving the last stage one without asking, is refused
    ({"export": "latest"}, "export: selected goes with a select: block on the last stage"),
    ({"stage_7": {"select": None}}, "export: selected goes with a select: block on the last stage"),
    ({"stage_7": {"select": {"checkpoints": [100000], "focus_grid_trials": 0}}},
     "focus_grid_trials must be a positive integer"),
    # a fallback is an earlier stage that chooses (time does not; a later stage is not yet chosen)
    ({"stage_7": {"select": {"checkpoints": [100000], "fallback": ["time"]}}}, "select.fallback ['time']"),
    ({"stage_4": {"select": {"checkpoints": [100000], "fallback": ["time-margin"]}}},
     "select.fallback ['time-margin']"),
])
def test_bad_select_blocks_name_the_key(tmp_path: Path, changes: dict, message: str) -> None:
    with pytest.raises(RecipeError) as err:
        load_recipe(_recipe_with(tmp_path, **changes))
    assert message in str(err.value) and "\n" not in str(err.value)


def test_a_stage_started_from_other_weights_than_the_recipe_now_chooses_is_refused(tmp_path: Path) -> None:
    import json

    from lander_hil.policy.recipe import _check_started_from

    chosen, other, copy = tmp_path / "chosen.zip", tmp_path / "other.zip", tmp_path / "copy" / "chosen.zip"
    chosen.write_bytes(b"weights A")
    other.write_bytes(b"weights B")
    copy.parent.mkdir()
    copy.write_bytes(b"weights A")
    stage = tmp_path / "04-polish"
    stage.mkdir()
    for same in (chosen, copy):           # the same weights, here or copied from another run folder
        (stage / "run.json").write_text(json.dumps({"init_from": {"checkpoint": str(same)}}))
        _check_started_from(stage, chosen)
    (stage / "run.json").write_text(json.dumps({"init_from": {"checkpoint": str(other)}}))
    with pytest.raises(RecipeError, match=f"started from {other}, but the recipe now starts it from {chosen}"):
        _check_started_from(stage, chosen)
    # the starting file has gone since (a worktree removed, a shipped policy renamed): the digest the
    # stage recorded decides, and other bytes under the recipe's path are still refused
    import hashlib

    gone = tmp_path / "gone" / "model.pt"
    (stage / "run.json").write_text(json.dumps({"init_from": {
        "checkpoint": str(gone), "sha256": hashlib.sha256(b"weights A").hexdigest()}}))
    _check_started_from(stage, chosen)
    with pytest.raises(RecipeError, match=f"started from {gone}"):
        _check_started_from(stage, other)
