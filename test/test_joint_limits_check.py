"""Issue 26's path check with the tool at the top of tool_bound, and the avoidance push's
default, on cases of the benchmark (`python -m adaptive_tracker.sim.limits --robot ur5
--cases 200 --seed 26`; docs/results.md)."""

from dataclasses import replace
import random
import re

import pytest

from adaptive_tracker.core.joint_speeds import check_path_speeds, robot_law_options
from adaptive_tracker.core.law import LawConfig
from adaptive_tracker.core.robots import load_robot
from adaptive_tracker.sim import limits

UR5 = load_robot('ur5')


def ur5_case(k: int) -> dict:
    """Case k of the UR5 benchmark, seed 26."""
    rng = random.Random(26)
    drawn = [limits.draw_case(UR5, rng, LawConfig().joint_limit_margin) for _ in range(k + 1)]
    return drawn[-1]


def check(case: dict, tool_bound: float):
    cfg = limits.law_config(UR5, True)
    return check_path_speeds(UR5.arm, UR5.nominal, limits.case_path(case), case['q0'], cfg,
                             limits.RATE_HZ, [min(v, cfg.max_joint_velocity)
                                              for v in UR5.qdot_max], UR5.joint_names,
                             law_options=robot_law_options(UR5, tool_bound))


@pytest.mark.parametrize('k, reason', [
    (30, 'misses the path'),        # through a singular pose with a longer tool: 39 mm lost
    (189, 'limit margin'),          # held at a margin with a longer tool: 5.2 mm lost
])
def test_check_refuses_what_a_longer_tool_cannot_track(k, reason):
    """The nominal arm follows both paths 0.2 rad or more from any limit; the arm with the
    tool at the top of tool_bound cannot: refused, saying so; without the tool's room
    (tool_bound 0) they pass, as they did before."""
    case = ur5_case(k)
    verdict = check(case, limits.TOOL_BOUND)
    assert verdict.refused and reason in verdict.refused, verdict.refused
    assert 'tool' in verdict.refused and 'path time' in verdict.refused
    # the time within the period (the check's run spans two after the smooth start)
    at = re.search(r'path time ([0-9.e+-]+) s of T = ([0-9.e+-]+) s', verdict.refused)
    assert at and float(at.group(1)) <= float(at.group(2)), verdict.refused
    assert verdict.tool is not None and verdict.limit.distance > 0.2
    loose = check(case, 0.0)
    assert loose.refused is None and loose.unchecked is None and loose.tool is None


def test_check_accepts_a_path_the_longer_tool_follows_too():
    case = ur5_case(3)             # 0.64 rad from any limit, sigma_min >= 0.17 m
    verdict = check(case, limits.TOOL_BOUND)
    assert verdict.refused is None and verdict.unchecked is None
    assert verdict.tool is not None and verdict.tool.error <= 1e-3


def test_default_push_completes_a_margin_case_the_old_gain_did_not():
    """UR5 case 178: without the push a joint reaches its margin; the default push (120 /s)
    keeps it out and tracks, the former default (20 /s) did not keep it out."""
    case = ur5_case(178)
    without = limits.run_case(UR5, case, limits.law_config(UR5, False), check=False)
    assert without['reached_margin']
    done = limits.run_case(UR5, case, limits.law_config(UR5, True), check=False)
    assert done['completed'], done
    assert done['margin_commands'] == 0 and not done['passed_limit']
    old = limits.run_case(UR5, case, limits.law_config(UR5, True, gain=20.0), check=False)
    assert old['reached_margin'] and not old['completed']


@pytest.mark.parametrize('flag', [True, False])
def test_anti_windup_flag_runs_the_cases_with_the_reset(monkeypatch, capsys, flag):
    """`sim.limits --anti-windup` runs the law with LIMIT_ANTI_WINDUP on (docs/results.md's
    "anti-windup" figures come from it); without it, the law's default (off)."""
    import json

    from adaptive_tracker.core import law as law_module
    monkeypatch.setattr(law_module, 'LIMIT_ANTI_WINDUP', False)   # restored after the test
    seen = []

    def run_case(robot, case, config, check=True):
        seen.append(law_module.LIMIT_ANTI_WINDUP)
        return {'mode': len(seen)}
    monkeypatch.setattr(limits, 'run_case', run_case)
    argv = ['--robot', 'ur5', '--cases', '2', '--seed', '26', '--case', '1']
    assert limits.main(argv + (['--anti-windup'] if flag else [])) == 0
    assert seen == [flag, flag]            # both modes, with and without the push
    row = json.loads(capsys.readouterr().out)
    assert row['case'] == 1 and row['without'] == {'mode': 1} and row['with_'] == {'mode': 2}


