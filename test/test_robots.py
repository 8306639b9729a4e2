"""Robot descriptions (core/robots.py, core/urdf.py): maths against maths, MuJoCo, bad input."""

import math
import re

import numpy as np
import pytest

from adaptive_tracker.core.kinematics import panda as panda_dharm
from adaptive_tracker.core.kinematics import PlanarArm
from adaptive_tracker.core.law import AdaptiveLaw, LawConfig
from adaptive_tracker.core.paths import TiltedCircle
from adaptive_tracker.core.robots import (
    _number,
    filtered_regressor_gram,
    load_robot,
    robot_from_dh,
    RobotError,
    robots_dir,
)
from adaptive_tracker.core.urdf import dh_to_urdf, robot_from_urdf

SPATIAL = ('panda', 'ur5')
# The scenario: the true offsets (tool included in the last one) and the tool.
TRUE = {
    'panda': (dict(d1=0.31788, d3=0.2965, a3=0.09394, a4=-0.06301, d5=0.37088, a6=0.07377,
                   flange=0.12528), 0.10),
    'ur5': (dict(d1=0.10178, a2=-0.43798, a3=-0.37411, d4=0.09823, d5=0.11065, d6=0.06501),
            0.10),
}
THETA_TRUE = {'panda': (0.31788, 0.2965, 0.09394, 0.06301, 0.37088, 0.07377, 0.22528),
              'ur5': (0.10178, 0.43798, 0.37411, 0.09823, 0.11065, 0.16501)}


def _robots():
    """Every shipped robot, from its DH YAML and (spatial ones) from its generated URDF."""
    out = [(n, load_robot(n)) for n in ('planar4', *SPATIAL)]
    out += [(n + '.urdf', load_robot(str(robots_dir() / f'{n}.urdf'))) for n in SPATIAL]
    return out


ROBOTS = _robots()
IDS = [n for n, _ in ROBOTS]


def _random_states(robot, k=5, seed=0):
    rng = np.random.default_rng(seed)
    for _ in range(k):
        yield (rng.uniform(-math.pi, math.pi, robot.n), rng.uniform(-2, 2, robot.n),
               np.array(robot.nominal) * rng.uniform(0.8, 1.2, robot.arm.l),
               rng.uniform(-0.5, 0.5, robot.arm.l))


# ------------------------------------------------------------------ shipped robots
def test_shipped_robots_carry_the_vendor_facts():
    p = load_robot('panda')
    assert p.joint_names == tuple(f'panda_joint{i}' for i in range(1, 8))
    assert p.param_names == ('d1', 'd3', 'a3', 'a4', 'd5', 'a6', 'flange+tool')
    assert p.nominal == (0.333, 0.316, 0.0825, 0.0825, 0.384, 0.088, 0.107)
    assert p.qdot_max == (2.175,) * 4 + (2.61,) * 3
    assert p.q_ini == pytest.approx((0, -math.pi / 4, 0, -3 * math.pi / 4, 0, math.pi / 2,
                                     math.pi / 4), abs=1e-15)
    assert p.q_min[3] == -3.0718 and p.q_max[5] == 3.7525 and p.effort_max[4] == 12.0
    assert [li.mass for li in p.link_inertials] == [0.630, 4.971, 0.647, 3.229, 3.588, 1.226,
                                                    1.667, 0.736]
    u = load_robot('ur5')
    assert u.param_names == ('d1', 'a2', 'a3', 'd4', 'd5', 'd6+tool')
    assert u.qdot_max == (math.pi,) * 6 and u.q_max == (2 * math.pi,) * 6
    assert u.q_ini == (0.0, -1.9, 1.9, -1.57, -1.57, 0.0) and u.effort_max is None
    planar = load_robot('planar4')
    assert planar.arm.m == 2 and planar.nominal == (0.25, 0.25, 0.12, 0.18)
    assert np.array_equal(planar.arm.chain, PlanarArm(4).chain)
    assert np.array_equal(p.arm.chain, panda_dharm().chain)
    assert load_robot() == planar and load_robot('panda') == p and p != load_robot('ur5')


