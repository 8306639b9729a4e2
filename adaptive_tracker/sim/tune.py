"""Gain study: the law's gains for an arm, path and rate, over a Monte-Carlo of the model error.

``python -m adaptive_tracker.sim.tune --path circle,cardioid --rate 1000`` evaluates each
candidate gain set with the batch simulator (:func:`adaptive_tracker.sim.batch.run_batch`,
the law line by line, vectorised over draws) on every path, and keeps it only if it meets
the constraints:

* stable at ``--min-rate`` and above by the law's own check (:func:`stable_rate_range`, which
  must hold for a Jacobian gain mismatch J J_hat^+ = rho I, rho in [0.5, 2]); the stability
  margin reported is the lowest rate that check accepts;
* no draw's command saturates at ``max_joint_velocity`` and no command entry changes by more
  than ``--max-accel`` x h from one tick to the next;
* every draw's joints back within ``--q-return`` of q_ini at each period end (Eq. 27).

The objective is the worst, over the paths, of the 95th percentile over draws of max |e|
after the first period (path time >= T, ``--periods`` periods run).  The draws: the true
arm is the paper's (so the path is reachable and starts where the arm is) and the
controller's nominal lengths are off by up to +-``--spread`` of each true length, uniformly;
optional white measurement noise (``--noise-x``, ``--noise-q``).  Transport delays are not
modelled here: the node plans them away (``command_latency``), and the live run
(``bash scripts/run --params tuned.yaml``) is the check of what is left.

Search: a Latin hypercube over the log of each gain (60 % of ``--budget``; the paper's gains
and the node defaults are its first two points), then a pattern search in log space around
the best feasible point (the rest): cheap, deterministic with ``--seed``, robust to the
noisy, constraint-ridden objective, and each candidate is one batch run.  Ctrl-C stops it:
the best so far is written.  The output folder holds ``tuned.yaml`` (the recommended gains,
loadable by the nodes as is), ``candidates.csv`` and ``pareto.png`` (the fronts: error after
T against peak joint speed and against the lowest stable rate; needs matplotlib).
"""

import argparse
from dataclasses import dataclass, field, replace
import math
from pathlib import Path
import sys
import time
from typing import Callable, Dict, List, Optional, Sequence

import numpy as np

from adaptive_tracker.core import params
from adaptive_tracker.core.law import LawConfig, LawError, MAX_RATE, stable_rate_range
from adaptive_tracker.sim.batch import run_batch
from adaptive_tracker.sim.progress import Progress

#: Searched gains: (name, low, high), sampled uniformly in log(value).
SPACE = (('k1', 5.0, 500.0), ('k2', 1.0, 200.0), ('k3', 1.0, 1e4), ('gamma', 1.0, 3000.0),
         ('k_max', 1.0, 50.0), ('lam', 5.0, 500.0), ('smooth_start_duration', 0.2, 2.0))
NAMES = tuple(name for name, _, _ in SPACE)
LHS_SHARE = 0.6            # of the budget; the rest refines the best feasible point
STEP0, STEP_MIN = 0.5, 0.05    # pattern-search step in log(value): start, stop
ROBOTS = ('planar4', 'panda', 'ur5')
SPATIAL_PATHS = ('circle', 'eight')   # the scenario files config/<robot>_<path>.yaml
LOG_EVERY = 10             # without a terminal: a progress line every this many candidates


class TuneError(ValueError):
    """A scenario the study cannot run."""


@dataclass(frozen=True)
class Scenario:
    """What a candidate is judged on (see the module docstring)."""

    paths: Sequence[str] = ('circle',)
    robot: str = 'planar4'
    rate_hz: float = 1000.0
    draws: int = 200
    spread: float = 0.2
    periods: int = 3
    min_rate_hz: float = 250.0
    max_accel: float = 100.0      # rad/s^2: per-tick command change <= max_accel / rate
    q_return: float = 5e-3        # rad
    noise_x: float = 0.0          # m
    noise_q: float = 0.0          # rad
    seed: int = 0
    base: LawConfig = field(default_factory=LawConfig)   # everything that is not searched
    task: str = 'position'        # pose: the orientation too (spatial arms, issue 28)
    max_orientation_error: float = 1e-3   # rad: task pose, every draw's after T

    def nominals(self) -> np.ndarray:
        """Return the (draws, l) nominal lengths: the truth scaled by 1 + U(-spread, spread).

        A spatial robot: (draws, offsets + 1) scale factors of the scenario file's true offsets
        and tool (the first draw is the file's own case, factors 1).
        """
        rng = np.random.default_rng(self.seed)
        if self.robot != 'planar4':
            from adaptive_tracker.sim import scenario
            sc = scenario.Scenario.load(scenario.config_file(self.robot, self.paths[0]))
            k = len(sc.plant['true_offsets']) + 1
            f = 1.0 + rng.uniform(-self.spread, self.spread, (self.draws, k))
            f[0] = 1.0
            return f
        truth = np.array(params.PAPER_A_TRUE)
        return truth * (1.0 + rng.uniform(-self.spread, self.spread, (self.draws, len(truth))))


