"""The loop split over two hosts: plant and controller in two network namespaces, UDP only.

``python -m adaptive_tracker.tools.two_hosts`` (as root; ``bash scripts/two_hosts run``
bootstraps first) makes two hosts with ``scripts/two_hosts up`` (the plant's host
10.213.0.1, the controller's 10.213.0.2, one cable between them), starts the ``plant`` in
the first and the ``controller`` in the second, both with ``config/paper_setup.yaml`` and
the Fast DDS profile ``config/fastdds_two_hosts.xml`` (UDPv4 only, no shared memory,
discovery by initial peers; ``--discovery static-peers`` uses Jazzy's ROS_STATIC_PEERS
instead), and records the loop from the plant's host: what the robot's side of the cable
sees. Cases, one after the other on the same loop:

* ``clean``: the link as it is, for ``--periods`` periods of the path after the first;
* ``netem``: ``scripts/two_hosts netem 2ms 1ms 1%`` (``--netem``), both directions;
* ``link pulled``: ``scripts/two_hosts link down`` (the plant's veth) for
  ``--pull-seconds``, then up again.

Figures of each case:

* max and RMS |ee_pose - desired_pose| at equal stamps (the error after T: the window
  starts after the first period);
* measurement -> command latency: from the stamp of the ``ee_pose`` a tick used (its
  ``desired_pose`` carries that stamp) to Fast DDS on the plant's host receiving the tick's
  ``desired_pose`` (its ``received_timestamp``, so this process's own lag does not count),
  which the controller publishes right after the tick's command, on the same link: the
  command's latency, give or take one publish (50-130 us, docs/performance.md (c)). Both
  hosts share this machine's clock, so the stamps compare; two real machines need
  synchronised clocks for this (and for the law, README);
* late periods: commands the plant applied for longer than 1.5 controller periods, and
  the controller's own ``late_ticks`` over the window (its diagnostics);
* link pulled: from ``link down`` to the first ``joint_states`` whose applied velocity is
  zero, how long the last command acted (from the distance the arm moved on it, q_dot = u:
  exact whatever the load), whether the arm then stood still, from ``link up`` to the
  first new command applied, the largest change between consecutive commands after the
  resume (against the clean case's), and the error once the resume's smooth start is over.

The load average is recorded with each case (the machine is shared). ``--json FILE`` writes
everything; ``test/test_two_hosts.py`` runs ``--quick`` (clean and link pulled).
"""

import argparse
import json
import math
import os
from pathlib import Path
import re
import signal
import subprocess
import sys
import time
from typing import Dict, List, Optional

REPO = Path(__file__).resolve().parents[2]
SCRIPT = REPO / 'scripts' / 'two_hosts'
PROFILE = 'fastdds_two_hosts.xml'
PLANT_ADDR, CTRL_ADDR = '10.213.0.1', '10.213.0.2'
LATE = 1.5            # a command gap longer than this many controller periods is late
RESUMED = 1.5         # s of stamps recorded after the resume before it is judged
RAMP = 0.5            # s after the resume: the smooth start (0.25 s) is over
EXIT_SKIP = 77        # exit code: this machine cannot run the experiment (not root, no netns)


def profile_path() -> Path:
    """Return the installed Fast DDS profile (the source tree's if not installed)."""
    from adaptive_tracker.tools.demo import find_params_file
    return find_params_file(PROFILE)