@pytest.mark.parametrize('name', SPATIAL)
def test_true_arm_merges_the_tool_into_the_last_z_length(name):
    robot = load_robot(name)
    offsets, tool = TRUE[name]
    arm, theta = robot.true_arm(offsets, tool)
    assert theta == pytest.approx(THETA_TRUE[name], abs=1e-15)
    assert robot.true_arm(list(offsets.values()), tool)[1] == theta
    # the tip moves by the tool along the tip frame's z axis
    q = robot.q_ini
    shift = np.array(arm.fk(q, theta)) - robot.arm.fk(q, robot.theta(offsets, 0.0))
    assert shift == pytest.approx(tool * robot.tip_frame(q, offsets)[:3, 2], abs=1e-15)


@pytest.mark.parametrize('name', SPATIAL)
def test_structure_is_found_from_the_model(name):
    s = load_robot(name).structure
    assert s.unobservable == ('d1',)
    assert len(s.merged) == 1 and s.merged[0][1][-1] == 'tool'
    assert s.uncommanded == (load_robot(name).joint_names[-1],)
    text = s.describe()
    assert 'd1' in text and 'tool' in text and s.uncommanded[0] in text
    assert load_robot('planar4').structure.describe().startswith('every parameter')


# ------------------------------------------------------------------------- maths
@pytest.mark.parametrize('name,robot', ROBOTS, ids=IDS)
def test_regressor_times_theta_is_jacobian_times_qdot(name, robot):
    for q, qdot, theta, _ in _random_states(robot):
        Y = np.array(robot.arm.regressor(q, qdot))
        J = np.array(robot.arm.jacobian(q, theta))
        assert np.abs(Y @ theta - J @ qdot).max() < 1e-12


@pytest.mark.parametrize('name,robot', ROBOTS, ids=IDS)
def test_jacobian_and_its_total_derivative_match_central_differences(name, robot):
    arm, h = robot.arm, 1e-6
    for q, qdot, theta, theta_dot in _random_states(robot, seed=1):
        J = np.array(arm.jacobian(q, theta))
        fd = np.column_stack([(np.array(arm.fk(q + h * e, theta))
                               - arm.fk(q - h * e, theta)) / (2 * h) for e in np.eye(arm.n)])
        assert np.abs(J - fd).max() < 1e-8
        v = np.cos(np.arange(arm.n))
        # d/dt (J_hat v) = (sum dJ/dq_i q_dot_i) v + J(q, theta_dot) v (J is linear in theta)
        total = (np.array(arm.jacobian_dot(q, qdot, theta)) @ v
                 + np.array(arm.jacobian(q, theta_dot)) @ v)
        fd = (np.array(arm.jacobian(q + h * qdot, theta + h * theta_dot)) @ v
              - np.array(arm.jacobian(q - h * qdot, theta - h * theta_dot)) @ v) / (2 * h)
        assert np.abs(total - fd).max() < 1e-8


def _dh(theta, d, a, alpha, modified):
    ct, st, ca, sa = math.cos(theta), math.sin(theta), math.cos(alpha), math.sin(alpha)
    if modified:      # Rx(alpha_{i-1}) Tx(a_{i-1}) Rz(theta_i) Tz(d_i)
        return np.array([[ct, -st, 0, a], [st * ca, ct * ca, -sa, -sa * d],
                         [st * sa, ct * sa, ca, ca * d], [0, 0, 0, 1]])
    return np.array([[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st],
                     [0, sa, ca, d], [0, 0, 0, 1]])


