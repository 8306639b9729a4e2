"""The physics plant's tables of docs/results.md: the law against MuJoCo offline.

``python -m adaptive_tracker.sim.physics_report`` prints, for the paper's planar arm with
the controller's defaults (``config/paper_setup.yaml``: 500 Hz, smooth start) on the circle:

1. the kinematic plant against the physics plant at the default velocity loop
   (:data:`~adaptive_tracker.core.physics.DEFAULT_VELOCITY_LOOP_HZ`): largest |e| in each
   period, after the first, and the final |a_hat - a|;
2. a sweep of ``velocity_loop_hz`` with adaptation on and off: error after T, in the last
   period, whether the loop stayed stable (no physics failure, the last period's error not
   above the second's by more than 50 %);
3. the bias the servo's lag leaves in a_hat, per parameter;
4. with ``--robots``: issue 7's scenario (Panda and UR5, circle and figure eight, 500 Hz)
   on both plants, and the Panda circle's sweep.

Every figure is from one deterministic simulation (no noise), so reruns give the same.
"""

import argparse
import math
import sys
from typing import Dict, List, Optional, Sequence

from adaptive_tracker.core import params
from adaptive_tracker.core.kinematics import PlanarArm
from adaptive_tracker.core.law import LawConfig
from adaptive_tracker.core.paths import make_path
from adaptive_tracker.core.physics import DEFAULT_VELOCITY_LOOP_HZ, PhysicsArm, PhysicsError
from adaptive_tracker.sim.simulate import metrics, run

SWEEP_HZ = (10.0, 20.0, 50.0, 100.0, 200.0)
PERIODS = 4


def period_errors(tr, period: float, periods: int) -> List[float]:
    """Largest |e| within each period of the path time (m)."""
    out = []
    for k in range(periods):
        e = [math.hypot(*v) for v, s in zip(tr.e, tr.s)
             if k * period - 1e-9 <= s < (k + 1) * period + 1e-9]
        out.append(max(e) if e else math.nan)
    return out


def planar_case(velocity_loop_hz: Optional[float], adapt: bool = True, path_name='circle',
                rate_hz: float = 500.0, periods: int = PERIODS) -> Dict:
    """Run the paper's arm with the controller's defaults; ``None``: the kinematic plant."""
    cfg = LawConfig.from_params(params.defaults(params.CONTROLLER_PARAMS))
    path = make_path(path_name)
    plant = None if velocity_loop_hz is None else PhysicsArm(
        PlanarArm(4), params.PAPER_A_TRUE, params.PAPER_Q_INI,
        velocity_loop_hz=velocity_loop_hz)
    try:
        tr = run(path_name, path=path, config=cfg, adapt=adapt, repeat=cfg.repeatability,
                 smooth_start=cfg.smooth_start, rate_hz=rate_hz, periods=periods,
                 physics=plant)
    except PhysicsError as err:
        return {'failure': str(err)}
    per = period_errors(tr, path.period, periods)
    m = metrics(tr, path.period, params.PAPER_Q_INI, params.PAPER_A_TRUE)
    return dict(m, periods=per, stable=per[-1] <= 1.5 * per[1], failure=None,
                bias=tuple(a - b for a, b in zip(m['a_hat'], params.PAPER_A_TRUE)))


def _mm(v: float) -> str:
    return f'{v * 1e3:8.3f}'


