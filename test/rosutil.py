"""Helpers shared by the node tests (import as ``from rosutil import spin_until``)."""

import time


def spin_until(executor, predicate, timeout_s):
    """Spin `executor` until `predicate()` is true or `timeout_s` seconds pass; return it."""
    deadline = time.monotonic() + timeout_s
    while not predicate() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.01)
    return predicate()


def install_differences(repo, prefix, pkg='adaptive_tracker'):
    """Return the tree's files (relative names) that the colcon install ``prefix`` lacks or
    holds otherwise: the package's sources, config/ (robots too), launch/, package.xml."""
    import sys

    site = prefix / 'lib' / f'python{sys.version_info[0]}.{sys.version_info[1]}' / \
        'site-packages' / pkg
    share = prefix / 'share' / pkg
    pairs = [(src, site / src.relative_to(repo / pkg)) for src in (repo / pkg).rglob('*.py')]
    pairs += [(src, share / 'config' / src.name) for src in (repo / 'config').glob('*.yaml')]
    pairs += [(src, share / 'config' / 'robots' / src.name)
              for src in (repo / 'config' / 'robots').glob('*')]
    pairs += [(src, share / 'launch' / src.name) for src in (repo / 'launch').glob('*.py')]
    pairs += [(repo / 'package.xml', share / 'package.xml')]
    return [str(src.relative_to(repo)) for src, dst in pairs
            if not dst.is_file() or dst.read_bytes() != src.read_bytes()]
