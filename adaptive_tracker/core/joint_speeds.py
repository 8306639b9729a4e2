"""Joint speeds a path needs, checked against the arm's limits before tracking starts.

The law saturates its command to ``max_joint_velocity`` (the whole vector scaled, its
direction kept), so a path that asks for more than a joint can give is tracked badly for as
long as it asks, and a real arm's driver would refuse the command. The check runs the law
itself, adaptation off, on an arm that is its nominal model, over its second period
(:func:`path_joint_speeds`): the feed-forward J_hat^+ x_d' and the null-space return of
ideal tracking. The peak of each joint times ``SPEED_MARGIN`` must stay within its limit, or
the path is refused naming the joint. The margin is for what the true arm and the adaptation
add: on issue 7's Panda circle the adapting run on the true arm commanded 1.07 rad/s on its
fastest joint (panda_joint2) against the nominal run's 0.95 (+12 %), and up to 1.7x on a slow
one (panda_joint6, 0.81 against 0.47 rad/s, a third of its limit).

The same run judges the joints' positions (issue 26: a path that needs a joint inside
``joint_limit_margin``, with ``LIMIT_CHECK_MARGIN`` of room, is refused). Where the law's
parameter box lets a parameter grow beyond its nominal (``a_upper_extra``: a tool of up to
``tool_bound`` the nominal model does not have), the run is made a second time with every
such parameter at the top of its room, the far end of what the true arm may be: a path is
refused if that arm needs a joint inside the margin, or cannot follow the path while the
nominal one can (it passes a singular pose, or the path leaves its reach). Issue 26's UR5
(a 0.10 m tool) tracked two paths the nominal arm follows 0.2 rad from any limit and far
from a singular pose 5.2 mm (held at a margin) and 39 mm (through a singular pose) off;
docs/results.md. A path the nominal model misses (its speeds say nothing) is refused on
such an arm: the nominal model is the bottom of the tool's room, an arm the law may meet,
and where between the bottom and the top the true tool must lie for the path to be followed
differs from path to path (issue 26's benchmark: of the 17 such paths that a longer tool
follows, both at the middle and the top of the room, the true 0.10 m tool lost 5, by 1-212
mm, and tracked 12, docs/results.md). On an arm without such room (the paper's planar arm,
whose cardioid leaves the nominal lengths' reach) it is accepted with a warning, as before.
"""

from dataclasses import replace
import math
from typing import Dict, List, NamedTuple, Optional, Sequence, Tuple

from adaptive_tracker.core.kinematics import SerialArm
from adaptive_tracker.core.law import AdaptiveLaw, LawConfig
from adaptive_tracker.core.paths import Path

SPEED_MARGIN = 1.25        # needed speed x this must be within the limit
# The nominal model follows the path if its own run stays this close to it; if not (the path
# leaves its reach, the nominal lengths being off), its speeds say nothing about the arm's.
NOMINAL_TRACKS = 1e-3      # m
UNLIMITED = 100.0          # rad/s: the top of max_joint_velocity's range


# The joints of the check's nominal run must keep this much farther from a limit than
# joint_limit_margin: the true arm (its offsets, a tool) and the adaptation move them
# (issue 26's benchmark, docs/results.md, measured the room this needs).
LIMIT_CHECK_MARGIN = 0.05  # rad


class SpeedCheck(NamedTuple):
    """The verdict of :func:`check_path_speeds`: a refusal, or why it could not judge."""

    refused: Optional[str]     # why the path is refused, naming the joint; None: accepted
    unchecked: Optional[str]   # why the speeds could not be judged (accepted, say so)
    peak: Tuple[float, ...]    # rad/s per joint, of the nominal run
    limit: Optional['LimitNeed'] = None   # the joint nearest its limit in the nominal run
    sigma_min: float = math.inf   # m, the least sigma_min(J) of the nominal run
    tool: Optional['NominalRun'] = None   # the run with the tool at the top of its room


class NominalRun(NamedTuple):
    """What the check's run of the law on its own model gives (:func:`_nominal_run`)."""

    peak: List[float]          # rad/s per joint, over the second period
    where: List[float]         # s, the path time of each peak
    error: float               # m, max |e| over the second period
    need: Optional['LimitNeed']   # the joint nearest its limit (None: no limits given)
    sigma_min: float           # m, the least sigma_min(J) of the whole run
    error_time: float          # s, the path time of max |e|
    returned: bool = False     # the time-to-go return (task position) came on in the run