def dds_env(discovery: str, domain: int) -> Dict[str, str]:
    """Return the environment of every process of the experiment (the recorder's too)."""
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain)
    env['PYTHONUNBUFFERED'] = '1'
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'SUBNET'    # LOCALHOST would stay on one host
    env.pop('ROS_STATIC_PEERS', None)
    for k in ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE',
              'FASTDDS_BUILTIN_TRANSPORTS'):
        env.pop(k, None)
    if discovery == 'profile':
        # Fast DDS 2.14 (Jazzy) reads the first name only; 3.x the second
        env['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(profile_path())
        env['FASTDDS_DEFAULT_PROFILES_FILE'] = str(profile_path())
    else:     # Jazzy's own: no XML; UDPv4 only so shared memory cannot bypass the link
        env['ROS_STATIC_PEERS'] = f'{PLANT_ADDR};{CTRL_ADDR}'
        env['FASTDDS_BUILTIN_TRANSPORTS'] = 'UDPv4'
    return env


def script(name: str, *args: str, check: bool = True) -> str:
    """Run ``scripts/two_hosts --name name args``; return its output."""
    proc = subprocess.run(['bash', str(SCRIPT), '--name', name, *args], capture_output=True,
                          text=True, timeout=60)
    out = (proc.stdout + proc.stderr).strip()
    if check and proc.returncode != 0:
        raise RuntimeError(f'scripts/two_hosts {" ".join(args)} failed ({proc.returncode}):\n'
                           f'{out}')
    return out


def has_net_caps(status: str = '/proc/self/status') -> bool:
    """Return whether this process holds CAP_NET_ADMIN (12) and CAP_SYS_ADMIN (21)."""
    try:
        with open(status) as f:
            eff = next(int(line.split()[1], 16) for line in f if line.startswith('CapEff:'))
    except (OSError, StopIteration, ValueError):
        return False
    return bool(eff >> 12 & 1 and eff >> 21 & 1)


def can_run() -> Optional[str]:
    """Return why this machine cannot run the experiment, or None if it can."""
    if os.geteuid() != 0:
        return 'needs root (network namespaces, veth): run it as root or with sudo'
    if not has_net_caps():
        return ('needs root with CAP_NET_ADMIN and CAP_SYS_ADMIN (network namespaces, veth): '
                'this root lacks them (a container without --cap-add?)')
    try:
        proc = subprocess.run(['ip', 'netns', 'list'], capture_output=True, text=True,
                              timeout=10)
    except (OSError, subprocess.TimeoutExpired) as err:
        return f"the 'ip' command (iproute2) does not run: {err}"
    if proc.returncode != 0:
        return f"'ip netns' does not work here: {proc.stderr.strip()}"
    return None


# ---------------------------------------------------------------------------- figures
def quantiles(values: List[float]) -> Dict[str, float]:
    """Return p50, p99 and max of ``values`` (nan if empty)."""
    v = sorted(values)
    if not v:
        return {'p50': math.nan, 'p99': math.nan, 'max': math.nan}
    return {'p50': v[len(v) // 2], 'p99': v[min(len(v) - 1, int(0.99 * len(v)))],
            'max': v[-1]}


#: Runs started, each with new processes, before giving up on discovery across the link.
#: A participant started before the link had carrier never heard the other host
#: (docs/performance.md (k)); scripts/two_hosts now waits for carrier, this is the fallback.
DISCOVERY_ATTEMPTS = 3
EXIT_UNDISCOVERED = 4   # exit code of --inside: the hosts did not find each other


class Undiscovered(RuntimeError):
    """The two hosts' participants did not find each other."""


class Arrivals:
    """The DDS timestamps of the controller's ``desired_pose`` as it reaches the plant's host.

    ``received_timestamp`` is when Fast DDS on this host received the sample and
    ``source_timestamp`` when the controller published it: neither depends on how late
    this (loaded) process takes it. The callback gets them only under the
    SingleThreadedExecutor (the EventsExecutor passes no message info), which this process
    uses for its recorder.
    """

    def __init__(self, node):
        from geometry_msgs.msg import PoseStamped
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        from adaptive_tracker.nodes.conversions import stamp_ns

        self.desired: List[tuple] = []     # (stamp, source, received) ns
        deep = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)

        def on_desired(msg, info):
            self.desired.append((stamp_ns(msg.header.stamp), info['source_timestamp'],
                                 info['received_timestamp']))
        node.create_subscription(PoseStamped, 'desired_pose', on_desired, deep)


def controller_counters(rec) -> Dict[str, int]:
    """Return the controller's newest ticks and late_ticks (its 1 Hz diagnostics)."""
    for name, (_, _, values) in rec.record.diagnostics.items():
        if name.startswith('adaptive_tracker'):
            try:
                return {'ticks': int(values['ticks']), 'late_ticks': int(values['late_ticks'])}
            except (KeyError, ValueError):
                break
    return {'ticks': 0, 'late_ticks': 0}


def window_figures(rec, arr: Arrivals, marks: Dict[str, int], period: float,
                   c0: Dict[str, int], c1: Dict[str, int]) -> Dict[str, object]:
    """Return the figures of the samples recorded since ``marks`` (list lengths).

    Latency: for each tick, from the stamp of the ``ee_pose`` it used (its
    ``desired_pose`` carries that stamp) to Fast DDS on the plant's host receiving the
    tick's ``desired_pose``, which the controller publishes right after the tick's command
    on the same link (50-130 us later: docs/performance.md (c)).
    """
    from adaptive_tracker.tools.observer import errors_at_equal_stamps

    r = rec.record
    errors = errors_at_equal_stamps(r, marks['desired'])
    v = r.velocities[marks['velocities']:]
    spacing = sorted(b[0] - a[0] for a, b in zip(v, v[1:]))
    hole = 1.5 * spacing[len(spacing) // 2] if spacing else 0
    d = arr.desired[marks['arr_desired']:]
    latency = [(rx - st) * 1e-6 for st, _, rx in d]
    controller = [(src - st) * 1e-6 for st, src, _ in d]
    # command periods as the plant applied them: how long each applied velocity lasted, from
    # the first sample showing it to the first showing the next; only runs whose samples
    # this process all received (no hole over 1.5 sample periods) count, since a missed
    # change would merge two periods into one
    gaps, start, whole = [], None, True
    for (t0, u0), (t1, u1) in zip(v, v[1:]):
        whole = whole and t1 - t0 <= hole
        if u1 != u0:
            if start is not None and whole:
                gaps.append((t1 - start) * 1e-9)
            start, whole = t1, True
    late = sum(g > LATE * period + 1e-4 for g in gaps)
    ticks = c1['ticks'] - c0['ticks']
    return {
        'max_e_mm': max(errors, default=math.nan) * 1e3,
        'rms_e_mm': math.sqrt(sum(e * e for e in errors) / len(errors)) * 1e3
        if errors else math.nan,
        'samples': len(errors),
        'latency_ms': quantiles(latency),
        'latency_samples': len(latency),
        'stamp_to_published_ms': quantiles(controller),
        'command_period_ms': quantiles([g * 1e3 for g in gaps]),
        'command_periods_judged': len(gaps),
        'late_at_plant': late / len(gaps) if gaps else math.nan,
        'controller_late': (c1['late_ticks'] - c0['late_ticks']) / ticks if ticks > 0
        else math.nan,
        'load': os.getloadavg()[0],
    }


def largest_step(applied: List[tuple]) -> float:
    """Return the largest change of any joint between consecutive applied velocities, rad/s.

    ``applied``: the plant's applied velocities in order (one per sample); a change is one
    command (or two, if two arrived within one plant period: then the step is theirs).
    """
    return max((max(abs(a - b) for a, b in zip(u, v)) for u, v in zip(applied, applied[1:])),
               default=0.0)


def node_started(log: Path) -> Optional[float]:
    """Return the wall time (s) of a node's first log line, from its rcutils stamp."""
    try:
        for line in log.read_text(errors='replace').splitlines():
            m = re.match(r'\[\w+\] \[(\d+\.\d+)\]', line)
            if m:
                return float(m.group(1))
    except OSError:
        pass
    return None


def accel_ratio(samples, period: float, timeout: float, a_max: float) -> float:
    """Return the largest |du| / (a_max max(dt, period)) of the applied velocities.

    ``samples``: (stamp, applied velocity); the changes are those of
    :func:`~adaptive_tracker.tools.observer.velocity_changes` (stops by the plant's timeout
    are not commands; a start from rest is one tick of the smooth start), against the smooth
    start's peak acceleration ``a_max``, as tools/freeze.py judges a resume: above 1 is a lurch.
    """
    from adaptive_tracker.tools.observer import velocity_changes

    return max((du / (a_max * max(dt, period))
                for _, du, dt in velocity_changes(list(samples), period, timeout)), default=0.0)


def shm_maps(pid: int) -> List[str]:
    """Return the /dev/shm files process ``pid`` maps (Fast DDS's shared memory)."""
    try:
        lines = Path(f'/proc/{pid}/maps').read_text().splitlines()
    except OSError:
        return []
    # Fast DDS's segments (fastrtps_*, fast_datasharing_*); lttng-ust's tracing files are not
    return sorted({line.split()[-1] for line in lines if '/dev/shm/' in line
                   and 'fast' in line.split()[-1]})


# ------------------------------------------------------------------------ experiment
class Experiment:
    """Plant here (the plant's host), controller in the controller's host; a recorder here."""

    def __init__(self, name: str, discovery: str, domain: int, log_dir: Path):
        self.name, self.discovery, self.domain, self.log_dir = name, discovery, domain, log_dir
        self.env = dds_env(discovery, domain)
        os.environ.update(self.env)      # the recorder's participant, before rclpy starts
        for k in ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE',
                  'ROS_STATIC_PEERS', 'FASTDDS_BUILTIN_TRANSPORTS'):
            if k not in self.env:
                os.environ.pop(k, None)
        self.procs = []

    def start(self, executable: str, host: Optional[str]):
        """Start a node executable (in ``host``'s namespace, or here); return it."""
        from adaptive_tracker.tools.demo import find_params_file, node_command, NodeProcess

        prefix = ['ip', 'netns', 'exec', f'{self.name}-{host}'] if host else []
        log = self.log_dir / f'{executable}.log'
        cmd = prefix + node_command(executable) + [
            '--ros-args', '--params-file', str(find_params_file('paper_setup.yaml'))]
        with open(log, 'wb') as out:
            popen = subprocess.Popen(cmd, env=self.env, stdout=out, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, start_new_session=True)
        p = NodeProcess(executable, popen, log)
        self.procs.append(p)
        return p

    def stop(self) -> Dict[str, object]:
        """SIGINT every node (controller first); return their exit codes."""
        codes = {}
        for p in self.procs:
            code, seconds = p.stop(signal.SIGINT, 10.0)
            codes[p.name] = code
            p.kill()
        return codes


def run(name: str, args, out=sys.stdout) -> Dict[str, object]:
    """Run the cases on the hosts of ``name`` (already up); return the figures."""
    from adaptive_tracker.core import params
    from adaptive_tracker.core.law import LawConfig
    from adaptive_tracker.core.paths import make_path
    from adaptive_tracker.sim.simulate import smooth_start_acceleration
    from adaptive_tracker.tools.observer import PathTimer, Recorder

    def say(text=''):
        print(text, file=out, flush=True)

    log_dir = Path(args.out).resolve()
    log_dir.mkdir(parents=True, exist_ok=True)
    exp = Experiment(name, args.discovery, args.domain, log_dir)
    result: Dict[str, object] = {'discovery': args.discovery, 'domain': args.domain,
                                 'profile': exp.env.get('FASTRTPS_DEFAULT_PROFILES_FILE'),
                                 'static_peers': exp.env.get('ROS_STATIC_PEERS'),
                                 'cases': {}}
    circle = make_path('circle')
    T = circle.period
    ctrl_rate = params.spec(params.CONTROLLER_PARAMS, 'rate_hz').default
    period = 1.0 / ctrl_rate
    timeout = params.spec(params.PLANT_PARAMS, 'command_timeout').default
    vmax = LawConfig().max_joint_velocity
    a_max = smooth_start_acceleration(config=LawConfig(), rate_hz=ctrl_rate)
    os.environ['ADAPTIVE_TRACKER_EXECUTOR'] = 'single'   # this process only: message info
    rec = Recorder.standalone(args.domain, name='two_hosts_recorder')
    arr = Arrivals(rec.node)
    r = rec.record
    try:
        t0 = time.monotonic()
        ctrl = exp.start('controller', 'ctrl')
        seen = rec.wait_for_nodes(['/adaptive_tracker'], 45.0)
        result['discovered_s'] = time.monotonic() - t0
        if not rec.call_enable(False, 30.0 if '/adaptive_tracker' in seen else 1.0):
            raise Undiscovered('the controller on the other host did not answer ~/enable; '
                               f'nodes seen: {seen}\n{ctrl.tail()}')
        answered = time.time()
        result['controller_start_s'] = time.monotonic() - t0
        started = node_started(ctrl.log)
        result['discovery_s'] = answered - started if started else math.nan
        plant = exp.start('plant', None)
        if not rec.spin_until(lambda: r.pose and r.joints and rec.command_publishers(), 90.0):
            raise RuntimeError(f'no data from plant and controller within 90 s\n{plant.tail()}'
                               f'\n{ctrl.tail()}')
        say(f'two_hosts: controller up {result["controller_start_s"]:.1f} s after its start, '
            f'discovered across the link {result["discovery_s"]:.2f} s after its first log '
            f'line ({args.discovery})')
        rec.timer = PathTimer(circle)
        if not rec.call_enable(True, 30.0):
            raise RuntimeError('the controller did not answer ~/enable')

        def reach(s, what):
            if not rec.spin_until(lambda: rec.path_time() >= s
                                  or any(p.popen.poll() is not None for p in exp.procs), 120.0) \
                    or any(p.popen.poll() is not None for p in exp.procs):
                raise RuntimeError(f'the path time did not reach {s:.2f} s ({what})\n' +
                                   '\n'.join(f'--- {p.name}\n{p.tail()}' for p in exp.procs))

        def marks():
            return {'desired': len(r.desired), 'arr_desired': len(arr.desired),
                    'velocities': len(r.velocities)}

        reach(T, 'the first period')     # the start transient is not "after T"
        cases = result['cases']
        todo = [('clean', None)] + ([] if args.quick else [('netem', args.netem)])
        for case, impair in todo:
            if impair:
                say(f'two_hosts: {script(name, "netem", *impair.split())}')
            s0 = rec.path_time() + (0.25 if impair else 0.0)    # the new link settles
            reach(s0, f'{case}: settling')
            m, c0 = marks(), controller_counters(rec)
            reach(s0 + args.periods * T, case)
            rec.spin_until(lambda: False, 1.1)                  # one more diagnostics message
            cases[case] = window_figures(rec, arr, m, period, c0, controller_counters(rec))
            cases[case]['link'] = impair or 'clean'
            cases[case]['largest_step'] = largest_step(
                [u for _, u in r.velocities[m['velocities']:]])
            cases[case]['accel_ratio'] = accel_ratio(r.velocities[m['velocities']:], period,
                                                     timeout, a_max)
            if impair:
                cases[case]['relay'] = script(name, 'clean').splitlines()[0]
                say(f'two_hosts: {cases[case]["relay"]}')
            say(f'two_hosts: {case}: ' + json.dumps(cases[case]))

        # ---- link pulled. Everything below is judged on the plant's stamps (system clock,
        # as time.time_ns()), not on when this process got round to the messages: on a
        # loaded machine it lags behind them by up to seconds.
        reach(rec.path_time() + 0.3, 'before pulling the link')
        load0 = os.getloadavg()[0]
        t_down0 = time.time_ns()
        script(name, 'link', 'down')
        t_down = time.time_ns()          # the link went down between t_down0 and this

        def first(pred, t_from):
            return next(((j, t, u) for j, (t, u) in enumerate(r.velocities)
                         if t >= t_from and pred(u)), None)
        if not rec.spin_until(lambda: first(lambda u: not any(u), t_down), 60.0):
            raise RuntimeError('the arm did not stop after the link was pulled')
        rec.spin_until(lambda: False, args.pull_seconds)     # the cable stays out this long
        t_up0 = time.time_ns()
        script(name, 'link', 'up')
        t_up = time.time_ns()
        if not rec.spin_until(lambda: first(any, t_up0), 120.0):
            raise RuntimeError('no command moved the arm within 120 s of the link coming back\n'
                               + '\n'.join(f'--- {p.name}\n{p.tail()}' for p in exp.procs))
        _, t_moving, _ = first(any, t_up0)
        # the stop: the sample after the last one that moved before the link came back (a
        # loaded machine also stops the arm briefly by late commands: those do not count)
        j_zero = 1 + max(j for j, (t, u) in enumerate(r.velocities) if t < t_up0 and any(u))
        t_zero, _ = r.velocities[j_zero]
        u_last = r.velocities[j_zero - 1][1]
        f = j_zero - 1
        while f > 0 and r.velocities[f - 1][1] == u_last:
            f -= 1
        q_first, q_stop = r.joints.get(r.velocities[f][0]), r.joints.get(t_zero)
        acted = (math.dist(q_stop, q_first) / math.hypot(*u_last)
                 if q_first and q_stop else math.nan)
        # when the arm stopped, exactly: it moved at u_last from its newest sample showing it
        # (q_dot = u), so that sample's stamp + distance / speed. No command can arrive
        # after t_down: the plant's command_timeout bounds how long after it the arm moved.
        t_c, _ = r.velocities[j_zero - 1]
        q_c = r.joints.get(t_c)
        t_stop = (t_c + 1e9 * math.dist(q_stop, q_c) / math.hypot(*u_last)
                  if q_c and q_stop else t_c)
        after = max(0.0, (t_stop - t_down) * 1e-9)
        down = [(t, u) for t, u in r.velocities if t_zero <= t < t_up0]
        still = bool(down) and not any(any(u) for _, u in down) and len(
            {r.joints[t] for t, _ in down if t in r.joints}) == 1
        def tracked():      # x_d and the poses that pair with it, past the window (a
            # starved recorder may take the controller's desired_pose before the plant's)
            end = t_moving + RESUMED * 1e9
            return r.desired and r.desired[-1][0] > end and r.pose and next(reversed(r.pose)) > end
        if not rec.spin_until(tracked, 60.0):
            raise RuntimeError('the controller did not track again after the resume')
        resumed = [u for t, u in r.velocities if t >= t_up0]
        resumed_samples = [(t, u) for t, u in r.velocities      # the smooth start
                           if t_zero <= t <= t_moving + RAMP * 1e9]
        settled = [math.dist(r.pose[t], xd) for t, xd in r.desired
                   if t in r.pose and t_moving + RAMP * 1e9 <= t <= t_moving + RESUMED * 1e9]
        cases['link pulled'] = {
            'link_call_ms': (t_down - t_down0) * 1e-6,
            'link_up_call_ms': (t_up - t_up0) * 1e-6,
            'down_to_still_ms': (t_zero - t_down) * 1e-6,
            'last_run_of_equal_commands_ms': acted * 1e3,
            'moved_after_down_ms': after * 1e3,
            'command_timeout_ms': timeout * 1e3,
            'still_while_down': still,
            'samples_while_down': len(down),
            'pull_s': args.pull_seconds,
            'up_to_moving_ms': (t_moving - t_up0) * 1e-6,
            'largest_step_resume': largest_step(resumed),
            'largest_step_clean': cases['clean']['largest_step'],
            'accel_ratio_resume': accel_ratio(resumed_samples, period, timeout, a_max),
            'accel_ratio_clean': cases['clean']['accel_ratio'],
            'first_command_resume': max(map(abs, next(u for u in resumed if any(u)))),
            'max_command_resume': max((max(map(abs, u)) for u in resumed), default=0.0),
            'max_joint_velocity': vmax,
            'max_e_after_ramp_mm': max(settled, default=math.nan) * 1e3,
            'load': (load0 + os.getloadavg()[0]) / 2,
        }
        say('two_hosts: link pulled: ' + json.dumps(cases['link pulled']))
        result['shm_maps'] = {p.name: shm_maps(p.popen.pid) for p in exp.procs}
        result['shm_maps']['recorder'] = shm_maps(os.getpid())
        result['alive'] = all(p.popen.poll() is None for p in exp.procs)
        result['exit_codes'] = exp.stop()
        return result
    finally:
        exp.stop()
        rec.close()


def format_table(result: Dict[str, object]) -> str:
    """Render the cases as the Markdown table of docs/performance.md."""
    cases = result['cases']
    lines = ['| link | load | max \\|e\\| after T (mm) | RMS (mm) | measurement -> the '
             'tick at the plant host, p50 / p99 / max (ms) | command periods > 1.5 T at '
             'plant | controller late ticks |',
             '|---|---|---|---|---|---|---|']
    for name in ('clean', 'netem'):
        c = cases.get(name)
        if not c:
            continue
        lat = c['latency_ms']
        lines.append(f'| {c["link"]} | {c["load"]:.1f} | {c["max_e_mm"]:.3f} | '
                     f'{c["rms_e_mm"]:.4f} | {lat["p50"]:.2f} / {lat["p99"]:.2f} / '
                     f'{lat["max"]:.1f} | {c["late_at_plant"]:.2%} | '
                     f'{c["controller_late"]:.2%} |')
    p = cases.get('link pulled')
    if p:
        lines += ['', '| link pulled | load | link down -> arm still (ms) | arm moved after '
                  'link down (ms; command_timeout) | arm still while down | link up -> arm '
                  'moving (ms) | largest command step, resume / clean (rad/s) | '
                  '\\|du\\| / (a_max dt), resume / clean | max \\|e\\| 0.5-1.5 s after (mm) '
                  '|',
                  '|---|---|---|---|---|---|---|---|---|',
                  f'| {p["pull_s"]:g} s | {p["load"]:.1f} | {p["down_to_still_ms"]:.1f} | '
                  f'{p["moved_after_down_ms"]:.1f} ({p["command_timeout_ms"]:g}) | '
                  f'{"yes" if p["still_while_down"] else "NO"} '
                  f'({p["samples_while_down"]} samples) | {p["up_to_moving_ms"]:.0f} | '
                  f'{p["largest_step_resume"]:.4f} / {p["largest_step_clean"]:.4f} | '
                  f'{p["accel_ratio_resume"]:.2f} / {p["accel_ratio_clean"]:.2f} | '
                  f'{p["max_e_after_ramp_mm"]:.3f} |']
    shm = result.get('shm_maps', {})
    lines.append('')
    lines.append(f'discovery: {result["discovery"]} in {result.get("discovery_s", math.nan):.1f} '
                 's; shared memory mapped: ' + (', '.join(
                     f'{k} {len(v)} files' for k, v in shm.items()) or 'not checked'))
    return '\n'.join(lines)


def main(argv=None) -> int:
    """Command line: make the hosts, run the cases inside the plant's, tear down."""
    ap = argparse.ArgumentParser(prog='two_hosts', description=__doc__.split('\n')[0])
    ap.add_argument('--quick', action='store_true', help='clean and link pulled only')
    ap.add_argument('--periods', type=float, default=1.0,
                    help='path periods measured per case (after the first), default 1')
    ap.add_argument('--netem', default='2ms 1ms 1%', help='DELAY JITTER LOSS of the netem case')
    ap.add_argument('--pull-seconds', type=float, default=2.0,
                    help='how long the link stays down')
    ap.add_argument('--discovery', choices=('profile', 'static-peers'), default='profile',
                    help='the Fast DDS XML profile, or ROS_STATIC_PEERS (Jazzy)')
    ap.add_argument('--domain', type=int, default=None,
                    help='ROS_DOMAIN_ID (default random; the hosts are private anyway)')
    ap.add_argument('--out', default=None, help='node logs (default runs/two_hosts-<time>)')
    ap.add_argument('--json', default=None, help='write the figures to this file')
    ap.add_argument('--name', default=None, help='hosts set name (default at2h-<pid>)')
    ap.add_argument('--inside', action='store_true', help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.periods <= 0 or args.pull_seconds <= 0:
        ap.error('--periods and --pull-seconds must be > 0')
    if len(args.netem.split()) != 3:
        ap.error('--netem: DELAY JITTER LOSS, e.g. "2ms 1ms 1%"')
    if args.inside:
        try:
            result = run(args.name, args)
        except Undiscovered as err:
            print(f'two_hosts: {err}', file=sys.stderr)
            return EXIT_UNDISCOVERED
        print()
        print(format_table(result))
        if args.json:
            Path(args.json).write_text(json.dumps(result, indent=1))
        return 0 if result['alive'] else 1
    why = can_run()
    if why:
        print(f'two_hosts: {why}', file=sys.stderr)
        return EXIT_SKIP
    from adaptive_tracker.tools.demo import pick_domain

    name = args.name or f'at2h-{os.getpid()}'
    domain = pick_domain() if args.domain is None else args.domain
    out = args.out or str(REPO / 'runs' / f'two_hosts-{time.strftime("%Y%m%d-%H%M%S")}')
    print(f'two_hosts: {script(name, "up")}', flush=True)
    try:
        cmd = ['ip', 'netns', 'exec', f'{name}-plant', sys.executable, '-m',
               'adaptive_tracker.tools.two_hosts', '--inside', '--name', name, '--domain',
               str(domain), '--out', out, '--periods', str(args.periods), '--netem', args.netem,
               '--pull-seconds', str(args.pull_seconds), '--discovery', args.discovery]
        cmd += (['--quick'] if args.quick else []) + (['--json', args.json] if args.json else [])
        print(f'two_hosts: {os.getloadavg()[0]:.1f} load; measuring inside {name}-plant: '
              f'logs in {out}', flush=True)
        for attempt in range(1, DISCOVERY_ATTEMPTS + 1):
            code = subprocess.call(cmd)
            if code != EXIT_UNDISCOVERED:
                return code
            print(f'two_hosts: attempt {attempt} of {DISCOVERY_ATTEMPTS}: the hosts did not '
                  'find each other; starting every process anew', flush=True)
        return 1
    finally:
        print(f'two_hosts: {script(name, "down", check=False)}', flush=True)


if __name__ == '__main__':
    sys.exit(main())
