"""Kinematics and paths checked against finite differences (maths against maths)."""

import math

from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
import pytest

from adaptive_tracker.core.kinematics import (
    DHArm,
    JOINT,
    ModelError,
    panda,
    PANDA_READY,
    PlanarArm,
    SerialArm,
    TRANSLATE,
)
from adaptive_tracker.core.paths import make_path, PathClock, PathError, TiltedCircle
from adaptive_tracker.sim.reference import dh_frames, dh_jacobian, dh_phi, dh_table

angles = st.floats(-math.pi, math.pi)
lengths = st.floats(0.05, 1.0)
rates = st.one_of(st.floats(-3.0, -0.1), st.floats(0.1, 3.0))   # every joint moves
signed_lengths = st.one_of(st.just(0.0), st.floats(-0.5, -0.02), st.floats(0.02, 0.5))
KINDS = ['planar', 'standard', 'modified']    # each property runs for each kind of arm


@st.composite
def dh_arm(draw, n, convention):
    """A DH arm of n joints: twists of 0, +-pi/2 or any angle, lengths zero or not, either sign."""
    vec = lambda s: draw(st.lists(s, min_size=n, max_size=n))  # noqa: E731
    alpha = vec(st.one_of(st.sampled_from([0.0, math.pi / 2, -math.pi / 2]), angles))
    a, d = vec(signed_lengths), vec(signed_lengths)
    a[-1] = a[-1] or 0.3          # a link that a joint turns: the end effector moves
    return DHArm(alpha, a, d, vec(angles), draw(signed_lengths), convention)


@st.composite
def arm_state(draw, kind):
    """An arm of the kind, a pose, joint rates and lengths."""
    n = draw(st.integers(2, 8))
    arm = PlanarArm(n) if kind == 'planar' else draw(dh_arm(n, kind))
    vec = lambda s, k: draw(st.lists(s, min_size=k, max_size=k))  # noqa: E731
    return arm, np.array(vec(angles, n)), np.array(vec(rates, n)), np.array(vec(lengths, arm.l))


@pytest.mark.parametrize('kind', KINDS)
@settings(max_examples=40, deadline=None)
@given(data=st.data())
def test_jacobian_equals_finite_differences_of_fk(kind, data):
    arm, q, _, a = data.draw(arm_state(kind))
    eps = 1e-6
    fd = np.column_stack([
        (np.array(arm.fk(q + eps * d, a)) - np.array(arm.fk(q - eps * d, a))) / (2 * eps)
        for d in np.eye(arm.n)])
    np.testing.assert_allclose(np.array(arm.jacobian(q, a)), fd, atol=1e-8)
    assert np.abs(fd).max() > 1e-3                  # a joint moves the end effector


@pytest.mark.parametrize('kind', KINDS)
@settings(max_examples=40, deadline=None)
@given(data=st.data())
def test_regressor_is_linear_in_parameters_eq3(kind, data):
    arm, q, qdot, a = data.draw(arm_state(kind))
    J, Y = np.array(arm.jacobian(q, a)), np.array(arm.regressor(q, qdot))
    np.testing.assert_allclose(J @ qdot, Y @ a, atol=1e-12)
    assert np.abs(Y).max() > 1e-6                   # some length turns
    # Y_k is the time derivative of Phi: x = Phi(q) a.
    eps = 1e-6
    dphi = (np.array(arm.param_matrix(q + eps * qdot))
            - np.array(arm.param_matrix(q - eps * qdot))) / (2 * eps)
    np.testing.assert_allclose(Y, dphi, atol=1e-8)


@pytest.mark.parametrize('kind', KINDS)
@settings(max_examples=40, deadline=None)
@given(data=st.data())
def test_jacobian_dot_equals_finite_difference(kind, data):
    arm, q, qdot, a = data.draw(arm_state(kind))
    eps = 1e-6
    fd = (np.array(arm.jacobian(q + eps * qdot, a))
          - np.array(arm.jacobian(q - eps * qdot, a))) / (2 * eps)
    np.testing.assert_allclose(np.array(arm.jacobian_dot(q, qdot, a)), fd, atol=1e-8)
    assert np.abs(fd).max() > 1e-6                  # J changes along the motion


