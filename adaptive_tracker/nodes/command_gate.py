"""The one-commander rule on ROS topics: the sender tag, the graph, and both nodes' sides.

The decisions are :mod:`adaptive_tracker.core.command_gate` (ROS-free); this module feeds
them from messages and the ROS graph and reports them. A plant node (the kinematic one, and
the physics plant to come) uses :class:`GatedCommands` in three places: built with its
command subscription's topic, ``accept(msg, t, at_rest)`` for every valid command before
applying it, and ``diagnostics()`` merged into its status. A controller publishes through
:class:`CommandClaim`.

Who sent a command
    rclpy 7.1.6 (Jazzy) does not tell a subscription which publisher sent a message: its
    MessageInfo holds time stamps and sequence numbers, no ``publisher_gid`` (that field
    came to rclpy in ros2/rclpy#1466, in Rolling), and its EventsExecutor, which the nodes
    spin, raises SystemError for a callback that takes message info at all (both measured:
    ``test_command_gate.py::test_rclpy_message_info_has_no_publisher_gid``). So a
    commander names itself: the first dimension label of the Float64MultiArray layout is
    ``sender=<GID>``, the GID (hex) of its own publisher exactly as the graph lists it
    (``get_publishers_info_by_topic``). The plant, and a JointGroupVelocityController, read
    only ``data``; the label changes nothing for them. The plant turns a GID into the
    publishing node's name through the same graph. A command without the tag is
    :data:`~adaptive_tracker.core.command_gate.ANONYMOUS`: told apart from the named
    commander, not from other untagged senders.

Why polling
    rclpy 7.1.6 offers no graph-change callback in Python (no graph guard condition or
    event), so both sides read ``get_publishers_info_by_topic`` from a 10 Hz timer on the
    steady clock (the cost of a read: ``tools/bench``, section c), which also keeps
    working when ``use_sim_time`` stops the ROS clock.
"""

import time
from typing import Callable, Dict, Iterable, Optional, Sequence, Set, Tuple

from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.clock import Clock
from rclpy.clock_type import ClockType
from std_msgs.msg import MultiArrayDimension, MultiArrayLayout

from adaptive_tracker.core.command_gate import (
    ANONYMOUS,
    Claim,
    CommandGate,
    MAX_SENDERS,
    OTHERS,
    TopicClaim,
)
from adaptive_tracker.core.signing import (
    COUNTER,
    KeyFileError,
    load_key,
    MAC,
    Rejection,
    Signer,
    start_bound,
    Verifier,
)
from adaptive_tracker.nodes.support import ConfigError

SENDER_TAG = 'sender='
GRAPH_PERIOD = 0.1   # s between graph reads
#: s between two log lines about ignored commands. Throttled here, before calling rclpy: an
#: rclpy log call costs about a millisecond even when its own throttle suppresses it
#: (tools/bench, section c), and at 200 ignored commands a second that stalls the plant's
#: 1 kHz ticks.
LOG_PERIOD = 2.0
#: rmw's placeholder while a remote node's name has not been discovered yet (about 80 ms
#: after its endpoints, measured).
UNKNOWN_NODE = '_NODE_NAME_UNKNOWN_'
WHAT_TO_DO = ('Stop the other node, or give this controller an arm of its own '
              '(--ros-args -r __ns:=/arm2), then call ~/enable true or restart this one.')


def node_label(name: str, namespace: str) -> str:
    """Return a node's fully qualified name as the graph reports it."""
    if name == UNKNOWN_NODE:
        return 'an unnamed node'
    return f'{namespace.rstrip("/")}/{name}'


def publishers_on(node, topic: str) -> Dict[str, str]:
    """Return {GID hex: node name} of every publisher on the fully qualified ``topic``."""
    return {bytes(i.endpoint_gid).hex(): node_label(i.node_name, i.node_namespace)
            for i in node.get_publishers_info_by_topic(topic)}


