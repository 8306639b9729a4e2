"""Joint position limits in the law's command stage (issue 26; docs/derivation.md, section 12).

The law's command u = w + J_hat^+ (v - J_hat w) (Eqs. 26a-26c) knows nothing of the joints'
position limits. This stage, run after it on every tick, makes two changes:

* **A hard bound.** Joint j keeps out of ``margin`` of its limits: within the band
  [lower + margin, upper - margin] its velocity towards an edge at distance d is at most
  v_stop(d) = a (sqrt(h^2 + 2 d / a) - h), the speed from which one more held period h plus
  a stop at the deceleration a = ``max_joint_acceleration`` ends at the edge
  (v h + v^2 / (2 a) = d). A joint on or past an edge may only move back (or stay).
  When the law's command breaks a bound, the task is re-solved with that joint fixed at its
  bound and the others taking over (SNS, "saturation in the null space", Flacco, De Luca and
  Khatib 2012): the most violating joint is saturated, J_hat's other columns solve for
  v - J_hat u_saturated, and so on until every joint is within its bounds. Where the free
  joints cannot do the task (fewer than m left, or their own bounds), each joint is finally
  clamped: the guarantee holds whatever the task and the reference are.
* **Avoidance in the null space.** Within ``zone`` of an edge, a push
  w_lim,j = k_lim (zone - d)^2 / zone away from it is added to the null-space velocity w
  of Eq. (26c), next to the repeatability term; it is zero (and the law unchanged) while
  every joint is farther than ``zone`` from its band.

The kernel's fast path costs a pass over the joints: the command is recomputed only when a
joint is inside its zone or the law's command breaks a bound.
"""

import math
from typing import NamedTuple, Sequence, Tuple

import numpy as np

from adaptive_tracker.core import kinematics
from adaptive_tracker.core.kinematics import chain_jacobian, inline, jit, refresh_stale_kernels

#: What a tick of the stage did (a bit mask, ``LimitStage.code``).
AVOIDING = 1       # the null-space push was active on some joint
BOUNDED = 2        # a joint's command was held at its bound (SNS)
TASK_CUT = 4       # the task velocity could not be met by the joints left free
#: A task velocity change larger than this (m/s, about 0.02 um per 1 kHz tick) counts as a cut.
TASK_TOLERANCE = 1e-5
#: The stage's velocity bound away from a limit is max_joint_velocity with this relative slack:
#: the law scales its command to that speed itself (Eq. 26 saturated), and the rounding of
#: the scaling (a joint at vmax (1 + 1e-16)) is not a position bound to act on.
VMAX_SLACK = 1e-9
#: Limits farther than this (rad) are none (a continuous joint; inf would poison sqrt).
NO_LIMIT = 1e6
#: Prm array of the kernel, in this order.
#: The push's look-ahead (s): it is judged where the law's command would take the joint this
#: much later (0: where it is). Measured, not the default: docs/results.md, issue 26.
LOOKAHEAD = 0.0
PRM = ('h', 'a_max', 'vmax', 'damping', 'singular_threshold', 'k_lim', 'zone', 'lookahead')


@jit
def stop_speed(d, a, h):
    """Return the top speed towards an edge d away that still stops there: v h + v^2/(2a) = d."""
    if d <= 0.0:
        return 0.0
    return a * (math.sqrt(h * h + 2.0 * d / a) - h)


@jit
def _solve_spd(G, b):
    """Solve G z = b in place of b, G symmetric positive definite (overwritten): Cholesky."""
    m = G.shape[0]
    for j in range(m):
        for k in range(j):
            G[j, j] -= G[j, k] * G[j, k]
        if G[j, j] <= 0.0:
            return False
        G[j, j] = math.sqrt(G[j, j])
        for i in range(j + 1, m):
            for k in range(j):
                G[i, j] -= G[i, k] * G[j, k]
            G[i, j] /= G[j, j]
    for i in range(m):
        for k in range(i):
            b[i] -= G[i, k] * b[k]
        b[i] /= G[i, i]
    for i in range(m - 1, -1, -1):
        for k in range(i + 1, m):
            b[i] -= G[k, i] * b[k]
        b[i] /= G[i, i]
    return True