class LimitNeed(NamedTuple):
    """Where the nominal run of a path comes nearest a joint's position limit."""

    joint: int
    distance: float            # rad from the limit (negative: past it)
    path_time: float           # s, tau of that moment (the approach's time during one)
    upper: bool                # the upper limit (False: the lower)
    held: bool                 # the command stage held the joint at a bound on the way


def path_joint_speeds(model: SerialArm, theta: Sequence[float], path: Path,
                      q_ini: Sequence[float], config: LawConfig, rate_hz: float,
                      law_options: Optional[Dict] = None
                      ) -> Tuple[List[float], List[float], float]:
    """Return (peak |q_dot_j| per joint, the path time of each peak, max |e|): see _nominal_run."""
    return _nominal_run(model, theta, path, q_ini, config, rate_hz, law_options)[:3]


def _nominal_run(model: SerialArm, theta: Sequence[float], path: Path,
                 q_ini: Sequence[float], config: LawConfig, rate_hz: float,
                 law_options: Optional[Dict] = None
                 ) -> NominalRun:
    """Return :func:`_run_once`'s run; Eq. (27) alone's where the time-to-go return missed.

    A fast path leaves the nominal run's self-motion past return_tolerance; the return's
    null-space speed near T then made the nominal arm miss the paper circle at path_omega 40
    by 1.48 mm, which let its speeds through unjudged (docs/derivation.md, section 15). Such
    a run judges the path by Eq. (27) alone, as before the return existed.
    """
    run = _run_once(model, theta, path, q_ini, config, rate_hz, law_options)
    if run.error > NOMINAL_TRACKS and run.returned:
        # k_return 0: Eq. (27) alone (what the refusal of such a path tells the user to set)
        run = _run_once(model, theta, path, q_ini, replace(config, k_return=0.0), rate_hz,
                        law_options)
    return run


def _run_once(model: SerialArm, theta: Sequence[float], path: Path,
              q_ini: Sequence[float], config: LawConfig, rate_hz: float,
              law_options: Optional[Dict] = None
              ) -> NominalRun:
    """Return (peak |q_dot_j| per joint, the path time of each peak, max |e|) over a period.

    The law itself (``config``, adaptation off, no velocity limit) runs on an arm that is its
    nominal model (``theta``), from q_ini at rest, for two periods after the smooth start;
    the peaks and max |e| are those of the second: the commands of ideal tracking, the
    null-space return included, without the first period's catch-up (a path placed by its
    centre may start away from the arm: the paper's 6 mm start error would ask for 9 rad/s
    for a moment). A path whose start is the arm's position is anchored at f(q_ini, theta).
    ``law_options``: the law's keywords (a robot's ``idle_joints``, ...). max |e| is the
    nominal arm's own tracking error: small unless the path leaves its reach. With the
    joints' position limits in ``law_options``, the fourth value is the LimitNeed of the whole
    run (the joint nearest its limit, or the first one the limit stage held), else None.
    Then the least sigma_min(J) of the whole run and the path time of max |e|.
    """
    # unlimited: the run measures what the path asks for, not what the limit lets through;
    # no sensor here: the nominal model's own orientation with task pose, and no
    # calibration to learn (its EKF would only cost: 4x a step)
    cfg = replace(config, adaptation=False, max_joint_velocity=UNLIMITED,
                  orientation_source='model', estimate_sensor_frame=False,
                  estimate_stamp_error=False)
    law = AdaptiveLaw(model, path, theta, q_ini, cfg, rate_hz, **(law_options or {}))
    h = 1.0 / rate_hz
    q, u, t = [float(v) for v in q_ini], [0.0] * model.n, 0.0
    ramp = cfg.smooth_start_duration if cfg.smooth_start else 0.0
    start, end = path.period + ramp, 2.0 * path.period + ramp
    peak, where, error = [0.0] * model.n, [0.0] * model.n, 0.0
    limits = law.joint_limits
    # a joint braked farther from its margin than it takes to stop from the real speed
    # limit is the unlimited run's artefact, not a need of the path
    vmax, a = config.max_joint_velocity, config.max_joint_acceleration
    braking = config.joint_limit_margin + vmax * h + vmax * vmax / (2.0 * a)
    need, sigma, error_time = None, math.inf, 0.0
    while True:
        res = law.step(t, q, u, model.fk(q, theta))
        u = list(res.qdot_cmd)
        sigma = min(sigma, res.sigma_min)
        if limits is not None:
            need = _nearer(need, law, q, limits, res.path_time, braking)
        if res.path_time >= start:
            for j, v in enumerate(u):
                if abs(v) > peak[j]:
                    peak[j], where[j] = abs(v), res.path_time % path.period
            e = math.sqrt(sum(e * e for e in res.e))
            if e > error:
                error, error_time = e, res.path_time % path.period
        if res.path_time >= end:
            return NominalRun(peak, where, error, need, sigma, error_time,
                              law.period_return[1])
        q = [qi + ui * h for qi, ui in zip(q, u)]
        t += h


