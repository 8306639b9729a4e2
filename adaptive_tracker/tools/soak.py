"""Soak the live loop: hours of tracking, its processes' memory and descriptors, restarts.

``python -m adaptive_tracker.tools.soak --minutes 30`` starts ``plant`` and ``controller``
as two processes (as :mod:`adaptive_tracker.tools.demo` does, ``config/paper_setup.yaml``,
500 Hz) in a namespace of their own, tracks the circle for the stated time and prints one
row per path period (T = 2 pi / path_omega of wall time from the enable call):

* max |e| and its 95th percentile, from the controller's ``tracking_error`` (the plant's
  ``ee_pose`` against x_d at the pose's own stamp, what the demo measures at equal stamps);
* the largest |command| and the largest command change between two consecutive commands
  (``joint_velocity_commands``, reliable: every tick's command arrives);
* the largest actuator lag the controller estimated (``actuator_lag_estimate_s``) and its
  newest a_hat (``a_hat_m``), both from ``/diagnostics``;
* the largest step of the velocity the arm applied between two plant ticks (the plant's
  ``max_velocity_step``; a change to zero, a stop, is not a step);
* late ticks, stale events and the longest tick gap, the controller's own counters
  (``/diagnostics``, 1 Hz), the plant's longest tick gap, and the longest time the kernel
  kept any thread of either process waiting for a CPU in a 0.2 s sample
  (``/proc/PID/task/*/schedstat``);

and every ``--sample-every`` s (10) each process's resident memory (VmRSS) and open file
descriptors, read from ``/proc/PID``. It writes ``soak.png`` (error, memory, descriptors,
late ticks against time) and ``soak.json`` to ``--out``.

Both nodes run with ``realtime_priority`` ``--realtime-priority`` (40: SCHED_FIFO, as a robot
host runs its control loop; 0: the normal scheduler). ``--cpu-hogs N`` runs N processes that
spin on a CPU beside the loop: a loaded host, injected.

Pass criteria (:func:`judge`), each printed with its value:

* memory: a least-squares slope of RSS after the warm-up, in MB/hour, below
  ``MEMORY_SLOPE_MB_H``, or a growth over the fitted window (slope x window) within
  ``MEMORY_RESOLUTION_MB`` (what a short run can resolve: the allocator grows in steps);
* descriptors: none opened after the warm-up (the count at the end <= the count at warm-up);
* error: the warm-up is the adaptation transient (the smooth start and a_hat converging,
  ``--warmup`` s, default the first 5 periods); the *first period* is the first whole period
  after it, and no later period's p95 |e| exceeds 1.5x that period's p95 |e| (or 1.5x
  ``ERROR_FLOOR``, 0.03 mm, the live loop's noise, if that is larger). The p95 rather
  than the max: one late tick on a shared machine moves a period's max by a factor of
  several (the max is printed and counted against the same bound, as information);
* stale events: none without a cause the soak measured: a stall of the controller and/or
  the plant (tick gaps adding up to ``measurement_timeout``, or that long without a new
  pose), or the kernel keeping a thread of either off the CPU for half of it.

A period is *disturbed* (set aside from the error criterion, counted and shown) with more
than 2 % late ticks, a stale event, a stop, an arm stall, an unobeyed resume, a controller
or plant tick gap of 20 ms or more, or less on a fast path (:func:`disturbing_gap_ms`:
10.6 ms on the paper's circle; also a gap reported by a diagnostics window that began in
it), or fewer than 90 % of its error samples. The 4 periods after a disturbed one are
*recovering*, shown and not judged.
"""

import argparse
import json
import math
import os
from pathlib import Path
import signal
import subprocess
import sys
import threading
import time
from typing import Dict, List, Optional, Sequence

from adaptive_tracker.core.params import PATH_PARAMS
from adaptive_tracker.core.paths import path_from_params
from adaptive_tracker.tools.demo import (
    find_params_file,
    LoopError,
    NodeProcess,
    pick_domain,
    start_loop,
)
from adaptive_tracker.tools.observer import Recorder

RATE_HZ = 500.0
MEMORY_SLOPE_MB_H = 10.0      # MB/hour, after warm-up
MEMORY_RESOLUTION_MB = 1.0    # MB: a smaller growth over the window is not resolved
ERROR_RATIO = 1.5             # later periods' p95 |e| / the first period's
#: m: the ratio applies to at least this first-period p95 |e|. Since the approach (issue 11)
#: the loop tracks to micrometres (p95 0.006 mm in a period), where a 1.5x ratio judges the
#: live loop's noise (0.01-0.07 mm on this VM, docs/results.md), not a drift.
ERROR_FLOOR = 3e-5
WARMUP_PERIODS = 5
#: A period with more late ticks than this fraction of its ticks, or a stale event, was
#: disturbed by the machine (a shared VM: other processes took the CPU); it is counted and
#: shown, but the error criterion is judged on the others (at least half of them).
DISTURBED_LATE = 0.02
#: ... or a tick gap this long: the arm coasts on the held command meanwhile, which costs
#: 0.2-2 mm by the phase (tools/freeze.py), whatever the law does. On a fast path a shorter
#: gap already does, see :func:`disturbing_gap_ms`.
DISTURBED_GAP_MS = 20.0
#: s: the controller's and the plant's counters cover the second before their diagnostics
#: message, and reach the soak up to that late (+ 0.2 s of its own polling)
DIAGNOSTICS_WINDOW = 1.2
#: The periods after a disturbed one in which its transient may still show (a_hat kicked by
#: the disturbance converges again; docs/reliability.md measures the decay)
RECOVERY_PERIODS = 4
#: A stale event while the kernel kept a thread of controller or plant waiting for a CPU this
#: fraction of measurement_timeout (in the 2 s around it) was the machine's doing.
STARVED_WAIT = 0.5
#: Both nodes' realtime_priority in a soak (core/params.py): what a long run on a robot host
#: uses, as ros2_control does; refused without CAP_SYS_NICE (the nodes warn, the run goes on).
REALTIME_PRIORITY = 40
#: The parameters file of every soak (a copy lands in --out: ``--judge`` reads it)
PARAMS_FILE = 'paper_setup.yaml'


