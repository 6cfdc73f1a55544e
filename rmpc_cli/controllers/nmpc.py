"""``nmpc``: nonlinear MPC on the Euler bicycle itself (no linearization in the model).

The NLP of one step, over the blocked slip-angle moves ``U`` (m,), rad (``u_i = U_min(i,m-1)``),
in the local frame (origin at the measured position ``s``, heading ``psi_0`` measured)::

    min  sum_{k=1..p} (w_y e_k)^2 + (w_h (psi_k - th_k))^2
       + sum_{i=0..p-1} (w_u u_i)^2 + sum_{i=0..m-1} (w_du (U_i - U_{i-1}))^2
    s.t. x_{i+1} = x_i + Ts V cos(psi_i + u_i),  y_{i+1} = y_i + Ts V sin(psi_i + u_i),
         psi_{i+1} = psi_i + Ts V / l_r sin(u_i),  U_{-1} = last applied input,
         |U_i| <= beta_max,  |U_i - U_{i-1}| <= dbeta_max

with ``e_k = n_k . (p_k + s - q_k)`` the signed distance of predicted point k along the
window's normal at reference point k: the cost and limits of every controller
(:mod:`rmpc_cli.controllers.base`), the states eliminated (single shooting).

Two solvers of the same NLP (see ``docs/nmpc.md``):

- :class:`SQP` (``solver: default``): Gauss-Newton SQP on the fast condensed QP + DAQP path.
  Each iteration linearizes along the current iterate as ``position`` with
  ``linearize: trajectory`` does once and solves that QP; the QP is built by
  :class:`rmpc_cli.controllers.residuals.Residuals`, which does the window's part once per
  step (the same QP as :meth:`PositionKernel.trajectory_maps` to round-off). The first step
  is taken in full; every later one passes a backtracking (Armijo) line search on the true
  NLP cost (from the QP, or by forward simulation when it backtracks). One iteration
  (``max_iterations: 1``) is the real-time iteration: the full QP step from the shifted
  previous plan, built by the very calls of the ``position``/``trajectory`` step.
- The estimator's biases (:meth:`Controller.set_bias`) enter both solvers' model: the slip
  bias ``d`` adds to the model's input (``psi_{i+1} = psi_i + Ts V / l_r sin(u_i + d)``,
  and the same ``u_i + d`` in the position update; the input cost stays on ``u_i``), the
  heading bias ``b`` to the predicted (measured) heading (``psi_k + b - th_k``).
- :class:`IpoptNLP` (``solver: ipopt``): CasADi + IPOPT, built once as a function of the
  step's parameters, warm-started from the same shifted plan; the accuracy reference.
- The step's speed (:meth:`Controller.set_speed`, measured or estimated) enters both as the
  ratio ``rho`` of that speed to the model's: ``Ts V`` and ``Ts V / l_r`` become
  ``rho Ts V`` and ``rho Ts V / l_r`` (a parameter of IPOPT's NLP).
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from rmpc_cli.controllers.base import (
    STATUS_FAILED,
    CostWeights,
    HorizonController,
    Limits,
    StepResult,
)
from rmpc_cli.controllers.condensed import CondensedQP, Horizon
from rmpc_cli.controllers.kernels import PositionKernel, normal_offset
from rmpc_cli.controllers.lane import (
    LaneBound,
    LaneWeights,
    lateral_errors,
    penalty,
    penalty_at,
)
from rmpc_cli.controllers.qp import QPSolution, QPSolver
from rmpc_cli.controllers.residuals import Residuals
from rmpc_cli.model.plant import Bicycle, FloatArray
from rmpc_cli.references.base import Window, unwrap_near

#: Armijo sufficient-decrease factor and the most halvings of one line search
ARMIJO = 1e-4
MAX_HALVINGS = 30
#: IPOPT settings that make it agree with the converged SQP to 1e-6 rad (docs/nmpc.md).
#: At tol 1e-12 IPOPT often stops with "Search_Direction_Becomes_Too_Small" (it cannot reach
#: 1e-12 in floating point): see :data:`KKT_ACCEPT`
IPOPT_OPTIONS: dict[str, Any] = {
    "ipopt.tol": 1e-12,
    "ipopt.bound_relax_factor": 0.0,
    "ipopt.print_level": 0,
    "ipopt.sb": "yes",
    "ipopt.max_iter": 500,
    "print_time": False,
}
#: An IPOPT stop short of ``tol`` for round-off ("Search_Direction_Becomes_Too_Small",
#: "Solved_To_Acceptable_Level") counts as converged when its last iterate's primal and dual
#: infeasibility are both at most this. Measured on the track's closed loop (1127 steps)
#: such stops agree with a 1e-13-converged SQP to 1.1e-8 rad; plain successes to 8e-10.
KKT_ACCEPT = 1e-8
ROUND_OFF_STOPS = ("Search_Direction_Becomes_Too_Small", "Solved_To_Acceptable_Level")


class StepProblem:
    """One step's NLP data and its cost by forward simulation of the Euler model.

    Parameters
    ----------
    hz : Horizon
        Horizons p, m.
    bike : Bicycle
        The controller's model.
    ts : float
        Sample time, s.
    weights : CostWeights
        Effective weights.
    """

    def __init__(self, hz: Horizon, bike: Bicycle, ts: float, weights: CostWeights) -> None:
        self.tv = ts * bike.speed
        self.kr = self.tv / bike.lr
        self.blocked = np.minimum(np.arange(hz.p), hz.m - 1)
        self.wy2 = weights.output**2
        self.wh2 = weights.heading**2
        self.wu2 = weights.input**2
        self.wd2 = weights.input_rate**2
        self.psi0 = 0.0
        self.u_prev = 0.0
        self.slip_bias = 0.0
        self.ratio = 1.0
        self.sin_th = self.cos_th = self.offset = self.target = np.zeros(hz.p)
        #: the lane bounds (m) and their slack penalty, with lane bounds (docs/lane.md)
        self.bound: FloatArray | None = None
        self.lane: LaneWeights | None = None

    def set(self, measured: FloatArray, window: Window, u_prev: float,
            slip_bias: float = 0.0, heading_bias: float = 0.0, ratio: float = 1.0,
            bound: FloatArray | None = None) -> None:
        """Fix the step: measured state (3,), reference window, last applied input (rad),
        the estimated biases (rad): the model's input is ``u + slip_bias``, the predicted
        (measured) heading ``psi + heading_bias``; the step's speed over the model's; and
        ``bound``: the lane bounds (m, (p,)), whose least slack penalty (weights
        :attr:`lane`) :meth:`cost` then adds."""
        off, sn, cs = normal_offset(window, measured)
        self.offset, self.sin_th, self.cos_th = off, sn, cs
        self.psi0 = float(measured[2])
        self.target = unwrap_near(window.headings, self.psi0) - heading_bias
        self.u_prev = float(u_prev)
        self.slip_bias = float(slip_bias)
        self.ratio = float(ratio)
        self.bound = bound

    def cost(self, moves: FloatArray) -> float:
        """The NLP cost of the blocked moves ``moves`` (m,), rad."""
        u = moves[self.blocked]
        w = u + self.slip_bias  # the model's input
        rise = np.cumsum(np.sin(w))
        ratio = self.ratio
        rise *= self.kr if ratio == 1.0 else self.kr * ratio
        psi = rise + self.psi0  # psi_1..psi_p
        heading = w.copy()  # psi_i + w_i, i = 0..p-1
        heading[0] += self.psi0
        heading[1:] += psi[:-1]
        x = np.cumsum(np.cos(heading))
        y = np.cumsum(np.sin(heading))
        lat = self.cos_th * y
        lat -= self.sin_th * x
        lat *= self.tv if ratio == 1.0 else self.tv * ratio
        lat += self.offset
        rate = np.diff(moves, prepend=self.u_prev)
        total = self.wy2 * float(np.dot(lat, lat)) + self.wd2 * float(np.dot(rate, rate))
        if self.wh2 > 0:
            head = psi - self.target
            total += self.wh2 * float(np.dot(head, head))
        if self.wu2 > 0:
            total += self.wu2 * float(np.dot(u, u))
        if self.bound is not None and self.lane is not None:
            total += penalty(self.lane, np.abs(lat) - self.bound)
        return total


class SQP:
    """Gauss-Newton SQP on the condensed QP + DAQP (``solver: default``).

    Parameters
    ----------
    hz : Horizon
        Horizons p, m.
    bike, ts, weights
        As for :class:`StepProblem`.
    qp : CondensedQP
        The QP solver (its structure holds the same weights and limits).
    max_iterations : int
        At most this many QPs per step (1 = the real-time iteration, no line search).
    tolerance : float
        Converged when the largest change of a move in an iteration is at most this, rad.
    """

    name = "daqp"

    def __init__(self, hz: Horizon, bike: Bicycle, ts: float, weights: CostWeights,
                 qp: CondensedQP, max_iterations: int, tolerance: float) -> None:
        self.problem = StepProblem(hz, bike, ts, weights)
        self.qp = qp
        self.kernel = PositionKernel(hz, bike, ts, qp)
        self.residuals = Residuals(hz, bike, ts, qp)
        self.max_iterations = max_iterations
        self.tolerance = tolerance
        self._rate0 = weights.input_rate**2  # the cost's (w_du u_prev)^2 term, per rad^2
        self._blocked = self.problem.blocked
        self.lane = qp.structure.lane
        self.problem.lane = self.lane
        self._p = hz.p

    def solve(self, start: FloatArray, measured: FloatArray, window: Window, u_prev: float,
              slip_bias: float = 0.0, heading_bias: float = 0.0, ratio: float = 1.0,
              bound: FloatArray | None = None) -> tuple[QPSolution, int, float]:
        """Iterate from the moves ``start`` (m,), with the estimated biases (rad) and the
        step's speed ratio in the model (see :meth:`StepProblem.set`).

        Returns the solution (status ``optimal`` when converged, ``inaccurate`` when stopped
        at ``max_iterations``, ``failed`` when the first QP fails; ``iterations`` is the sum
        of the QP iterations), the SQP iterations and the final step norm (rad).

        The maps built at a full step are those of the next iteration, and they give the true
        cost there (the linearization is exact at its own point), so the line search needs a
        forward simulation only when it backtracks.

        ``bound``: the lane bounds (m, (p,)) of the soft lane constraints (docs/lane.md), which
        :meth:`solve_soft` handles; the solution's ``slack`` is then the largest slack (m).
        """
        if bound is not None and self.lane is not None:
            return self.solve_soft(start, measured, window, u_prev, slip_bias, heading_bias,
                                   bound, ratio)
        if self.max_iterations == 1:
            return self._real_time(start, measured, window, u_prev, slip_bias, heading_bias,
                                   ratio)
        qp, res = self.qp, self.residuals
        res.prepare(measured, window, slip_bias, heading_bias, ratio)
        qp.set_rate_bounds(u_prev)
        moves = start
        hess, grad, free = qp.finish_with_free(res.maps(moves), u_prev)
        hu: FloatArray | None = None  # H U at ``moves``, once its cost is known
        current = math.nan
        qp_iters = 0
        norm = math.inf
        unset = True  # the forward-simulation cost is set up only when a step backtracks
        for it in range(1, self.max_iterations + 1):
            new, n_qp = qp.solve_prepared(hess, grad)
            qp_iters += n_qp
            if new is None:
                if it == 1:
                    return QPSolution(None, "failed", qp_iters), it, math.inf
                # keep the last (feasible) iterate: usable, but not converged
                return QPSolution(moves, "inaccurate", qp_iters), it - 1, norm
            direction = new - moves
            norm = _max_abs(direction)
            if norm <= self.tolerance:
                return QPSolution(new, "optimal", qp_iters), it, norm
            trial_moves = new
            hess_t, grad_t, free_t = qp.finish_with_free(res.maps(trial_moves), u_prev)
            hu_t: FloatArray | None = None
            # The first step is the real-time iteration's full step (the warm start need not
            # be feasible, so no descent is promised there); from then on every iterate is
            # feasible and the step must decrease the true cost enough (Armijo)
            if it > 1:
                if hu is None:
                    hu = np.dot(hess, moves)
                    current = self._cost(moves, hu, grad, free, u_prev)
                slope = min(float(np.dot(hu + grad, direction)), 0.0)  # grad J . d
                slack = 1e-13 * (1.0 + abs(current))  # round-off of the cost near optimum
                hu_t = np.dot(hess_t, trial_moves)
                trial = self._cost(trial_moves, hu_t, grad_t, free_t, u_prev)
                if trial > current + ARMIJO * slope + slack:
                    if unset:
                        self.problem.set(measured, window, u_prev, slip_bias, heading_bias,
                                         ratio)
                        unset = False
                    step = self._backtrack(moves, direction, current, slope, slack)
                    trial_moves = moves + step * direction
                    hess_t, grad_t, free_t = qp.finish_with_free(res.maps(trial_moves),
                                                                 u_prev)
                    hu_t = np.dot(hess_t, trial_moves)
                    trial = self._cost(trial_moves, hu_t, grad_t, free_t, u_prev)
                current = trial
            moves, hess, grad, free, hu = trial_moves, hess_t, grad_t, free_t, hu_t
        return QPSolution(moves, "inaccurate", qp_iters), self.max_iterations, norm

    def _real_time(self, start: FloatArray, measured: FloatArray, window: Window,
                   u_prev: float, slip_bias: float, heading_bias: float, ratio: float = 1.0,
                   bound: FloatArray | None = None) -> tuple[QPSolution, int, float]:
        """One full QP step along ``start``: the same calls on the same arrays as
        ``position`` with ``linearize: trajectory`` (so the same bits), with the lane bounds
        ``bound`` (m) when given."""
        nominal = start[self._blocked]
        if slip_bias:
            nominal = nominal + slip_bias
        lat, head = self.kernel.trajectory_maps(float(measured[2]), nominal, window, measured,
                                                slip_bias, heading_bias, ratio)
        hess, grad = self.qp.finish(lat, head, u_prev)
        if bound is None:
            sol = self.qp.solve_matrices(hess, grad, u_prev)
        else:
            sol = self.qp.solve_soft(hess, grad, lateral_errors(lat, self.qp.lat_scale), bound,
                                     u_prev)
        if sol.u is None:
            return QPSolution(None, "failed", sol.iterations), 1, math.inf
        norm = _max_abs(sol.u - start)
        status = "optimal" if norm <= self.tolerance else "inaccurate"
        return QPSolution(sol.u, status, sol.iterations, slack=sol.slack), 1, norm

    def solve_soft(self, start: FloatArray, measured: FloatArray, window: Window,
                   u_prev: float, slip_bias: float, heading_bias: float,
                   bound: FloatArray, ratio: float = 1.0) -> tuple[QPSolution, int, float]:
        """:meth:`solve` with the soft lane bounds ``|e_k(U)| <= bound_k + s_k``.

        The NLP's cost is then the merit ``phi(U) = J(U) + P(U)``, ``P = sum_k l1 s_k +
        l2 s_k^2`` with the least slacks ``s_k = max(|e_k(U)| - bound_k, 0)``. Each iteration
        solves the Gauss-Newton QP with the lane bounds linearized at the iterate (the soft QP
        of :class:`~rmpc_cli.controllers.lane.SoftLane`). The Armijo slope is
        ``grad J . d + P_lin(U_qp) - P(U^j)``, ``P_lin`` the penalty of the linearized errors:
        ``P`` of a linear map is convex, so this bounds ``phi``'s derivative along ``d`` from
        above, and the QP's optimality makes it negative. Where no bound is violated all
        penalties are exactly 0 and every number is :meth:`solve`'s, bit for bit. Otherwise
        the loop is :meth:`solve`'s, with ``phi`` for ``J``.
        """
        assert self.lane is not None  # guarded by the caller
        if self.max_iterations == 1:
            return self._real_time(start, measured, window, u_prev, slip_bias, heading_bias,
                                   ratio, bound)
        qp, res, lane, p = self.qp, self.residuals, self.lane, self._p
        scale = qp.lat_scale
        res.prepare(measured, window, slip_bias, heading_bias, ratio)
        qp.set_rate_bounds(u_prev)
        moves = start
        maps = res.maps(moves)  # a buffer the next maps() overwrites: take what is needed
        hess, grad, free = qp.finish_with_free(maps, u_prev)
        emap = lateral_errors(maps[:p], scale)
        hu: FloatArray | None = None  # H U at ``moves``, once its merit is known
        current = pen = math.nan  # phi and P at ``moves``
        qp_iters = 0
        norm = math.inf
        slack = math.nan
        unset = True  # the forward-simulation cost is set up only when a step backtracks
        for it in range(1, self.max_iterations + 1):
            new, n_qp, new_slack = qp.solve_prepared_soft(hess, grad, emap, bound, u_prev)
            qp_iters += n_qp
            if new is None:
                if it == 1:
                    return QPSolution(None, "failed", qp_iters), it, math.inf
                return QPSolution(moves, "inaccurate", qp_iters, slack=slack), it - 1, norm
            slack = new_slack
            direction = new - moves
            norm = _max_abs(direction)
            if norm <= self.tolerance:
                return QPSolution(new, "optimal", qp_iters, slack=slack), it, norm
            slope = 0.0
            if it > 1:  # from the maps at ``moves``, before the trial's replace them
                if hu is None:
                    hu = np.dot(hess, moves)
                    pen = penalty_at(lane, emap, moves, bound)
                    current = self._cost(moves, hu, grad, free, u_prev) + pen
                model = penalty_at(lane, emap, new, bound)  # P_lin at the QP solution
                slope = min(float(np.dot(hu + grad, direction)) + (model - pen), 0.0)
            trial_moves = new
            maps = res.maps(trial_moves)
            hess_t, grad_t, free_t = qp.finish_with_free(maps, u_prev)
            emap_t = lateral_errors(maps[:p], scale)
            hu_t: FloatArray | None = None
            pen_t = math.nan
            if it > 1:
                tol = 1e-13 * (1.0 + abs(current))  # round-off of the cost near optimum
                hu_t = np.dot(hess_t, trial_moves)
                pen_t = penalty_at(lane, emap_t, trial_moves, bound)
                trial = self._cost(trial_moves, hu_t, grad_t, free_t, u_prev) + pen_t
                if trial > current + ARMIJO * slope + tol:
                    if unset:
                        self.problem.set(measured, window, u_prev, slip_bias, heading_bias,
                                         ratio, bound)
                        unset = False
                    step = self._backtrack(moves, direction, current, slope, tol)
                    trial_moves = moves + step * direction
                    maps = res.maps(trial_moves)
                    hess_t, grad_t, free_t = qp.finish_with_free(maps, u_prev)
                    emap_t = lateral_errors(maps[:p], scale)
                    hu_t = np.dot(hess_t, trial_moves)
                    pen_t = penalty_at(lane, emap_t, trial_moves, bound)
                    trial = self._cost(trial_moves, hu_t, grad_t, free_t, u_prev) + pen_t
                current = trial
            moves, hess, grad, free, emap, hu, pen = (trial_moves, hess_t, grad_t, free_t,
                                                      emap_t, hu_t, pen_t)
        return QPSolution(moves, "inaccurate", qp_iters, slack=slack), self.max_iterations, norm

    def _cost(self, moves: FloatArray, hu: FloatArray, grad: FloatArray, free: float,
              u_prev: float) -> float:
        """The true cost at ``moves`` from the QP built there: ``1/2 [1, U]' Gram [1, U]``
        plus the rate term in u_prev (see :meth:`CondensedQP.finish`), with ``hu = H U``."""
        cost = 0.5 * (free + float(np.dot(moves, hu))) + float(np.dot(moves, grad))
        return cost + self._rate0 * u_prev**2

    def cost_from_maps(self, moves: FloatArray, measured: FloatArray, window: Window,
                       u_prev: float, slip_bias: float = 0.0,
                       heading_bias: float = 0.0, ratio: float = 1.0) -> float:
        """The cost at ``moves`` (m,) as the SQP reads it off its QP (for the tests)."""
        self.residuals.prepare(measured, window, slip_bias, heading_bias, ratio)
        hess, grad, free = self.qp.finish_with_free(self.residuals.maps(moves), u_prev)
        return self._cost(moves, np.dot(hess, moves), grad, free, u_prev)

    def _backtrack(self, moves: FloatArray, direction: FloatArray, current: float,
                   slope: float, slack: float) -> float:
        """Halve the step from 1/2 until the true cost decreases enough (Armijo); if none
        does (round-off), the full step (the next QP decides convergence, not this)."""
        step = 0.5
        for _ in range(MAX_HALVINGS):
            if self.problem.cost(moves + step * direction) <= current + ARMIJO * step * slope \
                    + slack:
                return step
            step *= 0.5
        return 1.0


def _max_abs(values: FloatArray) -> float:
    """``max |v|`` of a short vector (NaN when any entry is not finite)."""
    items: list[float] = values.tolist()
    if not math.isfinite(sum(items)):
        return math.nan
    return max(map(abs, items))


def nlp_parameters(measured: FloatArray, window: Window, u_prev: float,
                   slip_bias: float = 0.0, heading_bias: float = 0.0,
                   ratio: float = 1.0) -> FloatArray:
    """The IPOPT NLP's parameter vector (5 + 4p,) of one step: the measured heading, the
    previous input, the biases (rad), the window's normals, offsets and headings (unwrapped
    near the measured one) and the speed ratio; nominal and tree NLPs alike."""
    off, sn, cs = normal_offset(window, measured)
    psi0 = float(measured[2])
    return np.concatenate([[psi0, u_prev, slip_bias, heading_bias], sn, cs, off,
                           unwrap_near(window.headings, psi0), [ratio]])


class IpoptNLP:
    """The same NLP in CasADi, solved by IPOPT (``solver: ipopt``), built once.

    Parameters are those of :class:`StepProblem` plus the ``limits`` and the ``lane`` slack
    penalty (None: no lane bounds). The NLP's parameter vector is ``[psi0, u_prev, slip bias,
    heading bias, sin th (p), cos th (p), offset (p), target heading (p), speed ratio]``: the
    model's input is ``u + slip bias``, the predicted (measured) heading ``psi + heading
    bias`` (see :meth:`StepProblem.set`), and it runs at the speed ratio times the model's
    speed. With lane bounds the unknowns are ``[U (m); s (p)]``, the slacks ``s >= 0`` (m) of
    ``|e_k| <= b_k + s_k`` (docs/lane.md), the bounds ``b`` given per solve.
    """

    name = "ipopt"

    def __init__(self, hz: Horizon, bike: Bicycle, ts: float, weights: CostWeights,
                 limits: Limits, lane: LaneWeights | None = None) -> None:
        import casadi as ca  # imported only for this solver (about 0.3 s)

        p, m = hz.p, hz.m
        tv = ts * bike.speed
        kr = tv / bike.lr
        moves = ca.SX.sym("U", m)
        par = ca.SX.sym("P", 5 + 4 * p)
        psi, u_prev, slip, hbias = par[0], par[1], par[2], par[3]
        sn, cs = par[4:4 + p], par[4 + p:4 + 2 * p]
        off, target = par[4 + 2 * p:4 + 3 * p], par[4 + 3 * p:4 + 4 * p]
        ratio = par[4 + 4 * p]
        tv_step, kr_step = tv * ratio, kr * ratio  # the model at the step's speed
        x: Any = 0.0
        y: Any = 0.0
        cost: Any = 0.0
        lats: list[Any] = []
        for i in range(p):
            u = moves[min(i, m - 1)]
            w = u + slip  # the model's input
            x = x + tv_step * ca.cos(psi + w)
            y = y + tv_step * ca.sin(psi + w)
            psi = psi + kr_step * ca.sin(w)
            lat = cs[i] * y - sn[i] * x + off[i]
            lats.append(lat)
            cost = cost + weights.output**2 * lat**2 \
                + weights.heading**2 * (psi + hbias - target[i])**2
            cost = cost + weights.input**2 * u**2
        rate = ca.vertcat(moves[0] - u_prev, moves[1:] - moves[:-1])
        cost = cost + weights.input_rate**2 * ca.sumsqr(rate)
        self._cost = ca.Function("cost", [moves, par], [cost])
        self._bounds = (np.full(m, -limits.beta_max), np.full(m, limits.beta_max),
                        np.full(m, -limits.dbeta_max), np.full(m, limits.dbeta_max))
        self.lane = lane
        self._m, self._p = m, p
        unknowns, g = moves, rate
        if lane is not None:  # the slacks of |e_k| <= b_k + s_k (b in the bounds of g)
            slack = ca.SX.sym("s", p)
            lateral = ca.vertcat(*lats)
            unknowns = ca.vertcat(moves, slack)
            g = ca.vertcat(rate, lateral - slack, lateral + slack)
            cost = cost + lane.l1 * ca.sum1(slack) + lane.l2 * ca.sumsqr(slack)
            self._lateral = ca.Function("lateral", [moves, par], [lateral])
        nlp: dict[str, Any] = {"x": unknowns, "p": par, "f": cost, "g": g}
        self._solver = ca.nlpsol("nmpc", "ipopt", nlp, dict(IPOPT_OPTIONS))

    def parameters(self, measured: FloatArray, window: Window, u_prev: float,
                   slip_bias: float = 0.0, heading_bias: float = 0.0,
                   ratio: float = 1.0) -> FloatArray:
        """The parameter vector (5 + 4p,) of one step (:func:`nlp_parameters`)."""
        return nlp_parameters(measured, window, u_prev, slip_bias, heading_bias, ratio)

    def cost(self, moves: FloatArray, params: FloatArray) -> float:
        """The CasADi expression of the NLP cost at ``moves`` (m,)."""
        return float(self._cost(moves, params))

    def solve(self, start: FloatArray, measured: FloatArray, window: Window, u_prev: float,
              slip_bias: float = 0.0, heading_bias: float = 0.0, ratio: float = 1.0,
              bound: FloatArray | None = None) -> tuple[QPSolution, int, float]:
        """Solve from ``start`` (m,) with the estimated biases (rad), the speed ratio and,
        when the NLP has lane bounds, the bounds ``bound`` (m, (p,)); returns the solution
        (with the largest slack, m, under lane bounds), 0 SQP iterations and NaN (the step
        norm is an SQP quantity; IPOPT's iterations go in ``iterations``)."""
        params = self.parameters(measured, window, u_prev, slip_bias, heading_bias, ratio)
        lbx, ubx, lbg, ubg = self._bounds
        x0 = np.clip(start, lbx, ubx)
        if self.lane is not None:
            if bound is None:
                raise ValueError("this NLP has lane bounds: give them")
            over = np.abs(np.asarray(self._lateral(x0, params), dtype=float).ravel()) - bound
            inf = np.full(self._p, np.inf)
            x0 = np.concatenate([x0, np.maximum(over, 0.0)])
            lbx = np.concatenate([lbx, np.zeros(self._p)])
            ubx = np.concatenate([ubx, inf])
            lbg = np.concatenate([lbg, -inf, -bound])
            ubg = np.concatenate([ubg, bound, inf])
        try:
            out = self._solver(x0=x0, p=params, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        except RuntimeError:
            return QPSolution(None, "failed", 0), 0, math.nan
        found = np.asarray(out["x"], dtype=float).ravel()
        slack = max(float(np.max(found[self._m:])), 0.0) if self.lane is not None else math.nan
        return ipopt_solution(self._solver.stats(), found, found[:self._m], slack), 0, math.nan


def ipopt_solution(stats: dict[str, Any], found: FloatArray, moves: FloatArray,
                   slack: float) -> QPSolution:
    """What one IPOPT solve gives the loop, from its ``stats``: ``moves`` (rad) and the
    largest lane slack ``slack`` (m), ``optimal`` when IPOPT succeeded or stopped on round-off
    within :data:`KKT_ACCEPT`, ``inaccurate`` at another round-off stop or the iteration
    limit, else ``failed``; ``failed`` too when the primal solution ``found`` is not finite."""
    iters = int(stats.get("iter_count", 0))
    if not np.all(np.isfinite(found)):
        return QPSolution(None, "failed", iters)
    status = stats.get("return_status", "")
    if stats.get("success", False) or (status in ROUND_OFF_STOPS
                                        and _kkt_residual(stats) <= KKT_ACCEPT):
        return QPSolution(moves, "optimal", iters, slack=slack)
    if status in (*ROUND_OFF_STOPS, "Maximum_Iterations_Exceeded"):
        return QPSolution(moves, "inaccurate", iters, slack=slack)
    return QPSolution(None, "failed", iters)


def _kkt_residual(stats: dict[str, Any]) -> float:
    """The larger of IPOPT's last primal and dual infeasibility (inf when not reported)."""
    history = stats.get("iterations") or {}
    try:
        return max(float(history["inf_pr"][-1]), float(history["inf_du"][-1]))
    except (KeyError, IndexError, TypeError, ValueError):
        return math.inf


class NonlinearMPC(HorizonController):
    """Nonlinear MPC: SQP (default) or IPOPT on the Euler-bicycle NLP.

    Build it like every controller, then :meth:`configure` it (the factory does both).
    """

    #: the per-step columns it adds to ``trajectory.csv``
    #: (see :data:`rmpc_cli.results.run.EXTRA_COLUMNS`)
    extra_columns = ("sqp_iterations", "step_norm")
    prediction = "euler"

    def __init__(self, bike: Bicycle, ts: float, horizon: int, control_horizon: int,
                 weights: CostWeights, limits: Limits, solver: QPSolver) -> None:
        super().__init__(bike, ts, horizon, control_horizon, weights, limits, solver)
        self.hz = Horizon(horizon, control_horizon)
        self._shifted = np.minimum(np.arange(control_horizon) + 1, control_horizon - 1)
        # built by configure (the factory calls it) or, at the first use, with the defaults:
        # never twice (an SQP built only to be replaced by IPOPT doubled validate's time)
        self.method: SQP | IpoptNLP | None = None

    def configure(self, max_iterations: int, tolerance: float, method: str) -> None:
        """Choose the solver: ``sqp`` (on the condensed QP) or ``ipopt``; the lane bounds'
        slack penalty is the QP structure's (``structure.lane``)."""
        if method == "ipopt":
            structure = getattr(self.solver, "structure", None)
            lane = structure.lane if structure is not None else None
            self.method = IpoptNLP(self.hz, self.bike, self.ts, self.weights, self.limits,
                                   lane)
            return
        if not isinstance(self.solver, CondensedQP):
            raise TypeError("the SQP needs the condensed QP solver")
        self.method = SQP(self.hz, self.bike, self.ts, self.weights, self.solver,
                          max_iterations, tolerance)

    def _method(self) -> SQP | IpoptNLP:
        if self.method is None:
            self.configure(20, 1e-8, "sqp")
        assert self.method is not None
        return self.method

    @property
    def solver_name(self) -> str:
        return "ipopt" if isinstance(self._method(), IpoptNLP) else "sqp+daqp"

    def horizon_data(self, measured: FloatArray) -> tuple[FloatArray, FloatArray,
                                                          FloatArray, FloatArray]:
        raise NotImplementedError("nmpc has no single affine model: see SQP")

    def initial_moves(self) -> FloatArray:
        """The warm start (m,): the previous plan shifted by one, or the last input held."""
        plan = self.plan
        if plan is None:
            return np.full(self.m, self.u_prev)
        return plan[self._shifted]

    def step(self, measured: FloatArray, window: Window) -> StepResult:
        if self.lane is not None:
            return self._lane_step(measured, window, self.lane)
        start = time.perf_counter()
        solution, sqp_iters, norm = self._method().solve(self.initial_moves(), measured,
                                                         window, self.u_prev, self.slip_bias,
                                                         self.heading_bias, self.speed_ratio)
        beta, status = self._accept(solution)
        elapsed = time.perf_counter() - start
        return StepResult(beta, status, solution.iterations, elapsed,
                          extra=(sqp_iters, norm))

    def _lane_step(self, measured: FloatArray, window: Window, lane: LaneBound) -> StepResult:
        """:meth:`step` with the soft lane bounds (docs/lane.md); logs the largest slack."""
        start = time.perf_counter()
        bound = lane(window)
        solution, sqp_iters, norm = self._method().solve(self.initial_moves(), measured,
                                                         window, self.u_prev, self.slip_bias,
                                                         self.heading_bias, self.speed_ratio,
                                                         bound)
        beta, status = self._accept(solution)
        elapsed = time.perf_counter() - start
        slack = solution.slack if status != STATUS_FAILED else math.nan
        return StepResult(beta, status, solution.iterations, elapsed,
                          extra=(sqp_iters, norm, slack))
