"""Observe a running loop from outside: record its topics, recover the path time, measure.

:class:`Recorder` subscribes to the loop's topics on an rclpy node (its own, or one of the
caller's); :class:`PathTimer` recovers the controller's path time from ``desired_pose``;
:func:`live_metrics` pairs ``desired_pose`` with ``ee_pose`` at equal stamps and returns the
figures of :func:`adaptive_tracker.sim.simulate.metrics`. The live demo and the node tests
use it; it imports rclpy lazily so that the metrics run on a plain record too.
"""

import bisect
from dataclasses import dataclass, field
import math
import threading
import time
from typing import Dict, List, Optional, Sequence, Tuple

from adaptive_tracker.nodes.conversions import stamp_ns


# ------------------------------------------------------------------------- path time
class PathTimer:
    """Recover the path time s from x_d = p(s), given that s never decreases.

    The law's path time advances at most as fast as its clock (the smooth start only slows
    it), so between two samples stamped ``dt`` apart it grew by at most ``dt``: the search
    is a grid over ``[s_prev, s_prev + dt + margin]``, refined by golden section. ``margin``
    covers the path time that passes between two samples of one stamp (a tick without a new
    pose repeats the stamp; at ``monitor_rate_hz`` 50 such samples are 20 ms apart). The paths
    are one-to-one over a period and the window is capped at half a period, so the minimum
    is unique. The first call searches ``[0, T)``; a path that starts where the arm is
    (``path_start: current``) is anchored at that first sample, which is x_d(0) = x0.
    """

    def __init__(self, path, margin: float = 0.05, grid: int = 24):
        self.path = path
        self.margin = margin
        self.grid = grid
        self.s: Optional[float] = None
        self.stamp: Optional[int] = None

    def _dist2(self, s: float, xd) -> float:
        return sum((a - b) ** 2 for a, b in zip(self.path.position(s), xd))

    def update(self, stamp_ns: int, xd) -> float:
        """Return the path time of the desired position ``xd`` stamped ``stamp_ns``."""
        T = self.path.period
        if self.s is None:
            self.path = self.path.anchor(xd[:len(self.path.position(0.0))])
            lo, width, grid = 0.0, T, 1000
        else:
            dt = max(0.0, (stamp_ns - self.stamp) * 1e-9)
            lo, width, grid = self.s, min(dt + self.margin, 0.5 * T), self.grid
        step = width / grid
        best = min(range(grid + 1), key=lambda k: self._dist2(lo + k * step, xd))
        a = max(lo, lo + (best - 1) * step)
        b = lo + (best + 1) * step
        g = (math.sqrt(5.0) - 1.0) / 2.0
        c, d = b - g * (b - a), a + g * (b - a)
        fc, fd = self._dist2(c, xd), self._dist2(d, xd)
        while b - a > 1e-9:
            if fc < fd:
                b, d, fd = d, c, fc
                c = b - g * (b - a)
                fc = self._dist2(c, xd)
            else:
                a, c, fc = c, d, fd
                d = a + g * (b - a)
                fd = self._dist2(d, xd)
        s = 0.5 * (a + b)
        if self.s is not None:
            s = max(s, self.s)
        self.s, self.stamp = s, stamp_ns
        return s


#: The last :func:`path_times` call: (path, its samples, their times, the timer after them).
_path_times_last: Optional[tuple] = None
_path_times_lock = threading.Lock()


def path_times(path, desired: Sequence[Tuple[int, Tuple[float, float]]]) -> List[float]:
    """Return the path time of every (stamp, x_d) sample, in order.

    The timer is sequential, so samples that begin with those of the last call (on an equal
    path) continue from where it ended: the same times, computed once. The demo's table and
    its figure, and analyze's check, table and figure, each timed the whole run (2-5 s of
    the figure's 6-12 s on a 2-3 period run).
    """
    global _path_times_last
    desired = list(desired)
    with _path_times_lock:
        last = _path_times_last
        if last is not None and len(desired) >= len(last[1]) and _same(path, last[0]) \
                and desired[:len(last[1])] == last[1]:
            _, done, times, timer = last
        else:
            done, times, timer = [], [], PathTimer(path)
        times = times + [timer.update(t, xd) for t, xd in desired[len(done):]]
        _path_times_last = (path, desired, times, timer)
        return list(times)


