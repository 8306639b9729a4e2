"""Robot descriptions (DH YAML or URDF) compiled to the law's chain, with their structure.

A serial arm's end-effector position is linear in its fixed offsets, x = Phi(q) theta
(core/kinematics.py), so the law (26a)-(26d) takes any chain of revolute joints.  This
module turns a description a user has into that chain and the facts around it:

* ``load_robot('panda')`` (a shipped name: ``planar4``, ``panda``, ``ur5``), a path to a DH
  YAML or URDF file, or ``load_robot(robot_description=xml, base_link=..., tip_link=...)``.
* Both descriptions compile to one intermediate list of elementary steps (a fixed rotation
  about a frame axis, a translation along one, a joint about one), then to a ``SerialArm``.
  Every nominally non-zero translation component is an offset; the optional tool is an
  unknown length along the tip frame's z axis with nominal 0.
* Structure is found from the model, never assumed per robot (``find_structure``):
  offsets whose Phi columns are the same function of q are merged into one parameter (the
  tool and the last d of a flange); a parameter whose regressor column Y_k is identically
  zero (a length along the fixed base z axis, d1) is unobservable and stays at its nominal
  value; a joint whose position-Jacobian column is identically zero (the last joint when
  only lengths along its axis follow it) is never commanded.

No ROS here (core/): the nodes pass ``robot`` / ``robot_description`` through.
"""

from dataclasses import dataclass, field
import math
import os
from pathlib import Path
import random
import re
from typing import Dict, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np

from adaptive_tracker.core.kinematics import (
    JOINT,
    ModelError,
    ROTATE,
    SerialArm,
    TRANSLATE,
)

SHIPPED = ('planar4', 'panda', 'ur5')
AXES = 'xyz'
# A column is zero, or two columns are equal, when they differ by less than this over
# random configurations (m or m/s, for unit-scale arms; rounding is ~1e-16).
STRUCTURE_TOL = 1e-9
STRUCTURE_SAMPLES = 6
TOOL = 'tool'


class RobotError(ValueError):
    """A robot description is not usable: the message names what is wrong and where."""


@dataclass(frozen=True)
class LinkInertial:
    """Mass properties of one link, as far as the description gives them.

    ``com`` (m, in the link frame) and ``inertia`` (ixx, ixy, ixz, iyy, iyz, izz in kg m^2,
    about the centre of mass) are None where the description has only the mass.
    """

    link: str
    mass: float
    com: Optional[Tuple[float, float, float]] = None
    inertia: Optional[Tuple[float, ...]] = None


@dataclass(frozen=True)
class Structure:
    """What the model shows about its parameters and joints (reported, never hidden).

    unobservable : parameter names whose regressor column Y_k is identically zero: the
                   law cannot learn them; they stay at their nominal values
    merged       : (parameter name, offsets it stands for): offsets with the same Phi
                   column, estimated as their sum (a tool along the flange z and the last d)
    uncommanded  : joint names with an identically zero position-Jacobian column: they do
                   not move the tip; the controller commands 0 for them
    """

    unobservable: Tuple[str, ...] = ()
    merged: Tuple[Tuple[str, Tuple[str, ...]], ...] = ()
    uncommanded: Tuple[str, ...] = ()
    uncommanded_index: Tuple[int, ...] = ()

    def describe(self) -> str:
        """One line for logs and diagnostics."""
        parts = []
        if self.unobservable:
            parts.append('unobservable (held at nominal): ' + ', '.join(self.unobservable))
        if self.merged:
            parts.append('merged: ' + ', '.join(f'{p} = {" + ".join(o)}'
                                                for p, o in self.merged))
        if self.uncommanded:
            parts.append('never commanded (no effect on the tip position): '
                         + ', '.join(self.uncommanded))
        return '; '.join(parts) if parts else 'every parameter observable, every joint moves ' \
            'the tip'

    def as_dict(self) -> Dict[str, object]:
        """Return the same as data (for /diagnostics key/values and JSON)."""
        return {'unobservable': list(self.unobservable),
                'merged': {p: list(o) for p, o in self.merged},
                'uncommanded': list(self.uncommanded)}


