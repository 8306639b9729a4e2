"""ament_python packaging for adaptive_tracker (built with colcon)."""

from glob import glob

from setuptools import find_packages, setup

package_name = 'adaptive_tracker'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        # glob, so parameter files and launch files added later are installed too.
        ('share/' + package_name + '/config',
         sorted(glob('config/*.yaml') + glob('config/*.xml'))),   # xml: Fast DDS profiles
        # robot descriptions: DH YAML and the URDF generated from it (core/robots.py)
        ('share/' + package_name + '/config/robots', sorted(glob('config/robots/*'))),
        ('share/' + package_name + '/launch', sorted(glob('launch/*.launch.py'))),
    ],
    # mcap / mcap-ros2-support: the recorder and analyze; yourdfpy, lxml: URDF robot
    # descriptions (rosdep keys in package.xml)
    install_requires=['setuptools', 'numpy', 'numba', 'PyYAML', 'mcap', 'mcap-ros2-support',
                      'yourdfpy', 'lxml'],
    extras_require={'plot': ['matplotlib']},
    zip_safe=True,
    maintainer='adaptive_tracker developers',
    maintainer_email='dev@example.com',
    description='Task-space adaptive tracking control with a ROS-free core and rclpy nodes.',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'simulate = adaptive_tracker.sim.simulate:main',
            'controller = adaptive_tracker.nodes.controller:main',
            'plant = adaptive_tracker.nodes.kinematic_plant:main',
            'physics_plant = adaptive_tracker.nodes.physics_plant:main',
            'command_gate = adaptive_tracker.nodes.command_gate_node:main',
            'demo = adaptive_tracker.tools.demo:main',
            'recorder = adaptive_tracker.tools.recorder:main',
            'analyze = adaptive_tracker.tools.analyze:main',
        ],
    },
)
