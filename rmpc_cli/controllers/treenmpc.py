"""``nmpc`` with ``controller.robust``: multi-stage NMPC over a scenario tree.

Each scenario's NLP is nmpc's (docs/nmpc.md) with its own Euler bicycle: its l_r, its speed
(``speed_scale`` times the speed the controller assumes) and its slip angle
``g_s(u) + slip_offset_s + d``, where ``g_s`` maps the command to the scenario's slip angle
through its l_r (:class:`~rmpc_cli.controllers.scenarios.SteeringMap`) and ``d`` is the
filter's slip bias. The unknowns are the tree's (:class:`ScenarioTree`); the objective is
the weighted mean of the scenario costs or the largest one (docs/multistage.md).

- :class:`~rmpc_cli.controllers.treeresiduals.TreeResiduals`: every scenario's residuals and
  Jacobian at the tree's unknowns in a few batched array operations.
- :class:`TreeSQP` (``solver: default``): Gauss-Newton SQP on the tree's QP
  (:class:`~rmpc_cli.controllers.treeqp.TreeQP`, DAQP), the first step in full and every
  later one through a backtracking line search on the true NLP merit, as nmpc's SQP.
- :class:`TreeIpopt` (``solver: ipopt``): CasADi + IPOPT on the same NLP, the accuracy
  reference.
- :class:`MultiStageNMPC`: the controller.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from rmpc_cli.controllers.base import STATUS_FAILED, CostWeights, Limits, StepResult
from rmpc_cli.controllers.condensed import CondensedQP, Horizon
from rmpc_cli.controllers.lane import LaneWeights
from rmpc_cli.controllers.multistage import TreeController
from rmpc_cli.controllers.nmpc import (
    ARMIJO,
    IPOPT_OPTIONS,
    MAX_HALVINGS,
    IpoptNLP,
    NonlinearMPC,
    ipopt_solution,
    nlp_parameters,
)
from rmpc_cli.controllers.qp import QPSolution
from rmpc_cli.controllers.scenarios import Scenario, ScenarioTree, SteeringMap
from rmpc_cli.controllers.treeqp import TreeQP
from rmpc_cli.controllers.treeresiduals import TreeResiduals
from rmpc_cli.controllers.worst import TIE_WEIGHT
from rmpc_cli.model.plant import Bicycle, FloatArray
from rmpc_cli.references.base import Window


class TreeSQP:
    """Gauss-Newton SQP on the tree's QP (``solver: default``).

    Parameters
    ----------
    residuals : TreeResiduals
        The scenarios' residual maps.
    qp : TreeQP
        The tree's QP (mean, lane bounds, or worst).
    lane : LaneWeights or None
        The slack penalty of the lane bounds.
    max_iterations, tolerance
        As nmpc's (``controller.nmpc``).
    """

    name = "daqp"

    def __init__(self, residuals: TreeResiduals, qp: TreeQP, lane: LaneWeights | None,
                 max_iterations: int, tolerance: float) -> None:
        self.res = residuals
        self.qp = qp
        self.lane = lane
        self.tree = qp.tree
        self.max_iterations = max_iterations
        self.tolerance = tolerance
        self.worst = qp.objective == "worst" and qp.tree.S > 1
        from rmpc_cli.controllers import treekernels  # numba: where a tree runs

        self._mean_slope = treekernels.mean_slope

    def _penalties(self, e: FloatArray, bound: FloatArray | None) -> FloatArray:
        """Every scenario's least-slack penalty (S,) of its lateral errors ``e`` (S, p)."""
        if bound is None or self.lane is None:
            return np.zeros(self.tree.S)
        s = np.maximum(np.abs(e) - bound, 0.0)
        out: FloatArray = self.lane.l1 * s.sum(axis=1) + self.lane.l2 * np.einsum(
            "si,si->s", s, s)
        return out

    def merit(self, values: FloatArray) -> float:
        """The NLP merit of the scenario costs ``values`` (S,) (slack penalties included)."""
        w = self.tree.weights
        if self.worst:
            return float(np.max(values)) + TIE_WEIGHT * float(w @ values)
        return float(w @ values)

    def true_values(self, x: FloatArray, bound: FloatArray | None) -> FloatArray:
        """Every scenario's NLP cost plus its slack penalty at ``x`` (forward simulation)."""
        values = self.res.costs(x)
        if bound is not None and self.lane is not None:
            values = values + self._penalties(self.res.errors(x)[0], bound)
        return values

    def _at(self, x: FloatArray, u_prev: float, bound: FloatArray | None,
            ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray | None, FloatArray]:
        """The QP's blocks at ``x`` (the Gauss-Newton maps there), the lateral maps (with lane
        bounds) and every scenario's true cost plus slack penalty (exact: the maps are exact
        at their own point)."""
        qp = self.qp
        maps, hess, grad, const, values = self.res.point(x, qp.qp._hess2, qp.qp._rate2x2,
                                                         qp._rate0)
        emap = None
        if bound is not None and self.lane is not None:
            emap = qp.stacked_lateral(maps)
            e = np.einsum("sij,sj->si", emap[:, :, 1:], self.tree.moves(x)) + emap[:, :, 0]
            values = values + self._penalties(e, bound)
        return hess, grad, const, emap, values

    def solve(self, start: FloatArray, measured: FloatArray, window: Window, u_prev: float,
              slip_bias: float = 0.0, heading_bias: float = 0.0, ratio: float = 1.0,
              bound: FloatArray | None = None) -> tuple[QPSolution, int, float]:
        """Iterate from the tree's unknowns ``start`` (n,): the solution (its ``u`` the
        unknowns; ``optimal`` when the largest move change is at most the tolerance,
        ``inaccurate`` at ``max_iterations``, ``failed`` when the first QP fails), the SQP
        iterations and the last step norm (rad).

        The blocks built at a full step are the next iteration's, and they give the true
        cost there, so the line search simulates only when it backtracks."""
        res, qp = self.res, self.qp
        res.prepare(measured, window, u_prev, slip_bias, heading_bias, ratio)
        x = np.array(start, dtype=float)
        hess, grad, const, emap, values = self._at(x, u_prev, bound)
        qp_iters = 0
        norm = math.inf
        slack = math.nan
        for it in range(1, self.max_iterations + 1):
            # later QPs start from the last QP's active set (TreeQP.solve_mean: held and
            # KKT-checked, else DAQP from the rows nearly active at the iterate)
            qp.warm = x if it > 1 else None
            sol = qp.solve_blocks(hess, grad, const, u_prev, emap, bound, start=float(x[0]))
            qp_iters += sol.iterations
            new = sol.u
            if new is None or not np.all(np.isfinite(new)):
                if it == 1:
                    return QPSolution(None, "failed", qp_iters), it, math.inf
                return QPSolution(x, "inaccurate", qp_iters, slack=slack), it - 1, norm
            slack = sol.slack
            direction = new - x
            norm = float(np.max(np.abs(direction)))
            if norm <= self.tolerance:
                return QPSolution(new, "optimal", qp_iters, slack=slack), it, norm
            trial = new
            blocks = self._at(trial, u_prev, bound)
            if it > 1:  # Armijo on the true merit (the first step is taken in full)
                current = self.merit(values)
                slope = self._slope(x, new, hess, grad, const, emap, bound, values)
                tol = 1e-13 * (1.0 + abs(current))
                if self.merit(blocks[-1]) > current + ARMIJO * slope + tol:
                    step = 0.5
                    for _ in range(MAX_HALVINGS):
                        trial = x + step * direction
                        if self.merit(self.true_values(trial, bound)) <= current + \
                                ARMIJO * step * slope + tol:
                            break
                        step *= 0.5
                    else:
                        trial = new  # round-off: the next QP decides convergence
                    blocks = self._at(trial, u_prev, bound)
            x = trial
            hess, grad, const, emap, values = blocks
        return QPSolution(x, "inaccurate", qp_iters, slack=slack), self.max_iterations, norm

    def _slope(self, x: FloatArray, new: FloatArray, hess: FloatArray, grad: FloatArray,
               const: FloatArray, emap: FloatArray | None, bound: FloatArray | None,
               values: FloatArray) -> float:
        """The predicted change of the merit from ``x`` to the QP's point ``new``: for
        ``mean`` the first-order change of the costs (their gradient at ``x`` is exact) plus
        the change of the linearized errors' slack penalty; for ``worst`` the change of the
        merit of the Gauss-Newton models. Negative away from a solution."""
        tree = self.tree
        u_new = tree.moves(new)
        pen_new = np.zeros(tree.S)
        if emap is not None and bound is not None:
            e_new = np.einsum("sij,sj->si", emap[:, :, 1:], u_new) + emap[:, :, 0]
            pen_new = self._penalties(e_new, bound)
        if self.worst:
            model = self.qp.costs(new, hess, grad, const) + pen_new
            return min(self.merit(model) - self.merit(values), 0.0)
        first = self._mean_slope(x, new, tree.index, hess, grad, tree.weights)
        if emap is None or bound is None:
            return min(first, 0.0)
        costs = self.qp.costs(x, hess, grad, const)
        # values - costs: the penalties at x
        return min(first + float(tree.weights @ (pen_new - (values - costs))), 0.0)