@pytest.mark.parametrize('name', SPATIAL)
def test_fk_is_the_product_of_the_dh_transforms(name):
    import yaml
    spec = yaml.safe_load((robots_dir() / f'{name}.yaml').read_text())
    robot = load_robot(name)
    table = [(r['d'], r['a'], _number('alpha', r['alpha'])) for r in spec['joints']]
    modified = spec['convention'] == 'modified'
    offsets, tool = TRUE[name]
    theta = robot.theta(offsets, tool)
    true = dict(robot.offsets(offsets))
    rng = np.random.default_rng(3)
    for _ in range(10):
        q = rng.uniform(-math.pi, math.pi, robot.n)
        T = np.eye(4)
        for i, (d, a, alpha) in enumerate(table):
            if modified:
                a_val = true.get(f'a{i}', a)
                d_val = true.get(f'd{i + 1}', d)
            else:
                a_val, d_val = true.get(f'a{i + 1}', a), true.get(f'd{i + 1}', d)
            T = T @ _dh(q[i], d_val, a_val, alpha, modified)
        T = T @ np.array([[1, 0, 0, 0], [0, 1, 0, 0],
                          [0, 0, 1, true.get('flange', 0.0) + tool], [0, 0, 0, 1]])
        x = robot.arm.fk(q, theta)
        assert np.abs(np.array(x) - T[:3, 3]).max() < 1e-12
        assert np.abs(robot.tip_frame(q, offsets, tool) - T).max() < 1e-12


# ------------------------------------------------------------------------------ URDF
@pytest.mark.parametrize('name', SPATIAL)
def test_committed_urdf_is_generated_from_the_dh_yaml(name):
    robot = load_robot(name)
    committed = (robots_dir() / f'{name}.urdf').read_text()
    assert committed == dh_to_urdf(robot), (
        f'config/robots/{name}.urdf is stale: regenerate with python -m '
        'adaptive_tracker.core.robots')


@pytest.mark.parametrize('name', SPATIAL)
def test_urdf_and_dh_give_the_same_robot(name):
    dh = load_robot(name)
    ur = load_robot(str(robots_dir() / f'{name}.urdf'))
    for field in ('joint_names', 'param_names', 'nominal', 'q_ini', 'qdot_max', 'q_min',
                  'q_max', 'effort_max', 'structure', 'offset_names', 'offset_nominal',
                  'base_link', 'tip_link'):
        assert getattr(ur, field) == getattr(dh, field), field
    offsets, tool = TRUE[name]
    theta = dh.theta(offsets, tool)
    assert ur.theta(offsets, tool) == theta
    for q, qdot, _, _ in _random_states(dh, k=10, seed=4):
        assert np.abs(np.array(ur.arm.fk(q, theta)) - dh.arm.fk(q, theta)).max() < 1e-12
        assert np.abs(np.array(ur.arm.jacobian(q, theta))
                      - dh.arm.jacobian(q, theta)).max() < 1e-12
        assert np.abs(np.array(ur.arm.regressor(q, qdot))
                      - dh.arm.regressor(q, qdot)).max() < 1e-12


def _mujoco_check(xml, robot, theta=None, seed=5, k=10, offsets=None, tool=0.0):
    """MuJoCo's tip position, Jacobian, joint anchors and axes against the robot's."""
    mujoco = pytest.importorskip('mujoco')
    # keep every link a body (no fusestatic), give massless links a bound so it compiles
    xml = re.sub(r'(<robot\b[^>]*>)', r'\1<mujoco><compiler fusestatic="false" '
                 r'boundmass="1e-3" boundinertia="1e-6"/></mujoco>', xml, count=1)
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    names = [model.joint(i).name for i in range(model.njnt)]
    assert names == list(robot.joint_names)
    body = model.body(robot.tip_link).id
    theta = robot.theta(offsets, tool) if theta is None else theta
    rng = np.random.default_rng(seed)
    worst = 0.0
    for _ in range(k):
        q = rng.uniform(-math.pi, math.pi, robot.n)
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        jacp, jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
        mujoco.mj_jacBody(model, data, jacp, jacr, body)
        x = np.array(robot.arm.fk(q, theta))
        J = np.array(robot.arm.jacobian(q, theta))
        joints, tip = robot.joint_frames(q, offsets, tool)
        anchors = np.array([a for _, a, _ in joints])
        axes = np.array([w for _, _, w in joints])
        worst = max(worst, np.abs(data.xpos[body] - x).max(), np.abs(jacp - J).max(),
                    np.abs(tip[:3, 3] - x).max(), np.abs(data.xaxis - axes).max(),
                    # the anchors lie on the same axis lines (a point along the axis may
                    # differ: a standard DH d_i before or after its joint)
                    np.abs(np.cross(data.xanchor - anchors, axes)).max())
    return worst


