"""References other than a fixed periodic path: the approach, a pose target, a trajectory.

* :class:`PoseReference`: a streamed target (``reference_pose``) through a critically damped
  second-order filter with speed and acceleration limits, which yields x_d, x_d', x_d''.
* :class:`Approach` (issue 11): when tracking starts away from the reference's first
  point, x_d first moves there along a quintic from the arm's position and velocity (a
  straight line when the arm is at rest), then follows the path from its first point with
  the smooth start.  Its length is set by :func:`approach_duration` from ``approach_speed``
  and the joint limits.

All of it is ROS-free; the law (core/law.py) builds the approach when it primes.
"""

import bisect
import collections
import math
from typing import Optional, Sequence, Tuple

import numpy as np

from adaptive_tracker.core.paths import Path, PathError, Vec

# Quintic (min-jerk) profile S(u) = 10 u^3 - 15 u^4 + 6 u^5: peak S' and |S''|.
MIN_JERK_PEAK_SPEED = 1.875
MIN_JERK_PEAK_ACCEL = 10.0 / math.sqrt(3.0)      # 5.77, at u = 1/2 -+ sqrt(3)/6
# The velocity blend h(u) = u - 6 u^3 + 8 u^4 - 3 u^5: the peak of |h''|
BLEND_PEAK_ACCEL = 4.0
# The joint speeds are planned from the Jacobian at the start: this margin covers its
# change along the approach and the feedback's share of the command.
APPROACH_MARGIN = 2.0
MIN_APPROACH_TICKS = 10


def min_jerk(u: float) -> Tuple[float, float, float]:
    """Return S(u) = 10 u^3 - 15 u^4 + 6 u^5 and its two derivatives (0 <= u <= 1)."""
    u2 = u * u
    return (u2 * u * (10.0 - 15.0 * u + 6.0 * u2), 30.0 * u2 * (1.0 - 2.0 * u + u2),
            60.0 * u * (1.0 - 3.0 * u + 2.0 * u2))


def _blend(u: float) -> Tuple[float, float, float]:
    """Return h(u) = u - 6 u^3 + 8 u^4 - 3 u^5 (h'(0) = 1, zero at both ends) and h', h''."""
    u2 = u * u
    return (u - 6.0 * u2 * u + 8.0 * u2 * u2 - 3.0 * u2 * u2 * u,
            1.0 - 18.0 * u2 + 32.0 * u2 * u - 15.0 * u2 * u2,
            -36.0 * u + 96.0 * u2 - 60.0 * u2 * u)


def ramp(s: float, duration: float) -> Tuple[float, float, float]:
    """Return the smooth start's path time sigma(s) and its two derivatives (PathClock)."""
    if s <= 0.0:
        return 0.0, 0.0, 0.0
    if s >= duration:
        return s - 0.5 * duration, 1.0, 0.0
    k = math.pi / duration
    return (0.5 * s - 0.5 * math.sin(k * s) / k, 0.5 * (1.0 - math.cos(k * s)),
            0.5 * k * math.sin(k * s))


def approach_duration(distance: float, v0_norm: float, speed: float, joint_gain: float,
                      max_joint_velocity: float, max_joint_acceleration: float,
                      h: float) -> float:
    """Return the approach's length T_a, s.

    The quintic's peak speed is 1.875 d / T_a, its peak acceleration 5.77 d / T_a^2 (plus
    4 |v0| / T_a from the arm's start velocity); ``joint_gain`` is max_j |(J^+ u)_j| for the
    unit direction u (rad per m), times APPROACH_MARGIN for the joints.  T_a is the shortest
    that keeps the Cartesian speed within ``speed`` and the planned joint speed and
    acceleration within their limits; at least MIN_APPROACH_TICKS periods.
    """
    g = joint_gain * APPROACH_MARGIN
    d = distance
    return max(MIN_JERK_PEAK_SPEED * d / speed,
               MIN_JERK_PEAK_SPEED * d * g / max_joint_velocity,
               math.sqrt(MIN_JERK_PEAK_ACCEL * d * g / max_joint_acceleration),
               BLEND_PEAK_ACCEL * v0_norm * g / max_joint_acceleration,
               MIN_APPROACH_TICKS * h)


