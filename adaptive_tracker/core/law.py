"""The adaptive tracking law of Xu & Zhou, Eqs. (26a)-(26d) and (27), in discrete time.

docs/derivation.md derives every line; in short, per control tick k at time t_k:

* e = x - x_d (Eq. 7) from the measured end-effector position.
* Delta x_hat = J_hat q_dot_j - x_dot_d (Eq. 14) is carried as the controller
  state ``r``.  Eq. (26b) with the total dJ_hat/dt gives, in the range of J_hat,
  d/dt Delta x_hat = -(k1 + k2) Delta x_hat - (k1 k2 + k3) e, a linear system
  that is stepped exactly (zero-order hold, matrix exponential) over the
  actual elapsed time: no rate limit from it and no drift with late ticks.
* The command over the next period [t_k, t_k + h] is the one whose estimated
  displacement J_hat(q_mid) q_dot h equals the reference model's: the change of
  x_d plus the integral of Delta x_hat.  J_hat is taken at the predicted
  midpoint q_mid, which removes the half-period lag of a held command.
* Eq. (26c) adds (I - J_hat^+ J_hat) K (q_ini - q) with K from Eq. (27).
* Eq. (26d): the regressor integral over the last period is exactly
  Phi(q_k) - Phi(q_{k-1}) (``DPhi``); its e-feedback and the filter term are
  stepped semi-implicitly (two m x m solves), which is the paper's law as the
  period goes to zero and cannot overshoot at low rates.

J_hat^+ is damped near singularities and the command is scaled to the joint
velocity limit; a_hat is projected into a box around the nominal lengths.
Stamped measurements (``t_q``, ``t_x``) are moved to the step's time by the
commands sent since; the filters and (26d) run at the measurement's own time.
A clock jump re-bases the stored times; after ``hold()`` the law resumes at the
path point nearest the arm.
"""

import collections
from dataclasses import dataclass, fields, replace
import enum
import math
from typing import Mapping, NamedTuple, Optional, Sequence, Tuple

