"""Many arms on one machine: N controller/plant pairs in namespaces /arm1, /arm2, ... (issue 13.4).

Two parts:

* Pure functions (no rclpy, no launch) that the launch file ``launch/multi_arm.launch.py``
  calls: :func:`arm_namespaces` and :func:`arm_nodes` turn ``arms`` and a parameter file into
  the list of nodes to start, each with its namespace and its own parameters as a plain
  dict. A dict passed to ``launch_ros.actions.Node(parameters=[...])`` applies to that node
  whatever its namespace, so the file's plain ``adaptive_tracker:`` / ``kinematic_plant:``
  keys (which a namespaced node would not match) serve every arm unchanged.
  :func:`namespaced_params_file` writes the same as a YAML file keyed by full node names,
  for ``--params-file`` on the command line (what the demo uses).
* :func:`run_arms`: starts the N pairs as processes (``tools/demo.start_node``), a trivial
  1 kHz timer process (the platform floor, ``bench --child floor``) and one observer node,
  tracks ``periods`` periods, and returns each arm's max |e| after the first period (from
  ``tracking_error``, the controller's measured error: the pose against x_d at the pose's
  own stamp), its late control ticks (from its ``/diagnostics`` counters) over the tracked
  window, and the floor timer's late periods over the same window. ``bash scripts/run
  --arms N`` prints it; ``python -m adaptive_tracker.tools.bench_arms`` makes the table of
  docs/performance.md over rates and N.
"""

from dataclasses import dataclass, field
import json
import math
import os
from pathlib import Path
import signal
import subprocess
import sys
import tempfile
import time
from typing import Dict, List, Optional, Sequence, Tuple

import yaml

CONTROLLER = 'adaptive_tracker'
PLANT = 'kinematic_plant'
#: (executable, node name) of each arm, started in this order
ARM_EXECUTABLES = (('controller', CONTROLLER), ('plant', PLANT))
MAX_ARMS = 64
# The floor timer's child process imports the package from this tree first (as bench.py).
REPO_ROOT = str(Path(__file__).resolve().parents[2])


def arm_namespaces(arms: int) -> List[str]:
    """Return ['/arm1', ..., '/armN']; ValueError unless 1 <= arms <= MAX_ARMS."""
    try:
        n = int(arms)
    except (TypeError, ValueError):
        raise ValueError(f'arms must be an integer, got {arms!r}') from None
    if str(n) != str(arms).strip() and not isinstance(arms, int):
        raise ValueError(f'arms must be an integer, got {arms!r}')
    if not 1 <= n <= MAX_ARMS:
        raise ValueError(f'arms must be between 1 and {MAX_ARMS}, got {n}')
    return [f'/arm{k}' for k in range(1, n + 1)]


def node_parameters(data: Dict, node: str) -> Dict:
    """Return the ``ros__parameters`` of ``node`` in a parameter file's data.

    The plain key (``adaptive_tracker:``) or the wildcard ``/**:`` section, merged in that
    order of precedence: ``/**`` first, the node's own keys over it.
    """
    out = {}
    for key in ('/**', node, f'/{node}'):
        section = data.get(key) or {}
        out.update(section.get('ros__parameters') or {})
    if not out:
        raise ValueError(f'the parameter file has no section for {node}')
    return out


@dataclass(frozen=True)
class ArmNode:
    """One node of one arm: what launch_ros.actions.Node takes."""

    executable: str
    name: str
    namespace: str
    parameters: Dict = field(hash=False)


def launch_flag(name: str, text: str) -> bool:
    """Return the bool a launch argument spells (true/false, any case); ValueError otherwise."""
    value = {'true': True, 'false': False}.get(text.strip().lower())
    if value is None:
        raise ValueError(f'{name}:={text!r}: expected true or false')
    return value


def arm_nodes(arms: int, data: Dict, overrides: Optional[Dict[str, Dict]] = None
              ) -> List[ArmNode]:
    """Return the nodes of ``arms`` arms: a controller and a plant in each namespace.

    ``data``: the parameter file (e.g. config/paper_setup.yaml) as loaded by PyYAML;
    ``overrides``: {node name: {parameter: value}} applied to every arm (e.g. the rate).
    Every arm gets the same parameters: each pair is a loop of its own in its namespace.
    """
    overrides = overrides or {}
    params = {node: {**node_parameters(data, node), **overrides.get(node, {})}
              for _, node in ARM_EXECUTABLES}
    return [ArmNode(exe, node, ns, dict(params[node]))
            for ns in arm_namespaces(arms) for exe, node in ARM_EXECUTABLES]


