"""Kinematic models: forward kinematics, Jacobian J(q, a), regressor Y_k(q, q_dot).

The law needs only two things of an arm (Eq. 3 and its integral form):

* ``param_matrix(q)``: Phi(q), with the end-effector position x = Phi(q) a.  Then
  Y_k(q, q_dot) = dPhi/dt, J(q, a) q_dot = Y_k(q, q_dot) a (Eq. 3), and the exact
  integral of Y_k over a control period is Phi(q_k) - Phi(q_{k-1}).
* ``jacobian(q, a)``: J(q, a) = d(Phi(q) a)/dq.

Every model here is a ``SerialArm``: a chain of elementary transforms, each a rotation of
the moving frame about one of its own axes (fixed, or by a joint angle) or a translation
along one of its axes by one of the uncertain lengths a_p.  Positions of such a chain are
linear in the lengths, so the planar arm of the paper and spatial Denavit-Hartenberg arms
(lengths a_i, d_i uncertain; angles alpha_i and joint offsets known) share one set of
kernels.  The kernels are compiled by numba and cached on disk (docs/performance.md); the
law calls them from its own compiled step, and the methods below wrap them for Python
callers (arguments checked, matrices as lists of rows).
"""

from abc import ABC, abstractmethod
import hashlib
import math
import os
import pathlib
import shutil
import tempfile
from typing import Callable, List, Optional, Sequence, Tuple

import numba
import numpy as np

Matrix = List[List[float]]

#: numba's cache files of the kernels (index, data) and refresh_stale_kernels' stamp
KERNEL_CACHE_SUFFIXES = ('.nbi', '.nbc', '.depends')


def _writable(path: str) -> bool:
    """Return whether ``path`` exists or can be made, and a file can be written in it."""
    try:
        os.makedirs(path, exist_ok=True)
        tempfile.TemporaryFile(dir=path).close()
        return True
    except OSError:
        return False


def _private_dir(path: str) -> bool:
    """Return whether ``path`` is (now) a directory of this user's that no other can write."""
    try:
        os.makedirs(path, mode=0o700, exist_ok=True)
        st = os.stat(path)
    except OSError:
        return False
    return st.st_uid == os.getuid() and not st.st_mode & 0o022 and _writable(path)


def seed_kernel_cache(here: Optional[str] = None,
                      writable: Callable[[str], bool] = _writable) -> Optional[str]:
    """Make the kernels compiled at install time usable where numba will look for them.

    setup.py compiles the kernels into core/__pycache__ of the install (issue 27: a first
    start without them compiles for 15-35 s). numba only uses a cache directory it can
    write: with NUMBA_CACHE_DIR set, or the install read-only for the user who runs the
    node, it looks in NUMBA_CACHE_DIR or in the user's cache (~/.cache/numba), which are
    empty, and compiles. This copies the installed cache files there first (those missing
    or older); with neither writable (no HOME), it points numba at a private directory
    under the temporary one, seeded the same way, instead of numba's "no locator available"
    error. Returns the directory seeded, or None (the installed cache is used in place, or
    there is none). Content hashes key numba's cache, so a copy is as valid as the original.
    ADAPTIVE_TRACKER_NO_KERNEL_CACHE=1 skips it (numba's own behaviour: the benchmark's
    "before").
    """
    if os.environ.get('ADAPTIVE_TRACKER_NO_KERNEL_CACHE'):
        return None
    here = here or os.path.dirname(os.path.abspath(__file__))
    shipped = os.path.join(here, '__pycache__')
    try:
        from numba.core.caching import _CacheLocator
        from numba.misc.appdirs import AppDirs
        files = [f for f in os.listdir(shipped) if f.endswith(KERNEL_CACHE_SUFFIXES)]
    except (ImportError, OSError):
        return None
    if not files:
        return None
    if numba.config.CACHE_DIR:
        base = numba.config.CACHE_DIR
    elif writable(shipped):
        return None
    else:
        base = AppDirs(appname='numba', appauthor=False).user_cache_dir
        if not writable(base):
            base = os.path.join(tempfile.gettempdir(), f'numba-cache-{os.getuid()}')
            if not _private_dir(base):
                return None
            numba.config.CACHE_DIR = base
    target = os.path.join(base, _CacheLocator.get_suitable_cache_subpath(
        os.path.join(here, 'kinematics.py')))
    if not writable(target):
        return None
    for f in files:
        src, dst = os.path.join(shipped, f), os.path.join(target, f)
        try:
            if not os.path.exists(dst) or os.path.getmtime(dst) < os.path.getmtime(src):
                shutil.copy2(src, dst)
        except OSError:
            return None
    return target


