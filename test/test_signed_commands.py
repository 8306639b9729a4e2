"""Signed commands between nodes (issue 30): controller and plant with a key, command_gate.

In one process, one executor; every wait is on a condition with a generous deadline.
"""

import os

import pytest
from test_command_gate import _controller, _every, _plant, JOINTS, Nodes, VMAX

from adaptive_tracker.core import signing

DRIVER_TOPIC = '/forward_velocity_controller/commands'


@pytest.fixture
def nodes(ctx):
    harness = Nodes(ctx)
    try:
        yield harness
    finally:
        harness.close()


@pytest.fixture
def key_file(tmp_path):
    path = tmp_path / 'command.key'
    signing.write_key(path)
    return str(path)


class Sender:
    """A node on joint_velocity_commands: signed like the controller, or forging, replaying."""

    def __init__(self, nodes, name, key=None):
        import rclpy
        from std_msgs.msg import Float64MultiArray

        from adaptive_tracker.nodes.command_gate import create_own_publisher, sender_layout
        self.node = nodes.add(rclpy.create_node(name, context=nodes.ctx))
        self.pub, self.gid = create_own_publisher(self.node, Float64MultiArray,
                                                  'joint_velocity_commands', 10)
        self.signer = None if key is None else signing.Signer(key, self.gid,
                                                              self.pub.topic_name)
        self.layout = sender_layout(self.gid, JOINTS, signed=True)
        self.sent = []      # every message published, as (labels, data)
        self._msg_type = Float64MultiArray

    def message(self, u, labels=None):
        from std_msgs.msg import MultiArrayDimension, MultiArrayLayout
        msg = self._msg_type(data=list(u))
        if labels is None and self.signer is not None:
            c, tag = self.signer.sign(msg.data)
            labels = [f'sender={self.gid}', f'counter={c}', f'hmac-sha256={tag}']
        if labels:
            msg.layout = MultiArrayLayout(dim=[MultiArrayDimension(label=x, size=1, stride=1)
                                               for x in labels])
        return msg

    def send(self, u, labels=None):
        msg = self.message(u, labels)
        self.pub.publish(msg)
        self.sent.append(([d.label for d in msg.layout.dim], tuple(msg.data)))


def _driver(nodes):
    """A stand-in for JointGroupVelocityController: records what reaches its topic."""
    import time

    import rclpy
    from std_msgs.msg import Float64MultiArray
    got = []
    node = nodes.add(rclpy.create_node('driver', context=nodes.ctx))
    node.create_subscription(Float64MultiArray, DRIVER_TOPIC,
                             lambda m: got.append((time.monotonic(), tuple(m.data),
                                                   len(m.layout.dim))), 100)
    return got


def _gate(nodes, **overrides):
    from rclpy.parameter import Parameter

    from adaptive_tracker.nodes.command_gate_node import CommandGateNode
    return nodes.add(CommandGateNode(context=nodes.ctx, parameter_overrides=[
        Parameter(k, value=v) for k, v in overrides.items()]))


def _values(status):
    return {kv.key: kv.value for kv in status.values}


# ------------------------------------------------------------------ plant + controller
def test_a_signed_controller_drives_a_plant_with_the_key(nodes, key_file):
    from adaptive_tracker.nodes.controller import NodeState
    plant = _plant(nodes, command_key_file=key_file)
    ctrl = _controller(nodes, command_key_file=key_file)
    assert nodes.until(lambda: ctrl.state() is NodeState.RUNNING and plant._n_commands > 50)
    verifier = plant._commands.verifier
    assert verifier.rejected == {r: 0 for r in signing.Rejection}
    assert plant._commands.gate.commander == ctrl._pub_cmd.gid
    _, _, values = plant._commands.diagnostics()
    kid = signing.key_id(signing.load_key(key_file))
    assert values['command_signing'] == f'on, key {kid}'
    assert values['rejected.command.bad_mac'] == '0'
    assert _values(ctrl.diagnostic_status())['command_signing'] == f'on, key {kid}'


