"""Issue 26's case generator and benchmark: joint position limits, offline.

``python -m adaptive_tracker.sim.limits --robot panda|ur5 --cases N --seed S [--json]``

Each case draws, from the seed:

* a start pose q0 uniform inside the joint limits less ``joint_limit_margin`` (draws where
  the true arm's sigma_min(J) is below ``MIN_SIGMA`` are drawn again: a start at a
  singularity says nothing about limits);
* a circle or a figure eight (even odds) that begins at the arm (``path_start: current``),
  in a plane of uniformly random roll, pitch and yaw, of size 0.05-0.2 m and period T = pi
  to 2 pi s.

The truth is issue 26's: the true offsets nominal and a 0.10 m tool the controller does not
know. The law (the controller's defaults, ``max_joint_velocity`` the robot's slowest joint,
500 Hz) starts from q0 (its q_ini) on a kinematic plant that obeys its commands exactly,
for three periods. Each case runs twice, with the avoidance term (``joint_limit_gain`` at
its default) and without it (0); each time the start-up path check (core/joint_speeds.py,
speeds and positions) judges it first, and the case is run whatever its verdict, so that
the hard bound is tested on the refused ones too.

Per mode it prints: how many cases the check refuses (for speed, for a limit, for reach: the
nominal arm misses the path, or the arm with the tool at the top of tool_bound cannot follow
it; core/joint_speeds.py); how many
reach a margin (a joint within ``REACHED`` of its margin), how many pass a limit; the
commands that drive a joint into its margin (from inside the band to past its edge, or
further out from past it); how many the check accepts without judging them (the nominal arm
itself misses the path by more than 1 mm on an arm without tool room, accepted with a
warning as the paper's cardioid is; none on these robots) and how they fare; and, over the
accepted cases it judged, the max
error after T (true tip against x_d) and the joint return |q(3T) - q0|. Then: of the
cases that reach a margin without avoidance, how many are completed with it (max error after
T within ``COMPLETED_ERROR``, no margin reached).
"""

import argparse
from dataclasses import replace
import json
import math
import random
import sys
from typing import Dict, List, Optional, Sequence

import numpy as np

from adaptive_tracker.core import joint_limits
from adaptive_tracker.core.joint_speeds import check_path_speeds, robot_law_options
from adaptive_tracker.core.law import AdaptiveLaw, LawConfig
from adaptive_tracker.core.paths import make_path, Path
from adaptive_tracker.core.robots import load_robot, Robot

RATE_HZ = 500.0
PERIODS = 3
TOOL = 0.10                 # m, the unknown tool of issue 26
TOOL_BOUND = 0.3            # m, the controller's default tool_bound
MIN_SIGMA = 0.1             # m, the least sigma_min(J) of a drawn start pose
SIZE = (0.05, 0.2)          # m
PERIOD = (math.pi, 2.0 * math.pi)   # s
REACHED = 1e-3              # rad: a joint this close to its margin has reached it
COMPLETED_ERROR = 0.5e-3    # m
ROBOTS = ('panda', 'ur5')


def draw_case(robot: Robot, rng: random.Random, margin: float) -> Dict:
    """Draw one case: start pose, shape, plane, size and period (see the module's doc)."""
    arm, theta = robot.true_arm(None, TOOL if robot.tool else 0.0)
    while True:
        q0 = [rng.uniform(lo + margin, hi - margin)
              for lo, hi in zip(robot.q_min, robot.q_max)]
        J = np.array(arm.jacobian(q0, theta))
        if np.linalg.svd(J, compute_uv=False)[-1] >= MIN_SIGMA:
            break
    return {'q0': q0, 'shape': rng.choice(('circle', 'figure_eight')),
            'rpy': [rng.uniform(-math.pi, math.pi) for _ in range(3)],
            'size': rng.uniform(*SIZE), 'period': rng.uniform(*PERIOD)}


