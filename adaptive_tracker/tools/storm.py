"""A parameter storm: random gains set at 50 Hz on the tracking controller from another process.

``python -m adaptive_tracker.tools.storm [--seconds 60]`` starts plant and controller as two
processes (``config/paper_setup.yaml``, 500 Hz) in a namespace of their own, enables the
controller and, while it tracks, sends ``--rate`` (50) ``set_parameters`` requests a second
through rclpy's ``AsyncParameterClient`` (the services ``ros2 param set`` calls), one
parameter a request, drawn from the live gains k1, k2, k3, gamma, k_max, lam:

* valid: a double or an integer within 0.7-1.4x the paper's value (stable at 500 Hz);
* out of range (negative, above the table's bound), non-finite (nan, inf), of the wrong type
  (a string, a bool), or within range but unstable at the controller's rate (``k_max`` =
  1000 = 2 rate_hz: the null-space step K_max h reaches 2, ``stable_rate_range``; one draw
  in three is 990, just stable, which must be accepted). No k1, k2, k3 within the table's
  range is unstable at 500 Hz by that check.

Each request's expected verdict comes from the same table and check the node uses
(:meth:`ParamSpec.check`, :func:`adaptive_tracker.core.law.stable_rate_range`), on the values
the controller last accepted. It checks that every invalid value was refused with a reason
and every valid one accepted; that no command exceeded ``max_joint_velocity``; that the
controller never halted (its diagnostics and commands: a command every tick, the law
tracking); and that ``get_parameters`` afterwards returns the last accepted value of each
gain. The controller applies an accepted value in its post-set callback, which rclpy's
single-threaded executor runs between two control ticks, never during one.
"""

import argparse
from dataclasses import dataclass, field
import math
import random
import sys
import time
from typing import Dict, List, Optional, Sequence, Tuple

from adaptive_tracker.core.law import LawConfig, stable_rate_range
from adaptive_tracker.core.params import CONTROLLER_PARAMS, defaults, spec
from adaptive_tracker.tools.demo import LoopError, run_tool
from adaptive_tracker.tools.observer import Recorder
from adaptive_tracker.tools.restarts import start

GAINS = ('k1', 'k2', 'k3', 'gamma', 'k_max', 'lam')
RATE_HZ = 500.0


def draw(rng: random.Random, accepted: Dict[str, float]) -> Tuple[str, object, str]:
    """Return (name, value, kind) of one storm request; kind says what was meant."""
    name = rng.choice(GAINS)
    base = defaults(CONTROLLER_PARAMS)[name]
    s = spec(CONTROLLER_PARAMS, name)
    kind = rng.choice(('double', 'double', 'integer', 'negative', 'above', 'nan', 'inf',
                       'string', 'bool', 'unstable'))
    if kind == 'double':
        return name, base * rng.uniform(0.7, 1.4), kind
    if kind == 'integer':
        return name, max(1, int(round(base * rng.uniform(0.7, 1.4)))), kind
    if kind == 'negative':
        return name, -rng.uniform(0.1, 100.0), kind
    if kind == 'above':
        return name, s.hi * rng.uniform(1.01, 10.0), kind
    if kind == 'nan':
        return name, math.nan, kind
    if kind == 'inf':
        return name, rng.choice((math.inf, -math.inf)), kind
    if kind == 'string':
        return name, str(base), kind
    if kind == 'bool':
        return name, rng.choice((True, False)), kind
    # within the table's range, unstable at 500 Hz: the null-space step K_max h reaches 2
    # (the error loop's gains are stable at any size: the law's step is exact for it)
    return 'k_max', 2.0 * RATE_HZ * rng.choice((1.0, 1.0, 0.99)), kind


def expected(name: str, value, accepted: Dict[str, object]) -> Optional[str]:
    """Return why the controller must refuse ``name = value`` now, or None if it must accept."""
    why = spec(CONTROLLER_PARAMS, name).check(value)
    if why is not None:
        return why
    candidate = dict(accepted)
    candidate[name] = float(value)
    return stable_rate_range(LawConfig.from_params(candidate), RATE_HZ)


