"""What both nodes share: parameters declared from the table, and a signal-safe main loop.

Parameters
    :func:`declare_table` declares every row of a ``params`` table with a
    ``ParameterDescriptor`` (description with unit, range, read-only) after
    coercing integer overrides from YAML or the command line to doubles; a
    pre-set callback (:func:`coerce_parameters`) does the same for
    ``ros2 param set /node k1 2``.

Shutdown
    rclpy's default SIGINT handler shuts the context down before ``finally``
    runs, so a node could not send its last zero command. :func:`run_node`
    initialises rclpy without its handlers, installs its own for SIGINT and
    SIGTERM that only set a flag, spins until the flag is set, then lets the
    node publish its last messages (``node.on_shutdown()``) while the context
    is still valid, destroys it and returns the exit code.

Scheduling
    A node with ``realtime_priority`` > 0 has every thread (its executor's and the DDS
    threads that receive its samples) put under SCHED_FIFO by :func:`run_node`
    (:func:`set_realtime_priority`) once its executor exists.
"""

from array import array
import faulthandler
import os
import signal
from typing import Any, Callable, Dict, Iterable, List, Optional, Sequence

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.lifecycle import LifecycleNode
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions

from adaptive_tracker.core.params import FROM_ROBOT, ParamSpec
from adaptive_tracker.core.robots import load_robot, Robot, RobotError

# Parameters rclpy or a launch system may set on any node: not ours to refuse.
FOREIGN_PARAMETERS = ('use_sim_time', 'start_type_description_service')


class ConfigError(ValueError):
    """A parameter given at start-up is unknown or not acceptable; the message names it."""


def descriptor(spec: ParamSpec) -> ParameterDescriptor:
    """Return the ROS descriptor of one table row: description (with unit), range, read-only."""
    text = spec.description + (f' [{spec.unit}]' if spec.unit else '')
    d = ParameterDescriptor(description=text, read_only=spec.read_only)
    if spec.choices:
        d.additional_constraints = 'one of: ' + ', '.join(spec.choices)
    kind = spec.kind
    if spec.lo is not None and spec.hi is not None:
        if kind == 'integer':
            d.integer_range = [IntegerRange(
                from_value=int(spec.lo), to_value=int(spec.hi), step=0)]
        elif kind in ('double', 'double[]'):
            # rclpy enforces the range for scalar doubles; for arrays the node checks every
            # element, and the range here tells `ros2 param describe` users.
            d.floating_point_range = [FloatingPointRange(
                from_value=float(spec.lo), to_value=float(spec.hi), step=0.0)]
            if kind == 'double[]':
                d.additional_constraints = 'range applies to every element'
    return d


def coerce(spec: Optional[ParamSpec], param: Parameter) -> Parameter:
    """Return ``param`` as a double (array) if it is an integer (array) and the table says double.

    Anything else is returned unchanged.
    """
    if spec is None:
        return param
    kind, ptype = spec.kind, param.type_
    if kind == 'double' and ptype == Parameter.Type.INTEGER:
        return Parameter(param.name, Parameter.Type.DOUBLE, float(param.value))
    if kind == 'double[]' and ptype == Parameter.Type.INTEGER_ARRAY:
        return Parameter(param.name, Parameter.Type.DOUBLE_ARRAY,
                         array('d', [float(v) for v in param.value]))
    return param


def plain(value: Any) -> Any:
    """Return a parameter value as the table's Python type (arrays become tuples)."""
    if isinstance(value, (list, tuple, array)):
        return tuple(value)
    return value


def coerce_parameters(table: Dict[str, ParamSpec]) -> Callable[[List[Parameter]], List[Parameter]]:
    """Return a pre-set callback that accepts an integer for a double (``ros2 param set``)."""
    def callback(parameters: List[Parameter]) -> List[Parameter]:
        return [coerce(table.get(p.name), p) for p in parameters]
    return callback


def check_parameters(table: Dict[str, ParamSpec],
                     parameters: Iterable[Parameter]) -> Optional[str]:
    """Return why any of ``parameters`` is not acceptable by the table, or None."""
    for p in parameters:
        spec = table.get(p.name)
        if spec is None:
            if p.name in FOREIGN_PARAMETERS:
                continue
            return f'unknown parameter {p.name!r}'
        if p.type_ == Parameter.Type.NOT_SET:
            return f'{p.name} cannot be unset'
        why = spec.check(plain(p.value))
        if why:
            return why
    return None


