"""The one-commander rule: the ROS-free decisions, then the rclpy facts the node side rests on."""

from hypothesis import given, settings
from hypothesis import strategies as st
import pytest

from adaptive_tracker.core.command_gate import (
    ANONYMOUS,
    Claim,
    CommandGate,
    MAX_SENDERS,
    OTHERS,
    TopicClaim,
)

TIMEOUT = 0.05
A, B = 'a' * 32, 'b' * 32


# --------------------------------------------------------------------------- the gate
def test_first_sender_at_rest_commands_and_others_are_ignored_and_counted():
    gate = CommandGate(TIMEOUT)
    assert not gate.offer(A, 0.0, at_rest=False)      # nobody takes a moving arm
    assert gate.offer(A, 0.001, at_rest=True) and gate.commander == A
    assert gate.offer(A, 0.002, at_rest=False)
    for k in range(5):
        assert not gate.offer(B, 0.003 + k * 0.001, at_rest=False)
    assert not gate.offer(ANONYMOUS, 0.01, at_rest=True)   # at rest, but A has not gone
    assert gate.ignored == {A: 1, B: 5, ANONYMOUS: 1}
    assert gate.take_window() == gate.ignored and gate.take_window() == {}
    assert gate.commander == A and gate.handovers == 0


def test_handover_needs_the_commander_gone_and_the_arm_at_rest():
    gate = CommandGate(TIMEOUT)
    assert gate.offer(A, 0.0, True)
    t = TIMEOUT + 0.001                                # A silent for longer than the timeout
    assert not gate.offer(B, t, at_rest=False)         # ... but the arm still moves
    assert not gate.offer(B, 0.5 * TIMEOUT, at_rest=True)   # at rest, A not yet silent
    assert gate.offer(B, t, at_rest=True)
    assert gate.commander == B and gate.handovers == 1
    assert not gate.offer(A, t + 0.001, at_rest=True)  # the old one is a stranger now


def test_a_commander_that_left_the_graph_has_gone_before_the_timeout():
    gate = CommandGate(timeout=10.0)
    assert gate.offer(A, 0.0, True)
    gate.update_graph({B})                # A never seen in the graph yet: discovery lag
    assert not gate.gone(0.1)
    gate.update_graph({A, B})
    gate.update_graph({B})                # seen, then not: it left
    assert gate.gone(0.1)
    assert gate.offer(B, 0.1, at_rest=True) and gate.handovers == 1


def test_anonymous_commander_goes_by_timeout_only():
    gate = CommandGate(TIMEOUT)
    assert gate.offer(ANONYMOUS, 0.0, True)
    gate.update_graph(set())
    assert not gate.gone(0.01) and gate.gone(TIMEOUT + 0.01)


def test_not_exclusive_obeys_everyone():
    gate = CommandGate(TIMEOUT, exclusive=False)
    assert gate.offer(A, 0.0, False) and gate.offer(B, 0.0, False)
    assert gate.ignored == {} and gate.commander is None


def test_clock_going_back_does_not_make_the_commander_gone_or_immortal():
    gate = CommandGate(TIMEOUT)
    assert gate.offer(A, 100.0, True)
    assert not gate.offer(B, 50.0, True)               # back in time: A not gone
    assert not gate.gone(50.0 + 0.5 * TIMEOUT)
    assert gate.gone(50.0 + 2 * TIMEOUT)               # silence counts from the jump


def test_invented_senders_are_counted_in_bounded_memory():
    gate = CommandGate(TIMEOUT)
    assert gate.offer(A, 0.0, True)
    for k in range(3 * MAX_SENDERS):
        gate.offer(f'{k:032x}', 0.001, False)
    assert len(gate.ignored) == MAX_SENDERS + 1 and gate.ignored[OTHERS] == 2 * MAX_SENDERS


offers = st.lists(st.tuples(st.sampled_from([A, B, ANONYMOUS]),
                            st.floats(0.0, 0.03), st.booleans()), max_size=60)


@settings(max_examples=300, deadline=None)
@given(offers)
def test_property_one_commander_and_handovers_only_by_the_rule(events):
    """Whatever arrives: accepted commands come from one sender between handovers, and a
    handover happens only from rest after the commander was silent for the timeout."""
    gate = CommandGate(TIMEOUT)
    t, last_accepted, commander = 0.0, None, None
    for sender, dt, at_rest in events:
        t += dt
        ok = gate.offer(sender, t, at_rest)
        if ok and sender != commander:
            assert at_rest
            assert commander is None or t - last_accepted > TIMEOUT
            commander = sender
        if ok:
            last_accepted = t
        assert ok == (sender == commander and last_accepted == t)
    assert gate.commander == commander