@pytest.mark.parametrize('name', SPATIAL)
def test_mujoco_compiles_the_generated_urdf_to_the_same_tip_and_jacobian(name):
    robot = load_robot(name)
    xml = (robots_dir() / f'{name}.urdf').read_text()
    worst = _mujoco_check(xml, robot)
    print(f'{name}: MuJoCo tip, Jacobian, joint axes within {worst:.2g}')
    assert worst < 1e-9


AXES_URDF = """<robot name="axes">
  <link name="world"/><link name="l1"/><link name="l2"/><link name="l3"/><link name="l4"/>
  <link name="l5"/><link name="flange"/><link name="side"/>
  <joint name="j1" type="revolute"><parent link="world"/><child link="l1"/>
    <origin xyz="0.01 -0.02 0.3" rpy="0.1 -0.2 0.3"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" velocity="2" effort="10"/></joint>
  <joint name="j2" type="continuous"><parent link="l1"/><child link="l2"/>
    <origin xyz="0.2 0 0.05" rpy="1.5707963267948966 0 0"/><axis xyz="0 -1 0"/>
    <limit velocity="3" effort="5"/></joint>
  <joint name="fix" type="fixed"><parent link="l2"/><child link="l3"/>
    <origin xyz="0 0.25 0" rpy="0 0.4 0"/></joint>
  <joint name="j3" type="revolute"><parent link="l3"/><child link="l4"/>
    <origin xyz="0.1 0.05 0.2" rpy="0 0 -0.7"/><axis xyz="0.6 0 0.8"/>
    <limit lower="-2" upper="2" velocity="2" effort="10"/></joint>
  <joint name="j4" type="revolute"><parent link="l4"/><child link="l5"/>
    <origin xyz="0 0 0.15" rpy="0 1.5707963267948966 0"/><axis xyz="-1 0 0"/>
    <limit lower="-2" upper="2" velocity="2" effort="10"/></joint>
  <joint name="tipj" type="fixed"><parent link="l5"/><child link="flange"/>
    <origin xyz="0.05 0 0.1"/></joint>
  <joint name="branch" type="revolute"><parent link="l2"/><child link="side"/>
    <axis xyz="0 0 1"/><limit lower="-1" upper="1" velocity="1" effort="1"/></joint>
</robot>
"""


def test_any_axis_rpy_origins_and_fixed_joints_agree_with_mujoco():
    robot = robot_from_urdf(AXES_URDF, 'world', 'flange')
    assert robot.joint_names == ('j1', 'j2', 'j3', 'j4')
    assert robot.q_min[1] == -math.inf and robot.qdot_max == (2.0, 3.0, 2.0, 2.0)
    assert 'j1.z' in robot.offset_names and 'tipj.z+tool' in robot.param_names
    # the branch joint is not part of the chain: compile the chain alone for MuJoCo
    chain_only = AXES_URDF.replace(
        '<joint name="branch" type="revolute"><parent link="l2"/><child link="side"/>\n'
        '    <axis xyz="0 0 1"/><limit lower="-1" upper="1" velocity="1" effort="1"/></joint>',
        '').replace('<link name="side"/>', '')
    worst = _mujoco_check(chain_only, robot)
    print(f'axes: MuJoCo tip, Jacobian, joint axes within {worst:.2g}')
    assert worst < 1e-9
    rng = np.random.default_rng(6)
    theta = np.array(robot.nominal) * rng.uniform(0.8, 1.2, robot.arm.l)
    for q, qdot, _, _ in _random_states(robot, seed=7):
        Y = np.array(robot.arm.regressor(q, qdot))
        assert np.abs(Y @ theta - np.array(robot.arm.jacobian(q, theta)) @ qdot).max() < 1e-12


