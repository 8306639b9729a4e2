"""Issue 11's measurements offline: the new path shapes, the approach, a path change.

``python -m adaptive_tracker.sim.references [shapes|approach|switch|pose|trajectory|all]
[--rate HZ] [--send-hz HZ]``
prints the tables of docs/results.md ("References"). The loop is the kinematic one of
``sim.simulate`` (q += u h, the paper's planar arm, true lengths ``PAPER_A_TRUE``, the law
from ``PAPER_A_NOMINAL``), with the project's default gains (smooth start on).
"""

import argparse
from dataclasses import dataclass, field, replace
import math
import sys
from typing import Callable, Dict, List, Optional, Sequence

from adaptive_tracker.core.kinematics import PlanarArm
from adaptive_tracker.core.law import AdaptiveLaw, LawConfig
from adaptive_tracker.core.params import PAPER_A_NOMINAL, PAPER_A_TRUE, PAPER_Q_INI
from adaptive_tracker.core.paths import make_path, Path, PathClock
from adaptive_tracker.core.reference import PoseReference
from adaptive_tracker.core.trajectory import TrajectoryReference


@dataclass
class Run:
    """What a closed-loop run recorded, one entry per tick."""

    h: float
    t: List[float] = field(default_factory=list)
    u: List[Sequence[float]] = field(default_factory=list)
    e: List[float] = field(default_factory=list)           # |x - x_d|, m (true x)
    path_time: List[float] = field(default_factory=list)
    x_d: List[Sequence[float]] = field(default_factory=list)
    q: List[Sequence[float]] = field(default_factory=list)
    approaching: List[bool] = field(default_factory=list)

    def peak_speed(self, lo: int = 0, hi: Optional[int] = None) -> float:
        """Largest |u_j| over ticks [lo, hi), rad/s."""
        return max(max(map(abs, u)) for u in self.u[lo:hi])

    def peak_change(self, lo: int = 0, hi: Optional[int] = None) -> float:
        """Largest |u_j(k) - u_j(k-1)| over ticks [lo, hi) (the first from rest), rad/s."""
        us = self.u[lo:hi]
        prev = [0.0] * len(us[0]) if lo == 0 else self.u[lo - 1]
        best = 0.0
        for u in us:
            best = max(best, max(abs(a - b) for a, b in zip(u, prev)))
            prev = u
        return best


def run_loop(law: AdaptiveLaw, q0: Sequence[float], duration: float,
             events: Optional[Dict[int, Callable[[AdaptiveLaw, list], None]]] = None,
             a_true: Sequence[float] = PAPER_A_TRUE, model=None) -> Run:
    """Step ``law`` against the kinematic arm from q0 at rest for ``duration`` s.

    ``events``: {tick: f(law, q)} called before that tick's step (f may change q in place:
    the arm moved while the loop was down).
    """
    model = model or law.model
    h = law.h
    run = Run(h)
    q, u = list(q0), [0.0] * model.n
    for k in range(int(round(duration / h))):
        if events and k in events:
            u = events[k](law, q) or u
        t = k * h
        x = model.fk(q, a_true)
        res = law.step(t, q, u, x)
        u = list(res.qdot_cmd)
        run.t.append(t)
        run.u.append(u)
        run.e.append(math.dist(x, res.x_d))
        run.path_time.append(res.path_time)
        run.x_d.append(res.x_d)
        run.q.append(list(q))
        run.approaching.append(law.approach is not None and t - law._path_clock.t0
                               < law.approach.duration)
        q = [a + b * h for a, b in zip(q, u)]
    return run


def paper_law(path: Path, rate_hz: float, **changes) -> AdaptiveLaw:
    """Return the law on the paper's planar arm, default gains with ``changes``."""
    return AdaptiveLaw(PlanarArm(4), path, PAPER_A_NOMINAL, PAPER_Q_INI,
                       replace(LawConfig(), **changes), rate_hz)


#: Each new shape, begun where the arm stands (path_start current).
SHAPES = {
    'ellipse': dict(size=0.2, size2=0.1, omega=2.0),
    'lissajous': dict(size=0.1, size2=0.08, omega=1.0, ratio=(3, 2), phase=0.0),
    'waypoints': dict(duration=4.0),
    'waypoints_open': dict(duration=4.0, closed=False),
}