# ------------------------------------------------------------------------- /proc
def proc_sample(pid: int) -> Optional[Dict[str, float]]:
    """Return {'rss_mb', 'fds'} of process ``pid`` from /proc, or None if it has gone."""
    try:
        with open(f'/proc/{pid}/status') as f:
            rss = next(int(line.split()[1]) for line in f if line.startswith('VmRSS:'))
        fds = len(os.listdir(f'/proc/{pid}/fd'))
    except (OSError, StopIteration):
        return None
    return {'rss_mb': rss / 1024.0, 'fds': fds}


def thread_waits(pid: int) -> Dict[int, int]:
    """Return {thread id: ns it has waited runnable for a CPU} (``/proc/PID/task/*/schedstat``).

    The kernel's own account: a thread kept off the CPU while runnable was starved by
    other processes (a shared machine), not slowed by its own work.
    """
    out = {}
    try:
        tids = os.listdir(f'/proc/{pid}/task')
    except OSError:
        return out
    for tid in tids:
        try:
            with open(f'/proc/{pid}/task/{tid}/schedstat') as f:
                out[int(tid)] = int(f.read().split()[1])
        except (OSError, IndexError, ValueError):
            continue
    return out


def longest_wait_ms(before: Dict[int, int], after: Dict[int, int]) -> float:
    """Return the most any one thread waited for a CPU between two :func:`thread_waits`, ms."""
    return max((w - before[t] for t, w in after.items() if t in before), default=0) * 1e-6


def load_average() -> str:
    """Return /proc/loadavg's three load averages."""
    try:
        return ' '.join(Path('/proc/loadavg').read_text().split()[:3])
    except OSError:
        return 'unknown'


def fit_slope(ts: Sequence[float], ys: Sequence[float]) -> float:
    """Return the least-squares slope dy/dt (nan with fewer than two points)."""
    n = len(ts)
    if n < 2:
        return math.nan
    mt, my = sum(ts) / n, sum(ys) / n
    stt = sum((t - mt) ** 2 for t in ts)
    if stt == 0.0:
        return math.nan
    return sum((t - mt) * (y - my) for t, y in zip(ts, ys)) / stt


def percentile(values: Sequence[float], q: float) -> float:
    """Return the q-quantile (0..1) of ``values``, nearest rank (nan if empty)."""
    if not values:
        return math.nan
    v = sorted(values)
    return v[min(len(v) - 1, max(0, int(math.ceil(q * len(v))) - 1))]


