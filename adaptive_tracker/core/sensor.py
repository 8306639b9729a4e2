"""A task-space sensor: the tip position as motion capture, a camera or a laser tracker gives it.

One implementation for the offline simulator and both plant nodes (issue 24). The plant
offers its true tip position on every tick (``push``); the sensor samples it at
``rate_hz`` (0: every tick), adds Gaussian noise of ``noise_std`` per axis, replaces a
fraction ``outlier_rate`` of the samples by a wrong detection about ``outlier_size`` away in
a random direction, and releases each sample ``latency`` after its sampling instant
(``due``). A sample is stamped with its sampling instant, as camera and motion-capture
drivers stamp their exposure time.

Presets (``PRESETS``) carry the middle of each class's datasheet figures
(shared/FACTS.md): an explicit value wins over the preset's.
"""

import collections
import math
import random
from typing import Deque, Dict, List, Mapping, NamedTuple, Optional, Sequence, Tuple


class SensorFrame(NamedTuple):
    """A sensor's calibration errors (issue 25).

    Its stamps are the true sampling instant plus ``stamp_error`` (s), and it measures in its
    own frame, whose pose in the base is
    (``xyz``, ``rpy``) as a TF transform base -> sensor gives it: x_base = R x_sensor + xyz,
    so it reports x_sensor = R^T (x_base - xyz), R = R(``rpy``) (URDF fixed axes,
    core/fusion.frame_matrix; planar: yaw only and 2 entries of xyz), as the controller's
    ``sensor_frame_rpy`` means it.
    """

    stamp_error: float = 0.0
    xyz: Tuple[float, ...] = (0.0, 0.0, 0.0)
    rpy: Tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def exact(self) -> bool:
        """No error at all."""
        return not (self.stamp_error or any(self.xyz) or any(self.rpy))

    def apply(self, x: Sequence[float]) -> Tuple[float, ...]:
        """Return the base-frame position ``x`` in the sensor's frame: R^T (x - xyz)."""
        if not (any(self.xyz) or any(self.rpy)):
            return tuple(x)
        from adaptive_tracker.core.fusion import frame_matrix  # (numpy only when used)
        R = frame_matrix(len(x), self.rpy)
        d = [xi - float(pi) for xi, pi in zip(x, self.xyz)]
        return tuple(float(sum(R[j][i] * d[j] for j in range(len(x)))) for i in range(len(x)))


class SensorSpec(NamedTuple):
    """Rate (Hz, 0: every plant tick), latency (s), noise sigma per axis (m), outliers."""

    rate_hz: float = 0.0
    latency: float = 0.0
    noise_std: float = 0.0
    outlier_rate: float = 0.0
    outlier_size: float = 0.03


#: sensor classes: (rate Hz, latency s, sigma m), the table of issue 24
PRESETS: Dict[str, SensorSpec] = {
    'ideal': SensorSpec(),
    'mocap': SensorSpec(120.0, 0.005, 1e-4),
    'camera': SensorSpec(30.0, 0.030, 2e-4),
    'laser_tracker': SensorSpec(1000.0, 0.0015, 1.5e-5),
}

#: the node parameters that override a preset's field (None or absent: the preset's)
PARAM_FIELDS = (('sensor_rate_hz', 'rate_hz'), ('sensor_latency', 'latency'),
                ('noise_ee_std', 'noise_std'), ('sensor_outlier_rate', 'outlier_rate'),
                ('sensor_outlier_size', 'outlier_size'))


def resolve(preset: str, overrides: Mapping[str, Optional[float]]) -> SensorSpec:
    """Return the preset's spec with every override that is not None put in.

    ``overrides`` maps a field of SensorSpec (or a node parameter of ``PARAM_FIELDS``) to a
    value. Raises ValueError for an unknown preset or an out-of-range value.
    """
    if preset not in PRESETS:
        raise ValueError(f'unknown sensor preset {preset!r}; one of {", ".join(PRESETS)}')
    names = dict(PARAM_FIELDS)
    spec = PRESETS[preset]._asdict()
    for key, value in overrides.items():
        if value is not None:
            spec[names.get(key, key)] = float(value)
    out = SensorSpec(**spec)
    for name, value in out._asdict().items():
        if not (math.isfinite(value) and value >= 0.0):
            raise ValueError(f'sensor {name} must be a finite number >= 0, got {value!r}')
    if out.outlier_rate > 1.0:
        raise ValueError(f'sensor outlier_rate must be in [0, 1], got {out.outlier_rate!r}')
    return out


