"""The adaptive tracking law of Xu & Zhou, Eqs. (26a)-(26d) and (27), in discrete time.

docs/derivation.md derives every line; in short, per control tick k at time t_k:

* e = x - x_d (Eq. 7) from the measured end-effector position.
* Delta x_hat = J_hat q_dot_j - x_dot_d (Eq. 14) is carried as the controller
  state ``dx_hat``.  Eq. (26b) with the total dJ_hat/dt gives, in the range of J_hat,
  d/dt Delta x_hat = -(k1 + k2) Delta x_hat - (k1 k2 + k3) e, a linear system
  that is stepped exactly (zero-order hold, matrix exponential) over the
  actual elapsed time: no rate limit from it and no drift with late ticks.
* The command over the next period [t_k, t_k + h] is the one whose estimated
  displacement J_hat(q_mid) q_dot h equals the reference model's: the change of
  x_d plus the integral of Delta x_hat.  J_hat is taken at the predicted
  midpoint q_mid, which removes the half-period lag of a held command.
* Eq. (26c) adds (I - J_hat^+ J_hat) K (q_ini - q) with K from Eq. (27).
* Eq. (26d): the regressor integral over the last period is exactly
  Phi(q_k) - Phi(q_{k-1}) (``dPhi``); its e-feedback and the filter term are
  stepped semi-implicitly (two m x m solves), which is the paper's law as the
  period goes to zero and cannot overshoot at low rates.

J_hat^+ is damped near singularities and the command is scaled to the joint
velocity limit; a_hat is projected into a box around the nominal lengths.
Stamped measurements (``t_q``, ``t_x``) are moved to the step's time by the
commands sent since; the filters and (26d) run at the measurement's own time.
A clock jump re-bases the stored times; after ``hold()`` the law resumes at the
path point nearest the arm.

One implementation serves every arm: ``_tick`` (numba, compiled once and cached on disk,
docs/performance.md) does the arithmetic of a tick for any task dimension m, any number of
joints n and of lengths l, with the arm's kinematics from its chain (core/kinematics.py).
``AdaptiveLaw.step`` checks the inputs, keeps the clocks (path time, command history,
stamps) and packs the result.  Path time, the time along x_d, is ``tau``
(core/paths.PathClock); ``s`` is only the paper's s = Delta x_hat + k1 e.
"""

import bisect
import collections
from dataclasses import dataclass, fields, replace
import enum
import math
from typing import List, Mapping, NamedTuple, Optional, Sequence, Tuple

import numpy as np

from adaptive_tracker.core import filters, joint_limits, kinematics, orientation
from adaptive_tracker.core import orientation as _orientation  # step()'s argument shadows it
from adaptive_tracker.core import params as _params
from adaptive_tracker.core.filters import high_pass
from adaptive_tracker.core.fusion import (
    JointNoise,
    PHI_DOT_STEP,
    SensorFramePath,
    TipFilter,
    Update,
)
from adaptive_tracker.core.kinematics import (
    ArmModel,
    chain_jacobian,
    chain_param_matrix,
    check_vector,
    jit,
    ModelError,
    refresh_stale_kernels,
    scaled_command,
    SerialArm,
)
from adaptive_tracker.core.paths import Path, PathClock, ramp_rate
from adaptive_tracker.core.plant import servo_step
from adaptive_tracker.core.reference import Approach, approach_duration, min_jerk
from adaptive_tracker.core.trajectory import Kind as TrajectoryKind
from adaptive_tracker.core.trajectory import TrajectoryRejected


class LawError(ValueError):
    """A configuration, an input or the internal state of the law is not acceptable."""


class Status(enum.Enum):
    """Where the law is in its cycle."""

    WAITING = 'waiting'    # not primed: the next step primes from the measurement
    TRACKING = 'tracking'
    FAULT = 'fault'        # non-finite internal state: reset() is needed


@dataclass(frozen=True)
class LawConfig:
    """Gains and switches; names, defaults and ranges are those of params.CONTROLLER_PARAMS."""

    k1: float = 50.0
    k2: float = 10.0
    k3: float = 50.0
    gamma: float = 10.0
    k_max: float = 10.0
    k_return: float = 2.0
    return_tolerance: float = 5e-3
    lam: float = 40.0
    adaptation: bool = True
    repeatability: bool = True
    smooth_start: bool = True
    smooth_start_duration: float = 0.5
    max_joint_velocity: float = 5.0
    damping: float = 0.01
    singular_threshold: float = 0.05
    a_bound_ratio: float = 0.5
    actuator_time_constant: float = 0.0
    estimate_actuator_lag: bool = True
    approach_speed: float = 0.1
    k_null: float = 1.0
    approach_distance: float = 0.01
    max_joint_acceleration: float = 20.0
    joint_limit_margin: float = 0.05
    joint_limit_gain: float = 120.0
    joint_limit_zone: float = 0.05
    sensor_fusion: bool = True
    sensor_noise: float = 0.0
    sensor_outlier_gate: float = 6.0
    sensor_frame_rpy: Tuple[float, ...] = (0.0, 0.0, 0.0)
    estimate_sensor_frame: bool = True
    sensor_stamp_error: float = 0.0
    estimate_stamp_error: bool = True
    max_stamp_error: float = 0.05
    task: str = 'position'
    orientation_reference: str = 'hold'
    orientation_rpy: Tuple[float, ...] = (0.0, 0.0, 0.0)
    orientation_gain: float = 20.0
    orientation_weight: float = 0.1
    reference_max_angular_speed: float = 0.2
    orientation_source: str = 'model'

    def __post_init__(self):
        if not isinstance(self.orientation_rpy, tuple):
            object.__setattr__(self, 'orientation_rpy', tuple(self.orientation_rpy))
        if len(self.orientation_rpy) != 3:
            raise LawError(f'orientation_rpy must have 3 entries, got {len(self.orientation_rpy)}')
        for f in fields(self):
            value = getattr(self, f.name)
            spec = _params.spec(_params.CONTROLLER_PARAMS, f.name)
            if spec.kind == 'double' and isinstance(value, int) and not isinstance(value, bool):
                object.__setattr__(self, f.name, float(value))
                value = float(value)
            why = spec.check(value)
            if why:
                raise LawError(why)

    @classmethod
    def from_params(cls, values: Mapping[str, object]) -> 'LawConfig':
        """Build from a {parameter name: value} map, skipping names that are not law settings."""
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in values.items() if k in names})

    @classmethod
    def paper(cls, **changes) -> 'LawConfig':
        """Return the setup of Sec. 4.1, with ``changes``.

        No smooth start, no approach (the law starts from where the arm is, however far:
        approach_distance at the top of its range), estimate bounds wide enough (90 %)
        never to act (the paper's start transient pulls a_hat_1, a_hat_2 down to 0.06 m),
        and the sensor's calibration not estimated (the paper's sensor is exact).
        """
        return replace(cls(smooth_start=False, a_bound_ratio=0.9, approach_distance=10.0,
                           estimate_sensor_frame=False, estimate_stamp_error=False),
                       **changes)


class StepResult(NamedTuple):
    """What one step returns: the command and its diagnostics."""

    qdot_cmd: Tuple[float, ...]   # joint velocity command, rad/s, held over the next period
    e: Tuple[float, ...]          # tracking error x - x_d, m (Eq. 7)
    dx_hat: Tuple[float, ...]     # Delta x_hat, m/s (Eq. 14)
    a_hat: Tuple[float, ...]      # estimated lengths, m
    V: float                      # known part of the Lyapunov function (docs/derivation.md)
    K: float                      # repeatability weight (Eq. 27)
    path_time: float              # s, the path time tau of x_d = p(tau)
    x_d: Tuple[float, ...]
    saturated: bool               # the command was scaled to max_joint_velocity
    sigma_min: float              # smallest singular value of J_hat, m
    status: Status
    # task: pose (core/orientation.py); empty with task: position
    e_o: Tuple[float, ...] = ()   # orientation error log(R R_d^T), rad (base frame)
    q_d: Tuple[float, ...] = ()   # R_d as a unit quaternion (x, y, z, w)


_TRACKING, _FAULT = Status.TRACKING, Status.FAULT   # module constants: cheaper than Status.X
_EYE3 = np.eye(3)

# A tick whose length is within this of the nominal period reuses the nominal coefficients:
# float noise in summed clock times, never a real timing difference.
SAME_PERIOD = 1e-12                 # s
# A measurement is new when its time is past the last one's by more than this; finer than
# any stamp, coarser than the rounding of a re-based time.
NEW_MEASUREMENT = 1e-9              # s
# Closer roots of the error model are treated as repeated: the divided differences of the
# distinct-root formulas lose about log10(1 / this) digits.
DISTINCT_ROOTS = 1e-6               # relative
RHO_RANGE = (0.5, 2.0)              # J J_hat^+ = rho I that the rate check must survive
STABILITY_MARGIN = 1e-9             # spectral radius < 1 - this counts as stable
MAX_RATE = 1e6                      # Hz; the top of the stable-rate search
RATE_BISECTIONS = 60                # halvings of log(MAX_RATE / rate): far below 1 Hz
# Commands kept for moving stamped measurements to the step time: at 1 kHz they cover
# more than MAX_GAP; the oldest kept command stands for all before it.
HISTORY = 256
# The online estimate of the servo's time constant (docs/derivation.md, section 10): memory
# of its sums, and the least excitation (rad/s)^2 they must hold before it is trusted.
# It is used only while the first-order model explains this share of the velocity changes.
LAG_MEMORY = 1.0                    # s
LAG_EXCITATION = 1e-6               # (rad/s)^2
LAG_FIT = 0.9                       # R^2
LAG_EVERY = 4                       # ticks per sample pair used
LAG_TRUST = 0.5                     # s the estimate must pass both tests before it is used
# After a tick whose task a joint limit cut, (26d) holds a_hat this long: the error the cut
# leaves is the limit's, not the model's (docs/derivation.md, section 12).
LIMIT_ADAPT_HOLD = 0.5              # s
# With this on, a cut tick also sets Delta x_hat back to what the bounded command realises
# (anti-windup, same section). Off by default: measured, it slows the arm's way round a limit
# through its other joints (`python -m adaptive_tracker.sim.limits --windup`, section 12).
LIMIT_ANTI_WINDUP = False
# task pose's time-to-go return (docs/derivation.md, section 14.5): K h at most this, so the
# null-space step of a tick held up to 3 periods (a late tick) still shrinks the self-motion
RETURN_STEP = 0.5
# s: the time-to-go return's K fades out over this after the period end (min-jerk)
RETURN_FADE = 0.05
# A calibrating tip filter's lengths pull (26d)'s a_hat (docs/derivation.md, section 13):
# a direction of a_theta whose sigma is below PULL_LEARNT of its prior, and from which a_hat
# is more than PULL_SIGNIFICANT of those sigmas away, is taken over, min-jerk over PULL_SPAN;
# the test is made every PULL_EVERY.
PULL_LEARNT = 0.05
PULL_SIGNIFICANT = 6.0
PULL_SPAN = 0.2                     # s
PULL_EVERY = 0.1                    # s
# Cyclic Jacobi sweeps for sigma_min(J_hat): convergence is quadratic, a 3 x 3 needs 4-5.
JACOBI_SWEEPS = 16

# The kernel's gains, in this order (AdaptiveLaw.set_config builds the array).
GAINS = ('k1', 'k3', 'gamma', 'lam', 'damping', 'singular_threshold', 'max_joint_velocity',
         'h', 'i21', 'i22', 'adaptation')
# What a tick reports besides its arrays.
OK, SINGULAR = 0, 1


