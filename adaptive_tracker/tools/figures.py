"""The figure of one live run (PNG, matplotlib's Agg backend), from an observer Record.

Written by every ``bash scripts/run`` (from what the demo observed) and by ``analyze`` (from
a recording). Six panels:

(a) the path, desired (one period) against measured, x-y;
(b) |e| over time on a log axis, with the end of each period marked (the first one bold);
(c) a_hat over time against the true lengths (dashed) when they are known;
(d) the repeatability weight K(t) of Eq. (27), derived from the path time (recovered from
    ``desired_pose``) with ``k_max`` and ``repeatability`` of the configuration: the
    controller publishes K only in its 1 Hz diagnostics; and ||q - q_ini|| over time with
    its value at each period end;
(e) the command's largest joint speed max_i |qdot_i| against ``max_joint_velocity``, the
    limit it is scaled to;
(f) the table printed with the run.

Times are seconds from the first ``desired_pose`` stamp; a command or an a_hat is drawn at
the stamp of the tick it belongs to (``Record.commands``, ``Record.a_hats``).
"""

import math
from pathlib import Path
from typing import Dict, Optional, Sequence

from adaptive_tracker.core.law import repeat_weight
from adaptive_tracker.tools.observer import judged_tips, loop_path, path_times, Record

#: The subplot margins of the figure (fractions of its 12 x 12.5 in): what tight_layout gave
#: for the paper circle's run (left 0.063, right 0.935, bottom 0.047, top 0.946, wspace 0.127,
#: hspace 0.248), with room for tick labels a digit longer.
LAYOUT = dict(left=0.07, right=0.93, bottom=0.05, top=0.94, wspace=0.17, hspace=0.26)


def _in_plane(path):
    """Return p -> its coordinates in the path's plane (u1, u2 from its centre; x, y if planar)."""
    center = path.center
    if len(center) == 2:
        return lambda p: (p[0], p[1])
    u1, u2 = path.axes
    return lambda p: tuple(sum((a - c) * u for a, c, u in zip(p, center, e)) for e in (u1, u2))


