"""The tip estimate: joints and an adapted model between sensor samples, each sample weighed.

docs/derivation.md, section 11. The tip position is linear in the lengths, x = Phi(q) a, so
the joints (fast and precise) and a model predict the tip at every instant. The model is
theta = (a, c), the lengths and an offset c in the sensor's frame, and the filter is a Kalman
filter on

    z_k = H_k theta + v_k,   H_k = [Phi(q_k)  I],   v_k ~ N(0, R I),

with each sample z_k taken at joints q_k (the joint state of the sample's own instant). It
averages the sensor's noise over every sample, and it never sees the law's a_hat: the law's
noise-driven motion of a_hat cannot feed back into it. The estimate of the tip at any
instant with joints q is x_hat = Phi(q) a_theta + c_theta; the law acts on it, every tick,
in place of the raw sample.

* Process noise: c walks by rho^2 |d|^2 + q_w dt per axis between two samples, d the
  predicted displacement (Phi(q_k) - Phi(q_(k-1))) a_theta: what the model does not explain
  (a stamp error, a flexible link, a frame turned) shows as an offset that moves with the
  motion. a walks by THETA_WALK dt. Held (unobservable) lengths keep zero variance.
* Gate: the innovation nu = z - H theta with S = H P H^T + R I; nu^T S^-1 nu > gate^2 is an
  outlier, dropped, and the filter keeps its prediction.
* R = sigma^2: the larger of the datasheet's ``sensor_noise``^2 and sigma^2 learnt from the
  second differences of the residuals r_k = z_k - H_k theta (white noise gives
  Var(r_k - 2 r_(k-1) + r_(k-2)) = 6 sigma^2; the smooth model error cancels).
* rho^2 by covariance matching: E|nu|^2 / m - tr(H P H^T) / m - R = rho^2 |d|^2 for the
  part of P before c's walk, fitted with weights |d|^2.

With an ideal sensor (R ~ 0) the estimate at a sample is the sample: the law of sections 1-10.
"""

import math
from typing import NamedTuple, Optional, Sequence

import numpy as np

from adaptive_tracker.core.kinematics import jit

RHO2_MIN, RHO2_MAX = 0.0, 1.0
#: m^2/s: the offset's random walk that keeps the gain from reaching 0 with a perfect model
Q_WALK = 1e-10
#: m: the prior sigma of the sensor frame's offset c (the first sample places it)
C_PRIOR = 1.0
#: m^2/s: the random walk of every length (a tool changed)
THETA_WALK = 1e-10
#: m^2: the least noise variance the fit assumes (an ideal sensor's floating point)
R_FLOOR = 1e-12
#: averaging constants (samples) of the two variance estimates
NOISE_SPAN = 64.0
RHO_SPAN = 64.0
#: samples before the noise estimate counts: until then the model is not fitted, only
#: placed (a fit with a noise not yet known is overconfident), and no sample is gated
NOISE_WARMUP = 8
#: m: before the noise is known, a sample this far from the prediction is an outlier (a
#: task-space sensor's noise is 0.01-1 mm; a wrong detection is centimetres off)
WARMUP_GATE = 5e-3


class Update(NamedTuple):
    """What one sample did: taken or dropped, and its distance in sigmas."""

    accepted: bool
    distance: float      # sqrt(nu^T S^-1 nu)


