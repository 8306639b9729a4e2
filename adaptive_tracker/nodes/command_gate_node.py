"""Node ``command_gate``: verifies signed commands in front of a driver that verifies nothing.

A real arm's driver, ros2_control's JointGroupVelocityController, obeys any
``std_msgs/Float64MultiArray`` on its topic and holds the last one until the next. This node
sits in front of it (README, "Signed commands"): it subscribes to ``joint_velocity_commands``
(what the controller publishes, signed with ``command_key_file``), passes each command
through the plants' checks (:class:`~adaptive_tracker.nodes.command_gate.GatedCommands`: its
length and finiteness, the MAC and the counter of core/signing.py, then the one-commander
rule), and forwards the verified ones, ``data`` only, onto ``output_topic``, the driver's
(``/forward_velocity_controller/commands`` by default). Rejected commands are counted as
``rejected.command.bad_mac``, ``.replay`` and ``.unsigned`` and reported at ERROR in
``/diagnostics`` with the node names.

Because the driver holds its last command, the gate sends a zero command when the commander
falls silent for ``command_timeout`` (a steady-clock watchdog, independent of
``use_sim_time``), and again every ``zero_repeat`` while it stays silent (so a driver that
was restarted, or matched late, gets it too), at start-up, and on SIGINT/SIGTERM before it
exits. Every parameter is read-only: parameter services are open to the network.

It protects only if nobody else can reach the driver's topic: run it in the driver's own
namespace or host, with that topic hidden from the network (README, "Deploying a key and
the gate").
"""

from array import array
import copy
import math
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock
from rclpy.clock_type import ClockType
from rclpy.duration import Duration
from rclpy.exceptions import InvalidTopicNameException
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray

from adaptive_tracker.core.params import GATE_PARAMS
from adaptive_tracker.nodes.command_gate import GatedCommands, load_keys
from adaptive_tracker.nodes.conversions import InputRejected, read_command, Reject
from adaptive_tracker.nodes.kinematic_plant import COMMAND_QOS
from adaptive_tracker.nodes.support import (
    check_parameters,
    coerce_parameters,
    ConfigError,
    declare_table,
    load_robot_parameters,
    robot_defaults,
    run_node,
)

#: To the driver: reliable, keep last 10, as JointGroupVelocityController subscribes
#: (rclcpp::SystemDefaultsQoS).
OUTPUT_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE,
                        history=HistoryPolicy.KEEP_LAST, depth=10)
WATCHDOG_MAX_PERIOD = 0.01   # s: the zero goes out at most this long after command_timeout


