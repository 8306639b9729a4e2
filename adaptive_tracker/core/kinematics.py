"""Kinematic models: forward kinematics, Jacobian J(q, a), regressor Y_k(q, q_dot).

The law needs only two things of an arm (Eq. 3 and its integral form):

* ``param_matrix(q)``: Phi(q), with the end-effector position x = Phi(q) a.
  Positions are linear in the length parameters of any serial arm whose
  uncertain parameters are DH lengths (a_i, d_i) and whose angles are known,
  so a spatial DH arm fits the same interface.  Then
  Y_k(q, q_dot) = dPhi/dt, J(q, a) q_dot = Y_k(q, q_dot) a (Eq. 3), and the
  exact integral of Y_k over a control period is Phi(q_k) - Phi(q_{k-1}).
* ``jacobian(q, a)``: J(q, a) = d(Phi(q) a)/dq.

Matrices are lists of rows of floats: for arms of a few joints, scalar Python
is several times faster than numpy's per-call overhead (docs/performance.md).
"""

from abc import ABC, abstractmethod
from itertools import accumulate
import math
from operator import mul
from typing import List, Sequence, Tuple

Matrix = List[List[float]]


class ModelError(ValueError):
    """An argument does not fit the model (wrong length, not finite)."""


def check_vector(name: str, v: Sequence[float], n: int) -> None:
    """Raise ModelError unless ``v`` has ``n`` finite entries."""
    try:
        length = len(v)
    except TypeError:
        raise ModelError(f'{name} must be a sequence of {n} numbers, got {v!r}') from None
    if length != n:
        raise ModelError(f'{name} must have {n} entries, got {length}')
    for x in v:
        if not math.isfinite(x):
            raise ModelError(f'{name} must be finite, got {list(v)}')


class ArmModel(ABC):
    """A serial arm whose task position is linear in its parameters: x = Phi(q) a."""

    n: int   # joints
    m: int   # task-space dimension
    l: int   # kinematic parameters  # noqa: E741  (the paper's symbol)

    @abstractmethod
    def param_matrix(self, q: Sequence[float]) -> Matrix:
        """Return Phi(q), m x l, with fk(q, a) = Phi(q) a."""

    @abstractmethod
    def jacobian(self, q: Sequence[float], a: Sequence[float]) -> Matrix:
        """Return J(q, a) = d fk / dq, m x n (Eq. 2)."""

    @abstractmethod
    def regressor(self, q: Sequence[float], qdot: Sequence[float]) -> Matrix:
        """Return Y_k(q, q_dot), m x l, with J(q, a) q_dot = Y_k a (Eq. 3)."""

    @abstractmethod
    def jacobian_dot(self, q: Sequence[float], qdot: Sequence[float],
                     a: Sequence[float]) -> Matrix:
        """Return sum_i dJ/dq_i qdot_i at fixed a, m x n (the q part of dJ/dt)."""

    def param_matrix_unchecked(self, q: Sequence[float]) -> Matrix:
        """Return Phi(q) without checking q (the law checks its inputs once per step)."""
        return self.param_matrix(q)

    def jacobian_unchecked(self, q: Sequence[float], a: Sequence[float]) -> Matrix:
        """Return J(q, a) without checking the arguments."""
        return self.jacobian(q, a)

    def jacobian_gram(self, q: Sequence[float], a: Sequence[float], w=None):
        """Return J(q, a) (m = 2), the entries (00, 01, 11) of J J^T and J w (0 if no w)."""
        J0, J1 = self.jacobian_unchecked(q, a)
        g = (sum(map(mul, J0, J0)), sum(map(mul, J0, J1)), sum(map(mul, J1, J1)))
        jw = (0.0, 0.0) if w is None else (sum(map(mul, J0, w)), sum(map(mul, J1, w)))
        return [J0, J1], g, jw

    def fk(self, q: Sequence[float], a: Sequence[float]) -> Tuple[float, ...]:
        """Return the end-effector position x = f(q, a) = Phi(q) a (Eq. 1)."""
        check_vector('a', a, self.l)
        return tuple(sum(p * ai for p, ai in zip(row, a)) for row in self.param_matrix(q))