def case_path(case: Dict) -> Path:
    """Return the case's path, not yet anchored (it begins where the arm is)."""
    return make_path(case['shape'], center=(0.0, 0.0, 0.0), size=case['size'],
                     omega=2.0 * math.pi / case['period'], rpy=case['rpy'], start='current')


def law_config(robot: Robot, avoidance: bool, gain: Optional[float] = None,
               zone: Optional[float] = None, k_max: Optional[float] = None) -> LawConfig:
    """Return the controller's defaults, the slowest joint's speed, avoidance on or off.

    ``gain``, ``zone``: the avoidance's joint_limit_gain and joint_limit_zone (default: the
    parameters' defaults).
    """
    cfg = LawConfig(max_joint_velocity=min(robot.qdot_max))
    if k_max is not None:
        cfg = replace(cfg, k_max=float(k_max))
    if zone is not None:
        cfg = replace(cfg, joint_limit_zone=float(zone))
    if not avoidance:
        return replace(cfg, joint_limit_gain=0.0)
    return cfg if gain is None else replace(cfg, joint_limit_gain=float(gain))


def run_case(robot: Robot, case: Dict, config: LawConfig, check: bool = True) -> Dict:
    """Check and run one case with ``config``; return its figures."""
    margin = config.joint_limit_margin
    path = case_path(case)
    q0 = list(case['q0'])
    options = robot_law_options(robot, TOOL_BOUND)
    out: Dict = {}
    if check:
        verdict = check_path_speeds(robot.arm, robot.nominal, path, q0, config, RATE_HZ,
                                    [min(v, config.max_joint_velocity) for v in
                                     robot.qdot_max], robot.joint_names,
                                    law_options=options)
        out['refused'] = verdict.refused
        out['unjudged'] = verdict.unchecked    # the nominal arm misses the path: out of reach
    arm, theta = robot.true_arm(None, TOOL if robot.tool else 0.0)
    x0 = arm.fk(q0, theta)
    path = path.anchor(x0)
    law = AdaptiveLaw(robot.arm, path, robot.nominal, q0, config, RATE_HZ, **options)
    lo, hi = np.array(robot.q_min), np.array(robot.q_max)
    band_lo, band_hi = lo + margin, hi - margin
    h = 1.0 / RATE_HZ
    q = np.array(q0, dtype=float)
    u = np.zeros(robot.n)
    T = path.period
    t, e_after, into_margin, past, nearest, held_ticks = 0.0, 0.0, 0, 0, math.inf, 0
    q_return, sigma_min, saturated, t_worst = None, math.inf, 0, 0.0
    returns = []                 # |q(kT) - q0|, k = 1, 2, 3
    while True:
        x = arm.fk(q, theta)
        res = law.step(t, q.tolist(), u.tolist(), x)
        u = np.array(res.qdot_cmd)
        if res.path_time >= T and math.dist(x, res.x_d) > e_after:
            e_after, t_worst = math.dist(x, res.x_d), res.path_time
        sigma_min = min(sigma_min, res.sigma_min)
        saturated += bool(res.saturated)
        if law.limit_report.bounded:
            held_ticks += 1
        nxt = q + u * h
        # into the margin: from inside the band to past its edge, or further out from past it
        inside = (q >= band_lo) & (q <= band_hi)
        into = (inside & ((nxt < band_lo - 1e-12) | (nxt > band_hi + 1e-12))) \
            | (~inside & (((q < band_lo) & (u < 0.0)) | ((q > band_hi) & (u > 0.0))))
        into_margin += int(np.any(into))
        d = np.minimum(q - lo, hi - q)
        nearest = min(nearest, float(d.min()))
        past += int(np.any(d < 0.0))
        if res.path_time >= (len(returns) + 1) * T:
            returns.append(float(np.linalg.norm(q - np.array(q0))))
        if res.path_time >= PERIODS * T and q_return is None:
            q_return = float(np.linalg.norm(q - np.array(q0)))
            break
        q = nxt
        t += h
    reached = nearest <= margin + REACHED
    out.update({'max_e_after_T_mm': e_after * 1e3, 'q_return_rad': q_return,
                'nearest_limit_rad': nearest, 'reached_margin': reached,
                'passed_limit': past > 0, 'margin_commands': into_margin,
                'held_ticks': held_ticks, 'min_sigma': sigma_min, 'saturated_ticks': saturated,
                'worst_path_time': t_worst, 'q_return_per_period_rad': returns,
                'time_to_go_return': law.period_return[1],
                'completed': (not reached) and e_after <= COMPLETED_ERROR})
    return out


