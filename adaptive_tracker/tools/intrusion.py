"""Issue 18's measurement: the live loop while a stranger publishes on the command topic.

``python -m adaptive_tracker.tools.intrusion [--exclusive-commands false]`` starts plant and
controller as two processes (:func:`adaptive_tracker.tools.demo.start_loop`, the paper's
circle), a recorder in this process and :mod:`adaptive_tracker.tools.intruder` as a third
process. When the path time reaches ``--start-periods`` periods the intruder runs its
phases; the default is the case of the issue, 5 rad/s on every joint at 200 Hz for 2 s.
The error is ``ee_pose - desired_pose`` at equal stamps. For each phase (and all phases
together, and with ``--slices`` the pooled interleaved slices) the tool prints max, RMS and
median |e| during it and over the same path phases one period earlier (undisturbed: the
error depends on where on the circle the arm is, so that is the fair comparison), the error
over the 0.5 s after, and what the plant and controller reported in /diagnostics.
``--exclusive-commands false`` starts the plant obeying every publisher: the issue's
"before". ``test_processes.py`` runs the same class and asserts on it.

Issue 30 (signed commands): ``--mode copy`` makes the intruder copy the layout of the newest
genuine command (sender tag, and counter and MAC when signed) onto its own data, ``--mode
replay`` republish the genuine commands of the second before. ``--key`` writes a key (mode
0600, in the run's temporary directory) and gives it to controller and plant
(``command_key_file``); ``--gate`` puts ``command_gate`` (with the key) between them and
makes the plant a stand-in for a JointGroupVelocityController: it listens on the gate's
``output_topic``, verifies nothing and holds each command for 10 s (``command_timeout``), so
only the gate's zero commands stop it. The tool then prints the rejections counted and whether
any message of the intruder's moved the arm.
"""

import argparse
from dataclasses import dataclass
import math
import os
from pathlib import Path
import random
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from typing import Dict, List, Optional, Sequence, Tuple

from adaptive_tracker.core.paths import make_path
from adaptive_tracker.tools import demo
from adaptive_tracker.tools.observer import path_times, PathTimer, Recorder

CIRCLE = make_path('circle')
PARAMS = 'paper_setup.yaml'
DRIVER_TOPIC = '/forward_velocity_controller/commands'   # command_gate's default output
#: The plant as a stand-in for JointGroupVelocityController behind the gate: on the driver's
#: topic, holding each command (10 s, the range's top) instead of stopping after 50 ms.
DRIVER_STAND_IN = ('-r', f'joint_velocity_commands:={DRIVER_TOPIC}',
                   '-p', 'command_timeout:=10.0')
AFTER_S = 0.5     # s of record kept after the last phase
#: s: a genuine command sent before a replay phase began is applied, if at all, within this
#: of its start (its lifespan, command_timeout, is 0.05 s; applied_foreign)
REPLAY_MARGIN = 0.1
JOINTS, VELOCITY = 4, 5.0   # the intruder's defaults: every joint at max_joint_velocity


@dataclass
class Window:
    """The error over stamp spans (start, end ns), and over the same path phases earlier."""

    name: str
    spans: List[Tuple[int, int]]
    samples: int = 0
    max_e: float = math.nan          # m
    rms_e: float = math.nan
    median_e: float = math.nan
    earlier_samples: int = 0
    earlier_max_e: float = math.nan
    earlier_rms_e: float = math.nan
    earlier_median_e: float = math.nan
    max_gap: float = 0.0             # s: the longest gap between samples (a stall of the loop)


def _stats(values: Sequence[float]) -> Tuple[int, float, float, float]:
    """Return count, max, RMS and median of ``values``."""
    if not values:
        return 0, math.nan, math.nan, math.nan
    return (len(values), max(values), math.sqrt(sum(v * v for v in values) / len(values)),
            statistics.median(values))


