"""Reference paths p(tau) with analytic derivatives (Sec. 4), and the path-time clock.

A path is a function of its own path time tau; ``PathClock`` maps the controller's clock t
to tau (with the smooth-start ramp), so x_d(t) = p(tau(t)).  The law, the numpy oracle and
the batch simulator all take tau(t) from ``PathClock``.
"""

from abc import ABC, abstractmethod
import bisect
from dataclasses import dataclass, replace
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

    #: False for a streamed reference (core/reference.PoseReference): no period, Eq. (27)
    #: is replaced by the constant null-space gain k_null.
    periodic = True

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

    def cycle(self, tau: float) -> Tuple[float, float]:
        """Return the periodic path's own time at ``tau`` and its rate (Eq. 27 runs on it).

        A path is its own clock: (tau, 1). The approach (core/reference.Approach) is not.
        """
        return tau, 1.0

    def anchor(self, x0: Sequence[float]) -> 'Path':
        """Return the path to follow when the arm starts at ``x0``.

        Itself, unless its start is the arm's current position (:attr:`PlanePath.start`).
        """
        return self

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


#: The shapes of :class:`PlanePath`, and where a path may be anchored.
PATH_SHAPES = ('circle', 'cardioid', 'figure_eight', 'ellipse', 'lissajous')
#: Every path name of ``path`` (the plane shapes and the spline through ``path_waypoints``).
PATH_NAMES = PATH_SHAPES + ('waypoints',)
PATH_STARTS = ('center', 'current')


def plane_axes(rpy: Sequence[float], m: int = 3) -> Tuple[Vec, Vec]:
    """Return the in-plane unit vectors (u1, u2) of the x-y plane turned by ``rpy``.

    ``rpy`` = (roll, pitch, yaw) in rad, the URDF/ROS convention: R = Rz(yaw) Ry(pitch)
    Rx(roll), i.e. the plane is turned by roll about the fixed x axis, then by pitch about
    the fixed y axis, then by yaw about the fixed z axis; u1 = R e_x, u2 = R e_y.  The
    scenario's plane (30 deg about x, then 20 deg about z) is rpy = (pi/6, 0, pi/9).
    For a planar arm (``m`` = 2) only yaw can keep the plane: roll and pitch must be 0, and
    u1, u2 are (cos yaw, sin yaw), (-sin yaw, cos yaw).
    """
    if len(rpy) != 3 or not all(math.isfinite(v) for v in rpy):
        raise PathError(f'path_plane_rpy must be 3 finite angles (roll, pitch, yaw), got '
                        f'{list(rpy)}')
    r, p, y = (float(v) for v in rpy)
    cy, sy = math.cos(y), math.sin(y)
    if m == 2:
        if r != 0.0 or p != 0.0:
            raise PathError("a planar arm's path stays in the x-y plane: path_plane_rpy must "
                            f'be (0, 0, yaw), got {[r, p, y]}')
        return (cy, sy), (-sy, cy)
    if m != 3:
        raise PathError(f'a path lies in a task space of 2 or 3 coordinates, not {m}')
    cr, sr, cp, sp = math.cos(r), math.sin(r), math.cos(p), math.sin(p)
    return ((cy * cp, sy * cp, -sp),
            (cy * sp * sr - sy * cr, sy * sp * sr + cy * cr, cp * sr))


