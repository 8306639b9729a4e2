"""Offline closed loop: the law against a kinematic plant, the paper's cases, metrics, CLI.

``python -m adaptive_tracker.sim.simulate`` (or the ``simulate`` executable) prints
one table of the paper's cases: circle and cardioid x adaptation on/off x
repeatability on/off, at a chosen rate.  ``--plot DIR`` writes the figures of
Figs. 3-5 (needs matplotlib).
"""

import argparse
import collections
from dataclasses import dataclass, field, replace
import math
import random
import sys
from typing import Dict, List, Optional, Sequence

from adaptive_tracker.core import params
from adaptive_tracker.core.fusion import frame_matrix, rotation_angle
from adaptive_tracker.core.kinematics import ArmModel, PlanarArm
from adaptive_tracker.core.law import AdaptiveLaw, LawConfig, LawError, Status
from adaptive_tracker.core.paths import make_path, ramp_peak_acceleration
from adaptive_tracker.core.plant import plant_step, servo_step, servo_time_constant
from adaptive_tracker.core.sensor import PRESETS, resolve, Sensor, SensorFrame, SensorSpec
from adaptive_tracker.core.stall import StallMonitor, Verdict
from adaptive_tracker.sim import plots, scenario
from adaptive_tracker.sim.continuous import ContinuousLaw, simulate_euler_held
from adaptive_tracker.sim.progress import Progress
from adaptive_tracker.sim.tool_orientation import orientation_metrics, UrdfOrientation


@dataclass
class Faults:
    """Measurement faults: noise (rad, m), delay (s), dropout probability, seed."""

    noise_joint_std: float = 0.0
    noise_ee_std: float = 0.0
    delay: float = 0.0
    dropout: float = 0.0
    seed: int = 0


@dataclass
class Trace:
    """Per-tick record of a run."""

    t: List[float] = field(default_factory=list)
    s: List[float] = field(default_factory=list)
    e: List[tuple] = field(default_factory=list)
    q: List[list] = field(default_factory=list)
    u: List[tuple] = field(default_factory=list)
    a_hat: List[tuple] = field(default_factory=list)
    dx_hat: List[tuple] = field(default_factory=list)
    V: List[float] = field(default_factory=list)
    K: List[float] = field(default_factory=list)
    outliers: int = 0             # samples the law's tip filter dropped
    sensor_outliers: int = 0      # wrong detections the sensor made
    calibration: object = None    # the tip filter's Calibration at the end (core/fusion.py)
    q_d: List[tuple] = field(default_factory=list)   # task pose: R_d as (x, y, z, w)
    limit_ticks: int = 0          # ticks on which the joint-limit stage acted
    sigma_min: float = math.inf   # the smallest sigma_min of the law's Jacobian (stacked: pose)
    saturated_ticks: int = 0      # commands scaled to max_joint_velocity
    home: List[tuple] = field(default_factory=list)  # Eq. (23)'s home the law returns to


