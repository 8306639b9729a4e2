"""Many independent closed loops at once: the discrete law and the plant vectorised over runs.

``run_batch(a_true)`` with ``a_true`` of shape (N, l) simulates N copies of
:func:`adaptive_tracker.sim.simulate.run` (planar arm, kinematic plant q_dot = u held over each
period, no measurement faults) in lock step: every run has the same clock, path time, x_d
and repeatability weight, so those are computed once per tick, and every per-run quantity
(q, u, a_hat, the filter states, e, Delta x_hat) is an (N, ...) array.  The law is
:meth:`AdaptiveLaw.step <adaptive_tracker.core.law.AdaptiveLaw.step>` line by line (priming,
exact error-model step, semi-implicit Eq. (26d), projection, damped pseudo-inverse at the
predicted midpoint, saturation), with the 2 x 2 solves in closed form: the test
``test/test_batch.py`` pins it to the scalar traces run by run.

``monte_carlo(n_runs)`` draws the true lengths uniformly within +-``spread`` of the paper's
and returns per-run metrics; ``python -m adaptive_tracker.sim.batch`` prints their summary.
"""

import argparse
from dataclasses import dataclass
import math
import sys
import time
from typing import Callable, Dict, Optional, Sequence, Tuple

import numpy as np

from adaptive_tracker.core import params
from adaptive_tracker.core.law import (
    ErrorModel,
    LawConfig,
    LawError,
    repeat_weight,
    ServoModel,
    stable_rate_range,
)
from adaptive_tracker.core.paths import make_path, PathClock
from adaptive_tracker.core.plant import servo_time_constant
from adaptive_tracker.sim.progress import Progress