@dataclass(frozen=True)
class PlanePath(Path):
    """The periodic paths of path time tau in a plane, with period T = 2 pi / omega.

    p = c + a(tau) u1 + b(tau) u2, (u1, u2) = :func:`plane_axes` (``rpy``), c = ``center``
    (2 entries for a planar arm, 3 for a spatial one), w = omega, R = ``size``:

    ``circle``:       (a, b) = R (cos w tau, sin w tau)          (Sec. 4.2: c = (0.4, 0.3),
                                                                  R = 0.2)
    ``cardioid``:     (a, b) = R (2 sin w tau - sin 2 w tau, 2 cos w tau - cos 2 w tau)
                                                                 (Sec. 4.4: c = (0.6, 0.2),
                                                                  R = 0.1)
    ``figure_eight``: (a, b) = R (sin w tau, sin(2 w tau) / 2)   (Gerono's lemniscate)
    ``ellipse``:      (a, b) = (R cos w tau, R2 sin w tau)        (R2 = ``size2``)
    ``lissajous``:    (a, b) = (R sin(p w tau + phi), R2 sin(q w tau))
                      (p, q = ``ratio``, coprime positive integers; phi = ``phase``)

    with w = omega = 2 rad/s in the paper, so T = pi s.  rpy = 0 gives the paper's x-y
    paths exactly.  ``start='current'``: the path begins where the arm is when the law
    starts (``anchor``); ``center`` is then a placeholder until then.
    """

    name: str
    center: Vec
    size: float
    omega: float
    rpy: Vec = (0.0, 0.0, 0.0)
    start: str = 'center'
    size2: float = 0.1
    ratio: Tuple[int, int] = (3, 2)
    phase: float = 0.0

    def __post_init__(self):
        if self.name not in PATH_SHAPES:
            raise PathError(f'unknown path {self.name!r}; known: {", ".join(PATH_SHAPES)}')
        if self.start not in PATH_STARTS:
            raise PathError(f'path_start must be one of {", ".join(PATH_STARTS)}, got '
                            f'{self.start!r}')
        vals = (*self.center, self.size, self.omega)
        if len(self.center) not in (2, 3) or not all(math.isfinite(v) for v in vals):
            raise PathError(f'path constants must be finite, centre of 2 or 3: {vals}')
        if self.size <= 0 or self.omega <= 0:
            raise PathError(f'path size and omega must be > 0, got {self.size}, {self.omega}')
        if self.name in ('ellipse', 'lissajous'):
            if not (math.isfinite(self.size2) and self.size2 > 0):
                raise PathError(f'path_size2 (the second radius of the {self.name}) must be '
                                f'> 0, got {self.size2}')
            if not math.isfinite(self.phase):
                raise PathError(f'path_phase must be finite, got {self.phase}')
        if self.name == 'lissajous':
            ratio = tuple(self.ratio)
            if (len(ratio) != 2 or not all(float(v).is_integer() and v >= 1 for v in ratio)
                    or math.gcd(int(ratio[0]), int(ratio[1])) != 1):
                raise PathError('path_ratio must be two coprime positive integers (p, q), '
                                f'got {list(ratio)}: the lissajous closes after one period '
                                'only then')
            object.__setattr__(self, 'ratio', (int(ratio[0]), int(ratio[1])))
        u1, u2 = plane_axes(self.rpy, len(self.center))
        object.__setattr__(self, '_u', (u1, u2))

    @property
    def period(self) -> float:
        """Return T, the period of the cyclic motion (Eq. 27)."""
        return 2.0 * math.pi / self.omega

    @property
    def axes(self) -> Tuple[Vec, Vec]:
        """Return the in-plane unit vectors (u1, u2)."""
        return self._u

    def _shape(self, tau: float) -> Tuple[float, float]:
        w, r = self.omega, self.size
        if self.name in ('ellipse', 'lissajous'):
            return self._ab(tau)[0]
        if self.name == 'circle':
            return r * math.cos(w * tau), r * math.sin(w * tau)
        if self.name == 'cardioid':
            return (r * (2 * math.sin(w * tau) - math.sin(2 * w * tau)),
                    r * (2 * math.cos(w * tau) - math.cos(2 * w * tau)))
        return r * math.sin(w * tau), 0.5 * r * math.sin(2 * w * tau)

    def position(self, tau: float) -> Vec:
        """Return p(tau) alone."""
        a, b = self._shape(tau)
        u1, u2 = self._u
        return tuple(c + a * e1 + b * e2 for c, e1, e2 in zip(self.center, u1, u2))

    def evaluate(self, tau: float) -> Tuple[Vec, Vec, Vec]:
        """Return p(tau), dp/dtau, d2p/dtau2."""
        w, r = self.omega, self.size
        c1, s1 = math.cos(w * tau), math.sin(w * tau)
        c2, s2 = math.cos(2 * w * tau), math.sin(2 * w * tau)
        if self.name in ('ellipse', 'lissajous'):
            ab = self._ab(tau)
        elif self.name == 'circle':
            ab = ((r * c1, r * s1), (-r * w * s1, r * w * c1),
                  (-r * w * w * c1, -r * w * w * s1))
        elif self.name == 'cardioid':
            ab = ((r * (2 * s1 - s2), r * (2 * c1 - c2)),
                  (r * w * (2 * c1 - 2 * c2), r * w * (-2 * s1 + 2 * s2)),
                  (r * w * w * (-2 * s1 + 4 * s2), r * w * w * (-2 * c1 + 4 * c2)))
        else:
            ab = ((r * s1, 0.5 * r * s2), (r * w * c1, r * w * c2),
                  (-r * w * w * s1, -2 * r * w * w * s2))
        u1, u2 = self._u
        zero = (0.0,) * len(self.center)
        return tuple(tuple(c + a * e1 + b * e2 for c, e1, e2 in zip(base, u1, u2))
                     for base, (a, b) in zip((self.center, zero, zero), ab))

    def _ab(self, tau: float):
        """In-plane (a, b) of the ellipse or lissajous and their first two derivatives."""
        w, r, r2 = self.omega, self.size, self.size2
        if self.name == 'ellipse':
            c, s = math.cos(w * tau), math.sin(w * tau)
            return ((r * c, r2 * s), (-r * w * s, r2 * w * c),
                    (-r * w * w * c, -r2 * w * w * s))
        p, q = self.ratio
        wa, wb = p * w, q * w
        ca, sa = math.cos(wa * tau + self.phase), math.sin(wa * tau + self.phase)
        cb, sb = math.cos(wb * tau), math.sin(wb * tau)
        return ((r * sa, r2 * sb), (r * wa * ca, r2 * wb * cb),
                (-r * wa * wa * sa, -r2 * wb * wb * sb))

    def anchor(self, x0: Sequence[float]) -> 'PlanePath':
        """Return this path begun at ``x0`` if its start is ``current``, else itself.

        The anchored path has p(0) = x0: centre x0 - (a(0) u1 + b(0) u2) (the circle:
        x0 - R u1; the figure eight: x0).
        """
        if self.start != 'current':
            return self
        if len(x0) != len(self.center) or not all(math.isfinite(v) for v in x0):
            raise PathError(f'the start position must be {len(self.center)} finite numbers, '
                            f'got {list(x0)}')
        a, b = self._shape(0.0)
        u1, u2 = self._u
        center = tuple(float(x) - (a * e1 + b * e2) for x, e1, e2 in zip(x0, u1, u2))
        return replace(self, center=center, start='center')