def run(path_name: str = 'circle', *, adapt: bool = True, repeat: bool = True,
        rate_hz: float = 1000.0, smooth_start: bool = False, periods: int = 3,
        config: Optional[LawConfig] = None, model: Optional[ArmModel] = None,
        a_true: Sequence[float] = params.PAPER_A_TRUE,
        a_nominal: Sequence[float] = params.PAPER_A_NOMINAL,
        q_ini: Sequence[float] = params.PAPER_Q_INI, faults: Optional[Faults] = None,
        jitter: float = 0.0, path=None, compensate: bool = True,
        stall: Optional[tuple] = None, clock_jump: Optional[tuple] = None,
        plant_timeout: Optional[float] = None,
        arm_command_timeout: Optional[float] = None,
        plant_model: Optional[ArmModel] = None,
        law_options: Optional[Dict] = None, servo_hz: float = 0.0,
        law_class=AdaptiveLaw, physics=None,
        sensor: Optional[SensorSpec] = None,
        sensor_frame: Optional[SensorFrame] = None) -> Trace:
    """Simulate the closed loop until the path time reaches ``periods`` T; return the trace.

    The plant integrates each command exactly over the actual period; ``jitter``
    draws each period uniformly from [1 - jitter, 1 + jitter] / rate_hz.
    Measurements carry their time; ``compensate=False`` hides it from the law.
    Timing faults: ``stall=(t0, extra)`` makes the first tick after t0 come
    ``extra`` seconds late; the plant keeps the held command meanwhile, for at most
    ``plant_timeout`` seconds if that is given (as the plant node's ``command_timeout``:
    then it stands still, and its measured velocity is zero).
    ``clock_jump=(t0, delta)`` shifts the law's clock by ``delta`` (negative: back)
    from t0 on, as a reset of ``use_sim_time`` would. ``arm_command_timeout`` judges late
    ticks with a :class:`~adaptive_tracker.core.stall.StallMonitor`, as the controller
    node does (None: the law alone). ``plant_model`` is the true arm's chain (default
    ``model``), with parameters ``a_true``; ``law_options`` are keywords of the law
    (``held_params``, ``idle_joints``, ``a_upper_extra``: a robot's structure and tool).
    ``servo_hz`` > 0 puts a first-order joint velocity loop
    of that bandwidth between command and arm (q_ddot = 2 pi f (u - q_dot), stepped exactly by
    :func:`~adaptive_tracker.core.plant.servo_step`); the law then measures the arm's own
    q_dot. 0: the kinematic plant q_dot = u.  ``law_class``: AdaptiveLaw or a subclass.
    ``physics``: a plant object in place of the kinematic one
    (:class:`~adaptive_tracker.core.physics.PhysicsArm`, or anything with ``q``, ``qdot``,
    ``x`` and ``advance(u, dt)``), whose measured velocity the law is given; ``a_true`` is
    then only the reference of the metrics.
    ``sensor``: the tip position comes from a task-space sensor of that rate, latency, noise
    and outliers (:class:`~adaptive_tracker.core.sensor.Sensor`, the plants' own), the joints
    every tick; the law gets the newest released sample with the joints of its instant, as
    the controller node does. Until the first sample is out the arm stands and the law waits.
    The trace's error is always the true one: the true tip against x_d.
    ``sensor_frame``: the sensor's stamp error and frame (core/sensor.SensorFrame): its
    samples are in that frame, stamped off by that much, and the law gets the joints (and
    their velocity) of the stamp's instant, interpolated, as the controller does; the error
    is then the true tip in the sensor frame against the path, which is given there.
    """
    model = model or PlanarArm(len(a_true))
    path = path or make_path(path_name)
    cfg = config or LawConfig.paper()
    cfg = LawConfig(**{**cfg.__dict__, 'adaptation': adapt, 'repeatability': repeat,
                       'smooth_start': smooth_start})
    law = law_class(model, path, a_nominal, q_ini, cfg, rate_hz, **(law_options or {}))
    plant = plant_model or model
    f = faults or Faults()
    rng = random.Random(f.seed)
    h = 1.0 / rate_hz
    servo_t = servo_time_constant(servo_hz)
    q, u, t = list(q_ini), [0.0] * model.n, 0.0
    applied = u                                    # the velocity the plant moves with
    monitor = None if arm_command_timeout is None else StallMonitor(
        arm_command_timeout, h, AdaptiveLaw.MAX_GAP)
    tr = Trace()
    delayed = []                                   # (time, q, u, x) measurements in flight
    end = periods * path.period
    meas = None
    frame = sensor_frame or SensorFrame()
    if sensor is None and not frame.exact:
        sensor = SensorSpec()
    camera = None if sensor is None else Sensor(sensor, random.Random(f.seed + 1), frame)
    sample = None                                  # the newest released (stamp, x, q, q_dot)
    joints = collections.deque()                   # (t, q, q_dot) of the last second
    while True:
        if physics is not None:
            q, applied, x = list(physics.q), list(physics.qdot), physics.x
        else:
            x = plant.fk(q, a_true)
        if camera is not None:
            camera.push(t, x)
            joints.append((t, list(q), list(applied)))
            while joints[0][0] < t - 1.0:
                joints.popleft()
            for stamp, xs, _, _ in camera.due(t):
                sample = (stamp, xs, *_joints_at(joints, stamp))
            if sample is None:                     # nothing measured yet: the arm waits
                t += h
                continue
            qm = list(q)
            if f.noise_joint_std:
                qm = [v + rng.gauss(0.0, f.noise_joint_std) for v in qm]
            res = law.step(t, qm, list(applied), sample[1], t_q=t, t_x=sample[0],
                           q_x=sample[2], qdot_x=sample[3],
                           joints_at=lambda ts: _joints_at(joints, ts))
        else:
            delayed.append((t, list(q), list(applied), x))
            while len(delayed) > 1 and delayed[1][0] <= t - f.delay + 1e-12:
                delayed.pop(0)
            if f.dropout == 0.0 or rng.random() >= f.dropout or meas is None:
                tm, qm, um, xm = delayed[0]
                if f.noise_joint_std:
                    qm = [v + rng.gauss(0.0, f.noise_joint_std) for v in qm]
                if f.noise_ee_std:
                    xm = tuple(v + rng.gauss(0.0, f.noise_ee_std) for v in xm)
                meas = (qm, um, xm, tm)
            qm, um, xm, tm = meas
            off = clock_jump[1] if clock_jump and t >= clock_jump[0] else 0.0
            if monitor and law.status is Status.TRACKING and monitor.late(t) and \
                    monitor.judge(t, tm, um) is Verdict.STOPPED:
                law.hold()        # offline every tick has a measurement: WAIT steps anyway
            if compensate:
                res = law.step(t + off, qm, um, xm, t_q=tm + off, t_x=tm + off)
            else:
                res = law.step(t + off, qm, um, xm)
        if monitor:
            monitor.sent(t, res.qdot_cmd)
        xd = res.x_d
        tr.t.append(t)
        tr.s.append(res.path_time)
        # both in the sensor's frame, where the path is given: res.x_d is M^T p, the path in
        # the base axes of the law's estimate M, and an exact frame's estimated 0.85 deg off
        # read as 20 mm of error (the Panda's eight, 1 kHz, both estimated)
        if not frame.exact:
            x = frame.apply(x)
        if hasattr(law.path, 'sensor_position'):
            xd = law.path.sensor_position(res.path_time)
        tr.e.append(tuple(xi - xdi for xi, xdi in zip(x, xd)))   # true error, not measured
        tr.q.append(list(q))
        tr.u.append(res.qdot_cmd)
        tr.a_hat.append(res.a_hat)
        tr.dx_hat.append(res.dx_hat)
        tr.V.append(law.lyapunov(res.e, res.dx_hat, a_true))
        tr.K.append(res.K)
        tr.q_d.append(res.q_d)
        home = getattr(law, 'home', None)     # (the numpy oracle of sim/reference.py has none)
        if home is not None:
            tr.home.append(home)
        if law.limit_code:
            tr.limit_ticks += 1
        tr.sigma_min = min(tr.sigma_min, res.sigma_min)
        tr.saturated_ticks += bool(res.saturated)
        if res.path_time >= end - 1e-9 or t > 3.0 * end:
            break
        u = list(res.qdot_cmd)
        dt = h * (1.0 + jitter * (2.0 * rng.random() - 1.0)) if jitter else h
        if stall and t < stall[0] <= t + dt:
            dt += stall[1]
        lapse = plant_timeout is not None and dt > plant_timeout
        if physics is not None:
            physics.advance(u, plant_timeout if lapse else dt)
            if lapse:
                physics.advance([0.0] * model.n, dt - plant_timeout)
        elif servo_t > 0.0:
            q, applied = servo_step(q, applied, u, plant_timeout if lapse else dt, servo_t)
            if lapse:
                q, applied = servo_step(q, applied, [0.0] * model.n, dt - plant_timeout,
                                        servo_t)
        else:
            q = plant_step(q, u, plant_timeout if lapse else dt)
            applied = [0.0] * model.n if lapse else u
        t += dt
    tr.outliers = law.n_outliers
    tr.sensor_outliers = 0 if camera is None else camera.n_outliers
    tr.calibration = law.fusion.calibration() if law.fusion.primed else None
    return tr


def calibration_errors(tr: Trace, frame: Optional[SensorFrame], m: int) -> Dict[str, object]:
    """Return the JSON keys of issue 25.

    The stamp error's estimate (ms) and the angle between the estimated and the true
    rotation of the sensor frame (deg); None before a sample.
    """
    cal = tr.calibration
    if cal is None:
        return {'stamp_error_estimate_ms': None, 'sensor_frame_error_deg': None}
    truth = frame_matrix(m, (frame or SensorFrame()).rpy)
    return {'stamp_error_estimate_ms': cal.stamp_error * 1e3,
            'sensor_frame_error_deg': math.degrees(rotation_angle(cal.rotation, truth)),
            'sensor_calibration_learnt': list(cal.learnt)}


def _joints_at(joints, ts):
    """Return (q, q_dot) at ``ts`` from the (t, q, q_dot) history.

    Linear between two entries; past the newest, the newest (a stamp from the future).
    """
    if ts >= joints[-1][0]:
        return joints[-1][1], joints[-1][2]
    if ts <= joints[0][0]:
        return joints[0][1], joints[0][2]
    lo, hi = 0, len(joints) - 1
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if joints[mid][0] <= ts:
            lo = mid
        else:
            hi = mid
    (t0, q0, v0), (t1, q1, _) = joints[lo], joints[hi]
    w = (ts - t0) / (t1 - t0) if t1 > t0 else 0.0
    return [a + w * (b - a) for a, b in zip(q0, q1)], v0