class Intrusion:
    """Loop, recorder and intruder processes; the test and the command line drive it."""

    def __init__(self, domain: int, log_dir: Path, phases: Sequence[Tuple[str, float]],
                 plant_args: Sequence[str] = (), rate: float = 200.0, seed: int = 0,
                 mode: str = 'own', key: bool = False, gate: bool = False):
        self.domain, self.log_dir = domain, log_dir
        self.phases = list(phases)
        self.plant_args, self.rate, self.seed = list(plant_args), rate, seed
        self.mode, self.gate = mode, gate
        self.controller_args: List[str] = []
        self.key_file: Optional[Path] = None
        if key or gate:
            from adaptive_tracker.core.signing import write_key
            self.key_file = log_dir / 'command.key'
            write_key(self.key_file, overwrite=True)
            self.controller_args += ['-p', f'command_key_file:={self.key_file}']
            if not gate:
                self.plant_args += ['-p', f'command_key_file:={self.key_file}']
        if gate:
            self.plant_args += list(DRIVER_STAND_IN)
        self.sent_file = log_dir / 'intruder_sent.json'
        self.procs: Dict[str, demo.NodeProcess] = {}
        self.rec = Recorder.standalone(domain, name='intrusion_recorder')
        self.rec.timer = PathTimer(CIRCLE)
        self.plant_status: List[Tuple[int, str, Dict[str, str]]] = []   # every one
        self.controller_status: List[Tuple[int, str, Dict[str, str]]] = []
        self.gate_status: List[Tuple[int, str, Dict[str, str]]] = []
        self.lines: List[str] = []     # the intruder's output
        self._subscribe()

    def _subscribe(self) -> None:
        from diagnostic_msgs.msg import DiagnosticArray

        def on_diag(msg):
            for st in msg.status:
                item = (st.level, st.message, {kv.key: kv.value for kv in st.values})
                if st.name.startswith('kinematic_plant'):
                    self.plant_status.append(item)
                elif st.name.startswith('adaptive_tracker'):
                    self.controller_status.append(item)
                elif st.name.startswith('command_gate'):
                    self.gate_status.append(item)

        self.rec.node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, 100)

    # ---------------------------------------------------------------- processes
    def start(self, timeout_s: float = 60.0, exclusive: bool = True) -> None:
        """Start the loop (controller disabled) and the intruder; return once it is ready.

        ``exclusive``: refuse a domain that other nodes use (tests share their session's).
        """
        rec = self.rec
        if exclusive and rec.spin_until(lambda: bool(rec.node_names()), 0.5):
            raise demo.LoopError(f'ROS domain {self.domain} is in use by {rec.node_names()}; '
                                 'pass --domain with a free one')
        procs: List[demo.NodeProcess] = []
        params_file = demo.find_params_file(PARAMS)
        try:
            if self.gate:
                procs.append(demo.start_node('command_gate', params_file, self.domain,
                                             self.log_dir,
                                             ('-p', f'command_key_file:={self.key_file}')))
            demo.start_loop(rec, params_file, self.domain, self.log_dir,
                            procs, exclusive=exclusive, timeout_s=timeout_s,
                            plant_args=self.plant_args, controller_args=self.controller_args)
        finally:
            self.procs.update({p.name: p for p in procs})
        # The controller claims its command topic at its first activation (a lifecycle
        # node): activated once before the intruder's publisher exists, as an arm's own
        # controller is, then held; deactivate keeps the claim.
        if not (rec.call_enable(True, 30.0) and rec.spin_until(
                lambda: any(rec.record.command or ()), timeout_s)
                and rec.call_enable(False, 30.0)):
            raise demo.LoopError('the controller did not claim its command topic')
        listener = '/command_gate' if self.gate else '/kinematic_plant'
        cmd = [sys.executable, '-m', 'adaptive_tracker.tools.intruder', '--go-on-stdin',
               '--wait-for', listener, '--rate', f'{self.rate:g}',
               '--seed', str(self.seed), '--joints', str(JOINTS), '--velocity', f'{VELOCITY:g}',
               '--mode', self.mode, '--sent-file', str(self.sent_file)]
        for name, seconds in self.phases:
            cmd += ['--phase', f'{name}={seconds:g}']
        popen = subprocess.Popen(cmd, env=demo.ros_env(self.domain), stdin=subprocess.PIPE,
                                 stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                 start_new_session=True)
        self.procs['intruder'] = demo.NodeProcess('intruder', popen, self.log_dir / 'none')
        threading.Thread(target=self._read, args=(popen.stdout,), daemon=True).start()
        if not self.rec.spin_until(lambda: self._line('ready'), timeout_s):
            raise demo.LoopError(f'the intruder was not ready within {timeout_s:g} s: '
                                 f'{self.lines}')

    def _read(self, stream) -> None:
        for line in stream:
            self.lines.append(line.strip())

    def _line(self, word: str, nth: int = 0) -> Optional[List[str]]:
        found = [line.split() for line in self.lines if line.split()[:1] == [word]]
        return found[nth] if len(found) > nth else None

    def path_time(self) -> float:
        """Return the controller's path time (from the newest desired_pose)."""
        return self.rec.path_time()

    def intrude(self, start_path_time: float, groups: Optional[Sequence[str]] = None,
                timeout_s: float = 120.0) -> List[Window]:
        """Enable the loop, start the phases at ``start_path_time``, return their windows.

        ``groups`` names the window each phase belongs to (phases of one name are pooled;
        default: one window per phase); an 'all phases' window spans the timed ones. Returns
        when every timed phase is over (and ``AFTER_S`` more has been recorded if the
        intruder stopped); a last phase of 0 s is left running.
        """
        rec = self.rec
        if not rec.call_enable(True, 30.0):
            raise demo.LoopError('the controller did not answer ~/enable')
        if not rec.spin_until(lambda: self.path_time() >= start_path_time, timeout_s):
            raise demo.LoopError(f'path time {self.path_time():.3f} s did not reach '
                                 f'{start_path_time:.3f} s within {timeout_s:g} s')
        intruder = self.procs['intruder'].popen
        intruder.stdin.write('go\n')
        intruder.stdin.flush()
        endless = self.phases[-1][1] <= 0.0
        n = len(self.phases)
        done = (lambda: self._line('phase', n - 1)) if endless else (lambda: self._line('end'))
        if not rec.spin_until(done, timeout_s):
            raise demo.LoopError(f'the intruder did not finish its phases: {self.lines}')
        bounds = [int(self._line('phase', k)[2]) for k in range(n)]
        if not endless:
            bounds.append(int(self._line('end')[1]))
            after = bounds[-1] + int(AFTER_S * 1e9)
            rec.spin_until(lambda: rec.record.desired and rec.record.desired[-1][0] > after,
                           timeout_s)
        names = list(groups or [f'{p} ({s:g} s)' for p, s in self.phases])
        spans: Dict[str, List[Tuple[int, int]]] = {}
        for k in range(len(bounds) - 1):
            spans.setdefault(names[k], []).append((bounds[k], bounds[k + 1]))
        windows = [Window(name, sp) for name, sp in spans.items()]
        if len(bounds) > 2:
            windows.append(Window('all phases', [(bounds[0], bounds[-1])]))
        if not endless:
            windows.append(Window(f'after ({AFTER_S:g} s)', [(bounds[-1], after)]))
        return self.measure(windows)

    def measure(self, windows: List[Window]) -> List[Window]:
        """Fill in the errors of ``windows`` from the record (ee_pose - desired_pose)."""
        record = self.rec.record
        desired = list(record.desired)
        s_all = path_times(CIRCLE, desired)
        samples = [(t, s, math.hypot(record.pose[t][0] - xd[0], record.pose[t][1] - xd[1]))
                   for (t, xd), s in zip(desired, s_all) if t in record.pose]
        T = CIRCLE.period
        for w in windows:
            now, earlier = [], []
            for start, end in w.spans:
                inside = [(t, s, e) for t, s, e in samples if start <= t <= end]
                now += [e for _, _, e in inside]
                if inside:
                    w.max_gap = max([w.max_gap] + [(b[0] - a[0]) * 1e-9
                                                   for a, b in zip(inside, inside[1:])])
                    lo, hi = inside[0][1] - T, inside[-1][1] - T
                    earlier += [e for _, s, e in samples if lo <= s <= hi]
            w.samples, w.max_e, w.rms_e, w.median_e = _stats(now)
            w.earlier_samples, w.earlier_max_e, w.earlier_rms_e, w.earlier_median_e = \
                _stats(earlier)
        return windows

    def intruder_commands(self) -> set:
        """Return every command the intruder can have sent (its generator is seeded).

        A replaying intruder's are read from its ``--sent-file``, written when it ends.
        """
        from adaptive_tracker.tools.intruder import command

        if self.mode == 'replay':
            import json
            if not self.sent_file.exists():
                raise RuntimeError('the replaying intruder has not ended: stop it first')
            return {tuple(d) for d in json.loads(self.sent_file.read_text())}
        sent = next((int(line.split()[1]) for line in self.lines if line.startswith('sent')),
                    None)
        rng = random.Random(self.seed)
        if sent is None:       # still running: its random phases bound the draws
            if any(p == 'random' and s <= 0.0 for p, s in self.phases):
                raise RuntimeError('an endless random phase: stop the intruder first')
            sent = int(2 * self.rate * sum(s for p, s in self.phases if p == 'random')) + 100
        out = {tuple(command('max', JOINTS, VELOCITY, rng))}
        out.update(tuple(command('random', JOINTS, VELOCITY, rng)) for _ in range(sent))
        return out

    def applied_foreign(self, t_from: int) -> List[Tuple[int, Tuple[float, ...]]]:
        """Return (stamp, velocity) of each velocity of the intruder's the arm took on.

        The arm's applied velocities (joint_states) are compared exactly with what the
        intruder sent, from their first sample at or after ``t_from`` (the first phase's
        start). A replaying intruder sends genuine commands, which the arm took on once
        already, some of them in the first instants of the phase (the newest, sent just
        before it): for it, a velocity counts if the arm took it on a second time, after
        another one, or first more than ``REPLAY_MARGIN`` after ``t_from``, when every
        genuine command from before the phase has expired.
        """
        foreign = self.intruder_commands()
        first: Dict[Tuple[float, ...], int] = {}
        again: Dict[Tuple[float, ...], int] = {}
        previous = None
        for t, v in self.rec.record.velocities:
            if v != previous and v in first and v not in again:
                again[v] = t
            first.setdefault(v, t)
            previous = v
        if self.mode != 'replay':
            return sorted((t, v) for v, t in first.items() if t >= t_from and v in foreign)
        late = t_from + int(REPLAY_MARGIN * 1e9)       # (a stop, zero, is nobody's command)
        out = {v: t for v, t in first.items() if t >= late and v in foreign and any(v)}
        out.update({v: t for v, t in again.items() if t >= t_from and v in foreign and any(v)})
        return sorted((t, v) for v, t in out.items())

    def rejections(self) -> Dict[str, int]:
        """Return the newest rejected.command.* counts of the verifying node (gate or plant)."""
        statuses = self.gate_status if self.gate else self.plant_status
        for _, _, values in reversed(statuses):
            counts = {k: int(v) for k, v in values.items()
                      if k.startswith('rejected.command.') and v.isdigit()}
            if counts:
                return counts
        return {}

    def sent(self) -> Optional[int]:
        """Return how many messages the intruder sent (once it has ended), or None."""
        return next((int(line.split()[1]) for line in self.lines if line.startswith('sent')),
                    None)

    def close(self) -> None:
        """Stop every process (SIGINT, then SIGKILL) and the recorder."""
        for p in self.procs.values():
            p.stop(signal.SIGINT, 10.0)
            p.kill()
        self.rec.close()