@dataclass
class Candidate:
    """One evaluated gain set."""

    gains: Dict[str, float]
    feasible: bool = False
    why: List[str] = field(default_factory=list)       # the constraints it breaks
    error: float = math.inf        # m: worst over paths of p95 max |e| after T
    peak_error: float = math.inf   # m: worst over paths of p95 whole-run max |e|
    a_error: float = math.inf      # m: worst p95 |a_hat - a| at the end
    peak_qdot: float = math.inf    # rad/s: largest command of any draw
    peak_du: float = math.inf      # rad/s: largest per-tick command change of any draw
    q_return: float = math.inf     # rad: largest ||q(kT) - q_ini|| of any draw
    orientation_error: float = 0.0  # rad: task pose, largest orientation error after T
    lowest_rate: float = math.inf  # Hz: the lowest rate the law's check accepts
    per_path: Dict[str, Dict[str, float]] = field(default_factory=dict)


def lowest_stable_rate(config: LawConfig, lo: float = 1.0, hi: float = MAX_RATE) -> float:
    """Return the lowest rate (Hz, to 0.1 %) that ``stable_rate_range`` accepts, inf if none."""
    if stable_rate_range(config, hi) is not None:
        return math.inf
    if stable_rate_range(config, lo) is None:
        return lo
    while hi / lo > 1.001:
        mid = math.sqrt(lo * hi)
        lo, hi = (lo, mid) if stable_rate_range(config, mid) is None else (mid, hi)
    return hi


def config_of(gains: Dict[str, float], base: LawConfig) -> LawConfig:
    """Return ``base`` with ``gains``; raise LawError outside the parameter table's ranges."""
    return replace(base, **gains)


def evaluate(gains: Dict[str, float], sc: Scenario, nominals: np.ndarray) -> Candidate:
    """Run every path's batch with ``gains``; fill the metrics and the broken constraints."""
    cand = Candidate(dict(gains))
    try:
        cfg = config_of(gains, sc.base)
    except LawError as err:
        cand.why.append(str(err))
        return cand
    cand.lowest_rate = lowest_stable_rate(cfg)
    if cand.lowest_rate > sc.min_rate_hz or cand.lowest_rate > sc.rate_hz:
        cand.why.append(f'unstable below {cand.lowest_rate:.4g} Hz')
        return cand
    if sc.robot != 'planar4':
        return _evaluate_spatial(cand, cfg, sc, nominals)
    truth = np.tile(params.PAPER_A_TRUE, (len(nominals), 1))
    n_sat = 0
    for path in sc.paths:
        res = run_batch(truth, path, rate_hz=sc.rate_hz, periods=sc.periods,
                        smooth_start=cfg.smooth_start, a_nominal=nominals, config=cfg,
                        noise_x_std=sc.noise_x, noise_q_std=sc.noise_q, seed=sc.seed)
        if not res.finite.all():
            cand.why.append(f'{path}: {int((~res.finite).sum())} draws not finite')
            return cand
        m = dict(error=float(np.percentile(res.max_e_after, 95)),
                 peak_error=float(np.percentile(res.max_e, 95)),
                 a_error=float(np.percentile(res.a_err, 95)),
                 peak_qdot=float(res.max_qdot.max()), peak_du=float(res.max_du.max()),
                 q_return=float(res.q_return.max()))
        cand.per_path[path] = m
        n_sat += int((res.n_saturated > 0).sum())
    return _judge(cand, sc, n_sat, f'saturate at {sc.base.max_joint_velocity:g} rad/s')


