"""The tool's orientation judged by a forward kinematics that is not the project's (issue 28).

The project's R(q) (core/orientation.py) comes from its chain kernels; the figures of
``simulate --task pose`` must not be judged by the code they judge.  This reads the robot's
shipped URDF (config/robots/<name>.urdf) with yourdfpy and multiplies its joints' origin
transforms and axis rotations (Rodrigues) from the base link to the tip link, the URDF's own
meaning; ``test/test_orientation.py`` checks the product against yourdfpy's own
``get_transform`` (its scene graph costs about 2 ms a call, the product 30 us).  The
lengths play no part in the orientation, so the nominal URDF serves the true arm (other
offsets, the unknown tool along the flange's z axis) as well.
"""

import math
from typing import Dict, List, Optional, Sequence

import numpy as np

from adaptive_tracker.core.robots import robots_dir


def _axis_rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    k = axis / np.linalg.norm(axis)
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * (K @ K)


class UrdfOrientation:
    """R(q) of the tip link in the base link, from a URDF through yourdfpy's parser."""

    def __init__(self, urdf_path, base_link: str, tip_link: str,
                 joint_names: Sequence[str]):
        import yourdfpy

        self.urdf = yourdfpy.URDF.load(str(urdf_path), load_meshes=False,
                                       build_scene_graph=True)
        self.base_link, self.tip_link = base_link, tip_link
        self.joint_names = tuple(joint_names)
        by_child = {j.child: j for j in self.urdf.robot.joints}
        chain, link = [], tip_link
        while link != base_link:
            j = by_child[link]            # KeyError: the tip is not below the base
            chain.append(j)
            link = j.parent
        self.chain = chain[::-1]
        index = {name: i for i, name in enumerate(self.joint_names)}
        self._steps = []                  # (origin rotation, axis or None, joint index)
        for j in self.chain:
            origin = np.eye(4) if j.origin is None else np.asarray(j.origin, dtype=float)
            if j.type in ('revolute', 'continuous'):
                self._steps.append((origin[:3, :3], np.asarray(j.axis, dtype=float),
                                    index[j.name]))
            elif j.type == 'fixed':
                self._steps.append((origin[:3, :3], None, -1))
            else:
                raise ValueError(f'joint {j.name}: type {j.type} is not revolute or fixed')

    @classmethod
    def of_robot(cls, robot) -> Optional['UrdfOrientation']:
        """Return the checker of a shipped robot (its config/robots URDF), or None if none."""
        path = robots_dir() / f'{robot.name}.urdf'
        if not path.is_file():
            return None
        return cls(path, robot.base_link, robot.tip_link, robot.joint_names)

    def rotation(self, q: Sequence[float]) -> np.ndarray:
        """Return the tip link's rotation in the base link at joint angles q."""
        R = np.eye(3)
        for rot, axis, i in self._steps:
            R = R @ rot
            if axis is not None:
                R = R @ _axis_rotation(axis, float(q[i]))
        return R

    def reference_rotation(self, q: Sequence[float]) -> np.ndarray:
        """Return the same rotation from yourdfpy's scene graph (slow: the check of the above)."""
        self.urdf.update_cfg(dict(zip(self.joint_names, (float(v) for v in q))))
        return np.asarray(self.urdf.get_transform(self.tip_link, self.base_link))[:3, :3]


def _angle(A: np.ndarray, B: np.ndarray) -> float:
    """Return the angle of A B^T (rad), from the quaternion's vector part (exact near 0)."""
    E = A @ B.T
    v = 0.5 * np.array([E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1]])
    c = 0.5 * (np.trace(E) - 1.0)
    return math.atan2(float(np.linalg.norm(v)), float(c))


def _matrix(xyzw: Sequence[float]) -> np.ndarray:
    x, y, z, w = xyzw
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def orientation_metrics(checker: Optional[UrdfOrientation], q: List[Sequence[float]],
                        s: List[float], q_d: List[Sequence[float]], period: float,
                        periods: int) -> Dict[str, Optional[float]]:
    """Return the JSON keys of the tool's orientation for one run.

    ``max_tool_rotation_from_start_deg``: the largest angle between the tool's orientation
    and its orientation at the first tick (the issue's 22.1 / 17.1 deg with task position);
    with task pose (``q_d``, the law's R_d as quaternions, non-empty):
    ``max_orientation_error_mrad`` once the path time passed T,
    ``max_orientation_error_last_period_mrad`` in the last period and
    ``peak_orientation_error_mrad`` over the whole run, of the angle between the tool's
    orientation and R_d of the same tick.  All from ``checker``'s FK of the joint angles;
    None without a URDF.
    """
    out = {'max_tool_rotation_from_start_deg': None, 'max_orientation_error_mrad': None,
           'max_orientation_error_last_period_mrad': None,
           'peak_orientation_error_mrad': None}
    if checker is None or not q:
        return out
    Rs = [checker.rotation(v) for v in q]
    out['max_tool_rotation_from_start_deg'] = math.degrees(max(_angle(R, Rs[0]) for R in Rs))
    if not q_d or not q_d[0]:
        return out
    err = [_angle(R, _matrix(d)) for R, d in zip(Rs, q_d)]
    after = [v for v, si in zip(err, s) if si >= period - 1e-9]
    last = [v for v, si in zip(err, s) if si >= (periods - 1) * period - 1e-9]
    out['max_orientation_error_mrad'] = 1e3 * max(after) if after else None
    out['max_orientation_error_last_period_mrad'] = 1e3 * max(last) if last else None
    out['peak_orientation_error_mrad'] = 1e3 * max(err)
    return out