seed_kernel_cache()
# numba.njit(cache=True): compiled at the first call, then loaded from __pycache__.
jit = numba.njit(cache=True)
# Small helpers of the kernels, inlined into them (a call passing array views costs more).
inline = numba.njit(cache=True, inline='always')


def refresh_stale_kernels(kernels, dependencies, name: str) -> None:
    """Drop the cached code of ``kernels`` if a module they call into has changed since.

    numba keys its on-disk cache on each function's own source file only, so a kernel that
    calls kernels of another file would keep running their old compiled code after an edit
    there.  The digest of the ``dependencies``' sources is kept beside the cache as ``name``;
    when it differs, ``recompile()`` (with no compiled signature yet, it flushes the cache)
    makes the next call compile afresh.  Call it at import, before the kernels run.
    """
    digest = hashlib.sha256(b''.join(pathlib.Path(m.__file__).read_bytes()
                                     for m in dependencies)).hexdigest()
    stamp = os.path.join(kernels[0].stats.cache_path, name)
    try:
        with open(stamp) as f:
            if f.read() == digest:
                return
    except OSError:
        pass
    for kernel in kernels:
        kernel.recompile()
    try:
        os.makedirs(os.path.dirname(stamp), exist_ok=True)
        with open(stamp, 'w') as f:
            f.write(digest)
    except OSError:     # a read-only cache: numba itself falls back to another directory
        pass


# One row of a chain is (op, axis, u, v); axis 0, 1, 2 is the moving frame's x, y or z.
TRANSLATE = 0   # along axis by v * a[u]: v = +1 or -1, the sign of the length in the table
ROTATE = 1      # a fixed rotation about axis: u = cos, v = sin of its angle
JOINT = 2       # revolute joint u about axis by q[u] + v (v: the joint's offset)


class ModelError(ValueError):
    """An argument does not fit the model (wrong length, not finite)."""


def check_vector(name: str, v: Sequence[float], n: int) -> None:
    """Raise ModelError unless ``v`` has ``n`` finite entries."""
    try:
        length = len(v)
    except TypeError:
        raise ModelError(f'{name} must be a sequence of {n} numbers, got {v!r}') from None
    if length != n:
        raise ModelError(f'{name} must have {n} entries, got {length}')
    for x in v:
        if not math.isfinite(x):
            raise ModelError(f'{name} must be finite, got {list(v)}')


class ArmModel(ABC):
    """A serial arm whose task position is linear in its parameters: x = Phi(q) a."""

    n: int   # joints
    m: int   # task-space dimension
    l: int   # kinematic parameters  # noqa: E741  (the paper's symbol)

    @abstractmethod
    def param_matrix(self, q: Sequence[float]) -> Matrix:
        """Return Phi(q), m x l, with fk(q, a) = Phi(q) a."""

    @abstractmethod
    def jacobian(self, q: Sequence[float], a: Sequence[float]) -> Matrix:
        """Return J(q, a) = d fk / dq, m x n (Eq. 2)."""

    @abstractmethod
    def regressor(self, q: Sequence[float], qdot: Sequence[float]) -> Matrix:
        """Return Y_k(q, q_dot), m x l, with J(q, a) q_dot = Y_k a (Eq. 3)."""

    @abstractmethod
    def jacobian_dot(self, q: Sequence[float], qdot: Sequence[float],
                     a: Sequence[float]) -> Matrix:
        """Return sum_i dJ/dq_i qdot_i at fixed a, m x n (the q part of dJ/dt)."""

    def fk(self, q: Sequence[float], a: Sequence[float]) -> Tuple[float, ...]:
        """Return the end-effector position x = f(q, a) = Phi(q) a (Eq. 1)."""
        check_vector('a', a, self.l)
        return tuple(sum(p * ai for p, ai in zip(row, a)) for row in self.param_matrix(q))


