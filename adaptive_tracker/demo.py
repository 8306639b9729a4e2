"""The live loop: plant and controller as two processes over DDS, next to the offline simulator.

``bash scripts/run [circle|cardioid]`` (or ``python -m adaptive_tracker.demo``) starts the
``plant`` and ``controller`` executables, each in its own process group, with the paper's
parameter file, on the default RMW (Fast DDS) in a ROS domain of their own. A recorder node
in this process subscribes to their topics until the path time reaches three periods, then
the demo prints the live tracking figures next to those of
:func:`adaptive_tracker.simulate.run_case` for the same parameters (read back from the
running nodes), sends SIGINT to both processes and checks that they exit with code 0 and
that the controller's last command was zero.

The path time is not published: the recorder recovers it from ``desired_pose``, which
carries x_d(s) exactly, by inverting the (periodic, one-to-one per period) path locally
(:class:`PathTimer`). ``desired_pose`` is stamped with the time the measurement was taken,
the same stamp as the plant's ``ee_pose`` and ``joint_states`` it was computed from, so the
live error is ``ee_pose - desired_pose`` at equal stamps: measured independently of the
controller's own ``tracking_error``.
"""

import argparse
from dataclasses import dataclass, field
import math
import os
from pathlib import Path
import random
import signal
import subprocess
import sys
import tempfile
import time
from typing import Dict, List, Optional, Sequence, Tuple

REPO = Path(__file__).resolve().parents[1]
PKG = 'adaptive_tracker'
CONFIGS = {'circle': 'paper_setup.yaml', 'cardioid': 'paper_cardioid.yaml'}
#: Live vs offline. The offline simulator applies each command at the instant of its
#: measurement; over DDS a sample is 0.3-1.5 ms old when the controller uses it and its
#: command acts 0.2-0.6 ms after publication. The law moves the sample to now by the
#: commands it sent and plans for now + command_latency, which brought the live error after
#: the first period to 0.03-0.05 mm against the simulator's 0.024 mm (docs/performance.md,
#: README). What is left is timing: late ticks on a loaded machine. So the checks are the
#: paper's claim (< 1 mm after the first period), the start transient within 1 mm of
#: offline (late ticks during the start added up to 0.7 mm on a loaded machine), and a_hat
#: at least halfway from the nominal to the true lengths.
TOL_AFTER = 1e-3        # m: live max |e| after the first period
TOL_PEAK = 1e-3         # m: |live max |e| - offline max |e||, the start transient
TOL_A = 0.5             # live |a_hat - a| / |a_nominal - a| after three periods


# ---------------------------------------------------------------------------- processes
def find_params_file(name: str) -> Path:
    """Return the installed config file ``name`` (falling back to the source tree's)."""
    try:
        from ament_index_python.packages import get_package_share_directory
        installed = Path(get_package_share_directory(PKG)) / 'config' / name
        if installed.is_file():
            return installed
    except (ImportError, LookupError, ValueError):
        pass
    return REPO / 'config' / name


def node_command(executable: str) -> List[str]:
    """Return the command that runs ``plant`` or ``controller``.

    The colcon-installed executable (``install/adaptive_tracker/lib/adaptive_tracker/``,
    what ``ros2 run`` starts) when it exists, else the module with this Python.
    """
    try:
        from ament_index_python.packages import get_package_prefix
        exe = Path(get_package_prefix(PKG)) / 'lib' / PKG / executable
        if exe.is_file() and os.access(exe, os.X_OK):
            return [str(exe)]
    except (ImportError, LookupError, ValueError):
        pass
    module = {'plant': 'plant_node', 'controller': 'controller_node'}[executable]
    return [sys.executable, '-m', f'{PKG}.{module}']


def ros_env(domain: int) -> Dict[str, str]:
    """Return the environment for the node processes: our domain, localhost discovery."""
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    env['PYTHONUNBUFFERED'] = '1'
    return env