#: The paper's planar path classes were one; the name stays for callers.
PlanarPath = PlanePath


@dataclass(frozen=True)
class WaypointPath(Path):
    """A cubic spline through in-plane waypoints, of path time tau, ``duration`` long.

    p = c + a(tau) u1 + b(tau) u2 as for :class:`PlanePath`; (a_i, b_i) = ``points`` are the
    waypoints relative to ``center``. The knots are spaced by chord length over
    ``duration`` (the same mean speed on every segment). ``closed``: a periodic C2 spline
    through the points and back to the first, period ``duration``. Open: a clamped C2
    spline (zero velocity at both ends) from the first point to the last; after
    ``duration`` the path holds the last point (before 0 the first), and ``period`` is the
    duration (Eq. 27 then pulls the joints home in the null space while it holds).
    Derivatives are the spline's own (exact), from the knots' second derivatives M_i.
    """

    center: Vec
    points: Tuple[Tuple[float, float], ...]
    duration: float
    closed: bool = True
    rpy: Vec = (0.0, 0.0, 0.0)
    start: str = 'center'

    def __post_init__(self):
        if self.start not in PATH_STARTS:
            raise PathError(f'path_start must be one of {", ".join(PATH_STARTS)}, got '
                            f'{self.start!r}')
        pts = tuple((float(a), float(b)) for a, b in self.points)
        need = 3 if self.closed else 2
        if len(pts) < need:
            raise PathError(f'path_waypoints needs at least {need} points (2 numbers each, '
                            f'in-plane a, b) for a {"closed" if self.closed else "open"} '
                            f'spline, got {len(pts)}')
        vals = (*self.center, self.duration, *(v for pt in pts for v in pt))
        if len(self.center) not in (2, 3) or not all(math.isfinite(v) for v in vals):
            raise PathError(f'path constants must be finite, centre of 2 or 3: {vals}')
        if self.duration <= 0:
            raise PathError(f'path_duration must be > 0, got {self.duration}')
        loop = pts + (pts[0],) if self.closed else pts
        chords = [math.dist(p0, p1) for p0, p1 in zip(loop, loop[1:])]
        if min(chords) <= 1e-9:
            k = chords.index(min(chords))
            raise PathError(f'path_waypoints {k} and {(k + 1) % len(pts)} coincide: '
                            'consecutive waypoints must differ')
        total = sum(chords)
        knots = [0.0]
        for c in chords:
            knots.append(knots[-1] + self.duration * c / total)
        knots[-1] = self.duration
        object.__setattr__(self, 'points', pts)
        object.__setattr__(self, '_knots', tuple(knots))
        object.__setattr__(self, '_M', _spline_moments(loop, knots, self.closed))
        object.__setattr__(self, '_loop', loop)
        object.__setattr__(self, '_u', plane_axes(self.rpy, len(self.center)))

    @property
    def period(self) -> float:
        """Return the duration: the period of a closed spline, the length of an open one."""
        return self.duration

    def _ab(self, tau: float):
        T = self.duration
        if self.closed:
            tau = tau % T
        elif tau <= 0.0 or tau >= T:
            end = self._loop[0] if tau <= 0.0 else self._loop[-1]
            return end, (0.0, 0.0), (0.0, 0.0)
        knots = self._knots
        k = min(max(bisect.bisect_right(knots, tau) - 1, 0), len(knots) - 2)
        h = knots[k + 1] - knots[k]
        A, B = (knots[k + 1] - tau) / h, (tau - knots[k]) / h
        M0, M1 = self._M[k], self._M[k + 1]
        y0, y1 = self._loop[k], self._loop[k + 1]
        out = ([], [], [])
        for i in range(2):
            out[0].append(A * y0[i] + B * y1[i]
                          + ((A ** 3 - A) * M0[i] + (B ** 3 - B) * M1[i]) * h * h / 6.0)
            out[1].append((y1[i] - y0[i]) / h
                          + (-(3 * A * A - 1) * M0[i] + (3 * B * B - 1) * M1[i]) * h / 6.0)
            out[2].append(A * M0[i] + B * M1[i])
        return tuple(tuple(v) for v in out)

    def position(self, tau: float) -> Vec:
        """Return p(tau) alone."""
        return self.evaluate(tau)[0]

    def evaluate(self, tau: float) -> Tuple[Vec, Vec, Vec]:
        """Return p(tau), dp/dtau, d2p/dtau2 (the spline's exact derivatives)."""
        u1, u2 = self._u
        zero = (0.0,) * len(self.center)
        return tuple(tuple(c + a * e1 + b * e2 for c, e1, e2 in zip(base, u1, u2))
                     for base, (a, b) in zip((self.center, zero, zero), self._ab(tau)))

    def anchor(self, x0: Sequence[float]) -> 'WaypointPath':
        """Return this path begun at ``x0`` (its first waypoint there) if start is current."""
        if self.start != 'current':
            return self
        if len(x0) != len(self.center) or not all(math.isfinite(v) for v in x0):
            raise PathError(f'the start position must be {len(self.center)} finite numbers, '
                            f'got {list(x0)}')
        a, b = self.points[0]
        u1, u2 = self._u
        center = tuple(float(x) - (a * e1 + b * e2) for x, e1, e2 in zip(x0, u1, u2))
        return replace(self, center=center, start='center')