@pytest.mark.parametrize('convention', ['standard', 'modified'])
@settings(max_examples=40, deadline=None)
@given(data=st.data())
def test_dh_arm_equals_the_textbook_transforms(convention, data):
    """Phi, fk and J of the chain kernels against Spong's / Craig's homogeneous transforms."""
    arm = data.draw(st.integers(2, 8).flatmap(lambda n: dh_arm(n, convention)))
    q = np.array(data.draw(st.lists(angles, min_size=arm.n, max_size=arm.n)))
    a = np.array(arm.lengths) * data.draw(st.floats(0.5, 2.0))
    np.testing.assert_allclose(arm.param_matrix(q), dh_phi(arm, q), atol=1e-12)
    np.testing.assert_allclose(arm.fk(q, arm.lengths), dh_frames(arm.table, q)[2], atol=1e-12)
    np.testing.assert_allclose(arm.fk(q, a), dh_frames(dh_table(arm, a), q)[2], atol=1e-12)
    np.testing.assert_allclose(arm.jacobian(q, a), dh_jacobian(arm, q, a), atol=1e-12)
    assert np.all(np.array(arm.lengths) > 0.0)


def test_panda_parameters_and_ready_pose():
    arm = panda()
    assert (arm.n, arm.m, arm.l) == (7, 3, 7)
    assert arm.param_names == ('d1', 'd3', 'a3', 'a4', 'd5', 'a6', 'flange')
    assert arm.lengths == (0.333, 0.316, 0.0825, 0.0825, 0.384, 0.088, 0.107)
    # the flange at Franka's "ready" pose: 0.307 m ahead of the base, 0.590 m up
    np.testing.assert_allclose(arm.fk(PANDA_READY, arm.lengths), (0.3069, 0.0, 0.5903),
                               atol=1e-4)
    assert np.linalg.svd(arm.jacobian(PANDA_READY, arm.lengths), compute_uv=False)[-1] > 0.1


def test_standard_and_modified_tables_of_one_arm_agree():
    """A planar arm written as a standard and as a modified DH table: the same position."""
    lengths, q = [0.3, 0.2, 0.1], [0.4, -0.7, 1.1]
    std = DHArm([0.0] * 3, lengths, [0.0] * 3)
    mod = DHArm([0.0] * 3, [0.0] + lengths[:2], [0.0] * 3, flange=0.0, convention='modified')
    x = PlanarArm(3).fk(q, lengths)
    np.testing.assert_allclose(std.fk(q, lengths)[:2], x, atol=1e-15)
    # in the modified table the last link is a tool offset: x of joint 3's frame is fixed
    np.testing.assert_allclose(mod.fk(q, lengths[:2]), std.fk(q, lengths)[:2] + (0.0,)
                               - 0.1 * np.array([math.cos(sum(q)), math.sin(sum(q)), 0.0]),
                               atol=1e-15)


@settings(max_examples=30, deadline=None)
@given(arm_state('planar'))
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


@pytest.mark.parametrize('kw, match', [
    (dict(alpha=[0.0], a=[0.1, 0.2], d=[0.0]), 'one entry per joint, got 1, 2, 1'),
    (dict(alpha=[math.nan], a=[0.1], d=[0.0]), 'DH table must be finite'),
    (dict(alpha=[0.0], a=[0.0], d=[0.0]), 'no non-zero length'),
    (dict(alpha=[0.0], a=[0.1], d=[0.0], convention='craig'), "convention must be 'standard'"),
])
def test_bad_dh_table_raises(kw, match):
    with pytest.raises(ModelError, match=match):
        DHArm(**kw)


