"""A plain numpy transcription of :class:`adaptive_tracker.core.law.AdaptiveLaw`: the test oracle.

Same state, same priming, same semi-implicit adaptation, same damped pseudo-inverse, same
saturation and projection as ``AdaptiveLaw.step``, written the obvious way: fresh arrays,
``np.linalg.solve`` for the m x m systems, ``np.linalg.svd`` for sigma_min(J_hat), and the
command in the paper's form (26b)-(26c),

    q_dot = J^+ v + (I - J^+ J) K (q_ini - q_mid),   J^+ = J^T (J J^T + mu^2 I)^-1,

where the fast law solves the equivalent w + J^+ (v - J w) once.  The planar kinematics are
the textbook formulas (cumulative angles, a lower-triangular sum for J), a DH arm's are
Spong's and Craig's homogeneous transforms with the geometric Jacobian; other arm models go
through their own ``param_matrix`` / ``jacobian``.  Nothing here is tuned for speed:
``test/test_reference.py`` pins the fast law to it, and ``adaptive_tracker.tools.bench`` times it.

The scalar pieces that are not linear algebra (the exact error-model coefficients, the
repeatability weight, the path and its ramp, the configuration checks) are shared with
``law.py``: they are the definition of the algorithm, not an implementation choice.
"""

import math
from typing import Sequence

import numpy as np

from adaptive_tracker.core.kinematics import ArmModel, DHArm, PlanarArm
from adaptive_tracker.core.law import (
    ErrorModel,
    LawConfig,
    LawError,
    repeat_weight,
    stable_rate_range,
    Status,
    StepResult,
)
from adaptive_tracker.core.paths import Path, PathClock
from adaptive_tracker.core.reference import Approach, approach_duration


def planar_phi(q: np.ndarray) -> np.ndarray:
    """Phi(q) = [[cos theta_i], [sin theta_i]], theta_i = q_1 + ... + q_i (2 x n)."""
    theta = np.cumsum(q)
    return np.vstack([np.cos(theta), np.sin(theta)])


def planar_jacobian(q: np.ndarray, a: np.ndarray) -> np.ndarray:
    """J(q, a)[:, j] = sum_{i >= j} a_i (-sin theta_i, cos theta_i) (2 x n)."""
    theta = np.cumsum(q)
    d = np.vstack([-a * np.sin(theta), a * np.cos(theta)])
    return d @ np.tril(np.ones((len(q), len(q))))


def _rot_x(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])


def _rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def _shift(x: float = 0.0, z: float = 0.0) -> np.ndarray:
    T = np.eye(4)
    T[0, 3], T[2, 3] = x, z
    return T


def dh_frames(table: dict, q: np.ndarray):
    """Return the joint axes, the points on them and the flange position of a DH arm.

    The textbook homogeneous transforms (Spong's standard DH, Craig's modified DH) of the
    table of a :class:`DHArm`; each joint turns about its frame's z axis: z_{i-1} at o_{i-1}
    in the standard convention, z_i at o_i in the modified one.
    """
    T = np.eye(4)
    axes, points = [], []
    for i, qi in enumerate(q):
        theta = qi + table['offset'][i]
        alpha, a, d = table['alpha'][i], table['a'][i], table['d'][i]
        if table['convention'] == 'standard':
            axes.append(T[:3, 2].copy())
            points.append(T[:3, 3].copy())
            T = T @ _rot_z(theta) @ _shift(z=d) @ _shift(x=a) @ _rot_x(alpha)
        else:
            T = T @ _rot_x(alpha) @ _shift(x=a) @ _rot_z(theta)
            axes.append(T[:3, 2].copy())
            points.append(T[:3, 3].copy())
            T = T @ _shift(z=d)
    T = T @ _shift(z=table['flange'])
    return np.array(axes), np.array(points), T[:3, 3].copy()