# ------------------------------------------------------------------------ monitor
class SoakMonitor(Recorder):
    """Subscriptions that keep per-period figures, not samples: hours fit in constant memory.

    ``tracking_error`` and ``joint_velocity_commands`` are folded into the current period's
    row as they arrive; ``/diagnostics`` keeps the controller's newest counters. For
    :func:`start_loop`'s readiness check, ``ee_pose`` and ``joint_states`` keep their newest
    sample only (:meth:`slim` drops those subscriptions once the loop runs).
    """

    def __init__(self, *args, **kwargs):
        self.t0: Optional[float] = None
        self.period = math.inf
        self.rows: List[Dict[str, float]] = []
        self.last_cmd: Optional[tuple] = None
        self.commands = 0
        self.n_diag = 0
        self.max_du_all = 0.0
        self.last_nonzero = False
        self._errors: List[float] = []
        self._heavy = []
        super().__init__(*args, **kwargs)

    def _subscribe(self) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseStamped
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray

        rec = self.record
        deep = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        node = self.node

        def pose(msg):
            rec.pose = {}
            rec.add_pose(msg)

        def joints(msg):
            rec.joints = {}
            rec.add_joints(msg, self.joint_names)

        self._heavy = [node.create_subscription(PoseStamped, 'ee_pose', pose, deep),
                       node.create_subscription(JointState, 'joint_states', joints, deep)]
        node.create_subscription(Float64MultiArray, 'tracking_error', self._on_error, deep)
        self._commands = node.create_subscription(Float64MultiArray, 'joint_velocity_commands',
                                                  self._on_command, deep)
        prefix = node.get_namespace().rstrip('/') + '/'

        def diagnostics(msg):
            # /diagnostics is absolute: another loop's controller has the same status name
            if any(st.hardware_id.startswith(prefix) for st in msg.status):
                self.n_diag += 1
                rec.add_diagnostics(msg, prefix if prefix != '/' else '')

        node.create_subscription(DiagnosticArray, '/diagnostics', diagnostics, 10)

    def slim(self) -> None:
        """Drop the 1 kHz plant subscriptions (needed only to see the loop come up)."""
        for sub in self._heavy:
            self.node.destroy_subscription(sub)
        self._heavy = []

    def begin(self, period: float) -> None:
        """Start the period rows now (the enable call), periods of ``period`` s."""
        self.t0 = time.monotonic()
        self.period = period
        self.rows = []
        self._new_row()

    def _new_row(self) -> None:
        if self.rows:
            self._close_row()
        self.rows.append({'period': len(self.rows) + 1, 'max_e': 0.0, 'p95_e': math.nan,
                          'samples': 0, 'max_u': 0.0, 'max_du': 0.0,
                          'late_ticks': 0, 'stale_events': 0, 'max_gap_ms': 0.0,
                          'stalled_stale': 0, 'plant_gap_ms': 0.0, 'max_step': 0.0,
                          'held_ticks': 0, 'wait_ms': 0.0, 'starved_stale': 0,
                          'stops': 0, 'arm_stalls': 0, 'unobeyed_resumes': 0,
                          'lag_ms': 0.0, 'a_hat': ''})
        self._errors = []

    def _close_row(self) -> None:
        self.rows[-1]['p95_e'] = percentile(self._errors, 0.95)

    def _row(self) -> Optional[Dict[str, float]]:
        if self.t0 is None:
            return None
        k = int((time.monotonic() - self.t0) / self.period)
        while len(self.rows) <= k:
            self._new_row()
        return self.rows[-1]

    def row_at(self, t: float) -> Optional[Dict[str, float]]:
        """Return the row of the period that held time ``t`` (s since enable), if any."""
        k = int(t / self.period) if t >= 0.0 else -1
        return self.rows[k] if 0 <= k < len(self.rows) else None

    def _on_error(self, msg) -> None:
        row = self._row()
        if row is None:
            return
        e = math.sqrt(sum(v * v for v in msg.data))
        self._errors.append(e)
        row['samples'] += 1
        if e > row['max_e']:
            row['max_e'] = e

    def _on_command(self, msg) -> None:
        u = tuple(msg.data)
        self.record.command = u
        self.commands += 1
        # a change to zero is a stop (stale data, disable), not a step of the law
        du = max((abs(a - b) for a, b in zip(u, self.last_cmd)), default=0.0) \
            if self.last_cmd is not None and any(u) else 0.0
        self.last_cmd = u
        self.max_du_all = max(self.max_du_all, du)
        row = self._row()
        if row is None:
            return
        row['max_u'] = max(row['max_u'], max(map(abs, u), default=0.0))
        row['max_du'] = max(row['max_du'], du)
        if not any(u) and self.last_nonzero:
            row['stops'] += 1       # the controller stopped the arm (stale, stall, resume)
        self.last_nonzero = any(u)

    def counters(self) -> Dict[str, int]:
        """Return the controller's newest diagnostics counters (ints; {} before the first).

        With the plant's newest window figures: ``plant_gap_ms`` (its longest tick gap) and
        ``plant_step`` (the largest step of the velocity it applied between two ticks).
        """
        out: Dict = {}
        for name, (_, _, values) in self.record.diagnostics.items():
            if name.startswith('adaptive_tracker'):
                out.update({k: int(v) for k, v in values.items()
                            if k in ('late_ticks', 'stale_events', 'ticks', 'arm_stalls',
                                     'ticks_without_new_pose', 'unobeyed_resumes')})
                out['max_gap_ms'] = float(values.get('max_tick_gap_ms', 0.0))
                out['scheduler'] = values.get('scheduler', '')
                out['lag_s'] = float(values.get('actuator_lag_estimate_s', 0.0))
                out['a_hat'] = values.get('a_hat_m', '')
                out['stamp'] = self.n_diag     # a new diagnostics message
            elif name.split(':')[0] in ('kinematic_plant', 'physics_plant'):
                out['plant_gap_ms'] = float(values.get('max_tick_gap_ms', 0.0))
                out['plant_step'] = float(values.get('max_velocity_step', 0.0))
                out['plant_scheduler'] = values.get('scheduler', '')
        return out if 'stamp' in out else {}

    def finish(self) -> None:
        """Close the current row (call once, at the end)."""
        if self.rows:
            self._close_row()


# --------------------------------------------------------------------------- run
def start_hogs(n: int) -> List[subprocess.Popen]:
    """Start ``n`` processes that spin on a CPU at the normal priority: a loaded host."""
    return [subprocess.Popen([sys.executable, '-c', 'while True: pass'],
                             stdin=subprocess.DEVNULL) for _ in range(n)]


def stop_hogs(hogs: List[subprocess.Popen]) -> None:
    """Kill what :func:`start_hogs` started (again: no-op)."""
    for h in hogs:
        if h.poll() is None:
            h.kill()
            h.wait()