def namespaced_params_file(data: Dict, namespace: str, path: Path,
                           overrides: Optional[Dict[str, Dict]] = None) -> Path:
    """Write the arm's parameter file: sections keyed by full names (/arm1/adaptive_tracker)."""
    overrides = overrides or {}
    out = {f'{namespace}/{node}': {'ros__parameters': {
        **node_parameters(data, node), **overrides.get(node, {})}}
        for _, node in ARM_EXECUTABLES}
    path.write_text(yaml.safe_dump(out, default_flow_style=None, sort_keys=False))
    return path


# ------------------------------------------------------------------------ the live run
@dataclass
class ArmRecord:
    """What the observer saw of one arm."""

    desired: List[Tuple[float, int, Tuple[float, ...]]] = field(default_factory=list)
    errors: List[Tuple[float, float]] = field(default_factory=list)   # (arrival, |e| m)
    # (arrival, ticks, late ticks, stale events + arm stalls, max tick gap of the last 1 s, ms)
    diag: List[Tuple[float, int, int, int, float]] = field(default_factory=list)


class Observer:
    """One node subscribed to every arm's desired_pose, tracking_error and /diagnostics."""

    def __init__(self, domain: int, namespaces: Sequence[str]):
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseStamped
        import rclpy
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from std_msgs.msg import Float64MultiArray

        from adaptive_tracker.nodes.conversions import stamp_ns
        from adaptive_tracker.nodes.support import make_executor

        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node('multi_arm_observer', context=self.context)
        self.executor = make_executor(self.context)
        self.executor.add_node(self.node)
        self.arms = {ns: ArmRecord() for ns in namespaces}
        deep = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        mono = time.monotonic_ns
        for ns, arm in self.arms.items():
            def on_desired(msg, arm=arm):
                p = msg.pose.position
                arm.desired.append((mono(), stamp_ns(msg.header.stamp), (p.x, p.y, p.z)))

            def on_error(msg, arm=arm):
                arm.errors.append((mono(), math.sqrt(sum(v * v for v in msg.data))))
            self.node.create_subscription(PoseStamped, f'{ns}/desired_pose', on_desired, deep)
            self.node.create_subscription(Float64MultiArray, f'{ns}/tracking_error', on_error,
                                          deep)

        def on_diag(msg):
            for st in msg.status:
                ns = st.hardware_id.rsplit('/', 1)[0]
                if st.hardware_id.endswith(f'/{CONTROLLER}') and ns in self.arms:
                    v = {kv.key: kv.value for kv in st.values}
                    self.arms[ns].diag.append(
                        (mono(), int(v.get('ticks', 0)), int(v.get('late_ticks', 0)),
                         int(v.get('stale_events', 0)) + int(v.get('arm_stalls', 0)),
                         float(v.get('max_tick_gap_ms', 0.0))))
        self.node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, 100)

    def spin_until(self, predicate, timeout_s: float) -> bool:
        """Spin until ``predicate()`` or the timeout; return it."""
        deadline = time.monotonic() + timeout_s
        while not predicate() and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.01)
        return bool(predicate())

    def close(self) -> None:
        """Destroy the node, shut the context down."""
        import rclpy
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def arm_result(arm: ArmRecord, path, periods: int) -> Dict:
    """Return max |e| after T, the window [T, periods T] (arrival ns) and late ticks in it."""
    from adaptive_tracker.tools.observer import PathTimer

    timer = PathTimer(path)
    T = path.period
    t_first = t_end = None
    for arrival, stamp, xd in arm.desired:
        s = timer.update(stamp, xd[:len(path.position(0.0))])
        if t_first is None and s >= T - 1e-9:
            t_first = arrival
        if s >= periods * T - 1e-9:
            t_end = arrival
            break
    out = {'reached': t_end is not None, 'window': (t_first, t_end),
           'monitor_samples': len(arm.desired)}
    if t_first is None or t_end is None:
        return out
    # tracking_error and desired_pose go out on the same ticks, reliably: the k-th of each
    # belong together (by index while no sample was lost, else by arrival)
    k_first = next(k for k, d in enumerate(arm.desired) if d[0] >= t_first)
    k_end = next(k for k, d in enumerate(arm.desired) if d[0] >= t_end)
    if abs(len(arm.errors) - len(arm.desired)) <= 1:
        out['pairing'] = 'index'
        after = [(e, arm.desired[k][0]) for k, (_, e) in enumerate(arm.errors)
                 if k_first <= k <= k_end]
    else:
        out['pairing'] = 'arrival'
        after = [(e, a) for a, e in arm.errors if t_first <= a <= t_end]
    out['max_e_after'] = max(after)[0] if after else math.nan
    # when it happened, s after the first period's end (arrival at the observer)
    out['max_at_s'] = (max(after)[1] - t_first) * 1e-9 if after else math.nan
    after = [e for e, _ in after]
    out['samples_after'] = len(after)
    # diagnostics at 1 Hz: the counters nearest the window's ends
    inside = [d for d in arm.diag if t_first <= d[0] <= t_end + int(1.5e9)]
    before = [d for d in arm.diag if d[0] <= t_first]
    first = before[-1] if before else (inside[0] if inside else None)
    last = inside[-1] if inside else None
    if first is not None and last is not None and last[1] > first[1]:
        out['ticks'] = last[1] - first[1]
        out['late'] = (last[2] - first[2]) / (last[1] - first[1])
        out['stops'] = last[3] - first[3]        # stale measurements or a stalled arm
        out['max_gap_ms'] = max(d[4] for d in inside)
    return out


