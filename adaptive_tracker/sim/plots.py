"""Figures like the paper's Figs. 3-5 (optional: needs matplotlib, the ``plot`` extra)."""

import math
import os

from adaptive_tracker.core import params
from adaptive_tracker.core.kinematics import PlanarArm


def _finish(fig, ax, title, path, xlabel=True):
    """Label, legend and grid every axis; title and save the figure."""
    for a in ax.flat:
        if xlabel:
            a.set_xlabel('t [s]')
        if a.get_legend_handles_labels()[0]:
            a.legend(fontsize=8)
        a.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=90)


#: The runs :func:`write_figures` draws: name -> (path, adaptation, repeatability).
FIGURE_RUNS = {
    'off': ('circle', False, False), 'on': ('circle', True, False),
    'rep': ('circle', True, True), 'card': ('cardioid', True, True),
    'card_off': ('cardioid', True, False),
}


def write_figures(out_dir, runs, rate_hz=1000.0):
    """Write fig3_circle_adaptation.png, fig4_circle_repeatability.png, fig5_cardioid.png.

    ``runs`` maps each name of :data:`FIGURE_RUNS` to its simulated trace.
    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    os.makedirs(out_dir, exist_ok=True)
    q_ini = params.PAPER_Q_INI
    names = []

    def q_err(tr):
        return [math.dist(q, q_ini) for q in tr.q]

    def mm(tr, i):
        return [e[i] * 1e3 for e in tr.e]

    off, on, rep, card, card_off = (runs[k] for k in ('off', 'on', 'rep', 'card', 'card_off'))
    fig, ax = plt.subplots(2, 2, figsize=(11, 7))
    for i, lab in enumerate(('e_x', 'e_y')):
        ax[0, 0].plot(off.t, mm(off, i), label=lab)
        ax[0, 1].plot(on.t, mm(on, i), label=lab)
    ax[0, 0].set_title('(a) tracking error, no estimation [mm]')
    ax[0, 1].set_title('(b) tracking error, with estimation [mm]')
    ax[0, 1].set_ylim(-1, 1)
    ax[1, 0].semilogy(on.t, [math.hypot(*d) + 1e-12 for d in on.dx_hat])
    ax[1, 0].set_title('(c) |Delta x_hat| [m/s]')
    for j in range(4):
        ax[1, 1].plot(on.t, [a[j] for a in on.a_hat], label=f'a_hat_{j + 1}')
    ax[1, 1].set_title('(d) estimated lengths [m]')
    names.append(os.path.join(out_dir, 'fig3_circle_adaptation.png'))
    _finish(fig, ax, f'Circle, {rate_hz:g} Hz (cf. Fig. 3)', names[-1])
    plt.close(fig)

    fig, ax = plt.subplots(2, 2, figsize=(11, 7))
    for i, lab in enumerate(('e_x', 'e_y')):
        ax[0, 0].plot(rep.t, mm(rep, i), label=lab)
    ax[0, 0].set_ylim(-1, 1)
    ax[0, 0].set_title('(a) tracking error [mm]')
    for j in range(4):
        ax[0, 1].plot(rep.t, [q[j] for q in rep.q], label=f'q_{j + 1}')
        ax[1, 0].plot(rep.t, [u[j] for u in rep.u], label=f'qdot_{j + 1}')
    ax[0, 1].set_title('(b) joint angles [rad]')
    ax[1, 0].set_title('(c) joint velocity commands [rad/s]')
    ax[1, 1].plot(on.t, q_err(on), label='without repeatability')
    ax[1, 1].plot(rep.t, q_err(rep), label='with repeatability')
    ax[1, 1].set_title('(d) |q - q_ini| [rad]')
    names.append(os.path.join(out_dir, 'fig4_circle_repeatability.png'))
    _finish(fig, ax, f'Circle with repeatability, {rate_hz:g} Hz (cf. Fig. 4)', names[-1])
    plt.close(fig)

    arm = PlanarArm(4)
    fig, ax = plt.subplots(2, 2, figsize=(11, 7))
    xs = [arm.fk(q, params.PAPER_A_TRUE) for q in card.q]
    ax[0, 0].plot([x[0] for x in xs], [x[1] for x in xs], 'k', lw=1)
    for k in range(0, len(card.q), max(1, len(card.q) // 12)):
        px, py = zip(*arm.joint_positions(card.q[k], params.PAPER_A_TRUE))
        ax[0, 0].plot(px, py, 'b-', alpha=0.3)
    ax[0, 0].set_aspect('equal')
    ax[0, 0].set_title('(a) motion [m]')
    for i, lab in enumerate(('e_x', 'e_y')):
        ax[0, 1].plot(card.t, mm(card, i), label=lab)
    ax[0, 1].set_title('(b) tracking error [mm]')
    ax[1, 0].plot(card_off.t, q_err(card_off), label='without repeatability')
    ax[1, 0].plot(card.t, q_err(card), label='with repeatability')
    ax[1, 0].set_title('(c) |q - q_ini| [rad]')
    for j in range(4):
        ax[1, 1].plot(card.t, [a[j] for a in card.a_hat], label=f'a_hat_{j + 1}')
    ax[1, 1].set_title('(d) estimated lengths [m]')
    names.append(os.path.join(out_dir, 'fig5_cardioid.png'))
    _finish(fig, ax, f'Cardioid, {rate_hz:g} Hz (cf. Fig. 5)', names[-1], xlabel=False)
    plt.close(fig)
    return names