def _same(a, b) -> bool:
    """Return whether paths ``a`` and ``b`` are equal (frozen dataclasses: field by field)."""
    try:
        return a is b or bool(a == b)
    except (TypeError, ValueError):      # a field without a plain truth value (an array)
        return False


def loop_path(ctrl: Dict[str, object], desired=()):
    """Return the controller's path from its parameters, as it runs.

    A path that starts where the arm is (``path_start: current``) is anchored at the first
    ``desired_pose`` sample (x_d(0) = x0), if ``desired`` has one. Parameters of older
    recordings (no plane, no start) give the paper's planar paths.
    """
    from adaptive_tracker.core.paths import path_from_params

    path = path_from_params(ctrl, len(ctrl['path_center']))
    if desired:
        path = path.anchor(desired[0][1][:len(ctrl['path_center'])])
    return path


# -------------------------------------------------------------------------- recorder
@dataclass
class Record:
    """What the recorder collected (stamps in ns), filled by the ``add_*`` methods.

    ``a_hats`` and ``commands`` pair each value with the number of ``desired_pose`` samples
    received before it: the controller publishes command, a_hat and desired_pose in that
    order each tick, so entry (k, v) belongs to the tick of ``desired[k]``. Messages may be
    live rclpy messages or ones decoded from a recording (same fields).
    """

    desired: List[Tuple[int, Tuple[float, float, float]]] = field(default_factory=list)
    pose: Dict[int, Tuple[float, float, float]] = field(default_factory=dict)
    truth: Dict[int, Tuple[float, float, float]] = field(default_factory=dict)  # ee_pose_true
    joints: Dict[int, Tuple[float, ...]] = field(default_factory=dict)
    joint_velocity: Optional[Tuple[float, ...]] = None
    velocities: List[Tuple[int, Tuple[float, ...]]] = field(default_factory=list)  # applied
    a_hat: Optional[Tuple[float, ...]] = None
    a_hats: List[Tuple[int, Tuple[float, ...]]] = field(default_factory=list)
    command: Optional[Tuple[float, ...]] = None
    commands: List[Tuple[int, Tuple[float, ...]]] = field(default_factory=list)
    n_commands: int = 0
    diagnostics: Dict[str, object] = field(default_factory=dict)

    def add_desired(self, msg) -> None:
        """Add a ``desired_pose``."""
        p = msg.pose.position
        self.desired.append((stamp_ns(msg.header.stamp), (p.x, p.y, p.z)))

    def add_pose(self, msg) -> None:
        """Add an ``ee_pose``."""
        p = msg.pose.position
        self.pose[stamp_ns(msg.header.stamp)] = (p.x, p.y, p.z)

    def add_truth(self, msg) -> None:
        """Add an ``ee_pose_true`` (a plant whose ee_pose is a sensor's publishes it)."""
        p = msg.pose.position
        self.truth[stamp_ns(msg.header.stamp)] = (p.x, p.y, p.z)

    def add_joints(self, msg, joint_names: Sequence[str]) -> None:
        """Add a ``joint_states``, positions in ``joint_names`` order (others are skipped)."""
        if len(msg.position) != len(msg.name):
            return
        where = {n: i for i, n in enumerate(msg.name)}
        try:
            idx = [where[n] for n in joint_names]
        except KeyError:
            return
        self.joints[stamp_ns(msg.header.stamp)] = tuple(msg.position[i] for i in idx)
        if len(msg.velocity) == len(msg.name):
            self.joint_velocity = tuple(msg.velocity[i] for i in idx)
            self.velocities.append((stamp_ns(msg.header.stamp), self.joint_velocity))

    def add_a_hat(self, msg) -> None:
        """Add a ``link_length_estimate``."""
        self.a_hat = tuple(msg.data)
        self.a_hats.append((len(self.desired), self.a_hat))

    def add_command(self, msg) -> None:
        """Add a ``joint_velocity_commands``."""
        self.command = tuple(msg.data)
        self.commands.append((len(self.desired), self.command))
        self.n_commands += 1

    def add_diagnostics(self, msg, hardware_prefix: str = '') -> None:
        """Keep the newest status of each name: (level, message, {key: value}).

        ``hardware_prefix``: only statuses whose hardware_id starts with it (a namespace).
        """
        for st in msg.status:
            if hardware_prefix and not st.hardware_id.startswith(hardware_prefix):
                continue
            self.diagnostics[st.name] = (
                st.level, st.message, {kv.key: kv.value for kv in st.values})