def write_run_figure(file: Path, rec: Record, ctrl: Dict[str, object],
                     a_true: Optional[Sequence[float]], periods: int, title: str,
                     table: str = '', truth_frame=None) -> Path:
    """Write the six-panel figure of ``rec`` to ``file`` (PNG); return ``file``.

    ``ctrl`` holds the controller's parameters (path, q_ini, k_max, repeatability,
    max_joint_velocity); ``table`` is printed in panel (f). The tip drawn is the one the
    table judges (observer.judged_tips: the true tip where the record has it, in the
    plant's sensor frame ``truth_frame``).
    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    if not rec.desired:
        raise ValueError('the record has no desired_pose sample: nothing to draw')
    path = loop_path(ctrl, rec.desired)
    T = path.period
    flat = _in_plane(path)
    t0 = rec.desired[0][0]
    s = path_times(path, rec.desired)
    t = [(stamp - t0) * 1e-9 for stamp, _ in rec.desired]
    end_s = periods * T if periods else s[-1]
    k_end = next((k for k, v in enumerate(s) if v >= end_s - 1e-9), len(s) - 1)
    t_ends = [next((t[k] for k in range(len(s)) if s[k] >= n * T - 1e-9), None)
              for n in range(1, periods + 1)]

    def tick_time(k):
        return t[min(k, len(t) - 1)]

    fig, ax = plt.subplots(3, 2, figsize=(12, 12.5))
    # (a) path
    a = ax[0, 0]
    ref = [flat(path.position(k * T / 400)) for k in range(401)]
    a.plot([p[0] for p in ref], [p[1] for p in ref], color='0.6', lw=4, label='desired')
    tips = judged_tips(rec, len(path.position(0.0)), truth_frame)
    meas = [flat(tips[stamp]) for stamp, _ in rec.desired[:k_end + 1] if stamp in tips]
    a.plot([p[0] for p in meas], [p[1] for p in meas], 'C0', lw=1,
           label='true tip' if rec.truth else 'measured')
    if meas:
        a.plot(*meas[0], 'ko', ms=4, label='start')
    a.set_aspect('equal', adjustable='datalim')
    a.set_xlabel('x [m]' if len(path.center) == 2 else 'along u1 [m]')
    a.set_ylabel('y [m]' if len(path.center) == 2 else 'along u2 [m]')
    a.set_title('(a) path (errors are far below the line width: see (b))')
    # (b) |e|
    a = ax[0, 1]
    te, en = [], []
    for k in range(k_end + 1):
        stamp, xd = rec.desired[k]
        x = tips.get(stamp)
        if x is not None:
            te.append(t[k])
            en.append(max(math.dist(x, xd) * 1e3, 1e-6))
    a.semilogy(te, en, 'C0', lw=0.8,
               label='|e| = |x_true - x_d|' if rec.truth else '|e| = |x - x_d|')
    for n, tn in enumerate(t_ends, 1):
        if tn is not None:
            a.axvline(tn, color='k', lw=1.5 if n == 1 else 0.6, ls='-' if n == 1 else ':',
                      label='end of the first period' if n == 1 else None)
    a.set_title('(b) tracking error [mm]')
    a.set_xlabel('t [s]')
    # (c) a_hat
    a = ax[1, 0]
    if rec.a_hats:
        ta = [tick_time(k) for k, _ in rec.a_hats if k <= k_end]
        vals = [v for k, v in rec.a_hats if k <= k_end]
        for j in range(len(vals[0])):
            a.plot(ta, [v[j] for v in vals], f'C{j}', label=f'a_hat_{j + 1}')
            if a_true:
                a.axhline(a_true[j], color=f'C{j}', ls='--', lw=1)
    a.set_title('(c) estimated lengths [m]' + (', true dashed' if a_true else
                                                ' (true lengths unknown)'))
    a.set_xlabel('t [s]')
    # (d) K(t) and the joint return
    a = ax[1, 1]
    k_max = ctrl['k_max'] if ctrl['repeatability'] else 0.0
    a.plot(t[:k_end + 1], [repeat_weight(v, T, k_max) for v in s[:k_end + 1]], 'C1',
           label='K(t), Eq. (27), from the path time')
    a.set_ylabel('K [1/s]', color='C1')
    a.set_xlabel('t [s]')
    b = a.twinx()
    t_last = rec.desired[k_end][0]
    stamps = sorted(v for v in rec.joints if t0 <= v <= t_last)
    q_ini = ctrl['q_ini']
    if stamps:
        tq = [(v - t0) * 1e-9 for v in stamps]
        b.semilogy(tq, [max(math.dist(rec.joints[v], q_ini), 1e-7) for v in stamps], 'C2',
                   lw=0.8, label='||q - q_ini||')
        for tn in t_ends:
            if tn is not None:
                v = min(stamps, key=lambda x: abs((x - t0) * 1e-9 - tn))
                err = math.dist(rec.joints[v], q_ini)
                b.semilogy([tn], [max(err, 1e-7)], 'kD', ms=5)
                b.annotate(f'{err:.1e}', (tn, max(err, 1e-7)), textcoords='offset points',
                           xytext=(-30, 8), fontsize=8)
    b.set_ylabel('||q - q_ini|| [rad]; at the period ends ◆', color='C2')
    a.set_title('(d) repeatability weight and joint return')
    lines = a.get_legend_handles_labels()[0] + b.get_legend_handles_labels()[0]
    a.legend(lines, [h.get_label() for h in lines], fontsize=8, loc='upper left')
    # (e) command against its limit
    a = ax[2, 0]
    cmds = [(tick_time(k), max(abs(v) for v in c)) for k, c in rec.commands
            if k <= k_end and c]
    a.plot([c[0] for c in cmds], [c[1] for c in cmds], 'C0', lw=0.8, label='max_i |qdot_i|')
    a.axhline(ctrl['max_joint_velocity'], color='C3', ls='--',
              label='max_joint_velocity (scaled to)')
    a.set_ylim(0, 1.1 * ctrl['max_joint_velocity'])
    a.set_title('(e) joint velocity command [rad/s]')
    a.set_xlabel('t [s]')
    # (f) the table
    a = ax[2, 1]
    a.axis('off')
    a.text(0, 1, table, family='monospace', fontsize=8.5, va='top')
    a.set_title('(f) figures of the run')
    for a in (ax[0, 0], ax[0, 1], ax[1, 0], ax[2, 0]):
        if a.get_legend_handles_labels()[0]:
            a.legend(fontsize=8)
    for a in ax.flat[:-1]:
        a.grid(alpha=0.3)
    fig.suptitle(title)
    # Fixed margins, not tight_layout (which draws the figure once more to measure it: 1.4 s
    # of a 3.7 s figure): tight_layout's own on this figure, a little wider for longer labels.
    fig.subplots_adjust(**LAYOUT)
    file = Path(file)
    file.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(file, dpi=90)
    plt.close(fig)
    return file


def write_figure(file: Path, *args, **kwargs) -> str:
    """Call :func:`write_run_figure`; return the file, or why there is none (no matplotlib)."""
    try:
        return str(write_run_figure(file, *args, **kwargs))
    except ImportError:
        return 'not written: matplotlib (the plot extra) is not installed'
