"""Benchmark: prints the figures of docs/performance.md from one run; it asserts nothing.

``python -m adaptive_tracker.tools.bench`` (``bash scripts/bench``, ``make bench``) measures, in
this order, on this machine:

(a) one control step, median and p99 in us, for planar arms of n = 4, 7, 20 joints (m = 2)
    and the Panda-like 7-joint DH arm on a circle in a tilted plane (m = 3):
    ``AdaptiveLaw.step`` (the fast law), ``ReferenceLaw.step`` (reference.py, plain numpy)
    and ``NaiveLaw.step`` (below: the textbook numpy transcription with ``np.linalg.pinv``),
    all fed the same measurements of one closed-loop run, with the ratios; then the start-up
    cost of the compiled step (numba): import, first step with an empty cache (compiling;
    not with ``--quick``) and with a filled one, in fresh processes, and numba's install size;
(a2) the tip filter (issue 24): the law step with ``sensor_fusion`` off and on, for an
    ideal sensor and a 30 Hz camera, planar and Panda, side by side;
(b) offline simulation: ``simulate.run`` for three periods at 1 kHz (wall time, steps/s),
    and ``batch.monte_carlo`` for 1000 runs of one period, vectorised over runs;
(c) message conversion: JointState and PoseStamped in (helper readers of conversions.py),
    Float64MultiArray out, and rclpy's own conversion cost (serialize_message, publish);
    the one-commander rule's costs: a graph read, a log line, the plant's decision; and
    signed commands' (issue 30): signing one, verifying one, both (target: <= 30 us);
(d) the live loop: plant and controller as two processes, and a trivial 1 kHz rclpy timer
    as a third (the platform floor, in the same run), for each executor and rate; see
    ``live_phase`` for what is measured and how;
(e) recording: the demo's loop (paper setup) without and with the ``recorder`` process
    (niced as the demo starts it) on each executor: CPU of each process, the controller's
    late ticks and the plant's expired commands over the window, messages recorded per
    second, file size, and the time ``analyze`` takes to read the file back;
(f) the first start of a fresh install: the sources copied into a new workspace, ``colcon
    build`` (and ``--symlink-install``), then the controller started as ``ros2 run`` does,
    timed to its "waiting for joint_states" line, first and second start, without the
    kernels compiled at install time (the "before", ADAPTIVE_TRACKER_NO_KERNEL_CACHE=1) and
    with them; then the install mounted read-only (``bench_install``).

The relay floor (docs/performance.md, section (g)) is ``python -m
adaptive_tracker.tools.bench_floor``, which uses this module's child processes.

``--quick`` shortens everything (about 25 s instead of 4-5 min); ``--skip live`` etc.
leave sections out.  ROS_DOMAIN_ID is drawn in 1..100 unless set, and discovery is kept
on localhost.
"""

import argparse
from array import array
from dataclasses import replace
import gc
import json
import math
import os
from pathlib import Path
import platform
import random
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from typing import Dict, List, Sequence

import numpy as np

from adaptive_tracker.core import params
from adaptive_tracker.core.kinematics import panda, PANDA_READY, PlanarArm
from adaptive_tracker.core.law import AdaptiveLaw, LawConfig, LawError, StepResult
from adaptive_tracker.core.paths import make_path, TiltedCircle
from adaptive_tracker.core.plant import plant_step
from adaptive_tracker.sim.batch import monte_carlo, paper_arm
from adaptive_tracker.sim.reference import ReferenceLaw
from adaptive_tracker.sim.simulate import run

# Child processes import the package from this tree first (adaptive_tracker/tools/bench.py).
REPO_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
# (label, arm kind, joints): the step is timed for each
CASES = (('n=4 m=2', 'planar', 4), ('n=7 m=2', 'planar', 7), ('n=20 m=2', 'planar', 20),
         ('n=7 m=3', 'panda', 7))


# ------------------------------------------------------------------ the numpy baseline
class NaiveLaw(ReferenceLaw):
    """The law as a first numpy transcription would write it: np.linalg.pinv, fresh arrays.

    State, priming and adaptation are ReferenceLaw's; the command is the paper's (26b)-(26c)
    with sigma_min from a full SVD and the (damped) pseudo-inverse from ``np.linalg.pinv``
    of [J; mu I] (damped least squares is the pseudo-inverse of the stacked matrix).
    """

    def _finish(self, t, q, tau, xd, e, dx_hat) -> StepResult:
        from adaptive_tracker.core.law import repeat_weight
        c, h, n = self.config, self.h, self.model.n
        _, _, i21, i22 = self.nominal
        tau_next, xd_next, _ = self.reference(t + h)
        v = (xd_next - xd + i21 * e + i22 * dx_hat) / h
        q_mid = q + 0.5 * h * self.u
        J = self.jacobian(q_mid, self.a_hat)
        sigma = float(np.linalg.svd(J)[1][-1])
        mu2 = c.damping ** 2 * (1.0 - (sigma / c.singular_threshold) ** 2) \
            if sigma < c.singular_threshold else 0.0
        if mu2 > 0.0:
            J_pinv = np.linalg.pinv(np.vstack([J, math.sqrt(mu2) * np.eye(n)]))[:, :len(J)]
        else:
            J_pinv = np.linalg.pinv(J)
        K = repeat_weight(0.5 * (tau + tau_next), self.path.period, c.k_max) \
            if c.repeatability else 0.0
        u = J_pinv @ v + (np.eye(n) - J_pinv @ J) @ (K * (self.q_ini - q_mid))
        return self._command(t, tau, xd, e, dx_hat, K, sigma, u)


# ------------------------------------------------------------------------ helpers
def pct(values: Sequence[float], p: float) -> float:
    """Return the p-th percentile (0-100) of ``values``, nearest rank."""
    v = sorted(values)
    if not v:
        return math.nan
    return v[min(len(v) - 1, max(0, int(math.ceil(p / 100.0 * len(v))) - 1))]


def machine() -> Dict[str, str]:
    """Return what the figures depend on: CPUs, CPU model, Python, numpy, load."""
    model = 'unknown'
    try:
        with open('/proc/cpuinfo') as f:
            for line in f:
                if line.startswith('model name'):
                    model = line.split(':', 1)[1].strip()
                    break
    except OSError:
        pass
    try:
        load = '%.2f %.2f %.2f' % os.getloadavg()
    except OSError:
        load = '?'
    return {'nproc': str(os.cpu_count()), 'cpu': model,
            'python': platform.python_version(), 'numpy': np.__version__, 'load': load}


def header(title: str) -> None:
    """Print a section title."""
    print(f'\n== {title}')


# ------------------------------------------------------------------- (a) one step
def law_args(kind: str, n: int):
    """Return (law args, a_true) of a benchmark arm: the paper's planar arm, or the Panda.

    The Panda-like arm (nominal lengths 10-20 % off) tracks a circle of 0.1 m in a plane
    tilted by 0.5 rad that starts where it stands, at its ready pose.
    """
    if kind == 'planar':
        a_true, a_nom, q_ini = paper_arm(n)
        return (PlanarArm(n), make_path('circle'), a_nom, q_ini, LawConfig.paper(),
                1000.0), a_true
    arm = panda()
    a_nom = tuple(np.array(arm.lengths) * (1.1, 0.9, 1.15, 0.85, 1.1, 0.9, 1.2))
    path = TiltedCircle.through(arm.fk(PANDA_READY, arm.lengths), 0.1, 2.0, tilt=0.5)
    return (arm, path, a_nom, PANDA_READY, LawConfig.paper(), 1000.0), arm.lengths


