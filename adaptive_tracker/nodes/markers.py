"""RViz markers of the loop: functions from arrays to ``visualization_msgs/MarkerArray``.

The controller publishes them on ``~/markers`` at 10 Hz, in ``frame_id``, one marker per
namespace:

* ``desired_path``: one period of the core :class:`~adaptive_tracker.core.paths.Path` as a
  LINE_STRIP, sampled at s_k = k T / :data:`PATH_SAMPLES`, k = 0..PATH_SAMPLES (closed);
* ``measured_trace``: the measured tip over the last period (LINE_STRIP, :class:`TipTrace`);
* ``estimated_arm``: the arm drawn with the estimated lengths a_hat at the measured joint
  angles (LINE_STRIP base to tip, spheres at the joints);
* ``measured_tip``: the measured end-effector position (SPHERE). Its distance to the end of
  ``estimated_arm`` is the model error fk(q, a_hat) - x that the estimate leaves.
* with ``task: pose`` (issue 28), two triads (LINE_LIST, the frame's x, y, z axes in red,
  green, blue, :data:`AXIS_LENGTH` long): ``tool_orientation`` at the measured tip, the
  tool's orientation the law uses (R(q) of the joints, or ee_pose's with
  ``orientation_source: measured``), and ``desired_orientation`` at x_d, R_d, translucent.
  Their angle is the orientation error of ``tracking_error``'s last three entries.

Building a marker costs about 3 us per point in rclpy (construction plus the type check of
the ``points`` setter), so the path strip is built once and the trace keeps ready Point
objects, added at a decimated rate from the pose callback: a publication costs well under a
millisecond and runs on its own timer, never in the control tick.
"""

import collections
from typing import Iterable, List, Optional, Sequence, Tuple

from geometry_msgs.msg import Point, Vector3
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from adaptive_tracker.core.kinematics import PlanarArm, SerialArm
from adaptive_tracker.core.robot_model import chain_points

PATH_SAMPLES = 400     # segments of the desired path strip over one period
TRACE_SAMPLES = 150    # points of the measured trace over one period
LINE_WIDTH = 0.002     # m
SPHERE = 0.008         # m, diameter of the joint and tip spheres
NAMESPACES = ('desired_path', 'measured_trace', 'estimated_arm', 'measured_tip')
ORIENTATION_NAMESPACES = ('tool_orientation', 'desired_orientation')   # task pose
AXIS_LENGTH = 0.05     # m, each axis of an orientation triad
AXIS_COLORS = ((0.9, 0.1, 0.1), (0.1, 0.75, 0.1), (0.1, 0.3, 0.9))     # x, y, z
TRIAD_ALPHA = {'tool_orientation': 1.0, 'desired_orientation': 0.45}
COLORS = {'desired_path': (0.2, 0.7, 0.2, 1.0), 'measured_trace': (0.1, 0.3, 0.9, 1.0),
          'estimated_arm': (1.0, 0.55, 0.0, 1.0), 'measured_tip': (0.9, 0.1, 0.1, 1.0)}


def path_points(path, samples: int = PATH_SAMPLES) -> List[Tuple[float, float]]:
    """Return p(k T / samples) for k = 0..samples: one closed period of ``path``."""
    T = path.period
    return [path.position(k * T / samples) for k in range(samples + 1)]


def points(xy: Iterable[Sequence[float]]) -> List[Point]:
    """Return geometry_msgs/Point for positions (z = 0 for planar ones)."""
    return [Point(x=float(p[0]), y=float(p[1]), z=float(p[2]) if len(p) > 2 else 0.0)
            for p in xy]


def marker(ns: str, kind: int, pts: List[Point], scale: float) -> Marker:
    """Return a Marker of ``kind`` in namespace ``ns`` (id 0) with its colour; header empty."""
    m = Marker(ns=ns, id=0, type=kind, action=Marker.ADD)   # lifetime 0: until replaced
    m.pose.orientation.w = 1.0
    m.scale = Vector3(x=scale, y=scale, z=scale)
    m.color = ColorRGBA(**dict(zip('rgba', COLORS[ns])))
    m.points = pts
    return m


