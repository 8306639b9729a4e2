"""analyze on a synthetic recording whose figures are known exactly."""

import contextlib
import io
import math
from pathlib import Path

from geometry_msgs.msg import PoseStamped
import pytest
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from adaptive_tracker.core import params
from adaptive_tracker.core.paths import make_path
from adaptive_tracker.tools import analyze
from adaptive_tracker.tools.recording import McapSink

CONFIG = Path(__file__).resolve().parents[1] / 'config' / 'paper_setup.yaml'
CIRCLE = make_path('circle')
E = (1e-4, 0.0)            # m, the constant tracking error of the synthetic run
DQ = 1e-3                  # rad, |q - q_ini| at every sample
DA = 2e-3                  # m, |a_hat - a_true|


def synthetic(path: Path, attach: bool = True, config: bytes = b'', truth_frame=None) -> Path:
    """1.1 periods at 100 Hz of the loop's messages, as the controller orders them.

    ``truth_frame``: a plant whose sensor frame is that (issue 25): ee_pose_true is the true
    tip, in the base, E off x_d in the sensor frame; ee_pose is the sensor's, 1 mm off.
    """
    sink = McapSink(path, attachments={'params.yaml': config or CONFIG.read_bytes()}
                    if attach else {})
    types = {'/joint_states': 'sensor_msgs/msg/JointState',
             '/ee_pose': 'geometry_msgs/msg/PoseStamped',
             '/joint_velocity_commands': 'std_msgs/msg/Float64MultiArray',
             '/link_length_estimate': 'std_msgs/msg/Float64MultiArray',
             '/desired_pose': 'geometry_msgs/msg/PoseStamped'}
    if truth_frame is not None:
        types['/ee_pose_true'] = 'geometry_msgs/msg/PoseStamped'
        from adaptive_tracker.core.fusion import frame_matrix
        R = frame_matrix(2, truth_frame.rpy)
    for topic, type_name in types.items():
        sink.add_channel(topic, type_name)
    q = [params.PAPER_Q_INI[0] + DQ] + list(params.PAPER_Q_INI[1:])
    a_hat = [params.PAPER_A_TRUE[0] + DA] + list(params.PAPER_A_TRUE[1:])
    t0 = 1_700_000_000 * 10**9
    for k in range(int(1.1 * CIRCLE.period * 100) + 1):
        t = t0 + k * 10_000_000
        xd = CIRCLE.position(k * 0.01)
        js = JointState(name=list(params.DEFAULT_JOINTS), position=q, velocity=[0.0] * 4)
        pose, desired = PoseStamped(), PoseStamped()
        for m in (js, pose, desired):
            m.header.stamp.sec, m.header.stamp.nanosec = divmod(t, 10**9)
        pose.pose.position.x, pose.pose.position.y = xd[0] + E[0], xd[1] + E[1]
        desired.pose.position.x, desired.pose.position.y = xd
        if truth_frame is not None:
            pose.pose.position.x += 1e-3
            true = PoseStamped()
            true.header.stamp = pose.header.stamp
            xb = R @ (xd[0] + E[0], xd[1] + E[1]) + truth_frame.xyz[:2]
            true.pose.position.x, true.pose.position.y = float(xb[0]), float(xb[1])
            sink.write('/ee_pose_true', serialize_message(true), t + 999, t + 999)
        for i, (topic, msg) in enumerate((
                ('/joint_states', js), ('/ee_pose', pose),
                ('/joint_velocity_commands', Float64MultiArray(data=[0.1] * 4)),
                ('/link_length_estimate', Float64MultiArray(data=a_hat)),
                ('/desired_pose', desired))):
            sink.write(topic, serialize_message(msg), t + 1000 + i, t + 1000 + i)
    sink.close()
    return path


