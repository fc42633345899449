"""Pad-acceleration feedforward: the setpoint leads a turning pad, and the policy file says so."""

from __future__ import annotations

import json
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from lander_hil.core.controllers import PolicyController
from lander_hil.core.estimator import DroneEstimate, PadEstimate
from lander_hil.core.feedforward import PadAccelerationEstimator, PadFeedforward
from lander_hil.types import IDENTITY_QUAT, Vec3

pytestmark = pytest.mark.filterwarnings("ignore:.*torch.jit.*:DeprecationWarning")


def test_the_fit_recovers_a_constant_acceleration_and_ignores_repeated_stamps() -> None:
    est = PadAccelerationEstimator(window_s=0.3, max_accel_mps2=5.0)
    for i in range(60):
        t = 0.01 * i
        for _ in range(2):                     # the controller sees each pose on more than one tick
            est.observe(t, 0.1 + 0.3 * t + 0.5 * 0.4 * t * t, 2.0 - 0.5 * 0.25 * t * t)
    ax, ay = est.acceleration(0.595)
    assert ax == pytest.approx(0.4, abs=1e-6) and ay == pytest.approx(-0.25, abs=1e-6)


def test_nothing_is_fed_forward_before_half_a_window_of_poses_or_once_the_pad_is_lost() -> None:
    est = PadAccelerationEstimator(window_s=0.3, max_accel_mps2=5.0)
    for i in range(10):                        # 0.09 s of poses: less than half the window
        est.observe(0.01 * i, 0.5 * (0.01 * i) ** 2, 0.0)
    assert est.acceleration(0.1) == (0.0, 0.0)
    for i in range(10, 40):
        est.observe(0.01 * i, 0.5 * (0.01 * i) ** 2, 0.0)
    assert est.acceleration(0.4)[0] == pytest.approx(1.0, abs=1e-6)
    assert est.acceleration(0.39 + 0.31) == (0.0, 0.0)   # newest pose a window old: no stale lead
    est.observe(float("nan"), 0.0, 0.0)                  # a bad pose is not a sample
    est.reset()
    assert est.acceleration(0.4) == (0.0, 0.0)


def test_a_reversal_is_clamped_and_mocap_noise_stays_small() -> None:
    est = PadAccelerationEstimator(window_s=0.3, max_accel_mps2=0.5)
    for i in range(40):                        # a linear path's reversal: 3 m/s^2
        t = 0.01 * i
        est.observe(t, 0.46 * t - 1.5 * t * t, 0.0)
    ax, ay = est.acceleration(0.39)
    assert math.hypot(ax, ay) == pytest.approx(0.5) and ax < 0
    # a pad at rest seen with 3 mm of mocap noise (the grid's laggy mocap): the fit's own standard
    # error keeps most of it out; a real turn seen with 0.2 mm (a lab's mocap) goes through whole
    rng = np.random.default_rng(3)
    for noise_m, accel, check in ((0.003, 0.0, "rest"), (0.0002, 0.3, "turn")):
        fits = []
        for trial in range(200):
            est = PadAccelerationEstimator(window_s=0.3, max_accel_mps2=20.0)
            for i in range(31):
                t = 0.01 * i
                est.observe(t, 0.5 * accel * t * t + rng.normal(0.0, noise_m), rng.normal(0.0, noise_m))
            fits.append(est.acceleration(0.3))
        fits = np.asarray(fits)
        if check == "rest":
            assert np.sqrt(np.mean(np.sum(fits ** 2, axis=1))) < 0.1            # ungated: ~0.2 m/s^2
            assert np.mean(np.all(fits == 0.0, axis=1)) > 0.7
        else:
            assert abs(fits[:, 0].mean() - accel) < 0.01 and np.abs(fits[:, 1]).mean() < 0.02


def _still_policy(**meta) -> SimpleNamespace:
    """A policy that asks for no offset at all: whatever moves the setpoint is the controller's."""
    return SimpleNamespace(act=lambda obs: np.zeros(3),
                           metadata=SimpleNamespace(action_scale_m=0.5, control_rate_hz=25.0, **meta))


