"""Freeze the live loop's processes while it tracks, and measure what the arm does afterwards.

``python -m adaptive_tracker.tools.freeze`` starts plant and controller as two processes
(as :mod:`adaptive_tracker.tools.demo` does, ``config/paper_setup.yaml``) and then, one
freeze a period, each at the same point of the path (``PHASE``), stops the controller, the
plant or both with SIGSTOP for each duration and continues them with SIGCONT. A
garbage-collector pause, a swap-in or CPU starvation stops a process the same way. With
For each freeze it
prints, from the freeze over ``SETTLE`` s of path time:

* the largest |ee_pose - desired_pose| at equal stamps (the plant's truth against the
  controller's reference, as in the demo);
* the largest velocity the plant applied and the largest command received;
* the largest change of the applied velocity against what the acceleration of a smooth
  start allows over the time the change took
  (:func:`adaptive_tracker.sim.simulate.smooth_start_acceleration`,
  :func:`adaptive_tracker.tools.observer.velocity_changes`): above 1 is a lurch.

``test/test_processes.py`` runs the same cases with assertions.
"""

import argparse
from dataclasses import dataclass
import math
import os
from pathlib import Path
import signal
import subprocess
import sys
import time
from typing import Dict, List, Sequence, Tuple

from adaptive_tracker.core.params import COMMAND_TIMEOUT
from adaptive_tracker.tools.demo import (
    find_params_file,
    LoopError,
    NodeProcess,
    run_tool,
    start_loop,
)
from adaptive_tracker.tools.observer import (
    errors_at_equal_stamps,
    longest_hold,
    PathTimer,
    Recorder,
    velocity_changes,
)

#: What a freeze stops: the controller, the plant, or the whole machine (both at once).
TARGETS = {'controller': ('controller',), 'plant': ('plant',), 'both': ('controller', 'plant')}
DURATIONS = (0.03, 0.06, 0.1, 0.2, 0.4)     # s; the plant's command_timeout is 0.05 s
#: Each freeze starts at this fraction of a period of the path. The arm coasts on its last
#: command until the plant's command_timeout and leaves the circle meanwhile by what depends
#: on where it happens: 0.24-0.44 mm from 0.25 T to 0.5 T, up to 2.2 mm around 0.75 T
#: (test_core_safety.py, the phases of ``test_after_a_stop_the_error_is_the_coast_...``).
PHASE = 0.3
LATE_PHASE = 0.05   # of a period: a freeze the recorder's lag put later waits for the next
SETTLE = 0.6      # s of path time measured after each freeze (the resume ramp takes 0.25)
CAUGHT_UP = 0.02  # s: the recorder's newest desired_pose is this recent before a freeze
#: A command held this long outside the injected freeze means the machine stalled the loop
#: as well (a loaded VM); such an attempt does not measure the freeze and is repeated.
DISTURBED = 0.02
RETRIES = 2
#: After SIGCONT the controller first takes the samples queued during its freeze: its next
#: commands may come this much later, which is the freeze's doing, not the machine's.
RESUME = 0.05


@dataclass
class FreezeResult:
    """What one freeze did; lengths in m, velocities in rad/s, times in s."""

    target: str
    seconds: float            # asked
    frozen: float             # measured between SIGSTOP and SIGCONT
    max_error: float          # largest |ee_pose - desired_pose| from the freeze on
    max_applied: float        # largest |velocity| the plant applied
    max_command: float        # largest |command| received
    accel_ratio: float        # largest |du| / (a_max max(dt, period)): per controller tick
    step: float               # that change |du| ...
    step_dt: float            # ... and the time dt it took
    samples: int              # error samples in the window
    natural_hold: float       # longest command held outside the freeze (a stall of the machine)
    attempt: int = 1
    late_command: bool = False  # the arm stopped, then moved again on the last command sent
    #                             before the freeze, delivered late by the middleware

    @property
    def disturbed(self) -> bool:
        """Return True if the freeze was not measured.

        The machine stalled the loop too, or the middleware handed the stopped arm a command
        from before the freeze (the controller's answer to that, a zero and a re-prime, has
        a test of its own: test_nodes.py::
        test_a_command_that_reaches_a_stopped_arm_late_after_a_freeze_gives_no_lurch).
        """
        return self.natural_hold > DISTURBED or self.late_command


def moved_again(applied, u_last, t_stop: int) -> bool:
    """Return True if the stopped arm moved again on ``u_last``, sent before the freeze.

    The applied velocity, zero after ``t_stop`` (the arm stopped at its timeout), becomes
    ``u_last`` again: that command, applied late.
    """
    stopped = False
    for t, u in applied:
        if t <= t_stop:
            continue
        if not any(u):
            stopped = True
        elif stopped:
            return u_last is not None and all(abs(a - b) < 1e-9 for a, b in zip(u, u_last))
    return False