def _judge(cand: Candidate, sc: Scenario, n_sat: int, saturation: str) -> Candidate:
    """Take each metric's worst over ``cand.per_path`` and list the broken constraints."""
    for k in ('error', 'peak_error', 'a_error', 'peak_qdot', 'peak_du', 'q_return'):
        setattr(cand, k, max(m[k] for m in cand.per_path.values()))
    if n_sat:
        cand.why.append(f'{n_sat} draws {saturation}')
    if cand.peak_du > sc.max_accel / sc.rate_hz:
        cand.why.append(f'command change {cand.peak_du:.3g} rad/s per tick > '
                        f'{sc.max_accel / sc.rate_hz:.3g}')
    if cand.q_return > sc.q_return:
        cand.why.append(f'joint return {cand.q_return:.3g} rad > {sc.q_return:g}')
    cand.orientation_error = max(m.get('orientation_error', 0.0)
                                 for m in cand.per_path.values())
    if cand.orientation_error > sc.max_orientation_error:
        cand.why.append(f'orientation error {cand.orientation_error * 1e3:.3g} mrad > '
                        f'{sc.max_orientation_error * 1e3:g}')
    cand.feasible = not cand.why
    return cand


def _evaluate_spatial(cand: Candidate, cfg: LawConfig, sc: Scenario,
                      factors: np.ndarray) -> Candidate:
    """Judge a spatial arm's candidate with the scalar scenario simulator, draw by draw.

    Each draw scales the scenario file's true offsets and tool by its factors; the path
    starts at the true arm's position (``path_start: current``).  The command change per
    tick is not recorded by that simulator: that constraint is not checked here.  With task
    pose the law tracks the orientation too (hold) and every draw's orientation error after
    T, judged by yourdfpy's FK, must stay within ``max_orientation_error``.
    """
    from dataclasses import replace as dc_replace

    from adaptive_tracker.sim import scenario, simulate

    n_sat = 0
    for path in sc.paths:
        base = scenario.Scenario.load(scenario.config_file(sc.robot, path))
        ctrl = dict(base.controller, **{k: getattr(cfg, k) for k in NAMES})
        offsets = np.asarray(base.plant['true_offsets'], dtype=float)
        tool = float(base.plant.get('tool', 0.0))
        rows = []
        for f in factors:
            truth = base.robot.true_arm(tuple(offsets * f[:-1]), tool * f[-1])
            case = dc_replace(base, controller=ctrl, truth=truth)
            try:
                rows.append(simulate.run_scenario(
                    case, sc.rate_hz, True, sc.periods,
                    task=None if sc.task == 'position' else {'task': sc.task}))
            except (scenario.ScenarioError, LawError) as err:
                cand.why.append(f'{path}: {err}')
                return cand
        err = [r['max_e_after_T_mm'] * 1e-3 for r in rows]
        if not np.all(np.isfinite(err)):
            cand.why.append(f'{path}: a draw is not finite')
            return cand
        ratio = [max(v / lim for v, lim in zip(r['peak_joint_speed_rad_s'],
                                               r['joint_speed_limit_rad_s'])) for r in rows]
        m = dict(error=float(np.percentile(err, 95)),
                 peak_error=float(np.percentile([r['peak_e_mm'] * 1e-3 for r in rows], 95)),
                 a_error=float(np.percentile([r['theta_err_observable_m'] for r in rows], 95)),
                 peak_qdot=float(max(max(r['peak_joint_speed_rad_s']) for r in rows)),
                 peak_du=0.0,      # not recorded: the command-change check cannot fail
                 q_return=float(max(max(r['q_return_each_period_rad']) for r in rows)))
        if sc.task == 'pose':
            m['orientation_error'] = 1e-3 * max(r['max_orientation_error_mrad'] for r in rows)
        cand.per_path[path] = m
        n_sat += sum(x >= 1.0 - 1e-9 for x in ratio)
    return _judge(cand, sc, n_sat, 'reach a joint speed limit')


def latin_hypercube(n: int, d: int, rng: np.random.Generator) -> np.ndarray:
    """Return n points in [0, 1)^d, one in each of n strata of every coordinate."""
    u = (rng.random((n, d)) + np.arange(n)[:, None]) / n
    for j in range(d):
        u[:, j] = u[rng.permutation(n), j]
    return u


