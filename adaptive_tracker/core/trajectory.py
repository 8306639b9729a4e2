"""A timed trajectory as the reference (``reference: trajectory``, issue 11), ROS-free.

:class:`TrajectoryReference` keeps x_d as knots (t_k, p_k, v_k, a_k) on the law's clock with
the quintic Hermite polynomial between each pair: any knot values give a C2 x_d, and its
derivatives are the polynomial's own (never differenced).  A received trajectory
(:meth:`TrajectoryReference.replace`) becomes knots this way:

* positions, velocities and accelerations: the quintic Hermite through them;
* positions and velocities: the same, with each knot's acceleration taken from the quintic
  through the positions and velocities of it and its two neighbours (:func:`estimate_accels`:
  local, exact for quintics, error O(h^4)), so still C2;
* positions only: the C2 cubic spline clamped at rest at both ends (:func:`clamped_spline`),
  written as the same knots (a quintic Hermite with a cubic's end values is that cubic).

After the last point x_d holds it, C2: a last point with an acceleration (the clamped
spline's end) is followed by a short quintic back to it, one given moving by a quintic stop
within ``reference_max_accel`` (:meth:`TrajectoryReference._stop`), and x_d holds where that
stops.

A new trajectory replaces the rest of the current one from t_r = max(its start time, the
newest time the law has asked for), so x_d at every time already used is kept.  The current
state S_r = x_d, x_d', x_d'' at t_r joins the new one C2: a new first point later than t_r
is reached by the quintic from S_r (a lead-in, checked against the limits with the rest);
otherwise the offset S_r - N(t_r) from the new interpolant N fades out by a quintic over a
blend window whose length keeps the offset's own speed and acceleration within BLEND_SHARE
of the limits (:func:`_offset_knots`).  The same join starts the rest of the trajectory
from the arm when the law re-primes (:meth:`TrajectoryReference.restart`).
"""

import bisect
import enum
import math
from typing import List, Optional, Sequence, Tuple

import numpy as np

from adaptive_tracker.core.paths import Path, PathError, Vec

#: Samples per segment for the limit check (besides both ends): the speed and acceleration of
#: a quintic have at most 4 and 3 extrema, found to well within 1 % at this density.
LIMIT_SAMPLES = 32
#: The blend's offset may use this share of reference_max_speed and reference_max_accel.
BLEND_SHARE = 0.5
MIN_BLEND = 0.05          # s, the shortest blend window or stop
LIMIT_TOLERANCE = 1e-6    # relative: a trajectory exactly at a limit is accepted
HISTORY = 4.0             # s of knots kept behind the newest time asked for


class Kind(enum.Enum):
    """Why a trajectory was dropped (``rejected.reference_trajectory.<kind>``)."""

    NON_FINITE = 'non_finite'
    WRONG_FRAME = 'wrong_frame'
    TIMES_NOT_INCREASING = 'times_not_increasing'
    OVER_LIMITS = 'over_limits'
    JUMP = 'jump'
    EMPTY = 'empty'
    WRONG_JOINT_COUNT = 'wrong_joint_count'
    BAD_ORIENTATION = 'bad_orientation'      # task pose: not unit quaternions, a turn > pi


class TrajectoryRejected(ValueError):
    """A trajectory that must not become the reference; ``kind`` says why."""

    def __init__(self, kind: Kind, message: str):
        super().__init__(message)
        self.kind = kind


def quintic_coeffs(h, p0, v0, a0, p1, v1, a1) -> np.ndarray:
    """Return c (6 x m), p(s) = sum c_i s^i on [0, h], with p, p', p'' given at both ends.

    Batched: h of shape (S, 1) and the end values (S, m) give c of shape (6, S, m).
    """
    p0, v0, a0, p1, v1, a1 = (np.asarray(x, dtype=float) for x in (p0, v0, a0, p1, v1, a1))
    h = np.asarray(h, dtype=float)
    d = p1 - p0
    c3 = (20.0 * d - (8.0 * v1 + 12.0 * v0) * h - (3.0 * a0 - a1) * h * h) / (2.0 * h ** 3)
    c4 = (-30.0 * d + (14.0 * v1 + 16.0 * v0) * h + (3.0 * a0 - 2.0 * a1) * h * h) \
        / (2.0 * h ** 4)
    c5 = (12.0 * d - 6.0 * (v1 + v0) * h - (a0 - a1) * h * h) / (2.0 * h ** 5)
    return np.stack(np.broadcast_arrays(p0, v0, 0.5 * a0, c3, c4, c5))