def metrics(tr: Trace, period: float, q_ini: Sequence[float], a_true: Sequence[float]) -> Dict:
    """Max |e_x|, |e_y|, |e| (whole run, after the first period), RMS |e|, |q(NT) - q_ini|."""
    en = [math.hypot(*e) for e in tr.e]
    after = [v for v, s in zip(en, tr.s) if s >= period - 1e-9]
    n_end = max(int(round(tr.s[-1] / period)), 1)
    last = [v for v, s in zip(en, tr.s) if s >= (n_end - 1) * period - 1e-9] or [math.nan]
    q_err, q_home = [], []
    for n in range(1, int(round(tr.s[-1] / period + 1e-6)) + 1):
        k = next(i for i, s in enumerate(tr.s) if s >= n * period - 1e-9)
        # q is linear within a period (held command): interpolate to s = NT exactly
        w = 0.0 if k == 0 else (n * period - tr.s[k - 1]) / (tr.s[k] - tr.s[k - 1])
        q_nt = [a + w * (b - a) for a, b in zip(tr.q[k - 1], tr.q[k])]
        q_err.append(math.dist(q_nt, q_ini))
        if tr.home:          # against the home the law had then (task pose: moved by a turn)
            q_home.append(math.dist(q_nt, tr.home[k - 1]))
    a = tr.a_hat[-1]
    return {
        'max_ex': max(abs(e[0]) for e in tr.e), 'max_ey': max(abs(e[1]) for e in tr.e),
        'max_e': max(en), 'max_e_after': max(after) if after else float('nan'),
        'rms_e': math.sqrt(sum(v * v for v in en) / len(en)), 'q_err_NT': q_err,
        'q_err_home_NT': q_home,
        'max_e_last': max(last), 'rms_e_last': math.sqrt(sum(v * v for v in last) / len(last)),
        'a_hat': tuple(a), 'a_err': math.dist(a, a_true),
        'max_qdot': max(max(abs(v) for v in u) for u in tr.u),
    }


def smooth_start_acceleration(path_name: str = 'circle', **kw) -> float:
    """Return the peak joint acceleration a smooth start may give anywhere on the path, rad/s^2.

    A smooth start at path point s0 commands q_dot = u(s) s' with s(tau) from
    :func:`~adaptive_tracker.core.paths.ramp`, so q_ddot = u(s) s'' + (du/ds) s'^2 with
    s' <= 1 and s'' <= pi / (2 D): at most max|u| pi / (2 D) + max|du/ds|. u(s) is taken
    from one period of this setup at full path speed (``kw`` as for :func:`run`, smooth
    start on), so the bound covers a start at any s0 and includes the feedback and the
    null-space motion of ordinary tracking. A command that changes by more than this
    acceleration times the time between two commands is a lurch, not a smooth start.
    """
    path = kw.pop('path', None) or make_path(path_name)
    cfg = kw.pop('config', None) or LawConfig()
    rate_hz = kw.pop('rate_hz', 1000.0)
    D = cfg.smooth_start_duration
    periods = int(math.ceil((0.5 * D + path.period) / path.period)) + 1
    tr = run(path_name, path=path, config=cfg, rate_hz=rate_hz, smooth_start=True,
             periods=periods, **kw)
    full = [(s, u) for s, u in zip(tr.s, tr.u) if s >= 0.5 * D]    # the ramp is over
    u_peak = max(max(map(abs, u)) for _, u in full)
    du_ds = max(max(abs(a - b) for a, b in zip(u1, u0)) / (s1 - s0)
                for (s0, u0), (s1, u1) in zip(full, full[1:]))
    return u_peak * ramp_peak_acceleration(D) + du_ds


def run_case(path_name: str = 'circle', **kw) -> Dict:
    """Run one case and return its metrics (keys as in ``metrics``)."""
    path = kw.pop('path', None) or make_path(path_name)
    a_true = kw.get('a_true', params.PAPER_A_TRUE)
    q_ini = kw.get('q_ini', params.PAPER_Q_INI)
    tr = run(path_name, path=path, **kw)
    return metrics(tr, path.period, q_ini, a_true)


CASES = [(p, a, r) for p in ('circle', 'cardioid') for a in (False, True) for r in (False, True)]


def format_table(rows) -> str:
    """Render [(label, metrics)] as the fixed-width table the CLI prints."""
    head = (f'{"case":30} {"max|ex|":>8} {"max|ey|":>8} {"max|e|":>8} {"after T":>8} '
            f'{"RMS|e|":>8} {"|q(T)-qi|":>9} {"|q(2T)-qi|":>10} {"|q(3T)-qi|":>10} '
            f'{"|a^-a|":>8}  a_hat')
    lines = [head, '  (errors in mm, joint errors in rad, lengths in m)']
    for label, m in rows:
        qe = (list(m['q_err_NT']) + [float('nan')] * 3)[:3]
        lines.append(
            f'{label:30} {m["max_ex"] * 1e3:8.4f} {m["max_ey"] * 1e3:8.4f} '
            f'{m["max_e"] * 1e3:8.4f} {m["max_e_after"] * 1e3:8.4f} {m["rms_e"] * 1e3:8.4f} '
            f'{qe[0]:9.2e} {qe[1]:10.2e} {qe[2]:10.2e} {m["a_err"]:8.5f}  '
            + '[' + ', '.join(f'{v:.5f}' for v in m['a_hat']) + ']')
    return '\n'.join(lines)


REPORT_CASES = 30   # simulations report() runs: 8 rates, 4 smooth starts, 8 Euler, 10 faults


