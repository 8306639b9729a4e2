"""The table of docs/derivation.md, section 13: the paper circle, an uncalibrated sensor.

``python -m adaptive_tracker.sim.calibration [--periods N] [--sensor PRESET]``: the paper's
planar arm, circle, 500 Hz, the law's defaults (``LawConfig()``), smooth start, an ideal
sensor otherwise (``--sensor PRESET``: that preset's rate, latency and noise); for each
sensor error the true tip (in the sensor frame) against the path in the last period
(max, mm), |a_hat - a| at the end (mm), the stamp error's estimate (ms) and the angle between
the estimated and the true frame (deg), with the calibration's estimation off and on.
``--timing``: the law's step time with the estimation off and on, side by side, and with both
estimated the time of one sample of the start's replay (``TipFilter._replay``).
``--lag``: issue 25's interplay with the servo-lag estimate: a first-order joint velocity
loop (``servo_hz``) and a stamp error together, both calibration estimates and
``estimate_actuator_lag`` on; each estimate against its truth.
"""

import argparse
import math
import sys
import time
from typing import Dict, List, Optional, Tuple

from adaptive_tracker.core import params
from adaptive_tracker.core.fusion import frame_matrix, REPLAY_CHUNK, rotation_angle
from adaptive_tracker.core.law import AdaptiveLaw, LawConfig, LINEAR_FILTER
from adaptive_tracker.core.sensor import PRESETS, SensorFrame, SensorSpec
from adaptive_tracker.sim import simulate

YAW3 = math.radians(3.0)
BOTH = {'estimate_sensor_frame': True, 'estimate_stamp_error': True}
#: what "estimation off" is, whatever LawConfig's defaults
OFF = LINEAR_FILTER
#: (label, sensor error, what the law estimates when on)
CASES: List[Tuple[str, SensorFrame, Dict[str, bool]]] = [
    ('calibrated, frame estimated', SensorFrame(), {'estimate_sensor_frame': True}),
    ('calibrated, stamp estimated', SensorFrame(), {'estimate_stamp_error': True}),
    ('calibrated, both estimated', SensorFrame(), BOTH),
    ('stamps 10 ms early', SensorFrame(-0.01), {'estimate_stamp_error': True}),
    ('stamps 20 ms late', SensorFrame(0.02), {'estimate_stamp_error': True}),
    ('frame turned 3 deg, shifted 5 cm', SensorFrame(0.0, (0.05, 0.0), (0.0, 0.0, YAW3)),
     {'estimate_sensor_frame': True}),
    ('stamps 10 ms early, both estimated', SensorFrame(-0.01), BOTH),
    ('stamps 20 ms late, both estimated', SensorFrame(0.02), BOTH),
    ('frame turned 3 deg, shifted 5 cm, both estimated',
     SensorFrame(0.0, (0.05, 0.0), (0.0, 0.0, YAW3)), BOTH),
]


def case(frame: SensorFrame, periods: int = 4, sensor: Optional[SensorSpec] = None,
         **changes) -> Dict[str, float]:
    """Run one case; return max true error in the last period (m), |a_hat - a| (m), estimates.

    ``stamp`` the stamp error's estimate (s), ``angle`` the frame's error (rad); ``sensor``
    the sensor's rate, latency and noise (None: ideal).
    """
    tr = simulate.run('circle', rate_hz=500.0, config=LawConfig(**{**OFF, **changes}),
                      smooth_start=True, periods=periods, sensor_frame=frame, sensor=sensor)
    T = simulate.make_path('circle').period
    last = [math.hypot(*e) for e, s in zip(tr.e, tr.s) if s >= (periods - 1) * T - 1e-9]
    cal = tr.calibration
    return {'max': max(last), 'a_err': math.dist(tr.a_hat[-1], params.PAPER_A_TRUE),
            'stamp': cal.stamp_error,
            'angle': rotation_angle(cal.rotation, frame_matrix(2, frame.rpy))}


def lag_case(servo_hz: float, stamp_error: float, periods: int = 4) -> Dict[str, float]:
    """Run the circle with a servo of ``servo_hz`` (0: none) and the stamp error; return both.

    The last period's max (m), the stamp error's estimate (s), the servo time constant's (s).
    The two are learnt from different data: the lag from the joints' velocity against the
    commands sent (AdaptiveLaw._identify), the stamp from the pose against the joints.
    """
    lag = []

    class Watched(AdaptiveLaw):
        def step(self, *args, **kw):
            out = super().step(*args, **kw)
            lag.append(self.actuator_lag_estimate)
            return out
    tr = simulate.run('circle', rate_hz=500.0, config=LawConfig(**BOTH), smooth_start=True,
                      periods=periods, sensor_frame=SensorFrame(stamp_error), servo_hz=servo_hz,
                      law_class=Watched)
    T = simulate.make_path('circle').period
    last = [math.hypot(*e) for e, s in zip(tr.e, tr.s) if s >= (periods - 1) * T - 1e-9]
    return {'max': max(last), 'stamp': tr.calibration.stamp_error, 'lag': lag[-1]}