def format_windows(windows: Sequence[Window]) -> str:
    """Render the windows as a table in mm."""
    lines = [f'{"|e| [mm]":18} {"samples":>7} {"max":>9} {"RMS":>8} {"median":>8}   '
             f'{"same phase one period earlier:":>30} {"max":>7} {"RMS":>7} {"median":>7}']
    for w in windows:
        lines.append(f'{w.name:18} {w.samples:7d} {w.max_e * 1e3:9.4f} {w.rms_e * 1e3:8.4f} '
                     f'{w.median_e * 1e3:8.4f}   {w.earlier_samples:30d} '
                     f'{w.earlier_max_e * 1e3:7.4f} {w.earlier_rms_e * 1e3:7.4f} '
                     f'{w.earlier_median_e * 1e3:7.4f}')
    return '\n'.join(lines)


def slices(phases, groups, n: int, seconds: float, pattern: str = 'mixed'):
    """Return ``phases`` and ``groups`` followed by ``n`` pairs of slices: commands, idle.

    The command slices send max and random in turn (``pattern='idle'``: nothing, the null
    experiment); pooled as 'commanding slices' and 'idle slices'. Interleaved at a quarter
    second, the two pools see the same machine load and, over two periods, every path
    phase: a fair comparison of tracking with and without the intruder.
    """
    phases, groups = list(phases), list(groups)
    for k in range(n):
        on = ('max', 'random')[k % 2] if pattern == 'mixed' else 'idle'
        phases += [(on, seconds), ('idle', seconds)]
        groups += ['commanding slices', 'idle slices']
    return phases, groups


