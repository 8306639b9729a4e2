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


class PositionHighPass:
    """Lambda p / (p + lambda) of a vector signal, started at zero output."""

    __slots__ = ('lam', 'z')

    def __init__(self, lam: float, x0: List[float]):
        self.lam = lam
        self.z = list(x0)

    def update(self, x: List[float], h: float) -> List[float]:
        """Advance by ``h`` seconds to input ``x``; return lambda (x - z)."""
        b = math.exp(-self.lam * h)
        lam, z = self.lam, self.z
        out = []
        for i, xi in enumerate(x):
            zi = b * z[i] + (1.0 - b) * xi
            z[i] = zi
            out.append(lam * (xi - zi))
        return out
