"""``baseline`` and ``weight_tuning``: linear MPC on the model linearized ONCE (paper IV).

The Euler model is linearized at the initial state and input (eq. 9 corrected: its third
row is ``[0 0 1]``, the Jacobian, not ``[1 0 0]``). The affine model is translation-invariant
in (x, y), so it is used as is in the local frame of every step.

Fast path: the model is LTI, so the sensitivities of the predicted x, y, psi to the moves are
constant and computed once at :meth:`LinearMPC.reset`; the free response is affine in the
measured heading (the only non-zero entry of the local initial state), so each step only
combines cached vectors with the reference window.
"""

from __future__ import annotations

import numpy as np

from rmpc_cli.controllers.base import HorizonController, local_state
from rmpc_cli.controllers.condensed import CondensedQP, Horizon, propagate
from rmpc_cli.plant import FloatArray
from rmpc_cli.references.base import Window


class LinearMPC(HorizonController):
    """LTI MPC: one affine model ``s+ = A s + B beta + c`` for the whole run."""

    def reset(self, state: FloatArray, beta: float) -> None:
        super().reset(state, beta)
        a, b, c = self.bike.affine(np.asarray(state, dtype=float), float(beta), self.ts)
        # c is taken with the operating point's position moved to the origin: (A - I) has
        # zero x and y columns, so c is the same in every translated frame.
        origin = np.array([0.0, 0.0, float(state[2])])
        c = self.bike.euler(origin, float(beta), self.ts) - a @ origin - b * float(beta)
        self._a = np.broadcast_to(a, (self.p, 3, 3)).copy()
        self._b = np.broadcast_to(b, (self.p, 3)).copy()
        self._c = np.broadcast_to(c, (self.p, 3)).copy()
        # fast path: constant sensitivities; the free response is affine in the measured
        # heading psi0 (the local initial state is (0, 0, psi0)): f0 + psi0 * (k ax, k ay, 1)
        hz = Horizon(self.p, self.m)
        ax, ay = float(a[0, 2]), float(a[1, 2])
        self._pred = propagate(hz, ax, ay, float(b[2]), float(c[0]), float(c[1]),
                               float(c[2]), (0.0, 0.0, 0.0), hz.augmented(hz.blocking))
        self._free_psi = (ax * hz.count, ay * hz.count)

    def horizon_data(self, measured: FloatArray) -> tuple[FloatArray, FloatArray,
                                                          FloatArray, FloatArray]:
        return self._a, self._b, self._c, local_state(measured)

    def condensed_matrices(self, measured: FloatArray, window: Window,
                           solver: CondensedQP) -> tuple[FloatArray, FloatArray]:
        psi0 = float(measured[2])
        x0, y0, p0 = self._pred
        kx, ky = self._free_psi
        m = self.m
        x, y, psi = x0.copy(), y0.copy(), p0.copy()
        x[:, m] += psi0 * kx
        y[:, m] += psi0 * ky
        psi[:, m] += psi0
        return solver.output_terms(x, y, psi, window.points, window.headings, measured,
                                   self.u_prev)
