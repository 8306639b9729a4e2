"""Paths in a plane (issue 7's scenario): axes from rpy, the figure eight, the start at x0."""

import math

import numpy as np
import pytest
from test_core_kinematics import assert_derivatives_match_differences

from adaptive_tracker.core.kinematics import panda, PlanarArm
from adaptive_tracker.core.law import AdaptiveLaw, LawConfig
from adaptive_tracker.core.paths import (
    make_path,
    path_from_params,
    PathError,
    plane_axes,
    PlanePath,
)

SCENARIO_RPY = (math.radians(30.0), 0.0, math.radians(20.0))


def rpy_matrix(r, p, y):
    """Rz(y) Ry(p) Rx(r) from the elementary matrices (the URDF convention)."""
    cx, sx, cy, sy, cz, sz = (math.cos(r), math.sin(r), math.cos(p), math.sin(p),
                              math.cos(y), math.sin(y))
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


@pytest.mark.parametrize('rpy', [SCENARIO_RPY, (0.3, -0.7, 2.0), (0.0, 0.0, 0.0)])
def test_plane_axes_are_the_turned_x_and_y(rpy):
    u1, u2 = plane_axes(rpy)
    R = rpy_matrix(*rpy)
    np.testing.assert_allclose(u1, R[:, 0], atol=1e-15)
    np.testing.assert_allclose(u2, R[:, 1], atol=1e-15)
    assert np.dot(u1, u2) == pytest.approx(0.0, abs=1e-15)


def test_scenario_plane_is_30_deg_about_x_then_20_about_z():
    u1, u2 = plane_axes(SCENARIO_RPY)
    c20, s20, c30, s30 = (math.cos(math.radians(20)), math.sin(math.radians(20)),
                          math.cos(math.radians(30)), math.sin(math.radians(30)))
    np.testing.assert_allclose(u1, (c20, s20, 0.0), atol=1e-15)
    np.testing.assert_allclose(u2, (-s20 * c30, c20 * c30, s30), atol=1e-15)


@pytest.mark.parametrize('name', ['circle', 'cardioid', 'figure_eight'])
@pytest.mark.parametrize('center, rpy', [((0.4, 0.3), (0.0, 0.0, 0.4)),
                                         ((0.3, -0.1, 0.5), SCENARIO_RPY)])
def test_plane_path_derivatives_equal_finite_differences(name, center, rpy):
    p = make_path(name, center=center, size=0.12, omega=1.5, rpy=rpy)
    for s in np.linspace(0, p.period, 17):
        x0 = assert_derivatives_match_differences(p, s, 1e-8, 1e-7)
        np.testing.assert_allclose(p.position(s), x0, atol=0)
        np.testing.assert_allclose(p.evaluate(s + p.period)[0], x0, atol=1e-12)
        if len(center) == 3:      # in the plane through the centre
            normal = np.cross(*plane_axes(rpy))
            assert np.dot(x0 - center, normal) == pytest.approx(0.0, abs=1e-15)


def test_figure_eight_is_gerono_and_crosses_at_its_start():
    x0 = np.array((0.3, 0.1, 0.6))
    p = make_path('figure_eight', center=(0, 0, 0), size=0.12, omega=1.0, rpy=SCENARIO_RPY,
                  start='current').anchor(x0)
    u1, u2 = plane_axes(SCENARIO_RPY)
    assert p.period == pytest.approx(2 * math.pi)
    for s in np.linspace(0, 2 * math.pi, 11):
        want = x0 + 0.12 * math.sin(s) * np.array(u1) + 0.06 * math.sin(2 * s) * np.array(u2)
        np.testing.assert_allclose(p.position(s), want, atol=1e-15)
    np.testing.assert_allclose(p.position(math.pi), x0, atol=1e-15)


def test_current_start_circle_has_centre_x0_minus_r_u1():
    x0 = (0.3, 0.1, 0.6)
    floating = make_path('circle', center=(0, 0, 0), size=0.12, rpy=SCENARIO_RPY,
                         start='current')
    p = floating.anchor(x0)
    u1, _ = plane_axes(SCENARIO_RPY)
    np.testing.assert_allclose(p.center, np.array(x0) - 0.12 * np.array(u1), atol=1e-15)
    np.testing.assert_allclose(p.position(0.0), x0, atol=1e-15)
    assert p.start == 'center' and p.anchor((9, 9, 9)) is p        # anchored once
    fixed = make_path('circle', center=(0.1, 0.2, 0.3))
    assert fixed.anchor(x0) is fixed