class TipFilter:
    """The filter of the module docstring, for an m-dimensional tip and l lengths."""

    def __init__(self, m: int, l: int, sensor_noise: float = 0.0,  # noqa: E741
                 gate: float = 6.0, held: Sequence[int] = ()):
        self.m, self.l = m, l
        self.sensor_noise = sensor_noise
        self.gate = gate
        self.held = tuple(held)
        self.reset()

    def reset(self) -> None:
        """Forget every estimate (a new arm, a reset of a_hat)."""
        self.t: Optional[float] = None           # the last accepted sample's time
        self.theta: Optional[np.ndarray] = None  # (a, c)
        self.P: Optional[np.ndarray] = None
        self._phi: Optional[np.ndarray] = None   # Phi at the last accepted sample
        self._num = self._den = 0.0              # the weighted sums of the rho^2 fit
        self._var_noise, self._n_noise = 0.0, 0
        self._warmup = []                        # the first second differences
        self._last = []                          # (z, H) of the last two accepted samples
        self.consecutive_outliers = 0
        self.joint_var = 0.0      # m^2: the joints' noise seen in the tip, per axis
        self.b = np.zeros(self.m)  # the sample's share of the estimate at its instant

    @property
    def primed(self) -> bool:
        """Whether a sample has placed the model."""
        return self.theta is not None

    @property
    def a(self) -> Optional[np.ndarray]:
        """The model's lengths a_theta (None before the first sample)."""
        return None if self.theta is None else self.theta[:self.l]

    @property
    def rho2(self) -> float:
        """The fitted share of a displacement's square the model does not explain."""
        return min(max(self._num / self._den, RHO2_MIN), RHO2_MAX) if self._den else 0.0

    @property
    def noise_estimate(self) -> Optional[float]:
        """The sensor's sigma (m) learnt from the residuals, None before NOISE_WARMUP.

        The residuals' noise less what the joints' noise explains (``joint_var``).
        """
        if self._n_noise < NOISE_WARMUP:
            return None
        return math.sqrt(max(self._var_noise - self.joint_var, 0.0))

    @property
    def R(self) -> float:  # noqa: N802
        """The noise variance the filter uses, m^2."""
        est = self._var_noise if self._n_noise >= NOISE_WARMUP else 0.0
        return max(self.sensor_noise ** 2, est, R_FLOOR)

    def estimate(self, phi) -> np.ndarray:
        """Return the tip at joints q with Phi(q) = ``phi``: Phi(q) a_theta + c_theta + b."""
        return np.asarray(phi) @ self.theta[:self.l] + self.theta[self.l:] + self.b

    def update(self, t: float, z, phi, a_prior, sigma_a, joint_var: float = 0.0) -> Update:
        """Weigh the sample z taken at ``t`` at joints q with Phi(q) = ``phi``.

        The first sample places the model: a = ``a_prior`` with sigma ``sigma_a`` (the law's
        a_hat and its box), c from the sample. ``joint_var``: the variance per axis (m^2)
        that the joints' noise gives Phi(q) a (the caller's estimate from the joint states).
        """
        self.joint_var = joint_var
        z = np.asarray(z, dtype=float)
        phi = np.asarray(phi, dtype=float)
        m = self.m
        if self.theta is None:
            a0 = np.array(a_prior, dtype=float)
            self.theta = np.concatenate((a0, z - phi @ a0))
            var = np.concatenate((np.asarray(sigma_a, dtype=float) ** 2,
                                  np.full(m, C_PRIOR ** 2)))
            var[list(self.held)] = 0.0
            self.P = np.diag(var)
            self._accept(t, z, phi, 0.0, 0.0, self.R)
            return Update(True, 0.0)
        dt = max(t - self.t, 0.0)
        R = self.R
        warm = self._n_noise >= NOISE_WARMUP
        out = np.empty(4)
        _kalman(self.theta, self.P, phi, self._phi, z, THETA_WALK * dt, self.rho2,
                Q_WALK * dt, R, self.gate if warm else -WARMUP_GATE,
                warm or self.sensor_noise > 0.0, out)
        accepted, distance, excess, d2 = out[0] != 0.0, out[1], out[2], out[3]
        if not accepted:
            self.consecutive_outliers += 1
            return Update(False, distance)
        self.consecutive_outliers = 0
        self._accept(t, z, phi, excess, d2, R)
        self._blend(z, phi)
        return Update(True, distance)

    def _blend(self, z, phi) -> None:
        """At the sample's instant, weigh the model's tip and the sample by their variances.

        The model's tip p = Phi(q) a + c carries the fit's variance H P H^T and the joints'
        noise; the sample the sensor's alone (the residuals' noise less the joints'). With
        precise joints b is about 0 (the model wins); with an exact sensor b = z - p (the
        sample wins): noisy joints never make an exact sensor worse.
        """
        l, m = self.l, self.m  # noqa: E741
        p = phi @ self.theta[:l] + self.theta[l:]
        H = np.concatenate((phi, np.eye(m)), axis=1)
        v_model = float(np.trace(H @ self.P @ H.T)) / m + self.joint_var
        est = self._var_noise if self._n_noise >= NOISE_WARMUP else 0.0
        v_sensor = max(self.sensor_noise ** 2, est - self.joint_var, R_FLOOR)
        self.b = (v_model / (v_model + v_sensor)) * (z - p)

    def _accept(self, t, z, phi, excess, d2, R) -> None:
        """Book a taken sample: the rho^2 fit and the noise estimate."""
        self.t, self._phi = t, phi.copy()
        if d2 > 0.0:
            w = 1.0 / RHO_SPAN
            self._num += w * (excess - self._num)
            self._den += w * (d2 - self._den)
        if len(self._last) == 2:
            (z0, p0), (z1, p1) = self._last
            a = self.theta[:self.l]
            dd = (z - phi @ a) - 2.0 * (z1 - p1 @ a) + (z0 - p0 @ a)   # c cancels
            sample = float(dd @ dd) / (6.0 * self.m)
            if self._n_noise >= NOISE_WARMUP:       # a huge one (a missed outlier) is capped
                sample = min(sample, 9.0 * self._var_noise + R_FLOOR)
                self._var_noise += (sample - self._var_noise) / NOISE_SPAN
            else:        # their median, which one wrong detection cannot move far
                self._warmup.append(sample)
                m = self.m                   # median of chi^2_m / m (Wilson-Hilferty)
                self._var_noise = float(np.median(self._warmup)) / (1 - 2 / (9 * m)) ** 3
            self._n_noise += 1
            self._last = [self._last[1], (z, phi.copy())]
        else:
            self._last.append((z, phi.copy()))


