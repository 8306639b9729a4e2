"""Who may command the arm: one commander at a time, and a controller that comes second yields.

ROS-free decisions, shared by every plant and controller node (README, "Deployment and
security"). Senders and publishers are opaque keys -- the publisher's GID as hex, or
:data:`ANONYMOUS` for a command that names no sender -- and times are seconds on the caller's
clock.

:class:`CommandGate` (the arm's side) accepts the commands of one sender, the commander.
Another sender becomes the commander only when the commander has gone (its publisher left the
graph, or it sent nothing for ``timeout``) and the arm is at rest; until then its commands are
ignored and counted per sender.

:class:`TopicClaim` (a controller's side) decides from the publishers it sees on its command
topic whether it may command at all: first come, first served, with a watch period after
start-up, because DDS discovery of a node that is already running takes time (0.2 ms to
2.72 s over 20 runs on the development VM: ``tools/security --discovery-runs 20``).
"""

import enum
import math
from typing import Collection, Dict, FrozenSet, Optional

#: The sender key of a command that names no sender. All such senders look alike: the gate
#: can tell them from a named sender, not from each other.
ANONYMOUS = ''
#: Senders counted one by one; beyond this many (someone inventing names), under OTHERS.
MAX_SENDERS = 32
OTHERS = '...'


class CommandGate:
    """One commander at a time; a new one only after the old one has gone and the arm is at rest.

    Parameters
    ----------
    timeout : float
        s; a commander that sent nothing for longer has gone (the plant's
        ``handover_silence``, 1 s: the arm stops after ``command_timeout``, 0.05 s, but a
        controller stalled for longer than that on a loaded machine is not gone, and
        with 0.05 s a stranger publishing meanwhile took the arm: README).
    exclusive : bool
        False accepts every command (``exclusive_commands: false``, for users who
        multiplex on purpose).

    The first sender while the arm is at rest becomes the commander. Its commands are
    accepted; anyone else's are ignored and counted in :attr:`ignored`, until the commander
    has gone and the arm is at rest: then the next sender takes over (counted in
    :attr:`handovers`). Requiring rest means that a new commander always starts from a
    standing arm, never from the motion the old one left.
    """

    def __init__(self, timeout: float, exclusive: bool = True):
        self.timeout = timeout
        self.exclusive = exclusive
        self.commander: Optional[str] = None
        self.ignored: Dict[str, int] = {}   # sender -> commands ignored, since start
        self.handovers = 0
        self._window: Dict[str, int] = {}   # sender -> ignored since take_window()
        self._last = -math.inf              # when the commander's newest command came
        self._in_graph = False              # its publisher was seen in the graph ...
        self._left = False                  # ... and is not any more

    def gone(self, t: float) -> bool:
        """Return True if there is no commander, or it left the graph or is silent too long."""
        return self.commander is None or self._left or t - self._last > self.timeout

    def offer(self, sender: str, t: float, at_rest: bool) -> bool:
        """Return True if a command from ``sender`` arriving at ``t`` is to be obeyed.

        ``at_rest``: the arm stands still now (the kinematic plant: its applied velocity was
        zero for a period).
        """
        if not self.exclusive:
            return True
        if t < self._last:              # the clock went back: measure silence from now
            self._last = t
        if sender == self.commander:
            self._last = t
            self._left = False          # it is evidently still there
            return True
        if at_rest and self.gone(t):
            if self.commander is not None:
                self.handovers += 1
            self.commander, self._last = sender, t
            self._in_graph = self._left = False
            return True
        key = sender if sender in self.ignored or len(self.ignored) < MAX_SENDERS else OTHERS
        self.ignored[key] = self.ignored.get(key, 0) + 1
        self._window[key] = self._window.get(key, 0) + 1
        return False

    def update_graph(self, publishers: Collection[str]) -> None:
        """Tell the gate which publishers are on the command topic now (GID keys).

        A commander whose publisher was seen and is no longer there has gone, without
        waiting for ``timeout`` (the arm must still come to rest). An anonymous commander
        cannot be found in the graph: for it only the timeout counts.
        """
        if self.commander is None or self.commander == ANONYMOUS:
            return
        if self.commander in publishers:
            self._in_graph, self._left = True, False
        elif self._in_graph:
            self._left = True

    def take_window(self) -> Dict[str, int]:
        """Return {sender: commands ignored} since the last call, and restart the count."""
        window, self._window = self._window, {}
        return window


class Claim(enum.Enum):
    """Where a controller stands on its command topic."""

    WATCHING = 'watching for other publishers before the first command'
    OWNED = 'commanding'
    STOOD_DOWN = 'another node publishes on the command topic: publishing nothing'
    #: not watching yet (a lifecycle controller before its first activation), or given up
    RELEASED = 'not active: publishing nothing'


class TopicClaim:
    """First come, first served on a command topic, with a watch period at start-up.

    Parameters
    ----------
    wait : float
        s; how long after ``t0`` the claim watches the graph before it owns the topic.
    t0 : float
        s; when this controller's command publisher was created.

    While WATCHING (``t0 <= t < t0 + wait``) the controller sends nothing. Any other
    publisher seen on the topic by then was there first, or started at about the same
    time: the claim STANDS DOWN (two controllers started within ``wait`` of each other
    both stand down, and both say so: neither can tell which came first, but each sees
    the other). With nobody else seen by ``t0 + wait`` the claim is OWNED; publishers that
    appear later are :attr:`newcomers`, reported but never obeyed: they came second, and
    the arm's :class:`CommandGate` ignores them. A stand-down holds until :meth:`resume`
    finds the topic free: a stopped arm does not start by itself when the other node goes.
    """

    def __init__(self, wait: float, t0: float):
        self.wait = wait
        self.t0 = t0
        self.state = Claim.WATCHING
        self.blockers: FrozenSet[str] = frozenset()    # seen while watching
        self.newcomers: FrozenSet[str] = frozenset()   # on the topic now, came after

    def update(self, t: float, others: Collection[str]) -> Claim:
        """Return the state given the other publishers (GID keys) on the topic at ``t``."""
        others = frozenset(others)
        if self.state is Claim.WATCHING:
            if others:
                self.state, self.blockers = Claim.STOOD_DOWN, others
            elif t - self.t0 >= self.wait:
                self.state = Claim.OWNED
        elif self.state is Claim.OWNED:
            self.newcomers = others
        elif self.state is Claim.STOOD_DOWN:
            self.blockers = others
        return self.state

    def watch(self) -> None:
        """Watch (an activation): WATCHING until ``t0 + wait``, then as at start.

        The wait still counts from ``t0``: it is the time discovery takes to show the
        publishers that were there first, once per publisher, not per activation; a later
        activation reads the graph once and stands down if another publisher is on it.
        """
        self.state, self.blockers, self.newcomers = Claim.WATCHING, frozenset(), frozenset()

    def release(self) -> None:
        """Give the topic up (not activated yet, or shut down): RELEASED until a watch."""
        self.state, self.blockers, self.newcomers = Claim.RELEASED, frozenset(), frozenset()

    def resume(self, others: Collection[str]) -> bool:
        """Own the topic again after a stand-down if no other publisher is on it; return owned."""
        others = frozenset(others)
        if self.state is Claim.STOOD_DOWN and not others:
            self.state, self.blockers = Claim.OWNED, frozenset()
        elif self.state is Claim.STOOD_DOWN:
            self.blockers = others
        return self.state is Claim.OWNED
