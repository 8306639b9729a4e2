"""The kinematic plant's integration step, shared by the offline simulator and the plant node."""

from typing import List, Sequence


def plant_step(q: Sequence[float], u: Sequence[float], dt: float) -> List[float]:
    """Kinematic plant q_dot = u with u held over dt: exact, q + u dt."""
    return [qi + ui * dt for qi, ui in zip(q, u)]
