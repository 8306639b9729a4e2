"""Messages to and from plain tuples: validated on the way in, cheap on the way out.

No numpy: for 2-6 numbers a Python loop is faster than building arrays. The readers validate
every field the law will see and raise :class:`InputRejected` naming the kind of fault, so
that a node can count the kinds separately and drop the message; nothing non-finite,
mis-sized or mis-ordered gets through.
"""

from array import array
import collections
import enum
import math
from typing import Optional, Sequence, Tuple

from adaptive_tracker.core.trajectory import Kind, TrajectoryRejected


class Reject(enum.Enum):
    """Why an input message was dropped (the key used in counters and diagnostics)."""

    NON_FINITE = 'non_finite'
    WRONG_LENGTH = 'wrong_length'
    MISSING_VELOCITY = 'missing_velocity'
    UNKNOWN_NAME = 'unknown_name'
    MISSING_NAME = 'missing_name'
    DUPLICATE_NAME = 'duplicate_name'
    OLD_STAMP = 'old_stamp'
    WRONG_FRAME = 'wrong_frame'
    BAD_ORIENTATION = 'bad_orientation'     # not a finite unit quaternion (issue 28)


class InputRejected(ValueError):
    """A message that must not reach the law; ``kind`` says why, the text gives details."""

    def __init__(self, kind: Reject, detail: str):
        super().__init__(f'{kind.value}: {detail}')
        self.kind = kind


