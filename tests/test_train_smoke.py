"""A short training run of each algorithm: checkpoints, resume, and an export that acts like the SB3 actor."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from lander_hil.cli import main
from lander_hil.policy.env import EnvConfig, LanderEnv
from lander_hil.policy.export import export_checkpoint
from lander_hil.policy.model_file import load_policy
from lander_hil.policy.train import TrainConfig, train

pytestmark = [pytest.mark.slow, pytest.mark.filterwarnings("ignore:.*torch.jit.*:DeprecationWarning")]

SMALL = {
    "ppo": {"n_steps": 64, "batch_size": 64, "n_epochs": 1},
    "sac": {"learning_starts": 50, "batch_size": 32, "train_freq": 8, "gradient_steps": 1},
    "td3": {"learning_starts": 50, "buffer_size": 10_000},
}


def _run(tmp_path: Path, algo: str, steps: int, **kw) -> TrainConfig:
    cfg = TrainConfig(algo=algo, steps=steps, envs=1, seed=3, out=tmp_path / algo, hyper=SMALL[algo],
                      env=EnvConfig(scenarios=("spl", "lmpl")), checkpoint_every=100, eval_every=100,
                      eval_episodes=1, progress_every_s=3600, command=f"test {algo}", **kw)
    train(cfg)
    return cfg


def _fine_tune(tmp_path: Path, name: str, init_from: Path, env: EnvConfig, learning_rate: float | None = None,
               seed: int = 4, **hyper_extra) -> TrainConfig:
    """Train 64 PPO steps from `init_from` into tmp_path/name (learning rate 0: the weights stay put)."""
    hyper = SMALL["ppo"] | ({} if learning_rate is None else {"learning_rate": learning_rate}) | hyper_extra
    cfg = TrainConfig(algo="ppo", steps=64, envs=1, seed=seed, out=tmp_path / name, init_from=init_from, hyper=hyper,
                      env=env, checkpoint_every=1000, eval_every=1000, eval_episodes=1, progress_every_s=3600,
                      command=f"test {name}", evaluate_at_end=False)
    train(cfg)
    return cfg


def _same_actions(checkpoint: Path, policy_path: Path, algo: str) -> float:
    from stable_baselines3 import PPO, SAC, TD3

    model = {"td3": TD3, "sac": SAC, "ppo": PPO}[algo].load(checkpoint, device="cpu")
    policy = load_policy(policy_path)
    obs = np.random.default_rng(0).uniform(-1, 1, (64, 15)).astype(np.float32)
    sb3, _ = model.predict(obs, deterministic=True)
    ours = np.stack([policy.act(o) for o in obs])
    return float(np.abs(sb3 - ours).max())


def test_ppo_run_checkpoints_evaluates_resumes_and_exports(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level("INFO", logger="lander_hil.train")
    cfg = _run(tmp_path, "ppo", 200)
    out = cfg.out
    # PPO collects 64-step rollouts here: the run says up front that 200 steps become 256, runs
    # exactly that, and ends with a summary ("1 env", not "1 envs")
    log_text = caplog.text
    assert "--steps 200 runs to 256 steps" in log_text and "(1 env)" in log_text
    assert "done: 256 steps this run" in log_text
    from stable_baselines3 import PPO
    assert PPO.load(out / "latest.zip", device="cpu").num_timesteps == 256
    assert (out / "latest.zip").is_file() and list((out / "checkpoints").glob("step_*.zip"))
    run = json.loads((out / "run.json").read_text())
    assert run["algorithm"] == "ppo" and run["env"]["action_scale_m"] == 0.5
    with open(out / "learning_curve.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert rows and {"spl_success", "lmpl_precision_m", "mean_success"} <= set(rows[0])

    # resume continues the same run to a higher step count
    more = TrainConfig(algo="ppo", steps=400, envs=1, seed=3, out=out, resume=True, hyper=SMALL["ppo"],
                       checkpoint_every=10_000, eval_every=10_000, eval_episodes=1, progress_every_s=3600,
                       command="test resume")
    train(more)
    from stable_baselines3 import PPO

    assert PPO.load(out / "latest.zip", device="cpu").num_timesteps >= 400
    run = json.loads((out / "run.json").read_text())
    assert run["command"] == "test ppo" and run["resumed"][0]["command"] == "test resume"

    model_pt = export_checkpoint(out / "latest.zip", tmp_path / "model.pt")
    meta = load_policy(model_pt).metadata
    assert meta.action_scale_m == 0.5 and meta.control_rate_hz == 25.0
    assert meta.training.algorithm == "ppo" and meta.training.seed == 3 and meta.training.steps >= 400
    assert meta.training.command == "test ppo"
    assert _same_actions(out / "latest.zip", model_pt, "ppo") < 1e-5

    # a fine-tune starts from those weights and its policy file counts the steps of both runs
    fine = TrainConfig(algo="ppo", steps=128, envs=1, seed=4, out=tmp_path / "fine", init_from=out / "latest.zip",
                       hyper=SMALL["ppo"], checkpoint_every=10_000, eval_every=10_000, eval_episodes=1,
                       progress_every_s=3600, command="test fine")
    train(fine)
    fine_meta = load_policy(export_checkpoint(fine.out / "latest.zip", tmp_path / "fine.pt")).metadata
    assert fine_meta.training.steps >= 400 + 128
    assert "fine-tuned" in fine_meta.training.notes and "test ppo" in fine_meta.training.notes


@pytest.mark.parametrize("algo", ["td3", "sac"])
def test_off_policy_runs_export_the_same_actions(tmp_path: Path, algo: str) -> None:
    cfg = _run(tmp_path, algo, 120)
    assert (cfg.out / "replay_buffer.pkl").is_file()
    model_pt = export_checkpoint(cfg.out / "latest.zip", tmp_path / f"{algo}.pt")
    assert load_policy(model_pt).metadata.training.algorithm == algo
    assert _same_actions(cfg.out / "latest.zip", model_pt, algo) < 1e-5


def test_cli_refuses_to_overwrite_a_run_and_to_resume_nothing(tmp_path: Path, capsys) -> None:
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "latest.zip").write_bytes(b"x")
    assert main(["train", "--out", str(tmp_path / "run"), "--steps", "10"]) == 2
    assert "pass --resume" in capsys.readouterr().err
    assert main(["train", "--out", str(tmp_path / "none"), "--steps", "10", "--resume"]) == 2
    assert "no " in capsys.readouterr().err
    assert main(["train", "--hyper", "[1]", "--out", str(tmp_path / "x")]) == 2
    assert main(["train", "--reward", '{"landing_precison": 1}', "--out", str(tmp_path / "x")]) == 2
    assert "unknown reward constant" in capsys.readouterr().err


def test_a_run_folder_in_use_is_refused(tmp_path: Path) -> None:
    from lander_hil.policy.train import _lock_run_folder

    held = _lock_run_folder(tmp_path)
    try:
        with pytest.raises(FileExistsError, match="being trained by pid"):
            train(TrainConfig(algo="ppo", steps=10, envs=1, out=tmp_path))
    finally:
        held.close()


def test_export_cli_explains_a_non_checkpoint(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "x.zip"
    bad.write_text("nope")
    assert main(["export", str(bad), str(tmp_path / "m.pt")]) == 2
    assert "not a stable-baselines3 checkpoint" in capsys.readouterr().err


def test_a_run_that_observes_the_setpoint_offset_starts_from_a_15_input_checkpoint_unchanged(tmp_path: Path) -> None:
    """Format 3: a paper-observation checkpoint initialises an 18-input run (the new inputs with zero
    weights), so fine-tuning starts from exactly the policy it had; its export is a format-3 file
    whose contract says it observes the offset."""
    from stable_baselines3 import PPO

    from lander_hil.core.observation import OFFSET_OBSERVATION_LAYOUT

    base = _run(tmp_path, "ppo", 64)
    wide = _fine_tune(tmp_path, "wide", base.out / "latest.zip",
                      EnvConfig(scenarios=("spl",), observe_setpoint_offset=True, action_filter_tau_s=0.1), 0.0)
    old = PPO.load(base.out / "latest.zip", device="cpu")
    new = PPO.load(wide.out / "latest.zip", device="cpu")
    rng = np.random.default_rng(1)
    obs = rng.uniform(-1, 1, (32, 15)).astype(np.float32)
    offsets = rng.uniform(-1, 1, (32, 3)).astype(np.float32)
    a_old, _ = old.predict(obs, deterministic=True)
    a_new, _ = new.predict(np.concatenate([obs, offsets], axis=1), deterministic=True)
    assert np.abs(a_old - a_new).max() < 1e-6          # learning rate 0: the widened network is the old one
    policy = load_policy(export_checkpoint(wide.out / "latest.zip", tmp_path / "wide.pt"))
    assert policy.metadata.format_version == 3
    assert policy.metadata.observation_layout == OFFSET_OBSERVATION_LAYOUT
    assert policy.metadata.action_filter_tau_s == 0.1
    assert np.abs(policy.act(np.concatenate([obs[0], offsets[0]])) - a_new[0]).max() < 1e-5
    with pytest.raises(ValueError, match="policy input must be a \\(18,\\)"):
        policy.act(obs[0])


def test_a_run_with_an_observation_history_starts_from_a_one_frame_checkpoint_unchanged(tmp_path: Path) -> None:
    """Format 4: a 15-input checkpoint initialises a 3-frame run (45 inputs, the earlier frames with zero
    weights), so it starts as exactly the old policy; its export is a format-4 file; a checkpoint
    whose inputs do not start the new layout (the offset's 18 into a run without it) is refused."""
    from stable_baselines3 import PPO

    from lander_hil.core.observation import policy_input_layout

    base = _run(tmp_path, "ppo", 64)
    env = EnvConfig(scenarios=("spl",), history_frames=3, action_filter_tau_s=0.1)
    hist = _fine_tune(tmp_path, "hist", base.out / "latest.zip", env, 0.0)
    old = PPO.load(base.out / "latest.zip", device="cpu")
    new = PPO.load(hist.out / "latest.zip", device="cpu")
    rng = np.random.default_rng(2)
    obs = rng.uniform(-1, 1, (32, 45)).astype(np.float32)
    a_old, _ = old.predict(obs[:, :15], deterministic=True)
    a_new, _ = new.predict(obs, deterministic=True)
    assert np.abs(a_old - a_new).max() < 1e-6
    policy = load_policy(export_checkpoint(hist.out / "latest.zip", tmp_path / "hist.pt"))
    assert policy.metadata.format_version == 4
    assert policy.metadata.observation_layout == policy_input_layout(False, 3)
    offset = _fine_tune(tmp_path, "offset", base.out / "latest.zip",
                        EnvConfig(scenarios=("spl",), observe_setpoint_offset=True), seed=5)
    with pytest.raises(ValueError, match="another network or observation"):
        _fine_tune(tmp_path, "wrong", offset.out / "latest.zip", env, seed=6)


def test_a_run_that_observes_the_thrust_starts_from_a_15_input_checkpoint_unchanged(tmp_path: Path) -> None:
    """Format 6: a paper-observation checkpoint initialises a run that also observes the firmware's
    thrust (the new input with zero weights), so it starts as exactly the old policy; the env hands
    it the thrust the simulated drone reports; its export is a format-6 file."""
    from stable_baselines3 import PPO

    from lander_hil.core.observation import policy_input_layout

    base = _run(tmp_path, "ppo", 64)
    env = EnvConfig(scenarios=("spl",), observe_thrust=True)
    wide = _fine_tune(tmp_path, "thrust", base.out / "latest.zip", env, 0.0)
    old = PPO.load(base.out / "latest.zip", device="cpu")
    new = PPO.load(wide.out / "latest.zip", device="cpu")
    obs = np.random.default_rng(3).uniform(-1, 1, (32, 16)).astype(np.float32)
    a_old, _ = old.predict(obs[:, :15], deterministic=True)
    a_new, _ = new.predict(obs, deterministic=True)
    assert np.abs(a_old - a_new).max() < 1e-6
    first, _ = LanderEnv(env).reset(seed=1)
    assert first.shape == (16,) and 0.3 < (first[-1] + 1) / 2 < 0.9   # a hovering drone's share of full thrust
    policy = load_policy(export_checkpoint(wide.out / "latest.zip", tmp_path / "thrust.pt"))
    assert policy.metadata.format_version == 6
    assert policy.metadata.observation_layout == policy_input_layout(False, 1, True)
    assert policy.metadata.thrust_filter_tau_s == env.thrust_filter_tau_s     # the run's own, in the contract


def test_a_history_input_gain_is_folded_into_the_exported_file_and_unfolded_from_one(tmp_path: Path) -> None:
    """history_input_gain scales the earlier frames' entries inside training only: the exported file
    reads the raw observation and acts as the trained SB3 actor does; a policy file or a checkpoint
    without the gain starts a run with it unchanged, and the other way round."""
    from stable_baselines3 import PPO

    from lander_hil.policy.input_gain import GAINS_KEY

    base = _run(tmp_path, "ppo", 64)
    env = EnvConfig(scenarios=("spl",), history_frames=3)
    rng = np.random.default_rng(3)
    obs = rng.uniform(-1, 1, (32, 45)).astype(np.float32)

    def actions(run: TrainConfig, x: np.ndarray = obs) -> np.ndarray:
        return PPO.load(run.out / "latest.zip", device="cpu").predict(x, deterministic=True)[0]

    gained = _fine_tune(tmp_path, "gained", base.out / "latest.zip", env, 0.0, history_input_gain=0.25)
    assert np.abs(actions(base, obs[:, :15]) - actions(gained)).max() < 1e-6   # widened from one frame, unchanged
    gains = PPO.load(gained.out / "latest.zip", device="cpu").policy.state_dict()[GAINS_KEY].numpy()
    assert gains.tolist() == [1.0] * 15 + [0.25] * 30
    learnt = _fine_tune(tmp_path, "learnt", gained.out / "latest.zip", env, 1e-2, history_input_gain=0.25)
    first = PPO.load(learnt.out / "latest.zip", device="cpu").policy.mlp_extractor.policy_net[0].weight
    assert float(first[:, 15:].detach().abs().max()) > 0            # the earlier frames are in use now
    a_learnt = actions(learnt)
    policy = load_policy(export_checkpoint(learnt.out / "latest.zip", tmp_path / "learnt.pt"))
    assert np.abs(np.stack([policy.act(o) for o in obs]) - a_learnt).max() < 1e-5   # folded: raw observation
    from_file = _fine_tune(tmp_path, "from-file", tmp_path / "learnt.pt", env, 0.0, history_input_gain=0.5)
    assert np.abs(actions(from_file) - a_learnt).max() < 1e-5                   # unfolded into other gains
    plain = _fine_tune(tmp_path, "plain", learnt.out / "latest.zip", env, 0.0)
    assert np.abs(actions(plain) - a_learnt).max() < 1e-5                       # and into none
    with pytest.raises(ValueError, match="history_input_gain must be a number in"):
        _fine_tune(tmp_path, "bad", base.out / "latest.zip", env, 0.0, history_input_gain=0.0)


def test_a_thrust_input_gain_scales_the_thrust_alone_and_is_folded_into_the_file(tmp_path: Path) -> None:
    """thrust_input_gain (> 1) multiplies the thrust entry inside training only, so its zero-started
    column can matter within a fine-tune; the exported file reads the raw input and acts as the
    trained actor does; a gain outside [1, 100] is refused before anything runs."""
    from stable_baselines3 import PPO

    from lander_hil.policy.input_gain import GAINS_KEY

    base = _run(tmp_path, "ppo", 64)
    env = EnvConfig(scenarios=("spl",), observe_thrust=True)
    obs = np.random.default_rng(4).uniform(-1, 1, (32, 16)).astype(np.float32)
    learnt = _fine_tune(tmp_path, "learnt", base.out / "latest.zip", env, 1e-2, thrust_input_gain=10.0)
    model = PPO.load(learnt.out / "latest.zip", device="cpu")
    assert model.policy.state_dict()[GAINS_KEY].numpy().tolist() == [1.0] * 15 + [10.0]
    assert float(model.policy.mlp_extractor.policy_net[0].weight[:, 15].detach().abs().max()) > 0
    policy = load_policy(export_checkpoint(learnt.out / "latest.zip", tmp_path / "learnt.pt"))
    sb3 = model.predict(obs, deterministic=True)[0]
    assert np.abs(np.stack([policy.act(o) for o in obs]) - sb3).max() < 1e-5     # folded: the raw input
    with pytest.raises(ValueError, match="thrust_input_gain must be a number in"):
        _fine_tune(tmp_path, "bad", base.out / "latest.zip", env, 0.0, thrust_input_gain=0.5)


@pytest.mark.slow
def test_ctrl_c_stops_a_two_env_run_between_steps_and_its_checkpoint_resumes(tmp_path: Path) -> None:
    """Ctrl-C (to the whole process group, as a terminal sends it) stops the run at its next env step
    - not inside a gradient update, whose half-made optimiser state no resume could load - and the
    env workers do not die of it first; the saved checkpoint resumes."""
    import os
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "lander_hil", "train", "--algo", "ppo", "--steps", "1000000", "--envs", "2",
           "--scenarios", "spl", "--out", str(out), "--checkpoint-every", "256", "--eval-every", "1000000",
           "--hyper", json.dumps({"n_steps": 64, "batch_size": 64, "n_epochs": 8})]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 240
        while not list(out.glob("checkpoints/step_*.zip")) and time.monotonic() < deadline:
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert "stopping at the next env step" in err and "interrupted at" in err, err[-3000:]
    assert proc.returncode == 130 and "--resume" in err.splitlines()[-1], err[-3000:]   # not "finished" to a script
    assert "Traceback" not in err, err[-3000:]
    from stable_baselines3 import PPO

    stopped = PPO.load(out / "latest.zip", device="cpu").num_timesteps
    assert 0 < stopped < 1_000_000
    resumed = subprocess.run([*cmd[:cmd.index("--steps") + 1], str(stopped + 128), *cmd[cmd.index("--steps") + 2:],
                              "--resume"], capture_output=True, text=True, timeout=240)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert PPO.load(out / "latest.zip", device="cpu").num_timesteps >= stopped + 128