@dataclass
class StormResult:
    """What the storm did; counts of requests and the checks' figures."""

    sent: int = 0
    answered: int = 0
    accepted: int = 0
    refused: int = 0
    wrong: List[str] = field(default_factory=list)    # verdicts that differ from expected
    by_kind: Dict[str, List[int]] = field(default_factory=dict)   # kind -> [sent, accepted]
    max_command: float = 0.0
    commands: int = 0
    seconds: float = 0.0
    last_accepted: Dict[str, float] = field(default_factory=dict)
    read_back: Dict[str, float] = field(default_factory=dict)
    states: List[str] = field(default_factory=list)   # controller states seen in diagnostics
    halted: bool = False
    zero_commands: int = 0     # stops during the storm (stale data on a loaded machine)
    last_moving: bool = False
    ticks: int = 0             # the controller's own tick counter over the storm (+ ~1 s)


def to_parameter(name: str, value):
    """Return the rcl_interfaces Parameter message of ``value`` with its own type."""
    from rclpy.parameter import Parameter

    return Parameter(name, value=value).to_parameter_msg()


def run_storm(rec: Recorder, node_name: str, seconds: float, rate: float = 50.0,
              seed: int = 0, timeout_s: float = 30.0) -> StormResult:
    """Storm the controller ``node_name`` for ``seconds`` at ``rate`` requests/s; return it."""
    from rcl_interfaces.srv import SetParameters

    rng = random.Random(seed)
    r = rec.record
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    # deep: at 50 Hz, answers queue behind the loop's 3000 messages/s in this process, and
    # a keep-last-10 response reader (the default) drops the older ones
    client = rec.node.create_client(
        SetParameters, f'{node_name}/set_parameters',
        qos_profile=QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    if not client.wait_for_service(timeout_sec=timeout_s):
        raise LoopError(f'{node_name}/set_parameters not available')
    accepted = dict(rec.get_parameters(node_name, [s.name for s in CONTROLLER_PARAMS
                                                   if not s.read_only]))
    # one request answered before the storm: Fast DDS may drop the responses to requests
    # sent before the server matched this client's response reader (observer.py)
    same = SetParameters.Request(parameters=[to_parameter('k1', float(accepted['k1']))])
    if rec._call_retrying(lambda: client.call_async(same), client.remove_pending_request,
                          timeout_s) is None:
        raise LoopError(f'{node_name}/set_parameters does not answer')
    res = StormResult()
    res.last_accepted = {g: accepted[g] for g in GAINS}
    k0 = len(r.commands)
    ticks0 = _ticks(rec)
    pending: List[Tuple[object, str, object, str, Optional[str]]] = []
    t0 = time.monotonic()
    next_t = t0
    while time.monotonic() - t0 < seconds:
        now = time.monotonic()
        if now >= next_t:
            name, value, kind = draw(rng, accepted)
            # the verdict on the values accepted so far: requests are answered in order
            why = expected(name, value, accepted)
            req = SetParameters.Request(parameters=[to_parameter(name, value)])
            pending.append((client.call_async(req), name, value, kind, why))
            if why is None:
                accepted[name] = float(value)
            res.sent += 1
            res.by_kind.setdefault(kind, [0, 0])[0] += 1
            next_t += 1.0 / rate
        rec.executor.spin_once(timeout_sec=max(0.0, min(0.005, next_t - time.monotonic())))
        _collect(pending, res)
    res.seconds = time.monotonic() - t0
    rec.spin_until(lambda: (_collect(pending, res) or not pending), timeout_s)
    res.wrong += [f'{n} = {v!r} ({k}): no answer' for _, n, v, k, _ in pending]
    rec.node.destroy_client(client)
    res.read_back = rec.get_parameters(node_name, list(GAINS))
    cmds = r.commands[k0:]
    res.commands = len(cmds)
    res.max_command = max((max(map(abs, u)) for _, u in cmds), default=0.0)
    res.ticks = _ticks(rec) - ticks0
    res.zero_commands = sum(1 for _, u in cmds if not any(u))
    res.last_moving = bool(cmds) and any(cmds[-1][1])
    rec.spin_until(lambda: False, 1.2)          # the diagnostics after the storm
    for name, (_, _, values) in r.diagnostics.items():
        if name.startswith('adaptive_tracker'):
            res.states.append(values.get('state', ''))
            res.halted = values.get('state') == 'halted' or values.get('law_status') == 'fault'
    return res


def _ticks(rec: Recorder) -> int:
    for name, (_, _, values) in rec.record.diagnostics.items():
        if name.startswith('adaptive_tracker'):
            return int(values.get('ticks', 0))
    return 0


def _collect(pending, res: StormResult) -> None:
    """Judge the answered requests, in order, against their expected verdicts."""
    while pending and pending[0][0].done():
        future, name, value, kind, why = pending.pop(0)
        result = future.result().results[0]
        res.answered += 1
        if result.successful:
            res.accepted += 1
            res.by_kind[kind][1] += 1
            res.last_accepted[name] = float(value)
        else:
            res.refused += 1
        if result.successful != (why is None):
            res.wrong.append(f'{name} = {value!r} ({kind}): '
                             + ('accepted, expected refused: ' + why if why else
                                f'refused, expected accepted: {result.reason}'))
        elif not result.successful and not result.reason:
            res.wrong.append(f'{name} = {value!r} ({kind}): refused without a reason')


def checks(res: StormResult, limit: float) -> List[Tuple[bool, str]]:
    """Return the storm's pass criteria as (ok, text)."""
    back = all(math.isclose(res.read_back[g], res.last_accepted[g], rel_tol=1e-12)
               for g in GAINS)
    ticks = res.seconds * RATE_HZ
    return [
        (not res.wrong, f'every verdict as expected: {res.answered} answered of {res.sent}, '
                        f'{res.accepted} accepted, {res.refused} refused; wrong: '
                        f'{res.wrong[:3]}'),
        (res.max_command <= limit + 1e-9,
         f'no command above max_joint_velocity {limit:g} rad/s (largest {res.max_command:.3f})'),
        (not res.halted and res.states == ['running'] and res.last_moving,
         f'no halt: controller state after the storm {res.states}, last command '
         f'{"nonzero" if res.last_moving else "zero"}; {res.commands} commands received in '
         f'{res.seconds:.1f} s ({ticks:.0f} ticks at {RATE_HZ:g} Hz; the controller counted '
         f'{res.ticks}), {res.zero_commands} zero (stops)'),
        (back, f'get_parameters afterwards returns the last accepted gains '
               f'{ {g: round(res.read_back[g], 6) for g in GAINS} }'),
    ]


def format_result(res: StormResult) -> str:
    """Render the storm's counts by kind of request."""
    lines = [f'{"kind":10} {"sent":>6} {"accepted":>9}']
    for kind, (n, a) in sorted(res.by_kind.items()):
        lines.append(f'{kind:10} {n:6d} {a:9d}')
    lines.append(f'{res.sent} requests in {res.seconds:.1f} s ({res.sent / res.seconds:.1f}/s)')
    return '\n'.join(lines)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Command line: storm a fresh loop's controller, print the table and the checks."""
    ap = argparse.ArgumentParser(prog='storm', description=__doc__.split('\n')[0])
    ap.add_argument('--seconds', type=float, default=60.0)
    ap.add_argument('--rate', type=float, default=50.0, help='requests per second')
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--domain', type=int, default=None)
    args = ap.parse_args(argv)

    def body(rec, procs, domain, namespace, log_dir):
        start(rec, domain, log_dir, procs, namespace)
        res = run_storm(rec, f'{namespace}/adaptive_tracker', args.seconds, args.rate,
                        args.seed)
        print(format_result(res))
        ok = True
        for good, text in checks(res, LawConfig().max_joint_velocity):
            print(f'[{"ok" if good else "FAIL"}] {text}')
            ok &= good
        return 0 if ok else 1
    return run_tool('storm', args.domain, body)


if __name__ == '__main__':
    sys.exit(main())
