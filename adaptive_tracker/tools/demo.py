"""The live loop: plant and controller as two processes over DDS, next to the offline simulator.

``bash scripts/run [circle|cardioid]`` (or ``python -m adaptive_tracker.tools.demo``) starts the
``plant`` and ``controller`` executables, each in its own process group, with the paper's
parameter file (``panda``, ``ur5``, ``panda_eight``, ``ur5_eight``: issue 7's scenario files,
config/<robot>_<circle|eight>.yaml, checked at 0.5 mm after the first period), on the
default RMW (Fast DDS) in a ROS domain of their own. A recorder node
in this process subscribes to their topics until the path time reaches three periods, then
the demo prints the live tracking figures next to those of
:func:`adaptive_tracker.sim.simulate.run_case` for the same parameters (read back from the
running nodes), sends SIGINT to both processes and checks that they exit with code 0 and
that the controller's last command was zero.

``--record DIR`` adds the ``recorder`` node as a third process, started first and stopped
last, so the recording holds the whole run and ``analyze`` computes the same table from it.
A process rather than a node in this one: it is what a user runs, signals and all, and the
MCAP writing (a quarter of a core at the loop's rate) does not slow this process's own
subscriptions. Every run writes its figure (:mod:`adaptive_tracker.tools.figures`) and the
node logs into its output folder (``--out``, default ``runs/<path>-<date>-<time>``).

The path time is not published: the recorder recovers it from ``desired_pose``, which
carries x_d(s) exactly, by inverting the (periodic, one-to-one per period) path locally
(:class:`adaptive_tracker.tools.observer.PathTimer`). ``desired_pose`` is stamped with the
time the measurement was taken, the same stamp as the plant's ``ee_pose`` and
``joint_states`` it was computed from, so the live error is ``ee_pose - desired_pose`` at
equal stamps: measured independently of the controller's own ``tracking_error``.
"""

import argparse
import copy
from dataclasses import dataclass
import math
import os
from pathlib import Path
import random
import signal
import subprocess
import sys
import tempfile
import threading
import time
from types import MappingProxyType
from typing import Callable, Dict, List, Mapping, Optional, Sequence, Tuple

from adaptive_tracker.core.law import LINEAR_FILTER
from adaptive_tracker.core.params import add_estimate_flags, estimate_flags
from adaptive_tracker.core.sensor import PRESETS, SensorFrame
from adaptive_tracker.tools.figures import write_figure
from adaptive_tracker.tools.observer import live_metrics, loop_path, PathTimer, Recorder

REPO = Path(__file__).resolve().parents[2]
PKG = 'adaptive_tracker'
CONFIGS = {'circle': 'paper_setup.yaml', 'cardioid': 'paper_cardioid.yaml',
           # issue 7's scenario: a spatial arm, wrong offsets, an unknown 0.10 m tool
           'panda': 'panda_circle.yaml', 'panda_eight': 'panda_eight.yaml',
           'ur5': 'ur5_circle.yaml', 'ur5_eight': 'ur5_eight.yaml'}
#: Live vs offline. The offline simulator applies each command at the instant of its
#: measurement; over DDS a sample is 0.3-1.5 ms old when the controller uses it and its
#: command acts 0.2-0.6 ms after publication. The law moves the sample to now by the
#: commands it sent and plans for now + command_latency, which brought the live error after
#: the first period to 0.03-0.05 mm against the simulator's 0.024 mm (docs/performance.md,
#: README). What is left is timing: late ticks on a loaded machine. So the checks are the
#: paper's claim (< 1 mm after the first period), the start transient within 1 mm of
#: offline (late ticks during the start added up to 0.7 mm on a loaded machine), and a_hat
#: at least halfway from the nominal to the true lengths.
TOL_AFTER = 1e-3        # m: live max |e| after the first period
TOL_AFTER_ROBOT = 5e-4  # m: the same for issue 7's spatial scenario (its "done when")
TOL_PEAK = 1e-3         # m: |live max |e| - offline max |e||, the start transient
TOL_A = 0.5             # live |a_hat - a| / |a_nominal - a| after three periods


# ---------------------------------------------------------------------------- processes
def find_params_file(name: str) -> Path:
    """Return the installed config file ``name`` (falling back to the source tree's)."""
    try:
        from ament_index_python.packages import get_package_share_directory
        installed = Path(get_package_share_directory(PKG)) / 'config' / name
        if installed.is_file():
            return installed
    except (ImportError, LookupError, ValueError):
        pass
    return REPO / 'config' / name


def node_command(executable: str) -> List[str]:
    """Return the command that runs ``plant`` or ``controller``.

    The colcon-installed executable (``install/adaptive_tracker/lib/adaptive_tracker/``,
    what ``ros2 run`` starts) when it exists, else the module with this Python.
    """
    try:
        from ament_index_python.packages import get_package_prefix
        exe = Path(get_package_prefix(PKG)) / 'lib' / PKG / executable
        if exe.is_file() and os.access(exe, os.X_OK):
            return [str(exe)]
    except (ImportError, LookupError, ValueError):
        pass
    module = {'plant': 'nodes.kinematic_plant', 'physics_plant': 'nodes.physics_plant',
              'controller': 'nodes.controller', 'recorder': 'tools.recorder'}[executable]
    return [sys.executable, '-m', f'{PKG}.{module}']


def ros_env(domain: int) -> Dict[str, str]:
    """Return the environment for the node processes: our domain, localhost discovery."""
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    env['PYTHONUNBUFFERED'] = '1'
    return env


