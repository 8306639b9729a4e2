"""The gain study: its search, constraints, fronts and the parameter file it writes."""

from dataclasses import replace
import math

import numpy as np
import pytest
import yaml

from adaptive_tracker.core import params
from adaptive_tracker.core.law import LawConfig, stable_rate_range
from adaptive_tracker.sim import tune

TINY = tune.Scenario(paths=('circle',), rate_hz=250.0, draws=3, periods=2, min_rate_hz=100.0)


def test_lowest_stable_rate_is_where_the_laws_check_flips():
    cfg = LawConfig(k_max=100.0, k1=200.0, k3=2000.0)
    f = tune.lowest_stable_rate(cfg)
    assert 10.0 < f < 1e4
    assert stable_rate_range(cfg, f * 1.002) is None
    assert 'unstable' in stable_rate_range(cfg, f / 1.002)


def test_latin_hypercube_puts_one_point_in_every_stratum():
    n, d = 12, len(tune.SPACE)
    u = tune.latin_hypercube(n, d, np.random.default_rng(3))
    assert u.shape == (n, d) and (u >= 0).all() and (u < 1).all()
    for j in range(d):
        assert sorted(np.floor(u[:, j] * n).astype(int)) == list(range(n))


def test_gains_map_round_trips_within_the_space():
    z = np.linspace(0.0, 1.0, len(tune.SPACE))
    g = tune._gains(z)
    for name, lo, hi in tune.SPACE:
        assert lo - 1e-3 <= g[name] <= hi + 1e-3
    np.testing.assert_allclose(tune._point(g), z, atol=1e-4)


def test_candidates_that_break_a_constraint_say_which():
    nominals = TINY.nominals()
    base = dict(LawConfig().__dict__)
    gains = {k: base[k] for k in tune.NAMES}
    ok = tune.evaluate(gains, TINY, nominals)
    assert ok.feasible, ok.why
    assert 0 < ok.error < ok.peak_error and ok.peak_qdot < 5.0
    unstable = tune.evaluate({**gains, 'k_max': 300.0}, TINY, nominals)   # K_max h < 2 fails
    assert not unstable.feasible and 'unstable below' in unstable.why[0]
    slow = tune.Scenario(**{**TINY.__dict__, 'base': LawConfig(max_joint_velocity=0.5)})
    sat = tune.evaluate(gains, slow, nominals)
    assert not sat.feasible and any('saturate' in w for w in sat.why)
    jerky = tune.Scenario(**{**TINY.__dict__, 'max_accel': 1.0})
    assert any('command change' in w for w in tune.evaluate(gains, jerky, nominals).why)
    out = tune.evaluate({**gains, 'lam': -1.0}, TINY, nominals)
    assert not out.feasible and 'lam' in out.why[0]


def test_pareto_front_keeps_only_the_non_dominated():
    def c(err, qd, ok=True):
        return tune.Candidate({}, feasible=ok, error=err, peak_qdot=qd)
    cands = [c(1.0, 3.0), c(2.0, 1.0), c(1.5, 2.0), c(2.5, 2.5), c(0.1, 0.1, ok=False),
             c(1.2, 3.5)]
    front = tune.pareto(cands, lambda x: x.peak_qdot)
    assert [(x.error, x.peak_qdot) for x in front] == [(1.0, 3.0), (1.5, 2.0), (2.0, 1.0)]


def test_search_is_deterministic_and_starts_from_the_paper_gains():
    a = tune.search(TINY, 4)
    b = tune.search(TINY, 4)
    assert [x.gains for x in a.candidates] == [x.gains for x in b.candidates]
    assert [x.error for x in a.candidates] == [x.error for x in b.candidates]
    paper = LawConfig.paper()
    assert all(a.candidates[0].gains[k] == getattr(paper, k) for k in tune.NAMES)
    assert a.best is min((x for x in a.candidates if x.feasible), key=lambda x: x.error)
    with pytest.raises(tune.TuneError):
        tune.search(TINY, 1)


