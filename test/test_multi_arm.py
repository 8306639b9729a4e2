"""Many arms (issue 13.4): the launch file's node list, namespaced parameters, a short N = 2 run.

The ``launch`` package is not installable here, so the launch file is imported against
stand-ins of ``launch`` and ``launch_ros`` that record what it builds; the node list and
parameters themselves come from the pure :func:`adaptive_tracker.tools.multi_arm.arm_nodes`,
tested directly. The live run is two loops of two processes each, tracking two periods.
"""

import importlib.util
import os
from pathlib import Path
import sys
import types

import pytest
import yaml

from adaptive_tracker.core import params
from adaptive_tracker.tools import multi_arm

REPO = Path(__file__).resolve().parents[1]
PAPER = yaml.safe_load((REPO / 'config' / 'paper_setup.yaml').read_text())


def test_arm_nodes_give_every_arm_a_controller_and_plant_with_the_files_parameters():
    nodes = multi_arm.arm_nodes(4, PAPER, {'adaptive_tracker': {'rate_hz': 250.0}})
    assert [(n.namespace, n.executable, n.name) for n in nodes] == [
        (f'/arm{k}', exe, name) for k in range(1, 5)
        for exe, name in (('controller', 'adaptive_tracker'), ('plant', 'kinematic_plant'))]
    for n in nodes:
        table = params.TABLES[n.name]
        assert set(n.parameters) == {s.name for s in table}
        for s in table:
            v = n.parameters[s.name]
            assert s.check(tuple(v) if isinstance(v, list) else v) is None, s.name
        want = PAPER[n.name]['ros__parameters']
        if n.name == 'adaptive_tracker':
            assert n.parameters['rate_hz'] == 250.0
            want = {**want, 'rate_hz': 250.0}
        assert n.parameters == want


def test_wildcard_section_and_bad_arm_counts():
    data = {'/**': {'ros__parameters': {'rate_hz': 100.0, 'k1': 5.0}},
            'adaptive_tracker': {'ros__parameters': {'k1': 7.0}},
            'kinematic_plant': {'ros__parameters': {}}}
    assert multi_arm.node_parameters(data, 'adaptive_tracker') == {'rate_hz': 100.0, 'k1': 7.0}
    assert multi_arm.arm_namespaces('3') == ['/arm1', '/arm2', '/arm3']
    for bad in (0, -1, 65, 'x', '2.5', None):
        with pytest.raises(ValueError, match='arms'):
            multi_arm.arm_namespaces(bad)
    with pytest.raises(ValueError, match='no section for recorder'):
        multi_arm.node_parameters({}, 'recorder')


def test_namespaced_params_file_reaches_a_namespaced_controller(ctx, tmp_path):
    from adaptive_tracker.nodes.controller import ControllerNode

    f = multi_arm.namespaced_params_file(PAPER, '/arm2', tmp_path / 'arm2.yaml',
                                         {'adaptive_tracker': {'rate_hz': 250.0}})
    assert set(yaml.safe_load(f.read_text())) == {'/arm2/adaptive_tracker',
                                                 '/arm2/kinematic_plant'}
    node = ControllerNode(context=ctx, cli_args=['--ros-args', '-r', '__ns:=/arm2',
                                                 '--params-file', str(f)])
    try:
        assert node.get_fully_qualified_name() == '/arm2/adaptive_tracker'
        assert node.get_parameter('rate_hz').value == 250.0       # not the default 500
    finally:
        node.destroy_node()


def _stub_launch(monkeypatch):
    """Install stand-ins for launch, launch_ros and ament_index that record their arguments."""
    made = []

    class Recorded:
        def __init__(self, *args, **kwargs):
            self.args, self.kwargs = args, kwargs
            made.append(self)

    class LaunchDescription(Recorded):
        pass

    class DeclareLaunchArgument(Recorded):
        pass

    class OpaqueFunction(Recorded):
        pass

    class Node(Recorded):
        pass

    class ParameterValue(Recorded):
        pass

    class LaunchConfiguration:
        def __init__(self, name):
            self.name = name

        def perform(self, context):
            return context[self.name]

    mods = {
        'launch': types.ModuleType('launch'),
        'launch.actions': types.ModuleType('launch.actions'),
        'launch.substitutions': types.ModuleType('launch.substitutions'),
        'launch_ros': types.ModuleType('launch_ros'),
        'launch_ros.actions': types.ModuleType('launch_ros.actions'),
        'ament_index_python': types.ModuleType('ament_index_python'),
        'ament_index_python.packages': types.ModuleType('ament_index_python.packages'),
    }
    mods['launch'].LaunchDescription = LaunchDescription
    mods['launch.actions'].DeclareLaunchArgument = DeclareLaunchArgument
    mods['launch.actions'].OpaqueFunction = OpaqueFunction
    mods['launch.substitutions'].LaunchConfiguration = LaunchConfiguration
    mods['launch_ros.actions'].Node = Node
    descriptions = mods['launch_ros.parameter_descriptions'] = types.ModuleType(
        'launch_ros.parameter_descriptions')
    descriptions.ParameterValue = ParameterValue
    mods['ament_index_python.packages'].get_package_share_directory = lambda p: str(REPO)
    for name, mod in mods.items():
        monkeypatch.setitem(sys.modules, name, mod)
    return made, Node


def _launch_actions(name):
    """Return the actions of launch/``name``'s description and its arguments' defaults."""
    spec = importlib.util.spec_from_file_location(name.replace('.', '_'), REPO / 'launch' / name)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    actions = module.generate_launch_description().args[0]
    return actions, {a.args[0]: a.kwargs['default_value'] for a in actions
                     if type(a).__name__ == 'DeclareLaunchArgument'}