# ------------------------------------------------------------------ compiled kernels
# The moving frame is R Rz(theta): R (columns: its axes in the base frame) and a pending turn
# theta about its z axis, carried as (theta, cos_t, sin_t).  Joints about z add to
# theta instead of multiplying R: a planar arm's directions are then (cos, sin) of the summed
# angles exactly, and rounding does not build up along a chain of parallel joints.

@inline
def _turn(R, axis, cos_t, sin_t):
    """Rotate the frame R about its own ``axis`` by the angle of cosine cos_t, sine sin_t."""
    i, j = (axis + 1) % 3, (axis + 2) % 3
    for r in range(3):
        ri, rj = R[r, i], R[r, j]
        R[r, i] = cos_t * ri + sin_t * rj
        R[r, j] = cos_t * rj - sin_t * ri


@inline
def _direction(R, cos_t, sin_t, axis, out):
    """Write the moving frame's ``axis`` (frame R Rz(theta), cos_t, sin_t of theta) into out."""
    if axis == 0:
        for r in range(3):
            out[r] = cos_t * R[r, 0] + sin_t * R[r, 1]
    elif axis == 1:
        for r in range(3):
            out[r] = cos_t * R[r, 1] - sin_t * R[r, 0]
    else:
        for r in range(3):
            out[r] = R[r, 2]


@inline
def _move(R, theta, cos_t, sin_t, row, q, w):
    """Apply a ROTATE or JOINT row (a joint's axis before it goes to w); return the new turn."""
    op, axis, u, v = int(row[0]), int(row[1]), row[2], row[3]
    if op == JOINT and axis == 2:
        _direction(R, cos_t, sin_t, 2, w)
        theta += q[int(u)] + v
        return theta, math.cos(theta), math.sin(theta)
    if theta != 0.0:                  # settle the pending turn first
        _turn(R, 2, cos_t, sin_t)
        theta, cos_t, sin_t = 0.0, 1.0, 0.0
    if op == JOINT:
        _direction(R, cos_t, sin_t, axis, w)
        angle = q[int(u)] + v
        _turn(R, axis, math.cos(angle), math.sin(angle))
    else:
        _turn(R, axis, u, v)
    return theta, cos_t, sin_t


@jit
def chain_param_matrix(chain, q, phi):
    """Phi(q) into phi (m x l): column p is the direction, in the base frame, of length p."""
    m = phi.shape[0]
    phi[:, :] = 0.0
    R, d = np.eye(3), np.empty(3)
    theta, cos_t, sin_t = 0.0, 1.0, 0.0
    for k in range(chain.shape[0]):
        if chain[k, 0] == TRANSLATE:
            _direction(R, cos_t, sin_t, int(chain[k, 1]), d)
            p, sign = int(chain[k, 2]), chain[k, 3]
            for r in range(m):
                phi[r, p] += sign * d[r]
        else:
            theta, cos_t, sin_t = _move(R, theta, cos_t, sin_t, chain[k], q, d)


@jit
def scaled_command(J, z, w, vmax, u):
    """Set u = J^T z + w (z = (J J^T + mu^2 I)^-1 (v - J w)), scaled as a whole into vmax.

    Return whether it was scaled. The law's step (26a)-(26c) and task pose's share it.
    """
    n = J.shape[1]
    peak = 0.0
    for j in range(n):
        acc = 0.0
        for i in range(J.shape[0]):
            acc += J[i, j] * z[i]
        u[j] = acc + w[j]
        peak = max(peak, abs(u[j]))
    if peak <= vmax:
        return False
    scale = vmax / peak
    for j in range(n):
        u[j] *= scale
    return True