def repeat_weight(tau: float, period: float, k_max: float) -> float:
    """Eq. (27): K = 0 in the first half of each period, K_max (1 - cos) in the second."""
    phase = tau % period
    if phase < 0.5 * period:
        return 0.0
    return k_max * (1.0 - math.cos(math.pi * (phase - 0.5 * period) / period))


def return_weight(tau: float, period: float, c: float) -> float:
    """Task pose: the time-to-go part of K, c (1 / (T - phase) - 2 / T) in the second half.

    Zero in the first half and at T/2 (K stays continuous), c / (T - phase) near the period
    end: the self-motion left then decays as (T - phase)^c and is back at q_ini at T, its
    velocity too for c > 1 (docs/derivation.md, section 14.5). Infinite at T itself: the
    caller caps K h at RETURN_STEP.
    """
    phase = tau % period
    if c == 0.0 or phase < 0.5 * period:
        return 0.0
    left = period - phase
    return c * (1.0 / left - 2.0 / period) if left > 0.0 else math.inf


class ErrorModel:
    """Exact step of d/dt [e, dx_hat] = [[0, 1], [-c0, -c1]] [e, dx_hat] (Eq. 17').

    c1 = k1 + k2, c0 = k1 k2 + k3.  ``coeffs(h)`` returns the second rows of
    exp(A h) and of its integral over [0, h], from the roots of A's characteristic
    polynomial (complex arithmetic covers the under-damped case).
    """

    def __init__(self, c0: float, c1: float):
        self.c0, self.c1 = c0, c1
        disc = complex(c1 * c1 - 4.0 * c0) ** 0.5
        self.root1, self.root2 = (-c1 + disc) / 2.0, (-c1 - disc) / 2.0
        # over-damped (the paper's gains): real arithmetic, about 3x cheaper than complex
        self._r1, self._r2 = self.root1.real, self.root2.real
        self._real = (c1 * c1 > 4.0 * c0
                      and self._r1 - self._r2 > DISTINCT_ROOTS * abs(self._r1))

    def coeffs(self, h: float) -> Tuple[float, float, float, float]:
        """Return (E21, E22, I21, I22): dx_hat(h) = E21 e0 + E22 dx_hat0, int dx_hat likewise."""
        c0, p1, p2 = self.c0, self.root1, self.root2
        if self._real:
            r1, r2 = self._r1, self._r2
            m1, m2 = math.expm1(r1 * h), math.expm1(r2 * h)
            d = (m1 - m2) / (r1 - r2)
            i1, i2 = m1 / r1, m2 / r2
            di = (i1 - i2) / (r1 - r2)
            k = -self.c1 - r2
            return -c0 * d, 1.0 + m2 + d * k, -c0 * di, i2 + di * k
        if abs(p1 - p2) > DISTINCT_ROOTS * abs(p1):
            x1, x2 = _cexp(p1 * h), _cexp(p2 * h)
            d = (x1 - x2) / (p1 - p2)                 # e^{A h} = x2 I + d (A - p2 I)
            i1, i2 = (x1 - 1.0) / p1, (x2 - 1.0) / p2
            di = (i1 - i2) / (p1 - p2)                # int_0^h of the same
            e22 = x2 + d * (-self.c1 - p2)
            i22 = i2 + di * (-self.c1 - p2)
            return (-c0 * d).real, e22.real, (-c0 * di).real, i22.real
        root = p1.real   # repeated root: e^{At} = e^{root t} (I + (A - root I) t)
        x = math.exp(root * h)
        e21 = -c0 * h * x
        e22 = x * (1.0 + (-self.c1 - root) * h)
        i0 = (x - 1.0) / root                           # int e^{root t}
        i1 = (x * (root * h - 1.0) + 1.0) / (root * root)  # int t e^{root t}
        return e21, e22, -c0 * i1, i0 + (-self.c1 - root) * i1

    def spectral_radius(self, h: float, rho: float) -> float:
        """Largest |eigenvalue| of one sampled period when J J_hat^+ = rho I (gain mismatch)."""
        e21, e22, i21, i22 = self.coeffs(h)
        a, b, c, d = 1.0 + rho * i21, rho * i22, e21, e22
        tr, det = a + d, a * d - b * c
        root = complex(tr * tr - 4.0 * det) ** 0.5
        return max(abs((tr + root) / 2.0), abs((tr - root) / 2.0))


class ServoModel(NamedTuple):
    """The arm's joint velocity loop q_ddot = (u - q_dot) / T, sampled at the period h.

    beta = exp(-h / T); c = T (1 - beta) / h is the weight of the start velocity in the mean
    velocity over a held period; gain = 1 / (1 - beta); delta = 1 - (1 - c) / (1 - beta) is
    how far ahead (in periods) the end velocity must lead the planned mean
    (docs/derivation.md, section 9).
    """

    T: float
    beta: float
    gain: float
    delta: float

    @classmethod
    def make(cls, T: float, h: float) -> 'ServoModel':
        """Return the model of time constant T (> 0) sampled at h."""
        one_minus = -math.expm1(-h / T)
        c = T * one_minus / h
        return cls(T, 1.0 - one_minus, 1.0 / one_minus, 1.0 - (1.0 - c) / one_minus)


def _cexp(z: complex) -> complex:
    return math.exp(z.real) * complex(math.cos(z.imag), math.sin(z.imag))


def stable_rate_range(config: LawConfig, rate_hz: float) -> Optional[str]:
    """Return why ``config`` is not stable at ``rate_hz`` (naming the stable rates), or None.

    The sampled error loop must stay stable for a Jacobian gain mismatch
    J J_hat^+ = rho I with rho in RHO_RANGE (an estimate half or twice too
    long), and the null-space step K_max h must stay below 2.
    """
    model = ErrorModel(config.k1 * config.k2 + config.k3, config.k1 + config.k2)
    rhos = (RHO_RANGE[0], 1.0, RHO_RANGE[1])

    def ok(rate):
        h = 1.0 / rate
        return (config.k_max * h < 2.0
                and all(model.spectral_radius(h, r) < 1.0 - STABILITY_MARGIN for r in rhos))

    if ok(rate_hz):
        return None
    hi = MAX_RATE
    if not ok(hi):
        return (f'gains k1={config.k1:g}, k2={config.k2:g}, k3={config.k3:g} are unstable '
                'at any rate')
    lo = rate_hz
    for _ in range(RATE_BISECTIONS):
        mid = math.sqrt(lo * hi)
        lo, hi = (lo, mid) if ok(mid) else (mid, hi)
    return (f'unstable at rate_hz={rate_hz:g} with k1={config.k1:g}, k2={config.k2:g}, '
            f'k3={config.k3:g}, k_max={config.k_max:g}: stable for rate_hz >= {hi:.3g}')


# ------------------------------------------------------------------ the compiled tick
@jit
def _cholesky_solve(G, b):
    """Solve G z = b in place of b, G symmetric positive definite m x m (overwritten)."""
    m = G.shape[0]
    for j in range(m):                                   # G = L L^T, L in the lower half
        for k in range(j):
            G[j, j] -= G[j, k] * G[j, k]
        G[j, j] = math.sqrt(G[j, j])
        for i in range(j + 1, m):
            for k in range(j):
                G[i, j] -= G[i, k] * G[j, k]
            G[i, j] /= G[j, j]
    for i in range(m):                                   # L y = b
        for k in range(i):
            b[i] -= G[i, k] * b[k]
        b[i] /= G[i, i]
    for i in range(m - 1, -1, -1):                       # L^T z = y
        for k in range(i + 1, m):
            b[i] -= G[k, i] * b[k]
        b[i] /= G[i, i]


@jit
def _gram(M, shift, c, G):
    """G = shift I + c M M^T for M m x l."""
    m = M.shape[0]
    for i in range(m):
        for k in range(i + 1):
            acc = 0.0
            for j in range(M.shape[1]):
                acc += M[i, j] * M[k, j]
            G[i, k] = G[k, i] = (shift if i == k else 0.0) + c * acc


@jit
def _smallest_eigenvalue(G):
    """Smallest eigenvalue of the symmetric m x m G (cyclic Jacobi on a copy)."""
    A = G.copy()
    m = A.shape[0]
    for _ in range(JACOBI_SWEEPS):
        off = 0.0
        for i in range(m):
            for j in range(i + 1, m):
                off += A[i, j] * A[i, j]
        if off == 0.0:
            break
        for p in range(m):
            for r in range(p + 1, m):
                if A[p, r] == 0.0:
                    continue
                theta = (A[r, r] - A[p, p]) / (2.0 * A[p, r])
                t = math.copysign(1.0, theta) / (abs(theta) + math.sqrt(theta * theta + 1.0))
                cr = 1.0 / math.sqrt(t * t + 1.0)        # the rotation's cosine and sine
                sr = t * cr
                for k in range(m):                       # A <- A R, then R^T A
                    akp, akr = A[k, p], A[k, r]
                    A[k, p], A[k, r] = cr * akp - sr * akr, sr * akp + cr * akr
                for k in range(m):
                    apk, ark = A[p, k], A[r, k]
                    A[p, k], A[r, k] = cr * apk - sr * ark, sr * apk + cr * ark
    smallest = A[0, 0]
    for i in range(1, m):
        smallest = min(smallest, A[i, i])
    return smallest


@jit
def _lyapunov(e, dx_hat, k1, k3):
    """V without the estimate term: |s|^2 / 2 + k3 |e|^2 / 2, s = Delta x_hat + k1 e (Eq. 19)."""
    V = 0.0
    for i in range(e.shape[0]):
        s = dx_hat[i] + k1 * e[i]
        V += 0.5 * s * s + 0.5 * k3 * e[i] * e[i]
    return V


@jit
def _adapt(gains, a_hat, box, dPhi, W, y, e, dx_hat, dt, age):
    """Eq. (26d) over one measurement period dt, semi-implicit (docs/derivation.md, Sec. 7).

    a <- a_hat + dPhi^T (I + c dPhi dPhi^T)^-1 (k1 s + k3 e),  s = Delta x_hat + k1 e,
    with c = (k1^2 + k3) (1 + age / dt)^2 (dPhi = int Y_k dt stretched over the loop's
    latency age); then the filter term by backward Euler,
    a <- a - cg W^T (I + cg W W^T)^-1 (W a - y),  cg = Gamma dt;  then the projection.
    """
    k1, k3, gamma = gains[0], gains[1], gains[2]
    m, n_par = dPhi.shape
    G = np.empty((m, m))
    g = np.empty(m)
    for i in range(m):
        g[i] = k1 * (dx_hat[i] + k1 * e[i]) + k3 * e[i]
    _gram(dPhi, 1.0, (k1 * k1 + k3) * (1.0 + age / dt) ** 2, G)
    _cholesky_solve(G, g)
    a = a_hat.copy()
    for j in range(n_par):
        for i in range(m):
            a[j] += dPhi[i, j] * g[i]
    if gamma > 0.0:
        cg = dt * gamma
        for i in range(m):                      # W a - y
            acc = 0.0
            for j in range(n_par):
                acc += W[i, j] * a[j]
            g[i] = acc - y[i]
        _gram(W, 1.0, cg, G)
        _cholesky_solve(G, g)
        for j in range(n_par):
            acc = 0.0
            for i in range(m):
                acc += W[i, j] * g[i]
            a[j] -= cg * acc
    for j in range(n_par):                      # projection into the box around a_nominal
        a_hat[j] = min(max(a[j], box[0, j]), box[1, j])


