"""The physics plant: a SerialArm in MuJoCo, with inertia, gravity and a joint velocity servo.

The kinematic plant (:mod:`adaptive_tracker.core.plant`) does what the law assumes, q_dot = u
at once. A real arm's joint velocity interface is a servo loop of finite bandwidth on links
with inertia and gravity; :class:`PhysicsArm` is that arm, for the offline simulator
(``simulate --plant mujoco``) and the ``physics_plant`` node alike. It lives in ``core/``
(not ``sim/``) because the node layer may import only ``core/`` (test_package_layout.py);
like the rest of ``core/`` it never imports rclpy.

* :func:`arm_mjcf` turns a chain (:class:`~adaptive_tracker.core.kinematics.SerialArm`) and
  its true parameters (``Robot.true_arm``'s ``theta_true``, the plant's ``a_true``) into
  MJCF: one body per joint, placed by the chain's rows, a hinge about the chain's joint
  axis, capsules along the chain's translations, a site ``tip`` at the chain's end. The
  site is therefore where the chain's ``fk`` puts the end effector, and its Jacobian is the
  chain's (test_physics.py checks both to 1e-9). Masses and inertias come from the
  description where it has them (``inertials``) and otherwise from solid capsules of
  ``density``; every joint has ``damping`` and ``armature``; gravity is on, along -z of
  the base. A planar arm's joints turn about z, so its plane is horizontal and gravity
  exerts no torque on them (the hinges carry the weight). Contacts are off: the arm's links
  touch each other at their joints by construction, and self-collision is not what the
  plant is for.
* :class:`PhysicsArm` steps the model: each physics step (``timestep``, 0.5 ms by default)
  the arm's own joint controller computes
  ``tau = M(q) 2 pi f (u - q_dot) + c(q, q_dot) + g(q) + D q_dot``, a velocity loop of
  bandwidth f = ``velocity_loop_hz`` by computed torque, with the gravity, Coriolis and
  damping compensation an industrial drive does, ``u`` clipped to the joint velocity
  limits and ``tau`` to the torque limits. Then each joint's velocity follows
  q_ddot = 2 pi f (u - q_dot): a first-order lag of time constant 1 / (2 pi f).
* Physics failures stop it (:class:`PhysicsError`, ``failure``): a non-finite state, a
  MuJoCo warning (which would otherwise reset the state silently), a joint faster than
  ``EXPLODE_FACTOR`` times its velocity limit, or kinetic energy above what the velocity
  limits allow. The state is checked at the end of every ``advance`` (and every
  ``CHECK_EVERY`` steps within a long one), before anyone can read it; after a failure it
  is frozen at the last state that passed, with zero velocity, and nothing steps again.

The default bandwidth, ``DEFAULT_VELOCITY_LOOP_HZ`` = 100 Hz: servo drives tune the velocity
loop inside the position loop to 50-200 Hz (the position loop at 10-30 Hz), and what a
velocity interface of an industrial arm gives its user is at the lower end of that once its
command filter is counted; 100 Hz (time constant 1.6 ms) is the middle.
"""

import math
from typing import List, Optional, Sequence, Tuple

import numpy as np

from adaptive_tracker.core.kinematics import ModelError, ROTATE, SerialArm, TRANSLATE
from adaptive_tracker.core.robots import LinkInertial, Robot

DEFAULT_VELOCITY_LOOP_HZ = 100.0
DEFAULT_TIMESTEP = 0.0005        # s: 2 kHz, the joint servo's rate too
DEFAULT_DENSITY = 1000.0         # kg/m^3: a solid capsule of r = 0.05 m, 0.3 m long, 2.8 kg
DEFAULT_RADIUS = 0.05            # m
DEFAULT_DAMPING = 1.0            # N m s / rad (a common simulation setting, FACTS.md)
DEFAULT_ARMATURE = 0.1           # kg m^2 (reflected rotor inertia; same source)
DEFAULT_VELOCITY_LIMIT = 10.0    # rad/s, for joints the description gives none
# s: time constant of the joint-range constraint, 2 timesteps of the longest physics_timestep
# (MuJoCo takes at least 2 timesteps anyway)
LIMIT_SOLREF = 0.002
#: The explicit velocity loop is stable for 2 pi f dt < 2; above 1 it overshoots each step.
MAX_LOOP_STEP = 1.0
EXPLODE_FACTOR = 3.0             # |q_dot_i| above this times its limit: a failure
#: The state is checked at the end of every advance and every this many steps within one
#: (a catch-up): a divergence is caught within a few steps, before any sample of it is read.
CHECK_EVERY = 10
LIMIT_MARGIN = 0.05              # rad: a joint this close to a position limit is reported


