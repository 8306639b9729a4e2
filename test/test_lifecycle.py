"""The managed (lifecycle) controller (issue 27.6), through the lifecycle_msgs services.

``ros2 lifecycle`` speaks the same protocol: ``~/change_state`` (lifecycle_msgs/ChangeState)
and ``~/get_state`` (GetState). Here rclpy clients call them, in one executor with the
kinematic plant (as test_nodes.py; EventsExecutor by default), waiting on conditions with
generous deadlines. The process test is in test_processes.py.
"""

import math
import time

from diagnostic_msgs.msg import DiagnosticStatus
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
import pytest
from std_srvs.srv import SetBool
from test_nodes import controller, DEADLINE, finite_and_bounded, plant, running

from adaptive_tracker.core.law import Status
from adaptive_tracker.nodes.controller import ControllerNode, NodeState

NODE = '/adaptive_tracker'


def change(h, transition: int) -> bool:
    """Call ``change_state`` with ``transition`` (a lifecycle_msgs/Transition id)."""
    req = ChangeState.Request()
    req.transition.id = transition
    return h.call(ChangeState, f'{NODE}/change_state', req).success


def get_state(h) -> str:
    return h.call(GetState, f'{NODE}/get_state', GetState.Request()).current_state.label


def newest_diag(h, n_before: int):
    """Return the first controller status published after ``n_before`` were seen."""
    assert h.until(lambda: len(h.diag) > n_before, 10.0), 'no /diagnostics'
    return h.diag[-1]


def values(status) -> dict:
    return {kv.key: kv.value for kv in status.values}


def test_autostart_controller_is_active_at_once(h):
    """autostart (default): configured and activated in the constructor, as ``ros2 run`` did."""
    plant(h)
    ctrl = controller(h)
    assert ctrl.lifecycle_state == 'active'
    assert get_state(h) == 'active'
    running(h, ctrl, 0.3)
    d = newest_diag(h, len(h.diag))
    assert values(d)['lifecycle_state'] == 'active' and values(d)['state'] == 'running'


def test_managed_bring_up_deactivate_holds_and_activate_resumes_through_the_approach(h):
    plant(h)
    ctrl = controller(h, autostart=False)
    assert get_state(h) == 'unconfigured' and ctrl.law is None
    d = newest_diag(h, len(h.diag))
    assert d.level == DiagnosticStatus.WARN and 'unconfigured' in d.message
    assert values(d)['lifecycle_state'] == 'unconfigured'
    h.spin_for(0.3)
    assert not h.commands and not h.a_hats         # nothing commanded, nothing published

    assert change(h, Transition.TRANSITION_CONFIGURE)
    assert get_state(h) == 'inactive' and ctrl.law is not None
    d = newest_diag(h, len(h.diag))
    assert d.level != DiagnosticStatus.OK and values(d)['lifecycle_state'] == 'inactive'
    h.spin_for(0.3)
    assert not h.commands and not h.a_hats         # configured: still nothing commanded

    assert change(h, Transition.TRANSITION_ACTIVATE)
    assert get_state(h) == 'active'
    running(h, ctrl, 1.0)
    assert h.until(lambda: h.a_hats and math.dist(h.a_hats[-1], ctrl.law.a_nominal) > 2e-3)
    d = newest_diag(h, len(h.diag))
    assert values(d)['lifecycle_state'] == 'active'

    # deactivate: a zero command, then silence; the arm stops; a_hat kept
    assert change(h, Transition.TRANSITION_DEACTIVATE)
    assert get_state(h) == 'inactive'
    assert h.commands and not any(h.commands[-1])
    a_kept = list(ctrl.law.a_hat)
    n = len(h.commands)
    assert h.until(lambda: h.rec.record.joint_velocity is not None
                   and not any(h.rec.record.joint_velocity))       # the arm stands still
    h.spin_for(0.5)
    assert len(h.commands) == n, 'an inactive controller sent commands'
    assert ctrl.state() is NodeState.DISABLED and ctrl.law.status is Status.WAITING
    assert ctrl.law.a_hat == a_kept
    d = newest_diag(h, len(h.diag))
    assert d.level != DiagnosticStatus.OK, d.message        # never healthy while inactive
    assert values(d)['lifecycle_state'] == 'inactive' and values(d)['state'] == 'disabled'
    # ~/enable agrees with the lifecycle state: false is already so, true activates
    res = h.call(SetBool, f'{NODE}/enable', SetBool.Request(data=False))
    assert res.success and 'already inactive' in res.message

    # activate: resumes from where the arm is, through the approach, with the kept a_hat
    k = len(h.a_hats)
    assert change(h, Transition.TRANSITION_ACTIVATE)
    assert h.until(lambda: len(h.commands) > n + 20)
    resumed = h.commands[n:]
    step = max(max(abs(a - b) for a, b in zip(u, v)) for u, v in zip(resumed, resumed[1:]))
    print(f'first command after activate {max(map(abs, resumed[0])):.4f} rad/s, largest '
          f'change {step:.4f} rad/s')
    assert max(map(abs, resumed[0])) < 0.05        # from rest: the approach, no jump
    assert step < 0.5
    assert h.until(lambda: ctrl.state() is NodeState.RUNNING and len(h.a_hats) > k)
    # the re-primed step's a_hat (published in full) is the kept one, not a_nominal
    assert math.dist(h.a_hats[k], a_kept) < 1e-4, (h.a_hats[k], a_kept)
    assert finite_and_bounded(h.commands)

    # ~/enable false is the deactivate transition
    res = h.call(SetBool, f'{NODE}/enable', SetBool.Request(data=False))
    assert res.success and get_state(h) == 'inactive'
    res = h.call(SetBool, f'{NODE}/enable', SetBool.Request(data=True))
    assert res.success and get_state(h) == 'active'

    # deactivate, cleanup: unconfigured, its services gone; configure again works
    assert change(h, Transition.TRANSITION_DEACTIVATE)
    assert change(h, Transition.TRANSITION_CLEANUP)
    assert get_state(h) == 'unconfigured' and ctrl.law is None
    assert not ctrl.get_service_names_and_types_by_node('adaptive_tracker', '/') or \
        f'{NODE}/enable' not in dict(ctrl.get_service_names_and_types_by_node(
            'adaptive_tracker', '/'))
    assert change(h, Transition.TRANSITION_CONFIGURE)
    assert change(h, Transition.TRANSITION_ACTIVATE)
    n = len(h.commands)
    assert h.until(lambda: len(h.commands) > n + 20 and ctrl.state() is NodeState.RUNNING)

    # shutdown from active: a zero last command, finalized
    assert change(h, Transition.TRANSITION_ACTIVE_SHUTDOWN)
    assert ctrl.lifecycle_state == 'finalized'
    assert not any(h.commands[-1])
    n = len(h.commands)
    h.spin_for(0.3)
    assert len(h.commands) == n