def _nearer(need, law, q, limits, path_time, braking):
    """Return the LimitNeed of q if nearer its limit than ``need`` (or held), else need.

    Held: the limit stage held a joint at a bound within ``braking`` of its limit.
    """
    lower, upper = limits
    report = law.limit_report
    held_joints = [k for k in report.bounded
                   if min(q[k] - lower[k], upper[k] - q[k]) < braking]
    held = bool(held_joints)
    best = None
    for j, (v, lo, hi) in enumerate(zip(q, lower, upper)):
        d_lo, d_hi = v - lo, hi - v
        d, is_upper = (d_hi, True) if d_hi < d_lo else (d_lo, False)
        if best is None or d < best[1]:
            best = (j, d, is_upper)
    j, d, is_upper = best
    if held:
        k = held_joints[0]
        d_lo, d_hi = q[k] - lower[k], upper[k] - q[k]
        j, d, is_upper = (k, d_hi, True) if d_hi < d_lo else (k, d_lo, False)
    if need is None or (held and not need.held) or (held == need.held and d < need.distance):
        return LimitNeed(j, d, path_time, is_upper, held or (need is not None and need.held))
    return need


def check_path_speeds(model: SerialArm, theta: Sequence[float], path: Path,
                      q_ini: Sequence[float], config: LawConfig, rate_hz: float,
                      limits: Sequence[float], joint_names: Sequence[str],
                      margin: float = SPEED_MARGIN, law_options: Optional[Dict] = None
                      ) -> SpeedCheck:
    """Judge whether ``path`` needs more joint speed than ``limits`` (rad/s) allow.

    A refusal names the joint, its needed speed, the margin and its limit, and where on
    the path the peak is. If the nominal model cannot follow the path itself (its error
    above ``NOMINAL_TRACKS``: the paper's cardioid leaves the reach of the nominal planar
    arm, which the adapted one follows), its speeds say nothing: the path is accepted, with
    ``unchecked`` saying why; where ``law_options`` give parameters room above their
    nominal (``a_upper_extra``: the tool) it is refused instead, and a path the nominal model
    follows is judged with them at the top of it too (the module's doc): limits, and whether
    that arm follows it.
    """
    run = _nominal_run(model, theta, path, q_ini, config, rate_hz, law_options)
    why = _limit_refusal(run.need, path, config, joint_names, '')
    if why:
        return SpeedCheck(why, None, tuple(run.peak), run.need, run.sigma_min)
    extra = tuple((law_options or {}).get('a_upper_extra') or ())
    tool = None
    if any(e > 0.0 for e in extra):
        room = max(extra)
        if run.error > NOMINAL_TRACKS:
            # the nominal model is an arm the law may meet (the tool's room starts at 0): a
            # path it cannot follow is not guaranteed, whatever a longer tool does
            why = (f'the path is out of reach of the nominal model: it misses the path by '
                   f'{run.error * 1e3:.3g} mm at path time {run.error_time:.3g} s of T = '
                   f'{path.period:.3g} s (sigma_min(J) down to {run.sigma_min * 1e3:.3g} mm). '
                   f"Only part of the tool's room (tool_bound {room:g} m) might follow it, and "
                   "the check cannot know the true tool: give the model the tool's length, "
                   'or move, shrink or turn the path, or start from another pose')
            return SpeedCheck(why, None, tuple(run.peak), run.need, run.sigma_min)
        top = [a + e for a, e in zip(theta, extra)]
        tool = _nominal_run(model, top, path, q_ini, config, rate_hz, law_options)
        what = f'with the tool {room:g} m longer (tool_bound) '
        why = _limit_refusal(tool.need, path, config, joint_names, what)
        if not why and tool.error > NOMINAL_TRACKS:
            why = (f'{what}the arm misses the path by {tool.error * 1e3:.3g} mm at path time '
                   f'{tool.error_time:.3g} s of T = {path.period:.3g} s (sigma_min(J) down to '
                   f'{tool.sigma_min * 1e3:.3g} mm; the nominal model follows it within '
                   f'{run.error * 1e3:.3g} mm): a singular pose or out of reach for a longer '
                   'tool; move, shrink or turn the path, or start from another pose')
        if why:
            return SpeedCheck(why, None, tuple(run.peak), run.need, run.sigma_min, tool)
    if run.error > NOMINAL_TRACKS:
        return SpeedCheck(None, f'joint speeds not checked: the nominal model itself misses '
                          f'the path by up to {run.error * 1e3:.3g} mm (out of its reach?)',
                          tuple(run.peak), run.need, run.sigma_min, tool)
    peak, where = run.peak, run.where
    worst = None
    for j, (v, lim) in enumerate(zip(peak, limits)):
        if not math.isfinite(v) or v * margin > lim:
            ratio = v * margin / lim
            if worst is None or ratio > worst[0]:
                worst = (ratio, j)
    if worst is None:
        return SpeedCheck(None, None, tuple(peak), run.need, run.sigma_min, tool)
    j = worst[1]
    why = (f'the path needs {peak[j]:.3g} rad/s of joint {joint_names[j]} at path time '
           f'{where[j]:.3g} s of T = {path.period:.3g} s; with the margin x{margin:g} that is '
           f'above its limit {limits[j]:.3g} rad/s: slow the path (path_omega), shrink it '
           '(path_size) or move it')
    if run.returned:
        why += ('; the time-to-go return to q_ini (return_tolerance, k_return) came on in the '
                "check's run: k_return 0 keeps Eq. (27) alone")
    return SpeedCheck(why, None, tuple(peak), run.need, run.sigma_min, tool)