def _gains(z: np.ndarray) -> Dict[str, float]:
    """Map a point of [0, 1]^d (log scale) to gains."""
    out = {}
    for (name, lo, hi), v in zip(SPACE, np.clip(z, 0.0, 1.0)):
        out[name] = float(np.round(math.exp(math.log(lo) + v * math.log(hi / lo)), 4))
    return out


def _point(gains: Dict[str, float]) -> np.ndarray:
    return np.array([math.log(gains[n] / lo) / math.log(hi / lo) for n, lo, hi in SPACE])


def better(a: Candidate, b: Optional[Candidate]) -> bool:
    """Feasible beats infeasible; then the lower objective."""
    if b is None:
        return True
    if a.feasible != b.feasible:
        return a.feasible
    return a.error < b.error


@dataclass
class Study:
    """Every candidate in evaluation order, the best, and whether Ctrl-C cut it short."""

    candidates: List[Candidate]
    best: Optional[Candidate]
    interrupted: bool = False


def search(sc: Scenario, budget: int,
           on_candidate: Callable[[Candidate, int], None] = lambda c, k: None) -> Study:
    """Latin hypercube, then pattern search around the best feasible point (module docstring)."""
    if budget < 2:
        raise TuneError(f'budget must be >= 2 candidates, got {budget}')
    rng = np.random.default_rng(sc.seed)
    nominals = sc.nominals()
    study = Study([], None)
    seen = set()

    def run(gains) -> Optional[Candidate]:
        key = tuple(gains[n] for n in NAMES)
        if key in seen or len(study.candidates) >= budget:
            return None
        seen.add(key)
        cand = evaluate(gains, sc, nominals)
        study.candidates.append(cand)
        if better(cand, study.best):
            study.best = cand
        on_candidate(cand, len(study.candidates))
        return cand

    searched = set(NAMES)
    paper = {k: v for k, v in LawConfig.paper().__dict__.items() if k in searched}
    default = {k: v for k, v in LawConfig().__dict__.items() if k in searched}
    n_lhs = max(2, int(LHS_SHARE * budget))
    try:
        run(paper)
        run(default)
        for z in latin_hypercube(n_lhs - 2, len(SPACE), rng):
            run(_gains(z))
        step = STEP0
        while len(study.candidates) < budget and step >= STEP_MIN and study.best is not None:
            centre = _point(study.best.gains)
            improved = False
            for j in rng.permutation(len(SPACE)):
                for sign in (1.0, -1.0):
                    z = centre.copy()
                    z[j] += sign * step / math.log(SPACE[j][2] / SPACE[j][1])
                    before = study.best
                    if run(_gains(z)) is not None and study.best is not before:
                        improved = True
                        break
                if improved or len(study.candidates) >= budget:
                    break
            if not improved:
                step /= 2.0
    except KeyboardInterrupt:
        study.interrupted = True
    return study


def pareto(cands: Sequence[Candidate], other: Callable[[Candidate], float]) -> List[Candidate]:
    """Return the feasible candidates no other beats on both error and ``other`` (lower wins)."""
    ok = sorted((c for c in cands if c.feasible), key=lambda c: (c.error, other(c)))
    front, best_other = [], math.inf
    for c in ok:
        if other(c) < best_other:
            front.append(c)
            best_other = other(c)
    return front


def to_yaml(cand: Candidate, sc: Scenario) -> str:
    """Return a parameter file for the controller node with the candidate's gains."""
    lines = ['# Recommended by `python -m adaptive_tracker.sim.tune` (docs/tuning.md):',
             f'#   {sc.robot}, paths {",".join(sc.paths)} at {sc.rate_hz:g} Hz, {sc.draws} draws '
             f'within +-{sc.spread:.0%}, seed {sc.seed};',
             f'#   p95 max |e| after T {cand.error * 1e3:.4g} mm, peak joint speed '
             f'{cand.peak_qdot:.3g} rad/s, stable down to {cand.lowest_rate:.4g} Hz.',
             'adaptive_tracker:', '  ros__parameters:',
             f'    rate_hz: {float(sc.rate_hz)!r}        # the rate these gains were chosen for']
    if sc.task != 'position':
        lines.append(f'    task: {sc.task}        # judged with the orientation tracked too')
    for name in NAMES:
        lines.append(f'    {name}: {float(cand.gains[name])!r}')
    return '\n'.join(lines) + '\n'