def _spline_moments(loop, knots, closed):
    """Second derivatives M_i at the knots of the C2 cubic spline through ``loop``.

    Closed: periodic (loop[-1] == loop[0], M_n = M_0). Open: clamped, zero end velocities.
    h_{i-1} M_{i-1} + 2 (h_{i-1} + h_i) M_i + h_i M_{i+1} = 6 (d_i - d_{i-1}), d_i the
    chord slopes; solved by numpy (a few dozen points at most).
    """
    import numpy as np
    y = np.array(loop, dtype=float)
    h = np.diff(np.array(knots, dtype=float))
    d = np.diff(y, axis=0) / h[:, None]
    n = len(h)                       # segments
    if closed:
        A, rhs = np.zeros((n, n)), np.zeros((n, 2))
        for i in range(n):           # the equation at knot i (i - 1 wraps)
            hp, hn = h[i - 1], h[i]
            A[i, (i - 1) % n] += hp
            A[i, i] += 2 * (hp + hn)
            A[i, (i + 1) % n] += hn
            rhs[i] = 6 * (d[i] - d[i - 1])
        M = np.linalg.solve(A, rhs)
        M = np.vstack([M, M[:1]])
    else:
        A, rhs = np.zeros((n + 1, n + 1)), np.zeros((n + 1, 2))
        A[0, 0], A[0, 1], rhs[0] = 2 * h[0], h[0], 6 * d[0]
        A[n, n - 1], A[n, n], rhs[n] = h[n - 1], 2 * h[n - 1], -6 * d[n - 1]
        for i in range(1, n):
            A[i, i - 1], A[i, i], A[i, i + 1] = h[i - 1], 2 * (h[i - 1] + h[i]), h[i]
            rhs[i] = 6 * (d[i] - d[i - 1])
        M = np.linalg.solve(A, rhs)
    return tuple(tuple(float(v) for v in row) for row in M)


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
PATH_DEFAULTS = {**PAPER_PATHS,
                 'figure_eight': dict(center=(0.4, 0.3), size=0.12, omega=1.0),
                 'ellipse': dict(center=(0.4, 0.3), size=0.2, omega=2.0),
                 'lissajous': dict(center=(0.4, 0.3), size=0.1, omega=1.0)}
