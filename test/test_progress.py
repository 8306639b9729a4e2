"""Progress of the long offline commands: on a terminal only."""

import io
import os
import pty
import subprocess
import sys

from adaptive_tracker.sim import simulate
from adaptive_tracker.sim.progress import Progress


def test_progress_counts_on_one_line_and_clears_it():
    out = io.StringIO()
    p = Progress(3, 'report', stream=out, enabled=True)
    p.step('circle at 100 Hz')
    p.step()
    assert out.getvalue() == '\rreport 1/3: circle at 100 Hz\rreport 2/3' + ' ' * 18
    p.close()
    assert out.getvalue().endswith('\r' + ' ' * 10 + '\r')
    quiet = io.StringIO()
    q = Progress(3, 'x', stream=quiet, enabled=False)
    q.step('a')
    q.fraction(0.5)
    q.close()
    assert quiet.getvalue() == ''


def test_report_announces_each_of_its_simulations(monkeypatch):
    metrics = {'max_e': 1e-3, 'max_e_after': 1e-4, 'rms_e': 1e-4, 'q_err_NT': [1e-3]}
    monkeypatch.setattr(simulate, 'run_case', lambda *a, **k: metrics)
    monkeypatch.setattr(simulate, 'simulate_euler_held', lambda law, end, rate: ([end], [(0, 0)]))
    out = io.StringIO()
    p = Progress(simulate.REPORT_CASES, 'report', stream=out, enabled=True)
    simulate.report(p)
    assert p.done == simulate.REPORT_CASES
    assert f'report {simulate.REPORT_CASES}/{simulate.REPORT_CASES}: cardioid, faults: all three' \
        in out.getvalue()


def _batch(stdout):
    return subprocess.Popen([sys.executable, '-m', 'adaptive_tracker.sim.batch', '--runs', '5',
                             '--periods', '0.2'], stdout=stdout, stderr=subprocess.PIPE)


def test_batch_shows_a_bar_on_a_terminal_and_nothing_in_a_pipe():
    proc = _batch(subprocess.PIPE)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0 and b'Monte-Carlo batch' in out and err == b''
    master, slave = pty.openpty()
    try:
        proc = _batch(slave)
        os.close(slave)
        _, err = proc.communicate(timeout=120)
    finally:
        os.close(master)
    assert proc.returncode == 0
    assert b'\rbatch of 5 runs: ' in err and b' %' in err
