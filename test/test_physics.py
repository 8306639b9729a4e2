"""The physics plant's core (core/physics.py): the generated model, the servo, failures."""

import math

import mujoco
import numpy as np
import pytest

from adaptive_tracker.core import params
from adaptive_tracker.core.kinematics import (
    JOINT,
    ModelError,
    PlanarArm,
    ROTATE,
    SerialArm,
    TRANSLATE,
)
from adaptive_tracker.core.physics import (
    arm_mjcf,
    DEFAULT_VELOCITY_LOOP_HZ,
    EXPLODE_FACTOR,
    physics_arm,
    PhysicsArm,
    PhysicsError,
)
from adaptive_tracker.core.robots import load_robot


def _odd_chain():
    """A chain with every row kind: offsets, fixed twists, joints about x, y, z, out of order."""
    c = math.cos
    s = math.sin
    chain = [(TRANSLATE, 2, 0, 1.0), (JOINT, 2, 1, 0.3), (ROTATE, 0, c(0.7), s(0.7)),
             (TRANSLATE, 0, 1, -1.0), (JOINT, 1, 0, -0.2), (TRANSLATE, 1, 2, 1.0),
             (ROTATE, 1, c(-1.1), s(-1.1)), (JOINT, 0, 2, 0.0), (TRANSLATE, 2, 3, 1.0),
             (TRANSLATE, 0, 0, 1.0)]
    return SerialArm(chain, 3, 3, 4), (0.2, 0.15, 0.3, 0.1)


def _cases():
    yield 'planar paper', PlanarArm(4), params.PAPER_A_TRUE, {}
    yield 'odd chain', *_odd_chain(), {}
    for name, offsets, tool in (('panda', {'d3': 0.32, 'a4': 0.085}, 0.05),
                                ('ur5', {'a2': -0.43}, 0.03)):
        robot = load_robot(name)
        arm, theta = robot.true_arm(offsets, tool)
        yield name, arm, theta, dict(joint_names=robot.joint_names,
                                     effort_max=robot.effort_max)


@pytest.mark.parametrize('label, arm, theta, kw', list(_cases()), ids=lambda v: str(v)[:12])
def test_model_tip_and_jacobian_equal_the_chain(label, arm, theta, kw):
    plant = PhysicsArm(arm, theta, [0.0] * arm.n, **kw)
    rng = np.random.default_rng(7)
    for _ in range(20):
        q = rng.uniform(-math.pi, math.pi, arm.n)
        plant.set_q(q)
        np.testing.assert_allclose(plant.x, arm.fk(q, theta), rtol=0, atol=1e-9)
        np.testing.assert_allclose(plant.tip_jacobian(), np.array(arm.jacobian(q, theta)),
                                   rtol=0, atol=1e-9)
        assert plant.q == pytest.approx(tuple(q), abs=1e-12)


def _urdf_tip(robot_name='panda'):
    """Return q -> tip position by yourdfpy on the shipped URDF: an FK not the project's."""
    from pathlib import Path

    import yourdfpy
    robot = load_robot(robot_name)
    path = Path(__file__).resolve().parents[1] / 'config' / 'robots' / f'{robot_name}.urdf'
    urdf = yourdfpy.URDF.load(str(path), load_meshes=False, build_scene_graph=True)

    def tip(q):
        urdf.update_cfg(dict(zip(robot.joint_names, q)))
        return urdf.get_transform(robot.tip_link, robot.base_link)[:3, 3]
    return robot, tip


def test_the_tip_is_of_the_same_instant_as_the_joints_after_every_advance():
    """Issue 27 (2): after mj_step2 the site was of the previous qpos (0.1 mm at 0.5 ms)."""
    robot, tip = _urdf_tip('panda')
    plant = physics_arm(robot)               # the URDF's nominal geometry, no tool
    np.testing.assert_allclose(plant.x, tip(plant.q), rtol=0, atol=1e-9)
    u = [0.6, -0.5, 0.5, -0.6, 0.7, 0.5, 0.7]
    worst, moved = 0.0, 0.0
    for k in range(200):
        x0 = np.array(plant.x)
        plant.advance(u, 0.0005 * (1 + k % 3))         # 1 to 3 steps of 0.5 ms
        moved = max(moved, float(np.linalg.norm(np.array(plant.x) - x0)))
        worst = max(worst, float(np.linalg.norm(np.array(plant.x) - tip(plant.q))))
    print(f'\npanda, 0.5 ms steps: tip against yourdfpy FK of q, worst {worst * 1e3:.2g} mm '
          f'(the tip moves up to {moved * 1e3:.3f} mm an advance)')
    assert moved > 1e-4                      # moving fast enough for a step to show
    assert worst <= 1e-5                     # 0.01 mm