def sender_layout(gid: str, n: int, signed: bool = False) -> MultiArrayLayout:
    """Return the layout that names the sender ``gid`` of an ``n``-joint command.

    ``signed``: with the two size-1 dimensions whose labels :meth:`CommandClaim.publish`
    fills with the counter and the MAC (core/signing.py; the layout still describes n
    elements, n x 1 x 1).
    """
    dims = [MultiArrayDimension(label=SENDER_TAG + gid, size=n, stride=n)]
    if signed:
        dims += [MultiArrayDimension(label=COUNTER, size=1, stride=1),
                 MultiArrayDimension(label=MAC, size=1, stride=1)]
    return MultiArrayLayout(dim=dims)


def load_keys(values, names=('command_key_file', 'command_key_file_next')) -> Tuple[bytes, ...]:
    """Return the keys of the key-file parameters ``names`` that are set (in that order).

    Raises ConfigError naming the parameter when a file cannot be used (core/signing.py:
    missing, not hex, too short, or readable by group or others). ``command_key_file_next``
    alone, without ``command_key_file``, is refused too: a rotation needs a current key.
    """
    keys = []
    for name in names:
        path = values.get(name, '')
        if not path:
            continue
        if name != names[0] and not values.get(names[0]):
            raise ConfigError(f'{name} is set but {names[0]} is not: set the current key in '
                              f'{names[0]} (the next one is accepted beside it)')
        try:
            keys.append(load_key(path))
        except KeyFileError as err:
            raise ConfigError(f'{name}: {err}') from None
    return tuple(keys)


def sender_of(msg) -> str:
    """Return the sender a Float64MultiArray names in its layout, or ANONYMOUS."""
    dim = msg.layout.dim
    if dim and dim[0].label.startswith(SENDER_TAG):
        return dim[0].label[len(SENDER_TAG):]
    return ANONYMOUS


def create_own_publisher(node, msg_type, topic: str, qos) -> Tuple[object, str]:
    """Create a publisher on ``topic``; return it and its GID as the graph lists it.

    rclpy has no accessor for a publisher's GID, but a local publisher enters the node's
    graph as it is created (measured), so it is the one new entry under this node's name.
    A same-named node elsewhere adding one in that instant would make two: then retry.
    """
    resolved = node.resolve_topic_name(topic)
    me = node.get_fully_qualified_name()
    for _ in range(3):
        before = set(publishers_on(node, resolved))
        pub = node.create_publisher(msg_type, topic, qos)
        new = [g for g, name in publishers_on(node, resolved).items()
               if g not in before and name == me]
        if len(new) == 1:
            return pub, new[0]
        node.destroy_publisher(pub)
    raise ConfigError(f'cannot find the publisher of this node on {resolved} in the graph')


def _steady_timer(node, callback):
    return node.create_timer(GRAPH_PERIOD, callback,
                             clock=Clock(clock_type=ClockType.STEADY_TIME))