def run_soak(seconds: float, domain: int, out: Path, sample_every: float = 10.0,
             warmup: Optional[float] = None, say=print,
             realtime_priority: int = REALTIME_PRIORITY, cpu_hogs: int = 0) -> Dict:
    """Run the loop for ``seconds`` of tracking; return the result (see :func:`judge`).

    ``realtime_priority`` is both nodes' parameter of that name (0: the normal scheduler).
    ``cpu_hogs`` busy processes run beside the loop while it tracks (an injected load).
    """
    out.mkdir(parents=True, exist_ok=True)
    namespace = f'/soak_{os.getpid()}'
    rec = SoakMonitor.standalone(domain, name='adaptive_tracker_soak', namespace=namespace)
    procs: List[NodeProcess] = []
    hogs: List[subprocess.Popen] = []
    samples: List[Dict] = []
    loads: List[str] = [load_average()]
    interrupted = []
    # rclpy's own handler swallows SIGINT for this context: stop the run ourselves
    previous = signal.signal(signal.SIGINT, lambda *_: interrupted.append(True)) \
        if threading.current_thread() is threading.main_thread() else None
    try:
        priority = ('-p', f'realtime_priority:={int(realtime_priority)}')
        start_loop(rec, find_params_file(PARAMS_FILE), domain, out, procs,
                   namespace=namespace, plant_args=priority, controller_args=priority)
        rec.slim()
        ctrl = rec.get_parameters(f'{namespace}/adaptive_tracker',
                                  PATH_PARAMS + ('rate_hz', 'measurement_timeout'))
        timeout_ms = ctrl['measurement_timeout'] * 1e3
        T = 2.0 * math.pi / ctrl['path_omega']
        accel = path_acceleration(path_from_params(ctrl, len(ctrl['path_center'])))
        warmup = WARMUP_PERIODS * T if warmup is None else warmup
        if not rec.call_enable(True, 30.0, f'{namespace}/adaptive_tracker'):
            raise LoopError('the controller did not answer ~/enable')
        rec.begin(T)
        hogs = start_hogs(cpu_hogs)
        say(f'soak: tracking {seconds:g} s (T = {T:.4f} s, controller {ctrl["rate_hz"]:g} Hz), '
            f'warm-up {warmup:g} s; load average {loads[0]}; logs in {out}')
        base = None
        next_sample = 0.0
        last_counts: Dict[str, int] = {}
        waits = {p.name: thread_waits(p.popen.pid) for p in procs}
        recent: List[tuple] = []     # (t, plant gap ms, longest CPU wait ms) of the last 2 s
        end = seconds + 1.2      # and the diagnostics of the last second, accounted too
        while True:
            now = time.monotonic() - rec.t0
            if now >= end:
                break
            if any(p.popen.poll() is not None for p in procs):
                raise LoopError('a node process exited during the soak')
            if interrupted:
                raise LoopError('interrupted (SIGINT): the nodes are stopped')
            rec.spin_until(lambda: False, min(0.2, end - now))
            now = time.monotonic() - rec.t0
            wait = 0.0
            for p in procs:
                w = thread_waits(p.popen.pid)
                wait = max(wait, longest_wait_ms(waits[p.name], w))
                waits[p.name] = w
            counts = rec.counters()
            row = rec._row()
            row['wait_ms'] = max(row['wait_ms'], wait)
            plant_gap = counts.get('plant_gap_ms', 0.0)
            row['plant_gap_ms'] = max(row['plant_gap_ms'], plant_gap)
            row['max_step'] = max(row['max_step'], counts.get('plant_step', 0.0))
            recent = [r for r in recent if r[0] > now - 2.0] + [(now, plant_gap, wait)]
            if counts:
                if base is None:
                    base = dict(counts)
                    last_counts = dict(counts)
                if counts['stamp'] != last_counts.get('stamp'):
                    for k in ('late_ticks', 'stale_events', 'arm_stalls', 'unobeyed_resumes'):
                        row[k] += counts.get(k, 0) - last_counts.get(k, 0)
                    row['max_gap_ms'] = max(row['max_gap_ms'], counts['max_gap_ms'])
                    # the 1 s window these counters cover may have begun in the period before:
                    # its stall may be that period's (the error shows where it happened)
                    before = rec.row_at(now - DIAGNOSTICS_WINDOW)
                    if before is not None and before is not row:
                        before['window_gap_ms'] = max(
                            before.get('window_gap_ms', 0.0), counts['max_gap_ms'], plant_gap)
                    # the law's own state, to tell a disturbance of the law from the machine's
                    row['lag_ms'] = max(row['lag_ms'], counts['lag_s'] * 1e3)
                    row['a_hat'] = counts['a_hat']
                    silent = counts['ticks_without_new_pose'] - last_counts.get(
                        'ticks_without_new_pose', 0)
                    row['held_ticks'] += silent
                    new_stale = counts['stale_events'] - last_counts.get('stale_events', 0)
                    # The causes a stale event can have in the last 2 s (the two nodes'
                    # 1 s windows are not aligned): a stall of the controller, of the plant
                    # or of both in turn that left the controller that long without a
                    # sample; else the kernel kept a thread of either off the CPU
                    gaps = counts['max_gap_ms'] + max(r[1] for r in recent)
                    if new_stale and (gaps >= timeout_ms or silent >= timeout_ms * 1e-3 *
                                      ctrl['rate_hz']):
                        row['stalled_stale'] += new_stale
                    elif new_stale and max(r[2] for r in recent) >= STARVED_WAIT * timeout_ms:
                        row['starved_stale'] += new_stale
                last_counts = counts
            if next_sample <= now < seconds:
                s = {'t': now}
                for p in procs:
                    s[p.name] = proc_sample(p.popen.pid)
                samples.append(s)
                next_sample += sample_every
                if len(samples) % max(1, int(300 / sample_every)) == 0:
                    loads.append(load_average())
                    say(f'soak: {now:7.0f} s, period {len(rec.rows)}, load {loads[-1]}')
        stop_hogs(hogs)
        rec.finish()
        counts = rec.counters()
        loads.append(load_average())
        result = judge(rec.rows, samples, T, warmup, [p.name for p in procs], seconds, accel)
        result.update({'seconds': seconds, 'T': T, 'warmup': warmup, 'load_average': loads,
                       'counters': counts, 'counters_at_start': base or {},
                       'commands': rec.commands, 'max_du': rec.max_du_all,
                       'stale_events': counts.get('stale_events', 0) - (base or {}).get(
                           'stale_events', 0),
                       'late_ticks': counts.get('late_ticks', 0) - (base or {}).get(
                           'late_ticks', 0)})
        result['stale_during_stalls'] = sum(r['stalled_stale'] for r in rec.rows)
        result['stale_while_starved'] = sum(r['starved_stale'] for r in rec.rows)
        result['max_step'] = max((r['max_step'] for r in rec.rows), default=0.0)
        result['scheduler'] = {'controller': counts.get('scheduler', ''),
                               'plant': counts.get('plant_scheduler', '')}
        result['realtime_priority'] = int(realtime_priority)
        result['cpu_hogs'] = int(cpu_hogs)
        result['checks'].append(stale_check(result))
        for p in procs:
            code, secs = p.stop(signal.SIGINT, 10.0)
            result['checks'].append((code == 0, f'{p.name} exits with code 0 on SIGINT '
                                                f'(code {code}, {secs:.2f} s)'))
        (out / 'soak.json').write_text(json.dumps(result, indent=1, default=str))
        write_plots(out / 'soak.png', result)
        return result
    finally:
        stop_hogs(hogs)
        for p in procs:
            if p.popen.poll() is None:
                p.stop(signal.SIGINT, 10.0)
            p.kill()
        rec.close()
        if previous is not None:
            signal.signal(signal.SIGINT, previous)