@jit
def _min_eig(G):
    """Smallest eigenvalue of a symmetric m x m matrix (cyclic Jacobi on a copy)."""
    A = G.copy()
    m = A.shape[0]
    for _ in range(16):
        off = 0.0
        for i in range(m):
            for j in range(i + 1, m):
                off += A[i, j] * A[i, j]
        if off < 1e-30:
            break
        for p in range(m):
            for r in range(p + 1, m):
                if A[p, r] == 0.0:
                    continue
                theta = (A[r, r] - A[p, p]) / (2.0 * A[p, r])
                t = math.copysign(1.0, theta) / (abs(theta) + math.sqrt(theta * theta + 1.0))
                c = 1.0 / math.sqrt(t * t + 1.0)
                s = t * c
                for k in range(m):
                    akp, akr = A[k, p], A[k, r]
                    A[k, p], A[k, r] = c * akp - s * akr, s * akp + c * akr
                for k in range(m):
                    apk, ark = A[p, k], A[r, k]
                    A[p, k], A[r, k] = c * apk - s * ark, s * apk + c * ark
    smallest = A[0, 0]
    for i in range(1, m):
        smallest = min(smallest, A[i, i])
    return smallest


@jit
def _resolve(J, v, w, fixed, free, mu_max, threshold, u):
    """Set u = w + J_f^+ (v - J (w free, fixed saturated)) on the free joints, fixed elsewhere.

    J_f is J with the saturated columns zeroed; J_f^+ is damped as the law's (26a) is: by
    mu^2 = mu_max^2 (1 - (sigma / threshold)^2) once sigma_min(J_f) < threshold.
    Returns False if J_f is singular and there is no damping (u is then left unchanged).
    """
    m, n = J.shape
    rhs = v.copy()
    for i in range(m):
        acc = 0.0
        for j in range(n):
            acc += J[i, j] * (w[j] if free[j] else fixed[j])
        rhs[i] -= acc
    G = np.zeros((m, m))
    for i in range(m):
        for k in range(i + 1):
            acc = 0.0
            for j in range(n):
                if free[j]:
                    acc += J[i, j] * J[k, j]
            G[i, k] = G[k, i] = acc
    smallest = _min_eig(G)
    sigma = math.sqrt(smallest) if smallest > 0.0 else 0.0
    if sigma < threshold:
        if mu_max == 0.0 and sigma < 1e-12:
            return False
        mu2 = mu_max * mu_max * (1.0 - (sigma / threshold) ** 2)
        for i in range(m):
            G[i, i] += mu2
    if not _solve_spd(G, rhs):
        return False
    for j in range(n):
        if free[j]:
            acc = 0.0
            for i in range(m):
                acc += J[i, j] * rhs[i]
            u[j] = w[j] + acc
        else:
            u[j] = fixed[j]
    return True


@inline
def _outside(u, lo, hi, vmax, slack):
    """Return how far u is outside [lo, hi] (0: inside); at the bound +-vmax, past its slack."""
    over_lo = lo - u - (slack if lo <= -vmax else 0.0)
    over_hi = u - hi - (slack if hi >= vmax else 0.0)
    return max(over_lo, over_hi, 0.0)


@jit
def limit_check(q, u, band, prm):
    """Return 1 if the stage must act on ``u`` (a joint in its zone or past a bound), else 0.

    The fast path of every tick: a pass over the joints, nothing allocated.
    """
    h, a_max, vmax, k_lim, zone, ahead = prm[0], prm[1], prm[2], prm[5], prm[6], prm[7]
    cap = vmax * (1.0 + VMAX_SLACK)
    reach = zone if k_lim > 0.0 else 0.0
    for j in range(q.shape[0]):
        d_lo, d_hi = q[j] - band[0, j], band[1, j] - q[j]
        if k_lim > 0.0:         # the distance a look-ahead from now, at the law's command
            d_lo += ahead * min(u[j], 0.0)
            d_hi -= ahead * max(u[j], 0.0)
        if d_lo < reach or d_hi < reach:
            return 1
        if u[j] > min(cap, stop_speed(d_hi, a_max, h)) or \
                -u[j] > min(cap, stop_speed(d_lo, a_max, h)):
            return 1
    return 0