# ---------------------------------------------------------------- intermediate chain
# Steps, base to tip, in the moving frame:
#   ('rotate', axis, cos, sin)            a fixed rotation about a frame axis
#   ('translate', axis, value, offset)    a translation by a known-signed offset, named
#   ('joint', axis, index, q_offset)      revolute joint ``index`` about a frame axis
Step = Tuple


@dataclass(frozen=True)
class Robot:
    """A serial arm compiled for the law, with its limits, structure and mass properties.

    ``arm`` is the nominal SerialArm (m = 3; 2 for a planar arm); its parameters, in
    order, are ``param_names`` with magnitudes ``nominal`` (the law's a_nominal; the
    chain carries each sign).  ``offset_names`` are the description's offsets (before
    merging) with their signed nominal values ``offset_nominal``.
    """

    name: str
    arm: SerialArm
    joint_names: Tuple[str, ...]
    param_names: Tuple[str, ...]
    nominal: Tuple[float, ...]
    q_ini: Tuple[float, ...]
    qdot_max: Tuple[float, ...]
    q_min: Tuple[float, ...]
    q_max: Tuple[float, ...]
    effort_max: Optional[Tuple[float, ...]]
    structure: Structure
    link_inertials: Optional[Tuple[LinkInertial, ...]]
    offset_names: Tuple[str, ...]
    offset_nominal: Tuple[float, ...]
    tool: bool                       # an unknown tool along the tip z axis is modelled
    base_link: str = 'base_link'
    tip_link: str = 'tip'
    source: str = ''
    # param -> ((offset name, +1/-1 sign of the offset in the merged parameter), ...)
    _members: Tuple[Tuple[Tuple[str, float], ...], ...] = field(default=(), repr=False)
    _steps: Tuple[Step, ...] = field(default=(), repr=False)

    @property
    def n(self) -> int:
        """Movable joints."""
        return self.arm.n

    @property
    def m(self) -> int:
        """Task-space dimension."""
        return self.arm.m

    def law_kwargs(self) -> Dict[str, Tuple[int, ...]]:
        """AdaptiveLaw keywords for the structure: unobservable held, idle joints at 0."""
        return {'held_params': tuple(self.param_names.index(p)
                                     for p in self.structure.unobservable),
                'idle_joints': self.structure.uncommanded_index}

    def offsets(self, values: Union[Mapping[str, float], Sequence[float]]) -> Dict[str, float]:
        """Return {offset name: signed value} from a mapping by name or a sequence in order."""
        names = self.offset_names
        if isinstance(values, Mapping):
            unknown = sorted(set(values) - set(names) - {TOOL})
            if unknown:
                raise RobotError(f'unknown offsets {unknown} for {self.name}; known: '
                                 f'{", ".join(names)}')
            out = dict(zip(names, self.offset_nominal))
            out.update({k: float(v) for k, v in values.items() if k != TOOL})
        else:
            values = list(values)
            if len(values) != len(names):
                raise RobotError(f'{self.name} has {len(names)} offsets '
                                 f'({", ".join(names)}), got {len(values)} values')
            out = dict(zip(names, (float(v) for v in values)))
        for k, v in out.items():
            if not math.isfinite(v):
                raise RobotError(f'offset {k} must be finite, got {v}')
        return out

    def theta(self, true_offsets=None, tool: float = 0.0) -> Tuple[float, ...]:
        """Return the law's parameters for these offsets and tool (magnitudes, chain signs)."""
        values = self.offsets(self.offset_nominal if true_offsets is None else true_offsets)
        if not math.isfinite(tool):
            raise RobotError(f'tool must be finite, got {tool}')
        if tool and not self.tool:
            raise RobotError(f'{self.name} models no tool (tool: false in its description)')
        values[TOOL] = float(tool)
        theta = []
        for p, members in enumerate(self._members):
            signed = sum(values[o] for o, _ in members)
            # the chain's sign of this parameter is that of its nominal sum
            theta.append(signed * self._sign(p))
        return tuple(theta)

    def _sign(self, p: int) -> float:
        for row in self.arm.chain:
            if row[0] == TRANSLATE and int(row[2]) == p:
                return float(row[3])
        raise AssertionError(p)

    def true_arm(self, true_offsets=None,
                 tool: float = 0.0) -> Tuple[SerialArm, Tuple[float, ...]]:
        """Return the plant's truth: (SerialArm, theta_true) with x = Phi(q) theta_true.

        ``true_offsets``: the description's offsets (``offset_names``, signed as in the
        table) by name or in order, default nominal; ``tool``: the unknown extra length
        along the tip z axis, merged into the parameter that carries that axis.  The chain
        is the nominal one, so theta_true entries may be negative if a true offset has the
        other sign.
        """
        return self.arm, self.theta(true_offsets, tool)

    def fk(self, q, theta=None) -> Tuple[float, ...]:
        """Tip position at q with parameters theta (default nominal)."""
        return self.arm.fk(q, self.nominal if theta is None else theta)

    def tip_frame(self, q, true_offsets=None, tool: float = 0.0) -> np.ndarray:
        """4 x 4 homogeneous transform of the tip frame at q (for URDF/MuJoCo checks)."""
        values = self.offsets(self.offset_nominal if true_offsets is None else true_offsets)
        values[TOOL] = float(tool)
        return _steps_frame(self._steps, q, values)


