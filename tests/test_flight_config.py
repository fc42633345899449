"""The flight file schema: shipped scenarios load, and every mistake is named with its key path."""

from __future__ import annotations

import math

import pytest
from pydantic import BaseModel

from lander_hil.config.flight import (MAX_ERROR_LINES, PAD_SPEED_LIMIT_MPS, SCENARIOS, FlightConfig,
                                      FlightConfigError, load_flight, parse_flight)
from lander_hil.firmware.watchdogs import (COMMANDER_WDT_STABILIZE_S, MIN_SETPOINT_RATE_HZ,
                                           SETPOINTS_PER_STABILIZE_WINDOW)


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


def _float_paths(model: BaseModel, prefix: tuple = ()) -> list[tuple]:
    """Key paths (list indices included) of every float in a config, defaults as they are."""
    paths: list[tuple] = []
    for name in type(model).model_fields:
        value = getattr(model, name)
        if isinstance(value, BaseModel):
            paths += _float_paths(value, (*prefix, name))
        elif isinstance(value, float):
            paths.append((*prefix, name))
        elif isinstance(value, tuple) and value and all(isinstance(v, float) for v in value):
            paths += [(*prefix, name, i) for i in range(len(value))]
    return paths


def _doc_with(path: tuple, leaf: float) -> dict:
    """A flight document that is the defaults except `leaf` at `path`."""
    doc: dict = {}
    node: dict = doc
    model: BaseModel = FlightConfig()
    for key in path[:-1]:
        value = getattr(model, key) if isinstance(key, str) else None
        if isinstance(value, tuple):  # the last key is an index into this tuple
            node[key] = [leaf if i == path[-1] else v for i, v in enumerate(value)]
            return doc
        node = node.setdefault(key, {})
        model = value
    node[path[-1]] = leaf
    return doc


FLOAT_PATHS = _float_paths(FlightConfig())


def test_the_walk_finds_the_float_fields_that_flew_unchecked() -> None:
    dotted = {".".join(map(str, p)) for p in FLOAT_PATHS}
    assert {"volume.max_m.0", "pad.start_xy_m.1", "safety.mocap_cut_after_s", "control_rate_hz"} <= dotted
    assert len(FLOAT_PATHS) > 50


@pytest.mark.parametrize("leaf", [math.inf, -math.inf, math.nan], ids=["inf", "-inf", "nan"])
def test_no_float_field_accepts_inf_or_nan(leaf: float) -> None:
    accepted = []
    for path in FLOAT_PATHS:
        try:
            parse_flight(_doc_with(path, leaf), "f.yaml")
        except FlightConfigError as exc:
            assert ".".join(map(str, path)) in str(exc), str(exc)
        else:
            accepted.append(".".join(map(str, path)))
    assert not accepted, f"{leaf} accepted at {accepted}"


@pytest.mark.parametrize(("doc", "expected"), [
    ({"mocap": {"dropouts": [[1.0, 0.0]]}}, "each dropout is [start_s >= 0, duration_s > 0]"),
    ({"mocap": {"dropouts": [[-1.0, 0.5]]}}, "each dropout is"),
    ({"mocap": {"pad_body": "cf1"}}, "drone_body and pad_body are both 'cf1'"),
    ({"mocap": {"pad_body": "pad@192.168.1.10"}}, "contains '@'"),
    ({"mocap": {"drone_body": " cf1"}}, "leading or trailing spaces"),
    ({"control_rate_hz": 19.9}, "must be at least 20 Hz"),
])
def test_values_a_flight_cannot_use(doc: dict, expected: str) -> None:
    with pytest.raises(FlightConfigError) as err:
        parse_flight(doc, "f.yaml")
    assert expected in str(err.value)


def test_control_rate_minimum_comes_from_the_commander_watchdog() -> None:
    assert MIN_SETPOINT_RATE_HZ == SETPOINTS_PER_STABILIZE_WINDOW / COMMANDER_WDT_STABILIZE_S
    parse_flight({"control_rate_hz": MIN_SETPOINT_RATE_HZ})  # the bound itself is allowed


@pytest.mark.parametrize(("text", "expected"), [
    (b"", "is empty"),
    (b"# nothing but a comment\n", "is empty"),
    (b"scenario: spl\nname: \xff\n", "not UTF-8 text (byte 0xff on line 2)"),
    (b"base: &b {kind: linear}\npad: {path: *b}\n", "YAML aliases (*b) are not accepted"),
    (b"base: &b {kind: linear}\npad: {path: {<<: *b}}\n", "YAML aliases (*b) are not accepted"),
    # PyYAML keeps the last of two equal keys silently: the first, edited one would not fly
    (b"scenario: spl\npad:\n  size_m: 0.3\n  speed_mps: 0.2\n  size_m: 0.5\n",
     "key 'size_m' is given twice (first at line 3): keep one at line 5"),
])
def test_unreadable_flight_files(tmp_path, text: bytes, expected: str) -> None:
    p = tmp_path / "f.yaml"
    p.write_bytes(text)
    with pytest.raises(FlightConfigError) as err:
        load_flight(p)
    assert expected in str(err.value) and "\n" not in str(err.value)


def test_a_long_bad_value_is_cut_in_the_message() -> None:
    with pytest.raises(FlightConfigError) as err:
        parse_flight({"pad": {"path": {"kind": "x" * 100_000}}}, "f.yaml")
    assert len(str(err.value)) < 400 and "(100002 characters)" in str(err.value)


def test_many_errors_are_listed_up_to_a_bound() -> None:
    with pytest.raises(FlightConfigError) as err:
        parse_flight({f"bogus{i}": 1 for i in range(50)}, "f.yaml")
    lines = str(err.value).splitlines()
    assert len(lines) == MAX_ERROR_LINES + 1 and "and 42 more problems" in lines[-1]


def test_shipped_flight_by_folder_and_name_from_any_folder(tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert load_flight("flights/lmpl.yaml").scenario == "lmpl"
    assert load_flight("CMPL").scenario == "cmpl"
    own = tmp_path / "flights" / "lmpl.yaml"  # a user's own file of the same name wins
    own.parent.mkdir()
    own.write_text("scenario: spl\nname: mine\n")
    assert load_flight("flights/lmpl.yaml").name == "mine"


@pytest.mark.parametrize("section", ["tracker", "policy"])
def test_a_moved_touchdown_height_names_its_new_place(section: str) -> None:
    with pytest.raises(FlightConfigError) as err:
        parse_flight({"scenario": "spl", "controller": {section: {"touchdown_height_m": 0.04}}}, "f.yaml")
    assert str(err.value) == (f"f.yaml: controller.{section}.touchdown_height_m: this key has moved; write it "
                              "as landing.touchdown_height_m (one touchdown height for every controller)")
    assert parse_flight({"landing": {"touchdown_height_m": 0.04}}).landing.touchdown_height_m == 0.04
