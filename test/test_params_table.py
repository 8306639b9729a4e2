"""One table, three consumers: the nodes' declarations, config/*.yaml and README.md agree."""

from pathlib import Path
import subprocess
import sys

import pytest
from rcl_interfaces.msg import ParameterType
import yaml

from adaptive_tracker.core import params
from adaptive_tracker.core.paths import PAPER_PATHS

REPO = Path(__file__).resolve().parents[1]
FOREIGN = {'use_sim_time', 'start_type_description_service'}   # rclpy's own
CARDIOID = {'path': 'cardioid', 'path_center': tuple(PAPER_PATHS['cardioid']['center']),
            'path_size': PAPER_PATHS['cardioid']['size']}
TYPES = {'bool': ParameterType.PARAMETER_BOOL, 'integer': ParameterType.PARAMETER_INTEGER,
         'double': ParameterType.PARAMETER_DOUBLE, 'string': ParameterType.PARAMETER_STRING,
         'double[]': ParameterType.PARAMETER_DOUBLE_ARRAY,
         'string[]': ParameterType.PARAMETER_STRING_ARRAY}


def load(name):
    return yaml.safe_load((REPO / 'config' / name).read_text())


def same(value, default):
    if isinstance(default, tuple):
        return isinstance(value, list) and len(value) == len(default) and all(
            same(v, d) for v, d in zip(value, default))
    if isinstance(default, float) and not isinstance(value, bool):
        return isinstance(value, (int, float)) and float(value) == default
    return type(value) is type(default) and value == default


@pytest.mark.parametrize('name', ['paper_setup.yaml', 'paper_cardioid.yaml'])
def test_config_has_every_parameter_of_both_nodes_and_each_passes_the_table(name):
    data = load(name)
    assert set(data) == set(params.TABLES)
    for node, table in params.TABLES.items():
        values = data[node]['ros__parameters']
        assert list(values) == [s.name for s in table], node     # same names, table order
        for s in table:
            value = values[s.name]
            value = tuple(value) if isinstance(value, list) else value
            assert s.check(value) is None, (node, s.name, s.check(value))


def test_paper_setup_yaml_is_the_table_defaults():
    data = load('paper_setup.yaml')
    for node, table in params.TABLES.items():
        for s in table:
            assert same(data[node]['ros__parameters'][s.name], s.default), (node, s.name)


def test_paper_cardioid_yaml_differs_only_in_the_path():
    data = load('paper_cardioid.yaml')
    for node, table in params.TABLES.items():
        for s in table:
            want = CARDIOID.get(s.name, s.default) if node == 'adaptive_tracker' else s.default
            assert same(data[node]['ros__parameters'][s.name], want), (node, s.name)


@pytest.mark.parametrize('name', sorted(p.name for p in (REPO / 'config').glob('*.yaml')))
def test_both_plants_simulate_the_same_arm_from_every_config(name):
    """Issue 27 (3): each file runs with either plant, and the two sections cannot drift."""
    data = load(name)
    if 'kinematic_plant' not in data:
        pytest.skip(f'{name} has no plant section')
    assert 'physics_plant' in data, f'{name}: no physics_plant section'
    kin = data['kinematic_plant']['ros__parameters']
    phys = data['physics_plant']['ros__parameters']
    plant_keys = {s.name for s in params.PLANT_PARAMS}
    physics_only = {s.name for s in params.PHYSICS_PLANT_PARAMS} - plant_keys
    assert set(phys) - physics_only == set(kin), name     # the same plant keys, and values
    assert {k: phys[k] for k in kin} == kin, name


def _section(text, title):
    start = text.index(f'\n## {title}')
    end = text.find('\n## ', start + 1)
    return text[start:end if end >= 0 else len(text)]


def test_readme_parameter_tables_are_exactly_the_generated_ones():
    readme = (REPO / 'README.md').read_text()
    generated = subprocess.run([sys.executable, '-m', 'adaptive_tracker.core.params'], cwd=REPO,
                               capture_output=True, text=True, check=True).stdout
    for table in params.TABLES.values():
        assert params.markdown_table(table) in readme
    rows = [line for line in _section(readme, 'Parameters').splitlines() if line.startswith('|')]
    assert rows == [line for line in generated.splitlines() if line.startswith('|')]


def test_write_readme_restores_the_generated_tables(tmp_path):
    """``python -m adaptive_tracker.core.params --write-readme``: one command after a change."""
    readme = (REPO / 'README.md').read_text()
    copy = tmp_path / 'README.md'
    row = params.markdown_table(params.TABLES['physics_plant']).splitlines()[3]
    copy.write_text(readme.replace(row + '\n', '', 1).replace('| `seed` |', '| `seed0` |'))
    assert params.write_readme(copy)
    assert copy.read_text() == readme
    assert not params.write_readme(copy)