def path_acceleration(path, samples: int = 2000) -> float:
    """Return the largest |d2p/dtau2| (m/s^2) of a periodic path over one period."""
    T = path.period
    return max(math.sqrt(sum(v * v for v in path.evaluate(T * k / samples)[2]))
               for k in range(samples))


def params_file_acceleration(params_file: Path) -> float:
    """Return :func:`path_acceleration` of the controller's path in a parameters file.

    The controller's section may be namespaced (``/soak_<pid>/adaptive_tracker:``, as
    start_loop writes a run's copy); the table's defaults fill what it does not set.
    """
    import yaml

    from adaptive_tracker.core.params import CONTROLLER_PARAMS, defaults
    data = yaml.safe_load(Path(params_file).read_text()) or {}
    section = next((v for k, v in data.items() if k.rsplit('/', 1)[-1] == 'adaptive_tracker'),
                   None) or {}
    values = dict(defaults(CONTROLLER_PARAMS), **(section.get('ros__parameters') or {}))
    return path_acceleration(path_from_params(values, len(values['path_center'])))


def disturbing_gap_ms(path_accel: Optional[float]) -> float:
    """Return the tick gap (ms) from which a period counts as disturbed.

    Through a gap of delta the arm coasts on its held command while x_d turns away: that
    leaves about 1/2 |x_d''| delta^2 of error whatever the law does (docs/derivation.md,
    section 8). A gap whose coast alone reaches the error bound at its floor, ERROR_RATIO x
    ERROR_FLOOR, is the machine's doing; DISTURBED_GAP_MS caps it. None (a result of an
    older soak, without the path's acceleration): DISTURBED_GAP_MS.
    """
    if not path_accel:
        return DISTURBED_GAP_MS
    return min(DISTURBED_GAP_MS, 1e3 * math.sqrt(2.0 * ERROR_RATIO * ERROR_FLOOR / path_accel))


