"""Evaluation takes a controller: a ControllerSpec crosses to the worker and builds it there."""

from __future__ import annotations

import pickle
from pathlib import Path

import pytest

import lander_hil
from lander_hil.config.flight import load_flight
from lander_hil.controller_spec import ControllerSpec
from lander_hil.core.assurance import AssuredController, with_assurance
from lander_hil.core.controllers import PolicyController, TrackerController

SHIPPED_MODEL = str(Path(lander_hil.__file__).parent / "data" / "model.pt")


def test_a_spec_survives_the_trip_to_a_worker_and_builds_a_fresh_controller_each_time():
    flight = with_assurance(load_flight("spl"), "off")
    spec = pickle.loads(pickle.dumps(ControllerSpec("policy", SHIPPED_MODEL)))
    a, b = spec.build(flight), spec.build(flight)
    assert isinstance(a, PolicyController) and a is not b
    assert a.action_scale_m == 0.5 and a.control_rate_hz == 25.0      # the model file's own metadata
    assert isinstance(ControllerSpec("tracker").build(flight), TrackerController)


def test_the_policy_flies_inside_the_flights_assurance_unless_it_is_off():
    on = with_assurance(load_flight("spl"), "on")
    built = ControllerSpec("policy", SHIPPED_MODEL).build(on)
    assert isinstance(built, AssuredController) and isinstance(built.primary, PolicyController)


@pytest.mark.parametrize("kind, path, message", [
    ("pid", None, "unknown controller 'pid'"),
    ("tracker", SHIPPED_MODEL, "only used with the policy controller"),
])
def test_a_bad_spec_is_refused_where_it_is_made(kind, path, message):
    with pytest.raises(ValueError, match=message):
        ControllerSpec(kind, path)


def test_a_policy_spec_without_a_file_says_so_when_built():
    flight = load_flight("spl")           # the shipped flights name no model file of their own
    assert not flight.controller.policy.model_path
    with pytest.raises(ValueError, match="needs a model file"):
        ControllerSpec("policy").build(flight)