class Recorder:
    """Subscriptions on an rclpy node that record the loop's topics.

    Every sample of ``desired_pose``, ``ee_pose``, ``joint_states`` (with the velocity the
    plant applied, (stamp, velocity) in order of arrival), ``link_length_estimate`` and
    ``joint_velocity_commands`` (reliable, deep queues: the final command always arrives),
    and ``/diagnostics``. :meth:`standalone` makes its own Context, node and executor (the
    demo); the node tests attach one to a node of theirs.
    """

    def __init__(self, node, executor, joint_names: Optional[Sequence[str]] = None,
                 context=None):
        from adaptive_tracker.core.params import DEFAULT_JOINTS

        self.node, self.executor, self.context = node, executor, context
        self.record = Record()
        self.timer: Optional[PathTimer] = None
        self.joint_names = tuple(joint_names or DEFAULT_JOINTS)
        self._subscribe()

    @classmethod
    def standalone(cls, domain: int, name: str = 'adaptive_tracker_demo',
                   namespace: str = '') -> 'Recorder':
        """Return a recorder with its own Context in ``domain``, node and executor.

        ``namespace``: that of the loop's nodes, whose relative topics it records.
        """
        import rclpy

        from adaptive_tracker.nodes.support import make_executor

        context = rclpy.Context()
        rclpy.init(context=context, domain_id=domain)
        node = rclpy.create_node(name, context=context, namespace=namespace or None)
        executor = make_executor(context)
        executor.add_node(node)
        return cls(node, executor, context=context)

    def _subscribe(self) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseStamped
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray

        rec = self.record
        deep = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        node = self.node
        node.create_subscription(PoseStamped, 'desired_pose', rec.add_desired, deep)
        node.create_subscription(PoseStamped, 'ee_pose', rec.add_pose, deep)
        node.create_subscription(PoseStamped, 'ee_pose_true', rec.add_truth, deep)
        node.create_subscription(JointState, 'joint_states',
                                 lambda m: rec.add_joints(m, self.joint_names), deep)
        node.create_subscription(Float64MultiArray, 'link_length_estimate', rec.add_a_hat,
                                 deep)
        self._commands = node.create_subscription(Float64MultiArray, 'joint_velocity_commands',
                                                  rec.add_command, deep)
        # /diagnostics is absolute: in a namespace, keep the statuses of its own nodes only
        # (another loop's controller has the same status name)
        prefix = node.get_namespace().rstrip('/') + '/'
        node.create_subscription(
            DiagnosticArray, '/diagnostics', rec.add_diagnostics if prefix == '/' else
            (lambda m: rec.add_diagnostics(m, prefix)), 10)

    def command_publishers(self) -> int:
        """Return the publishers matched with the recorder's joint_velocity_commands.

        A controller made inactive (``~/enable false``, the lifecycle's deactivate) sends
        nothing, but its command publisher exists and matches from configure on.
        """
        return self._commands.get_publisher_count()

    def path_time(self) -> float:
        """Return the path time of the newest ``desired_pose`` (-inf before the first)."""
        if self.timer is None or not self.record.desired:
            return -math.inf
        t, xd = self.record.desired[-1]
        if self.timer.stamp != t:
            self.timer.update(t, xd)
        return self.timer.s

    def spin_until(self, predicate, timeout_s: float) -> bool:
        """Spin until ``predicate()`` is true or ``timeout_s`` passes; return it."""
        deadline = time.monotonic() + timeout_s
        while not predicate() and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.01)
        return bool(predicate())

    def node_names(self) -> List[str]:
        """Return the fully qualified names of the other nodes seen in the domain."""
        own = self.node.get_fully_qualified_name()
        return sorted(f'{ns.rstrip("/")}/{n}' for n, ns in
                      self.node.get_node_names_and_namespaces() if f'{ns.rstrip("/")}/{n}' != own)

    def wait_for_nodes(self, names: Sequence[str], timeout_s: float) -> List[str]:
        """Wait until every name in ``names`` is discovered; return all names seen."""
        self.spin_until(lambda: all(n in self.node_names() for n in names), timeout_s)
        return self.node_names()

    def call_enable(self, enable: bool, timeout_s: float,
                    node_name: str = '/adaptive_tracker') -> bool:
        """Call the controller's ``~/enable`` service; return True once it answered."""
        from std_srvs.srv import SetBool

        client = self.node.create_client(SetBool, f'{node_name}/enable')
        try:
            if not client.wait_for_service(timeout_sec=timeout_s):
                return False
            future = self._call_retrying(lambda: client.call_async(SetBool.Request(data=enable)),
                                         client.remove_pending_request, timeout_s)
            return future is not None and future.result().success
        finally:
            self.node.destroy_client(client)

    def _call_retrying(self, send, forget, timeout_s: float, attempt_s: float = 5.0):
        """Send an idempotent request again until answered; return its done future or None.

        Fast DDS may drop a response sent before the server matched the client's response
        reader ("failed to send response (timeout)" in the server's log), although
        ``wait_for_service`` already returned: one request could then wait forever.
        """
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                return None
            future = send()
            if self.spin_until(future.done, min(attempt_s, remaining)):
                return future
            forget(future)

    def wait_for_publishers(self, topics: Sequence[str], timeout_s: float) -> bool:
        """Wait until every topic in ``topics`` has a publisher in the graph."""
        node = self.node
        return self.spin_until(lambda: all(node.count_publishers(t) > 0 for t in topics),
                               timeout_s)

    def get_parameters(self, node_name: str, names: Sequence[str],
                       timeout_s: float = 30.0) -> Dict[str, object]:
        """Read parameters of a running node through its parameter services."""
        from rclpy.parameter import parameter_value_to_python
        from rclpy.parameter_client import AsyncParameterClient

        from adaptive_tracker.nodes.support import plain

        client = AsyncParameterClient(self.node, node_name)
        if not client.wait_for_services(timeout_sec=timeout_s):
            raise RuntimeError(f'parameter services of {node_name} not available')
        future = self._call_retrying(lambda: client.get_parameters(list(names)),
                                     lambda f: None, timeout_s)
        if future is None:
            raise RuntimeError(f'no answer from {node_name} for get_parameters')
        values = [plain(parameter_value_to_python(v)) for v in future.result().values]
        return dict(zip(names, values))

    def close(self) -> None:
        """Destroy the node and shut its context down (standalone recorders only)."""
        import rclpy

        if self.context is None:
            return
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