def judge(rows: List[Dict], samples: List[Dict], T: float, warmup: float,
          names: Sequence[str], end: Optional[float] = None,
          path_accel: Optional[float] = None) -> Dict:
    """Apply the pass criteria of the module docstring; return rows, samples, fits, checks.

    ``end``: the run's length, s; a period that ends after it is partial and left out.
    ``path_accel``: the path's largest acceleration, m/s^2 (:func:`disturbing_gap_ms`).
    """
    checks = []
    gap_ms = disturbing_gap_ms(path_accel)
    first_k = int(math.ceil(warmup / T - 1e-9))        # the first whole period after warm-up
    full = [r for r in rows if r['period'] * T <= end + 1e-9] if end is not None else rows
    after = [r for r in full if r['period'] > first_k]
    for r in after:
        # ... or the controller ticked at less than 90 % of its rate (errors received)
        # ... or the plant stood still that long, or the controller stopped or re-primed
        # the arm (rows of older runs lack these: 0)
        r['disturbed'] = (r['late_ticks'] > DISTURBED_LATE * RATE_HZ * T or r['stale_events'] > 0
                          or max(r['max_gap_ms'], r.get('plant_gap_ms', 0.0),
                                 r.get('window_gap_ms', 0.0)) >= gap_ms
                          or r.get('stops', 0) or r.get('arm_stalls', 0)
                          or r.get('unobeyed_resumes', 0)
                          or r['samples'] < 0.9 * RATE_HZ * T)
    # the periods right after a disturbed one carry its transient (a_hat kicked by the
    # disturbance converges again): judged by the recovery criterion, not the ratio
    since = RECOVERY_PERIODS + 1
    for r in after:
        since = 0 if r['disturbed'] else since + 1
        r['recovering'] = not r['disturbed'] and since <= RECOVERY_PERIODS
    calm = [r for r in after if not r['disturbed'] and not r['recovering']]
    ref = calm[0] if calm else None
    fits = {}
    for name in names:
        pts = [(s['t'], s[name]) for s in samples if s.get(name) and s['t'] >= warmup]
        if len(pts) < 2:
            checks.append((False, f'{name}: fewer than two memory samples after warm-up'))
            continue
        ts = [t for t, _ in pts]
        slope = fit_slope(ts, [v['rss_mb'] for _, v in pts]) * 3600.0
        window = (ts[-1] - ts[0]) / 3600.0
        fds0, fds1 = pts[0][1]['fds'], pts[-1][1]['fds']
        fits[name] = {'rss_slope_mb_h': slope, 'window_h': window,
                      'rss_first_mb': pts[0][1]['rss_mb'], 'rss_last_mb': pts[-1][1]['rss_mb'],
                      'rss_max_mb': max(v['rss_mb'] for _, v in pts),
                      'fds_first': fds0, 'fds_last': fds1,
                      'fds_max': max(v['fds'] for _, v in pts)}
        checks.append((slope < MEMORY_SLOPE_MB_H or slope * window <= MEMORY_RESOLUTION_MB,
                       f'{name}: RSS slope after warm-up {slope:.2f} MB/h over {window * 60:.1f}'
                       f' min (bound {MEMORY_SLOPE_MB_H:g} MB/h, or growth <= '
                       f'{MEMORY_RESOLUTION_MB:g} MB: {slope * window:.2f} MB)'))
        checks.append((fds1 <= fds0, f'{name}: open fds {fds0} at warm-up, {fds1} at the end '
                                     f'(max {fits[name]["fds_max"]})'))
    if ref is None:
        checks.append((False, 'no whole period after the warm-up'))
        worst_p95 = worst_max = math.nan
        over_max = 0
    else:
        worst_p95 = max(r['p95_e'] for r in calm)
        worst_max = max(r['max_e'] for r in calm)
        over_max = sum(r['max_e'] > ERROR_RATIO * ref['max_e'] for r in calm)
        checks.append((worst_p95 <= ERROR_RATIO * max(ref['p95_e'], ERROR_FLOOR),
                       f'p95 |e| of every undisturbed period after warm-up <= {ERROR_RATIO:g} x'
                       f' that of period {ref["period"]} ({ref["p95_e"] * 1e3:.4f} mm; at least'
                       f' {ERROR_FLOOR * 1e3:g} mm): worst '
                       f'{worst_p95 * 1e3:.4f} mm ({len(calm)} periods; '
                       f'{sum(r["disturbed"] for r in after)} disturbed, '
                       f'{sum(r["recovering"] for r in after)} recovering; worst max |e| '
                       f'{max((r["max_e"] for r in after if r["disturbed"]), default=0) * 1e3:.3f}'
                       f' mm in a disturbed one)'))
    recovery = ''
    if ref is not None:
        # what the window sets aside (the period after it is judged as calm, above)
        bound = ERROR_RATIO * max(ref['p95_e'], ERROR_FLOOR)
        tails = [r for r in after if r['recovering']]
        longest = run = 0
        for r in after:
            run = run + 1 if r['recovering'] and r['p95_e'] > bound else 0
            longest = max(longest, run)
        recovery = (f'recovering: {len(tails)} periods within {RECOVERY_PERIODS} of a disturbed '
                    f'one, worst p95 {max((r["p95_e"] for r in tails), default=0) * 1e3:.4f} mm,'
                    f' {sum(r["p95_e"] > bound for r in tails)} of them above the bound, at most'
                    f' {longest} in a row')
    if len(calm) < 0.5 * len(after):
        checks.append((False, f'the machine disturbed {len(after) - len(calm)} of {len(after)} '
                              'periods: too loaded to judge the error'))
    return {'rows': rows, 'samples': samples, 'fits': fits, 'checks': checks,
            'first_period': ref['period'] if ref else None, 'worst_p95': worst_p95,
            'worst_max': worst_max, 'periods_max_over_ratio': over_max,
            'periods_after_warmup': len(after), 'periods_calm': len(calm),
            'recovery': recovery, 'path_accel': path_accel, 'disturbing_gap_ms': gap_ms}