def _poly(c: np.ndarray, s) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Evaluate p, p', p'' of coefficients c (6 x m) at s (scalar or array of k)."""
    s = np.asarray(s, dtype=float)[..., None]
    p = c[0] + s * (c[1] + s * (c[2] + s * (c[3] + s * (c[4] + s * c[5]))))
    v = c[1] + s * (2 * c[2] + s * (3 * c[3] + s * (4 * c[4] + s * 5 * c[5])))
    a = 2 * c[2] + s * (6 * c[3] + s * (12 * c[4] + s * 20 * c[5]))
    return p, v, a


def estimate_accels(t: np.ndarray, P: np.ndarray, V: np.ndarray) -> np.ndarray:
    """Return knot accelerations for positions P and velocities V (N x m) at times t.

    At knot k, the second derivative of the quintic through (p, v) at k and its two
    neighbours (the first or last three at the ends); with two knots the cubic Hermite's.
    """
    N = len(t)
    A = np.zeros_like(P)
    if N < 2:
        return A
    if N == 2:
        h = t[1] - t[0]
        d = P[1] - P[0]
        A[0] = (6.0 * d - h * (4.0 * V[0] + 2.0 * V[1])) / h ** 2
        A[1] = (-6.0 * d + h * (2.0 * V[0] + 4.0 * V[1])) / h ** 2
        return A
    # knot k: the quintic through knots j, j+1, j+2 (j = k - 1 clamped), all at once
    k = np.arange(N)
    j = np.clip(k - 1, 0, N - 3)
    idx = j[:, None] + np.arange(3)                         # (N, 3)
    scale = (t[j + 2] - t[j])[:, None]                      # (N, 1)
    s = (t[idx] - t[k][:, None]) / scale                    # local times, units of the span
    e = np.arange(6)
    M = np.zeros((N, 6, 6))
    M[:, 0::2, :] = s[:, :, None] ** e
    M[:, 1::2, 1:] = e[1:] * s[:, :, None] ** (e[1:] - 1)
    rhs = np.zeros((N, 6, P.shape[1]))
    rhs[:, 0::2] = P[idx]
    rhs[:, 1::2] = V[idx] * scale[:, :, None]
    c = np.linalg.solve(M, rhs)
    A[:] = 2.0 * c[:, 2] / scale ** 2
    return A


def clamped_spline(t: np.ndarray, P: np.ndarray,
                   v0: Optional[np.ndarray] = None) -> Tuple[np.ndarray, np.ndarray]:
    """Return knot velocities and accelerations of the C2 cubic spline at rest at both ends.

    ``v0``: the slope at the first knot instead of rest (the orientation's spline starts
    with R_d's rate).
    """
    N = len(t)
    V = np.zeros_like(P)
    A = np.zeros_like(P)
    if N < 2:
        return V, A
    if v0 is not None:
        V[0] = v0
    h = np.diff(t)
    if N > 2:
        n = N - 2       # unknown slopes of the interior knots
        M = np.zeros((n, n))
        rhs = np.zeros((n, P.shape[1]))
        for r in range(n):
            k = r + 1
            M[r, r] = 2.0 * (1.0 / h[k - 1] + 1.0 / h[k])
            if r > 0:
                M[r, r - 1] = 1.0 / h[k - 1]
            if r < n - 1:
                M[r, r + 1] = 1.0 / h[k]
            rhs[r] = 3.0 * ((P[k] - P[k - 1]) / h[k - 1] ** 2 + (P[k + 1] - P[k]) / h[k] ** 2)
        rhs[0] -= V[0] / h[0]    # the known first slope (0 at rest)
        V[1:-1] = np.linalg.solve(M, rhs)
    for k in range(N - 1):       # a cubic's second derivative at the start of each segment
        d = P[k + 1] - P[k]
        A[k] = (6.0 * d - h[k] * (4.0 * V[k] + 2.0 * V[k + 1])) / h[k] ** 2
    d = P[-1] - P[-2]
    A[-1] = (-6.0 * d + h[-1] * (2.0 * V[-2] + 4.0 * V[-1])) / h[-1] ** 2
    return V, A