class Approach(Path):
    """x_d of a start away from the path: to p(tau0) in ``duration``, then the path.

    For tau in [0, T_a], u = tau / T_a: x_d = x0 + v0 T_a h(u) + (p(tau0) - x0) S(u), S the
    min-jerk profile and h the quintic with h'(0) = 1 that vanishes with h', h'' at both
    ends: x_d starts at the arm's position and velocity with zero acceleration, and stops at
    p(tau0).  Afterwards x_d = p(tau0 + sigma(tau - T_a)), sigma the smooth start of
    ``ramp_duration`` (PathClock's ramp): the path from rest.  The clock that drives it has
    no ramp of its own.  :meth:`cycle` is the path's own time and its rate, which Eq. (27)
    uses: 0 rate, so no null-space return, during the approach.
    """

    def __init__(self, path: Path, x0: Sequence[float], v0: Sequence[float], tau0: float,
                 duration: float, ramp_duration: float):
        if not (duration > 0 and math.isfinite(duration)):
            raise PathError(f'approach duration must be > 0, got {duration}')
        self.inner = path
        self.x0 = tuple(float(v) for v in x0)
        self.v0 = tuple(float(v) for v in v0)
        self.tau0 = float(tau0)
        self.duration = float(duration)
        self.ramp_duration = float(ramp_duration)
        self.target = tuple(path.position(self.tau0))
        self.start = 'center'

    @property
    def period(self) -> float:
        """Return the path's period (Eq. 27 runs on it after the approach)."""
        return self.inner.period

    @property
    def length(self) -> float:
        """Distance from the start to the path's first point, m."""
        return math.dist(self.x0, self.target)

    def cycle(self, tau: float) -> Tuple[float, float]:
        """Return the path's own time at ``tau`` and its rate d/dtau."""
        s, ds, _ = ramp(tau - self.duration, self.ramp_duration) \
            if self.ramp_duration > 0.0 else (max(tau - self.duration, 0.0),
                                              1.0 if tau > self.duration else 0.0, 0.0)
        return self.tau0 + s, ds

    def position(self, tau: float) -> Vec:
        """Return x_d alone."""
        return self.evaluate(tau)[0]

    def evaluate(self, tau: float) -> Tuple[Vec, Vec, Vec]:
        """Return x_d and its first two derivatives in tau."""
        Ta = self.duration
        if tau < Ta:
            u = max(tau, 0.0) / Ta
            S, dS, ddS = min_jerk(u)
            H, dH, ddH = _blend(u)
            p, v, a = [], [], []
            for x0, v0, x1 in zip(self.x0, self.v0, self.target):
                d = x1 - x0
                p.append(x0 + v0 * Ta * H + d * S)
                v.append(v0 * dH + d * dS / Ta)
                a.append(v0 * ddH / Ta + d * ddS / (Ta * Ta))
            return tuple(p), tuple(v), tuple(a)
        if self.ramp_duration > 0.0:
            s, ds, dds = ramp(tau - Ta, self.ramp_duration)
        else:
            s, ds, dds = tau - Ta, 1.0, 0.0
        p, dp, ddp = self.inner.evaluate(self.tau0 + s)
        return (tuple(p), tuple(d * ds for d in dp),
                tuple(dd * ds * ds + d * dds for d, dd in zip(dp, ddp)))


