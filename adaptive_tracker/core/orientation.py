"""The tool's orientation for ``task: pose`` (issue 28): R(q), its exact Jacobian, the error.

docs/derivation.md, section 14, derives all of it.  In short:

* A chain of revolute joints and fixed rotations (core/kinematics.SerialArm) turns its
  frame only at its ROTATE and JOINT rows; a TRANSLATE row (one of the uncertain lengths
  a_p, the unknown tool's among them) moves the origin and never the axes.  So the tool's
  orientation R(q) and the angular Jacobian J_o(q) (column j: joint j's axis w_j in the base
  frame) depend on q and the chain's known angles only: they are exact while the position
  part x = Phi(q) a stays adaptive.  Not so for an arm whose twist angles alpha_i or joint
  offsets are uncertain (they are rotations), and not for the tool's own rotation against
  the flange, which the model does not know: J_o is the same for every frame fixed to the
  flange (they turn together), but R(q) is then the flange's, off by that constant rotation.
* The error is the rotation vector phi = log(R_d R^T) (base frame; no singularity for
  |phi| < pi, unlike Euler angles), and the law asks over each period for the rotation that
  takes phi to alpha phi, alpha = exp(-k_o h): R(t + h) = Exp(-alpha phi) R_d(t + h).
  Continuously, omega = R R_d^T omega_d + k_o phi gives d phi / dt = -k_o phi exactly.
* The position rows (the adaptive law's, in m/s) and the orientation rows (rad/s, times the
  weight w_o in m/rad) are solved together by one damped pseudo-inverse; with the stacked
  6 x n Jacobian of full rank both are met exactly whatever w_o, and the repeatability term
  of Eq. (26c) keeps the n - 6 dimensional null space left (none on a 6-joint arm).

The kernels are compiled by numba like core/kinematics.py's; ``AdaptiveLaw._pose_stage`` calls
``pose_kernel`` once a tick, after the position law's own compiled tick.
"""

import math
from typing import Optional, Sequence, Tuple

import numpy as np

from adaptive_tracker.core import joint_limits, kinematics
from adaptive_tracker.core.fusion import rpy_matrix  # noqa: F401  (URDF rpy, one copy)
from adaptive_tracker.core.joint_limits import _min_eig, _solve_spd
from adaptive_tracker.core.kinematics import (
    _move,
    _turn,
    chain_jacobian,
    jit,
    refresh_stale_kernels,
    scaled_command,
    TRANSLATE,
)
from adaptive_tracker.core.trajectory import (
    clamped_spline,
    Kind,
    Knots,
    LIMIT_TOLERANCE,
    TrajectoryRejected,
)

#: the orientation references of ``orientation_reference``
REFERENCES = ('hold', 'fixed', 'path')
#: below this angle (rad) log and exp use their series (no 0 / 0)
SMALL_ANGLE = 1e-6


class OrientationError(ValueError):
    """An orientation input is not acceptable (not a rotation, not finite)."""


# ------------------------------------------------------------------ compiled kernels
@jit
def chain_rotation(chain, q, R):
    """R(q) into R (3 x 3): the last frame's axes in the base frame (the lengths play no part)."""
    R[:, :] = 0.0
    for i in range(3):
        R[i, i] = 1.0
    w = np.empty(3)
    theta, cos_t, sin_t = 0.0, 1.0, 0.0
    for k in range(chain.shape[0]):
        if chain[k, 0] != TRANSLATE:
            theta, cos_t, sin_t = _move(R, theta, cos_t, sin_t, chain[k], q, w)
    if theta != 0.0:
        _turn(R, 2, cos_t, sin_t)


@jit
def chain_angular_jacobian(chain, q, Jo):
    """J_o(q) into Jo (3 x n): column j is joint j's axis w_j in the base frame.

    omega = J_o(q) q_dot is the angular velocity of every frame fixed after the last joint.
    """
    R = np.eye(3)
    w = np.empty(3)
    theta, cos_t, sin_t = 0.0, 1.0, 0.0
    for k in range(chain.shape[0]):
        if chain[k, 0] == TRANSLATE:
            continue
        theta, cos_t, sin_t = _move(R, theta, cos_t, sin_t, chain[k], q, w)
        if chain[k, 0] == 2:                       # JOINT: its axis before it turned
            j = int(chain[k, 2])
            for r in range(3):
                Jo[r, j] = w[r]