@jit
def limit_command(chain, a_hat, q, u_prev, u, v, K, q_ini, band, prm, bounds, push, held,
                  cut, extra):
    """Bound the law's command ``u`` (in place) by the joints' position limits; return a code.

    ``q`` the joints at the tick, ``u_prev`` the command held before (J_hat at the period's
    midpoint q + u_prev h / 2, as the law takes it), ``v`` the task velocity the law asked for
    (m), ``K`` the repeatability weight and ``q_ini`` its home (Eq. 26c); ``band`` (2 x n) the
    allowed positions, the limits -+ margin; ``prm`` as PRM. ``bounds`` (2 x n) receives each
    joint's velocity bounds, ``push`` the avoidance term and ``held`` 1 for each joint held
    at a bound (0 otherwise), ``cut`` (m) the task velocity the bounds take away,
    delta = J_hat u - J_hat u_wanted (0 unless TASK_CUT). Returns AVOIDING | BOUNDED |
    TASK_CUT bits (0: the law's command is untouched).
    ``extra`` (k x n, k = 0 with task position): rows of the task below J_hat's, at q_mid,
    whose velocities are v's last k entries (task pose: w_o J_o and w_o omega_cmd, so the
    re-solve keeps the orientation rows too; docs/derivation.md, section 14.6).
    """
    h, a_max, vmax, mu_max, threshold, k_lim, zone, ahead = (prm[0], prm[1], prm[2], prm[3],
                                                             prm[4], prm[5], prm[6], prm[7])
    n, m = q.shape[0], v.shape[0]
    slack = vmax * VMAX_SLACK
    code = 0
    recompute = False
    for j in range(n):
        d_lo, d_hi = q[j] - band[0, j], band[1, j] - q[j]
        bounds[0, j] = -min(vmax, stop_speed(d_lo, a_max, h))
        bounds[1, j] = min(vmax, stop_speed(d_hi, a_max, h))
        p = 0.0
        if k_lim > 0.0 and zone > 0.0:
            # the push from where the law's command takes the joint a look-ahead on
            p_lo = d_lo + ahead * min(u[j], 0.0)
            p_hi = d_hi - ahead * max(u[j], 0.0)
            if p_lo < zone:
                p += k_lim * (zone - p_lo) ** 2 / zone
            if p_hi < zone:
                p -= k_lim * (zone - p_hi) ** 2 / zone
            p = min(max(p, -vmax), vmax)
        push[j] = p
        held[j] = 0
        if p != 0.0:
            recompute = True
            code |= AVOIDING
        if _outside(u[j], bounds[0, j], bounds[1, j], vmax, slack) > 0.0:
            recompute = True
    for i in range(m):
        cut[i] = 0.0
    if not recompute:
        return 0
    q_mid = np.empty(n)
    w = np.empty(n)
    for j in range(n):
        q_mid[j] = q[j] + 0.5 * h * u_prev[j]
        w[j] = K * (q_ini[j] - q_mid[j]) + push[j]
    mp = m - extra.shape[0]
    Jp = np.empty((mp, n))
    chain_jacobian(chain, q_mid, a_hat, Jp)
    J = np.empty((m, n))
    for i in range(mp):
        for j in range(n):
            J[i, j] = Jp[i, j]
    for i in range(m - mp):
        for j in range(n):
            J[mp + i, j] = extra[i, j]
    free = np.ones(n, dtype=np.bool_)
    fixed = np.zeros(n)
    trial = u.copy()
    if (code & AVOIDING) and _resolve(J, v, w, fixed, free, mu_max, threshold, trial):
        peak = 0.0                                 # the law's own rule: scaled as a whole
        for j in range(n):
            peak = max(peak, abs(trial[j]))
        if peak > vmax:
            for j in range(n):
                trial[j] *= vmax / peak
    # the task velocity asked for, J_hat u of the unbounded command
    wanted = np.zeros(m)
    for i in range(m):
        for j in range(n):
            wanted[i] += J[i, j] * trial[j]
    for _ in range(n):                             # SNS: saturate the worst joint, re-solve
        worst, excess = -1, 0.0
        for j in range(n):
            if free[j]:
                over = _outside(trial[j], bounds[0, j], bounds[1, j], vmax, slack)
                if over > excess:
                    worst, excess = j, over
        if worst < 0:
            break
        code |= BOUNDED
        held[worst] = 1
        free[worst] = False
        fixed[worst] = min(max(trial[worst], bounds[0, worst]), bounds[1, worst])
        if not _resolve(J, wanted, w, fixed, free, mu_max, threshold, trial):
            break
    for j in range(n):                             # the guarantee, whatever happened above
        if _outside(trial[j], bounds[0, j], bounds[1, j], vmax, slack) > 0.0:
            code |= BOUNDED
            held[j] = 1
        u[j] = min(max(trial[j], bounds[0, j]), bounds[1, j])
    size = 0.0
    for i in range(m):
        acc = -wanted[i]
        for j in range(n):
            acc += J[i, j] * u[j]
        cut[i] = acc
        size += acc * acc
    if math.sqrt(size) > TASK_TOLERANCE:
        code |= TASK_CUT
    else:
        for i in range(m):
            cut[i] = 0.0
    return code