def dh_phi(model: DHArm, q: np.ndarray) -> np.ndarray:
    """Phi(q), 3 x l: column p is the flange position with length p = 1 and every other 0."""
    cols = []
    for key, row in model.param_entries:
        table = dict(model.table, a=np.zeros(model.n), d=np.zeros(model.n), flange=0.0)
        value = model.table[key] if key == 'flange' else model.table[key][row]
        if key == 'flange':
            table['flange'] = np.sign(value)
        else:
            table[key][row] = np.sign(value)
        cols.append(dh_frames(table, q)[2])
    return np.array(cols).T


def dh_table(model: DHArm, a: np.ndarray) -> dict:
    """Return the model's DH table with its non-zero lengths replaced by the magnitudes a."""
    table = dict(model.table, a=np.array(model.table['a'], float),
                 d=np.array(model.table['d'], float))
    for (key, row), value in zip(model.param_entries, a):
        if key == 'flange':
            table['flange'] = np.sign(model.table['flange']) * value
        else:
            table[key][row] = np.sign(table[key][row]) * value
    return table


def dh_jacobian(model: DHArm, q: np.ndarray, a: np.ndarray) -> np.ndarray:
    """J(q, a), 3 x n: the geometric Jacobian of revolute joints, z_j x (x - o_j)."""
    axes, points, x = dh_frames(dh_table(model, a), q)
    return np.cross(axes, x - points).T


