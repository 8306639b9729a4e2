"""Evaluate a recorded run: the live demo's figures and the run figure, from MCAP files.

``python -m adaptive_tracker.tools.analyze RUN.mcap [MORE.mcap ...]`` (or ``analyze``) reads
the recording(s) of the ``recorder`` node, fills the observer's
:class:`~adaptive_tracker.tools.observer.Record` from them exactly as the live demo fills it
from its subscriptions, and computes the table with the same
:func:`~adaptive_tracker.tools.observer.live_metrics`: max |e| after T, RMS |e|,
|q(NT) - q_ini|, |a_hat - a|. That is how a run on a real robot, with no offline twin, is
evaluated. It then writes the figure of :mod:`adaptive_tracker.tools.figures`.

The controller's parameters (path, q_ini, k_max, ...) come from ``--params FILE``, else from
the parameter file attached to the recording (the recorder's ``params_file``, which the demo
sets). The true lengths, for |a_hat - a|: ``--a-true``, else ``kinematic_plant.a_true`` of
that parameter file (the simulated plant's), else unknown. A simulated plant whose sensor
is not exact publishes the true tip too (``ee_pose_true``): the table is then of it, as the
demo's is, taken into the plant's sensor frame (``sensor_stamp_error``, ``sensor_frame_xyz``,
``sensor_frame_rpy`` of its section of the parameter file, issue 25). A file the recorder
could not finish (killed) is read up to its last complete chunk after a warning.
"""

import argparse
from pathlib import Path
import re
import sys
from typing import Dict, List, Optional, Sequence, Tuple

import yaml

from adaptive_tracker.core import params
from adaptive_tracker.core.sensor import SensorFrame
from adaptive_tracker.tools.observer import live_metrics, loop_path, path_times, Record
from adaptive_tracker.tools.recording import read_recording, Recording, RecordingError

TOPICS = ('desired_pose', 'ee_pose', 'joint_states', 'link_length_estimate',
          'joint_velocity_commands', 'ee_pose_true')
#: recorded only where the plant's sensor is not exact
OPTIONAL = ('ee_pose_true', '/diagnostics')


class AnalyzeError(ValueError):
    """The recording or the parameters do not allow the evaluation; the message says why."""


def node_section(data: dict, node: str) -> Optional[dict]:
    """Return ``ros__parameters`` of ``node`` in a ROS parameter file (or of ``/**``)."""
    for key in (node, f'/{node}', '/**'):
        section = data.get(key) if isinstance(data, dict) else None
        if isinstance(section, dict) and isinstance(section.get('ros__parameters'), dict):
            return section['ros__parameters']
    return None


def loop_parameters(text: str, source: str
                    ) -> Tuple[Dict[str, object], Optional[tuple], Optional[SensorFrame]]:
    """Return (controller parameters, a_true or None, the plant's sensor frame or None).

    The controller's over the table's defaults; the sensor frame None where it is exact.
    """
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise AnalyzeError(f'{source} is not YAML: {err}') from None
    given = node_section(data, 'adaptive_tracker')
    if given is None:
        raise AnalyzeError(f'{source} has no adaptive_tracker: ros__parameters: section')
    ctrl = params.defaults(params.CONTROLLER_PARAMS)
    for name, value in given.items():
        try:
            spec = params.spec(params.CONTROLLER_PARAMS, name)
        except KeyError as err:
            raise AnalyzeError(f'{source}: {err.args[0]}') from None
        value = tuple(value) if isinstance(value, list) else value
        if spec.kind == 'double' and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        why = spec.check(value)
        if why:
            raise AnalyzeError(f'{source}: {why}')
        ctrl[name] = value
    plant = node_section(data, 'kinematic_plant') or node_section(data, 'physics_plant') or {}
    a_true = tuple(float(v) for v in plant['a_true']) if 'a_true' in plant else None
    try:
        frame = SensorFrame(float(plant.get('sensor_stamp_error', 0.0)),
                            tuple(float(v) for v in plant.get('sensor_frame_xyz', (0.0,) * 3)),
                            tuple(float(v) for v in plant.get('sensor_frame_rpy', (0.0,) * 3)))
    except (TypeError, ValueError) as err:
        raise AnalyzeError(f"{source}: the plant's sensor frame: {err}") from None
    return ctrl, a_true, None if frame.exact else frame