@dataclass
class NodeProcess:
    """A node in a process group of its own, output to a log file."""

    name: str
    popen: subprocess.Popen
    log: Path

    def send(self, sig: int) -> None:
        """Send ``sig`` to the whole process group (launchers do not forward signals)."""
        try:
            os.killpg(self.popen.pid, sig)
        except ProcessLookupError:
            pass

    def stop(self, sig: int = signal.SIGINT, timeout: float = 10.0) -> Tuple[Optional[int], float]:
        """Signal the group, wait up to ``timeout`` s; return (exit code or None, seconds)."""
        t0 = time.monotonic()
        if self.popen.poll() is None:
            self.send(sig)
        try:
            code = self.popen.wait(timeout)
        except subprocess.TimeoutExpired:
            code = None
        return code, time.monotonic() - t0

    def kill(self) -> None:
        """SIGKILL the group if it still runs (clean-up path)."""
        if self.popen.poll() is None:
            self.send(signal.SIGKILL)
            self.popen.wait(10)

    def tail(self, lines: int = 30) -> str:
        """Return the last lines of the process output."""
        try:
            return '\n'.join(self.log.read_text(errors='replace').splitlines()[-lines:])
        except OSError:
            return ''


def start_node(executable: str, params_file: Path, domain: int, log_dir: Path,
               extra_args: Sequence[str] = ()) -> NodeProcess:
    """Start ``plant`` or ``controller`` with ``--ros-args --params-file params_file``."""
    log = log_dir / f'{executable}.log'
    cmd = node_command(executable) + ['--ros-args', '--params-file', str(params_file),
                                      *extra_args]
    out = open(log, 'wb')
    try:
        popen = subprocess.Popen(cmd, env=ros_env(domain), stdout=out,
                                 stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                 start_new_session=True)
    finally:
        out.close()
    return NodeProcess(executable, popen, log)


def pick_domain() -> int:
    """Return ROS_DOMAIN_ID for the demo: ADAPTIVE_TRACKER_DEMO_DOMAIN, else a random one.

    0-101 is the safe range on Linux; 0 (everyone's default) is avoided. Collisions with
    another run are caught after start-up by :meth:`Recorder.wait_for_nodes`.
    """
    forced = os.environ.get('ADAPTIVE_TRACKER_DEMO_DOMAIN')
    if forced:
        return int(forced)
    return random.SystemRandom().randint(1, 101)


# ------------------------------------------------------------------------- path time
class PathTimer:
    """Recover the path time s from x_d = p(s), given that s never decreases.

    The law's path time advances at most as fast as its clock (the smooth start only slows
    it), so between two samples stamped ``dt`` apart it grew by at most ``dt``: the search
    is a grid over ``[s_prev, s_prev + dt + margin]``, refined by golden section. The paths
    are one-to-one over a period and the window is capped at half a period, so the minimum
    is unique. The first call searches ``[0, T)``.
    """

    def __init__(self, path, margin: float = 0.01, grid: int = 24):
        self.path = path
        self.margin = margin
        self.grid = grid
        self.s: Optional[float] = None
        self.stamp: Optional[int] = None

    def _dist2(self, s: float, xd) -> float:
        p = self.path.evaluate(s)[0]
        return (p[0] - xd[0]) ** 2 + (p[1] - xd[1]) ** 2

    def update(self, stamp_ns: int, xd) -> float:
        """Return the path time of the desired position ``xd`` stamped ``stamp_ns``."""
        T = self.path.period
        if self.s is None:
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


def path_times(path, desired: Sequence[Tuple[int, Tuple[float, float]]]) -> List[float]:
    """Return the path time of every (stamp, x_d) sample, in order."""
    timer = PathTimer(path)
    return [timer.update(t, xd) for t, xd in desired]


# -------------------------------------------------------------------------- recorder
@dataclass
class Record:
    """What the recorder collected (stamps in ns)."""

    desired: List[Tuple[int, Tuple[float, float]]] = field(default_factory=list)
    pose: Dict[int, Tuple[float, float]] = field(default_factory=dict)
    joints: Dict[int, Tuple[float, ...]] = field(default_factory=dict)
    joint_velocity: Optional[Tuple[float, ...]] = None
    a_hat: Optional[Tuple[float, ...]] = None
    command: Optional[Tuple[float, ...]] = None
    n_commands: int = 0
    diagnostics: Dict[str, object] = field(default_factory=dict)