@jit
def rotation_log(R, out):
    """Write the rotation vector phi of R into out (|phi| <= pi), through R's unit quaternion.

    Shepperd's choice of the largest of 1 + trace, 1 + 2 R_ii - trace keeps every case well
    conditioned, near pi too, where the skew part of R vanishes; the scalar part is taken >= 0
    (the shorter of the two rotations).
    """
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    k, best = -1, tr
    for i in range(3):
        if R[i, i] > best:
            k, best = i, R[i, i]
    if k < 0:
        s = 2.0 * math.sqrt(max(1.0 + tr, 0.0))
        w = 0.25 * s
        x = (R[2, 1] - R[1, 2]) / s
        y = (R[0, 2] - R[2, 0]) / s
        z = (R[1, 0] - R[0, 1]) / s
    elif k == 0:
        s = 2.0 * math.sqrt(max(1.0 + 2.0 * R[0, 0] - tr, 0.0))
        w = (R[2, 1] - R[1, 2]) / s
        x = 0.25 * s
        y = (R[0, 1] + R[1, 0]) / s
        z = (R[0, 2] + R[2, 0]) / s
    elif k == 1:
        s = 2.0 * math.sqrt(max(1.0 + 2.0 * R[1, 1] - tr, 0.0))
        w = (R[0, 2] - R[2, 0]) / s
        x = (R[0, 1] + R[1, 0]) / s
        y = 0.25 * s
        z = (R[1, 2] + R[2, 1]) / s
    else:
        s = 2.0 * math.sqrt(max(1.0 + 2.0 * R[2, 2] - tr, 0.0))
        w = (R[1, 0] - R[0, 1]) / s
        x = (R[0, 2] + R[2, 0]) / s
        y = (R[1, 2] + R[2, 1]) / s
        z = 0.25 * s
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    nv = math.sqrt(x * x + y * y + z * z)
    # phi = 2 atan2(|v|, w) v / |v|; its series 2 v / w (1 - |v|^2 / (3 w^2)) near 0
    scale = 2.0 * math.atan2(nv, w) / nv if nv > 0.5 * SMALL_ANGLE else \
        2.0 / w * (1.0 - nv * nv / (3.0 * w * w))
    out[0], out[1], out[2] = scale * x, scale * y, scale * z


@jit
def rotation_exp(phi, R):
    """Exp(phi) into R (3 x 3): Rodrigues' formula, its series below SMALL_ANGLE."""
    t2 = phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2]
    t = math.sqrt(t2)
    if t > SMALL_ANGLE:
        a, b = math.sin(t) / t, (1.0 - math.cos(t)) / t2
    else:
        a, b = 1.0 - t2 / 6.0, 0.5 - t2 / 24.0
    x, y, z = phi[0], phi[1], phi[2]
    R[0, 0] = 1.0 - b * (y * y + z * z)
    R[1, 1] = 1.0 - b * (x * x + z * z)
    R[2, 2] = 1.0 - b * (x * x + y * y)
    R[0, 1], R[1, 0] = b * x * y - a * z, b * x * y + a * z
    R[0, 2], R[2, 0] = b * x * z + a * y, b * x * z - a * y
    R[1, 2], R[2, 1] = b * y * z - a * x, b * y * z + a * x


@jit
def orientation_rate(R, R_d, R_d_next, alpha, h, phi, omega):
    """Write the angular velocity to hold over the next period, and the error, in place.

    phi = log(R_d R^T); omega = log(Exp(-alpha phi) R_d_next R^T) / h: the rotation that
    leaves the error alpha phi at t + h (docs/derivation.md, section 14).
    """
    E = R_d @ R.T
    rotation_log(E, phi)
    back = np.empty(3)
    for i in range(3):
        back[i] = -alpha * phi[i]
    X = np.empty((3, 3))
    rotation_exp(back, X)
    rotation_log(X @ (R_d_next @ R.T), omega)
    for i in range(3):
        omega[i] /= h