class TreeIpopt:
    """The tree's NLP in CasADi, solved by IPOPT (``solver: ipopt``), built once.

    The parameters are nmpc's (:class:`~rmpc_cli.controllers.nmpc.IpoptNLP`); the unknowns
    are the tree's (n), then, with lane bounds, each scenario's slacks (S p), then, for
    ``worst``, the epigraph variable t.
    """

    name = "ipopt"

    def __init__(self, hz: Horizon, bike: Bicycle, ts: float, weights: CostWeights,
                 limits: Limits, tree: ScenarioTree, objective: str,
                 lane: LaneWeights | None = None) -> None:
        import casadi as ca

        p, m, n, S = hz.p, hz.m, tree.n, tree.S
        self.tree = tree
        x = ca.SX.sym("x", n)
        par = ca.SX.sym("P", 5 + 4 * p)
        psi0, u_prev, slip, hbias = par[0], par[1], par[2], par[3]
        sn, cs = par[4:4 + p], par[4 + p:4 + 2 * p]
        off, target = par[4 + 2 * p:4 + 3 * p], par[4 + 3 * p:4 + 4 * p]
        ratio = par[4 + 4 * p]
        worst = objective == "worst" and S > 1
        costs: list[Any] = []
        plain: list[Any] = []
        lats: list[Any] = []
        for s, sc in enumerate(tree.scenarios):
            sb = sc.bike(bike)
            steer = SteeringMap(bike, sb)
            tv = ts * bike.speed * sc.speed_scale * ratio
            kr = ts * bike.speed / sb.lr * sc.speed_scale * ratio
            moves = [x[int(i)] for i in tree.index[s]]
            px: Any = 0.0
            py: Any = 0.0
            psi: Any = psi0
            cost: Any = 0.0
            lat_s = []
            for i in range(p):
                u = moves[min(i, m - 1)]
                mapped = u if steer.identity else ca.atan(steer.kappa * ca.tan(u))
                w = mapped + sc.slip_offset + slip
                px = px + tv * ca.cos(psi + w)
                py = py + tv * ca.sin(psi + w)
                psi = psi + kr * ca.sin(w)
                lat = cs[i] * py - sn[i] * px + off[i]
                lat_s.append(lat)
                cost = cost + weights.output**2 * lat**2 \
                    + weights.heading**2 * (psi + hbias - target[i])**2 + weights.input**2 * u**2
            rate = ca.vertcat(moves[0] - u_prev, *[moves[j] - moves[j - 1] for j in range(1, m)])
            cost = cost + weights.input_rate**2 * ca.sumsqr(rate)
            costs.append(cost)
            plain.append(cost)
            lats.append(ca.vertcat(*lat_s))
        rows = tree.rate_rows
        rate_g = ca.mtimes(ca.DM(rows), x) - ca.vertcat(u_prev, ca.DM.zeros(n - 1))
        unknowns: list[Any] = [x]
        g: list[Any] = [rate_g]  # the constraint rows
        self._bounds_x = (np.full(n, -limits.beta_max), np.full(n, limits.beta_max))
        lbx, ubx = list(self._bounds_x[0]), list(self._bounds_x[1])
        self.lane = lane
        self.n, self.p, self.S = n, p, S
        if lane is not None:
            slack = ca.SX.sym("s", S * p)
            unknowns.append(slack)
            for s in range(S):
                sl = slack[s * p:(s + 1) * p]
                g += [lats[s] - sl, lats[s] + sl]
                costs[s] = costs[s] + lane.l1 * ca.sum1(sl) + lane.l2 * ca.sumsqr(sl)
            lbx += [0.0] * (S * p)
            ubx += [np.inf] * (S * p)
        share = tree.weights
        mean = sum(float(share[s]) * costs[s] for s in range(S))
        if worst:
            t = ca.SX.sym("t")
            unknowns.append(t)
            g += [costs[s] - t for s in range(S)]
            lbx.append(-np.inf)
            ubx.append(np.inf)
            f = t + TIE_WEIGHT * mean
        else:
            f = mean
        self.worst = worst
        self._lbx, self._ubx = np.array(lbx), np.array(ubx)
        self._dbeta = limits.dbeta_max
        self._lateral = ca.Function("lateral", [x, par], [ca.vertcat(*lats)])
        # the scenario costs without slacks (the warm start's epigraph variable adds them)
        self._costs = ca.Function("costs", [x, par], [ca.vertcat(*plain)])
        nlp: dict[str, Any] = {"x": ca.vertcat(*unknowns), "p": par, "f": f,
                               "g": ca.vertcat(*g)}
        self._solver = ca.nlpsol("tree", "ipopt", nlp, dict(IPOPT_OPTIONS))

    def parameters(self, measured: FloatArray, window: Window, u_prev: float,
                   slip_bias: float = 0.0, heading_bias: float = 0.0,
                   ratio: float = 1.0) -> FloatArray:
        """The parameter vector (5 + 4p,) of one step, nmpc's (:func:`nlp_parameters`)."""
        return nlp_parameters(measured, window, u_prev, slip_bias, heading_bias, ratio)

    def solve(self, start: FloatArray, measured: FloatArray, window: Window, u_prev: float,
              slip_bias: float = 0.0, heading_bias: float = 0.0, ratio: float = 1.0,
              bound: FloatArray | None = None) -> tuple[QPSolution, int, float]:
        """Solve from the tree's unknowns ``start`` (n,) (as :meth:`IpoptNLP.solve`)."""
        params = self.parameters(measured, window, u_prev, slip_bias, heading_bias, ratio)
        n, p, S = self.n, self.p, self.S
        x0 = np.clip(start, self._bounds_x[0], self._bounds_x[1])
        parts = [x0]
        inf = np.inf
        lbg = [np.full(n, -self._dbeta)]
        ubg = [np.full(n, self._dbeta)]
        if self.lane is not None:
            if bound is None:
                raise ValueError("this NLP has lane bounds: give them")
            lat = np.asarray(self._lateral(x0, params), dtype=float).reshape(S, p)
            parts.append(np.maximum(np.abs(lat) - bound, 0.0).ravel())
            for _ in range(S):
                lbg += [np.full(p, -inf), -bound]
                ubg += [bound, np.full(p, inf)]
        if self.worst:
            values = np.asarray(self._costs(x0, params), dtype=float).ravel()
            if self.lane is not None:
                over = np.maximum(np.abs(np.asarray(self._lateral(x0, params),
                                                    dtype=float).reshape(S, p)) - bound, 0.0)
                values = values + self.lane.l1 * over.sum(axis=1) + self.lane.l2 * (
                    over * over).sum(axis=1)
            parts.append(np.array([float(np.max(values))]))
            lbg.append(np.full(S, -inf))
            ubg.append(np.zeros(S))
        try:
            out = self._solver(x0=np.concatenate(parts), p=params, lbx=self._lbx,
                               ubx=self._ubx, lbg=np.concatenate(lbg), ubg=np.concatenate(ubg))
        except RuntimeError:
            return QPSolution(None, "failed", 0), 0, math.nan
        found = np.asarray(out["x"], dtype=float).ravel()
        slack = math.nan
        if self.lane is not None:
            slack = max(float(np.max(found[n:n + S * p])), 0.0)
        return ipopt_solution(self._solver.stats(), found, found[:n], slack), 0, math.nan


