"""Kill the plant mid-run and start a new one; measure the stop, the resume and the command.

``python -m adaptive_tracker.tools.restarts`` starts plant and controller as two processes
(as :mod:`adaptive_tracker.tools.demo` does, ``config/paper_setup.yaml``, 500 Hz) in a
namespace of their own, tracks, and ``--kills`` times (3) SIGKILLs the plant's process
group and starts a new ``plant`` with ``q0`` the last joint state received before the kill
(a driver comes back where the arm stands), the last restart from a different joint position
(that q moved by ``--moved`` rad on every joint: the arm moved while its driver was down).
No ``~/reset`` or ``~/enable`` call is made. For each restart it prints:

* whether the controller sent zeros after the kill and counted a stale event;
* the time from the new plant's first sample to the first nonzero command (resume);
* the largest |command| from the kill until ``--settle`` s after the resume, against
  ``max_joint_velocity``;
* the largest change of the velocity the plant applied, per controller tick, from the kill
  to ``RAMP`` s after the resume (the smooth start's ramp is 0.5 s), against the
  peak joint acceleration of a smooth start
  (:func:`adaptive_tracker.sim.simulate.smooth_start_acceleration`, as
  :mod:`adaptive_tracker.tools.freeze` judges a freeze), and the largest change from one
  command to the next where it does not slow down (the resume from zero included; the stop,
  to or towards zero, is not);
* the largest |e| after the resume and in the last second of the window.

``--key`` signs the commands (issue 30): a fresh key (mode 0600) on the controller and every
plant. A restarted controller's counter comes from the wall clock, so it is newer than the
old one's: ``obeyed s`` in the controller table is the time from its first nonzero command
to the first nonzero velocity the arm applied, and ``rejected`` the plant's
``rejected.command.*`` counts (a replay rejection there would be a handover stall).
"""

import argparse
from dataclasses import dataclass
import math
from pathlib import Path
import signal
import sys
import time
from typing import List, Optional, Sequence

from adaptive_tracker.core.params import COMMAND_TIMEOUT
from adaptive_tracker.tools.demo import (
    find_params_file,
    LoopError,
    NodeProcess,
    run_tool,
    start_loop,
    start_node,
)
from adaptive_tracker.tools.observer import errors_at_equal_stamps, Recorder, velocity_changes

PERIOD = 1.0 / 500.0
SETTLE = 3.5     # s of wall time measured after each resume: a period and the ramp
MOVED = 0.1      # rad on every joint: the restart from a different q
RAMP = 0.6       # s after the resume over which the applied velocity's changes are judged


@dataclass
class RestartResult:
    """What one plant restart did; velocities in rad/s, lengths in m, times in s."""

    index: int
    q0: Sequence[float]
    moved: float                # |q0 - the last q before the kill|, largest joint
    zeros_after_kill: bool      # a zero command followed the kill
    stale_counted: bool         # the controller's stale_events went up
    resume_s: float             # new plant's first sample -> first nonzero command
    max_command: float          # largest |command| from the kill to the end of the window
    max_step: float             # largest change to a command not slower than the one before
    accel_ratio: float          # largest applied |du| / (a_max max(dt, period))
    applied_step: float         # that |du|
    max_error_after: float      # largest |e| after the resume
    final_error: float          # largest |e| in the window's last second
    stale_events: int           # the controller's counters after the restart
    unobeyed_resumes: int       # re-primes whose commands the arm did not execute (resume.py)


