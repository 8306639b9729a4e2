"""The controller against its floor: the relay under the same plant, in one run (issue 13.1).

``python -m adaptive_tracker.tools.bench_floor`` (docs/performance.md, section (g)) runs,
for each rate (500 Hz and 1 kHz), phases of three processes on one ROS domain:

* the plant (``PlantNode``, 1 kHz) and a trivial 1 kHz rclpy timer (the platform floor),
* with either the controller (``ControllerNode``) or the relay (``tools/relay.py``: the
  controller's subscriptions, QoS, command publisher and timer, no law) at the rate.

Phases alternate controller, relay, relay, controller, ... (``--repeats``), so slow drifts of
the shared machine's load fall on both alike; every process is the package's node in a thin
instrumented subclass (``bench --child``), on the EventsExecutor as the nodes run it. Each
phase measures, over a window after the warm-up:

* CPU per tick: the controller (relay) process's own CPU time (every thread, sampled every
  50th tick by the process itself) over its ticks inside the window, so start-up is never
  counted (the CPU share from /proc over the window is printed too);
* command inter-arrival at the plant (CLOCK_MONOTONIC at each ``joint_velocity_commands``
  callback): p99 and the share of gaps over 1.5 nominal periods ("late");
* the same two of the trivial timer's periods in the same phase.

It prints the ratios the issue sets as targets (CPU per tick controller / relay <= 1.25 at
500 Hz and 1 kHz; at 1 kHz command inter-arrival p99 <= 1.3x the timer's p99 and late
periods <= 2x the timer's + 1 %) and the load average during each phase. It asserts
nothing: the figures depend on the machine. ``--profile DIR`` runs controller, relay and
plant under cProfile and prints the top of each profile (docs/performance.md, section (h)).
"""

import argparse
import json
import math
import os
from pathlib import Path
import pstats
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from typing import Dict, List, Optional, Sequence

from adaptive_tracker.tools.bench import machine, pct, proc_cpu_s, REPO_ROOT

LATE = 1.5      # a gap longer than this many nominal periods is a late period
TARGETS = {'cpu_per_tick': 1.25, 'p99': 1.3, 'late_factor': 2.0, 'late_extra': 0.01}


def gap_stats(times_ns: Sequence[int], lo: int, hi: int, rate: float) -> Dict:
    """Return the gaps of ``times_ns`` within [lo, hi]: count, p50, p99, max (ms), late share."""
    t = [v for v in times_ns if lo <= v <= hi]
    d = [(b - a) * 1e-6 for a, b in zip(t, t[1:])]
    if len(d) < 10:
        return {'n': len(d)}
    nominal = 1e3 / rate
    return {'n': len(d), 'p50': pct(d, 50), 'p99': pct(d, 99), 'max': max(d),
            'late': sum(v > LATE * nominal for v in d) / len(d)}


def own_cpu_per_tick(rec: Dict, lo: int, hi: int) -> float:
    """Return CPU us per tick from the process's own samples inside [lo, hi].

    The child samples its process CPU time (all threads) every 50th tick, so time spent
    before its first tick (imports, the start-up of DDS, the claim wait) is left out even
    when it starts late in the window.
    """
    s = [c for c in rec.get('cpu', ()) if lo <= c[0] <= hi]
    if len(s) < 2 or s[-1][2] <= s[0][2]:
        return math.nan
    return (s[-1][1] - s[0][1]) / (s[-1][2] - s[0][2]) * 1e-3