def test_ctrl_c_keeps_the_best_so_far():
    def stop(cand, k):
        if k == 3:
            raise KeyboardInterrupt
    study = tune.search(TINY, 10, stop)
    assert study.interrupted and len(study.candidates) == 3 and study.best is not None


def test_tuned_yaml_loads_and_every_value_passes_the_parameter_table():
    study = tune.search(TINY, 3)
    doc = yaml.safe_load(tune.to_yaml(study.best, TINY))
    values = doc['adaptive_tracker']['ros__parameters']
    assert set(values) == {*tune.NAMES, 'rate_hz'} and values['rate_hz'] == TINY.rate_hz
    for name, value in values.items():
        assert isinstance(value, float)
        assert params.spec(params.CONTROLLER_PARAMS, name).check(value) is None


def test_command_line_writes_the_recommendation(tmp_path, capsys):
    code = tune.main(['--path', 'circle', '--rate', '250', '--min-rate', '200', '--budget', '3',
                      '--draws', '2', '--periods', '2', '--out', str(tmp_path)])
    out = capsys.readouterr().out
    assert code == 0, out
    assert 'recommended' in out and 'Pareto front' in out
    assert out.count(' x 0.5 = ') == len(tune.NAMES) and 'what each gain trades' in out
    assert (tmp_path / 'tuned.yaml').is_file() and (tmp_path / 'candidates.csv').is_file()
    rows = (tmp_path / 'candidates.csv').read_text().splitlines()
    assert len(rows) == 4 and rows[0].startswith('k1,k2,k3')
    assert tune.main(['--robot', 'kuka']) == 2
    assert tune.main(['--robot', 'panda', '--path', 'cardioid']) == 2
    assert tune.main(['--path', 'spiral']) == 2
    assert math.isfinite(float(rows[1].split(',')[len(tune.NAMES)]))
    # at 100 Hz the paper gains bring the joints back only to 7e-3 rad: nothing qualifies
    code = tune.main(['--path', 'circle', '--rate', '250', '--min-rate', '100', '--budget', '2',
                      '--draws', '2', '--periods', '2', '--out', str(tmp_path / 'low')])
    out = capsys.readouterr().out
    assert code == 1 and 'breaks at 100 Hz: joint return' in out


def test_a_spatial_arm_is_judged_by_the_scenario_simulator():
    sc = tune.Scenario(paths=('circle',), robot='panda', rate_hz=250.0, draws=2, periods=2,
                       spread=0.05)
    factors = sc.nominals()
    assert factors.shape == (2, 8) and (factors[0] == 1.0).all()      # 7 offsets + the tool
    gains = {k: getattr(LawConfig.paper(), k) for k in tune.NAMES}
    c = tune.evaluate(gains, sc, factors)
    assert c.feasible, c.why
    assert 0 < c.error < 1e-3 and c.peak_qdot < 2.175
    fast = tune.evaluate({**gains, 'gamma': 100.0}, sc, factors)
    assert fast.error < c.error        # the scenario helper's finding: Gamma 100 adapts faster


def test_task_pose_judges_the_orientation_too():
    """tune --task pose (issue 28): every draw's orientation after T is a constraint."""
    gains = {k: getattr(LawConfig.paper(), k) for k in tune.NAMES}
    sc = tune.Scenario(paths=('circle',), robot='ur5', rate_hz=250.0, draws=2, periods=2,
                       spread=0.05, task='pose')
    c = tune.evaluate(gains, sc, sc.nominals())
    assert c.feasible, c.why
    assert 0.0 < c.orientation_error < 1e-3 and c.error < 0.35e-3
    strict = replace(sc, max_orientation_error=1e-15)
    bad = tune.evaluate(gains, strict, strict.nominals())
    assert not bad.feasible and any('orientation error' in w for w in bad.why)
    text = tune.to_yaml(c, sc)
    assert any(ln.startswith('    task: pose') for ln in text.splitlines())
    values = yaml.safe_load(text)['adaptive_tracker']['ros__parameters']
    assert params.spec(params.CONTROLLER_PARAMS, 'task').check(values['task']) is None
