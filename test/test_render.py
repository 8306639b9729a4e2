"""tools/render.py: the PNG strip of a run, and the message when EGL is missing."""

import ctypes.util

import pytest

from adaptive_tracker.core import params
from adaptive_tracker.core.kinematics import PlanarArm
from adaptive_tracker.core.paths import make_path
from adaptive_tracker.core.physics import PhysicsArm
from adaptive_tracker.tools import render


def _scene(tmp_path):
    path = make_path('circle')
    arm = PlanarArm(4)
    plant = PhysicsArm(arm, params.PAPER_A_TRUE, params.PAPER_Q_INI)
    ts, qs = [], []
    for k in range(50):
        plant.advance([0.5, -0.3, 0.2, 0.1], 0.02)
        ts.append(0.02 * (k + 1))
        qs.append(plant.q)
    points = [path.position(k * path.period / 100) for k in range(100)]
    tips = [arm.fk(q, params.PAPER_A_TRUE) for q in qs]
    return render.write_scene(tmp_path / 'scene.json', plant.xml, ts, qs, points, tips,
                              tmp_path / 'strip.png', frames=4, title='test')


@pytest.mark.skipif(render.egl_missing() is not None,
                    reason='no EGL here (apt-get install libegl1): rendering is optional')
def test_the_strip_is_rendered_headless(tmp_path):
    proc = render.render_in_child(_scene(tmp_path))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    png = (tmp_path / 'strip.png').read_bytes()
    assert png[:8] == b'\x89PNG\r\n\x1a\n' and len(png) > 10_000


def test_without_egl_it_names_the_debian_package_instead_of_a_traceback(
        tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(ctypes.util, 'find_library', lambda name: None)
    assert render.main([str(_scene(tmp_path))]) == render.NO_EGL
    err = capsys.readouterr().err
    assert 'apt-get install libegl1' in err and 'Traceback' not in err
    assert not (tmp_path / 'strip.png').exists()


def test_demo_physics_copies_the_plant_section_into_a_file_rcl_reads(tmp_path):
    """A file without a physics_plant section (a user's): the demo adds the kinematic plant's.

    The shipped files have their own since issue 27 (defect 3): they are used as they are.
    """
    import rclpy
    import yaml

    from adaptive_tracker.tools import demo

    shipped = demo.find_params_file(demo.CONFIGS['panda'])
    assert demo.with_physics_section(shipped, tmp_path) == shipped
    data = yaml.safe_load(shipped.read_text())
    del data['physics_plant']
    (tmp_path / 'in').mkdir()
    src = tmp_path / 'in' / 'mine.yaml'
    src.write_text(yaml.safe_dump(data))
    out = demo.with_physics_section(src, tmp_path)
    assert out != src
    data = yaml.safe_load(out.read_text())
    assert data['physics_plant'] == data['kinematic_plant'] == \
        yaml.safe_load(src.read_text())['kinematic_plant']
    assert '&id' not in out.read_text()            # no YAML alias: rcl refuses them
    context = rclpy.Context()
    rclpy.init(args=['--ros-args', '--params-file', str(out)], context=context)
    rclpy.try_shutdown(context=context)
    paper = demo.find_params_file(demo.CONFIGS['circle'])
    assert demo.with_physics_section(paper, tmp_path) == paper     # it has its own