def test_masses_come_from_the_description_and_from_the_density_otherwise():
    panda = load_robot('panda')
    plant = physics_arm(panda)
    masses = [li.mass for li in panda.link_inertials[1:]]
    np.testing.assert_allclose(plant.model.body_mass[1:], masses, rtol=1e-9)
    planar = PhysicsArm(PlanarArm(4), params.PAPER_A_TRUE, params.PAPER_Q_INI, density=500.0,
                        radius=0.02)
    vol = [math.pi * 0.02 ** 2 * a + 4 / 3 * math.pi * 0.02 ** 3 for a in params.PAPER_A_TRUE]
    np.testing.assert_allclose(planar.model.body_mass[1:], 500.0 * np.array(vol), rtol=1e-9)
    xml = arm_mjcf(PlanarArm(4), params.PAPER_A_TRUE)
    assert 'gravity="0 0 -9.81"' in xml and 'damping="1.0"' in xml and 'armature="0.1"' in xml
    assert 'ctrlrange="-87.0 87.0"' in plant.xml


@pytest.mark.parametrize('f', [20.0, DEFAULT_VELOCITY_LOOP_HZ, 200.0])
def test_servo_reaches_a_constant_command_within_its_time_constant(f):
    """63 % of a step at t = 1 / (2 pi f), 99 % by 5 time constants, on every joint.

    The step is small enough for the torque limits (87 / 12 N m) not to cut in: a larger one
    is limited by them, as on the real arm (the storm test below).
    """
    robot = load_robot('panda')
    plant = physics_arm(robot, velocity_loop_hz=f)
    u = 0.05 * np.array([0.4, -0.3, 0.5, 0.3, -0.6, 0.5, 0.8])
    # the time constant, in whole physics steps
    tau = math.ceil(1.0 / (2 * math.pi * f) / plant.timestep - 1e-9) * plant.timestep
    plant.advance(u, tau)
    assert np.all(np.array(plant.qdot) / u >= 1 - math.exp(-1) - 1e-3), plant.qdot
    plant.advance(u, 4 * tau)
    np.testing.assert_allclose(plant.qdot, u, rtol=0.01)
    plant.advance(u, 0.2)       # and holds it, against gravity and the arm's own dynamics
    np.testing.assert_allclose(plant.qdot, u, rtol=1e-3)
    assert plant.saturated_steps == 0


def test_gravity_is_compensated_a_zero_command_holds_the_arm():
    plant = physics_arm(load_robot('panda'))
    q0 = plant.q
    plant.advance([0.0] * 7, 1.0)
    assert max(abs(a - b) for a, b in zip(plant.q, q0)) < 1e-9
    # the same model with zero torque falls: gravity really acts
    m = mujoco.MjModel.from_xml_string(plant.xml)
    d = mujoco.MjData(m)
    d.qpos[:] = q0
    for _ in range(400):
        mujoco.mj_step(m, d)
    assert max(abs(a - b) for a, b in zip(d.qpos, q0)) > 1e-2


def test_huge_and_non_finite_commands_never_make_the_state_non_finite():
    plant = physics_arm(load_robot('panda'))
    for u in ([1e300] * 7, [-1e308, 1e308] * 3 + [1e200], [math.nan] * 7,
              [math.inf, -math.inf, math.nan, 0.0, 1.0, 1e300, -1e300]):
        plant.advance(u, 0.05)
        assert all(math.isfinite(v) for v in plant.q + plant.qdot + plant.x)
        assert all(abs(v) <= EXPLODE_FACTOR * lim
                   for v, lim in zip(plant.qdot, plant.velocity_limits))
    assert plant.saturated_steps > 0           # the torque limits did act
    assert plant.failure is None
    with pytest.raises(ModelError, match='7 entries'):
        plant.advance([0.0] * 6, 0.01)


def test_a_loop_too_fast_for_the_timestep_is_refused():
    with pytest.raises(ModelError, match='velocity_loop_hz 400 is too fast'):
        PhysicsArm(PlanarArm(4), params.PAPER_A_TRUE, params.PAPER_Q_INI,
                   velocity_loop_hz=400.0)


def test_an_unstable_integration_stops_with_the_reason_and_a_finite_sample():
    """2 pi f dt = 2.5 (the explicit loop diverges): caught before anything is non-finite."""
    plant = PhysicsArm(PlanarArm(4), params.PAPER_A_TRUE, params.PAPER_Q_INI)
    plant.omega = 2.5 / plant.timestep
    with pytest.raises(PhysicsError, match='exploding state|energy growth') as err:
        plant.advance([1.0, -1.0, 1.0, -1.0], 1.0)
    assert plant.failure == str(err.value)
    assert plant.qdot == (0.0,) * 4
    assert all(math.isfinite(v) for v in plant.q + plant.x)
    assert plant.steps < 100
    with pytest.raises(PhysicsError):
        plant.advance([0.0] * 4, 0.01)        # stopped for good