@pytest.mark.parametrize('k', [
    45,    # misses it by 35 mm, the 0.3 m longer tool too: the true 0.10 m tool lost it by 63 mm
    48,    # misses it by 6.5 mm, a longer tool follows it (the true one within 0.06 mm)
    92,    # misses it by 128 mm, the 0.3 m longer tool follows, 0.15 m misses (163 mm lost)
])
def test_check_refuses_a_path_the_nominal_model_misses_on_an_arm_with_tool_room(k):
    """UR5 cases the nominal model misses: the check, which cannot know the tool, refused
    some, let others through with a warning, and lost 5 of the latter in the benchmark; it
    now refuses them all, naming the miss and the tool's room; with no tool room the
    former warning stays (the planar cardioid's)."""
    case = ur5_case(k)
    verdict = check(case, limits.TOOL_BOUND)
    assert verdict.refused and 'out of reach of the nominal model' in verdict.refused, \
        verdict.refused
    assert 'misses the path' in verdict.refused and 'path time' in verdict.refused
    assert 'tool_bound 0.3 m' in verdict.refused and verdict.unchecked is None
    loose = check(case, 0.0)
    assert loose.refused is None and 'not checked' in loose.unchecked


def test_a_self_motion_left_at_a_period_end_turns_on_the_time_to_go_return(monkeypatch):
    """UR5 case 154: tracked within 0.015 mm, but Eq. (27)'s K_max lags the self-motion: the
    joints end each period 0.029 rad from q0 (return_tolerance out of reach: Eq. (27)
    alone). With the default tolerance the period end at T turns on the time-to-go return
    (docs/derivation.md, 14.6): home at 2T, the tracking as before."""
    monkeypatch.setattr(limits, 'PERIODS', 2)
    case = ur5_case(154)
    cfg = limits.law_config(UR5, True)
    old = limits.run_case(UR5, case, replace(cfg, return_tolerance=10.0), check=False)
    new = limits.run_case(UR5, case, cfg, check=False)
    print(old['q_return_per_period_rad'], new['q_return_per_period_rad'],
          old['max_e_after_T_mm'], new['max_e_after_T_mm'])
    assert min(old['q_return_per_period_rad']) > 0.025 and not old['time_to_go_return']
    assert new['q_return_per_period_rad'][0] > 0.025        # T: Eq. (27) alone until then
    assert new['q_return_per_period_rad'][1] < 1e-3 and new['time_to_go_return']
    assert new['max_e_after_T_mm'] < 0.05 and new['margin_commands'] == 0


def test_the_task_error_of_a_return_does_not_turn_it_on():
    """Panda circle, adaptation off: 8 mm off the path, the joints end the period 0.019 rad
    from q_ini, nearly all of it the task error's; the self-motion N (q - q_ini) is within
    return_tolerance, so Eq. (27) stays alone (docs/results.md's rows are unchanged)."""
    from adaptive_tracker.core.law import AdaptiveLaw
    from adaptive_tracker.sim import scenario
    sc = scenario.Scenario.load(scenario.config_file('panda', 'circle'))
    robot, (arm, theta) = sc.robot, sc.truth
    law = AdaptiveLaw(robot.arm, sc.path(), robot.nominal, robot.q_ini,
                      replace(sc.config(), adaptation=False), 250.0, **sc.law_options())
    h, T = 1.0 / 250.0, sc.path().period
    q, u, t = list(robot.q_ini), [0.0] * robot.n, 0.0
    while law.period_return[0] is None:
        res = law.step(t, q, u, arm.fk(q, theta))
        u = list(res.qdot_cmd)
        q = [a + b * h for a, b in zip(q, u)]
        t += h
    (full, self_motion), on = law.period_return
    assert res.path_time == pytest.approx(T, abs=2 * h)
    assert full > 0.018 and self_motion < LawConfig().return_tolerance and not on
