"""Issue 26's path check with the tool at the top of tool_bound, and the avoidance push's
default, on cases of the benchmark (`python -m adaptive_tracker.sim.limits --robot ur5
--cases 200 --seed 26`; docs/results.md)."""

import random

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


def test_check_refuses_a_path_neither_end_of_the_tool_room_follows():
    """UR5 case 45: the nominal model misses the path by 35 mm and the arm with the tool at
    the top of tool_bound by 37 mm (a singular pose on the way, 1.27 rad from any limit);
    the 0.10 m tool between them lost it by 63 mm while the check let it through unjudged.
    Refused now, naming both misses; with no tool room the former warning stays."""
    case = ur5_case(45)
    verdict = check(case, limits.TOOL_BOUND)
    assert verdict.refused and 'out of reach' in verdict.refused, verdict.refused
    assert 'misses the path' in verdict.refused and 'path time' in verdict.refused
    assert verdict.tool is not None and verdict.tool.error > 1e-3
    loose = check(case, 0.0)
    assert loose.refused is None and 'not checked' in loose.unchecked


def test_check_warns_on_a_path_only_the_longer_tool_follows():
    """UR5 case 48: the nominal model misses the path by 6.5 mm, the arm with the longer tool
    follows it: accepted with the warning (the true 0.10 m tool tracks it within 0.06 mm)."""
    verdict = check(ur5_case(48), limits.TOOL_BOUND)
    assert verdict.refused is None and 'not checked' in verdict.unchecked
    assert verdict.tool is not None and verdict.tool.error <= 1e-3


def test_check_refuses_a_path_the_middle_of_the_tool_room_misses():
    """UR5 case 92: the nominal model misses the path by 128 mm, the arm with the tool 0.3 m
    longer follows it, the arm with it 0.15 m longer misses it by 46 mm (the true 0.10 m tool
    lost it by 163 mm): refused, naming the middle of the room."""
    verdict = check(ur5_case(92), limits.TOOL_BOUND)
    assert verdict.refused and 'out of reach for part of the room' in verdict.refused
    assert '0.15 m longer' in verdict.refused and 'path time' in verdict.refused
    assert verdict.tool is not None and verdict.tool.error <= 1e-3
