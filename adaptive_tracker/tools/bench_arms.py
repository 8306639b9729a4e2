"""The many-arm table (issue 13.4): N loops in /arm1 ... /armN at 250 and 500 Hz, N = 1, 2, 4, 8.

``python -m adaptive_tracker.tools.bench_arms [--rates 250,500] [--arms 1,2,4,8]
[--periods 3]`` runs :func:`adaptive_tracker.tools.multi_arm.run_arms` for every (rate, N)
in turn, on the paper's circle (config/paper_setup.yaml, plant 1 kHz), and prints for each
arm max |e| after the first period and the share of late control ticks (> 1.5 periods) in
the tracked window, the stops (stale measurements or a stalled arm: the law re-primes
with a new smooth start) and the longest tick gap, against the floor: the offline
simulator's max |e| after T at that rate (the loop without timing), and the late periods
of a trivial 1 kHz rclpy timer running in the same window. It asserts nothing; the load
average is printed with every run.
"""

import argparse
import json
import math
import os
from pathlib import Path
import random
import statistics
import sys
import tempfile
from typing import Dict, List

import yaml

from adaptive_tracker.tools.multi_arm import (
    CONTROLLER,
    format_result,
    node_parameters,
    PLANT,
    run_arms,
)


def offline_after(params_file: Path, rate_hz: float, periods: int) -> float:
    """Return the offline simulator's max |e| after T for the file's loop at ``rate_hz``."""
    from adaptive_tracker.tools.demo import offline_metrics

    data = yaml.safe_load(params_file.read_text())
    ctrl = {**node_parameters(data, CONTROLLER), 'rate_hz': float(rate_hz)}
    ctrl = {k: tuple(v) if isinstance(v, list) else v for k, v in ctrl.items()}
    plant = {k: tuple(v) if isinstance(v, list) else v
             for k, v in node_parameters(data, PLANT).items()}
    return offline_metrics(ctrl, plant, periods)['max_e_after']


def table(runs: List[Dict], offline: Dict[float, float]) -> str:
    """Return the Markdown table of docs/performance.md from the runs."""
    rows = ['| rate | N | max \\|e\\| after T per arm: median / worst (mm) | offline (mm) | '
            'late ticks per arm: median / worst | stops, all arms | longest tick gap | '
            'floor timer late | load | all ran |',
            '|---|---|---|---|---|---|---|---|---|---|']
    for r in runs:
        arms = [a for a in r['per_arm'].values() if 'max_e_after' in a]
        e = [a['max_e_after'] * 1e3 for a in arms]
        late = [a['late'] * 100 for a in arms if 'late' in a]
        fl = r.get('floor_late')
        fl_text = f'{fl * 100:.2f} %' if fl is not None else 'n/a'
        e_text = f'{statistics.median(e):.3f} / {max(e):.3f}' if e else 'n/a'
        late_text = f'{statistics.median(late):.2f} % / {max(late):.2f} %' if late else 'n/a'
        done = '' if r.get('completed') else ' (not all completed)'
        stops = sum(a.get('stops', 0) for a in arms)
        gap = max((a.get('max_gap_ms', 0.0) for a in arms), default=math.nan)
        rows.append(f'| {r["rate_hz"]:g} Hz | {r["arms"]} | {e_text} | '
                    f'{offline.get(r["rate_hz"], math.nan) * 1e3:.3f} | {late_text} | {stops} | '
                    f'{gap:.0f} ms | {fl_text} | '
                    f'{r["load"][0]:.1f}-{r["load"][-1]:.1f} | {len(arms)}/{r["arms"]}{done} |')
    return '\n'.join(rows)


def main(argv=None) -> int:
    """Command line (see the module docstring)."""
    ap = argparse.ArgumentParser(prog='bench_arms', description=__doc__.split('\n')[0])
    ap.add_argument('--rates', default='250,500', help='controller rates, Hz')
    ap.add_argument('--arms', default='1,2,4,8', help='numbers of arms')
    ap.add_argument('--periods', type=int, default=3)
    ap.add_argument('--deadline', type=float, default=240.0, help='per run, s')
    ap.add_argument('--monitor-rate', type=float, default=None,
                    help="controllers' monitor_rate_hz (default: the node's)")
    ap.add_argument('--out', type=Path, help='node logs (default: a temporary directory)')
    ap.add_argument('--json', metavar='FILE', help='also write every figure as JSON')
    args = ap.parse_args(argv)
    if args.periods < 2:
        ap.error('--periods must be >= 2 (the error after the first period)')
    from adaptive_tracker.tools.bench import machine
    from adaptive_tracker.tools.demo import find_params_file, start_node

    domain = int(os.environ.get('ROS_DOMAIN_ID') or random.randint(1, 100))
    info = machine()
    print(f'bench_arms: {info["nproc"]} CPUs, {info["cpu"]}, load average {info["load"]}; '
          f'ROS_DOMAIN_ID={domain}')
    print('command: python -m adaptive_tracker.tools.bench_arms ' + ' '.join(
        argv if argv is not None else sys.argv[1:]))
    params_file = find_params_file('paper_setup.yaml')
    rates = [float(r) for r in args.rates.split(',')]
    offline = {rate: offline_after(params_file, rate, args.periods) for rate in rates}
    runs = []
    out = args.out or Path(tempfile.mkdtemp(prefix='bench_arms_'))
    for rate in rates:
        for n in [int(k) for k in args.arms.split(',')]:
            r = run_arms(n, rate, args.periods, domain, out / f'{rate:g}Hz_{n}arms',
                         params_file, start_node, args.deadline, args.monitor_rate)
            print(format_result(r, offline[rate]), flush=True)
            runs.append(r)
    print()
    print(table(runs, offline))
    if args.json:
        with open(args.json, 'w') as f:
            json.dump({'runs': runs, 'offline': offline, 'machine': info}, f, indent=1,
                      default=str)
    return 0


if __name__ == '__main__':
    sys.exit(main())