def report(progress: Optional[Progress] = None) -> str:
    """Return the extra tables of docs/results.md: rates, smooth start, Euler, faults.

    ``progress`` (REPORT_CASES steps) is told about each simulation as it starts.
    """
    step = progress.step if progress else (lambda what: None)
    lines = ['Rate sweep (adaptation and repeatability on, smooth start off; mm, rad)',
             f'{"path":9} {"rate Hz":>8} {"max|e|":>8} {"after T":>8} {"max|q(NT)-qi|":>14}']
    for p in ('circle', 'cardioid'):
        for rate in (100.0, 250.0, 500.0, 1000.0):
            step(f'{p} at {rate:g} Hz')
            m = run_case(p, rate_hz=rate)
            lines.append(f'{p:9} {rate:8g} {m["max_e"] * 1e3:8.4f} '
                         f'{m["max_e_after"] * 1e3:8.4f} {max(m["q_err_NT"]):14.2e}')
    lines += ['', 'Smooth start at 1 kHz: whole-run peak |e| (mm) without -> with',
              f'{"path":9} {"paper":>8} {"smooth":>8} {"after T paper":>14} {"smooth":>8}']
    for p in ('circle', 'cardioid'):
        step(f'{p}, paper start')
        a = run_case(p)
        step(f'{p}, smooth start')
        b = run_case(p, smooth_start=True)
        lines.append(f'{p:9} {a["max_e"] * 1e3:8.4f} {b["max_e"] * 1e3:8.4f} '
                     f'{a["max_e_after"] * 1e3:14.4f} {b["max_e_after"] * 1e3:8.4f}')
    lines += ['', 'Naive discretisation: forward Euler of (26b), (26d), command held '
              '(repeatability off)', f'{"path":9} {"rate Hz":>8}  result']
    for p in ('circle', 'cardioid'):
        for rate in (250.0, 500.0, 1000.0, 2000.0):
            step(f'{p}, forward Euler at {rate:g} Hz')
            law = ContinuousLaw(make_path(p), params.PAPER_A_TRUE, params.PAPER_A_NOMINAL,
                                params.PAPER_Q_INI, LawConfig.paper(repeatability=False))
            t, e = simulate_euler_held(law, 3 * law.path.period, rate)
            en = [math.hypot(*v) for v in e]
            done = t[-1] >= 3 * law.path.period - 1e-9
            lines.append(f'{p:9} {rate:8g}  ' + (
                f'stable, max|e| {max(en) * 1e3:.4f} mm' if done
                else f'diverged at t = {t[-1]:.3f} s'))
    lines += ['', 'Measurement faults at 1 kHz, smooth start on: 0.1 mm / 0.1 mrad noise, '
              '5 ms delay, 10 % dropped', f'{"path":9} {"faults":28} {"max|e|":>8} '
              f'{"after T":>8} {"RMS|e|":>8}']
    for p in ('circle', 'cardioid'):
        for label, f in (('none', Faults()),
                         ('noise', Faults(noise_joint_std=1e-4, noise_ee_std=1e-4)),
                         ('delay 5 ms', Faults(delay=5e-3)), ('dropout 10 %', Faults(dropout=0.1)),
                         ('all three', Faults(1e-4, 1e-4, 5e-3, 0.1))):
            step(f'{p}, faults: {label}')
            m = run_case(p, smooth_start=True, faults=f, config=LawConfig())
            lines.append(f'{p:9} {label:28} {m["max_e"] * 1e3:8.4f} '
                         f'{m["max_e_after"] * 1e3:8.4f} {m["rms_e"] * 1e3:8.4f}')
    return '\n'.join(lines)


SERVO_HZ = (0.0, 200.0, 100.0, 50.0, 20.0, 10.0)   # the sweep's loop bandwidths; 0: ideal
SERVO_LAWS = ('known', 'unknown', 'today')


def servo_law(kind: str, servo_hz: float, **changes) -> LawConfig:
    """Return the paper's law for a servo of ``servo_hz``, of kind ``kind``.

    'known': actuator_time_constant = 1 / (2 pi f); 'unknown': 0, estimated online; 'today':
    0 and no estimate (the law before issue 17).
    """
    if kind not in SERVO_LAWS:
        raise ValueError(f'law kind must be one of {", ".join(SERVO_LAWS)}, got {kind!r}')
    T = servo_time_constant(servo_hz) if kind == 'known' else 0.0
    return LawConfig.paper(**{'actuator_time_constant': T,
                              'estimate_actuator_lag': kind == 'unknown', **changes})


def period_peaks(tr: Trace, period: float) -> List[float]:
    """Return max |e| (m) in each period of path time: [0, T), [T, 2T), ..."""
    peaks: List[float] = []
    for s, e in zip(tr.s, tr.e):
        k = min(int(s / period + 1e-9), max(int(round(tr.s[-1] / period)) - 1, 0))
        while len(peaks) <= k:
            peaks.append(0.0)
        peaks[k] = max(peaks[k], math.hypot(*e))
    return peaks


def servo_case(path_name: str, servo_hz: float, kind: str, rate_hz: float = 500.0,
               periods: int = 3, **kw) -> Dict:
    """Run one case against the servo plant; ``kw`` as for :func:`run`.

    Returns {'peaks': max |e| in each period (m), 'a_err': |a_hat - a| at the end (m),
    'finite': False if the law faulted}.
    """
    path = kw.pop('path', None) or make_path(path_name)
    a_true = kw.get('a_true', params.PAPER_A_TRUE)
    cfg = servo_law(kind, servo_hz, **kw.pop('changes', {}))
    try:
        tr = run(path_name, path=path, rate_hz=rate_hz, periods=periods, config=cfg,
                 servo_hz=servo_hz, **kw)
    except LawError:
        return {'peaks': [float('inf')] * periods, 'a_err': float('inf'), 'finite': False}
    return {'peaks': period_peaks(tr, path.period), 'a_err': math.dist(tr.a_hat[-1], a_true),
            'finite': True}


class _ModifiedLaw(AdaptiveLaw):
    """The law with a textbook robust modification of Eq. (26d), for the comparison only.

    ``sigma`` (1/s): sigma-modification, d a_hat/dt gets - sigma (a_hat - a_nominal);
    ``dead_zone`` (m): no update while the measured |e| is below it.  Applied around the
    compiled step: a_hat after each step is leaked, or put back inside the dead zone.
    """

    sigma = 0.0
    dead_zone = 0.0

    def step(self, t, q, qdot, x, t_q=None, t_x=None):
        before = self._a_hat.copy()
        res = super().step(t, q, qdot, x, t_q=t_q, t_x=t_x)
        if self.dead_zone and math.hypot(*res.e) < self.dead_zone:
            self._a_hat[:] = before
        elif self.sigma:
            self._a_hat -= self.sigma * self.h * (self._a_hat - self.a_nominal)
        return res._replace(a_hat=tuple(self._a_hat.tolist()))


#: The unknown-lag alternatives of docs/results.md: (label, servo_law kind, LawConfig
#: changes, sigma 1/s, dead zone m).  The dead zone is 3 x the 0.1 mm pose noise of the
#: fault runs.
SERVO_ALTERNATIVES = (
    ('no lag model (today)', 'today', {}, 0.0, 0.0),
    ('Gamma = 30', 'today', {'gamma': 30.0}, 0.0, 0.0),
    ('Gamma = 100', 'today', {'gamma': 100.0}, 0.0, 0.0),
    ('sigma-mod. 0.1 /s', 'today', {}, 0.1, 0.0),
    ('sigma-mod. 1 /s', 'today', {}, 1.0, 0.0),
    ('dead zone 0.3 mm', 'today', {}, 0.0, 3e-4),
    ('online estimate of T', 'unknown', {}, 0.0, 0.0),
)


def servo_alternatives(rate_hz: float = 500.0, periods: int = 8,
                       progress: Optional[Progress] = None) -> str:
    """Return the table of the unknown-lag remedies: max |e| in the 3rd and last period."""
    step = progress.step if progress else (lambda what: None)
    lines = [f'Unknown lag (actuator_time_constant 0): max |e| in period 3 / period {periods} '
             '(mm), |a_hat - a| at the end (mm)',
             f'{"remedy":22} {"path":9} ' + ' '.join(f'{f"{f:g} Hz":>24}' for f in (50, 20))]
    for label, kind, changes, sigma, zone in SERVO_ALTERNATIVES:
        for p in ('circle', 'cardioid'):
            cells = []
            for f in (50.0, 20.0):
                step(f'{label}, {p}, {f:g} Hz')
                _ModifiedLaw.sigma, _ModifiedLaw.dead_zone = sigma, zone
                law_class = _ModifiedLaw if sigma or zone else AdaptiveLaw
                m = servo_case(p, f, kind, rate_hz, periods, changes=changes,
                               law_class=law_class)
                pk = m['peaks']
                cells.append(f'{pk[2] * 1e3:7.4f} / {pk[-1] * 1e3:7.4f} / {m["a_err"] * 1e3:6.1f}'
                             if m['finite'] else f'{"diverged":>24}')
            lines.append(f'{label:22} {p:9} ' + ' '.join(cells))
    return '\n'.join(lines)


