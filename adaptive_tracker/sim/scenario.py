"""Issue 7's test scenario offline: a spatial arm with wrong offsets and an unknown tool.

The scenario is read from the same parameter file the live loop runs on
(``config/panda_circle.yaml``, ``panda_eight.yaml``, ``ur5_circle.yaml``, ``ur5_eight.yaml``):
the controller's section gives the robot, the path and the gains; the plant's gives the
truth (``true_offsets``, ``tool``), so there is one source of truth for both.  Every case
starts at the robot's q_ini, the path at the arm's true initial position x0
(``path_start: current``), smooth start on, three periods; the figures are those of
:func:`adaptive_tracker.sim.simulate.run_scenario` (the runners live next to the simulator's
loop, this module holds what they share with the live demo).  ``python -m
adaptive_tracker.sim.simulate --robot panda --path circle`` prints them.
"""

from dataclasses import dataclass
from pathlib import Path as FilePath
from typing import Dict, List, Optional, Sequence, Tuple

import yaml

from adaptive_tracker.core import params
from adaptive_tracker.core.joint_speeds import check_path_speeds, robot_law_options
from adaptive_tracker.core.kinematics import SerialArm
from adaptive_tracker.core.law import LawConfig
from adaptive_tracker.core.paths import path_from_params, PlanePath
from adaptive_tracker.core.robots import load_robot, Robot

REPO = FilePath(__file__).resolve().parents[2]
RATES = (100.0, 250.0, 500.0, 1000.0)
PATHS = {'circle': 'circle', 'eight': 'figure_eight', 'figure_eight': 'figure_eight'}
ROBOTS = ('panda', 'ur5')


class ScenarioError(ValueError):
    """A scenario file or case is not usable (missing file, a path the joints cannot follow)."""


def config_file(robot: str, path: str) -> FilePath:
    """Return config/<robot>_<circle|eight>.yaml of the source tree or the installed share."""
    short = 'eight' if PATHS.get(path, path) == 'figure_eight' else path
    name = f'{robot}_{short}.yaml'
    try:
        from ament_index_python.packages import get_package_share_directory
        installed = FilePath(get_package_share_directory('adaptive_tracker')) / 'config' / name
        if installed.is_file():
            return installed
    except (ImportError, LookupError, ValueError):
        pass
    return REPO / 'config' / name


def observable(robot: Robot, held: bool = False) -> List[int]:
    """Return the indices of the parameters the law can learn (``held``: those it cannot)."""
    return [i for i, name in enumerate(robot.param_names)
            if (name in robot.structure.unobservable) == held]


@dataclass
class Scenario:
    """One scenario file: the controller's and the plant's parameters and what they imply."""

    file: FilePath
    controller: Dict
    plant: Dict
    robot: Robot
    truth: Tuple[SerialArm, Tuple[float, ...]]

    @classmethod
    def load(cls, file) -> 'Scenario':
        """Read a scenario file; table defaults fill what it does not set."""
        file = FilePath(file)
        if not file.is_file():
            raise ScenarioError(f'scenario file {file} not found')
        data = yaml.safe_load(file.read_text())
        try:
            ctrl = dict(params.defaults(params.CONTROLLER_PARAMS),
                        **data['adaptive_tracker']['ros__parameters'])
            plant = dict(params.defaults(params.PLANT_PARAMS),
                         **data['kinematic_plant']['ros__parameters'])
        except (KeyError, TypeError):
            raise ScenarioError(f'{file}: needs adaptive_tracker and kinematic_plant sections '
                                'with ros__parameters') from None
        robot = load_robot(ctrl.get('robot'))
        plant_robot = load_robot(plant.get('robot'))
        if plant_robot.joint_names != robot.joint_names:
            raise ScenarioError(f'{file}: controller and plant joint names differ: '
                                f'{robot.joint_names} vs {plant_robot.joint_names}')
        truth = plant_robot.true_arm(plant.get('true_offsets') or None,
                                     float(plant.get('tool', 0.0)))
        return cls(file, ctrl, plant, robot, truth)

    def config(self, adaptation: bool = True) -> LawConfig:
        """Return the law's settings of the file, adaptation on or off."""
        cfg = LawConfig.from_params(self.controller)
        return LawConfig(**{**cfg.__dict__, 'adaptation': adaptation})

    def path(self) -> PlanePath:
        """Return the path of the file (anchored at the true x0 if it starts there)."""
        arm, theta = self.truth
        path = path_from_params(self.controller, self.robot.m)
        return path.anchor(arm.fk(self.robot.q_ini, theta))

    def law_options(self) -> Dict[str, object]:
        """Return the law's keywords for this robot: its structure and the tool's room."""
        return robot_law_options(self.robot, self.controller['tool_bound'])

    def speed_limits(self) -> List[float]:
        """Per joint: the robot's limit, or max_joint_velocity if that is lower."""
        vmax = self.controller['max_joint_velocity']
        return [min(v, vmax) for v in self.robot.qdot_max]

    def check_speeds(self, rate_hz: float) -> Optional[str]:
        """Return why the path needs more joint speed than the limits allow, or None."""
        r = self.robot
        return check_path_speeds(r.arm, r.nominal, path_from_params(self.controller, r.m),
                                 r.q_ini, self.config(), rate_hz, self.speed_limits(),
                                 r.joint_names, law_options=self.law_options()).refused