def _run_one(job):
    """Run one (robot name, case, config) of the benchmark (a worker of --jobs)."""
    name, case, cfg = job
    return run_case(load_robot(name), case, cfg)


def benchmark(robot_name: str, cases: int, seed: int,
              progress: Optional[callable] = None, gain: Optional[float] = None,
              zone: Optional[float] = None, jobs: int = 1) -> Dict:
    """Draw and run ``cases`` cases of ``robot_name`` with and without avoidance.

    ``jobs`` > 1 runs the cases in that many processes (the figures are the same).
    """
    robot = load_robot(robot_name)
    rng = random.Random(seed)
    drawn = [draw_case(robot, rng, LawConfig().joint_limit_margin) for _ in range(cases)]
    modes = (('without_avoidance', False), ('with_avoidance', True))
    work = [(robot_name, case, law_config(robot, avoid, gain, zone))
            for _, avoid in modes for case in drawn]
    if jobs > 1:
        import multiprocessing
        with multiprocessing.get_context('fork').Pool(jobs) as pool:
            results = []
            for k, out in enumerate(pool.imap(_run_one, work)):
                results.append(out)
                if progress:
                    progress(f'{robot_name} run {k + 1}/{len(work)}')
    else:
        results = []
        for k, job in enumerate(work):
            results.append(_run_one(job))
            if progress:
                progress(f'{robot_name} run {k + 1}/{len(work)}')
    runs = {mode: results[i * cases:(i + 1) * cases] for i, (mode, _) in enumerate(modes)}
    with_cfg = law_config(robot, True, gain, zone)
    report = {'robot': robot_name, 'cases': cases, 'seed': seed, 'rate_hz': RATE_HZ,
              'periods': PERIODS, 'tool_m': TOOL if robot.tool else 0.0,
              'joint_limit_gain': with_cfg.joint_limit_gain,
              'joint_limit_zone': with_cfg.joint_limit_zone,
              'joint_limit_lookahead_s': joint_limits.LOOKAHEAD}
    for mode, rows in runs.items():
        report[mode] = summarize(rows)
    before, after = runs['without_avoidance'], runs['with_avoidance']
    margin_cases = [k for k, r in enumerate(before) if r['reached_margin']]
    done = [k for k in margin_cases if after[k]['completed']]
    report['margin_cases_without_avoidance'] = len(margin_cases)
    report['completed_with_avoidance'] = len(done)
    report['completed_ratio'] = len(done) / len(margin_cases) if margin_cases else None
    report['per_case'] = [dict(case, without=b, with_=a)
                          for case, b, a in zip(drawn, before, after)]
    return report