# --------------------------------------------------------------------------- metrics
def live_metrics(rec: Record, path, q_ini: Sequence[float], a_true: Optional[Sequence[float]],
                 periods: int, end: Optional[float] = None, truth_frame=None) -> Dict[str, object]:
    """Return the metrics of ``simulate.metrics`` from a live record.

    Each ``desired_pose`` sample (stamp, x_d) is paired with the ``ee_pose`` of the same
    stamp; q(NT) is the joint state at the first sample whose path time is >= N T. With
    ``end`` (path time, s) the record stops at the first sample at or past it, and a_hat is
    the one of that tick, so a run measured live and its recording give the same figures.
    ``a_true`` None: the truth is unknown and ``a_err`` is nan. With ``ee_pose_true`` in
    the record (the plant's sensor is not exact) the error is the true tip's, not the
    sensor's; ``max_e_last`` and ``rms_e_last`` are of the last period. ``truth_frame``: the
    plant's sensor frame (core/sensor.SensorFrame, issue 25): the path is given there, and
    the true tip (in the base) is taken into it; with a stamp error, interpolated at the
    stamp (x_d is the path at the stamp: both at one instant of the shared clock).
    """
    T = path.period
    s_all = path_times(path, rec.desired)
    desired = rec.desired
    a = rec.a_hat
    if end is not None:
        k_end = next((k for k, s in enumerate(s_all) if s >= end - 1e-9), len(s_all) - 1)
        desired, s_all = desired[:k_end + 1], s_all[:k_end + 1]
        a = next((v for k, v in reversed(rec.a_hats) if k <= k_end), a)
    tips = judged_tips(rec, len(path.position(0.0)), truth_frame)
    samples = [(s, tips[t], xd) for (t, xd), s in zip(desired, s_all) if t in tips]
    if not samples:
        raise RuntimeError('no desired_pose sample matched an ee_pose stamp')
    e = [tuple(a - b for a, b in zip(x, xd)) for _, x, xd in samples]
    en = [math.hypot(*v) for v in e]
    after = [v for v, (s, _, _) in zip(en, samples) if s >= T - 1e-9]
    last = [v for v, (s, _, _) in zip(en, samples) if s >= (periods - 1) * T - 1e-9] or [math.nan]
    q_err = []
    stamps = sorted(rec.joints)
    for n in range(1, periods + 1):
        hit = next((t for (t, _), s in zip(desired, s_all) if s >= n * T - 1e-9), None)
        if hit is None or not stamps:
            q_err.append(float('nan'))
            continue
        t_q = hit if hit in rec.joints else min(stamps, key=lambda t: abs(t - hit))
        q_err.append(math.dist(rec.joints[t_q], q_ini))
    n_links = len(a) if a else len(a_true or ())
    a = a or (float('nan'),) * n_links
    return {
        'max_ex': max(abs(v[0]) for v in e), 'max_ey': max(abs(v[1]) for v in e),
        'max_e': max(en), 'max_e_after': max(after) if after else float('nan'),
        'rms_e': math.sqrt(sum(v * v for v in en) / len(en)), 'q_err_NT': q_err,
        'max_e_last': max(last), 'rms_e_last': math.sqrt(sum(v * v for v in last) / len(last)),
        'a_hat': tuple(a), 'a_err': math.dist(a, a_true) if a_true else float('nan'),
        'samples': len(samples), 'desired_samples': len(desired),
        'path_time': s_all[-1],
    }