def step_inputs(n: int, steps: int, kind: str = 'planar'):
    """Return (law args, measurements) of a closed loop run by the fast law, n joints."""
    args, a_true = law_args(kind, n)
    law = AdaptiveLaw(*args)
    arm = args[0]
    q, u, t, meas = list(args[3]), [0.0] * n, 0.0, []
    for _ in range(steps):
        x = arm.fk(q, a_true)
        meas.append((t, list(q), list(u), list(x)))
        u = list(law.step(t, q, u, x).qdot_cmd)
        q = plant_step(q, u, 1e-3)
        t += 1e-3
    return args, meas


def time_steps(law, meas, as_array: bool) -> List[float]:
    """Return the wall time of each ``law.step`` over ``meas``, in us; and the commands."""
    pc = time.perf_counter_ns
    out, cmds = [], []
    for t, q, u, x in meas:
        if as_array:
            q, u, x = np.array(q), np.array(u), np.array(x)
        t0 = pc()
        res = law.step(t, q, u, x)
        out.append((pc() - t0) * 1e-3)
        cmds.append(res.qdot_cmd)
    return out, cmds


def bench_step(steps: int) -> Dict:
    """Section (a): per-step time of the three implementations, same inputs, each case."""
    header(f'(a) one control step, {steps} steps of a 1 kHz circle run per arm (us)')
    print(f'{"arm":>8} {"AdaptiveLaw":>21} {"ReferenceLaw":>21} {"NaiveLaw (pinv)":>21} '
          f'{"naive/fast":>10} {"ref/fast":>8} {"max|du|":>8}')
    print(f'{"":8} {"median":>10} {"p99":>10} {"median":>10} {"p99":>10} {"median":>10} '
          f'{"p99":>10}')
    rows = {}
    for label, kind, n in CASES:
        args, meas = step_inputs(n, steps, kind)
        res = {}
        cmds = {}
        for name, cls, as_array in (('fast', AdaptiveLaw, False),
                                    ('reference', ReferenceLaw, True),
                                    ('naive', NaiveLaw, True)):
            times, cmds[name] = time_steps(cls(*args), meas, as_array)
            times = times[1:]                    # the priming step is not a control step
            res[name] = (statistics.median(times), pct(times, 99))
        du = max(float(np.abs(np.subtract(cmds['fast'], cmds[k])).max())
                 for k in ('reference', 'naive'))
        f, r, nv = res['fast'], res['reference'], res['naive']
        print(f'{label:>8} {f[0]:10.1f} {f[1]:10.1f} {r[0]:10.1f} {r[1]:10.1f} {nv[0]:10.1f} '
              f'{nv[1]:10.1f} {nv[0] / f[0]:9.1f}x {r[0] / f[0]:7.1f}x {du:8.1e}')
        rows[label] = {'fast': f, 'reference': r, 'naive': nv, 'max_du': du}
    print('  max|du|: largest difference of any command component from the fast law, rad/s')
    return rows


def bench_fusion(steps: int) -> Dict:
    """Time the law step with the tip filter off and on, in one run (issue 24, core/fusion.py).

    The paper's planar arm and the Panda circle (config/panda_circle.yaml), closed loop at
    500 Hz, ``steps`` steps each: the raw samples (``sensor_fusion`` false), the filter with a
    new sample every tick (an ideal sensor: a Kalman update every tick, the worst case) and
    with the ``camera`` preset (30 Hz: an update every 17th tick, the estimate every tick).
    """
    from adaptive_tracker.core.sensor import PRESETS, Sensor
    from adaptive_tracker.sim import scenario as scenarios

    header(f'(a2) the tip filter: law step with sensor_fusion off and on, {steps} steps at '
           '500 Hz (us)')
    print(f'{"arm":>8} {"raw":>17} {"fused, ideal":>17} {"fused, camera":>17} '
          f'{"ideal/raw":>10} {"camera/raw":>10}')
    print(f'{"":8}' + f' {"median":>8} {"p99":>8}' * 3)
    sc = scenarios.Scenario.load(scenarios.config_file('panda', 'circle'))
    planar = PlanarArm(4)
    cases = {'planar4': (planar, make_path('circle'), params.PAPER_A_TRUE,
                         params.PAPER_A_NOMINAL, params.PAPER_Q_INI, LawConfig(), {}),
             'panda': (sc.robot.arm, sc.path(), None, sc.robot.nominal, sc.robot.q_ini,
                       sc.config(), sc.law_options())}
    rows = {}
    for label, (arm, path, a_true, a_nom, q_ini, cfg, opts) in cases.items():
        truth, theta = (planar, a_true) if a_true is not None else sc.truth
        res = {}
        for name, fusion, spec in (('raw', False, PRESETS['ideal']),
                                   ('ideal', True, PRESETS['ideal']),
                                   ('camera', True, PRESETS['camera'])):
            law = AdaptiveLaw(arm, path, a_nom, q_ini, replace(cfg, sensor_fusion=fusion),
                              500.0, **opts)
            sensor = Sensor(spec, random.Random(0))
            q, u, t, h, sample, at = list(q_ini), [0.0] * arm.n, 0.0, 0.002, None, {}
            times = []
            for _ in range(steps):
                sensor.push(t, truth.fk(q, theta), t)
                at[t] = list(q)
                for stamp, x, _, _ in sensor.due(t):
                    sample = (stamp, x, at.pop(stamp))
                if sample is not None:
                    t0 = time.perf_counter_ns()
                    u = law.step(t, q, u, sample[1], t_q=t, t_x=sample[0],
                                 q_x=sample[2]).qdot_cmd
                    times.append((time.perf_counter_ns() - t0) * 1e-3)
                q = [a + b * h for a, b in zip(q, u)]
                t += h
            times = times[1:]
            res[name] = (statistics.median(times), pct(times, 99))
        r, i, c = res['raw'], res['ideal'], res['camera']
        print(f'{label:>8} {r[0]:8.1f} {r[1]:8.1f} {i[0]:8.1f} {i[1]:8.1f} {c[0]:8.1f} '
              f'{c[1]:8.1f} {i[0] / r[0]:9.2f}x {c[0] / r[0]:9.2f}x')
        rows[f'fusion_{label}'] = res
    return rows


def bench_delayed(steps: int) -> Dict:
    """Time the fast step with measurements one tick old (t_q = t_x = t - h)."""
    args, meas = step_inputs(4, steps)
    law = AdaptiveLaw(*args)
    pc = time.perf_counter_ns
    times = []
    prev = meas[0]
    for m in meas:
        t0 = pc()
        law.step(m[0], prev[1], prev[2], prev[3], t_q=prev[0], t_x=prev[0])
        times.append((pc() - t0) * 1e-3)
        prev = m
    times = times[1:]
    out = (statistics.median(times), pct(times, 99))
    print(f'  n = 4 with one-tick-old measurements (t_q, t_x given): median {out[0]:.1f} us, '
          f'p99 {out[1]:.1f} us')
    return {'delayed_fast': out}


STARTUP_CODE = """
import json, sys, time
t0 = time.perf_counter()
from adaptive_tracker.core.law import AdaptiveLaw
out = {'import_s': time.perf_counter() - t0}
from adaptive_tracker.tools.bench import law_args
for kind, n in (('planar', 4), ('panda', 7)):
    args, a_true = law_args(kind, n)
    law = AdaptiveLaw(*args)
    q = list(args[3])
    t2 = time.perf_counter()
    law.step(0.0, q, [0.0] * n, args[0].fk(q, a_true))
    out[kind + '_first_step_s'] = time.perf_counter() - t2
print(json.dumps(out))
"""


