"""Helpers shared by the node tests (import as ``from rosutil import spin_until``)."""

import time


def spin_until(executor, predicate, timeout_s):
    """Spin `executor` until `predicate()` is true or `timeout_s` seconds pass; return it."""
    deadline = time.monotonic() + timeout_s
    while not predicate() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.01)
    return predicate()