class PlanarArm(ArmModel):
    """Planar serial arm of n revolute joints; parameters a = link lengths (Fig. 2).

    With theta_i = q_1 + ... + q_i, x = sum_i a_i (cos theta_i, sin theta_i).
    """

    m = 2

    def __init__(self, n: int = 4):
        if not isinstance(n, int) or isinstance(n, bool) or n < 2:
            raise ModelError(f'a planar arm needs an integer n >= 2 joints, got {n!r}')
        self.n = n
        self.l = n  # noqa: E741

    def _angles(self, q: Sequence[float]) -> Tuple[List[float], List[float]]:
        check_vector('q', q, self.n)
        return self.param_matrix_unchecked(q)

    def param_matrix_unchecked(self, q):
        """Return [cos theta_i], [sin theta_i] without checking q."""
        n = len(q)
        c, s = [0.0] * n, [0.0] * n
        cos, sin = math.cos, math.sin
        th = 0.0
        for j in range(n):          # an explicit loop beats accumulate + map for small n
            th += q[j]
            c[j] = cos(th)
            s[j] = sin(th)
        return [c, s]

    def param_matrix(self, q):
        """Return Phi(q) = [[cos theta_i], [sin theta_i]]."""
        c, s = self._angles(q)
        return [c, s]

    def joint_positions(self, q: Sequence[float], a: Sequence[float]) -> List[Tuple[float, float]]:
        """Return p_0 = 0 and p_i = p_(i-1) + a_i (cos theta_i, sin theta_i): base to tip.

        The last point is fk(q, a); the figures and the RViz markers draw the arm with them.
        """
        check_vector('a', a, self.l)
        c, s = self._angles(q)
        out = [(0.0, 0.0)]
        for ci, si, ai in zip(c, s, a):
            px, py = out[-1]
            out.append((px + ai * ci, py + ai * si))
        return out

    def jacobian(self, q, a):
        """Return J(q, a): column j sums a_i (-sin theta_i, cos theta_i) over i >= j."""
        check_vector('a', a, self.l)
        check_vector('q', q, self.n)
        return self.jacobian_unchecked(q, a)

    def jacobian_unchecked(self, q, a):
        """Return J(q, a) without checking the arguments."""
        return self.jacobian_gram(q, a)[0]

    def jacobian_gram(self, q, a, w=None):
        """Return J(q, a), the entries (00, 01, 11) of J J^T and J w (zeros if w is None).

        One forward pass (angles, a_i (-sin, cos) theta_i) and one backward pass (the
        suffix sums, with J J^T accumulated on the way): the law's hot path.  Explicit
        loops: for n = 4 they take 1.0 us where accumulate + map take 1.7 us.
        """
        n = len(q)
        J0, J1 = [0.0] * n, [0.0] * n
        cos, sin = math.cos, math.sin
        th = 0.0
        for j in range(n):
            th += q[j]
            aj = a[j]
            J0[j] = -aj * sin(th)
            J1[j] = aj * cos(th)
        A0 = A1 = g00 = g01 = g11 = 0.0
        for j in range(n - 1, -1, -1):
            A0 += J0[j]
            A1 += J1[j]
            J0[j] = A0
            J1[j] = A1
            g00 += A0 * A0
            g01 += A0 * A1
            g11 += A1 * A1
        jw0 = jw1 = 0.0
        if w is not None:
            for j in range(n):
                wj = w[j]
                jw0 += J0[j] * wj
                jw1 += J1[j] * wj
        return [J0, J1], (g00, g01, g11), (jw0, jw1)

    def regressor(self, q, qdot):
        """Return Y_k(q, q_dot): column i is omega_i (-sin theta_i, cos theta_i)."""
        check_vector('qdot', qdot, self.n)
        c, s = self._angles(q)
        w = _prefix(qdot)
        return [[-si * wi for si, wi in zip(s, w)], [ci * wi for ci, wi in zip(c, w)]]

    def jacobian_dot(self, q, qdot, a):
        """Return dJ/dq . q_dot: column j sums -a_i omega_i (cos, sin) theta_i, i >= j."""
        check_vector('a', a, self.l)
        check_vector('qdot', qdot, self.n)
        c, s = self._angles(q)
        w = _prefix(qdot)
        return _suffix_sums([-ai * ci * wi for ai, ci, wi in zip(a, c, w)],
                            [-ai * si * wi for ai, si, wi in zip(a, s, w)])


def _prefix(v: Sequence[float]) -> List[float]:
    return list(accumulate(v))


def _suffix_sums(r0: List[float], r1: List[float]) -> Matrix:
    return [list(accumulate(r0[::-1]))[::-1], list(accumulate(r1[::-1]))[::-1]]
