"""The compiled robot: a chain of elementary steps, the law's SerialArm, and its structure.

Shared by the two description formats (core/robots.py: DH YAML and loading; core/urdf.py:
URDF).  A description becomes a list of steps, base to tip, in the moving frame:

* ``('rotate', axis, cos, sin)``: a fixed rotation about a frame axis;
* ``('translate', axis, value, offset)``: a translation by a signed offset, named;
* ``('joint', axis, index, q_offset)``: revolute joint ``index`` about a frame axis;

and ``compile_steps`` turns it into a ``Robot``: every named translation is an offset;
offsets whose Phi columns are the same function of q are merged into one parameter (the
tool joins the one along the tip z axis); then ``find_structure`` reports parameters with
an identically zero regressor column (unobservable: held at nominal) and joints with an
identically zero position-Jacobian column (never commanded).
"""

from dataclasses import dataclass, field, replace
import math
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
    held         : parameters the description declares known (``hold``): not adapted
    """

    unobservable: Tuple[str, ...] = ()
    merged: Tuple[Tuple[str, Tuple[str, ...]], ...] = ()
    uncommanded: Tuple[str, ...] = ()
    uncommanded_index: Tuple[int, ...] = ()
    held: Tuple[str, ...] = ()

    def describe(self) -> str:
        """One line for logs and diagnostics."""
        parts = []
        if self.unobservable:
            parts.append('unobservable (held at nominal): ' + ', '.join(self.unobservable))
        if self.merged:
            parts.append('merged: ' + ', '.join(f'{p} = {" + ".join(o)}'
                                                for p, o in self.merged))
        if self.held:
            parts.append('held at nominal as declared: ' + ', '.join(self.held))
        if self.uncommanded:
            parts.append('never commanded (no effect on the tip position): '
                         + ', '.join(self.uncommanded))
        return '; '.join(parts) if parts else 'every parameter observable, every joint moves ' \
            'the tip'

    def as_dict(self) -> Dict[str, object]:
        """Return the same as data (for /diagnostics key/values and JSON)."""
        return {'unobservable': list(self.unobservable),
                'merged': {p: list(o) for p, o in self.merged},
                'uncommanded': list(self.uncommanded), 'held': list(self.held)}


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
        held = self.structure.unobservable + self.structure.held
        return {'held_params': tuple(sorted(self.param_names.index(p) for p in held)),
                'idle_joints': self.structure.uncommanded_index}

    def offsets(self, values: Union[Mapping[str, float], Sequence[float]]) -> Dict[str, float]:
        """Return {offset name: signed value} from a mapping by name or a sequence in order."""
        names = self.offset_names
        if isinstance(values, Mapping):
            if TOOL in values:
                raise RobotError(f'the tool is not an offset of {self.name}: pass it as tool=')
            unknown = sorted(set(values) - set(names))
            if unknown:
                raise RobotError(f'unknown offsets {unknown} for {self.name}; known: '
                                 f'{", ".join(names)}')
            out = dict(zip(names, self.offset_nominal))
            out.update({k: float(v) for k, v in values.items()})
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
            signed = sum(sign * values[o] for o, sign in members)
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

    def joint_frames(self, q, true_offsets=None, tool: float = 0.0):
        """Return ([(joint name, anchor, axis), ...], tip 4 x 4): the chain in the base frame.

        anchor: a point (m) on joint j's axis (the origin of the frame it turns in), axis:
        its unit rotation axis, both in the base frame at q with the given offsets (default
        nominal) and tool; for building another engine's model of the same arm (a MuJoCo
        plant) and for drawing.
        """
        values = self.offsets(self.offset_nominal if true_offsets is None else true_offsets)
        values[TOOL] = float(tool)
        joints, T = [], np.eye(4)
        for st in self._steps:
            if st[0] == 'joint':
                joints.append((self.joint_names[st[2]], T[:3, 3].copy(),
                               T[:3, st[1]].copy()))
            T = _steps_frame((st,), q, values, T)
        T[:3, 3] += T[:3, 2] * values[TOOL]
        return joints, T

    def tip_frame(self, q, true_offsets=None, tool: float = 0.0) -> np.ndarray:
        """4 x 4 homogeneous transform of the tip frame at q (for URDF/MuJoCo checks)."""
        values = self.offsets(self.offset_nominal if true_offsets is None else true_offsets)
        values[TOOL] = float(tool)
        return _steps_frame(self._steps, q, values)


def chain_points(arm: SerialArm, q: Sequence[float], a: Sequence[float]) -> List[tuple]:
    """Return the base, each joint's frame origin and the tip (m coordinates): to draw the arm.

    For a planar arm this is ``PlanarArm.joint_positions``; the last point is fk(q, a).
    """
    R, p, out = np.eye(3), np.zeros(3), [np.zeros(3)]
    for op, axis, u, v in arm.chain:
        axis = int(axis)
        if op == TRANSLATE:
            p = p + R[:, axis] * v * a[int(u)]
        elif op == ROTATE:
            R = R @ _rotation(axis, u, v)
        else:
            if not np.array_equal(p, out[-1]):
                out.append(p.copy())
            angle = q[int(u)] + v
            R = R @ _rotation(axis, math.cos(angle), math.sin(angle))
    out.append(p)
    return [tuple(float(c) for c in pt[:arm.m]) for pt in out]


# ------------------------------------------------------------------------ compiling
def _rotation(axis: int, c: float, s: float) -> np.ndarray:
    R = np.eye(3)
    i, j = (axis + 1) % 3, (axis + 2) % 3
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def _steps_frame(steps, q, values, T=None) -> np.ndarray:
    """Product of the steps' 4 x 4 transforms (an independent evaluation of the chain).

    From ``T`` (default identity, modified in place); the tool of ``values`` is added only
    when ``T`` is not given (a whole chain).
    """
    whole = T is None
    T = np.eye(4) if whole else T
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
    if whole:
        T[:3, 3] += T[:3, 2] * values.get(TOOL, 0.0)  # the tool, along the tip z axis
    return T


def compile_steps(name: str, steps: List[Step], n: int, m: int, tool: bool,
                  joint_names: Sequence[str], hold: Sequence[str] = (), tip_axis: int = 2):
    """Compile steps to (SerialArm, names, nominal, members, structure), merging from Phi.

    1. Every named translation is a candidate parameter, in chain order.
    2. Their Phi columns (directions) are compared at random q; equal or opposite ones are
       one parameter (their signed sum), the tool joins the one along the tip z axis.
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
    # groups of (offset, +1 or -1): columns equal, or opposite (a length along -z of the same
    # axis); a zero column (a length along z of a task_dim 2 arm) is never merged
    groups: List[List[Tuple[int, float]]] = []

    def relation(col_a, col_b) -> float:
        if np.max(np.abs(col_a - col_b)) < STRUCTURE_TOL:
            return 1.0
        if np.max(np.abs(col_a + col_b)) < STRUCTURE_TOL:
            return -1.0
        return 0.0
    for p in range(len(offsets)):
        if np.max(np.abs(cols[:, :, p])) < STRUCTURE_TOL:
            groups.append([(p, 1.0)])
            continue
        for g in groups:
            sign = relation(cols[:, :, g[0][0]], cols[:, :, p])
            if sign:
                g.append((p, sign))
                break
        else:
            groups.append([(p, 1.0)])
    tool_group, tool_sign = None, 1.0
    if tool:
        for gi, g in enumerate(groups):
            sign = relation(cols[:, :, g[0][0]], tip_dirs)
            if sign and np.max(np.abs(tip_dirs)) >= STRUCTURE_TOL:
                tool_group, tool_sign = gi, sign
        if tool_group is None:
            raise RobotError(f'{name}: a tool along the tip z axis needs a nominally non-zero '
                             'length along that axis after the last joint to merge into '
                             '(none found); declare no tool (DH: tool: false; URDF: '
                             '<adaptive_tracker tool="false"/>)')
    # final chain: the first offset of a group carries the group's signed sum
    first = {g[0][0]: gi for gi, g in enumerate(groups)}
    members, values, pnames, chain, k = [], [], [], [], 0
    for gi, g in enumerate(groups):
        mem = [(offsets[p][0], sign) for p, sign in g]
        if gi == tool_group:
            mem.append((TOOL, tool_sign))
        names = [o for o, _ in mem]
        total = sum(sign * offsets[p][1] for p, sign in g)
        if total == 0.0:
            raise RobotError(f'{name}: the offsets {", ".join(names)} share one column and '
                             'add up to zero: their sum cannot be estimated as a length')
        members.append(tuple(mem))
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
    known = {o for o, _ in offsets}
    unknown = sorted(set(hold) - known)
    if unknown:
        raise RobotError(f'{name}: hold names unknown offsets {unknown}; offsets: '
                         f'{", ".join(o for o, _ in offsets)}')
    structure = find_structure(arm, nominal, pnames, members, joint_names)
    held = tuple(p for p, mem in zip(pnames, members)
                 if all(o in hold for o, _ in mem) and p not in structure.unobservable)
    structure = replace(structure, held=held)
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


