"""Issue 7's scenario offline: the targets, the speed refusal and the JSON of simulate.

Each case runs the law against the true arm of config/<robot>_<path>.yaml (true offsets and
a 0.10 m tool the controller does not know), three periods, smooth start, paper gains.
"""

import json
import math

import pytest
import yaml

from adaptive_tracker.sim import scenario, simulate
from adaptive_tracker.sim.scenario import Scenario, ScenarioError
from adaptive_tracker.sim.simulate import run_scenario

# (after the first period, third period, whole-run peak) mm; |q(3T) - q_ini| rad; the
# observable parameters' error (norm) m, None where the issue sets none.
TARGETS = {
    ('panda', 'circle'): ((0.25, 0.15, 1.1), 3e-3, 1e-2),
    ('panda', 'eight'): ((0.10, 0.08, 1.3), 1e-3, None),
    ('ur5', 'circle'): ((0.35, 0.12, 0.6), 2e-3, 5e-3),
    ('ur5', 'eight'): ((0.06, 0.01, 0.6), 1e-3, None),
}
JSON_KEYS = {'robot', 'path', 'rate_hz', 'adaptation', 'max_e_after_T_mm',
             'max_e_last_period_mm', 'peak_e_mm', 'q_return_rad', 'theta_err_observable_m'}


@pytest.fixture(scope='module')
def scenarios():
    return {key: Scenario.load(scenario.config_file(*key)) for key in TARGETS}


@pytest.mark.parametrize('rate', [250.0, 1000.0])
@pytest.mark.parametrize('key', list(TARGETS))
def test_scenario_meets_the_issue_targets(scenarios, key, rate):
    (after, last, peak), q_tol, theta_tol = TARGETS[key]
    r = run_scenario(scenarios[key], rate)
    print(key, rate, {k: r[k] for k in sorted(JSON_KEYS) if isinstance(r[k], float)})
    assert r['max_e_after_T_mm'] <= after
    assert r['max_e_last_period_mm'] <= last
    assert r['peak_e_mm'] <= peak
    assert r['q_return_rad'] <= q_tol
    if theta_tol is not None:
        assert r['theta_err_observable_m'] <= theta_tol
    # joint speeds within the robot's limits all along
    assert all(v <= lim for v, lim in zip(r['peak_joint_speed_rad_s'],
                                          r['joint_speed_limit_rad_s']))
    assert r['unobservable'] == ['d1']     # held at nominal, never counted as learnt
    assert r['theta_hat'][0] == scenarios[key].robot.nominal[0]


@pytest.mark.parametrize('key', list(TARGETS))
def test_without_adaptation_millimetres_and_adaptation_wins_20x(scenarios, key):
    on = run_scenario(scenarios[key], 500.0, adaptation=True)
    off = run_scenario(scenarios[key], 500.0, adaptation=False)
    print(key, 'off', off['max_e_last_period_mm'], 'on', on['max_e_last_period_mm'])
    assert off['max_e_last_period_mm'] > 1.0            # millimetres: the model is wrong
    assert off['max_e_last_period_mm'] >= 20.0 * on['max_e_last_period_mm']


def test_100_hz_is_stable(scenarios):
    r = run_scenario(scenarios[('panda', 'circle')], 100.0)
    assert r['max_e_last_period_mm'] < 0.15 and math.isfinite(r['q_return_rad'])


def test_a_path_too_fast_for_a_joint_is_refused_before_it_starts(tmp_path):
    data = yaml.safe_load(scenario.config_file('panda', 'circle').read_text())
    data['adaptive_tracker']['ros__parameters']['path_omega'] = 8.0     # 4x faster
    file = tmp_path / 'fast.yaml'
    file.write_text(yaml.safe_dump(data))
    sc = Scenario.load(file)
    why = sc.check_speeds(500.0)
    assert why and 'panda_joint2' in why and 'limit 2.17' in why
    with pytest.raises(ScenarioError, match='path refused: .*panda_joint2'):
        run_scenario(sc, 500.0)
    assert Scenario.load(scenario.config_file('panda', 'circle')).check_speeds(500.0) is None


def test_truth_comes_from_the_plant_section(scenarios):
    sc = scenarios[('panda', 'circle')]
    _, theta = sc.truth
    assert theta[-1] == pytest.approx(0.12528 + 0.10)          # flange + the unknown tool
    assert sc.robot.nominal[-1] == pytest.approx(0.107)        # the controller's nominal
    x0 = sc.truth[0].fk(sc.robot.q_ini, theta)
    assert sc.path().position(0.0) == pytest.approx(x0, abs=1e-15)


def test_simulate_json_prints_one_object_per_case(capsys):
    assert simulate.main(['--robot', 'ur5', '--path', 'eight', '--rate', '500', '--json']) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [r['adaptation'] for r in rows] == [True, False]
    for r in rows:
        assert JSON_KEYS <= set(r)
        assert (r['robot'], r['path'], r['rate_hz']) == ('ur5', 'figure_eight', 500.0)


def test_simulate_table_prints_both_cases(capsys):
    assert simulate.main(['--robot', 'panda', '--path', 'circle', '--rate', '500']) == 0
    out = capsys.readouterr().out
    assert 'panda  circle            500    on' in out and '500   off' in out
    assert 'adaptation wins by' in out