class Knots:
    """Knots (t, p, v, a) with quintic Hermite segments between them.

    Before the first knot x_d waits at its point (zero p', p''); after the last it holds it.
    """

    def __init__(self, t, P, V, A):
        self.t = np.asarray(t, dtype=float)
        self.P, self.V, self.A = (np.asarray(x, dtype=float).reshape(len(self.t), -1)
                                  for x in (P, V, A))
        P, V, A = self.P, self.V, self.A
        # (S, 6, m): segment k's coefficients in s = t - t_k
        self.C = np.moveaxis(quintic_coeffs(np.diff(self.t)[:, None], P[:-1], V[:-1], A[:-1],
                                            P[1:], V[1:], A[1:]), 0, 1)
        self._times = self.t.tolist()
        # per segment, per coordinate: plain floats for the hot path
        self._c = [list(zip(*c)) for c in self.C.tolist()]

    def __len__(self) -> int:
        return len(self.t)

    def evaluate(self, t: float) -> Tuple[Vec, Vec, Vec]:
        """Return p, p', p'' at time t."""
        times = self._times
        if t >= times[-1]:
            return (tuple(self.P[-1].tolist()), tuple(self.V[-1].tolist()),
                    tuple(self.A[-1].tolist()))
        if t < times[0]:
            zero = (0.0,) * self.P.shape[1]
            return tuple(self.P[0].tolist()), zero, zero
        k = bisect.bisect_right(times, t) - 1
        s = t - times[k]
        p, v, a = [], [], []
        for c0, c1, c2, c3, c4, c5 in self._c[k]:
            p.append(c0 + s * (c1 + s * (c2 + s * (c3 + s * (c4 + s * c5)))))
            v.append(c1 + s * (2 * c2 + s * (3 * c3 + s * (4 * c4 + s * 5 * c5))))
            a.append(2 * c2 + s * (6 * c3 + s * (12 * c4 + s * 20 * c5)))
        return tuple(p), tuple(v), tuple(a)

    def position(self, t: float) -> Vec:
        """Return p at time t."""
        times = self._times
        if t >= times[-1] or t <= times[0] or len(times) == 1:
            return tuple(self.P[-1 if t >= times[-1] else 0].tolist())
        k = bisect.bisect_right(times, t) - 1
        s = t - times[k]
        return tuple(c0 + s * (c1 + s * (c2 + s * (c3 + s * (c4 + s * c5))))
                     for c0, c1, c2, c3, c4, c5 in self._c[k])

    def peaks(self, after: float = -math.inf) -> Tuple[float, float]:
        """Return the largest |p'| and |p''| of the segments ending after ``after`` (sampled)."""
        if not len(self.C):
            return 0.0, 0.0
        u = np.linspace(0.0, 1.0, LIMIT_SAMPLES + 2)
        live = self.t[1:] > after
        if not np.any(live):
            return 0.0, 0.0
        C = self.C[live]                                         # (S, 6, m)
        t0, t1 = self.t[:-1][live], self.t[1:][live]
        lo = np.maximum(after - t0, 0.0)
        s = (lo[:, None] + u * (t1 - t0 - lo)[:, None])[:, :, None]     # (S, K, 1)
        c = C[:, None]                                           # (S, 1, 6, m)
        v = c[..., 1, :] + s * (2 * c[..., 2, :] + s * (3 * c[..., 3, :] + s * (
            4 * c[..., 4, :] + s * 5 * c[..., 5, :])))
        a = 2 * c[..., 2, :] + s * (6 * c[..., 3, :] + s * (12 * c[..., 4, :] + s * 20 * c[
            ..., 5, :]))
        return (float(np.max(np.linalg.norm(v, axis=-1))),
                float(np.max(np.linalg.norm(a, axis=-1))))


