"""Packaging checks: colcon install layout, package.xml dependencies, launch file, core purity."""

import ast
import os
from pathlib import Path
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET

import pytest

from rosutil import install_differences

REPO = Path(__file__).resolve().parents[1]
PKG = 'adaptive_tracker'
EXECUTABLES = ('simulate', 'controller', 'plant', 'physics_plant', 'demo', 'recorder',
               'analyze')
#: Which layer may import which (docs: adaptive_tracker/__init__.py).
LAYERS = {
    'core': set(),
    'sim': {'core'},
    'nodes': {'core'},
    'tools': {'core', 'sim', 'nodes', 'tools'},
}
# Python import name -> rosdep key, for non-ROS imports (ROS packages are their own key).
ROSDEP_KEYS = {
    'numpy': 'python3-numpy',
    'numba': 'python3-numba',
    'yaml': 'python3-yaml',
    'matplotlib': 'python3-matplotlib',
    'scipy': 'python3-scipy',
    'mcap': 'mcap-ros2-support',            # rosdistro has no mcap key: this pulls it in
    'mcap_ros2': 'mcap-ros2-support',
    'mujoco': 'python3-mujoco-pip',
    'yourdfpy': 'python3-yourdfpy-pip',
    'lxml': 'python3-lxml',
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


def _modules():
    """Every module of the package, walked from the source tree: {dotted name: path}."""
    out = {}
    for path in sorted((REPO / PKG).rglob('*.py')):
        parts = path.relative_to(REPO).with_suffix('').parts
        if parts[-1] == '__init__':
            parts = parts[:-1]
        out['.'.join(parts)] = path
    return out


def _package_imports(path):
    """Dotted names of the package's modules imported by one file (lazy imports too)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.split('.')[0] == PKG)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module \
                and node.module.split('.')[0] == PKG:
            found.add(node.module)
            found.update(f'{node.module}.{a.name}' for a in node.names)
    modules = _modules()
    return {name for name in found if name in modules}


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
    """The colcon install of the repo: scripts/test's own, else a build into a temporary base.

    scripts/test runs scripts/bootstrap, whose colcon build (the same command but for the
    bases: build/, install/ of the repo) it names in ADAPTIVE_TRACKER_BOOTSTRAP_INSTALL; that
    install is checked when it still holds the tree's files (in a fresh clone, as CI runs,
    it is a first build like the one below). Any other run builds its own: 30 s alone, 100 s
    beside the other xdist worker, a second build of the same tree in CI.
    """
    built = os.environ.get('ADAPTIVE_TRACKER_BOOTSTRAP_INSTALL')
    if built and Path(built) == REPO / 'install' and \
            not install_differences(REPO, Path(built) / PKG, PKG):
        return Path(built)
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


def test_colcon_build_compiles_the_kernels_into_the_install(install_dir):
    """Issue 27 (4): a fresh install's first start loads the kernels, it does not compile.

    NUMBA_DEBUG_CACHE prints numba's cache traffic: every kernel the law runs is loaded from
    the installed cache and none is saved (compiled) by the first process that runs them.
    """
    site = next((install_dir / PKG / 'lib').glob('python3*/site-packages'))
    cache = sorted(p.name for p in (site / PKG / 'core' / '__pycache__').iterdir()
                   if p.suffix in ('.nbi', '.nbc', '.depends'))
    assert any(n.startswith('law._tick') for n in cache), cache
    log = (install_dir.parent / 'build' / PKG / 'install.log').read_text()
    assert all(n in log for n in cache)       # colcon's record: uninstalled with the rest
    env = {k: v for k, v in os.environ.items() if k not in ('NUMBA_CACHE_DIR', 'PYTHONPATH')}
    env.update(PYTHONPATH=str(site), NUMBA_DEBUG_CACHE='1')
    proc = subprocess.run([sys.executable, '-c', 'from adaptive_tracker.core.law import '
                           'compile_kernels; compile_kernels()'], cwd=install_dir, env=env,
                          capture_output=True, text=True, timeout=300)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[-3000:]
    assert str(site) in out and 'data loaded' in out, out[-3000:]
    assert 'data saved' not in out, [line for line in out.splitlines() if 'saved' in line]
    # and compile_kernels reaches every cached kernel of core/ (not inlined): one added
    # later and not run there would compile at a node's first start
    code = (
        'import importlib, pkgutil, sys\n'
        'import numba\n'
        'import adaptive_tracker.core as core\n'
        'for info in pkgutil.iter_modules(core.__path__):\n'
        '    mod = importlib.import_module("adaptive_tracker.core." + info.name)\n'
        '    for d in vars(mod).values():\n'
        '        if (isinstance(d, numba.core.registry.CPUDispatcher)\n'
        '                and d.__module__ == mod.__name__\n'
        '                and type(d._cache).__name__ != "NullCache"\n'
        '                and d.targetoptions.get("inline") != "always"):\n'
        '            f, v = d.py_func, sys.version_info\n'
        '            print(f"{info.name}.{f.__qualname__}-{f.__code__.co_firstlineno}"\n'
        '                  f".py{v[0]}{v[1]}.nbi")\n')
    kernels = subprocess.run([sys.executable, '-c', code], cwd=install_dir, env=env,
                             capture_output=True, text=True, timeout=300)
    assert kernels.returncode == 0, kernels.stderr[-3000:]
    expected = kernels.stdout.split()
    assert expected and set(expected) <= set(cache), sorted(set(expected) - set(cache))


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
    # ament_python is a build type, not a package (issue 27, 5): setup.py needs setuptools
    assert {e.text for e in root.findall('buildtool_depend')} == {'python3-setuptools'}


def test_package_xml_declares_every_runtime_import():
    exec_depends = {e.text for e in _package_xml().findall('exec_depend')}
    optional = {name for deps in _setup_kwargs()['extras_require'].values() for name in deps}
    sources = sorted(_modules().values()) + sorted((REPO / 'launch').glob('*.py'))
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


def test_every_module_belongs_to_a_layer():
    modules = _modules()
    assert len(modules) > 10, modules
    stray = [m for m in modules if m != PKG and m.split('.')[1] not in LAYERS]
    assert not stray, f'modules outside core/, sim/, nodes/, tools/: {stray}'


def test_layers_import_only_the_layers_below_them():
    bad = []
    for name, path in _modules().items():
        if name == PKG or name.count('.') < 2:
            continue
        layer = name.split('.')[1]
        for dep in _package_imports(path):
            dep_layer = dep.split('.')[1] if dep.count('.') else None
            if dep_layer is not None and dep_layer != layer and dep_layer not in LAYERS[layer]:
                bad.append(f'{name} imports {dep}')
    assert not bad, bad


def test_the_import_graph_has_no_cycle():
    graph = {name: _package_imports(path) - {name} for name, path in _modules().items()}
    done, stack = set(), []

    def visit(node):
        if node in stack:
            cycle = stack[stack.index(node):] + [node]
            raise AssertionError('import cycle: ' + ' -> '.join(cycle))
        if node in done:
            return
        stack.append(node)
        for dep in sorted(graph.get(node, ())):
            visit(dep)
        stack.pop()
        done.add(node)

    for name in sorted(graph):
        visit(name)


def test_the_cycle_check_finds_a_cycle(tmp_path, monkeypatch):
    """The two checks above are not vacuous: a planted cycle and a planted upward import fail."""
    pkg = tmp_path / PKG
    for sub in ('core', 'sim'):
        (pkg / sub).mkdir(parents=True)
        (pkg / sub / '__init__.py').write_text('')
    (pkg / '__init__.py').write_text('')
    (pkg / 'core' / 'a.py').write_text(f'from {PKG}.sim import b\n')
    (pkg / 'sim' / 'b.py').write_text(f'from {PKG}.core import a\n')
    monkeypatch.setattr(sys.modules[__name__], 'REPO', tmp_path)
    with pytest.raises(AssertionError, match='import cycle'):
        test_the_import_graph_has_no_cycle()
    with pytest.raises(AssertionError, match='core.a imports'):
        test_layers_import_only_the_layers_below_them()


def test_core_and_sim_import_no_rclpy():
    modules = ', '.join(name for name in _modules()
                        if name.split('.')[1:2] in (['core'], ['sim']))
    code = (f'import sys; import {modules}; '
            "bad = sorted(m for m in sys.modules if m.split('.')[0] == 'rclpy'); "
            "assert not bad, bad")
    proc = subprocess.run([sys.executable, '-c', code], cwd=REPO,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr


def _rosdep_dir():
    """Return rosdistro's rosdep data (shared/rosdep beside the checkout), or None.

    CI has the copy at ../shared relative to the repository; a worktree further down finds it
    in an ancestor's shared/. ADAPTIVE_TRACKER_ROSDEP_DIR overrides both.
    """
    env = os.environ.get('ADAPTIVE_TRACKER_ROSDEP_DIR')
    if env:
        return Path(env)
    for parent in REPO.parents:
        if (parent / 'shared' / 'rosdep' / 'python.yaml').is_file():
            return parent / 'shared' / 'rosdep'
    return None


INSTALLERS = {'apt', 'pip', 'source', 'homebrew', 'dnf', 'pacman', 'portage', 'nix', 'apk'}


def _ubuntu_rule(entry, release='noble'):
    """Return the rule a key gives Ubuntu ``release`` (what rosdep would install), or None."""
    rule = entry.get('ubuntu', entry.get('*')) if isinstance(entry, dict) else None
    if isinstance(rule, dict) and not INSTALLERS & set(rule):     # per-release rules
        rule = rule.get(release, rule.get('*'))
    if isinstance(rule, dict) and 'pip' in rule:
        rule = rule['pip'].get('packages') if isinstance(rule['pip'], dict) else rule['pip']
    elif isinstance(rule, dict) and 'apt' in rule:
        rule = rule['apt'].get('packages') if isinstance(rule['apt'], dict) else rule['apt']
    return rule or None


def test_every_dependency_resolves_against_rosdistro():
    """Issue 27 (5): `rosdep install --from-paths` must find each key of package.xml."""
    import yaml

    where = _rosdep_dir()
    if where is None:
        pytest.skip('no shared/rosdep (the rosdistro python.yaml, base.yaml, '
                    'jazzy-packages.txt) beside or above the checkout; set '
                    'ADAPTIVE_TRACKER_ROSDEP_DIR to check package.xml against it')
    keys = {}
    for name in ('python.yaml', 'base.yaml'):
        keys.update(yaml.safe_load((where / name).read_text()))
    released = set((where / 'jazzy-packages.txt').read_text().split())
    deps = [(el.tag, (el.text or '').strip()) for el in _package_xml()
            if el.tag.endswith('depend')]
    assert deps, 'package.xml has no dependencies?'
    unresolved = []
    for tag, key in deps:
        if key in released:
            continue
        if key not in keys:
            unresolved.append(f'{tag} {key}: no rosdep key and no released Jazzy package')
        elif _ubuntu_rule(keys[key]) is None:
            unresolved.append(f'{tag} {key}: no rule for Ubuntu noble')
    assert not unresolved, f'against {where}:\n' + '\n'.join(unresolved)