@jit
def _command(chain, gains, a_hat, q, u, q_ini, K, v):
    """Eqs. (26a)-(26c): u = w + J_hat^+ (v - J_hat w), w = K (q_ini - q_mid), J_hat at q_mid.

    v is the estimated velocity the reference model asks for over the period; one solve
    gives the range part (26b) and the null-space part (26c).  J_hat^+ = J_hat^T (J_hat
    J_hat^T + mu^2 I)^-1 with mu^2 = damping^2 (1 - (sigma_min / threshold)^2) below the
    threshold; u is scaled as a whole to the joint velocity limit.  ``u`` holds the
    previous command on entry and the new one on return.
    Returns (sigma_min, saturated, OK or SINGULAR).
    """
    mu_max, threshold, vmax, h = gains[4], gains[5], gains[6], gains[7]
    m, n = v.shape[0], q.shape[0]
    q_mid = np.empty(n)
    w = np.empty(n)
    for j in range(n):
        q_mid[j] = q[j] + 0.5 * h * u[j]
        w[j] = K * (q_ini[j] - q_mid[j])
    J_hat = np.empty((m, n))
    chain_jacobian(chain, q_mid, a_hat, J_hat)
    rhs = v.copy()
    for i in range(m):                           # v - J_hat w
        acc = 0.0
        for j in range(n):
            acc += J_hat[i, j] * w[j]
        rhs[i] -= acc
    G = np.empty((m, m))
    _gram(J_hat, 0.0, 1.0, G)                    # J_hat J_hat^T
    smallest = _smallest_eigenvalue(G)
    sigma = math.sqrt(smallest) if smallest > 0.0 else 0.0
    if sigma < threshold:
        if sigma == 0.0 and mu_max == 0.0:
            return sigma, False, SINGULAR
        mu2 = mu_max * mu_max * (1.0 - (sigma / threshold) ** 2)
        for i in range(m):
            G[i, i] += mu2
    _cholesky_solve(G, rhs)
    return sigma, scaled_command(J_hat, rhs, w, vmax, u), OK


@jit
def _moved(chain, a_hat, q, q_m, x_m, phi_m, x):
    """Move x_m, measured at q_m, to q: x = x_m + (Phi(q) - Phi(q_m)) a_hat.

    Exact up to a - a_hat, since positions are linear in the lengths; phi_m = Phi(q_m).
    """
    phi = np.empty_like(phi_m)
    chain_param_matrix(chain, q, phi)
    for i in range(x.shape[0]):
        acc = 0.0
        for j in range(phi.shape[1]):
            acc += (phi[i, j] - phi_m[i, j]) * a_hat[j]
        x[i] = x_m[i] + acc


@jit
def state_views(state, m, n, l):  # noqa: E741
    """Name the parts of the law's state, one buffer (one argument of the compiled tick).

    Returns views (a_hat, box, e, dx_hat, x_low, phi_low, phi_prev, u, q_ini): the estimate,
    its bounds (2 x l), e and Delta x_hat of the last tick, the low-passed x and Phi (m x l),
    Phi at the last measurement, the command (n) and the home pose.
    """
    ml = m * l
    a_hat, box = state[:l], state[l:3 * l].reshape(2, l)
    e, dx_hat, x_low = state[3 * l:3 * l + m], state[3 * l + m:3 * l + 2 * m], \
        state[3 * l + 2 * m:3 * l + 3 * m]
    rest = state[3 * l + 3 * m:]
    phi_low, phi_prev = rest[:ml].reshape(m, l), rest[ml:2 * ml].reshape(m, l)
    u, q_ini = rest[2 * ml:2 * ml + n], rest[2 * ml + n:2 * ml + 2 * n]
    return a_hat, box, e, dx_hat, x_low, phi_low, phi_prev, u, q_ini


def state_size(m: int, n: int, l: int) -> int:  # noqa: E741
    """Return the length of the state buffer of ``state_views``."""
    return 3 * l + 3 * m + 2 * m * l + 2 * n


@jit
def _tick(chain, gains, state, inputs, m, n, l):  # noqa: E741
    """One control tick: Eqs. (7), (14) or (17'), (4), (6), (26d), (26a)-(26c).

    ``inputs`` = (q, q_m, x_m, x_d, x_d_next, x_d_m, xdot_d, e21, e22, dt_m, age, K, prime):
    q (and its rate, in the command u when priming) at the tick's time t; q_m and x_m at
    the measurement's time t_m = t - age (dt_m after the last one); x_d at t, t + h and t_m,
    xdot_d at t (priming only); the error model's step for the tick (e21, e22); Eq. (27)'s
    K; prime 1 to start afresh.  The state (``state_views``) is updated in place.
    Returns (V, sigma_min, saturated, OK or SINGULAR).
    """
    a_hat, box, e, dx_hat, x_low, phi_low, phi_prev, u, q_ini = state_views(state, m, n, l)
    q, q_m, task = inputs[:n], inputs[n:2 * n], inputs[2 * n:]
    x_m, x_d, x_d_next, x_d_m, xdot_d = (task[:m], task[m:2 * m], task[2 * m:3 * m],
                                         task[3 * m:4 * m], task[4 * m:5 * m])
    e21, e22, dt_m, age, K, prime = task[5 * m], task[5 * m + 1], task[5 * m + 2], \
        task[5 * m + 3], task[5 * m + 4], task[5 * m + 5] != 0.0
    k1, k3, lam, h, i21, i22 = gains[0], gains[1], gains[3], gains[7], gains[8], gains[9]
    phi = np.empty((m, l))
    chain_param_matrix(chain, q_m, phi)
    x = x_m.copy()
    if age > 0.0:     # x moved to t by the commands sent since t_m
        _moved(chain, a_hat, q, q_m, x_m, phi, x)
    if prime:         # filters at zero output; Eq. (14): Delta x_hat = J_hat q_dot - x_dot_d
        phi_low[:, :] = phi
        x_low[:] = x_m
        phi_prev[:, :] = phi
        J_hat = np.empty((m, n))
        chain_jacobian(chain, q, a_hat, J_hat)
        for i in range(m):
            acc = 0.0
            for j in range(n):
                acc += J_hat[i, j] * u[j]
            dx_hat[i] = acc - xdot_d[i]
            e[i] = x[i] - x_d[i]                          # Eq. (7)
    else:
        for i in range(m):
            dx_hat[i] = e21 * e[i] + e22 * dx_hat[i]      # Eq. (17'), exact over the tick
            e[i] = x[i] - x_d[i]                          # Eq. (7)
        if dt_m > NEW_MEASUREMENT:                        # filters and (26d) in its time
            W = np.empty((m, l))
            y = np.empty(m)
            high_pass(phi_low, phi, lam, dt_m, W)         # Eq. (6): W = lambda (Phi - Z)
            high_pass(x_low, x_m, lam, dt_m, y)           # Eq. (4): y = lambda (x - z)
            if gains[10] != 0.0:
                e_m = e.copy() if age == 0.0 else x_m - x_d_m
                _adapt(gains, a_hat, box, phi - phi_prev, W, y, e_m, dx_hat, dt_m, age)
            phi_prev[:, :] = phi
    v = np.empty(m)   # the reference model's displacement over [t, t + h], per second
    for i in range(m):
        v[i] = (x_d_next[i] - x_d[i] + i21 * e[i] + i22 * dx_hat[i]) / h
    sigma, saturated, code = _command(chain, gains, a_hat, q, u, q_ini, K, v)
    return _lyapunov(e, dx_hat, k1, k3), sigma, saturated, code


# The compiled tick contains the kinematics and filter kernels it calls: rebuild it when they
# change (numba checks only this file).
refresh_stale_kernels((_tick, _command, _moved), (kinematics, filters), 'law.depends')