def triad(ns: str, origin: Sequence[float], R, length: float = AXIS_LENGTH) -> Marker:
    """Return a LINE_LIST of the frame R's axes from ``origin``: x red, y green, z blue.

    ``R``: 3 x 3, its columns the frame's axes in frame_id (a rotation matrix).
    """
    m = Marker(ns=ns, id=0, type=Marker.LINE_LIST, action=Marker.ADD)
    m.pose.orientation.w = 1.0
    m.scale = Vector3(x=LINE_WIDTH, y=LINE_WIDTH, z=LINE_WIDTH)
    o = [float(v) for v in origin]
    pts, colors = [], []
    for k in range(3):
        end = [o[i] + length * float(R[i][k]) for i in range(3)]
        pts += [Point(x=o[0], y=o[1], z=o[2]), Point(x=end[0], y=end[1], z=end[2])]
        c = ColorRGBA(**dict(zip('rgba', (*AXIS_COLORS[k], TRIAD_ALPHA[ns]))))
        colors += [c, c]
    m.points, m.colors = pts, colors
    m.color = colors[0]
    return m


class TipTrace:
    """The measured tip over the last period, at most one point per T / samples of stamp."""

    def __init__(self, period: float, samples: int = TRACE_SAMPLES):
        self._step_ns = int(period * 1e9 / samples)
        self._points = collections.deque(maxlen=samples + 1)
        self._last_ns: Optional[int] = None

    def add(self, stamp_ns: int, x: Sequence[float]) -> None:
        """Offer a measured position; kept if ``T / samples`` passed since the last kept one."""
        last = self._last_ns
        if last is not None and 0 <= stamp_ns - last < self._step_ns:
            return
        self._last_ns = stamp_ns
        self._points.append(Point(x=x[0], y=x[1], z=x[2] if len(x) > 2 else 0.0))

    def points(self) -> List[Point]:
        """Return the kept points, oldest first."""
        return list(self._points)


class LoopMarkers:
    """The controller's markers: the path strip (built once), the trace and the arm."""

    def __init__(self, path, frame_id: str, arm):
        """``arm``: the law's SerialArm (an int n: the planar arm of n links)."""
        self.frame_id = frame_id
        # a streamed reference (issue 11) has no period: no strip, a trace of the last 10 s
        periodic = getattr(path, 'periodic', True)
        self.trace = TipTrace(path.period if periodic else 10.0)
        self._arm = arm if isinstance(arm, SerialArm) else PlanarArm(arm)
        self._path = marker('desired_path', Marker.LINE_STRIP,
                            points(path_points(path)) if periodic else [], LINE_WIDTH)

    def build(self, stamp, q: Optional[Sequence[float]] = None,
              a_hat: Optional[Sequence[float]] = None,
              x: Optional[Sequence[float]] = None, tool=None,
              desired: Optional[Tuple[Sequence[float], object]] = None) -> MarkerArray:
        """Return the markers stamped ``stamp``; the arm and tip need q, a_hat and x.

        task pose: ``tool`` the tool's orientation (3 x 3) at the tip x, ``desired`` (x_d,
        R_d); each triad is drawn only when given.
        """
        out = [self._path,
               marker('measured_trace', Marker.LINE_STRIP, self.trace.points(), LINE_WIDTH)]
        if q is not None and a_hat is not None and x is not None:
            joints = points(chain_points(self._arm, q, a_hat))
            out.append(marker('estimated_arm', Marker.LINE_STRIP, joints, LINE_WIDTH))
            spheres = marker('estimated_arm', Marker.SPHERE_LIST, joints, SPHERE)
            spheres.id = 1
            out.append(spheres)
            tip = marker('measured_tip', Marker.SPHERE, [], SPHERE)
            tip.pose.position = points([x])[0]
            out.append(tip)
            if tool is not None:
                out.append(triad('tool_orientation', x, tool))
        if desired is not None:
            out.append(triad('desired_orientation', *desired))
        header = Header(stamp=stamp, frame_id=self.frame_id)
        for m in out:
            m.header = header
        return MarkerArray(markers=out)