@jit
def pose_kernel(chain, a_hat, q, u_prev, q_ini, K, v_p, R_d, R_d_next, C, prm, u, e_o):
    """Compute one tick of the combined law (section 14) into u; e_o = log(R R_d^T).

    R = R(q) C is the tool (C = I: the model's; C = R(q_m)^T R_m: ee_pose's R_m moved
    from its joints q_m); omega from ``orientation_rate``; then u = w + J^+ (v - J w) with
    J = [J_hat; w_o J_o] and v = [v_p; w_o omega] at q_mid = q + h u_prev / 2,
    w = K (q_ini - q_mid), the damped pseudo-inverse and the scaling to vmax of law._command.
    ``prm`` = (alpha, w_o, h, damping, threshold, vmax).  Returns (sigma_min, saturated,
    code): code 1 if J is singular with no damping (u untouched).
    """
    alpha, weight, h, mu_max, threshold, vmax = prm[0], prm[1], prm[2], prm[3], prm[4], prm[5]
    n = q.shape[0]
    R0 = np.empty((3, 3))
    chain_rotation(chain, q, R0)
    R = R0 @ C
    phi, omega = np.empty(3), np.empty(3)
    orientation_rate(R, R_d, R_d_next, alpha, h, phi, omega)
    for i in range(3):
        e_o[i] = -phi[i]
    q_mid = np.empty(n)
    w = np.empty(n)
    for j in range(n):
        q_mid[j] = q[j] + 0.5 * h * u_prev[j]
        w[j] = K * (q_ini[j] - q_mid[j])
    Jp = np.empty((3, n))
    chain_jacobian(chain, q_mid, a_hat, Jp)
    Jo = np.zeros((3, n))
    chain_angular_jacobian(chain, q_mid, Jo)
    J = np.empty((6, n))
    rhs = np.empty(6)
    for i in range(3):
        rhs[i] = v_p[i]
        rhs[3 + i] = weight * omega[i]
        for j in range(n):
            J[i, j] = Jp[i, j]
            J[3 + i, j] = weight * Jo[i, j]
    for i in range(6):                           # v - J w
        acc = 0.0
        for j in range(n):
            acc += J[i, j] * w[j]
        rhs[i] -= acc
    G = np.empty((6, 6))
    for i in range(6):                           # J J^T
        for k in range(i + 1):
            acc = 0.0
            for j in range(n):
                acc += J[i, j] * J[k, j]
            G[i, k] = G[k, i] = acc
    smallest = _min_eig(G)
    sigma = math.sqrt(smallest) if smallest > 0.0 else 0.0
    if sigma < threshold:
        if sigma == 0.0 and mu_max == 0.0:
            return sigma, False, 1
        mu2 = mu_max * mu_max * (1.0 - (sigma / threshold) ** 2)
        for i in range(6):
            G[i, i] += mu2
    if not _solve_spd(G, rhs):
        return sigma, False, 1
    return sigma, scaled_command(J, rhs, w, vmax, u), 0


# The kernels inline kinematics' frame helpers and call joint_limits' small linear algebra:
# rebuild them when those files change (numba checks only this one).
refresh_stale_kernels((chain_rotation, chain_angular_jacobian, orientation_rate, pose_kernel),
                      (kinematics, joint_limits), 'orientation.depends')


# ------------------------------------------------------------------ Python helpers
def rotation(model, q: Sequence[float]) -> np.ndarray:
    """Return R(q) of a SerialArm (3 x 3), the model's tool orientation."""
    R = np.empty((3, 3))
    chain_rotation(model.chain, np.asarray(q, dtype=float), R)
    return R


def angular_jacobian(model, q: Sequence[float]) -> np.ndarray:
    """Return J_o(q) of a SerialArm (3 x n)."""
    Jo = np.zeros((3, model.n))
    chain_angular_jacobian(model.chain, np.asarray(q, dtype=float), Jo)
    return Jo


def log(R) -> np.ndarray:
    """Return the rotation vector of the rotation matrix R (|phi| <= pi)."""
    R = np.ascontiguousarray(R, dtype=float)
    out = np.empty(3)
    rotation_log(R, out)
    return out


def exp(phi) -> np.ndarray:
    """Return Exp(phi), the rotation by |phi| about phi / |phi|."""
    R = np.empty((3, 3))
    rotation_exp(np.asarray(phi, dtype=float), R)
    return R


def angle_between(A, B) -> float:
    """Return the angle of the rotation A B^T (rad, in [0, pi])."""
    return float(np.linalg.norm(log(np.asarray(A) @ np.asarray(B).T)))