@pytest.mark.parametrize('reason', ['bad_mac', 'replay', 'unsigned'])
def test_forged_replayed_and_unsigned_commands_are_rejected_counted_and_named(
        nodes, key_file, reason):
    """The issue's cases: the layout of a genuine command copied with other data, genuine
    commands replayed, and plain commands; none moves the arm, each is counted."""
    from diagnostic_msgs.msg import DiagnosticStatus
    key = signing.load_key(key_file)
    # command_timeout (the subscription's lifespan) 1 s: none expires on a loaded machine
    plant = _plant(nodes, command_key_file=key_file, command_timeout=1.0)
    genuine = Sender(nodes, 'commander', key)
    intruder = Sender(nodes, 'intruder')
    u = (0.1, -0.2, 0.3, 0.0)
    send = _every(lambda: genuine.send(u))
    assert nodes.until(lambda: send() or plant.applied_velocity(plant._t) == u)
    verifier = plant._commands.verifier
    old = list(genuine.sent)
    forge = {'bad_mac': lambda k: intruder.send(VMAX, labels=genuine.sent[-1][0]),
             'replay': lambda k: intruder.send(old[k % len(old)][1],
                                               labels=old[k % len(old)][0]),
             'unsigned': lambda k: intruder.send(VMAX, labels=[])}[reason]
    why = signing.Rejection(reason)
    sent = [0]

    def both():
        genuine.send(u)
        forge(sent[0])
        sent[0] += 1
    step = _every(both)
    assert nodes.until(lambda: step() or verifier.rejected[why] >= 30)
    assert plant.applied_velocity(plant._t) == u
    level, note, values = plant._commands.diagnostics()
    assert level == DiagnosticStatus.ERROR, note
    assert f'({reason})' in note and 'sent by /intruder' in note, note
    assert values['rejected.command.possible_senders'] == '/intruder'
    assert int(values[f'rejected.command.{reason}']) <= sent[0]
    assert nodes.until(lambda: verifier.rejected[why] == sent[0], 10.0), (
        verifier.rejected[why], sent[0])                 # every one counted
    assert sum(verifier.rejected.values()) == sent[0]
    assert plant._commands.gate.ignored == {}           # rejected before the one-commander rule
    assert plant._commands.gate.commander == genuine.gid


def test_a_copied_layout_claims_the_commander_and_is_named_as_a_claim(nodes, key_file):
    key = signing.load_key(key_file)
    plant = _plant(nodes, command_key_file=key_file)
    genuine, intruder = Sender(nodes, 'commander', key), Sender(nodes, 'intruder')
    send = _every(lambda: genuine.send((0.0,) * JOINTS))
    assert nodes.until(lambda: send() or plant._commands.gate.commander == genuine.gid)
    forge = _every(lambda: intruder.send(VMAX, labels=genuine.sent[-1][0]))
    assert nodes.until(lambda: forge() or plant._commands.verifier.rejected[
        signing.Rejection.BAD_MAC] >= 5)
    _, note, _ = plant._commands.diagnostics()
    assert f'(bad_mac) claiming to be /commander (gid {genuine.gid})' in note, note


def test_without_a_key_on_the_plant_signed_and_unsigned_commands_are_obeyed(nodes, key_file):
    plant = _plant(nodes)
    genuine = Sender(nodes, 'commander', signing.load_key(key_file))
    u = (0.1, 0.1, 0.1, 0.1)
    send = _every(lambda: genuine.send(u))
    assert nodes.until(lambda: send() or plant.applied_velocity(plant._t) == u)
    assert plant._commands.verifier is None
    assert plant._commands.diagnostics()[2]['command_signing'] == 'off'