@jit
def _kalman(theta, P, phi, phi_prev, z, walk_a, rho2, walk_t, R, gate, fit, out):
    """One step of the module docstring's filter on theta = (a, c), P in place if taken.

    ``gate`` > 0: the innovation's distance in sigmas that drops a sample; < 0: before the
    noise is known, -gate is a distance in metres. ``fit`` False: c follows the sample, theta
    and P are not fitted. out = (accepted, distance in sigmas, excess, |d|^2): excess is
    |nu|^2 / m - tr(H P H^T) / m - R for the rho^2 fit, d the predicted displacement.
    """
    m, l = phi.shape  # noqa: E741
    n = l + m
    Pp = P.copy()
    for i in range(l):
        if Pp[i, i] > 0.0:        # a held length keeps zero variance
            Pp[i, i] += walk_a
    d2 = 0.0
    nu = np.empty(m)
    for k in range(m):
        acc = 0.0
        pred = theta[l + k]
        for j in range(l):
            acc += (phi[k, j] - phi_prev[k, j]) * theta[j]
            pred += phi[k, j] * theta[j]
        d2 += acc * acc
        nu[k] = z[k] - pred
    PH = np.empty((n, m))         # P H^T, H = [Phi I]
    for i in range(n):
        for k in range(m):
            acc = Pp[i, l + k]
            for j in range(l):
                acc += Pp[i, j] * phi[k, j]
            PH[i, k] = acc
    S = np.empty((m, m))
    trace = 0.0
    for k1 in range(m):
        for k2 in range(m):
            acc = PH[l + k1, k2]
            for j in range(l):
                acc += phi[k1, j] * PH[j, k2]
            S[k1, k2] = acc
        trace += S[k1, k1]
    walk_c = rho2 * d2 + walk_t
    for k in range(m):
        S[k, k] += walk_c + R
    L = _cholesky(S)
    w = _cho_solve(L, nu)
    dist2 = 0.0
    nu2 = 0.0
    for k in range(m):
        dist2 += nu[k] * w[k]
        nu2 += nu[k] * nu[k]
    distance = math.sqrt(max(dist2, 0.0))
    out[1], out[2], out[3] = distance, nu2 / m - trace / m - R, d2
    if (gate > 0.0 and distance > gate) or (gate < 0.0 and nu2 > gate * gate):
        out[0] = 0.0
        return
    out[0] = 1.0
    for k in range(m):            # c's walk
        Pp[l + k, l + k] += walk_c
        PH[l + k, k] += walk_c
    if not fit:
        for k in range(m):
            theta[l + k] += nu[k]
        P[:, :] = Pp
        return
    K = np.empty((n, m))          # K = P H^T S^-1
    for i in range(n):
        K[i, :] = _cho_solve(L, PH[i, :].copy())
    for i in range(n):
        acc = 0.0
        for k in range(m):
            acc += K[i, k] * nu[k]
        theta[i] += acc
    for i in range(n):            # P - K (P H^T)^T, symmetrised
        for j in range(i, n):
            acc = 0.0
            for k in range(m):
                acc += K[i, k] * PH[j, k]
            v = Pp[i, j] - acc
            P[i, j] = v
            P[j, i] = v
    for i in range(n):
        for j in range(i + 1, n):
            v = 0.5 * (P[i, j] + P[j, i])
            P[i, j] = P[j, i] = v