def run_restarts(rec: Recorder, procs: List[NodeProcess], params_file: Path, domain: int,
                 log_dir: Path, namespace: str, a_max: float, kills: int = 3,
                 moved: float = MOVED, settle: float = SETTLE,
                 timeout_s: float = 60.0, plant_args: Sequence[str] = ()
                 ) -> List[RestartResult]:
    """Kill and restart the plant ``kills`` times (the last from a moved q0); measure each.

    ``procs[1]`` must be the running plant (as :func:`start_loop` leaves it); it is
    replaced in ``procs`` by each new one. ``params_file`` is the (namespaced) file the
    loop runs on.
    """
    r = rec.record
    out = []

    def counts(key='stale_events'):
        for name, (_, _, values) in r.diagnostics.items():
            if name.startswith('adaptive_tracker'):
                return int(values.get(key, 0))
        return 0

    for i in range(kills):
        if not rec.spin_until(lambda: False, settle) and any(
                p.popen.poll() is not None for p in procs):
            raise LoopError('a node exited before a plant kill')
        stale0 = counts()
        i0, j0, k0 = len(r.desired), len(r.velocities), len(r.commands)
        plant = procs[1]
        plant.send(signal.SIGKILL)
        plant.popen.wait(10)
        zeros = rec.spin_until(lambda k0=k0: any(not any(u) for _, u in r.commands[k0:]), 5.0)
        # a driver comes back where the arm stands: the last joint state before the kill
        q_last = r.joints[max(r.joints)]
        q0 = list(q_last)
        args = ['-r', f'__ns:={namespace}'] if namespace else []
        if i == kills - 1 and moved:
            q0 = [q + moved for q in q0]
        args += ['-p', 'q0:=[' + ', '.join(f'{q:.9f}' for q in q0) + ']', *plant_args]
        j_new = len(r.velocities)
        t_kill_ns = time.time_ns()
        procs[1] = start_node('plant', params_file, domain, log_dir, args,
                              label=f'plant_{i + 2}')
        def new_sample(t0=t_kill_ns, j=j_new):
            return any(t > t0 for t, _ in r.velocities[j:])
        if not rec.spin_until(new_sample, timeout_s):
            raise LoopError(f'restarted plant {i + 2} published nothing within {timeout_s:g} s')
        first_new = next(k for k in range(j_new, len(r.velocities))
                         if r.velocities[k][0] > t_kill_ns)
        t_first = time.monotonic()
        k_zero = len(r.commands)
        if not rec.spin_until(lambda k=k_zero: any(any(u) for _, u in r.commands[k:]), timeout_s):
            raise LoopError(f'the controller did not resume on plant {i + 2} within '
                            f'{timeout_s:g} s')
        resume = time.monotonic() - t_first
        t_resume_ns = time.time_ns()
        rec.spin_until(lambda: False, settle)
        rec.spin_until(lambda s0=stale0: counts() > s0, 2.5)      # diagnostics are 1 Hz
        cmds = [u for _, u in r.commands[k0:]]
        # command to command where the command does not slow down (a resume from zero
        # included); slowing to or towards a stop (stale data, a stall's re-prime) is not a
        # lurch
        steps = [max(abs(a - b) for a, b in zip(u1, u0)) for u0, u1 in zip(cmds, cmds[1:])
                 if max(map(abs, u1)) >= max(map(abs, u0))]
        # the old plant's samples until the kill, then the new plant's: the gap is a stop
        # judged over the stop and the resume's ramp (RAMP): a machine stall later in the
        # window is tools/freeze.py's subject, not the restart's
        applied = r.velocities[max(j0 - 1, 0):j_new] + [
            v for v in r.velocities[first_new:] if v[0] <= t_resume_ns + RAMP * 1e9]
        changes = velocity_changes(applied, PERIOD, COMMAND_TIMEOUT)

        def ratio(c):
            return c[1] / (a_max * max(c[2], PERIOD))
        worst = max(changes, key=ratio, default=(0, 0.0, math.inf))
        errors = errors_at_equal_stamps(r, i0)
        t_end = r.desired[-1][0] if r.desired else 0
        last = [math.dist(r.pose[t], xd) for t, xd in r.desired[i0:]
                if t > t_end - 1e9 and t in r.pose]
        out.append(RestartResult(
            i + 1, q0, max(abs(a - b) for a, b in zip(q0, q_last)), zeros, counts() > stale0,
            resume,
            max((max(map(abs, u)) for u in cmds), default=0.0), max(steps, default=0.0),
            ratio(worst), worst[1], max(errors, default=math.nan),
            max(last, default=math.nan), counts(), counts('unobeyed_resumes')))
    return out


@dataclass
class ControllerRestart:
    """One controller restart (SIGINT, a new process): where a_hat started, what it cost."""

    estimate_file: str          # '' : off
    a_before: Sequence[float]   # the old controller's last a_hat, m
    a_start: Sequence[float]    # the new controller's first a_hat, m
    a_nominal: Sequence[float]
    stop_code: Optional[int]
    max_error: float            # largest |e| over one period after the new one commands
    max_command: float
    accel_ratio: float
    obeyed_s: float = math.nan  # its first nonzero command -> the arm's first nonzero velocity