def _worst(statuses):
    return max(statuses, key=lambda s: s[0], default=None)


def main(argv=None) -> int:
    """Command line: run the measurement and print it."""
    ap = argparse.ArgumentParser(prog='intrusion', description=__doc__.split('\n')[0])
    ap.add_argument('--exclusive-commands', choices=('true', 'false'), default='true',
                    help="the plant's exclusive_commands (false: the issue's before)")
    ap.add_argument('--handover-silence', type=float, default=None,
                    help="the plant's handover_silence, s (default: the parameter file's)")
    ap.add_argument('--phase', action='append', default=None,
                    help='intruder phase PATTERN=SECONDS (default: max=2)')
    ap.add_argument('--rate', type=float, default=200.0, help='intruder rate, Hz')
    ap.add_argument('--slices', type=int, default=0,
                    help='then N pairs of slices: commands (max and random in turn), idle')
    ap.add_argument('--slice-s', type=float, default=0.25, help='length of a slice, s')
    ap.add_argument('--slice-pattern', choices=('mixed', 'idle'), default='mixed',
                    help='what the command slices send (idle: a null experiment)')
    ap.add_argument('--start-periods', type=float, default=2.0,
                    help='path time, in periods, at which the intruder starts')
    ap.add_argument('--mode', choices=('own', 'copy', 'replay'), default='own',
                    help="the intruder's messages: own layout, the genuine layout copied, or "
                         'the genuine commands of the second before replayed')
    ap.add_argument('--key', action='store_true',
                    help='sign the commands: a fresh key on controller and plant')
    ap.add_argument('--gate', action='store_true',
                    help='command_gate (with the key) in front of a driver stand-in')
    ap.add_argument('--domain', type=int, default=None)
    args = ap.parse_args(argv)
    from adaptive_tracker.tools.intruder import parse_phase

    phases = [parse_phase(p) for p in (args.phase or ['max=2'])]
    if any(seconds <= 0.0 for _, seconds in phases):
        ap.error('every phase needs a duration here')
    groups = [f'{n} ({s:g} s)' for n, s in phases]
    phases, groups = slices(phases, groups, args.slices, args.slice_s, args.slice_pattern)
    domain = demo.pick_domain() if args.domain is None else args.domain
    plant_args = ['-p', f'exclusive_commands:={args.exclusive_commands}']
    if args.handover_silence is not None:
        plant_args += ['-p', f'handover_silence:={args.handover_silence}']
    signing = ('command_gate with a key in front of a driver stand-in' if args.gate else
               'signed (a key on controller and plant)' if args.key else 'unsigned')
    print(f'intrusion: ROS_DOMAIN_ID={domain}, plant {" ".join(plant_args[1::2])}, commands '
          f'{signing}; intruder ({args.mode}) at {args.rate:g} Hz from path time '
          f'{args.start_periods:g} T: ' + ', '.join(f'{n} {s:g} s' for n, s in phases),
          flush=True)
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix='adaptive_tracker_intrusion_') as tmp:
        run = Intrusion(domain, Path(tmp), phases, rate=args.rate, plant_args=plant_args,
                        mode=args.mode, key=args.key, gate=args.gate)
        try:
            run.start()
            windows = run.intrude(args.start_periods * CIRCLE.period, groups)
            if args.key or args.gate:     # the counts of the last status cover every message
                run.rec.spin_until(lambda: sum(run.rejections().values()) >= (run.sent() or 0),
                                   5.0)
            applied = run.applied_foreign(windows[0].spans[0][0])
        except demo.LoopError as err:
            print(f'intrusion: {err}')
            for p in run.procs.values():
                print(f'--- {p.name} ---\n{p.tail()}')
            return 1
        finally:
            run.close()
    print(f'intrusion: done in {time.monotonic() - t0:.1f} s of wall time, {os.cpu_count()} '
          f'CPUs, load average {" ".join(f"{x:.2f}" for x in os.getloadavg())}; error = '
          'ee_pose - desired_pose at equal stamps')
    print(format_windows(windows))
    # the plant's worst status (the intruder is reported at ERROR), the controller's last
    for who, status in (('plant, worst', _worst(run.plant_status)),
                        ('gate, worst', _worst(run.gate_status)),
                        ('controller, last', (run.controller_status or [None])[-1])):
        if status is not None:
            level, message, values = status
            extra = {k: v for k, v in values.items()
                     if k.startswith(('not_commander', 'commander', 'handovers', 'state',
                                      'command_signing', 'forwarded'))}
            print(f'{who} /diagnostics status: level {int.from_bytes(level, "big")} '
                  f'"{message}"; {extra}')
    if run.plant_status:
        print(f'plant handovers (commander replaced): {run.plant_status[-1][2]["handovers"]}')
    sent = next((line for line in run.lines if line.startswith('sent')), '')
    print(f'intruder: {sent}')
    if args.key or args.gate:
        print(f'rejected ({"gate" if args.gate else "plant"}, last status): '
              f'{run.rejections()}')
    print(f"intruder's commands the arm took on: {len(applied)}" +
          (f' (first at stamp {applied[0][0]}: {applied[0][1]})' if applied else ''))
    return 0


if __name__ == '__main__':
    sys.exit(main())