class MultiStageNMPC(TreeController, NonlinearMPC):
    """``nmpc`` over a scenario tree (see the module docstring)."""

    def set_scenarios(self, scenarios: list[Scenario], weights: FloatArray,
                      robust_horizon: int, objective: str) -> None:
        super().set_scenarios(scenarios, weights, robust_horizon, objective)
        tree = self.tree
        assert tree is not None
        structure = getattr(self.solver, "structure", None)
        lane = structure.lane if structure is not None else None
        self.tree_method: TreeSQP | TreeIpopt | None = None
        if tree.trivial:
            return
        if isinstance(self.method, IpoptNLP):
            self.tree_method = TreeIpopt(self.hz, self.bike, self.ts, self.weights, self.limits,
                                         tree, objective, lane)
            return
        assert isinstance(self.solver, CondensedQP)
        sqp = self.method
        assert sqp is not None
        residuals = TreeResiduals(self.hz, self.bike, self.ts, self.weights, self.solver, tree)
        self.tree_method = TreeSQP(residuals, TreeQP(self.solver, tree, objective), lane,
                                   sqp.max_iterations, sqp.tolerance)

    def tree_qp(self) -> TreeQP | None:
        method = getattr(self, "tree_method", None)
        return method.qp if isinstance(method, TreeSQP) else None

    def configure(self, max_iterations: int, tolerance: float, method: str) -> None:
        super().configure(max_iterations, tolerance, method)
        if self.tree is not None:  # rebuild the tree's solver for the new method
            assert self.tree is not None
            self.set_scenarios(self.tree.scenarios, self.tree.weights, self.tree.r,
                               self.objective)

    def tree_start(self) -> FloatArray:
        """The warm start (n,): every scenario's previous moves shifted by one (the last
        held), the shared ones their weighted mean; the last input held before a plan."""
        tree = self.tree
        assert tree is not None
        if self.tree_plan is None:
            return np.full(tree.n, self.u_prev)
        shifted = self.scenario_plans()[:, self._shifted]
        return tree.start(shifted)

    def step(self, measured: FloatArray, window: Window) -> StepResult:
        if not self.engaged:
            return super().step(measured, window)
        start = time.perf_counter()
        method = self.tree_method
        assert method is not None
        bound = self.lane(window) if self.lane is not None else None
        solution, sqp_iters, norm = method.solve(self.tree_start(), measured, window,
                                                 self.u_prev, self.slip_bias,
                                                 self.heading_bias, self.speed_ratio, bound)
        beta, status = self._accept_tree(solution)
        elapsed = time.perf_counter() - start
        extra: tuple[float, ...] = (sqp_iters, norm)
        if self.lane is not None:
            extra = (*extra, solution.slack if status != STATUS_FAILED else math.nan)
        return StepResult(beta, status, solution.iterations, elapsed, extra=extra)

    def scenario_euler(self, s: int, measured: FloatArray, moves: FloatArray) -> FloatArray:
        """Scenario s's predicted positions (p + 1, 2), m, global frame, under its moves
        ``moves`` (m,): its own Euler bicycle (the NLP's model)."""
        steer = self._steer[s]
        bike = self._bikes[s]
        speed = self.bike.speed * self.scenario_speed(s)
        if speed != bike.speed:
            bike = Bicycle(speed=speed, lf=bike.lf, lr=bike.lr)
        u = np.asarray(moves, dtype=float)[np.minimum(np.arange(self.p), self.m - 1)]
        w = (u if steer.identity else steer(u)) + float(self._offsets[s]) + self.slip_bias
        out = np.empty((self.p + 1, 2))
        z = np.array([0.0, 0.0, float(measured[2])])
        out[0] = 0.0
        for i in range(self.p):
            z = bike.euler(z, float(w[i]), self.ts)
            out[i + 1] = z[:2]
        out += np.asarray(measured, dtype=float)[:2]
        return out

    def scenario_positions(self, measured: FloatArray, tree_plan: FloatArray) -> FloatArray:
        tree = self.tree
        assert tree is not None
        moves = tree.moves(tree_plan)
        return np.stack([self.scenario_euler(s, measured, moves[s]) for s in range(tree.S)])

    def predicted_positions(self, measured: FloatArray, plan: FloatArray) -> FloatArray:
        """The representative scenario's Euler prediction under ``plan`` (m,), (p + 1, 2)."""
        tree = self.tree
        if tree is None:
            raise NotImplementedError("a controller without a tree")
        return self.scenario_euler(tree.representative, measured, plan)


__all__ = ["MultiStageNMPC", "TreeIpopt", "TreeResiduals", "TreeSQP"]