class PhysicsError(RuntimeError):
    """The simulation failed (non-finite or exploding state, MuJoCo warning); it has stopped."""


def _rot(axis: int, c: float, s: float) -> np.ndarray:
    """Return the rotation about a frame axis by the angle of cosine c and sine s."""
    i, j = (axis + 1) % 3, (axis + 2) % 3
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def _quat(R: np.ndarray) -> Tuple[float, float, float, float]:
    """(w, x, y, z) of a rotation matrix (Shepperd's method: stable at every angle)."""
    t = np.trace(R)
    if t > 0.0:
        w = math.sqrt(1.0 + t) / 2.0
        return (w, (R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w),
                (R[1, 0] - R[0, 1]) / (4 * w))
    i = int(np.argmax(np.diag(R)))
    j, k = (i + 1) % 3, (i + 2) % 3
    r = math.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k])
    v = [0.0, 0.0, 0.0]
    v[i] = r / 2.0
    v[j] = (R[j, i] + R[i, j]) / (2 * r)
    v[k] = (R[k, i] + R[i, k]) / (2 * r)
    return ((R[k, j] - R[j, k]) / (2 * r), *v)


def _f(v) -> str:
    return ' '.join(repr(float(x)) for x in v)


def _capsule_volume(r: float, length: float) -> float:
    return math.pi * r * r * length + 4.0 / 3.0 * math.pi * r ** 3


