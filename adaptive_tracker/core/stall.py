"""Judge a late tick: did the arm keep executing the held command, or did it stop.

The controller sends one velocity command per period and the arm executes it until the
next one arrives. A stall of the controller (a garbage-collector pause, a swap-in, CPU
starvation, SIGSTOP, a frozen machine, a jump of the simulation clock) makes a tick late.
What the arm did meanwhile decides how the law must go on:

* It kept moving with the held command. The law's picture is right: it steps through the
  gap with the elapsed time (``AdaptiveLaw.step`` predicts the arm by the commands it
  sent), and the path time runs on with the arm.
* It stopped: the arm's driver zeroes a command older than its own timeout (the plant's
  ``command_timeout``; ros2_control hardware and most drivers have one). The arm then stood
  still while the path time ran on; stepping through makes the law chase a reference that
  ran ahead, at up to the velocity limit (the lurch of issue 15). The law must instead take
  the arm as it is: ``law.hold()``, and the next step re-primes at the path point nearest
  the arm, from the measured velocity, with the smooth-start ramp.

How long the arm keeps executing is its driver's business, and a driver may hold commands
longer or shorter than the controller was told (``arm_command_timeout``, by default the
plant's ``command_timeout``), so the joint states decide wherever they can; the parameter
decides where they cannot. The re-prime takes the measured velocity for the arm's: primed
from a sample that still shows the arm moving when it has stopped since, the law would
command that motion again to an arm at rest. So the monitor re-primes on a sample that shows
the stop, or on a current one, and otherwise waits for a newer sample.

:meth:`StallMonitor.judge`, for a tick at ``now`` whose held command u was sent at
``t_start`` (held for ``now - t_start``), and the newest measurement, taken at ``t_m``:

1. Nothing measured since ``t_start``: WAIT. The node skips the tick; the samples of the
   gap may be queued behind it, and the node's staleness timeout bounds the waiting.
2. If max|u| >= ``SPEED_FLOOR``, the sample tells. It shows the arm stopped if the
   measured velocity lost more than half of u (the plant reports the velocity it applies,
   zero after its timeout; a braking driver's measured velocity falls), or if the
   displacement since ``t_start`` falls short of u's by more than
   ``max(SHORTFALL_PERIODS periods, SHORTFALL_FRACTION of the span)`` (a driver that echoes
   the command as its velocity): STOPPED. A stopped arm stays where the sample shows it,
   so the re-prime is right however old the sample. If it shows the arm executing u:

   * the sample is older than ``LATE_PERIODS`` periods: WAIT, the arm may have stopped
     after it;
   * the gap is longer than the law's ``MAX_GAP``: STOPPED, because the law would take the
     gap for a clock jump and freeze the path time; it re-primes from the current motion;
   * else STEP, whether or not ``arm_command_timeout`` expected a stop by now (the driver
     holds longer than that).
3. Slower than ``SPEED_FLOOR``, the sample cannot tell: ``arm_command_timeout`` decides,
   STOPPED if the command has been held longer (or longer than ``MAX_GAP``), else STEP.
   Near rest a re-prime costs nothing and a wrong step-through little.

Scalar Python, no numpy, no ROS: the node and the offline simulator use it alike. Times are
seconds on one clock (the node's tick times and the measurement stamps), vectors are joint
values in rad or rad/s.
"""

import enum
import math
from typing import Optional, Sequence, Tuple

#: rad/s; below this largest joint speed neither a velocity reading nor a displacement over
#: a stall can tell a slow arm from a stopped one (1 % of the default velocity limit).
SPEED_FLOOR = 0.05
#: The displacement test tolerates a shortfall of this many control periods ...
SHORTFALL_PERIODS = 2.0
#: ... or of this fraction of the time covered, whichever is longer (interpolation of the
#: start position and sampling put a few ms of slack into a long span).
SHORTFALL_FRACTION = 0.1
#: A tick later than this many periods after the last command is judged.
LATE_PERIODS = 1.5


class StallError(ValueError):
    """A StallMonitor setting is not acceptable."""


class Verdict(enum.Enum):
    """What the node does with a tick."""

    STEP = 'step'          # on time, or the arm kept executing the held command
    WAIT = 'wait'          # late, and no measurement since the held command began to act
    STOPPED = 'stopped'    # the arm stopped executing: law.hold(), then step (re-prime)


class StallMonitor:
    """Judge late ticks from the held command and the newest measurement (module docstring).

    Parameters
    ----------
    arm_command_timeout : float   s, how long the arm executes a command (when samples
                                  cannot tell)
    period : float                s, the control period
    max_gap : float               s, the longest gap the law steps through (``MAX_GAP``)
    """

    def __init__(self, arm_command_timeout: float, period: float, max_gap: float):
        for name, v in (('arm_command_timeout', arm_command_timeout), ('period', period),
                        ('max_gap', max_gap)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0.0):
                raise StallError(f'{name} must be a finite number > 0, got {v!r}')
        self.arm_command_timeout = float(arm_command_timeout)
        self.period = float(period)
        self.max_gap = float(max_gap)
        self._late = LATE_PERIODS * self.period
        self.t_start = -math.inf                     # when the held command was sent
        self._u: Optional[Tuple[float, ...]] = None   # the held command; None: nothing held

    def sent(self, t_start: float, u: Sequence[float]) -> None:
        """Record the command sent at ``t_start``."""
        self.t_start = t_start
        self._u = tuple(u)

    def late(self, now: float) -> bool:
        """Return True if a command is held and ``now`` is late enough to judge."""
        return self._u is not None and now - self.t_start > self._late

    def judge(self, now: float, t_m: float, q_m: Sequence[float], qdot_m: Sequence[float],
              q_start: Sequence[float]) -> Verdict:
        """Return what to do at ``now`` (call only if :meth:`late`).

        ``t_m``, ``q_m``, ``qdot_m``: time, joint positions and velocities of the newest
        measurement; ``q_start``: the joint positions at ``t_start`` (from the joint-state
        history).
        """
        u = self._u
        if u is None:
            return Verdict.STEP
        span = t_m - self.t_start
        if span <= 0.0:
            return Verdict.WAIT
        held = now - self.t_start
        if max(abs(v) for v in u) < SPEED_FLOOR:
            return Verdict.STOPPED if held > min(self.arm_command_timeout, self.max_gap) \
                else Verdict.STEP
        if not self.executing(u, span, q_m, qdot_m, q_start):
            return Verdict.STOPPED
        if now - t_m > self._late:
            return Verdict.WAIT
        return Verdict.STOPPED if held > self.max_gap else Verdict.STEP

    def executing(self, u: Sequence[float], span: float, q_m: Sequence[float],
                  qdot_m: Sequence[float], q_start: Sequence[float]) -> bool:
        """Return True if the measurement shows the arm moving with ``u`` for all of ``span``.

        The velocity test: max|qdot_m - u| <= max|u| / 2. The displacement test: the part
        of q_m - q_start along u, divided by |u|^2, is the time the arm moved with u; it
        must fall short of ``span`` by no more than the tolerance.
        """
        speed = max(abs(v) for v in u)
        if max(abs(a - b) for a, b in zip(qdot_m, u)) > 0.5 * speed:
            return False
        uu = sum(v * v for v in u)
        moved = sum((a - b) * v for a, b, v in zip(q_m, q_start, u)) / uu
        tolerance = max(SHORTFALL_PERIODS * self.period, SHORTFALL_FRACTION * span)
        return moved >= span - tolerance