def judged_tips(rec: Record, m: int, truth_frame=None) -> Dict[int, Tuple[float, ...]]:
    """Return {desired_pose stamp or ee_pose stamp: the tip the error is judged by}.

    The true tip (``ee_pose_true``) where the record has it, else ``ee_pose``; with
    ``truth_frame`` (:func:`live_metrics`) the true tip taken into the sensor frame, and
    with a stamp error interpolated at the ``desired_pose`` stamps.
    """
    tips = rec.truth or rec.pose
    if truth_frame is not None and rec.truth:
        tips = {t: truth_frame.apply(x[:m]) + tuple(x[m:]) for t, x in tips.items()}
        if truth_frame.stamp_error:
            # a stamp is not a plant tick's instant: the truth between the two around it
            tips = _interpolated(tips, [t for t, _ in rec.desired])
    return tips


def _interpolated(samples: Dict[int, Tuple[float, ...]], stamps: Sequence[int]):
    """Return {stamp: the samples' position at it, linear between the two around it}."""
    ts = sorted(samples)
    out = {}
    for t in stamps:
        k = bisect.bisect_left(ts, t)
        if k < len(ts) and ts[k] == t:
            out[t] = samples[t]
        elif 0 < k < len(ts):
            t0, t1 = ts[k - 1], ts[k]
            w = (t - t0) / (t1 - t0)
            out[t] = tuple(a + w * (b - a) for a, b in zip(samples[t0], samples[t1]))
    return out


