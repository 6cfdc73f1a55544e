"""Every scenario's residuals and their Jacobian at once: the tree's Gauss-Newton maps.

The multi-stage ``nmpc`` SQP builds its QP from these at each iterate, and multi-stage
``position`` with ``linearize: trajectory`` at each scenario's shifted plan (the same
linearization: docs/nmpc.md, docs/multistage.md). Batched over the scenarios: a step costs
one compiled kernel (:func:`~rmpc_cli.controllers.treekernels.tree_maps`) whatever their
number; the costs and errors of the line search are numpy's.
"""

from __future__ import annotations

import numpy as np

from rmpc_cli.controllers.base import CostWeights
from rmpc_cli.controllers.condensed import CondensedQP, Horizon
from rmpc_cli.controllers.kernels import normal_offset
from rmpc_cli.controllers.scenarios import ScenarioTree, SteeringMap
from rmpc_cli.model.plant import Bicycle, FloatArray
from rmpc_cli.references.base import Window, unwrap_near


class TreeResiduals:
    """Every scenario's residuals and their Jacobian at the tree's unknowns, batched.

    With scenario s's model input ``w_i = g_s(u_i) + o_s + d`` (``u_i = U_s,min(i,m-1)``),
    ``kr_s = rho_s Ts V / l_r,s`` and ``tv_s = rho_s Ts V`` (``rho_s`` its speed over the
    model's), the directions of travel are ``hh_i = psi0 + w_i + kr_s sum_{j<i} sin w_j``
    and, as in :mod:`rmpc_cli.controllers.residuals`::

        e_k       = tv_s sum_{i<=k} sin(hh_i - th_k) + n_k . (s - q_k)
        de_k/dw_j = tv_s [C_kj + kr_s cos w_j sum_{j<i<=k} C_ki],  C_ki = cos(hh_i - th_k) [i<=k]
        psi_k+1   = psi0 + kr_s sum_{j<=k} sin w_j

    and ``d/du_j = g_s'(u_j) d/dw_j``, summed over the blocked inputs of each move.

    Parameters
    ----------
    hz : Horizon
        Horizons p, m.
    bike : Bicycle
        The nominal model.
    ts : float
        Sample time, s.
    weights : CostWeights
        Effective weights.
    qp : CondensedQP
        Its error scales (as :class:`~rmpc_cli.controllers.residuals.Residuals`).
    tree : ScenarioTree
        The scenarios.
    """

    def __init__(self, hz: Horizon, bike: Bicycle, ts: float, weights: CostWeights,
                 qp: CondensedQP, tree: ScenarioTree) -> None:
        self.p, self.m = hz.p, hz.m
        self.tree = tree
        self.blocked = np.minimum(np.arange(hz.p), hz.m - 1)
        bikes = [sc.bike(bike) for sc in tree.scenarios]
        steer = [SteeringMap(bike, b) for b in bikes]
        self.identity = np.array([g.identity for g in steer])
        self.kappa = np.array([g.kappa for g in steer])[:, None]
        self.offset = np.array([sc.slip_offset for sc in tree.scenarios])[:, None]
        # the kernels' flat copies (S,) (numba: imported where a tree runs, not before)
        from rmpc_cli.controllers import treekernels

        self._kernel_maps = treekernels.tree_maps
        self._kernel_point = treekernels.tree_point
        self.kappa_flat = np.ascontiguousarray(self.kappa[:, 0])
        self.offset_flat = np.ascontiguousarray(self.offset[:, 0])
        self.speed = np.array([sc.speed_scale for sc in tree.scenarios])
        self.tv0 = ts * bike.speed
        self.kr0 = np.array([ts * bike.speed / b.lr for b in bikes])
        self.lat_scale = qp.lat_scale
        self.head_scale = qp.head_scale
        self.wy2, self.wh2 = weights.output**2, weights.heading**2
        self.wu2, self.wd2 = weights.input**2, weights.input_rate**2
        self.set_speed(1.0)
        self.psi0 = 0.0
        self.slip_bias = 0.0
        self.off = self.sn = self.cs = self.target = np.zeros(hz.p)
        self.u_prev = 0.0
        self._rows = 2 * hz.p if self.head_scale > 0 else hz.p

    def set_speed(self, ratio: float) -> None:
        """The step's speed over the model's (each scenario's scale multiplies it)."""
        rho = self.speed * ratio
        self.tv_flat = self.tv0 * rho                # (S,), m
        self.kr_flat = self.kr0 * rho                # (S,), rad per rad
        self.tv = self.tv_flat[:, None]              # (S, 1)
        self.kr = self.kr_flat[:, None]              # (S, 1)

    def prepare(self, measured: FloatArray, window: Window, u_prev: float,
                slip_bias: float = 0.0, heading_bias: float = 0.0,
                ratio: float = 1.0) -> None:
        """Fix the step (as :meth:`Residuals.prepare` and :meth:`StepProblem.set`)."""
        off, sn, cs = normal_offset(window, measured)
        self.off, self.sn, self.cs = off, sn, cs
        self.psi0 = float(measured[2])
        self.target = unwrap_near(window.headings, self.psi0) - heading_bias
        self.slip_bias = float(slip_bias)
        self.u_prev = float(u_prev)
        self.set_speed(ratio)

    def _inputs(self, x: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """The moves (S, m), the blocked commands (S, p) and the model inputs (S, p)."""
        moves = self.tree.moves(x)
        u = moves[:, self.blocked]
        mapped = np.arctan(self.kappa * np.tan(u))
        w = np.where(self.identity[:, None], u, mapped)
        w += self.offset
        if self.slip_bias:
            w += self.slip_bias
        return moves, u, w

    def _path(self, w: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """``sin w``-rise (S, p), ``cos hh``, ``sin hh`` and the lateral errors ``e`` (S, p)."""
        rise = np.cumsum(np.sin(w), axis=1)
        rise *= self.kr
        hh = w + self.psi0
        hh[:, 1:] += rise[:, :-1]
        ch, sh = np.cos(hh), np.sin(hh)
        x = np.cumsum(ch, axis=1)
        y = np.cumsum(sh, axis=1)
        e = self.cs * y - self.sn * x
        e *= self.tv
        e += self.off
        return rise, ch, sh, e

    def errors(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Every scenario's lateral errors (S, p), m, and heading residuals (S, p), rad."""
        _, _, w = self._inputs(x)
        rise, _, _, e = self._path(w)
        return e, rise + (self.psi0 - self.target)

    def costs(self, x: FloatArray) -> FloatArray:
        """Every scenario's NLP cost ``J_s`` (S,) at the tree's unknowns ``x`` (n,)."""
        moves, u, w = self._inputs(x)
        rise, _, _, e = self._path(w)
        total = self.wy2 * np.einsum("si,si->s", e, e)
        rate = np.diff(moves, axis=1, prepend=self.u_prev)
        total += self.wd2 * np.einsum("si,si->s", rate, rate)
        if self.wh2 > 0:
            h = rise + (self.psi0 - self.target)
            total += self.wh2 * np.einsum("si,si->s", h, h)
        if self.wu2 > 0:
            total += self.wu2 * np.einsum("si,si->s", u, u)
        out: FloatArray = total
        return out

    def maps(self, x: FloatArray) -> FloatArray:
        """Every scenario's scaled error maps at the tree's unknowns ``x`` (n,): see
        :meth:`maps_at`."""
        return self.maps_at(self.tree.moves(x))

    def maps_at(self, moves: FloatArray) -> FloatArray:
        """Every scenario's scaled error maps linearized at its own moves ``moves`` (S, m):
        (S, p or 2p, m + 1), the lateral rows, then the heading rows when weighted (the free
        column first; free column plus the moves part at ``moves`` are the residuals), as
        :meth:`CondensedQP.finish` expects. At a scenario's shifted plan these are the maps
        ``position`` with ``linearize: trajectory`` builds (the same linearization). The
        compiled :func:`~rmpc_cli.controllers.treekernels.tree_maps` of the formulas in the
        class docstring (Jacobian ``C K``, ``K = diag(tv g') M + S diag(tv g' kr cos w) M``,
        heading Jacobian ``L diag(kr cos w g') M``)."""
        out = np.empty((self.tree.S, self._rows, self.m + 1))
        self._kernel_maps(np.ascontiguousarray(moves, dtype=float), self.blocked,
                          self.identity, self.kappa_flat, self.offset_flat, self.slip_bias,
                          self.psi0, self.kr_flat, self.tv_flat, self.cs, self.sn, self.off,
                          self.target, self.lat_scale, self.head_scale, out)
        return out

    def point(self, x: FloatArray, hess2: FloatArray, rate2x2: float, rate0: float,
              ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
        """At the tree's unknowns ``x`` (n,), in one compiled call
        (:func:`~rmpc_cli.controllers.treekernels.tree_point`): the maps (:meth:`maps`), the
        blocks ``H_s, f_s, k_s`` of the scenario costs with the constant Hessian ``hess2``
        (m, m) and the rate terms ``rate2x2``, ``rate0`` (:meth:`TreeQP.stacked_blocks`), and
        the costs ``J_s`` (S,) there."""
        out: tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray] = \
            self._kernel_point(x, self.tree.index, self.blocked, self.identity,
                               self.kappa_flat, self.offset_flat, self.slip_bias, self.psi0,
                               self.kr_flat, self.tv_flat, self.cs, self.sn, self.off,
                               self.target, self.lat_scale, self.head_scale, hess2, rate2x2,
                               rate0, self.u_prev)
        return out
