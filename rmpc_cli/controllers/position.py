"""``position``: successive on-line linearization in absolute states (paper V).

At every step the Euler model is linearized into ``s+ = A s + B beta + c`` with
``c = f(s0, u0) - A s0 - B u0`` (the paper's K term; its eqs. 23-27 have sign and shape errors,
see :meth:`rmpc_cli.plant.Bicycle.jacobians`). ``linearize="current"`` uses the measured state
and the last applied input for the whole horizon (the paper); ``"trajectory"`` linearizes each
horizon step along the nominal trajectory obtained by re-simulating the Euler model from the
measured state under the previous plan shifted by one (an LTV model per step).
"""

from __future__ import annotations

import numpy as np

from rmpc_cli.controllers.base import HorizonController, local_state
from rmpc_cli.plant import FloatArray


class PositionMPC(HorizonController):
    """Successive-linearization MPC in (x, y, psi)."""

    linearize = "current"

    def horizon_data(self, measured: FloatArray) -> tuple[FloatArray, FloatArray,
                                                          FloatArray, FloatArray]:
        z0 = local_state(measured)
        if self.linearize == "trajectory" and self.plan is not None:
            inputs = self.nominal_inputs()
        else:
            inputs = np.full(self.p, self.u_prev)
        a = np.empty((self.p, 3, 3))
        b = np.empty((self.p, 3))
        c = np.empty((self.p, 3))
        s = z0
        for i in range(self.p):
            a[i], b[i], c[i] = self.bike.affine(s, float(inputs[i]), self.ts)
            if self.linearize == "trajectory":
                s = self.bike.euler(s, float(inputs[i]), self.ts)
        return a, b, c, z0

    def nominal_inputs(self) -> FloatArray:
        """The previous plan shifted by one, blocked moves held: shape (p,), rad."""
        plan = self.plan
        assert plan is not None  # guarded by the caller
        shifted = np.append(plan[1:], plan[-1])
        idx = np.minimum(np.arange(self.p), self.m - 1)
        return shifted[idx]