def parameter_overrides(node) -> Dict[str, Parameter]:
    """Return the node's start-up overrides (``--params-file``, ``-p``, ``parameter_overrides=``).

    The one use of private rclpy API in the package: rclpy (7.1.6, ROS 2 Jazzy) offers no
    public accessor for the overrides, and they must be read before ``declare_parameter`` to
    refuse misspelt names and written to coerce YAML integers to doubles, which the typed
    declaration would otherwise reject. ``test_params_table.py::
    test_parameter_overrides_still_reach_rclpy`` fails loudly if rclpy changes underneath.
    """
    overrides = getattr(node, '_parameter_overrides', None)
    if not isinstance(overrides, dict):
        raise ConfigError('this rclpy has no Node._parameter_overrides dict (written for rclpy '
                          '7.1.6): adaptive_tracker.nodes.support.parameter_overrides needs '
                          'updating')
    return overrides


def load_robot_parameters(node, table: Sequence[ParamSpec]) -> Robot:
    """Load the robot the start-up overrides name (``robot`` / ``robot_description``).

    Read before any declaration, so that the parameters that default to the robot
    (``params.FROM_ROBOT``) can be declared with the robot's values. Raises ConfigError
    naming the problem (a bad description: malformed XML, an unknown link, ...).
    """
    overrides = parameter_overrides(node)
    by_name = {s.name: s for s in table}

    def value(name):
        p = overrides.get(name)
        v = by_name[name].default if p is None else p.value
        if not isinstance(v, str):
            raise ConfigError(f'parameter {name} must be a string, got {v!r}')
        return v or None
    try:
        return load_robot(value('robot'), robot_description=value('robot_description'),
                          base_link=value('base_link'), tip_link=value('tip_link'))
    except RobotError as err:
        source = 'robot_description' if value('robot_description') else \
            f'robot {value("robot") or "planar4"!r}'
        raise ConfigError(f'bad robot description ({source}): {err}') from None


def robot_defaults(robot: Robot, table: Sequence[ParamSpec]) -> Dict[str, Any]:
    """Return {parameter: the robot's value} for the table's parameters in FROM_ROBOT."""
    names = {s.name for s in table}
    return {p: tuple(getattr(robot, attr)) for p, attr in FROM_ROBOT.items() if p in names}


def explicit_parameters(node) -> frozenset:
    """Return the names set at start-up (--params-file, -p, parameter_overrides=)."""
    return frozenset(parameter_overrides(node))


def declare_table(node, table: Sequence[ParamSpec],
                  defaults: Optional[Dict[str, Any]] = None) -> Dict[str, Any]:
    """Declare every row of ``table`` on ``node``; return {name: value} as Python values.

    Overrides (``--params-file``, ``-p``, ``parameter_overrides=``) that name no row are
    refused (a misspelt gain must not silently run with its default), and integer overrides
    of double parameters are coerced. ``defaults`` replace the table's defaults (the robot's
    joint names, nominal lengths, home pose). Raises ConfigError naming the parameter.
    """
    defaults = defaults or {}
    by_name = {s.name: s for s in table}
    overrides = parameter_overrides(node)
    unknown = sorted(n for n in overrides
                     if n not in by_name and n not in FOREIGN_PARAMETERS
                     and not n.startswith('qos_overrides.'))
    if unknown:
        raise ConfigError(f'unknown parameter(s) for node {node.get_name()}: '
                          f'{", ".join(unknown)}; known: {", ".join(by_name)}')
    for name, p in list(overrides.items()):
        overrides[name] = coerce(by_name.get(name), p)
    values = {}
    for spec in table:
        default = defaults.get(spec.name, spec.default)
        default = list(default) if isinstance(default, tuple) else default
        try:
            p = node.declare_parameter(spec.name, default, descriptor(spec))
        except Exception as err:  # rclpy raises several types; all mean: refused value
            raise ConfigError(f'parameter {spec.name}: {err}') from None
        values[spec.name] = plain(p.value)
    return values


def events_executor() -> bool:
    """Return True unless ``ADAPTIVE_TRACKER_EXECUTOR=single`` asks for the single-threaded one."""
    return os.environ.get('ADAPTIVE_TRACKER_EXECUTOR', 'events') != 'single'


def make_executor(context=None):
    """Return the executor the node processes spin: rclpy's EventsExecutor by default.

    Measured here (2 shared vCPUs), plant at 1 kHz and controller at 500 Hz closing the loop:
    SingleThreadedExecutor 44 % + 67 % CPU, EventsExecutor 31 % + 33 %; in one process
    97 % against 46 %. On a loaded machine the difference decides whether ticks are late.
    ``ADAPTIVE_TRACKER_EXECUTOR=single`` selects the SingleThreadedExecutor.
    """
    if not events_executor():
        return SingleThreadedExecutor(context=context)
    from rclpy.experimental import EventsExecutor
    return EventsExecutor(context=context)


