"""Kinematics and paths checked against finite differences (maths against maths)."""

import math

from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
import pytest

from adaptive_tracker.core.kinematics import ModelError, PlanarArm
from adaptive_tracker.core.paths import make_path, PathClock, PathError, TiltedCircle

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


def test_path_clock_ramp_starts_at_rest_and_joins_smoothly():
    clock = PathClock(make_path('circle'), duration=0.5)
    clock.restart(2.0, 1.0)                       # at t = 2 s, from path time 1 s
    assert clock.rates(2.0) == (1.0, 0.0, 0.0)
    assert clock.rates(1.0) == (1.0, 0.0, 0.0)    # before the start the path waits
    assert clock.rates(2.5) == (1.25, 1.0, 0.0)
    eps = 1e-7
    for t in np.linspace(2.01, 2.49, 7):
        tau, td, tdd = clock.rates(t)
        assert td == pytest.approx((clock.tau(t + eps) - clock.tau(t - eps)) / (2 * eps),
                                   abs=1e-6)
        assert tdd == pytest.approx((clock.rates(t + eps)[1] - clock.rates(t - eps)[1])
                                    / (2 * eps), abs=1e-5)
    assert clock.tau(2.5 - 1e-9) == pytest.approx(1.25, abs=1e-8)
    clock.shift(-1.0)                            # the caller's clock jumped back by 1 s
    assert clock.tau(1.5) == 1.25


def test_path_clock_without_ramp_is_the_path_itself():
    path = make_path('cardioid')
    clock = PathClock(path)
    clock.restart(0.0, 0.0)
    for t in (0.0, 0.3, 2.0):
        tau, p, v, a = clock.evaluate(t)
        assert tau == t and (p, v, a) == path.evaluate(t)
        assert clock.position(t) == (t, path.position(t))


def test_tilted_circle_derivatives_and_start():
    p = TiltedCircle.through((0.3, 0.0, 0.5), radius=0.1, omega=2.0, tilt=0.6)
    np.testing.assert_allclose(p.position(0.0), (0.3, 0.0, 0.5), atol=1e-15)
    eps = 1e-6
    for s in np.linspace(0, p.period, 9):
        x0, v, a = (np.array(w) for w in p.evaluate(s))
        xp, vp, _ = (np.array(w) for w in p.evaluate(s + eps))
        xm, vm, _ = (np.array(w) for w in p.evaluate(s - eps))
        np.testing.assert_allclose(v, (xp - xm) / (2 * eps), atol=1e-8)
        np.testing.assert_allclose(a, (vp - vm) / (2 * eps), atol=1e-7)
        assert np.linalg.norm(x0 - p.center) == pytest.approx(0.1)
        np.testing.assert_allclose(p.position(s), x0, atol=0)
    assert p.nearest((0.3, 0.01, 0.5), 0.0) == pytest.approx(0.05, abs=1e-3)
    with pytest.raises(PathError, match='centre of 3'):
        TiltedCircle((0.0, 0.0), 0.1, 1.0)