@pytest.mark.parametrize('node_name', sorted(params.TABLES))
def test_node_declares_exactly_the_table(ctx, tmp_path, node_name):
    from rclpy.parameter import Parameter

    from adaptive_tracker.core.signing import write_key
    from adaptive_tracker.nodes.command_gate_node import CommandGateNode
    from adaptive_tracker.nodes.controller import ControllerNode
    from adaptive_tracker.nodes.kinematic_plant import PlantNode
    from adaptive_tracker.nodes.physics_plant import PhysicsPlantNode
    from adaptive_tracker.tools.recorder import RecorderNode

    # the recorder's default output is the working directory: record into tmp_path instead;
    # the gate needs a key
    overrides = {'output': str(tmp_path)} if node_name == 'recorder' else {}
    if node_name == 'command_gate':
        write_key(tmp_path / 'gate.key')
        overrides = {'command_key_file': str(tmp_path / 'gate.key')}
    node = {'adaptive_tracker': ControllerNode, 'kinematic_plant': PlantNode,
            'physics_plant': PhysicsPlantNode, 'recorder': RecorderNode,
            'command_gate': CommandGateNode}[node_name](
        context=ctx, parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()])
    try:
        table = params.TABLES[node_name]
        declared = set(node.list_parameters([], 0).names) - FOREIGN
        assert declared == {s.name for s in table}
        for s in table:
            d = node.describe_parameter(s.name)
            assert d.type == TYPES[s.kind], s.name
            assert d.read_only == s.read_only, s.name
            assert d.description.startswith(s.description), s.name
            if s.unit:
                assert d.description.endswith(f'[{s.unit}]'), s.name
            if s.kind in ('double', 'double[]') and s.lo is not None:
                r, = d.floating_point_range
                assert (r.from_value, r.to_value) == (s.lo, s.hi), s.name
            if s.kind == 'integer' and s.lo is not None:
                r, = d.integer_range
                assert (r.from_value, r.to_value) == (s.lo, s.hi), s.name
            if s.choices:
                assert all(c in d.additional_constraints for c in s.choices)
            value = node.get_parameter(s.name).value
            want = overrides.get(s.name, s.default)
            assert same(list(value) if s.kind.endswith('[]') else value, want), s.name
    finally:
        node.destroy_node()


def _with_yaml(ctx, tmp_path, text, node_cls=None):
    from adaptive_tracker.nodes.controller import ControllerNode

    path = tmp_path / 'params.yaml'
    path.write_text(text)
    return (node_cls or ControllerNode)(context=ctx,
                                        cli_args=['--ros-args', '--params-file', str(path)])


def test_yaml_integers_are_accepted_for_doubles(ctx, tmp_path):
    node = _with_yaml(ctx, tmp_path, 'adaptive_tracker:\n  ros__parameters:\n'
                      '    k1: 20\n    max_joint_velocity: 3\n    path_center: [1, 0]\n')
    try:
        for name, want in (('k1', 20.0), ('max_joint_velocity', 3.0)):
            p = node.get_parameter(name)
            assert p.type_.value == ParameterType.PARAMETER_DOUBLE and p.value == want
        assert list(node.get_parameter('path_center').value) == [1.0, 0.0]
        assert node.law.config.k1 == 20.0 and node.law.path.center == (1.0, 0.0)
    finally:
        node.destroy_node()


@pytest.mark.parametrize('line, names', [
    ('k_1: 5.0', 'k_1'),                 # misspelt: refused, not silently ignored
    ('k1: -3.0', 'k1'),
    ('path: square', 'path'),
    ('a_nominal: [0.25, 0.25, 0.12]', 'a_nominal'),
    ('k3: 1000000.0', 'k3'),             # in range, unstable at 500 Hz
])
def test_bad_yaml_fails_at_start_naming_the_parameter(ctx, tmp_path, line, names):
    from adaptive_tracker.nodes.support import ConfigError

    with pytest.raises(ConfigError, match=names):
        _with_yaml(ctx, tmp_path, f'adaptive_tracker:\n  ros__parameters:\n    {line}\n')


def test_bad_plant_yaml_fails_at_start(ctx, tmp_path):
    from adaptive_tracker.nodes.kinematic_plant import PlantNode
    from adaptive_tracker.nodes.support import ConfigError

    with pytest.raises(ConfigError, match='q0'):
        _with_yaml(ctx, tmp_path, 'kinematic_plant:\n  ros__parameters:\n    q0: [0.0, 0.0]\n',
                   PlantNode)


def test_parameter_overrides_still_reach_rclpy(ctx):
    """The one private-API workaround: an integer override of a double arrives as a double.

    If rclpy renames or drops ``Node._parameter_overrides``, parameter_overrides() raises and
    this test names the function to update; if the write stops taking effect, k1 arrives as
    the integer and the declaration refuses it.
    """
    from rclpy.parameter import Parameter

    from adaptive_tracker.nodes.controller import ControllerNode
    from adaptive_tracker.nodes.support import parameter_overrides

    node = ControllerNode(context=ctx, parameter_overrides=[Parameter('k1', value=40)])
    try:
        assert set(parameter_overrides(node)) >= {'k1'}
        value = node.get_parameter('k1').value
        assert value == 40.0 and isinstance(value, float)
    finally:
        node.destroy_node()