def topic(namespace: str, name: str) -> str:
    """Return the recorded name of a loop topic: ``name`` in ``namespace`` unless absolute."""
    if name.startswith('/'):
        return name
    ns = namespace.strip('/')
    return f'/{ns}/{name}' if ns else f'/{name}'


def fill_record(recording: Recording, namespace: str,
                joint_names: Sequence[str]) -> Tuple[Record, Dict[str, int]]:
    """Return the observer Record of the loop's topics under ``namespace``, and the counts."""
    fill = {'desired_pose': Record.add_desired, 'ee_pose': Record.add_pose,
            'ee_pose_true': Record.add_truth,
            'joint_states': lambda r, m: r.add_joints(m, joint_names),
            'link_length_estimate': Record.add_a_hat,
            'joint_velocity_commands': Record.add_command, '/diagnostics': Record.add_diagnostics}
    add = {topic(namespace, name): fn for name, fn in fill.items()}
    rec = Record()
    counts = {topic: 0 for topic in add}
    for m in recording.messages:
        fn = add.get(m.topic)
        if fn is not None:
            fn(rec, m.msg)
            counts[m.topic] += 1
    missing = [t for t, n in counts.items()
               if n == 0 and t not in [topic(namespace, o) for o in OPTIONAL]]
    if missing:
        have = ', '.join(sorted(recording.channels)) or 'no topic at all'
        raise AnalyzeError(f'the recording has no message on {", ".join(missing)} (it has '
                           f'{have}); is the namespace {namespace!r} right?')
    return rec, counts


def recorded_files(args: Sequence[str]) -> List[Path]:
    """Return the files: each argument, or the .mcap files of a directory in rotation order."""
    def order(p: Path):
        m = re.fullmatch(r'(.*?)(?:_(\d+))?', p.stem)
        return m.group(1), int(m.group(2) or 0)

    out: List[Path] = []
    for arg in args:
        p = Path(arg)
        out += sorted(p.glob('*.mcap'), key=order) if p.is_dir() else [p]
    if not out:
        raise AnalyzeError(f'no .mcap file in {", ".join(args)}')
    return out


def analyze(files: Sequence[Path], params_file: Optional[Path] = None,
            a_true: Optional[Sequence[float]] = None, periods: Optional[int] = None,
            namespace: str = '', say=print) -> Tuple[Dict[str, object], Record, dict]:
    """Read ``files`` and return (metrics, record, info); ``say`` gets the notes to print.

    info: ctrl (controller parameters), a_true, periods, counts, source of the parameters.
    """
    recording = read_recording(files, [topic(namespace, t) for t in TOPICS + ('/diagnostics',)])
    for note in recording.unfinished:
        say(f'analyze: WARNING: {note}')
    if params_file is not None:
        try:
            text, source = Path(params_file).read_text(), str(params_file)
        except OSError as err:
            raise AnalyzeError(f'cannot read {params_file}: {err.strerror}') from None
    elif 'params.yaml' in recording.attachments:
        text, source = recording.attachments['params.yaml'].decode(), 'the attached params.yaml'
    else:
        raise AnalyzeError('the recording has no parameter file attached (recorder parameter '
                           'params_file): give the one the controller ran with, --params FILE')
    ctrl, plant_a, frame = loop_parameters(text, source)
    truth, truth_from = None, 'unknown'
    if a_true is not None:
        truth, truth_from = tuple(a_true), '--a-true'
    elif plant_a is not None:
        truth, truth_from = plant_a, f'kinematic_plant.a_true of {source}'
    if truth is not None and len(truth) != len(ctrl['a_nominal']):
        raise AnalyzeError(f'a_true has {len(truth)} lengths; the controller has '
                           f'{len(ctrl["a_nominal"])} links')
    rec, counts = fill_record(recording, namespace, ctrl['joint_names'])
    path = loop_path(ctrl, rec.desired)
    complete = path_times(path, rec.desired)[-1] // path.period
    if periods is None:
        periods = max(1, int(complete))
    elif periods > complete:
        say(f'analyze: WARNING: the recording holds {int(complete)} complete periods, '
            f'not {periods}')
    if frame is not None and not rec.truth:
        say(f"analyze: WARNING: {source} gives the plant's sensor {frame}, but the recording "
            "has no ee_pose_true: the table is of the sensor's samples")
    m = live_metrics(rec, path, ctrl['q_ini'], truth, periods, end=periods * path.period,
                     truth_frame=frame)
    info = {'ctrl': ctrl, 'a_true': truth, 'a_true_from': truth_from, 'periods': periods,
            'counts': counts, 'params_from': source, 'path': path, 'truth_frame': frame}
    return m, rec, info


