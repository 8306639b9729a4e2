"""Reference paths p(tau) with analytic derivatives (Sec. 4), and the path-time clock.

A path is a function of its own path time tau; ``PathClock`` maps the controller's clock t
to tau (with the smooth-start ramp), so x_d(t) = p(tau(t)).  The law, the numpy oracle and
the batch simulator all take tau(t) from ``PathClock``.
"""

from abc import ABC, abstractmethod
from dataclasses import dataclass
import math
from typing import Sequence, Tuple

Vec = Tuple[float, ...]

# Path.nearest searches tau0 + T [NEAREST_FROM, NEAREST_TO]: a stop is met a little after
# the arm's last commanded point, and it may have coasted on for up to a quarter period.
NEAREST_FROM, NEAREST_TO = -0.125, 0.25
NEAREST_GRID = 64           # grid points per period: spacing T/64, well inside Newton's basin
NEAREST_NEWTON_STEPS = 3    # from the grid's best point, three steps reach rounding


class PathError(ValueError):
    """A path name or constant is not acceptable."""


class Path(ABC):
    """A periodic reference p(tau) in task space: the interface the law uses."""

    @property
    @abstractmethod
    def period(self) -> float:
        """Return T, the period of the cyclic motion (Eq. 27)."""

    @abstractmethod
    def position(self, tau: float) -> Vec:
        """Return p(tau) alone (the law's hot path needs no derivatives)."""

    @abstractmethod
    def evaluate(self, tau: float) -> Tuple[Vec, Vec, Vec]:
        """Return p(tau), dp/dtau, d2p/dtau2."""

    def nearest(self, x: Sequence[float], tau0: float) -> float:
        """Return tau near tau0 (see NEAREST_FROM, NEAREST_TO) minimising |p(tau) - x|.

        A grid, then Newton's method on f(tau) = (p(tau) - x) . p'(tau), kept in the window.
        """
        T = self.period
        count = int(round((NEAREST_TO - NEAREST_FROM) * NEAREST_GRID)) + 1
        grid = [tau0 + T * (NEAREST_FROM + k / NEAREST_GRID) for k in range(count)]
        tau = min(grid, key=lambda v: math.dist(self.position(v), x))
        for _ in range(NEAREST_NEWTON_STEPS):
            pos, d1, d2 = self.evaluate(tau)
            off = [a - b for a, b in zip(pos, x)]
            f = sum(a * b for a, b in zip(off, d1))
            df = sum(a * a for a in d1) + sum(a * b for a, b in zip(off, d2))
            if df <= 0.0:
                break
            tau = min(max(tau - f / df, grid[0]), grid[-1])
        return tau


@dataclass(frozen=True)
class PlanarPath(Path):
    """The paper's periodic planar paths of path time tau, with period T = 2 pi / omega.

    ``circle``:   p = c + R (cos w tau, sin w tau)              (Sec. 4.2: c = (0.4, 0.3), R = 0.2)
    ``cardioid``: p = c + R (2 sin w tau - sin 2 w tau, 2 cos w tau - cos 2 w tau)
                                                                (Sec. 4.4: c = (0.6, 0.2), R = 0.1)
    with w = omega = 2 rad/s in the paper, so T = pi s.
    """

    name: str
    center: Vec
    size: float
    omega: float

    def __post_init__(self):
        if self.name not in ('circle', 'cardioid'):
            raise PathError(f'unknown path {self.name!r}; known: circle, cardioid')
        vals = (*self.center, self.size, self.omega)
        if len(self.center) != 2 or not all(math.isfinite(v) for v in vals):
            raise PathError(f'path constants must be finite, centre of 2: {vals}')
        if self.size <= 0 or self.omega <= 0:
            raise PathError(f'path size and omega must be > 0, got {self.size}, {self.omega}')

    @property
    def period(self) -> float:
        """Return T, the period of the cyclic motion (Eq. 27)."""
        return 2.0 * math.pi / self.omega

    def position(self, tau: float) -> Vec:
        """Return p(tau) alone."""
        w, r = self.omega, self.size
        cx, cy = self.center
        if self.name == 'circle':
            return cx + r * math.cos(w * tau), cy + r * math.sin(w * tau)
        return (cx + r * (2 * math.sin(w * tau) - math.sin(2 * w * tau)),
                cy + r * (2 * math.cos(w * tau) - math.cos(2 * w * tau)))

    def evaluate(self, tau: float) -> Tuple[Vec, Vec, Vec]:
        """Return p(tau), dp/dtau, d2p/dtau2."""
        w, r = self.omega, self.size
        c1, s1 = math.cos(w * tau), math.sin(w * tau)
        cx, cy = self.center
        if self.name == 'circle':
            return ((cx + r * c1, cy + r * s1), (-r * w * s1, r * w * c1),
                    (-r * w * w * c1, -r * w * w * s1))
        c2, s2 = math.cos(2 * w * tau), math.sin(2 * w * tau)
        return ((cx + r * (2 * s1 - s2), cy + r * (2 * c1 - c2)),
                (r * w * (2 * c1 - 2 * c2), r * w * (-2 * s1 + 2 * s2)),
                (r * w * w * (-2 * s1 + 4 * s2), r * w * w * (-2 * c1 + 4 * c2)))


