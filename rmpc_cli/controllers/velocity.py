"""``velocity``: successive linearization in incremental ("velocity form") states (paper VI).

Differencing the linearized Euler model gives ``ds_{k+1} = A_k ds_k + B_k dbeta_k`` with
``ds_k = s_k - s_{k-1}`` and ``A_k = I + Ts df/ds``: paper eqs. 29-32, which agree with
this once eq. 32's missing parentheses are restored. The input is the move ``dbeta``, so
the input bound IS the rate bound. To track positions, the controller accumulates the
predicted increments from the MEASURED position: ``s_i = s_meas + sum_{j<=i} ds_j``.
The cost on ``s_i - r_i`` is the paper's cost on increments whose references lead from
the measured position to the reference points ahead (eqs. 34-37 done as meant), so
position error feeds back.

The measured increment ``ds_0`` carries the plant's true motion: with no move the prediction
extrapolates the real curvature, whatever the model's ``l_r`` or ``V``, which removes the
steady offset that the position form keeps under model mismatch. The price is that it
differentiates the measurements: measurement noise is amplified.

For a shared QP the model is written with the slip angle itself as decision variable
(``dbeta_i = u_i - u_{i-1}``, an exact change of variables) and the state
``z = (ds (3), s (3), u_prev (1))``::

    ds_{i+1} = A ds_i + B (u_i - u_prev,i)
    s_{i+1}  = s_i + ds_{i+1}
    u_prev,{i+1} = u_i

Fast path: the increments follow the 3-state model ``ds+ = (I + N) ds + B w`` with the moves
``w = T U - e0 u_prev`` as inputs (``T`` the (p, m) move map of the blocked plan), and the
positions are their cumulative sums, so :func:`rmpc_cli.controllers.condensed.propagate`
and one more cumulative sum give the condensed problem.
"""

from __future__ import annotations

import numpy as np

from rmpc_cli.controllers.base import HorizonController, local_state
from rmpc_cli.controllers.condensed import CondensedQP, Horizon, propagate
from rmpc_cli.plant import FloatArray
from rmpc_cli.references.base import Window


class VelocityMPC(HorizonController):
    """Incremental-state MPC; offset-free under plant/model mismatch."""

    pos_index = 3
    state_dim = 7

    def reset(self, state: FloatArray, beta: float) -> None:
        super().reset(state, beta)
        self._last: FloatArray | None = None
        self._hz = Horizon(self.p, self.m)
        self._inputs = self._hz.augmented(self._hz.moves)  # dbeta = T U - e0 u_prev

    def increment(self, measured: FloatArray) -> FloatArray:
        """Measured ``s_k - s_{k-1}`` (3,); at the first step, the model's prediction."""
        if self._last is None:
            return self.bike.euler(measured, self.u_prev, self.ts) - measured
        return np.asarray(measured, dtype=float) - self._last

    def _take_increment(self, measured: FloatArray) -> FloatArray:
        """The measured increment (3,), remembering ``measured`` for the next step."""
        ds0 = self.increment(measured)
        self._last = np.array(measured, dtype=float)
        return ds0

    def horizon_data(self, measured: FloatArray) -> tuple[FloatArray, FloatArray,
                                                          FloatArray, FloatArray]:
        ds0 = self._take_increment(measured)
        a3, b3 = self.bike.jacobians(local_state(measured), self.u_prev, self.ts)
        a = np.zeros((7, 7))
        a[0:3, 0:3] = a3
        a[0:3, 6] = -b3
        a[3:6, 0:3] = a3
        a[3:6, 3:6] = np.eye(3)
        a[3:6, 6] = -b3
        b = np.concatenate([b3, b3, [1.0]])
        z0 = np.concatenate([ds0, local_state(measured), [self.u_prev]])
        return (np.broadcast_to(a, (self.p, 7, 7)).copy(), np.broadcast_to(b, (self.p, 7)).copy(),
                np.zeros((self.p, 7)), z0)

    def condensed_matrices(self, measured: FloatArray, window: Window,
                           solver: CondensedQP) -> tuple[FloatArray, FloatArray]:
        ds0 = self._take_increment(measured)
        psi0 = float(measured[2])
        ax, ay, b, _, _, _ = self.bike.linearize_point(psi0, self.u_prev, self.ts)
        inputs = self._inputs
        inputs[0, self.m] = -self.u_prev  # the first move is u_0 - u_prev
        # increments: no affine term; positions accumulate them from (0, 0, psi0)
        x, y, p = propagate(self._hz, ax, ay, b, 0.0, 0.0, 0.0,
                            (float(ds0[0]), float(ds0[1]), float(ds0[2])), inputs,
                            integrate=True)
        p[:, self.m] += psi0
        return solver.output_terms(x, y, p, window.points, window.headings, measured,
                                   self.u_prev)