def summarize(rows: Sequence[Dict]) -> Dict:
    """Return the counts and worst figures of one mode's runs."""
    everything = [r for r in rows if not r.get('refused')]
    # the check judges a path only where the nominal arm follows it; it lets the others
    # through with a warning (the paper's cardioid leaves the nominal planar arm's reach)
    accepted = [r for r in everything if not r.get('unjudged')]
    unjudged = [r for r in everything if r.get('unjudged')]
    refused = [r['refused'] for r in rows if r.get('refused')]
    return {
        'refused': len(refused),
        'refused_for_limit': sum('limit margin' in why for why in refused),
        'refused_for_speed': sum('rad/s' in why and 'limit margin' not in why
                                 for why in refused),
        'refused_for_reach': sum('misses the path' in why for why in refused),
        'reach_margin': sum(r['reached_margin'] for r in rows),
        'pass_limit': sum(r['passed_limit'] for r in rows),
        'margin_commands': sum(r['margin_commands'] for r in rows),
        'accepted': len(accepted),
        'accepted_unjudged': len(unjudged),
        'unjudged_over_0_5mm': sum(r['max_e_after_T_mm'] > 0.5 for r in unjudged),
        'unjudged_reach_margin': sum(r['reached_margin'] for r in unjudged),
        'accepted_reach_margin': sum(r['reached_margin'] for r in accepted),
        'accepted_max_e_after_T_mm': max((r['max_e_after_T_mm'] for r in accepted),
                                         default=None),
        'accepted_over_0_5mm': sum(r['max_e_after_T_mm'] > 0.5 for r in accepted),
        'accepted_max_q_return_rad': max((r['q_return_rad'] for r in accepted),
                                         default=None),
        'accepted_return_over_1e-2': sum(r['q_return_rad'] > 1e-2 for r in accepted),
        'completed': sum(r['completed'] for r in rows),
    }


def format_report(rep: Dict) -> str:
    """Return the benchmark as a table (one column per mode)."""
    keys = [('refused by the path check', 'refused'),
            ('  of them for a limit', 'refused_for_limit'),
            ('  for speed', 'refused_for_speed'),
            ("  for reach (the tool's room)", 'refused_for_reach'),
            ('reach a margin (all cases run)', 'reach_margin'),
            ('pass a limit', 'pass_limit'),
            ('commands into a margin', 'margin_commands'),
            ('accepted unjudged: out of reach', 'accepted_unjudged'),
            ('  of them over 0.5 mm', 'unjudged_over_0_5mm'),
            ('  of them reach a margin', 'unjudged_reach_margin'),
            ('accepted and judged', 'accepted'),
            ('accepted that reach a margin', 'accepted_reach_margin'),
            ('accepted: max error after T (mm)', 'accepted_max_e_after_T_mm'),
            ('accepted over 0.5 mm', 'accepted_over_0_5mm'),
            ('accepted: max |q(3T) - q0| (rad)', 'accepted_max_q_return_rad'),
            ('accepted with return > 1e-2 rad', 'accepted_return_over_1e-2'),
            ('completed (no margin, <= 0.5 mm)', 'completed')]
    lines = [f'{rep["robot"]}: {rep["cases"]} cases, seed {rep["seed"]}, '
             f'{rep["rate_hz"]:g} Hz, {rep["periods"]} periods, tool {rep["tool_m"]:g} m, '
             f'avoidance gain {rep["joint_limit_gain"]:g} /s, '
             f'zone {rep["joint_limit_zone"]:g} rad, '
             f'look-ahead {rep["joint_limit_lookahead_s"]:g} s',
             f'{"":36} {"without":>10} {"with":>10}  avoidance']
    for label, key in keys:
        a, b = rep['without_avoidance'][key], rep['with_avoidance'][key]
        lines.append(f'{label:36} {_fmt(a):>10} {_fmt(b):>10}')
    ratio = rep['completed_ratio']
    lines.append(f'cases that reach a margin without avoidance: '
                 f'{rep["margin_cases_without_avoidance"]}; completed with it: '
                 f'{rep["completed_with_avoidance"]}'
                 + (f' ({100 * ratio:.0f} %)' if ratio is not None else ''))
    return '\n'.join(lines)


def _fmt(v) -> str:
    if v is None:
        return '-'
    if isinstance(v, float):
        return f'{v:.4g}'
    return str(v)