# -------------------------------------------------------------------------- the claim
def test_claim_owns_the_topic_when_nobody_else_is_seen_during_the_wait():
    claim = TopicClaim(wait=4.0, t0=10.0)
    assert claim.update(11.0, set()) is Claim.WATCHING
    assert claim.update(14.0, set()) is Claim.OWNED
    assert claim.update(20.0, {B}) is Claim.OWNED and claim.newcomers == {B}  # came second
    assert claim.update(21.0, set()) is Claim.OWNED and not claim.newcomers


def test_claim_stands_down_for_a_publisher_seen_while_watching_and_holds():
    claim = TopicClaim(wait=4.0, t0=0.0)
    assert claim.update(3.9, {B}) is Claim.STOOD_DOWN and claim.blockers == {B}
    assert claim.update(9.0, set()) is Claim.STOOD_DOWN      # no resuming by itself
    assert not claim.resume({A}) and claim.blockers == {A}
    assert claim.resume(set()) and claim.state is Claim.OWNED


def test_two_claims_started_together_both_stand_down():
    """Each sees the other while watching: neither can tell who came first, so neither goes."""
    first, second = TopicClaim(1.0, 0.0), TopicClaim(1.0, 0.3)
    assert first.update(0.5, {B}) is Claim.STOOD_DOWN
    assert second.update(0.5, {A}) is Claim.STOOD_DOWN


def test_a_released_claim_sends_nothing_and_a_new_watch_counts_from_the_start():
    """Issue 27: released until the first activation, whose watch counts from t0 (discovery)."""
    claim = TopicClaim(wait=4.0, t0=0.0)
    claim.release()
    assert claim.update(10.0, set()) is Claim.RELEASED        # no owning by itself
    claim.watch()
    assert claim.update(10.0, set()) is Claim.OWNED           # the wait ran out long ago
    claim.release()
    claim.watch()
    assert claim.update(20.0, {B}) is Claim.STOOD_DOWN         # another took the arm meanwhile
    early = TopicClaim(wait=4.0, t0=0.0)
    early.release()
    early.watch()
    assert early.update(1.0, set()) is Claim.WATCHING          # still within the wait


def test_zero_wait_decides_at_the_first_look():
    assert TopicClaim(0.0, 0.0).update(0.0, set()) is Claim.OWNED
    assert TopicClaim(0.0, 0.0).update(0.0, {B}) is Claim.STOOD_DOWN