def startup_run(cache_dir=None) -> Dict[str, float]:
    """Import the law and take one step per arm in a fresh process; seconds of each part.

    ``cache_dir``: numba's cache directory (NUMBA_CACHE_DIR); None: the package's own.
    """
    env = dict(os.environ)
    if cache_dir is not None:
        env['NUMBA_CACHE_DIR'] = cache_dir
    env['PYTHONPATH'] = REPO_ROOT + os.pathsep + env.get('PYTHONPATH', '')
    proc = subprocess.run([sys.executable, '-c', STARTUP_CODE], env=env, capture_output=True,
                          text=True, timeout=600, check=True)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def install_size_mb(*modules: str) -> float:
    """Return the size on disk of the packages' directories, MB."""
    import importlib
    total = 0
    for name in modules:
        top = os.path.dirname(importlib.import_module(name).__file__)
        for root, _, files in os.walk(top):
            total += sum(os.path.getsize(os.path.join(root, f)) for f in files)
    return total / 1e6


def bench_startup(cold: bool) -> Dict:
    """Time the start of the compiled step in fresh processes: empty cache (``cold``), filled.

    Without ``cold`` only the package's own cache is used (filled by this run's steps).
    """
    import numba
    print(f'  start-up (fresh process; numba {numba.__version__}, numba + llvmlite installed: '
          f'{install_size_mb("numba", "llvmlite"):.0f} MB):')

    def show(label, r):
        print(f'    {label:24} import core.law {r["import_s"]:.2f} s, first step planar n=4 '
              f'{r["planar_first_step_s"]:.2f} s, Panda n=7 {r["panda_first_step_s"]:.2f} s')
        return r

    if not cold:
        return {'startup': {'cached': show('filled cache', startup_run())}}
    with tempfile.TemporaryDirectory(prefix='at_numba_cache_') as cache:
        out = {'cold': show('empty cache (compiles)', startup_run(cache))}
        out['cached'] = show('filled cache', startup_run(cache))
    return {'startup': out}


# ------------------------------------------------------------ (b) offline simulation
def bench_offline(repeats: int, n_runs: int) -> Dict:
    """Section (b): simulate.run for three periods; a vectorised Monte-Carlo batch."""
    header('(b) offline simulation')
    walls = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        tr = run('circle', periods=3, rate_hz=1000.0)
        walls.append(time.perf_counter() - t0)
    ticks = len(tr.t)
    best, med = min(walls), statistics.median(walls)
    print(f'  simulate.run, circle, 3 periods at 1 kHz ({ticks} steps): '
          f'median {med:.3f} s, best {best:.3f} s of {repeats}; {ticks / med:,.0f} steps/s')
    t0 = time.perf_counter()
    res = monte_carlo(n_runs, 0.1, 0, periods=1)
    wall = time.perf_counter() - t0
    steps = n_runs * len(res.t)
    print(f'  batch.monte_carlo, {n_runs} runs x 1 period ({len(res.t)} ticks), a_true '
          f'+-10 % of {list(params.PAPER_A_TRUE)}: {wall:.2f} s; {steps / wall:,.0f} '
          f'run-steps/s')
    after = res.max_e_after[res.finite] * 1e3
    print(f'    per-run max|e| after s = {res.settle:.2f} s: median {np.median(after):.3f} mm, '
          f'p99 {np.percentile(after, 99):.3f} mm; {int(res.finite.sum())}/{n_runs} finite')
    return {'sim3_median_s': med, 'sim3_best_s': best, 'sim3_steps': ticks,
            'batch_runs': n_runs, 'batch_s': wall}