def quaternion(R) -> Tuple[float, float, float, float]:
    """Return R as a unit quaternion (x, y, z, w), w >= 0 (geometry_msgs order)."""
    phi = log(R)
    t = float(np.linalg.norm(phi))
    if t < SMALL_ANGLE:
        return (0.5 * phi[0], 0.5 * phi[1], 0.5 * phi[2], 1.0)
    s = math.sin(0.5 * t) / t
    return (s * phi[0], s * phi[1], s * phi[2], math.cos(0.5 * t))


def quaternion_matrix(xyzw: Sequence[float]) -> np.ndarray:
    """Return the rotation matrix of a quaternion (x, y, z, w); it is normalised first."""
    x, y, z, w = (float(v) for v in xyzw)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not math.isfinite(n) or n < 1e-9:
        raise OrientationError(f'a quaternion must be finite and non-zero, got {list(xyzw)}')
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def align_z(R, normal: Sequence[float]) -> np.ndarray:
    """Return the rotation nearest R whose z axis is +-normal (the sign nearer R's z axis).

    The shortest turn of R's z axis onto the normal, applied to R: the tool keeps its
    heading about the normal as far as it can (``orientation_reference: path``).
    """
    n = np.asarray(normal, dtype=float)
    n = n / np.linalg.norm(n)
    z = np.asarray(R)[:, 2]
    if float(z @ n) < 0.0:
        n = -n
    axis = np.cross(z, n)
    s, c = float(np.linalg.norm(axis)), float(z @ n)
    if s < 1e-12:
        return np.array(R, dtype=float)
    return exp(axis / s * math.atan2(s, c)) @ np.asarray(R)


# ------------------------------------------------------------------ the reference
def _min_jerk(u: float) -> float:
    """s(u) = 10 u^3 - 15 u^4 + 6 u^5 on [0, 1]: rest to rest, peak rate 1.875."""
    u = min(max(u, 0.0), 1.0)
    return u * u * u * (10.0 + u * (-15.0 + 6.0 * u))


class OrientationReference:
    """R_d(t): a goal orientation reached along the geodesic, within a peak angular speed.

    A new goal (start, ``orientation_rpy`` changed) is planned from where the reference is
    as a min-jerk turn about one fixed axis: R_d(t) = Exp(s(u) phi_0) R_0, phi_0 = log(R_goal
    R_0^T), u = (t - t0) / D with D = 1.875 |phi_0| / omega_max, so its angular speed never
    exceeds ``max_angular_speed`` and starts and ends at rest.
    """

    def __init__(self, max_angular_speed: float):
        self.max_angular_speed = float(max_angular_speed)
        self.goal: Optional[np.ndarray] = None
        self._start = np.eye(3)
        self._phi0 = np.zeros(3)
        self._t0, self._duration = 0.0, 0.0
        self._traj: Optional[OrientationTrajectory] = None
        #: counts the plans that turn R_d (a turn or a trajectory): the law's home follows
        self.turns = 0

    @property
    def active(self) -> bool:
        """Whether a goal is set."""
        return self.goal is not None

    def set_goal(self, goal, t: float, start=None) -> float:
        """Turn from ``start`` (default: the reference at t) to ``goal``; return the duration."""
        R0 = self.at(t) if start is None else np.array(start, dtype=float)
        self._traj = None
        self.goal = np.array(goal, dtype=float)
        self._start = R0
        self._phi0 = log(self.goal @ R0.T)
        self._t0 = float(t)
        angle = float(np.linalg.norm(self._phi0))
        self._duration = 1.875 * angle / self.max_angular_speed if angle > 0.0 else 0.0
        if self._duration > 0.0:
            self.turns += 1
        return self._duration

    def at(self, t: float) -> np.ndarray:
        """Return R_d(t)."""
        if self.goal is None:
            raise OrientationError('the orientation reference has no goal yet')
        if self._traj is not None:
            return self._traj.at(t)
        if self._duration <= 0.0 or t >= self._t0 + self._duration:
            return self.goal
        s = _min_jerk((t - self._t0) / self._duration)
        return exp(s * self._phi0) @ self._start

    def shift(self, offset: float) -> None:
        """Move the plan's times by ``offset`` (a jump of the caller's clock)."""
        self._t0 += offset
        if self._traj is not None:
            self._traj.shift(offset)

    def follow(self, traj: 'OrientationTrajectory') -> None:
        """Take R_d(t) from a timed trajectory (built from this reference) until a new goal."""
        self._traj = traj
        self.goal = traj.last
        self.turns += 1

    @property
    def end(self) -> float:
        """The time from which R_d holds still (the end of the turn or of the trajectory)."""
        if self._traj is not None:
            return float(self._traj.knots.t[-1])
        return self._t0 + self._duration

    @property
    def following(self) -> Optional['OrientationTrajectory']:
        """The trajectory R_d follows, or None."""
        return self._traj

    def angular_velocity(self, t: float, dt: float = 1e-4) -> np.ndarray:
        """Return R_d's angular velocity at t (base frame), a central difference."""
        return log(self.at(t + dt) @ self.at(t - dt).T) / (2.0 * dt)

    @property
    def turning(self) -> bool:
        """Whether the last planned turn has a duration (not necessarily still running)."""
        return self._duration > 0.0