def _shortest(make, fits) -> Knots:
    """Return make(T) for the shortest T >= MIN_BLEND with fits(make(T)), to 1/64 of T.

    T doubles until it fits (at most 2^20 MIN_BLEND), then 6 bisection steps: a longer
    window lowers the peaks, so about 14 evaluations, cheap enough for a re-prime's tick.
    """
    lo, T = 0.0, MIN_BLEND
    k = make(T)
    for _ in range(20):
        if fits(k):
            break
        lo, T = T, 2.0 * T
        k = make(T)
    else:
        return k
    best = k
    for _ in range(6 if lo else 0):
        mid = 0.5 * (lo + T)
        k = make(mid)
        if fits(k):
            T, best = mid, k
        else:
            lo = mid
    return best


def _offset_knots(t_r: float, d: np.ndarray, dv: np.ndarray, da: np.ndarray,
                  max_speed: float, max_accel: float) -> Tuple[float, Knots]:
    """Return the blend window T_b and the quintic offset (d, dv, da) at t_r -> 0 at t_r + T_b.

    T_b is the shortest (:func:`_shortest`) whose offset stays within BLEND_SHARE of the
    limits above where it starts: its speed within that share above |dv|, its acceleration
    above |da| (both are the offset's at t_r whatever T_b: x_d' and x_d'' are continuous
    there).
    """
    zero = np.zeros_like(d)
    v_cap = BLEND_SHARE * max_speed + float(np.linalg.norm(dv))
    a_cap = BLEND_SHARE * max_accel + float(np.linalg.norm(da))

    def fits(k):
        vp, ap = k.peaks()
        return vp <= v_cap and ap <= a_cap
    off = _shortest(lambda T: Knots([t_r, t_r + T], [d, zero], [dv, zero], [da, zero]), fits)
    return float(off.t[1] - off.t[0]), off