class CommandClaim:
    """A controller's command publisher under the first-come rule (:class:`TopicClaim`).

    :meth:`publish` tags every message with this publisher's GID and sends it only while
    the claim is owned: nothing while watching the graph after start-up (``wait`` s) and
    nothing after a stand-down. ``on_owned()`` is called when the claim becomes owned.
    """

    def __init__(self, node, msg_type, topic: str, qos, n: int, wait: float,
                 on_owned: Callable[[], None], key: Optional[bytes] = None,
                 watch: bool = True):
        self._node = node
        self.publisher, self.gid = create_own_publisher(node, msg_type, topic, qos)
        self.topic = self.publisher.topic_name
        self._layout = sender_layout(self.gid, n, signed=key is not None)
        # with a key, every command is signed (core/signing.py): counter and MAC in dims 1, 2
        self.signer = None if key is None else Signer(key, self.gid, self.topic)
        self._claim = TopicClaim(wait, time.monotonic())
        self._on_owned = on_owned
        self._others: Dict[str, str] = {}
        self._reported: Set[str] = set()
        self._timer = _steady_timer(node, self.check)
        if not watch:           # a lifecycle controller watches from its activation on
            self.release()

    def watch(self) -> None:
        """Start the watch (an activation): nothing sent before ``wait`` s after creation."""
        self._claim.watch()
        self._reported = set()
        self._timer.reset()       # the graph timer decides (as at start, within 0.1 s)

    def release(self) -> None:
        """Stop commanding (not activated yet, shut down): nothing published until a watch."""
        self._timer.cancel()
        self._claim.release()

    def destroy(self) -> None:
        """Destroy the publisher and the graph timer (a lifecycle cleanup)."""
        self.release()
        self._node.destroy_timer(self._timer)
        self._node.destroy_publisher(self.publisher)

    @property
    def state(self) -> Claim:
        """Return where this controller stands on its command topic."""
        return self._claim.state

    def publish(self, msg) -> None:
        """Publish ``msg`` with the sender tag if the claim is owned; drop it otherwise."""
        if self._claim.state is Claim.OWNED:
            layout = self._layout
            if self.signer is not None:
                counter, tag = self.signer.sign(msg.data)
                dims = layout.dim
                dims[1].label = COUNTER + str(counter)
                dims[2].label = MAC + tag
            msg.layout = layout
            self.publisher.publish(msg)

    def get_subscription_count(self) -> int:
        """Return the number of subscriptions matched with the command publisher."""
        return self.publisher.get_subscription_count()

    def wait_for_all_acked(self, timeout) -> bool:
        """Wait until reliable subscribers acknowledged everything published (rclpy's)."""
        return self.publisher.wait_for_all_acked(timeout)

    def _names(self, gids: Iterable[str]) -> str:
        return ', '.join(f'{self._others.get(g, "a node that has left")} (gid {g})'
                         for g in sorted(gids))

    def describe(self) -> str:
        """Return what the claim means for the diagnostics message ('' when nothing to say)."""
        c = self._claim
        if c.state is Claim.STOOD_DOWN:
            return (f'{self._names(c.blockers)} already publishes on {self.topic}: two '
                    'controllers would fight, so this one sends nothing')
        if c.state is Claim.WATCHING:
            return f'watching {self.topic} for {c.wait:g} s before the first command'
        if c.state is Claim.RELEASED:
            return f'not active: sending nothing on {self.topic}'
        if c.newcomers:
            return (f'{self._names(c.newcomers)} also publishes on {self.topic} (started '
                    'later; the arm obeys one commander)')
        return ''

    def check(self) -> None:
        """Read the graph and update the claim (the timer's callback; also called directly)."""
        self._others = {g: name for g, name in publishers_on(self._node, self.topic).items()
                        if g != self.gid}
        before = self._claim.state
        state = self._claim.update(time.monotonic(), self._others)
        log = self._node.get_logger()
        if state is not before and state is Claim.OWNED:
            log.info(f'no other publisher on {self.topic} within {self._claim.wait:g} s of '
                     'start: commanding')
            self._on_owned()
        elif state is not before:
            log.error(f'{self.describe()}. {WHAT_TO_DO}')
        new = set(self._claim.newcomers) - self._reported
        if new:
            log.warning(f'{self._names(new)} also publishes on {self.topic}; this controller '
                        'came first and goes on (the arm reports in /diagnostics whom it obeys)')
        self._reported = new | (self._reported & set(self._others))

    def resume(self) -> Optional[str]:
        """After a stand-down, own the topic if it is free now; return why not, or None."""
        if self._claim.state is not Claim.STOOD_DOWN:
            return None
        self.check()
        if self._claim.resume(self._others):
            self._node.get_logger().info(f'{self.topic} is free again: commanding')
            self._on_owned()
            return None
        return self.describe()

    def diagnostic_values(self) -> Dict[str, str]:
        """Return the claim's key/values for the controller's diagnostics."""
        return {'command_gid': self.gid, 'command_claim': self._claim.state.name.lower(),
                'command_topic_others': self._names(self._others),
                'command_signing': 'off' if self.signer is None else
                f'on, key {self.signer.key_id}'}