def floor_phase(role: str, rate: float, seconds: float, warmup: float, env: Dict[str, str],
                params: Sequence[str] = (), profile_dir: Optional[Path] = None,
                monitor: bool = False) -> Dict:
    """Run plant + ``role`` (controller | relay) at ``rate`` + trivial timer; measure a window.

    ``monitor``: a fourth process subscribes to the monitor topics, as a recorder would.
    """
    tmp = tempfile.mkdtemp(prefix='at_floor_')
    start = time.monotonic_ns()
    w0 = start + int(warmup * 1e9)
    w1 = w0 + int(seconds * 1e9)
    end = w1 + int(0.3e9)
    procs = {}
    for who in ('plant', role, 'floor') + (('monitor',) if monitor else ()):
        out = os.path.join(tmp, who + '.json')
        cmd = [sys.executable, '-m', 'adaptive_tracker.tools.bench', '--child', who,
               '--out', out, '--end', str(end),
               '--rate', str(rate if who == role else 1000.0), '--executor', 'events']
        if who == role:
            cmd += [x for p in ('command_claim_wait=0.5', *params) for x in ('--param', p)]
        if profile_dir is not None and who in ('plant', role):
            tag = '_'.join((role, *params)).replace('=', '')
            cmd += ['--profile', str(profile_dir / f'{who}_under_{tag}_{rate:g}Hz.pstats')]
        procs[who] = (subprocess.Popen(cmd, env=env, start_new_session=True,
                                       stdout=subprocess.DEVNULL, stderr=subprocess.PIPE), out)
    cpu0, cpu1 = {}, {}
    time.sleep(max(0.0, (w0 - time.monotonic_ns()) * 1e-9))
    load0 = os.getloadavg()[0]
    for who, (p, _) in procs.items():
        cpu0[who] = proc_cpu_s(p.pid)
    time.sleep(max(0.0, (w1 - time.monotonic_ns()) * 1e-9))
    for who, (p, _) in procs.items():
        cpu1[who] = proc_cpu_s(p.pid)
    load1 = os.getloadavg()[0]
    recs, errors = {}, {}
    for who, (p, out) in procs.items():
        try:
            _, err = p.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)     # our own child's group only
            _, err = p.communicate()
        if p.returncode != 0 or not os.path.exists(out):
            errors[who] = err.decode(errors='replace')[-2000:]
            continue
        with open(out) as f:
            recs[who] = json.load(f)
    shutil.rmtree(tmp, ignore_errors=True)
    window = (w1 - w0) * 1e-9
    if not errors:
        # on a loaded machine the controller may start commanding after the window opened:
        # the figures then start 1 s after its first command reached the plant
        arrivals = recs['plant']['arrivals']
        if arrivals:
            w0 = max(w0, arrivals[0] + int(1e9))
    res = {'role': role, 'rate': rate, 'seconds': window, 'load': (load0, load1),
           'errors': errors, 'params': list(params), 'monitor': monitor,
           'cpu': {who: (cpu1[who] - cpu0[who]) / window for who in procs}}
    if errors:
        return res
    res['measured_s'] = (w1 - w0) * 1e-9
    if res['measured_s'] < 2.0:
        res['errors'] = {role: f'commanded for only {res["measured_s"]:.1f} s of the window'}
        return res
    ticks = [t for t in recs[role]['ticks'] if w0 <= t <= w1]
    res['ticks'] = len(ticks)
    res['cpu_per_tick_us'] = own_cpu_per_tick(recs[role], w0, w1)
    res['plant_cpu_per_sample_us'] = own_cpu_per_tick(recs['plant'], w0, w1)
    res['commands'] = gap_stats(recs['plant']['arrivals'], w0, w1, rate)
    res['timer'] = gap_stats(recs['floor']['ticks'], w0, w1, 1000.0)
    res['control_ticks'] = gap_stats(recs[role]['ticks'], w0, w1, rate)
    return res


def print_phase(r: Dict) -> None:
    """Print one phase as a line."""
    label = r['role'] + ''.join(f' {p}' for p in r['params'])
    head = f'  {r["rate"]:6g} Hz {label:10}'
    if r['errors']:
        for who, err in r['errors'].items():
            print(f'{head} {who} failed: ' + err.strip().replace('\n', '\n      '))
        return
    c, t = r['commands'], r['timer']
    if c.get('n', 0) < 10 or t.get('n', 0) < 10:
        print(f'{head} too few samples (commands {c.get("n")}, timer {t.get("n")})')
        return
    print(f'{head} CPU {r["cpu"][r["role"]] * 100:5.1f} %, {r["cpu_per_tick_us"]:6.1f} us/tick '
          f'({r["ticks"]} ticks in {r["measured_s"]:.1f} s); plant '
          f'{r["cpu"]["plant"] * 100:5.1f} %, '
          f'{r["plant_cpu_per_sample_us"]:5.1f} us/sample; own ticks p99 '
          f'{r["control_ticks"]["p99"]:.3f} ms, late {r["control_ticks"]["late"] * 100:.2f} %; '
          f'commands at plant p99 '
          f'{c["p99"]:.3f} ms, late {c["late"] * 100:.2f} %; timer p99 {t["p99"]:.3f} ms, late '
          f'{t["late"] * 100:.2f} %; load {r["load"][0]:.2f}-{r["load"][1]:.2f}')


def label_of(p: Dict) -> str:
    """Return the name of a phase's variant: the role and its parameters."""
    return ' '.join([p['role'], *p['params']])