def errors_at_equal_stamps(rec: Record, start: int = 0) -> List[float]:
    """Return |ee_pose - desired_pose| (m) of every ``desired_pose`` from index ``start`` on.

    Each sample is paired with the ``ee_pose`` of the same stamp; unmatched ones are skipped.
    """
    out = []
    for t, xd in rec.desired[start:]:
        x = rec.pose.get(t)
        if x is not None:
            out.append(math.dist(x, xd))
    return out


def velocity_changes(samples: Sequence[Tuple[int, Tuple[float, ...]]], period: float,
                     stop_after: float) -> List[Tuple[int, float, float]]:
    """Return (index, |du|, dt) for every change of the applied velocity in ``samples``.

    ``samples`` are (stamp ns, velocity the plant applied) in order. The plant applies each
    command from its arrival until the next one, so the samples show a staircase: a change
    first seen at sample j came from commands that arrived after sample i - 1 (the one
    before the first sample showing the old value) and by sample j, so the commands changed
    by |du| (largest joint) within dt = t_j - t_{i-1}, whatever samples were lost.

    Stops are the plant's, not commands: a change to zero (its command timeout, or a zero
    command) is not listed. After a stop the first command must be no larger than one
    ``period`` (the controller's) of a smooth start gives: dt = t_j - t_{j-1} + period. A
    stop is a run of zeros that lasts at least ``period``, or a gap between two samples
    longer than ``stop_after`` (the plant's command timeout: the plant itself stood still
    and its command ran out unseen). A shorter zero is the timeout running out just before
    a late command arrived; that command is compared with the one before the zero.
    """
    out = []
    first = 0                      # index of the first sample showing the current value
    moving = None                  # (value, its first index) before the current zeros
    for j in range(1, len(samples)):
        (t1, u1), (t0, u0) = samples[j], samples[j - 1]
        if u1 == u0:
            continue
        if not any(u1):
            if any(u0):
                moving = (u0, first)
        else:
            if (t1 - t0) * 1e-9 > stop_after:
                u0 = (0.0,) * len(u1)          # the plant stood still: it stopped unseen
            if any(u0):
                out.append((j, _largest(u1, u0), (t1 - samples[max(first - 1, 0)][0]) * 1e-9))
            elif moving is not None and (t0 - samples[first][0]) * 1e-9 < period:
                u_m, i = moving
                out.append((j, _largest(u1, u_m), (t1 - samples[max(i - 1, 0)][0]) * 1e-9))
            else:
                out.append((j, _largest(u1, u0), (t1 - t0) * 1e-9 + period))
        first = j
    return out


def longest_hold(samples: Sequence[Tuple[int, Tuple[float, ...]]],
                 skip: Tuple[int, int] = (0, 0)) -> float:
    """Return the longest time (s) one nonzero applied velocity was held in ``samples``.

    The controller sends a new command every period, so a long hold is a stall of the
    controller (or of the plant). Holds that overlap ``skip`` (stamps in ns, the injected
    freeze) are left out.
    """
    longest, start, value = 0.0, None, None
    for t, u in samples:
        if u != value:
            if start is not None and any(value) and (t < skip[0] or start > skip[1]):
                longest = max(longest, (t - start) * 1e-9)
            start, value = t, u
    return longest


def _largest(u, v) -> float:
    return max(abs(a - b) for a, b in zip(u, v))