def clock_ns(clock) -> Callable[[], int]:
    """Return a function that reads ``clock`` (an rclpy Clock) in integer nanoseconds.

    ``clock.now().nanoseconds`` builds an rclpy ``Time`` (argument checks, a clock-type
    lookup) for every read: 13 us against 2-3 us for the read itself on the 2-vCPU VM
    (docs/performance.md, section (h)); the controller reads its clock once a tick and once
    a received message. The fast path uses ``Clock.handle``, which rclpy 7.1.6 documents as
    internal (under the same lock as ``now()``); where it is missing, ``now()`` is used.
    ``test_monitor_rate.py::test_clock_ns_reads_the_node_clock`` checks both agree.
    """
    handle = getattr(clock, 'handle', None)
    if handle is None or not hasattr(handle, 'get_now'):
        return lambda: clock.now().nanoseconds

    def read() -> int:
        with handle:
            return handle.get_now().nanoseconds
    return read


class StopFlag:
    """Set by SIGINT/SIGTERM; truthy once a signal arrived."""

    def __init__(self):
        self.signum = 0

    def __call__(self, signum, frame):
        """Record ``signum`` (the signal handler)."""
        self.signum = signum

    def __bool__(self):
        return self.signum != 0


def set_realtime_priority(priority: int, pid: Optional[int] = None) -> int:
    """Put every thread of process ``pid`` (this one) under SCHED_FIFO ``priority``.

    Threads created later inherit the policy of their creator. Returns how many threads
    were set; raises OSError (EPERM without CAP_SYS_NICE or an rtprio limit) on the first
    that refuses, after putting back the normal scheduler on those already set.
    """
    tasks = f'/proc/{pid or os.getpid()}/task'
    done = []
    try:
        for tid in sorted(int(t) for t in os.listdir(tasks)):
            try:
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
            except ProcessLookupError:
                continue                      # the thread ended meanwhile
            done.append(tid)
    except OSError:
        for tid in done:
            try:
                os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
            except OSError:
                pass
        raise
    return len(done)


def apply_realtime_priority(node) -> str:
    """Apply the node's ``realtime_priority`` parameter; return the scheduler it runs under."""
    if not node.has_parameter('realtime_priority'):
        return 'SCHED_OTHER'
    priority = node.get_parameter('realtime_priority').value
    if not priority:
        return 'SCHED_OTHER'
    try:
        n = set_realtime_priority(priority)
    except OSError as err:
        node.get_logger().warning(
            f'realtime_priority {priority} refused ({err.strerror}): the node runs under the '
            'normal scheduler. Run it with CAP_SYS_NICE (e.g. as root) or give the user an '
            'rtprio limit (/etc/security/limits.conf: "USER - rtprio 99"), or set '
            'realtime_priority 0')
        return 'SCHED_OTHER (realtime_priority refused)'
    node.get_logger().info(f'SCHED_FIFO priority {priority} on the {n} threads of the node')
    return f'SCHED_FIFO {priority}'


def _lifecycle_state(node) -> str:
    """Return a lifecycle node's state label ('' for a plain node)."""
    return getattr(node, 'lifecycle_state', '') if isinstance(node, LifecycleNode) else ''


def run_node(make_node: Callable[[], Any], args=None, *, logger_name: str) -> int:
    """Initialise rclpy, spin ``make_node()`` until SIGINT/SIGTERM, shut down cleanly.

    The node may define ``on_shutdown()``: called after the last spin while its publishers
    still work. A lifecycle node (the controller) takes its shutdown transition there
    instead (it sends its zero command), and the process also ends once it is finalized
    (``ros2 lifecycle set <node> shutdown``: it cannot come back). Returns the exit code:
    0 after a signal or a shutdown transition, 1 if the node refused its configuration.
    """
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    # SIGUSR1 writes every thread's stack to stderr: what a process that does not stop is
    # doing (tools dump a hung node's stacks into its log before they kill it)
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    stop = StopFlag()
    previous = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
    node = None
    code = 0
    try:
        node = make_node()
        executor = make_executor()
        executor.add_node(node)
        node.scheduler = apply_realtime_priority(node)
        while not stop and rclpy.ok() and _lifecycle_state(node) != 'finalized':
            executor.spin_once(timeout_sec=0.1)
    except ConfigError as err:
        rclpy.logging.get_logger(logger_name).fatal(str(err))
        code = 1
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None and rclpy.ok():
            if isinstance(node, LifecycleNode):
                if _lifecycle_state(node) != 'finalized':
                    try:
                        node.trigger_shutdown()
                    except Exception as err:  # noqa: BLE001 -- rclpy's RCLError is private
                        rclpy.logging.get_logger(logger_name).error(f'shutdown: {err}')
                else:
                    rclpy.logging.get_logger(logger_name).info('finalized: exiting')
            elif getattr(node, 'on_shutdown', None) is not None:
                node.on_shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        for s, h in previous.items():
            signal.signal(s, h)
    return code
