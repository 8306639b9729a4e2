"""The sensor table of docs/derivation.md, section 11: each sensor class, raw and fused.

``python -m adaptive_tracker.sim.sensors [--rate HZ] [--path circle|cardioid]``: the paper's
planar arm with the law's defaults (``LawConfig()``), smooth start, 3 periods; for each sensor
the true tip against x_d in the 3rd period (max and RMS) and |a_hat - a| at the end, with the
law on the raw samples (``sensor_fusion`` off), on the linear tip filter's estimate (the
sensor's calibration not estimated, section 11) and on the defaults' (both estimated,
section 13).
"""

import argparse
import math
import sys
from typing import Dict, List, Tuple

from adaptive_tracker.core import params
from adaptive_tracker.core.law import LawConfig, LINEAR_FILTER
from adaptive_tracker.core.sensor import PRESETS, SensorSpec
from adaptive_tracker.sim import simulate

CASES: List[Tuple[str, SensorSpec]] = [
    ('ideal', PRESETS['ideal']),
    ('mocap (120 Hz, 5 ms, 0.1 mm)', PRESETS['mocap']),
    ('camera (30 Hz, 30 ms, 0.2 mm)', PRESETS['camera']),
    ('camera, 1 % outliers 1.5-4.5 cm', PRESETS['camera']._replace(outlier_rate=0.01)),
    ('camera, 60 ms latency', PRESETS['camera']._replace(latency=0.06)),
]


def case(spec: SensorSpec, fusion: bool, path: str = 'circle', rate_hz: float = 500.0,
         periods: int = 3, **changes) -> Dict[str, float]:
    """Run one case; return max and RMS true error in the last period (m), |a_hat - a| (m)."""
    tr = simulate.run(path, rate_hz=rate_hz,
                      config=LawConfig(sensor_fusion=fusion, **changes),
                      smooth_start=True, periods=periods, sensor=spec)
    T = simulate.make_path(path).period
    last = [math.hypot(*e) for e, s in zip(tr.e, tr.s) if s >= (periods - 1) * T - 1e-9]
    return {'max': max(last), 'rms': math.sqrt(sum(v * v for v in last) / len(last)),
            'a_err': math.dist(tr.a_hat[-1], params.PAPER_A_TRUE),
            'dropped': tr.outliers, 'made': tr.sensor_outliers}


def main(argv=None) -> int:
    """Print the table."""
    ap = argparse.ArgumentParser(prog='sensors', description=__doc__.split('\n')[0])
    ap.add_argument('--rate', type=float, default=500.0)
    ap.add_argument('--path', choices=('circle', 'cardioid'), default='circle')
    args = ap.parse_args(argv)
    print(f'Paper planar arm, {args.path}, {args.rate:g} Hz, LawConfig() defaults, smooth start, '
          '3 periods: true error in the 3rd period max / RMS (mm), |a_hat - a| (mm)')
    print('| sensor | raw samples | tip filter, estimation off | tip filter, defaults |\n'
          '|---|---|---|---|')
    for label, spec in CASES:
        cells = []
        for fusion, changes in ((False, {}), (True, LINEAR_FILTER), (True, {})):
            r = case(spec, fusion, args.path, args.rate, **changes)
            cell = f'{r["max"] * 1e3:.3f} / {r["rms"] * 1e3:.4f}, {r["a_err"] * 1e3:.2f}'
            if r['made']:
                cell += f' ({r["dropped"]} of {r["made"]} dropped)'
            cells.append(cell)
        print(f'| {label} | {" | ".join(cells)} |', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
