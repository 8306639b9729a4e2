"""After a re-prime, check that the arm executes the commands before trusting the law's picture.

A restarted arm driver (the plant process killed and started again) publishes joint states
before its command subscription has matched the controller's publisher: DDS discovery is not
symmetric, and on a loaded machine the gap lasts a second or more. The law, re-primed on the
new driver's first samples, predicts the arm by the commands it sends (``AdaptiveLaw.step``
moves each measurement to now by them), so while nobody executes them it sees an arm that
falls behind the path, and its feedback grows until the velocity limit; when the commands
finally arrive the arm gets that saturated command at once (measured by
``python -m adaptive_tracker.tools.restarts`` before this check: 3.4 rad/s in one tick, a
270 mm excursion, docs/reliability.md).

:class:`ResumeWatch` looks at the joint states after each re-prime: the plant reports the
velocity it applies (a servoed arm's measured velocity follows its command within its time
constant). A sample taken ``DELAY`` after a command u was sent must show at least ``RATIO``
of |u| on the fastest joint; a sample showing less means the commands do not reach the arm,
and the node stops (zero command, ``law.hold()``): the next valid sample re-primes, with a
new smooth start from where the arm stands, so the commands stay those of the smooth start's
first ticks until the arm obeys them. The first sample that shows the arm executing, or
``WINDOW`` after the re-prime, ends the watch. Scalar Python, no ROS.
"""

from collections import deque
import enum
from typing import Deque, Optional, Sequence, Tuple


class Obeyed(enum.Enum):
    """What a sample says about the commands since the re-prime."""

    UNKNOWN = 'no sample can tell yet'
    YES = 'the arm executes the commands'
    NO = 'the commands do not reach the arm'


class ResumeWatch:
    """Watch one re-prime: does the arm execute what the law sends? Times in s, one clock."""

    DELAY = 0.02    # s: a servoed arm follows a ramp within this (10 Hz loop: 16 ms)
    RATIO = 0.25    # of the command's largest joint speed
    WINDOW = 0.5    # s after the re-prime: the watch ends

    def __init__(self):
        self.t0: Optional[float] = None
        self._sent: Deque[Tuple[float, float]] = deque()

    @property
    def watching(self) -> bool:
        """Return True between a re-prime and its verdict."""
        return self.t0 is not None

    def start(self, t: float) -> None:
        """Watch the commands from ``t`` on: the law re-primed then."""
        self.t0 = t
        self._sent.clear()

    def sent(self, t: float, u: Sequence[float]) -> None:
        """Note the command ``u`` published at ``t``."""
        if self.t0 is not None:
            self._sent.append((t, max((abs(v) for v in u), default=0.0)))

    def judge(self, t_m: float, qdot: Sequence[float]) -> Obeyed:
        """Judge the sample taken at ``t_m`` with joint velocities ``qdot``."""
        if self.t0 is None:
            return Obeyed.UNKNOWN
        if t_m - self.t0 > self.WINDOW:
            self.t0 = None
            return Obeyed.UNKNOWN
        due = max((s for t, s in self._sent if t <= t_m - self.DELAY), default=0.0)
        if due <= 0.0:
            return Obeyed.UNKNOWN
        if max((abs(v) for v in qdot), default=0.0) >= self.RATIO * due:
            self.t0 = None
            return Obeyed.YES
        self.t0 = None
        return Obeyed.NO
