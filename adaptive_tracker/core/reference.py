"""References other than a fixed periodic path: the approach, a pose target, a trajectory.

* :class:`Approach` (issue 11): when tracking starts away from the reference's first
  point, x_d first moves there along a quintic from the arm's position and velocity (a
  straight line when the arm is at rest), then follows the path from its first point with
  the smooth start.  Its length is set by :func:`approach_duration` from ``approach_speed``
  and the joint limits.

All of it is ROS-free; the law (core/law.py) builds the approach when it primes.
"""

import math
from typing import Sequence, Tuple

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