def resumed_over_freeze(changes, applied, t_stop: int, t_cont: int, period: float):
    """Return ``changes`` with the plant's burst after its freeze taken as one change.

    A stopped plant takes the commands queued meanwhile in a burst after SIGCONT: its first
    samples show old ones, the next, 1-2 ms later, the newest, while the controller sent
    them over the whole freeze (a 30 ms plant freeze at 0.3 T: 0.024 rad/s in 2.1 ms, 1.10
    times a_max per tick, in one CI run of three; the circle's own change over 30 ms). The
    changes seen in the first two periods after the resume become one, from the last sample
    before the freeze to the last of them: the commands' change over the freeze against
    a_max over it. Every other change keeps its own. Samples after the freeze's middle are
    the resumed plant's (none come while it is stopped).
    """
    mid = (t_stop + t_cont) // 2
    first = next((k for k, (t, _) in enumerate(applied) if t >= mid), None)
    if not first:
        return list(changes)
    end = applied[first][0] + int(2 * period * 1e9)
    burst = [c for c in changes if mid <= applied[c[0]][0] <= end]
    if not burst:
        return list(changes)
    (t0, u0), (j, _, _) = applied[first - 1], burst[-1]
    t1, u1 = applied[j]
    merged = (j, max(abs(a - b) for a, b in zip(u1, u0)), (t1 - t0) * 1e-9)
    return [c for c in changes if c not in burst] + [merged]


def cases(targets: Sequence[str] = tuple(TARGETS),
          durations: Sequence[float] = DURATIONS) -> List[Tuple[str, float]]:
    """Return the (target, seconds) freezes in the order they run."""
    return [(t, d) for t in targets for d in durations]


def freeze(procs: Dict[str, NodeProcess], target: str, seconds: float) -> float:
    """SIGSTOP the processes of ``target``, sleep ``seconds``, SIGCONT; return the time held."""
    group = [procs[n] for n in TARGETS[target]]
    for p in group:
        p.send(signal.SIGSTOP)
    t0 = time.monotonic()
    try:
        time.sleep(seconds)
    finally:
        for p in reversed(group):
            p.send(signal.SIGCONT)
    return time.monotonic() - t0


def run_freezes(rec: Recorder, procs: Dict[str, NodeProcess], todo: Sequence[Tuple[str, float]],
                a_max: float, period: float, phase: float = PHASE, settle: float = SETTLE,
                timeout_s: float = 60.0, retries: int = RETRIES) -> List[FreezeResult]:
    """Freeze one after the other, each at ``phase`` of a path period; measure ``settle`` after.

    The loop must be tracking (``rec.timer`` set). ``a_max`` is the smooth start's peak
    joint acceleration (rad/s^2), ``period`` the controller period (s). An attempt the
    machine disturbed (:attr:`FreezeResult.disturbed`) is repeated up to ``retries`` times;
    every attempt is returned. Waits are on the path time recovered from ``desired_pose``,
    with ``timeout_s`` deadlines; raises LoopError if the loop stops.
    """
    r = rec.record
    T = rec.timer.path.period
    out = []

    def reach(s_target, what):
        if not rec.spin_until(lambda: rec.path_time() >= s_target, timeout_s):
            raise LoopError(f'the path time did not reach {s_target:.3f} s within '
                            f'{timeout_s:g} s {what}')

    def caught_up():
        return r.desired and time.time_ns() - r.desired[-1][0] < CAUGHT_UP * 1e9

    for target, seconds in todo:
        for attempt in range(1, retries + 2):
            for _ in range(10):       # a lagging recorder would freeze late in the period
                s = rec.path_time()
                reach((math.floor(s / T - phase) + 1.0 + phase) * T, 'before a freeze')
                rec.spin_until(caught_up, 1.0)
                if (rec.path_time() / T - phase) % 1.0 < LATE_PHASE:
                    break
            i0, j0, k0 = len(r.desired), len(r.velocities), len(r.commands)
            s0 = rec.path_time()
            t_stop = time.time_ns()
            frozen = freeze(procs, target, seconds)
            t_cont = time.time_ns()
            reach(s0 + settle, f'after freezing the {target} for {seconds:g} s')
            errors = errors_at_equal_stamps(r, i0)
            applied = r.velocities[max(j0 - 1, 0):]
            changes = velocity_changes(applied, period, COMMAND_TIMEOUT)
            if 'plant' in TARGETS[target]:
                changes = resumed_over_freeze(changes, applied, t_stop, t_cont, period)
            # per controller tick, as the issue asks: two commands closer than one period
            # (a tick delayed behind the freeze, then the next on time) count as one tick
            def ratio(change):
                return change[1] / (a_max * max(change[2], period))
            worst = max(changes, key=ratio, default=(0, 0.0, math.inf))
            skip = (t_stop - int(2 * period * 1e9), t_cont + int(RESUME * 1e9))
            result = FreezeResult(
                target, seconds, frozen, max(errors, default=math.nan),
                max((max(map(abs, u)) for _, u in applied), default=0.0),
                max((max(map(abs, u)) for _, u in r.commands[k0:]), default=0.0),
                ratio(worst), worst[1], worst[2], len(errors),
                longest_hold(applied, skip), attempt,
                moved_again(applied, r.commands[k0 - 1][1] if k0 else None, t_stop))
            out.append(result)
            if not result.disturbed:
                break
    return out