def stale_check(result: Dict) -> tuple:
    """Return the stale criterion (ok, text): every stale event has a cause the soak measured."""
    n, stalled = result['stale_events'], result['stale_during_stalls']
    starved = result.get('stale_while_starved', 0)
    return (n - stalled - starved == 0,
            f'no stale event without a cause: {n} stale events; {stalled} within 2 s of a '
            f'stall of the controller and/or plant as long as measurement_timeout, {starved} '
            f'more while the kernel kept a thread of either off the CPU for '
            f'>= {STARVED_WAIT:g} x measurement_timeout; {n - stalled - starved} unexplained')


# ------------------------------------------------------------------------ output
def format_table(result: Dict, every: int = 1) -> str:
    """Render the per-period rows (every ``every``-th, plus the first after warm-up)."""
    lines = [f'{"period":>6} {"t end s":>8} {"max|e| mm":>10} {"p95|e| mm":>10} '
             f'{"max|u|":>7} {"max|du|":>8} {"step":>7} {"late":>5} {"stale":>5} '
             f'{"gap ms":>7} {"plant":>6} {"wait":>6}']
    T = result['T']
    for r in result['rows']:
        k = r['period']
        if every > 1 and k % every and k != result.get('first_period') and \
                k != len(result['rows']):
            continue
        lines.append(f'{k:6d} {k * T:8.1f} {r["max_e"] * 1e3:10.4f} {r["p95_e"] * 1e3:10.4f} '
                     f'{r["max_u"]:7.3f} {r["max_du"]:8.4f} {r.get("max_step", 0):7.4f} '
                     f'{r["late_ticks"]:5d} {r["stale_events"]:5d} {r["max_gap_ms"]:7.1f} '
                     f'{r.get("plant_gap_ms", 0):6.1f} {r.get("wait_ms", 0):6.1f}'
                     + ('  disturbed' if r.get('disturbed') else
                        '  recovering' if r.get('recovering') else ''))
    lines.append('')
    lines.append(f'{"process":12} {"RSS first MB":>12} {"last MB":>8} {"max MB":>7} '
                 f'{"slope MB/h":>10} {"fds first":>9} {"last":>5} {"max":>5}')
    for name, f in result['fits'].items():
        lines.append(f'{name:12} {f["rss_first_mb"]:12.1f} {f["rss_last_mb"]:8.1f} '
                     f'{f["rss_max_mb"]:7.1f} {f["rss_slope_mb_h"]:10.2f} {f["fds_first"]:9d} '
                     f'{f["fds_last"]:5d} {f["fds_max"]:5d}')
    lines.append('')
    sched = result.get('scheduler') or {}
    lines.append(f'late ticks {result["late_ticks"]}, stale events {result["stale_events"]}, '
                 f'commands {result["commands"]}, largest command change per tick '
                 f'{result["max_du"]:.4f} rad/s, largest step of the velocity the arm applied '
                 f'{result.get("max_step", math.nan):.4f} rad/s; scheduler: controller '
                 f'{sched.get("controller", "?")}, plant {sched.get("plant", "?")}; '
                 f'CPU hogs beside it {result.get("cpu_hogs", 0)}; periods '
                 f'after warm-up whose max |e| exceeds '
                 f'{ERROR_RATIO:g}x the first one\'s: {result["periods_max_over_ratio"]} of '
                 f'{result["periods_after_warmup"]} (worst max {result["worst_max"] * 1e3:.4f}'
                 f' mm); load average {" -> ".join(result["load_average"])}')
    if result.get('path_accel'):
        lines.append(f'the path\'s largest acceleration {result["path_accel"]:.3f} m/s^2: a tick '
                     f'gap from {result["disturbing_gap_ms"]:.1f} ms disturbs a period (its '
                     f'coast alone reaches the error bound)')
    if result.get('recovery'):
        lines.append(result['recovery'])
    for ok, text in result['checks']:
        lines.append(f'[{"ok" if ok else "FAIL"}] {text}')
    return '\n'.join(lines)