# ---------------------------------------------------------- (c) message conversion
def bench_messages(reps: int) -> Dict:
    """Section (c): the cost of turning messages into tuples and a command into a message."""
    header(f'(c) message conversion, best of 5 x {reps} (us per call)')
    from geometry_msgs.msg import PoseStamped
    import rclpy
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    try:
        from adaptive_tracker.nodes import conversions as conv
    except ImportError:       # without the conversions module: plain field access
        conv = None
    names = list(params.DEFAULT_JOINTS)
    q, u = list(params.PAPER_Q_INI), [0.1, -0.2, 0.3, -0.4]
    js, pose, cmd = JointState(), PoseStamped(), Float64MultiArray()
    js.name = names
    pose.header.frame_id = 'base_link'
    pose.pose.orientation.w = 1.0
    stamp = [time.time_ns()]

    def timed(fn) -> float:
        best = math.inf
        for _ in range(5):
            t0 = time.perf_counter_ns()
            for _ in range(reps):
                fn()
            best = min(best, (time.perf_counter_ns() - t0) / reps * 1e-3)
        return best

    rows = {}
    if conv is not None:
        jr, pr = conv.JointStateReader(names), conv.PoseReader('base_link')

        def fill_js():
            stamp[0] += 1000
            conv.fill_joint_state(js, stamp[0], q, u)

        def fill_pose():
            conv.fill_pose(pose, stamp[0], 0.6, 0.3)

        fill_js()
        fill_pose()
        rows['JointState in: JointStateReader.read'] = timed(lambda: jr.read(js))
        rows['PoseStamped in: PoseReader.read'] = timed(lambda: pr.read(pose))
        if hasattr(conv, 'JointHistory'):
            hist = conv.JointHistory()
            for k in range(16):
                hist.add(stamp[0] + k, tuple(q), tuple(u))
            rows['JointHistory.at (q at the pose stamp)'] = timed(
                lambda: hist.at(stamp[0] + 7))
        rows['fill JointState (plant side)'] = timed(fill_js)
        rows['fill PoseStamped (plant side)'] = timed(fill_pose)
    else:
        js.position, js.velocity = q, u
        rows['JointState in: tuple(position), tuple(velocity)'] = timed(
            lambda: (tuple(js.position), tuple(js.velocity)))
        rows['PoseStamped in: (p.x, p.y)'] = timed(
            lambda: (pose.pose.position.x, pose.pose.position.y))
    res = tuple(u)

    def set_array():
        cmd.data = array('d', res)

    def set_list():
        cmd.data = list(res)

    rows["Float64MultiArray out: data = array('d', u)"] = timed(set_array)
    rows['Float64MultiArray out: data = list(u)'] = timed(set_list)
    set_array()
    rows['serialize_message(Float64MultiArray)'] = timed(lambda: serialize_message(cmd))
    rows['serialize_message(JointState)'] = timed(lambda: serialize_message(js))
    rows['serialize_message(PoseStamped)'] = timed(lambda: serialize_message(pose))
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node('bench_messages', context=context)
        pub = node.create_publisher(Float64MultiArray, 'bench_cmd', 10)
        rows['publish(Float64MultiArray), no subscriber'] = timed(lambda: pub.publish(cmd))
        rows.update(bench_gate(node, max(20, reps // 100)))
        rows.update(bench_signing(reps))
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
    rows.update(publish_matched(500 if reps < 10000 else 2000))
    for k, v in rows.items():
        print(f'  {k:62} {v:7.2f}')
    return rows


def bench_gate(node, reps: int) -> Dict[str, float]:
    """Return what the one-commander rule's choices cost (nodes/command_gate.py), in us.

    A graph read is what both nodes do at 10 Hz; a log line (to /dev/null here) is why the
    plant throttles its report of ignored commands itself, before calling rclpy; the
    decision runs on every command.
    """
    from std_msgs.msg import Float64MultiArray

    from adaptive_tracker.core.command_gate import CommandGate
    from adaptive_tracker.nodes.command_gate import (
        create_own_publisher,
        publishers_on,
        sender_layout,
        sender_of,
    )

    _, gid = create_own_publisher(node, Float64MultiArray, 'bench_gate', 10)
    topic = node.resolve_topic_name('bench_gate')
    msg = Float64MultiArray(data=[0.1] * 4, layout=sender_layout(gid, 4))
    gate = CommandGate(1.0)
    clock = [0.0]

    def decide():
        clock[0] += 1e-3
        gate.offer(sender_of(msg), clock[0], True)

    def per_call(fn, n) -> float:
        best = math.inf
        for _ in range(3):
            t0 = time.perf_counter_ns()
            for _ in range(n):
                fn()
            best = min(best, (time.perf_counter_ns() - t0) / n * 1e-3)
        return best

    log = node.get_logger()
    saved = os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 2)
    try:
        plain = per_call(lambda: log.warning('bench line'), reps)
        throttled = per_call(lambda: log.warning('bench line', throttle_duration_sec=60.0), reps)
    finally:
        os.dup2(saved, 2)
        os.close(devnull)
        os.close(saved)
    return {'graph read: get_publishers_info_by_topic': per_call(
                lambda: publishers_on(node, topic), reps),
            'rclpy log line (stderr to /dev/null)': plain,
            'rclpy log line, throttled (suppressed)': throttled,
            'plant decision: sender_of + CommandGate.offer': per_call(decide, 100 * reps)}


def bench_signing(reps: int) -> Dict[str, float]:
    """Return what signed commands cost (issue 30, core/signing.py), in us per command.

    Exactly the nodes' paths: the controller's :meth:`CommandClaim.publish` signing (the
    counter, HMAC-SHA256 over counter, sender, topic and data, two labels set) without the
    publish, and the plant's :meth:`GatedCommands.accept` check (labels read, MAC compared,
    counter, and the replay bound moved), for a 4-joint and a 7-joint command.
    """
    out = {}
    for n in (4, 7):
        out.update({f'signed command n={n}: {k}': v
                    for k, v in _signing_costs(n, reps).items()})
    return out


def _signing_costs(n: int, reps: int) -> Dict[str, float]:
    from std_msgs.msg import Float64MultiArray

    from adaptive_tracker.core import signing
    from adaptive_tracker.nodes.command_gate import sender_layout

    key, gid, topic = signing.generate_key(), '010f' * 8, '/joint_velocity_commands'
    signer = signing.Signer(key, gid, topic)
    verifier = signing.Verifier([key], topic)
    msg = Float64MultiArray(data=array('d', [0.1] * n), layout=sender_layout(gid, n, True))
    dims = msg.layout.dim

    def sign():
        counter, tag = signer.sign(msg.data)
        dims[1].label = signing.COUNTER + str(counter)
        dims[2].label = signing.MAC + tag

    def verify():
        why, counter = verifier.check([d.label for d in msg.layout.dim], msg.data)
        verifier.obeyed(counter)
        verifier.last_counter = 0          # the same message again: not a replay here

    def both():
        sign()
        verify()

    from rclpy.serialization import serialize_message
    sign()
    best = {}
    for label, fn in (('sign (controller)', sign), ('verify (plant, gate)', verify),
                      ('sign + verify', both),
                      ('serialize_message (unsigned: above)', lambda: serialize_message(msg))):
        t = math.inf
        for _ in range(5):
            t0 = time.perf_counter_ns()
            for _ in range(reps):
                fn()
            t = min(t, (time.perf_counter_ns() - t0) / reps * 1e-3)
        best[label] = t
    if sum(verifier.rejected.values()):
        raise RuntimeError(f'bench_signing: rejected {verifier.rejected}')
    return best


def publish_matched(count: int) -> Dict[str, float]:
    """Median publish() time of a Float64MultiArray with a subscriber in another process."""
    import rclpy
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float64MultiArray
    env = dict(os.environ)
    env['PYTHONPATH'] = REPO_ROOT + os.pathsep + env.get('PYTHONPATH', '')
    sub = subprocess.Popen([sys.executable, '-m', 'adaptive_tracker.tools.bench', '--child',
                            'subscriber', '--out', os.devnull, '--end',
                            str(time.monotonic_ns() + int(30e9))], env=env,
                           start_new_session=True, stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL)
    context = rclpy.Context()
    rclpy.init(context=context)
    rows = {}
    try:
        node = rclpy.create_node('bench_publisher', context=context)
        pubs = {}
        for topic, rel, depth in (('bench_reliable', ReliabilityPolicy.RELIABLE, 10),
                                  ('bench_best_effort', ReliabilityPolicy.BEST_EFFORT, 1)):
            pubs[topic] = node.create_publisher(Float64MultiArray, topic, QoSProfile(
                reliability=rel, history=HistoryPolicy.KEEP_LAST, depth=depth))
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and not all(
                p.get_subscription_count() for p in pubs.values()):
            time.sleep(0.05)
        time.sleep(0.5)
        msg = Float64MultiArray()
        msg.data = array('d', [0.1, -0.2, 0.3, -0.4])
        for topic, label in (('bench_reliable', 'reliable depth 10'),
                             ('bench_best_effort', 'best effort depth 1')):
            if not pubs[topic].get_subscription_count():
                continue
            times = []
            for _ in range(count):
                t0 = time.perf_counter_ns()
                pubs[topic].publish(msg)
                times.append((time.perf_counter_ns() - t0) * 1e-3)
                time.sleep(0.001)
            rows[f'publish, subscriber in another process, {label}'] = \
                statistics.median(times)
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
        os.killpg(sub.pid, signal.SIGTERM)       # our own child's group only
        sub.wait()
    return rows


# --------------------------------------------------------------- (d) the live loop
def _child(argv) -> int:
    """Run one instrumented node until a monotonic deadline; write what it saw as JSON."""
    ap = argparse.ArgumentParser()
    ap.add_argument('--child', required=True,
                    choices=('controller', 'plant', 'floor', 'subscriber', 'relay',
                             'monitor'))
    ap.add_argument('--out', required=True)
    ap.add_argument('--end', type=int, required=True, help='CLOCK_MONOTONIC ns to stop at')
    ap.add_argument('--rate', type=float, default=1000.0)
    ap.add_argument('--executor', choices=('single', 'events'), default='single')
    ap.add_argument('--trigger', choices=('timer', 'measurement'), default='timer')
    ap.add_argument('--command-qos', choices=('reliable10', 'besteffort1'), default='reliable10')
    ap.add_argument('--extras-every', type=int, default=1,
                    help='controller: publish a_hat, e and x_d every Nth time only')
    ap.add_argument('--param', action='append', default=[], metavar='NAME=VALUE',
                    help='controller / relay: a parameter override (a double or a string)')
    ap.add_argument('--profile', metavar='FILE',
                    help='run the node under cProfile and write its pstats to FILE')
    a = ap.parse_args(argv)
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.signals import SignalHandlerOptions
    from rclpy.task import Future

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    mono, wall = time.monotonic_ns, time.time_ns
    rec = {'ticks': [], 'steps': [], 'recv': [], 'busy': [], 'pub': [], 'law': [],
           'arrivals': [], 'cpu': []}
    cpu_ns = time.process_time_ns       # every thread of this process (DDS's too)

    def cpu_sample(_=None):
        """Every 50th tick: (monotonic ns, process CPU ns, ticks so far), start-up excluded."""
        if len(rec['ticks']) % 50 == 0:
            rec['cpu'].append((mono(), cpu_ns(), len(rec['ticks'])))
    overrides = [Parameter('rate_hz', value=float(a.rate))]
    extra = []
    for item in a.param:
        name, _, text = item.partition('=')
        try:
            value = float(text)
        except ValueError:
            value = text
        extra.append(Parameter(name, value=value))
    if a.command_qos == 'besteffort1':
        qos = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT,
                         history=HistoryPolicy.KEEP_LAST, depth=1)
    else:
        qos = None
    if a.child == 'subscriber':
        from std_msgs.msg import Float64MultiArray
        node = rclpy.create_node('bench_subscriber')
        for topic, rel in (('bench_reliable', ReliabilityPolicy.RELIABLE),
                           ('bench_best_effort', ReliabilityPolicy.BEST_EFFORT)):
            node.create_subscription(Float64MultiArray, topic, lambda msg: None, QoSProfile(
                reliability=rel, history=HistoryPolicy.KEEP_LAST, depth=1))
    elif a.child == 'monitor':
        # what a recorder or RViz does to the controller: match its monitor topics
        from geometry_msgs.msg import PoseStamped
        from std_msgs.msg import Float64MultiArray
        node = rclpy.create_node('bench_monitor')
        deep = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        for topic, kind in (('link_length_estimate', Float64MultiArray),
                            ('tracking_error', Float64MultiArray),
                            ('desired_pose', PoseStamped)):
            node.create_subscription(kind, topic, lambda msg: rec['ticks'].append(mono()), deep)
    elif a.child == 'relay':
        from adaptive_tracker.tools.relay import RelayNode

        class Relay(RelayNode):
            def _on_tick(self):
                cpu_sample(rec['ticks'].append(mono()))
                super()._on_tick()

        node = Relay(parameter_overrides=overrides + extra)
    elif a.child == 'floor':
        node = rclpy.create_node('bench_floor')
        ticks = rec['ticks']
        node.create_timer(1.0 / a.rate, lambda: ticks.append(mono()))
    elif a.child == 'plant':
        from adaptive_tracker.nodes import kinematic_plant as plant_node
        if qos is not None:
            plant_node.COMMAND_QOS = qos

        class Plant(plant_node.PlantNode):
            def _on_command(self, msg):
                rec['recv'].append((wall(), list(msg.data)))   # receipt of each command
                rec['arrivals'].append(mono())
                super()._on_command(msg)

            def _on_tick(self):
                cpu_sample(rec['ticks'].append(mono()))
                super()._on_tick()

        node = Plant(parameter_overrides=overrides)
    else:
        from adaptive_tracker.nodes import controller as controller_node
        if qos is not None:
            controller_node.COMMAND_QOS = qos

        class Recorder:
            """Stands in for the command publisher: notes when each command left."""

            def __init__(self, pub):
                self._pub = pub
                self.last_ns = 0

            def publish(self, msg):
                self.last_ns = wall()           # before: the plant may have it on return
                t0 = mono()
                self._pub.publish(msg)
                rec['pub'].append(mono() - t0)

            def __getattr__(self, name):
                return getattr(self._pub, name)

        class Every:
            """Stands in for a publisher that should send only every Nth message."""

            def __init__(self, pub, every):
                self._pub, self._every, self._k = pub, every, 0

            def publish(self, msg):
                self._k += 1
                if self._k >= self._every:
                    self._k = 0
                    self._pub.publish(msg)

            def __getattr__(self, name):
                return getattr(self._pub, name)

        class Controller(controller_node.ControllerNode):
            def __init__(self, **kw):
                super().__init__(**kw)
                self._pub_cmd = Recorder(self._pub_cmd)
                law_step = self._law.step

                def timed_step(*args, **kw):
                    t0 = mono()
                    try:
                        return law_step(*args, **kw)
                    finally:
                        rec['law'].append(mono() - t0)

                self._law.step = timed_step
                if a.extras_every > 1:
                    for name in ('_pub_a', '_pub_e', '_pub_xd'):
                        setattr(self, name, Every(getattr(self, name), a.extras_every))
                self._bench_stamp = None
                if a.trigger == 'measurement':
                    self._timer.cancel()

            def _on_pose(self, msg):
                rec['recv'].append((msg.header.stamp.sec * 1_000_000_000
                                    + msg.header.stamp.nanosec, wall()))
                super()._on_pose(msg)
                if a.trigger == 'measurement':
                    self._on_tick()

            def _on_tick(self):
                t0 = mono()
                cpu_sample(rec['ticks'].append(t0))
                before = self._t_step
                super()._on_tick()
                rec['busy'].append(mono() - t0)
                if self._t_step != before and self._pose is not None:
                    # a new law step: (stamp of the measurement it used, command sent, data)
                    rec['steps'].append((self._pose[2], self._pub_cmd.last_ns,
                                         list(self._cmd.data)))

        node = Controller(parameter_overrides=overrides + extra)
    if a.executor == 'events':
        from rclpy.experimental import EventsExecutor
        executor = EventsExecutor()
    else:
        executor = SingleThreadedExecutor()
    executor.add_node(node)
    done = Future()
    remaining = max(0.1, (a.end - mono()) * 1e-9)
    node.create_timer(remaining, lambda: done.done() or done.set_result(True))
    # SIGINT / SIGTERM end the run early, the record still written (tools/multi_arm.py)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: done.done() or done.set_result(True))
    gc.collect()
    if a.profile:
        import cProfile
        profiler = cProfile.Profile()
        profiler.enable()
    executor.spin_until_future_complete(done, timeout_sec=remaining + 5.0)
    if a.profile:
        profiler.disable()
        profiler.dump_stats(a.profile)
    with open(a.out, 'w') as f:
        json.dump(rec, f)
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def proc_cpu_s(pid: int) -> float:
    """Return utime + stime of process ``pid`` in seconds, from /proc/<pid>/stat."""
    with open(f'/proc/{pid}/stat') as f:
        fields = f.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def period_stats(ticks: List[int], lo: int, hi: int, rate: float) -> Dict:
    """Period p50/p99/max (ms), error vs nominal p50/p99/max (us), share over 1.5 nominal."""
    t = [v for v in ticks if lo <= v <= hi]
    d = [(b - a) * 1e-6 for a, b in zip(t, t[1:])]        # ms
    if len(d) < 10:
        return {'n': len(d)}
    nominal = 1e3 / rate
    err = [abs(v - nominal) * 1e3 for v in d]
    return {'n': len(d), 'p50': pct(d, 50), 'p99': pct(d, 99), 'max': max(d),
            'err_p50': pct(err, 50), 'err_p99': pct(err, 99), 'err_max': max(err),
            'over': sum(v > 1.5 * nominal for v in d) / len(d)}


def live_phase(rate: float, executor: str, trigger: str, seconds: float, warmup: float,
               env: Dict[str, str], command_qos: str = 'reliable10',
               extras_every: int = 1, async_publish: bool = False) -> Dict:
    """Plant, controller and a trivial timer as three processes; measure one window.

    Each process records CLOCK_MONOTONIC at every timer callback (and the controller at
    every step); the window is [start + warmup, start + warmup + seconds].  Latency:
    the plant stamps joint_states and ee_pose with the time it sampled them; the
    controller records, for every new law step, the stamp of the pose it used and the
    command it sent; the plant records the wall-clock receipt time of every command.
    Matching the command's values (the first receipt after it was sent) gives
    stamp -> command received, across processes on one clock (CLOCK_REALTIME).  CPU is
    utime + stime from /proc/<pid>/stat over the window.
    """
    tmp = tempfile.mkdtemp(prefix='at_bench_')
    env = dict(env)
    if async_publish:        # Fast DDS: publish() hands the sample to a sender thread
        env['RMW_FASTRTPS_PUBLICATION_MODE'] = 'ASYNCHRONOUS'
    start = time.monotonic_ns()
    w0 = start + int(warmup * 1e9)
    w1 = w0 + int(seconds * 1e9)
    end = w1 + int(0.3e9)
    procs = {}
    for role in ('plant', 'controller', 'floor'):
        out = os.path.join(tmp, role + '.json')
        cmd = [sys.executable, '-m', 'adaptive_tracker.tools.bench', '--child', role, '--out', out,
               '--end', str(end), '--rate', str(1000.0 if role == 'floor' else rate),
               '--executor', executor, '--trigger', trigger, '--command-qos', command_qos,
               '--extras-every', str(extras_every)]
        procs[role] = (subprocess.Popen(cmd, env=env, start_new_session=True,
                                        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE),
                       out)
    cpu0, cpu1 = {}, {}
    time.sleep(max(0.0, (w0 - time.monotonic_ns()) * 1e-9))
    for role, (p, _) in procs.items():
        cpu0[role] = (proc_cpu_s(p.pid), time.monotonic())
    time.sleep(max(0.0, (w1 - time.monotonic_ns()) * 1e-9))
    for role, (p, _) in procs.items():
        cpu1[role] = (proc_cpu_s(p.pid), time.monotonic())
    recs, errors = {}, {}
    for role, (p, out) in procs.items():
        try:
            _, err = p.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)     # our own child's group only
            _, err = p.communicate()
        if p.returncode != 0 or not os.path.exists(out):
            errors[role] = err.decode(errors='replace')[-2000:]
            continue
        with open(out) as f:
            recs[role] = json.load(f)
    shutil.rmtree(tmp, ignore_errors=True)
    res = {'rate': rate, 'executor': executor, 'trigger': trigger, 'seconds': seconds,
           'command_qos': command_qos, 'extras_every': extras_every,
           'async_publish': async_publish, 'errors': errors}
    for role in procs:
        (c0, t0), (c1, t1) = cpu0[role], cpu1[role]
        res.setdefault('cpu', {})[role] = (c1 - c0) / (t1 - t0)
    if errors:
        return res
    res['controller'] = period_stats(recs['controller']['ticks'], w0, w1, rate)
    res['plant'] = period_stats(recs['plant']['ticks'], w0, w1, rate)
    res['floor'] = period_stats(recs['floor']['ticks'], w0, w1, 1000.0)
    for key in ('busy', 'pub', 'law'):
        v = recs['controller'][key]
        res[key + '_us'] = (pct(v, 50) * 1e-3, pct(v, 99) * 1e-3)
    # latency, all on CLOCK_REALTIME ns; only steps inside the window (by their stamp)
    wall_w0 = time.time_ns() - (time.monotonic_ns() - w0)
    wall_w1 = wall_w0 + (w1 - w0)
    recv = recs['plant']['recv']
    by_value = {}
    for t_ns, data in recv:
        by_value.setdefault(tuple(data), []).append(t_ns)
    e2e, out_leg = [], []
    for stamp, sent, data in recs['controller']['steps']:
        if not wall_w0 <= stamp <= wall_w1:
            continue
        got = [t for t in by_value.get(tuple(data), ()) if t >= sent]
        if got:
            e2e.append((min(got) - stamp) * 1e-3)
            out_leg.append((min(got) - sent) * 1e-3)
    in_leg = [(r - s) * 1e-3 for s, r in recs['controller']['recv'] if wall_w0 <= s <= wall_w1]
    n_steps = sum(wall_w0 <= s <= wall_w1 for s, _, _ in recs['controller']['steps'])
    res['latency_us'] = {
        'stamp_to_controller': (pct(in_leg, 50), pct(in_leg, 99), len(in_leg)),
        'publish_to_plant': (pct(out_leg, 50), pct(out_leg, 99), len(out_leg)),
        'stamp_to_command_at_plant': (pct(e2e, 50), pct(e2e, 99), len(e2e)),
        'steps': n_steps}
    return res