def test_figures_of_a_known_run(tmp_path):
    m, rec, info = analyze.analyze([synthetic(tmp_path / 's.mcap')], say=print)
    assert info['periods'] == 1 and info['params_from'] == 'the attached params.yaml'
    assert info['a_true'] == params.PAPER_A_TRUE
    for key in ('max_ex', 'max_e', 'max_e_after', 'rms_e'):
        assert m[key] == pytest.approx(E[0], rel=1e-6), key
    assert m['max_ey'] < 1e-12
    assert m['q_err_NT'] == pytest.approx([DQ], rel=1e-9)
    assert m['a_err'] == pytest.approx(DA, rel=1e-9)
    # a_hat and the command of each tick come before its desired_pose: tick k is index k
    assert [k for k, _ in rec.a_hats[:3]] == [0, 1, 2] == [k for k, _ in rec.commands[:3]]


def test_truth_from_the_command_line_or_unknown(tmp_path):
    file = synthetic(tmp_path / 's.mcap')
    m, _, info = analyze.analyze([file], a_true=[0.3 + 2 * DA, 0.3, 0.1, 0.2])
    assert info['a_true_from'] == '--a-true' and m['a_err'] == pytest.approx(DA, rel=1e-9)
    plain = tmp_path / 'plain.yaml'
    plain.write_text('adaptive_tracker:\n  ros__parameters:\n    path: circle\n')
    m, _, info = analyze.analyze([file], params_file=plain)
    assert info['a_true'] is None and math.isnan(m['a_err'])


@pytest.mark.parametrize('text, match', [
    ('kinematic_plant:\n  ros__parameters:\n    seed: 1\n', 'no adaptive_tracker'),
    ('adaptive_tracker:\n  ros__parameters:\n    k_1: 5.0\n', "unknown parameter 'k_1'"),
    ('adaptive_tracker:\n  ros__parameters:\n    path: square\n', 'path must be one of'),
    ('[1, 2', 'is not YAML'),
])
def test_bad_parameter_files_are_refused_naming_the_problem(tmp_path, text, match):
    bad = tmp_path / 'bad.yaml'
    bad.write_text(text)
    with pytest.raises(analyze.AnalyzeError, match=match):
        analyze.analyze([synthetic(tmp_path / 's.mcap')], params_file=bad)


def test_command_line_without_parameters_says_what_to_give(tmp_path):
    file = synthetic(tmp_path / 'noparams.mcap', attach=False)
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert analyze.main([str(file)]) == 2
    assert 'give the one the controller ran with, --params FILE' in err.getvalue()
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert analyze.main([str(tmp_path), '--params', str(CONFIG)]) == 0   # a directory
    assert f'analyze: figure {tmp_path / "noparams.png"}' in out.getvalue()
    assert (tmp_path / 'noparams.png').stat().st_size > 10_000


def test_path_times_of_a_grown_record_continue_the_last_call_with_the_same_times():
    """observer.path_times reuses its last call's times for a record that only grew (the
    table, then the figure): each result equals a fresh PathTimer's over the whole record."""
    from adaptive_tracker.tools import observer

    t0 = 1_700_000_000 * 10**9
    run = [(t0 + k * 2_000_000, CIRCLE.position(0.002 * k)) for k in range(1500)]

    def fresh(desired, path=CIRCLE):
        timer = observer.PathTimer(path)
        return [timer.update(t, xd) for t, xd in desired]

    head = observer.path_times(CIRCLE, run[:1000])
    assert head == fresh(run[:1000])
    assert observer.path_times(make_path('circle'), run) == fresh(run)     # an equal path
    assert observer.path_times(CIRCLE, run) == fresh(run)                  # the same again
    changed = run[:500] + [(t, (x + 1e-3, y)) for t, (x, y) in run[500:1000]]
    assert observer.path_times(CIRCLE, changed) == fresh(changed)          # not a growth
    fast = make_path('circle', omega=4.0)                                  # another path
    assert observer.path_times(CIRCLE, run) == fresh(run)
    assert observer.path_times(fast, run) == fresh(run, fast) != fresh(run)
    assert abs(head[-1] - 0.002 * 999) < 1e-6