@dataclass(frozen=True)
class TiltedCircle(Path):
    """A circle in 3-D: the paper's circle laid in a plane tilted by ``tilt`` about the y axis.

    p = c + R (cos w tau u + sin w tau v), u = (cos tilt, 0, sin tilt), v = (0, 1, 0):
    tilt = 0 is a horizontal circle, tilt = pi/2 one in the y-z plane.  p(0) = c + R u.
    """

    center: Vec
    radius: float
    omega: float
    tilt: float = 0.0

    def __post_init__(self):
        vals = (*self.center, self.radius, self.omega, self.tilt)
        if len(self.center) != 3 or not all(math.isfinite(v) for v in vals):
            raise PathError(f'path constants must be finite, centre of 3: {vals}')
        if self.radius <= 0 or self.omega <= 0:
            raise PathError(f'radius and omega must be > 0, got {self.radius}, {self.omega}')

    @classmethod
    def through(cls, start: Sequence[float], radius: float, omega: float,
                tilt: float = 0.0) -> 'TiltedCircle':
        """Return the circle whose p(0) is ``start``."""
        u = (math.cos(tilt), 0.0, math.sin(tilt))
        return cls(tuple(float(s - radius * ui) for s, ui in zip(start, u)), float(radius),
                   float(omega), float(tilt))

    @property
    def period(self) -> float:
        """Return T, the period of the cyclic motion (Eq. 27)."""
        return 2.0 * math.pi / self.omega

    def position(self, tau: float) -> Vec:
        """Return p(tau) alone."""
        return self.evaluate(tau)[0]

    def evaluate(self, tau: float) -> Tuple[Vec, Vec, Vec]:
        """Return p(tau), dp/dtau, d2p/dtau2."""
        w, r = self.omega, self.radius
        c, s = math.cos(w * tau), math.sin(w * tau)
        ct, st = math.cos(self.tilt), math.sin(self.tilt)
        cx, cy, cz = self.center
        return ((cx + r * c * ct, cy + r * s, cz + r * c * st),
                (-r * w * s * ct, r * w * c, -r * w * s * st),
                (-r * w * w * c * ct, -r * w * w * s, -r * w * w * c * st))


PAPER_PATHS = {
    'circle': dict(center=(0.4, 0.3), size=0.2, omega=2.0),
    'cardioid': dict(center=(0.6, 0.2), size=0.1, omega=2.0),
}


def make_path(name: str, center=None, size=None, omega=None) -> PlanarPath:
    """Return the named paper path; constants not given take the paper's values."""
    if name not in PAPER_PATHS:
        raise PathError(f'unknown path {name!r}; known: {", ".join(PAPER_PATHS)}')
    d = PAPER_PATHS[name]
    return PlanarPath(name, tuple(d['center'] if center is None else center),
                      float(d['size'] if size is None else size),
                      float(d['omega'] if omega is None else omega))


class PathClock:
    """Path time tau(t) on the controller's clock t, and x_d(t) = p(tau(t)).

    Started at (t0, tau0) by ``restart``; with the smooth start of duration D > 0,
    d tau/dt = (1 - cos(pi (t - t0) / D)) / 2 rises from 0 to 1 over D (zero speed and zero
    acceleration at t0), then stays 1, so tau = tau0 + (t - t0) - D/2 after the ramp.
    D = 0: no ramp, tau = tau0 + (t - t0).  Before t0 the path waits at tau0.
    """

    __slots__ = ('path', 'duration', 't0', 'tau0', '_last')

    def __init__(self, path: Path, duration: float = 0.0):
        self.path = path
        self.duration = float(duration)
        self.t0 = self.tau0 = 0.0
        self._last = (math.nan, None)     # (tau, p(tau)) of the last position()

    def restart(self, t0: float, tau0: float) -> None:
        """Start the ramp again at clock time t0, from path time tau0."""
        self.t0, self.tau0 = t0, tau0

    def shift(self, offset: float) -> None:
        """Move the start by ``offset`` (the caller's clock jumped by it)."""
        self.t0 += offset

    def tau(self, t: float) -> float:
        """Return the path time at clock time t."""
        elapsed = t - self.t0
        if elapsed < 0.0:
            elapsed = 0.0
        D = self.duration
        if elapsed >= D:
            return (elapsed - 0.5 * D) + self.tau0
        k = math.pi / D
        return (0.5 * elapsed - 0.5 * math.sin(k * elapsed) / k) + self.tau0

    def rates(self, t: float) -> Tuple[float, float, float]:
        """Return tau, d tau/dt, d2 tau/dt2 at clock time t."""
        elapsed = max(t - self.t0, 0.0)
        D = self.duration
        if elapsed >= D:
            return self.tau(t), 1.0, 0.0
        k = math.pi / D
        return self.tau(t), 0.5 * (1.0 - math.cos(k * elapsed)), 0.5 * k * math.sin(k * elapsed)

    def position(self, t: float) -> Tuple[float, Vec]:
        """Return (tau, x_d) at clock time t; p of the last tau is reused (ticks repeat it)."""
        tau = self.tau(t)
        last = self._last
        if last[0] != tau:
            last = self._last = (tau, self.path.position(tau))
        return last

    def evaluate(self, t: float) -> Tuple[float, Vec, Vec, Vec]:
        """Return tau, x_d, x_dot_d, x_ddot_d at clock time t (chain rule through tau(t))."""
        tau, td, tdd = self.rates(t)
        p, dp, ddp = self.path.evaluate(tau)
        return (tau, p, tuple(d * td for d in dp),
                tuple(dd * td * td + d * tdd for d, dd in zip(dp, ddp)))


def ramp_peak_acceleration(duration: float) -> float:
    """Return the largest d2tau/dt2 of the smooth-start ramp: pi / (2 D), at D / 2 (0 if none).

    d2tau/dt2 = (pi / (2 D)) sin(pi t / D) on [0, D] (:meth:`PathClock.rates`); with
    dtau/dt <= 1, a reference q_dot = u(tau) dtau/dt accelerates at most by
    max|u| pi / (2 D) + max|du/dtau|.
    """
    return 0.5 * math.pi / duration if duration > 0.0 else 0.0
