"""Joint speeds a path needs, checked against the arm's limits before tracking starts.

The law saturates its command to ``max_joint_velocity`` (the whole vector scaled, its
direction kept), so a path that asks for more than a joint can give is tracked badly for as
long as it asks, and a real arm's driver would refuse the command. The check runs the law
itself, adaptation off, on an arm that is its nominal model, for one period after the smooth
start (:func:`path_joint_speeds`): the feed-forward J_hat^+ x_d' and the null-space return of
ideal tracking. The peak of each joint times ``SPEED_MARGIN`` must stay within its limit, or
the path is refused naming the joint. The margin is for what the true arm and the adaptation
add: on issue 7's Panda circle the adapting run on the true arm commanded 1.07 rad/s on its
fastest joint (panda_joint2) against the nominal run's 0.95 (+12 %), and up to 1.7x on a slow
one (panda_joint6, 0.81 against 0.47 rad/s, a third of its limit).
"""

from dataclasses import replace
import math
from typing import Dict, List, Optional, Sequence, Tuple

from adaptive_tracker.core.kinematics import SerialArm
from adaptive_tracker.core.law import AdaptiveLaw, LawConfig
from adaptive_tracker.core.paths import Path

SPEED_MARGIN = 1.5         # needed speed x this must be within the limit


def path_joint_speeds(model: SerialArm, theta: Sequence[float], path: Path,
                      q_ini: Sequence[float], config: LawConfig, rate_hz: float,
                      law_options: Optional[Dict] = None) -> Tuple[List[float], List[float]]:
    """Return (peak |q_dot_j| per joint, the path time of each peak) over one period.

    The law itself (``config``, adaptation off) runs on an arm that is its nominal model
    (``theta``), from q_ini at rest, until the path time has covered one full period after
    the smooth start: the commands of ideal tracking, the null-space return included. A path
    whose start is the arm's position is anchored at f(q_ini, theta). ``law_options``: the
    law's keywords (a robot's ``idle_joints``, ...).
    """
    cfg = replace(config, adaptation=False)
    law = AdaptiveLaw(model, path, theta, q_ini, cfg, rate_hz, **(law_options or {}))
    h = 1.0 / rate_hz
    q, u, t = [float(v) for v in q_ini], [0.0] * model.n, 0.0
    ramp = cfg.smooth_start_duration if cfg.smooth_start else 0.0
    end = path.period + ramp
    peak, where = [0.0] * model.n, [0.0] * model.n
    while True:
        res = law.step(t, q, u, model.fk(q, theta))
        u = list(res.qdot_cmd)
        for j, v in enumerate(u):
            if abs(v) > peak[j]:
                peak[j], where[j] = abs(v), res.path_time
        if res.path_time >= end:
            return peak, where
        q = [qi + ui * h for qi, ui in zip(q, u)]
        t += h


def check_path_speeds(model: SerialArm, theta: Sequence[float], path: Path,
                      q_ini: Sequence[float], config: LawConfig, rate_hz: float,
                      limits: Sequence[float], joint_names: Sequence[str],
                      margin: float = SPEED_MARGIN, law_options: Optional[Dict] = None
                      ) -> Optional[str]:
    """Return why ``path`` needs more joint speed than ``limits`` (rad/s) allow, or None.

    The reason names the joint, its needed speed, the margin and its limit, and where on
    the path the peak is.
    """
    peak, where = path_joint_speeds(model, theta, path, q_ini, config, rate_hz, law_options)
    worst = None
    for j, (v, lim) in enumerate(zip(peak, limits)):
        if not math.isfinite(v) or v * margin > lim:
            ratio = v * margin / lim
            if worst is None or ratio > worst[0]:
                worst = (ratio, j)
    if worst is None:
        return None
    j = worst[1]
    return (f'the path needs {peak[j]:.3g} rad/s of joint {joint_names[j]} at path time '
            f'{where[j]:.3g} s of T = {path.period:.3g} s; with the margin x{margin:g} that is '
            f'above its limit {limits[j]:.3g} rad/s: slow the path (path_omega), shrink it '
            '(path_size) or move it')
