"""Node ``physics_plant``: the kinematic plant's interface on an arm simulated in MuJoCo.

Everything but the arm model is the kinematic plant's (:class:`~adaptive_tracker.nodes.
kinematic_plant.PlantNode`, of which this is a subclass): ``joint_velocity_commands`` in,
``joint_states`` and ``ee_pose`` out with the same QoS, the one-commander gate,
``command_timeout``, the fault injection (``noise_joint_std``, ``noise_ee_std``, ``delay``,
``dropout``, ``seed``) and the diagnostics keys. The arm is
:class:`~adaptive_tracker.core.physics.PhysicsArm`: the plant's robot (``robot`` ...,
``true_offsets``, ``tool``, as the kinematic plant takes them) as MuJoCo bodies, with the
description's masses and velocity, torque and position limits, each joint driven by a
velocity servo of bandwidth ``velocity_loop_hz`` with gravity compensation.
``joint_states`` carries the simulated position and velocity (not the command), ``ee_pose``
the tip site.

Real time: every tick (``rate_hz``) steps the simulation up to the node clock's now, in
whole ``physics_timestep`` steps under the command in force (zero once it is older than
``command_timeout``: the servo then brakes the arm to rest within a few of its time
constants). A gap longer than ``MAX_CATCH_UP`` (a stall of this process) is not replayed:
the simulation skips it, standing still, and counts the steps as fallen behind. The
diagnostics add ``real_time_factor`` (simulated over wall time since the last report),
``steps_behind`` (skipped steps, total), ``physics_steps``, ``torque_saturated_steps``,
and ``velocity_loop_hz``.

A physics failure (:class:`~adaptive_tracker.core.physics.PhysicsError`: non-finite or
exploding state, MuJoCo warning, energy growth) stops the simulation for good: the arm is
held at its last good sample with zero velocity, which is what is published from then on,
and the diagnostics report ERROR with the reason. Restart the node to reset.
"""

import math

from diagnostic_msgs.msg import DiagnosticStatus

from adaptive_tracker.core.kinematics import ModelError
from adaptive_tracker.core.params import PHYSICS_PLANT_PARAMS
from adaptive_tracker.core.physics import physics_arm_of, PhysicsArm, PhysicsError
from adaptive_tracker.nodes.kinematic_plant import PlantNode
from adaptive_tracker.nodes.support import ConfigError, run_node

MAX_CATCH_UP = 0.1      # s of simulated time one tick may replay after a stall
REST_VELOCITY = 1e-3    # rad/s: below this on every joint the arm counts as at rest


class PhysicsPlantNode(PlantNode):
    """The simulated arm in MuJoCo; parameters from ``params.PHYSICS_PLANT_PARAMS``."""

    NODE_NAME = 'physics_plant'
    TABLE = PHYSICS_PLANT_PARAMS
    TITLE = 'physics plant'

    def _setup_plant(self, v) -> None:
        robot = self._robot
        try:
            self._physics = physics_arm_of(
                robot, self._arm, self._a_true, v['q0'],
                velocity_loop_hz=v['velocity_loop_hz'], timestep=v['physics_timestep'],
                joint_names=v['joint_names'], damping=v['joint_damping'],
                armature=v['joint_armature'], density=v['link_density'],
                radius=v['link_radius'], gravity=v['gravity'])
        except ModelError as err:
            raise ConfigError(f'physics_plant: {err}') from None
        self._behind = 0               # physics steps skipped after stalls
        self._report = (0.0, 0.0)      # (wall, simulated) time at the last diagnostics
        self._rtf = math.nan
        self._failure_logged = False
        self._synced = False

    def _describe_plant(self) -> str:
        p = self._physics
        masses = ', '.join(f'{mk:.3g}' for mk in p.model.body_mass[1:])
        return (f'; MuJoCo {self._mujoco_version()}, velocity loop '
                f'{p.velocity_loop_hz:g} Hz, timestep {p.timestep:g} s, link masses '
                f'[{masses}] kg')

    @staticmethod
    def _mujoco_version() -> str:
        import mujoco
        return mujoco.__version__

    # ------------------------------------------------------------------ model
    def _advance(self, t: float) -> None:
        """Step the simulation to ``t`` under the command; zero after it lapses."""
        dt = t - self._t
        if dt < 0.0:                  # clock went back: forget the command, stand still
            self._t = t
            self._u_time = float('-inf')
            return
        p = self._physics
        if not self._synced:          # the first tick: the simulation starts now
            self._synced = True
            self._t = t
            self._report = (t, p.time)
            return
        if dt > MAX_CATCH_UP:         # a stall: do not replay it, count what is skipped
            skipped = dt - MAX_CATCH_UP
            self._behind += int(skipped / p.timestep)
            self._t += skipped
            dt = MAX_CATCH_UP
        lapse = self._u_time + self._values['command_timeout'] - self._t
        h = dt if lapse >= dt else max(lapse, 0.0)
        try:
            if h > 0.0:
                p.advance(self._u, h)
            if dt - h > 0.0:
                p.advance(self._zero, dt - h)
        except PhysicsError as err:
            if not self._failure_logged:
                self._failure_logged = True
                self.get_logger().error(f'physics failure, simulation stopped: {err}')
        self._t = t
        self._q = list(p.q)

    #: rad: MuJoCo's joint range is a soft constraint; this close the joint is at its limit
    LIMIT_REACHED = 2e-3

    def _measure(self, t: float, u):
        p = self._physics
        return p.q, p.qdot, p.x

    def _is_at_rest(self, qdot) -> bool:
        return all(abs(v) < REST_VELOCITY for v in qdot)

    def _plant_diagnostics(self):
        p = self._physics
        wall, sim = self._t, p.time
        w0, s0 = self._report
        if wall > w0:
            self._rtf = (sim - s0) / (wall - w0)
        self._report = (wall, sim)
        values = {'real_time_factor': f'{self._rtf:.3f}', 'steps_behind': self._behind,
                  'physics_steps': p.steps, 'torque_saturated_steps': p.saturated_steps,
                  'velocity_loop_hz': f'{p.velocity_loop_hz:g}'}
        if p.failure:
            return DiagnosticStatus.ERROR, f'physics failure, simulation stopped: ' \
                f'{p.failure}', {**values, 'physics_failure': p.failure}
        return DiagnosticStatus.OK, '', values

    @property
    def physics(self) -> PhysicsArm:
        """The simulation (tests)."""
        return self._physics


def main(args=None) -> int:
    """Entry point of the ``physics_plant`` executable."""
    return run_node(PhysicsPlantNode, args, logger_name='physics_plant')


if __name__ == '__main__':
    import sys
    sys.exit(main())