def servo_sweep(rate_hz: float = 500.0, progress: Optional[Progress] = None) -> str:
    """Return the servo table of docs/results.md, circle and cardioid.

    Max |e| in the 3rd period and |a_hat - a| at 3T against the servo's bandwidth, for the
    three laws of :func:`servo_law`.
    """
    step = progress.step if progress else (lambda what: None)
    lines = [f'Servo sweep: paper setup, {rate_hz:g} Hz, smooth start off; max |e| in the 3rd '
             'period (mm) / |a_hat - a| at 3T (mm)',
             f'{"path":9} {"servo Hz":>8} ' + ' '.join(f'{k + " lag":>17}' for k in
                                                        ('known', 'unknown'))
             + ' ' + "today's law".rjust(17)]
    for p in ('circle', 'cardioid'):
        for f in SERVO_HZ:
            cells = []
            for kind in SERVO_LAWS:
                step(f'{p}, servo {f:g} Hz, {kind}')
                m = servo_case(p, f, kind, rate_hz)
                cells.append(f'{m["peaks"][2] * 1e3:8.4f} / {m["a_err"] * 1e3:6.2f}'
                             if m['finite'] else f'{"diverged":>17}')
            lines.append(f'{p:9} {"ideal" if f == 0 else f"{f:g}":>8} ' + ' '.join(cells))
    return '\n'.join(lines)


def make_plant(args, model: Optional[ArmModel] = None,
               a_true: Sequence[float] = params.PAPER_A_TRUE,
               q_ini: Sequence[float] = params.PAPER_Q_INI):
    """Return the plant ``--plant`` asks for: None (kinematic) or a new PhysicsArm."""
    if args.plant != 'mujoco':
        return None
    from adaptive_tracker.core.physics import (
        DEFAULT_TIMESTEP,
        DEFAULT_VELOCITY_LOOP_HZ,
        PhysicsArm,
    )

    f = args.velocity_loop_hz or DEFAULT_VELOCITY_LOOP_HZ
    return PhysicsArm(model or PlanarArm(len(a_true)), a_true, q_ini, velocity_loop_hz=f,
                      timestep=args.physics_timestep or DEFAULT_TIMESTEP)


def sensor_label(args) -> str:
    """Return what the heading adds about the sensor: '' for the ideal one."""
    spec = args.sensor_spec
    if spec is None:
        return ''
    return (f'; sensor {args.sensor or "ideal"} {spec.rate_hz:g} Hz, {spec.latency * 1e3:g} ms, '
            f'sigma {spec.noise_std * 1e3:g} mm, outliers {spec.outlier_rate:g}; fusion '
            + ('off' if args.no_fusion else 'on'))


def plant_label(args) -> str:
    """Describe the plant of ``args`` for the table's title."""
    if args.plant != 'mujoco':
        return 'kinematic plant'
    from adaptive_tracker.core.physics import DEFAULT_TIMESTEP, DEFAULT_VELOCITY_LOOP_HZ

    return (f'MuJoCo plant, velocity loop '
            f'{args.velocity_loop_hz or DEFAULT_VELOCITY_LOOP_HZ:g} Hz, timestep '
            f'{(args.physics_timestep or DEFAULT_TIMESTEP) * 1e3:g} ms')