def scenario_clearance(rate_hz: float = RATE_HZ) -> List[Dict]:
    """Return how near each shipped scenario file comes to a joint limit, adaptation on and off.

    Its law without the limit stage (what the scenarios do without it), three periods on the
    kinematic plant: the least distance of any joint to its limit, and that joint; and the
    least distance the law's command would leave a joint after the push's look-ahead
    (joint_limits.LOOKAHEAD): the push acts where that is below joint_limit_margin +
    joint_limit_zone.
    """
    from adaptive_tracker.core.joint_limits import LOOKAHEAD
    from adaptive_tracker.sim.scenario import config_file, Scenario
    rows = []
    for robot in ROBOTS:
        for shape in ('circle', 'eight'):
            sc = Scenario.load(config_file(robot, shape))
            for adapt in (True, False):
                r = sc.robot
                arm, theta = sc.truth
                options = sc.law_options()
                options.pop('joint_limits')
                law = AdaptiveLaw(r.arm, sc.path(), r.nominal, r.q_ini, sc.config(adapt),
                                  rate_hz, **options)
                q, u, h, t = np.array(r.q_ini), np.zeros(r.n), 1.0 / rate_hz, 0.0
                lo, hi = np.array(r.q_min), np.array(r.q_max)
                nearest, joint, ahead = math.inf, 0, math.inf
                while True:
                    res = law.step(t, q.tolist(), u.tolist(), arm.fk(q, theta))
                    u = np.array(res.qdot_cmd)
                    d = np.minimum(q - lo, hi - q)
                    if d.min() < nearest:
                        nearest, joint = float(d.min()), int(np.argmin(d))
                    ahead = min(ahead, float(np.min(np.minimum(
                        q - lo + LOOKAHEAD * np.minimum(u, 0.0),
                        hi - q - LOOKAHEAD * np.maximum(u, 0.0)))))
                    if res.path_time >= PERIODS * law.path.period:
                        break
                    q, t = q + u * h, t + h
                rows.append({'robot': robot, 'path': shape, 'adaptation': adapt,
                             'nearest_limit_rad': nearest, 'joint': r.joint_names[joint],
                             'nearest_ahead_rad': ahead})
    return rows