# The kernel calls the kinematics' chain_jacobian: rebuild it when that file changes.
refresh_stale_kernels((limit_command, _resolve, limit_check), (kinematics,),
                      'joint_limits.depends')


class LimitReport(NamedTuple):
    """The state of the limit stage after a tick (``LimitStage.report``)."""

    code: int                        # AVOIDING | BOUNDED | TASK_CUT of the last tick
    bounded: Tuple[int, ...]         # joints held at a velocity bound on that tick
    avoiding: Tuple[int, ...]        # joints the null-space push acts on
    nearest: int                     # the joint nearest an edge of its band
    distance: float                  # its distance to the limit itself, rad (< margin: inside)
    bounded_distance: Tuple[float, ...] = ()   # each bounded joint's distance to its limit


class LimitStage:
    """The joint limits of an arm and the stage's settings; ``apply`` runs the kernel.

    ``lower``, ``upper`` (rad) are the description's limits; ``margin`` (rad) is kept
    from them; ``a_max`` (rad/s^2) is the deceleration the bound plans with; ``k_lim``
    (1/s) and ``zone`` (rad) shape the avoidance push (k_lim 0: none).
    """

    def __init__(self, lower: Sequence[float], upper: Sequence[float], margin: float,
                 a_max: float, k_lim: float, zone: float, lookahead: float = 0.0):
        lo = np.array([max(float(v), -NO_LIMIT) for v in lower])
        hi = np.array([min(float(v), NO_LIMIT) for v in upper])
        if lo.shape != hi.shape or np.any(~np.isfinite(lo)) or np.any(~np.isfinite(hi)):
            raise ValueError('joint limits must be finite numbers, as many lower as upper')
        if np.any(hi - lo <= 2.0 * margin):
            j = int(np.argmin(hi - lo - 2.0 * margin))
            raise ValueError(f'joint {j}: range [{lo[j]:g}, {hi[j]:g}] rad leaves no room '
                             f'inside joint_limit_margin {margin:g} rad on both sides')
        self.lower, self.upper = lo, hi
        self.n = lo.shape[0]
        self.band = np.stack((lo + margin, hi - margin))
        self.margin = float(margin)
        self.a_max, self.k_lim, self.zone = float(a_max), float(k_lim), float(zone)
        self.lookahead = float(lookahead)
        self.bounds = np.zeros((2, self.n))
        self.push = np.zeros(self.n)
        self.held = np.zeros(self.n, dtype=np.int64)
        self.cut = np.zeros(0)          # the task velocity the last tick's bounds took away
        self.code = 0
        self._q = np.zeros(self.n)
        self._vmax = math.inf
        self._prm = None
        self._quiet = False

    def prm(self, h: float, vmax: float, damping: float, threshold: float) -> np.ndarray:
        """Return the kernel's settings array (PRM order)."""
        return np.array((h, self.a_max, vmax, damping, threshold, self.k_lim, self.zone,
                         self.lookahead))

    def apply(self, chain, a_hat, q, u_prev, u, v, K, q_ini, prm) -> int:
        """Run the kernel on the command ``u`` (in place); return and keep its code.

        ``v`` is the task velocity, or a callable that returns it (computed only when the
        stage acts: most ticks it does not); either may instead give (v, extra): the task's
        velocities stacked and the rows below J_hat's (task pose, ``limit_command``).
        """
        self._q[:] = q
        self._vmax = prm[2]
        self._prm = prm
        if not limit_check(self._q, u, self.band, prm):
            if self.code:                   # the bounds of a quiet tick: +-vmax
                self.bounds[0, :], self.bounds[1, :] = -prm[2], prm[2]
                self.push[:] = 0.0
                self.held[:] = 0
                self.cut[:] = 0.0
            self.code = 0
            self._quiet = True
            return 0
        v = v() if callable(v) else v
        if isinstance(v, tuple):
            v, extra = v
        else:
            extra = np.zeros((0, self.n))
        v = np.asarray(v, dtype=float)
        if self.cut.shape[0] != v.shape[0]:
            self.cut = np.zeros(v.shape[0])
        self._quiet = False
        self.code = limit_command(chain, a_hat, self._q, u_prev, u, v, K, q_ini, self.band,
                                  prm, self.bounds, self.push, self.held, self.cut,
                                  np.ascontiguousarray(extra, dtype=float))
        return self.code

    def clamp(self, u: Sequence[float]) -> Tuple[list, bool]:
        """Clamp ``u`` into the bounds of the last tick (after the servo lead); (u, changed)."""
        if self._quiet:         # the bounds of a quiet tick are not computed: check them now
            self._q_bounds()
        out, changed = list(u), False
        for j, value in enumerate(out):
            lo, hi = self.bounds[0, j], self.bounds[1, j]
            if value < lo or value > hi:
                out[j] = min(max(value, lo), hi)
                changed = True
        return out, changed

    def _q_bounds(self) -> None:
        """Fill the bounds for the last tick's q (a quiet tick skips them)."""
        h, a, vmax = self._prm[0], self._prm[1], self._prm[2]
        for j in range(self.n):
            self.bounds[0, j] = -min(vmax, stop_speed(self._q[j] - self.band[0, j], a, h))
            self.bounds[1, j] = min(vmax, stop_speed(self.band[1, j] - self._q[j], a, h))
        self._quiet = False

    def distances(self, q: Sequence[float]) -> np.ndarray:
        """Distance of each joint to its nearer limit, rad (negative: past it)."""
        q = np.asarray(q, dtype=float)
        return np.minimum(q - self.lower, self.upper - q)

    def report(self) -> LimitReport:
        """Return what the last tick did, with the joint nearest its limit."""
        d = self.distances(self._q)
        j = int(np.argmin(d))
        # held at a bound the position set (a joint at +-vmax is the law's own saturation)
        bounded = tuple(int(k) for k in np.flatnonzero(self.held) if min(
            -self.bounds[0, k], self.bounds[1, k]) < self._vmax) if self.code else ()
        avoiding = tuple(int(k) for k in np.flatnonzero(self.push)) if self.code else ()
        return LimitReport(self.code, bounded, avoiding, j, float(d[j]),
                           tuple(float(d[k]) for k in bounded))


def limit_stage(lower: Sequence[float], upper: Sequence[float], config) -> LimitStage:
    """Return the stage of these limits with the settings of ``config`` (a LawConfig)."""
    return LimitStage(lower, upper, config.joint_limit_margin, config.max_joint_acceleration,
                      config.joint_limit_gain, config.joint_limit_zone, LOOKAHEAD)