class Recorder:
    """Subscriptions on an rclpy node that record the loop's topics.

    Every sample of ``desired_pose``, ``ee_pose`` and ``joint_states`` (reliable, deep
    queues); only the newest ``link_length_estimate`` and ``joint_velocity_commands``
    (reliable keep-last-1: the final value always arrives) and ``/diagnostics``.
    :meth:`standalone` makes its own Context, node and executor (the demo); the node tests
    attach one to a node of theirs.
    """

    def __init__(self, node, executor, joint_names: Optional[Sequence[str]] = None,
                 context=None):
        from adaptive_tracker.params import DEFAULT_JOINTS

        self.node, self.executor, self.context = node, executor, context
        self.record = Record()
        self.timer: Optional[PathTimer] = None
        self.joint_names = tuple(joint_names or DEFAULT_JOINTS)
        self._subscribe()

    @classmethod
    def standalone(cls, domain: int, name: str = 'adaptive_tracker_demo') -> 'Recorder':
        """Return a recorder with its own Context in ``domain``, node and executor."""
        import rclpy

        from adaptive_tracker.node_support import make_executor

        context = rclpy.Context()
        rclpy.init(context=context, domain_id=domain)
        node = rclpy.create_node(name, context=context)
        executor = make_executor(context)
        executor.add_node(node)
        return cls(node, executor, context=context)

    def _subscribe(self) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseStamped
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray

        from adaptive_tracker.conversions import stamp_ns

        rec = self.record
        deep = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        last = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
        node = self.node

        def on_desired(msg):
            p = msg.pose.position
            rec.desired.append((stamp_ns(msg.header.stamp), (p.x, p.y)))

        def on_pose(msg):
            rec.pose[stamp_ns(msg.header.stamp)] = (msg.pose.position.x, msg.pose.position.y)

        def on_joints(msg):
            if len(msg.position) != len(msg.name):
                return
            where = {n: i for i, n in enumerate(msg.name)}
            try:
                idx = [where[n] for n in self.joint_names]
            except KeyError:
                return
            rec.joints[stamp_ns(msg.header.stamp)] = tuple(msg.position[i] for i in idx)
            if len(msg.velocity) == len(msg.name):
                rec.joint_velocity = tuple(msg.velocity[i] for i in idx)

        def on_command(msg):
            rec.command = tuple(msg.data)
            rec.n_commands += 1

        def on_diag(msg):
            for st in msg.status:
                rec.diagnostics[st.name] = (
                    st.level, st.message, {kv.key: kv.value for kv in st.values})

        node.create_subscription(PoseStamped, 'desired_pose', on_desired, deep)
        node.create_subscription(PoseStamped, 'ee_pose', on_pose, deep)
        node.create_subscription(JointState, 'joint_states', on_joints, deep)
        node.create_subscription(
            Float64MultiArray, 'link_length_estimate',
            lambda m: setattr(rec, 'a_hat', tuple(m.data)), last)
        node.create_subscription(Float64MultiArray, 'joint_velocity_commands', on_command,
                                 last)
        node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, 10)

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
            future = client.call_async(SetBool.Request(data=enable))
            return self.spin_until(future.done, timeout_s) and future.result().success
        finally:
            self.node.destroy_client(client)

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

        from adaptive_tracker.node_support import plain

        client = AsyncParameterClient(self.node, node_name)
        if not client.wait_for_services(timeout_sec=timeout_s):
            raise RuntimeError(f'parameter services of {node_name} not available')
        future = client.get_parameters(list(names))
        self.spin_until(future.done, timeout_s)
        if not future.done():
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
def live_metrics(rec: Record, path, q_ini: Sequence[float], a_true: Sequence[float],
                 periods: int) -> Dict[str, object]:
    """Return the metrics of ``simulate.metrics`` from a live record.

    Each ``desired_pose`` sample (stamp, x_d) is paired with the ``ee_pose`` of the same
    stamp; q(NT) is the joint state at the first sample whose path time is >= N T.
    """
    T = path.period
    s_all = path_times(path, rec.desired)
    samples = [(s, rec.pose[t], xd) for (t, xd), s in zip(rec.desired, s_all) if t in rec.pose]
    if not samples:
        raise RuntimeError('no desired_pose sample matched an ee_pose stamp')
    e = [(x[0] - xd[0], x[1] - xd[1]) for _, x, xd in samples]
    en = [math.hypot(*v) for v in e]
    after = [v for v, (s, _, _) in zip(en, samples) if s >= T - 1e-9]
    q_err = []
    stamps = sorted(rec.joints)
    for n in range(1, periods + 1):
        hit = next((t for (t, _), s in zip(rec.desired, s_all) if s >= n * T - 1e-9), None)
        if hit is None or not stamps:
            q_err.append(float('nan'))
            continue
        t_q = hit if hit in rec.joints else min(stamps, key=lambda t: abs(t - hit))
        q_err.append(math.dist(rec.joints[t_q], q_ini))
    a = rec.a_hat or (float('nan'),) * len(a_true)
    return {
        'max_ex': max(abs(v[0]) for v in e), 'max_ey': max(abs(v[1]) for v in e),
        'max_e': max(en), 'max_e_after': max(after) if after else float('nan'),
        'rms_e': math.sqrt(sum(v * v for v in en) / len(en)), 'q_err_NT': q_err,
        'a_hat': tuple(a), 'a_err': math.dist(a, a_true),
        'samples': len(samples), 'desired_samples': len(rec.desired),
        'path_time': s_all[-1],
    }