@jit
def _cholesky(S):
    """Lower-triangular L with L L^T = S (S symmetric positive definite, small)."""
    m = S.shape[0]
    L = np.zeros((m, m))
    for i in range(m):
        for j in range(i + 1):
            acc = S[i, j]
            for k in range(j):
                acc -= L[i, k] * L[j, k]
            if i == j:
                L[i, i] = math.sqrt(max(acc, 1e-300))
            else:
                L[i, j] = acc / L[j, j]
    return L


@jit
def _cho_solve(L, b):
    """Return x with L L^T x = b."""
    m = L.shape[0]
    y = np.empty(m)
    for i in range(m):
        acc = b[i]
        for k in range(i):
            acc -= L[i, k] * y[k]
        y[i] = acc / L[i, i]
    x = np.empty(m)
    for i in range(m - 1, -1, -1):
        acc = y[i]
        for k in range(i + 1, m):
            acc -= L[k, i] * x[k]
        x[i] = acc / L[i, i]
    return x


class JointNoise:
    """The noise of each joint's measured position, from second differences of joint states.

    Var(q_k - 2 q_(k-1) + q_(k-2)) = 6 sigma^2 for white noise; the motion's own second
    difference, q_ddot dt^2, is 1e-6 rad at 1 rad/s^2 and 1 kHz. A running mean over
    NOISE_SPAN samples, each capped at 9 x the estimate; None before NOISE_WARMUP.
    """

    def __init__(self, n: int):
        self.n = n
        self.reset()

    def reset(self) -> None:
        """Forget the samples (a stop: the next ones may be apart by the stop)."""
        self._t = -math.inf
        self._last = []
        self._var = np.zeros(self.n)
        self._count = 0

    @property
    def variance(self) -> Optional[np.ndarray]:
        """Per joint, rad^2; None before NOISE_WARMUP samples."""
        return self._var if self._count >= NOISE_WARMUP else None

    def add(self, t: float, q) -> None:
        """Take the joint state ``q`` of instant ``t`` (ignored unless newer than the last)."""
        if t <= self._t:
            return
        self._t = t
        last = self._last
        if len(last) == 2:
            q0, q1 = last
            sample = np.array([(a - 2.0 * b + c) ** 2 / 6.0 for a, b, c in zip(q, q1, q0)])
            if self._count >= NOISE_WARMUP:
                sample = np.minimum(sample, 9.0 * self._var + 1e-18)
                self._var += (sample - self._var) / NOISE_SPAN
            else:
                self._var += (sample - self._var) / (self._count + 1)
            self._count += 1
            last[0], last[1] = q1, q
        else:
            last.append(q)
