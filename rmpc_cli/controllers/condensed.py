"""The fast path: the same horizon QP, condensed (states eliminated), solved by DAQP.

With the blocked moves ``U`` (m,) as the only unknowns, the predicted state is affine in
``U``: ``z_i = zf_i + G_i M U`` where ``zf`` is the free response (U = 0) and ``G_i`` (n, p)
the input sensitivities. Only the two outputs per step are needed, so the cost becomes a
dense m x m QP::

    min 1/2 U' H U + f' U   s.t.  |U| <= beta_max,  |D U - e0 u_prev| <= dbeta_max

which the dual active-set solver DAQP solves exactly (to its tolerances) in microseconds.
It must agree with :class:`rmpc_cli.controllers.qp.CvxpyQP`, the definition: the tests
replay closed-loop problems through both.
"""

from __future__ import annotations

import daqp
import numpy as np

from rmpc_cli.controllers.qp import QPData, QPSolution, QPStructure
from rmpc_cli.plant import FloatArray

#: DAQP exit flags that mean a solution was found (1 optimal, 2 soft-optimal).
_OK_FLAGS = (1, 2)


class CondensedQP:
    """Condensed horizon QP solved with DAQP; same problem as :class:`CvxpyQP`."""

    name = "daqp"

    def __init__(self, structure: QPStructure) -> None:
        st = structure
        self.structure = st
        self._blocking = st.blocking()
        self._diff = st.differencing()
        self._wy2 = st.w_output**2
        self._wh2 = st.w_heading**2
        rate_hess = st.w_rate**2 * (self._diff.T @ self._diff)
        input_hess = st.w_input**2 * (self._blocking.T @ self._blocking)
        self._const_hess = rate_hess + input_hess
        self._const_rows = np.vstack([self._diff])
        self._upper = np.concatenate([np.full(st.m, st.beta_max), np.full(st.m, st.dbeta_max)])
        self._lower = -self._upper
        self._sense = np.zeros(2 * st.m, dtype=np.int32)

    def sensitivities(self, data: QPData) -> tuple[FloatArray, FloatArray]:
        """Free response ``zf`` (p, n) and sensitivities ``G`` (p, n, p) for steps 1..p."""
        p, n = self.structure.p, self.structure.n
        zf = np.empty((p, n))
        g = np.zeros((p, n, p))
        z = data.z0
        gi = np.zeros((n, p))
        for i in range(p):
            a = data.a[i]
            z = a @ z + data.c[i]
            gi = a @ gi
            gi[:, i] += data.b[i]
            zf[i] = z
            g[i] = gi
        return zf, g

    def matrices(self, data: QPData) -> tuple[FloatArray, FloatArray]:
        """Hessian ``H`` (m, m) and linear term ``f`` (m,) of the condensed cost."""
        st = self.structure
        zf, g = self.sensitivities(data)
        lat = np.einsum("in,inp->ip", data.rows, g) @ self._blocking  # (p, m)
        lat_free = np.einsum("in,in->i", data.rows, zf) - data.targets[:, 0]
        hess = self._wy2 * (lat.T @ lat) + self._const_hess
        grad = self._wy2 * (lat.T @ lat_free)
        if self._wh2 > 0:
            head = g[:, st.heading_index, :] @ self._blocking
            head_free = zf[:, st.heading_index] - data.targets[:, 1]
            hess = hess + self._wh2 * (head.T @ head)
            grad = grad + self._wh2 * (head.T @ head_free)
        grad[0] -= st.w_rate**2 * data.u_prev  # from (u_0 - u_prev)^2
        return 2.0 * hess, 2.0 * grad

    def solve(self, data: QPData) -> QPSolution:
        """Condense and solve; a DAQP failure is a failed solve."""
        hess, grad = self.matrices(data)
        upper = self._upper.copy()
        lower = self._lower.copy()
        m = self.structure.m
        upper[m] += data.u_prev
        lower[m] += data.u_prev
        try:
            x, _, flag, info = daqp.solve(hess, grad, self._const_rows, upper, lower,
                                          self._sense)
        except (ValueError, ArithmeticError):
            return QPSolution(None, "failed", 0)
        iters = int(info.get("iterations", 0))
        if flag not in _OK_FLAGS:
            return QPSolution(None, "failed", iters)
        return QPSolution(np.asarray(x, dtype=float), "optimal", iters)