ROWS = (('max_ex', 'max |e_x|', 'mm', 1e3), ('max_ey', 'max |e_y|', 'mm', 1e3),
        ('max_e', 'max |e|', 'mm', 1e3), ('max_e_after', 'max |e| after T', 'mm', 1e3),
        ('rms_e', 'RMS |e|', 'mm', 1e3))


def format_comparison(live: Dict, offline: Dict) -> str:
    """Render live and offline metrics side by side."""
    lines = [f'{"":22} {"live":>12} {"offline":>12}']
    for key, label, unit, k in ROWS:
        name = f'{label} [{unit}]'
        lines.append(f'{name:22} {live[key] * k:12.4f} {offline[key] * k:12.4f}')
    for n in range(3):
        lv = (list(live['q_err_NT']) + [math.nan] * 3)[n]
        ov = (list(offline['q_err_NT']) + [math.nan] * 3)[n]
        lines.append(f'{f"|q({n + 1}T) - q_ini| [rad]":22} {lv:12.3e} {ov:12.3e}')
    lines.append(f'{"|a_hat - a| [m]":22} {live["a_err"]:12.5f} {offline["a_err"]:12.5f}')
    for label, m in (('live', live), ('offline', offline)):
        lines.append(f'a_hat {label:8} [m]    [' + ', '.join(f'{v:.5f}' for v in m['a_hat']) +
                     ']')
    return '\n'.join(lines)


def offline_metrics(ctrl: Dict[str, object], plant: Dict[str, object], periods: int) -> Dict:
    """Run the offline simulator with the running nodes' parameters."""
    from adaptive_tracker.law import LawConfig
    from adaptive_tracker.paths import make_path
    from adaptive_tracker.simulate import run_case

    cfg = LawConfig.from_params(ctrl)
    path = make_path(ctrl['path'], center=ctrl['path_center'], size=ctrl['path_size'],
                     omega=ctrl['path_omega'])
    return run_case(ctrl['path'], path=path, config=cfg, adapt=cfg.adaptation,
                    repeat=cfg.repeatability, smooth_start=cfg.smooth_start,
                    rate_hz=ctrl['rate_hz'], periods=periods, a_true=plant['a_true'],
                    a_nominal=ctrl['a_nominal'], q_ini=ctrl['q_ini'])


CONTROLLER_KEYS = ('rate_hz', 'joint_names', 'a_nominal', 'q_ini', 'path', 'path_center',
                   'path_size', 'path_omega', 'k1', 'k2', 'k3', 'gamma', 'k_max', 'lam',
                   'adaptation', 'repeatability', 'smooth_start', 'smooth_start_duration',
                   'max_joint_velocity', 'damping', 'singular_threshold', 'a_bound_ratio')
PLANT_KEYS = ('a_true', 'q0', 'rate_hz')