def _fly_over_a_turning_pad(controller: PolicyController, seconds: float = 1.0) -> list[tuple[float, float]]:
    """The drone holds still over a pad that circles (0.4 m/s on a 0.5 m radius: 0.32 m/s^2 towards
    the centre at the origin); returns setpoint - drone position (x, y) per 100 Hz tick."""
    offsets = []
    drone_xyz = (0.5, 0.0, 0.6)
    for i in range(int(seconds * 100)):
        t = 0.01 * i
        w = 0.4 / 0.5
        pos = (0.5 * math.cos(w * t), 0.5 * math.sin(w * t), 0.1)
        vel = (-0.4 * math.sin(w * t), 0.4 * math.cos(w * t), 0.0)
        drone = DroneEstimate(t, Vec3(*drone_xyz), IDENTITY_QUAT, Vec3(0, 0, 0), Vec3(0, 0, 0), t)
        pad = PadEstimate(t, Vec3(*pos), IDENTITY_QUAT, Vec3(*vel), Vec3(0, 0, 0), t, measured_position=Vec3(*pos))
        sp = controller.command(t, drone, pad)
        offsets.append((sp.x - drone_xyz[0], sp.y - drone_xyz[1]))
    return offsets


def test_the_setpoint_leads_a_turning_pad_by_gain_times_its_acceleration() -> None:
    ff = PadFeedforward(gain_s2=0.3, window_s=0.3, max_accel_mps2=0.5)
    controller = PolicyController(_still_policy(pad_feedforward=ff))
    offsets = _fly_over_a_turning_pad(controller)
    assert offsets[0] == (0.0, 0.0)                      # no fit yet: nothing fed forward
    # the fit's acceleration is the one at the middle of its window: half a window (0.15 s) late
    t = 0.99 - 0.15
    w = 0.8
    centripetal = np.array([-math.cos(w * t), -math.sin(w * t)]) * 0.4 * w   # 0.32 m/s^2 to the centre
    np.testing.assert_allclose(offsets[-1], 0.3 * centripetal, atol=2e-3)
    assert controller.last_feedforward_m == pytest.approx(offsets[-1])
    controller.reset()
    assert controller.last_feedforward_m == (0.0, 0.0)
    # without one (every file before format 5) the same flight's setpoint is the policy's alone
    assert set(_fly_over_a_turning_pad(PolicyController(_still_policy()))) == {(0.0, 0.0)}
    assert set(_fly_over_a_turning_pad(PolicyController(_still_policy(pad_feedforward=PadFeedforward(0.0))))) \
        == {(0.0, 0.0)}


def test_bad_feedforward_settings_are_refused_with_the_setting_named() -> None:
    with pytest.raises(ValueError, match="gain_s2 must be in"):
        PadFeedforward(gain_s2=-0.1)
    with pytest.raises(ValueError, match="window_s must be in"):
        PadFeedforward(gain_s2=0.3, window_s=0.0)
    with pytest.raises(ValueError, match="max_accel_mps2 must be in"):
        PadFeedforward(gain_s2=0.3, max_accel_mps2=float("nan"))
    from lander_hil.policy.env import EnvConfig

    with pytest.raises(ValueError, match="window_s"):
        EnvConfig(pad_feedforward_gain_s2=0.3, pad_feedforward_window_s=5.0)
    assert EnvConfig().pad_feedforward() is None
    assert EnvConfig(pad_feedforward_gain_s2=0.3).pad_feedforward() == PadFeedforward(0.3)