def stamp_ns(stamp) -> int:
    """Return a ``builtin_interfaces/Time`` as integer nanoseconds."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def set_stamp(stamp, t_ns: int) -> None:
    """Write integer nanoseconds ``t_ns`` into a ``builtin_interfaces/Time``."""
    stamp.sec, stamp.nanosec = divmod(t_ns, 1_000_000_000)


def _all_finite(values) -> bool:
    for v in values:
        if not math.isfinite(v):
            return False
    return True


class _StampOrder:
    """Stamps of one input must never go backwards."""

    _last_stamp_ns = -1

    def reset_order(self) -> None:
        """Forget the last stamp, so an older stamp is accepted (e.g. after a clock reset)."""
        self._last_stamp_ns = -1

    def _in_order(self, stamp) -> int:
        t_ns = stamp_ns(stamp)
        if t_ns < self._last_stamp_ns:
            raise InputRejected(
                Reject.OLD_STAMP,
                f'stamp {t_ns * 1e-9:.6f} s older than the last '
                f'{self._last_stamp_ns * 1e-9:.6f} s')
        self._last_stamp_ns = t_ns
        return t_ns


class JointStateReader(_StampOrder):
    """Map ``sensor_msgs/JointState`` onto a fixed joint order, refusing anything doubtful.

    Joint order comes from ``msg.name``, never from the position in the arrays. The message
    must name exactly the joints in ``joint_names`` (in any order): a missing joint, a joint
    we do not control or a repeated name all mean a mis-wired source. The name-to-index map
    is cached, so the common case (the same name list every time) costs one tuple compare.
    """

    def __init__(self, joint_names: Sequence[str]):
        self.joint_names = tuple(joint_names)
        self._wanted = frozenset(self.joint_names)
        self._names: Optional[Tuple[str, ...]] = None
        self._index: Tuple[int, ...] = ()

    def _index_for(self, names: Tuple[str, ...]) -> Tuple[int, ...]:
        if names == self._names:
            return self._index
        if len(set(names)) != len(names):
            raise InputRejected(Reject.DUPLICATE_NAME, f'repeated joint names in {names}')
        unknown = [n for n in names if n not in self._wanted]
        if unknown:
            raise InputRejected(Reject.UNKNOWN_NAME, f'unknown joints {unknown}')
        missing = [n for n in self.joint_names if n not in names]
        if missing:
            raise InputRejected(Reject.MISSING_NAME, f'missing joints {missing}')
        where = {n: i for i, n in enumerate(names)}
        self._names = names
        self._index = tuple(where[n] for n in self.joint_names)
        return self._index

    def read(self, msg) -> Tuple[Tuple[float, ...], Tuple[float, ...], int]:
        """Return ``(q, qdot, stamp_ns)`` in ``joint_names`` order, or raise InputRejected."""
        names = tuple(msg.name)
        position = msg.position
        velocity = msg.velocity
        n = len(names)
        if len(position) != n:
            raise InputRejected(
                Reject.WRONG_LENGTH, f'{n} names but {len(position)} positions')
        if len(velocity) == 0:
            raise InputRejected(Reject.MISSING_VELOCITY, 'no velocities')
        if len(velocity) != n:
            raise InputRejected(
                Reject.WRONG_LENGTH, f'{n} names but {len(velocity)} velocities')
        index = self._index_for(names)
        q = tuple([position[i] for i in index])
        qdot = tuple([velocity[i] for i in index])
        if not (_all_finite(q) and _all_finite(qdot)):
            raise InputRejected(Reject.NON_FINITE, 'NaN or Inf in position or velocity')
        t_ns = self._in_order(msg.header.stamp)
        return q, qdot, t_ns


class PoseReader(_StampOrder):
    """Read the task position from ``geometry_msgs/PoseStamped``, refusing bad ones.

    The first ``m`` coordinates: (x, y) for a planar arm (m = 2), (x, y, z) for a spatial
    one. Checks the ``frame_id`` against the expected frame, every position component for
    NaN/Inf and that stamps never go backwards.
    """

    def __init__(self, frame_id: str, m: int = 2):
        self.frame_id = frame_id
        self.m = m

    def read(self, msg) -> Tuple[Tuple[float, ...], int]:
        """Return ``((x, y), stamp_ns)`` (m = 2) or ``((x, y, z), stamp_ns)``, or raise."""
        if msg.header.frame_id != self.frame_id:
            raise InputRejected(
                Reject.WRONG_FRAME,
                f'frame_id {msg.header.frame_id!r}, expected {self.frame_id!r}')
        p = msg.pose.position
        x, y, z = p.x, p.y, p.z
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            raise InputRejected(Reject.NON_FINITE, 'NaN or Inf in position')
        t_ns = self._in_order(msg.header.stamp)
        return ((x, y) if self.m == 2 else (x, y, z)), t_ns


class JointHistory:
    """The last few joint states, to evaluate q at the stamp of a pose measurement.

    The law needs q and x of the same instant (its filters compare Phi(q) with x): a
    joint state 1 ms newer than the pose biased a_hat by about 0.01 m in the live loop.
    :meth:`at` interpolates between the two joint states around the requested stamp, or
    extrapolates from the nearest with its velocity.
    """

    def __init__(self, size: int = 16):
        self._h = collections.deque(maxlen=size)

    def clear(self) -> None:
        """Forget all samples."""
        self._h.clear()

    def __len__(self) -> int:
        return len(self._h)

    def newest_ns(self) -> int:
        """Return the stamp of the newest sample; the history must not be empty."""
        return self._h[-1][0]

    def add(self, t_ns: int, q: Tuple[float, ...], qdot: Tuple[float, ...]) -> None:
        """Store a validated sample (stamps never decrease: the reader ensures it)."""
        self._h.append((t_ns, q, qdot))

    def at(self, t_ns: int) -> Tuple[Tuple[float, ...], Tuple[float, ...]]:
        """Return (q, qdot) at ``t_ns``; the history must not be empty.

        Between two joint states :meth:`pair`'s; outside them extrapolated from the nearer end.
        """
        paired = self.pair(t_ns)
        if paired is not None:
            return paired[0], paired[1]
        t, q, v = self._h[-1] if t_ns > self._h[-1][0] else self._h[0]
        dt = (t_ns - t) * 1e-9
        return tuple([qi + vi * dt for qi, vi in zip(q, v)]), v

    def pair(self, t_ns: int):
        """Return (q, qdot, bound) at ``t_ns`` between two joint states, or None outside them.

        bound: per joint, how far the true q can be from the interpolated one (rad). A
        velocity that changes from v0 to v1 once in the interval T leaves the chord by at
        most |v1 - v0| T / 4: across a stall that stopped the arm this is large, and the
        tip filter gives the pose the little weight it deserves (docs/derivation.md, section
        11, "The pose's joints"). A stamp after the newest joint state is not paired (a
        newer one will come) rather than extrapolated: the arm may have stopped meanwhile.
        """
        h = self._h
        if not h or t_ns > h[-1][0] or t_ns < h[0][0]:
            return None
        newer = None
        for sample in reversed(h):
            if sample[0] <= t_ns:
                t0, q0, v0 = sample
                if t0 == t_ns or newer is None:
                    return q0, v0, (0.0,) * len(q0)
                t1, q1, v1 = newer
                span = (t1 - t0) * 1e-9
                w = (t_ns - t0) / (t1 - t0)
                return (tuple([a + w * (b - a) for a, b in zip(q0, q1)]), v1,
                        tuple([abs(b - a) * 0.25 * span for a, b in zip(v0, v1)]))
            newer = sample
        return None


def read_command(data: Sequence[float], n: int) -> Tuple[float, ...]:
    """Validate a velocity command (Float64MultiArray data) of ``n`` joints."""
    if len(data) != n:
        raise InputRejected(Reject.WRONG_LENGTH, f'{len(data)} values, expected {n}')
    u = tuple(data)
    if not _all_finite(u):
        raise InputRejected(Reject.NON_FINITE, 'NaN or Inf in command')
    return u


def f64(values: Sequence[float]) -> array:
    """Return ``values`` as ``array('d')``, the fast way to fill a float64[] field.

    rclpy checks a list or tuple element by element in Python; an array('d') it takes as is.
    """
    return array('d', values)


def fill_joint_state(msg, t_ns: int, position: Sequence[float],
                     velocity: Sequence[float]) -> None:
    """Write stamp, position and velocity into a JointState whose names are already set."""
    set_stamp(msg.header.stamp, t_ns)
    msg.position = array('d', position)
    msg.velocity = array('d', velocity)


def fill_pose(msg, t_ns: int, x: float, y: float, z: float = 0.0) -> None:
    """Write stamp and position into a PoseStamped (orientation left as set)."""
    set_stamp(msg.header.stamp, t_ns)
    p = msg.pose.position
    p.x = float(x)
    p.y = float(y)
    p.z = float(z)


def set_orientation(msg, xyzw) -> None:
    """Write a quaternion (x, y, z, w) into a PoseStamped's orientation."""
    o = msg.pose.orientation
    o.x, o.y, o.z, o.w = (float(v) for v in xyzw)