# ------------------------------------------------------------------------ compiling
def _rotation(axis: int, c: float, s: float) -> np.ndarray:
    R = np.eye(3)
    i, j = (axis + 1) % 3, (axis + 2) % 3
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def _steps_frame(steps, q, values) -> np.ndarray:
    """Product of the steps' 4 x 4 transforms (an independent evaluation of the chain)."""
    T = np.eye(4)
    for st in steps:
        kind = st[0]
        if kind == 'rotate':
            T[:3, :3] = T[:3, :3] @ _rotation(st[1], st[2], st[3])
        elif kind == 'translate':
            v = values.get(st[3], st[2]) if st[3] is not None else st[2]
            T[:3, 3] += T[:3, st[1]] * v
        else:
            angle = q[st[2]] + st[3]
            T[:3, :3] = T[:3, :3] @ _rotation(st[1], math.cos(angle), math.sin(angle))
    T[:3, 3] += T[:3, 2] * values.get(TOOL, 0.0)      # the tool, along the tip z axis
    return T


def _compile(name: str, steps: List[Step], n: int, m: int, tool: bool,
             joint_names: Sequence[str], tip_axis: int = 2):
    """Compile steps to (SerialArm, names, nominal, members, structure), merging from Phi.

    1. Every named translation is a candidate parameter, in chain order.
    2. Their Phi columns (unsigned directions) are compared at random q; equal ones are one
       parameter (their signed sum), the tool joins the one along the tip frame's z axis.
    3. Y_k and J columns that vanish give the unobservable parameters and idle joints.
    """
    offsets = [(st[3], st[2]) for st in steps if st[0] == 'translate']
    if not offsets:
        raise RobotError(f'{name}: the chain has no non-zero length to estimate')
    # provisional arm: one parameter per offset, magnitude 1, so Phi columns are directions
    rng = random.Random(1)
    qs = [[rng.uniform(-math.pi, math.pi) for _ in range(n)] for _ in range(STRUCTURE_SAMPLES)]
    chain, k = [], 0
    for st in steps:
        if st[0] == 'translate':
            chain.append((TRANSLATE, st[1], k, 1.0))
            k += 1
        elif st[0] == 'rotate':
            chain.append((ROTATE, st[1], st[2], st[3]))
        else:
            chain.append((JOINT, st[1], st[2], st[3]))
    probe = _arm(name, chain, n, m, len(offsets))
    cols = np.array([np.array(probe.param_matrix(q)) for q in qs])   # samples x m x l
    tip_dirs = None
    if tool:
        tip_dirs = np.array([_steps_frame(steps, q, {})[:m, tip_axis] for q in qs])
    groups: List[List[int]] = []
    for p in range(len(offsets)):
        for g in groups:
            if np.max(np.abs(cols[:, :, g[0]] - cols[:, :, p])) < STRUCTURE_TOL:
                g.append(p)
                break
        else:
            groups.append([p])
    tool_group = None
    if tool:
        for gi, g in enumerate(groups):
            if np.max(np.abs(cols[:, :, g[0]] - tip_dirs)) < STRUCTURE_TOL:
                tool_group = gi
        if tool_group is None:
            raise RobotError(f'{name}: a tool along the tip z axis needs a nominally non-zero '
                             'length along that axis after the last joint to merge into '
                             '(none found); declare no tool (tool: false)')
    # final chain: the first offset of a group carries the group's signed sum
    first = {g[0]: gi for gi, g in enumerate(groups)}
    members, values, pnames, chain, k = [], [], [], [], 0
    for gi, g in enumerate(groups):
        names = [offsets[p][0] for p in g] + ([TOOL] if gi == tool_group else [])
        total = sum(offsets[p][1] for p in g)
        if total == 0.0:
            raise RobotError(f'{name}: the offsets {", ".join(names)} share one column and '
                             'add up to zero: their sum cannot be estimated as a length')
        members.append(tuple((o, 1.0) for o in names))
        values.append(total)
        pnames.append('+'.join(names))
    for st in steps:
        if st[0] == 'translate':
            if k in first:
                gi = first[k]
                chain.append((TRANSLATE, st[1], gi, math.copysign(1.0, values[gi])))
            k += 1
        elif st[0] == 'rotate':
            chain.append((ROTATE, st[1], st[2], st[3]))
        else:
            chain.append((JOINT, st[1], st[2], st[3]))
    arm = _arm(name, chain, n, m, len(groups))
    nominal = tuple(abs(v) for v in values)
    structure = find_structure(arm, nominal, pnames, members, joint_names)
    return arm, tuple(pnames), nominal, tuple(members), structure