def test_launch_file_builds_the_arm_nodes(monkeypatch):
    made, node_cls = _stub_launch(monkeypatch)
    actions, declared = _launch_actions('multi_arm.launch.py')
    assert declared['arms'] == '2'
    assert declared['params_file'] == str(REPO / 'config' / 'paper_setup.yaml')
    opaque, = [a for a in actions if type(a).__name__ == 'OpaqueFunction']
    assert declared['autostart'] == ''                     # the file's (true)
    nodes = opaque.kwargs['function'](
        {'arms': '3', 'params_file': declared['params_file'], 'rate_hz': '250.0',
         'autostart': ''})
    assert all(isinstance(n, node_cls) for n in nodes)
    got = [(n.kwargs['namespace'], n.kwargs['executable'], n.kwargs['name']) for n in nodes]
    want = multi_arm.arm_nodes(3, PAPER, {'adaptive_tracker': {'rate_hz': 250.0}})
    assert got == [(n.namespace, n.executable, n.name) for n in want]
    assert [n.kwargs['parameters'] for n in nodes] == [[n.parameters] for n in want]
    assert all(n.kwargs['package'] == 'adaptive_tracker' for n in nodes)
    # autostart:=false (issue 27): every controller starts unconfigured, the plants as before
    nodes = opaque.kwargs['function'](
        {'arms': '2', 'params_file': declared['params_file'], 'rate_hz': '',
         'autostart': 'False'})
    for n in nodes:
        p, = n.kwargs['parameters']
        assert p.get('autostart', None) is (False if n.kwargs['name'] == 'adaptive_tracker'
                                            else None), n.kwargs
    with pytest.raises(ValueError, match='autostart'):
        opaque.kwargs['function']({'arms': '2', 'params_file': declared['params_file'],
                                   'rate_hz': '', 'autostart': 'no'})


def test_single_loop_launch_file_passes_autostart_to_the_controller(monkeypatch):
    made, node_cls = _stub_launch(monkeypatch)
    actions, declared = _launch_actions('adaptive_tracker.launch.py')
    assert declared['autostart'] == 'true'
    nodes = {n.kwargs['name']: n for n in actions if isinstance(n, node_cls)}
    _, extra = nodes['adaptive_tracker'].kwargs['parameters']
    value = extra['autostart']             # typed: 'false' becomes the bool the node declares
    assert value.args[0].name == 'autostart' and value.kwargs['value_type'] is bool
    assert len(nodes['kinematic_plant'].kwargs['parameters']) == 1


@pytest.mark.live     # node processes (no live fixture): in the serial pass, conftest.py
def test_two_arms_track_in_their_namespaces(tmp_path):
    """N = 2 at 250 Hz, two periods: each arm under 1 mm after T unless stopped by a stall."""
    domain = int(os.environ['ROS_DOMAIN_ID'])
    from adaptive_tracker.tools.demo import start_node

    r = multi_arm.run_arms(2, 250.0, 2, domain, tmp_path,
                           REPO / 'config' / 'paper_setup.yaml', start_node, deadline_s=120.0)
    print(multi_arm.format_result(r))
    assert r['completed'], r
    assert set(r['per_arm']) == {'/arm1', '/arm2'}
    for ns, a in r['per_arm'].items():
        assert a['samples_after'] > 0 and 'late' in a and 'stops' in a, (ns, a)
        # The paper's claim when the arm ran undisturbed. A stall of the loaded machine
        # over the 50 ms timeouts stops the arm and the law re-primes with a new smooth
        # start (counted as stops): then the error stays bounded, not small.
        bound = 1e-3 if a['stops'] == 0 else 30e-3
        assert a['max_e_after'] < bound, (ns, a)
    assert all(code == 0 for code in r['exit_codes'].values()), r['exit_codes']


@pytest.mark.parametrize('argv, message', [
    (['--arms', '0'], 'between 1 and 64'),
    (['--arms', '2', '--physics'], 'no --physics'),
    (['--arms', '2', '--periods', '1'], 'periods >= 2'),
])
def test_demo_refuses_bad_arms_arguments(argv, message, capsys):
    from adaptive_tracker.tools import demo

    with pytest.raises(SystemExit) as err:
        demo.main(argv)
    assert err.value.code == 2 and message in capsys.readouterr().err


def test_a_node_that_does_not_stop_leaves_its_stacks_in_its_log(tmp_path):
    """A node that does not exit on SIGINT (the one arm1 controller in a CI run that did not
    within 10 s) is killed, but first run_node's SIGUSR1 handler (faulthandler) writes every
    thread's stack into its log: the next such failure shows where it hung."""
    import signal
    import subprocess
    import time

    from adaptive_tracker.tools.demo import NodeProcess
    log = tmp_path / 'stuck.log'
    code = ('import faulthandler, signal, sys, time\n'
            'faulthandler.register(signal.SIGUSR1, all_threads=True)\n'
            'signal.signal(signal.SIGINT, signal.SIG_IGN)\n'
            'def stuck_in_shutdown():\n'
            '    print("up", flush=True)\n'
            '    time.sleep(60)\n'
            'stuck_in_shutdown()\n')
    with open(log, 'w') as out:
        popen = subprocess.Popen([sys.executable, '-c', code], stdout=out,
                                 stderr=subprocess.STDOUT, start_new_session=True)
    node = NodeProcess('stuck', popen, log)
    try:
        deadline = time.monotonic() + 30.0      # up, its handler set: a condition, polled
        while 'up' not in node.tail() and popen.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert node.stop(signal.SIGINT, 0.5)[0] is None       # ignores SIGINT: still up
    finally:
        node.kill()
    assert popen.poll() is not None
    assert 'in stuck_in_shutdown' in node.tail()