# ------------------------------------------------------------ structure over a run
@pytest.mark.parametrize('name', SPATIAL)
def test_filtered_regressor_gram_has_rank_p_minus_1_with_null_vector_d1(name):
    """Closed loop (law + kinematic plant) on a tilted circle from q_ini, one period."""
    robot = load_robot(name)
    offsets, tool = TRUE[name]
    arm, theta = robot.true_arm(offsets, tool)
    x0 = arm.fk(robot.q_ini, theta)
    path = TiltedCircle.through(x0, 0.12, 2.0, tilt=math.pi / 6)
    rate = 500.0
    law = AdaptiveLaw(robot.arm, path, robot.nominal, robot.q_ini, LawConfig(), rate,
                      **robot.law_kwargs())
    qs = [np.array(robot.q_ini)]
    q, u, h = np.array(robot.q_ini), np.zeros(robot.n), 1.0 / rate
    steps = int(round(path.period * rate))
    for k in range(steps):
        out = law.step(k * h, q.tolist(), u.tolist(), arm.fk(q, theta))
        u = np.array(out.qdot_cmd)
        assert u[-1] == 0.0                               # the idle joint is never commanded
        q = q + u * h
        qs.append(q)
    d1 = robot.param_names.index('d1')
    assert law.a_hat[d1] == robot.nominal[d1]             # held at nominal, exactly
    G = filtered_regressor_gram(robot, lambda t: qs[int(round(t / h))], steps * h, dt=h)
    w, V = np.linalg.eigh(G)
    print(f'{name}: Gram eigenvalues ' + ' '.join(f'{v:.3g}' for v in w))
    assert abs(w[0]) <= 1e-15 * w[-1]
    assert w[1] > 1e-9 * w[-1]                            # rank p - 1
    null = V[:, 0] * np.sign(V[d1, 0])
    assert np.abs(null - np.eye(robot.arm.l)[d1]).max() < 1e-12


# ---------------------------------------------------------------- bad descriptions
def _urdf(joints, links=('a', 'b', 'c')):
    return ('<robot name="bad">' + ''.join(f'<link name="{ln}"/>' for ln in links) + joints
            + '</robot>')


REV = ('<joint name="{n}" type="{t}"><parent link="{p}"/><child link="{c}"/>'
       '<origin xyz="{xyz}"/><axis xyz="0 0 1"/>'
       '<limit lower="-1" upper="1" velocity="1" effort="1"/></joint>')


def _j(n, p, c, t='revolute', xyz='0 0 0.1'):
    return REV.format(n=n, p=p, c=c, t=t, xyz=xyz)


GOOD = _j('j1', 'a', 'b') + _j('j2', 'b', 'c')
BAD_URDF = [
    ('<robot name="x"><link name="a"/>', 'a', 'c', 'malformed XML'),
    ('<robo name="x"/>', None, None, 'root element must be <robot>'),
    ('', None, None, 'empty'),
    (_urdf(GOOD), 'nope', 'c', "unknown base_link 'nope'"),
    (_urdf(GOOD, links=('a', 'b', 'c', 'loose')), None, 'c', 'roots a, loose'),
    (_urdf(GOOD), 'a', 'nope', "unknown tip_link 'nope'"),
    (_urdf(_j('j1', 'a', 'b') + _j('j2', 'a', 'c')), 'b', 'c', 'not below base_link'),
    (_urdf(_j('j1', 'a', 'b') + _j('j2', 'b', 'c') + _j('j3', 'a', 'c')), 'a', 'c',
     'two parent joints'),
    (_urdf(_j('j1', 'a', 'b') + _j('j2', 'b', 'c', t='prismatic')), 'a', 'c',
     "unsupported joint type 'prismatic'"),
    (_urdf(_j('j1', 'a', 'b') + _j('j2', 'b', 'c', t='floating')), 'a', 'c',
     "unsupported joint type 'floating'"),
    (_urdf(_j('j1', 'a', 'b') + _j('j2', 'b', 'c', xyz='0 nan 0.1')), 'a', 'c', 'non-finite'),
    (_urdf(_j('j1', 'a', 'b') + _j('j2', 'b', 'zz')), 'a', 'c', "unknown link 'zz'"),
    (_urdf(_j('j1', 'a', 'b') + '<joint name="j2" type="revolute"><parent link="b"/>'
           '<child link="c"/><axis xyz="0 0 1"/></joint>'), 'a', 'c', 'velocity'),
    (_urdf(_j('j1', 'a', 'b') + '<joint name="j2" type="revolute"><parent link="b"/>'
           '<child link="c"/><axis xyz="0 0 0"/><limit lower="-1" upper="1" velocity="1" '
           'effort="1"/></joint>'), 'a', 'c', 'not a direction'),
    (_urdf(_j('j1', 'a', 'b') + '<joint name="j2" type="revolute"><child link="c"/>'
           '</joint>'), 'a', 'c', 'has no <parent'),
    (_urdf(_j('j1', 'a', 'b') + _j('j2', 'b', 'c', xyz='0.1 0 0').replace(
        '<axis xyz="0 0 1"/>', '<axis xyz="1 0 0"/>')), 'a', 'c', 'tool along the tip z axis'),
    (_urdf(_j('j1', 'a', 'b', t='fixed') + _j('j2', 'b', 'c', t='fixed')), 'a', 'c',
     'no revolute joint'),
]