def _arm(name, chain, n, m, l):  # noqa: E741
    try:
        return SerialArm(chain, n, m, l)
    except ModelError as err:
        raise RobotError(f'{name}: {err}') from None


def find_structure(arm: SerialArm, nominal: Sequence[float], param_names: Sequence[str],
                   members=(), joint_names: Sequence[str] = None) -> Structure:
    """Unobservable parameters and idle joints of ``arm``, from Y_k and J at random states."""
    rng = random.Random(2)
    y_max = np.zeros(arm.l)
    j_max = np.zeros(arm.n)
    for _ in range(STRUCTURE_SAMPLES):
        q = [rng.uniform(-math.pi, math.pi) for _ in range(arm.n)]
        qdot = [rng.uniform(-1.0, 1.0) for _ in range(arm.n)]
        y_max = np.maximum(y_max, np.max(np.abs(np.array(arm.regressor(q, qdot))), axis=0))
        j_max = np.maximum(j_max, np.max(np.abs(np.array(arm.jacobian(q, nominal))), axis=0))
    unobservable = tuple(param_names[p] for p in range(arm.l) if y_max[p] < STRUCTURE_TOL)
    idle = tuple(j for j in range(arm.n) if j_max[j] < STRUCTURE_TOL)
    names = joint_names or [f'joint{j + 1}' for j in range(arm.n)]
    merged = tuple((param_names[p], tuple(o for o, _ in mem))
                   for p, mem in enumerate(members) if len(mem) > 1)
    return Structure(unobservable, merged, tuple(names[j] for j in idle), idle)


# ------------------------------------------------------------------------ DH tables
DH_COLUMNS = ('a', 'd', 'alpha')