class AdaptiveLaw:
    """Discrete-time adaptive tracking controller, Eqs. (26a)-(26d), (27); no ROS.

    Parameters
    ----------
    model : SerialArm           the kinematic structure; its lengths are estimated
    path : Path                 the reference x_d = p(tau)
    a_nominal : sequence of l   a_hat(0) = a_k^n, m
    q_ini : sequence of n       home pose of Eq. (23), rad
    config : LawConfig
    rate_hz : float             the nominal control rate; each step uses the actual elapsed time
    held_params : indices       parameters held at a_nominal (unobservable ones, Robot.structure)
    idle_joints : indices       joints commanded 0 (no effect on the position, Robot.structure)
    a_upper_extra : sequence of l, optional
                                added to the upper bound of each estimate's box (m): an
                                offset that carries an unknown tool may grow by the tool's
                                length beyond a_bound_ratio of its nominal value
    joint_limits : (lower, upper), optional
                                the joints' position limits (rad, n each): the command
                                stage keeps every joint joint_limit_margin inside them
                                (core/joint_limits.py); None: no limits
    """

    MAX_GAP = 0.25   # s; a longer gap between ticks is taken for a clock jump, not a stall

    def __init__(self, model: ArmModel, path: Path, a_nominal: Sequence[float],
                 q_ini: Sequence[float], config: LawConfig, rate_hz: float, *,
                 held_params: Sequence[int] = (), idle_joints: Sequence[int] = (),
                 a_upper_extra: Optional[Sequence[float]] = None,
                 joint_limits: Optional[Tuple[Sequence[float], Sequence[float]]] = None):
        if not isinstance(model, SerialArm):
            raise LawError(f'model must be a SerialArm (an ArmModel with a chain), got '
                           f'{type(model).__name__}')
        if not isinstance(path, Path):
            raise LawError(f'path must be a Path, got {type(path).__name__}')
        try:
            check_vector('a_nominal', a_nominal, model.l)
            check_vector('q_ini', q_ini, model.n)
        except ModelError as err:
            raise LawError(str(err)) from None
        if a_upper_extra is None:
            a_upper_extra = (0.0,) * model.l
        try:
            check_vector('a_upper_extra', a_upper_extra, model.l)
        except ModelError as err:
            raise LawError(str(err)) from None
        if min(a_upper_extra) < 0.0:
            raise LawError(f'a_upper_extra must be >= 0, got {list(a_upper_extra)}')
        self.a_upper_extra = tuple(float(v) for v in a_upper_extra)
        if min(a_nominal) <= 0.0:
            raise LawError(f'a_nominal must be > 0, got {list(a_nominal)}')
        if not (isinstance(rate_hz, (int, float)) and math.isfinite(rate_hz) and rate_hz > 0):
            raise LawError(f'rate_hz must be a finite number > 0, got {rate_hz!r}')
        for name, idx, size in (('held_params', held_params, model.l),
                                ('idle_joints', idle_joints, model.n)):
            if not all(isinstance(i, int) and 0 <= i < size for i in idx):
                raise LawError(f'{name} must be indices in [0, {size}), got {list(idx)}')
        self._held_params, self._idle = tuple(held_params), tuple(idle_joints)
        if joint_limits is not None:
            try:
                lower, upper = joint_limits
                check_vector('joint_limits lower', lower, model.n)
                check_vector('joint_limits upper', upper, model.n)
            except (ModelError, TypeError, ValueError) as err:
                raise LawError(f'joint_limits must be (lower, upper), {model.n} finite values '
                               f'each: {err}') from None
            self.joint_limits = (tuple(map(float, lower)), tuple(map(float, upper)))
        else:
            self.joint_limits = None
        self._limits = None          # the command stage of the limits (set_config builds it)
        self._limit_cut_until = -math.inf
        # the path is given in the sensor's frame; the law tracks in the base's axes (section 13)
        path = self._framed(path)
        self.model, self.path = model, path
        # path_start 'current': each fresh start (first step, reset) anchors the path at the
        # arm's position (Path.anchor); a resume after hold() keeps the anchored path.
        self._template = path
        self._floating = getattr(path, 'start', 'center') == 'current'
        self.a_nominal = tuple(float(v) for v in a_nominal)
        self.q_ini = tuple(float(v) for v in q_ini)
        self.rate_hz = float(rate_hz)
        self.h = 1.0 / self.rate_hz
        self._dims = (model.m, model.n, model.l)
        self._state = np.zeros(state_size(*self._dims))
        (self._a_hat, self._box, self._e, self._dx_hat, self._x_low, self._phi_low,
         self._phi_prev, self._u, self._q_home) = state_views(self._state, *self._dims)
        self._q_home[:] = self.q_ini
        self._homing = False     # an approach runs: its end pose becomes the home of Eq. (23)
        self._K = 0.0            # the last K of Eq. (27)
        self._k_fade = (0.0, 0.0)   # (K, duration): a path change fades the old K out
        # task position: the return at the last period end, the last tick's (cycle time, q),
        # whether a self-motion past return_tolerance added the time-to-go return (sec. 15)
        self._return_seen, self._cycle, self._return_on = None, None, False
        self._return_tail = None   # (K, t): the time-to-go return's last K, faded after T
        self._hist = collections.deque(maxlen=HISTORY)   # (start time, command) sent
        self._path_clock = PathClock(path)
        self.config = None
        self._primed = False
        self._servo = None
        self._lag_estimate, self._lag_last = 0.0, None
        self._lag_syf = self._lag_sff = self._lag_syy = 0.0
        self._lag_skip, self._lag_since = 0, None
        self._lag_forget = math.exp(-LAG_EVERY * self.h / LAG_MEMORY)
        self.fusion = TipFilter(model.m, model.l, held=held_params)   # core/fusion.py
        self.fusion.repair = self._repair
        # the joint states' times and Phi(q) while the tip filter keeps the start (_repair)
        self._start_joints = ([], [], [])
        self.last_update: Optional[Update] = None   # what the newest sample did
        self.n_outliers = 0
        self._t_sample = -math.inf                # the newest sample's time
        self._a_pull, self._pull_next = None, -math.inf   # (_pull_a)
        self._frame_seen = None                   # the sensor frame of the state (_follow_frame)
        self._joint_noise = JointNoise(model.n)   # the joint states' own noise
        # task: pose (core/orientation.py): R_d(t), the held start orientation, ee_pose's
        self._orient: Optional[orientation.OrientationReference] = None
        self._R_hold = self._R_meas = self._R_target = None
        self._R_traj = None       # reference_trajectory's (times, rotations), for a re-prime
        # Eq. (23)'s home after a turn of R_d (section 14.6): the turns it has followed, and
        # the phase of the last tick while one waits for the next period's start
        self._home_turns = 0
        self._home_phase = None
        self.set_config(config)
        self.reset()

    # ----------------------------------------------------------------- control
    def set_config(self, config: LawConfig) -> None:
        """Apply new gains; raise LawError and keep the old ones if not stable at this rate."""
        if not isinstance(config, LawConfig):
            raise LawError(f'config must be a LawConfig, got {type(config).__name__}')
        why = stable_rate_range(config, self.rate_hz)
        if why:
            raise LawError(why)
        self._check_task(config)
        c = config
        self._error_model = ErrorModel(c.k1 * c.k2 + c.k3, c.k1 + c.k2)
        self._nominal = self._error_model.coeffs(self.h)
        _, _, i21, i22 = self._nominal
        values = dict(vars(c), h=self.h, i21=i21, i22=i22)
        self._gains = np.array([float(values[name]) for name in GAINS])
        b = c.a_bound_ratio
        self._box[0] = [a * (1.0 - b) for a in self.a_nominal]
        self._box[1] = [a * (1.0 + b) + x for a, x in zip(self.a_nominal, self.a_upper_extra)]
        for p in self._held_params:             # a zero-width box: the projection holds them
            self._box[:, p] = self.a_nominal[p]
        if self.joint_limits is not None:
            try:
                self._limits = joint_limits.limit_stage(*self.joint_limits, c)
            except ValueError as err:
                raise LawError(str(err)) from None
            self._limit_prm = self._limits.prm(self.h, c.max_joint_velocity, c.damping,
                                               c.singular_threshold)
        self._set_task(config)
        self.config = config
        self.fusion.sensor_noise, self.fusion.gate = c.sensor_noise, c.sensor_outlier_gate
        was = self.fusion.calibrating
        try:
            self.fusion.configure(c.sensor_frame_rpy, c.estimate_sensor_frame,
                                  c.sensor_stamp_error, c.estimate_stamp_error,
                                  c.max_stamp_error)
        except ValueError as err:
            raise LawError(str(err)) from None
        if self.fusion.calibrating:
            warm_kernels()        # their first call loads them (0.4 s): not in a control tick
        if self.fusion.calibrating != was or self.config is None:
            # the path in the base's axes or not (section 13): re-primed where the arm is
            self._template, self.path = self._framed(self._template), self._framed(self.path)
            if getattr(self, 'status', None) is Status.TRACKING:
                self.hold()
        self._set_servo(c.actuator_time_constant or (
            self._lag_estimate if c.estimate_actuator_lag else 0.0))
        clock_path = self._path_clock.path
        if clock_path.periodic and not isinstance(clock_path, Approach):
            self._path_clock.duration = self._ramp()    # (an approach has its own ramp, a
            # streamed reference none: its time is the clock's)
        if self._primed:
            np.clip(self._a_hat, self._box[0], self._box[1], out=self._a_hat)

    def task_refused(self, c: LawConfig) -> Optional[str]:
        """Return why the task settings of ``c`` do not fit the arm or the path, or None."""
        if c.task != 'pose':
            return None
        if self.model.m != 3:
            return f'task pose needs a spatial arm (m = 3), this one has m = {self.model.m}'
        if c.orientation_reference == 'path' and orientation.plane_normal(self.path) is None:
            return ('orientation_reference path needs a path in a plane (the path library), '
                    'not a streamed reference')
        return None

    def _check_task(self, c: LawConfig) -> None:
        why = self.task_refused(c)
        if why:
            raise LawError(why)

    def _set_task(self, c: LawConfig) -> None:
        """Check and apply the task settings of ``c`` (task: pose, core/orientation.py).

        A new orientation reference or orientation_rpy while tracking turns R_d from where it
        is, within reference_max_angular_speed; a change of task re-primes.
        """
        old = self.config
        if old is not None and old.task != c.task and self.status is Status.TRACKING:
            self.hold()
        if c.task != 'pose':
            self._orient = None
            return
        if self._orient is None:
            self._orient = orientation.OrientationReference(c.reference_max_angular_speed)
        self._pose_prm = np.array((math.exp(-c.orientation_gain * self.h), c.orientation_weight,
                                   self.h, c.damping, c.singular_threshold,
                                   c.max_joint_velocity))
        self._orient.max_angular_speed = c.reference_max_angular_speed
        if (old is not None and self._orient.active and self._primed
                and (old.orientation_reference, old.orientation_rpy)
                != (c.orientation_reference, c.orientation_rpy)):
            R_now = self._orient.at(self._t_prev)
            self._orient.set_goal(self._orientation_goal(R_now, c), self._t_prev)

    def set_orientation_goal(self, xyzw: Sequence[float]) -> None:
        """Turn the tool to the orientation of quaternion (x, y, z, w) (task pose).

        A streamed target's orientation (reference_pose): it replaces orientation_reference's
        goal until reset(), reached from where R_d is within reference_max_angular_speed.
        """
        if self._orient is None:
            raise LawError('an orientation goal needs task pose')
        try:
            R = _orientation.quaternion_matrix(xyzw)
        except (_orientation.OrientationError, TypeError, ValueError) as err:
            raise LawError(f'orientation goal: {err}') from None
        self._R_target = R
        if self._orient.active and self._primed:
            self._orient.set_goal(R, self._t_prev)

    def orientation_trajectory(self, t_start: float, times: Sequence[float],
                               quats: Sequence[Sequence[float]]):
        """Plan R_d through timed orientations (reference_trajectory, task pose); not taken yet.

        ``times``: law times of the points, ``quats`` their (x, y, z, w). From R_d at
        t_r = max(t_start, the newest time R_d was asked for) with its angular velocity
        (orientation.OrientationTrajectory). Returns the plan for :meth:`follow_orientation`
        (None while not tracking: the points are taken when tracking starts). Raises
        trajectory.TrajectoryRejected (bad_orientation, over_limits, empty), nothing changed.
        """
        if self._orient is None:
            raise LawError('an orientation trajectory needs task pose')
        try:
            Rs = [_orientation.quaternion_matrix(qk) for qk in quats]
        except (_orientation.OrientationError, TypeError, ValueError) as err:
            raise TrajectoryRejected(TrajectoryKind.BAD_ORIENTATION, str(err)) from None
        if len(Rs) != len(times):
            raise TrajectoryRejected(TrajectoryKind.BAD_ORIENTATION,
                                     f'{len(Rs)} orientations for {len(times)} points')
        if not (self._orient.active and self._primed):
            return (list(times), Rs, None)
        t_r = max(float(t_start), self._t_prev + self.h)
        plan = _orientation.OrientationTrajectory(
            t_r, self._orient.at(t_r), self._orient.angular_velocity(t_r), times, Rs,
            self.config.reference_max_angular_speed)
        return (list(times), Rs, plan)

    def follow_orientation(self, planned) -> None:
        """Take what :meth:`orientation_trajectory` planned: R_d follows it to its last point.

        Its last orientation is then the goal, in place of orientation_reference's, until a
        reset (as a streamed reference_pose's); a re-prime joins the rest of it from the tool.
        """
        times, Rs, plan = planned
        self._R_traj = (times, Rs)
        self._R_target = Rs[-1]
        if plan is not None:
            self._orient.follow(plan)

    def _rejoin_orientation(self, t: float, R_now) -> None:
        """After a (re-)prime: the rest of the trajectory's orientations from the tool, at rest.

        Nothing left after t, or the rest too fast from here: the min-jerk turn to its last
        point that the prime planned stays.
        """
        times, Rs = self._R_traj
        try:
            self._orient.follow(_orientation.OrientationTrajectory(
                t, R_now, np.zeros(3), times, Rs, self.config.reference_max_angular_speed))
        except TrajectoryRejected:
            pass

    def _orientation_goal(self, R_from, c: LawConfig):
        """Return the goal orientation of ``orientation_reference``; R_from: where R_d is."""
        if self._R_target is not None:         # a streamed target's own orientation
            return self._R_target
        if c.orientation_reference == 'fixed':
            return orientation.rpy_matrix(c.orientation_rpy)
        if c.orientation_reference == 'path':
            return orientation.align_z(R_from, orientation.plane_normal(self.path))
        if self._R_hold is None:          # hold: the orientation where tracking started
            self._R_hold = np.array(R_from, dtype=float)
        return self._R_hold

    def _tool_correction(self, q_m) -> np.ndarray:
        """C with the tool's R = R(q) C: I for the model, R(q_m)^T R_m for ee_pose's R_m.

        A measured R_m of the joints q_m is R(q_m) R_tool; R(q) R(q_m)^T R_m is then the
        tool at the tick's joints q, whatever R_tool (the turn since is the chain's, exact).
        """
        if self.config.orientation_source != 'measured':
            return _EYE3
        if self._R_meas is None:
            raise LawError('orientation_source measured: no measured orientation given '
                           '(step(..., orientation=(x, y, z, w)))')
        return orientation.rotation(self.model, q_m).T @ self._R_meas

    def _tool_rotation(self, q, q_m) -> np.ndarray:
        """R at the tick's joints q: the model's, or ee_pose's moved from q_m to q."""
        return orientation.rotation(self.model, q) @ self._tool_correction(q_m)

    def _pose_stage(self, t, q, q_m, u_prev, x_d, x_d_next, K):
        """Compute the combined law's command for the tick (derivation, section 14), in place.

        The position rows are ``_tick``'s reference model (as ``_limit_stage`` rebuilds
        them), the orientation rows take the error phi = log(R_d R^T) to
        exp(-k_o h) phi over the period (orientation.pose_kernel).  Returns (sigma_min,
        saturated, e_o, q_d).
        """
        g, ref = self._gains, self._orient
        R_d = ref.at(t)
        v_p = (np.subtract(x_d_next, x_d) + g[8] * self._e + g[9] * self._dx_hat) / self.h
        e_o = np.empty(3)
        sigma, saturated, code = orientation.pose_kernel(
            self.model.chain, self._a_hat, np.asarray(q, dtype=float), u_prev, self._q_home,
            K, v_p, R_d, ref.at(t + self.h), self._tool_correction(q_m), self._pose_prm,
            self._u, e_o)
        if code:
            raise LawError('the pose Jacobian is singular and damping is 0')
        return sigma, saturated, tuple(e_o.tolist()), orientation.quaternion(R_d)

    @property
    def home(self) -> Tuple[float, ...]:
        """Eq. (23)'s home, the joints the repeatability term returns to (q_ini until moved)."""
        return tuple(self._q_home.tolist())

    @property
    def orientation_reference(self) -> Optional[orientation.OrientationReference]:
        """R_d(t) with task: pose (None with task: position)."""
        return self._orient

    def _framed(self, path):
        """Return ``path`` turned into the base's axes by the tip filter's sensor frame.

        Only while the filter calibrates (else the path itself, as before issue 25), and
        periodic paths only: a streamed reference is taken as it comes.
        """
        if isinstance(path, SensorFramePath):
            path = path.inner
        f = getattr(self, 'fusion', None)
        if f is None or not f.calibrating or not path.periodic:
            return path
        return SensorFramePath(path, self._sensor_frame)

    @property
    def sensor_frame(self):
        """M (base to sensor axes) while the law tracks in the base's axes, else None.

        ``desired()`` and ``StepResult.x_d`` are then M^T p: M x_d is the path point in the
        sensor frame (frame_id), where ee_pose is.
        """
        return self._sensor_frame()

    def _sensor_frame(self):
        """M, base to sensor frame, while the law acts on M^T x_hat; None: the identity."""
        f = self.fusion
        if not (self.config.sensor_fusion and f.calibrating):
            return None
        return f.frame

    def _ramp(self) -> float:
        c = self.config
        return c.smooth_start_duration if c.smooth_start else 0.0

    def set_path(self, path: Path) -> None:
        """Track ``path`` from now on: the next step starts it afresh where the arm is.

        a_hat is kept; the path time restarts at 0 and, the arm away from the new path's
        first point, the law approaches it first (core/reference.Approach).
        """
        if not isinstance(path, Path):
            raise LawError(f'path must be a Path, got {type(path).__name__}')
        path = self._framed(path)
        if (self._orient is not None and self.config.orientation_reference == 'path'
                and orientation.plane_normal(path) is None):
            raise LawError('orientation_reference path needs a path in a plane (the path '
                           'library), not a streamed reference')
        self._template = self.path = path
        self._floating = getattr(path, 'start', 'center') == 'current'
        self._tau = 0.0
        self._resume = False
        self._return_seen, self._cycle, self._return_on = None, None, False
        self._return_tail = None   # (K, t): the time-to-go return's last K, faded after T
        if self.status is Status.TRACKING:
            self.status = Status.WAITING
            self._k_fade = (self._K, 0.0)    # the moving arm's null-space motion fades out

    @property
    def approach(self) -> Optional[Approach]:
        """The approach x_d follows since the last start, or None (it started on the path)."""
        p = self._path_clock.path
        return p if isinstance(p, Approach) else None

    def _start_reference(self, t: float, q, qdot, x: np.ndarray, tau0: float) -> None:
        """Start x_d at clock time t: the path from tau0, or an approach to it (issue 11)."""
        clock, c = self._path_clock, self.config
        self._cycle = None     # a period end is one the law has run through
        if not self.path.periodic:    # a streamed reference starts at the arm, moving with it
            J = np.empty((self.model.m, self.model.n))
            chain_jacobian(self.model.chain, np.array(q, dtype=float), self._a_hat, J)
            self.path.restart(x.tolist(), (J @ np.array(qdot, dtype=float)).tolist(), t)
            clock.follow(self.path, 0.0)
            clock.restart(t, 0.0)
            self._homing = False
            self._k_fade = (0.0, 0.0)
            return
        target = self.path.position(tau0)
        distance = math.dist(x.tolist(), target)
        fade = self._k_fade[0]
        if distance <= c.approach_distance:
            clock.follow(self.path, self._ramp())
            clock.restart(t, tau0)
            self._k_fade = (fade, max(self._ramp(), 10 * self.h))
            self._homing = False
            return
        J = np.empty((self.model.m, self.model.n))
        chain_jacobian(self.model.chain, np.array(q, dtype=float), self._a_hat, J)
        direction = (np.array(target) - x) / distance
        gain = float(np.max(np.abs(np.linalg.pinv(J) @ direction)))
        v0 = J @ np.array(qdot, dtype=float)
        duration = approach_duration(distance, float(np.linalg.norm(v0)), c.approach_speed,
                                     gain, c.max_joint_velocity, c.max_joint_acceleration,
                                     self.h)
        clock.follow(Approach(self.path, x.tolist(), v0.tolist(), tau0, duration,
                              self._ramp()), 0.0)
        clock.restart(t, 0.0)
        self._homing = True
        self._k_fade = (fade, duration)

    def _set_servo(self, T: float) -> None:
        """Plan for a servo of time constant T from now on (0 or below one period: none)."""
        old = self._servo
        if T < self.h and not self.config.actuator_time_constant:
            T = 0.0        # an estimate below one period is left to the ideal law
        if old is not None and old.T == T:
            return
        self._servo = ServoModel.make(T, self.h) if T > 0.0 else None
        if self._servo is not None and old is None and self._primed:
            # switched on while tracking: the arm moves at the last command
            self._qdot_model = list(self._hist[-1][1])
            self._plan_prev = self._u.tolist()

    @property
    def actuator_lag(self) -> float:
        """The servo time constant the law plans for now, s: the configured or estimated one."""
        return 0.0 if self._servo is None else self._servo.T

    @property
    def actuator_lag_estimate(self) -> float:
        """The online estimate of the servo's time constant, s (section 10 of the derivation)."""
        return self._lag_estimate

    def _identify(self, t_q: float, qdot: Sequence[float]) -> None:
        """Update the least-squares estimate of the servo's time constant from q_dot samples.

        Over one period with the command u held, q_dot(t1) - q_dot(t0) = theta (u - q_dot(t0)),
        theta = 1 - exp(-h / T); u is the mean of the commands sent over [t0, t1].
        theta_hat = S_yf / S_ff over all joints, with sums that forget in LAG_MEMORY;
        samples not about one period apart are skipped.  One pair of consecutive samples in
        LAG_EVERY ticks is used, which keeps the cost per tick small.  The estimate is planned
        for only once it has been above one period and the fit has explained the data,
        R^2 = S_yf^2 / (S_ff S_yy) >= LAG_FIT, for LAG_TRUST without a break (velocities that
        no first-order servo made, e.g. noise, leave the ideal law in charge); pairs next to a
        late tick are skipped.
        """
        last = self._lag_last
        if last is None:
            self._lag_last = (t_q, qdot)
            return
        self._lag_last, self._lag_skip = None, LAG_EVERY - 2   # the next pair LAG_EVERY on
        t0, v0 = last
        span = t_q - t0
        if abs(span - self.h) > 0.25 * self.h:
            return
        start, u = self._hist[-1]
        if start > t0 + NEW_MEASUREMENT:          # a command started inside: their mean
            u = [0.0] * len(u)
            for overlap, c in self._held(t0, t_q):
                for j, cj in enumerate(c):
                    u[j] += cj * overlap / span
        syf = sff = syy = 0.0
        for v1, a, c in zip(qdot, v0, u):
            f, y = c - a, v1 - a
            syf += y * f
            sff += f * f
            syy += y * y
        forget = self._lag_forget
        syf = self._lag_syf = forget * self._lag_syf + syf
        sff = self._lag_sff = forget * self._lag_sff + sff
        syy = self._lag_syy = forget * self._lag_syy + syy
        if sff < LAG_EXCITATION or syf <= 0.0:
            return
        if syf >= sff:                              # theta >= 1: no lag (the ideal arm)
            self._lag_estimate, self._lag_since = 0.0, None
            if self._servo is not None and not self.config.actuator_time_constant:
                self._set_servo(0.0)
            return
        T = min(-self.h / math.log1p(-syf / sff), 1.0)
        self._lag_estimate = T
        if T < self.h or syf * syf < LAG_FIT * sff * syy:
            self._lag_since, T = None, 0.0
        elif self._lag_since is None:
            self._lag_since = t_q
        if self._lag_since is None or t_q - self._lag_since < LAG_TRUST:
            T = 0.0                                 # not trusted (yet)
        if not self.config.actuator_time_constant:
            self._set_servo(T)

    def set_a_hat(self, a_hat: Sequence[float]) -> None:
        """Start from ``a_hat`` (m, a stored estimate), not a_nominal; projected into the box.

        Parameters held at nominal (unobservable ones) stay nominal: their box is a point.
        """
        check_vector('a_hat', a_hat, self.model.l)
        self._a_hat[:] = [float(v) for v in a_hat]
        np.clip(self._a_hat, self._box[0], self._box[1], out=self._a_hat)

    def reset(self) -> None:
        """Return a_hat to nominal and restart the filters and the path time."""
        self._a_hat[:] = self.a_nominal
        self._q_home[:] = self.q_ini
        self._tau = 0.0
        self._resume = False
        self._k_fade = (0.0, 0.0)
        self._homing = False
        self._return_seen, self._cycle, self._return_on = None, None, False
        self._return_tail = None   # (K, t): the time-to-go return's last K, faded after T
        self.fusion.reset()
        self._start_joints = ([], [], [])
        self._t_sample = -math.inf
        self._a_pull, self._pull_next = None, -math.inf
        self._frame_seen = None
        self._R_hold = self._R_target = self._R_traj = None
        # the turns planned so far were from before: q_ini is the home again
        self._home_turns = 0 if self._orient is None else self._orient.turns
        self._home_phase = None
        self.status = Status.WAITING

    def hold(self) -> None:
        """Mark the arm as stopped: re-prime at the next step, on the path where the arm is.

        The arm may coast for a while after the last command (a plant holds it until its
        timeout), so the path resumes at the point nearest the arm near where it stopped
        (``Path.nearest``), not at the frozen path time.
        """
        if self.status is Status.TRACKING:
            self.status = Status.WAITING
            self._resume = True

    @property
    def a_hat(self) -> List[float]:
        """The current estimate a_hat, in metres (a copy)."""
        return self._a_hat.tolist()

    def desired(self, t: float) -> Tuple[float, ...]:
        """Return x_d at time ``t`` on the current path-time clock (after the first step)."""
        return tuple(self._path_clock.position(t)[1])

    def lyapunov(self, e, dx_hat, a_true=None) -> float:
        """V = |Delta x_hat + k1 e|^2 / 2 + k3 |e|^2 / 2 + |a - a_hat|^2 / 2 (docs, Eq. V)."""
        V = _lyapunov(np.asarray(e, dtype=float), np.asarray(dx_hat, dtype=float),
                      self.config.k1, self.config.k3)
        if a_true is not None:
            V += 0.5 * sum((a - b) ** 2 for a, b in zip(a_true, self._a_hat.tolist()))
        return V

    def step(self, t: float, q: Sequence[float], qdot: Sequence[float],
             x: Sequence[float], t_q: Optional[float] = None,
             t_x: Optional[float] = None,
             q_x: Optional[Sequence[float]] = None,
             qdot_x: Optional[Sequence[float]] = None,
             joints_at=None, q_x_error: Optional[Sequence[float]] = None,
             orientation: Optional[Sequence[float]] = None) -> StepResult:
        """Take the measurement and return the command for the period starting at ``t`` (s).

        ``t_q`` and ``t_x`` are the times at which q (with q_dot) and x were
        measured, if older than ``t`` (transport delay, a slower sensor): the law
        moves them to ``t`` by the commands it sent since, q + int u dt and
        x + (Phi(q(t)) - Phi(q(t_x))) a_hat, so a delay does not bias e.
        ``q_x``: the joints at ``t_x`` from the joint states (the encoders, not the commands
        sent), when the caller has them, and ``qdot_x`` their velocity then (for the stamp
        error's estimate; default: the newest q_dot); ``joints_at(t)``, when the caller keeps
        the joint states, returns (q, q_dot) at any recent t (the sample's instant believed
        from the stamp error's estimate; default: q_x moved there by the commands sent).
        ``q_x_error``: a bound per joint (rad) on q_x's error, when the caller interpolated
        it between joint states (docs/derivation.md, section 11, "The pose's joints"): it
        weighs the sample.
        A sample newer than the last one is weighed by the
        tip filter (``sensor_fusion``, core/fusion.py) and an outlier is dropped: the law then
        acts on the estimate, never on the raw sample.
        ``orientation``: the measured tool orientation of x (a quaternion x, y, z, w), used
        with task: pose and orientation_source measured.
        """
        m = self.model
        if orientation is not None:
            try:
                self._R_meas = _orientation.quaternion_matrix(orientation)
            except (_orientation.OrientationError, TypeError, ValueError) as err:
                raise LawError(f'orientation: {err}') from None
        try:   # one sum per vector is finite iff every entry is (or it overflowed: reject)
            ok = (len(q) == m.n and len(qdot) == m.n and len(x) == m.m and math.isfinite(
                sum(q) + sum(qdot) + sum(x) + t + (t_q or 0.0) + (t_x or 0.0)))
        except TypeError:
            ok = False
        if not ok:
            try:
                check_vector('q', q, m.n)
                check_vector('qdot', qdot, m.n)
                check_vector('x', x, m.m)
                for name, v in (('t', t), ('t_q', t_q), ('t_x', t_x)):
                    if v is not None:
                        check_vector(name, (v,), 1)
            except (ModelError, TypeError) as err:
                raise LawError(str(err)) from None
            raise LawError('inputs overflow: ' + repr((t, q, qdot, x)))
        status = self.status
        if status is _FAULT:
            raise LawError('the law is in FAULT after a non-finite internal state; call reset()')
        prime = status is not _TRACKING
        if prime:
            self._hist.clear()
            self._hist.append((-math.inf, list(qdot)))
        else:
            dt = t - self._t_prev
            if not 0.0 < dt <= self.MAX_GAP:
                # The clock jumped (backwards, or by more than any stall): the arm did not.
                # Re-base every stored time so this tick counts as one nominal period.
                self._rebase(dt - self.h)
                dt = self.h
        # The measurement (q_m, x_m) at t_m, and q moved to t by the commands sent since.
        t_q = t if t_q is None else min(t_q, t)
        t_m = t if t_x is None else min(t_x, t)
        if prime or (self.config.estimate_actuator_lag and dt > 1.25 * self.h):
            # a late tick: its samples and commands need not line up, skip a few pairs
            self._lag_last, self._lag_skip = None, 0 if prime else 2 * LAG_EVERY
        elif self.config.estimate_actuator_lag:
            if self._lag_skip:
                self._lag_skip -= 1
            elif self._lag_last is None or t_q > self._lag_last[0] + NEW_MEASUREMENT:
                self._identify(t_q, qdot)               # a new velocity sample
        q_now = self._advance(q, t_q, t, qdot) if t_q < t else q
        if q_x is not None:
            if len(q_x) != m.n or not math.isfinite(sum(q_x)):
                try:
                    check_vector('q_x', q_x, m.n)
                except (ModelError, TypeError) as err:
                    raise LawError(str(err)) from None
                raise LawError('inputs overflow: ' + repr(q_x))
            q_m = q_x
        else:
            q_m = self._advance(q, t_q, t_m, qdot) if t_m != t_q else q
        if self.config.sensor_fusion:
            if prime:
                self._joint_noise.reset()
            self._joint_noise.add(t_q, q)
            x, t_m, q_m = self._fuse(x, t_m, q_m, q, t_q, t_m if t_x is None else t_x,
                                     qdot if qdot_x is None else qdot_x, joints_at,
                                     q_x_error, qdot)
        try:
            out = self._compute(t, q_now, qdot, q_m, x, t_m, prime, None if prime else dt)
        except (OverflowError, ZeroDivisionError, ValueError) as err:
            self.status = Status.FAULT
            raise LawError(f'numerical failure in the law step: {err}') from None
        if not math.isfinite(sum(out.qdot_cmd) + sum(out.a_hat) + out.V):
            self.status = Status.FAULT
            raise LawError('non-finite value in the law state; halted')
        return out

    # ---------------------------------------------------------------- internals
    def _fuse(self, x, t_m, q_m, q, t_q, stamp=None, qdot_m=None, joints_at=None,
              q_error=None, qdot=None):
        """Weigh a new sample in the tip filter; return its estimate (x, t_q, q) at ``t_q``.

        The filter's model (core/fusion.py) gives the tip at the newest joint state, the
        instant ``t_q``: a sample seen before, or dropped, changes nothing. With a sensor
        frame (section 13) the estimate is returned in the base's axes, M^T x_hat, as the
        path is (``_framed``); ``stamp`` is the sample's own stamp (t_m may be clamped to
        the newest joints), ``qdot_m`` the joint velocity at t_m (Phi_dot for the stamp),
        ``qdot`` the measured one at t_q.
        """
        f, (mdim, _, l) = self.fusion, self._dims  # noqa: E741
        phi = np.empty((mdim, l))
        # a sample not seen before, by its own stamp: one stamped after the newest joints
        # (a stamp error, issue 25) has t_m clamped to t_q, which grows every tick, and was
        # fused again at each (mocap, 20 ms late: 4 times; the residuals' second
        # differences of the repeats are 0, the noise estimate collapsed, the EKF diverged)
        key = t_m if stamp is None else stamp
        if key > self._t_sample + NEW_MEASUREMENT:
            self._t_sample = key
            offset = 0.0 if stamp is None else stamp - t_m
            if f.stamp_error and f.calibrating:
                # the joints of the instant the sample is believed taken (stamp - delta), by
                # the commands sent (exact for a velocity-driven arm): only delta's error is
                # left to the linearisation (docs/derivation.md, section 13)
                t_j = min(t_m + offset - f.stamp_error, t_q)
                if joints_at is not None:      # the measured joints of that instant
                    q_m, qdot_m = joints_at(t_j)
                else:
                    q_m = self._advance(list(q_m), t_m, t_j, qdot_m)
                    qdot_m = self._command_at(t_j, qdot_m)
                offset = stamp - t_j
            qa = np.array(q_m, dtype=float)
            chain_param_matrix(self.model.chain, qa, phi)
            phi_dot = None
            if f.calibrating and qdot_m is not None:
                phi_dot = self._phi_dot(qa, qdot_m)
            var_q = self._joint_noise.variance
            joint_var = pair_var = 0.0
            pair = q_error is not None and max(q_error) > 0.0
            if (var_q is not None or pair) and f.primed:
                J = np.empty((mdim, self.model.n))
                chain_jacobian(self.model.chain, np.array(q_m, dtype=float),
                               np.ascontiguousarray(f.a), J)
                JJ = J * J
                if var_q is not None:           # sum_j (dx/dq_j)^2 sigma_j^2, per axis
                    joint_var = float(np.sum(JJ * var_q)) / mdim
                if pair:      # an error uniform within +-bound: variance bound^2 / 3
                    pair_var = float(np.sum(JJ * np.square(q_error))) / (3.0 * mdim)
            upd = f.update(t_m, x, phi, self._a_hat, self._length_sigmas(), phi_dot,
                           offset, joint_var=joint_var, pair_var=pair_var, stamp=stamp)
            self.last_update = upd
            if not upd.accepted:
                self.n_outliers += 1
        chain_param_matrix(self.model.chain, np.array(q, dtype=float), phi)
        ts, phis, rates = self._start_joints
        if f.replaying:
            t0 = f.start_time
            if ts and t0 is not None and ts[0] < t0 - 1.0:
                # the filter started over (TipFilter._reopen): the old start's joints go
                k = bisect.bisect_left(ts, t0 - 1.0)
                del ts[:k], phis[:k], rates[:k]
            if not ts or t_q > ts[-1]:
                ts.append(t_q)
                phis.append(phi.copy())
                # the measured velocity: a servo's lag is in it, not in the command
                rates.append(self._phi_dot(np.array(q, dtype=float),
                                           [0.0] * self.model.n if qdot is None else qdot))
        elif ts:
            self._start_joints = ([], [], [])
        if f.calibrating and self.config.adaptation:
            self._pull_a(t_q)
        x_hat = f.estimate(phi)
        if self._sensor_frame() is not None:
            x_hat = f.to_base(x_hat)
            self._follow_frame(f.frame)
        return x_hat.tolist(), t_q, q

    def _follow_frame(self, F) -> None:
        """Carry the law's base-axes state into a new estimate of the sensor frame.

        The law acts on x_hat_b = F^T x_hat and p_b = F^T p. A new F is a change of the
        coordinates, not a motion: the state that holds base-axes vectors from before (e,
        Delta x_hat, the low-passed x of Eq. (4)) is mapped by F_new^T F_old with it.
        Unmapped, a turn of F by dF read as a motion |dF| |x| of the tip: on the Panda's
        tilted turn the EKF's F moved up to 0.2 deg a tick (1.7 mm at 0.5 m), Eq. (4)'s y
        took it for a velocity, (26d) drove a_hat from bound to bound and the command
        accelerated at 2175 rad/s^2 (docs/derivation.md, section 13).
        """
        seen = self._frame_seen
        self._frame_seen = F.copy()
        if seen is None or not self._primed or np.array_equal(seen, F):
            return
        R = F.T @ seen
        for v in (self._e, self._dx_hat, self._x_low):
            v[:] = R @ v
        self._path_clock.forget()      # x_d = F^T p of the old F (3 deg: 20 mm for a tick)

    def _length_sigmas(self) -> List[float]:
        """Return the tip filter's prior sigma of each length (m): half its box's reach.

        Calibrating, the reach is the box's larger side from the nominal: with an unknown
        tool (``a_upper_extra``) the upper one. Without the tool's room the Panda's flange
        offset (0.107 m nominal, 0.225 true with the 0.10 m tool) was 4.4 sigma off its
        prior, and with both calibrations estimated the start's EKF explained the tool by a
        stamp error and a turn: 23 ms and 4 deg at an exact sensor, 6 mm of error in the
        first period. The linear filter keeps a_bound_ratio's half (with the tool's room the
        Panda's camera circle fitted its parameters worse, 2.31 -> 2.54 mm, and the mocap's
        3rd period moved by 0.001 mm).
        """
        b = self.config.a_bound_ratio
        room = self.a_upper_extra if self.fusion.calibrating else (0.0,) * len(self.a_nominal)
        return [max(0.5 * (b * a + x), 1e-3) for a, x in zip(self.a_nominal, room)]

    def _pull_a(self, t) -> None:
        """Pull a_hat to the calibrating tip filter's lengths where they are significant.

        (26d) adapts a_hat from the tracking error, and while the calibration is unknown
        (the start) that error holds the frame's and the stamp's share too: a_hat is bent
        by it and takes periods to come back (planar, 20 ms late, both estimated: 24 mm
        off after 3 s, the filter's a_theta 0.00 mm). The filter's lengths are fitted
        with the calibration. In the eigenvectors of their covariance, a component with
        sigma below PULL_LEARNT of its prior and a_hat's difference over PULL_SIGNIFICANT
        sigma is taken over, min-jerk over PULL_SPAN, so the command stays smooth. While
        the truth is within 3 of those sigmas of a_theta, each such component's distance to
        it never exceeds its value at the pull's start and ends lower (docs/derivation.md,
        section 13: V is not raised).
        """
        a_hat = self._a_hat
        pull = self._a_pull
        if pull is not None:
            t0, delta, done = pull
            u = min(max((t - t0) / PULL_SPAN, 0.0), 1.0)
            frac = min_jerk(u)[0]
            a_hat += (frac - done) * delta
            np.clip(a_hat, self._box[0], self._box[1], out=a_hat)
            self._a_pull = None if u >= 1.0 else (t0, delta, frac)
            return
        f = self.fusion
        if f.replaying or not f.primed or t < self._pull_next:
            return
        self._pull_next = t + PULL_EVERY
        l = self.model.l  # noqa: E741
        free = np.flatnonzero(np.diag(f.P)[:l] > 0.0)
        if not free.size:
            return
        th = f.theta if f.theta_used is None else f.theta_used
        sigmas = self._length_sigmas()
        prior = min(sigmas[i] for i in free)
        lam, vec = np.linalg.eigh(f.P[np.ix_(free, free)])
        sig = np.sqrt(np.maximum(lam, 0.0))
        d = vec.T @ (th[free] - a_hat[free])
        take = (sig < PULL_LEARNT * prior) & (np.abs(d) > PULL_SIGNIFICANT * sig)
        if take.any():
            delta = np.zeros(l)
            delta[free] = vec[:, take] @ d[take]
            self._a_pull = (t, delta, 0.0)

    def _repair(self, stamp, delta):
        """Return (Phi, Phi_dot, offset) of the joint states at stamp - delta, or None.

        From the joint states kept while the tip filter keeps the start (its replay,
        core/fusion.TipFilter._replay): in the interval [t_k-1, t_k) that holds the instant,
        Phi_dot is that of the joint velocity measured at t_k (a velocity-driven arm's: the
        command held over the interval), and Phi is Phi(q_k-1) moved along it; past the
        newest, the newest. Not the slope of two measured Phi: with noisy joints that is the
        noise over a tick, (n_k - n_k-1) / h, and its n_k is the sample's own residual's:
        1e-4 rad at 1 kHz biased delta_hat by 1.3 ms, and the paper's cardioid was 1.2 mm off
        after the first period, both estimated (docs/derivation.md, section 13).
        """
        ts, phis, rates = self._start_joints
        t = stamp - delta
        if len(ts) < 2 or t < ts[0]:
            return None
        k = min(max(bisect.bisect_right(ts, t), 1), len(ts) - 1)
        t = min(t, ts[-1])
        return phis[k - 1] + (t - ts[k - 1]) * rates[k], rates[k], stamp - t

    def _phi_dot(self, q: np.ndarray, qdot) -> np.ndarray:
        """Return dPhi/dt at joints q moving at ``qdot``: a central difference along it."""
        hs = PHI_DOT_STEP * np.array(qdot, dtype=float)
        m, l = self._dims[0], self._dims[2]  # noqa: E741
        p1, p0 = np.empty((m, l)), np.empty((m, l))
        chain_param_matrix(self.model.chain, q + hs, p1)
        chain_param_matrix(self.model.chain, q - hs, p0)
        return (p1 - p0) / (2.0 * PHI_DOT_STEP)

    def _command_at(self, t, default):
        """Return the joint velocity command held at ``t`` (``default`` before the first)."""
        for start, u in reversed(self._hist):
            if start <= t:
                return default if start == -math.inf else u
        return default

    def _watch_return(self, clock, tau, q) -> None:
        """Task position: turn on the time-to-go return past ``return_tolerance``.

        At each period end a self-motion N (q - home) above it adds the time-to-go return
        of section 14.5 from then on (docs/derivation.md, section 15). N = I - J_hat^+ J_hat
        at q: the part of the return that null-space motion can make; the rest is the task
        error's (adaptation off: 8 mm off the path, 0.019 rad). The switch is made at the
        period's start, where the term is zero until T/2: K stays continuous. It stays on
        until the path changes or the law is reset.
        """
        cyc = clock.path.cycle(tau)[0]
        q = np.asarray(q, dtype=float)
        last, self._cycle = self._cycle, (cyc, q)
        if cyc < 0.0 or last is None:
            return
        T = self.path.period
        end = math.floor(cyc / T) * T
        if not last[0] < end <= cyc:
            return
        # q is linear over a tick (one command held): q at the period end itself, not at the
        # tick after it (100 Hz on the Panda circle: 8 ms late, 1.2e-3 rad more)
        q_end = last[1] + (end - last[0]) / (cyc - last[0]) * (q - last[1])
        back = q_end - self._q_home
        J = np.empty((self.model.m, self.model.n))
        chain_jacobian(self.model.chain, q_end, self._a_hat, J)
        s = back - np.linalg.pinv(J) @ (J @ back)
        self._return_seen = (float(np.linalg.norm(back)), float(np.linalg.norm(s)))
        if self._return_seen[1] > self.config.return_tolerance:
            self._return_on = True

    @property
    def period_return(self) -> Tuple[Optional[Tuple[float, float]], bool]:
        """Task position: the last period end's return and whether the time-to-go one is on.

        ((|q - home|, |N (q - home)|) at the last period end (rad), or None before one;
        whether the time-to-go return is on since a self-motion past ``return_tolerance``).
        """
        return self._return_seen, self._return_on

    def _compute(self, t, q, qdot, q_m, x_m, t_m, prime, dt) -> StepResult:
        """Gather the path's values and the error model's for ``_tick``; store; report."""
        clock = self._path_clock
        if prime:
            x = np.array(x_m, dtype=float)    # the arm's position now
            if t_m < t:
                phi_m = np.empty_like(self._phi_low)
                q_m_arr = np.array(q_m, dtype=float)
                chain_param_matrix(self.model.chain, q_m_arr, phi_m)
                _moved(self.model.chain, self._a_hat, np.array(q, dtype=float), q_m_arr,
                       np.array(x_m, dtype=float), phi_m, x)
            if self._resume:     # the path point nearest where the arm is now
                self._tau = self.path.nearest(x.tolist(), self._tau)
                self._resume = False
            elif self._floating:    # path_start: current, a fresh start: the path begins here
                self.path = self._template.anchor(x.tolist())
            self._start_reference(t, q, qdot, x, self._tau)
            if self._orient is not None:     # R_d turns from the tool's R to the goal
                R_now = self._tool_rotation(q, q_m)
                self._orient.set_goal(self._orientation_goal(R_now, self.config), t,
                                      start=R_now)
                if self._R_traj is not None:
                    self._rejoin_orientation(t, R_now)
            tau, x_d, xdot_d, _ = clock.evaluate(t)
            self._u[:] = qdot
            self._qdot_model = list(qdot)       # the arm's velocity now, and the plan's last
            self._plan_prev = list(qdot)
            e21 = e22 = 0.0
        else:
            tau, x_d = clock.position(t)
            xdot_d = x_d
            if self._homing and tau >= clock.path.duration:
                # The approach has reached the path: the pose the arm has there is the home
                # the repeatability term returns to at each period end (Eq. 23: q_ini is
                # the pose of the cycle's start), not a pose away from the path.
                self._q_home[:] = q
                self._homing = False
            e21, e22, _, _ = self._nominal if abs(dt - self.h) < SAME_PERIOD \
                else self._error_model.coeffs(dt)
        c = self.config
        x_d_m = x_d if t_m == t or not c.adaptation else clock.position(t_m)[1]
        tau_next, x_d_next = clock.position(t + self.h)
        # Eq. (27) at the middle of the coming period, time-scaled with the path: after a
        # re-prime where K > 0 the null-space motion ramps in with the path speed, like
        # x_dot_d, instead of jumping (docs/derivation.md, section 8)
        if c.repeatability and not self.path.periodic:
            # no period for Eq. (27): a constant null-space gain, ramped in from each
            # (re-)prime with the smooth start's shape (at full gain a re-prime from rest
            # stepped the command by K |q_ini - q|: 2-3 times the acceleration limit)
            K = c.k_null * ramp_rate(t + 0.5 * self.h - clock.t0, self._ramp())
        elif c.repeatability:
            phase, rate = clock.path.cycle(0.5 * (tau + tau_next))
            scale = clock.rates(t + 0.5 * self.h)[1] * rate
            K = repeat_weight(phase, self.path.period, c.k_max) * scale
            if self._orient is None and not prime:
                self._watch_return(clock, tau, q)
            if (self._orient is not None or self._return_on) and c.k_return > 0.0:
                # the time-to-go return (section 14.5), K h at most RETURN_STEP: one tick's
                # null-space step never goes past q_ini, a tick up to 1 / RETURN_STEP + 1
                # periods long included
                back = return_weight(phase, self.path.period, c.k_return) * scale
                if back > 0.0:
                    K = max(K, min(K + back, RETURN_STEP / self.h))
                    self._return_tail = (K, t)
                elif self._return_tail is not None:
                    # past the period end: K h at RETURN_STEP, cut to 0, stepped the command
                    # by K N (q - home) of what the last ticks left (the Panda's 20 deg
                    # orientation step: 6.2 rad/s^2, 22 with the sensor's calibration
                    # estimated); faded out min-jerk over RETURN_FADE instead
                    k_old, t_old = self._return_tail
                    u_f = max(t - t_old, 0.0) / RETURN_FADE
                    if u_f >= 1.0:
                        self._return_tail = None
                    else:
                        K = max(K, k_old * (1.0 - min_jerk(u_f)[0]))
            if self._k_fade[0]:    # after a path change: the old K fades out, min-jerk
                k_old, span = self._k_fade
                u_f = (t + 0.5 * self.h - clock.t0) / span
                if u_f >= 1.0:
                    self._k_fade = (0.0, 0.0)
                else:
                    K += k_old * (1.0 - min_jerk(max(u_f, 0.0))[0])
        else:
            K = 0.0
        pose = self._orient is not None
        if pose and self.model.n <= 6:
            K = 0.0       # a 6-D task on 6 joints leaves no null space for Eq. (26c)
        elif pose and not prime:
            self._follow_home(t, q, tau)
        self._K = K
        dt_m = 0.0 if prime else t_m - self._t_m
        inputs = np.array((*q, *q_m, *x_m, *x_d, *x_d_next, *x_d_m, *xdot_d, e21, e22, dt_m,
                           t - t_m, K, prime))
        limits = self._limits
        if limits is not None or pose:
            u_prev = self._u.copy()
        if limits is not None:
            adapt = self._gains[10]
            if t < self._limit_cut_until:
                # the task was cut by a limit: the error it leaves is not a model error
                self._gains[10] = 0.0
        V, sigma, saturated, code = _tick(self.model.chain, self._gains, self._state, inputs,
                                          *self._dims)
        if limits is not None:
            self._gains[10] = adapt
        if code == SINGULAR:
            raise LawError('J_hat is singular and damping is 0')
        e_o = q_d = ()
        if pose:
            sigma, saturated, e_o, q_d = self._pose_stage(t, q, q_m, u_prev, x_d, x_d_next, K)
        if limits is not None:
            self._limit_stage(q, u_prev, x_d, x_d_next, K, t, q_m if pose else None)
        if prime or dt_m > NEW_MEASUREMENT:
            self._t_m = t_m
        self._primed = True
        self.status = Status.TRACKING
        for j in () if pose else self._idle:     # task pose: every joint turns the tool
            self._u[j] = 0.0
        u = self._u.tolist()
        if self._servo is not None:
            u, saturated = self._lead(u, prime, dt, saturated)
            if limits is not None:
                u, _ = limits.clamp(u)     # the lead's command too keeps the bounds
        self._hist.append((t, u))
        self._t_prev = t
        if clock.path is not self.path:      # an approach: the path's own time
            tau = clock.path.cycle(tau)[0]
        self._tau = tau
        return StepResult(tuple(u), tuple(self._e.tolist()), tuple(self._dx_hat.tolist()),
                          tuple(self._a_hat.tolist()), V, K, tau, tuple(x_d), saturated,
                          sigma, self.status, e_o, q_d)

    def _follow_home(self, t, q, tau) -> None:
        """Move Eq. (23)'s home to the arm after a turn of R_d (task pose; section 14.6).

        q_ini is a pose of the orientation it started with: after R_d turned, the
        self-motion cannot come back to it. Once the turn is over the home becomes the pose
        at the next period start (a streamed reference, no period: at once), the pose the
        repeatability term pulled nearest q_ini.
        """
        ref = self._orient
        if ref.turns == self._home_turns or t < ref.end:
            self._home_phase = None
            return
        back = 0.0
        if self.path.periodic:
            phase = self._path_clock.path.cycle(tau)[0] % self.path.period
            last, self._home_phase = self._home_phase, phase
            if last is None or phase >= last:
                return               # not at a period start yet
            # the arm at the period start itself: moved back by the command held since
            rate = (tau - self._tau) / (t - self._t_prev) if t > self._t_prev else 0.0
            back = phase / rate if rate > 0.0 else 0.0
        self._q_home[:] = np.asarray(q, dtype=float) - back * self._u
        self._home_turns, self._home_phase = ref.turns, None

    def _limit_stage(self, q, u_prev, x_d, x_d_next, K, t, q_m=None) -> None:
        """Bound the tick's command by the joint limits (core/joint_limits.py, in place).

        v is the task velocity of the tick's reference model, as ``_tick`` computed it. A
        tick whose task the stage cuts holds (26d) for LIMIT_ADAPT_HOLD and, with
        LIMIT_ANTI_WINDUP, sets Delta x_hat back to the realised one (docs/derivation.md,
        section 12: anti-windup).
        """
        g = self._gains

        def v():
            v_p = (np.subtract(x_d_next, x_d) + g[8] * self._e + g[9] * self._dx_hat) / self.h
            if q_m is None:
                return v_p
            # task pose: the orientation rows too, as the pose stage solved them (section 14.6)
            return self._orientation_rows(t, q, q_m, u_prev, v_p)
        code = self._limits.apply(self.model.chain, self._a_hat, q, u_prev, self._u, v, K,
                                  self._q_home, self._limit_prm)
        if code & joint_limits.TASK_CUT:
            self._limit_cut_until = t + LIMIT_ADAPT_HOLD
            # anti-windup: the reference model's state is what the bounded command realises,
            # i21 e + i22 dx_hat = J_hat u h - dx_d (else Eq. 17' winds dx_hat up to
            # -(c0 / c1) e while the arm is held: a lurch when the limit lets go)
            if LIMIT_ANTI_WINDUP:
                self._dx_hat += (self.h / g[9]) * self._limits.cut[:self.model.m]

    def _orientation_rows(self, t, q, q_m, u_prev, v_p):
        """Return (v, rows): [v_p; w_o omega_cmd] and w_o J_o(q_mid), the pose stage's rows."""
        ref, prm = self._orient, self._pose_prm
        alpha, weight = prm[0], prm[1]
        R = self._tool_rotation(q, q_m)
        phi, omega = np.empty(3), np.empty(3)
        orientation.orientation_rate(R, ref.at(t), ref.at(t + self.h), alpha, self.h, phi,
                                     omega)
        q_mid = np.asarray(q, dtype=float) + 0.5 * self.h * np.asarray(u_prev)
        rows = weight * orientation.angular_jacobian(self.model, q_mid)
        return np.concatenate((v_p, weight * omega)), rows

    @property
    def limit_code(self) -> int:
        """What the joint-limit stage did on the last tick (joint_limits bits; 0: nothing)."""
        return 0 if self._limits is None else self._limits.code

    @property
    def limit_report(self) -> Optional[joint_limits.LimitReport]:
        """What the joint-limit stage did on the last tick (None: the law has no limits)."""
        return None if self._limits is None else self._limits.report()

    def _lead(self, plan, prime, dt, saturated):
        """Return the command that makes the servo follow ``plan``, and if it was scaled.

        docs/derivation.md, section 9.  ``plan`` is the velocity the ideal law holds over
        [t, t + h].  The arm's velocity at
        t + h should be the plan moved ahead by delta periods, r = plan + delta (plan -
        plan_prev), which makes the servo's displacement over the period the plan's for
        any plan that changes linearly; the command that reaches r from the modelled
        velocity q_dot_m is u = (r - beta q_dot_m) / (1 - beta).  q_dot_m is the servo model
        driven by the commands sent (moved over the actual tick length dt).
        """
        sm = self._servo
        if not prime:
            b = math.exp(-dt / sm.T) if abs(dt - self.h) >= SAME_PERIOD else sm.beta
            self._qdot_model = [c + (v - c) * b
                                for v, c in zip(self._qdot_model, self._hist[-1][1])]
        gain, beta, delta = sm.gain, sm.beta, sm.delta
        u = [(p + delta * (p - p0) - beta * v) * gain
             for p, p0, v in zip(plan, self._plan_prev, self._qdot_model)]
        self._plan_prev = plan
        peak = max(map(abs, u))
        vmax = self.config.max_joint_velocity
        if peak > vmax:
            u = [v * (vmax / peak) for v in u]
            saturated = True
        return u, saturated

    def _rebase(self, offset: float) -> None:
        """Move every stored time by ``offset`` (a jump of the caller's clock)."""
        self._path_clock.shift(offset)
        self._t_prev += offset
        self._t_m += offset
        self._t_sample += offset
        if self._orient is not None:
            self._orient.shift(offset)
        if self.fusion.t is not None:
            self.fusion.t += offset
        self.fusion.drop_replay()        # the start's stamps and joints no longer line up
        self._start_joints = ([], [], [])
        self._hist = collections.deque(((ts + offset, u) for ts, u in self._hist),
                                       maxlen=self._hist.maxlen)

    def _held(self, lo, hi):
        """Yield (duration, command) of each command held within [lo, hi], newest first.

        Walks the history from the newest command back to the first one that started
        before the interval: the cost is the commands in [lo, hi], not the history length.
        The oldest command kept stands for all before it.
        """
        end = math.inf
        k = len(self._hist)
        for start, u in reversed(self._hist):
            k -= 1
            if k == 0:
                start = -math.inf
            overlap = min(hi, end) - max(lo, start)
            if overlap > 0.0:
                yield overlap, u
            if start <= lo:
                return
            end = start

    def _advance(self, q, t0, t1, qdot=None):
        """Return q moved from time t0 to t1 by the held commands sent (t1 < t0: backwards).

        With a servo model (docs/derivation.md, section 9), forwards: its exact response to
        the commands held since t0, from the measured q_dot at t0; backwards (x older than q):
        q - q_dot (t0 - t1).
        """
        if self._servo is not None:
            if t1 < t0:
                return [a - v * (t0 - t1) for a, v in zip(q, qdot)]
            out, v = list(q), list(qdot)
            for span, u in reversed(list(self._held(t0, t1))):
                out, v = servo_step(out, v, u, span, self._servo.T)
            return out
        sign, lo, hi = (1.0, t0, t1) if t1 >= t0 else (-1.0, t1, t0)
        out = list(q)
        for overlap, u in self._held(lo, hi):
            for j, uj in enumerate(u):
                out[j] += sign * uj * overlap
        return out


