"""The fast path: the same horizon QP, condensed (states eliminated), solved by DAQP.

With the blocked moves ``U`` (m,) as the only unknowns, the predicted state is affine in
``U``: ``z_i = zf_i + G_i M U`` where ``zf`` is the free response (U = 0) and ``G_i`` (n, p)
the input sensitivities. Only the two outputs per step are needed, so the cost becomes a
dense m x m QP::

    min 1/2 U' H U + f' U   s.t.  |U| <= beta_max,  |D U - e0 u_prev| <= dbeta_max

which the dual active-set solver DAQP solves exactly (to its tolerances) in microseconds.
It must agree with :class:`rmpc_cli.controllers.qp.CvxpyQP`, the definition: the tests
replay closed-loop problems through both.

Two ways in. :meth:`CondensedQP.solve` takes the generic :class:`QPData` (any affine model
sequence) and condenses it step by step. The controllers' hot path instead builds ``(H, f)``
directly with :func:`propagate` and :meth:`CondensedQP.output_terms`, which exploit the
structure of the bicycle's Jacobians: ``A_i = I + N_i`` with ``N_i`` non-zero only in the
(x, psi) and (y, psi) entries, so ``N_i N_j = 0``, psi integrates its inputs and the position
integrates ``N_i psi_i``: every sensitivity is a cumulative sum, with no loop over the horizon.
``tests/test_fast_path.py`` checks both against CVXPY + Clarabel on recorded closed loops.
"""

from __future__ import annotations

import daqp
import numpy as np

from rmpc_cli.controllers.qp import QPData, QPSolution, QPStructure
from rmpc_cli.plant import FloatArray
from rmpc_cli.references.base import unwrap_near

#: DAQP exit flags that mean a solution was found (1 optimal, 2 soft-optimal).
_OK_FLAGS = (1, 2)


Scalar = float | FloatArray


def blocking_map(p: int, m: int) -> FloatArray:
    """Move-blocking map (p, m), as :meth:`QPStructure.blocking`."""
    return np.eye(m)[np.minimum(np.arange(p), m - 1)]


class Horizon:
    """Constant matrices of the fast condensing for horizons p and m.

    The predictions are kept *augmented*: an (p, m + 1) array whose first m columns are the
    sensitivities to the moves U and whose last column is the free response (U = 0), so
    the affine terms ride along as an input fixed at 1 and the cost is one Gram matrix.
    """

    def __init__(self, p: int, m: int) -> None:
        self.p, self.m = p, m
        ones = np.ones((p, p))
        self.lower = np.tril(ones)  # sum over i <= k: steps 1..p from 0..p-1
        self.strict = np.tril(ones, -1)  # sum over i < k
        self.lower2 = self.lower @ self.lower  # double sum (positions from increments)
        self.count = np.arange(1.0, p + 1.0)  # k
        self.blocking = blocking_map(p, m)
        moves = self.blocking.copy()
        moves[1:] -= self.blocking[:-1]  # beta moves u_i - u_{i-1} of the blocked plan
        self.moves = moves

    def augmented(self, inmap: FloatArray) -> FloatArray:
        """A fresh (p, m + 1) input map: ``inmap`` and a zero free column."""
        out = np.zeros((self.p, self.m + 1))
        out[:, : self.m] = inmap
        return out