@dataclass
class NodeProcess:
    """A node in a process group of its own, output to a log file."""

    name: str
    popen: subprocess.Popen
    log: Path

    def send(self, sig: int) -> None:
        """Send ``sig`` to the whole process group (launchers do not forward signals)."""
        try:
            os.killpg(self.popen.pid, sig)
        except ProcessLookupError:
            pass

    def stop(self, sig: int = signal.SIGINT, timeout: float = 10.0) -> Tuple[Optional[int], float]:
        """Signal the group, wait up to ``timeout`` s; return (exit code or None, seconds).

        A group the caller froze (SIGSTOP, the freeze tool) is continued first: it could not
        act on ``sig`` before.
        """
        t0 = time.monotonic()
        if self.popen.poll() is None:
            self.send(signal.SIGCONT)
            self.send(sig)
        try:
            code = self.popen.wait(timeout)
        except subprocess.TimeoutExpired:
            code = None
        return code, time.monotonic() - t0

    def kill(self) -> None:
        """SIGKILL the group if it still runs (clean-up path), its stacks dumped first."""
        if self.popen.poll() is None:
            self.dump_stacks()
            self.send(signal.SIGKILL)
            self.popen.wait(10)

    def dump_stacks(self, settle: float = 1.0) -> None:
        """Have a running node write its threads' stacks into its log (SIGUSR1, run_node)."""
        if self.popen.poll() is None:
            self.send(signal.SIGUSR1)
            try:
                self.popen.wait(settle)
            except subprocess.TimeoutExpired:
                pass

    def tail(self, lines: int = 30) -> str:
        """Return the last lines of the process output."""
        try:
            return '\n'.join(self.log.read_text(errors='replace').splitlines()[-lines:])
        except OSError:
            return ''


def stop_nodes(procs: Sequence[NodeProcess]) -> None:
    """SIGINT each node (10 s each to exit), then kill what is left of its process group."""
    for p in procs:
        p.stop(signal.SIGINT, 10.0)
        p.kill()


def node_tails(procs: Sequence[NodeProcess]) -> str:
    """Return each node's exit code and the end of its log, for a failure report."""
    return '\n'.join(f'--- {p.name} (exit {p.popen.poll()}) ---\n{p.tail()}' for p in procs)


def _on_terminate(signum, frame):
    raise SystemExit(128 + signum)


def _terminate_unwinds() -> None:
    """Make SIGTERM unwind this process (SystemExit), so the finally blocks stop its nodes.

    Python's default for SIGTERM ends the process at once: a tool killed that way left its
    node processes running, one of them frozen by the freeze tool. Only where SIGTERM has
    its default action, and from the main thread (where signal handlers live).
    """
    if threading.current_thread() is threading.main_thread() and \
            signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
        signal.signal(signal.SIGTERM, _on_terminate)


def start_node(executable: str, params_file: Path, domain: int, log_dir: Path,
               extra_args: Sequence[str] = (), nice: int = 0, label: str = '') -> NodeProcess:
    """Start a node executable with ``--ros-args --params-file params_file``.

    ``extra_args`` follow the parameter file (e.g. ``-p exclusive_commands:=false``);
    ``label`` names the process and its log (default: the executable); ``nice`` lowers the
    process's priority.
    """
    label = label or executable
    _terminate_unwinds()
    log = log_dir / f'{label}.log'
    cmd = node_command(executable) + ['--ros-args', '--params-file', str(params_file),
                                      *extra_args]
    out = open(log, 'wb')
    try:
        popen = subprocess.Popen(cmd, env=ros_env(domain), stdout=out,
                                 stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                 start_new_session=True,
                                 preexec_fn=(lambda: os.nice(nice)) if nice else None)
    finally:
        out.close()
    return NodeProcess(label, popen, log)


def pick_domain() -> int:
    """Return ROS_DOMAIN_ID for the demo: ADAPTIVE_TRACKER_DEMO_DOMAIN, else a random one.

    0-101 is the safe range on Linux; 0 (everyone's default) is avoided. Collisions with
    another run are caught after start-up by :meth:`Recorder.wait_for_nodes`.
    """
    forced = os.environ.get('ADAPTIVE_TRACKER_DEMO_DOMAIN')
    if forced:
        return int(forced)
    return random.SystemRandom().randint(1, 101)


ROWS = (('max_ex', 'max |e_x|', 'mm', 1e3), ('max_ey', 'max |e_y|', 'mm', 1e3),
        ('max_e', 'max |e|', 'mm', 1e3), ('max_e_after', 'max |e| after T', 'mm', 1e3),
        ('rms_e', 'RMS |e|', 'mm', 1e3), ('max_e_last', 'max |e| last period', 'mm', 1e3),
        ('rms_e_last', 'RMS |e| last period', 'mm', 1e3))


def format_table(columns: Dict[str, Dict]) -> str:
    """Render {column label: metrics} side by side (the demo's table; analyze's too)."""
    ms = list(columns.values())
    lines = [f'{"":22}' + ''.join(f' {c:>12}' for c in columns)]
    for key, label, unit, k in ROWS:
        lines.append(f'{f"{label} [{unit}]":22}' + ''.join(f' {m[key] * k:12.4f}' for m in ms))
    for n in range(3):
        lines.append(f'{f"|q({n + 1}T) - q_ini| [rad]":22}' + ''.join(
            f' {(list(m["q_err_NT"]) + [math.nan] * 3)[n]:12.3e}' for m in ms))
    lines.append(f'{"|a_hat - a| [m]":22}' + ''.join(f' {m["a_err"]:12.5f}' for m in ms))
    for label, m in columns.items():
        lines.append(f'a_hat {label:8} [m]    [' + ', '.join(f'{v:.5f}' for v in m['a_hat']) +
                     ']')
    return '\n'.join(lines)