def table(cands: Sequence[Candidate], sc: Scenario) -> str:
    """Render candidates: gains, objective and constraint figures, one line each."""
    head = ''.join(f'{n[:8]:>9}' for n in NAMES)
    rows = [f'{head} {"e>T mm":>9} {"peak mm":>8} {"qd max":>7} {"f_min Hz":>9} {"a_err mm":>9}']
    for c in cands:
        rows.append(''.join(f'{c.gains[n]:9.4g}' for n in NAMES)
                    + f' {c.error * 1e3:9.4f} {c.peak_error * 1e3:8.3f} {c.peak_qdot:7.3f}'
                    f' {c.lowest_rate:9.4g} {c.a_error * 1e3:9.4f}')
    return '\n'.join(rows)


def write_csv(cands: Sequence[Candidate], path: Path) -> None:
    """Write every candidate: gains, metrics, feasibility and the broken constraints."""
    cols = ['error', 'peak_error', 'a_error', 'peak_qdot', 'peak_du', 'q_return', 'lowest_rate']
    out = [','.join([*NAMES, *cols, 'feasible', 'why'])]
    for c in cands:
        why = '; '.join(c.why).replace(',', ' ')
        out.append(','.join([*(f'{c.gains[n]:.6g}' for n in NAMES),
                             *(f'{getattr(c, k):.6g}' for k in cols), str(c.feasible), why]))
    path.write_text('\n'.join(out) + '\n')


def write_plot(study: Study, best: Optional[Candidate], sc: Scenario,
               path: Path) -> Optional[str]:
    """Draw both fronts into ``path``; return why not if matplotlib is missing."""
    try:
        import matplotlib
        matplotlib.use('Agg')
        import matplotlib.pyplot as plt
    except ImportError:
        return 'matplotlib is not installed (pip install matplotlib): no pareto.png'
    ok = [c for c in study.candidates if c.feasible]
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, (label, key) in zip(axes, (
            ('peak joint speed (rad/s)', lambda c: c.peak_qdot),
            ('lowest stable rate (Hz)', lambda c: c.lowest_rate))):
        ax.scatter([key(c) for c in ok], [c.error * 1e3 for c in ok], s=12, c='0.6',
                   label='feasible candidates')
        front = pareto(study.candidates, key)
        ax.plot([key(c) for c in front], [c.error * 1e3 for c in front], 'o-', c='C3',
                label='Pareto front')
        if best is not None:
            ax.plot([key(best)], [best.error * 1e3], '*', ms=14, c='C2', label='recommended')
        ax.set_xlabel(label)
        ax.set_ylabel('p95 max |e| after T (mm)')
        ax.set_yscale('log')
        ax.grid(True, which='both', alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f'gain study: {",".join(sc.paths)}, {sc.rate_hz:g} Hz, {sc.draws} draws '
                 f'+-{sc.spread:.0%}')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return None


def verify(cand: Candidate, sc: Scenario) -> List[str]:
    """Re-run the recommended gains at ``min_rate_hz`` too: lines for the report."""
    lines = []
    for rate in sorted({sc.rate_hz, sc.min_rate_hz}, reverse=True):
        c = evaluate(cand.gains, replace(sc, rate_hz=rate), sc.nominals())
        for path, m in c.per_path.items():
            lines.append(f'  {path:9s} {rate:7g} Hz: p95 max |e| after T '
                         f'{m["error"] * 1e3:.4f} mm, '
                         f'peak {m["peak_error"] * 1e3:.3f} mm, joint speed <= '
                         f'{m["peak_qdot"]:.3f} rad/s, q return <= {m["q_return"]:.2g} rad, '
                         f'p95 |a_hat - a| {m["a_error"] * 1e3:.3g} mm'
                         + ('' if c.feasible else f'  [breaks: {"; ".join(c.why)}]'))
    return lines


def recommend(study: Study, sc: Scenario) -> Optional[Candidate]:
    """Return the best feasible candidate that stays feasible when run at ``min_rate_hz``.

    The law's check is about the error loop; the adaptation's own discretisation is checked
    here by running the batch at the lowest rate the gains must serve.
    """
    low = replace(sc, rate_hz=sc.min_rate_hz)
    for cand in sorted((c for c in study.candidates if c.feasible), key=lambda c: c.error):
        if sc.min_rate_hz >= sc.rate_hz or evaluate(cand.gains, low, sc.nominals()).feasible:
            return cand
    return None