# ------------------------------------------------------------------------ rclpy facts
def test_rclpy_message_info_has_no_publisher_gid(ctx):
    """Why commands carry a sender tag (nodes/command_gate.py): rclpy 7.1.6 cannot say who
    sent a message. If this fails, rclpy has learnt to (ros2/rclpy#1466): the gate can then
    take MessageInfo['publisher_gid'] instead of the tag."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import Float64MultiArray

    from adaptive_tracker.nodes.support import make_executor
    from rosutil import spin_until

    node = rclpy.create_node('info_probe', context=ctx)
    pub = node.create_publisher(Float64MultiArray, 'info_probe', 10)
    infos = []
    node.create_subscription(Float64MultiArray, 'info_probe', lambda m, i: infos.append(i), 10)
    try:
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        assert spin_until(executor, lambda: pub.publish(Float64MultiArray()) or infos, 10.0)
        assert 'publisher_gid' not in infos[0], infos[0]
        assert {'source_timestamp', 'publication_sequence_number'} <= set(infos[0])
        executor.remove_node(node)
        # The EventsExecutor the nodes spin cannot deliver message info at all.
        events = make_executor(ctx)
        if type(events) is SingleThreadedExecutor:
            pytest.skip('ADAPTIVE_TRACKER_EXECUTOR=single: the EventsExecutor is not in use')
        events.add_node(node)
        with pytest.raises(SystemError):
            for _ in range(200):
                pub.publish(Float64MultiArray())
                events.spin_once(timeout_sec=0.01)
    finally:
        node.destroy_node()


# ------------------------------------------------------------- nodes in one process
JOINTS = 4
VMAX = (5.0,) * JOINTS


class Nodes:
    """One executor for the nodes of a test; waits on conditions, never on sleeps."""

    def __init__(self, ctx):
        from adaptive_tracker.nodes.support import make_executor

        self.ctx = ctx
        self.executor = make_executor(ctx)
        self.nodes = []

    def add(self, node):
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def until(self, predicate, timeout=30.0):
        from rosutil import spin_until
        return spin_until(self.executor, predicate, timeout)

    def close(self):
        for node in reversed(self.nodes):
            node.destroy_node()
        self.executor.shutdown()


@pytest.fixture
def nodes(ctx):
    harness = Nodes(ctx)
    try:
        yield harness
    finally:
        harness.close()


def _plant(nodes, **overrides):
    from rclpy.parameter import Parameter

    from adaptive_tracker.nodes.kinematic_plant import PlantNode
    return nodes.add(PlantNode(context=nodes.ctx, parameter_overrides=[
        Parameter(k, value=v) for k, v in overrides.items()]))


def _controller(nodes, name=None, **overrides):
    from rclpy.parameter import Parameter

    from adaptive_tracker.nodes.controller import ControllerNode
    overrides.setdefault('command_claim_wait', 0.0)
    return nodes.add(ControllerNode(
        context=nodes.ctx, cli_args=['--ros-args', '-r', f'__node:={name}'] if name else None,
        parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()]))


def _sender(nodes, name, tagged):
    """A node that sends commands on joint_velocity_commands, named by its GID or not."""
    import rclpy
    from std_msgs.msg import Float64MultiArray

    from adaptive_tracker.nodes.command_gate import create_own_publisher, sender_layout
    node = nodes.add(rclpy.create_node(name, context=nodes.ctx))
    pub, gid = create_own_publisher(node, Float64MultiArray, 'joint_velocity_commands', 10)
    layout = sender_layout(gid, JOINTS) if tagged else None

    def send(u):
        msg = Float64MultiArray(data=list(u))
        if layout is not None:
            msg.layout = layout
        pub.publish(msg)
    return node, gid, send


def _every(action, period=0.005):
    """Run ``action`` at most once per ``period`` s (tests publish at <= 200 Hz)."""
    import time
    last = [-1.0]

    def call():
        if time.monotonic() - last[0] >= period:
            last[0] = time.monotonic()
            action()
    return call


def test_own_publisher_gid_is_its_graph_entry_and_tags_commands(nodes):
    from std_msgs.msg import Float64MultiArray

    from adaptive_tracker.nodes.command_gate import publishers_on, sender_of
    node, gid, _ = _sender(nodes, 'tagger', tagged=True)
    assert publishers_on(node, '/joint_velocity_commands') == {gid: '/tagger'}
    assert len(bytes.fromhex(gid)) == 16
    ctrl = _controller(nodes)
    ours = publishers_on(node, '/joint_velocity_commands')
    assert ours[ctrl._pub_cmd.gid] == '/adaptive_tracker' and len(ours) == 2
    msg = Float64MultiArray(data=[0.0] * JOINTS)
    ctrl._pub_cmd._claim.state = Claim.OWNED
    ctrl._pub_cmd.publish(msg)
    assert sender_of(msg) == ctrl._pub_cmd.gid and msg.layout.dim[0].size == JOINTS
    assert sender_of(Float64MultiArray(data=[0.0])) == ANONYMOUS


def test_plant_obeys_one_commander_names_strangers_and_hands_over_by_the_rule(nodes):
    from diagnostic_msgs.msg import DiagnosticStatus

    plant = _plant(nodes)
    _, gid, command = _sender(nodes, 'commander', tagged=True)
    _, _, intrude = _sender(nodes, 'intruder', tagged=False)
    u = (0.1, -0.2, 0.3, 0.0)
    send = _every(lambda: command(u))
    assert nodes.until(lambda: send() or plant.applied_velocity(plant._t) == u)
    assert plant._commands.gate.commander == gid
    both = _every(lambda: command(u) or intrude(VMAX))
    gate = plant._commands.gate
    assert nodes.until(lambda: both() or sum(gate.ignored.values()) >= 20)
    assert plant.applied_velocity(plant._t) == u                 # the stranger moved nothing
    level, note, values = plant._commands.diagnostics()
    assert level == DiagnosticStatus.ERROR and 'from untagged /intruder' in note, note
    assert note.endswith(f'the commander is /commander (gid {gid})'), note
    assert int(values['not_commander.untagged /intruder']) >= 20
    assert values['commander'] == f'/commander (gid {gid})'
    # The commander falls silent: the stranger gets the arm only once it stood still.
    stop = _every(lambda: intrude(VMAX))
    assert nodes.until(lambda: stop() or gate.handovers == 1)
    assert gate.commander == ANONYMOUS
    _, note, _ = plant._commands.diagnostics()
    assert 'the commander is now untagged' in note, note
    assert nodes.until(lambda: stop() or plant.applied_velocity(plant._t) == VMAX)


def test_exclusive_commands_false_obeys_every_publisher(nodes):
    plant = _plant(nodes, exclusive_commands=False)
    _, _, command = _sender(nodes, 'commander', tagged=True)
    _, _, intrude = _sender(nodes, 'intruder', tagged=False)
    both = _every(lambda: command((0.1,) * JOINTS) or intrude(VMAX))
    assert nodes.until(lambda: both() or plant.applied_velocity(plant._t) == VMAX)
    assert plant._commands.gate.ignored == {}


def _published(nodes):
    """Record every command on joint_velocity_commands, by sender."""
    import rclpy
    from std_msgs.msg import Float64MultiArray

    from adaptive_tracker.nodes.command_gate import sender_of
    seen = []
    probe = nodes.add(rclpy.create_node('command_probe', context=nodes.ctx))
    probe.create_subscription(Float64MultiArray, 'joint_velocity_commands',
                              lambda m: seen.append((sender_of(m), tuple(m.data))), 100)
    return seen


def test_second_controller_stands_down_sends_nothing_and_says_why(nodes):
    from std_srvs.srv import SetBool

    from adaptive_tracker.nodes.controller import NodeState
    seen = _published(nodes)
    _plant(nodes)
    first = _controller(nodes)
    assert nodes.until(lambda: first.state() is NodeState.RUNNING)
    second = _controller(nodes, name='second', command_claim_wait=0.5)
    assert nodes.until(lambda: second.state() is NodeState.STOOD_DOWN)
    status = second.diagnostic_status()
    assert status.level == status.ERROR
    assert f'/adaptive_tracker (gid {first._pub_cmd.gid}) already publishes' in status.message
    assert nodes.until(lambda: 'also publishes' in first.diagnostic_status().message)
    n = len(seen)
    assert nodes.until(lambda: len(seen) > n + 200)                 # first one goes on
    assert {s for s, _ in seen} == {first._pub_cmd.gid}             # second sent nothing
    res = second._on_enable(SetBool.Request(data=True), SetBool.Response())
    assert not res.success and 'already publishes' in res.message and 'Stop the other' in \
        res.message
    # The first one leaves. Its timers stop first, and what they queued is handled while it
    # still exists: the EventsExecutor may run a queued callback of a node it removed.
    for timer in first.timers:
        timer.cancel()
    for _ in range(20):
        nodes.executor.spin_once(timeout_sec=0.01)
    nodes.executor.remove_node(first)
    nodes.nodes.remove(first)
    first.destroy_node()
    assert nodes.until(lambda: not second._pub_cmd._others)
    res = second._on_enable(SetBool.Request(data=True), SetBool.Response())
    assert res.success
    assert nodes.until(lambda: second.state() is NodeState.RUNNING)


def test_two_controllers_started_together_both_stand_down(nodes):
    from adaptive_tracker.nodes.controller import NodeState
    seen = _published(nodes)
    _plant(nodes)
    one = _controller(nodes, command_claim_wait=1.0)
    two = _controller(nodes, name='two', command_claim_wait=1.0)
    assert nodes.until(lambda: one.state() is two.state() is NodeState.STOOD_DOWN)
    import time
    end = two._pub_cmd._claim.t0 + 1.2                              # past both waits
    assert nodes.until(lambda: time.monotonic() > end)
    assert one.state() is two.state() is NodeState.STOOD_DOWN and seen == []
    assert '/two' in one.diagnostic_status().message
    assert '/adaptive_tracker' in two.diagnostic_status().message


def test_lock_parameters_refuses_every_change(nodes):
    import rclpy
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    ctrl = _controller(nodes, lock_parameters=True, k1=20.0)     # start-up values apply
    assert ctrl.law.config.k1 == 20.0
    probe = nodes.add(rclpy.create_node('param_probe', context=nodes.ctx))
    client = AsyncParameterClient(probe, 'adaptive_tracker')
    assert client.wait_for_services(timeout_sec=30.0)
    for name, value in (('k1', 30.0), ('max_joint_velocity', 1.0), ('use_sim_time', True)):
        future = client.set_parameters([Parameter(name, value=value)])
        assert nodes.until(future.done)
        res, = future.result().results
        assert not res.successful and 'lock_parameters' in res.reason, (name, res.reason)
    assert ctrl.law.config.k1 == 20.0 and ctrl.get_parameter('max_joint_velocity').value == 5.0