def main(argv=None) -> int:
    """Command line: the table of the paper's cases, optionally the figures; or a scenario."""
    ap = argparse.ArgumentParser(prog='simulate', description=__doc__.split('\n')[0])
    ap.add_argument('--rate', type=float, default=None,
                    help='controller rate, Hz (default 1000; with --robot: 100, 250, 500 '
                    'and 1000; 500 with --servo-sweep)')
    ap.add_argument('--periods', type=int, default=3)
    ap.add_argument('--smooth-start', action='store_true',
                    help='ramp the path time from zero speed (default off: the paper)')
    ap.add_argument('--path', choices=('circle', 'cardioid', 'eight', 'figure_eight', 'both'),
                    default='both', help='with --robot: circle or eight (both: the two)')
    ap.add_argument('--robot', choices=('panda', 'ur5', 'all'),
                    help="issue 7's scenario on config/<robot>_<circle|eight>.yaml, with and "
                    'without adaptation, instead of the paper')
    ap.add_argument('--json', action='store_true',
                    help='with --robot: one JSON object per case instead of the table')
    ap.add_argument('--timing', action='store_true',
                    help='with --robot: also time the law step of each robot and rate (us)')
    ap.add_argument('--plot', metavar='DIR', help='write PNG figures like Figs. 3-5')
    ap.add_argument('--report', action='store_true',
                    help='print the extra tables of docs/results.md instead')
    ap.add_argument('--servo-hz', type=float, default=0.0, metavar='F',
                    help="first-order joint velocity loop of bandwidth F Hz between command "
                    "and arm (default 0: none); the law's actuator_time_constant stays 0 "
                    'unless --known-lag')
    ap.add_argument('--known-lag', action='store_true',
                    help='tell the law the servo: actuator_time_constant = 1 / (2 pi F), F of '
                    '--servo-hz or, with --plant mujoco, of --velocity-loop-hz')
    ap.add_argument('--servo-sweep', action='store_true',
                    help='print the table of error against servo bandwidth instead (--rate, '
                    'default here 500 Hz)')
    ap.add_argument('--plant', choices=('kinematic', 'mujoco'), default='kinematic',
                    help="kinematic: q_dot = u (the law's assumption); mujoco: the physics "
                    'plant, inertia and a joint velocity servo (core/physics.py)')
    ap.add_argument('--velocity-loop-hz', type=float, default=None, metavar='F',
                    help="bandwidth of the mujoco plant's joint velocity loop (default "
                    'core.physics.DEFAULT_VELOCITY_LOOP_HZ)')
    ap.add_argument('--physics-timestep', type=float, default=None, metavar='S',
                    help='MuJoCo timestep, s (default core.physics.DEFAULT_TIMESTEP, the '
                    "physics plant's physics_timestep); its semi-implicit Euler error is first "
                    'order in it (docs/results.md)')
    ap.add_argument('--sensor', choices=tuple(PRESETS), default=None,
                    help='the tip position from a task-space sensor of this class '
                    '(core/sensor.py; default: ideal, every tick); the flags below change it')
    ap.add_argument('--sensor-rate', type=float, default=None, metavar='HZ',
                    help='sensor rate (0: every tick)')
    ap.add_argument('--sensor-latency', type=float, default=None, metavar='S',
                    help='seconds from a sample to its use')
    ap.add_argument('--sensor-noise', type=float, default=None, metavar='M',
                    help="noise sigma per axis, m (the law's sensor_noise stays 0: estimated)")
    ap.add_argument('--sensor-outliers', type=float, default=None, metavar='F',
                    help='fraction of samples replaced by a wrong detection 1.5-4.5 cm away')
    ap.add_argument('--sensor-stamp-error', type=float, default=0.0, metavar='S',
                    help="the sensor's stamps are the true sampling instant plus this (s)")
    ap.add_argument('--sensor-frame-rpy', type=float, nargs=3, default=(0.0, 0.0, 0.0),
                    metavar=('R', 'P', 'Y'), help="the sensor frame's rotation in the base, "
                    'rad (URDF rpy; planar: yaw only); ee_pose and the path are in it')
    ap.add_argument('--sensor-frame-xyz', type=float, nargs='+', default=None, metavar='X',
                    help="the sensor frame's origin in the base, m (2 or 3 entries)")
    params.add_estimate_flags(ap, 'with --robot: the law')
    ap.add_argument('--task', choices=('position', 'pose'), default=None,
                    help="with --robot: what the law tracks (task; default the file's, "
                    "position): pose adds the tool's orientation (docs/derivation.md, "
                    'section 14)')
    ap.add_argument('--orientation-reference', choices=('hold', 'fixed', 'path'),
                    default=None, help='with --task pose: the orientation to track '
                    '(orientation_reference; default hold)')
    ap.add_argument('--orientation-rpy', type=float, nargs=3, default=None,
                    metavar=('R', 'P', 'Y'), help='with --orientation-reference fixed: the '
                    'tool orientation, rad (URDF rpy, base frame)')
    ap.add_argument('--no-fusion', action='store_true',
                    help='the law on the raw samples (sensor_fusion false), for comparison')
    args = ap.parse_args(argv)
    try:
        args.sensor_spec = None
        over = {'rate_hz': args.sensor_rate, 'latency': args.sensor_latency,
                'noise_std': args.sensor_noise, 'outlier_rate': args.sensor_outliers}
        if args.sensor or any(v is not None for v in over.values()):
            args.sensor_spec = resolve(args.sensor or 'ideal', over)
        args.sensor_frame = SensorFrame(args.sensor_stamp_error,
                                        tuple(args.sensor_frame_xyz or (0.0, 0.0, 0.0)),
                                        tuple(args.sensor_frame_rpy))
        if not math.isfinite(args.sensor_stamp_error) or abs(args.sensor_stamp_error) > 0.5:
            raise ValueError('--sensor-stamp-error must be within +-0.5 s')
        args.calibration = params.estimate_flags(args)
    except ValueError as err:
        ap.error(str(err))
    for flag in ('velocity_loop_hz', 'physics_timestep'):
        if getattr(args, flag) is not None and args.plant != 'mujoco':
            ap.error(f'--{flag.replace("_", "-")} needs --plant mujoco')
    if args.plant == 'mujoco' and (args.servo_hz or args.servo_sweep):
        ap.error('--servo-hz and --servo-sweep model the servo without MuJoCo; with --plant '
                 'mujoco use --velocity-loop-hz')
    try:
        servo_t = servo_time_constant(args.servo_hz)
    except ValueError as err:
        ap.error(f'--servo-hz: {err}')
    if args.known_lag and not args.servo_hz:
        if args.plant != 'mujoco':
            ap.error('--known-lag needs --servo-hz F or --plant mujoco')
        from adaptive_tracker.core.physics import DEFAULT_VELOCITY_LOOP_HZ
        # the physics plant's servo is first order too: q_ddot = 2 pi f (u - q_dot)
        servo_t = servo_time_constant(args.velocity_loop_hz or DEFAULT_VELOCITY_LOOP_HZ)
    args.task_options = {}
    if args.task is not None:
        args.task_options['task'] = args.task
    if args.orientation_reference is not None or args.orientation_rpy is not None:
        if args.task != 'pose':
            ap.error('--orientation-reference and --orientation-rpy need --task pose')
        if args.orientation_reference is not None:
            args.task_options['orientation_reference'] = args.orientation_reference
        if args.orientation_rpy is not None:
            if not all(map(math.isfinite, args.orientation_rpy)):
                ap.error('--orientation-rpy must be finite')
            args.task_options['orientation_rpy'] = tuple(args.orientation_rpy)
    args.orientation_reference = args.orientation_reference or 'hold'
    if args.task == 'pose' and not args.robot:
        ap.error('--task pose needs a spatial arm: use it with --robot')
    if args.robot or args.json:
        if args.servo_hz or args.servo_sweep:
            ap.error('--servo-hz and --servo-sweep are for the paper setup, not --robot')
        return _scenario_main(ap, args)
    if args.path in ('eight', 'figure_eight'):
        ap.error('the paper has no figure eight: use it with --robot')
    if args.servo_sweep:
        rate = args.rate or 500.0
        progress = Progress(len(SERVO_HZ) * 2 * len(SERVO_LAWS)
                            + 4 * len(SERVO_ALTERNATIVES), 'servo sweep')
        try:
            text = servo_sweep(rate, progress) + '\n\n' + servo_alternatives(rate,
                                                                             progress=progress)
        finally:
            progress.close()
        print(text)
        return 0
    if args.report:
        progress = Progress(REPORT_CASES, 'report')
        try:
            text = report(progress)
        finally:
            progress.close()
        print(text)
        return 0
    args.rate = args.rate or 1000.0
    rows = []
    try:
        for p, a, r in CASES:
            if args.path not in ('both', p):
                continue
            m = run_case(p, adapt=a, repeat=r, rate_hz=args.rate, periods=args.periods,
                         smooth_start=args.smooth_start, servo_hz=args.servo_hz,
                         config=LawConfig.paper(actuator_time_constant=servo_t
                                                if args.known_lag else 0.0,
                                                sensor_fusion=not args.no_fusion),
                         physics=make_plant(args), sensor=args.sensor_spec)
            rows.append((f'{p} adapt={"on" if a else "off"} repeat={"on" if r else "off"}', m))
    except LawError as err:
        print(f'simulate: {err}', file=sys.stderr)
        return 2
    servo = '' if not args.servo_hz else f', servo {args.servo_hz:g} Hz (lag ' + (
        'known)' if args.known_lag else 'unknown)')
    if args.known_lag and not args.servo_hz:
        servo = f', the law told actuator_time_constant = {servo_t * 1e3:.3g} ms'
    print(f'Offline simulation, {args.rate:g} Hz, {args.periods} periods, smooth start '
          f'{"on" if args.smooth_start else "off"}, {plant_label(args)}{servo}'
          + sensor_label(args))
    print(format_table(rows))
    if args.plot:
        runs = {k: run(p, adapt=a, repeat=r, rate_hz=args.rate)
                for k, (p, a, r) in plots.FIGURE_RUNS.items()}
        for name in plots.write_figures(args.plot, runs, rate_hz=args.rate):
            print('wrote', name)
    return 0