def shape_rows(rate_hz: float = 500.0, periods: int = 3) -> List[Dict]:
    """Max |e| after the first period and |q(kT) - q_ini| for each new shape."""
    rows = []
    for label, kw in SHAPES.items():
        name = 'waypoints' if label.startswith('waypoints') else label
        path = make_path(name, center=(0.0, 0.0), start='current', **kw)
        law = paper_law(path, rate_hz)
        T = path.period
        ramp = law.config.smooth_start_duration
        run = run_loop(law, PAPER_Q_INI, periods * T + ramp)
        after = [e for e, s in zip(run.e, run.path_time) if s >= T]
        returns = []
        for k in range(1, periods):
            i = min(range(len(run.t)), key=lambda i: abs(run.path_time[i] - k * T))
            returns.append(math.dist(run.q[i], PAPER_Q_INI))
        rows.append(dict(shape=label, T=T, peak=max(run.e), after_T=max(after),
                         returns=returns, peak_speed=run.peak_speed()))
    return rows


def approach_rows(rate_hz: float = 500.0, distance: float = 0.3) -> List[Dict]:
    """Return the circle placed ``distance`` from the arm, with and without the approach."""
    # p(0) = x0 + distance (-0.6, 0.8): up and in, where the circle stays in easy reach
    path = make_path('circle', center=(0.4 - 0.6 * distance, 0.3 + 0.8 * distance))
    rows = []
    for label, changes in (('approach', {}), ('today (no approach)',
                                              dict(approach_distance=10.0))):
        law = paper_law(path, rate_hz, **changes)
        run = run_loop(law, PAPER_Q_INI, 16.0)
        n_app = sum(run.approaching)
        start = law.approach.duration if law.approach else 0.0
        T = path.period
        after = [e for e, s, t in zip(run.e, run.path_time, run.t) if t >= start + T + 0.5]
        rows.append(dict(case=label, approach_s=start, peak_speed=run.peak_speed(),
                         peak_change=run.peak_change(),
                         peak_change_approach=run.peak_change(0, n_app) if n_app else math.nan,
                         saturated_ticks=sum(max(map(abs, u)) >= law.config.max_joint_velocity
                                             * (1 - 1e-9) for u in run.u),
                         after_T=max(after), vmax=law.config.max_joint_velocity,
                         dmax=law.config.max_joint_acceleration / rate_hz))
    return rows