def dh_steps(rows: Sequence[Mapping[str, float]], convention: str,
             flange: float = 0.0) -> List[Step]:
    """Return the steps of a DH table, named as ``DHArm`` names them (d1, a1, ..., flange).

    standard (UR):   T_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i)
    modified (Craig, Franka): row i holds a_{i-1}, alpha_{i-1}:
                     T_i = Rx(alpha_{i-1}) Tx(a_{i-1}) Rz(theta_i) Tz(d_i)
    """
    steps: List[Step] = []

    def length(axis, value, label):
        if value != 0.0:
            steps.append(('translate', axis, float(value), label))

    def twist(angle):
        if angle != 0.0:
            steps.append(('rotate', 0, math.cos(angle), math.sin(angle)))

    for i, row in enumerate(rows):
        off = float(row.get('offset', 0.0))
        if convention == 'standard':
            length(2, row['d'], f'd{i + 1}')
            steps.append(('joint', 2, i, off))
            length(0, row['a'], f'a{i + 1}')
            twist(row['alpha'])
        else:
            twist(row['alpha'])
            length(0, row['a'], f'a{i}')
            steps.append(('joint', 2, i, off))
            length(2, row['d'], f'd{i + 1}')
    length(2, flange, 'flange')
    return steps


_PI = re.compile(r'^\s*(-?)\s*(\d+(?:\.\d*)?)?\s*\*?\s*pi\s*(?:/\s*(\d+(?:\.\d*)?))?\s*$')


def _number(where: str, value, positive=False) -> float:
    """Return a finite number; a string 'pi', '-pi/2', '3*pi/4' is read as such (DH angles)."""
    if isinstance(value, str):
        match = _PI.match(value)
        if not match:
            raise RobotError(f'{where} must be a number (or k*pi/n), got {value!r}')
        sign, k, div = match.groups()
        value = (-1.0 if sign else 1.0) * float(k or 1.0) * math.pi / float(div or 1.0)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise RobotError(f'{where} must be a number, got {value!r}')
    value = float(value)
    if not math.isfinite(value):
        raise RobotError(f'{where} must be finite, got {value}')
    if positive and value <= 0.0:
        raise RobotError(f'{where} must be > 0, got {value}')
    return value


def _vector(where: str, value, n: int, positive=False) -> Tuple[float, ...]:
    if not isinstance(value, (list, tuple)) or len(value) != n:
        raise RobotError(f'{where} must be a list of {n} numbers, got {value!r}')
    return tuple(_number(f'{where}[{i}]', v, positive) for i, v in enumerate(value))


