"""``position``: successive on-line linearization in absolute states (paper V).

At every step the Euler model is linearized into ``s+ = A s + B beta + c`` with
``c = f(s0, u0) - A s0 - B u0`` (the paper's K term; its eqs. 23-27 have sign and shape errors,
see :meth:`rmpc_cli.plant.Bicycle.jacobians`). ``linearize="current"`` uses the measured state
and the last applied input for the whole horizon (the paper); ``"trajectory"`` linearizes each
horizon step along the nominal trajectory obtained by re-simulating the Euler model from the
measured state under the previous plan shifted by one (an LTV model per step).

Fast path: the linearization depends only on the heading and input of each operating point,
so the whole model sequence is a few vectorized numpy calls
(:meth:`rmpc_cli.plant.Bicycle.linearize_along`), condensed by
:func:`rmpc_cli.controllers.condensed.propagate`.
"""

from __future__ import annotations

import numpy as np

from rmpc_cli.controllers.base import HorizonController, local_state
from rmpc_cli.controllers.condensed import CondensedQP, Horizon, propagate
from rmpc_cli.plant import FloatArray
from rmpc_cli.references.base import Window


class PositionMPC(HorizonController):
    """Successive-linearization MPC in (x, y, psi)."""

    linearize = "current"

    def reset(self, state: FloatArray, beta: float) -> None:
        super().reset(state, beta)
        self._hz = Horizon(self.p, self.m)
        self._inputs = self._hz.augmented(self._hz.blocking)
        self._shift = np.minimum(np.arange(self.p) + 1, self.m - 1)
        # Euler headings psi_0..psi_{p-1} = psi0 + strict-lower sum of ts V / l_r sin(beta)
        self._heading_sum = self._hz.strict * (self.ts * self.bike.speed / self.bike.lr)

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
        return plan[self._shift]

    def condensed_matrices(self, measured: FloatArray, window: Window,
                           solver: CondensedQP) -> tuple[FloatArray, FloatArray]:
        psi0 = float(measured[2])
        z0 = (0.0, 0.0, psi0)
        if self.linearize == "trajectory":
            if self.plan is not None:
                inputs = self.nominal_inputs()
            else:
                inputs = np.full(self.p, self.u_prev)
            psi = self._heading_sum @ np.sin(inputs)
            psi += psi0
            ax, ay, b, cx, cy, cpsi = self.bike.linearize_along(psi, inputs, self.ts)
            x, y, p = propagate(self._hz, ax, ay, b, cx, cy, cpsi, z0, self._inputs)
        else:  # one model for the whole horizon
            sx, sy, sb, scx, scy, scp = self.bike.linearize_point(psi0, self.u_prev, self.ts)
            x, y, p = propagate(self._hz, sx, sy, sb, scx, scy, scp, z0, self._inputs)
        return solver.output_terms(x, y, p, window.points, window.headings, measured,
                                   self.u_prev)
