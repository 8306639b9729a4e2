"""The filters of Eqs. (4)-(6) and (12), realised without differentiating x.

Eq. (4) filters the task velocity, y = lambda x_dot / (p + lambda), with
y(0) = 0; Eq. (6) filters the regressor the same way, W = lambda Y_k /
(p + lambda), with W(0) = 0.  Since x_dot = Y_k a and Y_k = dPhi/dt (see
kinematics), both are lambda (p / (p + lambda)) applied to a position:

    y = lambda (x - z),    z = lambda x / (p + lambda),    z(0) = x(0)
    W = lambda (Phi - Z),  Z = lambda Phi / (p + lambda),  Z(0) = Phi(q(0))

which needs no derivative of the measurement.  Both low-passes are stepped
with the exact factor exp(-lambda h) for the actual elapsed time h, so
W a = y holds to rounding at every step for a constant a (and a constant
offset of x cancels), the property the update law (26d) relies on.
"""

import math
from typing import List

import numpy as np

from adaptive_tracker.core.kinematics import jit


@jit
def high_pass(low, signal, lam, h, out):
    """Advance the low-pass state ``low`` by h s to ``signal``; out = lambda (signal - low).

    Any shape (the law passes Phi as m x l, x as m); ``low`` is updated in place.
    """
    b = math.exp(-lam * h)
    flat_low, flat_in, flat_out = low.reshape(-1), signal.reshape(-1), out.reshape(-1)
    for i in range(flat_low.size):
        low_i = b * flat_low[i] + (1.0 - b) * flat_in[i]
        flat_low[i] = low_i
        flat_out[i] = lam * (flat_in[i] - low_i)


class PositionHighPass:
    """Lambda p / (p + lambda) of a vector signal, started at zero output."""

    __slots__ = ('lam', 'z')

    def __init__(self, lam: float, x0: List[float]):
        self.lam = lam
        self.z = np.array(x0, dtype=float)

    def update(self, x: List[float], h: float) -> List[float]:
        """Advance by ``h`` seconds to input ``x``; return lambda (x - z)."""
        out = np.empty_like(self.z)
        high_pass(self.z, np.asarray(x, dtype=float), self.lam, h, out)
        return out.tolist()