def test_a_mujoco_warning_stops_the_simulation(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)         # MuJoCo logs its warnings to ./MUJOCO_LOG.TXT
    plant = PhysicsArm(PlanarArm(4), params.PAPER_A_TRUE, params.PAPER_Q_INI)
    plant.data.qvel[0] = 1e11           # MuJoCo's own bad-velocity threshold is 1e10
    with pytest.raises(PhysicsError, match='BADQVEL|non-finite|exploding'):
        plant.advance([0.0] * 4, 0.002)


def test_energy_check_trips_on_energy_the_servo_did_not_ask_for():
    plant = PhysicsArm(PlanarArm(4), params.PAPER_A_TRUE, params.PAPER_Q_INI,
                       velocity_limits=[5.0] * 4)
    plant.data.qvel[:] = 14.0       # under 3 x 5 on each joint, too much for all together
    with pytest.raises(PhysicsError, match='energy growth'):
        plant.advance([0.0] * 4, 0.0005)


def test_the_law_tracks_the_physics_plant_offline_below_1mm_at_the_default_loop():
    from adaptive_tracker.sim import physics_report

    c = physics_report.planar_case(DEFAULT_VELOCITY_LOOP_HZ, periods=2)
    k = physics_report.planar_case(None, periods=2)
    assert c['stable'] and c['max_e_after'] < 1e-3
    # the servo's lag costs: a floor above the kinematic plant's, and a biased a_hat
    assert c['max_e_after'] > 3 * k['max_e_after'] and c['a_err'] > 3 * k['a_err']


def test_simulate_cli_runs_the_mujoco_plant(capsys):
    from adaptive_tracker.sim import simulate

    assert simulate.main(['--plant', 'mujoco', '--path', 'circle', '--periods', '1',
                          '--rate', '250', '--velocity-loop-hz', '50',
                          '--physics-timestep', '0.00025']) == 0
    out = capsys.readouterr().out
    assert 'MuJoCo plant, velocity loop 50 Hz, timestep 0.25 ms' in out
    assert 'circle adapt=on repeat=on' in out
    for flag, value in (('--velocity-loop-hz', '50'), ('--physics-timestep', '0.00025')):
        with pytest.raises(SystemExit):
            simulate.main([flag, value])                # needs --plant mujoco


def test_simulate_robot_json_runs_the_mujoco_plant(capsys):
    import json

    from adaptive_tracker.sim import simulate

    assert simulate.main(['--robot', 'panda', '--path', 'circle', '--rate', '250',
                          '--periods', '2', '--plant', 'mujoco', '--json']) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    on = next(r for r in rows if r['adaptation'])
    assert on['plant'] == 'mujoco' and on['velocity_loop_hz'] == DEFAULT_VELOCITY_LOOP_HZ
    assert on['max_e_after_T_mm'] < 1.0


@pytest.mark.parametrize('name', ['panda', 'ur5'])
def test_the_simulated_tool_orientation_is_the_urdf_one_and_the_models(name):
    """Issue 28 on the physics plant: MuJoCo's tip site turns as yourdfpy's FK and R(q) say.

    The site's frame (the truth arm's chain built as bodies, core/physics.py) against the
    shipped URDF parsed by yourdfpy, and against the chain rotation the plants publish in
    ee_pose (orientation.rotation of the true arm), at 20 random poses.
    """
    from adaptive_tracker.core import orientation as o
    from adaptive_tracker.sim import scenario
    from adaptive_tracker.sim.simulate import scenario_physics
    from adaptive_tracker.sim.tool_orientation import UrdfOrientation
    sc = scenario.Scenario.load(scenario.config_file(name, 'circle'))
    physics = scenario_physics(sc, 100.0)
    checker = UrdfOrientation.of_robot(sc.robot)
    rng = np.random.default_rng(3)
    worst_urdf = worst_model = 0.0
    for _ in range(20):
        q = np.array(sc.robot.q_ini) + rng.uniform(-0.5, 0.5, sc.robot.n)
        physics.set_q(q)
        R = physics.tip_rotation
        worst_urdf = max(worst_urdf, o.angle_between(R, checker.rotation(q)))
        worst_model = max(worst_model, o.angle_between(R, o.rotation(sc.truth[0], q)))
    assert worst_urdf < 1e-9 and worst_model < 1e-9, (worst_urdf, worst_model)
