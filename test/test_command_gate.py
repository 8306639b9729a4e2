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