def format_comparison(live: Dict, offline: Dict) -> str:
    """Render live and offline metrics side by side."""
    return format_table({'live': live, 'offline': offline})


def format_baseline(run: Dict, base: Dict) -> str:
    """Render ``--baseline``'s summary: the run with sensor errors against the calibrated loop.

    The live loop's error has a floor that the offline simulator does not (late ticks, the
    transport); the run is judged against the same loop on a calibrated sensor with the
    estimation off, measured right after it on the same machine.
    """
    cols = {'live': run['live'], 'live, calibrated': base['live'],
            'offline': run['offline'], 'offline, calibrated': base['offline']}
    lines = [f'{"":22}' + ''.join(f' {c:>20}' for c in cols)]
    for key, label in (('max_e_after', 'max |e| after T [mm]'),
                       ('max_e_last', 'max |e| last period [mm]'),
                       ('rms_e_last', 'RMS |e| last period [mm]')):
        lines.append(f'{label:22}' + ''.join(f' {m[key] * 1e3:20.4f}' for m in cols.values()))
    lines.append(f'{"|a_hat - a| [mm]":22}' +
                 ''.join(f' {m["a_err"] * 1e3:20.4f}' for m in cols.values()))
    late = [r.get('late_ticks') for r in (run, base)]
    lines.append(f'{"late ticks / ticks":22}' + ''.join(
        f' {"-" if v is None else f"{v[0]} / {v[1]}":>20}' for v in late))
    floor = base['live']['max_e_last']
    ratio = run['live']['max_e_last'] / floor if floor > 0.0 else math.inf
    lines.append(f'live last period against the calibrated live loop: {ratio:.2f}x')
    return 'Baseline (issue 25): the run with sensor errors and the calibrated loop\n' + \
        '\n'.join(lines)


def offline_metrics(ctrl: Dict[str, object], plant: Dict[str, object], periods: int,
                    scenario=None, sensor=None, sensor_frame=None) -> Dict:
    """Run the offline simulator with the running nodes' parameters.

    ``scenario`` (a :class:`adaptive_tracker.sim.scenario.Scenario`, read from the same
    parameter file the nodes run on): issue 7's spatial case, at the controller's rate.
    A ``plant`` with ``velocity_loop_hz`` is the physics plant's: the simulator then runs
    the same MuJoCo arm (``simulate --plant mujoco``). ``sensor``: a SensorSpec for ee_pose;
    ``sensor_frame``: its errors (core/sensor.SensorFrame).
    """
    from adaptive_tracker.core.law import LawConfig
    from adaptive_tracker.sim.simulate import run_case

    physics = physics_of(plant, scenario) if 'velocity_loop_hz' in plant else None
    if scenario is not None:
        from dataclasses import fields, replace

        from adaptive_tracker.sim.simulate import scenario_trace
        # the gains the controller runs (a --params overlay too), on the file's scenario
        law = {f.name for f in fields(LawConfig)}
        scenario = replace(scenario, controller={
            **scenario.controller, **{k: v for k, v in ctrl.items() if k in law}})
        return scenario_trace(scenario, ctrl['rate_hz'], periods=periods, physics=physics,
                              sensor=sensor, fusion=bool(ctrl.get('sensor_fusion', True)),
                              sensor_frame=sensor_frame)[1]
    cfg = LawConfig.from_params(ctrl)
    path = loop_path(ctrl)
    return run_case(ctrl['path'], path=path, config=cfg, adapt=cfg.adaptation,
                    repeat=cfg.repeatability, smooth_start=cfg.smooth_start,
                    rate_hz=ctrl['rate_hz'], periods=periods, a_true=plant['a_true'],
                    a_nominal=ctrl['a_nominal'], q_ini=ctrl['q_ini'], physics=physics,
                    sensor=sensor, sensor_frame=sensor_frame)


def physics_of(plant: Dict[str, object], scenario=None):
    """Return the PhysicsArm a physics_plant node with parameters ``plant`` simulates.

    The truth is the scenario's (issue 7's files) or, for the paper's, ``a_true`` on the
    plant's robot; limits and masses are the robot description's, as the node takes them.
    """
    from adaptive_tracker.core.physics import physics_arm_of
    from adaptive_tracker.core.robots import load_robot

    if scenario is not None:
        robot = scenario.robot
        arm, theta = scenario.truth
    else:
        robot = load_robot(plant['robot'])
        arm, theta = robot.true_arm(plant['a_true'], plant['tool'])
    return physics_arm_of(robot, arm, theta, plant['q0'],
                          velocity_loop_hz=plant['velocity_loop_hz'],
                          timestep=plant['physics_timestep'], damping=plant['joint_damping'],
                          armature=plant['joint_armature'], density=plant['link_density'],
                          radius=plant['link_radius'], gravity=plant['gravity'])


CONTROLLER_KEYS = ('rate_hz', 'joint_names', 'a_nominal', 'q_ini', 'path', 'path_center',
                   'path_size', 'path_omega', 'path_plane_rpy', 'path_start', 'k1', 'k2',
                   'k3', 'gamma', 'k_max', 'lam',
                   'adaptation', 'repeatability', 'smooth_start', 'smooth_start_duration',
                   'max_joint_velocity', 'damping', 'singular_threshold', 'a_bound_ratio',
                   'actuator_time_constant', 'estimate_actuator_lag', 'sensor_fusion',
                   'sensor_noise', 'sensor_outlier_gate', 'sensor_frame_rpy',
                   'estimate_sensor_frame', 'sensor_stamp_error', 'estimate_stamp_error',
                   'max_stamp_error')