def print_phase(r: Dict) -> None:
    """Print one live phase as a small table."""
    trig = 'on its timer' if r['trigger'] == 'timer' else 'on each ee_pose'
    extras = '' if r['extras_every'] == 1 else \
        f', a_hat/e/x_d published every {r["extras_every"]}th step'
    if r.get('async_publish'):
        extras += ', Fast DDS asynchronous publication'
    print(f'\n  {r["rate"]:g} Hz, {r["executor"]} executor, controller steps {trig}, '
          f'commands {r["command_qos"]}{extras}, {r["seconds"]:g} s window')
    if r['errors']:
        for role, err in r['errors'].items():
            print(f'    {role} failed: ' + err.strip().replace('\n', '\n      '))
        return
    print(f'    {"timer":30} {"p50":>7} {"p99":>7} {"max":>7}   {"|err| p50":>9} '
          f'{"p99":>7} {"max":>7}  {">1.5x":>7} {"CPU":>6}')
    print(f'    {"":30} {"ms":>7} {"ms":>7} {"ms":>7}   {"us":>9} {"us":>7} {"us":>7}')
    for role, label in (('controller', 'controller (period)'), ('plant', 'plant'),
                        ('floor', 'trivial 1 kHz timer (floor)')):
        s = r[role]
        if s.get('n', 0) < 10:
            print(f'    {label:30} too few ticks ({s.get("n", 0)})')
            continue
        print(f'    {label:30} {s["p50"]:7.3f} {s["p99"]:7.3f} {s["max"]:7.2f}   '
              f'{s["err_p50"]:9.1f} {s["err_p99"]:7.1f} {s["err_max"]:7.0f}  '
              f'{s["over"] * 100:6.2f}% {r["cpu"][role] * 100:5.1f}%')
    lat = r['latency_us']
    b, p, law = r['busy_us'], r['pub_us'], r['law_us']
    print(f'    controller callback p50 {b[0]:.0f} us, p99 {b[1]:.0f} us; in it: law.step p50 '
          f'{law[0]:.0f}, p99 {law[1]:.0f} us; command publish() p50 {p[0]:.0f}, p99 '
          f'{p[1]:.0f} us; {lat["steps"]} law steps in the window')
    for key, label in (('stamp_to_controller', 'measurement stamp -> ee_pose at controller'),
                       ('publish_to_plant', 'command sent -> received by plant'),
                       ('stamp_to_command_at_plant',
                        'measurement stamp -> its command at plant')):
        p50, p99, n = lat[key]
        print(f'    {label:46} p50 {p50:7.0f} us  p99 {p99:7.0f} us  (n={n})')
    c, f = r['controller'], r['floor']
    if f.get('n', 0) >= 10 and c.get('n', 0) >= 10 and r['trigger'] == 'timer':
        ratio = f'p99 period {c["p99"] / f["p99"]:.2f}x, ' if r['rate'] == 1000.0 else ''
        print(f'    controller vs floor: {ratio}|err| p99 {c["err_p99"]:.0f} vs '
              f'{f["err_p99"]:.0f} us ({c["err_p99"] / f["err_p99"]:.2f}x), over 1.5x '
              f'{c["over"] * 100:.2f}% vs {f["over"] * 100:.2f}%')


