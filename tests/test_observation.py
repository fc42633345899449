"""The shared observation builder: layout, units, clipping, and refusal of NaN."""

import math

import numpy as np
import pytest

from lander_hil.core.estimator import DroneEstimate, PadEstimate
from lander_hil.core.observation import (OBSERVATION_BOUNDS, OBSERVATION_LAYOUT, build_observation,
                                         denormalise, observation_from_arrays)
from lander_hil.types import IDENTITY_QUAT, Vec3, quat_from_euler


def _drone(pos=(0.0, 0.0, 1.0), vel=(0.0, 0.0, 0.0), q=IDENTITY_QUAT, w=(0.0, 0.0, 0.0)):
    return DroneEstimate(0.0, Vec3(*pos), q, Vec3(*vel), Vec3(*w), 0.0)


def _pad(pos=(0.0, 0.0, 0.5), vel=(0.0, 0.0, 0.0)):
    return PadEstimate(0.0, Vec3(*pos), IDENTITY_QUAT, Vec3(*vel), Vec3(0, 0, 0), 0.0)


def test_layout_has_the_papers_15_entries_with_bounds():
    assert len(OBSERVATION_LAYOUT) == 15 == OBSERVATION_BOUNDS.shape[0]
    assert OBSERVATION_LAYOUT[9:12] == ("dx", "dy", "dz")
    # paper: drone velocity +-3 m/s in xy, +-2 m/s in z; angles +-pi
    assert tuple(OBSERVATION_BOUNDS[3:6]) == (3.0, 3.0, 2.0)
    assert np.allclose(OBSERVATION_BOUNDS[0:3], math.pi)


def test_relative_position_is_pad_minus_drone_normalised():
    obs = build_observation(_drone(pos=(0.3, -0.6, 1.5), vel=(0.3, 0.0, -0.2)),
                            _pad(pos=(0.0, 0.0, 0.5), vel=(0.4, 0.0, 0.0)))
    assert obs.dtype == np.float32 and obs.shape == (15,)
    phys = denormalise(obs)
    assert phys[9:12] == pytest.approx([-0.3, 0.6, -1.0], abs=1e-6)
    assert phys[12:15] == pytest.approx([0.1, 0.0, 0.2], abs=1e-6)
    assert phys[3:6] == pytest.approx([0.3, 0.0, -0.2], abs=1e-6)


def test_attitude_from_quaternion():
    obs = build_observation(_drone(q=quat_from_euler(0.1, -0.2, 1.0)), _pad())
    assert denormalise(obs)[0:3] == pytest.approx([0.1, -0.2, 1.0], abs=1e-6)


def test_values_beyond_bounds_saturate_at_one():
    obs = build_observation(_drone(pos=(10.0, 0.0, 1.0), vel=(-9.0, 0.0, 0.0), w=(0.0, 0.0, 100.0)),
                            _pad())
    assert np.all(np.abs(obs) <= 1.0)
    assert obs[OBSERVATION_LAYOUT.index("dx")] == -1.0
    assert obs[OBSERVATION_LAYOUT.index("vx")] == -1.0
    assert obs[OBSERVATION_LAYOUT.index("wz")] == 1.0


def test_non_finite_input_is_refused_with_the_entry_named():
    with pytest.raises(ValueError, match="vx"):
        build_observation(_drone(vel=(math.nan, 0.0, 0.0)), _pad())
    with pytest.raises(ValueError, match="5 groups"):
        observation_from_arrays(np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(2))


def test_array_builder_matches_object_builder():
    d = _drone(pos=(0.2, 0.1, 1.1), vel=(0.5, -0.1, 0.3), w=(0.1, 0.2, 0.3))
    p = _pad(pos=(0.4, -0.2, 0.55), vel=(0.2, 0.2, 0.0))
    a = observation_from_arrays(np.zeros(3), np.array(d.velocity), np.array(d.angular_velocity),
                                np.array(p.position) - np.array(d.position),
                                np.array(p.velocity) - np.array(d.velocity))
    assert np.allclose(a, build_observation(d, p), atol=1e-7)