def summarize(phases: List[Dict]) -> Dict:
    """Return the issue's ratios per rate and controller variant (medians over repeats)."""
    import statistics
    out = {}

    def med(ps, f):
        return statistics.median(f(p) for p in ps)

    for rate in sorted({p['rate'] for p in phases}):
        ok = [p for p in phases if p['rate'] == rate and not p['errors']
              and p.get('commands', {}).get('n', 0) >= 10 and p.get('timer', {}).get('n', 0) >= 10]
        relay = [p for p in ok if p['role'] == 'relay']
        if not relay:
            continue
        s = {'relay_us': med(relay, lambda p: p['cpu_per_tick_us']),
             'load': (min(p['load'][0] for p in ok), max(p['load'][1] for p in ok)),
             'variants': {}}
        for label in dict.fromkeys(label_of(p) for p in ok):
            ps = [p for p in ok if label_of(p) == label]
            v = {'cpu_us': med(ps, lambda p: p['cpu_per_tick_us']),
                 'cmd_p99': med(ps, lambda p: p['commands']['p99']),
                 'timer_p99': med(ps, lambda p: p['timer']['p99']),
                 'p99_ratio': med(ps, lambda p: p['commands']['p99'] / p['timer']['p99']),
                 'late': med(ps, lambda p: p['commands']['late']),
                 'timer_late': med(ps, lambda p: p['timer']['late']),
                 'plant_us': med(ps, lambda p: p['plant_cpu_per_sample_us']),
                 'phases': len(ps)}
            v['cpu_ratio'] = v['cpu_us'] / s['relay_us']
            s['variants'][label] = v
        out[rate] = s
    return out


def print_summary(summary: Dict) -> None:
    """Print the targets of issue 13.1 against the measured ratios."""
    print('\n  targets (issue 13.1), medians over the phases of this run:')
    for rate, s in summary.items():
        print(f'  {rate:g} Hz (load {s["load"][0]:.2f}-{s["load"][1]:.2f}), relay '
              f'{s["relay_us"]:.1f} us CPU per tick:')
        for label, c in s['variants'].items():
            line = f'    {label:32} CPU/tick {c["cpu_us"]:6.1f} us = {c["cpu_ratio"]:.2f}x relay'
            if label != 'relay':
                ok = c['cpu_ratio'] <= TARGETS['cpu_per_tick']
                line += f' (<= {TARGETS["cpu_per_tick"]}: {"met" if ok else "NOT met"})'
            if rate == 1000.0:
                late_max = TARGETS['late_factor'] * c['timer_late'] + TARGETS['late_extra']
                v1 = 'met' if c['p99_ratio'] <= TARGETS['p99'] else 'NOT met'
                v2 = 'met' if c['late'] <= late_max else 'NOT met'
                line += (f'; commands p99 {c["cmd_p99"]:.3f} ms vs timer {c["timer_p99"]:.3f} ms '
                         f'= {c["p99_ratio"]:.2f}x (<= {TARGETS["p99"]}: {v1}); late '
                         f'{c["late"] * 100:.2f} % vs timer {c["timer_late"] * 100:.2f} % (<= '
                         f'{late_max * 100:.2f} %: {v2})')
            print(line)


def print_profiles(profile_dir: Path, top: int) -> None:
    """Print the top of each profile written by the phases (cumulative time)."""
    for f in sorted(profile_dir.glob('*.pstats')):
        print(f'\n  --- profile {f.stem} (top {top} by own time) ---')
        st = pstats.Stats(str(f), stream=sys.stdout)
        st.sort_stats('tottime').print_stats(top)


def micro(reps: int = 20000) -> Dict[str, float]:
    """Return per-call costs (us, best of 5) of what the profile of section (h) points at.

    Each pair is the old and the new way, measured side by side in this process.
    """
    from array import array
    import math

    import numpy as np
    import rclpy

    from adaptive_tracker.core.kinematics import chain_param_matrix
    from adaptive_tracker.core.robots import load_robot
    from adaptive_tracker.nodes.support import clock_ns

    def timed(fn) -> float:
        best = math.inf
        for _ in range(5):
            t0 = time.perf_counter_ns()
            for _ in range(reps):
                fn()
            best = min(best, (time.perf_counter_ns() - t0) / reps * 1e-3)
        return best

    rows = {}
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node('bench_micro', context=context)
        clock = node.get_clock()
        read = clock_ns(clock)
        rows['clock: now().nanoseconds (before)'] = timed(lambda: clock.now().nanoseconds)
        rows['clock: support.clock_ns (after)'] = timed(read)
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
    robot = load_robot('planar4')
    arm, a = robot.true_arm((0.3, 0.3, 0.1, 0.2), 0.0)
    q = (0.1, 0.2, 1.5, 0.3)
    phi, qa, av = np.empty((arm.m, arm.l)), np.empty(arm.n), np.asarray(a, dtype=float)

    def fk_buffers():
        qa[:] = q
        chain_param_matrix(arm.chain, qa, phi)
        return tuple((phi @ av).tolist())
    fk_buffers()
    rows['plant sample: arm.fk(q, a) (kept)'] = timed(lambda: arm.fk(q, a))
    rows['plant sample: compiled Phi into buffers, Phi @ a'] = timed(fk_buffers)
    rows['plant sample: finiteness of q, u, x'] = timed(
        lambda: all(map(math.isfinite, (*q, *q, *fk_buffers()))))
    rows["command out: array('d', u)"] = timed(lambda: array('d', q))
    return rows


