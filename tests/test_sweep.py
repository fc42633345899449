"""Sweep files: validation that names the key, expansion into trials, and the CLI's refusals (no Ray needed)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from lander_hil.cli import main
from lander_hil.cluster.sweep import SweepError, load_sweep, parse_sweep, prepare_folder

EXAMPLE = Path(__file__).resolve().parents[1] / "sweeps" / "example.yaml"


def test_the_example_sweep_expands_its_grid_and_trials():
    sweep = load_sweep(EXAMPLE)
    assert sweep.algo == "ppo" and len(sweep.trials) == 2 * 2 * 2 + 2
    first = sweep.trials[0]
    assert first.overrides == {"seed": 1, "hyper.learning_rate": 3.0e-4, "reward.landed_bonus": 70}
    assert first.settings["steps"] == 500_000 and first.settings["env.scenarios"] == ["spl", "lmpl", "cmpl", "ctl"]
    last = sweep.trials[-1]
    assert last.overrides["env.mocap_latency_s"] == [0.0, 0.04] and last.settings["hyper.learning_rate"] == 3.0e-4
    assert {sweep.cpus_for(t) for t in sweep.trials} == {4}
    assert len({t.id for t in sweep.trials}) == len(sweep.trials)


def test_a_trial_becomes_the_train_config_it_describes():
    from lander_hil.cluster.sweep import trial_config

    sweep = parse_sweep({"base": {"steps": 1000, "envs": 2, "reward": {"failure_penalty": 150}},
                         "grid": {"seed": [4], "hyper.learning_rate": ["3e-4"], "env.kf_spread": [0.1],
                                  "env.mocap_noise_m": [[0.001, 0.003]]}})
    cfg = trial_config(sweep.trials[0], sweep.algo, Path("/tmp/x"))
    assert (cfg.steps, cfg.envs, cfg.seed) == (1000, 2, 4)
    assert cfg.hyper == {"learning_rate": 3e-4}          # YAML's text '3e-4' read as the number it is
    assert cfg.env.kf_spread == 0.1 and cfg.env.mocap_noise_m == (0.001, 0.003)
    assert cfg.env.reward.failure_penalty == 150 and cfg.evaluate_at_end


@pytest.mark.parametrize("doc, message", [
    ({"gird": {"seed": [1]}}, "gird: unknown key"),
    ({"algo": "dqn"}, "algo: 'dqn' is not allowed"),
    ({"base": {"stepz": 10}}, "base.stepz: unknown setting"),
    ({"grid": {"reward.landed_bonu": [1]}}, "grid.reward.landed_bonu: unknown reward constant"),
    ({"grid": {"hyper.lr": [1e-4]}}, "grid.hyper.lr: unknown ppo hyperparameter"),
    ({"trials": [{"env.mass": 0.1}]}, "trials[0].env.mass: unknown env setting"),
    ({"grid": {"seed": 3}}, "grid.seed: must be a non-empty list"),
    ({"grid": {"env.mass_spread": [0.1, 0.7]}}, "trial t001 (env.mass_spread=0.7): mass_spread must be in [0, 0.5)"),
    ({"base": {"steps": 2.5}}, "steps must be a whole number"),
    ({"cpus_per_trial": 0}, "cpus_per_trial"),
])
def test_a_bad_sweep_file_names_the_key(doc, message):
    with pytest.raises(SweepError) as err:
        parse_sweep(doc, "bad.yaml")
    assert message in str(err.value) and str(err.value).startswith("bad.yaml: ")


def test_the_cli_reports_a_bad_sweep_file_in_one_line_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("base:\n  reward:\n    landed_bonu: 3\n")
    assert main(["sweep", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "base.reward.landed_bonu: unknown reward constant" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


def test_a_sweep_folder_is_not_resumed_with_another_sweep_file(tmp_path, capsys):
    prepare_folder(parse_sweep({"grid": {"seed": [1, 2]}}, "a.yaml"), tmp_path / "o")
    other = tmp_path / "b.yaml"
    other.write_text("grid:\n  seed: [1, 3]\n")
    assert main(["sweep", str(other), "--out", str(tmp_path / "o")]) == 2
    assert "holds another sweep (a.yaml; t001 differs)" in capsys.readouterr().err


@pytest.mark.parametrize("argv", [["sweep", str(EXAMPLE)], ["eval", "--ray", "local", "--trials", "1"]])
def test_without_ray_the_commands_say_how_to_get_it(monkeypatch, tmp_path, capsys, argv):
    monkeypatch.setitem(sys.modules, "ray", None)         # as if the cluster extra were not installed
    assert main([*argv, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "Ray is not installed; install it with pip install 'lander-hil[cluster]'" in err
    assert len(err.strip().splitlines()) == 1