def restart_controller(rec: Recorder, procs: List[NodeProcess], params_file: Path,
                       domain: int, log_dir: Path, namespace: str, a_max: float,
                       controller_args: Sequence[str] = (), period_s: float = math.pi,
                       timeout_s: float = 60.0) -> ControllerRestart:
    """SIGINT the controller (``procs[0]``), start a new one with ``controller_args``.

    Stopped as the path passes x_d(0), where a new controller starts it. The new one waits
    ``command_claim_wait`` watching the topic, then commands the plant (the old commander
    left the graph and the arm stands still); measured over ``period_s`` from its first
    nonzero command.
    """
    from adaptive_tracker.core.paths import make_path

    r = rec.record
    # stop where the path starts: a new controller starts the path at x_d(0), whatever the
    # arm's place (no approach in main yet: issue 11), so only there does the restart
    # measure the estimate and not a jump
    p0 = make_path('circle').position(0.0)
    if not rec.spin_until(lambda: r.desired and math.dist(r.desired[-1][1][:2], p0) < 2e-3,
                          timeout_s):
        raise LoopError('the path did not pass its start point')
    a_before = r.a_hat
    code, _ = procs[0].stop(signal.SIGINT, 10.0)
    rec.spin_until(lambda: False, 1.0)     # the old one's last messages, queued here
    n_a, j0 = len(r.a_hats), len(r.velocities)
    args = (['-r', f'__ns:={namespace}'] if namespace else []) + list(controller_args)
    procs[0] = start_node('controller', params_file, domain, log_dir, args,
                          label=f'controller_{len(r.a_hats)}')
    if not rec.spin_until(lambda: len(r.a_hats) > n_a, timeout_s):
        raise LoopError(f'the restarted controller published no a_hat within {timeout_s:g} s')
    a_start = r.a_hats[n_a][1]
    k0 = len(r.commands)
    if not rec.spin_until(lambda: any(any(u) for _, u in r.commands[k0:]), timeout_s):
        raise LoopError('the restarted controller sent no nonzero command')
    t_commands = time.monotonic()
    rec.spin_until(lambda: any(any(v) for _, v in r.velocities[j0:]), timeout_s)
    obeyed = time.monotonic() - t_commands if any(any(v) for _, v in r.velocities[j0:]) \
        else math.inf
    k1 = next(k for k in range(k0, len(r.commands)) if any(r.commands[k][1]))
    i0 = r.commands[k1][0]                  # desired_pose index of that tick
    rec.spin_until(lambda: False, period_s)
    changes = velocity_changes(r.velocities[max(j0 - 1, 0):], PERIOD, COMMAND_TIMEOUT)
    ratio = max((c[1] / (a_max * max(c[2], PERIOD)) for c in changes), default=0.0)
    from adaptive_tracker.core.params import PAPER_A_NOMINAL
    return ControllerRestart(
        next((a for a in controller_args if a.startswith('estimate_file:=')), ''),
        a_before, a_start, PAPER_A_NOMINAL, code,
        max(errors_at_equal_stamps(r, i0), default=math.nan),
        max((max(map(abs, u)) for _, u in r.commands[k0:]), default=0.0), ratio, obeyed)


def format_controller_restarts(results: Sequence[ControllerRestart]) -> str:
    """Render the controller restarts."""
    def v(a):
        return '[' + ', '.join(f'{x:.4f}' for x in a) + ']'
    lines = [f'{"estimate_file":14} {"exit":>4} {"a_hat before stop":>34} '
             f'{"a_hat at start":>34} {"max|e| 1st T mm":>15} {"max|u|":>7} '
             f'{"|du|/(a_max dt)":>15} {"obeyed s":>8}']
    for x in results:
        lines.append(f'{"on" if x.estimate_file else "off (nominal)":14} {x.stop_code!s:>4} '
                     f'{v(x.a_before):>34} {v(x.a_start):>34} {x.max_error * 1e3:15.3f} '
                     f'{x.max_command:7.3f} {x.accel_ratio:15.2f} {x.obeyed_s:8.3f}')
    return '\n'.join(lines)


