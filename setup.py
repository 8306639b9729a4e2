"""ament_python packaging for adaptive_tracker (built with colcon)."""

from glob import glob
import os
import subprocess
import sys

from setuptools import find_packages, setup
from setuptools.command.develop import develop
from setuptools.command.install_lib import install_lib

package_name = 'adaptive_tracker'
#: numba's cache files (index, data) and core/kinematics' stamp, in __pycache__ beside the
#: sources (core/kinematics.KERNEL_CACHE_SUFFIXES)
KERNEL_CACHE = ('.nbi', '.nbc', '.depends')


def compile_kernels(tree):
    """Compile the law's numba kernels into ``tree``'s cache (issue 27, the first start).

    A node's first start would otherwise compile them (15-35 s) in every new install. Run
    in a child Python with ``tree`` first on the path: the cache is written where the nodes
    will look for it (__pycache__ beside the installed sources, or NUMBA_CACHE_DIR if the
    build environment sets it). ADAPTIVE_TRACKER_NO_KERNEL_CACHE=1 skips it. A failure
    (numba missing at build time) only warns: the first start then compiles.
    """
    if os.environ.get('ADAPTIVE_TRACKER_NO_KERNEL_CACHE'):
        print('adaptive_tracker: ADAPTIVE_TRACKER_NO_KERNEL_CACHE set: kernels not compiled')
        return
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join([tree] + [p for p in [env.get('PYTHONPATH')] if p])
    code = 'from adaptive_tracker.core.law import compile_kernels; compile_kernels()'
    print(f'adaptive_tracker: compiling the numba kernels into {tree}')
    proc = subprocess.run([sys.executable, '-c', code], env=env, cwd=tree)
    if proc.returncode != 0:
        print(f'adaptive_tracker: WARNING: compiling the kernels failed ({proc.returncode}); '
              'the first start of a node compiles them', file=sys.stderr)


class InstallLibWithKernels(install_lib):
    """install_lib, then the kernels compiled in the installed tree (``colcon build``)."""

    def run(self):  # noqa: D102
        super().run()
        if not self.dry_run:
            compile_kernels(os.path.abspath(self.install_dir))

    def get_outputs(self):  # noqa: D102
        # the cache files are the install's too: colcon's install.log, hence its uninstall
        out = list(super().get_outputs())
        top = os.path.join(self.install_dir, package_name)
        for root, _, files in os.walk(top):
            out += [os.path.join(root, f) for f in files if f.endswith(KERNEL_CACHE)]
        return out


class DevelopWithKernels(develop):
    """develop, then the kernels compiled in the tree it links (``--symlink-install``)."""

    def run(self):  # noqa: D102
        super().run()
        if not self.dry_run and not getattr(self, 'uninstall', False):
            compile_kernels(os.path.abspath(self.egg_path or os.curdir))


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
    cmdclass={'install_lib': InstallLibWithKernels, 'develop': DevelopWithKernels},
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