def test_live_metrics_judge_the_true_tip_in_the_sensor_frame_at_the_stamps():
    """Issue 25's live table: the path is in the sensor frame, ee_pose_true in the base, and
    a stamp error puts desired_pose's stamps between the plant's ticks. A tip exactly on the
    path is 0 mm off once taken into the frame and interpolated at the stamps."""
    from adaptive_tracker.core.fusion import frame_matrix
    from adaptive_tracker.core.sensor import SensorFrame
    from adaptive_tracker.tools.observer import live_metrics, Record
    path = make_path('circle')
    frame = SensorFrame(-0.01, (0.05, 0.0), (0.0, 0.0, math.radians(3.0)))
    R = frame_matrix(2, frame.rpy)
    rec = Record()
    for k in range(3200):                       # the plant's ticks, 1 ms, the truth in the base
        x = path.position(k * 1e-3)
        xb = R @ x + frame.xyz[:2]
        rec.truth[k * 1_000_000] = (float(xb[0]), float(xb[1]), 0.0)
    for k in range(1, 3100, 2):                 # the stamps, 10 ms off the ticks' grid + 0.4 ms
        t = k * 1_000_000 + 400_000
        rec.desired.append((t, tuple(path.position(t * 1e-9)) + (0.0,)))
    m = live_metrics(rec, path, params.PAPER_Q_INI, None, 1, truth_frame=frame)
    assert m['samples'] == len(rec.desired)
    assert m['max_e'] < 1e-6                    # the chord of 1 ms of the circle
    with pytest.raises(RuntimeError, match='no desired_pose sample matched'):
        live_metrics(rec, path, params.PAPER_Q_INI, None, 1)     # base frame, exact stamps


def test_demo_baseline_judges_the_run_against_the_calibrated_live_loop():
    """demo --baseline (issue 25): the live loop has a floor the offline simulator does not
    (late ticks); the run with sensor errors is put against the same loop on a calibrated
    sensor, its ratio of the last period's max printed, with both runs' late ticks."""
    from adaptive_tracker.tools.demo import format_baseline

    def metrics(last):
        return {'max_e_after': 2 * last, 'max_e_last': last, 'rms_e_last': last / 3,
                'a_err': 1e-3}
    run = {'live': metrics(0.3e-3), 'offline': metrics(1e-6), 'late_ticks': (150, 6000)}
    base = {'live': metrics(0.2e-3), 'offline': metrics(5e-6), 'late_ticks': None}
    text = format_baseline(run, base)
    assert 'calibrated live loop: 1.50x' in text
    assert '150 / 6000' in text
    row = next(line for line in text.splitlines() if line.startswith('max |e| last period'))
    assert [float(v) for v in row.split()[-4:]] == [0.3, 0.2, 0.001, 0.005]


def test_a_recording_of_a_sensor_frame_run_is_judged_by_the_true_tip_in_that_frame(tmp_path):
    """The demo's live table is of the true tip in the plant's sensor frame; so is analyze's
    of the run's recording: ee_pose_true is recorded, and the frame comes from the plant's
    section of the attached parameter file (demo.with_sensor writes it there). Before, the
    recording's table was of the sensor's samples: here 1 mm off, the truth 0.1 mm."""
    import yaml

    from adaptive_tracker.core.sensor import SensorFrame
    from adaptive_tracker.tools.demo import with_sensor
    frame = SensorFrame(0.0, (0.05, 0.0, 0.0), (0.0, 0.0, math.radians(3.0)))
    written = with_sensor(CONFIG, tmp_path, 'mocap', frame, {'estimate_sensor_frame': True})
    assert '&id' not in written.read_text()          # no YAML alias: rcl refuses them
    data = yaml.safe_load(written.read_text())
    assert data['kinematic_plant']['ros__parameters']['sensor'] == 'mocap'
    assert data['adaptive_tracker']['ros__parameters']['estimate_sensor_frame'] is True
    file = synthetic(tmp_path / 's.mcap', config=written.read_bytes(), truth_frame=frame)
    m, rec, info = analyze.analyze([file])
    assert info['truth_frame'] == frame and len(rec.truth) == len(rec.desired)
    for key in ('max_ex', 'max_e', 'max_e_after'):
        assert m[key] == pytest.approx(E[0], rel=1e-6), key
    notes = []
    m, _, _ = analyze.analyze([synthetic(tmp_path / 'n.mcap', config=written.read_bytes())],
                              say=notes.append)       # the frame, but no truth recorded
    assert m['max_e'] == pytest.approx(E[0], rel=1e-6) and 'no ee_pose_true' in notes[0]