def write_plots(path: Path, result: Dict) -> Path:
    """Write the soak's figure: |e| per period, RSS and fds against time, late ticks."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    rows, T = result['rows'], result['T']
    t = [r['period'] * T for r in rows]
    fig, ax = plt.subplots(4, 1, figsize=(9, 11), sharex=True)
    ax[0].semilogy(t, [max(r['max_e'], 1e-9) * 1e3 for r in rows], label='max |e|')
    ax[0].semilogy(t, [max(r['p95_e'] if r['p95_e'] == r['p95_e'] else 0, 1e-9) * 1e3
                       for r in rows], label='p95 |e|')
    ax[0].axvline(result['warmup'], color='k', ls=':', label='end of warm-up')
    ax[0].set_ylabel('|e| per period [mm]')
    ax[0].legend()
    for name in result['fits']:
        pts = [(s['t'], s[name]) for s in result['samples'] if s.get(name)]
        ax[1].plot([p[0] for p in pts], [p[1]['rss_mb'] for p in pts],
                   label=f'{name} ({result["fits"][name]["rss_slope_mb_h"]:.2f} MB/h)')
        ax[2].plot([p[0] for p in pts], [p[1]['fds'] for p in pts], label=name)
    ax[1].set_ylabel('RSS [MB]')
    ax[1].legend()
    ax[2].set_ylabel('open fds')
    ax[2].legend()
    ax[3].bar(t, [r['late_ticks'] for r in rows], width=T, label='late ticks')
    ax[3].plot(t, [r['stale_events'] for r in rows], 'r.', label='stale events')
    ax[3].set_ylabel('per period')
    ax[3].set_xlabel('time since enable [s]')
    ax[3].legend()
    fig.suptitle(f'Soak: {result["seconds"] / 60:.1f} min, load {result["load_average"][0]}'
                 f' -> {result["load_average"][-1]}')
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def rejudge(path: Path, every: int = 0) -> int:
    """Apply :func:`judge` to a saved soak.json; print the table, redraw soak.png."""
    old = json.loads(Path(path).read_text())
    names = list(old['fits'])
    accel = old.get('path_accel')
    copy = Path(path).with_name(PARAMS_FILE)            # the run's own parameters
    if accel is None and copy.exists():                 # a run from before path_accel
        accel = params_file_acceleration(copy)
    result = judge(old['rows'], old['samples'], old['T'], old['warmup'], names, old['seconds'],
                   accel)
    for k in ('seconds', 'T', 'warmup', 'load_average', 'counters', 'counters_at_start',
              'commands', 'max_du', 'stale_events', 'late_ticks', 'stale_during_stalls',
              'stale_while_starved', 'max_step', 'scheduler', 'realtime_priority',
              'cpu_hogs'):
        if k in old:
            result[k] = old[k]
    result['checks'].append(stale_check(result))
    print(format_table(result, every or max(1, len(result['rows']) // 40)))
    write_plots(Path(path).with_name('soak.png'), result)
    return 0 if all(ok for ok, _ in result['checks']) else 1


def main(argv=None) -> int:
    """Command line: soak the loop, print the table, write the plots."""
    ap = argparse.ArgumentParser(prog='soak', description=__doc__.split('\n')[0])
    ap.add_argument('--minutes', type=float, default=30.0, help='tracking time (default 30)')
    ap.add_argument('--seconds', type=float, default=None, help='tracking time in s (short '
                    'runs; wins over --minutes)')
    ap.add_argument('--sample-every', type=float, default=10.0,
                    help='RSS and fd sampling interval, s')
    ap.add_argument('--warmup', type=float, default=None,
                    help=f'warm-up, s (default {WARMUP_PERIODS} periods)')
    ap.add_argument('--every', type=int, default=0,
                    help='print every N-th period (default: about 40 rows)')
    ap.add_argument('--domain', type=int, default=None)
    ap.add_argument('--realtime-priority', type=int, default=REALTIME_PRIORITY,
                    help="both nodes' realtime_priority, SCHED_FIFO 1-99, 0: the normal "
                    f'scheduler (default {REALTIME_PRIORITY}; needs CAP_SYS_NICE)')
    ap.add_argument('--cpu-hogs', type=int, default=0, metavar='N',
                    help='run N processes that spin on a CPU beside the loop (a loaded host; '
                    'default 0)')
    ap.add_argument('--judge', type=Path, metavar='SOAK_JSON',
                    help="judge a run's soak.json again (no loop), print, redraw its plot")
    ap.add_argument('--out', type=Path, default=None,
                    help='soak.png, soak.json and node logs (default runs/soak-<date>-<time>)')
    args = ap.parse_args(argv)
    seconds = args.seconds if args.seconds is not None else args.minutes * 60.0
    if seconds <= 0 or args.sample_every <= 0:
        ap.error('--minutes/--seconds and --sample-every must be > 0')
    if not 0 <= args.realtime_priority <= 99:
        ap.error('--realtime-priority must be in [0, 99]')
    if args.cpu_hogs < 0:
        ap.error('--cpu-hogs must be >= 0')
    if args.judge is not None:
        return rejudge(args.judge, args.every)
    out = args.out or Path('runs') / f'soak-{time.strftime("%Y%m%d-%H%M%S")}'
    domain = pick_domain() if args.domain is None else args.domain
    try:
        result = run_soak(seconds, domain, out, args.sample_every, args.warmup,
                          realtime_priority=args.realtime_priority, cpu_hogs=args.cpu_hogs)
    except LoopError as err:
        print(f'soak: {err}; node logs in {out}', file=sys.stderr)
        return 1
    every = args.every or max(1, len(result['rows']) // 40)
    print(format_table(result, every))
    print(f'soak: figure {out / "soak.png"}, data {out / "soak.json"}')
    return 0 if all(ok for ok, _ in result['checks']) else 1


if __name__ == '__main__':
    sys.exit(main())
