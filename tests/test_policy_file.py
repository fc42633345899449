"""The policy file: a model exported by lander-hil loads and acts; anything else is refused, clearly."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from lander_hil.core.observation import (OBSERVATION_BOUNDS, OBSERVATION_LAYOUT, OFFSET_OBSERVATION_LAYOUT,
                                         policy_input_bounds)
from lander_hil.policy.model_file import (FORMAT_VERSION, METADATA_NAME, SHIPPED_MODEL_PATH, PolicyFileError,
                                          PolicyMetadata, TrainingInfo, load_policy, save_policy)
from lander_hil.policy.network import PolicyNetwork

# torch 2.13 deprecates torch.jit; TorchScript is the policy-file format on purpose (model_file.py).
pytestmark = pytest.mark.filterwarnings("ignore:.*torch.jit.*:DeprecationWarning")


def _meta(**over) -> PolicyMetadata:
    base = dict(action_scale_m=0.3, control_rate_hz=25.0,
                training=TrainingInfo(algorithm="td3", command="lander-hil train --algo td3", seed=7, steps=1000))
    base.update(over)
    return PolicyMetadata(**base)


def _script_with(tmp_path: Path, module: torch.nn.Module, meta_json: str | None, name: str = "m.pt") -> Path:
    path = tmp_path / name
    extra = {METADATA_NAME: meta_json} if meta_json is not None else {}
    torch.jit.save(torch.jit.script(module.eval()), str(path), _extra_files=extra)
    return path


def test_exported_policy_round_trips_metadata_and_actions(tmp_path: Path) -> None:
    torch.manual_seed(0)
    net = PolicyNetwork()
    path = save_policy(net, tmp_path / "model.pt", _meta())
    policy = load_policy(path)
    assert policy.metadata.action_scale_m == 0.3
    assert policy.metadata.control_rate_hz == 25.0
    assert policy.metadata.training.seed == 7 and policy.metadata.training.algorithm == "td3"
    assert policy.metadata.observation_layout == OBSERVATION_LAYOUT
    rng = np.random.default_rng(1)
    for _ in range(20):
        obs = rng.uniform(-1, 1, 15).astype(np.float32)
        expected = net(torch.from_numpy(obs)[None]).detach().numpy()[0]
        action = policy.act(obs)
        assert action.shape == (3,)
        np.testing.assert_allclose(action, expected, atol=1e-5)
        assert np.all(np.abs(action) <= 1.0)


def test_metadata_is_plain_json_inside_the_archive(tmp_path: Path) -> None:
    path = save_policy(PolicyNetwork(), tmp_path / "model.pt", _meta())
    with zipfile.ZipFile(path) as zf:
        entry = next(n for n in zf.namelist() if n.endswith(f"extra/{METADATA_NAME}"))
        doc = json.loads(zf.read(entry))
    assert doc["format_version"] == 2 and FORMAT_VERSION == 6   # the lowest version that describes it
    assert doc["action_filter_tau_s"] == 0.0
    assert doc["observation_bounds"] == pytest.approx(list(OBSERVATION_BOUNDS))
    assert set(doc["training"]) >= {"algorithm", "command", "seed", "steps", "date"}


def test_act_refuses_bad_observations(tmp_path: Path) -> None:
    policy = load_policy(save_policy(PolicyNetwork(), tmp_path / "model.pt", _meta()))
    with pytest.raises(ValueError, match=r"\(15,\)"):
        policy.act(np.zeros(14, dtype=np.float32))
    bad = np.zeros(15, dtype=np.float32)
    bad[3] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        policy.act(bad)


def test_state_dict_and_pickled_module_are_refused_without_unpickling(tmp_path: Path) -> None:
    net = PolicyNetwork()
    torch.save(net.state_dict(), tmp_path / "sd.pt")
    torch.save(net, tmp_path / "full.pt")
    for name in ("sd.pt", "full.pt"):
        with pytest.raises(PolicyFileError, match="torch.save.*not a TorchScript"):
            load_policy(tmp_path / name)


def test_garbage_truncated_and_missing_files_are_refused(tmp_path: Path) -> None:
    good = save_policy(PolicyNetwork(), tmp_path / "model.pt", _meta()).read_bytes()
    (tmp_path / "trunc.pt").write_bytes(good[: len(good) // 2])
    (tmp_path / "text.pt").write_text("not a model")
    for name in ("trunc.pt", "text.pt"):
        with pytest.raises(PolicyFileError, match="not a TorchScript policy file"):
            load_policy(tmp_path / name)
    with pytest.raises(PolicyFileError, match="no policy file"):
        load_policy(tmp_path / "absent.pt")


def test_torchscript_without_metadata_is_refused(tmp_path: Path) -> None:
    path = _script_with(tmp_path, PolicyNetwork(), None)
    with pytest.raises(PolicyFileError, match="without lander-hil metadata"):
        load_policy(path)


def test_wrong_input_and_output_shapes_are_refused(tmp_path: Path) -> None:
    meta = _meta().to_json()
    narrow = _script_with(tmp_path, PolicyNetwork(observation_size=12), meta, "in.pt")
    with pytest.raises(PolicyFileError, match=r"does not accept a \(1, 15\)"):
        load_policy(narrow)
    wide = _script_with(tmp_path, PolicyNetwork(action_size=4), meta, "out.pt")
    with pytest.raises(PolicyFileError, match=r"returns shape \(1, 4\)"):
        load_policy(wide)


def test_corrupt_weights_are_refused(tmp_path: Path) -> None:
    net = PolicyNetwork()
    with torch.no_grad():
        net.head.bias.fill_(float("nan"))
    path = _script_with(tmp_path, net, _meta().to_json())
    with pytest.raises(PolicyFileError, match="non-finite actions"):
        load_policy(path)


@pytest.mark.parametrize("change, message", [
    ({"format_version": 99}, "format_version 99 is not supported"),
    ({"action_filter_tau_s": -0.1}, "action_filter_tau_s"),
    ({"action_filter_tau_s": "slow"}, "action_filter_tau_s"),
    ({"format_version": 1, "action_filter_tau_s": 0.15}, r"unknown key\(s\) \['action_filter_tau_s'\]"),
    ({"action_scale_m": -0.1}, "action_scale_m"),
    ({"control_rate_hz": "fast"}, "control_rate_hz"),
    ({"observation_layout": list(reversed(OBSERVATION_LAYOUT))}, "observation layout"),
    ({"observation_bounds": [1.0] * 15}, "other observation bounds"),
    ({"training": {"algorithm": "td3"}}, "training must have"),
])
def test_incompatible_metadata_is_refused_with_the_key_named(tmp_path: Path, change: dict, message: str) -> None:
    doc = json.loads(_meta().to_json())
    doc.update(change)
    path = _script_with(tmp_path, PolicyNetwork(), json.dumps(doc))
    with pytest.raises(PolicyFileError, match=message):
        load_policy(path)


def test_missing_metadata_key_is_named(tmp_path: Path) -> None:
    doc = json.loads(_meta().to_json())
    del doc["action_scale_m"]
    path = _script_with(tmp_path, PolicyNetwork(), json.dumps(doc))
    with pytest.raises(PolicyFileError, match="lacks action_scale_m"):
        load_policy(path)


def test_graph_that_is_not_the_plain_mlp_still_runs_its_own_graph(tmp_path: Path) -> None:
    """A scripted module whose graph differs from its parameters' MLP: act() must follow the graph."""

    class Doubled(PolicyNetwork):
        def forward(self, observation: torch.Tensor) -> torch.Tensor:
            return torch.tanh(2.0 * self.head(self.hidden(observation)))

    torch.manual_seed(3)
    net = Doubled()
    path = _script_with(tmp_path, net, _meta().to_json())
    policy = load_policy(path)
    assert not policy.uses_fast_path
    obs = np.full(15, 0.5, dtype=np.float32)
    np.testing.assert_allclose(policy.act(obs), net(torch.from_numpy(obs)[None]).detach().numpy()[0], atol=1e-5)


