"""The firmware parameter table guards what reaches a drone."""

from __future__ import annotations

import pytest

from lander_hil.firmware.params import PARAMS, ParamError, check_set, check_value, defaults, load_param_file


def test_defaults_are_the_firmware_pid_gains() -> None:
    d = defaults()
    assert d["posCtlPid.xKp"] == 2.0 and d["posCtlPid.zKi"] == 0.5
    assert d["velCtlPid.vzKi"] == 15.0 and d["posCtlPid.thrustBase"] == 36000
    assert d["pid_rate.roll_kd"] == 2.5 and d["pid_attitude.yaw_kd"] == 0.35


def test_unknown_name_suggests_the_closest_real_names() -> None:
    with pytest.raises(ParamError, match=r"did you mean .*posCtlPid\.xKp"):
        check_value("posCtlPid.xkp", 1.0)


def test_integer_param_refuses_fractions_and_range() -> None:
    with pytest.raises(ParamError, match="whole number"):
        check_value("stabilizer.estimator", 1.5)
    with pytest.raises(ParamError, match="outside its range"):
        check_value("posCtlPid.thrustBase", 70000)
    with pytest.raises(ParamError, match="finite"):
        check_value("posCtlPid.xKp", float("nan"))


def test_a_set_is_checked_whole_before_anything_is_written() -> None:
    with pytest.raises(ParamError) as err:
        check_set({"stabilizer.estimator": 2, "nope.x": 1, "posCtlPid.xKp": "fast"})
    assert "nope.x" in str(err.value) and "posCtlPid.xKp" in str(err.value)
    assert check_set({"stabilizer.estimator": 2.0}) == {"stabilizer.estimator": 2}


def test_param_file_rejects_unknown_top_level_keys(tmp_path) -> None:
    p = tmp_path / "x.yaml"
    p.write_text("parms:\n  stabilizer.estimator: 2\n")
    with pytest.raises(ParamError, match="params"):
        load_param_file(str(p))


def test_names_are_unique_group_dot_name() -> None:
    assert all(name.count(".") == 1 for name in PARAMS)