@jit
def chain_jacobian(chain, q, a, J):
    """J(q, a) into J (m x n): column j = w_j x (sum of the lengths after joint j), w_j its axis.

    The sum runs backwards from the end effector, as x - o_j (o_j a point on joint j's axis)
    would lose digits to cancellation far from the base.
    """
    rows = chain.shape[0]
    steps = np.empty((rows, 3))        # a TRANSLATE row's displacement of the origin
    w = np.empty((rows, 3))            # a JOINT row's axis
    R = np.eye(3)
    theta, cos_t, sin_t = 0.0, 1.0, 0.0
    for k in range(rows):
        if chain[k, 0] == TRANSLATE:
            _direction(R, cos_t, sin_t, int(chain[k, 1]), steps[k])
            length = chain[k, 3] * a[int(chain[k, 2])]
            for r in range(3):
                steps[k, r] *= length
        else:
            theta, cos_t, sin_t = _move(R, theta, cos_t, sin_t, chain[k], q, w[k])
    sum0 = sum1 = sum2 = 0.0
    for k in range(rows - 1, -1, -1):
        if chain[k, 0] == TRANSLATE:
            sum0 += steps[k, 0]
            sum1 += steps[k, 1]
            sum2 += steps[k, 2]
        elif chain[k, 0] == JOINT:
            j = int(chain[k, 2])
            w0, w1, w2 = w[k, 0], w[k, 1], w[k, 2]
            J[0, j] = w1 * sum2 - w2 * sum1
            J[1, j] = w2 * sum0 - w0 * sum2
            if J.shape[0] > 2:
                J[2, j] = w0 * sum1 - w1 * sum0


@inline
def _cross(a, b):
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


@jit
def chain_rates(chain, q, qdot, a, Y, Jdot):
    """Y_k(q, q_dot) into Y (m x l) and (sum_i dJ/dq_i q_dot_i)(q, a) into Jdot (m x n).

    With omega the angular velocity of the moving frame: a length along a frame axis d turns
    with it, d' = omega x d (a column of Y_k); joint j's column w_j x t_j (t_j the sum of the
    lengths after it) changes at (omega_j x w_j) x t_j + w_j x t_j', omega_j the frame's rate
    there.
    """
    rows, m = chain.shape[0], Y.shape[0]
    steps, rates = np.zeros((rows, 3)), np.zeros((rows, 3))
    w, wdot = np.empty((rows, 3)), np.empty((rows, 3))
    R, omega, d = np.eye(3), np.zeros(3), np.empty(3)
    theta, cos_t, sin_t = 0.0, 1.0, 0.0
    Y[:, :] = 0.0
    for k in range(rows):
        if chain[k, 0] == TRANSLATE:
            _direction(R, cos_t, sin_t, int(chain[k, 1]), d)
            p, sign = int(chain[k, 2]), chain[k, 3]
            turning = _cross(omega, sign * d)
            for r in range(m):
                Y[r, p] += turning[r]
            steps[k] = a[p] * sign * d
            rates[k] = a[p] * turning
        else:
            theta, cos_t, sin_t = _move(R, theta, cos_t, sin_t, chain[k], q, w[k])
            if chain[k, 0] == JOINT:
                wdot[k] = _cross(omega, w[k])
                omega += qdot[int(chain[k, 2])] * w[k]
    after, after_rate = np.zeros(3), np.zeros(3)
    for k in range(rows - 1, -1, -1):
        if chain[k, 0] == TRANSLATE:
            after += steps[k]
            after_rate += rates[k]
        elif chain[k, 0] == JOINT:
            col = _cross(wdot[k], after) + _cross(w[k], after_rate)
            for r in range(Jdot.shape[0]):
                Jdot[r, int(chain[k, 2])] = col[r]