def main(argv=None) -> int:
    """Command line: print the table of a recorded run and write its figure."""
    from adaptive_tracker.tools.demo import format_table
    from adaptive_tracker.tools.figures import write_figure

    ap = argparse.ArgumentParser(prog='analyze', description=__doc__.split('\n')[0])
    ap.add_argument('recording', nargs='+', help='MCAP file(s), or a directory of them')
    ap.add_argument('--params', type=Path, help='parameter file of the run (default: the one '
                    'attached to the recording)')
    ap.add_argument('--a-true', type=float, nargs='+', metavar='A',
                    help='true link lengths [m] (default: kinematic_plant.a_true of the '
                    'parameter file, if any)')
    ap.add_argument('--periods', type=int, help='evaluate this many periods from the start '
                    '(default: every complete one recorded)')
    ap.add_argument('--namespace', default='', help='namespace of the loop (default: none)')
    ap.add_argument('--out', type=Path, help='where the figure goes (default: beside the '
                    'first file, as <name>.png)')
    args = ap.parse_args(argv)
    if args.periods is not None and args.periods < 1:
        ap.error('--periods must be >= 1')
    try:
        files = recorded_files(args.recording)
        m, rec, info = analyze(files, args.params, args.a_true, args.periods, args.namespace)
    except (AnalyzeError, RecordingError, RuntimeError) as err:
        print(f'analyze: {err}', file=sys.stderr)
        return 2
    ctrl, periods = info['ctrl'], info['periods']
    print(f'analyze: {", ".join(map(str, files))}')
    print(f'analyze: parameters from {info["params_from"]}: path {ctrl["path"]} '
          f'(T = {info["path"].period:.4f} s), {ctrl["rate_hz"]:g} Hz; true lengths: '
          f'{info["a_true_from"]}')
    print('analyze: messages ' + ', '.join(f'{t} {n}' for t, n in info['counts'].items()))
    print()
    print(f'Recorded run: {ctrl["path"]}, {periods} periods ({m["samples"]} controller steps '
          'matched to plant samples)')
    table = format_table({'recording': m})
    print(table)
    line = _orientation_line(files, ctrl, info['path'].period, periods, args.namespace)
    if line:
        print(line)
    out = args.out or files[0].with_suffix('.png')
    if out.suffix != '.png':
        out = out / f'{files[0].stem}.png'
    figure = write_figure(out, rec, ctrl, info['a_true'], periods,
                          f'Recorded run {files[0].name}: {ctrl["path"]}, {periods} periods',
                          table, truth_frame=info['truth_frame'])
    print(f'analyze: figure {figure}')
    return 0


def _orientation_line(files, ctrl, period: float, periods: int, namespace) -> str:
    """Return the tool's orientation figures of a task pose run, '' for any other run.

    A run is one of task pose when its desired_pose carries an orientation (the controller
    leaves it the identity otherwise); judged by tools.orientation_check (yourdfpy's FK).
    """
    from adaptive_tracker.tools.orientation_check import check, is_pose_run

    if namespace or not is_pose_run(files):
        return ''
    try:
        out = check(files, str(ctrl['robot']), period,
                    ctrl['smooth_start_duration'] if ctrl.get('smooth_start', True) else 0.0,
                    periods)
    except (SystemExit, KeyError, ValueError) as err:
        return f'orientation: not judged ({err})'
    return (f'orientation (task pose, yourdfpy FK of joint_states against desired_pose): '
            f'max after T {out["max_orientation_error_mrad"]:.4f} mrad, last period '
            f'{out["max_orientation_error_last_period_mrad"]:.4f} mrad')


if __name__ == '__main__':
    sys.exit(main())
