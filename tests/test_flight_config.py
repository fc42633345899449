"""The flight file schema: shipped scenarios load, and every mistake is named with its key path."""

from __future__ import annotations

import pytest

from lander_hil.config.flight import (FlightConfigError, PAD_SPEED_LIMIT_MPS, SCENARIOS, load_flight,
                                      parse_flight)


@pytest.mark.parametrize("name", SCENARIOS)
def test_shipped_scenarios_load_with_their_own_pad_motion(name: str) -> None:
    cfg = load_flight(name)
    assert cfg.scenario == name
    assert cfg.episode_s == 20
    assert cfg.pad.path.speed_mps[1] <= PAD_SPEED_LIMIT_MPS
    expected_kind = {"spl": "static", "lmpl": "linear", "cmpl": "curved", "ctl": "complex3d"}[name]
    assert cfg.pad.path.kind == expected_kind
    assert cfg.wind.impeller.enabled == (name == "ctl")


def test_unknown_key_names_its_path_and_the_allowed_keys() -> None:
    with pytest.raises(FlightConfigError) as err:
        parse_flight({"wind": {"episode_prob": 0.5}}, "my.yaml")
    text = str(err.value)
    assert "my.yaml: wind.episode_prob: unknown key" in text
    assert "episode_probability" in text


def test_bad_enum_lists_the_allowed_values() -> None:
    with pytest.raises(FlightConfigError) as err:
        parse_flight({"pad": {"path": {"kind": "circle"}}}, "f.yaml")
    assert "pad.path.kind" in str(err.value) and "'linear'" in str(err.value)


def test_pad_faster_than_the_paper_is_refused() -> None:
    with pytest.raises(FlightConfigError, match=r"pad\.path\.speed_mps"):
        parse_flight({"pad": {"path": {"kind": "linear", "speed_mps": [0.1, 0.9]}}})


def test_safety_thresholds_must_escalate_in_order() -> None:
    with pytest.raises(FlightConfigError, match="mocap_hold_after_s < mocap_land_after_s"):
        parse_flight({"safety": {"mocap_hold_after_s": 1.0, "mocap_land_after_s": 0.5}})


def test_every_error_is_reported_at_once() -> None:
    with pytest.raises(FlightConfigError) as err:
        parse_flight({"bogus": 1, "mocap": {"rate_hz": -5}})
    assert "bogus" in str(err.value) and "mocap.rate_hz" in str(err.value)


def test_missing_file_lists_the_shipped_scenarios(tmp_path) -> None:
    with pytest.raises(FlightConfigError, match="spl"):
        load_flight(str(tmp_path / "nope.yaml"))


def test_not_yaml_is_a_clear_error(tmp_path) -> None:
    p = tmp_path / "broken.yaml"
    p.write_text("pad: [unclosed\n")
    with pytest.raises(FlightConfigError, match="not valid YAML"):
        load_flight(p)