def bench_live(quick: bool, seconds: float) -> List[Dict]:
    """Section (d): the phases of the live loop."""
    domain = os.environ.get('ROS_DOMAIN_ID')
    header(f'(d) live loop: plant, controller, trivial timer as 3 processes '
           f'(ROS_DOMAIN_ID={domain}, discovery LOCALHOST)')
    env = dict(os.environ)
    env['PYTHONPATH'] = REPO_ROOT + os.pathsep + env.get('PYTHONPATH', '')
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    try:
        import adaptive_tracker.nodes.controller  # noqa: F401
        import adaptive_tracker.nodes.kinematic_plant  # noqa: F401
    except Exception as err:  # the nodes do not import: say so, measure the rest
        print(f'  skipped: the nodes do not import ({type(err).__name__}: {err})')
        return []
    # (rate, executor, trigger, command QoS, extras every Nth step, asynchronous publication)
    if quick:
        phases = [(1000.0, 'single', 'timer', 'reliable10', 1, False),
                  (1000.0, 'events', 'timer', 'reliable10', 1, False),
                  (1000.0, 'events', 'measurement', 'reliable10', 1, False)]
    else:
        phases = [(1000.0, 'single', 'timer', 'reliable10', 1, False),
                  (1000.0, 'events', 'timer', 'reliable10', 1, False),
                  (1000.0, 'single', 'measurement', 'reliable10', 1, False),
                  (1000.0, 'events', 'measurement', 'reliable10', 1, False),
                  (1000.0, 'events', 'timer', 'besteffort1', 1, False),
                  (1000.0, 'events', 'timer', 'reliable10', 1, True),
                  (1000.0, 'events', 'timer', 'reliable10', 20, False),
                  (1000.0, 'events', 'measurement', 'reliable10', 20, False),
                  (500.0, 'single', 'timer', 'reliable10', 1, False),
                  (500.0, 'events', 'timer', 'reliable10', 1, False)]
    out = []
    for rate, ex, trig, qos, every, asynchronous in phases:
        r = live_phase(rate, ex, trig, seconds, 2.0 if quick else 3.0, env, qos, every,
                       asynchronous)
        print_phase(r)
        out.append(r)
    return out


