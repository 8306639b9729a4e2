"""Stall the whole loop at random, as a host that takes its CPUs away does; measure each stall.

``python -m adaptive_tracker.tools.stalls --count 30 --ms 30,50`` starts plant and controller
(as :mod:`adaptive_tracker.tools.freeze` does, ``config/paper_setup.yaml``, with
``--realtime-priority``) and then, at random points of the path, stops both processes with
SIGSTOP in a random order for a random time in the ``--ms`` range, and continues them in a
random order. That is what the soak (docs/reliability.md) sees when the VM itself stalls:
both nodes' tick gaps at once. For each stall it prints, from the
``joint_velocity_commands``, ``joint_states`` and ``ee_pose`` / ``desired_pose`` pairs of
the 0.8 s after it:

* the largest |ee_pose - desired_pose| at equal stamps;
* the largest change between two consecutive commands that are not a stop;
* the largest step of the velocity the plant applied between two of its samples (a step to
  zero, the plant's command timeout, is not counted; the step back from it is).

``--seed`` makes the stalls' times, durations and orders repeatable.
"""

import argparse
import bisect
import math
import os
import random
import signal
import sys
import time
from typing import Dict, List, Sequence

from adaptive_tracker.tools.demo import (
    find_params_file,
    LoopError,
    NodeProcess,
    run_tool,
    start_loop,
)
from adaptive_tracker.tools.observer import Record, Recorder
from adaptive_tracker.tools.soak import REALTIME_PRIORITY

AFTER = 0.8      # s measured after each stall


def largest_step(samples: Sequence, lo: int, hi: int) -> float:
    """Return the largest change between consecutive vectors of ``samples[lo:hi]``.

    A change to all-zero (a stop) is not counted; the step back from it is.
    """
    out = 0.0
    for j in range(max(lo, 1), min(hi, len(samples))):
        u, prev = samples[j][1], samples[j - 1][1]
        if any(u):
            out = max(out, max(abs(a - b) for a, b in zip(u, prev)))
    return out


def measure(r: Record, t_ns: int, after: float = AFTER) -> Dict[str, float]:
    """Return the figures of the stall that began at ``t_ns`` (wall clock, ns)."""
    end = t_ns + int(after * 1e9)
    errors = [math.dist(r.pose[t], xd) for t, xd in r.desired
              if t_ns - 5_000_000 <= t <= end and t in r.pose]
    stamps = [t for t, _ in r.desired]
    k0, k1 = bisect.bisect_left(stamps, t_ns), bisect.bisect_right(stamps, end)
    cmds = [(k, u) for k, u in r.commands if k0 <= k <= k1]
    vt = [t for t, _ in r.velocities]
    v0, v1 = bisect.bisect_left(vt, t_ns), bisect.bisect_right(vt, end)
    return {'max_e_mm': max(errors, default=math.nan) * 1e3,
            'max_command_change': largest_step(cmds, 0, len(cmds)),
            'max_arm_step': largest_step(r.velocities, v0, v1)}


def run_stalls(rec: Recorder, procs: Dict[str, NodeProcess], count: int, lo: float,
               hi: float, rng: random.Random) -> List[Dict[str, float]]:
    """Stall both processes ``count`` times, each for U(lo, hi) s; return the figures."""
    out = []
    group = list(procs.values())
    for _ in range(count):
        rec.spin_until(lambda: False, rng.uniform(1.0, 4.0))     # anywhere on the path
        rng.shuffle(group)
        t0 = time.time_ns()
        for p in group:
            p.send(signal.SIGSTOP)
        seconds = rng.uniform(lo, hi)
        try:
            time.sleep(seconds)
        finally:
            rng.shuffle(group)
            for p in group:
                p.send(signal.SIGCONT)
        held = (time.time_ns() - t0) * 1e-9
        rec.spin_until(lambda: False, AFTER + 0.2)
        out.append({'t_ns': t0, 'held_ms': held * 1e3, **measure(rec.record, t0)})
    return out


def format_results(rows: Sequence[Dict[str, float]]) -> str:
    """Render one line a stall and the worst of each column."""
    lines = [f'{"stall":>5} {"held ms":>8} {"max|e| mm":>10} {"cmd change":>11} '
             f'{"arm step":>9}']
    for i, r in enumerate(rows, 1):
        lines.append(f'{i:5d} {r["held_ms"]:8.1f} {r["max_e_mm"]:10.3f} '
                     f'{r["max_command_change"]:11.3f} {r["max_arm_step"]:9.3f}')
    if rows:
        lines.append(f'{"worst":>5} {max(r["held_ms"] for r in rows):8.1f} '
                     f'{max(r["max_e_mm"] for r in rows):10.3f} '
                     f'{max(r["max_command_change"] for r in rows):11.3f} '
                     f'{max(r["max_arm_step"] for r in rows):9.3f}')
    return '\n'.join(lines)


def main(argv=None) -> int:
    """Command line: stall a fresh loop ``--count`` times and print the table."""
    ap = argparse.ArgumentParser(prog='stalls', description=__doc__.split('\n')[0])
    ap.add_argument('--count', type=int, default=30, help='stalls (default 30)')
    ap.add_argument('--ms', default='30,50', help='LO,HI: each stall lasts U(LO, HI) ms')
    ap.add_argument('--realtime-priority', type=int, default=REALTIME_PRIORITY,
                    help="both nodes' realtime_priority (default: the soak's, "
                    f'{REALTIME_PRIORITY}; 0: normal scheduler)')
    ap.add_argument('--seed', type=int, default=2)
    ap.add_argument('--domain', type=int, default=None)
    args = ap.parse_args(argv)
    try:
        lo, hi = (float(v) * 1e-3 for v in args.ms.split(','))
    except ValueError:
        ap.error('--ms: LO,HI in ms, e.g. 30,50')
    if not 0.0 < lo <= hi or args.count < 1 or not 0 <= args.realtime_priority <= 99:
        ap.error('need 0 < LO <= HI, --count >= 1, --realtime-priority in [0, 99]')
    priority = ('-p', f'realtime_priority:={args.realtime_priority}')

    def body(rec, procs, domain, namespace, log_dir):
        start_loop(rec, find_params_file('paper_setup.yaml'), domain, log_dir, procs,
                   namespace=namespace, plant_args=priority, controller_args=priority)
        if not rec.call_enable(True, 30.0, f'{namespace}/adaptive_tracker'):
            raise LoopError('the controller did not answer ~/enable')
        rec.spin_until(lambda: False, 8.0)        # past the smooth start and warm-up
        rows = run_stalls(rec, {p.name: p for p in procs}, args.count, lo, hi,
                          random.Random(args.seed))
        print(format_results(rows))
        print(f'load average {" ".join(f"{v:.2f}" for v in os.getloadavg())}')
        return 0
    return run_tool('stalls', args.domain, body)


if __name__ == '__main__':
    sys.exit(main())