def run(rates: Sequence[float], repeats: int, seconds: float, warmup: float,
        variants: Sequence[Sequence[str]] = (), profile_dir: Optional[Path] = None,
        monitor: bool = False) -> Dict:
    """Run the phases; print each and the summary; return every figure.

    ``variants``: controller parameter sets (NAME=VALUE strings), each a phase per repeat;
    default one, the node's defaults.
    """
    env = dict(os.environ)
    env['PYTHONPATH'] = REPO_ROOT + os.pathsep + env.get('PYTHONPATH', '')
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    print(f'\n== (g) the relay floor: controller vs relay under the same 1 kHz plant, with a '
          f'trivial 1 kHz timer; {seconds:g} s windows (ROS_DOMAIN_ID={env.get("ROS_DOMAIN_ID")})'
          + ('; a fourth process subscribes to the monitor topics' if monitor else ''))
    variants = [tuple(v) for v in (variants or [()])]
    order = []
    for k in range(repeats):
        block = [('controller', v) for v in variants] + [('relay', ())]
        order += block if k % 2 == 0 else block[::-1]
    phases = []
    for rate in rates:
        for role, params in order:
            r = floor_phase(role, rate, seconds, warmup, env, params, profile_dir, monitor)
            print_phase(r)
            phases.append(r)
    summary = summarize(phases)
    print_summary(summary)
    return {'phases': phases, 'summary': {str(k): v for k, v in summary.items()}}


def main(argv=None) -> int:
    """Command line (see the module docstring)."""
    ap = argparse.ArgumentParser(prog='bench_floor', description=__doc__.split('\n')[0])
    ap.add_argument('--rates', default='500,1000', help='comma list of control rates, Hz')
    ap.add_argument('--repeats', type=int, default=2,
                    help='phases of each role per rate, alternating (default 2)')
    ap.add_argument('--seconds', type=float, default=8.0, help='window of each phase, s')
    ap.add_argument('--warmup', type=float, default=6.0, help='start-up before the window, s')
    ap.add_argument('--param', action='append', default=[], metavar='NAME=VALUE',
                    help='a controller parameter for all its phases, e.g. rate_hz=...')
    ap.add_argument('--monitor-rates', metavar='HZ,HZ',
                    help='controller variants, one per monitor_rate_hz (e.g. 0,50)')
    ap.add_argument('--monitor-subscriber', action='store_true',
                    help='a fourth process subscribes to the monitor topics (as a recorder)')
    ap.add_argument('--profile', type=Path, metavar='DIR',
                    help='run the nodes under cProfile, write DIR/<node>_<rate>.pstats, print')
    ap.add_argument('--top', type=int, default=25, help='rows of each printed profile')
    ap.add_argument('--micro', action='store_true',
                    help='only the per-call costs of section (h) (no live phases)')
    ap.add_argument('--json', metavar='FILE', help='also write every figure as JSON')
    args = ap.parse_args(argv)
    if args.micro:
        for k, v in micro().items():
            print(f'  {k:52} {v:7.2f} us')
        return 0
    if args.repeats < 1 or args.seconds <= 0:
        ap.error('--repeats must be >= 1 and --seconds > 0')
    os.environ.setdefault('ROS_DOMAIN_ID', str(random.randint(1, 100)))
    info = machine()
    print(f'bench_floor: {info["nproc"]} CPUs, {info["cpu"]}, Python {info["python"]}, load '
          f'average {info["load"]}')
    print('command: python -m adaptive_tracker.tools.bench_floor ' + ' '.join(
        argv if argv is not None else sys.argv[1:]))
    if args.profile:
        args.profile.mkdir(parents=True, exist_ok=True)
    variants = [args.param]
    if args.monitor_rates:
        variants = [[*args.param, f'monitor_rate_hz={float(r)!r}']
                    for r in args.monitor_rates.split(',')]
    out = run([float(r) for r in args.rates.split(',')], args.repeats, args.seconds,
              args.warmup, variants, args.profile, args.monitor_subscriber)
    out['machine'] = info
    if args.profile:
        print_profiles(args.profile, args.top)
    if args.json:
        with open(args.json, 'w') as f:
            json.dump(out, f, indent=1, default=str)
    return 0


if __name__ == '__main__':
    sys.exit(main())