def windup_case(case: str, reset: bool, hold: Optional[float] = None) -> Dict:
    """Run one anti-windup case (docs/derivation.md, section 12); return its figures.

    ``planar``: the planar 2-link arm (true lengths 0.5, 0.4 m, nominal 0.45, 0.44 m) from
    q = (0.3, 1.2) with joint 2 limited to [0.9, 1.6] rad; a pose target 0.1 m outwards
    from 0.5 s to 3.5 s, then back; 8 s. ``panda``: the Panda (0.10 m tool unknown) from
    q_ini, a pose target moving 0.1 m/s along (-1, 0, -0.6) for 5 s, held 2 s, back in 5 s;
    16 s. Both at 500 Hz on a kinematic plant, the controller's defaults
    (reference_max_speed 0.3 m/s, reference_max_accel 1 m/s^2). ``reset``: the Delta x_hat
    back-calculation on a cut; ``hold``: LIMIT_ADAPT_HOLD (default: the law's).
    """
    from adaptive_tracker.core import joint_limits
    from adaptive_tracker.core import law as law_module
    from adaptive_tracker.core.kinematics import PlanarArm
    from adaptive_tracker.core.reference import PoseReference
    saved = law_module.LIMIT_ANTI_WINDUP, law_module.LIMIT_ADAPT_HOLD
    law_module.LIMIT_ANTI_WINDUP = reset
    if hold is not None:
        law_module.LIMIT_ADAPT_HOLD = hold
    try:
        h = 1.0 / RATE_HZ
        if case == 'planar':
            arm, theta, nominal, q0 = PlanarArm(2), (0.5, 0.4), (0.45, 0.44), (0.3, 1.2)
            law = AdaptiveLaw(arm, PoseReference(2, 0.3, 1.0), nominal, q0,
                              LawConfig(max_joint_velocity=3.0), RATE_HZ,
                              joint_limits=([-3.0, 0.9], [3.0, 1.6]))
            x0 = np.array(arm.fk(q0, theta))
            away = x0 * (1.0 + 0.1 / np.linalg.norm(x0))

            def target(t):
                return away if 0.5 <= t < 3.5 else x0
            end, back = 8.0, 3.5
        elif case == 'panda':
            robot = load_robot('panda')
            arm, theta = robot.true_arm(None, TOOL)
            q0 = list(robot.q_ini)
            law = AdaptiveLaw(robot.arm, PoseReference(3, 0.3, 1.0), robot.nominal, q0,
                              LawConfig(max_joint_velocity=min(robot.qdot_max)), RATE_HZ,
                              **robot_law_options(robot, TOOL_BOUND))
            x0 = np.array(arm.fk(q0, theta))
            d = np.array((-1.0, 0.0, -0.6)) / math.hypot(1.0, 0.6)

            def target(t):
                return x0 + d * 0.1 * (min(t, 5.0) if t < 7.0 else max(0.0, 12.0 - t))
            end, back = 16.0, 12.0
        else:
            raise ValueError(f'unknown windup case {case!r}')
        q = np.array(q0, dtype=float)
        u = np.zeros(q.shape[0])
        out = {'case': case, 'reset': reset, 'hold_s': law_module.LIMIT_ADAPT_HOLD,
               'cut_ticks': 0, 'max_e_mm': 0.0, 'max_dx_hat_mm_s': 0.0,
               'max_joint_accel_after_release': 0.0, 'e_after_return_mm': 0.0,
               'a_hat_moved_mm': 0.0}
        a_first, last_cut = None, None
        for k in range(int(round(end / h))):
            t = k * h
            law.path.set_target(target(t).tolist())
            x = arm.fk(q.tolist(), theta)
            res = law.step(t, q.tolist(), u.tolist(), x)
            u_new = np.array(res.qdot_cmd)
            e = math.dist(x, res.x_d)
            out['max_e_mm'] = max(out['max_e_mm'], 1e3 * e)
            out['max_dx_hat_mm_s'] = max(out['max_dx_hat_mm_s'],
                                         1e3 * float(np.linalg.norm(res.dx_hat)))
            if law.limit_code & joint_limits.TASK_CUT:
                out['cut_ticks'] += 1
                last_cut = t
                if a_first is None:
                    a_first = np.array(res.a_hat)
            elif last_cut is not None:
                out['max_joint_accel_after_release'] = max(
                    out['max_joint_accel_after_release'],
                    float(np.max(np.abs(u_new - u))) / h)
            if t >= back + 2.0:
                out['e_after_return_mm'] = max(out['e_after_return_mm'], 1e3 * e)
            u = u_new
            q = q + u * h
        if a_first is not None:
            out['a_hat_moved_mm'] = 1e3 * float(np.linalg.norm(np.array(res.a_hat) - a_first))
        return out
    finally:
        law_module.LIMIT_ANTI_WINDUP, law_module.LIMIT_ADAPT_HOLD = saved


def windup_report() -> List[Dict]:
    """Both windup cases with the reset and the hold, without the reset, with a 4 ms hold."""
    return [windup_case(case, reset, hold) for case in ('planar', 'panda')
            for reset, hold in ((True, None), (False, None), (True, 0.004))]