def test_export_gives_a_policy_file_a_feedforward_in_format_5_and_keeps_its_network(tmp_path: Path, capsys) -> None:
    from lander_hil.cli import main
    from lander_hil.policy.model_file import METADATA_NAME, PolicyFileError, load_policy

    out = tmp_path / "robust_ff.pt"
    src = load_policy("robust")
    rc = main(["export", str(src.path), str(out), "--pad-feedforward", "0.3"])
    assert rc == 0
    ff = load_policy(out)
    assert ff.metadata.format_version == 5
    assert ff.metadata.pad_feedforward == PadFeedforward(0.3)
    assert "pad feedforward 0.3 s^2" in repr(ff) and "added by lander-hil export" in ff.metadata.training.notes
    x = np.random.default_rng(0).uniform(-1, 1, (20, 15)).astype(np.float32)
    np.testing.assert_array_equal([ff.act(o) for o in x], [src.act(o) for o in x])
    assert PolicyController(ff).pad_feedforward == PadFeedforward(0.3)
    # removed again: the lowest format that describes it, as the file it came from
    plain = tmp_path / "plain.pt"
    assert main(["export", str(out), str(plain), "--pad-feedforward", "0"]) == 0
    assert load_policy(plain).metadata.pad_feedforward is None and load_policy(plain).metadata.format_version == 2
    # a policy without an action filter may be given one, with a warning that says what was seen
    capsys.readouterr()
    assert main(["export", str(load_policy("ppo-s6").path), str(tmp_path / "default_ff.pt"), "--pad-feedforward", "0.45"]) == 0
    assert "has no action filter" in capsys.readouterr().err
    # a policy file without --pad-feedforward, and a feedforward key in a format-4 file, are refused
    assert main(["export", str(src.path), str(tmp_path / "x.pt")]) != 0
    import zipfile

    import torch

    with zipfile.ZipFile(out) as zf:
        doc = json.loads(zf.read(next(n for n in zf.namelist() if n.endswith(METADATA_NAME))))
    doc["format_version"] = 4
    bad = tmp_path / "v4.pt"
    torch.jit.save(torch.jit.load(str(out)), str(bad), _extra_files={METADATA_NAME: json.dumps(doc)})
    with pytest.raises(PolicyFileError, match=r"unknown key\(s\) \['pad_feedforward'\]"):
        load_policy(bad)
    doc["format_version"] = 5
    doc["pad_feedforward"] = {"gain_s2": 0.3, "window_s": 0.3}
    torch.jit.save(torch.jit.load(str(out)), str(bad), _extra_files={METADATA_NAME: json.dumps(doc)})
    with pytest.raises(PolicyFileError, match="pad_feedforward must be an object with the numbers"):
        load_policy(bad)
    doc["pad_feedforward"] = {"gain_s2": 9.0, "window_s": 0.3, "max_accel_mps2": 0.5}
    torch.jit.save(torch.jit.load(str(out)), str(bad), _extra_files={METADATA_NAME: json.dumps(doc)})
    with pytest.raises(PolicyFileError, match="gain_s2 must be in"):
        load_policy(bad)


def test_training_flies_the_feedforward_in_its_loop() -> None:
    from lander_hil.policy.env import EnvConfig, LanderEnv

    env = LanderEnv(EnvConfig(scenarios=("cmpl",), randomise=False, pad_feedforward_gain_s2=0.3))
    try:
        env.reset(seed=5)
        assert env._controller.pad_feedforward == PadFeedforward(0.3)
        leads = []
        for _ in range(40):
            _, _, done, trunc, _ = env.step(np.zeros(3, dtype=np.float32))
            leads.append(math.hypot(*env._controller.last_feedforward_m))
            if done or trunc:
                break
        assert max(leads) > 0.01                 # a curved pad: some lead, within the clamp
        assert max(leads) <= 0.3 * 0.5 + 1e-9
    finally:
        env.close()


def test_the_flight_log_shows_what_the_feedforward_added_to_each_setpoint(tmp_path: Path) -> None:
    """estimate.csv carries feedforward_x/y with such a policy, so a setpoint splits into the
    policy's offset and the lead; without a feedforward the columns are not there."""
    from lander_hil.core.events import Decision, MissionState
    from lander_hil.recording.flight_log import FlightLogWriter, read_flight_log
    from lander_hil.recording.recorder import FlightLogSink, Recorder

    class _Timing:
        period_s, latency_s, compute_s, ages_s = 0.01, 0.0004, 0.0001, {}

    for name, meta in (("ff", {"pad_feedforward": PadFeedforward(0.3)}), ("plain", {})):
        controller = PolicyController(_still_policy(**meta))
        writer = FlightLogWriter(tmp_path / name, {"flight": "cmpl", "controller": "policy"}, t0=0.0)
        rec = Recorder(t0=0.0)
        rec.add(FlightLogSink(writer))
        drone_xyz = Vec3(0.5, 0.0, 0.6)
        setpoints = []
        for i in range(80):
            t, w = 0.01 * i, 0.8
            pos = Vec3(0.5 * math.cos(w * t), 0.5 * math.sin(w * t), 0.1)
            drone = DroneEstimate(t, drone_xyz, IDENTITY_QUAT, Vec3(0, 0, 0), Vec3(0, 0, 0), t)
            pad = PadEstimate(t, pos, IDENTITY_QUAT, Vec3(0, 0, 0), Vec3(0, 0, 0), t, measured_position=pos)
            sp = controller.command(t, drone, pad)
            setpoints.append((sp.x - drone_xyz[0], sp.y - drone_xyz[1]))
            rec.tick(t, Decision(sp, False, [], MissionState.DESCEND), drone, pad, controller, _Timing(), "cf1", "pad")
        rec.close()
        rows = read_flight_log(tmp_path / name).rows("estimate")
        if name == "ff":
            logged = [(r["feedforward_x"], r["feedforward_y"]) for r in rows]
            np.testing.assert_allclose(logged, setpoints, atol=1e-9)
            assert max(abs(x) for x, _ in logged) > 0.05
        else:
            assert "feedforward_x" not in rows[0]