class TrajectoryReference(Path):
    """x_d from timed trajectories (``reference: trajectory``): C2 knots on the law's clock.

    Times given to :meth:`replace` are the law's clock (s); the law evaluates in its
    reference time tau = t - t0 from :meth:`restart`.  Before the first trajectory, and after
    a restart with none left ahead, x_d holds the arm where it was (a quintic stop from its
    velocity, within the limits); after the last point it holds that point.  There is no
    period: Eq. (27) is replaced by the constant gain ``k_null``.
    """

    periodic = False

    def __init__(self, m: int, max_speed: float, max_accel: float, max_jump: float = math.inf):
        if not (max_speed > 0 and max_accel > 0 and max_jump > 0):
            raise PathError('reference_max_speed, reference_max_accel, reference_max_jump '
                            'must be > 0')
        self.m = m
        self.start = 'center'
        self.set_limits(max_speed, max_accel, max_jump)
        self.t0 = 0.0                # law clock of tau = 0
        self.newest = -math.inf      # the latest law time asked for
        self.end = -math.inf         # law time of the last point of the last trajectory
        self.knots = Knots([0.0], [np.zeros(m)], [np.zeros(m)], [np.zeros(m)])
        self.started = False         # restarted at the arm (there is a reference to join)

    @property
    def period(self) -> float:
        """No period (Eq. 27 does not apply): infinite."""
        return math.inf

    def set_limits(self, max_speed: float, max_accel: float, max_jump: float = None) -> None:
        """Limits for the trajectories accepted from now on (live parameters)."""
        self.max_speed, self.max_accel = float(max_speed), float(max_accel)
        if max_jump is not None:
            self.max_jump = float(max_jump)

    # ------------------------------------------------------------------ the law's side
    def restart(self, x0: Sequence[float], v0: Sequence[float], t0: float = 0.0) -> None:
        """Start at tau = 0 (law time ``t0``) from the arm's position and velocity.

        The rest of the trajectory after t0 is joined from there by a blend; none left: a
        quintic stop from v0 at rest near x0, then x0 + the stop's travel is held.
        """
        self.t0 = float(t0)
        self.started = True
        x0 = np.asarray(x0, dtype=float)
        v0 = np.asarray(v0, dtype=float)
        speed = float(np.linalg.norm(v0))
        if speed > self.max_speed:
            v0 = v0 * (self.max_speed / speed)
        if self.end > -math.inf:     # a trajectory was taken: join its rest (or its hold)
            self.knots = self._joined(self.knots, t0, (x0, v0, np.zeros(self.m)))
        else:
            self.knots = self._stop(t0, x0, v0)
        self.newest = t0

    def _stop(self, t0: float, x0: np.ndarray, v0: np.ndarray,
              a0: Optional[np.ndarray] = None) -> Knots:
        """Return the knots from (x0, v0, a0) at t0 to rest: a quintic within max_accel.

        At rest already (v0 = 0, a0 not: the clamped spline's end) it returns to x0.

        The shortest T (:func:`_shortest`) whose peak acceleration is within max_accel (or
        |a0|, where it starts, if that is more).
        """
        zero = np.zeros(self.m)
        a0 = zero if a0 is None else a0
        if not (np.any(v0) or np.any(a0)):
            return Knots([t0], [x0], [zero], [zero])
        moving = bool(np.any(v0))
        a_cap = max(self.max_accel, float(np.linalg.norm(a0))) * (1 + LIMIT_TOLERANCE)

        def make(T):        # at rest after T, at x0 + v0 T / 2 + a0 T^2 / 12, or at x0
            end = x0 + 0.5 * T * v0 + T * T * a0 / 12.0 if moving else x0
            return Knots([t0, t0 + T], [x0, end], [v0, zero], [a0, zero])
        # (its acceleration starts at |a0| whatever T)
        return _shortest(make, lambda k: k.peaks()[1] <= a_cap)

    def evaluate(self, tau: float) -> Tuple[Vec, Vec, Vec]:
        """Return x_d, x_d', x_d'' at reference time tau."""
        t = self.t0 + tau
        if t > self.newest:
            self.newest = t
        return self.knots.evaluate(t)

    def position(self, tau: float) -> Vec:
        """Return x_d alone."""
        t = self.t0 + tau
        if t > self.newest:
            self.newest = t
        return self.knots.position(t)

    def nearest(self, x: Sequence[float], tau0: float) -> float:
        """Return 0: a streamed reference restarts at the arm (``restart``), time 0."""
        return 0.0

    # ------------------------------------------------------------------ the input side
    def replace(self, t_start: float, times: Sequence[float], positions,
                velocities=None, accelerations=None) -> float:
        """Take a trajectory: points at law times ``times`` (s), replacing from ``t_start``.

        ``positions`` N x m; ``velocities``/``accelerations`` N x m or None.  Raise
        TrajectoryRejected (and keep the current reference) for an empty or non-finite one,
        times not strictly increasing, a first point farther than max_jump from the current
        reference, or an interpolant (with its lead-in) over max_speed or max_accel.
        Return the replacement time t_r.
        """
        P = np.asarray(positions, dtype=float)
        if P.size == 0:
            raise TrajectoryRejected(Kind.EMPTY, 'no points')
        P = P.reshape(len(P), -1)
        t = np.asarray(times, dtype=float)
        if P.shape[1] != self.m or len(t) != len(P):
            raise TrajectoryRejected(Kind.WRONG_JOINT_COUNT,
                                     f'{len(t)} times for points of shape {P.shape}, '
                                     f'expected N x {self.m}')
        arrays = [a for a in (velocities, accelerations) if a is not None]
        if accelerations is not None and velocities is None:
            accelerations = None       # accelerations without velocities: positions only
        V = None if velocities is None else np.asarray(velocities, dtype=float).reshape(P.shape)
        A = None if accelerations is None else \
            np.asarray(accelerations, dtype=float).reshape(P.shape)
        if not (np.all(np.isfinite(P)) and np.all(np.isfinite(t)) and math.isfinite(t_start)
                and all(np.all(np.isfinite(np.asarray(a, dtype=float))) for a in arrays)):
            raise TrajectoryRejected(Kind.NON_FINITE, 'a time, position, velocity or '
                                     'acceleration is NaN or infinite')
        if len(t) > 1 and np.any(np.diff(t) <= 0.0):
            k = int(np.argmax(np.diff(t) <= 0.0))
            raise TrajectoryRejected(Kind.TIMES_NOT_INCREASING,
                                     f'time_from_start of point {k + 1} ({t[k + 1] - t_start:.6g}'
                                     f" s) is not after point {k}'s ({t[k] - t_start:.6g} s)")
        if V is None:
            V, A = clamped_spline(t, P)
        elif A is None:
            A = estimate_accels(t, P, V)
        stop = self._stop(t[-1], P[-1], V[-1], A[-1])    # a moving end comes to rest
        new = Knots(np.r_[t, stop.t[1:]], np.r_[P, stop.P[1:]], np.r_[V, stop.V[1:]],
                    np.r_[A, stop.A[1:]])
        if not self.started:     # no reference yet: the first restart joins it from the arm
            vp, ap = new.peaks()
            self._check_limits(vp, ap, '')
            self.knots, self.end = new, float(new.t[-1])
            return float(t_start)
        t_r = max(float(t_start), self.newest, self.t0)
        cur = self.knots.evaluate(t_r)
        join = P[0] if t[0] > t_r else np.asarray(new.position(t_r))
        gap = float(np.linalg.norm(join - np.asarray(cur[0])))
        if gap > self.max_jump:
            raise TrajectoryRejected(Kind.JUMP, f'first point {gap:.4g} m from the current '
                                     f'reference, over reference_max_jump {self.max_jump:g} m')
        joined = self._joined(new, t_r, tuple(np.asarray(c) for c in cur))
        # the trajectory itself (and its lead-in) against the limits; the blend is within
        # BLEND_SHARE of them by construction
        check = joined if t[0] > t_r else new
        vp, ap = check.peaks(after=t_r)
        self._check_limits(vp, ap, ' (with the lead-in from the current reference to the '
                           'first point)' if t[0] > t_r else '')
        self.knots = joined
        self.end = float(new.t[-1])
        return t_r

    def _check_limits(self, vp: float, ap: float, note: str) -> None:
        tol = 1.0 + LIMIT_TOLERANCE
        if vp > self.max_speed * tol or ap > self.max_accel * tol:
            raise TrajectoryRejected(Kind.OVER_LIMITS, (
                f'peak speed {vp:.4g} m/s, acceleration {ap:.4g} m/s^2 over '
                f'reference_max_speed {self.max_speed:g} / reference_max_accel '
                f'{self.max_accel:g}{note}'))

    def _joined(self, new: Knots, t_r: float, state) -> Knots:
        """Return knots: the current ones before t_r, ``state`` at t_r, then ``new``.

        ``new``'s first point after t_r: the quintic from ``state`` to it (the lead-in);
        otherwise ``new`` from t_r with the offset state - new(t_r) blended out.
        """
        old = self.knots
        keep = [k for k in range(len(old)) if t_r - HISTORY < old.t[k] < t_r]
        T = [old.t[k] for k in keep] + [t_r]
        P = [old.P[k] for k in keep] + [state[0]]
        V = [old.V[k] for k in keep] + [state[1]]
        A = [old.A[k] for k in keep] + [state[2]]
        if new.t[0] > t_r:
            T += list(new.t)
            P += list(new.P)
            V += list(new.V)
            A += list(new.A)
            return Knots(T, P, V, A)
        n0 = [np.asarray(x) for x in new.evaluate(t_r)]
        T_b, off = _offset_knots(t_r, state[0] - n0[0], state[1] - n0[1], state[2] - n0[2],
                                 self.max_speed, self.max_accel)
        inner = [tk for tk in new.t if t_r < tk < t_r + T_b] + [t_r + T_b]
        for tk in inner:
            p, v, a = (np.asarray(x) for x in new.evaluate(tk))
            po, vo, ao = (np.asarray(x) for x in off.evaluate(tk))
            T.append(tk)
            P.append(p + po)
            V.append(v + vo)
            A.append(a + ao)
        for k in range(len(new)):
            if new.t[k] > t_r + T_b:
                T.append(new.t[k])
                P.append(new.P[k])
                V.append(new.V[k])
                A.append(new.A[k])
        return Knots(T, P, V, A)


def trajectory_from_points(points: List[Tuple[float, Sequence[float], Optional[Sequence[float]],
                                              Optional[Sequence[float]]]]):
    """Split (time, p, v or None, a or None) points into arrays; derivatives only if all have."""
    times = [p[0] for p in points]
    P = [p[1] for p in points]
    V = [p[2] for p in points] if points and all(p[2] is not None for p in points) else None
    A = [p[3] for p in points] if V is not None and all(p[3] is not None for p in points) \
        else None
    return times, P, V, A