# --------------------------------------------------------------------------- models
class SerialArm(ArmModel):
    """A serial arm of revolute joints given by its chain of elementary transforms.

    ``chain`` rows are (op, axis, u, v) with op TRANSLATE, ROTATE or JOINT (see above), in
    order from the base to the end effector; x is the position of the last frame's origin,
    its first m coordinates in the base frame.  Every joint and every length must appear;
    a length may appear more than once (its columns add up).
    """

    def __init__(self, chain: Sequence[Sequence[float]], n: int, m: int, l: int):  # noqa: E741
        for name, v, lo in (('n', n, 1), ('m', m, 1), ('l', l, 1)):
            if not isinstance(v, int) or isinstance(v, bool) or v < lo:
                raise ModelError(f'{name} must be an integer >= {lo}, got {v!r}')
        if m > 3:
            raise ModelError(f'a position has at most 3 coordinates, got m = {m}')
        table = np.array(chain, dtype=float)
        if table.ndim != 2 or table.shape[1] != 4 or not np.all(np.isfinite(table)):
            raise ModelError('chain must be rows of 4 finite numbers (op, axis, u, v)')
        joints, lengths = set(), set()
        for op, axis, u, v in table:
            if op not in (TRANSLATE, ROTATE, JOINT) or axis not in (0, 1, 2):
                raise ModelError(f'chain row {(op, axis, u, v)}: op must be 0, 1 or 2 and '
                                 'axis 0, 1 or 2')
            index = int(u)
            if op == JOINT:
                if index != u or not 0 <= index < n or index in joints:
                    raise ModelError(f'joint index {u} must be a new integer in [0, {n})')
                joints.add(index)
            elif op == TRANSLATE:
                if index != u or not 0 <= index < l or v not in (1.0, -1.0):
                    raise ModelError(f'length index {u} must be an integer in [0, {l}) with '
                                     f'sign +1 or -1, got sign {v}')
                lengths.add(index)
            elif abs(u * u + v * v - 1.0) > 1e-12:
                raise ModelError(f'a fixed rotation needs (cos, sin) of an angle, got {(u, v)}')
        if len(joints) != n or len(lengths) != l:
            raise ModelError(f'the chain moves {len(joints)} of {n} joints and uses '
                             f'{len(lengths)} of {l} lengths')
        self.chain = np.ascontiguousarray(table)
        self.n, self.m = n, m
        self.l = l  # noqa: E741

    def __eq__(self, other):
        return (type(other) is type(self) and (self.n, self.m, self.l) == (other.n, other.m,
                                                                            other.l)
                and np.array_equal(self.chain, other.chain))

    def __hash__(self):
        return hash((type(self).__name__, self.n, self.m, self.l, self.chain.tobytes()))

    def _q(self, q) -> np.ndarray:
        check_vector('q', q, self.n)
        return np.asarray(q, dtype=float)

    def _a(self, a) -> np.ndarray:
        check_vector('a', a, self.l)
        return np.asarray(a, dtype=float)

    def param_matrix(self, q):
        """Return Phi(q), m x l."""
        phi = np.empty((self.m, self.l))
        chain_param_matrix(self.chain, self._q(q), phi)
        return phi.tolist()

    def jacobian(self, q, a):
        """Return J(q, a), m x n."""
        a = self._a(a)
        J = np.empty((self.m, self.n))
        chain_jacobian(self.chain, self._q(q), a, J)
        return J.tolist()

    def _rates(self, q, qdot, a):
        check_vector('qdot', qdot, self.n)
        Y, Jdot = np.empty((self.m, self.l)), np.empty((self.m, self.n))
        chain_rates(self.chain, self._q(q), np.asarray(qdot, dtype=float), a, Y, Jdot)
        return Y, Jdot

    def regressor(self, q, qdot):
        """Return Y_k(q, q_dot), m x l (Eq. 3)."""
        return self._rates(q, qdot, np.zeros(self.l))[0].tolist()

    def jacobian_dot(self, q, qdot, a):
        """Return sum_i dJ/dq_i q_dot_i at lengths a, m x n."""
        a = self._a(a)
        return self._rates(q, qdot, a)[1].tolist()


class PlanarArm(SerialArm):
    """Planar serial arm of n revolute joints; parameters a = link lengths (Fig. 2).

    With theta_i = q_1 + ... + q_i, x = sum_i a_i (cos theta_i, sin theta_i): the chain is
    joint i about z, then link i along the new x.
    """

    def __init__(self, n: int = 4):
        if not isinstance(n, int) or isinstance(n, bool) or n < 2:
            raise ModelError(f'a planar arm needs an integer n >= 2 joints, got {n!r}')
        chain = []
        for i in range(n):
            chain += [(JOINT, 2, i, 0.0), (TRANSLATE, 0, i, 1.0)]
        super().__init__(chain, n, 2, n)

    def joint_positions(self, q: Sequence[float], a: Sequence[float]) -> List[Tuple[float, float]]:
        """Return p_0 = 0 and p_i = p_(i-1) + a_i (cos theta_i, sin theta_i): base to tip.

        The last point is fk(q, a); the figures and the RViz markers draw the arm with them.
        """
        check_vector('a', a, self.l)
        c, s = self.param_matrix(q)
        out = [(0.0, 0.0)]
        for ci, si, ai in zip(c, s, a):
            px, py = out[-1]
            out.append((px + ai * ci, py + ai * si))
        return out