def start_floor(end_ns: int, out: Path, env: Dict[str, str]) -> subprocess.Popen:
    """Start the trivial 1 kHz timer process (bench --child floor) until ``end_ns`` or SIGINT."""
    env = dict(env)
    env['PYTHONPATH'] = REPO_ROOT + os.pathsep + env.get('PYTHONPATH', '')
    return subprocess.Popen(
        [sys.executable, '-m', 'adaptive_tracker.tools.bench', '--child', 'floor', '--out',
         str(out), '--end', str(end_ns), '--rate', '1000', '--executor', 'events'],
        env=env, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def floor_late(ticks: Sequence[int], lo: int, hi: int) -> Optional[float]:
    """Return the share of the floor timer's periods in [lo, hi] over 1.5 ms."""
    t = [v for v in ticks if lo <= v <= hi]
    d = [b - a for a, b in zip(t, t[1:])]
    return sum(v > 1.5e6 for v in d) / len(d) if len(d) >= 10 else None


def run_arms(arms: int, rate_hz: float, periods: int, domain: int, log_dir: Path,
             params_file: Path, start_node, deadline_s: float = 180.0,
             monitor_rate_hz: Optional[float] = None) -> Dict:
    """Run ``arms`` loops at ``rate_hz`` for ``periods`` periods; return each arm's figures.

    ``start_node``: :func:`adaptive_tracker.tools.demo.start_node` (passed in: the demo
    imports this module). ``monitor_rate_hz`` None: the controller's default
    (core/params.py). Every started process is stopped with SIGINT (SIGKILL after 10 s)
    before returning; the controllers' and plants' exit codes are in the result.
    """
    from adaptive_tracker.tools.observer import loop_path

    data = yaml.safe_load(Path(params_file).read_text())
    ctrl_over = {'rate_hz': float(rate_hz), 'command_claim_wait': 1.0}
    if monitor_rate_hz is not None:
        ctrl_over['monitor_rate_hz'] = float(monitor_rate_hz)
    overrides = {CONTROLLER: ctrl_over}
    namespaces = arm_namespaces(arms)
    path = loop_path({**node_parameters(data, CONTROLLER), **ctrl_over})
    log_dir.mkdir(parents=True, exist_ok=True)
    obs = Observer(domain, namespaces)
    procs = []
    floor_out = Path(tempfile.mkdtemp(prefix='at_arms_')) / 'floor.json'
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    floor = start_floor(time.monotonic_ns() + int((deadline_s + 30) * 1e9), floor_out, env)
    t0 = time.monotonic()
    result = {'arms': arms, 'rate_hz': rate_hz, 'periods': periods, 'per_arm': {},
              'load': [os.getloadavg()[0]]}
    try:
        for ns in namespaces:
            f = namespaced_params_file(data, ns, log_dir / f'params{ns.replace("/", "_")}.yaml',
                                       overrides)
            for exe, _ in ARM_EXECUTABLES:
                procs.append(start_node(exe, f, domain, log_dir, ['-r', f'__ns:={ns}'],
                                        label=f'{ns.strip("/")}_{exe}'))

        def finished():
            return all(a.desired and timer_done(a) for a in obs.arms.values()) or any(
                p.popen.poll() is not None for p in procs)

        timers = {ns: _Progress(path, periods) for ns in namespaces}

        def timer_done(arm):
            ns = next(k for k, v in obs.arms.items() if v is arm)
            return timers[ns].done(arm)

        ok = obs.spin_until(finished, deadline_s)
        obs.spin_until(lambda: False, 1.5)        # the diagnostics after the end
        result['wall_s'] = time.monotonic() - t0
        result['load'].append(os.getloadavg()[0])
        dead = [p.name for p in procs if p.popen.poll() is not None]
        result['completed'] = ok and not dead
        result['died'] = dead
        for ns, arm in obs.arms.items():
            result['per_arm'][ns] = arm_result(arm, path, periods)
    finally:
        codes = {}
        # controllers first (each sends its zero command), then the plants; one SIGINT each
        controllers = [p for p in procs if p.name.endswith('_controller')]
        for group in (controllers, [p for p in procs if p not in controllers]):
            for p in group:
                p.send(signal.SIGINT)
            for p in group:
                try:
                    codes[p.name] = p.popen.wait(10.0)
                except subprocess.TimeoutExpired:
                    codes[p.name] = None
                p.kill()                     # a hung one writes its stacks into its log first
                if codes[p.name] is None:
                    result.setdefault('hung', {})[p.name] = p.tail(40)
        result['exit_codes'] = codes
        obs.close()
        floor.send_signal(signal.SIGINT)
        try:
            floor.wait(15)
        except subprocess.TimeoutExpired:
            os.killpg(floor.pid, signal.SIGKILL)     # our own child's group only
            floor.wait()
    ticks = []
    if floor_out.exists():
        ticks = json.loads(floor_out.read_text())['ticks']
    windows = [r['window'] for r in result['per_arm'].values() if None not in r['window']]
    if windows and ticks:
        lo, hi = min(w[0] for w in windows), max(w[1] for w in windows)
        result['floor_late'] = floor_late(ticks, lo, hi)
    return result


class _Progress:
    """Whether an arm's path time has reached the end (incremental PathTimer)."""

    def __init__(self, path, periods: int):
        from adaptive_tracker.tools.observer import PathTimer
        self.timer = PathTimer(path)
        self.end = periods * path.period
        self.k = 0
        self.s = -math.inf
        self.m = len(path.position(0.0))

    def done(self, arm: ArmRecord) -> bool:
        while self.k < len(arm.desired):
            _, stamp, xd = arm.desired[self.k]
            self.s = self.timer.update(stamp, xd[:self.m])
            self.k += 1
        return self.s >= self.end - 1e-9


def format_result(r: Dict, offline_after: Optional[float] = None) -> str:
    """Return the lines of one run: a line per arm, then the floor."""
    lines = [f'{r["arms"]} arm(s) at {r["rate_hz"]:g} Hz, {r["periods"]} periods, '
             f'{r.get("wall_s", math.nan):.1f} s, load {r["load"][0]:.2f}-{r["load"][-1]:.2f}'
             + (f'; offline max |e| after T {offline_after * 1e3:.4f} mm'
                if offline_after is not None else '')]
    for ns, a in r['per_arm'].items():
        if 'max_e_after' not in a:
            lines.append(f'  {ns}: did not reach {r["periods"]} periods '
                         f'({a["monitor_samples"]} desired_pose samples)')
            continue
        late = f'{a["late"] * 100:.2f} % of {a["ticks"]}' if 'late' in a else 'n/a'
        lines.append(f'  {ns}: max |e| after T {a["max_e_after"] * 1e3:.4f} mm '
                     f'({a["samples_after"]} samples; the max {a["max_at_s"]:.2f} s after T), '
                     f'late ticks {late}, stops {a.get("stops", "n/a")}, max tick gap '
                     f'{a.get("max_gap_ms", math.nan):.0f} ms')
    fl = r.get('floor_late')
    lines.append('  floor (trivial 1 kHz timer): late periods '
                 + (f'{fl * 100:.2f} %' if fl is not None else 'n/a'))
    bad = {k: v for k, v in r.get('exit_codes', {}).items() if v != 0}
    if bad or r.get('died'):
        lines.append(f'  processes that died or did not exit 0: {bad or r["died"]}')
    for name, tail in r.get('hung', {}).items():
        lines.append(f'  {name} did not exit within 10 s of SIGINT; its log ends:\n{tail}')
    return '\n'.join(lines)