def _limit_refusal(need: Optional[LimitNeed], path: Path, config: LawConfig,
                   joint_names: Sequence[str], what: str) -> Optional[str]:
    """Return why a run's LimitNeed refuses the path (``what``: the arm it ran), or None."""
    if need is None:
        return None
    room = config.joint_limit_margin + LIMIT_CHECK_MARGIN
    if not (need.held or need.distance < room):
        return None
    side = 'upper' if need.upper else 'lower'
    how = (f'is held by the limit stage {need.distance:.3g} rad from its {side} limit'
           if need.held else f'comes {need.distance:.3g} rad from its {side} limit')
    # the run spans two periods after the smooth start: the time within its period
    k, into = divmod(need.path_time, path.period)
    return (f'{what}the path needs joint {joint_names[need.joint]} inside its limit margin: '
            f'it {how} at path time {into:.3g} s of T = {path.period:.3g} s (period '
            f'{int(k) + 1}); the check keeps '
            f'{room:.3g} rad (joint_limit_margin {config.joint_limit_margin:g} + '
            f'{LIMIT_CHECK_MARGIN:g}): move, shrink or turn the path, or start from '
            'another pose')


def robot_law_options(robot, tool_bound: float) -> Dict[str, object]:
    """Return the AdaptiveLaw keywords for ``robot`` (a core.robots.Robot).

    Its structure (``Robot.law_kwargs``: unobservable parameters held, idle joints at 0) and
    ``a_upper_extra``: ``tool_bound`` (m) of room above the a_bound_ratio box for the
    parameter that carries the unknown tool (named ``...+tool``), 0 for the others; the
    joints' position limits (core/joint_limits.py). The
    controller node, the offline scenario and the speed check all build the law with these.
    """
    extra = tuple(float(tool_bound) if 'tool' in name.split('+') else 0.0
                  for name in robot.param_names)
    return dict(robot.law_kwargs(), a_upper_extra=extra,
                joint_limits=(tuple(robot.q_min), tuple(robot.q_max)))
