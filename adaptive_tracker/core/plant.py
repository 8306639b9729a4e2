"""The plant's integration steps, shared by the offline simulator and the plant node."""

import math
from typing import List, Sequence, Tuple


def plant_step(q: Sequence[float], u: Sequence[float], dt: float) -> List[float]:
    """Kinematic plant q_dot = u with u held over dt: exact, q + u dt."""
    return [qi + ui * dt for qi, ui in zip(q, u)]


def servo_step(q: Sequence[float], qdot: Sequence[float], u: Sequence[float], dt: float,
               time_constant: float) -> Tuple[List[float], List[float]]:
    """First-order joint velocity loop q_ddot = (u - q_dot) / T with u held over dt, exactly.

    T = ``time_constant`` = 1 / (2 pi f) for a loop of bandwidth f; T = 0 is the kinematic
    plant (q_dot = u at once).  With beta = exp(-dt / T):
    q_dot(dt) = u + (q_dot(0) - u) beta,  q(dt) = q(0) + u dt + (q_dot(0) - u) T (1 - beta).
    Returns (q, q_dot) at the end of the step.
    """
    if time_constant <= 0.0:
        return plant_step(q, u, dt), list(u)
    one_minus = -math.expm1(-dt / time_constant)           # 1 - beta, accurate for small dt
    lag = time_constant * one_minus
    q_new = [qi + ui * dt + (vi - ui) * lag for qi, vi, ui in zip(q, qdot, u)]
    v_new = [ui + (vi - ui) * (1.0 - one_minus) for vi, ui in zip(qdot, u)]
    return q_new, v_new


def servo_time_constant(servo_hz: float) -> float:
    """Return T = 1 / (2 pi f) of a first-order loop of bandwidth ``servo_hz``; 0 for f = 0."""
    if not (math.isfinite(servo_hz) and servo_hz >= 0.0):
        raise ValueError(f'servo bandwidth must be a finite number >= 0 Hz, got {servo_hz!r}')
    return 0.0 if servo_hz == 0.0 else 1.0 / (2.0 * math.pi * servo_hz)