def report(sweep: Sequence[float] = SWEEP_HZ, out=sys.stdout) -> None:
    """Print the three tables (see the module docstring)."""
    def say(text=''):
        print(text, file=out, flush=True)

    say('Planar paper arm, circle, 500 Hz, controller defaults (smooth start), '
        f'{PERIODS} periods; errors in mm')
    say(f'{"plant":34} {"period 1":>8} {"2":>8} {"3":>8} {"4":>8} {"after T":>8} '
        f'{"|a^-a| m":>9}')
    rows = [('kinematic (q_dot = u)', None),
            (f'MuJoCo, velocity loop {DEFAULT_VELOCITY_LOOP_HZ:g} Hz', DEFAULT_VELOCITY_LOOP_HZ)]
    for label, f in rows:
        c = planar_case(f)
        say(f'{label:34} ' + ' '.join(_mm(v) for v in c['periods']) +
            f' {_mm(c["max_e_after"])} {c["a_err"]:9.5f}')
    say()
    say('velocity_loop_hz sweep, MuJoCo plant (same setup); errors in mm')
    say(f'{"loop Hz":>7} {"adapt":>5} {"after T":>8} {"period 4":>8} {"stable":>6} '
        f'{"|a^-a| m":>9}  a_hat - a (m)')
    for f in sweep:
        for adapt in (True, False):
            c = planar_case(f, adapt)
            if 'periods' not in c:
                say(f'{f:7g} {"on" if adapt else "off":>5}  physics failure: {c["failure"]}')
                continue
            say(f'{f:7g} {"on" if adapt else "off":>5} {_mm(c["max_e_after"])} '
                f'{_mm(c["periods"][-1])} {"yes" if c["stable"] else "NO":>6} '
                f'{c["a_err"]:9.5f}  [' + ', '.join(f'{b:+.4f}' for b in c['bias']) + ']')


def robot_report(robots: Sequence[str] = ('panda', 'ur5'), sweep: Sequence[float] = SWEEP_HZ,
                 out=sys.stdout) -> None:
    """Print issue 7's scenario at 500 Hz on both plants, and the Panda's sweep."""
    from adaptive_tracker.sim import scenario
    from adaptive_tracker.sim.simulate import run_scenario

    def say(text=''):
        print(text, file=out, flush=True)

    say("Issue 7's scenario, 500 Hz, 3 periods (its config files); errors in mm")
    say(f'{"robot":6} {"path":13} {"plant":22} {"after T":>8} {"last T":>8} '
        f'{"theta err m":>11}')
    for robot in robots:
        for p in ('circle', 'eight'):
            sc = scenario.Scenario.load(scenario.config_file(robot, p))
            for label, f in (('kinematic', None),
                             (f'MuJoCo {DEFAULT_VELOCITY_LOOP_HZ:g} Hz',
                              DEFAULT_VELOCITY_LOOP_HZ)):
                row = run_scenario(sc, 500.0, True, 3, velocity_loop_hz=f)
                say(f'{robot:6} {row["path"]:13} {label:22} {row["max_e_after_T_mm"]:8.3f} '
                    f'{row["max_e_last_period_mm"]:8.3f} {row["theta_err_observable_m"]:11.5f}')
    say()
    say('velocity_loop_hz sweep, Panda circle, 500 Hz; errors in mm')
    say(f'{"loop Hz":>7} {"adapt":>5} {"after T":>8} {"last T":>8} {"theta err m":>11}  '
        'theta_hat - theta (observable, m)')
    sc = scenario.Scenario.load(scenario.config_file('panda', 'circle'))
    obs = scenario.observable(sc.robot)
    for f in sweep:
        for adapt in (True, False):
            try:
                row = run_scenario(sc, 500.0, adapt, 3, velocity_loop_hz=f)
            except PhysicsError as err:
                say(f'{f:7g} {"on" if adapt else "off":>5}  physics failure: {err}')
                continue
            bias = [row['theta_hat'][i] - row['theta_true'][i] for i in obs]
            say(f'{f:7g} {"on" if adapt else "off":>5} {row["max_e_after_T_mm"]:8.3f} '
                f'{row["max_e_last_period_mm"]:8.3f} {row["theta_err_observable_m"]:11.5f}  ['
                + ', '.join(f'{b:+.4f}' for b in bias) + ']')


def main(argv=None) -> int:
    """Command line: print the tables."""
    ap = argparse.ArgumentParser(prog='physics_report', description=__doc__.split('\n')[0])
    ap.add_argument('--sweep', type=float, nargs='+', default=list(SWEEP_HZ), metavar='HZ',
                    help='velocity loop bandwidths of the sweep')
    ap.add_argument('--robots', action='store_true',
                    help="also issue 7's scenario (Panda, UR5) and the Panda's sweep")
    args = ap.parse_args(argv)
    report(args.sweep)
    if args.robots:
        print()
        robot_report(sweep=args.sweep)
    return 0


if __name__ == '__main__':
    sys.exit(main())
