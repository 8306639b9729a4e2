"""Reference paths with analytic x_d, x_d', x_d'' (Sec. 4), and the path-time ramp."""

from dataclasses import dataclass
import math
from typing import Tuple

Vec = Tuple[float, float]


class PathError(ValueError):
    """A path name or constant is not acceptable."""


@dataclass(frozen=True)
class Path:
    """A periodic planar path p(s) of path time s, with period T = 2 pi / omega.

    ``circle``:   p = c + R (cos ws, sin ws)                  (Sec. 4.2: c = (0.4, 0.3), R = 0.2)
    ``cardioid``: p = c + R (2 sin ws - sin 2ws, 2 cos ws - cos 2ws)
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

    def position(self, s: float) -> Vec:
        """Return p(s) alone (the law's hot path needs no derivatives)."""
        w, r = self.omega, self.size
        cx, cy = self.center
        if self.name == 'circle':
            return cx + r * math.cos(w * s), cy + r * math.sin(w * s)
        return (cx + r * (2 * math.sin(w * s) - math.sin(2 * w * s)),
                cy + r * (2 * math.cos(w * s) - math.cos(2 * w * s)))

    def nearest(self, x, s0: float) -> float:
        """Return s in [s0 - T/8, s0 + T/4] minimising |p(s) - x| (grid, then Newton)."""
        T = self.period
        grid = [s0 + T * (k / 64.0 - 0.125) for k in range(25)]
        s = min(grid, key=lambda v: math.dist(self.position(v), x))
        for _ in range(3):                 # Newton on f(s) = (p(s) - x) . p'(s)
            pos, d1, d2 = self.evaluate(s)
            r = [a - b for a, b in zip(pos, x)]
            f = sum(a * b for a, b in zip(r, d1))
            df = sum(a * a for a in d1) + sum(a * b for a, b in zip(r, d2))
            if df <= 0.0:
                break
            s = min(max(s - f / df, grid[0]), grid[-1])
        return s

    def evaluate(self, s: float) -> Tuple[Vec, Vec, Vec]:
        """Return p(s), dp/ds, d2p/ds2."""
        w, r = self.omega, self.size
        c1, s1 = math.cos(w * s), math.sin(w * s)
        cx, cy = self.center
        if self.name == 'circle':
            return ((cx + r * c1, cy + r * s1), (-r * w * s1, r * w * c1),
                    (-r * w * w * c1, -r * w * w * s1))
        c2, s2 = math.cos(2 * w * s), math.sin(2 * w * s)
        return ((cx + r * (2 * s1 - s2), cy + r * (2 * c1 - c2)),
                (r * w * (2 * c1 - 2 * c2), r * w * (-2 * s1 + 2 * s2)),
                (r * w * w * (-2 * s1 + 4 * s2), r * w * w * (-2 * c1 + 4 * c2)))


PAPER_PATHS = {
    'circle': dict(center=(0.4, 0.3), size=0.2, omega=2.0),
    'cardioid': dict(center=(0.6, 0.2), size=0.1, omega=2.0),
}


def make_path(name: str, center=None, size=None, omega=None) -> Path:
    """Return the named path; constants not given take the paper's values."""
    if name not in PAPER_PATHS:
        raise PathError(f'unknown path {name!r}; known: {", ".join(PAPER_PATHS)}')
    d = PAPER_PATHS[name]
    return Path(name, tuple(d['center'] if center is None else center),
                float(d['size'] if size is None else size),
                float(d['omega'] if omega is None else omega))


def ramp(tau: float, duration: float) -> Tuple[float, float, float]:
    """Smooth start: path time s(tau), ds/dtau, d2s/dtau2 for tau >= 0 since the start.

    ds/dtau = (1 - cos(pi tau / D)) / 2 rises from 0 to 1 over D (zero speed and
    zero acceleration at tau = 0), then stays 1; so s = tau - D/2 after the ramp.
    ``duration`` <= 0 means no ramp: s = tau.
    """
    if duration <= 0.0 or tau >= duration:
        return (tau - 0.5 * duration if duration > 0.0 else tau), 1.0, 0.0
    k = math.pi / duration
    return 0.5 * tau - 0.5 * math.sin(k * tau) / k, 0.5 * (1.0 - math.cos(k * tau)), \
        0.5 * k * math.sin(k * tau)


def ramp_peak_acceleration(duration: float) -> float:
    """Return the largest d2s/dtau2 of :func:`ramp`: pi / (2 D), at tau = D / 2 (0 if no ramp).

    d2s/dtau2 = (pi / (2 D)) sin(pi tau / D) on [0, D]; with ds/dtau <= 1, a reference
    q_dot = u(s) ds/dtau accelerates at most by max|u| pi / (2 D) + max|du/ds|.
    """
    return 0.5 * math.pi / duration if duration > 0.0 else 0.0