# ------------------------------------------------------------------------------ main
class LoopError(RuntimeError):
    """The live loop did not come up."""


def start_loop(rec: 'Recorder', params_file: Path, domain: int, log_dir: Path,
               procs: List[NodeProcess], exclusive: bool = True, timeout_s: float = 60.0):
    """Start controller (disabled) and plant; return once ``rec`` receives all their topics.

    The controller is disabled through ``~/enable`` before the plant exists, so the arm
    stays at q0 and the path does not start until the caller enables it, when the
    recorder is matched with every topic: the start transient is recorded too. Started
    processes are appended to ``procs`` (the caller stops them). Raises LoopError.
    """
    procs.append(start_node('controller', params_file, domain, log_dir))
    if not rec.call_enable(False, timeout_s):
        raise LoopError(f'the controller did not offer ~/enable within {timeout_s:g} s')
    procs.append(start_node('plant', params_file, domain, log_dir))
    r = rec.record
    if not rec.spin_until(lambda: r.pose and r.joints and r.command is not None, timeout_s):
        raise LoopError(f'no data from the plant and controller within {timeout_s:g} s')
    seen = rec.wait_for_nodes(['/kinematic_plant', '/adaptive_tracker'], timeout_s)
    if exclusive and (seen.count('/kinematic_plant') != 1
                      or seen.count('/adaptive_tracker') != 1):
        raise LoopError(f'expected one plant and one controller in domain {domain}, saw {seen}')