def arm_mjcf(arm: SerialArm, theta: Sequence[float], *,
             joint_names: Optional[Sequence[str]] = None,
             inertials: Optional[Sequence[Optional[LinkInertial]]] = None,
             density: float = DEFAULT_DENSITY, radius: float = DEFAULT_RADIUS,
             damping: float = DEFAULT_DAMPING, armature: float = DEFAULT_ARMATURE,
             effort_max: Optional[Sequence[Optional[float]]] = None,
             q_min: Optional[Sequence[float]] = None, q_max: Optional[Sequence[float]] = None,
             gravity: bool = True, timestep: float = DEFAULT_TIMESTEP,
             name: str = 'arm') -> str:
    """Return the MJCF of ``arm`` with parameters ``theta`` (see the module docstring).

    ``inertials[k]`` (a :class:`~adaptive_tracker.core.robots.LinkInertial`, or None) is
    the link that joint k moves: with ``com`` and ``inertia`` (URDF order ixx, ixy, ixz,
    iyy, iyz, izz, in the frame the chain has at joint k) they are used as given; with the
    mass alone, the link's capsules share that mass by volume (inertia from their shapes);
    None: solid capsules of ``density``. ``effort_max[k]`` is joint k's torque limit (None
    or inf: none); ``q_min``/``q_max`` position limits (rad). Joint k is named
    ``joint_names[k]`` (default ``joint1`` ...), its motor ``<name>_motor``.
    """
    theta = [float(v) for v in theta]
    if len(theta) != arm.l or not all(math.isfinite(v) for v in theta):
        raise ModelError(f'theta must be {arm.l} finite numbers, got {theta}')
    n = arm.n
    names = list(joint_names) if joint_names is not None else [f'joint{k + 1}'
                                                                for k in range(n)]
    if len(names) != n:
        raise ModelError(f'joint_names has {len(names)} entries, the arm {n} joints')
    if inertials is not None and len(inertials) != n:
        raise ModelError(f'inertials has {len(inertials)} entries, the arm {n} joints')
    for what, v in (('density', density), ('radius', radius), ('timestep', timestep)):
        if not (math.isfinite(v) and v > 0.0):
            raise ModelError(f'{what} must be > 0, got {v}')
    for what, v in (('damping', damping), ('armature', armature)):
        if not (math.isfinite(v) and v >= 0.0):
            raise ModelError(f'{what} must be >= 0, got {v}')
    # Walk the chain: bodies[0] is the world; each JOINT row opens the next body.
    bodies = [dict(head=None, geoms=[])]
    p, R = np.zeros(3), np.eye(3)
    for op, axis, u, v in arm.chain:
        axis = int(axis)
        if op == TRANSLATE:
            step = R[:, axis] * v * theta[int(u)]
            length = float(np.linalg.norm(step))
            if length > 0.0:
                bodies[-1]['geoms'].append(
                    (f'type="capsule" size="{radius!r}" fromto="{_f(p)} {_f(p + step)}"',
                     _capsule_volume(radius, length)))
            p = p + step
        elif op == ROTATE:
            R = R @ _rot(axis, u, v)
        else:
            k = int(u)
            Rb = R @ _rot(axis, math.cos(v), math.sin(v))
            ax = [0.0, 0.0, 0.0]
            ax[axis] = 1.0
            limit = ''
            if q_min is not None and q_max is not None and \
                    math.isfinite(q_min[k]) and math.isfinite(q_max[k]):
                # a stiff range (MuJoCo's default solreflimit 0.02 s let a joint pushed at
                # 1 rad/s sink 9 mrad past it): the arm stops at its limits
                limit = (f' limited="true" range="{q_min[k]!r} {q_max[k]!r}" '
                         f'solreflimit="{LIMIT_SOLREF!r} 1"')
            head = (f'<body name="link{k + 1}" pos="{_f(p)}" quat="{_f(_quat(Rb))}">',
                    f'<joint name="{names[k]}" type="hinge" axis="{_f(ax)}" '
                    f'damping="{damping!r}" armature="{armature!r}"{limit}/>')
            bodies.append(dict(head=head, geoms=[], k=k))
            p, R = np.zeros(3), np.eye(3)
    tip = f'<site name="tip" pos="{_f(p)}" size="{radius / 2!r}"/>'
    lines: List[str] = []
    indent = '    '
    for i, body in enumerate(bodies):
        if body['head']:
            lines.append(indent + body['head'][0])
            indent += '  '
            lines.append(indent + body['head'][1])
        geoms = body['geoms']
        if i and not geoms:      # a body with no length of its own: a joint housing
            geoms = [(f'type="sphere" size="{radius!r}"', 4.0 / 3.0 * math.pi * radius ** 3)]
        ine = inertials[body['k']] if i and inertials is not None else None
        total = sum(vol for _, vol in geoms)
        for g, vol in geoms:
            if ine is not None and ine.com is None:
                mass = f'mass="{ine.mass * vol / total!r}"'
            else:
                mass = f'density="{density!r}"'
            lines.append(f'{indent}<geom {g} contype="0" conaffinity="0" {mass}/>')
        if ine is not None and ine.com is not None and ine.inertia is not None:
            ixx, ixy, ixz, iyy, iyz, izz = ine.inertia
            lines.append(f'{indent}<inertial pos="{_f(ine.com)}" mass="{ine.mass!r}" '
                         f'fullinertia="{_f((ixx, iyy, izz, ixy, ixz, iyz))}"/>')
    lines.append(indent + tip)
    for _ in bodies[1:]:
        indent = indent[:-2]
        lines.append(f'{indent}</body>')
    motors = []
    for k in range(n):
        lim = effort_max[k] if effort_max is not None else None
        rng = (f' ctrllimited="true" ctrlrange="{-lim!r} {lim!r}"'
               if lim is not None and math.isfinite(lim) else ' ctrllimited="false"')
        motors.append(f'    <motor name="{names[k]}_motor" joint="{names[k]}" gear="1"{rng}/>')
    g = '0 0 -9.81' if gravity else '0 0 0'
    return '\n'.join([
        f'<mujoco model="{name}">',
        # Euler: joint damping is integrated implicitly, the servo explicitly (MAX_LOOP_STEP)
        f'  <option timestep="{timestep!r}" gravity="{g}" integrator="Euler">',
        '    <flag contact="disable" energy="enable"/>',
        '  </option>',
        '  <compiler angle="radian" inertiafromgeom="auto"/>',
        '  <worldbody>',
        *lines,
        '  </worldbody>',
        '  <actuator>',
        *motors,
        '  </actuator>',
        '</mujoco>', ''])