def step_times(sensor: Optional[SensorSpec] = None, periods: int = 2,
               **changes) -> Tuple[float, float, Optional[float]]:
    """Time the law's step on a calibrated sensor's run; return its median and p99 (s).

    And the median time of a replayed sample (s; None if the start was not replayed): a
    call of ``TipFilter._replay`` over the samples it went through.
    """
    times: List[float] = []
    replayed: List[float] = []

    class Timed(AdaptiveLaw):
        def __init__(self, *args, **kw):
            super().__init__(*args, **kw)
            f = self.fusion
            replay = f._replay

            def timed():
                k0 = 0 if f._rp is None else f._rp[0]
                n = min(len(f._buffer), k0 + REPLAY_CHUNK) - k0
                t0 = time.perf_counter()
                replay()
                if n > 0:
                    replayed.append((time.perf_counter() - t0) / n)
            f._replay = timed

        def step(self, *args, **kw):
            t0 = time.perf_counter()
            out = super().step(*args, **kw)
            times.append(time.perf_counter() - t0)
            return out
    simulate.run('circle', rate_hz=500.0, config=LawConfig(**{**OFF, **changes}),
                 smooth_start=True, periods=periods, sensor_frame=SensorFrame(), sensor=sensor,
                 law_class=Timed)
    times.sort()
    replayed.sort()
    return (times[len(times) // 2], times[int(0.99 * len(times))],
            replayed[len(replayed) // 2] if replayed else None)


def main(argv=None) -> int:
    """Print the table."""
    ap = argparse.ArgumentParser(prog='calibration', description=__doc__.split('\n')[0])
    ap.add_argument('--periods', type=int, default=4)
    ap.add_argument('--sensor', choices=tuple(PRESETS), default='ideal',
                    help='the sensor preset (rate, latency, noise; default ideal)')
    ap.add_argument('--lag', action='store_true',
                    help='instead: the stamp error against the servo-lag estimate, a servo of '
                    '0, 10 and 20 Hz with stamps 0, 10 ms early and 20 ms late (both '
                    'estimated, estimate_actuator_lag on)')
    ap.add_argument('--timing', action='store_true',
                    help="instead: time the law's step with the estimation off, the stamp "
                    'estimated and both, side by side (calibrated sensor, 2 periods)')
    args = ap.parse_args(argv)
    spec = None if args.sensor == 'ideal' else PRESETS[args.sensor]
    if args.lag:
        print(f'Paper planar arm, circle, 500 Hz, ideal sensor, {args.periods} periods, both '
              'estimated and estimate_actuator_lag: max true error in the last period (mm), '
              'the stamp error estimate (ms), the servo time constant estimate (ms)')
        print('| servo | stamp error | last period | stamp estimate | time constant estimate '
              '|\n|---|---|---|---|---|')
        for hz in (0.0, 10.0, 20.0):
            for stamp in (0.0, -0.01, 0.02):
                r = lag_case(hz, stamp, args.periods)
                truth = f'{hz:g} Hz (T {1e3 / (2 * math.pi * hz):.2f} ms)' if hz else 'none'
                print(f'| {truth} | {stamp * 1e3:+.0f} ms | {r["max"] * 1e3:.4f} | '
                      f'{r["stamp"] * 1e3:+.3f} ms | {r["lag"] * 1e3:.2f} ms |', flush=True)
        return 0
    if args.timing:
        print(f"Paper planar arm, circle, 500 Hz, {args.sensor} sensor (calibrated): the law's "
              'step (ms), median and 99th percentile, in one run of each')
        for label, on in (('estimation off', {}),
                          ('stamp estimated', {'estimate_stamp_error': True}), ('both', BOTH)):
            med, p99, rp = step_times(spec, **on)
            print(f'{label}: {med * 1e3:.3f} ms, p99 {p99 * 1e3:.3f} ms' + (
                '' if rp is None else f'; a replayed sample {rp * 1e3:.3f} ms'), flush=True)
        return 0
    print(f'Paper planar arm, circle, 500 Hz, LawConfig() defaults, smooth start, '
          f'{args.sensor} sensor, '
          f'{args.periods} periods: max true error in the last period (mm), |a_hat - a| (mm); '
          'on: also the stamp error estimate (ms) and the frame error (deg)')
    print('| sensor | estimation off | estimation on |\n|---|---|---|')
    for label, frame, on in CASES:
        off = case(frame, args.periods, spec)
        r = case(frame, args.periods, spec, **on)
        print(f'| {label} | {off["max"] * 1e3:.4f}, {off["a_err"] * 1e3:.2f} | '
              f'{r["max"] * 1e3:.4f}, {r["a_err"] * 1e3:.2f}; {r["stamp"] * 1e3:.2f} ms, '
              f'{math.degrees(r["angle"]):.4f} deg |', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