def read_orientation(msg):
    """Return a PoseStamped's orientation as (x, y, z, w), or raise InputRejected.

    It must be finite and of norm 1 within 1e-3 (a unit quaternion; an unset one, all zeros,
    is refused).
    """
    o = msg.pose.orientation
    v = (o.x, o.y, o.z, o.w)
    if not all(map(math.isfinite, v)):
        raise InputRejected(Reject.BAD_ORIENTATION, f'ee_pose orientation not finite: {v}')
    n = math.sqrt(sum(c * c for c in v))
    if abs(n - 1.0) > 1e-3:
        raise InputRejected(Reject.BAD_ORIENTATION, 'ee_pose orientation is not a unit '
                            f'quaternion (norm {n:.6g})')
    return tuple(c / n for c in v)


def read_trajectory(msg, frame_id: str, m: int):
    """Return a MultiDOFJointTrajectory's (stamp_ns, time_from_start s, x, v, a) lists.

    One joint, the tip: transforms[0].translation is the position (x, y for m = 2),
    velocities[0].linear and accelerations[0].linear are used when every point has them
    (else None). Raise TrajectoryRejected for a wrong frame, no points, or not one joint;
    the numbers are checked by TrajectoryReference.replace.
    """
    if msg.header.frame_id != frame_id:
        raise TrajectoryRejected(Kind.WRONG_FRAME,
                                 f'frame_id {msg.header.frame_id!r}, expected {frame_id!r}')
    if not msg.points:
        raise TrajectoryRejected(Kind.EMPTY, 'no points')
    if len(msg.joint_names) > 1 or any(
            len(p.transforms) != 1 or len(p.velocities) > 1 or len(p.accelerations) > 1
            for p in msg.points):
        raise TrajectoryRejected(Kind.WRONG_JOINT_COUNT, (
            f'{len(msg.joint_names)} joint names, or a point whose transforms, velocities or '
            'accelerations are not of one joint (the tip): expected one transform and at most '
            'one velocity and acceleration per point'))
    stamp = stamp_ns(msg.header.stamp)
    offsets, pos, vel, acc = [], [], [], []
    for p in msg.points:
        d = p.time_from_start
        offsets.append(d.sec + d.nanosec * 1e-9)
        tr = p.transforms[0].translation
        pos.append((tr.x, tr.y, tr.z)[:m])
        vel.append((p.velocities[0].linear.x, p.velocities[0].linear.y,
                    p.velocities[0].linear.z)[:m] if p.velocities else None)
        acc.append((p.accelerations[0].linear.x, p.accelerations[0].linear.y,
                    p.accelerations[0].linear.z)[:m] if p.accelerations else None)
    vel = vel if all(v is not None for v in vel) else None
    acc = acc if vel is not None and all(a is not None for a in acc) else None
    return stamp, offsets, pos, vel, acc


def read_trajectory_orientations(msg):
    """Return the points' transforms[0].rotation as (x, y, z, w) each, or None.

    None when every rotation is all zero (the position only, as for reference_pose). Raise
    TrajectoryRejected (bad_orientation) for some set and some not, or one not finite or not
    of norm 1 within 1e-3.
    """
    quats = [(r.x, r.y, r.z, r.w) for r in (p.transforms[0].rotation for p in msg.points)]
    unset = [q == (0.0, 0.0, 0.0, 0.0) for q in quats]
    if all(unset):
        return None
    if any(unset):
        raise TrajectoryRejected(Kind.BAD_ORIENTATION, 'some points have an orientation and '
                                 'some are all zero: all or none')
    for k, q in enumerate(quats):
        if not all(map(math.isfinite, q)) or abs(math.sqrt(sum(c * c for c in q)) - 1.0) > 1e-3:
            raise TrajectoryRejected(Kind.BAD_ORIENTATION,
                                     f'point {k}: rotation {q} is not a unit quaternion')
    return quats
