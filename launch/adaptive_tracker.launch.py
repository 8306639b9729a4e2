"""Start the kinematic plant and the adaptive tracking controller (needs a full ROS install).

Usage::

    ros2 launch adaptive_tracker adaptive_tracker.launch.py
    ros2 launch adaptive_tracker adaptive_tracker.launch.py params_file:=/path/to/params.yaml
    ros2 launch adaptive_tracker adaptive_tracker.launch.py autostart:=false

``autostart:=false`` starts the controller unconfigured, for a managed bring-up
(``ros2 lifecycle set /adaptive_tracker configure``, then ``activate``; README).
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue


def generate_launch_description():
    """Declare `params_file` and `autostart`; start the `plant` and `controller` executables."""
    default_params = os.path.join(
        get_package_share_directory('adaptive_tracker'), 'config', 'paper_setup.yaml')
    params_file = LaunchConfiguration('params_file')
    return LaunchDescription([
        DeclareLaunchArgument(
            'params_file',
            default_value=default_params,
            description='YAML parameter file for the plant and controller nodes'),
        DeclareLaunchArgument(
            'autostart', default_value='true',
            description='false: the controller starts unconfigured (managed bring-up)'),
        Node(
            package='adaptive_tracker',
            executable='plant',
            name='kinematic_plant',
            parameters=[params_file],
            output='screen'),
        Node(
            package='adaptive_tracker',
            executable='controller',
            name='adaptive_tracker',
            parameters=[params_file, {'autostart': ParameterValue(
                LaunchConfiguration('autostart'), value_type=bool)}],
            output='screen'),
    ])