def test_shipped_policy_loads_and_steers_towards_the_pad() -> None:
    from lander_hil.policy.model_file import SHIPPED_MODEL_PATH

    policy = load_policy(SHIPPED_MODEL_PATH)
    t = policy.metadata.training
    assert t.command.startswith("lander-hil train") and t.steps > 0 and t.algorithm in ("td3", "sac", "ppo")
    for axis in (0, 1):
        for sign in (1.0, -1.0):
            obs = np.zeros(15, dtype=np.float32)
            obs[9 + axis] = sign * 0.5 / OBSERVATION_BOUNDS[9 + axis]   # pad 0.5 m away on this axis
            obs[11] = -0.5 / OBSERVATION_BOUNDS[11]                       # and 0.5 m below
            action = policy.act(obs)
            assert np.sign(action[axis]) == sign, (axis, sign, action)


def test_a_file_carries_its_action_filter_and_version_2_and_1_files_still_fly(tmp_path: Path) -> None:
    filtered = load_policy(save_policy(PolicyNetwork(), tmp_path / "f.pt", _meta(action_filter_tau_s=0.15)))
    assert filtered.metadata.action_filter_tau_s == 0.15 and filtered.metadata.format_version == 2
    assert "action filter 0.15 s" in repr(filtered)
    doc = json.loads(_meta(action_filter_tau_s=0.15).to_json())
    doc["format_version"] = 2                            # written by the previous lander-hil
    v2 = load_policy(_script_with(tmp_path, PolicyNetwork(), json.dumps(doc), "v2.pt"))
    assert v2.metadata.action_filter_tau_s == 0.15 and v2.metadata.observation_layout == OBSERVATION_LAYOUT
    # a version-1 file (written before the filter existed) is read as "no filter"
    doc = json.loads(_meta().to_json())
    doc["format_version"] = 1
    del doc["action_filter_tau_s"]
    old = load_policy(_script_with(tmp_path, PolicyNetwork(), json.dumps(doc), "v1.pt"))
    assert old.metadata.action_filter_tau_s == 0.0 and old.metadata.format_version == 1
    assert load_policy("ppo-s6").metadata.format_version in (1, 2)   # written before the filter, still flies