class Sensor:
    """Sample, corrupt and delay the true tip position; see the module docstring.

    Times are in seconds on the plant's clock. ``push(t, x, tag)`` offers the true position at
    ``t`` (call it every plant tick, t increasing); ``due(now)`` returns the samples released
    by ``now``, oldest first, as (stamp, x_measured, is_outlier, tag): ``tag`` (default t) is
    the caller's name for the true instant, e.g. its stamp in integer ns; ``stamp`` is t plus
    the frame's stamp error, x in the sensor's frame (``frame``, default exact).
    """

    def __init__(self, spec: SensorSpec, rng: Optional[random.Random] = None,
                 frame: Optional[SensorFrame] = None):
        self.spec = spec
        self.frame = frame or SensorFrame()
        self._rng = rng or random.Random(0)
        # the wrong detections from a stream of their own: the noise of every sample is the
        # same with and without them (a run with outliers is comparable with one without)
        self._rng_out = random.Random(self._rng.random())
        self._next = -math.inf          # next sampling instant
        self._queue: Deque[tuple] = collections.deque()
        self.n_samples = 0
        self.n_outliers = 0

    def reset_clock(self) -> None:
        """Forget the sampling phase and the samples in flight (a clock jump)."""
        self._next = -math.inf
        self._queue.clear()

    def push(self, t: float, x: Sequence[float], tag=None) -> None:
        """Offer the true tip position ``x`` at ``t``; sample it if a sampling instant came."""
        spec = self.spec
        if spec.rate_hz > 0.0:
            if t + 1e-9 < self._next:
                return
            period = 1.0 / spec.rate_hz
            # the next instant on the sensor's own grid (a late tick does not shift the grid)
            self._next = t + period if self._next == -math.inf or t - self._next > period \
                else self._next + period
        rng, odd = self._rng, self._rng_out
        x = self.frame.apply(x)
        if spec.noise_std > 0.0:
            x = tuple(xi + rng.gauss(0.0, spec.noise_std) for xi in x)
        else:
            x = tuple(x)
        outlier = spec.outlier_rate > 0.0 and odd.random() < spec.outlier_rate
        if outlier:
            d = [odd.gauss(0.0, 1.0) for _ in x]
            norm = math.sqrt(sum(v * v for v in d)) or 1.0
            size = spec.outlier_size * (0.5 + odd.random())    # 0.5-1.5 x the size
            x = tuple(xi + size * di / norm for xi, di in zip(x, d))
            self.n_outliers += 1
        self.n_samples += 1
        self._queue.append((t, t + self.frame.stamp_error, x, outlier,
                            t if tag is None else tag))

    def due(self, now: float) -> List[tuple]:
        """Return the samples whose latency has passed by ``now``, oldest first."""
        out = []
        queue, latency = self._queue, self.spec.latency
        while queue and queue[0][0] + latency <= now + 1e-9:
            out.append(queue.popleft()[1:])
        return out


class SensorStats:
    """What the receiver measures of a sensor: its rate and the age of each sample at receipt.

    ``add(received, age)`` per sample (s); ``summary()`` over the samples since the last
    summary: (rate Hz, age p50 s, age max s), None for what it has no sample for.
    """

    def __init__(self):
        self._received: List[float] = []
        self._ages: List[float] = []

    def add(self, received: float, age: float) -> None:
        """Book a sample received at ``received`` that was ``age`` old then."""
        self._received.append(received)
        self._ages.append(age)

    def summary(self) -> Tuple[Optional[float], Optional[float], Optional[float]]:
        """Return (rate, p50 age, max age) since the last summary, and start a new window."""
        rec, ages = self._received, self._ages
        rate = (len(rec) - 1) / (rec[-1] - rec[0]) if len(rec) > 1 and rec[-1] > rec[0] \
            else None
        p50 = sorted(ages)[len(ages) // 2] if ages else None
        peak = max(ages) if ages else None
        self._received, self._ages = rec[-1:], []
        return rate, p50, peak
