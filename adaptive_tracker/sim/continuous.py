"""The continuous-time law (26a)-(26d) as an ODE, in numpy: the reference for the derivation.

Closed-loop state X = (q, q_dot_j, a_hat, W, y); the plant is q_dot = command.
Used to check the Lyapunov function along a finely stepped run, to measure
the paper's ambiguities (docs/derivation.md), and as the naive forward-Euler
discretisation the discrete law is compared with (docs/results.md).

Options
-------
jdot : 'total' | 'q'      dJ_hat/dt including the a_hat_dot part (Y_k(q, q_dot_j) a_hat_dot),
                          or only the q part of the paper's Appendix.
damp : 'qj' | 'q'         the joint velocity of the -(k1 + k2) q_dot damping term of (26b):
                          the integrator state q_dot_j, or the whole command q_dot.
gamma_on : 'filter' | 'all'  Gamma scales only the filter term of (26d), or the whole law.
"""

import warnings

import numpy as np

from adaptive_tracker.core.kinematics import PlanarArm
from adaptive_tracker.core.law import LawConfig, repeat_weight


class ContinuousLaw:
    """Right-hand side of the closed loop under the continuous-time law."""

    def __init__(self, path, a_true, a0, q_ini, config: LawConfig, jdot='total', damp='qj',
                 gamma_on='filter'):
        self.model = PlanarArm(len(a_true))
        self.path, self.cfg = path, config
        self.a_true, self.a0 = np.asarray(a_true, float), np.asarray(a0, float)
        self.q_ini = np.asarray(q_ini, float)
        self.jdot, self.damp, self.gamma_on = jdot, damp, gamma_on
        self.n = len(a_true)

    def initial(self, q0=None):
        """Return X(0): q = q_ini, q_dot_j = 0, a_hat = a0, W = 0, y = 0."""
        n = self.n
        X = np.zeros(3 * n + 2 * n + 2)
        X[:n] = self.q_ini if q0 is None else q0
        X[2 * n:3 * n] = self.a0
        return X

    def unpack(self, X):
        """Split X into q, q_dot_j, a_hat, W (2 x n), y."""
        n = self.n
        return (X[:n], X[n:2 * n], X[2 * n:3 * n], X[3 * n:5 * n].reshape(2, n),
                X[5 * n:5 * n + 2])

    def rhs(self, t, X):
        """Return dX/dt and the diagnostics (e, Delta x_hat, V, command)."""
        c, mdl = self.cfg, self.model
        q, qj, ah, W, y = self.unpack(X)
        (xd, vd, ad) = (np.array(v) for v in self.path.evaluate(t))
        x = np.array(mdl.fk(q, self.a_true))
        e = x - xd
        Jh = np.array(mdl.jacobian(q, ah))
        Jp = np.linalg.pinv(Jh)
        K = repeat_weight(t, self.path.period, c.k_max) if c.repeatability else 0.0
        qn = (np.eye(self.n) - Jp @ Jh) @ (K * (self.q_ini - q))     # (26c)
        u = qj + qn                                                   # (26a)
        Y = np.array(mdl.regressor(q, u))
        dxh = Jh @ u - vd                                             # (14)
        s = dxh + c.k1 * e
        if c.adaptation:                                              # (26d)
            grad = c.k1 * Y.T @ s + c.k3 * Y.T @ e
            filt = W.T @ (W @ ah - y)
            adot = (grad - c.gamma * filt) if self.gamma_on == 'filter' \
                else c.gamma * (grad - filt)
        else:
            adot = np.zeros(self.n)
        jd = np.array(mdl.jacobian_dot(q, u, ah)) @ qj
        if self.jdot == 'total':
            jd = jd + np.array(mdl.regressor(q, qj)) @ adot
        dv = qj if self.damp == 'qj' else u
        qjdot = Jp @ (ad + (c.k1 + c.k2) * vd - c.k1 * c.k2 * e - jd - c.k3 * e) \
            - (c.k1 + c.k2) * dv                                      # (26b)
        xdot = np.array(mdl.jacobian(q, self.a_true)) @ u
        Wdot = c.lam * (Y - W)                                        # (6)
        ydot = c.lam * (xdot - y)                                     # (4)
        at = self.a_true - ah
        w_a = 1.0 if self.gamma_on == 'filter' else 1.0 / c.gamma
        V = 0.5 * s @ s + 0.5 * c.k3 * e @ e + 0.5 * w_a * at @ at
        dX = np.concatenate([u, qjdot, adot, Wdot.ravel(), ydot])
        return dX, (e, dxh, V, u)


def simulate_rk4(law: ContinuousLaw, t_end: float, dt: float):
    """Integrate with classical RK4; return arrays t, e, V, q, a_hat (stops if it diverges)."""
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', RuntimeWarning)     # overflow while diverging
        return _rk4(law, t_end, dt)