def switch_rows(rate_hz: float = 500.0) -> List[Dict]:
    """Circle, then at 1.5 T a run-time change to the figure eight (core law.set_path)."""
    circle = make_path('circle')
    eight = make_path('figure_eight')
    law = paper_law(circle, rate_hz)
    k_switch = int(round((1.5 * circle.period + 0.5) * rate_hz))
    run = run_loop(law, PAPER_Q_INI, 1.5 * circle.period + 0.5 + 3 * eight.period,
                   events={k_switch: lambda law, q: law.set_path(eight)})
    before = run.e[:k_switch]
    after = run.e[k_switch:]
    T = eight.period
    i_T = next(i for i in range(k_switch, len(run.t)) if run.path_time[i] >= T
               and not run.approaching[i])
    return [dict(before=max(before[len(before) // 2:]), after=max(after),
                 after_T=max(run.e[i_T:]), peak_speed=run.peak_speed(k_switch),
                 peak_change=run.peak_change(k_switch),
                 approach_s=law.approach.duration if law.approach else 0.0,
                 vmax=law.config.max_joint_velocity,
                 dmax=law.config.max_joint_acceleration / rate_hz)]


def pose_step_row(rate_hz: float = 500.0, step: float = 0.05, **limits) -> Dict:
    """Step the pose target by ``step`` (m) along y at 0.5 s; return speed, settling, overshoot."""
    ref = PoseReference(2, limits.get('max_speed', 0.2), limits.get('max_accel', 1.0))
    law = paper_law(ref, rate_hz)
    x0 = law.model.fk(PAPER_Q_INI, PAPER_A_TRUE)
    goal = (x0[0], x0[1] + step)
    k0 = int(round(0.5 * rate_hz))
    run = run_loop(law, PAPER_Q_INI, 4.0, events={k0: lambda law, q: ref.set_target(goal)})
    xs = [law.model.fk(q, PAPER_A_TRUE) for q in run.q]
    dist = [math.dist(x, goal) for x in xs]
    settle = next(i for i in range(k0, len(dist)) if max(dist[i:]) < 1e-4)
    return dict(peak_speed=run.peak_speed(k0), peak_change=run.peak_change(k0),
                settle_s=run.t[settle] - run.t[k0], overshoot=max(x[1] for x in xs) - goal[1],
                max_e=max(run.e[k0:]))


def pose_circle_row(rate_hz: float = 500.0, send_hz: float = 30.0, speed: float = 0.2,
                    radius: float = 0.1, k_null: float = 1.0, periods: int = 10,
                    **limits) -> Dict:
    """Send a target moving on a circle at ``speed``, at ``send_hz``, positions only.

    Returns the largest distance of the arm from the moving target after the first period
    (the filter's lag and the sampling), max |e| against the filtered reference, and
    |q(kT) - q(T)| at each later circle period end (the drift that ``k_null`` holds back).
    """
    ref = PoseReference(2, limits.get('max_speed', 0.2), limits.get('max_accel', 1.0))
    law = paper_law(ref, rate_hz, k_null=k_null)
    x0 = law.model.fk(PAPER_Q_INI, PAPER_A_TRUE)
    w = speed / radius
    T = 2 * math.pi / w
    c = (x0[0] - radius, x0[1])

    def target(t):
        return (c[0] + radius * math.cos(w * t), c[1] + radius * math.sin(w * t))
    every = int(round(rate_hz / send_hz))
    n = int(round(periods * T * rate_hz))
    events = {k: (lambda kk: lambda law, q: ref.set_target(target(kk / rate_hz)))(k)
              for k in range(0, n, every)}
    run = run_loop(law, PAPER_Q_INI, periods * T, events=events)
    lag = [math.dist(law.model.fk(q, PAPER_A_TRUE), target(t))
           for q, t in zip(run.q, run.t) if t >= T]
    ends = [run.q[min(int(round(k * T * rate_hz)), len(run.q) - 1)] for k in range(1, periods)]
    drift = [math.dist(q, ends[0]) for q in ends[1:]]
    return dict(T=T, lag=max(lag), max_e=max(run.e[int(T * rate_hz):]), drift=drift,
                peak_speed=run.peak_speed())


def sampled_path(path: Path, ramp: float, send_hz: float, duration: float,
                 derivatives: str = 'pv'):
    """Return (times, P, V, A) of x_d(t) = p(tau(t)) (smooth start ``ramp``) at ``send_hz``.

    ``derivatives``: 'pv' (A None) or 'pva'; the points a planner would send.
    """
    clock = PathClock(path, ramp)
    times = [k / send_hz for k in range(int(duration * send_hz) + 1)]
    pts = [clock.evaluate(t) for t in times]
    P = [p[1] for p in pts]
    V = [p[2] for p in pts]
    A = [p[3] for p in pts] if derivatives == 'pva' else None
    return times, P, V, A


def trajectory_rows(rate_hz: float = 500.0, send_hz: float = 20.0, periods: int = 4,
                    max_speed: float = 0.5, max_accel: float = 2.0,
                    k_null: Optional[float] = None) -> List[Dict]:
    """Run the paper's circle as the ``path`` and as a ``reference_trajectory`` at send_hz.

    The trajectory is x_d(t) of the path case (smooth start included) sampled at send_hz,
    with velocities (and accelerations), sent as one message before the first step; a
    second message at 2.25 T replaces the rest by the circle 5 mm out (a blend), and the
    trajectory ends at rest after ``periods`` periods and holds. Max |e| after T (clock time
    T + ramp/2, where the path time passes T) against the law's reference (the interpolant
    for the trajectory) and, for both, against the analytic circle; the largest |u| and
    command change per tick over the whole run, with the replacement and the hold.
    """
    circle = make_path('circle')
    T = circle.period
    T_new = 2.25 * T         # the replacement
    rows = []
    law = paper_law(circle, rate_hz)
    ramp = law.config.smooth_start_duration if law.config.smooth_start else 0.0
    t_after = T + 0.5 * ramp
    duration = periods * T + ramp
    run = run_loop(law, PAPER_Q_INI, duration)
    clock = PathClock(circle, ramp)
    true = [math.dist(law.model.fk(q, PAPER_A_TRUE), clock.position(t)[1])
            for q, t in zip(run.q, run.t)]
    window = [i for i, t in enumerate(run.t) if t_after <= t < T_new]    # as below
    rows.append(dict(case='path (analytic circle)', after_T=max(run.e[i] for i in window),
                     true_after_T=max(true[i] for i in window), peak_speed=run.peak_speed(),
        peak_change=run.peak_change(), vmax=law.config.max_joint_velocity,
        dmax=law.config.max_joint_acceleration / rate_hz, hold=math.nan))
    for derivatives in ('pv', 'pva'):
        ref = TrajectoryReference(2, max_speed, max_accel, 0.1)
        law = paper_law(ref, rate_hz, **({} if k_null is None else dict(k_null=k_null)))
        end = duration - 1.0        # the circle stops there: the last second is the hold
        ref.replace(0.0, *sampled_path(circle, ramp, send_hz, end, derivatives))
        k_new = int(round(T_new * rate_hz))
        out = make_path('circle', size=circle.size + 0.005)
        # the rest of the circle 5 mm out, from 2.25 T (the path time on the shifted circle)
        times, P, V, A = sampled_path(out, ramp, send_hz, end, derivatives)
        lo = int(math.ceil(T_new * send_hz))
        new = (times[lo:], P[lo:], V[lo:], A[lo:] if A else None)

        def replace(law, q, new=new, ref=ref):
            ref.replace(new[0][0], *new)
        run = run_loop(law, PAPER_Q_INI, duration, events={k_new: replace})

        out_clock = PathClock(out, ramp)
        # the true (analytic) circle the points were sampled from: the first, then 5 mm out
        true_x = [(out_clock if t >= T_new else clock).position(min(t, end))[1]
                  for t in run.t]
        true = [math.dist(law.model.fk(q, PAPER_A_TRUE), x) for q, x in zip(run.q, true_x)]
        # before the replacement and its blend: the interpolant against the true circle
        window = [i for i, t in enumerate(run.t) if t_after <= t < T_new]
        x_d_err = max(math.dist(run.x_d[i], clock.position(run.t[i])[1]) for i in window)
        given = 'velocities' if derivatives == 'pv' else 'velocities, accelerations'
        if k_null is not None:
            given += f', k_null {k_null:g}'
        rows.append(dict(
            case=f'trajectory at {send_hz:g} Hz ({given})', after_T=max(
                run.e[i] for i in window), true_after_T=max(true[i] for i in window),
            x_d_err=x_d_err,
            after_replace=max(e for e, t in zip(run.e, run.t) if T_new <= t < end),
            hold=max(e for e, t in zip(run.e, run.t) if t >= end + 0.5),
            peak_speed=run.peak_speed(), peak_change=run.peak_change(),
            vmax=law.config.max_joint_velocity,
            dmax=law.config.max_joint_acceleration / rate_hz))
    return rows


def main(argv=None) -> int:
    """Print the tables of docs/results.md, "References"."""
    ap = argparse.ArgumentParser(prog='python -m adaptive_tracker.sim.references',
                                 description=__doc__.splitlines()[0])
    ap.add_argument('what', nargs='?', default='all',
                    choices=('shapes', 'approach', 'switch', 'pose', 'trajectory', 'all'))
    ap.add_argument('--rate', type=float, default=500.0, help='control rate, Hz')
    ap.add_argument('--send-hz', type=float, default=20.0,
                    help='trajectory: the rate the circle is sampled at, Hz')
    args = ap.parse_args(argv)
    if args.what in ('shapes', 'all'):
        print(f'New shapes at {args.rate:g} Hz, begun at the arm, smooth start, 3 periods')
        print('shape            T (s)  peak|e| mm  after T mm  |q(T)-qi|  |q(2T)-qi|  '
              'peak |u| rad/s')
        for r in shape_rows(args.rate):
            print(f'{r["shape"]:15s} {r["T"]:6.3f}  {r["peak"] * 1e3:10.4f}  '
                  f'{r["after_T"] * 1e3:10.4f}  {r["returns"][0]:9.2e}  {r["returns"][1]:10.2e}'
                  f'  {r["peak_speed"]:.3f}')
    if args.what in ('approach', 'all'):
        print(f'\nStart 0.3 m from the circle at {args.rate:g} Hz')
        for r in approach_rows(args.rate):
            print(f'{r["case"]:20s} approach {r["approach_s"]:.3f} s, peak |u| '
                  f'{r["peak_speed"]:.3f} rad/s (limit {r["vmax"]:g}), largest change per '
                  f'tick {r["peak_change"]:.4f} rad/s (during the approach '
                  f'{r["peak_change_approach"]:.4f}; accel limit x h = {r["dmax"]:.4f}), '
                  f'{r["saturated_ticks"]} saturated ticks, max|e| after approach + T '
                  f'{r["after_T"] * 1e3:.4f} mm')
    if args.what in ('switch', 'all'):
        print(f'\nCircle -> figure eight at 1.5 T, {args.rate:g} Hz')
        for r in switch_rows(args.rate):
            print(f'max|e| before {r["before"] * 1e3:.4f} mm, after the switch (against the '
                  f'blended reference) {r["after"] * 1e3:.4f} mm, after the new path\'s first '
                  f'period {r["after_T"] * 1e3:.4f} mm; approach {r["approach_s"]:.3f} s; peak'
                  f' |u| {r["peak_speed"]:.3f} rad/s (limit {r["vmax"]:g}), largest change per'
                  f' tick {r["peak_change"]:.4f} (accel limit x h = {r["dmax"]:.4f})')
    if args.what in ('pose', 'all'):
        print(f'\nreference pose at {args.rate:g} Hz (reference_max_speed 0.2 m/s, '
              'reference_max_accel 1 m/s^2)')
        r = pose_step_row(args.rate)
        print(f'5 cm step: peak |u| {r["peak_speed"]:.3f} rad/s, largest change per tick '
              f'{r["peak_change"]:.4f} rad/s, within 0.1 mm after {r["settle_s"]:.3f} s, '
              f'overshoot {r["overshoot"] * 1e3:.2g} mm, max|e| vs the filtered reference '
              f'{r["max_e"] * 1e3:.3f} mm')
        for label, kw in (('k_null 1', dict(k_null=1.0)), ('k_null 0', dict(k_null=0.0)),
                          ('k_null 1, max speed 0.4, accel 4',
                           dict(k_null=1.0, max_speed=0.4, max_accel=4.0))):
            r = pose_circle_row(args.rate, **kw)
            print(f'target on a circle r 0.1 m at 0.2 m/s, sent at 30 Hz ({label}): arm to '
                  f'target after T {r["lag"] * 1e3:.2f} mm, max|e| vs filtered '
                  f'{r["max_e"] * 1e3:.4f} mm, |q(kT) - q(T)| k = 2..9: '
                  + ', '.join(f'{v:.2g}' for v in r['drift']) + ' rad')
    if args.what in ('trajectory', 'all'):
        print(f'\nThe paper circle as path and as reference_trajectory sampled at '
              f'{args.send_hz:g} Hz, '
              f'{args.rate:g} Hz (reference_max_speed 0.5 m/s, reference_max_accel 2 m/s^2)')
        rows = trajectory_rows(args.rate, args.send_hz)
        rows += trajectory_rows(args.rate, args.send_hz, k_null=0.0)[1:2]   # what k_null costs
        for r in rows:
            line = (f'{r["case"]:45s} max|e| after T {r["after_T"] * 1e3:.4f} mm against x_d, '
                    f'{r["true_after_T"] * 1e3:.4f} mm against the circle')
            if 'x_d_err' in r:
                line += (f' (x_d off the circle by {r["x_d_err"] * 1e3:.2g} mm); after the '
                         f'replacement {r["after_replace"] * 1e3:.4f} mm, holding '
                         f'{r["hold"] * 1e3:.4f} mm')
            print(line + f'; peak |u| {r["peak_speed"]:.3f} rad/s (limit {r["vmax"]:g}), '
                  f'largest change per tick {r["peak_change"]:.4f} (accel limit x h = '
                  f'{r["dmax"]:.4f})')
    return 0


if __name__ == '__main__':
    sys.exit(main())