# ------------------------------------------------------- issue 7's scenario (sim/scenario.py)
def scenario_trace(sc: scenario.Scenario, rate_hz: float, adaptation: bool = True,
                   periods: int = 3, physics=None, sensor: Optional[SensorSpec] = None,
                   fusion: bool = True, sensor_frame: Optional[SensorFrame] = None,
                   calibration: Optional[Dict] = None, task: Optional[Dict] = None):
    """Run one case; return (Trace, simulate.metrics of it): the live demo's offline column.

    ``physics``: a plant object (:func:`scenario_physics`) in place of the kinematic plant.
    ``task``: law settings over the file's (issue 28: task, orientation_reference,
    orientation_rpy).
    Raises ScenarioError, before anything runs, if the path needs too much joint speed.
    """
    why = sc.check_speeds(rate_hz)
    if why:
        raise scenario.ScenarioError(f'{sc.file.name}: path refused: {why}')
    r = sc.robot
    arm, theta = sc.truth
    path = sc.path()
    tr = run(path.name, path=path, model=r.arm, plant_model=arm, a_true=theta,
             a_nominal=r.nominal, q_ini=r.q_ini,
             config=replace(sc.config(adaptation), sensor_fusion=fusion,
                            **(calibration or {}), **(task or {})),
             adapt=adaptation, repeat=sc.controller['repeatability'], rate_hz=rate_hz,
             smooth_start=sc.controller['smooth_start'], periods=periods,
             law_options=sc.law_options(), physics=physics, sensor=sensor,
             sensor_frame=sensor_frame)
    return tr, metrics(tr, path.period, r.q_ini, theta)


def scenario_physics(sc: scenario.Scenario, velocity_loop_hz: float):
    """Return the scenario's truth in MuJoCo (the ``physics_plant`` node's arm)."""
    from adaptive_tracker.core.physics import physics_arm_of

    arm, theta = sc.truth
    return physics_arm_of(sc.robot, arm, theta, sc.robot.q_ini,
                          velocity_loop_hz=velocity_loop_hz)


def run_scenario(sc: scenario.Scenario, rate_hz: float, adaptation: bool = True,
                 periods: int = 3,
                 velocity_loop_hz: Optional[float] = None,
                 sensor: Optional[SensorSpec] = None,
                 fusion: bool = True, sensor_frame: Optional[SensorFrame] = None,
                 calibration: Optional[Dict] = None,
                 task: Optional[Dict] = None) -> Dict[str, object]:
    """Run one case; return the JSON record (errors in mm, q in rad, parameters in m).

    ``task``: law settings over the file's (task, orientation_reference, orientation_rpy);
    the tool's orientation is judged by an FK not the project's
    (sim/tool_orientation.py, its keys there), in mrad and deg.

    ``max_e_after_T_mm``: max |e| once the path time passed T; ``max_e_last_period_mm``: in
    the last period; ``peak_e_mm``: the whole run; ``q_return_rad``: |q(NT) - q_ini| at the
    end (N = periods), ``q_return_home_each_period_rad`` against Eq. (23)'s home the law had
    then (q_ini unless task pose moved it after a turn); ``theta_err_observable_m``: the
    Euclidean norm of theta_hat - theta over the observable parameters at the end
    (``theta_err_max_m`` their largest entry).
    ``velocity_loop_hz``: run the MuJoCo plant with that velocity loop (``plant`` and
    ``velocity_loop_hz`` in the record). Raises ScenarioError, before anything runs, if
    the path needs too much joint speed.
    """
    physics = None if velocity_loop_hz is None else scenario_physics(sc, velocity_loop_hz)
    tr, m = scenario_trace(sc, rate_hz, adaptation, periods, physics=physics, sensor=sensor,
                           fusion=fusion, sensor_frame=sensor_frame, calibration=calibration,
                           task=task)
    r = sc.robot
    cfg = replace(sc.config(adaptation), **(task or {}))
    theta = sc.truth[1]
    path = sc.path()
    T = path.period
    en = [math.sqrt(sum(v * v for v in e)) for e in tr.e]
    last = [v for v, s in zip(en, tr.s) if s >= (periods - 1) * T - 1e-9]
    obs = scenario.observable(r)
    a_hat = m['a_hat']
    errs = [a_hat[i] - theta[i] for i in obs]
    peak_speed = [max(abs(u[j]) for u in tr.u) for j in range(r.n)]
    # the command's largest change per second from one tick to the next (Eq. 27's step at
    # each period end shows here)
    peak_accel = max((max(abs(b - a) for a, b in zip(u0, u1)) / (t1 - t0)
                      for u0, u1, t0, t1 in zip(tr.u, tr.u[1:], tr.t, tr.t[1:]) if t1 > t0),
                     default=0.0)
    return {
        'robot': r.name, 'path': path.name, 'rate_hz': rate_hz, 'adaptation': adaptation,
        'plant': 'kinematic' if physics is None else 'mujoco',
        'velocity_loop_hz': velocity_loop_hz,
        'periods': periods, 'period_s': T,
        'max_e_after_T_mm': m['max_e_after'] * 1e3,
        'max_e_last_period_mm': max(last) * 1e3,
        'peak_e_mm': m['max_e'] * 1e3,
        'rms_e_mm': m['rms_e'] * 1e3,
        'rms_e_last_period_mm': math.sqrt(sum(v * v for v in last) / len(last)) * 1e3,
        'outliers_dropped': tr.outliers, 'outliers_made': tr.sensor_outliers,
        'sensor': None if sensor is None else sensor._asdict(), 'sensor_fusion': fusion,
        'q_return_rad': m['q_err_NT'][-1],
        'q_return_each_period_rad': list(m['q_err_NT']),
        'q_return_home_each_period_rad': list(m['q_err_home_NT']),
        'theta_err_observable_m': math.sqrt(sum(v * v for v in errs)),
        'theta_err_max_m': max(abs(v) for v in errs),
        'theta_hat': list(a_hat), 'theta_true': list(theta),
        'param_names': list(r.param_names),
        'unobservable': list(r.structure.unobservable),
        'peak_joint_speed_rad_s': peak_speed,
        'peak_command_acceleration_rad_s2': peak_accel,
        'joint_speed_limit_rad_s': sc.speed_limits(),
        'config': str(sc.file.name),
        'sensor_frame': None if sensor_frame is None else sensor_frame._asdict(),
        **calibration_errors(tr, sensor_frame, r.arm.m),
        'task': cfg.task,
        'orientation_reference': cfg.orientation_reference if cfg.task == 'pose' else None,
        'orientation_rpy': list(cfg.orientation_rpy) if cfg.task == 'pose' else None,
        'repeatability_term': bool(cfg.repeatability and (cfg.task != 'pose' or r.n > 6)),
        'joint_limit_ticks': tr.limit_ticks,
        'min_sigma_m': tr.sigma_min, 'saturated_ticks': tr.saturated_ticks,
        **orientation_metrics(UrdfOrientation.of_robot(r) if r.arm.m == 3 else None, tr.q,
                              tr.s, tr.q_d, T, periods),
    }