@pytest.mark.parametrize('xml,base,tip,match', BAD_URDF, ids=[b[3] for b in BAD_URDF])
def test_bad_urdf_is_refused_naming_the_problem(xml, base, tip, match):
    with pytest.raises(RobotError, match=match.replace('(', r'\(').replace('[', r'\[')):
        load_robot(robot_description=xml or ' ', base_link=base, tip_link=tip)


def test_a_good_urdf_of_the_bad_family_loads():
    robot = load_robot(robot_description=_urdf(GOOD), base_link='a', tip_link='c')
    assert robot.joint_names == ('j1', 'j2') and robot.structure.unobservable


def _dh_spec(**changes):
    spec = {'name': 'two', 'convention': 'standard', 'tool': False,
            'joints': [{'a': 0.3, 'd': 0.1, 'alpha': 'pi/2'}, {'a': 0.2, 'd': 0.0,
                                                                'alpha': 0.0}]}
    spec.update(changes)
    return spec


BAD_DH = [
    (_dh_spec(joints=[{'a': 0.3, 'alpha': 0.0}]), r'missing the DH column\(s\) d'),
    (_dh_spec(joints=[{'a': 0.3, 'd': float('nan'), 'alpha': 0.0}]), 'must be finite'),
    (_dh_spec(joints=[{'a': 0.3, 'd': 0.1, 'alpha': 'half a turn'}]), 'must be a number'),
    (_dh_spec(joints=[{'a': 0.3, 'd': 0.1, 'alpha': 0, 'type': 'prismatic'}]),
     "unsupported joint type 'prismatic'"),
    (_dh_spec(convention='craig'), 'convention must be'),
    (_dh_spec(colour='red'), "unknown keys \\['colour'\\]"),
    (_dh_spec(joints=[]), 'non-empty list'),
    (_dh_spec(q_ini=[0.0]), 'q_ini must be a list of 2'),
    (_dh_spec(joints=[{'a': 0.3, 'd': 0.1, 'alpha': 0, 'velocity': -1}]), 'must be > 0'),
    (_dh_spec(joints=[{'a': 0.0, 'd': 0.0, 'alpha': 0}]), 'no non-zero length'),
    (_dh_spec(q_ini=[0.0, 4.0], joints=[{'a': 0.3, 'd': 0.1, 'alpha': 0.0},
                                        {'a': 0.2, 'd': 0.0, 'alpha': 0.0, 'upper': 3.0}]),
     'q_ini outside the joint limits: joint2 4 not in'),
    (_dh_spec(tool=True, joints=[{'a': 0.3, 'd': 0.0, 'alpha': 0}]),
     'tool along the tip z axis'),
]


@pytest.mark.parametrize('spec,match', BAD_DH, ids=[b[1] for b in BAD_DH])
def test_bad_dh_table_is_refused_naming_the_problem(spec, match):
    with pytest.raises(RobotError, match=match):
        robot_from_dh(spec, source='test.yaml')