def test_a_restarted_controller_is_obeyed_at_once_its_counter_is_newer(nodes, key_file):
    """The second controller (new process: new GID, a new counter from the wall clock)
    takes over as soon as the first has left the graph and the arm is at rest."""
    key = signing.load_key(key_file)
    plant = _plant(nodes, command_key_file=key_file)
    first = Sender(nodes, 'adaptive_tracker', key)
    u = (0.2, 0.0, 0.0, 0.0)
    send = _every(lambda: first.send(u))
    assert nodes.until(lambda: send() or plant._n_commands > 20)
    first.send((0.0,) * JOINTS)              # its last (zero) command, as on_shutdown sends
    assert nodes.until(lambda: plant.applied_velocity(plant._t) == (0.0,) * JOINTS)
    nodes.executor.remove_node(first.node)
    nodes.nodes.remove(first.node)
    first.node.destroy_node()
    gate = plant._commands.gate
    assert nodes.until(lambda: gate.gone(gate._last + 1e-9))       # it left the graph
    second = Sender(nodes, 'adaptive_tracker', key)
    v = (0.0, 0.3, 0.0, 0.0)
    again = _every(lambda: second.send(v))
    assert nodes.until(lambda: again() or plant.applied_velocity(plant._t) == v)
    assert gate.handovers == 1
    assert plant._commands.verifier.rejected == {r: 0 for r in signing.Rejection}


def test_a_plant_with_a_key_rejects_an_unsigned_controller(nodes, key_file):
    plant = _plant(nodes, command_key_file=key_file)
    _controller(nodes)
    verifier = plant._commands.verifier
    assert nodes.until(lambda: verifier.rejected[signing.Rejection.UNSIGNED] > 20)
    assert plant._n_commands == 0


def test_key_files_group_or_others_can_read_are_refused_at_start(nodes, key_file):
    from adaptive_tracker.nodes.support import ConfigError
    os.chmod(key_file, 0o640)
    with pytest.raises(ConfigError, match=r'command_key_file: .* has mode 0640: group or '
                       'others can access it'):
        _plant(nodes, command_key_file=key_file)
    with pytest.raises(ConfigError, match='command_key_file: .* has mode 0640'):
        _controller(nodes, command_key_file=key_file)
    os.chmod(key_file, 0o600)
    with pytest.raises(ConfigError, match='command_key_file_next is set but command_key_file'):
        _plant(nodes, command_key_file_next=key_file)


def test_lock_services_refuses_enable_and_reset(nodes):
    from std_srvs.srv import SetBool, Trigger
    ctrl = _controller(nodes, lock_services=True)
    for call, req, resp in ((ctrl._on_enable, SetBool.Request(data=False), SetBool.Response()),
                            (ctrl._on_enable, SetBool.Request(data=True), SetBool.Response()),
                            (ctrl._on_reset, Trigger.Request(), Trigger.Response())):
        res = call(req, resp)
        assert not res.success and 'lock_services is true' in res.message
    assert ctrl._enabled


# ------------------------------------------------------------------ command_gate
def test_gate_forwards_verified_commands_data_only_and_zeroes_on_silence(nodes, key_file):
    gate = _gate(nodes, command_key_file=key_file, zero_repeat=0.05)
    got = _driver(nodes)
    sender = Sender(nodes, 'adaptive_tracker', signing.load_key(key_file))
    assert nodes.until(lambda: gate._pub.get_subscription_count() == 1)
    assert nodes.until(lambda: any(d == (0.0,) * JOINTS for _, d, _ in got))   # at start
    u = (0.1, -0.2, 0.3, -0.4)
    send = _every(lambda: sender.send(u))
    assert nodes.until(lambda: send() or any(d == u for _, d, _ in got))
    assert all(dims == 0 for _, _, dims in got)          # the driver gets data only
    n = len(got)
    for k in range(4):         # every one forwarded (in rounds: the queue is 10 deep)
        for _ in range(5):
            sender.send(u)
        assert nodes.until(lambda k=k: sum(d == u for _, d, _ in got[n:]) == 5 * (k + 1))
    # Silence: the gate sends zero once command_timeout has passed, then repeats it.
    last = gate._last
    assert nodes.until(lambda: gate.silences == 1)
    assert gate._zero_at - last >= gate._timeout
    k = len(got)
    assert nodes.until(lambda: sum(d == (0.0,) * JOINTS for _, d, _ in got[k - 1:]) >= 3)
    status = gate.diagnostic_status()
    values = _values(status)
    assert status.level == status.WARN and 'zero sent to the driver' in status.message
    assert int(values['forwarded']) >= 21 and values['driver_subscriptions'] == '1'
    # Commands again: forwarded again.
    assert nodes.until(lambda: send() or got[-1][1] == u)