def robot_from_dh(spec: Mapping, source: str = '') -> Robot:
    """Build a Robot from a parsed DH YAML mapping (config/robots/*.yaml; docs/robots.md)."""
    where = source or 'DH description'
    if not isinstance(spec, Mapping):
        raise RobotError(f'{where}: expected a mapping at the top level')
    known = {'name', 'convention', 'task_dim', 'joints', 'flange', 'tool', 'q_ini',
             'base_link', 'tip_link', 'base_mass', 'description'}
    unknown = sorted(set(spec) - known)
    if unknown:
        raise RobotError(f'{where}: unknown keys {unknown}; known: {", ".join(sorted(known))}')
    name = spec.get('name') or Path(source).stem or 'robot'
    convention = spec.get('convention', 'standard')
    if convention not in ('standard', 'modified', 'planar'):
        raise RobotError(f"{where}: convention must be 'standard', 'modified' or 'planar', "
                         f'got {convention!r}')
    joints = spec.get('joints')
    if not isinstance(joints, list) or not joints:
        raise RobotError(f'{where}: joints must be a non-empty list of DH rows')
    n = len(joints)
    rows, names, vel, lo, hi, eff, masses = [], [], [], [], [], [], []
    columns = ('a',) if convention == 'planar' else DH_COLUMNS
    for i, row in enumerate(joints):
        at = f'{where}: joints[{i}]'
        if not isinstance(row, Mapping):
            raise RobotError(f'{at} must be a mapping with {", ".join(columns)}')
        missing = [c for c in columns if c not in row]
        if missing:
            raise RobotError(f'{at} ({row.get("name", "?")}) is missing the DH column(s) '
                             f'{", ".join(missing)}')
        extra = sorted(set(row) - set(columns) - {'name', 'offset', 'velocity', 'lower',
                                                  'upper', 'effort', 'mass', 'type'})
        if extra:
            raise RobotError(f'{at}: unknown keys {extra}')
        if row.get('type', 'revolute') not in ('revolute', 'continuous'):
            raise RobotError(f'{at}: unsupported joint type {row["type"]!r}: only revolute '
                             'joints fit x = Phi(q) theta (a prismatic joint adds a known '
                             'q-dependent term the law has no room for)')
        rows.append({c: _number(f'{at}.{c}', row.get(c, 0.0))
                     for c in ('a', 'd', 'alpha', 'offset')})
        names.append(str(row.get('name', f'joint{i + 1}')))
        vel.append(_number(f'{at}.velocity', row.get('velocity', 5.0), positive=True))
        lo.append(_number(f'{at}.lower', row.get('lower', -2 * math.pi)))
        hi.append(_number(f'{at}.upper', row.get('upper', 2 * math.pi)))
        if lo[-1] >= hi[-1]:
            raise RobotError(f'{at}: lower {lo[-1]} must be below upper {hi[-1]}')
        if 'effort' in row:
            eff.append(_number(f'{at}.effort', row['effort'], positive=True))
        if 'mass' in row:
            masses.append(_number(f'{at}.mass', row['mass'], positive=True))
    if len(set(names)) != n:
        raise RobotError(f'{where}: joint names must be distinct, got {names}')
    if eff and len(eff) != n:
        raise RobotError(f'{where}: effort must be given for every joint or none')
    if masses and len(masses) != n:
        raise RobotError(f'{where}: mass must be given for every joint (its child link) or '
                         'none')
    flange = _number(f'{where}: flange', spec.get('flange', 0.0))
    tool = spec.get('tool', convention != 'planar')
    if not isinstance(tool, bool):
        raise RobotError(f'{where}: tool must be true or false, got {tool!r}')
    q_ini = _vector(f'{where}: q_ini', spec.get('q_ini', [0.0] * n), n)
    if convention == 'planar':
        steps = []
        for i, r in enumerate(rows):
            steps.append(('joint', 2, i, r['offset']))
            if r['a'] != 0.0:
                steps.append(('translate', 0, r['a'], f'a{i + 1}'))
        m = 2
        if tool:
            raise RobotError(f'{where}: a planar arm has no tool along z (tool: false)')
    else:
        steps = dh_steps(rows, convention, flange)
        m = int(spec.get('task_dim', 3))
    arm, pnames, nominal, members, structure = _compile(name, steps, n, m, tool, names)
    offset_names = tuple(st[3] for st in steps if st[0] == 'translate')
    offset_nominal = tuple(st[2] for st in steps if st[0] == 'translate')
    base_link = str(spec.get('base_link', f'{name}_link0'))
    link_names = [f'{name}_link{i + 1}' for i in range(n)]     # link i: child of joint i
    inertials = None
    if masses:
        inertials = tuple(LinkInertial(ln, mk) for ln, mk in zip(link_names, masses))
        if 'base_mass' in spec:
            inertials = (LinkInertial(base_link, _number(f'{where}: base_mass',
                                                         spec['base_mass'], True)),
                         ) + inertials
    return Robot(name=name, arm=arm, joint_names=tuple(names), param_names=pnames,
                 nominal=nominal, q_ini=q_ini, qdot_max=tuple(vel), q_min=tuple(lo),
                 q_max=tuple(hi), effort_max=tuple(eff) if eff else None,
                 structure=structure, link_inertials=inertials, offset_names=offset_names,
                 offset_nominal=offset_nominal, tool=tool,
                 base_link=base_link,
                 tip_link=str(spec.get('tip_link', f'{name}_tip')), source=source,
                 _members=members, _steps=tuple(steps))