def test_a_refused_configuration_fails_configure_with_the_reason(h, capfd):
    """A path the joints cannot follow: configure fails, the reason logged and in diagnostics.

    A live parameter set while unconfigured counts at the next configure.
    """
    plant(h)
    ctrl = controller(h, autostart=False, path_omega=40.0)
    # a transition this state has not: refused (rclpy alone raises out of the spin)
    assert not change(h, Transition.TRANSITION_ACTIVATE)
    assert get_state(h) == 'unconfigured'
    assert not change(h, Transition.TRANSITION_CONFIGURE)
    assert get_state(h) == 'unconfigured' and ctrl.law is None
    assert 'ERROR' in capfd.readouterr().err.split('configure refused: path refused')[0][-200:]
    d = newest_diag(h, len(h.diag))
    assert d.level == DiagnosticStatus.ERROR
    assert 'configuration refused: path refused' in d.message, d.message
    assert values(d)['configure_refused'].startswith('path refused')
    h.spin_for(0.3)
    assert not h.commands

    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    req = SetParameters.Request(parameters=[Parameter('path_omega', value=1.0).to_parameter_msg()])
    res = h.call(SetParameters, f'{NODE}/set_parameters', req)
    assert res.results[0].successful
    assert change(h, Transition.TRANSITION_CONFIGURE)
    d = newest_diag(h, len(h.diag))
    assert 'refused' not in d.message and values(d)['lifecycle_state'] == 'inactive'


def test_autostart_with_a_refused_configuration_raises_as_before(ctx):
    from rclpy.parameter import Parameter

    from adaptive_tracker.nodes.support import ConfigError
    with pytest.raises(ConfigError, match='path refused'):
        ControllerNode(context=ctx, parameter_overrides=[Parameter('path_omega', value=40.0)])


def test_lock_services_has_no_lifecycle_services_and_needs_autostart(ctx):
    from rclpy.parameter import Parameter

    from adaptive_tracker.nodes.support import ConfigError
    with pytest.raises(ConfigError, match='lock_services'):
        ControllerNode(context=ctx, parameter_overrides=[
            Parameter('lock_services', value=True), Parameter('autostart', value=False)])
    node = ControllerNode(context=ctx, parameter_overrides=[
        Parameter('lock_services', value=True), Parameter('command_claim_wait', value=0.0)])
    def services():
        return dict(node.get_service_names_and_types_by_node('adaptive_tracker', '/'))
    try:
        # the graph may still list an earlier test's node of the same name: wait it out
        deadline = time.monotonic() + DEADLINE
        while f'{NODE}/change_state' in services() and time.monotonic() < deadline:
            time.sleep(0.05)
        names = services()
        assert f'{NODE}/get_parameters' in names and f'{NODE}/change_state' not in names
        assert node.lifecycle_state == 'active'
    finally:
        node.destroy_node()


def test_a_bad_robot_with_autostart_false_fails_configure_with_the_reason(h):
    """A start-up value refused at declaration (read-only): the node comes up unconfigured,
    every parameter declared, and configure fails naming it (autostart true exits instead)."""
    ctrl = controller(h, autostart=False, robot='no_such_robot')
    assert ctrl.get_parameter('k1').value == 50.0            # declared, to be inspected
    assert not change(h, Transition.TRANSITION_CONFIGURE)
    assert get_state(h) == 'unconfigured'
    d = newest_diag(h, len(h.diag))
    assert d.level == DiagnosticStatus.ERROR and 'bad robot description' in d.message, d.message
    assert 'restart the node' in values(d)['configure_refused']