def propagate(
    hz: Horizon, ax: Scalar, ay: Scalar, b: Scalar, cx: Scalar, cy: Scalar, cpsi: Scalar,
    z0: tuple[float, float, float], inputs: FloatArray, integrate: bool = False,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Augmented predictions of ``z+ = (I + N_i) z + B_i w_i + c_i``, z = (x, y, psi).

    ``N_i`` is non-zero only in its (x, psi) and (y, psi) entries ``ax_i, ay_i`` and
    ``B_i = (ax_i, ay_i, b_i)`` (the bicycle's Jacobians), so ``N_i N_j = 0``: psi sums its
    inputs and x, y sum ``ax_i (psi_i + w_i) + cx_i``: each prediction is a triangular
    matrix product, no loop over the horizon.

    Parameters
    ----------
    ax, ay, b, cx, cy, cpsi : float or ndarray of shape (p,)
        Model entries per step (a float for a model constant over the horizon), see
        :meth:`rmpc_cli.plant.Bicycle.linearize_along`.
    z0 : (x0, y0, psi0)
        Initial state.
    inputs : ndarray, shape (p, m + 1)
        The inputs ``w = inputs[:, :m] @ U + inputs[:, m]``.
    integrate : bool
        Return the cumulative sums of the predicted states (the velocity form, whose
        states are increments, predicts positions ``s_0 + sum_{j <= k} ds_j``; the caller
        adds ``s_0``).

    Returns
    -------
    X, Y, P : ndarray, shape (p, m + 1)
        Augmented predictions of x, y and psi at steps 1..p.
    """
    m = hz.m
    x0, y0, psi0 = z0
    d = (b[:, None] if isinstance(b, np.ndarray) else b) * inputs
    d[:, m] += cpsi
    psi_cur = hz.strict @ d  # psi_i for i = 0..p-1 (the states the N_i act on) ...
    psi_cur[:, m] += psi0  # ... plus the initial value; then add the inputs:
    psi_cur += inputs
    xinc = (ax[:, None] if isinstance(ax, np.ndarray) else ax) * psi_cur
    yinc = (ay[:, None] if isinstance(ay, np.ndarray) else ay) * psi_cur
    xinc[:, m] += cx
    yinc[:, m] += cy
    if integrate:
        acc = hz.lower2
        px = hz.lower @ d
        px[:, m] += psi0
        big_p = hz.lower @ px
        x = acc @ xinc
        y = acc @ yinc
        x[:, m] += x0 * hz.count
        y[:, m] += y0 * hz.count
        return x, y, big_p
    big_p = hz.lower @ d
    big_p[:, m] += psi0
    x = hz.lower @ xinc
    y = hz.lower @ yinc
    if x0 != 0.0:
        x[:, m] += x0
    if y0 != 0.0:
        y[:, m] += y0
    return x, y, big_p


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
        self._const_rows = self._diff
        self._upper = np.concatenate([np.full(st.m, st.beta_max), np.full(st.m, st.dbeta_max)])
        self._lower = -self._upper
        self._sense = np.zeros(2 * st.m, dtype=np.int32)
        self._up = self._upper.copy()
        self._lo = self._lower.copy()
        self._hess2 = 2.0 * self._const_hess
        self._wy2x2 = 2.0 * self._wy2
        self._wh2x2 = 2.0 * self._wh2
        self._rate2x2 = 2.0 * st.w_rate**2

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

    def output_terms(self, x: FloatArray, y: FloatArray, psi: FloatArray,
                     points: FloatArray, headings: FloatArray, measured: FloatArray,
                     u_prev: float) -> tuple[FloatArray, FloatArray]:
        """``(H, f)`` of :meth:`matrices` from augmented predictions (see :func:`propagate`,
        local frame: origin at the measured position) and the reference window (global).

        The lateral error is ``n_i . (p_i + measured - point_i)`` with the normal
        ``n_i = (-sin th_i, cos th_i)``; the heading error ``psi_i - th_i`` uses the headings
        unwrapped within pi of the measured heading. Overwrites the free columns.
        """
        m = self.structure.m
        sn = np.sin(headings)
        cs = np.cos(headings)
        pts = points.T
        x[:, m] += float(measured[0]) - pts[0]
        y[:, m] += float(measured[1]) - pts[1]
        lat = cs[:, None] * y
        lat -= sn[:, None] * x
        gram = lat.T @ lat
        hess = gram[:m, :m] * self._wy2x2
        hess += self._hess2
        grad = gram[:m, m] * self._wy2x2
        if self._wh2 > 0:
            psi[:, m] -= unwrap_near(headings, float(measured[2]))
            hgram = psi.T @ psi
            hess += self._wh2x2 * hgram[:m, :m]
            grad += self._wh2x2 * hgram[:m, m]
        grad[0] -= self._rate2x2 * u_prev
        return hess, grad

    def solve(self, data: QPData) -> QPSolution:
        """Condense and solve; a DAQP failure is a failed solve."""
        hess, grad = self.matrices(data)
        return self.solve_matrices(hess, grad, data.u_prev)

    def solve_matrices(self, hess: FloatArray, grad: FloatArray, u_prev: float) -> QPSolution:
        """Solve the condensed QP with Hessian ``hess`` (m, m) and linear term ``grad`` (m,)."""
        m = self.structure.m
        dbeta = self.structure.dbeta_max
        up, lo = self._up, self._lo
        up[m] = dbeta + u_prev
        lo[m] = u_prev - dbeta
        try:
            x, _, flag, info = daqp.solve(hess, grad, self._const_rows, up, lo, self._sense)
        except (ValueError, ArithmeticError):
            return QPSolution(None, "failed", 0)
        iters = int(info.get("iterations", 0))
        if flag not in _OK_FLAGS:
            return QPSolution(None, "failed", iters)
        return QPSolution(np.array(x, dtype=float), "optimal", iters)