def sensitivity(cand: Candidate, sc: Scenario, factors=(0.5, 2.0)) -> List[str]:
    """Return what each gain trades: the candidate with one gain scaled by each factor."""
    nominals = sc.nominals()
    lines = [f'{"gain":>22} {"e>T mm":>9} {"peak mm":>8} {"qd max":>7} {"f_min Hz":>9}'
             f' {"a_err mm":>9}  feasible']
    for name in NAMES:
        for f in factors:
            g = dict(cand.gains, **{name: cand.gains[name] * f})
            c = evaluate(g, sc, nominals)
            label = f'{name} x {f:g} = {g[name]:.4g}'
            lines.append(f'{label:>22} {c.error * 1e3:9.4f} {c.peak_error * 1e3:8.3f} '
                         f'{c.peak_qdot:7.3f} {c.lowest_rate:9.4g} {c.a_error * 1e3:9.4f}  '
                         + ('yes' if c.feasible else 'no: ' + '; '.join(c.why)))
    return lines


def main(argv=None) -> int:
    """Command line: run the study, print the fronts, write tuned.yaml (see module docstring)."""
    ap = argparse.ArgumentParser(prog='tune', description=__doc__.split('\n')[0])
    ap.add_argument('--robot', default='planar4', help=f'arm to tune for: {", ".join(ROBOTS)}')
    ap.add_argument('--path', default='circle',
                    help='path, or comma-separated paths judged together (circle,cardioid)')
    ap.add_argument('--rate', type=float, default=None,
                    help='control rate, Hz (default 1000 planar, 500 spatial)')
    ap.add_argument('--budget', type=int, default=60, help='candidates to evaluate')
    ap.add_argument('--draws', type=int, default=None,
                    help='Monte-Carlo draws per candidate (default 200 planar, 20 spatial)')
    ap.add_argument('--spread', type=float, default=None,
                    help='planar: nominal lengths within +-spread (fraction, default 0.2) of '
                         'the true ones; spatial: true offsets and tool within +-spread '
                         "(default 0.05) of the scenario file's")
    ap.add_argument('--periods', type=int, default=3)
    ap.add_argument('--min-rate', type=float, default=250.0,
                    help='lowest rate the gains must be stable at, Hz')
    ap.add_argument('--max-accel', type=float, default=Scenario.max_accel,
                    help='limit of the per-tick command change x rate, rad/s^2')
    ap.add_argument('--q-return', type=float, default=Scenario.q_return,
                    help='largest ||q(kT) - q_ini|| at a period end, rad')
    ap.add_argument('--noise-x', type=float, default=0.0, help='position noise std, m')
    ap.add_argument('--noise-q', type=float, default=0.0, help='joint noise std, rad')
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--task', choices=('position', 'pose'), default='position',
                    help='pose: the law tracks the orientation too (spatial robots; issue 28), '
                    'and each draw must keep it within --max-orientation-error after T')
    ap.add_argument('--max-orientation-error', type=float, default=1.0, metavar='MRAD',
                    help='with --task pose: largest orientation error after T, mrad')
    ap.add_argument('--no-sensitivity', dest='sensitivity', action='store_false',
                    help='skip the one-gain-at-a-time table around the recommendation')
    ap.add_argument('--out', type=Path, default=Path('runs/tune'),
                    help='folder for tuned.yaml, candidates.csv, pareto.png')
    args = ap.parse_args(argv)
    if args.robot not in ROBOTS:
        print(f'tune: unknown robot {args.robot!r}; known: {", ".join(ROBOTS)}',
              file=sys.stderr)
        return 2
    paths = tuple(p for p in args.path.split(',') if p)
    spatial = args.robot != 'planar4'
    if args.task == 'pose' and not spatial:
        print('tune: --task pose needs a spatial robot (panda, ur5)', file=sys.stderr)
        return 2
    known = SPATIAL_PATHS if spatial else params.spec(params.CONTROLLER_PARAMS, 'path').choices
    if args.rate is None:
        args.rate = 500.0 if spatial else 1000.0
    if args.draws is None:
        args.draws = 20 if spatial else 200
    if args.spread is None:
        args.spread = 0.05 if spatial else 0.2
    bad = [p for p in paths if p not in known]
    if bad or not paths:
        print(f'tune: unknown path {bad or args.path!r}; known: {", ".join(known)}',
              file=sys.stderr)
        return 2
    if args.draws < 1 or args.periods < 2 or args.rate <= 0 or args.min_rate <= 0:
        print('tune: need --draws >= 1, --periods >= 2 (error after T), rates > 0',
              file=sys.stderr)
        return 2
    sc = Scenario(paths=paths, robot=args.robot, rate_hz=args.rate, draws=args.draws,
                  spread=args.spread, periods=args.periods, min_rate_hz=args.min_rate,
                  max_accel=args.max_accel, q_return=args.q_return, noise_x=args.noise_x,
                  noise_q=args.noise_q, seed=args.seed, task=args.task,
                  max_orientation_error=args.max_orientation_error * 1e-3)
    drawn = ('true offsets and tool within' if spatial else 'nominal within') + \
        f' +-{args.spread:.0%} of the ' + ("scenario file's" if spatial else 'true lengths')
    print(f'gain study: {args.robot}, task {args.task}, paths {",".join(paths)}, '
          f'{args.rate:g} Hz, '
          f'{args.budget} candidates x {args.draws} draws ({drawn}), {args.periods} periods, '
          f'stable down to {args.min_rate:g} Hz')
    bar = Progress(args.budget, 'tune:')
    t0 = time.perf_counter()

    def shown(cand: Candidate, k: int) -> None:
        if cand.feasible and (not study_best or cand.error * 1e3 < study_best[0]):
            study_best[:] = [cand.error * 1e3]
        what = f'best p95 after T {study_best[0]:.4f} mm' if study_best else 'none feasible'
        bar.step(what)
        if not bar.enabled and (k % LOG_EVERY == 0 or k == args.budget):
            print(f'tune: {k}/{args.budget} candidates, {time.perf_counter() - t0:.0f} s, '
                  f'{what}', file=sys.stderr, flush=True)

    study_best: List[float] = []
    try:
        study = search(sc, args.budget, shown)
    except TuneError as err:
        bar.close()
        print(f'tune: {err}', file=sys.stderr)
        return 2
    bar.close()
    wall = time.perf_counter() - t0
    n_ok = sum(c.feasible for c in study.candidates)
    print(f'{len(study.candidates)} candidates in {wall:.0f} s, {n_ok} feasible'
          + ('  (interrupted: best so far)' if study.interrupted else ''))
    args.out.mkdir(parents=True, exist_ok=True)
    write_csv(study.candidates, args.out / 'candidates.csv')
    best = recommend(study, sc)
    if best is None:
        print(f'no candidate is feasible at {sc.rate_hz:g} Hz and at {sc.min_rate_hz:g} Hz: '
              'see candidates.csv for what each one breaks at the first')
        if study.best is not None and study.best.feasible:
            low = evaluate(study.best.gains, replace(sc, rate_hz=sc.min_rate_hz), sc.nominals())
            print(f'the best at {sc.rate_hz:g} Hz breaks at {sc.min_rate_hz:g} Hz: '
                  + '; '.join(low.why))
        return 130 if study.interrupted else 1
    for label, key in (('peak joint speed', lambda c: c.peak_qdot),
                       ('lowest stable rate', lambda c: c.lowest_rate)):
        print(f'\nPareto front, error after T against {label}:')
        print(table(pareto(study.candidates, key), sc))
    print('\nrecommended:')
    print(table([best], sc))
    for line in verify(best, sc):
        print(line)
    paper = study.candidates[0]
    if paper.per_path:
        print(f'  paper gains for comparison: p95 max |e| after T {paper.error * 1e3:.4f} mm')
    if args.sensitivity:
        print(f'\nwhat each gain trades (one at a time around the recommendation, '
              f'{sc.rate_hz:g} Hz):')
        for line in sensitivity(best, sc):
            print(line)
    (args.out / 'tuned.yaml').write_text(to_yaml(best, sc))
    why = write_plot(study, best, sc, args.out / 'pareto.png')
    print(f'\nwrote {args.out / "tuned.yaml"}, {args.out / "candidates.csv"}'
          + (f', {args.out / "pareto.png"}' if why is None else f' ({why})'))
    return 130 if study.interrupted else 0


if __name__ == '__main__':
    sys.exit(main())