def paper_arm(n: int) -> Tuple[Tuple[float, ...], Tuple[float, ...], Tuple[float, ...]]:
    """Return (a_true, a_nominal, q_ini) of an n-link planar arm that folds like the paper's.

    Each of the paper's four links (Sec. 4.1) is split into n // 4 or n // 4 + 1 collinear
    pieces; the first piece of each link takes the paper's joint angle, the others 0.  So for
    any n >= 4 the arm starts at the paper's pose, x(0) = x_d(0) of the circle.
    """
    if not isinstance(n, int) or n < 4:
        raise ValueError(f'paper_arm needs an integer n >= 4, got {n!r}')
    counts = [n // 4 + (1 if i < n % 4 else 0) for i in range(4)]
    a_true, a_nom, q_ini = [], [], []
    for k, at, an, qi in zip(counts, params.PAPER_A_TRUE, params.PAPER_A_NOMINAL,
                             params.PAPER_Q_INI):
        a_true += [at / k] * k
        a_nom += [an / k] * k
        q_ini += [qi] + [0.0] * (k - 1)
    return tuple(a_true), tuple(a_nom), tuple(q_ini)


@dataclass
class BatchResult:
    """Per-run metrics of a batch (arrays over runs), and the full traces if recorded.

    Errors are the true |x - x_d| in m; ``max_e_after`` is over path times >= ``settle``.
    """

    t: np.ndarray            # (K,) tick times, s
    s: np.ndarray            # (K,) path times, s
    max_e: np.ndarray        # (N,)
    max_e_after: np.ndarray  # (N,)
    rms_e: np.ndarray        # (N,)
    a_hat: np.ndarray        # (N, l) final estimate
    a_err: np.ndarray        # (N,) |a_hat - a_true| at the end
    q_end: np.ndarray        # (N, n) joints at the last tick
    max_qdot: np.ndarray     # (N,) largest |command|
    max_du: np.ndarray       # (N,) largest change of a command entry from one tick to the next
    q_return: np.ndarray     # (N,) largest ||q(kT) - q_ini|| over the period ends k = 1, 2, ...
    n_saturated: np.ndarray  # (N,) ticks with a saturated command
    finite: np.ndarray       # (N,) bool: the run never produced a non-finite value
    settle: float
    trace: Optional[Dict[str, np.ndarray]] = None   # e, q, u, a_hat, dx_hat: (K, N, .); V


def _fk_parts(q: np.ndarray):
    th = np.cumsum(q, axis=1)
    return np.cos(th), np.sin(th)


def _suffix(v: np.ndarray) -> np.ndarray:
    """Return the sums over i >= j along axis 1 (the Jacobian columns of a planar arm)."""
    return np.cumsum(v[:, ::-1], axis=1)[:, ::-1]


def _solve_gram(M0, M1, c, b0, b1):
    """Solve (I + c M M^T) z = b per run; M's rows M0, M1 are (N, l): the 2 x 2 in closed form."""
    a = 1.0 + c * np.einsum('ij,ij->i', M0, M0)
    bb = c * np.einsum('ij,ij->i', M0, M1)
    d = 1.0 + c * np.einsum('ij,ij->i', M1, M1)
    det = a * d - bb * bb
    return (d * b0 - bb * b1) / det, (a * b1 - bb * b0) / det


def run_batch(a_true, path_name: str = 'circle', *, adapt: bool = True, repeat: bool = True,
              rate_hz: float = 1000.0, smooth_start: bool = False, periods: float = 1,
              config: Optional[LawConfig] = None,
              a_nominal: Sequence[float] = params.PAPER_A_NOMINAL,
              q_ini: Sequence[float] = params.PAPER_Q_INI, settle: Optional[float] = None,
              record: bool = False, path=None,
              progress: Optional[Callable[[float], None]] = None,
              noise_x_std: float = 0.0, noise_q_std: float = 0.0,
              seed: int = 0, servo_hz: float = 0.0) -> BatchResult:
    """Simulate one closed loop per row of ``a_true`` (N x l) until path time ``periods`` T.

    Arguments mean what they mean for :func:`adaptive_tracker.sim.simulate.run`; ``settle``
    (s of path time, default: one period, or half of it for a one-period run) is where
    ``max_e_after`` starts; ``record`` keeps the per-tick traces (memory K x N x n);
    ``progress`` is called with the fraction of the path time done, every 100 ticks.
    ``a_nominal`` is one vector for every run or one row per run (N x l): the controller's
    nominal lengths, its start value of a_hat and the centre of its estimate box.
    ``noise_x_std`` / ``noise_q_std`` (m, rad) add white Gaussian noise, drawn with ``seed``,
    to the measured position and joints the law sees (the error metrics stay true errors).
    ``servo_hz`` > 0: the arm's joint velocity loop of that bandwidth, as in ``run``; the law
    then plans for ``config.actuator_time_constant`` (docs/derivation.md, section 9). The
    online estimate of section 10 is not vectorised: with a servo and a time constant of 0,
    ``config.estimate_actuator_lag`` must be off (the law as before issue 17).
    """
    a_true = np.atleast_2d(np.asarray(a_true, dtype=float))
    n_runs, n = a_true.shape
    a_nom = np.asarray(a_nominal, dtype=float)
    q0 = np.asarray(q_ini, dtype=float)
    if a_nom.shape not in ((n,), (n_runs, n)) or q0.shape != (n,):
        raise LawError(f'a_nominal (one vector or one row per run) and q_ini must have {n} '
                       'entries like a_true rows')
    if not (noise_x_std >= 0.0 and noise_q_std >= 0.0):
        raise LawError('noise_x_std and noise_q_std must be >= 0')
    rng = np.random.default_rng(seed)
    path = path or make_path(path_name)
    cfg = config or LawConfig.paper()
    c = LawConfig(**{**cfg.__dict__, 'adaptation': adapt, 'repeatability': repeat,
                     'smooth_start': smooth_start})
    why = stable_rate_range(c, rate_hz)
    if why:
        raise LawError(why)
    T_arm = servo_time_constant(servo_hz)
    if T_arm and not c.actuator_time_constant and c.estimate_actuator_lag:
        raise LawError('run_batch does not estimate the servo time constant: set '
                       'actuator_time_constant, or estimate_actuator_lag=False')
    h = 1.0 / rate_hz
    lead = ServoModel.make(c.actuator_time_constant, h) if c.actuator_time_constant else None
    beta_arm = math.exp(-h / T_arm) if T_arm else 0.0
    em = ErrorModel(c.k1 * c.k2 + c.k3, c.k1 + c.k2)
    nominal = em.coeffs(h)
    _, _, i21, i22 = nominal
    a_lo, a_hi = a_nom * (1.0 - c.a_bound_ratio), a_nom * (1.0 + c.a_bound_ratio)
    k1, k3, lam, mu, eps = c.k1, c.k3, c.lam, c.damping, c.singular_threshold
    vmax = c.max_joint_velocity
    period = path.period
    end = periods * period
    if settle is None:
        settle = period if periods > 1 else 0.5 * period

    clock = PathClock(path, c.smooth_start_duration if smooth_start else 0.0)

    def reference(t):
        tau, p, dp, _ = clock.evaluate(t)
        return tau, np.array(p), np.array(dp)

    q = np.tile(q0, (n_runs, 1))
    u = np.zeros((n_runs, n))                    # the plan: the ideal law's command
    v_arm = np.zeros((n_runs, n))                # the arm's joint velocity (servo)
    cmd = v_model = plan_prev = np.zeros((n_runs, n))   # what is sent; the law's servo model
    sent = cmd                                   # the previous tick's command, as sent
    a_hat = np.broadcast_to(a_nom, (n_runs, n)).copy()
    t, t_prev = 0.0, 0.0
    ts, taus = [], []
    max_e = np.zeros(n_runs)
    max_e_after = np.zeros(n_runs)
    sum_e2 = np.zeros(n_runs)
    max_qdot = np.zeros(n_runs)
    max_du = np.zeros(n_runs)
    q_return = np.zeros(n_runs)
    next_end = period                            # path time of the next period end
    n_sat = np.zeros(n_runs, dtype=int)
    finite = np.ones(n_runs, dtype=bool)
    rec = {k: [] for k in ('e', 'q', 'u', 'a_hat', 'dx_hat', 'V', 'K')} if record else None
    first = True
    phi0 = phi1 = e_prev = None                  # Phi(q) and e of the previous tick
    with np.errstate(all='ignore'):
        while True:
            cq, sq = _fk_parts(q)
            x_true = np.stack([np.einsum('ij,ij->i', a_true, cq),
                               np.einsum('ij,ij->i', a_true, sq)], axis=1)
            tau, xd, vd = reference(t)
            e_true = x_true - xd
            if noise_q_std > 0.0 or noise_x_std > 0.0:
                q_meas = q + noise_q_std * rng.standard_normal(q.shape)
                cos, sin = _fk_parts(q_meas)
                x = x_true + noise_x_std * rng.standard_normal(x_true.shape)
            else:
                q_meas, cos, sin, x = q, cq, sq, x_true
            e = x - xd
            if first:                              # prime: filters at zero output
                Z0, Z1 = cos.copy(), sin.copy()
                z = x.copy()
                # J_hat(q) q_dot - x_dot_d with q_dot = u = 0 at the start
                dx_hat = np.zeros((n_runs, 2)) - vd
                first = False
            else:
                dt = t - t_prev
                e21, e22, _, _ = nominal if abs(dt - h) < 1e-12 else em.coeffs(dt)
                dx_hat = e21 * e_prev + e22 * dx_hat
                b = math.exp(-lam * dt)
                Z0 = b * Z0 + (1.0 - b) * cos
                Z1 = b * Z1 + (1.0 - b) * sin
                z = b * z + (1.0 - b) * x
                if adapt:
                    d0, d1 = cos - phi0, sin - phi1
                    g = k1 * (dx_hat + k1 * e) + k3 * e
                    g0, g1 = _solve_gram(d0, d1, k1 * k1 + k3, g[:, 0], g[:, 1])
                    a = a_hat + d0 * g0[:, None] + d1 * g1[:, None]
                    if c.gamma > 0.0:
                        cg = dt * c.gamma
                        W0, W1 = lam * (cos - Z0), lam * (sin - Z1)
                        y = lam * (x - z)
                        res0 = np.einsum('ij,ij->i', W0, a) - y[:, 0]
                        res1 = np.einsum('ij,ij->i', W1, a) - y[:, 1]
                        res0, res1 = _solve_gram(W0, W1, cg, res0, res1)
                        a = a - cg * (W0 * res0[:, None] + W1 * res1[:, None])
                    a_hat = np.clip(a, a_lo, a_hi)
            # command for [t, t + h]: Eqs. (26a)-(26c)
            tau_next, xd_next, _ = reference(t + h)
            v = (xd_next - xd + i21 * e + i22 * dx_hat) / h
            q_mid = q_meas + 0.5 * h * u
            cm, sm = _fk_parts(q_mid)
            J0, J1 = _suffix(-a_hat * sm), _suffix(a_hat * cm)
            K = repeat_weight(0.5 * (tau + tau_next), period, c.k_max) if repeat else 0.0
            w = K * (q0 - q_mid)
            rhs0 = v[:, 0] - np.einsum('ij,ij->i', J0, w)
            rhs1 = v[:, 1] - np.einsum('ij,ij->i', J1, w)
            ga = np.einsum('ij,ij->i', J0, J0)
            gb = np.einsum('ij,ij->i', J0, J1)
            gd = np.einsum('ij,ij->i', J1, J1)
            lmin = 0.5 * (ga + gd) - np.sqrt(0.25 * (ga - gd) ** 2 + gb * gb)
            sigma = np.sqrt(np.maximum(lmin, 0.0))
            mu2 = np.where(sigma < eps, mu * mu * (1.0 - (sigma / eps) ** 2), 0.0)
            ga, gd = ga + mu2, gd + mu2
            det = ga * gd - gb * gb
            z0, z1 = (gd * rhs0 - gb * rhs1) / det, (ga * rhs1 - gb * rhs0) / det
            u_new = w + J0 * z0[:, None] + J1 * z1[:, None]
            peak = np.abs(u_new).max(axis=1)
            sat = peak > vmax
            u_new = np.where(sat[:, None], u_new * (vmax / peak)[:, None], u_new)
            if lead is not None:                   # AdaptiveLaw._lead
                if len(ts):
                    v_model = cmd + (v_model - cmd) * lead.beta
                cmd = (u_new + lead.delta * (u_new - plan_prev) - lead.beta * v_model) \
                    * lead.gain
                plan_prev = u_new
                peak = np.abs(cmd).max(axis=1)
                over = peak > vmax
                cmd = np.where(over[:, None], cmd * (vmax / peak)[:, None], cmd)
                sat |= over
            else:
                cmd = u_new
            n_sat += sat
            # metrics: true error
            en = np.hypot(e_true[:, 0], e_true[:, 1])
            np.maximum(max_e, en, out=max_e)
            if tau >= settle - 1e-9:
                np.maximum(max_e_after, en, out=max_e_after)
            sum_e2 += en * en
            np.maximum(max_qdot, np.abs(cmd).max(axis=1), out=max_qdot)
            np.maximum(max_du, np.abs(cmd - sent).max(axis=1), out=max_du)
            sent = cmd
            if tau >= next_end - 1e-9:
                np.maximum(q_return, np.linalg.norm(q - q0, axis=1), out=q_return)
                next_end += period
            finite &= np.isfinite(cmd).all(axis=1) & np.isfinite(a_hat).all(axis=1)
            ts.append(t)
            taus.append(tau)
            if record:
                si = dx_hat + k1 * e
                V = 0.5 * (si * si).sum(axis=1) + 0.5 * k3 * (e * e).sum(axis=1) \
                    + 0.5 * ((a_true - a_hat) ** 2).sum(axis=1)
                for key, val in (('e', e), ('q', q), ('u', cmd), ('a_hat', a_hat),
                                 ('dx_hat', dx_hat), ('V', V)):
                    rec[key].append(val.copy())
                rec['K'].append(K)
            if tau >= end - 1e-9:
                break
            if progress is not None and len(ts) % 100 == 0:
                progress(tau / end)
            u = u_new
            phi0, phi1, e_prev, t_prev = cos, sin, e, t
            if T_arm:                              # core.plant.servo_step, exact
                q = q + cmd * h + (v_arm - cmd) * T_arm * (1.0 - beta_arm)
                v_arm = cmd + (v_arm - cmd) * beta_arm
            else:
                q = q + u * h
            t += h
    trace = {k: np.array(v) for k, v in rec.items()} if record else None
    return BatchResult(
        t=np.array(ts), s=np.array(taus), max_e=max_e, max_e_after=max_e_after,
        rms_e=np.sqrt(sum_e2 / len(ts)), a_hat=a_hat,
        a_err=np.linalg.norm(a_hat - a_true, axis=1), q_end=q, max_qdot=max_qdot,
        max_du=max_du, q_return=q_return, n_saturated=n_sat, finite=finite, settle=settle,
        trace=trace)


def draw_lengths(n_runs: int, spread: float = 0.1, seed: int = 0,
                 center: Sequence[float] = params.PAPER_A_TRUE) -> np.ndarray:
    """Return (n_runs, l) true lengths, uniform within +-``spread`` (fraction) of ``center``."""
    rng = np.random.default_rng(seed)
    center = np.asarray(center, dtype=float)
    return center * (1.0 + rng.uniform(-spread, spread, size=(n_runs, len(center))))


def monte_carlo(n_runs: int = 1000, spread: float = 0.1, seed: int = 0, **kw) -> BatchResult:
    """Run ``run_batch`` over ``n_runs`` draws of the true lengths (see ``draw_lengths``)."""
    return run_batch(draw_lengths(n_runs, spread, seed), **kw)


def summary(res: BatchResult) -> str:
    """Render the distribution of the per-run metrics (mm, m) as a few lines."""
    def pct(v):
        v = v[res.finite]
        if not len(v):
            return 'no finite run'
        p50, p99 = np.percentile(v, [50, 99])
        return f'median {p50:.4g}  p99 {p99:.4g}  max {v.max():.4g}'

    n = len(res.finite)
    return '\n'.join([
        f'{n} runs, {len(res.t)} ticks each, {int(res.finite.sum())} finite, '
        f'{int((res.n_saturated > 0).sum())} with a saturated command',
        f'  max |e| (mm):                      {pct(res.max_e * 1e3)}',
        f'  max |e| after s = {res.settle:.3g} s (mm):    {pct(res.max_e_after * 1e3)}',
        f'  RMS |e| (mm):                      {pct(res.rms_e * 1e3)}',
        f'  |a_hat - a| at the end (m):        {pct(res.a_err)}',
    ])


def main(argv=None) -> int:
    """Command line: a Monte-Carlo batch over the true link lengths, summarised."""
    ap = argparse.ArgumentParser(prog='batch', description=__doc__.split('\n')[0])
    ap.add_argument('--runs', type=int, default=1000)
    ap.add_argument('--spread', type=float, default=0.1, help='fraction around the paper a')
    ap.add_argument('--periods', type=float, default=1.0)
    ap.add_argument('--rate', type=float, default=1000.0)
    ap.add_argument('--path', choices=('circle', 'cardioid'), default='circle')
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--servo-hz', type=float, default=0.0, metavar='F',
                    help='joint velocity loop of bandwidth F Hz (default 0: none); the law is '
                    'told its time constant (the online estimate is not vectorised)')
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    bar = Progress(100, f'batch of {args.runs} runs:')
    try:
        T = servo_time_constant(args.servo_hz)
        res = monte_carlo(args.runs, args.spread, args.seed, path_name=args.path,
                          periods=args.periods, rate_hz=args.rate, progress=bar.fraction,
                          servo_hz=args.servo_hz,
                          config=LawConfig.paper(actuator_time_constant=T))
    except ValueError as err:              # LawError too; a bad --servo-hz
        print(f'batch: {err}', file=sys.stderr)
        return 2
    finally:
        bar.close()
    wall = time.perf_counter() - t0
    servo = f', servo {args.servo_hz:g} Hz (lag known)' if args.servo_hz else ''
    print(f'Monte-Carlo batch: {args.path}, {args.rate:g} Hz, {args.periods:g} '
          f'period(s){servo}, a_true within +-{args.spread:.0%} of '
          f'{list(params.PAPER_A_TRUE)}; {wall:.2f} s')
    print(summary(res))
    return 0


if __name__ == '__main__':
    sys.exit(main())