class CommandGateNode(Node):
    """The gate; parameters from ``params.GATE_PARAMS`` (module docstring)."""

    def __init__(self, **kwargs):
        super().__init__('command_gate', **kwargs)
        self._table = {s.name: s for s in GATE_PARAMS}
        self.add_pre_set_parameters_callback(coerce_parameters(self._table))
        self.add_on_set_parameters_callback(self._validate_parameters)
        robot = load_robot_parameters(self, GATE_PARAMS)
        v = self._values = declare_table(self, GATE_PARAMS, robot_defaults(robot, GATE_PARAMS))
        n = self._n = len(v['joint_names'])
        if n != robot.n:
            raise ConfigError(f'joint_names has {n} entries but robot {robot.name} has '
                              f'{robot.n} joints {list(robot.joint_names)}')
        keys = load_keys(v)
        if not keys:
            raise ConfigError('command_gate needs command_key_file (a gate without a key '
                              'would forward anything): python -m '
                              'adaptive_tracker.tools.security keygen FILE writes one')
        self._timeout = v['command_timeout']
        self._repeat = v['zero_repeat']
        try:
            self._pub = self.create_publisher(Float64MultiArray, v['output_topic'], OUTPUT_QOS)
        except InvalidTopicNameException as err:
            raise ConfigError(f'output_topic {v["output_topic"]!r}: {err}') from None
        command_qos = copy.copy(COMMAND_QOS)
        command_qos.lifespan = Duration(seconds=self._timeout)   # never a stale command
        sub = self.create_subscription(Float64MultiArray, 'joint_velocity_commands',
                                       self._on_command, command_qos)
        self.output_topic, self.input_topic = self._pub.topic_name, sub.topic_name
        if self.output_topic == self.input_topic:
            raise ConfigError(f'output_topic {self.output_topic} is the topic the gate '
                              'listens on: it would forward to itself')
        self._commands = GatedCommands(self, self.input_topic, v['handover_silence'],
                                       v['exclusive_commands'], keys=keys)
        self._out = Float64MultiArray()
        self._zero = array('d', [0.0] * n)
        self._last = -math.inf        # time.monotonic() of the last forwarded command
        self._zero_at = -math.inf     # ... of the last zero sent for silence
        self._silent = False          # the commander is silent: zeros go out
        self._at_rest = True          # the driver's command is zero (the gate's handover)
        self.forwarded = self.silences = self.zeros_sent = 0
        self._ignored = {Reject.WRONG_LENGTH.value: 0, Reject.NON_FINITE.value: 0}
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(min(WATCHDOG_MAX_PERIOD, self._timeout / 5), self._on_watchdog,
                          clock=steady)
        self._pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.create_timer(1.0, self._on_diagnostics, clock=steady)
        ids = self._commands.verifier.key_ids
        self.get_logger().info(
            f'verifying {self.input_topic} ({n} joints {list(v["joint_names"])}; key '
            f'{" and next key ".join(ids)}), forwarding to {self.output_topic}; zero after '
            f'{self._timeout:g} s of silence')

    def _validate_parameters(self, parameters) -> SetParametersResult:
        why = check_parameters(self._table, parameters)
        return SetParametersResult(successful=why is None, reason=why or '')

    # ----------------------------------------------------------------- commands
    def _on_command(self, msg: Float64MultiArray) -> None:
        try:
            u = read_command(msg.data, self._n)
        except InputRejected as err:
            self._ignored[err.kind.value] += 1
            self.get_logger().warning(f'ignored command: {err}', throttle_duration_sec=2.0)
            return
        t = time.monotonic()
        if not self._commands.accept(msg, t, self._at_rest):
            return
        out = self._out
        out.data = array('d', u)
        self._pub.publish(out)
        self.forwarded += 1
        self._last = t
        self._at_rest = not any(u)
        if self._silent:
            self._silent = False
            self.get_logger().info('commands again: forwarding')

    def _send_zero(self, t: float) -> None:
        self._out.data = self._zero
        self._pub.publish(self._out)
        self._zero_at = t
        self.zeros_sent += 1
        self._at_rest = True

    def _on_watchdog(self) -> None:
        t = time.monotonic()
        if t - self._last <= self._timeout:
            return
        if not self._silent:
            self._silent = True
            if self._last > -math.inf:
                self.silences += 1
                self.get_logger().warning(
                    f'no command for {t - self._last:.3f} s (command_timeout '
                    f'{self._timeout:g} s): zero command sent to {self.output_topic}')
            self._send_zero(t)
        elif t - self._zero_at >= self._repeat:
            self._send_zero(t)

    # -------------------------------------------------------------- diagnostics
    def diagnostic_status(self) -> DiagnosticStatus:
        """Build the status of the last period (the gate's window counters restart)."""
        level, note, values = self._commands.diagnostics()
        drivers = self._pub.get_subscription_count()
        if drivers == 0:
            state, level = (f'no subscriber on {self.output_topic}: the driver is not '
                            'there'), max(level, DiagnosticStatus.WARN)
        elif self._silent:
            state, level = ('no fresh command: zero sent to the driver',
                            max(level, DiagnosticStatus.WARN))
        else:
            state = f'forwarding to {self.output_topic}'
        values.update({'input_topic': self.input_topic, 'output_topic': self.output_topic,
                       'driver_subscriptions': str(drivers),
                       'forwarded': str(self.forwarded), 'silences': str(self.silences),
                       'zero_commands_sent': str(self.zeros_sent)})
        values.update({f'ignored.{k}': str(c) for k, c in self._ignored.items()})
        values['scheduler'] = getattr(self, 'scheduler', 'SCHED_OTHER')
        return DiagnosticStatus(
            level=level, name=f'{self.get_name()}: signed command gate',
            message=state + (f'; {note}' if note else ''),
            hardware_id=self.get_fully_qualified_name(),
            values=[KeyValue(key=k, value=v) for k, v in values.items()])

    def _on_diagnostics(self) -> None:
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [self.diagnostic_status()]
        self._pub_diag.publish(msg)

    def on_shutdown(self) -> None:
        """Send the driver a zero command and wait (up to 1 s) until it is acknowledged."""
        t0 = time.monotonic()
        acked = False
        for _ in range(10):
            self._send_zero(time.monotonic())
            acked = self._pub.wait_for_all_acked(Duration(seconds=0.1))
            if acked:
                break
        self.get_logger().info(
            f'stopped: sent a zero command to {self.output_topic} ('
            f'{"acknowledged" if acked else "not acknowledged"} after '
            f'{time.monotonic() - t0:.3f} s)')


def main(args=None) -> int:
    """Entry point of the ``command_gate`` executable."""
    return run_node(CommandGateNode, args, logger_name='command_gate')


if __name__ == '__main__':
    import sys
    sys.exit(main())