PLANT_KEYS = ('a_true', 'q0', 'rate_hz')
PHYSICS_KEYS = PLANT_KEYS + ('robot', 'tool', 'velocity_loop_hz', 'physics_timestep',
                             'joint_damping', 'joint_armature', 'link_density', 'link_radius',
                             'gravity')
#: plant executable -> node name
PLANT_NODES = {'plant': 'kinematic_plant', 'physics_plant': 'physics_plant'}


def render_run(out: Path, record, plant_params: Dict, path, log_dir: Path, label: str,
               scenario=None) -> str:
    """Draw the recorded run in MuJoCo as a PNG strip; return the line to print."""
    from adaptive_tracker.tools import render

    stamps = sorted(record.joints)
    if not stamps:
        return 'demo: render: no joint states recorded'
    step = max(1, len(stamps) // 2000)
    stamps = stamps[::step]
    poses = sorted(record.pose.items())
    t0 = stamps[0]
    points = [path.position(k * path.period / 400) for k in range(400)]
    scene = render.write_scene(
        log_dir / 'render_scene.json', physics_of(plant_params, scenario).xml,
        [(t - t0) * 1e-9 for t in stamps], [record.joints[t] for t in stamps], points,
        [x for _, x in poses[::step]], Path(out).resolve(),
        title=f'Live run against the physics plant: {label}')
    try:
        proc = render.render_in_child(scene)
    except subprocess.TimeoutExpired:
        return 'demo: render: the renderer did not finish within its time; skipped'
    text = (proc.stdout + proc.stderr).strip().splitlines()
    if proc.returncode == render.NO_EGL:
        return f'demo: {text[-1] if text else "render: no EGL"}'
    if proc.returncode != 0:
        return 'demo: render failed (the run itself is unaffected):\n' + '\n'.join(text[-8:])
    return f'demo: {text[-1]}'


def with_physics_section(params_file: Path, log_dir: Path) -> Path:
    """Return a parameter file with a ``physics_plant`` section.

    ``params_file`` if it has one, else a copy in ``log_dir`` whose section is the kinematic
    plant's (the same robot and truth; the physics parameters at their defaults).
    """
    import yaml

    data = yaml.safe_load(params_file.read_text())
    if 'physics_plant' in data or 'kinematic_plant' not in data:
        return params_file
    # a copy, not the same object: safe_dump would write a YAML alias, which rcl refuses
    data['physics_plant'] = copy.deepcopy(data['kinematic_plant'])
    out = log_dir / params_file.name
    out.write_text(f'# {params_file} with a physics_plant section (demo --physics)\n'
                   + yaml.safe_dump(data, sort_keys=False))
    return out


def _named(calibration: Mapping[str, object]) -> str:
    """Return the estimates that are on, by name, or 'off'."""
    return ', '.join(n for n, on in calibration.items() if on) or 'off'


def with_sensor(params_file: Path, log_dir: Path, sensor: Optional[str],
                sensor_frame: Optional[SensorFrame], calibration: Mapping[str, bool]) -> Path:
    """Return a copy of ``params_file`` in ``log_dir`` with the plants' sensor and its errors.

    ``sensor`` (a preset) and ``sensor_frame`` go into each plant's section, the estimates
    named (``calibration``, on or off) into the controller's: in the file rather than as command
    line overrides, so that the file a recording carries (the recorder's ``params_file``)
    tells ``analyze`` what the plant's sensor was.
    """
    import yaml

    data = yaml.safe_load(params_file.read_text())
    plant = {}
    if sensor:
        plant['sensor'] = sensor
    if sensor_frame is not None:
        plant.update(sensor_stamp_error=float(sensor_frame.stamp_error),
                     sensor_frame_xyz=[float(v) for v in sensor_frame.xyz],
                     sensor_frame_rpy=[float(v) for v in sensor_frame.rpy])
    for node in ('kinematic_plant', 'physics_plant'):
        if node in data:
            # a copy each: safe_dump would write a YAML alias, which rcl refuses
            data[node]['ros__parameters'].update(copy.deepcopy(plant))
    data['adaptive_tracker']['ros__parameters'].update(
        {name: bool(on) for name, on in calibration.items()})
    out = log_dir / params_file.name
    out.write_text(f'# {params_file} with the demo\'s sensor {sensor or "ideal"}, '
                   f'{sensor_frame or "exact"}; estimation: {_named(calibration)}\n'
                   + yaml.safe_dump(data, sort_keys=False))
    return out


def load_scenario(params_file: Path):
    """Return the Scenario of a parameter file of issue 7's (a robot and its truth), or None.

    A file whose controller runs another robot than the paper's planar arm is one.
    """
    import yaml

    data = yaml.safe_load(params_file.read_text())
    ctrl = (data.get('adaptive_tracker') or {}).get('ros__parameters') or {}
    if ctrl.get('robot', 'planar4') == 'planar4' and not ctrl.get('robot_description'):
        return None
    from adaptive_tracker.sim.scenario import Scenario
    return Scenario.load(params_file)


# ------------------------------------------------------------------------------ main
class LoopError(RuntimeError):
    """The live loop did not come up."""


def run_tool(tool: str, domain: Optional[int],
             body: Callable[['Recorder', List[NodeProcess], int, str, Path], int]) -> int:
    """Run a live tool's ``body(rec, procs, domain, namespace, log_dir)``; return its code.

    The tools' common frame: a domain (picked if None), a namespace of its own, a standalone
    recorder and a temporary log directory; a LoopError prints the nodes' log tails and
    returns 1; the nodes are stopped and the recorder closed however it ends.
    """
    domain = pick_domain() if domain is None else domain
    namespace = f'/{tool}_{os.getpid()}'
    rec = Recorder.standalone(domain, name=f'adaptive_tracker_{tool}', namespace=namespace)
    procs: List[NodeProcess] = []
    with tempfile.TemporaryDirectory(prefix=f'adaptive_tracker_{tool}_') as tmp:
        try:
            return body(rec, procs, domain, namespace, Path(tmp))
        except LoopError as err:
            print(node_tails(procs))
            print(f'{tool}: {err}', file=sys.stderr)
            return 1
        finally:
            stop_nodes(procs)
            rec.close()


def start_loop(rec: 'Recorder', params_file: Path, domain: int, log_dir: Path,
               procs: List[NodeProcess], exclusive: bool = True, timeout_s: float = 60.0,
               plant_args: Sequence[str] = (), namespace: str = '', plant: str = 'plant',
               controller_args: Sequence[str] = (),
               monitor_rate_hz: Optional[float] = 0.0):
    """Start controller (inactive) and plant; return once ``rec`` has all their topics.

    The controller is made inactive through ``~/enable false`` (the lifecycle's deactivate:
    it sends nothing) before the plant exists, so the arm stays at q0 and the path does not
    start until the caller enables it, when the recorder is matched with every topic (the
    command publisher too): the start transient is recorded. Started
    processes are appended to ``procs`` (the caller stops them). ``plant_args`` go to the
    plant's command line (e.g. ``-p exclusive_commands:=false``). ``namespace`` (e.g.
    ``/freeze_123``) runs both nodes in it, with a copy of ``params_file`` keyed by their
    full names in ``log_dir``: another loop that shares the ROS domain cannot cross-talk
    (``rec`` must be in the namespace too). ``plant``: the plant executable, ``plant``
    (kinematic) or ``physics_plant`` (MuJoCo). ``controller_args`` go to the controller's
    command line (e.g. ``--params-file tuned.yaml``). ``monitor_rate_hz`` is set on the
    controller ahead of them (``controller_args`` may override it): 0, every tick, by default,
    since the demo's figures pair every tick's ``desired_pose`` with its ``ee_pose``; None
    leaves the node's default (core/params.py). Raises LoopError.
    """
    plant_node = PLANT_NODES[plant]
    extra: Sequence[str] = ()
    if namespace:
        extra = ('-r', f'__ns:={namespace}')
        text = params_file.read_text()
        for node in ('adaptive_tracker', *PLANT_NODES.values()):
            text = text.replace(f'\n{node}:', f'\n{namespace}/{node}:')
        params_file = log_dir / params_file.name
        params_file.write_text(text)
    monitor = () if monitor_rate_hz is None else (
        '-p', f'monitor_rate_hz:={float(monitor_rate_hz)!r}')
    procs.append(start_node('controller', params_file, domain, log_dir,
                            (*extra, *monitor, *controller_args)))
    if not rec.call_enable(False, timeout_s, node_name=f'{namespace}/adaptive_tracker'):
        raise LoopError(f'the controller did not offer ~/enable within {timeout_s:g} s')
    procs.append(start_node(plant, params_file, domain, log_dir, (*extra, *plant_args)))
    r = rec.record
    if not rec.spin_until(lambda: r.pose and r.joints and rec.command_publishers(), timeout_s):
        raise LoopError(f'no data from the plant and controller within {timeout_s:g} s')
    names = [f'{namespace}/{plant_node}', f'{namespace}/adaptive_tracker']
    seen = rec.wait_for_nodes(names, timeout_s)
    if exclusive and any(seen.count(n) != 1 for n in names):
        raise LoopError(f'expected one plant and one controller in domain {domain}, saw {seen}')


def run_demo(path_name: str, periods: int, domain: int, log_dir: Path, deadline_s: float,
             out=sys.stdout, exclusive: bool = True, record_dir: Optional[Path] = None,
             plant: str = 'plant', render: Optional[Path] = None,
             overlay: Optional[Path] = None, key_file: Optional[Path] = None,
             sensor: Optional[str] = None, sensor_frame: Optional[SensorFrame] = None,
             calibration: Mapping[str, bool] = MappingProxyType({}),
             results: Optional[Dict] = None) -> int:
    """Run the live loop and print the comparison; return the exit code (0: all checks ok).

    ``log_dir`` gets the node logs and the figure; ``record_dir`` (if given) the recording.
    ``overlay`` is a parameter file the controller loads after the config (e.g. the gains
    written by ``python -m adaptive_tracker.sim.tune``); the offline column uses the
    parameters read back from the running controller, so it runs the same gains.
    ``exclusive``: refuse a domain that other nodes use (tests share their session's).
    ``plant``: ``plant`` (kinematic) or ``physics_plant`` (MuJoCo, ``--physics``); the
    offline column then runs the same physics. ``render``: a PNG strip of the run drawn
    in MuJoCo (:mod:`adaptive_tracker.tools.render`; the physics plant only). ``key_file``:
    signed commands, the file as ``command_key_file`` of controller and plant. ``sensor``:
    the plant's ``sensor`` preset (core/sensor.py); the table is then of the true tip
    (``ee_pose_true``) and the offline column runs the same sensor. ``sensor_frame``: the
    plant's sensor errors (issue 25: stamp error, the frame's pose in the base), the table of
    the true tip in that frame; ``calibration``: the controller's estimates set on or off
    (``estimate_sensor_frame``, ``estimate_stamp_error``; the file's where not named); the
    offline column runs the controller's.
    ``results``: if given, gets the live and offline metrics and the controller's late ticks.
    """
    def say(text=''):
        print(text, file=out, flush=True)

    params_file = find_params_file(CONFIGS[path_name])
    scenario = load_scenario(params_file)
    if plant == 'physics_plant':
        params_file = with_physics_section(params_file, log_dir)
    if sensor or sensor_frame is not None or calibration:
        params_file = with_sensor(params_file, log_dir, sensor, sensor_frame, calibration)
    say(f'demo: {path_name}, {periods} periods; ROS_DOMAIN_ID={domain}, '
        f'RMW {os.environ.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp (default)")}')
    say(f'demo: parameters {params_file}' + (f', controller overlay {overlay}' if overlay else ''))
    plant_node = PLANT_NODES[plant]
    say(f'demo: node commands: {" ".join(node_command(plant))}, '
        f'{" ".join(node_command("controller"))}; output in {log_dir}')
    rec = Recorder.standalone(domain)
    if scenario is not None:
        rec.joint_names = scenario.robot.joint_names
    procs: List[NodeProcess] = []
    failures: List[str] = []
    recorder = recording = None
    try:
        if exclusive:
            rec.spin_until(lambda: bool(rec.node_names()), 0.5)
            foreign = rec.node_names()
            if foreign:
                say(f'demo: ROS domain {domain} is in use by {foreign}; set '
                    'ADAPTIVE_TRACKER_DEMO_DOMAIN to a free one')
                return 2
        if record_dir is not None:
            stamp = time.strftime('%Y%m%d-%H%M%S')
            Path(record_dir).mkdir(parents=True, exist_ok=True)
            recording = Path(record_dir).resolve() / f'{path_name}_{stamp}.mcap'
            # niced: on a loaded machine the loop's processes come first
            recorder = start_node('recorder', params_file, domain, log_dir, [
                '-p', f'output:={recording}', '-p', f'params_file:={params_file}'], nice=10)
            if '/recorder' not in rec.wait_for_nodes(['/recorder'], 60.0):
                say(f'--- recorder (exit {recorder.popen.poll()}) ---\n{recorder.tail()}')
                say('demo: the recorder did not come up')
                return 1
        try:
            keyed = ('-p', f'command_key_file:={key_file}') if key_file else ()
            start_loop(rec, params_file, domain, log_dir, procs, exclusive=exclusive,
                       plant=plant, plant_args=keyed,
                       controller_args=(('--params-file', str(overlay)) if overlay else ()) +
                       keyed)
        except LoopError as err:
            for p in procs:
                say(f'--- {p.name} output (exit {p.popen.poll()}) ---\n{p.tail()}')
            say(f'demo: {err}')
            return 1
        ctrl = rec.get_parameters('/adaptive_tracker', CONTROLLER_KEYS)
        plant_params = rec.get_parameters(
            f'/{plant_node}', PHYSICS_KEYS if plant == 'physics_plant' else PLANT_KEYS)
        a_true, tol_after = plant_params['a_true'], TOL_AFTER
        if scenario is not None:     # the truth and the robot's own home and nominal
            a_true, tol_after = scenario.truth[1], TOL_AFTER_ROBOT
            if plant == 'physics_plant':    # issue 8's criterion: under 1 mm on the physics
                tol_after = TOL_AFTER
            ctrl = dict(ctrl, q_ini=scenario.robot.q_ini, a_nominal=scenario.robot.nominal)
        path = loop_path(ctrl)       # anchored at the first desired_pose if it starts there
        rec.timer = PathTimer(path)
        end = periods * path.period
        say(f'demo: both nodes up; tracking {periods} periods of T = {path.period:.4f} s '
            f'(controller {ctrl["rate_hz"]:g} Hz, plant {plant_params["rate_hz"]:g} Hz'
            + (f', MuJoCo, velocity loop {plant_params["velocity_loop_hz"]:g} Hz)'
               if plant == 'physics_plant' else ')'))
        t0 = time.monotonic()
        if not rec.call_enable(True, 30.0):
            say('demo: the controller did not answer ~/enable')
            return 1
        done = rec.spin_until(
            lambda: rec.path_time() >= end - 1e-9
            or any(p.popen.poll() is not None for p in procs), deadline_s)
        wall = time.monotonic() - t0
        if not done or any(p.popen.poll() is not None for p in procs):
            for p in procs:
                say(f'--- {p.name} (exit {p.popen.poll()}) ---\n{p.tail()}')
            say(f'demo: the path time did not reach {end:.3f} s within {deadline_s:g} s')
            return 1
        rec.spin_until(lambda: False, 0.2)   # the last messages of the final tick
        path = loop_path(ctrl, rec.record.desired)
        live = live_metrics(rec.record, path, ctrl['q_ini'], a_true, periods, end=end,
                            truth_frame=sensor_frame)
        say(f'demo: {periods} periods in {wall:.2f} s of wall time; {live["samples"]} '
            f'controller steps matched to plant samples')
        say('demo: offline simulator, same parameters ...')
        offline = offline_metrics(ctrl, plant_params, periods, scenario,
                                  PRESETS[sensor] if sensor else None, sensor_frame)
        say()
        say(f'Live loop (two processes over DDS) vs offline simulator: {path_name}, '
            f'{periods} periods' + (', physics plant (MuJoCo)' if plant == 'physics_plant'
                                    else '')
            + (f'; sensor {sensor}' if sensor else '')
            + (f'; sensor frame {sensor_frame}, estimation: '
               f'{_named({n: ctrl.get(n) for n in LINEAR_FILTER})}'
               if sensor_frame is not None else '')
            + (': the true tip against x_d' if sensor or sensor_frame is not None else ''))
        table = format_comparison(live, offline)
        say(table)
        figure = write_figure(log_dir / 'run.png', rec.record, ctrl, a_true, periods,
                              f'Live run: {path_name}, {periods} periods', table,
                              truth_frame=sensor_frame)
        say(f'demo: figure {figure}')
        if render is not None:
            say(render_run(render, rec.record, plant_params, path, log_dir, path_name,
                           scenario))
        diag = next((v for k, v in rec.record.diagnostics.items()
                     if k.startswith('adaptive_tracker')), None)
        if results is not None:
            results.update(live=live, offline=offline, late_ticks=None if diag is None else
                           (diag[2].get('late_ticks'), diag[2].get('ticks')))
        if diag is not None:
            d = diag[2]
            say(f'controller diagnostics: {diag[1]}; ticks {d.get("ticks")}, late '
                f'{d.get("late_ticks")}, without new pose {d.get("ticks_without_new_pose")}, '
                f'saturated {d.get("saturated_commands")}, stale events {d.get("stale_events")}, '
                f'max tick gap {d.get("max_tick_gap_ms")} ms')
        pdiag = next((v for k, v in rec.record.diagnostics.items()
                      if k.startswith(plant_node)), None)
        if pdiag is not None:
            say(f'plant diagnostics: {pdiag[1]}; commands received '
                f'{pdiag[2].get("commands_received")}, expired (arm stopped) '
                f'{pdiag[2].get("commands_expired")}' + (
                    f'; real-time factor {pdiag[2].get("real_time_factor")}, steps behind '
                    f'{pdiag[2].get("steps_behind")}, torque-saturated steps '
                    f'{pdiag[2].get("torque_saturated_steps")}'
                    if plant == 'physics_plant' else ''))
        say()
        checks = [
            (live['max_e_after'] < tol_after,
             f'live max |e| after the first period < {tol_after * 1e3:g} mm'),
            (abs(live['max_e'] - offline['max_e']) < TOL_PEAK,
             f'live and offline peak |e| agree within {TOL_PEAK * 1e3:g} mm'),
            (live['a_err'] < TOL_A * math.dist(ctrl['a_nominal'], a_true),
             f'live a_hat moved at least {1 - TOL_A:.0%} of the way from nominal to true'),
        ]
        # Stop: SIGINT to both process groups, controller first (its last command is zero).
        for p in procs:
            code, seconds = p.stop(signal.SIGINT, 10.0)
            checks.append((code == 0, f'{p.name} exits with code 0 on SIGINT '
                                      f'(code {code}, {seconds:.2f} s)'))
        rec.spin_until(lambda: rec.record.command is not None
                       and not any(rec.record.command), 5.0)
        last = rec.record.command
        checks.append((last is not None and all(v == 0.0 for v in last),
                       f'last controller command is zero ({last})'))
        if recorder is not None:       # last: it records the stop too
            code, seconds = recorder.stop(signal.SIGINT, 10.0)
            checks.append((code == 0 and 'closed' in recorder.tail(),
                           f'recorder exits with code 0 on SIGINT and finishes {recording} '
                           f'(code {code}, {seconds:.2f} s)'))
            say(f'demo: the same table from the recording: python -m '
                f'adaptive_tracker.tools.analyze {recording} --periods {periods}')
        for ok, text in checks:
            say(f'[{"ok" if ok else "FAIL"}] {text}')
            if not ok:
                failures.append(text)
        return 1 if failures else 0
    finally:
        for p in procs + ([recorder] if recorder else []):
            if p.popen.poll() is None:
                p.stop(signal.SIGINT, 10.0)
            p.kill()
        rec.close()


def run_many(path_name: str, arms: int, periods: int, domain: int, log_dir: Path,
             deadline_s: float, out=sys.stdout) -> int:
    """Run ``arms`` loops in /arm1 ... /armN at the file's rate; print each arm; 0 if all ok.

    Each arm passes when it tracked all periods, its max |e| after the first period is under
    the demo's bound, and its processes exit with code 0 on SIGINT.
    """
    import yaml

    from adaptive_tracker.tools import multi_arm

    def say(text=''):
        print(text, file=out, flush=True)

    params_file = find_params_file(CONFIGS[path_name])
    data = yaml.safe_load(params_file.read_text())
    rate = float(multi_arm.node_parameters(data, 'adaptive_tracker').get('rate_hz', 500.0))
    tol = TOL_AFTER if load_scenario(params_file) is None else TOL_AFTER_ROBOT
    say(f'demo: {arms} arm(s) on {path_name} ({params_file}), {rate:g} Hz, {periods} periods; '
        f'ROS_DOMAIN_ID={domain}; output in {log_dir}')
    r = multi_arm.run_arms(arms, rate, periods, domain, log_dir, params_file, start_node,
                           deadline_s=max(deadline_s, 60.0 + 10.0 * arms))
    say(multi_arm.format_result(r))
    failures = 0
    for ns, a in r['per_arm'].items():
        ok = a.get('max_e_after', math.inf) < tol
        failures += not ok
        say(f'[{"ok" if ok else "FAIL"}] {ns}: max |e| after the first period < '
            f'{tol * 1e3:g} mm')
    codes = r.get('exit_codes', {})
    clean = bool(codes) and all(c == 0 for c in codes.values())
    say(f'[{"ok" if clean else "FAIL"}] every plant and controller exits with code 0 on '
        f'SIGINT ({codes})')
    return 0 if r.get('completed') and not failures and clean else 1


def main(argv=None) -> int:
    """Command line of ``scripts/run`` and the ``demo`` executable."""
    ap = argparse.ArgumentParser(prog='demo', description=__doc__.split('\n')[0])
    ap.add_argument('path', nargs='?', choices=tuple(CONFIGS), default='circle')
    ap.add_argument('--periods', type=int, default=3)
    ap.add_argument('--domain', type=int, default=None,
                    help='ROS_DOMAIN_ID (default: ADAPTIVE_TRACKER_DEMO_DOMAIN or random)')
    ap.add_argument('--deadline', type=float, default=120.0,
                    help='give up if the path time has not reached the end after this, s')
    ap.add_argument('--out', type=Path, metavar='DIR',
                    help='node logs and the figure (default: runs/<path>-<date>-<time>)')
    ap.add_argument('--record', type=Path, metavar='DIR',
                    help='record the loop to DIR/<path>_<date>-<time>.mcap (recorder node)')
    ap.add_argument('--params', type=Path, metavar='FILE',
                    help='parameter file loaded by the controller after the config, e.g. '
                         'runs/tune/tuned.yaml from python -m adaptive_tracker.sim.tune')
    ap.add_argument('--physics', action='store_true',
                    help='the physics plant (physics_plant: MuJoCo, inertia, gravity, a joint '
                    'velocity servo) in place of the kinematic one')
    ap.add_argument('--render', type=Path, metavar='FILE.png',
                    help='with --physics: draw the run in MuJoCo as a PNG strip of frames '
                    '(headless, needs Debian libegl1)')
    ap.add_argument('--key', type=Path, metavar='FILE',
                    help='sign the commands: FILE (python -m adaptive_tracker.tools.security '
                    'keygen FILE) as command_key_file of controller and plant')
    ap.add_argument('--sensor', choices=tuple(PRESETS), default=None,
                    help="the plant's ee_pose from this sensor class (core/sensor.py); the "
                    'table is then of the true tip (ee_pose_true)')
    ap.add_argument('--sensor-stamp-error', type=float, default=0.0, metavar='S',
                    help="the plant's sensor stamps S s off the true instant (issue 25)")
    ap.add_argument('--sensor-frame-rpy', type=float, nargs=3, default=(0.0, 0.0, 0.0),
                    metavar=('R', 'P', 'Y'), help="the plant's sensor frame turned so in the "
                    'base (rad; the path is given in it); the table is of the true tip')
    ap.add_argument('--sensor-frame-xyz', type=float, nargs='+', default=(0.0, 0.0, 0.0),
                    metavar='X', help="the plant's sensor frame's origin in the base (m)")
    add_estimate_flags(ap, 'the controller')
    ap.add_argument('--baseline', action='store_true',
                    help='with sensor errors: then run the same loop on a calibrated sensor '
                    'with the estimation off, and print the live figures of both side by '
                    "side: the live loop's own floor on this machine (issue 25)")
    ap.add_argument('--arms', type=int, metavar='N',
                    help='N loops at once, each plant and controller in its namespace /arm1 ... '
                    '/armN (tools/multi_arm.py, launch/multi_arm.launch.py); prints each arm')
    args = ap.parse_args(argv)
    if args.periods < 1:
        ap.error('--periods must be >= 1')
    if args.arms is not None:
        if args.physics or args.record or args.params or args.key:
            ap.error('--arms runs kinematic plants with the config file alone: no --physics, '
                     '--record, --params or --key')
        if not 1 <= args.arms <= 64:
            ap.error('--arms must be between 1 and 64')
        if args.periods < 2:
            ap.error('--arms needs --periods >= 2 (the error after the first period)')
    if args.params is not None and not args.params.is_file():
        ap.error(f'--params {args.params}: no such file')
    if args.render is not None:
        if not args.physics:
            ap.error('--render needs --physics')
        if args.render.suffix.lower() != '.png':
            ap.error('--render writes a PNG strip (FILE.png): a video would need an encoder '
                     '(ffmpeg) the project does not pin')
    frame = SensorFrame(args.sensor_stamp_error, tuple(args.sensor_frame_xyz),
                        tuple(args.sensor_frame_rpy))
    calibration = estimate_flags(args)
    if args.arms is not None and (calibration or not frame.exact):
        ap.error('--arms runs the config file alone: no sensor errors or estimates')
    if args.baseline and (frame.exact and not calibration or args.arms is not None):
        ap.error('--baseline compares a run with sensor errors or estimates to the calibrated '
                 'loop without them: give --sensor-* or --estimate-* (and no --arms)')
    domain = pick_domain() if args.domain is None else args.domain
    out = args.out or Path('runs') / f'{args.path}-{time.strftime("%Y%m%d-%H%M%S")}'
    out.mkdir(parents=True, exist_ok=True)
    if args.arms is not None:
        return run_many(args.path, args.arms, args.periods, domain, out, args.deadline)
    options = dict(plant='physics_plant' if args.physics else 'plant',
                   overlay=args.params.resolve() if args.params else None,
                   key_file=args.key.resolve() if args.key else None, sensor=args.sensor)
    try:
        first: Dict = {}
        code = run_demo(args.path, args.periods, domain, out, args.deadline,
                        record_dir=args.record, render=args.render,
                        sensor_frame=None if frame.exact else frame, calibration=calibration,
                        results=first, **options)
        if not args.baseline or code != 0 and not first:
            return code
        print('\ndemo: the baseline: the same loop, sensor calibrated, estimation off ...',
              flush=True)
        base: Dict = {}
        (out / 'baseline').mkdir(exist_ok=True)
        code_base = run_demo(args.path, args.periods, domain, out / 'baseline', args.deadline,
                             calibration=LINEAR_FILTER, results=base,
                             **options)
        if base:
            print(format_baseline(first, base))
        return code or code_base
    except KeyboardInterrupt:
        print('demo: interrupted; nodes stopped', file=sys.stderr)
        return 130


if __name__ == '__main__':
    sys.exit(main())
