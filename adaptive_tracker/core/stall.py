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
``t_start`` (held for ``now - t_start``) after the command u_prev, and the newest sample,
taken at ``t_m``:

1. Taken before ``t_start``: WAIT. The node skips the tick; the samples of the gap may be
   queued behind it, and the node's staleness timeout bounds the waiting.
2. The arm executes u, or u_prev until u reaches it, so it moves at least as fast as the
   slower of the two. If that is at least ``SPEED_FLOOR`` and the sample's largest joint
   speed is less than half of it, the sample shows the arm stopped (the plant reports the
   velocity it applies, zero after its timeout; a braking driver's measured velocity
   falls): STOPPED. A stopped arm stays where the sample shows it (no newer command reached
   it), so the re-prime is right however old the sample.
3. Otherwise the arm was moving at ``t_m`` (or too slowly to tell). A sample is current if
   taken at most ``LATE_PERIODS`` periods before ``now``.

   * ``now - t_start`` > the law's ``MAX_GAP``: the law would take the gap for a clock jump
     and freeze the path time, so it cannot step through: STOPPED on a current sample (the
     re-prime starts from the arm's motion), else WAIT;
   * held no longer than ``arm_command_timeout``: the arm still executes: STEP;
   * longer, when the caller measured how far the arm got since ``t_start`` (its
     displacement along u over u's, ``executed``) and it is under ``EXECUTED_MIN``, on a
     sample of a moving arm: it did not execute u throughout, it stopped and moved again
     on a command that reached it late (seen live after 100-200 ms freezes of the
     controller: the middleware delivered a command from before the stall). Stepping
     through chased a path time that ran ahead (a 60 mm lurch after a 200 ms freeze), and
     a re-prime from that motion put x_d at rest ahead of a moving arm (6-11 mm):
     RESTARTED, the node zeroes the command and re-primes once the arm is at rest;
   * longer, on a current sample of a moving arm: it still executes, its driver holds
     longer than the parameter says: STEP;
   * longer, on a current sample of a slow arm: the parameter decides, STOPPED (near rest
     a re-prime costs nothing);
   * longer, on an older sample: WAIT, the arm may have stopped after it.

A driver that stops sooner than ``arm_command_timeout`` is seen when a sample taken after
its stop is at hand at the late tick (after a stall of the controller alone, the newest
sample is a millisecond old).

Scalar Python, no numpy, no ROS: the node and the offline simulator use it alike. Times are
seconds on one clock (the node's tick times and the measurement stamps), velocities rad/s.
"""

import enum
import math
from typing import Optional, Sequence

#: rad/s; below this joint speed a velocity reading cannot tell a slow arm from a stopped
#: one (1 % of the default velocity limit).
SPEED_FLOOR = 0.05
#: A tick later than this many periods after the last command is judged; a sample taken at
#: most this many periods before the tick is current.
LATE_PERIODS = 1.5
#: An arm that executed the held command throughout a stall covered about all of its
#: displacement (less the transport delay); one that stopped and started again far less.
EXECUTED_MIN = 0.75


class StallError(ValueError):
    """A StallMonitor setting is not acceptable."""


class Verdict(enum.Enum):
    """What the node does with a tick."""

    STEP = 'step'          # on time, or the arm kept executing the held command
    WAIT = 'wait'          # late, and no sample can tell yet
    STOPPED = 'stopped'    # the arm stopped executing: law.hold(), then step (re-prime)
    RESTARTED = 'restarted'  # it stopped, then moved on a late command: zero, then re-prime


class StallMonitor:
    """Judge late ticks from the commands sent and the newest sample (module docstring).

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
        self._speed = self._speed_prev = 0.0         # largest |u| of it and of the one before
        self._u: Sequence[float] = ()
        self._held = False

    def sent(self, t_start: float, u: Sequence[float]) -> None:
        """Record the command sent at ``t_start``."""
        self.t_start = t_start
        self._u = u
        self._speed_prev, self._speed = self._speed, max(abs(v) for v in u)
        self._held = True

    def late(self, now: float) -> bool:
        """Return True if a command is held and ``now`` is late enough to judge."""
        return self._held and now - self.t_start > self._late

    @property
    def command(self) -> Sequence[float]:
        """The held command u (what :meth:`sent` recorded last)."""
        return self._u

    def judge(self, now: float, t_m: float, qdot_m: Sequence[float],
              executed: Optional[float] = None) -> Verdict:
        """Return what to do at ``now`` (call only if :meth:`late`).

        ``t_m`` and ``qdot_m``: time and joint velocities of the newest sample;
        ``executed``: the arm's displacement from ``t_start`` to ``t_m`` along the held
        command u, over u's own, (q(t_m) - q(t_start)) . u / (|u|^2 (t_m - t_start)), if
        the caller keeps the joint states (None: unknown).
        """
        if t_m <= self.t_start:
            return Verdict.WAIT
        expected = min(self._speed, self._speed_prev)
        moving = expected >= SPEED_FLOOR
        if moving and max(abs(v) for v in qdot_m) < 0.5 * expected:
            return Verdict.STOPPED
        current = now - t_m <= self._late
        held = now - self.t_start
        if held > self.max_gap:
            return Verdict.STOPPED if current else Verdict.WAIT
        if held <= self.arm_command_timeout:
            return Verdict.STEP
        if moving and executed is not None and executed < EXECUTED_MIN:
            return Verdict.RESTARTED
        if current:
            return Verdict.STEP if moving else Verdict.STOPPED
        return Verdict.WAIT