class GatedCommands:
    """The arm's side: every command passes a :class:`CommandGate`; strangers are named.

    ``accept(msg, t, at_rest)`` decides and logs; the graph, read at 10 Hz, tells the gate
    when the commander's publisher has left and gives the names for the diagnostics.

    With ``keys`` (:func:`load_keys`) a command must first pass a :class:`~adaptive_tracker.
    core.signing.Verifier`: its MAC verifies with one of the keys and its counter is newer
    than the last obeyed command's, or it is rejected (``rejected.command.bad_mac``,
    ``.replay``, ``.unsigned``) before the one-commander rule sees it. The sender a rejected
    command names is only a claim (a forger copies it): the report names it as such, and
    names as the possible senders the publishers on the topic whose commands never verified.
    """

    def __init__(self, node, topic: str, timeout: float, exclusive: bool,
                 keys: Sequence[bytes] = ()):
        self.gate = CommandGate(timeout, exclusive)
        self.topic = topic
        # counters from before this node started (less MAX_CLOCK_SKEW) are replays too
        self.verifier = Verifier(keys, topic, start_bound()) if keys else None
        self._node = node
        self._graph: Dict[str, str] = {}
        self._tagged: Set[str] = set()     # senders (in the graph) that named themselves
        self._signed: Set[str] = set()     # senders whose commands verified and were obeyed
        self._rejected: Dict[Tuple[Rejection, str], int] = {}   # this diagnostics period's
        self._read_at = -1.0               # time.monotonic() of the last graph read
        self._logged_at = -LOG_PERIOD      # ... of the last log line about ignored commands
        self._rejected_logged_at = -LOG_PERIOD
        self._handovers_reported = 0
        _steady_timer(node, self.refresh)

    def refresh(self) -> None:
        """Read the publishers on the command topic (the timer's callback)."""
        self._graph = publishers_on(self._node, self.topic)
        self._read_at = time.monotonic()
        self._tagged &= set(self._graph)
        self.gate.update_graph(self._graph)

    def name(self, sender: Optional[str]) -> str:
        """Return who ``sender`` is, by the graph (read again if it is not there yet)."""
        if sender is None:
            return 'nobody yet'
        if sender == OTHERS:
            return 'further senders'
        if sender not in self._graph and time.monotonic() - self._read_at > 0.01:
            self.refresh()
        if sender == ANONYMOUS:
            others = sorted(name for g, name in self._graph.items()
                            if g != self.gate.commander and g not in self._tagged)
            return 'untagged ' + ' or '.join(others) if others else 'an untagged sender'
        return f'{self._graph.get(sender, "a node not in the graph")} (gid {sender})'

    def suspects(self) -> str:
        """Return who may have sent a rejected command: publishers never verified, by name."""
        names = sorted(name for g, name in self._graph.items() if g not in self._signed)
        return ' or '.join(names) if names else 'a publisher that has left'

    def _reject(self, why: Rejection, sender: str) -> None:
        key = (why, sender)
        if key not in self._rejected and len(self._rejected) >= MAX_SENDERS:
            key = (why, OTHERS)
        self._rejected[key] = self._rejected.get(key, 0) + 1
        now = time.monotonic()
        if now - self._rejected_logged_at >= LOG_PERIOD:
            self._rejected_logged_at = now
            self._node.get_logger().error(
                f'rejected a command on {self.topic} ({why.value}) {self._claimed(sender)}, '
                f'sent by {self.suspects()}: not obeyed')

    def _claimed(self, sender: str) -> str:
        if sender == ANONYMOUS:
            return 'naming no sender'
        if sender == OTHERS:
            return 'naming further senders'
        return f'claiming to be {self.name(sender)}'

    def accept(self, msg, t: float, at_rest: bool) -> bool:
        """Return True if the command ``msg`` arriving at ``t`` is to be obeyed."""
        sender = sender_of(msg)
        verifier = self.verifier
        if verifier is not None:
            why, counter = verifier.check([d.label for d in msg.layout.dim], msg.data)
            if why is not None:
                self._reject(why, sender)
                return False
        if sender != ANONYMOUS and sender in self._graph:
            self._tagged.add(sender)
        gate = self.gate
        before = gate.commander
        if not gate.offer(sender, t, at_rest):
            now = time.monotonic()
            if now - self._logged_at >= LOG_PERIOD:
                self._logged_at = now
                self._node.get_logger().error(
                    f'ignored commands on {self.topic} from {self.name(sender)}: '
                    f'{self.name(gate.commander)} commands this arm (exclusive_commands)')
            return False
        if verifier is not None:
            verifier.obeyed(counter)
            self._signed.add(sender)
        if gate.commander != before:
            self._node.get_logger().warning(
                f'commands on {self.topic} now obeyed from {self.name(sender)} only' +
                (f'; {self.name(before)} had gone and the arm was at rest'
                 if before is not None else ''))
        return True

    def diagnostics(self) -> Tuple[bytes, str, Dict[str, str]]:
        """Return (level, note, key/values) since the last call, for the plant's status.

        ERROR if commands were ignored; WARN if the commander changed (someone else has the
        arm now), or an untagged commander cannot be told from another untagged publisher.
        """
        gate = self.gate
        window = gate.take_window()
        commander = self.name(gate.commander)
        values = {'exclusive_commands': str(gate.exclusive).lower(),
                  'commander': commander if gate.exclusive else 'anyone',
                  'handovers': str(gate.handovers),
                  'ignored.not_commander': str(sum(gate.ignored.values()))}
        values.update({f'not_commander.{self.name(s)}': str(c) for s, c in gate.ignored.items()})
        level, notes = DiagnosticStatus.OK, []
        if gate.handovers > self._handovers_reported:
            self._handovers_reported = gate.handovers
            level = DiagnosticStatus.WARN
            notes.append(f'the commander is now {commander}')
        elif window:
            notes.append(f'the commander is {commander}')
        if window:
            level = DiagnosticStatus.ERROR
            notes.insert(0, 'ignored ' + ', '.join(f'{c} commands from {self.name(s)}'
                                                  for s, c in window.items()))
        untagged = [g for g in self._graph if g not in self._tagged]
        if gate.exclusive and gate.commander == ANONYMOUS and len(untagged) > 1:
            level = max(level, DiagnosticStatus.WARN)
            notes.append(f'the untagged commander cannot be told apart from '
                         f'{self.name(ANONYMOUS)}')
        verifier = self.verifier
        if verifier is None:
            values['command_signing'] = 'off'
            return level, '; '.join(notes), values
        ids = verifier.key_ids
        values['command_signing'] = f'on, key {ids[0]}' + (
            f', next key {ids[1]}' if len(ids) > 1 else '')
        values.update({f'rejected.command.{r.value}': str(c)
                       for r, c in verifier.rejected.items()})
        if len(ids) > 1:
            values['verified.key'] = str(verifier.verified_by[0])
            values['verified.next_key'] = str(verifier.verified_by[1])
        window, self._rejected = self._rejected, {}
        if window:
            level = DiagnosticStatus.ERROR
            values['rejected.command.possible_senders'] = self.suspects()
            notes.insert(0, 'rejected ' + ', '.join(
                f'{c} commands ({why.value}) {self._claimed(s)}'
                for (why, s), c in window.items()) + f', sent by {self.suspects()}')
        return level, '; '.join(notes), values
