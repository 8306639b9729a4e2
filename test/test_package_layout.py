"""Packaging checks: colcon install layout, package.xml dependencies, launch file, core purity."""

import ast
import os
from pathlib import Path
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET

import pytest

REPO = Path(__file__).resolve().parents[1]
PKG = 'adaptive_tracker'
EXECUTABLES = ('simulate', 'controller', 'plant', 'demo')
CORE_MODULES = ('kinematics', 'paths', 'law', 'filters', 'simulate', 'params', 'continuous',
                'reference', 'batch', 'plots')
# Python import name -> rosdep key, for non-ROS imports (ROS packages are their own key).
ROSDEP_KEYS = {
    'numpy': 'python3-numpy',
    'yaml': 'python3-yaml',
    'matplotlib': 'python3-matplotlib',
    'scipy': 'python3-scipy',
}


def _setup_kwargs():
    """Return the literal keyword arguments of the setup(...) call in setup.py."""
    tree = ast.parse((REPO / 'setup.py').read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and getattr(node.func, 'id', None) == 'setup':
            out = {}
            for kw in node.keywords:
                try:
                    out[kw.arg] = ast.literal_eval(kw.value)
                except ValueError:
                    out[kw.arg] = None  # not a literal (e.g. find_packages(), glob())
            return out
    raise AssertionError('setup.py has no setup(...) call')


def _console_scripts():
    scripts = _setup_kwargs()['entry_points']['console_scripts']
    return {line.split('=')[0].strip(): line.split('=')[1].strip() for line in scripts}


def _package_xml():
    return ET.parse(REPO / 'package.xml').getroot()


def _imported_top_level(path):
    """Top-level names of the absolute imports in one Python file."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name.split('.')[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split('.')[0])
    return names


@pytest.fixture(scope='module')
def install_dir(tmp_path_factory):
    """colcon-build the package from the repo into a temporary build/install/log base."""
    colcon = shutil.which('colcon') or str(Path(sys.executable).with_name('colcon'))
    base = tmp_path_factory.mktemp('colcon')
    cmd = [colcon, '--log-base', str(base / 'log'), 'build',
           '--base-paths', str(REPO), '--packages-select', PKG,
           '--build-base', str(base / 'build'), '--install-base', str(base / 'install')]
    proc = subprocess.run(cmd, cwd=base, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f'colcon build failed:\n{proc.stdout}\n{proc.stderr}'
    return base / 'install'


def test_executables_installed_where_ros2_run_finds_them(install_dir):
    lib = install_dir / PKG / 'lib' / PKG
    for name in EXECUTABLES:
        exe = lib / name
        assert exe.is_file(), f'{exe} missing'
        assert os.access(exe, os.X_OK), f'{exe} not executable'


def test_ament_index_marker_and_package_xml_installed(install_dir):
    share = install_dir / PKG / 'share'
    assert (share / 'ament_index' / 'resource_index' / 'packages' / PKG).is_file()
    assert (share / PKG / 'package.xml').is_file()


def test_config_and_launch_files_installed(install_dir):
    share = install_dir / PKG / 'share' / PKG
    for src in sorted((REPO / 'config').glob('*.yaml')):
        assert (share / 'config' / src.name).is_file(), f'config/{src.name} not installed'
    launch_files = sorted((REPO / 'launch').glob('*.launch.py'))
    assert any(f.name == 'adaptive_tracker.launch.py' for f in launch_files)
    for src in launch_files:
        assert (share / 'launch' / src.name).is_file(), f'launch/{src.name} not installed'


def test_package_xml_format_3_and_matches_setup_py():
    root = _package_xml()
    assert root.get('format') == '3'
    assert root.findtext('name') == PKG
    kwargs = _setup_kwargs()
    assert root.findtext('version') == kwargs['version']
    assert root.findtext('license') == kwargs['license']
    assert root.find('export/build_type').text == 'ament_python'
    assert 'ament_python' in {e.text for e in root.findall('buildtool_depend')}


def test_package_xml_declares_every_runtime_import():
    exec_depends = {e.text for e in _package_xml().findall('exec_depend')}
    optional = {name for deps in _setup_kwargs()['extras_require'].values() for name in deps}
    sources = sorted((REPO / PKG).glob('*.py')) + sorted((REPO / 'launch').glob('*.py'))
    missing = {}
    for path in sources:
        for name in _imported_top_level(path):
            if name in sys.stdlib_module_names or name == PKG or name in optional:
                continue
            key = ROSDEP_KEYS.get(name, name)
            if key not in exec_depends:
                missing.setdefault(key, []).append(str(path.relative_to(REPO)))
    assert not missing, f'add <exec_depend> to package.xml for: {missing}'


def _launch_tree():
    path = REPO / 'launch' / 'adaptive_tracker.launch.py'
    source = path.read_text()
    compile(source, str(path), 'exec')
    return ast.parse(source, filename=str(path))


def test_launch_file_compiles_and_names_installed_executables():
    nodes = {}
    declared = set()
    for node in ast.walk(_launch_tree()):
        if not isinstance(node, ast.Call):
            continue
        func = getattr(node.func, 'id', getattr(node.func, 'attr', None))
        if func == 'Node':
            kw = {k.arg: k.value for k in node.keywords}
            assert ast.literal_eval(kw['package']) == PKG
            nodes[ast.literal_eval(kw['name'])] = ast.literal_eval(kw['executable'])
        elif func == 'DeclareLaunchArgument':
            declared.add(ast.literal_eval(node.args[0]))
    assert nodes == {'kinematic_plant': 'plant', 'adaptive_tracker': 'controller'}
    assert set(nodes.values()) <= set(_console_scripts())
    assert 'params_file' in declared


def test_launch_default_params_file_exists_in_config():
    strings = {n.value for n in ast.walk(_launch_tree())
               if isinstance(n, ast.Constant) and isinstance(n.value, str)}
    assert 'paper_setup.yaml' in strings
    assert (REPO / 'config' / 'paper_setup.yaml').is_file()


def test_core_modules_import_no_rclpy():
    modules = ', '.join(f'{PKG}.{m}' for m in CORE_MODULES)
    code = (f'import sys; import {modules}; '
            "bad = sorted(m for m in sys.modules if m.split('.')[0] == 'rclpy'); "
            "assert not bad, bad")
    proc = subprocess.run([sys.executable, '-c', code], cwd=REPO,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