class ReferenceLaw:
    """The discrete adaptive law of ``law.py`` in straightforward numpy.

    Parameters are those of :class:`adaptive_tracker.core.law.AdaptiveLaw`; ``step`` returns the
    same :class:`adaptive_tracker.core.law.StepResult`.
    """

    MAX_GAP = 0.25         # s; a longer gap (or a negative one) is a clock jump
    HISTORY = 256          # commands kept for moving old measurements to the step time

    def __init__(self, model: ArmModel, path: Path, a_nominal: Sequence[float],
                 q_ini: Sequence[float], config: LawConfig, rate_hz: float):
        if not isinstance(model, ArmModel):
            raise LawError(f'model must be an ArmModel, got {type(model).__name__}')
        if not isinstance(path, Path):
            raise LawError(f'path must be a Path, got {type(path).__name__}')
        self.model, self.path = model, path
        self.a_nominal = np.array(a_nominal, dtype=float)
        self.q_ini = np.array(q_ini, dtype=float)
        if self.a_nominal.shape != (model.l,) or self.q_ini.shape != (model.n,):
            raise LawError(f'a_nominal needs {model.l} and q_ini {model.n} entries')
        if not (np.all(np.isfinite(self.a_nominal)) and np.all(np.isfinite(self.q_ini))):
            raise LawError('a_nominal and q_ini must be finite')
        if self.a_nominal.min() <= 0.0:
            raise LawError(f'a_nominal must be > 0, got {list(a_nominal)}')
        if not (isinstance(rate_hz, (int, float)) and math.isfinite(rate_hz) and rate_hz > 0):
            raise LawError(f'rate_hz must be a finite number > 0, got {rate_hz!r}')
        self.rate_hz = float(rate_hz)
        self.h = 1.0 / self.rate_hz
        self.clock = PathClock(path)
        self.set_config(config)
        self.reset()

    def set_config(self, config: LawConfig) -> None:
        """Apply new gains (refused if not stable at this rate); a_hat is re-projected."""
        if not isinstance(config, LawConfig):
            raise LawError(f'config must be a LawConfig, got {type(config).__name__}')
        why = stable_rate_range(config, self.rate_hz)
        if why:
            raise LawError(why)
        self.config = config
        self.clock.duration = config.smooth_start_duration if config.smooth_start else 0.0
        self.error_model = ErrorModel(config.k1 * config.k2 + config.k3, config.k1 + config.k2)
        self.nominal = self.error_model.coeffs(self.h)
        self.a_lo = self.a_nominal * (1.0 - config.a_bound_ratio)
        self.a_hi = self.a_nominal * (1.0 + config.a_bound_ratio)
        if hasattr(self, 'a_hat') and getattr(self, 'Z', None) is not None:
            self.a_hat = np.clip(self.a_hat, self.a_lo, self.a_hi)

    def reset(self) -> None:
        """Return a_hat to nominal and restart the filters and the path time."""
        self.a_hat = self.a_nominal.copy()
        self.home = self.q_ini.copy()
        self.approach = None
        self.path_time = 0.0
        self.resume = False
        self.status = Status.WAITING
        self.Z = self.z = None
        self.history = []

    def hold(self) -> None:
        """Re-prime at the next step, at the path point nearest the arm."""
        if self.status is Status.TRACKING:
            self.status = Status.WAITING
            self.resume = True

    def lyapunov(self, e, dx_hat, a_true=None) -> float:
        """V = |Delta x_hat + k1 e|^2 / 2 + k3 |e|^2 / 2 (+ |a - a_hat|^2 / 2)."""
        e, dx_hat = np.asarray(e, float), np.asarray(dx_hat, float)
        k1, k3 = self.config.k1, self.config.k3
        v = 0.5 * float(np.sum((dx_hat + k1 * e) ** 2)) + 0.5 * k3 * float(np.sum(e ** 2))
        if a_true is not None:
            v += 0.5 * float(np.sum((np.asarray(a_true, float) - self.a_hat) ** 2))
        return v

    # ----------------------------------------------------------------- model
    def phi(self, q: np.ndarray) -> np.ndarray:
        """Phi(q), m x l."""
        if isinstance(self.model, PlanarArm):
            return planar_phi(q)
        if isinstance(self.model, DHArm):
            return dh_phi(self.model, q)
        return np.array(self.model.param_matrix(list(q)), dtype=float)

    def jacobian(self, q: np.ndarray, a: np.ndarray) -> np.ndarray:
        """J_hat(q, a), m x n."""
        if isinstance(self.model, PlanarArm):
            return planar_jacobian(q, a)
        if isinstance(self.model, DHArm):
            return dh_jacobian(self.model, q, a)
        return np.array(self.model.jacobian(list(q), list(a)), dtype=float)

    def reference(self, t: float):
        """Path time tau(t), x_d, x_dot_d (the ramp restarts at each priming)."""
        tau, p, dp, _ = self.clock.evaluate(t)
        return tau, np.array(p), np.array(dp)

    # ------------------------------------------------------------------ step
    def step(self, t: float, q, qdot, x, t_q=None, t_x=None) -> StepResult:
        """Take the measurement and return the command for the period starting at ``t`` (s).

        ``t_q`` and ``t_x`` are the times q (with q_dot) and x were measured, if older
        than ``t``: q is moved to ``t`` by the commands sent since (their history), and x
        by (Phi(q(t)) - Phi(q(t_x))) a_hat.
        """
        q, qdot, x = (np.array(v, dtype=float) for v in (q, qdot, x))
        m = self.model
        if q.shape != (m.n,) or qdot.shape != (m.n,) or x.shape != (m.m,):
            raise LawError(f'q, qdot need {m.n} and x {m.m} entries')
        times = [t] + [v for v in (t_q, t_x) if v is not None]
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qdot)) and np.all(np.isfinite(x))
                and all(math.isfinite(v) for v in times)):
            raise LawError('q, qdot, x and the times must be finite')
        if self.status is Status.FAULT:
            raise LawError('the law is in FAULT after a non-finite internal state; call reset()')
        dt = None
        if self.status is Status.TRACKING:
            dt = t - self.t_prev
            if not 0.0 < dt <= self.MAX_GAP:     # a clock jump: this tick is one period
                offset = dt - self.h
                self.clock.shift(offset)
                self.t_prev += offset
                self.t_meas += offset
                self.history = [(ts + offset, u) for ts, u in self.history]
                dt = self.h
        if self.status is not Status.TRACKING:
            self.history = [(-math.inf, qdot.copy())]
        tq = t if t_q is None else min(t_q, t)
        tx = t if t_x is None else min(t_x, t)
        q_now = self.advance(q, tq, t) if tq < t else q
        q_x = self.advance(q, tq, tx) if tx != tq else q
        snap = (tx, q_x, x)                          # a consistent measurement at time tx
        if tx < t:
            x = x + (self.phi(q_now) - self.phi(q_x)) @ self.a_hat
        with np.errstate(all='ignore'):
            if self.status is Status.WAITING:
                out = self._prime(t, q_now, qdot, x, snap)
            else:
                out = self._track(t, q_now, x, dt, snap)
        if not (np.all(np.isfinite(out.qdot_cmd)) and np.all(np.isfinite(out.a_hat))
                and math.isfinite(out.V)):
            self.status = Status.FAULT
            raise LawError('non-finite value in the law state; halted')
        return out

    def advance(self, q, t0, t1):
        """Return q moved from t0 to t1 by the held commands sent (backwards if t1 < t0).

        Command k acts from its start time to the next one's; the oldest kept one stands
        for all time before it.
        """
        starts = np.array([-math.inf] + [ts for ts, _ in self.history[1:]])
        ends = np.append(starts[1:], math.inf)
        commands = np.array([u for _, u in self.history])
        lo, hi = min(t0, t1), max(t0, t1)
        overlap = np.minimum(hi, ends) - np.maximum(lo, starts)
        moved = np.where(overlap > 0.0, overlap, 0.0) @ commands
        return q + moved if t1 >= t0 else q - moved

    def _prime(self, t, q, qdot, x, snap) -> StepResult:
        """Prime: filters at zero output, Delta x_hat = J_hat q_dot - x_dot_d, u_prev = q_dot."""
        if self.resume:
            self.path_time = self.path.nearest(list(x), self.path_time)
            self.resume = False
        c = self.config
        ramp = c.smooth_start_duration if c.smooth_start else 0.0
        target = np.array(self.path.position(self.path_time))
        distance = float(np.linalg.norm(target - x))
        if distance > c.approach_distance:     # issue 11: approach the path's first point
            J = self.jacobian(q, self.a_hat)
            gain = float(np.max(np.abs(np.linalg.pinv(J) @ ((target - x) / distance))))
            v0 = J @ qdot
            duration = approach_duration(distance, float(np.linalg.norm(v0)),
                                         c.approach_speed, gain, c.max_joint_velocity,
                                         c.max_joint_acceleration, self.h)
            self.approach = Approach(self.path, x, v0, self.path_time, duration, ramp)
            self.clock.follow(self.approach, 0.0)
            self.clock.restart(t, 0.0)
        else:
            self.approach = None
            self.clock.follow(self.path, ramp)
            self.clock.restart(t, self.path_time)
        tau, xd, vd = self.reference(t)
        e = x - xd
        self.t_meas, q_m, x_m = snap
        self.phi_prev = self.phi(q_m)
        self.Z = self.phi_prev.copy()      # low-pass states of Phi and x, started at the input
        self.z = x_m.copy()
        dx_hat = self.jacobian(q, self.a_hat) @ qdot - vd
        self.u = qdot.copy()
        self.status = Status.TRACKING
        return self._finish(t, q, tau, xd, e, dx_hat)

    def _track(self, t, q, x, dt, snap) -> StepResult:
        c = self.config
        if abs(dt - self.h) < 1e-12:
            e21, e22, _, _ = self.nominal
        else:
            e21, e22, _, _ = self.error_model.coeffs(dt)
        dx_hat = e21 * self.e + e22 * self.dx_hat   # exact step of the error model
        tau, xd, vd = self.reference(t)
        if self.approach is not None and tau >= self.approach.duration:
            self.home = q.copy()            # at the path: the pose there is Eq. (23)'s home
            self.approach = None
        e = x - xd
        tm, q_m, x_m = snap
        dtm = tm - self.t_meas
        if dtm > 1e-9:                   # a new measurement: filters and (26d) over its period
            phi = self.phi(q_m)
            b = math.exp(-c.lam * dtm)              # filters of Eqs. (4), (6), exact ZOH
            self.Z = b * self.Z + (1.0 - b) * phi
            self.z = b * self.z + (1.0 - b) * x_m
            W = c.lam * (phi - self.Z)
            y = c.lam * (x_m - self.z)
            if c.adaptation:
                e_m = e if tm == t else x_m - self.reference(tm)[1]
                self._adapt(phi, W, y, e_m, dx_hat, dtm, t - tm)
            self.phi_prev, self.t_meas = phi, tm
        return self._finish(t, q, tau, xd, e, dx_hat)

    def _adapt(self, phi, W, y, e, dx_hat, dt, age) -> None:
        """Eq. (26d) over one period, semi-implicit: two (I + c M M^T) solves.

        DPhi is stretched over the loop latency: its gain is (1 + age / dt)^2.
        """
        c = self.config
        mm = self.model.m
        dphi = phi - self.phi_prev
        g = c.k1 * (dx_hat + c.k1 * e) + c.k3 * e
        G = np.eye(mm) + (c.k1 ** 2 + c.k3) * (1.0 + age / dt) ** 2 * dphi @ dphi.T
        a = self.a_hat + dphi.T @ np.linalg.solve(G, g)
        if c.gamma > 0.0:
            cg = dt * c.gamma
            G = np.eye(mm) + cg * W @ W.T
            a = a - cg * W.T @ np.linalg.solve(G, W @ a - y)
        self.a_hat = np.clip(a, self.a_lo, self.a_hi)

    def _finish(self, t, q, tau, xd, e, dx_hat) -> StepResult:
        """Eqs. (26a)-(26c): J_hat at the predicted midpoint, damped J^+, saturation."""
        c, h = self.config, self.h
        _, _, i21, i22 = self.nominal
        tau_next, xd_next, _ = self.reference(t + h)
        v = (xd_next - xd + i21 * e + i22 * dx_hat) / h
        q_mid = q + 0.5 * h * self.u
        J = self.jacobian(q_mid, self.a_hat)
        sigma = float(np.linalg.svd(J, compute_uv=False)[-1])
        mu2 = c.damping ** 2 * (1.0 - (sigma / c.singular_threshold) ** 2) \
            if sigma < c.singular_threshold else 0.0
        if sigma == 0.0 and c.damping == 0.0:
            self.status = Status.FAULT
            raise LawError('numerical failure in the law step: J_hat is singular and damping '
                           'is 0')
        J_pinv = J.T @ np.linalg.inv(J @ J.T + mu2 * np.eye(len(J)))
        phase, rate = self.clock.path.cycle(0.5 * (tau + tau_next))
        K = repeat_weight(phase, self.path.period, c.k_max) * rate \
            if c.repeatability else 0.0
        K *= self.clock.rates(t + 0.5 * h)[1]    # Eq. (27) time-scaled with the path
        null = np.eye(self.model.n) - J_pinv @ J
        u = J_pinv @ v + null @ (K * (self.home - q_mid))
        return self._command(t, tau, xd, e, dx_hat, K, sigma, u)

    def _command(self, t, tau, xd, e, dx_hat, K, sigma, u) -> StepResult:
        """Scale u to the velocity limit, store the state, build the result."""
        c = self.config
        peak = float(np.max(np.abs(u)))
        saturated = peak > c.max_joint_velocity
        if saturated:
            u = u * (c.max_joint_velocity / peak)
        self.u = u
        self.history = (self.history + [(t, u)])[-self.HISTORY:]
        self.t_prev, self.e, self.dx_hat = t, e, dx_hat
        if self.clock.path is not self.path:          # an approach: the path's own time
            tau = self.clock.path.cycle(tau)[0]
        self.path_time = tau
        return StepResult(tuple(u.tolist()), tuple(e.tolist()), tuple(dx_hat.tolist()),
                          tuple(self.a_hat.tolist()), self.lyapunov(e, dx_hat), K, tau,
                          tuple(xd.tolist()), saturated, sigma, self.status)
