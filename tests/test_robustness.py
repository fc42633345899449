"""Training over the spread of real drones: the randomisation reaches the simulated drone, recipes
run stage by stage and resume, and the robustness grid flies each variant on the same seeds."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from lander_hil.config.flight import load_flight
from lander_hil.evaluation.grid import GridError, failed_landings, failure_kind, load_grid
from lander_hil.evaluation.hover_check import hover_check
from lander_hil.policy.env import EnvConfig, LanderEnv
from lander_hil.policy.model_file import load_policy
from lander_hil.policy.recipe import RecipeError, load_recipe, run_recipe
from lander_hil.policy.reward import RewardParams
from lander_hil.sim.crazyflie_model import load_model as load_drone_model
from lander_hil.sim.variation import AirframeVariation
from lander_hil.sim.world import World

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.filterwarnings("ignore:.*torch.jit.*:DeprecationWarning")


def _spin_up_rpm(variation: AirframeVariation, steps: int = 25) -> float:
    world = World(load_flight("spl"), seed=1)
    try:
        variation.apply(world)
        for _ in range(steps):
            world.step((40000, 40000, 40000, 40000))
        return world.motor_rpm[0]
    finally:
        world.close()


def test_slow_motors_spin_up_slower_and_motor_factors_unbalance_thrust() -> None:
    fast = _spin_up_rpm(AirframeVariation(motor_tau_up_s=0.05))
    slow = _spin_up_rpm(AirframeVariation(motor_tau_up_s=0.2))
    # first order: after 50 ms a 50 ms motor is 63 % of the way, a 200 ms one 22 %
    assert slow < 0.5 * fast
    world = World(load_flight("spl"), seed=1)
    try:
        world.reset(1, (0.0, 0.0, 1.0), motors_spinning=True)
        world.set_motor_thrust_factors((1.2, 0.8, 0.8, 1.2))   # M1, M4 (+x side) push harder
        for _ in range(100):
            world.step((36000,) * 4)
        from lander_hil.types import tilt_from_quat
        assert tilt_from_quat(world.drone_state().orientation) > 0.2
        with pytest.raises(ValueError, match="four numbers"):
            world.set_motor_thrust_factors((1.0, 1.0, 1.0))
    finally:
        world.close()


def test_env_draws_every_quantity_within_its_range_and_applies_it() -> None:
    cfg = EnvConfig(scenarios=("spl",), mass_spread=0.35, kf_spread=0.1, motor_tau_s=[0.05, 0.2],
                    rotor_drag_factor=[0.5, 3.0], motor_asymmetry=0.03, battery_sag=(0.0, 0.08))
    env = LanderEnv(cfg)
    try:
        taus = []
        for seed in range(4):
            _, info = env.reset(seed=seed)
            model = env.rig.world.model
            assert 0.65 <= info["mass_factor"] <= 1.35 and 0.9 <= info["kf_factor"] <= 1.1
            assert model.motor_tau_up_s == info["motor_tau_up_s"] and 0.05 <= model.motor_tau_up_s <= 0.2
            assert 0.5 <= info["rotor_drag_factor"] <= 3.0
            assert all(0.97 <= info[f"motor{i}_thrust_factor"] <= 1.03 for i in range(1, 5))
            taus.append(model.motor_tau_up_s)
            for _ in range(25):                       # 1 s: the sag has begun
                if any(env.step(np.zeros(3))[2:4]):
                    break
            factors = env.rig.world._motor_thrust_factors
            want = info["motor1_thrust_factor"] * (1 - info["battery_sag"] * env._t / env.flight.episode_s)
            assert factors[0] == pytest.approx(want, rel=1e-3)
        assert len(set(taus)) == 4
    finally:
        env.close()
    with pytest.raises(ValueError, match="motor_tau_s"):
        EnvConfig(motor_tau_s=(0.2, 0.05))
    assert EnvConfig().randomisation()["motor_tau_s"] is None      # off unless asked: old runs unchanged


def test_low_margin_episodes_fly_the_heavy_weak_slow_box_and_leave_other_runs_unchanged() -> None:
    spread = dict(scenarios=("spl",), mass_spread=0.2, kf_spread=0.06, motor_tau_s=(0.05, 0.15))
    box = dict(low_margin_mass_factor=(1.15, 1.35), low_margin_kf_factor=(0.9, 0.95), low_margin_motor_tau_s=(0.1, 0.15))
    env = LanderEnv(EnvConfig(**spread, **box, low_margin_fraction=1.0))
    try:
        for seed in range(3):
            _, info = env.reset(seed=seed)
            assert info["low_margin"] == 1.0
            assert 1.15 <= info["mass_factor"] <= 1.35          # beyond the +-20 % spread: the box's own
            assert 0.9 <= info["kf_factor"] <= 0.95
            model = env.rig.world.model
            assert model.motor_tau_up_s == info["motor_tau_up_s"] and 0.1 <= model.motor_tau_up_s <= 0.15
            assert 0.1 <= info["motor_tau_down_s"] <= 0.15
    finally:
        env.close()
    # off (the default), the same seeds draw the same drones as a config that never heard of it
    plain, off = LanderEnv(EnvConfig(**spread)), LanderEnv(EnvConfig(**spread, **box))
    try:
        for seed in range(2):
            assert plain.reset(seed=seed)[1] == off.reset(seed=seed)[1]
    finally:
        plain.close()
        off.close()
    with pytest.raises(ValueError, match="low_margin_fraction"):
        EnvConfig(low_margin_fraction=1.5)
    with pytest.raises(ValueError, match="low_margin_kf_factor"):
        EnvConfig(low_margin_kf_factor=(0.95, 0.9))
    rand = load_recipe(ROOT / "recipes" / "lander.yaml").stages[-1].env.randomisation()
    assert rand["low_margin_fraction"] > 0 and rand["low_margin_mass_factor"][1] > 1 + rand["mass_spread"]


def test_the_late_braking_price_weighted_by_hover_thrust_spares_the_nominal_drone_only() -> None:
    """The env works out each episode's hover thrust fraction (weight / full thrust); with the
    price weighted by it a nominal drone diving at the pad earns exactly what it earns unpriced,
    and a heavy, weak one pays."""
    weighted = RewardParams(brake_cost_per_m=4000.0, brake_free_hover_fraction=0.53, brake_full_hover_fraction=0.60)
    box = dict(low_margin_fraction=1.0, low_margin_mass_factor=(1.3, 1.35), low_margin_kf_factor=(0.9, 0.92))

    def dive(reward: RewardParams, **drone: Any) -> tuple[float, float]:
        env = LanderEnv(EnvConfig(scenarios=("spl",), randomise=bool(drone), mass_spread=0.0, kf_spread=0.0,
                                  reward=reward, **drone))
        try:
            env.reset(seed=3)
            fraction, total = env.hover_thrust_fraction, 0.0
            for _ in range(60):
                _, r, terminated, truncated, _ = env.step(np.array([0.0, 0.0, -1.0]))
                total += r
                if terminated or truncated:
                    break
            return fraction, total
        finally:
            env.close()

    model = load_drone_model("cf2")
    nominal_fraction, nominal_plain = dive(RewardParams())
    assert nominal_fraction == pytest.approx(model.weight_n / model.max_thrust_n)
    assert dive(weighted)[1] == nominal_plain
    assert dive(RewardParams(brake_cost_per_m=4000.0))[1] < nominal_plain      # unweighted: it pays too
    heavy_fraction, heavy_plain = dive(RewardParams(), **box)
    assert heavy_fraction == pytest.approx(nominal_fraction * 1.3 / 0.9, rel=0.05) and heavy_fraction > 0.6
    assert dive(weighted, **box)[1] < heavy_plain


def _tiny_recipe(tmp_path: Path) -> Path:
    doc = yaml.safe_load((ROOT / "recipes" / "lander.yaml").read_text())
    doc.update(envs=1, checkpoint_every=64, eval_every=10_000, eval_episodes=1, progress_every_s=3600)
    doc["hyperparameters"].update(n_steps=64, batch_size=64, n_epochs=1)
    grid = tmp_path / "select-grid.yaml"      # the selection's grid, cut to two drones and one scenario
    grid.write_text("scenarios: [spl]\nvariants:\n  - {name: nominal}\n  - {name: light, mass_factor: 0.65}\n")
    assert doc["selection"]["focus_grid"] == "low-margin"
    focus = tmp_path / "focus-grid.yaml"      # the selections' low-margin grid, cut the same way
    focus.write_text("scenarios: [spl]\nvariants:\n  - {name: heavy, mass_factor: 1.3}\n"
                     "  - {name: slow, motor_tau_s: 0.15}\n")
    doc["selection"].update(grid=str(grid), grid_trials=1, nominal_trials=1, focus_grid=str(focus),
                            focus_grid_trials=2)
    last_selecting = [stage for stage in doc["stages"] if "select" in stage][-1]
    assert last_selecting is doc["stages"][-1]
    for stage in doc["stages"]:
        stage["steps"] = 128
        if "select" in stage:
            stage["select"]["checkpoints"] = [64, 128] if stage is last_selecting else [128]
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


@pytest.mark.slow
def test_recipe_warms_the_critic_on_the_shipped_actor_selects_resumes_and_exports_its_ranges(tmp_path: Path) -> None:
    recipe = load_recipe(_tiny_recipe(tmp_path))
    out = tmp_path / "run"
    model = run_recipe(recipe, out, command="test")
    shipped = load_policy(recipe.doc["init_from"])     # the shipped policy it starts from, by name (ppo-s6)
    assert shipped.path.name == "model_ppo_s6.pt"
    obs = np.random.default_rng(0).uniform(-1, 1, (16, 15)).astype(np.float32)
    from stable_baselines3 import PPO

    warm = PPO.load(out / "01-value-warmup" / "latest.zip", device="cpu")
    # the value warm-up held the actor: it still acts exactly as the shipped policy
    acts, _ = warm.predict(obs, deterministic=True)
    assert np.abs(acts - np.stack([shipped.act(o) for o in obs])).max() < 1e-5
    # the selecting stages scored their starting policy and the checkpoints named, on the selection seeds
    precise, polish, narrow, margin = (json.loads((out / f).read_text()) for f in (
        "03-precise/selection.json", "04-polish/selection.json", "05-narrow/selection.json",
        "08-time-margin/selection.json"))
    assert [s["label"] for s in precise["scores"]] == ["start", "step_128"]
    assert [s["label"] for s in polish["scores"]] == ["start", "step_128"]
    assert [s["label"] for s in narrow["scores"]] == ["start", "step_128"]
    assert [s["label"] for s in margin["scores"]] == ["start", "step_64", "step_128", "fallback-narrow"]
    # the narrow stage's choice is scored beside them: flown on the same seeds, focus grid and pad
    # feedforward in narrow's own selection, so those figures are reused, not flown again
    fallback = next(s for s in margin["scores"] if s["label"] == "fallback-narrow")
    narrow_choice = next(s for s in narrow["scores"] if s["label"] == narrow["chosen"]["label"])
    assert not (out / "08-time-margin" / "selection" / "fallback-narrow.json").exists()
    assert fallback["nominal_precision_m"] == narrow_choice["nominal_precision_m"]
    assert fallback["hovering_trials"] == narrow_choice["hovering_trials"] == 6
    assert narrow["rule"]["nominal_seed"] == 3
    # every selection flew the focus grid too (2 drones x 2 trials), under its own names
    assert all(s["hovering_trials"] == 2 + 4 for doc in (precise, polish, narrow, margin) for s in doc["scores"])
    start_figures = json.loads((out / "08-time-margin" / "selection" / "start.json").read_text())
    assert {"focus/heavy", "focus/slow", "nominal", "light"} <= set(start_figures["grid_cells"])
    assert start_figures["grid_cells"]["focus/heavy"]["spl"]["trials"] == 2
    # polish's starting policy is precise's choice, flown there already without the pad feedforward
    # that polish flies with: it is flown again, with it (figures flown without are never reused)
    start = json.loads((out / "04-polish" / "selection" / "start.json").read_text())
    polish_stage = next(s for s in recipe.stages if s.name == "polish")
    assert start["flown_with"]["pad_feedforward"]["gain_s2"] == polish_stage.env.pad_feedforward_gain_s2
    assert load_policy(polish["scores"][0]["policy_file"]).metadata.pad_feedforward is not None
    # the next stage started from what the selection chose; time and time-precise go on from the last
    # weights of the stage before, and the exported file is the last stage's selection's choice
    for folder, before_it in (("04-polish", precise), ("05-narrow", polish), ("06-time", narrow)):
        started = json.loads((out / folder / "run.json").read_text())["init_from"]["checkpoint"]
        assert Path(started) == Path(before_it["chosen"]["checkpoint"])
    for folder, before_it in (("07-time-precise", "06-time"), ("08-time-margin", "07-time-precise")):
        started = json.loads((out / folder / "run.json").read_text())["init_from"]["checkpoint"]
        assert Path(started) == out / before_it / "latest.zip"
    meta = load_policy(model).metadata
    assert meta.pad_feedforward == recipe.stages[-1].env.pad_feedforward()     # the file flies as its stage did
    last = PPO.load(margin["chosen"]["checkpoint"], device="cpu")
    acts, _ = last.predict(obs, deterministic=True)
    assert np.abs(acts - np.stack([load_policy(model).act(o) for o in obs])).max() < 1e-5
    assert (f"precise {precise['chosen']['label']}; polish {polish['chosen']['label']}; "
            f"narrow {narrow['chosen']['label']}; time-margin {margin['chosen']['label']}") in meta.training.notes
    # the model records the ranges of the stage its weights were trained in, and says which (the
    # time-margin stage's own, the time-precise stage's when its starting policy was kept, or those
    # of the stage the narrow choice was trained in when the fallback won)
    chosen = Path(margin["chosen"]["checkpoint"])
    chosen_folder = chosen.parent.parent if chosen.parent.name == "checkpoints" else chosen.parent
    trained_in = next(s for i, s in enumerate(recipe.stages) if chosen_folder == out / f"{i + 1:02d}-{s.name}")
    assert meta.training.randomisation == json.loads(json.dumps(trained_in.env.randomisation()))
    assert "the randomisation recorded is" in meta.training.notes
    assert meta.training.steps > shipped.metadata.training.steps
    run = json.loads((out / "02-robust" / "run.json").read_text())
    assert run["randomisation"]["rotor_drag_factor"] == [0.5, 3.0]
    # every stage trains on its own ranges (a stage may narrow them)
    for i, stage in enumerate(recipe.stages):
        folder = next(out.glob(f"{i + 1:02d}-*"))
        assert json.loads((folder / "run.json").read_text())["randomisation"] == json.loads(json.dumps(stage.env.randomisation()))
    # a second run of the same recipe redoes nothing: every stage and selection is finished
    before = {p: p.stat().st_mtime_ns for p in (out / "01-value-warmup" / "latest.zip",
                                                out / "08-time-margin" / "selection.json")}
    run_recipe(recipe, out, command="test again")
    assert all(p.stat().st_mtime_ns == t for p, t in before.items())
    # a selection stopped half way resumes: candidates already flown are not flown again
    scored = {p: p.stat().st_mtime_ns for p in (out / "08-time-margin" / "selection").glob("step_*.json")}
    (out / "08-time-margin" / "selection.json").unlink()
    run_recipe(recipe, out, command="resume the selection")
    assert len(scored) == 2 and all(p.stat().st_mtime_ns == t for p, t in scored.items())
    assert json.loads((out / "08-time-margin" / "selection.json").read_text())["chosen"] == margin["chosen"]
    # the developer's table of the selections names every candidate and marks the choice
    table = subprocess.run([sys.executable, str(ROOT / "tools" / "selection_table.py"), str(out)],
                           capture_output=True, text=True, timeout=60, check=True).stdout
    assert "### 03-precise" in table and "### 08-time-margin" in table and f"| **{margin['chosen']['label']}** |" in table
    assert "focus grid" in table


def test_bad_recipe_and_bad_grid_are_one_line_errors(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("algo: ppo\nstages:\n  - {name: a, steps: 10, randomisation: {mass_sprad: 0.3}}\n")
    with pytest.raises(RecipeError, match="mass_sprad"):
        load_recipe(bad)
    bad_env = tmp_path / "bad_env.yaml"
    bad_env.write_text("algo: ppo\nstages:\n  - {name: a, steps: 10, env: {observe_offset: true}}\n")
    with pytest.raises(RecipeError, match=r"stages\[0\]: env: unknown key\(s\) \['observe_offset'\]"):
        load_recipe(bad_env)
    typo = tmp_path / "typo.yaml"          # a misspelt starting policy is refused before any training
    typo.write_text("algo: ppo\ninit_from: ppo-s7\nstages:\n  - {name: a, steps: 10}\n")
    with pytest.raises(RecipeError, match=r"init_from: 'ppo-s7' is neither a shipped policy \(shipped, robust, ppo-s6\)"):
        load_recipe(typo)
    assert load_recipe(ROOT / "recipes" / "lander.yaml").doc["init_from"] == "ppo-s6"
    proc = subprocess.run([sys.executable, "-m", "lander_hil", "train", "--recipe", str(bad), "--out",
                           str(tmp_path / "r")], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 2 and "mass_sprad" in proc.stderr and not (tmp_path / "r").exists()
    proc = subprocess.run([sys.executable, "-m", "lander_hil", "train", "--recipe", "recipes/lander.yaml", "--steps",
                           "5", "--out", str(tmp_path / "r")], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 2 and "--steps" in proc.stderr and not (tmp_path / "r").exists()
    grid = tmp_path / "grid.yaml"
    grid.write_text("variants:\n  - {name: slow, motor_tau_s: 3}\n")
    with pytest.raises(GridError, match="motor_tau_s"):
        load_grid(grid)
    assert load_grid(ROOT / "grids" / "robustness.yaml").variants[0].airframe.is_nominal


def test_failure_kinds() -> None:
    assert failure_kind({"success": True, "outcome": "landed"}) is None
    assert failure_kind({"success": False, "outcome": "crash: tilted 170 deg", "peak_tilt_rad": 2.9}) == "flip"
    assert failure_kind({"success": False, "outcome": "crash: tilted 70 deg", "peak_tilt_rad": 1.2}) == "crash"
    assert failure_kind({"success": False, "outcome": "missed the pad: ...", "peak_tilt_rad": 0.1}) == "missed pad"
    assert failure_kind({"success": False, "outcome": "motors never cut: no touchdown", "peak_tilt_rad": 0.1}) == "timeout"


def test_a_grid_lists_each_failed_landing_with_its_seed_and_the_judges_words() -> None:
    def episode(variant: str, trial: int, success: bool, outcome: str, tilt: float = 0.1) -> dict:
        return {"variant": variant, "scenario": "lmpl", "trial": trial, "episode_seed": 1000 + trial,
                "result": {"success": success, "outcome": outcome, "peak_tilt_rad": tilt}}

    eps = [episode("nominal", 0, True, "landed on the pad 0.010 m from its centre"),
           episode("weak-slow", 7, False, "still moving relative to the pad (0.19 m/s)"),
           episode("corner", 2, False, "crash: tilted 170 deg in flight", tilt=2.9)]
    text = failed_landings(eps)
    assert text.startswith("Failed landings (2):")
    assert "- corner LMPL trial 2 (episode seed 1002): flip - crash: tilted 170 deg in flight" in text
    assert "- weak-slow LMPL trial 7 (episode seed 1007): other - still moving relative to the pad (0.19 m/s)" in text
    assert "nominal" not in text
    assert failed_landings(eps[:1]) == "Failed landings: none.\n"
    many = [episode("heavy", t, False, "motors never cut: no touchdown within the trace") for t in range(5)]
    short = failed_landings(many, limit=3)
    assert short.count("- heavy LMPL") == 3 and "and 2 more" in short


@pytest.mark.slow
def test_grid_eval_flies_each_variant_on_the_same_seeds(tmp_path: Path) -> None:
    grid = tmp_path / "g.yaml"
    grid.write_text("scenarios: [spl]\ntrials: 1\nseed: 3\nvariants:\n  - {name: nominal}\n"
                    "  - {name: heavy-slow, mass_factor: 1.35, thrust_factor: 0.9, motor_tau_s: 0.2}\n")
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "lander_hil", "eval", "--grid", str(grid), "--out", str(out),
                           "--no-progress"], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads((out / "grid.json").read_text())
    eps = {e["variant"]: e for e in doc["episodes"]}
    assert eps["nominal"]["episode_seed"] == eps["heavy-slow"]["episode_seed"]
    # the variant reached the simulated drone: same seed, another flight
    assert eps["nominal"]["result"]["peak_tilt_rad"] != eps["heavy-slow"]["result"]["peak_tilt_rad"]
    assert doc["meta"]["variants"]["heavy-slow"]["airframe"]["motor_tau_up_s"] == 0.2
    assert (out / "grid.png").stat().st_size > 10_000 and "| heavy-slow |" in (out / "grid.md").read_text()
    # each variant's controller-free hover check is in the file and the table
    assert doc["meta"]["variants"]["nominal"]["hover_check"]["hovers"] is True
    assert doc["meta"]["variants"]["heavy-slow"]["hover_check"]["hovers"] is False
    table = (out / "grid.md").read_text()
    assert "| hovers |" in table and "no: past 30°" in table and "firmware's own PID" in table
    # every failed landing is listed under the table with its episode seed and the judge's words
    failed = [e for e in doc["episodes"] if not e["result"]["success"]]
    assert ("Failed landings: none." in table) == (not failed)
    for e in failed:
        assert f"{e['variant']} SPL trial {e['trial']} (episode seed {e['episode_seed']})" in table
        assert e["result"]["outcome"] in table


def test_hover_check_tells_a_drone_the_firmware_cannot_fly_from_one_it_can() -> None:
    flight = load_flight("spl")
    nominal = hover_check(flight, None)
    assert nominal.hovers and nominal.peak_tilt_deg < 15 and nominal.final_error_m < 0.1
    assert nominal.describe().startswith("yes")
    # 35 % heavier, 10 % weaker, 200 ms motors: the firmware's attitude loop at its default gains
    # starts a growing oscillation in plain hover; no setpoint controller could land it
    heavy_slow = hover_check(flight, AirframeVariation(mass_factor=1.35, kf_factor=0.9,
                                                       motor_tau_up_s=0.2, motor_tau_down_s=0.2))
    assert not heavy_slow.hovers and heavy_slow.diverged_at_s is not None and heavy_slow.diverged_at_s > 1.0
    assert heavy_slow.describe().startswith("no: past 30°")


def _two_stage_recipe(tmp_path: Path, second: dict, first: dict | None = None) -> Path:
    """From nothing: a 128-step stage (with `first`'s keys), then `second` (a 128-step stage) after it."""
    doc = yaml.safe_load((ROOT / "recipes" / "lander.yaml").read_text())
    doc.update(envs=1, init_from=None, export="latest", checkpoint_every=64, eval_every=10_000, eval_episodes=1,
               progress_every_s=3600)
    doc.pop("selection")
    doc["hyperparameters"].update(n_steps=64, batch_size=64, n_epochs=1, log_std_init=-1.0)
    doc["stages"] = [{"name": "first", "steps": 128, **(first or {})},
                     {"name": "second", "steps": 128, **second}]
    path = tmp_path / "two.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


@pytest.mark.slow
def test_a_stage_can_start_from_the_actor_alone_as_from_a_policy_file(tmp_path: Path) -> None:
    """`start_from_actor`: the stage begins as `init_from: ppo-s6` begins a recipe - the stage before's
    actor, but a new critic, the stage's own action noise and a new reward normaliser - not with the
    stage before's whole state (a from-scratch chain would otherwise carry its shrunken noise on)."""
    import io
    import pickle
    import zipfile

    import torch
    from stable_baselines3 import PPO

    path = _two_stage_recipe(tmp_path, {"start_from_actor": True, "freeze_actor": True,
                                        "hyperparameters": {"log_std_init": -1.6}})
    out = tmp_path / "run"
    run_recipe(load_recipe(path), out, command="test")
    first, second = out / "01-first", out / "02-second"
    started = json.loads((second / "run.json").read_text())["init_from"]
    assert started["policy_file"] is True and Path(started["checkpoint"]) == second / "start-actor.pt"
    a, b = (PPO.load(f / "latest.zip", device="cpu") for f in (first, second))
    obs = np.random.default_rng(1).uniform(-1, 1, (16, a.observation_space.shape[0])).astype(np.float32)
    # the actor came across (held by the warm-up), the action noise is the stage's own, the critic new
    assert np.abs(a.predict(obs, deterministic=True)[0] - b.predict(obs, deterministic=True)[0]).max() < 1e-5
    assert torch.allclose(b.policy.log_std, torch.full_like(b.policy.log_std, -1.6))
    assert not torch.allclose(a.policy.log_std, b.policy.log_std)
    with zipfile.ZipFile(first / "latest.zip") as z:    # the critic first trained, before stage 2 ran
        critic_first = torch.load(io.BytesIO(z.read("policy.pth")), map_location="cpu")["value_net.weight"]
    assert critic_first.shape == b.policy.value_net.weight.shape
    assert not torch.allclose(critic_first, b.policy.value_net.weight)
    # the reward normaliser began again: it counts the second stage's steps only
    counts = [pickle.loads((f / "vecnormalize.pkl").read_bytes()).ret_rms.count for f in (first, second)]
    assert counts[1] <= counts[0] + 1
    # a rerun redoes nothing; a stage before that now holds other weights is refused, by name
    run_recipe(load_recipe(path), out, command="again")
    (first / "latest.zip").write_bytes((first / "checkpoints" / "step_64.zip").read_bytes())
    with pytest.raises(RecipeError, match=r"02-second starts from the actor of .*01-first/latest.zip"):
        run_recipe(load_recipe(path), out, command="changed")

    # without the key a stage goes on with all of the stage before's weights, its noise included
    (tmp_path / "plain").mkdir()
    plain = _two_stage_recipe(tmp_path / "plain", {"freeze_actor": True, "hyperparameters": {"log_std_init": -1.6}})
    out2 = tmp_path / "run2"
    run_recipe(load_recipe(plain), out2, command="plain")
    c, d = (PPO.load(out2 / f / "latest.zip", device="cpu") for f in ("01-first", "02-second"))
    assert torch.allclose(c.policy.log_std, d.policy.log_std) and not (out2 / "02-second" / "start-actor.pt").exists()


def test_start_from_actor_is_refused_on_the_first_stage_and_when_not_a_boolean(tmp_path: Path) -> None:
    doc = {"algo": "ppo", "stages": [{"name": "a", "steps": 10, "start_from_actor": True}]}
    (tmp_path / "first.yaml").write_text(yaml.safe_dump(doc))
    with pytest.raises(RecipeError, match=r"stages\[0\]: start_from_actor: the first stage starts from init_from"):
        load_recipe(tmp_path / "first.yaml")
    doc["stages"] = [{"name": "a", "steps": 10}, {"name": "b", "steps": 10, "start_from_actor": "yes"}]
    (tmp_path / "word.yaml").write_text(yaml.safe_dump(doc))
    with pytest.raises(RecipeError, match=r"stages\[1\]: start_from_actor must be true or false, got 'yes'"):
        load_recipe(tmp_path / "word.yaml")


@pytest.mark.slow
def test_a_nominal_stage_can_choose_its_checkpoint_on_the_nominal_drone_alone(tmp_path: Path) -> None:
    """`select: {grid: null}`: as ppo-s6 was chosen among its run's checkpoints, the candidates fly
    the four scenarios on the nominal drone only (no grid, no hover checks), and the next stage
    starts from the actor of the one chosen."""
    from lander_hil.policy.selection import choose, read_selection, score_candidate, selection_rule

    select = {"grid": None, "focus_grid": None, "include_start": False, "checkpoints": [64, 128],
              "nominal_seed": 3, "nominal_trials": 1}
    path = _two_stage_recipe(tmp_path, {"start_from_actor": True, "freeze_actor": True}, first={"select": select})
    out = tmp_path / "run"
    run_recipe(load_recipe(path), out, command="test")
    first = out / "01-first"
    doc = json.loads((first / "selection.json").read_text())
    assert doc["rule"]["grid"] is None and doc["grid_variants_hovering"] == {}
    assert [s["label"] for s in doc["scores"]] == ["step_64", "step_128"]       # no start: the stage's own
    for s in doc["scores"]:
        assert s["hovering_trials"] == 0 and set(s["nominal_success"]) == {"spl", "lmpl", "cmpl", "ctl"}
        figures = json.loads((first / "selection" / f"{s['label']}.json").read_text())
        assert figures["grid_cells"] == {} and all(v["trials"] == 1 for v in figures["nominal"].values())
    # the rule's choice, from those figures, and the next stage starts from its actor
    rule = selection_rule({}, select, "first", 128)
    scores = [score_candidate(s["label"], s["policy_file"], {}, {},
                              json.loads((first / "selection" / f"{s['label']}.json").read_text())["nominal"], rule)
              for s in doc["scores"]]
    assert doc["chosen"]["label"] == choose(scores, rule)[0].label == read_selection(first).label
    source = json.loads((out / "02-second" / "start-actor.json").read_text())
    assert Path(source["checkpoint"]) == Path(doc["chosen"]["checkpoint"])
    table = subprocess.run([sys.executable, str(ROOT / "tools" / "selection_table.py"), str(out)],
                           capture_output=True, text=True, timeout=60, check=True).stdout
    assert "no grid (the nominal drone alone), nominal seed 3 x 1" in table and "| - (no grid) |" in table


def test_a_nominal_only_selection_chooses_by_nominal_precision_and_refuses_a_focus_grid() -> None:
    from lander_hil.policy.selection import SelectionError, choose, score_candidate, selection_rule

    rule = selection_rule({"focus_grid": "low-margin"}, {"grid": None, "focus_grid": None, "checkpoints": [100],
                                                         "include_start": False}, "nominal-6", 100)
    assert rule.grid is None and rule.focus_grid is None

    def nominal(spl: float, landed: int = 100) -> dict:
        return {s: {"trials": 100, "successes": landed if s == "spl" else 100, "precision_m": {"mean": p}}
                for s, p in (("spl", spl), ("lmpl", 0.015), ("cmpl", 0.018), ("ctl", 0.02))}

    coarse, fine, unsure = (score_candidate(label, f"{label}.pt", {}, {}, nominal(spl, landed), rule)
                            for label, spl, landed in (("step_1", 0.008, 100), ("step_2", 0.005, 100),
                                                       ("step_3", 0.003, 98)))
    assert coarse.passes and fine.passes and not unsure.passes and "nominal spl 98%" in unsure.why_not
    assert choose([coarse, fine, unsure], rule)[0].label == "step_2"
    assert "no grid flown" in fine.describe() and "hovering" not in fine.describe()
    with pytest.raises(SelectionError, match=r"grid: null flies the nominal drone alone; a focus_grid \(low-margin\)"):
        selection_rule({"focus_grid": "low-margin"}, {"grid": None, "checkpoints": [100]}, "nominal-6", 100)


@pytest.mark.slow
def test_the_mean_of_a_stages_checkpoints_is_their_weights_mean_exported_as_the_stage_exports(tmp_path: Path) -> None:
    """tools/average_checkpoints.py (session 19's development): the mean policy's layers are the
    checkpoints' mean, it carries the pad feedforward of the stage's own export, and a checkpoint of
    another network is refused by name."""
    import importlib.util
    import io
    import zipfile

    import torch

    from lander_hil.core.feedforward import PadFeedforward
    from lander_hil.policy.export import export_checkpoint, network_from_checkpoint

    path = _two_stage_recipe(tmp_path, {})
    run_recipe(load_recipe(path), tmp_path / "run", command="test")
    stage = tmp_path / "run" / "01-first"
    ckpts = [stage / "checkpoints" / "step_64.zip", stage / "checkpoints" / "step_128.zip"]
    ff = PadFeedforward(gain_s2=0.45, window_s=0.4, max_accel_mps2=0.5)
    like = export_checkpoint(ckpts[-1], tmp_path / "like.pt", pad_feedforward=ff)
    spec = importlib.util.spec_from_file_location("average_checkpoints", ROOT / "tools" / "average_checkpoints.py")
    assert spec is not None and spec.loader is not None
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    assert tool.main([*map(str, ckpts), "--like", str(like), "--out", str(tmp_path / "mean.pt")]) == 0
    nets = [network_from_checkpoint(c)[0] for c in ckpts]
    mean = network_from_checkpoint(tmp_path / "mean.zip")[0]
    for got, a, b in zip(mean.linear_layers(), nets[0].linear_layers(), nets[1].linear_layers()):
        assert torch.allclose(got.weight, (a.weight + b.weight) / 2, atol=1e-7)
        assert not torch.allclose(a.weight, b.weight)
    assert load_policy(tmp_path / "mean.pt").metadata.pad_feedforward == ff
    # a checkpoint of another network (one layer a unit wider) is refused
    other = tmp_path / "other.zip"
    with zipfile.ZipFile(ckpts[0]) as zin, zipfile.ZipFile(other, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "policy.pth":
                state = torch.load(io.BytesIO(data), map_location="cpu")
                key = next(k for k in state if k.endswith("weight") and state[k].ndim == 2)
                state[key] = torch.zeros(state[key].shape[0] + 1, state[key].shape[1])
                buf = io.BytesIO()
                torch.save(state, buf)
                data = buf.getvalue()
            zout.writestr(item, data)
    with pytest.raises(SystemExit, match=r"other.zip is not the same network as .*step_128.zip"):
        tool.main([str(ckpts[1]), str(other), "--like", str(like), "--run-file", str(stage / "run.json"),
                   "--out", str(tmp_path / "bad.pt")])