#: The waypoints path's defaults: a square of side 0.2 m, once round in 4 s.
WAYPOINT_DEFAULTS = dict(center=(0.4, 0.3), duration=4.0,
                         points=((0.1, 0.1), (-0.1, 0.1), (-0.1, -0.1), (0.1, -0.1)))


def make_path(name: str, center=None, size=None, omega=None, rpy=None,
              start: str = 'center', size2: float = 0.1, ratio=(3, 2), phase: float = 0.0,
              points=None, duration=None, closed: bool = True) -> Path:
    """Return the named path; constants not given take the paper's values.

    The figure eight is not in the paper: its defaults are the scenario's (R = 0.12 m,
    omega = 1 rad/s, T = 2 pi s, centre that of the circle). ``size2``, ``ratio``, ``phase``
    shape the ellipse and the lissajous; ``points``, ``duration``, ``closed`` the waypoints.
    """
    rpy = tuple(float(v) for v in ((0.0, 0.0, 0.0) if rpy is None else rpy))
    if name == 'waypoints':
        d = WAYPOINT_DEFAULTS
        return WaypointPath(tuple(float(v) for v in (d['center'] if center is None else center)),
                            tuple(d['points'] if points is None else points),
                            float(d['duration'] if duration is None else duration),
                            bool(closed), rpy, start)
    if name not in PATH_DEFAULTS:
        raise PathError(f'unknown path {name!r}; known: {", ".join(PATH_NAMES)}')
    d = PATH_DEFAULTS[name]
    return PlanePath(name, tuple(float(v) for v in (d['center'] if center is None else center)),
                     float(d['size'] if size is None else size),
                     float(d['omega'] if omega is None else omega), rpy, start,
                     float(size2), tuple(ratio), float(phase))