def _loop_counters(record) -> tuple:
    """Return (ticks, late ticks, expired commands) from the newest diagnostics."""
    d = next((v[2] for k, v in record.diagnostics.items()
              if k.startswith('adaptive_tracker')), {})
    p = next((v[2] for k, v in record.diagnostics.items()
              if k.startswith('kinematic_plant')), {})
    return (int(d.get('ticks', 0)), int(d.get('late_ticks', 0)),
            int(p.get('commands_expired', 0)))


def bench_recording(seconds: float) -> List[Dict]:
    """Section (e): the live loop without and with the recorder (see the module docstring)."""
    from adaptive_tracker.tools import analyze, demo, observer

    domain = int(os.environ['ROS_DOMAIN_ID'])
    header(f'(e) recording: the demo loop without and with the recorder process, '
           f'{seconds:g} s windows (ROS_DOMAIN_ID={domain})')
    params_file = demo.find_params_file('paper_setup.yaml')
    out = []
    for mode in ('none', 'events', 'single'):
        tmp = tempfile.mkdtemp(prefix='bench_recording_')
        log_dir = Path(tmp)
        rec = observer.Recorder.standalone(domain, name='bench_recording')
        procs: List = []
        recorder = None
        saved = os.environ.get('ADAPTIVE_TRACKER_EXECUTOR')
        try:
            if mode != 'none':
                os.environ['ADAPTIVE_TRACKER_EXECUTOR'] = mode     # the recorder's only
                try:
                    recorder = demo.start_node('recorder', params_file, domain, log_dir, [
                        '-p', f'output:={log_dir / "run.mcap"}'], nice=10)
                finally:
                    os.environ.pop('ADAPTIVE_TRACKER_EXECUTOR')
                    if saved is not None:
                        os.environ['ADAPTIVE_TRACKER_EXECUTOR'] = saved
                rec.wait_for_nodes(['/recorder'], 60.0)
            demo.start_loop(rec, params_file, domain, log_dir, procs, exclusive=False)
            rec.call_enable(True, 30.0)
            rec.spin_until(lambda: False, 2.0)                    # past the start transient
            pids = {p.name: p.popen.pid for p in procs + ([recorder] if recorder else [])}
            c0, cpu0, t0 = _loop_counters(rec.record), \
                {k: proc_cpu_s(v) for k, v in pids.items()}, time.monotonic()
            rec.spin_until(lambda: False, seconds)
            c1, cpu1, dt = _loop_counters(rec.record), \
                {k: proc_cpu_s(v) for k, v in pids.items()}, time.monotonic() - t0
            r = {'mode': mode, 'cpu': {k: (cpu1[k] - cpu0[k]) / dt for k in pids},
                 'ticks': c1[0] - c0[0], 'late': c1[1] - c0[1], 'expired': c1[2] - c0[2]}
        finally:
            for p in procs + ([recorder] if recorder else []):
                p.stop(signal.SIGINT, 10.0)
                p.kill()
            rec.close()
        if recorder is not None:
            t = time.perf_counter()
            _, _, info = analyze.analyze([log_dir / 'run.mcap'], params_file=params_file,
                                         say=lambda text: None)
            r['analyze_s'] = time.perf_counter() - t
            r['messages'] = sum(info['counts'].values())
            r['mb'] = (log_dir / 'run.mcap').stat().st_size / 1e6
        shutil.rmtree(tmp, ignore_errors=True)
        late = r['late'] / r['ticks'] if r['ticks'] else float('nan')
        print(f'  recorder {mode:6}: CPU ' + ', '.join(
            f'{k} {v * 100:.0f} %' for k, v in r['cpu'].items())
            + f'; controller late ticks {late * 100:.1f} % of {r["ticks"]}, plant expired '
            f'commands {r["expired"]}'
            + (f'; file {r["mb"]:.2f} MB, analyze read {r["messages"]} messages in '
               f'{r["analyze_s"]:.1f} s' if recorder else ''))
        out.append(r)
    return out


# ------------------------------------------------------------------------ main
# ------------------------------------------------- (f) first start of a fresh colcon install
INSTALL_IGNORE = ('.git', '.venv', 'build', 'install', 'log', 'runs', '__pycache__', '*.nbi',
                  '*.nbc', '*.egg-info', '.bootstrap.lock')
WAITING = 'waiting for joint_states'


def _ros_env() -> Dict[str, str]:
    """Return the environment of a shell with only the venv's ROS sourced (no workspace)."""
    env = {k: v for k, v in os.environ.items()
           if k not in ('PYTHONPATH', 'COLCON_PREFIX_PATH', 'NUMBA_CACHE_DIR')
           and not k.startswith('ADAPTIVE_TRACKER_')}
    venv = os.environ.get('VIRTUAL_ENV') or os.path.dirname(os.path.dirname(sys.executable))
    env['AMENT_PREFIX_PATH'] = venv
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    return env


def fresh_install(ws: str, symlink: bool, precompile: bool) -> float:
    """Build a copy of the sources in workspace ``ws`` with colcon; return its seconds.

    ``precompile`` False sets ADAPTIVE_TRACKER_NO_KERNEL_CACHE: the build as it was before
    setup.py compiled the kernels (issue 27), the "before" of this section.
    """
    src = os.path.join(ws, 'src', 'adaptive_tracker')
    shutil.copytree(REPO_ROOT, src, ignore=shutil.ignore_patterns(*INSTALL_IGNORE))
    env = _ros_env()
    if not precompile:
        env['ADAPTIVE_TRACKER_NO_KERNEL_CACHE'] = '1'
    cmd = [sys.executable, '-m', 'colcon', 'build', '--base-paths', 'src', '--packages-select',
           'adaptive_tracker'] + (['--symlink-install'] if symlink else [])
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ws, env=env, capture_output=True, text=True, timeout=900)
    dt = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f'colcon build failed in {ws}:\n{proc.stdout[-2000:]}'
                           f'{proc.stderr[-2000:]}')
    return dt