class DHArm(SerialArm):
    """Spatial arm of revolute joints from a Denavit-Hartenberg table; a = its non-zero lengths.

    ``convention='standard'`` (e.g. UR5): T_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i).
    ``convention='modified'`` (Craig, e.g. Franka Panda): row i holds alpha_{i-1}, a_{i-1},
    d_i and T_i = Rx(alpha_{i-1}) Tx(a_{i-1}) Rz(theta_i) Tz(d_i).
    theta_i = q_i + offset_i; ``flange`` is a last length along the final z axis.

    The parameters are the lengths (a_i, d_i, flange) that are non-zero in the table, in
    chain order (``param_names``), as magnitudes (``lengths``, all > 0, as the law's
    estimate box needs): a negative table entry keeps its sign in Phi.  A zero entry is
    structure, not a parameter.  Angles alpha_i and the offsets are known.  Joint i of the
    table (1-based in the names) is q[i - 1].  Prismatic joints are not modelled: their
    displacement would add a known term to x = Phi(q) a, which the interface has no room for.
    """

    def __init__(self, alpha: Sequence[float], a: Sequence[float], d: Sequence[float],
                 offset: Sequence[float] = None, flange: float = 0.0,
                 convention: str = 'standard'):
        n = len(alpha)
        offset = [0.0] * n if offset is None else offset
        if not n or not len(a) == len(d) == len(offset) == n:
            raise ModelError('alpha, a, d and offset need one entry per joint, got '
                             f'{len(alpha)}, {len(a)}, {len(d)}, {len(offset)}')
        table = [*alpha, *a, *d, *offset, flange]
        if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in table):
            raise ModelError(f'the DH table must be finite numbers, got {table}')
        if convention not in ('standard', 'modified'):
            raise ModelError(f"convention must be 'standard' or 'modified', got {convention!r}")
        chain, names, lengths, entries = [], [], [], []

        def length(axis, value, name, entry):
            if value != 0.0:
                chain.append((TRANSLATE, axis, len(lengths), math.copysign(1.0, value)))
                names.append(name)
                lengths.append(abs(float(value)))
                entries.append(entry)

        def twist(angle):
            if angle != 0.0:
                chain.append((ROTATE, 0, math.cos(angle), math.sin(angle)))

        for i in range(n):
            if convention == 'standard':
                length(2, d[i], f'd{i + 1}', ('d', i))
                chain.append((JOINT, 2, i, float(offset[i])))
                length(0, a[i], f'a{i + 1}', ('a', i))
                twist(alpha[i])
            else:
                twist(alpha[i])
                length(0, a[i], f'a{i}', ('a', i))
                chain.append((JOINT, 2, i, float(offset[i])))
                length(2, d[i], f'd{i + 1}', ('d', i))
        length(2, flange, 'flange', ('flange', 0))
        if not lengths:
            raise ModelError('the DH table has no non-zero length to estimate')
        super().__init__(chain, n, 3, len(lengths))
        self.table = dict(alpha=tuple(alpha), a=tuple(a), d=tuple(d), offset=tuple(offset),
                          flange=flange, convention=convention)
        self.param_names = tuple(names)
        self.param_entries = tuple(entries)   # (table column, row) of each parameter
        self.lengths = tuple(lengths)


# Franka Panda (Franka's published modified-DH table, flange 0.107 m): 7 joints, 7 lengths
# d1, d3, a3, a4 (-0.0825), d5, a6, flange.
PANDA_DH = dict(alpha=(0.0, -math.pi / 2, math.pi / 2, math.pi / 2, -math.pi / 2, math.pi / 2,
                       math.pi / 2),
                a=(0.0, 0.0, 0.0, 0.0825, -0.0825, 0.0, 0.088),
                d=(0.333, 0.0, 0.316, 0.0, 0.384, 0.0, 0.0),
                flange=0.107, convention='modified')
# A pose well inside the Panda's joint limits and away from singularities ("ready").
PANDA_READY = (0.0, -math.pi / 4, 0.0, -3 * math.pi / 4, 0.0, math.pi / 2, math.pi / 4)


def panda() -> DHArm:
    """Return the Panda-like 7-joint arm (``PANDA_DH``); its lengths are ``.lengths``."""
    return DHArm(**PANDA_DH)