def format_results(results: Sequence[FreezeResult], a_max: float, period: float) -> str:
    """Render the results as the table the CLI and the test print."""
    lines = [f'smooth start: peak joint acceleration a_max = {a_max:.3g} rad/s^2, '
             f'{a_max * period:.4f} rad/s per {period * 1e3:g} ms tick',
             f'{"frozen":11} {"for ms":>7} {"max|e| mm":>10} {"max|u| applied":>15} '
             f'{"max|cmd|":>9} {"|du|/(a_max dt)":>16} {"|du| rad/s":>11} {"dt ms":>7} '
             f'{"other hold ms":>14}']
    for x in results:
        lines.append(f'{x.target:11} {x.frozen * 1e3:7.1f} {x.max_error * 1e3:10.3f} '
                     f'{x.max_applied:15.3f} {x.max_command:9.3f} {x.accel_ratio:16.2f} '
                     f'{x.step:11.4f} {x.step_dt * 1e3:7.1f} {x.natural_hold * 1e3:14.1f}'
                     + ('  a command from before the freeze applied late: repeated'
                        if x.late_command else
                        '  disturbed by the machine: repeated' if x.disturbed else ''))
    return '\n'.join(lines)


def diagnostics_line(rec: Recorder) -> str:
    """Return the controller's newest diagnostics counters of timing, one line."""
    for name, (_, message, values) in rec.record.diagnostics.items():
        if name.startswith('adaptive_tracker'):
            keys = ('late_ticks', 'stale_events', 'arm_stalls', 'arm_moved_after_stall',
                    'late_commands_dropped', 'clock_jumps_back')
            return f'controller: {message}; ' + ', '.join(
                f'{k} {values[k]}' for k in keys if k in values)
    return 'controller: no diagnostics received'


def main(argv=None) -> int:
    """Command line: run the freezes on a fresh loop and print the table."""
    from adaptive_tracker.core.law import LawConfig
    from adaptive_tracker.core.paths import make_path
    from adaptive_tracker.sim.simulate import smooth_start_acceleration

    ap = argparse.ArgumentParser(prog='freeze', description=__doc__.split('\n')[0])
    ap.add_argument('--targets', default=','.join(TARGETS),
                    help='comma-separated, of: ' + ', '.join(TARGETS))
    ap.add_argument('--ms', default=','.join(f'{d * 1e3:g}' for d in DURATIONS),
                    help='comma-separated freeze durations, ms')
    ap.add_argument('--domain', type=int, default=None)
    ap.add_argument('-p', '--param', action='append', default=[], metavar='NAME:=VALUE',
                    help='a controller parameter, e.g. -p sensor_fusion:=true (repeatable)')
    ap.add_argument('--cpu-hogs', type=int, default=0, metavar='N',
                    help='N busy processes (nice 5) beside the loop: a loaded machine')
    args = ap.parse_args(argv)
    targets = args.targets.split(',')
    if any(t not in TARGETS for t in targets):
        ap.error(f'--targets: each of {", ".join(TARGETS)}')
    todo = cases(targets, [float(v) * 1e-3 for v in args.ms.split(',')])
    period = 1.0 / 500.0
    a_max = smooth_start_acceleration(config=LawConfig(), rate_hz=500.0)

    def body(rec, procs, domain, namespace, log_dir):
        rec.timer = PathTimer(make_path('circle'))
        start(rec, domain, log_dir, procs, namespace,
              tuple(a for p in args.param for a in ('-p', p)))
        results = run_freezes(rec, {p.name: p for p in procs}, todo, a_max, period)
        print(format_results(results, a_max, period))
        print(diagnostics_line(rec))
        return 0
    hogs = [subprocess.Popen([sys.executable, '-c', 'while True: pass'],
                             preexec_fn=lambda: os.nice(5)) for _ in range(args.cpu_hogs)]
    try:
        return run_tool('freeze', args.domain, body)
    finally:
        for hog in hogs:
            hog.kill()
            hog.wait()


def start(rec: Recorder, domain: int, log_dir: Path, procs: List[NodeProcess],
          namespace: str, controller_args: Sequence[str] = ()) -> None:
    """Start the loop in ``namespace`` and enable the controller; return once it tracks."""
    start_loop(rec, find_params_file('paper_setup.yaml'), domain, log_dir, procs,
               namespace=namespace, controller_args=tuple(controller_args))
    if not rec.call_enable(True, 30.0, f'{namespace}/adaptive_tracker') or not rec.spin_until(
            lambda: rec.path_time() > 0.0, 60.0):
        raise LoopError('the loop did not start tracking')


if __name__ == '__main__':
    sys.exit(main())