class PhysicsArm:
    """A simulated arm driven by joint velocity commands through a velocity servo.

    ``advance(u, duration)`` holds ``u`` for ``duration`` s of simulated time (whole physics
    steps; the remainder carries over to the next call). ``q``, ``qdot`` and ``x`` (the
    tip site's first ``arm.m`` coordinates) are the measured state. After a failure
    ``failure`` names it, ``advance`` raises :class:`PhysicsError` and the state stays the
    last good one with zero velocity.
    """

    def __init__(self, arm: SerialArm, theta: Sequence[float], q0: Sequence[float], *,
                 velocity_loop_hz: float = DEFAULT_VELOCITY_LOOP_HZ,
                 timestep: float = DEFAULT_TIMESTEP,
                 velocity_limits: Optional[Sequence[float]] = None,
                 effort_max: Optional[Sequence[Optional[float]]] = None, **model_kw):
        # here: the generator above and the rest of core do without MuJoCo
        import mujoco

        self._mj = mujoco
        n = arm.n
        if len(q0) != n or not all(math.isfinite(v) for v in q0):
            raise ModelError(f'q0 must be {n} finite numbers, got {list(q0)}')
        if not (math.isfinite(velocity_loop_hz) and velocity_loop_hz > 0.0):
            raise ModelError(f'velocity_loop_hz must be > 0, got {velocity_loop_hz}')
        self.omega = 2.0 * math.pi * velocity_loop_hz
        if self.omega * timestep > MAX_LOOP_STEP:
            raise ModelError(
                f'velocity_loop_hz {velocity_loop_hz:g} is too fast for the physics timestep '
                f'{timestep:g} s: 2 pi f dt must be <= {MAX_LOOP_STEP:g}, so f <= '
                f'{MAX_LOOP_STEP / (2 * math.pi * timestep):.0f} Hz')
        self.velocity_loop_hz = velocity_loop_hz
        self.arm, self.theta = arm, tuple(theta)
        self.xml = arm_mjcf(arm, theta, timestep=timestep, effort_max=effort_max, **model_kw)
        self.model = m = mujoco.MjModel.from_xml_string(self.xml)
        self.data = d = mujoco.MjData(m)
        self.n, self.timestep = n, m.opt.timestep
        names = model_kw.get('joint_names') or [f'joint{k + 1}' for k in range(n)]
        self._joints = [m.joint(nm).id for nm in names]
        self._qadr = np.array([m.jnt_qposadr[j] for j in self._joints])
        self._vadr = np.array([m.jnt_dofadr[j] for j in self._joints])
        self._site = m.site('tip').id
        vl = velocity_limits if velocity_limits is not None else [DEFAULT_VELOCITY_LIMIT] * n
        self.velocity_limits = np.array([float(v) for v in vl])
        if self.velocity_limits.shape != (n,) or not np.all(self.velocity_limits > 0):
            raise ModelError(f'velocity_limits must be {n} numbers > 0, got {list(vl)}')
        eff = [math.inf if e is None else float(e) for e in (effort_max or [None] * n)]
        self.effort_max = np.array(eff)
        self._damping = m.dof_damping[self._vadr].copy()
        # M's diagonal in MuJoCo 4's sparse d.M: the last entry of each (lower) row
        self._mdiag = np.asarray(m.M_rowadr) + np.asarray(m.M_rownnz) - 1
        d.qpos[self._qadr] = q0
        mujoco.mj_forward(m, d)
        self.failure: Optional[str] = None
        self.time = 0.0                 # simulated time, s
        self.steps = 0
        self.saturated_steps = 0        # steps in which a torque limit clipped the servo
        self._carry = 0.0               # simulated time owed to the next advance
        self._warnings = int(d.warning.number.sum())
        self._mv = np.zeros(m.nv)
        self._tau = np.zeros(m.nv)
        self._acc = np.zeros(m.nv)
        self._inv_limits = 1.0 / self.velocity_limits
        self._limits2 = float(self.velocity_limits @ self.velocity_limits)
        self._good_q = d.qpos.copy()
        self._good_x = d.site_xpos[self._site].copy()

    # ------------------------------------------------------------------ state
    @property
    def q(self) -> Tuple[float, ...]:
        """Joint positions (rad), in joint order."""
        return tuple(self.data.qpos[self._qadr].tolist())

    @property
    def qdot(self) -> Tuple[float, ...]:
        """Joint velocities (rad/s), in joint order; zero after a failure."""
        if self.failure:
            return (0.0,) * self.n
        return tuple(self.data.qvel[self._vadr].tolist())

    @property
    def x(self) -> Tuple[float, ...]:
        """The tip site's position, its first ``arm.m`` coordinates (m)."""
        if self.failure:
            return tuple(self._good_x[:self.arm.m].tolist())
        return tuple(self.data.site_xpos[self._site][:self.arm.m].tolist())

    @property
    def tip_rotation(self) -> np.ndarray:
        """The tip site's orientation (3 x 3, its axes in the base frame): the tool's."""
        return self.data.site_xmat[self._site].reshape(3, 3).copy()

    def tip_jacobian(self) -> np.ndarray:
        """Return the tip site's translational Jacobian, arm.m x n, columns in joint order."""
        jacp = np.zeros((3, self.model.nv))
        self._mj.mj_jacSite(self.model, self.data, jacp, None, self._site)
        return jacp[:self.arm.m][:, self._vadr]

    def set_q(self, q: Sequence[float]) -> None:
        """Place the arm at ``q`` at rest (tests, reset)."""
        self.data.qpos[self._qadr] = q
        self.data.qvel[:] = 0.0
        self._mj.mj_forward(self.model, self.data)

    def kinetic_energy(self) -> float:
        """0.5 q_dot^T M(q) q_dot, J."""
        self._mj.mj_mulM(self.model, self.data, self._mv, self.data.qvel)
        return 0.5 * float(self.data.qvel @ self._mv)

    # ------------------------------------------------------------------ stepping
    def advance(self, u: Sequence[float], duration: float) -> int:
        """Hold the velocity command ``u`` for ``duration`` s; return the steps taken.

        ``u`` is clipped to the velocity limits (a drive limits its reference); a
        non-finite entry counts as zero. Raises PhysicsError on a failure (then and later).
        """
        if self.failure:
            raise PhysicsError(self.failure)
        cmd = np.asarray(u, dtype=float)
        if cmd.shape != (self.n,):
            raise ModelError(f'u must have {self.n} entries, got {cmd.shape}')
        cmd = np.where(np.isfinite(cmd), cmd, 0.0)
        cmd = np.clip(cmd, -self.velocity_limits, self.velocity_limits)
        self._carry += max(duration, 0.0)
        steps = int(self._carry / self.timestep + 1e-9)
        self._carry = max(self._carry - steps * self.timestep, 0.0)
        for k in range(steps):
            self._step(cmd)
            if (k + 1) % CHECK_EVERY == 0 or k + 1 == steps:
                self._checked()
        return steps

    def _checked(self) -> None:
        """Check the state; keep it as the last good one, or stop (before anyone sees it)."""
        # mj_step2 leaves the site (and the Jacobian's data) at the qpos before the step:
        # bring them to the new qpos, so that x is of the same instant as q (issue 27)
        self._mj.mj_kinematics(self.model, self.data)
        self._mj.mj_comPos(self.model, self.data)
        why = self._check()
        if why:
            self._fail(why)
        self._good_q[:] = self.data.qpos
        self._good_x[:] = self.data.site_xpos[self._site]

    def _step(self, cmd: np.ndarray) -> None:
        mj, m, d = self._mj, self.model, self.data
        mj.mj_step1(m, d)                     # M(q), c + g at the current state
        qdot = d.qvel[self._vadr]
        acc = self._acc
        acc[self._vadr] = self.omega * (cmd - qdot)
        mj.mj_mulM(m, d, self._tau, acc)
        tau = self._tau[self._vadr] + d.qfrc_bias[self._vadr] + self._damping * qdot
        clipped = np.minimum(np.maximum(tau, -self.effort_max), self.effort_max)
        if (clipped != tau).any():
            self.saturated_steps += 1
        d.ctrl[:self.n] = clipped             # motor k drives joint k (arm_mjcf's order)
        mj.mj_step2(m, d)
        self.time += self.timestep
        self.steps += 1

    def _check(self) -> Optional[str]:
        d = self.data
        # one sum: a NaN or an infinity anywhere makes it non-finite
        if not math.isfinite(float(d.qpos.sum()) + float(d.qvel.sum())):
            return f'non-finite state at t = {self.time:.4f} s'
        if int(d.warning.number.sum()) != self._warnings:
            kinds = [self._mj.mjtWarning(i).name
                     for i, c in enumerate(d.warning.number) if c]
            return f'MuJoCo warning {", ".join(kinds)} at t = {self.time:.4f} s'
        ratio = np.abs(d.qvel[self._vadr]) * self._inv_limits
        if float(ratio.max()) > EXPLODE_FACTOR:
            k = int(ratio.argmax())
            return (f'exploding state: joint {k + 1} at {abs(d.qvel[self._vadr[k]]):.3g} '
                    f'rad/s, over {EXPLODE_FACTOR:g} x its limit '
                    f'{self.velocity_limits[k]:g} rad/s, at t = {self.time:.4f} s')
        # Energy growth: the servo never asks for more than the velocity limits, so the
        # kinetic energy cannot exceed 0.5 tr(M) |limits|^2 (tr M >= the largest eigenvalue)
        # unless the integration is putting energy in of its own.
        ke = self.kinetic_energy()
        bound = 0.5 * float(d.M[self._mdiag].sum()) * self._limits2
        if ke > bound:
            return (f'energy growth: kinetic energy {ke:.3g} J over the {bound:.3g} J the '
                    f'velocity limits allow, at t = {self.time:.4f} s')
        return None

    def _fail(self, why: str) -> None:
        self.failure = why
        d = self.data
        d.qpos[:] = self._good_q              # the last good sample, at rest
        d.qvel[:] = 0.0
        d.ctrl[:] = 0.0
        raise PhysicsError(why)

    def near_limits(self, margin: float = LIMIT_MARGIN) -> Tuple[int, ...]:
        """Return the joints (indices) within ``margin`` rad of a position limit."""
        m = self.model
        out = []
        for k, adr in enumerate(self._qadr):
            j = self._joints[k]
            if m.jnt_limited[j]:
                lo, hi = m.jnt_range[j]
                if self.data.qpos[adr] < lo + margin or self.data.qpos[adr] > hi - margin:
                    out.append(k)
        return tuple(out)