class PoseReference(Path):
    """x_d from a streamed target (``reference: pose``): a limited second-order filter.

    x_d'' = clip_amax(wn^2 (target - x_d) - 2 wn x_d'), x_d' clipped to ``max_speed`` (both
    by norm, direction kept), wn = 2 ``max_accel`` / ``max_speed``: critically damped below
    the limits, so a jump of the target becomes a smooth motion that does not overshoot,
    at most ``max_speed`` fast and ``max_accel`` sharp. Its time is the law's clock since
    the start (a PathClock without ramp, tau = t - t0). The filter is integrated in steps of
    ``substep`` (semi-implicit Euler) as far as the law asks (it looks one period ahead);
    earlier times are read back from the states kept (cubic Hermite between them). A new
    target acts from the newest state on; without one, x_d stays at the last. Before the
    first target x_d holds the arm where the last restart found it (the velocity it had
    brought to rest): no target is made up.
    There is no period: Eq. (27) is replaced by the constant gain ``k_null``.
    """

    periodic = False
    HISTORY = 512        # states kept (substep apart) for reading back

    def __init__(self, m: int, max_speed: float, max_accel: float, substep: float = 5e-4):
        if not (max_speed > 0 and max_accel > 0 and substep > 0):
            raise PathError('reference_max_speed, reference_max_accel must be > 0')
        self.m = m
        self.max_speed, self.max_accel = float(max_speed), float(max_accel)
        self.wn = 2.0 * self.max_accel / self.max_speed
        self.substep = float(substep)
        self.start = 'center'
        #: the newest target taken (``set_target``); None until the first
        self.target: Optional[Tuple[float, ...]] = None
        self.restart((0.0,) * m, (0.0,) * m)

    @property
    def period(self) -> float:
        """No period (Eq. 27 does not apply): infinite."""
        return math.inf

    def set_limits(self, max_speed: float, max_accel: float) -> None:
        """Change the limits (live parameters) from the newest state on."""
        self.max_speed, self.max_accel = float(max_speed), float(max_accel)
        self.wn = 2.0 * self.max_accel / self.max_speed

    def restart(self, x0: Sequence[float], v0: Sequence[float], t0: float = 0.0) -> None:
        """Start at tau = 0 from the arm's position and velocity; the target stays.

        Without a target yet, x_d comes to rest near x0 and holds there: ``target`` stays
        None (a first target is judged against the arm, not against a made-up point).
        ``t0`` (the law's clock at tau = 0) is not needed: the filter runs on tau alone.
        """
        x0 = tuple(float(v) for v in x0)
        v = np.array(v0, dtype=float)
        speed = float(np.linalg.norm(v))
        if speed > self.max_speed:
            v *= self.max_speed / speed
        self._hist = collections.deque(maxlen=self.HISTORY)
        self._hold = np.array(x0)
        self._hist.append((0.0, np.array(x0), v, np.zeros(self.m)))

    def set_target(self, x: Sequence[float]) -> None:
        """Move towards ``x`` from the newest state on."""
        self.target = tuple(float(v) for v in x)

    @property
    def newest(self) -> Tuple[float, Tuple[float, ...]]:
        """The newest state's (tau, position)."""
        t, p, _, _ = self._hist[-1]
        return t, tuple(p.tolist())

    def _accel(self, p, v):
        goal = self._hold if self.target is None else np.asarray(self.target)
        a = self.wn * self.wn * (goal - p) - 2.0 * self.wn * v
        n = float(np.linalg.norm(a))
        return a * (self.max_accel / n) if n > self.max_accel else a

    def _advance(self, tau: float) -> None:
        t, p, v, _ = self._hist[-1]
        dt = self.substep
        while t < tau - 1e-12:
            step = min(dt, tau - t) if tau - t < dt else dt
            a = self._accel(p, v)
            v = v + a * step
            s = float(np.linalg.norm(v))
            if s > self.max_speed:
                v = v * (self.max_speed / s)
            p = p + v * step
            t = t + step
            self._hist.append((t, p, v, self._accel(p, v)))

    def evaluate(self, tau: float) -> Tuple[Vec, Vec, Vec]:
        """Return x_d, x_d', x_d'' at tau (integrating on, or read back)."""
        if tau >= self._hist[-1][0]:
            self._advance(tau)
            _, p, v, a = self._hist[-1]
            return tuple(p.tolist()), tuple(v.tolist()), tuple(a.tolist())
        hist = self._hist
        if tau <= hist[0][0]:
            _, p, v, a = hist[0]
            return tuple(p.tolist()), tuple(v.tolist()), tuple(a.tolist())
        times = [s[0] for s in hist]
        k = bisect.bisect_right(times, tau) - 1
        t0, p0, v0, a0 = hist[k]
        t1, p1, v1, a1 = hist[k + 1]
        dt = t1 - t0
        u = (tau - t0) / dt
        h00, h10, h01, h11 = (2 * u ** 3 - 3 * u ** 2 + 1, u ** 3 - 2 * u ** 2 + u,
                              -2 * u ** 3 + 3 * u ** 2, u ** 3 - u ** 2)
        p = h00 * p0 + h10 * dt * v0 + h01 * p1 + h11 * dt * v1
        v = v0 + (v1 - v0) * u
        a = a0 + (a1 - a0) * u
        return tuple(p.tolist()), tuple(v.tolist()), tuple(a.tolist())

    def position(self, tau: float) -> Vec:
        """Return x_d alone."""
        return self.evaluate(tau)[0]

    def nearest(self, x: Sequence[float], tau0: float) -> float:
        """Return 0: a streamed reference restarts at the arm (``restart``), time 0."""
        return 0.0