@pytest.mark.parametrize('chain, match', [
    ([(JOINT, 2, 0, 0.0)], 'uses 0 of 1 lengths'),
    ([(JOINT, 2, 0, 0.0), (JOINT, 2, 0, 0.0), (TRANSLATE, 0, 0, 1.0)], 'new integer'),
    ([(JOINT, 2, 0, 0.0), (TRANSLATE, 0, 0, 0.5)], 'sign \\+1 or -1'),
    ([(JOINT, 2, 0, 0.0), (TRANSLATE, 3, 0, 1.0)], 'axis 0, 1 or 2'),
    ([(JOINT, 2, 0, 0.0), (1, 0, 0.5, 0.5), (TRANSLATE, 0, 0, 1.0)], 'cos, sin'),
])
def test_bad_chain_raises(chain, match):
    with pytest.raises(ModelError, match=match):
        SerialArm(chain, 1, 2, 1)


def test_dh_arm_checks_its_arguments():
    arm = panda()
    with pytest.raises(ModelError, match='q must have 7 entries, got 6'):
        arm.jacobian([0.0] * 6, arm.lengths)
    with pytest.raises(ModelError, match='a must be finite'):
        arm.fk(PANDA_READY, [math.inf] + list(arm.lengths[1:]))
    with pytest.raises(ModelError, match='qdot must have 7 entries'):
        arm.regressor(PANDA_READY, [0.0])


def assert_derivatives_match_differences(p, s, atol_v, atol_a, eps=1e-6):
    """Assert p'(s) and p''(s) equal central differences of p and p'; return p(s)."""
    x0, v, a = (np.array(w) for w in p.evaluate(s))
    xp, vp, _ = (np.array(w) for w in p.evaluate(s + eps))
    xm, vm, _ = (np.array(w) for w in p.evaluate(s - eps))
    np.testing.assert_allclose(v, (xp - xm) / (2 * eps), atol=atol_v)
    np.testing.assert_allclose(a, (vp - vm) / (2 * eps), atol=atol_a)
    return x0


@pytest.mark.parametrize('name', ['circle', 'cardioid'])
def test_path_derivatives_equal_finite_differences(name):
    p = make_path(name)
    for s in np.linspace(0, p.period, 17):
        x0 = assert_derivatives_match_differences(p, s, 1e-7, 1e-6)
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
    for s in np.linspace(0, p.period, 9):
        x0 = assert_derivatives_match_differences(p, s, 1e-8, 1e-7)
        assert np.linalg.norm(x0 - p.center) == pytest.approx(0.1)
        np.testing.assert_allclose(p.position(s), x0, atol=0)
    assert p.nearest((0.3, 0.01, 0.5), 0.0) == pytest.approx(0.05, abs=1e-3)
    with pytest.raises(PathError, match='centre of 3'):
        TiltedCircle((0.0, 0.0), 0.1, 1.0)


STALE_CHECK = """
import sys
sys.path.insert(0, sys.argv[1])
import callee, caller
from adaptive_tracker.core.kinematics import refresh_stale_kernels
if sys.argv[2] == 'refresh':
    refresh_stale_kernels((caller.g,), (callee,), 'caller.depends')
print(caller.g(1.0))
"""


def test_a_kernel_is_rebuilt_when_a_kernel_it_calls_changes(tmp_path):
    """numba's cache sees only a function's own file; refresh_stale_kernels covers the rest."""
    import subprocess
    import sys
    (tmp_path / 'callee.py').write_text(
        'import numba\n@numba.njit(cache=True)\ndef f(x):\n    return x + 1.0\n')
    (tmp_path / 'caller.py').write_text(
        'import numba\nfrom callee import f\n@numba.njit(cache=True)\ndef g(x):\n'
        '    return f(x)\n')

    def g_of_1(mode):
        out = subprocess.run([sys.executable, '-c', STALE_CHECK, str(tmp_path), mode],
                             capture_output=True, text=True, timeout=300, check=True)
        return float(out.stdout.split()[-1])

    assert g_of_1('refresh') == 2.0                 # compiled, cached, digest recorded
    (tmp_path / 'callee.py').write_text(
        'import numba\n@numba.njit(cache=True)\ndef f(x):\n    return x + 2.0\n')
    assert g_of_1('plain') == 2.0                   # numba alone: the old f, from the cache
    assert g_of_1('refresh') == 3.0                 # the digest changed: g compiled afresh