from adaptive_tracker.core import params as _params
from adaptive_tracker.core.filters import PositionHighPass
from adaptive_tracker.core.kinematics import ArmModel, check_vector, ModelError
from adaptive_tracker.core.paths import Path, ramp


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
    lam: float = 40.0
    adaptation: bool = True
    repeatability: bool = True
    smooth_start: bool = True
    smooth_start_duration: float = 0.5
    max_joint_velocity: float = 5.0
    damping: float = 0.01
    singular_threshold: float = 0.05
    a_bound_ratio: float = 0.5

    def __post_init__(self):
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

        No smooth start, and estimate bounds wide enough (90 %) never to act: the
        paper's start transient pulls a_hat_1, a_hat_2 down to 0.06 m.
        """
        return replace(cls(smooth_start=False, a_bound_ratio=0.9), **changes)


class StepResult(NamedTuple):
    """What one step returns: the command and its diagnostics."""

    qdot_cmd: Tuple[float, ...]   # joint velocity command, rad/s, held over the next period
    e: Tuple[float, ...]          # tracking error x - x_d, m (Eq. 7)
    dx_hat: Tuple[float, ...]     # Delta x_hat, m/s (Eq. 14)
    a_hat: Tuple[float, ...]      # estimated lengths, m
    V: float                      # known part of the Lyapunov function (docs/derivation.md)
    K: float                      # repeatability weight (Eq. 27)
    path_time: float              # s, the t of x_d(t)
    x_d: Tuple[float, ...]
    saturated: bool               # the command was scaled to max_joint_velocity
    sigma_min: float              # smallest singular value of J_hat, m
    status: Status


_TRACKING, _FAULT = Status.TRACKING, Status.FAULT   # module constants: cheaper than Status.X


def repeat_weight(s: float, period: float, k_max: float) -> float:
    """Eq. (27): K = 0 in the first half of each period, K_max (1 - cos) in the second."""
    tau = s % period
    if tau < 0.5 * period:
        return 0.0
    return k_max * (1.0 - math.cos(math.pi * (tau - 0.5 * period) / period))


class ErrorModel:
    """Exact step of d/dt [e, r] = [[0, 1], [-c0, -c1]] [e, r], r = Delta x_hat.

    c1 = k1 + k2, c0 = k1 k2 + k3.  ``coeffs(h)`` returns the second rows of
    exp(A h) and of its integral over [0, h], from the eigenvalues of A
    (complex arithmetic covers the under-damped case).
    """

    def __init__(self, c0: float, c1: float):
        self.c0, self.c1 = c0, c1
        disc = complex(c1 * c1 - 4.0 * c0) ** 0.5
        self.l1, self.l2 = (-c1 + disc) / 2.0, (-c1 - disc) / 2.0
        # over-damped (the paper's gains): real arithmetic, about 3x cheaper than complex
        self._r1, self._r2 = self.l1.real, self.l2.real
        self._real = (c1 * c1 > 4.0 * c0 and self._r1 - self._r2 > 1e-6 * abs(self._r1))

    def coeffs(self, h: float) -> Tuple[float, float, float, float]:
        """Return (E21, E22, I21, I22): r(h) = E21 e0 + E22 r0, int r = I21 e0 + I22 r0."""
        c0, l1, l2 = self.c0, self.l1, self.l2
        if self._real:
            r1, r2 = self._r1, self._r2
            m1, m2 = math.expm1(r1 * h), math.expm1(r2 * h)
            d = (m1 - m2) / (r1 - r2)
            i1, i2 = m1 / r1, m2 / r2
            di = (i1 - i2) / (r1 - r2)
            k = -self.c1 - r2
            return -c0 * d, 1.0 + m2 + d * k, -c0 * di, i2 + di * k
        if abs(l1 - l2) > 1e-6 * abs(l1):
            x1, x2 = _cexp(l1 * h), _cexp(l2 * h)
            d = (x1 - x2) / (l1 - l2)                 # e^{A h} = x2 I + d (A - l2 I)
            i1, i2 = (x1 - 1.0) / l1, (x2 - 1.0) / l2
            di = (i1 - i2) / (l1 - l2)                # int_0^h of the same
            e22 = x2 + d * (-self.c1 - l2)
            i22 = i2 + di * (-self.c1 - l2)
            return (-c0 * d).real, e22.real, (-c0 * di).real, i22.real
        lam = l1.real   # repeated root: e^{At} = e^{lam t} (I + (A - lam I) t)
        x = math.exp(lam * h)
        e21 = -c0 * h * x
        e22 = x * (1.0 + (-self.c1 - lam) * h)
        i0 = (x - 1.0) / lam                          # int e^{lam t}
        i1 = (x * (lam * h - 1.0) + 1.0) / (lam * lam)  # int t e^{lam t}
        return e21, e22, -c0 * i1, i0 + (-self.c1 - lam) * i1

    def spectral_radius(self, h: float, rho: float) -> float:
        """Largest |eigenvalue| of one sampled period when J J_hat^+ = rho I (gain mismatch)."""
        e21, e22, i21, i22 = self.coeffs(h)
        a, b, c, d = 1.0 + rho * i21, rho * i22, e21, e22
        tr, det = a + d, a * d - b * c
        root = complex(tr * tr - 4.0 * det) ** 0.5
        return max(abs((tr + root) / 2.0), abs((tr - root) / 2.0))


def _cexp(z: complex) -> complex:
    return math.exp(z.real) * complex(math.cos(z.imag), math.sin(z.imag))


RHO_RANGE = (0.5, 2.0)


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
                and all(model.spectral_radius(h, r) < 1.0 - 1e-9 for r in rhos))

    if ok(rate_hz):
        return None
    hi = 1e6
    if not ok(hi):
        return (f'gains k1={config.k1:g}, k2={config.k2:g}, k3={config.k3:g} are unstable '
                'at any rate')
    lo = rate_hz
    for _ in range(60):
        mid = math.sqrt(lo * hi)
        lo, hi = (lo, mid) if ok(mid) else (mid, hi)
    return (f'unstable at rate_hz={rate_hz:g} with k1={config.k1:g}, k2={config.k2:g}, '
            f'k3={config.k3:g}, k_max={config.k_max:g}: stable for rate_hz >= {hi:.3g}')


class AdaptiveLaw:
    """Discrete-time adaptive tracking controller, Eqs. (26a)-(26d), (27); no ROS.

    Parameters
    ----------
    model : ArmModel            the kinematic structure; its parameters are estimated
    path : Path                 the reference x_d(s)
    a_nominal : sequence of l   a_hat(0) = a_k^n, m
    q_ini : sequence of n       home pose of Eq. (23), rad
    config : LawConfig
    rate_hz : float             the nominal control rate; each step uses the actual elapsed time
    """

    MAX_GAP = 0.25   # s; a longer gap between ticks is taken for a clock jump, not a stall

    def __init__(self, model: ArmModel, path: Path, a_nominal: Sequence[float],
                 q_ini: Sequence[float], config: LawConfig, rate_hz: float):
        if not isinstance(model, ArmModel):
            raise LawError(f'model must be an ArmModel, got {type(model).__name__}')
        if not isinstance(path, Path):
            raise LawError(f'path must be a Path, got {type(path).__name__}')
        try:
            check_vector('a_nominal', a_nominal, model.l)
            check_vector('q_ini', q_ini, model.n)
        except ModelError as err:
            raise LawError(str(err)) from None
        if min(a_nominal) <= 0.0:
            raise LawError(f'a_nominal must be > 0, got {list(a_nominal)}')
        if not (isinstance(rate_hz, (int, float)) and math.isfinite(rate_hz) and rate_hz > 0):
            raise LawError(f'rate_hz must be a finite number > 0, got {rate_hz!r}')
        self.model, self.path = model, path
        self.a_nominal = tuple(float(v) for v in a_nominal)
        self.q_ini = tuple(float(v) for v in q_ini)
        self.rate_hz = float(rate_hz)
        self.h = 1.0 / self.rate_hz
        self.config = None
        self._hist = collections.deque(maxlen=256)   # (start time, command) sent
        self._fast = model.m == 2      # the unrolled path; the generic one serves any m
        self._last_position = (math.nan, None)   # (s, x_d(s)) of the last _position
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
        c = config
        self._em = ErrorModel(c.k1 * c.k2 + c.k3, c.k1 + c.k2)
        self._nominal = self._em.coeffs(self.h)
        b = c.a_bound_ratio
        self._a_lo = [a * (1.0 - b) for a in self.a_nominal]
        self._a_hi = [a * (1.0 + b) for a in self.a_nominal]
        self.config = config
        self._ramp_duration = c.smooth_start_duration if c.smooth_start else 0.0
        self._gains_adapt = (c.k1, c.k3, c.gamma, c.adaptation)
        self._gains_finish = (c.k1, c.k3, c.k_max, c.repeatability, c.max_joint_velocity,
                              c.damping, c.singular_threshold)
        if self._primed_state():
            self.a_hat = self._project(self.a_hat)
            for f in (self._fz, self._fZ):
                f.lam = c.lam

    def reset(self) -> None:
        """Return a_hat to nominal and restart the filters and the path time."""
        self.a_hat = list(self.a_nominal)
        self._path_time = 0.0
        self._resume = False
        self.status = Status.WAITING

    def hold(self) -> None:
        """Mark the arm as stopped: re-prime at the next step, on the path where the arm is.

        The arm may coast for a while after the last command (a plant holds it until its
        timeout), so the path resumes at the point nearest the arm within a quarter period
        around where it stopped, not at the frozen path time.
        """
        if self.status is Status.TRACKING:
            self.status = Status.WAITING
            self._resume = True

    def desired(self, t: float) -> Tuple[float, ...]:
        """Return x_d at time ``t`` on the current path-time clock (after the first step)."""
        return tuple(self._position(t)[1])

    def lyapunov(self, e, dx_hat, a_true=None) -> float:
        """V = |Delta x_hat + k1 e|^2 / 2 + k3 |e|^2 / 2 + |a - a_hat|^2 / 2 (docs, Eq. V)."""
        k1, k3 = self.config.k1, self.config.k3
        v = 0.0
        for ei, ri in zip(e, dx_hat):
            si = ri + k1 * ei
            v += 0.5 * si * si + 0.5 * k3 * ei * ei
        if a_true is not None:
            v += 0.5 * sum((a - b) ** 2 for a, b in zip(a_true, self.a_hat))
        return v

    def step(self, t: float, q: Sequence[float], qdot: Sequence[float],
             x: Sequence[float], t_q: Optional[float] = None,
             t_x: Optional[float] = None) -> StepResult:
        """Take the measurement and return the command for the period starting at ``t`` (s).

        ``t_q`` and ``t_x`` are the times at which q (with q_dot) and x were
        measured, if older than ``t`` (transport delay, a slower sensor): the law
        moves them to ``t`` by the commands it sent since, q + int u dt and
        x + (Phi(q(t)) - Phi(q(t_x))) a_hat, so a delay does not bias e.
        """
        m = self.model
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
        if status is _TRACKING:
            dt = t - self._t_prev
            if not 0.0 < dt <= self.MAX_GAP:
                # The clock jumped (backwards, or by more than any stall): the arm did not.
                # Re-base every stored time so this tick counts as one nominal period.
                self._rebase(dt - self.h)
                dt = self.h
        else:
            self._hist.clear()
            self._hist.append((-math.inf, list(qdot)))
        if t_q is None and t_x is None:      # the common case: q and x measured at t
            q_now = list(q)
            x = list(x)
            snap = (t, q_now, x)
        else:
            tq = t if t_q is None else min(t_q, t)
            tx = t if t_x is None else min(t_x, t)
            q_now = self._advance(q, tq, t) if tq < t else list(q)
            q_x = self._advance(q, tq, tx) if tx != tq else q
            snap = (tx, q_x, list(x))        # a consistent measurement at time tx
            if tx < t:
                x = [xi + sum((p1 - p0) * aj for p1, p0, aj in zip(r1, r0, self.a_hat))
                     for xi, r1, r0 in zip(x, m.param_matrix_unchecked(q_now),
                                           m.param_matrix_unchecked(q_x))]
        try:
            if status is not _TRACKING:
                out = self._prime(t, q_now, qdot, x, snap)
            elif self._fast:
                out = self._track2(t, q_now, x, dt, snap)
            else:
                out = self._track(t, q_now, x, dt, snap)
        except (OverflowError, ZeroDivisionError, ValueError) as err:
            self.status = Status.FAULT
            raise LawError(f'numerical failure in the law step: {err}') from None
        if not math.isfinite(sum(out.qdot_cmd) + sum(out.a_hat) + out.V):
            self.status = Status.FAULT
            raise LawError('non-finite value in the law state; halted')
        return out

    # ---------------------------------------------------------------- internals
    def _rebase(self, offset: float) -> None:
        """Move every stored time by ``offset`` (a jump of the caller's clock)."""
        self._t_origin += offset
        self._t_prev += offset
        self._tm += offset
        self._hist = collections.deque(((ts + offset, u) for ts, u in self._hist),
                                       maxlen=self._hist.maxlen)

    def _advance(self, q, t0, t1):
        """Return q moved from time t0 to t1 by the held commands sent (t1 < t0: backwards).

        Walks the history from the newest command back to the first one that started
        before the interval: the cost is the commands in [t0, t1], not the history length.
        """
        sign, lo, hi = (1.0, t0, t1) if t1 >= t0 else (-1.0, t1, t0)
        out = list(q)
        te = math.inf
        k = len(self._hist)
        for ts, u in reversed(self._hist):
            k -= 1
            if k == 0:
                ts = -math.inf            # the oldest command stands for all before it
            dt = min(hi, te) - max(lo, ts)
            if dt > 0.0:
                for j, uj in enumerate(u):
                    out[j] += sign * uj * dt
            if ts <= lo:
                break
            te = ts
        return out

    def _primed_state(self) -> bool:
        return getattr(self, '_fz', None) is not None

    def _path(self, t: float):
        """Path time s(t) and x_d, x_dot_d, x_ddot_d; the ramp restarts at each priming."""
        tau = max(t - self._t_origin, 0.0)
        s, sd, sdd = ramp(tau, self._ramp_duration)   # duration 0: no ramp, s = tau
        s += self._s_origin
        p, dp, ddp = self.path.evaluate(s)
        return s, p, tuple(d * sd for d in dp), tuple(
            dd * sd * sd + d * sdd for d, dd in zip(dp, ddp))

    def _ramp_speed(self, t: float) -> float:
        """Return ds/dt of the path-time ramp at ``t``, 1 after it.

        Eq. (27)'s weight K is scaled by it: the null-space motion is a velocity of the
        time-scaled reference like x_dot_d, so after a re-prime at a path time where K > 0
        it ramps in with the path instead of jumping (docs/derivation.md, section 8).
        """
        tau = t - self._t_origin
        D = self._ramp_duration
        return ramp(max(tau, 0.0), D)[1] if tau < D else 1.0

    def _position(self, t: float):
        """Path time s(t) and x_d(s) only; x_d of the last s is reused (ticks of h repeat it)."""
        tau = t - self._t_origin
        if tau < 0.0:
            tau = 0.0
        D = self._ramp_duration                  # 0 without the smooth start
        s = (tau - 0.5 * D if tau >= D else ramp(tau, D)[0]) + self._s_origin
        last = self._last_position
        if last[0] != s:
            last = self._last_position = (s, self.path.position(s))
        return last

    def _prime(self, t, q, qdot, x, snap) -> StepResult:
        """Start from the measurement: filters at zero, Delta x_hat = J_hat q_dot - x_dot_d."""
        if self._resume:
            self._path_time = self.path.nearest(x, self._path_time)
            self._resume = False
        self._t_origin, self._s_origin = t, self._path_time
        s, xd, vd, _ = self._path(t)
        e = [xi - xdi for xi, xdi in zip(x, xd)]
        self._tm, q_m, x_m = snap
        self._phi = [v for row in self.model.param_matrix_unchecked(q_m) for v in row]
        self._fZ = PositionHighPass(self.config.lam, self._phi)
        self._fz = PositionHighPass(self.config.lam, x_m)
        J = self.model.jacobian(q, self.a_hat)
        r = [sum(Jij * qj for Jij, qj in zip(row, qdot)) - vdi for row, vdi in zip(J, vd)]
        self._u = list(qdot)
        self.status = Status.TRACKING
        return self._finish(t, q, s, xd, e, r)

    def _track(self, t, q, x, dt, snap) -> StepResult:
        # Delta x_hat over the elapsed period, from the stored (e, r).
        e21, e22, _, _ = self._nominal if abs(dt - self.h) < 1e-12 else self._em.coeffs(dt)
        r = [e21 * ei + e22 * ri for ei, ri in zip(self._e, self._r)]
        s, xd, vd, _ = self._path(t)
        e = [xi - xdi for xi, xdi in zip(x, xd)]
        tm, q_m, x_m = snap
        dtm = tm - self._tm
        if dtm > 1e-9:                   # a new measurement: filters and (26d) in its time
            flat = [v for row in self.model.param_matrix_unchecked(q_m) for v in row]
            W = self._fZ.update(flat, dtm)           # lambda (Phi - Z), row-major m x l
            y = self._fz.update(x_m, dtm)            # lambda (x - z)
            if self.config.adaptation:
                e_m = e if tm == t else [
                    xi - xdi for xi, xdi in zip(x_m, self._path(tm)[1])]
                self._adapt(flat, W, y, e_m, r, dtm, t - tm)
            self._phi, self._tm = flat, tm
        return self._finish(t, q, s, xd, e, r)

    def _adapt(self, flat, W, y, e, r, dt, age) -> None:
        """Eq. (26d) over one period, semi-implicit in its stiff terms (docs/derivation.md)."""
        c, mm, ll = self.config, self.model.m, self.model.l
        k1, k3 = c.k1, c.k3
        dphi = [a - b for a, b in zip(flat, self._phi)]        # int Y_k dt over the period
        g = [k1 * (ri + k1 * ei) + k3 * ei for ei, ri in zip(e, r)]
        # (I + c DPhi DPhi^T)^-1 g, with DPhi stretched over the loop's latency age + dt
        stretch = (1.0 + age / dt) ** 2
        g = _solve_gram(dphi, mm, ll, (k1 * k1 + k3) * stretch, g)
        a = [self.a_hat[j] + sum(dphi[i * ll + j] * g[i] for i in range(mm)) for j in range(ll)]
        if c.gamma > 0.0:
            cg = dt * c.gamma
            res = [sum(W[i * ll + j] * a[j] for j in range(ll)) - y[i] for i in range(mm)]
            res = _solve_gram(W, mm, ll, cg, res)               # (I + c W W^T)^-1 (W a - y)
            a = [a[j] - cg * sum(W[i * ll + j] * res[i] for i in range(mm)) for j in range(ll)]
        self.a_hat = self._project(a)

    def _track2(self, t, q, x, dt, snap) -> StepResult:
        """``_track`` for m = 2: the filters and Eq. (26d) in one pass over the parameters.

        Same arithmetic as _track + _adapt (test_core_law and test_reference check to 1e-12);
        the 2 x 2 systems in closed form, the gains unpacked once, no PositionHighPass calls.
        """
        e21, e22, _, _ = self._nominal if abs(dt - self.h) < 1e-12 else self._em.coeffs(dt)
        (e0, e1), (r0, r1) = self._e, self._r
        r0, r1 = e21 * e0 + e22 * r0, e21 * e1 + e22 * r1
        s, xd = self._position(t)
        e0, e1 = x[0] - xd[0], x[1] - xd[1]
        tm, q_m, x_m = snap
        dtm = tm - self._tm
        if dtm > 1e-9:                   # a new measurement: filters and (26d) in its time
            P0, P1 = self.model.param_matrix_unchecked(q_m)
            ll = len(P0)
            fZ, fz = self._fZ, self._fz
            lam = fZ.lam
            b = math.exp(-lam * dtm)      # PositionHighPass.update, both filters, in place
            ob = 1.0 - b
            Z, zx, old = fZ.z, fz.z, self._phi
            xm0, xm1 = x_m[0], x_m[1]
            z0 = b * zx[0] + ob * xm0
            z1 = b * zx[1] + ob * xm1
            zx[0], zx[1] = z0, z1
            k1, k3, gamma, adaptation = self._gains_adapt
            if not adaptation:
                for j in range(2 * ll):
                    Z[j] = b * Z[j] + ob * (P0[j] if j < ll else P1[j - ll])
            else:
                if tm == t:
                    m0, m1 = e0, e1
                else:
                    xdm = self._position(tm)[1]
                    m0, m1 = x_m[0] - xdm[0], x_m[1] - xdm[1]
                D0, D1, W0, W1 = [0.0] * ll, [0.0] * ll, [0.0] * ll, [0.0] * ll
                d00 = d01 = d11 = 0.0
                for j in range(ll):
                    p0, p1 = P0[j], P1[j]
                    zc = b * Z[j] + ob * p0
                    zs = b * Z[ll + j] + ob * p1
                    Z[j], Z[ll + j] = zc, zs
                    W0[j], W1[j] = lam * (p0 - zc), lam * (p1 - zs)   # lambda (Phi - Z)
                    d0, d1 = p0 - old[j], p1 - old[ll + j]            # int Y_k dt
                    D0[j], D1[j] = d0, d1
                    d00 += d0 * d0
                    d01 += d0 * d1
                    d11 += d1 * d1
                g0 = k1 * (r0 + k1 * m0) + k3 * m0
                g1 = k1 * (r1 + k1 * m1) + k3 * m1
                cc = (k1 * k1 + k3) * (1.0 + (t - tm) / dtm) ** 2
                a11, a12, a22 = 1.0 + cc * d00, cc * d01, 1.0 + cc * d11
                det = a11 * a22 - a12 * a12
                h0, h1 = (a22 * g0 - a12 * g1) / det, (a11 * g1 - a12 * g0) / det
                a_hat, lo, hi = self.a_hat, self._a_lo, self._a_hi
                a = [0.0] * ll
                if gamma > 0.0:
                    cg = dtm * gamma
                    b0 = -lam * (xm0 - z0)    # W a - y, with y = lambda (x - z)
                    b1 = -lam * (xm1 - z1)
                    w00 = w01 = w11 = 0.0
                    for j in range(ll):
                        aj = a_hat[j] + D0[j] * h0 + D1[j] * h1
                        a[j] = aj
                        w0, w1 = W0[j], W1[j]
                        b0 += w0 * aj
                        b1 += w1 * aj
                        w00 += w0 * w0
                        w01 += w0 * w1
                        w11 += w1 * w1
                    a11, a12, a22 = 1.0 + cg * w00, cg * w01, 1.0 + cg * w11
                    det = a11 * a22 - a12 * a12
                    z0 = cg * (a22 * b0 - a12 * b1) / det
                    z1 = cg * (a11 * b1 - a12 * b0) / det
                    for j in range(ll):
                        v = a[j] - W0[j] * z0 - W1[j] * z1
                        a[j] = lo[j] if v < lo[j] else hi[j] if v > hi[j] else v
                else:
                    for j in range(ll):
                        v = a_hat[j] + D0[j] * h0 + D1[j] * h1
                        a[j] = lo[j] if v < lo[j] else hi[j] if v > hi[j] else v
                self.a_hat = a
            self._phi, self._tm = P0 + P1, tm
        return self._finish2(t, q, s, xd, e0, e1, r0, r1)

    def _finish2(self, t, q, s, xd, e0, e1, r0, r1) -> StepResult:
        """``_finish`` for m = 2: J_hat, J_hat J_hat^T and J_hat w from one model call."""
        h = self.h
        k1, k3, k_max, repeatability, vmax, mu, eps = self._gains_finish
        _, _, i21, i22 = self._nominal
        s_next, xdn = self._position(t + h)
        v0 = (xdn[0] - xd[0] + i21 * e0 + i22 * r0) / h
        v1 = (xdn[1] - xd[1] + i21 * e1 + i22 * r1) / h
        hh = 0.5 * h
        up = self._u
        n = len(up)
        q_mid = [0.0] * n
        for j in range(n):
            q_mid[j] = q[j] + hh * up[j]
        K = repeat_weight(0.5 * (s + s_next), self.path.period, k_max) if repeatability else 0.0
        if K:
            K *= self._ramp_speed(t + hh)
            qi = self.q_ini
            w = [0.0] * n
            for j in range(n):
                w[j] = K * (qi[j] - q_mid[j])
        else:
            w = None
        (J0, J1), (g00, g01, g11), (jw0, jw1) = self.model.jacobian_gram(q_mid, self.a_hat, w)
        v0 -= jw0
        v1 -= jw1
        lmin = 0.5 * (g00 + g11) - math.sqrt(0.25 * (g00 - g11) ** 2 + g01 * g01)
        sigma = math.sqrt(lmin) if lmin > 0.0 else 0.0
        if sigma < eps:
            if sigma == 0.0 and mu == 0.0:
                raise LawError('J_hat is singular and damping is 0')
            mu2 = mu * mu * (1.0 - (sigma / eps) ** 2)
            g00 += mu2
            g11 += mu2
        det = g00 * g11 - g01 * g01
        z0, z1 = (g11 * v0 - g01 * v1) / det, (g00 * v1 - g01 * v0) / det
        u = [0.0] * n
        peak = 0.0
        for j in range(n):
            uj = J0[j] * z0 + J1[j] * z1
            if w is not None:
                uj += w[j]
            u[j] = uj
            if uj > peak:
                peak = uj
            elif -uj > peak:
                peak = -uj
        saturated = peak > vmax
        if saturated:
            k = vmax / peak
            for j in range(n):
                u[j] *= k
        self._u = u
        self._hist.append((t, u))
        e, r = (e0, e1), (r0, r1)
        self._t_prev, self._e, self._r = t, e, r
        self._path_time = s
        s0, s1 = r0 + k1 * e0, r1 + k1 * e1
        V = 0.5 * (s0 * s0 + s1 * s1) + 0.5 * k3 * (e0 * e0 + e1 * e1)
        return StepResult(tuple(u), e, r, tuple(self.a_hat), V, K, s, xd, saturated, sigma,
                          self.status)

    def _project(self, a):
        return [min(max(v, lo), hi) for v, lo, hi in zip(a, self._a_lo, self._a_hi)]

    def _finish(self, t, q, s, xd, e, r) -> StepResult:
        """Command for [t, t + h]: Eqs. (26a)-(26c) with the exact reference model."""
        c, mdl, h = self.config, self.model, self.h
        n = mdl.n
        _, _, i21, i22 = self._nominal
        s_next, xd_next, _, _ = self._path(t + h)
        # Desired estimated velocity over the period: (x_d(t+h) - x_d(t) + int r) / h.
        v = [(xn - x0 + i21 * ei + i22 * ri) / h for xn, x0, ei, ri in zip(xd_next, xd, e, r)]
        u_prev = self._u
        q_mid = [qi + 0.5 * h * ui for qi, ui in zip(q, u_prev)]
        J = mdl.jacobian_unchecked(q_mid, self.a_hat)
        K = repeat_weight(0.5 * (s + s_next), self.path.period, c.k_max) \
            if c.repeatability else 0.0
        K *= self._ramp_speed(t + 0.5 * h)
        w = [K * (qi0 - qi) for qi0, qi in zip(self.q_ini, q_mid)]
        # u = w + J^+ (v - J w): range part (26b) plus null-space part (26c), one solve.
        rhs = [vi - sum(Jij * wj for Jij, wj in zip(row, w)) for row, vi in zip(J, v)]
        lam_vec, sigma_min = _damped_solve(J, rhs, c.damping, c.singular_threshold)
        u = [w[j] + sum(J[i][j] * lam_vec[i] for i in range(len(J))) for j in range(n)]
        peak = max(abs(ui) for ui in u)
        saturated = peak > c.max_joint_velocity
        if saturated:
            k = c.max_joint_velocity / peak
            u = [ui * k for ui in u]
        self._u = u
        self._hist.append((t, u))
        self._t_prev, self._e, self._r = t, e, r
        self._path_time = s
        return StepResult(tuple(u), tuple(e), tuple(r), tuple(self.a_hat),
                          self.lyapunov(e, r), K, s, tuple(xd), saturated, sigma_min,
                          self.status)


def _solve_gram(M, mm, ll, c, b):
    """Solve (I + c M M^T) z = b for M m x l (row-major), by Cholesky of the m x m matrix."""
    G = [[(1.0 if i == k else 0.0) + c * sum(M[i * ll + j] * M[k * ll + j] for j in range(ll))
          for k in range(mm)] for i in range(mm)]
    return _cholesky_solve(G, b)


def _cholesky_solve(A, b):
    n = len(A)
    if n == 2:
        a, bb, d = A[0][0], A[0][1], A[1][1]
        det = a * d - bb * bb
        return [(d * b[0] - bb * b[1]) / det, (a * b[1] - bb * b[0]) / det]
    L = [[0.0] * n for _ in range(n)]
    for i in range(n):
        for j in range(i + 1):
            acc = A[i][j] - sum(L[i][k] * L[j][k] for k in range(j))
            L[i][j] = math.sqrt(acc) if i == j else acc / L[j][j]
    z = [0.0] * n
    for i in range(n):
        z[i] = (b[i] - sum(L[i][k] * z[k] for k in range(i))) / L[i][i]
    for i in range(n - 1, -1, -1):
        z[i] = (z[i] - sum(L[k][i] * z[k] for k in range(i + 1, n))) / L[i][i]
    return z


def _damped_solve(J, rhs, mu_max, eps):
    """Solve (J J^T + mu^2 I) z = rhs; mu rises continuously as sigma_min(J) falls below eps.

    mu^2 = mu_max^2 (1 - (sigma_min / eps)^2) for sigma_min < eps, else 0
    (Nakamura and Hanafusa's damped least squares with Maciejewski's schedule).
    Returns (z, sigma_min); J^+ rhs = J^T z.
    """
    mm = len(J)
    G = [[sum(a * b for a, b in zip(J[i], J[k])) for k in range(mm)] for i in range(mm)]
    if mm == 2:
        a, b, d = G[0][0], G[0][1], G[1][1]
        lmin = 0.5 * (a + d) - math.sqrt(0.25 * (a - d) ** 2 + b * b)
    else:
        import numpy as np
        lmin = float(np.linalg.eigvalsh(np.array(G))[0])
    sigma = math.sqrt(max(lmin, 0.0))
    if sigma < eps:
        mu2 = mu_max * mu_max * (1.0 - (sigma / eps) ** 2)
        for i in range(mm):
            G[i][i] += mu2
    if sigma == 0.0 and mu_max == 0.0:
        raise LawError('J_hat is singular and damping is 0')
    return _cholesky_solve(G, rhs), sigma
