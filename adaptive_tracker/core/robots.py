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

import math
import os
from pathlib import Path
from typing import List, Mapping, Optional, Sequence

import numpy as np

from adaptive_tracker.core import urdf

# the compiled model, re-exported: these names are the module's API
from adaptive_tracker.core.robot_model import (  # noqa: F401
    _number,
    _vector,
    chain_points,
    compile_steps,
    find_structure,
    LinkInertial,
    Robot,
    RobotError,
    Step,
    Structure,
)

SHIPPED = ('planar4', 'panda', 'ur5')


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


def robot_from_dh(spec: Mapping, source: str = '') -> Robot:
    """Build a Robot from a parsed DH YAML mapping (config/robots/*.yaml; docs/robots.md)."""
    where = source or 'DH description'
    if not isinstance(spec, Mapping):
        raise RobotError(f'{where}: expected a mapping at the top level')
    known = {'name', 'convention', 'task_dim', 'joints', 'flange', 'tool', 'q_ini', 'hold',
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
    outside = [f'{names[i]} {q_ini[i]:.6g} not in [{lo[i]:g}, {hi[i]:g}]' for i in range(n)
               if not lo[i] <= q_ini[i] <= hi[i]]
    if outside:
        raise RobotError(f'{where}: q_ini outside the joint limits: {"; ".join(outside)}')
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
    hold = spec.get('hold', [])
    if not isinstance(hold, list) or not all(isinstance(h, str) for h in hold):
        raise RobotError(f'{where}: hold must be a list of offset names, got {hold!r}')
    arm, pnames, nominal, members, structure = compile_steps(name, steps, n, m, tool, names,
                                                             hold)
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


__all__ = ['chain_points', 'filtered_regressor_gram', 'find_structure', 'LinkInertial',
           'load_robot', 'Robot', 'robot_from_dh', 'RobotError', 'robots_dir', 'SHIPPED',
           'Structure']


def write_generated_urdfs() -> List[Path]:
    """Regenerate config/robots/<name>.urdf from the DH YAML of every shipped spatial arm."""
    out = []
    for name in ('panda', 'ur5'):
        path = robots_dir() / f'{name}.urdf'
        path.write_text(urdf.dh_to_urdf(load_robot(name)))
        out.append(path)
    return out


if __name__ == '__main__':
    for written in write_generated_urdfs():
        print(f'wrote {written}')