def run_demo(path_name: str, periods: int, domain: int, log_dir: Path, deadline_s: float,
             out=sys.stdout, exclusive: bool = True) -> int:
    """Run the live loop and print the comparison; return the exit code (0: all checks ok).

    ``exclusive``: refuse a domain that other nodes use (tests share their session's).
    """
    from adaptive_tracker.paths import make_path

    def say(text=''):
        print(text, file=out, flush=True)

    params_file = find_params_file(CONFIGS[path_name])
    say(f'demo: {path_name}, {periods} periods; ROS_DOMAIN_ID={domain}, '
        f'RMW {os.environ.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp (default)")}')
    say(f'demo: parameters {params_file}')
    say(f'demo: node commands: {" ".join(node_command("plant"))}, '
        f'{" ".join(node_command("controller"))}; output in {log_dir}')
    rec = Recorder.standalone(domain)
    procs: List[NodeProcess] = []
    failures: List[str] = []
    try:
        if exclusive:
            rec.spin_until(lambda: bool(rec.node_names()), 0.5)
            foreign = rec.node_names()
            if foreign:
                say(f'demo: ROS domain {domain} is in use by {foreign}; set '
                    'ADAPTIVE_TRACKER_DEMO_DOMAIN to a free one')
                return 2
        try:
            start_loop(rec, params_file, domain, log_dir, procs, exclusive=exclusive)
        except LoopError as err:
            for p in procs:
                say(f'--- {p.name} output (exit {p.popen.poll()}) ---\n{p.tail()}')
            say(f'demo: {err}')
            return 1
        ctrl = rec.get_parameters('/adaptive_tracker', CONTROLLER_KEYS)
        plant = rec.get_parameters('/kinematic_plant', PLANT_KEYS)
        path = make_path(ctrl['path'], center=ctrl['path_center'], size=ctrl['path_size'],
                         omega=ctrl['path_omega'])
        rec.timer = PathTimer(path)
        end = periods * path.period
        say(f'demo: both nodes up; tracking {periods} periods of T = {path.period:.4f} s '
            f'(controller {ctrl["rate_hz"]:g} Hz, plant {plant["rate_hz"]:g} Hz)')
        t0 = time.monotonic()
        if not rec.call_enable(True, 30.0):
            say('demo: the controller did not answer ~/enable')
            return 1
        done = rec.spin_until(
            lambda: rec.path_time() >= end - 1e-9
            or any(p.popen.poll() is not None for p in procs), deadline_s)
        wall = time.monotonic() - t0
        if not done or any(p.popen.poll() is not None for p in procs):
            for p in procs:
                say(f'--- {p.name} (exit {p.popen.poll()}) ---\n{p.tail()}')
            say(f'demo: the path time did not reach {end:.3f} s within {deadline_s:g} s')
            return 1
        rec.spin_until(lambda: False, 0.2)   # the last messages of the final tick
        live = live_metrics(rec.record, path, ctrl['q_ini'], plant['a_true'], periods)
        say(f'demo: {periods} periods in {wall:.2f} s of wall time; {live["samples"]} '
            f'controller steps matched to plant samples')
        say('demo: offline simulator, same parameters ...')
        offline = offline_metrics(ctrl, plant, periods)
        say()
        say(f'Live loop (two processes over DDS) vs offline simulator: {path_name}, '
            f'{periods} periods')
        say(format_comparison(live, offline))
        diag = next((v for k, v in rec.record.diagnostics.items()
                     if k.startswith('adaptive_tracker')), None)
        if diag is not None:
            d = diag[2]
            say(f'controller diagnostics: {diag[1]}; ticks {d.get("ticks")}, late '
                f'{d.get("late_ticks")}, without new pose {d.get("ticks_without_new_pose")}, '
                f'saturated {d.get("saturated_commands")}, stale events {d.get("stale_events")}, '
                f'max tick gap {d.get("max_tick_gap_ms")} ms')
        pdiag = next((v for k, v in rec.record.diagnostics.items()
                      if k.startswith('kinematic_plant')), None)
        if pdiag is not None:
            say(f'plant diagnostics: {pdiag[1]}; commands received '
                f'{pdiag[2].get("commands_received")}, expired (arm stopped) '
                f'{pdiag[2].get("commands_expired")}')
        say()
        checks = [
            (live['max_e_after'] < TOL_AFTER,
             f'live max |e| after the first period < {TOL_AFTER * 1e3:g} mm'),
            (abs(live['max_e'] - offline['max_e']) < TOL_PEAK,
             f'live and offline peak |e| agree within {TOL_PEAK * 1e3:g} mm'),
            (live['a_err'] < TOL_A * math.dist(ctrl['a_nominal'], plant['a_true']),
             f'live a_hat moved at least {1 - TOL_A:.0%} of the way from nominal to true'),
        ]
        # Stop: SIGINT to both process groups, controller first (its last command is zero).
        for p in procs:
            code, seconds = p.stop(signal.SIGINT, 10.0)
            checks.append((code == 0, f'{p.name} exits with code 0 on SIGINT '
                                      f'(code {code}, {seconds:.2f} s)'))
        rec.spin_until(lambda: rec.record.command is not None
                       and not any(rec.record.command), 5.0)
        last = rec.record.command
        checks.append((last is not None and all(v == 0.0 for v in last),
                       f'last controller command is zero ({last})'))
        for ok, text in checks:
            say(f'[{"ok" if ok else "FAIL"}] {text}')
            if not ok:
                failures.append(text)
        return 1 if failures else 0
    finally:
        for p in procs:
            if p.popen.poll() is None:
                p.stop(signal.SIGINT, 10.0)
            p.kill()
        rec.close()


def main(argv=None) -> int:
    """Command line of ``scripts/run`` and the ``demo`` executable."""
    ap = argparse.ArgumentParser(prog='demo', description=__doc__.split('\n')[0])
    ap.add_argument('path', nargs='?', choices=tuple(CONFIGS), default='circle')
    ap.add_argument('--periods', type=int, default=3)
    ap.add_argument('--domain', type=int, default=None,
                    help='ROS_DOMAIN_ID (default: ADAPTIVE_TRACKER_DEMO_DOMAIN or random)')
    ap.add_argument('--deadline', type=float, default=120.0,
                    help='give up if the path time has not reached the end after this, s')
    args = ap.parse_args(argv)
    if args.periods < 1:
        ap.error('--periods must be >= 1')
    domain = pick_domain() if args.domain is None else args.domain
    with tempfile.TemporaryDirectory(prefix='adaptive_tracker_demo_') as tmp:
        try:
            return run_demo(args.path, args.periods, domain, Path(tmp), args.deadline)
        except KeyboardInterrupt:
            print('demo: interrupted; nodes stopped', file=sys.stderr)
            return 130


if __name__ == '__main__':
    sys.exit(main())
