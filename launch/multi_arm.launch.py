r"""Start N arms: a kinematic plant and a controller in each of /arm1, /arm2, ... (issue 13.4).

Usage (a full ROS install: ros2launch and launch_ros)::

    ros2 launch adaptive_tracker multi_arm.launch.py arms:=4
    ros2 launch adaptive_tracker multi_arm.launch.py arms:=2 rate_hz:=250.0 \\
        params_file:=/path/to/params.yaml
    ros2 launch adaptive_tracker multi_arm.launch.py arms:=2 autostart:=false

Each arm is a loop of its own: relative topics (``/arm1/joint_states``, ...) and node names
(``/arm1/adaptive_tracker``, ``/arm1/kinematic_plant``). The node list and each node's
parameters come from :func:`adaptive_tracker.tools.multi_arm.arm_nodes`, a pure function
(tested in test/test_multi_arm.py): it reads the parameter file's plain ``adaptive_tracker:``
and ``kinematic_plant:`` sections (or ``/**:``) and hands every node its parameters as a
dict, which applies whatever the node's namespace; a file keyed by plain node names would
not reach a namespaced node. ``rate_hz`` (optional) sets every controller's rate;
``autostart:=false`` starts every controller unconfigured (a managed bring-up: configure
and activate each, e.g. ``ros2 lifecycle set /arm1/adaptive_tracker configure``).
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
import yaml

from adaptive_tracker.tools.multi_arm import arm_nodes, launch_flag


def _nodes(context):
    """Build the nodes once the arguments are known (arms is a number only at launch time)."""
    arms = LaunchConfiguration('arms').perform(context)
    params_file = LaunchConfiguration('params_file').perform(context)
    rate = LaunchConfiguration('rate_hz').perform(context)
    autostart = LaunchConfiguration('autostart').perform(context)
    with open(params_file) as f:
        data = yaml.safe_load(f)
    controller = {'rate_hz': float(rate)} if rate else {}
    if autostart:
        controller['autostart'] = launch_flag('autostart', autostart)
    overrides = {'adaptive_tracker': controller} if controller else {}
    return [Node(package='adaptive_tracker', executable=n.executable, name=n.name,
                 namespace=n.namespace, parameters=[n.parameters], output='screen')
            for n in arm_nodes(arms, data, overrides)]


def generate_launch_description():
    """Declare the arguments; start a plant and a controller per arm."""
    default_params = os.path.join(
        get_package_share_directory('adaptive_tracker'), 'config', 'paper_setup.yaml')
    return LaunchDescription([
        DeclareLaunchArgument('arms', default_value='2',
                              description='number of arms: namespaces /arm1 ... /armN'),
        DeclareLaunchArgument('params_file', default_value=default_params,
                              description='YAML parameter file for every plant and controller'),
        DeclareLaunchArgument('rate_hz', default_value='',
                              description="controllers' rate_hz (empty: the file's)"),
        DeclareLaunchArgument(
            'autostart', default_value='',
            description="false: every controller starts unconfigured (empty: the file's)"),
        OpaqueFunction(function=_nodes),
    ])
