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

Calibration (issue 25, docs/derivation.md section 13): with ``frame`` or ``stamp`` estimated,
theta grows by the sensor frame's small rotation w (1 angle about z for a planar arm, a
rotation vector for a spatial one; multiplicative: M = exp([w]x) M_hat, w reset to 0 after
each update) and the stamp error delta (stamp = true sampling instant + delta), and the
model is the EKF's

    z_k = M (Phi(q_j) a + (s_k - delta) Phi_dot(q_j, q_dot_j) a) + c + v_k,

M = R(w) R0 (R0 = R(``sensor_frame_rpy``)^T: the rpy are the sensor frame's pose in the
base, as a TF transform base -> sensor gives it; x_sensor = M x_base + c), q_j the joints
given with the sample at their own instant t_j, s_k = stamp - t_j. H_k = [M B_k, I,
-[M y_k]x, -M Phi_dot a], B_k = Phi + (s_k - delta) Phi_dot, y_k = B_k a; delta stays within
+-``max_stamp_error``. The law passes the joints of stamp - delta_hat (moved there by its
commands), so that only delta's error is linearised. A direction of (w, delta) the motion
never excites keeps its prior variance (a Kalman gain along it is zero in the linear
filter); :meth:`TipFilter.calibration` reports what is learnt (sigma below half its prior)
and ``excited`` what the recent motion excites. On a circle at constant speed a turn about
its normal and a stamp error look alike (w x r = delta omega x r): only the speed's changes
(the smooth start) tell them apart: estimate the two together.
With both estimated the start's samples are kept and fitted again once the linearisation is
trusted, each paired anew with the joints of its stamp less the new delta
(:meth:`TipFilter._replay`, ``repair`` the caller's joints). The law is given the estimate
with what is not significant held at the nominal (:meth:`TipFilter._hold`), and the nominal
itself while the start is kept for its replay, the sample then weighed against the model's tip
at the joints the law with the estimation off pairs it with (:meth:`TipFilter._blend_calibrating`):
the start runs as it does with the estimation off. KEEP_OUTLIERS gated in a row then reopen
the calibration's prior (the EKF is inconsistent, not the sensor wrong).
"""

import math
from typing import NamedTuple, Optional, Sequence, Tuple

import numpy as np

from adaptive_tracker.core.kinematics import jit
from adaptive_tracker.core.paths import Path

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
#: rad: the prior sigma of the frame's rotation about the nominal (an eye calibration)
W_PRIOR = math.radians(5.0)
#: rad^2/s and s^2/s: the random walks of the rotation and of the stamp error
W_WALK = 1e-12
STAMP_WALK = 1e-12
#: a calibration direction whose sigma stays above this share of its prior is not learnt
LEARNT = 0.5
#: s: the memory of the excitation test; the least information (in prior units) a direction
#: needs, and the least share of the best-excited one's, to be learnt from
EXCITE_MEMORY = 2.0
EXCITE_MIN = 1.0
EXCITE_RATIO = 1e-3
#: sigmas: a direction of the calibration is held at its nominal until its estimate is this
#: many sigmas off (TipFilter._hold)
SIGNIFICANT = 3.0
#: s: the step of the central difference that gives Phi_dot from q_dot
PHI_DOT_STEP = 1e-3
#: the samples kept for the replay of the start (TipFilter._replay), at most: REPLAY_SPAN at
#: up to 1.2 kHz (4000 cut the Panda's eight at 1 kHz at 4 s, before the linearisation was
#: trusted: the EKF's own estimate, 2.3 deg and 4.7 ms off at an exact sensor, was kept);
#: and the passes of it (each a Gauss-Newton step of the start's batch problem)
REPLAY_MAX = 12000
REPLAY_PASSES = 2
#: samples replayed per sample taken (each 0.013-0.017 ms compiled, 0.1-0.35 ms in numpy, on
#: the 2-vCPU VM: python -m adaptive_tracker.sim.calibration --timing); 4 in numpy, where the
#: replay's end came into the first period's tail (the Panda, stamps 10 ms early: 9.27 mm
#: after the first period against 0.002 mm now)
REPLAY_CHUNK = 16
#: s: the start is replayed only if the linearisation is trusted within this time
REPLAY_SPAN = 10.0
#: m: the replay begins once the linearisation's error is below the noise or this (an ideal
#: sensor's R_FLOOR asked 1 um: the Panda's start kept 10.8 s, into the 4th period)
REPLAY_TRUST = 1e-5
#: gated samples in a row while the start is kept that reopen the calibration's prior
KEEP_OUTLIERS = 8
#: the model is fitted once the tip has moved this many sigmas of the joints' noise: before,
#: the variation of Phi(q) is the joints' noise, which the residual carries too (errors in
#: the variables), and the fit took it for the lengths: 0.1 mrad on the paper's cardioid at
#: 1 kHz pulled a_theta to 0.04 m and less in 0.12 s (docs/derivation.md, section 11)
MOTION_OVER_NOISE = 30.0
#: m: the least innovation the start's outlier gate drops (TipFilter._gate_start; a wrong
#: detection is centimetres off, what an unknown calibration leaves a few millimetres)
START_GATE = 0.01


def rpy_matrix(rpy: Sequence[float]) -> np.ndarray:
    """Return R = Rz(yaw) Ry(pitch) Rx(roll) (URDF's fixed-axis roll, pitch, yaw)."""
    r, p, y = (float(v) for v in rpy)
    cr, sr, cp, sp, cy, sy = (math.cos(r), math.sin(r), math.cos(p), math.sin(p),
                              math.cos(y), math.sin(y))
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def matrix_rpy(R) -> Tuple[float, float, float]:
    """Return (roll, pitch, yaw) of a rotation matrix (the inverse of :func:`rpy_matrix`)."""
    R = np.asarray(R, dtype=float)
    pitch = math.asin(max(-1.0, min(1.0, -R[2, 0])))
    return (math.atan2(R[2, 1], R[2, 2]), pitch, math.atan2(R[1, 0], R[0, 0]))


def rotvec_matrix(w) -> np.ndarray:
    """Return exp([w]x), Rodrigues' formula."""
    w = np.asarray(w, dtype=float)
    th = float(np.linalg.norm(w))
    K = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if th < 1e-12:
        return np.eye(3) + K
    return np.eye(3) + math.sin(th) / th * K + (1.0 - math.cos(th)) / th ** 2 * K @ K


def _rotvec(R) -> np.ndarray:
    """Return w with exp([w]x) = R (the inverse of :func:`rotvec_matrix`, angles below pi)."""
    R = np.asarray(R, dtype=float)
    th = math.acos(max(-1.0, min(1.0, 0.5 * (np.trace(R) - 1.0))))
    v = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return v if th < 1e-9 else v * (th / math.sin(th))


def rotation_angle(R1, R2) -> float:
    """Return the angle (rad) of R1^T R2: how far apart two rotations are."""
    R = np.asarray(R1, dtype=float).T @ np.asarray(R2, dtype=float)
    if R.shape == (2, 2):
        return abs(math.atan2(R[1, 0], R[0, 0]))
    return math.acos(max(-1.0, min(1.0, 0.5 * (np.trace(R) - 1.0))))


def frame_matrix(m: int, rpy: Sequence[float]) -> np.ndarray:
    """Return the m x m rotation of ``rpy``.

    For a planar tip (m = 2) the yaw alone: roll and pitch must be 0 (a planar sensor looks
    at the plane).
    """
    if m == 3:
        return rpy_matrix(rpy)
    if m != 2 or any(abs(float(v)) > 0.0 for v in tuple(rpy)[:2]):
        raise ValueError(f'a {m}-dimensional tip takes a sensor frame turned about z only, '
                         f'got rpy {tuple(rpy)!r}')
    c, s = math.cos(float(rpy[2])), math.sin(float(rpy[2]))
    return np.array([[c, -s], [s, c]])


class Calibration(NamedTuple):
    """The sensor's estimated calibration.

    The rotation of the sensor frame in the base (M^T, a TF transform's rotation base ->
    sensor), the stamp error, the sigmas (rad per rotation direction, s) and what is learnt.
    """

    rotation: np.ndarray
    stamp_error: float
    rotation_sigma: Tuple[float, ...]
    stamp_sigma: float
    learnt: Tuple[bool, ...]      # per rotation direction, then the stamp error


class Update(NamedTuple):
    """What one sample did: taken or dropped, and its distance in sigmas."""

    accepted: bool
    distance: float      # sqrt(nu^T S^-1 nu)


class TipFilter:
    """The filter of the module docstring, for an m-dimensional tip and l lengths."""

    def __init__(self, m: int, l: int, sensor_noise: float = 0.0,  # noqa: E741
                 gate: float = 6.0, held: Sequence[int] = (), frame_rpy=(0.0, 0.0, 0.0),
                 estimate_frame: bool = False, stamp_error: float = 0.0,
                 estimate_stamp: bool = False, max_stamp_error: float = 0.05):
        self.m, self.l = m, l
        self.sensor_noise = sensor_noise
        self.gate = gate
        self.held = tuple(held)
        self.nw = 1 if m == 2 else 3
        #: (stamp, delta) -> (Phi, Phi_dot, offset) of the joints at stamp - delta, or None:
        #: set by a caller that keeps the joint states of the start (_replay)
        self.repair = None
        self.configure(frame_rpy, estimate_frame, stamp_error, estimate_stamp,
                       max_stamp_error)

    def configure(self, frame_rpy=(0.0, 0.0, 0.0), estimate_frame: bool = False,
                  stamp_error: float = 0.0, estimate_stamp: bool = False,
                  max_stamp_error: float = 0.05) -> None:
        """Set the nominal calibration and what is estimated; restart the filter if changed."""
        R0 = frame_matrix(self.m, frame_rpy).T      # base -> sensor axes: x_s = M x_b + c
        new = (tuple(float(v) for v in frame_rpy), bool(estimate_frame), float(stamp_error),
               bool(estimate_stamp), float(max_stamp_error))
        if getattr(self, '_cal_config', None) == new:
            return
        self._cal_config = new
        self.R0 = np.ascontiguousarray(R0)   # the kernels take C-ordered arrays
        self.estimate_frame, self.estimate_stamp = new[1], new[3]
        self.stamp_nominal, self.max_stamp_error = new[2], new[4]
        #: the EKF of the calibration runs (_calibrating) instead of the linear filter
        self.calibrating = (self.estimate_frame or self.estimate_stamp or new[2] != 0.0
                            or not np.allclose(R0, np.eye(self.m)))
        self.reset()

    def seed(self, rotation, stamp_error: float) -> None:
        """Start from a stored calibration (``estimate_file``) instead of the nominal one.

        ``rotation``: m x m, the sensor frame's axes in the base (:meth:`calibration`'s);
        ``stamp_error`` (s) within max_stamp_error. The seed takes the nominal's place as
        the prior's centre and as what the law is held at until the data single out a
        change (``_hold``), so a restart starts calibrated; only what is estimated is
        seeded. The next :meth:`configure` with other values returns to the nominal.
        """
        R = np.asarray(rotation, dtype=float)
        if R.shape != (self.m, self.m) or not np.allclose(R.T @ R, np.eye(self.m), atol=1e-6):
            raise ValueError(f'a seed rotation must be an orthonormal {self.m} x {self.m} matrix')
        if not (math.isfinite(stamp_error) and abs(stamp_error) <= self.max_stamp_error):
            raise ValueError(f'a seed stamp error must be within +-{self.max_stamp_error} s, '
                             f'got {stamp_error!r}')
        if self.estimate_frame:
            self.R0 = R.T.copy()
        if self.estimate_stamp:
            self.stamp_nominal = float(stamp_error)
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
        self.M = self.R0.copy()                  # base to sensor frame, R(w) R0
        self.frame = self.R0.copy()              # the law's M: what of M is significant
        self.theta_used = None                   # the law's (a, c) (see _hold)
        self._h_cal = None                       # the last calibration columns, scaled
        self._info = np.zeros((self.nw + 1, self.nw + 1))
        self.excited = ()
        self.stamp_error = self.stamp_nominal    # delta, s
        self.joint_var = 0.0      # m^2: the joints' noise seen in the tip, per axis
        self.b = np.zeros(self.m)  # the sample's share of the estimate at its instant
        self._pair_var = 0.0      # m^2: the last sample's pairing with its joints
        self._msd, self._n_blend = 0.0, 0   # mean square of z - p at the samples, per axis
        self._phi0 = None          # Phi at the first sample, until the tip has moved
        # the start's samples for _replay: (dt, z, phi, phi_dot, offset, pair_var, walk_c,
        # stamp); None once replayed, or not replayed: too many samples, or one estimate
        # alone on a planar arm (there it did not pay: the ideal 3 deg turn 0.043 -> 0.051
        # mm; the Panda's frame alone it did: calibrated 0.053 -> 0.037 mm)
        self._buffer = [] if (self.calibrating and self.estimate_frame and (
            self.estimate_stamp or self.m == 3)) else None
        self._prior = None                  # (theta, P, M, t) at the first sample
        self._rp = None          # a replay's pass under way: [next, x, P, theta, M, P_lin]
        self._rp_result = None   # the last pass's (theta, M, P)
        self._rp_passes = 0
        # the start's outlier gate: the linear filter of section 11 beside the EKF (_gate_start)
        self._shadow: Optional['TipFilter'] = None
        self._restart = False     # the start was never trusted: reset at the next sample

    def drop_replay(self) -> None:
        """Give up the start's replay (the caller's clock jumped: stamps and joints apart)."""
        self._buffer = self._rp = self._rp_result = self._shadow = None

    @property
    def start_time(self) -> Optional[float]:
        """The instant of the first sample of the filter's start (None before one)."""
        return None if self._prior is None else self._prior[3]

    @property
    def replaying(self) -> bool:
        """Whether the start's samples are kept for a replay (the caller keeps its joints)."""
        return self._buffer is not None

    @property
    def _n(self) -> int:
        return self.l + self.m + (self.nw + 1 if self.calibrating else 0)

    def calibration(self) -> Calibration:
        """Return the calibration's estimate and which of its directions are learnt."""
        nw, l, m = self.nw, self.l, self.m  # noqa: E741
        if self.P is None or not self.calibrating:
            sig_w, sig_d = (W_PRIOR,) * nw, self.max_stamp_error
        else:
            diag = np.sqrt(np.maximum(np.diag(self.P)[l + m:], 0.0))
            sig_w, sig_d = tuple(float(v) for v in diag[:nw]), float(diag[nw])
        learnt = tuple(self.estimate_frame and s < LEARNT * W_PRIOR for s in sig_w) + (
            self.estimate_stamp and sig_d < LEARNT * 0.5 * self.max_stamp_error,)
        return Calibration(self.M.T.copy(), self.stamp_error, sig_w, sig_d, learnt)

    def to_base(self, x) -> np.ndarray:
        """Return F^T x: a sensor-frame vector in the base frame's axes (F: ``frame``)."""
        return self.frame.T @ np.asarray(x, dtype=float)

    def to_sensor(self, x) -> np.ndarray:
        """Return F x."""
        return self.frame @ np.asarray(x, dtype=float)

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
        """Return the tip at joints q with Phi(q) = ``phi``: M Phi(q) a_theta + c_theta + b.

        Calibrating: F Phi(q) a + c + b with F = ``frame`` and (a, c) = ``theta_used``.
        """
        l, m = self.l, self.m  # noqa: E741
        if self.calibrating and self.theta_used is not None:
            th = self.theta_used
            return self.frame @ (np.asarray(phi) @ th[:l]) + th[l:l + m] + self.b
        x = np.asarray(phi) @ self.theta[:l]
        if self.calibrating:
            x = self.M @ x
        return x + self.theta[l:l + m] + self.b

    def update(self, t: float, z, phi, a_prior, sigma_a, phi_dot=None,
               offset: float = 0.0, joint_var: float = 0.0, pair_var: float = 0.0,
               stamp: Optional[float] = None) -> Update:
        """Weigh the sample z taken at ``t`` at joints q with Phi(q) = ``phi``.

        The first sample places the model: a = ``a_prior`` with sigma ``sigma_a`` (the law's
        a_hat and its box), c from the sample. With the calibration: ``phi_dot`` is
        dPhi/dt at q (from q_dot), ``offset`` the stamp minus the joints' instant (s_k).
        ``joint_var``: the variance per axis (m^2) that the joints' noise gives Phi(q) a (the
        caller's estimate from the joint states). ``pair_var``: the variance per axis (m^2)
        of this sample's pairing with its joints, when they are interpolated between joint
        states (docs/derivation.md, section 11, "The pose's joints"): it weakens this sample
        alone, in the gate and the blend.
        """
        if self._restart:
            self.reset()
        self.joint_var = joint_var
        self._pair_var = pair_var
        z = np.asarray(z, dtype=float)
        phi = np.asarray(phi, dtype=float)
        m = self.m
        if self.calibrating:
            return self._update_calibrating(t, z, phi, a_prior, sigma_a, phi_dot, offset,
                                            pair_var, stamp)
        if self.theta is None:
            a0 = np.array(a_prior, dtype=float)
            self.theta = np.concatenate((a0, z - phi @ a0))
            self._phi0 = phi.copy()
            var = np.concatenate((np.asarray(sigma_a, dtype=float) ** 2,
                                  np.full(m, C_PRIOR ** 2)))
            var[list(self.held)] = 0.0
            self.P = np.diag(var)
            self._accept(t, z, phi, 0.0, 0.0, self.R)
            return Update(True, 0.0)
        dt = max(t - self.t, 0.0)
        R = self.R + pair_var
        warm = self._n_noise >= NOISE_WARMUP
        out = np.empty(4)
        _kalman(self.theta, self.P, phi, self._phi, z, THETA_WALK * dt, self.rho2,
                Q_WALK * dt, R, self.gate if warm else -WARMUP_GATE,
                (warm or self.sensor_noise > 0.0) and self._moved(phi), out)
        accepted, distance, excess, d2 = out[0] != 0.0, out[1], out[2], out[3]
        if not accepted:
            self.consecutive_outliers += 1
            return Update(False, distance)
        self.consecutive_outliers = 0
        self._accept(t, z, phi, excess, d2, R)
        self._blend(z, phi)
        return Update(True, distance)

    def _moved(self, phi) -> bool:
        """Whether the tip has moved MOTION_OVER_NOISE sigmas of the joints' noise (latched).

        Before, Phi(q)'s variation is the joints' noise n: the residual holds -J n of the
        same n, and the fit's gain on the lengths turns it into a_theta -> 0 (the errors in
        the variables' attenuation); the offset then takes the tip and the model is garbage
        once the arm moves (every sample gated). With exact joints the first move opens it;
        before the joints' noise is known (``joint_var`` 0) it is not held.
        """
        if self._phi0 is None or self.joint_var <= 0.0:
            return True
        moved = np.asarray(phi) - self._phi0
        a = self.theta[:self.l]
        if float(np.sum((moved @ a) ** 2)) <= MOTION_OVER_NOISE ** 2 * self.m * self.joint_var:
            return False
        self._phi0 = None
        return True

    def _blend(self, z, phi) -> None:
        """At the sample's instant, weigh the model's tip and the sample by their variances.

        The model's tip p = Phi(q) a + c carries the fit's variance H P H^T and the joints'
        noise; the sample the sensor's alone (the residuals' noise less the joints'). With
        precise joints b is about 0 (the model wins); with an exact sensor b = z - p (the
        sample wins): noisy joints never make an exact sensor worse.
        """
        l, m = self.l, self.m  # noqa: E741
        H = np.concatenate((phi, np.eye(m)), axis=1)
        self._weigh(z - (phi @ self.theta[:l] + self.theta[l:]),
                    float(np.trace(H @ self.P @ H.T)) / m)

    def _sensor_var(self) -> float:
        """Return the sample's variance per axis: the residuals' noise less the joints', paired."""
        est = self._var_noise if self._n_noise >= NOISE_WARMUP else 0.0
        return max(self.sensor_noise ** 2, est - self.joint_var, R_FLOOR) + self._pair_var

    def _nominal_pairing(self, t, phi, phi_dot, offset, stamp):
        """Return B at the joints where the law with the estimation off pairs the sample.

        That is min(stamp - nominal delta, t); phi is at t_j = stamp - offset (``stamp`` None:
        t). A stamp after t has the joints of t.
        """
        s = t if stamp is None else stamp
        return phi + (min(s - self.stamp_nominal, t) - (s - offset)) * phi_dot

    def _weigh(self, r, v_fit) -> None:
        """Set b from the residual r = z - p and the model's variance per axis ``v_fit``."""
        m = self.m
        self._msd += (float(r @ r) / m - self._msd) / min(self._n_blend + 1, NOISE_SPAN)
        self._n_blend += 1
        v_sensor = self._sensor_var()
        # the model's own variance, or what the mean square of z - p shows beyond the
        # sensor's, whichever is larger (the fit's covariance misses unmodelled effects)
        v_model = max(v_fit + self.joint_var, self._msd - v_sensor)
        self.b = (v_model / (v_model + v_sensor)) * r

    def _update_calibrating(self, t, z, phi, a_prior, sigma_a, phi_dot, offset,
                            pair_var=0.0, stamp=None, again=False) -> Update:
        """Run the EKF step of the module docstring's calibration."""
        l, m, nw = self.l, self.m, self.nw  # noqa: E741
        n = self._n
        phi_dot = np.zeros_like(phi) if phi_dot is None else np.asarray(phi_dot, dtype=float)
        if self.theta is None:
            a0 = np.array(a_prior, dtype=float)
            B = phi + (offset - self.stamp_error) * phi_dot
            self.theta = np.concatenate((a0, z - self.M @ (B @ a0), np.zeros(nw + 1)))
            self._phi0 = phi.copy()
            self.theta[-1] = self.stamp_error
            var = np.concatenate((np.asarray(sigma_a, dtype=float) ** 2,
                                  np.full(m, C_PRIOR ** 2),
                                  np.full(nw, W_PRIOR ** 2 if self.estimate_frame else 0.0),
                                  [(0.5 * self.max_stamp_error) ** 2
                                   if self.estimate_stamp else 0.0]))
            var[list(self.held)] = 0.0
            self.P = np.diag(var)
            self._prior = (self.theta.copy(), self.P.copy(), self.M.copy(), t)
            if self._buffer is not None:
                # copies: the caller may reuse its arrays (the law's Phi becomes the tick's)
                self._buffer.append((0.0, z.copy(), phi.copy(), phi_dot.copy(), offset,
                                     pair_var, 0.0, stamp))
            self._accept(t, z, B, 0.0, 0.0, self.R, phi)
            self._shadow = TipFilter(m, l, max(self.sensor_noise, START_GATE / self.gate),
                                     self.gate, self.held)
            self._gate_start(t, z, phi, a_prior, sigma_a, phi_dot, offset, pair_var, stamp)
            return Update(True, 0.0)
        if not again:
            gated = self._gate_start(t, z, phi, a_prior, sigma_a, phi_dot, offset, pair_var,
                                     stamp)
            if gated is not None:
                return gated
        if self._buffer is not None and (self._rp is not None or self._rp_result is not None):
            self._replay()      # under way: a chunk for every sample, taken or gated
        dt = max(t - self.t, 0.0)
        R = self.R + pair_var
        warm = self._n_noise >= NOISE_WARMUP
        fit = (warm or self.sensor_noise > 0.0) and self._moved(phi)
        # the EKF's predict, gate and update (_calibrating, compiled): the walks (held: zero
        # variance stays zero), B = Phi + (s_k - delta) Phi_dot, H = [M B, I, -[y]x,
        # -M Phi_dot a], S = H P H^T + (rho^2 |d|^2 + q_w dt + R + nl) I with nl the
        # linearisation's (_nonlinear_var), nu^T S^-1 nu by Cholesky, the gain K = P H^T S^-1;
        # the rotation's update folded into M (w back to 0), delta within max_stamp_error
        B, H = np.empty((m, l)), np.empty((m, n))
        M_new, out = np.empty((m, m)), np.empty(6)
        _calibrating(self.theta, self.P, self.M, phi, phi_dot, self._phi, z, float(offset), dt,
                     self.rho2, R, self.gate if warm else -WARMUP_GATE, fit,
                     self.max_stamp_error, nw, B, H, M_new, out)
        status, distance, excess = out[0], float(out[1]), float(out[2])
        d2, nl, walk_c = float(out[3]), float(out[4]), float(out[5])
        if status < 0.0:                         # S not positive definite
            return Update(False, math.inf)
        if status == 0.0:                        # gated
            self.consecutive_outliers += 1
            if self._buffer is None and self._shadow is not None and \
                    self.consecutive_outliers >= KEEP_OUTLIERS:
                # after the start the EKF gated what the linear filter beside it took, in a
                # row: the EKF is inconsistent, not the sensor (live, a path change's
                # approach on an ideal sensor: 10 in a row 2930 sigmas off, the arm halted;
                # its calibration's variances reopened, still 18.9 sigmas): it starts over
                self._reopen()
                return Update(False, distance)
            if self._buffer is not None and self.consecutive_outliers >= KEEP_OUTLIERS \
                    and not again:
                # the start's EKF is inconsistent, not the sensor: its turn 7.6 deg off at
                # 0.06 deg sigma (UR5, 3 deg about (1, -1, 1), 10 ms early) gated every
                # sample after; the calibration's variances grow by the prior's
                cal = np.arange(l + m, n)
                self.P[cal, cal] += np.diag(self._prior[1])[cal]
                return self._update_calibrating(t, z, phi, a_prior, sigma_a, phi_dot,
                                                offset, pair_var, stamp, again=True)
            return Update(False, distance)
        self.consecutive_outliers = 0
        if fit:
            self._excitation(H, 2.0 * R, dt)
            self.M = M_new
            self.stamp_error = float(self.theta[-1])
        if self._buffer is not None:
            self._buffer.append((dt, z.copy(), phi.copy(), phi_dot.copy(), offset, pair_var,
                                 walk_c, stamp))
            if self._rp is not None or self._rp_result is not None:
                pass                              # under way: it catches up, let it end
            elif len(self._buffer) > REPLAY_MAX or t - self._prior[3] > REPLAY_SPAN:
                self._reopen()                    # not trusted within it: start over
            elif warm and nl <= max(self.R, REPLAY_TRUST ** 2):
                self._replay()
        if warm or self.sensor_noise > 0.0:
            self._hold()
        if self._buffer is not None:
            # The law's tip at the sample is taken where the law with the estimation off
            # takes it, at the joints of min(stamp - nominal delta, t), not at the EKF's
            # delta_hat: that wanders while the lengths are far off (the Panda's eight with
            # the unknown tool, an exact sensor: 38 ms, the estimate v delta_hat = 4 mm off).
            # A stamp after t has the joints of t (20 ms late without latency needs no
            # estimate; the nominal's own delta lagged it 2 mm).
            self._blend_calibrating(
                z, self._nominal_pairing(t, phi, phi_dot, offset, stamp), H, nl)
        elif self.joint_var > 0.0:
            # after the start the sample's share is the joints' noise's alone (0 with exact
            # joints, as before): 0.1 mrad on the cardioid, both estimated, b = 0 left the
            # law on the model's noisy tip, 0.13 mm against 0.015 with the linear filter
            th = self.theta if self.theta_used is None else self.theta_used
            r = z - (self.frame @ (B @ th[:l]) + th[l:l + m])
            self.b = (self.joint_var / (self.joint_var + self._sensor_var())) * r
        else:
            self.b = np.zeros(m)
        self._accept(t, z, B, excess, d2, R, phi)
        return Update(True, distance)

    def _reopen(self) -> None:
        """Start the filter over at the next sample: the start was not trusted within REPLAY_SPAN.

        The EKF's own estimate is not one to hand on then: it is the estimate of a
        linearisation never trusted. The open waypoint path (4 s of motion, then at rest)
        never brought the linearisation's variance under (10 um)^2, and at 10 s its frame,
        1.64 deg off at 0.086 deg sigma on a calibrated sensor, was handed to the law: the
        tip 17 mm off, at rest. Keeping the lengths and the offset fitted meanwhile and
        reopening only the calibration learnt the same 1.64 deg again from them: the offset
        had taken up the turn. So all of it starts over (the law's a_hat carries the
        lengths), and the law stays at the nominal until a start is replayed.
        """
        self._restart = True

    def _gate_start(self, t, z, phi, a_prior, sigma_a, phi_dot, offset, pair_var, stamp):
        """During the start, the linear filter's verdict on the sample: Update if gated, or None.

        While the calibration and the lengths are uncertain, the EKF's S holds the
        linearisation's variance (up to 11 mm on the paper's start) and a wrong detection
        3 cm off is 2-4 of its sigmas: the camera preset with 5 % outliers took 3 of 25,
        the first period 22.8 mm against 2.2 with the linear filter, which took none. That
        filter (section 11: its rho^2 takes what a stamp error or a turn leaves unexplained)
        runs beside the EKF, the whole run, on what it gets with the estimation off: the
        sample in the nominal frame's base axes, paired as _blend_calibrating's start pairs
        it (at the EKF's own M and delta_hat, which wander meanwhile, it gated 251 of an
        outlier-free camera's samples); with a sensor noise of at least START_GATE / gate,
        so that it gates only what is centimetres off (at the ideal sensor's noise it took
        the turn's and the stamp error's millimetres for outliers: 14.5 mm with stamps 10 ms
        early); a sample it gates is an outlier of the EKF's too, and KEEP_OUTLIERS in a row
        that it takes and the EKF gates after the start make the EKF the inconsistent one:
        the filter starts over (_reopen).
        """
        sh = self._shadow
        if sh is None:
            return None
        B = self._nominal_pairing(t, phi, phi_dot, offset, stamp)
        upd = sh.update(t, self.R0.T @ z, B, a_prior, sigma_a, joint_var=self.joint_var,
                        pair_var=pair_var)
        if upd.accepted:
            return None
        self.consecutive_outliers += 1
        return upd

    def _blend_calibrating(self, z, B, H, nl) -> None:
        """``_blend`` for the EKF: the law's tip at the sample against the sample.

        The model's tip is the law's, ``frame`` B a + c of ``theta_used``; its variance the
        fit's, H P H^T, and the linearisation's ``nl``. Without it an ideal sensor's samples
        were not the estimate while the calibration was uncertain: the law followed the
        model's tip, up to 5 mm off the samples on the Panda's tilted turn, and (26d) took
        that for a model error (a_hat from bound to bound, docs/derivation.md, section 13).
        """
        th = self.theta if self.theta_used is None else self.theta_used
        r = np.empty(self.m)            # z - (F B a + c), and tr(H P H^T)
        trace = _blend_terms(z, B, self.frame, th, H, self.P, r)
        self._weigh(r, trace / self.m + nl)

    def _replay(self) -> None:
        """Fit the start again, linearised where the EKF has arrived, REPLAY_CHUNK samples a call.

        While the lengths are uncertain the linearisation's error (``_nonlinear_var``) swamps
        the noise, so the EKF learns little from the start, and the start (the speed's
        change) is what tells a turn from a stamp error on a circle (w = omega delta): the
        combination was then split by later, weaker data (mocap, 10 ms early, both
        estimated: -6.5 ms and a 0.40 deg turn). Once that error is below the noise, the
        buffered samples are filtered again from the prior, by the linear filter of the
        model linearised at the current estimate (a Gauss-Newton step of the batch
        problem; REPLAY_PASSES of them), each paired anew with the joints of its stamp less
        the linearisation's delta (``repair``), with the same walks and the current noise.
        A few samples per call, so that a control tick is not held up: the samples taken
        meanwhile join the buffer, and the result replaces the EKF's state once a pass has
        caught up with them all.
        """
        l, m, nw = self.l, self.m, self.nw  # noqa: E741
        buf = self._buffer
        rp = self._rp
        if rp is None:                      # a pass begins, linearised at the estimate
            th_lin = self.theta.copy() if self._rp_result is None else self._rp_result[0]
            M_lin = self.M.copy() if self._rp_result is None else self._rp_result[1]
            P_lin = self.P.copy() if self._rp_result is None else self._rp_result[2]
            th0, P0, M0, _ = self._prior
            Rd = M0 @ M_lin.T          # the prior's rotation against M_lin
            x = th0 - th_lin
            x[l + m:l + m + nw] = (math.atan2(Rd[1, 0], Rd[0, 0]),) if m == 2 else _rotvec(Rd)
            rp = self._rp = [0, x, P0.copy(), th_lin, M_lin, P_lin]
        k, x, P, th_lin, M_lin, P_lin = rp
        delta = th_lin[-1]
        held = np.diag(self._prior[1]) <= 0.0
        R = self.R
        stop = min(len(buf), k + REPLAY_CHUNK)
        for dt, z, phi, phi_dot, offset, pair_var, walk_c, stamp in buf[k:stop]:
            again = None if (self.repair is None or stamp is None) else \
                self.repair(stamp, delta)
            if again is not None:      # paired again with the joints of stamp - delta
                phi, phi_dot, offset = again
            # compiled (_replay_step): the walks, H of the model linearised at th_lin
            # and M_lin, nu = z - h(th_lin) - H x, the linear filter's update of x and P
            _replay_step(x, P, held, float(dt), float(walk_c), z, phi, phi_dot, float(offset),
                         R + pair_var, th_lin, M_lin, P_lin)
        rp[0], rp[1], rp[2] = stop, x, P
        if stop < len(buf):
            return
        th = th_lin + x                   # the pass has caught up: its result
        dw = th[l + m:l + m + nw].copy()
        th[l + m:l + m + nw] = 0.0
        if m == 2:
            cw, sw = math.cos(dw[0]), math.sin(dw[0])
            M = np.array([[cw, -sw], [sw, cw]]) @ M_lin
        else:
            M = rotvec_matrix(dw) @ M_lin
        lim = self.max_stamp_error
        th[-1] = min(max(th[-1], -lim), lim)
        self._rp, self._rp_result = None, (th, M, P)
        self._rp_passes += 1
        if self._rp_passes < REPLAY_PASSES:
            return
        self.theta, self.P, self.M = th, P, M
        self.stamp_error = float(th[-1])
        self._buffer = self._rp_result = None

    def _cal_weights(self):
        """Return (on, scale, scale * on) of (w, delta): estimated, and the prior sigmas."""
        key = (self.estimate_frame, self.estimate_stamp, self.max_stamp_error)
        if getattr(self, '_cal_key', None) != key:
            nw = self.nw
            on = np.array([self.estimate_frame] * nw + [self.estimate_stamp])
            scale = np.concatenate((np.full(nw, W_PRIOR), [0.5 * self.max_stamp_error]))
            self._cal_key, self._cal_w = key, (on, scale, scale * on)
        return self._cal_w

    def _hold(self) -> None:
        """Set the estimate the law is given: the EKF's, with what is not significant held.

        In the eigenvectors v of the calibration's covariance (scaled by the prior sigmas),
        a component of its change from the nominal within SIGNIFICANT sigmas is held at the
        nominal (a test, not a shrinkage: a soft weight lagged the 3 deg turn, 0.08 mm
        against 0.02 in the 4th period); the lengths and the offset follow by the Gaussian's
        conditioning, (a, c) += P_((a,c),cal) P_cal^-1 Delta. ``frame`` and
        ``theta_used`` are the result; the EKF's own state is not touched, so that its
        evidence keeps accumulating. Why: a calibrated sensor's estimate wanders within its
        sigma while the EKF converges, and each wander handed to the law turns x_hat and
        the path, and the adaptation follows (planar circle, calibrated, frame estimated:
        0.0154 mm in the 4th period against 0.0065 with it off). On a circle at constant
        speed the turn about its normal and the stamp error explain the samples alike after
        the start: their combination keeps the sigma the start left, and its wander is a
        time error of the tip estimate (mocap preset, both estimated: 0.168 mm against
        0.044): held at the nominal until the data single it out. While the start is kept
        for its replay everything is held: the EKF's estimate is not yet to be trusted (the
        Panda's calibrated circle, frame estimated: a 1.7 deg turn 3 sigma out at 1.3 s).
        """
        l, m = self.l, self.m  # noqa: E741
        on, scale, _ = self._cal_weights()
        if not on.any():
            self.theta_used = self.theta[:l + m].copy()
            self.frame = self.M
            return
        # compiled (_hold_kernel): d the change from the nominal in prior units, eigh of
        # the scaled P_cal, the components within SIGNIFICANT sigmas (all while the start
        # is kept for its replay) held back; (a, c) follow by P_((a,c),cal) P_cal^-1 Delta
        self.theta_used, self.frame = np.empty(l + m), np.empty((m, m))
        _hold_kernel(self.theta, self.P, self.M, self.R0, on, scale, float(self.stamp_nominal),
                     self._buffer is not None, l, self.theta_used, self.frame)

    def _excitation(self, H, var, dt) -> None:
        """Book the sample's information on the estimated calibration and set ``excited``.

        ``excited``: per direction of (w, delta) (the rotation's axes, then the stamp
        error), whether the recent motion excites it.

        The information is of the change of H's calibration columns between samples (c
        absorbs what does not change), scaled by the prior sigmas and forgotten over
        EXCITE_MEMORY: W = sum dH^T dH / var, var the noise of a difference. An eigenvalue
        of W below EXCITE_MIN, or below EXCITE_RATIO of the largest, is a direction not
        excited; ``excited`` marks each axis whose share of such directions is below one
        half. E.g. on a circle at constant speed omega a turn about its normal and a stamp
        error give the same dH (w x r = delta omega x r): the two are told apart only while
        the speed changes (the smooth start).
        """
        l, m, nw = self.l, self.m, self.nw  # noqa: E741
        on, _, scale_on = self._cal_weights()
        prev, self._h_cal = self._h_cal, np.empty((m, nw + 1))
        share = np.empty(nw + 1)
        # compiled (_excite): Hc = H's calibration columns scaled, W forgotten and dH^T dH /
        # var added, eigh(W), the weak directions' share of each axis
        _excite(H, l + m, scale_on, self._h_cal if prev is None else prev, prev is not None,
                self._info, math.exp(-dt / EXCITE_MEMORY), float(var), self._h_cal, share)
        if prev is not None:
            self.excited = tuple(bool(o and s < 0.5) for o, s in zip(on, share))

    def _accept(self, t, z, phi, excess, d2, R, phi_now=None) -> None:
        """Book a taken sample: the rho^2 fit and the noise estimate.

        ``phi``: the sample's model matrix (B_k when calibrating), ``phi_now``: Phi(q_k) if
        that differs (the displacement of the rho^2 fit is of Phi).
        """
        self.t, self._phi = t, (phi if phi_now is None else phi_now).copy()
        if d2 > 0.0:
            w = 1.0 / RHO_SPAN
            self._num += w * (excess - self._num)
            self._den += w * (d2 - self._den)
        if len(self._last) == 2:
            (z0, p0), (z1, p1) = self._last
            a = self.theta[:self.l]
            if self.calibrating:        # (z - M B a) - 2 (z1 - M B1 a) + (z0 - M B0 a)
                sample = _second_difference(self.M, a, z, phi, z1, p1, z0, p0) / (6.0 * self.m)
            else:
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


# The calibrating EKF's arithmetic (section 13), compiled: in numpy its many small products
# made the law's step 0.55-0.63 ms against 0.12-0.18 ms with the estimation off (python -m
# adaptive_tracker.sim.calibration --timing, docs/performance.md (a2)). TipFilter keeps the
# control flow (the start's buffer, the KEEP_OUTLIERS retry, the replay's scheduling and its
# ``repair``). No SciPy: numba's np.linalg and @ need it, so products, eigh (cyclic Jacobi)
# and solve (LU with partial pivoting, as LAPACK's gesv) are written out.

@jit
def _walk(P, held, l, m, nw, dt):  # noqa: E741
    """Add the random walks over ``dt`` to P's diagonal over theta = (a, c, w, delta).

    The lengths', the rotation's and the stamp error's walks (c's, rho^2 |d|^2 + q_w dt, is
    the caller's); where ``held``, P[i, i] stays (a held variance stays zero).
    """
    n = P.shape[0]
    for i in range(n):
        if held[i]:
            continue
        if i < l:
            P[i, i] += THETA_WALK * dt
        elif l + m <= i < l + m + nw:
            P[i, i] += W_WALK * dt
        elif i == n - 1:
            P[i, i] += STAMP_WALK * dt


@jit
def _nonlinear_var(P, y, MB, phi_dot, l, m, nw):  # noqa: E741
    """Return the variance of what the linearisation leaves out, per axis.

    The second-order terms of the rotation (sigma_w^2 |y| / 2) and the products w a and
    delta a (sigma_w |M B| sigma_a, sigma_delta |Phi_dot| sigma_a). Large while the
    calibration is uncertain, it keeps the first steps from trusting the linear model too
    far.
    """
    sw2 = P[l + m, l + m]
    for i in range(l + m + 1, l + m + nw):
        sw2 = max(sw2, P[i, i])
    sd = math.sqrt(max(P[-1, -1], 0.0))
    sa = 0.0
    if l:
        amax = P[0, 0]
        for i in range(1, l):
            amax = max(amax, P[i, i])
        sa = math.sqrt(max(amax, 0.0))
    ny = math.sqrt(np.sum(y * y))
    nmb = math.sqrt(np.sum(MB * MB))
    npd = math.sqrt(np.sum(phi_dot * phi_dot))
    return (0.5 * sw2 * ny) ** 2 + sw2 * (nmb * sa) ** 2 + (sd * npd * sa) ** 2


@jit
def _mv(A, x):
    """Return A x (loops: numba's @ would need SciPy's BLAS)."""
    y = np.empty(A.shape[0])
    for i in range(A.shape[0]):
        acc = 0.0
        for j in range(A.shape[1]):
            acc += A[i, j] * x[j]
        y[i] = acc
    return y


@jit
def _mm(A, B):
    """Return A B."""
    C = np.empty((A.shape[0], B.shape[1]))
    for i in range(A.shape[0]):
        for j in range(B.shape[1]):
            acc = 0.0
            for k in range(A.shape[1]):
                acc += A[i, k] * B[k, j]
            C[i, j] = acc
    return C


@jit
def _mmt(A, B):
    """Return A B^T."""
    C = np.empty((A.shape[0], B.shape[0]))
    for i in range(A.shape[0]):
        for j in range(B.shape[0]):
            acc = 0.0
            for k in range(A.shape[1]):
                acc += A[i, k] * B[j, k]
            C[i, j] = acc
    return C


@jit
def _jacobian(MB, y, Mphi_dot_a, n, H):  # noqa: N803
    """Set H = [M B, I, -[y]x, -M Phi_dot a], the calibrating model's (section 13)."""
    m, l = MB.shape  # noqa: E741
    H[:, :] = 0.0
    H[:, :l] = MB
    for k in range(m):
        H[k, l + k] = 1.0
        H[k, n - 1] = -Mphi_dot_a[k]
    c = l + m
    if m == 2:
        H[0, c], H[1, c] = -y[1], y[0]
    else:
        H[0, c + 1], H[0, c + 2] = y[2], -y[1]
        H[1, c], H[1, c + 2] = -y[2], y[0]
        H[2, c], H[2, c + 1] = y[1], -y[0]


@jit
def _turn(dw, M, out):
    """Set out = R(dw) M: exp([dw]x) (Rodrigues) for m = 3, the angle dw[0] about z for 2."""
    m = M.shape[0]
    if m == 2:
        cw, sw = math.cos(dw[0]), math.sin(dw[0])
        R = np.array([[cw, -sw], [sw, cw]])
    else:
        th = math.sqrt(dw[0] * dw[0] + dw[1] * dw[1] + dw[2] * dw[2])
        K = np.array([[0.0, -dw[2], dw[1]], [dw[2], 0.0, -dw[0]], [-dw[1], dw[0], 0.0]])
        if th < 1e-12:
            R = np.eye(3) + K
        else:
            R = np.eye(3) + math.sin(th) / th * K + _mm((1.0 - math.cos(th)) / th ** 2 * K, K)
    out[:, :] = _mm(R, M)


@jit
def _eigh(A):
    """Return the eigenvalues (ascending) and eigenvectors (columns) of a small symmetric A.

    Cyclic Jacobi (as joint_limits._min_eig), to convergence.
    """
    n = A.shape[0]
    A = A.copy()
    V = np.eye(n)
    for _ in range(64):
        off = 0.0
        diag = 0.0
        for i in range(n):
            diag += A[i, i] * A[i, i]
            for j in range(i + 1, n):
                off += A[i, j] * A[i, j]
        if off <= 1e-40 * diag:
            break
        for p in range(n):
            for r in range(p + 1, n):
                if A[p, r] == 0.0:
                    continue
                theta = (A[r, r] - A[p, p]) / (2.0 * A[p, r])
                if abs(theta) > 1e150:
                    t = 0.5 / theta
                else:
                    t = math.copysign(1.0, theta) / (abs(theta) + math.sqrt(theta * theta + 1.0))
                c = 1.0 / math.sqrt(t * t + 1.0)
                s = t * c
                for k in range(n):
                    akp, akr = A[k, p], A[k, r]
                    A[k, p], A[k, r] = c * akp - s * akr, s * akp + c * akr
                for k in range(n):
                    apk, ark = A[p, k], A[r, k]
                    A[p, k], A[r, k] = c * apk - s * ark, s * apk + c * ark
                for k in range(n):
                    vkp, vkr = V[k, p], V[k, r]
                    V[k, p], V[k, r] = c * vkp - s * vkr, s * vkp + c * vkr
    lam = np.empty(n)
    for i in range(n):
        lam[i] = A[i, i]
    order = np.argsort(lam, kind='mergesort')
    return lam[order], V[:, order]


@jit
def _lu_solve(A, b):
    """Return (x, True) with A x = b, or (b, False) if A is singular (a pivot exactly 0).

    Gaussian elimination with partial pivoting, as np.linalg.solve (LAPACK's gesv).
    """
    n = A.shape[0]
    U = A.copy()
    x = b.copy()
    for j in range(n):
        p = j
        for i in range(j + 1, n):
            if abs(U[i, j]) > abs(U[p, j]):
                p = i
        if U[p, j] == 0.0:
            return b, False
        if p != j:
            for k in range(n):
                U[j, k], U[p, k] = U[p, k], U[j, k]
            x[j], x[p] = x[p], x[j]
        for i in range(j + 1, n):
            f = U[i, j] / U[j, j]
            for k in range(j + 1, n):
                U[i, k] -= f * U[j, k]
            x[i] -= f * x[j]
    for i in range(n - 1, -1, -1):
        acc = x[i]
        for k in range(i + 1, n):
            acc -= U[i, k] * x[k]
        x[i] = acc / U[i, i]
    return x, True


@jit
def _calibrating(theta, P, M, phi, phi_dot, phi_prev, z, offset, dt, rho2, R, gate, fit,
                 max_stamp_error, nw, B, H, M_new, out):
    """TipFilter._update_calibrating's EKF step (section 13); theta, P in place if taken.

    B = Phi + (s_k - delta) Phi_dot, H of the sample, M_new = exp([dw]x) M once fitted.
    out = (1 taken, 0 gated, -1 S not positive definite; distance in sigmas, excess, |d|^2,
    the linearisation's variance nl, c's walk).
    """
    m, l = phi.shape  # noqa: E741
    n = theta.shape[0]
    Pp = P.copy()
    held = np.empty(n, dtype=np.bool_)
    for i in range(n):
        held[i] = Pp[i, i] <= 0.0         # held: zero variance stays zero
    _walk(Pp, held, l, m, nw, dt)
    a = theta[:l]
    s = offset - theta[n - 1]
    for k in range(m):
        for j in range(l):
            B[k, j] = phi[k, j] + s * phi_dot[k, j]
    MB = _mm(M, B)
    y = _mv(M, _mv(B, a))
    _jacobian(MB, y, _mv(M, _mv(phi_dot, a)), n, H)
    nu = np.empty(m)
    d2 = 0.0
    for k in range(m):
        nu[k] = z[k] - (y[k] + theta[l + k])
        acc = 0.0
        for j in range(l):
            acc += (phi[k, j] - phi_prev[k, j]) * a[j]
        d2 += acc * acc
    PH = np.empty((n, m))              # P H^T
    for i in range(n):
        for k in range(m):
            acc = 0.0
            for j in range(n):
                acc += Pp[i, j] * H[k, j]
            PH[i, k] = acc
    S = np.empty((m, m))
    trace = 0.0
    for k1 in range(m):
        for k2 in range(m):
            acc = 0.0
            for j in range(n):
                acc += H[k1, j] * PH[j, k2]
            S[k1, k2] = acc
        trace += S[k1, k1]
    walk_c = rho2 * d2 + Q_WALK * dt
    nl = _nonlinear_var(Pp, y, MB, phi_dot, l, m, nw)
    for k in range(m):
        S[k, k] += walk_c + R + nl
    out[3], out[4], out[5] = d2, nl, walk_c
    L = np.zeros((m, m))               # Cholesky, or S not positive definite
    for i in range(m):
        for j in range(i + 1):
            acc = S[i, j]
            for k in range(j):
                acc -= L[i, k] * L[j, k]
            if i == j:
                if not acc > 0.0:
                    out[0], out[1] = -1.0, math.inf
                    return
                L[i, i] = math.sqrt(acc)
            else:
                L[i, j] = acc / L[j, j]
    w2 = 0.0                           # |L^-1 nu|^2 = nu^T S^-1 nu
    w = np.empty(m)
    nu2 = 0.0
    for i in range(m):
        acc = nu[i]
        for k in range(i):
            acc -= L[i, k] * w[k]
        w[i] = acc / L[i, i]
        w2 += w[i] * w[i]
        nu2 += nu[i] * nu[i]
    distance = math.sqrt(max(w2, 0.0))
    out[1], out[2] = distance, nu2 / m - trace / m - R
    if (gate > 0.0 and distance > gate) or (gate < 0.0 and nu2 > gate * gate):
        out[0] = 0.0
        return
    out[0] = 1.0
    for k in range(m):                 # c's walk
        Pp[l + k, l + k] += walk_c
        PH[l + k, k] += walk_c
    if not fit:
        for k in range(m):
            theta[l + k] += nu[k]
        P[:, :] = Pp
        return
    K = np.empty((n, m))               # K = P H^T S^-1
    for i in range(n):
        K[i, :] = _cho_solve(L, PH[i, :].copy())
    theta += _mv(K, nu)
    Q = Pp - _mmt(K, PH)
    for i in range(n):                 # symmetrised
        for j in range(n):
            P[i, j] = 0.5 * (Q[i, j] + Q[j, i])
    dw = theta[l + m:l + m + nw].copy()     # the rotation: onto M, w back to 0
    theta[l + m:l + m + nw] = 0.0
    _turn(dw, M, M_new)
    theta[n - 1] = min(max(theta[n - 1], -max_stamp_error), max_stamp_error)


@jit
def _excite(H, lm, scale_on, prev, has_prev, info, decay, var, Hc, share):
    """Run TipFilter._excitation's arithmetic.

    Hc: H's calibration columns, scaled; if ``has_prev``, info (in place) forgotten by
    ``decay`` plus dH^T dH / var, and share the weak directions' share of each axis.
    """
    m, nc = Hc.shape
    for k in range(m):
        for j in range(nc):
            Hc[k, j] = H[k, lm + j] * scale_on[j]
    if not has_prev:
        return
    dH = Hc - prev
    info[:, :] = decay * info + _mm(dH.T, dH) / var
    lam, V = _eigh(info)
    top = max(lam[-1], 0.0)
    for i in range(nc):
        acc = 0.0
        for j in range(nc):
            if lam[j] <= EXCITE_MIN or lam[j] <= EXCITE_RATIO * top:
                acc += V[i, j] ** 2
        share[i] = acc



@jit
def _rotvec3(R):
    """_rotvec: w with exp([w]x) = R."""
    th = math.acos(max(-1.0, min(1.0, 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0))))
    v = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return v if th < 1e-9 else v * (th / math.sin(th))


@jit
def _hold_kernel(theta, P, M, R0, on, scale_all, stamp_nominal, keep, l, theta_used,  # noqa: E741
                 frame):
    """TipFilter._hold's arithmetic: theta_used and frame for the law."""
    m = M.shape[0]
    n = theta.shape[0]
    nw = n - l - m - 1
    Rd = _mmt(M, R0)
    dall = np.empty(nw + 1)
    if m == 2:
        dall[0] = math.atan2(Rd[1, 0], Rd[0, 0])
    else:
        dall[:3] = _rotvec3(Rd)
    dall[nw] = theta[n - 1] - stamp_nominal
    nc = 0
    for i in range(nw + 1):
        nc += on[i]
    sel = np.empty(nc, dtype=np.int64)     # the estimated of (w, delta)
    k = 0
    for i in range(nw + 1):
        if on[i]:
            sel[k] = i
            k += 1
    scale = scale_all[sel]
    d = dall[sel] / scale
    cal = sel + (l + m)
    Pc = np.empty((nc, nc))
    for i in range(nc):
        for j in range(nc):
            Pc[i, j] = P[cal[i], cal[j]]
    A = np.empty((nc, nc))
    for i in range(nc):
        for j in range(nc):
            A[i, j] = 0.5 * (Pc[i, j] + Pc[j, i]) / (scale[i] * scale[j])
    lam, V = _eigh(A)
    vd = _mv(V.T, d)
    delta = np.zeros(nc)                  # the change held back
    for c in range(nc):
        if keep or abs(vd[c] / math.sqrt(max(lam[c], 1e-300))) <= SIGNIFICANT:
            for i in range(nc):
                delta[i] += V[i, c] * vd[c]
    for i in range(nc):
        delta[i] = -delta[i] * scale[i]
    dc = np.zeros(nw + 1)
    for i in range(nc):
        dc[sel[i]] = delta[i]
    theta_used[:] = theta[:l + m]
    sol, ok = _lu_solve(Pc, delta)
    if ok:
        for i in range(l + m):
            acc = 0.0
            for j in range(nc):
                acc += P[i, cal[j]] * sol[j]
            theta_used[i] += acc
    _turn(dc[:nw], M, frame)


@jit
def _replay_step(x, P, held, dt, walk_c, z, phi, phi_dot, offset, R, th_lin, M_lin, P_lin):
    """Run one sample of TipFilter._replay: x = theta - th_lin and P in place.

    The linear filter of the model linearised at (th_lin, M_lin); ``R``: the noise and the
    pairing's variance.
    """
    m, l = phi.shape  # noqa: E741
    n = x.shape[0]
    nw = n - l - m - 1
    _walk(P, held, l, m, nw, dt)
    for k in range(m):
        P[l + k, l + k] += walk_c
    a = th_lin[:l]
    s = offset - th_lin[n - 1]
    B = phi + s * phi_dot
    MB = _mm(M_lin, B)
    y = _mv(MB, a)
    H = np.empty((m, n))
    _jacobian(MB, y, _mv(M_lin, _mv(phi_dot, a)), n, H)
    Hx = _mv(H, x)
    nu = np.empty(m)
    for k in range(m):
        nu[k] = z[k] - (y[k] + th_lin[l + k]) - Hx[k]
    PH = _mmt(P, H)
    S = _mm(H, PH)
    nl = _nonlinear_var(P_lin, y, MB, phi_dot, l, m, nw)
    for k in range(m):
        S[k, k] += R + nl
    L = _cholesky(S)
    K = np.empty((n, m))               # K = P H^T S^-1
    for i in range(n):
        K[i, :] = _cho_solve(L, PH[i, :].copy())
    x += _mv(K, nu)
    Q = P - _mmt(K, PH)
    for i in range(n):
        for j in range(n):
            P[i, j] = 0.5 * (Q[i, j] + Q[j, i])



@jit
def _second_difference(M, a, z, phi, z1, p1, z0, p0):
    """Return |dd|^2, dd = (z - M phi a) - 2 (z1 - M p1 a) + (z0 - M p0 a) (TipFilter._accept)."""
    u, v, w = _mv(M, _mv(phi, a)), _mv(M, _mv(p1, a)), _mv(M, _mv(p0, a))
    acc = 0.0
    for k in range(z.shape[0]):
        d = ((z[k] - u[k]) - 2.0 * (z1[k] - v[k])) + (z0[k] - w[k])
        acc += d * d
    return acc


@jit
def _blend_terms(z, B, F, th, H, P, r):
    """Set r = z - (F B a + c), (a, c) = th; return tr(H P H^T) (TipFilter._blend_calibrating)."""
    m, l = B.shape  # noqa: E741
    x = _mv(F, _mv(B, th[:l]))
    for k in range(m):
        r[k] = z[k] - (x[k] + th[l + k])
    HP = _mm(H, P)
    trace = 0.0
    for k in range(m):
        acc = 0.0
        for j in range(H.shape[1]):
            acc += HP[k, j] * H[k, j]
        trace += acc
    return trace


class SensorFramePath(Path):
    """A path given in the sensor's frame, seen in the base frame's axes: M^T p(tau).

    The law tracks M^T x_hat (docs/derivation.md, section 13), so its path must be turned
    the same way; ``frame`` returns the current M (None: the identity, sensor_fusion off or
    the sensor's frame nominal and not estimated). Everything else is the wrapped path's.
    """

    def __init__(self, path, frame):
        self.inner = path
        self._frame = frame

    def __getattr__(self, name):
        if name == 'inner':
            raise AttributeError(name)
        return getattr(self.inner, name)

    @property
    def period(self) -> float:
        """The wrapped path's period."""
        return self.inner.period

    @property
    def periodic(self) -> bool:  # type: ignore[override]
        """The wrapped path's."""
        return self.inner.periodic

    def cycle(self, tau):
        """Return the wrapped path's cycle."""
        return self.inner.cycle(tau)

    def _turn(self, v):
        M = self._frame()
        return v if M is None else tuple((M.T @ np.asarray(v, dtype=float)).tolist())

    def position(self, tau):
        """Return M^T p(tau)."""
        return self._turn(self.inner.position(tau))

    def evaluate(self, tau):
        """Return M^T of p(tau), dp/dtau, d2p/dtau2."""
        return tuple(self._turn(v) for v in self.inner.evaluate(tau))

    def sensor_position(self, tau):
        """Return p(tau) in the sensor frame, as the user gave it."""
        return self.inner.position(tau)

    def anchor(self, x0):
        """Return the path begun at the base-axes position ``x0`` (M x0 in the sensor's)."""
        M = self._frame()
        x = x0 if M is None else (M @ np.asarray(x0, dtype=float)).tolist()
        return SensorFramePath(self.inner.anchor(x), self._frame)

    def nearest(self, x, tau0):
        """Return the path time nearest the base-axes position ``x``."""
        M = self._frame()
        x = x if M is None else (M @ np.asarray(x, dtype=float)).tolist()
        return self.inner.nearest(x, tau0)


class JointNoise:
    """The noise of each joint's measured position, from the joint states themselves.

    For three states at t0 < t1 < t2 the middle one's distance from the line through the other
    two, r = q1 - (w0 q0 + w2 q2), w0 = (t2 - t1) / (t2 - t0), w2 = 1 - w0, has variance
    (1 + w0^2 + w2^2) sigma^2 for white noise, whatever the spacing (a live loop's joint states
    are 1-3 ms apart), and the motion leaves only its curvature, q_ddot dt^2, about 1e-6 rad
    at 1 rad/s^2 and 1 kHz. A running mean over NOISE_SPAN samples, each capped at 9 x the
    estimate; None before NOISE_WARMUP.
    """

    def __init__(self, n: int):
        self.n = n
        self.reset()

    def reset(self) -> None:
        """Forget the samples (a stop: the next ones may be apart by the stop)."""
        self._last = []
        self._var = np.zeros(self.n)
        self._count = 0

    @property
    def variance(self) -> Optional[np.ndarray]:
        """Per joint, rad^2; None before NOISE_WARMUP samples."""
        return self._var if self._count >= NOISE_WARMUP else None

    def add(self, t: float, q) -> None:
        """Take the joint state ``q`` of instant ``t`` (ignored unless newer than the last)."""
        last = self._last
        if last and t <= last[-1][0]:
            return
        if len(last) == 2:
            (t0, q0), (t1, q1) = last
            w0 = (t - t1) / (t - t0)
            w2 = 1.0 - w0
            k = 1.0 / (1.0 + w0 * w0 + w2 * w2)
            sample = np.array([(b - w0 * a - w2 * c) ** 2 * k for a, b, c in zip(q0, q1, q)])
            if self._count >= NOISE_WARMUP:
                sample = np.minimum(sample, 9.0 * self._var + 1e-18)
                self._var += (sample - self._var) / NOISE_SPAN
            else:
                self._var += (sample - self._var) / (self._count + 1)
            self._count += 1
            last[0], last[1] = last[1], (t, q)
        else:
            last.append((t, q))