def test_bad_robot_names_and_files(tmp_path):
    with pytest.raises(RobotError, match="unknown robot 'kuka'"):
        load_robot('kuka')
    with pytest.raises(RobotError, match='not found'):
        load_robot(str(tmp_path / 'missing.yaml'))
    bad = tmp_path / 'bad.yaml'
    bad.write_text('joints: [a: 1, {')
    with pytest.raises(RobotError, match='not valid YAML'):
        load_robot(str(bad))
    txt = tmp_path / 'arm.txt'
    txt.write_text('x')
    with pytest.raises(RobotError, match='expected .yaml'):
        load_robot(str(txt))


def test_offsets_by_name_are_checked():
    robot = load_robot('panda')
    with pytest.raises(RobotError, match="unknown offsets \\['d2'\\]"):
        robot.true_arm({'d2': 0.1})
    with pytest.raises(RobotError, match='7 offsets'):
        robot.true_arm([0.3])
    with pytest.raises(RobotError, match='pass it as tool='):
        robot.true_arm({'tool': 0.1})
    with pytest.raises(RobotError, match='models no tool'):
        load_robot('planar4').true_arm(None, 0.1)


def test_declared_known_offsets_are_held_at_nominal_by_the_law():
    import yaml
    spec = yaml.safe_load((robots_dir() / 'panda.yaml').read_text())
    spec['hold'] = ['a3', 'flange']           # flange carries the unknown tool: still adapted
    robot = robot_from_dh(spec)
    assert robot.structure.held == ('a3',) and 'held at nominal as declared: a3' in \
        robot.structure.describe()
    assert robot.law_kwargs() == {'held_params': (0, 2), 'idle_joints': (6,)}
    xml = dh_to_urdf(load_robot('panda')).replace('name="a3"/>', 'name="a3" adapt="false"/>')
    assert robot_from_urdf(xml, 'panda_link0', 'panda_link8').structure.held == ('a3',)
    arm, theta = robot.true_arm(TRUE['panda'][0], TRUE['panda'][1])
    x0 = arm.fk(robot.q_ini, theta)
    law = AdaptiveLaw(robot.arm, TiltedCircle.through(x0, 0.12, 2.0), robot.nominal,
                      robot.q_ini, LawConfig(), 500.0, **robot.law_kwargs())
    q, u = np.array(robot.q_ini), np.zeros(robot.n)
    for k in range(500):
        u = np.array(law.step(k / 500, q.tolist(), u.tolist(), arm.fk(q, theta)).qdot_cmd)
        q = q + u / 500
    a_hat = law.a_hat
    assert a_hat[0] == robot.nominal[0] and a_hat[2] == robot.nominal[2]
    assert a_hat[-1] != robot.nominal[-1]          # flange + tool is learnt
    with pytest.raises(RobotError, match="hold names unknown offsets \\['a9'\\]"):
        robot_from_dh(dict(spec, hold=['a9']))


FLIP_URDF = """<robot name="flip">
  <link name="base"/><link name="l1"/><link name="l2"/><link name="l3"/><link name="tip"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/>
    <origin xyz="0 0 0.1"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" velocity="2" effort="1"/></joint>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/>
    <origin xyz="0.3 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-3" upper="3" velocity="2" effort="1"/></joint>
  <joint name="f1" type="fixed"><parent link="l2"/><child link="l3"/>
    <origin xyz="0 0 0.2" rpy="3.141592653589793 0 0"/></joint>
  <joint name="f2" type="fixed"><parent link="l3"/><child link="tip"/>
    <origin xyz="0 0 0.05"/></joint>
</robot>
"""


def test_opposite_columns_merge_with_their_signs_and_the_tool():
    robot = robot_from_urdf(FLIP_URDF, 'base', 'tip')
    assert robot.param_names == ('j1.z', 'j2.x', 'f1.z+f2.z+tool')
    assert robot.nominal[-1] == pytest.approx(0.15, abs=1e-15)    # 0.2 up, 0.05 back down
    assert robot.structure.unobservable == ('j1.z',)
    assert _mujoco_check(FLIP_URDF, robot) < 1e-9
    for q, _, _, _ in _random_states(robot, seed=8):
        theta = robot.theta(None, 0.1)
        assert np.abs(np.array(robot.arm.fk(q, theta))
                      - robot.tip_frame(q, None, 0.1)[:3, 3]).max() < 1e-12