class OrientationTrajectory:
    """R_d(t) through timed orientations (``reference_trajectory`` with task pose), C2.

    Built at law time t0 from the reference R_0 = R_d(t0) and its angular velocity w0: the
    rotation vectors phi_k = log(R_0^T R_k) of the points after t0, a cubic spline through
    (t0, 0), (t_k, phi_k), C2, leaving t0 with phi' = R_0^T w0 (R_d's own rate: no kink where
    it joins) and at rest at the last point, which R_d then holds: R_d(t) = R_0 Exp(phi(t)).
    The tool turns at |J_r(phi) phi'| <= |phi'| (the right Jacobian of SO(3) has norm 1), so
    the spline's |phi'| within ``max_angular_speed`` keeps R_d within it: a trajectory over
    it is refused (core/trajectory.TrajectoryRejected, over_limits). Each point is taken the
    short way round from R_0 (log), so one trajectory turns less than 180 deg from where it
    starts; a point 180 deg away (no shorter way) is refused (bad_orientation).
    """

    def __init__(self, t0: float, R0, w0, times: Sequence[float], rotations,
                 max_angular_speed: float):
        self.R0 = np.array(R0, dtype=float)
        keep = [k for k, tk in enumerate(times) if tk > t0]
        if not keep:
            raise TrajectoryRejected(Kind.EMPTY, 'no orientation after the replacement time')
        t = np.array([t0] + [float(times[k]) for k in keep])
        P = np.zeros((len(t), 3))
        for i, k in enumerate(keep):
            P[i + 1] = log(self.R0.T @ np.asarray(rotations[k], dtype=float))
            if np.linalg.norm(P[i + 1]) > math.pi - 1e-6:
                raise TrajectoryRejected(Kind.BAD_ORIENTATION, (
                    f'point {k} is {math.degrees(np.linalg.norm(P[i + 1])):.1f} deg from the '
                    'orientation reference: less than 180 deg in one trajectory'))
        V, A = clamped_spline(t, P, self.R0.T @ np.asarray(w0, dtype=float))
        self.knots = Knots(t, P, V, A)
        peak = self.knots.peaks()[0]
        if peak > max_angular_speed * (1.0 + LIMIT_TOLERANCE):
            raise TrajectoryRejected(Kind.OVER_LIMITS, (
                f'peak angular speed {peak:.4g} rad/s over reference_max_angular_speed '
                f'{max_angular_speed:g}'))
        self.peak = peak
        self.last = self.R0 @ exp(P[-1])

    def at(self, t: float) -> np.ndarray:
        """Return R_d(t) (before t0: R_0; after the last point: that point)."""
        return self.R0 @ exp(self.knots.position(t))

    def shift(self, offset: float) -> None:
        """Move the knots' times by ``offset``."""
        k = self.knots
        self.knots = type(k)(k.t + offset, k.P, k.V, k.A)


def plane_normal(path) -> Optional[np.ndarray]:
    """Return the unit normal of the plane a path lies in (u1 x u2), or None (no plane)."""
    inner = getattr(path, 'inner', None)          # a path wrapped in a sensor frame
    if inner is not None:
        path = inner
    axes = getattr(path, 'axes', None)
    if axes is not None and len(axes[0]) == 3:
        n = np.cross(axes[0], axes[1])
    elif type(path).__name__ == 'TiltedCircle':
        n = np.cross((math.cos(path.tilt), 0.0, math.sin(path.tilt)), (0.0, 1.0, 0.0))
    else:
        return None
    return n / np.linalg.norm(n)