def main(argv: Optional[List[str]] = None) -> int:
    """Run the benchmark of the command line; print the table or the JSON."""
    parser = argparse.ArgumentParser(
        prog='python -m adaptive_tracker.sim.limits',
        description='Joint position limits: random start poses and paths, with and '
        'without the avoidance term (issue 26)')
    parser.add_argument('--robot', choices=ROBOTS, default='panda')
    parser.add_argument('--cases', type=int, default=20, help='number of cases (default 20)')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--json', action='store_true',
                        help='print one JSON object (with every case) instead of the table')
    parser.add_argument('--quiet', action='store_true', help='no progress on stderr')
    parser.add_argument('--gain', type=float, default=None,
                        help='joint_limit_gain of the avoidance runs (default: its default)')
    parser.add_argument('--zone', type=float, default=None,
                        help='joint_limit_zone (default: its default)')
    parser.add_argument('--scenarios', action='store_true',
                        help='instead: how near the shipped scenario files come to a limit')
    parser.add_argument('--lookahead', type=float, default=None,
                        help="the push's look-ahead, s (default: joint_limits.LOOKAHEAD)")
    parser.add_argument('--jobs', type=int, default=1,
                        help='processes to run the cases in (default 1; same figures)')
    parser.add_argument('--case', type=int, default=None,
                        help='instead: run only case K of the drawn set, both modes; print its '
                        'JSON row')
    parser.add_argument('--k-max', type=float, default=None,
                        help="with --case: Eq. (27)'s k_max (default: its default)")
    parser.add_argument('--anti-windup', action='store_true',
                        help="the law's Delta x_hat back-calculation on a cut on "
                        '(law.LIMIT_ANTI_WINDUP; default off)')
    parser.add_argument('--windup', action='store_true',
                        help='instead: the anti-windup cases (docs/derivation.md, section 12)')
    args = parser.parse_args(argv)
    if args.lookahead is not None:
        if args.lookahead < 0:
            parser.error('--lookahead must be >= 0')
        joint_limits.LOOKAHEAD = args.lookahead
    if args.anti_windup:
        from adaptive_tracker.core import law as law_module
        law_module.LIMIT_ANTI_WINDUP = True
    if args.windup:
        for row in windup_report():
            print(json.dumps(row) if args.json else
                  f'{row["case"]:6} reset {"on " if row["reset"] else "off"} hold '
                  f'{row["hold_s"]:g} s: {row["cut_ticks"]} cut ticks, max error '
                  f'{row["max_e_mm"]:.3g} mm, max |dx_hat| {row["max_dx_hat_mm_s"]:.4g} mm/s, '
                  f'max joint accel after a cut {row["max_joint_accel_after_release"]:.4g} '
                  f'rad/s^2, error 2 s after the return {row["e_after_return_mm"]:.3g} mm, '
                  f'a_hat moved {row["a_hat_moved_mm"]:.3g} mm')
        return 0
    if args.scenarios:
        rows = scenario_clearance()
        for row in rows:
            print(json.dumps(row) if args.json else
                  f'{row["robot"]:6} {row["path"]:7} adaptation '
                  f'{"on " if row["adaptation"] else "off"}: {row["nearest_limit_rad"]:.4f} rad '
                  f'from a limit ({row["joint"]}); after the look-ahead '
                  f'{row["nearest_ahead_rad"]:.4f} rad')
        return 0
    if args.cases < 1:
        parser.error('--cases must be >= 1')
    if args.case is not None:
        if not 0 <= args.case < args.cases:
            parser.error('--case must be in [0, --cases)')
        robot = load_robot(args.robot)
        rng = random.Random(args.seed)
        drawn = [draw_case(robot, rng, LawConfig().joint_limit_margin)
                 for _ in range(args.case + 1)]
        row = dict(drawn[-1], case=args.case)
        for mode, avoid in (('without', False), ('with_', True)):
            row[mode] = run_case(robot, drawn[-1],
                                 law_config(robot, avoid, args.gain, args.zone, args.k_max))
        print(json.dumps(row))
        return 0

    def progress(msg):
        if not args.quiet:
            print(msg, file=sys.stderr, flush=True)

    if args.jobs < 1:
        parser.error('--jobs must be >= 1')
    rep = benchmark(args.robot, args.cases, args.seed, progress, args.gain, args.zone,
                    args.jobs)
    if args.json:
        print(json.dumps(rep))
    else:
        print(format_report(rep))
    return 0


if __name__ == '__main__':
    sys.exit(main())