def _rk4(law, t_end, dt):
    X = law.initial()
    n_steps = int(round(t_end / dt))
    ts, es, Vs, qs, As = [], [], [], [], []
    for i in range(n_steps + 1):
        t = i * dt
        try:
            k1, (e, _, V, _) = law.rhs(t, X)
        except ValueError:        # the state left the model's domain (non-finite): diverged
            break
        ts.append(t)
        es.append(e)
        Vs.append(V)
        qs.append(X[:law.n].copy())
        As.append(X[2 * law.n:3 * law.n].copy())
        if i == n_steps or np.abs(X).max() > 1e6:
            break
        k2, _ = law.rhs(t + dt / 2, X + dt / 2 * k1)
        k3, _ = law.rhs(t + dt / 2, X + dt / 2 * k2)
        k4, _ = law.rhs(t + dt, X + dt * k3)
        X = X + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return tuple(np.array(v) for v in (ts, es, Vs, qs, As))


def simulate_euler_held(law: ContinuousLaw, t_end: float, rate_hz: float):
    """Naive discretisation: forward Euler of the controller, command held one period.

    The plant integrates the held command exactly; returns t, e (stops if it diverges).
    """
    h = 1.0 / rate_hz
    X = law.initial()
    ts, es = [], []
    for i in range(int(round(t_end / h)) + 1):
        t = i * h
        dX, (e, _, _, _) = law.rhs(t, X)
        ts.append(t)
        es.append(e)
        if not np.all(np.isfinite(dX)) or np.abs(X).max() > 1e3 or np.linalg.norm(e) > 0.5:
            break
        X = X + h * dX            # q moves by the held command u = dX[:n]: exact
    return np.array(ts), np.array(es)


VARIANTS = (
    ('chosen: jdot=total, damp=qj, Gamma on filter term', {}),
    ("paper's Appendix dJ/dt (q part only)", dict(jdot='q')),
    ('damping on the whole command q_dot', dict(damp='q')),
    ('Gamma scaling the whole of (26d)', dict(gamma_on='all')),
)


def compare_variants(path_name='circle', t_end=None, dt=2.5e-4):
    """Run each ambiguity choice of the continuous law; return rows of metrics."""
    from adaptive_tracker.core import params
    from adaptive_tracker.core.paths import make_path
    path = make_path(path_name)
    t_end = t_end or 1.25 * path.period
    rows = []
    for label, kw in VARIANTS:
        law = ContinuousLaw(path, params.PAPER_A_TRUE, params.PAPER_A_NOMINAL,
                            params.PAPER_Q_INI, LawConfig.paper(), **kw)
        t, e, V, q, _ = simulate_rk4(law, t_end, dt)
        en = np.linalg.norm(e, axis=1)
        done = t[-1] >= t_end - 1e-9
        k_t = int(round(path.period / dt))
        late = en[(t >= 0.5 * path.period)]
        rows.append(dict(
            label=label, diverged_at=None if done else float(t[-1]),
            max_e=float(en.max()), max_e_late=float(late.max()) if len(late) else float('nan'),
            dV_max=float(np.diff(V).max()), V0=float(V[0]),
            q_err_T=float(np.linalg.norm(q[k_t] - law.q_ini)) if len(q) > k_t else float('nan')))
    return rows


def main(argv=None):
    """Print the table of docs/derivation.md: the paper's ambiguities, measured."""
    import argparse
    ap = argparse.ArgumentParser(prog='python -m adaptive_tracker.sim.continuous')
    ap.add_argument('--path', default='circle', choices=('circle', 'cardioid'))
    ap.add_argument('--dt', type=float, default=2.5e-4, help='RK4 step, s')
    ap.add_argument('--baseline', action='store_true',
                    help='instead: three periods without and with adaptation (no repeatability)')
    args = ap.parse_args(argv)
    if args.baseline:
        from adaptive_tracker.core import params
        from adaptive_tracker.core.paths import make_path
        path = make_path(args.path)
        for adapt in (False, True):
            law = ContinuousLaw(path, params.PAPER_A_TRUE, params.PAPER_A_NOMINAL,
                                params.PAPER_Q_INI,
                                LawConfig.paper(adaptation=adapt, repeatability=False))
            t, e, _, _, _ = simulate_rk4(law, 3 * path.period, args.dt)
            en = np.linalg.norm(e, axis=1)
            print(f'continuous law, {args.path}, RK4 dt={args.dt:g} s, adaptation '
                  f'{"on " if adapt else "off"}: max|e_x| {abs(e[:, 0]).max() * 1e3:.4f} mm, '
                  f'max|e_y| {abs(e[:, 1]).max() * 1e3:.4f} mm, after T '
                  f'{en[t >= path.period].max() * 1e3:.4f} mm')
        return
    print(f'Continuous-time law, {args.path}, RK4 dt={args.dt:g} s, 1.25 periods, '
          'adaptation and repeatability on')
    print(f'{"variant":52} {"max|e| mm":>10} {"t>T/2 mm":>9} {"max dV":>10} '
          f'{"|q(T)-qi|":>10}  diverged')
    for r in compare_variants(args.path, dt=args.dt):
        print(f'{r["label"]:52} {r["max_e"] * 1e3:10.4f} {r["max_e_late"] * 1e3:9.4f} '
              f'{r["dV_max"]:10.2e} {r["q_err_T"]:10.2e}  '
              f'{"at t=%.4f s" % r["diverged_at"] if r["diverged_at"] is not None else "no"}')


if __name__ == '__main__':
    main()
