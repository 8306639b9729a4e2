"""Kinematics and paths checked against finite differences (maths against maths)."""

import math

from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
import pytest

from adaptive_tracker.core.kinematics import ModelError, PlanarArm
from adaptive_tracker.core.paths import make_path, PathError, ramp

angles = st.floats(-math.pi, math.pi)
lengths = st.floats(0.05, 1.0)
rates = st.floats(-3.0, 3.0)


@st.composite
def arm_state(draw):
    n = draw(st.integers(2, 8))
    vec = lambda s: draw(st.lists(s, min_size=n, max_size=n))  # noqa: E731
    return PlanarArm(n), np.array(vec(angles)), np.array(vec(rates)), np.array(vec(lengths))


@settings(max_examples=60, deadline=None)
@given(arm_state())
def test_jacobian_equals_finite_differences_of_fk(state):
    arm, q, _, a = state
    eps = 1e-6
    fd = np.column_stack([
        (np.array(arm.fk(q + eps * d, a)) - np.array(arm.fk(q - eps * d, a))) / (2 * eps)
        for d in np.eye(arm.n)])
    np.testing.assert_allclose(np.array(arm.jacobian(q, a)), fd, atol=1e-8)


@settings(max_examples=60, deadline=None)
@given(arm_state())
def test_regressor_is_linear_in_parameters_eq3(state):
    arm, q, qdot, a = state
    J, Y = np.array(arm.jacobian(q, a)), np.array(arm.regressor(q, qdot))
    np.testing.assert_allclose(J @ qdot, Y @ a, atol=1e-12)
    # Y_k is the time derivative of Phi: x = Phi(q) a.
    eps = 1e-6
    dphi = (np.array(arm.param_matrix(q + eps * qdot))
            - np.array(arm.param_matrix(q - eps * qdot))) / (2 * eps)
    np.testing.assert_allclose(Y, dphi, atol=1e-8)


@settings(max_examples=60, deadline=None)
@given(arm_state())
def test_jacobian_dot_equals_finite_difference(state):
    arm, q, qdot, a = state
    eps = 1e-6
    fd = (np.array(arm.jacobian(q + eps * qdot, a))
          - np.array(arm.jacobian(q - eps * qdot, a))) / (2 * eps)
    np.testing.assert_allclose(np.array(arm.jacobian_dot(q, qdot, a)), fd, atol=1e-8)


@settings(max_examples=30, deadline=None)
@given(arm_state())
def test_joint_positions_start_at_the_base_end_at_fk_and_are_a_apart(state):
    arm, q, _, a = state
    p = np.array(arm.joint_positions(q, a))
    assert p.shape == (arm.n + 1, 2) and not p[0].any()
    np.testing.assert_allclose(p[-1], arm.fk(q, a), atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(np.diff(p, axis=0), axis=1), a, atol=1e-12)


def test_paper_home_pose_is_x_ini():
    x = PlanarArm(4).fk([0, 0, math.pi / 2, 0], [0.3, 0.3, 0.1, 0.2])
    np.testing.assert_allclose(x, [0.6, 0.3], atol=1e-15)    # Sec. 4.1


@pytest.mark.parametrize('bad, match', [
    (([0.0, 0.0, 0.0], [1, 1, 1, 1]), 'q must have 4 entries, got 3'),
    (([0.0, math.nan, 0.0, 0.0], [1, 1, 1, 1]), 'q must be finite'),
    (([0.0] * 4, [1, 1, math.inf, 1]), 'a must be finite'),
    (([0.0] * 4, None), 'a must be a sequence of 4 numbers'),
])
def test_bad_arguments_raise_clear_errors(bad, match):
    with pytest.raises(ModelError, match=match):
        PlanarArm(4).fk(*bad)


def test_arm_needs_two_joints():
    with pytest.raises(ModelError, match='n >= 2'):
        PlanarArm(1)


@pytest.mark.parametrize('name', ['circle', 'cardioid'])
def test_path_derivatives_equal_finite_differences(name):
    p = make_path(name)
    eps = 1e-6
    for s in np.linspace(0, p.period, 17):
        x0, v, a = (np.array(w) for w in p.evaluate(s))
        xp, vp, _ = (np.array(w) for w in p.evaluate(s + eps))
        xm, vm, _ = (np.array(w) for w in p.evaluate(s - eps))
        np.testing.assert_allclose(v, (xp - xm) / (2 * eps), atol=1e-7)
        np.testing.assert_allclose(a, (vp - vm) / (2 * eps), atol=1e-6)
        np.testing.assert_allclose(p.evaluate(s + p.period)[0], x0, atol=1e-12)


def test_paper_paths_start_at_x_ini():
    for name in ('circle', 'cardioid'):
        np.testing.assert_allclose(make_path(name).evaluate(0.0)[0], [0.6, 0.3], atol=1e-15)
    assert make_path('circle').period == pytest.approx(math.pi)


def test_bad_path_raises():
    with pytest.raises(PathError, match='unknown path'):
        make_path('square')
    with pytest.raises(PathError, match='> 0'):
        make_path('circle', size=-1.0)


def test_ramp_starts_at_rest_and_joins_smoothly():
    s, sd, sdd = ramp(0.0, 0.5)
    assert (s, sd, sdd) == (0.0, 0.0, 0.0)
    s, sd, sdd = ramp(0.5, 0.5)
    assert (s, sd, sdd) == (0.25, 1.0, 0.0)
    eps = 1e-7
    for tau in np.linspace(0.01, 0.49, 7):
        assert ramp(tau, 0.5)[1] == pytest.approx(
            (ramp(tau + eps, 0.5)[0] - ramp(tau - eps, 0.5)[0]) / (2 * eps), abs=1e-6)
    assert ramp(0.5 - 1e-9, 0.5)[0] == pytest.approx(0.25, abs=1e-8)