def _read_yaml(path: Path):
    import yaml
    try:
        return yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise RobotError(f'{path}: not valid YAML: {err}') from None


# --------------------------------------------------------------------------- loading
def robots_dir() -> Path:
    """Return the folder of the shipped descriptions (source tree or colcon share/)."""
    here = Path(__file__).resolve()
    candidates = [here.parents[2] / 'config' / 'robots']
    if len(here.parents) > 5:
        candidates.append(here.parents[5] / 'share' / 'adaptive_tracker' / 'config' / 'robots')
    for prefix in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        if prefix:
            candidates.append(Path(prefix) / 'share' / 'adaptive_tracker' / 'config' / 'robots')
    for c in candidates:
        if (c / 'planar4.yaml').is_file():
            return c
    raise RobotError('the shipped robot descriptions (config/robots/) were not found; '
                     f'looked in {", ".join(map(str, candidates))}')


def load_robot(spec: Optional[str] = None, *, robot_description: Optional[str] = None,
               base_link: Optional[str] = None, tip_link: Optional[str] = None) -> Robot:
    """Return the Robot of a shipped name, a DH YAML / URDF file, or URDF XML.

    ``spec``: 'planar4', 'panda', 'ur5', or a path ending in .yaml/.yml (DH) or .urdf
    (URDF).  ``robot_description``: URDF XML (as robot_state_publisher takes it); it wins
    over ``spec``.  ``base_link`` / ``tip_link`` name the URDF chain (defaults: the root
    link, and the single leaf below ``base_link``).  Raises RobotError naming the problem.
    """
    if robot_description:
        from adaptive_tracker.core import urdf
        return urdf.robot_from_urdf(robot_description, base_link, tip_link,
                                    source='robot_description')
    if spec is None or spec == '':
        spec = 'planar4'
    if not isinstance(spec, str):
        raise RobotError(f'robot must be a name or a path, got {spec!r}')
    if spec in SHIPPED:
        path = robots_dir() / f'{spec}.yaml'
    else:
        path = Path(spec)
        if not path.suffix:
            raise RobotError(f'unknown robot {spec!r}: a shipped name ({", ".join(SHIPPED)}) '
                             'or a path to a .yaml (DH) or .urdf file')
    if not path.is_file():
        raise RobotError(f'robot description {str(path)!r} not found')
    if path.suffix in ('.yaml', '.yml'):
        return robot_from_dh(_read_yaml(path), source=str(path))
    if path.suffix in ('.urdf', '.xml'):
        from adaptive_tracker.core import urdf
        return urdf.robot_from_urdf(path.read_text(), base_link, tip_link, source=str(path))
    raise RobotError(f'robot description {str(path)!r}: expected .yaml/.yml (DH) or .urdf')


def filtered_regressor_gram(robot: Robot, q_of_t, t_end: float, dt: float = 1e-3,
                            lam: float = 40.0, theta=None) -> np.ndarray:
    """Gram matrix int W^T W dt of the high-pass filtered Phi along q(t) (the law's W).

    W = Phi - Phi_low with Phi_low' = lam (Phi - Phi_low): the filtered-prediction term of
    Eq. (26d) excites exactly the directions this matrix spans.
    """
    arm = robot.arm
    low = np.array(arm.param_matrix(q_of_t(0.0)))
    G = np.zeros((arm.l, arm.l))
    a = math.exp(-lam * dt)
    for k in range(1, int(round(t_end / dt)) + 1):
        phi = np.array(arm.param_matrix(q_of_t(k * dt)))
        low = a * low + (1.0 - a) * phi
        W = phi - low
        G += W.T @ W * dt
    return G


__all__ = ['LinkInertial', 'Robot', 'RobotError', 'SHIPPED', 'Structure', 'find_structure',
           'load_robot', 'robot_from_dh', 'robots_dir', 'filtered_regressor_gram']