def test_paper_paths_are_unchanged_bit_for_bit():
    """rpy = 0 in 2-D reproduces the former formulas exactly (the planar results stand)."""
    for name, (cx, cy), r in (('circle', (0.4, 0.3), 0.2), ('cardioid', (0.6, 0.2), 0.1)):
        p = make_path(name)
        for s in np.linspace(0.0, 4.0, 23):
            w = 2.0
            c1, s1, c2, s2 = (math.cos(w * s), math.sin(w * s), math.cos(2 * w * s),
                              math.sin(2 * w * s))
            if name == 'circle':
                want = ((cx + r * c1, cy + r * s1), (-r * w * s1, r * w * c1),
                        (-r * w * w * c1, -r * w * w * s1))
            else:
                want = ((cx + r * (2 * s1 - s2), cy + r * (2 * c1 - c2)),
                        (r * w * (2 * c1 - 2 * c2), r * w * (-2 * s1 + 2 * s2)),
                        (r * w * w * (-2 * s1 + 4 * s2), r * w * w * (-2 * c1 + 4 * c2)))
            assert p.evaluate(s) == want
            assert p.position(s) == want[0]


def test_bad_plane_parameters_are_refused_with_reasons():
    with pytest.raises(PathError, match='x-y plane'):
        make_path('circle', rpy=(0.1, 0.0, 0.0))                 # planar arm, tilted plane
    with pytest.raises(PathError, match='3 finite angles'):
        make_path('circle', rpy=(0.0, 0.0))
    with pytest.raises(PathError, match='3 finite angles'):
        make_path('circle', center=(0, 0, 0), rpy=(0.0, math.nan, 0.0))
    with pytest.raises(PathError, match='path_start'):
        make_path('circle', start='here')
    with pytest.raises(PathError, match='unknown path'):
        make_path('spiral')
    with pytest.raises(PathError, match='path_center must have 3'):
        path_from_params({'path': 'circle', 'path_center': (0.4, 0.3), 'path_size': 0.1,
                          'path_omega': 2.0}, 3)
    with pytest.raises(PathError, match='start position'):
        make_path('circle', center=(0, 0, 0), start='current').anchor((0.0, 0.0))


def test_params_build_the_path_and_defaults_keep_the_paper():
    values = {'path': 'figure_eight', 'path_center': (0.1, 0.2, 0.3), 'path_size': 0.12,
              'path_omega': 1.0, 'path_plane_rpy': SCENARIO_RPY, 'path_start': 'current'}
    p = path_from_params(values, 3)
    assert isinstance(p, PlanePath) and p.start == 'current' and p.rpy == SCENARIO_RPY
    paper = path_from_params({'path': 'circle', 'path_center': (0.4, 0.3),
                              'path_size': 0.2, 'path_omega': 2.0}, 2)
    assert paper == make_path('circle')


@pytest.mark.parametrize('m', [2, 3])
def test_law_anchors_a_current_start_path_at_the_arm(m):
    if m == 2:
        arm, a, q = PlanarArm(4), (0.3, 0.3, 0.1, 0.2), (0.0, 0.0, math.pi / 2, 0.0)
        path = make_path('figure_eight', center=(0.0, 0.0), size=0.05, start='current')
    else:
        arm, q = panda(), (0.0, -math.pi / 4, 0.0, -3 * math.pi / 4, 0.0, math.pi / 2,
                           math.pi / 4)
        a = arm.lengths
        path = make_path('circle', center=(0, 0, 0), size=0.05, rpy=SCENARIO_RPY,
                         start='current')
    law = AdaptiveLaw(arm, path, a, q, LawConfig(), 500.0)
    x0 = arm.fk(q, a)
    res = law.step(1.0, q, [0.0] * arm.n, x0)
    np.testing.assert_allclose(res.x_d, x0, atol=1e-15)
    np.testing.assert_allclose(law.path.position(0.0), x0, atol=1e-15)
    law.reset()                         # a fresh start anchors again, where the arm is now
    x1 = tuple(v + 0.01 for v in x0)
    res = law.step(2.0, q, [0.0] * arm.n, x1)
    np.testing.assert_allclose(res.x_d, x1, atol=1e-15)