_WARM = []     # warm_kernels ran in this process
#: the sensor's calibration not estimated: the tip filter is the linear one of section 11
LINEAR_FILTER = {name: False for name, _ in _params.CALIBRATION_ESTIMATES}


def warm_kernels() -> None:
    """Run the calibrating tip filter's kernels once in this process (core/fusion.py).

    Planar and spatial tip: its EKF step, hold, excitation, blend and noise kernels from the
    2nd and 3rd samples on the model (a sensor_noise fits at once), and a chunk of the
    start's replay. Their first call loads them from numba's cache, 0.4 s in all: in a
    control tick that was a stall, and the live loop with the stamp estimated halted on 10
    outliers in a row in about half the runs of
    test_calibration_nodes.py::test_controller_publishes_its_calibration_estimate_and_diagnoses_it
    (the law configures it at once, when the estimation is turned on).
    """
    if _WARM:
        return
    for m, l in ((2, 3), (3, 4)):  # noqa: E741
        f = TipFilter(m, l, sensor_noise=1e-3, estimate_frame=True, estimate_stamp=True)
        a = [0.2] * l
        for k in range(3):
            phi = np.full((m, l), 1.0 + 0.1 * k)
            f.update(0.01 * k, phi @ np.array(a) + 0.01, phi, a, [0.05] * l,
                     np.full((m, l), 0.1), 0.0, stamp=0.01 * k)
        f._replay()
    _WARM.append(True)