def format_scenario_table(rows: Sequence[Dict]) -> str:
    """Render run_scenario records as the scenario's table."""
    head = (f'{"robot":6} {"path":13} {"rate Hz":>7} {"adapt":>5} {"after T":>8} '
            f'{"last T":>8} {"peak":>8} {"|q(3T)-qi|":>10} {"theta err":>9} '
            f'{"max qdot/limit":>14}')
    lines = [head, '  (|e| in mm; joints in rad; theta err: norm over the observable '
             'parameters, m)']
    for r in rows:
        ratio = max(v / lim for v, lim in zip(r['peak_joint_speed_rad_s'],
                                              r['joint_speed_limit_rad_s']))
        lines.append(
            f'{r["robot"]:6} {r["path"]:13} {r["rate_hz"]:7g} '
            f'{"on" if r["adaptation"] else "off":>5} {r["max_e_after_T_mm"]:8.4f} '
            f'{r["max_e_last_period_mm"]:8.4f} {r["peak_e_mm"]:8.4f} '
            f'{r["q_return_rad"]:10.2e} {r["theta_err_observable_m"]:9.2e} {ratio:14.2f}')
    return '\n'.join(lines)


def markdown_table(rows: Sequence[Dict]) -> str:
    """Render ``simulate --robot ... --json`` records as the Markdown table of docs/results.md."""
    lines = ['| robot | path | rate Hz | adaptation | after T (mm) | last period (mm) | '
             'peak (mm) | ‖q(3T) − q_ini‖ (rad) | θ error, observable (m) | peak q̇ / limit |',
             '|---|---|---|---|---|---|---|---|---|---|']
    for r in rows:
        if 'max_e_after_T_mm' not in r:
            continue                                   # a --timing record
        ratio = max(v / lim for v, lim in zip(r['peak_joint_speed_rad_s'],
                                              r['joint_speed_limit_rad_s']))
        lines.append(
            f'| {r["robot"]} | {r["path"]} | {r["rate_hz"]:g} | '
            f'{"on" if r["adaptation"] else "off"} | {r["max_e_after_T_mm"]:.4f} | '
            f'{r["max_e_last_period_mm"]:.4f} | {r["peak_e_mm"]:.3f} | '
            f'{r["q_return_rad"]:.2e} | {r["theta_err_observable_m"]:.2e} | {ratio:.2f} |')
    return '\n'.join(lines)


def orientation_table(rows: Sequence[Dict]) -> str:
    """Render the tool's orientation of ``simulate --robot ... --json`` records (issue 28).

    The tool against R_d (task pose) or its turn from the start (task position), by the FK
    of sim/tool_orientation.py, with the position and the joints' return of each period.
    """
    lines = ['| robot | path | task | reference | adaptation | position after T / last '
             'period (mm) | orientation after T / last period / peak (mrad) | tool turn from '
             'start (deg) | ‖q(NT) − q_ini‖, N = 1, 2, 3 (rad) | (26c) |',
             '|---|---|---|---|---|---|---|---|---|---|']
    for r in rows:
        if 'max_e_after_T_mm' not in r:
            continue
        pose = r.get('task') == 'pose'
        orient = (f'{r["max_orientation_error_mrad"]:.2g} / '
                  f'{r["max_orientation_error_last_period_mrad"]:.2g} / '
                  f'{r["peak_orientation_error_mrad"]:.2g}'
                  if pose and r.get('max_orientation_error_mrad') is not None else '–')
        turn = r.get('max_tool_rotation_from_start_deg')
        lines.append(
            f'| {r["robot"]} | {r["path"]} | {r.get("task", "position")} | '
            f'{r.get("orientation_reference") or "–"} | '
            f'{"on" if r["adaptation"] else "off"} | {r["max_e_after_T_mm"]:.4f} / '
            f'{r["max_e_last_period_mm"]:.4f} | {orient} | '
            f'{"–" if turn is None else f"{turn:.2f}"} | '
            + ', '.join(f'{v:.2e}' for v in r['q_return_each_period_rad'])
            + f' | {"on" if r.get("repeatability_term", True) else "off"} |')
    return '\n'.join(lines)


if __name__ == '__main__':
    import json
    import sys

    # simulate --robot all --json | python -m adaptive_tracker.sim.scenario
    records = [json.loads(line) for line in sys.stdin if line.strip()]
    if '--orientation' in sys.argv[1:]:
        print(orientation_table(records))
    else:
        print(markdown_table(records))
