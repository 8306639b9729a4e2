"""The kernels compiled at install time are found by numba wherever it looks (issue 27)."""

import os

import numba
from numba.core.caching import _CacheLocator
import pytest

from adaptive_tracker.core import kinematics
from adaptive_tracker.core.kinematics import seed_kernel_cache

FILES = ('law._tick-502.py311.nbi', 'law._tick-502.py311.1.nbc', 'law.depends')


@pytest.fixture
def install(tmp_path, monkeypatch):
    """A fake installed core/ with its __pycache__; numba's config and caches in tmp_path."""
    here = tmp_path / 'site-packages' / 'adaptive_tracker' / 'core'
    (here / '__pycache__').mkdir(parents=True)
    for f in FILES + ('law.cpython-311.pyc',):
        (here / '__pycache__' / f).write_text(f)
    monkeypatch.setattr(numba.config, 'CACHE_DIR', '')
    monkeypatch.setenv('XDG_CACHE_HOME', str(tmp_path / 'home-cache'))
    monkeypatch.setattr(kinematics.tempfile, 'tempdir', str(tmp_path / 'tmp'))
    (tmp_path / 'tmp').mkdir()
    return here


def _subpath(here):
    return _CacheLocator.get_suitable_cache_subpath(str(here / 'kinematics.py'))


def _copied(target):
    return sorted(os.listdir(target))


def test_a_writable_install_is_used_in_place(install):
    assert seed_kernel_cache(str(install)) is None


def test_a_read_only_install_seeds_the_users_cache(install, tmp_path):
    def writable(path):
        return not path.startswith(str(install)) and kinematics._writable(path)
    target = seed_kernel_cache(str(install), writable)
    assert target == str(tmp_path / 'home-cache' / 'numba' / _subpath(install))
    assert _copied(target) == sorted(FILES)              # the .pyc stays
    assert numba.config.CACHE_DIR == ''                  # numba finds it on its own


def test_read_only_install_and_no_writable_home_use_a_private_temporary_dir(install, tmp_path):
    def writable(path):
        return path.startswith(str(tmp_path / 'tmp')) and kinematics._writable(path)
    target = seed_kernel_cache(str(install), writable)
    base = tmp_path / 'tmp' / f'numba-cache-{os.getuid()}'
    assert target == str(base / _subpath(install)) and numba.config.CACHE_DIR == str(base)
    assert _copied(target) == sorted(FILES)
    assert not os.stat(base).st_mode & 0o077


def test_a_shared_temporary_dir_of_another_mode_is_not_used(install, tmp_path):
    base = tmp_path / 'tmp' / f'numba-cache-{os.getuid()}'
    base.mkdir(mode=0o777)
    base.chmod(0o777)                            # anyone could plant a cache (pickles) here

    def writable(path):
        return path.startswith(str(tmp_path / 'tmp')) and kinematics._writable(path)
    assert seed_kernel_cache(str(install), writable) is None
    assert numba.config.CACHE_DIR == ''


def test_numba_cache_dir_is_seeded_even_with_a_writable_install(install, tmp_path,
                                                                monkeypatch):
    monkeypatch.setattr(numba.config, 'CACHE_DIR', str(tmp_path / 'nc'))
    target = seed_kernel_cache(str(install))
    assert target == str(tmp_path / 'nc' / _subpath(install))
    assert _copied(target) == sorted(FILES)
    # a newer file in the target is kept; an older one is replaced
    newer = os.path.join(target, FILES[0])
    with open(newer, 'w') as f:
        f.write('newer')
    assert seed_kernel_cache(str(install)) == target
    assert open(newer).read() == 'newer'
    os.utime(newer, (0, 0))
    seed_kernel_cache(str(install))
    assert open(newer).read() == FILES[0]