def compile_kernels() -> None:
    """Run every compiled kernel once, so numba compiles it or loads it from its cache.

    scripts/bootstrap calls this for the tree and for install/, so that no node and no test
    waits for a compilation (docs/performance.md gives the times).
    """
    from adaptive_tracker.core.filters import PositionHighPass
    from adaptive_tracker.core.kinematics import DHArm, PlanarArm
    from adaptive_tracker.core.paths import make_path, TiltedCircle
    for arm, path in ((PlanarArm(2), make_path('circle')),
                      (DHArm([0.0, 1.0], [0.3, 0.2], [0.1, 0.0]),
                       TiltedCircle((0.3, 0.0, 0.1), 0.05, 1.0))):
        q, a = [0.1] * arm.n, [0.2] * arm.l
        arm.regressor(q, q)
        arm.jacobian_dot(q, q, a)
        x = arm.fk(q, a)
        # with and without the joint-limit stage (core/joint_limits.py: its kernels too); the
        # linear tip filter whatever the defaults (warm_kernels drives the calibrating one)
        for limits in (None, ([-3.0] * arm.n, [3.0] * arm.n)):
            law = AdaptiveLaw(arm, path, a, q, LawConfig(**LINEAR_FILTER), 100.0,
                              joint_limits=limits)
            law.step(0.0, q, q, x)
            law.step(0.01, q, q, x, t_q=0.005, t_x=0.005)
            law.lyapunov(x, x)
    PositionHighPass(1.0, [0.0]).update([1.0], 0.01)
    warm_kernels()
    # task pose (core/orientation.py): its kernels through the pose law's step
    arm = DHArm([0.0, 1.0, -1.0, 1.0, -1.0, 1.0], [0.3, 0.2, 0.1, 0.1, 0.1, 0.1],
                [0.1, 0.0, 0.1, 0.0, 0.1, 0.0])
    q, a = [0.3] * arm.n, list(arm.lengths)
    x = arm.fk(q, a)
    law = AdaptiveLaw(arm, TiltedCircle((0.3, 0.0, 0.1), 0.05, 1.0), a, q,
                      LawConfig(task='pose', **LINEAR_FILTER), 100.0)
    law.step(0.0, q, [0.0] * arm.n, x)
    law.step(0.01, q, [0.0] * arm.n, x)
    orientation.log(orientation.exp([0.1, 0.2, 0.3]))
    # the limit stage's re-solve runs only with a joint in its zone: its helpers directly
    G = np.array([[2.0, 0.5], [0.5, 1.0]])
    joint_limits._min_eig(G)
    joint_limits._solve_spd(G.copy(), np.array([1.0, 0.0]))