def test_a_stage_with_a_feedforward_flies_every_candidate_with_it_and_reuses_no_figures_flown_without(
        tmp_path: Path) -> None:
    """A recipe stage that sets a pad feedforward chooses among policies as it will export them: the
    policy it started from (trained without) is flown with the lead too, not scored from the stage
    before's figures, and the chosen file carries it."""
    from lander_hil.policy.model_file import load_policy
    from lander_hil.policy.recipe import _export
    from lander_hil.policy.selection import SelectionRule, select_checkpoint

    grid = tmp_path / "grid.yaml"
    grid.write_text("scenarios: [cmpl]\nvariants:\n  - {name: nominal}\n")
    rule = SelectionRule(checkpoints=(), grid=str(grid), grid_trials=1, nominal_trials=1)
    start = load_policy("robust").path
    lead = PadFeedforward(0.3)
    docs = {}
    for name, feedforward in (("03-precise", None), ("04-polish", lead), ("05-plain", None)):
        folder = tmp_path / "run" / name
        folder.mkdir(parents=True)

        def export(ckpt: Path, pt: Path, run: Path | None, ff: PadFeedforward | None = feedforward) -> Path:
            return _export(ckpt, pt, run, ff, notes="test")

        select_checkpoint(folder, rule, start=start, start_run_file=None, workers=1, export=export,
                          flown_with={"pad_feedforward": feedforward.as_dict()} if feedforward else None)
        docs[name] = json.loads((folder / "selection.json").read_text())
    plain, led = docs["03-precise"], docs["04-polish"]
    assert plain["chosen"]["policy_file"] == str(start)                  # no lead: the file as it is
    assert load_policy(led["chosen"]["policy_file"]).metadata.pad_feedforward == lead
    assert (tmp_path / "run" / "04-polish" / "selection" / "start.json").exists()   # flown again
    assert plain["scores"][0]["nominal_precision_m"] != led["scores"][0]["nominal_precision_m"]
    # a later stage without the lead reuses the figures flown without it (the same file, the same way)
    assert not (tmp_path / "run" / "05-plain" / "selection" / "start.json").exists()
    assert docs["05-plain"]["scores"][0]["nominal_precision_m"] == plain["scores"][0]["nominal_precision_m"]


def test_the_recipe_trains_its_last_stage_with_the_lead_the_shipped_robust_file_flies() -> None:
    """recipes/lander.yaml and the shipped model.pt say the same feedforward (chosen once,
    docs/robustness/feedforward.md); the stages before the polish stage fly without it, and
    the shipped file's last stage is the recipe's (docs/model-provenance/robust.md)."""
    from lander_hil.policy.model_file import load_policy
    from lander_hil.policy.recipe import load_recipe

    root = Path(__file__).resolve().parents[1]
    stages = load_recipe(root / "recipes" / "lander.yaml").stages
    assert [s.name for s in stages] == ["value-warmup", "robust", "precise", "polish", "narrow",
                                        "time", "time-precise", "time-margin"]
    assert [s.env.pad_feedforward() is not None for s in stages] == [False] * 3 + [True] * 5
    # the last three stages pay for landing sooner (policy/reward.py time_cost_per_s)
    assert [s.env.reward.time_cost_per_s for s in stages] == [0.0] * 5 + [10.0] * 3
    robust = load_policy("robust").metadata
    assert stages[-1].env.pad_feedforward() == stages[-2].env.pad_feedforward() == robust.pad_feedforward
    assert json.loads(json.dumps(stages[-1].env.randomisation())) == robust.training.randomisation
