"""Node ``adaptive_tracker`` without the law: the rclpy / Fast DDS floor of the controller.

Issue 13 (item 1) asks what the controller costs above what any rclpy node with its
interface must pay. :class:`RelayNode` has exactly the controller's subscriptions
(``joint_states`` and ``ee_pose``, best effort keep-last-1, :data:`SENSOR_QOS` imported from
the controller), its command publisher (:class:`~adaptive_tracker.nodes.command_gate.
CommandClaim` on ``joint_velocity_commands``, reliable depth 10, lifespan
``arm_command_timeout``, the sender tag in the layout) and its control timer at ``rate_hz``,
started when the claim is owned, as the controller does. Each callback only keeps the
newest message; each tick publishes one command of the arm's size (the newest measured
velocity, zero before one has come: a plant driven by it stays where it is, so the
plant's work per sample is the same as under the controller) and nothing else: no law,
no monitor topics, no diagnostics.

``tools/bench_floor.py`` runs it in place of the controller under the same plant; the
difference in CPU per tick between the two is what the controller's own work costs.
``python -m adaptive_tracker.tools.relay --ros-args -p rate_hz:=1000.0`` runs it alone.
"""

from array import array
import copy
import time

from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from rclpy.time import Duration
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from adaptive_tracker.core.params import CONTROLLER_PARAMS, spec
from adaptive_tracker.nodes.command_gate import CommandClaim
from adaptive_tracker.nodes.controller import COMMAND_QOS, SENSOR_QOS
from adaptive_tracker.nodes.support import coerce, parameter_overrides, run_node

#: The controller's parameters the relay takes (same names, defaults and meaning).
RELAY_PARAMS = ('rate_hz', 'joint_names', 'arm_command_timeout', 'command_claim_wait')


class RelayNode(Node):
    """The controller's topics, QoS and timer with no law between them."""

    def __init__(self, **kwargs):
        super().__init__('adaptive_tracker', **kwargs)
        v = {}
        overrides = parameter_overrides(self)     # the controller's other parameters may be
        for name in RELAY_PARAMS:                 # there too (its params file): not refused
            s = spec(CONTROLLER_PARAMS, name)
            if name in overrides:                 # rate_hz:=1000 is a double, as for the law
                overrides[name] = coerce(s, overrides[name])
            default = list(s.default) if isinstance(s.default, tuple) else s.default
            value = self.declare_parameter(name, default).value
            why = s.check(tuple(value) if isinstance(value, (list, array)) else value)
            if why:
                raise ValueError(why)
            v[name] = value
        n = len(v['joint_names'])
        self._n = n
        self._zero = array('d', [0.0] * n)
        self._cmd = Float64MultiArray()
        self._joint_state = None
        self._pose = None
        self.ticks = 0
        command_qos = copy.copy(COMMAND_QOS)
        command_qos.lifespan = Duration(seconds=v['arm_command_timeout'])
        self._pub_cmd = CommandClaim(self, Float64MultiArray, 'joint_velocity_commands',
                                     command_qos, n, v['command_claim_wait'], self._on_claimed)
        self.create_subscription(JointState, 'joint_states', self._on_joint_state, SENSOR_QOS)
        self.create_subscription(PoseStamped, 'ee_pose', self._on_pose, SENSOR_QOS)
        self._timer = self.create_timer(1.0 / v['rate_hz'], self._on_tick, autostart=False)
        self.get_logger().info(f'relay: {n} joints, {v["rate_hz"]:g} Hz, no law')

    def _on_claimed(self) -> None:
        self._timer.reset()

    def _on_joint_state(self, msg: JointState) -> None:
        self._joint_state = msg

    def _on_pose(self, msg: PoseStamped) -> None:
        self._pose = msg

    def _on_tick(self) -> None:
        js = self._joint_state
        if js is None or self._pose is None:
            return                     # as the controller: nothing before the first pair
        self.ticks += 1
        cmd = self._cmd
        v = js.velocity
        cmd.data = array('d', v) if len(v) == self._n else self._zero
        self._pub_cmd.publish(cmd)

    def on_shutdown(self) -> None:
        """Send a zero command (as the controller does) and wait briefly for the ack."""
        self._cmd.data = self._zero
        self._pub_cmd.publish(self._cmd)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 0.5:
            if self._pub_cmd.wait_for_all_acked(Duration(seconds=0.1)):
                break


def main(args=None) -> int:
    """Entry point: ``python -m adaptive_tracker.tools.relay``."""
    return run_node(RelayNode, args, logger_name='relay')


if __name__ == '__main__':
    import sys
    sys.exit(main())