def waypoint_pairs(flat: Sequence[float]) -> Tuple[Tuple[float, float], ...]:
    """Return ``path_waypoints`` (a flat a0, b0, a1, b1, ... list) as pairs; refuse odd lengths."""
    flat = list(flat)
    if len(flat) % 2:
        raise PathError(f'path_waypoints must hold pairs (a, b) of in-plane coordinates: an '
                        f'even count of numbers, got {len(flat)}')
    return tuple((float(flat[i]), float(flat[i + 1])) for i in range(0, len(flat), 2))


def path_from_params(values, m: int) -> Path:
    """Return the path of a controller's parameters (``path``, ``path_center``, ...).

    ``m`` is the arm's task dimension: ``path_center`` must have m entries.
    """
    center = tuple(values['path_center'])
    if len(center) != m:
        raise PathError(f'path_center must have {m} entries for this arm (m = {m}), got '
                        f'{len(center)}')
    name = values['path']
    points = None
    if name == 'waypoints':
        points = waypoint_pairs(values.get('path_waypoints', ()))
    return make_path(name, center=center, size=values['path_size'],
                     omega=values['path_omega'],
                     rpy=tuple(values.get('path_plane_rpy', (0.0, 0.0, 0.0))),
                     start=values.get('path_start', 'center'),
                     size2=values.get('path_size2', 0.1),
                     ratio=tuple(values.get('path_ratio', (3, 2))),
                     phase=values.get('path_phase', 0.0), points=points,
                     duration=values.get('path_duration', None),
                     closed=values.get('path_closed', True))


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

    def follow(self, path: Path, duration: float) -> None:
        """Drive ``path`` from now on, with a ramp of ``duration`` (0: none)."""
        self.path, self.duration = path, float(duration)
        self._last = (math.nan, None)

    def forget(self) -> None:
        """Drop the reused p(tau): the path's positions changed (a new sensor frame)."""
        self._last = (math.nan, None)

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
        return self.tau(t), ramp_rate(elapsed, D), 0.5 * k * math.sin(k * elapsed)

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


def ramp_rate(elapsed: float, duration: float) -> float:
    """Return the smooth start's d tau/dt = (1 - cos(pi t / D)) / 2 at ``elapsed`` = t - t0.

    0 before t0, 1 from D on (and for D = 0: no ramp).
    """
    if elapsed >= duration:
        return 1.0
    if elapsed <= 0.0:
        return 0.0
    return 0.5 * (1.0 - math.cos(math.pi * elapsed / duration))


def ramp_peak_acceleration(duration: float) -> float:
    """Return the largest d2tau/dt2 of the smooth-start ramp: pi / (2 D), at D / 2 (0 if none).

    d2tau/dt2 = (pi / (2 D)) sin(pi t / D) on [0, D] (:meth:`PathClock.rates`); with
    dtau/dt <= 1, a reference q_dot = u(tau) dtau/dt accelerates at most by
    max|u| pi / (2 D) + max|du/dtau|.
    """
    return 0.5 * math.pi / duration if duration > 0.0 else 0.0
