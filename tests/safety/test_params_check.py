"""Parameter-set validation: stable sets pass; each kind of bad set is rejected with its field."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given

from rt_controller.params import ParamSpace
from safety import ParamsRejected, load_limits, validate_params
from tests.strategies import vectors

LIMITS = load_limits("panda")
SPACE = ParamSpace(3, 2, stiffness_ref=300.0, damping_ref=30.0, length_ref=1e-3, attractor_scale=0.05)


@given(vectors(SPACE.size, 1.0))
def test_every_transformed_sample_within_bounds_passes(phi):
    validate_params(SPACE.to_theta(phi), LIMITS, dim=3, n_components=2)


def good() -> dict:
    return SPACE.to_theta(np.zeros(SPACE.size)).to_dict()


@pytest.mark.parametrize("mutate, message", [
    (lambda p: p.update(S=np.array(p["S"]) * np.array([-1, 1, 1])[:, None, None]), r"S\[0\]: expected positive definite"),
    (lambda p: p.update(D=[np.eye(3), [[1, 0.5, 0], [0, 1, 0], [0, 0, 1]], np.eye(3)]), r"D\[1\]: expected a symmetric"),
    (lambda p: p.update(S=np.array(p["S"]) * 1000), r"S\[0\]: expected eigenvalues at most 20000"),
    (lambda p: p.update(l=[1.0, -1.0]), r"l\[1\]: expected a value in \[1e-09, 1e\+06\]"),
    (lambda p: p.update(l=[1e-13, 1.0]), r"l\[0\]: expected a value in \[1e-09"),
    (lambda p: p.update(x=[[0.0, 0.0, 0.0], [0.0, -1e308, 0.0]]), r"x\[1\]: expected an attractor within 1 of the goal"),
    (lambda p: p.update(x=[[10.0, 0.0, 0.0], [0.0, 0.0, 0.0]]), r"x\[0\]: expected an attractor within 1"),
    (lambda p: p.update(S=np.array(p["S"]) * 1e300), r"S\[0\]: expected eigenvalues at most 20000, an entry is 3e\+302"),
    (lambda p: p.update(S=[[[True, False, False], [False, True, False], [False, False, True]]] * 3),
     r"S: expected real numbers, got bool"),
    (lambda p: p.update(D=[[["1", "0", "0"], ["0", "1", "0"], ["0", "0", "1"]]] * 3), r"D: expected real numbers"),
    (lambda p: p.update(x=np.zeros((3, 3))), r"x: expected shape \(2, 3\), got \(3, 3\)"),
    (lambda p: p.update(S=np.full((3, 3, 3), np.nan)), r"S: expected finite values"),
    (lambda p: p.pop("D"), r"D: missing"),
    (lambda p: p.update(S=np.eye(3)), r"S: expected shape \(K\+1, 3, 3\)"),
])
def test_bad_sets_are_rejected_naming_the_field(mutate, message):
    params = good()
    mutate(params)
    with pytest.raises(ParamsRejected, match=message):
        validate_params(params, LIMITS, dim=3)


def test_more_components_than_the_robot_allows_are_refused_before_any_eigenvalue():
    space = ParamSpace(3, LIMITS.max_components + 1, stiffness_ref=300.0, damping_ref=30.0, length_ref=1.0,
                       attractor_scale=0.01)
    with pytest.raises(ParamsRejected, match=r"S: expected at most 21 matrices \(K <= 20 for panda\), got 22"):
        validate_params(space.to_theta(np.zeros(space.size)), LIMITS, dim=3)


def test_the_robots_parameter_bounds_are_at_least_as_strict_as_the_issue_asks():
    for robot in ("panda", "insertion2d"):
        limits = load_limits(robot)
        assert limits.max_components <= 100 and limits.attractor_distance_max <= 10.0
        assert limits.length_scale_min >= 1e-12


def test_wrong_dimension_or_component_count():
    with pytest.raises(ParamsRejected, match="expected shape"):
        validate_params(good(), LIMITS, dim=2)
    with pytest.raises(ParamsRejected, match="K = 1"):
        validate_params(good(), LIMITS, dim=3, n_components=1)