def test_the_shipped_policies_load_by_name_and_the_default_is_the_robust_one_with_its_filter_lead_and_ranges() -> None:
    from lander_hil.core.feedforward import PadFeedforward

    robust = load_policy("shipped")          # the default: `--policy` without a name flies this file
    assert robust.path == SHIPPED_MODEL_PATH == load_policy("robust").path
    earlier = load_policy("ppo-s6")          # the default until session 13, the recipe's starting point
    assert earlier.path != SHIPPED_MODEL_PATH and earlier.metadata.pad_feedforward is None
    assert earlier.metadata.action_filter_tau_s == 0.0
    assert robust.metadata.format_version == 5 and robust.metadata.action_filter_tau_s == 0.15
    # the pad feedforward chosen on the diagnostic seeds (docs/robustness/feedforward.md)
    assert robust.metadata.pad_feedforward == PadFeedforward(gain_s2=0.45, window_s=0.4, max_accel_mps2=0.5)
    # the ranges of the recipe's last stage ("time-margin", session 12: the narrow stage's with 40 %
    # low-margin episodes), and the notes name the stages that made it and how each was chosen
    ranges = robust.metadata.training.randomisation
    assert ranges["mass_spread"] == 0.12 and ranges["motor_tau_s"] == [0.05, 0.12]
    assert ranges["low_margin_fraction"] == 0.4 and ranges["low_margin_motor_tau_s"] == [0.1, 0.15]
    notes = robust.metadata.training.notes
    assert "stages time 200000, time-precise 200000, time-margin 200000" in notes
    assert "chosen on fresh seeds by rules written first" in notes
    assert "the last stage's" in notes
    with pytest.raises(PolicyFileError, match="shipped ones by name: shipped, robust, ppo-s6"):
        load_policy("robustest")


def test_a_version_3_file_may_observe_the_setpoint_offset_and_an_older_version_may_not(tmp_path: Path) -> None:
    layout = OFFSET_OBSERVATION_LAYOUT
    meta = _meta(observation_layout=layout, observation_bounds=tuple(float(b) for b in policy_input_bounds(layout)),
                 action_filter_tau_s=0.15)
    torch.manual_seed(1)
    net = PolicyNetwork(observation_size=len(layout))
    policy = load_policy(save_policy(net, tmp_path / "offset.pt", meta))
    assert policy.metadata.format_version == 3 and policy.metadata.observation_layout == layout
    x = np.random.default_rng(0).uniform(-1, 1, 18).astype(np.float32)
    np.testing.assert_allclose(policy.act(x), net(torch.from_numpy(x)[None]).detach().numpy()[0], atol=1e-5)
    with pytest.raises(ValueError, match=r"\(18,\) observation"):
        policy.act(x[:15])
    doc = json.loads(meta.to_json())
    doc["format_version"] = 2
    with pytest.raises(PolicyFileError, match="format-2 policy file observes the paper's 15 entries only"):
        load_policy(_script_with(tmp_path, net, json.dumps(doc), "v2.pt"))
    doc["format_version"] = 3
    doc["observation_bounds"] = doc["observation_bounds"][:15] + [0.5, 0.5, 0.5]
    with pytest.raises(PolicyFileError, match="offset_x: 0.5 vs 1"):
        load_policy(_script_with(tmp_path, net, json.dumps(doc), "bounds.pt"))


def test_a_version_4_file_may_observe_earlier_frames_and_a_version_3_file_may_not(tmp_path: Path) -> None:
    from lander_hil.core.observation import policy_input_layout

    layout = policy_input_layout(True, 4)
    meta = _meta(observation_layout=layout, observation_bounds=tuple(float(b) for b in policy_input_bounds(layout)),
                 action_filter_tau_s=0.15)
    net = PolicyNetwork(observation_size=len(layout))
    policy = load_policy(save_policy(net, tmp_path / "history.pt", meta))
    assert policy.metadata.format_version == 4 and len(policy.metadata.observation_layout) == 72
    assert policy.metadata.observation_layout[18:21] == ("roll@t-1", "pitch@t-1", "yaw@t-1")
    doc = json.loads(meta.to_json())
    doc["format_version"] = 3
    with pytest.raises(PolicyFileError, match=r"format-3 policy file observes one frame only \(earlier frames came with format 4\), but declares 72"):
        load_policy(_script_with(tmp_path, net, json.dumps(doc), "v3.pt"))
    doc["format_version"] = 4
    doc["observation_layout"] = layout[:18] + tuple(n.replace("@t-1", "@t-2") for n in layout[18:36]) + layout[36:]
    with pytest.raises(PolicyFileError, match="observation layout this lander-hil does not build"):
        load_policy(_script_with(tmp_path, net, json.dumps(doc), "order.pt"))