def scenario_rows(robots: Sequence[str], paths: Sequence[str], rates: Sequence[float],
                  adaptations=(True, False), periods: int = 3, files=None,
                  velocity_loop_hz: Optional[float] = None,
                  sensor: Optional[SensorSpec] = None, fusion: bool = True,
                  sensor_frame: Optional[SensorFrame] = None,
                  calibration: Optional[Dict] = None,
                  task: Optional[Dict] = None) -> List[Dict]:
    """Run every (robot, path, rate, adaptation) case; ``files`` overrides the config files.

    ``velocity_loop_hz``: on the MuJoCo plant with that velocity loop (None: kinematic).
    """
    rows = []
    for robot in robots:
        for p in paths:
            sc = scenario.Scenario.load(files[(robot, p)] if files else
                                     scenario.config_file(robot, p))
            for rate in rates:
                for adapt in adaptations:
                    rows.append(run_scenario(sc, rate, adapt, periods, velocity_loop_hz,
                                             sensor, fusion, sensor_frame, calibration,
                                             task))
    return rows


def step_times(sc: scenario.Scenario, rate_hz: float, periods: int = 1) -> Dict[str, float]:
    """Time ``AdaptiveLaw.step`` in the scenario's closed loop; return median and p99 in us.

    The loop of :func:`scenario_trace` (exact measurements, the plant integrated exactly),
    ``periods`` periods, ``time.perf_counter_ns`` around each step, priming excluded: what a
    controller tick costs in the law for this robot (docs/performance.md).
    """
    import statistics
    import time

    r = sc.robot
    arm, theta = sc.truth
    path = sc.path()
    law = AdaptiveLaw(r.arm, path, r.nominal, r.q_ini, sc.config(), rate_hz,
                      **sc.law_options())
    h = 1.0 / rate_hz
    q, u, t, times = list(r.q_ini), [0.0] * r.n, 0.0, []
    pc = time.perf_counter_ns
    while t < periods * path.period:
        x = arm.fk(q, theta)
        t0 = pc()
        u = law.step(t, q, u, x).qdot_cmd
        times.append((pc() - t0) * 1e-3)
        q = [qi + ui * h for qi, ui in zip(q, u)]
        t += h
    times = sorted(times[1:])
    return {'step_us_median': statistics.median(times),
            'step_us_p99': times[int(0.99 * (len(times) - 1))], 'steps': len(times)}


def _orientation_cells(r: Dict) -> str:
    """Return the orientation figures of one run_scenario record, for the table's footer."""
    if r['max_orientation_error_mrad'] is None:
        return 'no URDF to judge the orientation by'
    return (f'after T {r["max_orientation_error_mrad"]:.4f}, last period '
            f'{r["max_orientation_error_last_period_mrad"]:.4f}, peak '
            f'{r["peak_orientation_error_mrad"]:.3f}; joint return '
            + ' '.join(f'{v:.2e}' for v in r['q_return_each_period_rad'])
            + ('' if r['repeatability_term'] else ' (no repeatability term: 6 joints)'))


def _scenario_main(ap, args) -> int:
    """``--robot``: issue 7's scenario, a table or (``--json``) one JSON object per case."""
    import json

    from adaptive_tracker.core.robots import RobotError

    if not args.robot:
        ap.error('--json needs --robot')
    if args.path == 'cardioid' or args.plot or args.report or args.smooth_start:
        ap.error('--robot runs the scenario (circle or eight, smooth start on by its file); '
                 "--plot, --report, --smooth-start and the cardioid are the paper's")
    loop_hz = None
    if args.plant == 'mujoco':
        from adaptive_tracker.core.physics import DEFAULT_VELOCITY_LOOP_HZ
        loop_hz = args.velocity_loop_hz or DEFAULT_VELOCITY_LOOP_HZ
    robots = scenario.ROBOTS if args.robot == 'all' else (args.robot,)
    paths = ('circle', 'eight') if args.path == 'both' else (args.path,)
    rates = scenario.RATES if args.rate is None else (args.rate,)
    try:
        rows = []
        for robot in robots:
            for p in paths:
                for row in scenario_rows((robot,), (p,), rates, periods=args.periods,
                                         velocity_loop_hz=loop_hz, sensor=args.sensor_spec,
                                         fusion=not args.no_fusion,
                                         sensor_frame=args.sensor_frame,
                                         calibration=args.calibration, task=args.task_options):
                    if args.json:
                        print(json.dumps(row), flush=True)
                    rows.append(row)
    except (scenario.ScenarioError, RobotError, LawError) as err:
        print(f'simulate: {err}', file=sys.stderr)
        return 2
    if args.timing:
        for robot in robots:
            sc = scenario.Scenario.load(scenario.config_file(robot, paths[0]))
            for rate in rates:
                st = dict(robot=robot, path=scenario.PATHS[paths[0]], rate_hz=rate,
                          **step_times(sc, rate))
                if args.json:
                    print(json.dumps(st), flush=True)
                else:
                    print(f'{robot} {paths[0]} {rate:g} Hz: law step median '
                          f'{st["step_us_median"]:.1f} us, p99 {st["step_us_p99"]:.1f} us '
                          f'({st["steps"]} steps)')
    if not args.json:
        print(f"Issue 7's scenario offline: {args.periods} periods, smooth start on, paper "
              f'gains, the truth of each config file; {plant_label(args)}' + sensor_label(args))
        print(scenario.format_scenario_table(rows))
        if args.task == 'pose':
            print(f'task pose, orientation_reference {args.orientation_reference}: the tool '
                  "against R_d by an FK not the project's (mrad)")
            for r in rows:
                print(f'  {r["robot"]} {r["path"]} {r["rate_hz"]:g} Hz adaptation '
                      f'{"on" if r["adaptation"] else "off"}: '
                      + _orientation_cells(r))
        for robot in robots:
            for p in paths:
                for rate in rates:
                    on, off = (next(r for r in rows if r['robot'] == robot and
                                    r['path'] == scenario.PATHS[p] and r['rate_hz'] == rate
                                    and r['adaptation'] is a) for a in (True, False))
                    last = off['max_e_last_period_mm'] / on['max_e_last_period_mm']
                    after = off['max_e_after_T_mm'] / on['max_e_after_T_mm']
                    print(f'{robot} {p} {rate:g} Hz: adaptation wins by {last:.0f}x in the '
                          f'last period, {after:.0f}x after T')
    return 0


if __name__ == '__main__':
    sys.exit(main())