def test_a_run_with_a_pad_feedforward_exports_it_and_export_can_override_it(tmp_path: Path) -> None:
    """Format 5: a run whose env leads the pad records the lead in run.json, its export carries it
    (the file flies as the run trained), and `lander-hil export --pad-feedforward` overrides it."""
    from lander_hil.core.feedforward import PadFeedforward

    run = _fine_tune(tmp_path, "lead", load_policy("ppo-s6").path,
                     EnvConfig(scenarios=("cmpl",), pad_feedforward_gain_s2=0.3, pad_feedforward_window_s=0.4))
    assert json.loads((run.out / "run.json").read_text())["env"]["pad_feedforward_gain_s2"] == 0.3
    policy = load_policy(export_checkpoint(run.out / "latest.zip", tmp_path / "lead.pt"))
    assert policy.metadata.format_version == 5
    assert policy.metadata.pad_feedforward == PadFeedforward(0.3, 0.4)
    assert main(["export", str(run.out / "latest.zip"), str(tmp_path / "none.pt"), "--pad-feedforward", "0"]) == 0
    assert load_policy(tmp_path / "none.pt").metadata.pad_feedforward is None
    assert main(["export", str(run.out / "latest.zip"), str(tmp_path / "x.pt"),
                 "--pad-feedforward-window-s", "0.3"]) != 0            # a window without a gain