def link_inertials_of(robot: Robot) -> Optional[Tuple[Optional[LinkInertial], ...]]:
    """Return the inertials of the links the robot's joints move (the base dropped)."""
    li = robot.link_inertials
    if li is None:
        return None
    if len(li) == robot.n + 1:        # link0, the base, is fixed to the world
        li = li[1:]
    if len(li) != robot.n:
        raise ModelError(f'{robot.name}: {len(li)} link inertials for {robot.n} joints')
    return tuple(li)


def physics_arm(robot: Robot, true_offsets=None, tool: float = 0.0,
                q0: Optional[Sequence[float]] = None, **kw) -> 'PhysicsArm':
    """Return the PhysicsArm of ``robot`` with its true offsets and tool (``Robot.true_arm``).

    ``q0`` defaults to its ``q_ini``; ``kw`` go to :class:`PhysicsArm`.
    """
    arm, theta = robot.true_arm(true_offsets, tool)
    return physics_arm_of(robot, arm, theta, robot.q_ini if q0 is None else q0, **kw)


def physics_arm_of(robot: Robot, arm: SerialArm, theta: Sequence[float],
                   q0: Sequence[float], **kw) -> 'PhysicsArm':
    """Return the PhysicsArm of the chain ``arm`` with ``theta``, described by ``robot``.

    Joint names, velocity, torque and position limits and link masses come from the
    description (as the ``physics_plant`` node takes them); ``kw`` go to :class:`PhysicsArm`.
    """
    kw.setdefault('velocity_limits', robot.qdot_max)
    kw.setdefault('effort_max', robot.effort_max)
    kw.setdefault('inertials', link_inertials_of(robot))
    kw.setdefault('q_min', robot.q_min)
    kw.setdefault('q_max', robot.q_max)
    kw.setdefault('joint_names', robot.joint_names)
    kw.setdefault('name', robot.name)
    return PhysicsArm(arm, theta, q0, **kw)