def first_start(ws: str, prefix: Sequence[str] = (), extra_env=None,
                timeout: float = 300.0) -> Dict:
    """Start the installed controller as ``ros2 run`` does; time it to "waiting for ...".

    The workspace's setup.bash is sourced, then install/adaptive_tracker/lib/.../controller
    runs. Returns the seconds to its "waiting for joint_states" line, where the package was
    imported from, and the log's last lines if it never got there. SIGINT afterwards.
    """
    env = _ros_env()
    env.update(extra_env or {})
    env['ROS_DOMAIN_ID'] = str(random.randint(1, 100))
    where = subprocess.run(
        [*prefix, 'bash', '-c', 'source install/setup.bash && python -c "import '
         'adaptive_tracker; print(adaptive_tracker.__file__)"'], cwd=ws, env=env,
        capture_output=True, text=True, timeout=120).stdout.strip()
    script = ('source install/setup.bash && '
              'exec install/adaptive_tracker/lib/adaptive_tracker/controller')
    t0 = time.perf_counter()
    proc = subprocess.Popen([*prefix, 'bash', '-c', script], cwd=ws, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    lines, seconds = [], math.nan
    deadline = time.monotonic() + timeout
    try:
        for line in proc.stdout:
            lines.append(line.rstrip())
            if WAITING in line:
                seconds = time.perf_counter() - t0
                break
            if time.monotonic() > deadline:
                break
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
    return {'s': seconds, 'imported_from': where,
            'log': [] if math.isfinite(seconds) else lines[-6:]}


def bench_install() -> List[Dict]:
    """Section (f): a fresh install's first start, before and after; a read-only install.

    A fresh ``colcon build`` (and ``--symlink-install``), then the first and the second
    start of the controller, without and with the kernels compiled at install time; then
    the install mounted read-only (what a user who cannot write it gets, root included).
    """
    header('(f) first start of a fresh colcon install (ros2 run adaptive_tracker controller)')
    rows = []
    for symlink in (False, True):
        for precompile in (False, True):
            with tempfile.TemporaryDirectory(prefix='at_fresh_ws_') as ws:
                build = fresh_install(ws, symlink, precompile)
                first = first_start(ws)
                second = first_start(ws)
                load = os.getloadavg()[0]
                r = dict(symlink=symlink, precompile=precompile, build_s=build,
                         first_s=first['s'], second_s=second['s'], load=load,
                         imported_from=first['imported_from'], log=first['log'])
                rows.append(r)
                label = (f'{"--symlink-install" if symlink else "colcon build":18} '
                         f'{"kernels at install" if precompile else "before (none)":19}')
                print(f'  {label} build {build:5.1f} s; first start {first["s"]:5.2f} s, '
                      f'second {second["s"]:5.2f} s; load {load:.1f} (imported from '
                      f'{first["imported_from"]})', flush=True)
                for line in first['log']:
                    print(f'      | {line}')
    rows += bench_read_only_install()
    return rows


def bench_read_only_install() -> List[Dict]:
    """Section (f), read-only: the install bind-mounted read-only, as the node's user sees it.

    Root included (a read-only mount binds root too), so it runs here as root. "No writable
    HOME" is a HOME inside the read-only mount; ROS's own log directory is then set apart
    (ROS_LOG_DIR), so that the figure is numba's. "before": ADAPTIVE_TRACKER_NO_KERNEL_CACHE
    (numba's own fallback: it compiles into the user's cache, or NUMBA_CACHE_DIR).
    """
    rows = []
    if shutil.which('unshare') and os.geteuid() == 0:
        with tempfile.TemporaryDirectory(prefix='at_fresh_ws_') as ws, \
                tempfile.TemporaryDirectory(prefix='at_numba_user_') as home:
            fresh_install(ws, False, True)
            ro = ['unshare', '-m', 'sh', '-c', 'mount --bind install install && mount -o '
                  'remount,bind,ro install && exec "$@"', 'ro']
            before = {'ADAPTIVE_TRACKER_NO_KERNEL_CACHE': '1'}      # numba's own fallback
            cases = []
            nohome = os.path.join(ws, 'install', 'no-home')       # in the read-only mount
            for tag, seed in (('before', before), ('now', {})):
                h = os.path.join(home, tag)
                apart = dict(seed, HOME=nohome, ROS_LOG_DIR=os.path.join(h, 'roslog'))
                cases += [(f'{tag}: read-only install, HOME writable', dict(seed, HOME=h)),
                          (f'{tag}: ... second start', dict(seed, HOME=h)),
                          (f'{tag}: read-only, no writable HOME', dict(
                              apart, TMPDIR=os.path.join(h, 'tmp'))),
                          (f'{tag}: ... second start', dict(
                              apart, TMPDIR=os.path.join(h, 'tmp'))),
                          (f'{tag}: ... with NUMBA_CACHE_DIR', dict(
                              apart, NUMBA_CACHE_DIR=os.path.join(h, 'nc')))]
                os.makedirs(os.path.join(h, 'tmp'))
            for label, extra in cases:
                r = first_start(ws, prefix=ro, extra_env=extra)
                load = os.getloadavg()[0]
                rows.append(dict(case=label, first_s=r['s'], load=load, log=r['log']))
                print(f'  {label:46} start {r["s"]:5.2f} s; load {load:.1f}', flush=True)
                for line in r['log']:
                    print(f'      | {line}')
    else:
        print('  (read-only install case skipped: needs root and unshare for a ro bind mount)')
    return rows


def main(argv=None) -> int:
    """Command line of the benchmark (see the module docstring)."""
    argv = sys.argv[1:] if argv is None else argv
    if '--child' in argv:
        return _child(argv)
    ap = argparse.ArgumentParser(prog='bench', description=__doc__.split('\n')[0])
    ap.add_argument('--quick', action='store_true', help='short version (about 25 s)')
    ap.add_argument('--skip', default='',
                    help='comma list of: step, offline, messages, live, recording, install')
    ap.add_argument('--live-seconds', type=float, default=None,
                    help='window of each live phase (default 10, quick 3)')
    ap.add_argument('--json', metavar='FILE', help='also write every figure as JSON')
    args = ap.parse_args(argv)
    os.environ.setdefault('ROS_DOMAIN_ID', str(random.randint(1, 100)))
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    skip = {s.strip() for s in args.skip.split(',') if s.strip()}
    q = args.quick
    info = machine()
    print(f'adaptive_tracker benchmark: {info["nproc"]} CPUs, {info["cpu"]}, Python '
          f'{info["python"]}, numpy {info["numpy"]}, load average {info["load"]}')
    print('command: python -m adaptive_tracker.tools.bench ' + ' '.join(argv))
    out = {'machine': info, 'argv': argv}
    try:
        if 'step' not in skip:
            out['step'] = bench_step(1000 if q else 3000)
            out['step'].update(bench_delayed(1000 if q else 3000))
            out['step'].update(bench_fusion(1000 if q else 3000))
            out['step'].update(bench_startup(cold=not q))
        if 'offline' not in skip:
            out['offline'] = bench_offline(3 if q else 5, 200 if q else 1000)
        if 'messages' not in skip:
            out['messages'] = bench_messages(2000 if q else 20000)
        if 'live' not in skip:
            out['live'] = bench_live(q, args.live_seconds or (3.0 if q else 10.0))
        if 'recording' not in skip:
            out['recording'] = bench_recording(args.live_seconds or (3.0 if q else 10.0))
        if 'install' not in skip:
            out['install'] = bench_install()
    except LawError as err:
        print(f'bench: {err}', file=sys.stderr)
        return 2
    if args.json:
        with open(args.json, 'w') as f:
            json.dump(out, f, indent=1, default=str)
    return 0


if __name__ == '__main__':
    sys.exit(main())