def test_gate_rejects_forged_replayed_and_unsigned_commands_and_forwards_none(
        nodes, key_file):
    from diagnostic_msgs.msg import DiagnosticStatus
    key = signing.load_key(key_file)
    gate = _gate(nodes, command_key_file=key_file, command_timeout=1.0)   # lifespan 1 s
    got = _driver(nodes)
    genuine, intruder = Sender(nodes, 'adaptive_tracker', key), Sender(nodes, 'intruder')
    other_key = Sender(nodes, 'other_key', signing.generate_key())
    u = (0.1, 0.1, 0.1, 0.1)
    send = _every(lambda: genuine.send(u))
    assert nodes.until(lambda: send() or any(d == u for _, d, _ in got))
    old = list(genuine.sent)
    verifier = gate._commands.verifier
    counts = {r: 0 for r in signing.Rejection}
    for k in range(30):        # one round at a time: the queue is 10 deep
        genuine.send(u)
        intruder.send(VMAX, labels=genuine.sent[-1][0])          # copied layout
        intruder.send(old[k % len(old)][1], labels=old[k % len(old)][0])   # replay
        intruder.send(VMAX, labels=[])                           # unsigned
        other_key.send(VMAX)                                     # signed with another key
        counts[signing.Rejection.BAD_MAC] += 2
        counts[signing.Rejection.REPLAY] += 1
        counts[signing.Rejection.UNSIGNED] += 1
        assert nodes.until(lambda: verifier.rejected == counts, 30.0), (verifier.rejected,
                                                                        counts)
    assert nodes.until(lambda: len([d for _, d, _ in got if any(d)]) == gate.forwarded)
    assert {d for _, d, _ in got if any(d)} == {u}            # only the genuine commands
    status = gate.diagnostic_status()
    values = _values(status)
    assert status.level == DiagnosticStatus.ERROR
    assert 'sent by /intruder or /other_key' in status.message, status.message
    for r, c in counts.items():
        assert values[f'rejected.command.{r.value}'] == str(c)


def test_gate_accepts_the_next_key_during_a_rotation(nodes, key_file, tmp_path):
    nxt = tmp_path / 'next.key'
    new = signing.write_key(nxt)
    gate = _gate(nodes, command_key_file=key_file, command_key_file_next=str(nxt))
    got = _driver(nodes)
    sender = Sender(nodes, 'adaptive_tracker', new)
    u = (0.0, 0.2, 0.0, 0.0)
    send = _every(lambda: sender.send(u))
    assert nodes.until(lambda: send() or any(d == u for _, d, _ in got))
    values = _values(gate.diagnostic_status())
    assert int(values['verified.next_key']) >= 1 and values['verified.key'] == '0'
    assert values['command_signing'] == (f'on, key {signing.key_id(signing.load_key(key_file))}'
                                         f', next key {signing.key_id(new)}')


def test_gate_refuses_to_start_without_a_key_or_on_its_own_topic(nodes, key_file):
    from adaptive_tracker.nodes.support import ConfigError
    with pytest.raises(ConfigError, match='command_gate needs command_key_file'):
        _gate(nodes)
    with pytest.raises(ConfigError, match='would forward to itself'):
        _gate(nodes, command_key_file=key_file, output_topic='joint_velocity_commands')
    with pytest.raises(ConfigError, match='output_topic'):
        _gate(nodes, command_key_file=key_file, output_topic='bad topic!')
    with pytest.raises(ConfigError, match='joint_names has 2 entries'):
        _gate(nodes, command_key_file=key_file, joint_names=['a', 'b'])


def test_gate_parameters_cannot_be_changed_from_outside(nodes, key_file):
    import rclpy
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient
    _gate(nodes, command_key_file=key_file)
    probe = nodes.add(rclpy.create_node('param_probe', context=nodes.ctx))
    client = AsyncParameterClient(probe, 'command_gate')
    assert client.wait_for_services(timeout_sec=30.0)
    for name, value in (('command_timeout', 10.0), ('command_key_file', ''),
                        ('output_topic', '/elsewhere')):
        future = client.set_parameters([Parameter(name, value=value)])
        assert nodes.until(future.done)
        res, = future.result().results
        assert not res.successful, name