def format_results(results: Sequence[RestartResult], a_max: float, limit: float) -> str:
    """Render the restarts as the table the CLI and the test print."""
    lines = [f'velocity limit {limit:g} rad/s; smooth start peak joint acceleration a_max = '
             f'{a_max:.3g} rad/s^2 = {a_max * PERIOD:.4f} rad/s per {PERIOD * 1e3:g} ms tick',
             f'{"restart":7} {"q0 moved":8} {"zeros":5} {"stale":5} {"resume s":>8} '
             f'{"max|u|":>7} {"max step":>8} {"|du|/(a_max dt)":>15} {"max|e| mm":>10} '
             f'{"last 1 s mm":>11} {"unobeyed":>8}']
    for x in results:
        lines.append(f'{x.index:7d} {x.moved:8.3f} {str(x.zeros_after_kill):5} '
                     f'{str(x.stale_counted):5} {x.resume_s:8.3f} {x.max_command:7.3f} '
                     f'{x.max_step:8.4f} {x.accel_ratio:15.2f} {x.max_error_after * 1e3:10.3f} '
                     f'{x.final_error * 1e3:11.3f} {x.unobeyed_resumes:8d}')
    return '\n'.join(lines)


def start(rec: Recorder, domain: int, log_dir: Path, procs: List[NodeProcess],
          namespace: str, controller_args: Sequence[str] = (),
          plant_args: Sequence[str] = ()) -> Path:
    """Start the loop in ``namespace``, enable it, wait for tracking; return its params file."""
    start_loop(rec, find_params_file('paper_setup.yaml'), domain, log_dir, procs,
               namespace=namespace, controller_args=controller_args, plant_args=plant_args)
    if not rec.call_enable(True, 30.0, f'{namespace}/adaptive_tracker'):
        raise LoopError('the controller did not answer ~/enable')
    k = len(rec.record.commands)
    if not rec.spin_until(lambda: any(any(u) for _, u in rec.record.commands[k:]), 60.0):
        raise LoopError('the loop did not start tracking')
    return log_dir / 'paper_setup.yaml'


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Command line: kill and restart the plant of a fresh loop, print the table."""
    from adaptive_tracker.core.law import LawConfig
    from adaptive_tracker.sim.simulate import smooth_start_acceleration

    ap = argparse.ArgumentParser(prog='restarts', description=__doc__.split('\n')[0])
    ap.add_argument('--kills', type=int, default=3)
    ap.add_argument('--moved', type=float, default=MOVED,
                    help='rad added to every joint of q0 for the last restart (0: none)')
    ap.add_argument('--settle', type=float, default=SETTLE)
    ap.add_argument('--controller', action='store_true',
                    help='then restart the controller: once from nominal, once from its '
                    'estimate_file')
    ap.add_argument('--key', action='store_true',
                    help='sign the commands: a fresh key on controller and plants')
    ap.add_argument('--domain', type=int, default=None)
    args = ap.parse_args(argv)
    a_max = smooth_start_acceleration(config=LawConfig(), rate_hz=500.0)

    def body(rec, procs, domain, namespace, tmp):
        keyed = []
        if args.key:
            from adaptive_tracker.core.signing import write_key
            write_key(tmp / 'command.key')
            keyed = ['-p', f'command_key_file:={tmp / "command.key"}']
        pf = start(rec, domain, tmp, procs, namespace, keyed, keyed)
        results = run_restarts(rec, procs, pf, domain, tmp, namespace, a_max, args.kills,
                               args.moved, args.settle, plant_args=keyed)
        print(format_results(results, a_max, LawConfig().max_joint_velocity))
        if args.controller:
            state = tmp / 'a_hat.json'
            # the loop's first controller wrote no file: restart into one that does
            cr = [restart_controller(rec, procs, pf, domain, tmp, namespace, a_max, keyed)]
            on = ['-p', f'estimate_file:={state}', *keyed]
            restart_controller(rec, procs, pf, domain, tmp, namespace, a_max, on)
            rec.spin_until(lambda: False, 3.0)
            cr.append(restart_controller(rec, procs, pf, domain, tmp, namespace, a_max, on))
            print()
            print(format_controller_restarts(cr))
        if args.key:
            rejected = {k: v for name, (_, _, values) in rec.record.diagnostics.items()
                        if name.startswith('kinematic_plant')
                        for k, v in values.items() if k.startswith('rejected.command.')}
            print(f"the plant's rejected commands (last status): {rejected}")
        return 0
    return run_tool('restarts', args.domain, body)


if __name__ == '__main__':
    sys.exit(main())
