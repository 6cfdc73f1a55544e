"""The scenario tree's condensed QP on the fast path (docs/multistage.md, section 3).

Every scenario's cost is the nominal controller's condensed cost of its own moves
(:meth:`CondensedQP.finish` on its error maps): ``J_s = 1/2 U_s' H_s U_s + f_s' U_s + k_s``.
The tree's QP over its unknowns ``x`` (``U_s = x[index[s]]``, :class:`ScenarioTree`) is

    mean:   min sum_s w_s J_s(x)            (H = sum_s w_s E_s' H_s E_s, f likewise)
    worst:  min max_s J_s(x) + eps mean     (:class:`~rmpc_cli.controllers.worst.WorstCase`)

    s.t.    |x| <= beta_max,  |R x - e0 u_prev| <= dbeta_max   (R: the tree's rate rows)

and, with lane bounds, every scenario's predicted lateral errors are softly bounded, each
scenario's slack weighed by its ``w_s`` in the mean (:class:`SoftLane` on the stacked rows).
One scenario with weight 1 is the nominal QP bit for bit: its blocks are copied, not summed.
The mean QP with robust horizon 1, no lane bounds and at least :data:`SPLIT_MIN_SCENARIOS`
scenarios is solved by decomposition over the scenarios
(:class:`~rmpc_cli.controllers.treesplit.SplitMean`); everything else by DAQP on the dense
tree QP. The blocks, the bound-free minimum and the assembly are compiled kernels
(:mod:`~rmpc_cli.controllers.treekernels`).
"""

from __future__ import annotations

import math

import daqp
import numpy as np

from rmpc_cli.controllers.condensed import CondensedQP
from rmpc_cli.controllers.lane import SoftLane, lateral_errors
from rmpc_cli.controllers.qp import QPSolution
from rmpc_cli.controllers.scenarios import ScenarioTree
from rmpc_cli.controllers.treesplit import SplitMean
from rmpc_cli.controllers.worst import WorstCase
from rmpc_cli.model.plant import FloatArray

_OK_FLAGS = (1, 2)
#: the decomposition over the scenarios solves the mean QP from this many scenarios on
#: (below, DAQP on the dense tree QP is faster: measured, docs/multistage.md section 6)
SPLIT_MIN_SCENARIOS = 16
#: a guessed active set of the mean QP is its solution when every other row holds to this
#: (rad; DAQP's own primal tolerance is 1e-6) and every multiplier has its sign to
#: :data:`KKT_DUAL_TOL` (:func:`~rmpc_cli.controllers.treekernels.active_set_qp`)
KKT_PRIMAL_TOL = 1e-12
#: see :data:`KKT_PRIMAL_TOL` (cost units per rad; DAQP's default dual tolerance)
KKT_DUAL_TOL = 1e-12


class TreeQP:
    """The tree's QP for one controller: its blocks, its assembly and its solves.

    Parameters
    ----------
    qp : CondensedQP
        The nominal fast-path solver (sizes, weights, limits and the lane weights).
    tree : ScenarioTree
        The scenarios' layout and weights.
    objective : {"mean", "worst"}
        What is minimized.
    """

    def __init__(self, qp: CondensedQP, tree: ScenarioTree, objective: str) -> None:
        st = qp.structure
        self.qp = qp
        self.tree = tree
        self.objective = objective
        self.p = st.p
        n = tree.n
        self._up = np.concatenate([np.full(n, st.beta_max), np.full(n, st.dbeta_max)])
        self._lo = -self._up
        self._sense = np.zeros(2 * n, dtype=np.int32)
        self._beta = st.beta_max
        self._dbeta = st.dbeta_max
        self._rate0 = st.w_rate**2
        self.lane = None if st.lane is None else SoftLane(
            n, st.beta_max, st.dbeta_max, st.lane, diff=tree.rate_rows,
            row_scale=np.repeat(tree.weights, st.p))
        self.worst = WorstCase(tree, st.beta_max, st.dbeta_max, st.lane)
        #: the decomposition over the scenarios (mean, robust horizon 1, more than one
        #: scenario; docs/multistage.md, section 3), None where the dense QP solves
        self.split = SplitMean(tree, st.beta_max, st.dbeta_max) if (
            objective == "mean" and tree.r == 1 and tree.S >= SPLIT_MIN_SCENARIOS
            and tree.m > 1) else None
        # the compiled kernels (numba: imported where a tree runs, not before)
        from rmpc_cli.controllers import treekernels

        self._k_blocks = treekernels.tree_blocks
        self._k_unbounded = treekernels.tree_unbounded
        self._k_keeps = treekernels.keeps_bounds
        self._k_assemble = treekernels.tree_assemble
        self._k_active = treekernels.active_set_qp
        #: the multipliers (2n,) of the last dense solve (DAQP's rows and signs), the next
        #: warm solve's guess of the active set; None before one and after a cold solve
        #: (so a guess comes from the same step's last QP only: runs stay reproducible)
        self._lam: FloatArray | None = None
        self._scaled = not (tree.S == 1 and tree.weights[0] == 1.0)
        #: a point (n,) the next dense DAQP solve starts from (its primal start; the SQP
        #: sets its iterate), cleared by that solve; None: a cold start
        self.warm: FloatArray | None = None

    def blocks(self, maps: list[tuple[FloatArray, FloatArray | None]], u_prev: float,
               ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Each scenario's ``H_s`` (S, m, m), ``f_s`` (S, m) and ``k_s`` (S,) from its
        scaled error maps ``(lat, head)`` (each (p, m + 1), :meth:`CondensedQP.finish`, whose
        operations these are: one nominal scenario gives the nominal bits)."""
        S, m = self.tree.S, self.tree.m
        hess = np.empty((S, m, m))
        grad = np.empty((S, m))
        free = np.empty(S)
        qp = self.qp
        for s, (lat, head) in enumerate(maps):
            hess[s], grad[s] = qp.finish(lat, head, u_prev)
            f0 = float(np.dot(lat[:, 0], lat[:, 0]))
            if head is not None:
                f0 += float(np.dot(head[:, 0], head[:, 0]))
            free[s] = f0
        const = 0.5 * free + self._rate0 * u_prev**2
        return hess, grad, const

    def stacked_blocks(self, maps: FloatArray, u_prev: float,
                       ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """:meth:`blocks` from every scenario's maps stacked (S, q, m + 1), in one compiled
        call (:func:`~rmpc_cli.controllers.treekernels.tree_blocks`)."""
        S, m = self.tree.S, self.tree.m
        hess = np.empty((S, m, m))
        grad = np.empty((S, m))
        const = np.empty(S)
        self._k_blocks(np.ascontiguousarray(maps), self.qp._hess2, self.qp._rate2x2,
                       self._rate0, float(u_prev), hess, grad, const)
        return hess, grad, const

    def costs(self, x: FloatArray, hess: FloatArray, grad: FloatArray,
              const: FloatArray) -> FloatArray:
        """Every scenario's cost ``J_s`` (S,) at the tree's unknowns ``x`` from its blocks
        (exact where the blocks were built: the linearization is exact at its own point)."""
        return self.worst.costs(x, hess, grad, const)

    def assemble(self, hess: FloatArray, grad: FloatArray) -> tuple[FloatArray, FloatArray]:
        """The mean objective's ``(H, f)`` over the tree's unknowns (the sums of
        :meth:`ScenarioTree.assemble` of the weighted blocks, compiled: the same bits)."""
        out: tuple[FloatArray, FloatArray] = self._k_assemble(
            hess, grad, self.tree.weights, self.tree.index, self.tree.n, self._scaled)
        return out

    def free_minimum(self, hess_s: FloatArray, grad_s: FloatArray,
                     u_prev: float) -> FloatArray | None:
        """The mean QP's minimizer without bounds when it keeps them (then it is the QP's
        solution: the QP is convex), else None (see :meth:`unbounded`)."""
        return self.keeps_bounds(self.unbounded(hess_s, grad_s)[0], u_prev)

    def unbounded(self, hess_s: FloatArray, grad_s: FloatArray,
                  ) -> tuple[FloatArray | None, FloatArray | None]:
        """The mean QP's minimizer without bounds (n,) and the Schur complement of the
        shared moves (r, r) (the bound-free objective's Hessian in them), None when
        singular; by the tree's structure, not the n x n matrix: each scenario's free moves
        are eliminated from its own block ((m - r) x (m - r) systems) and the shared moves
        solve their Schur complement, O(S m^3) instead of DAQP's O(n^3) (docs/multistage.md,
        section 6; compiled, :func:`~rmpc_cli.controllers.treekernels.tree_unbounded`)."""
        tree = self.tree
        x = np.empty(tree.n)
        schur = np.empty((tree.r, tree.r))
        if not self._k_unbounded(hess_s, grad_s, tree.weights, tree.r, x, schur):
            return None, None
        return x, schur

    def keeps_bounds(self, x: FloatArray | None, u_prev: float) -> FloatArray | None:
        """``x`` (n,) when it is finite and keeps the input and rate bounds, else None."""
        if x is None or not self._k_keeps(x, self.tree.predecessor, float(u_prev),
                                          self._beta, self._dbeta):
            return None
        return x

    def solve_mean(self, hess: FloatArray, grad: FloatArray, u_prev: float,
                   warm: FloatArray | None = None) -> tuple[FloatArray | None, int]:
        """DAQP on the assembled mean QP ``(hess, grad)`` (n x n, n): the unknowns (or None)
        and DAQP's iterations. ``warm`` (n,), the SQP's iterate (the last QP's solution):
        first the last dense solve's active set is tried (its rows held, the KKT conditions
        checked: :func:`~rmpc_cli.controllers.treekernels.active_set_qp`; one iteration
        when it is the solution's), then DAQP from the rows nearly active at ``warm`` (its
        ``primal_start``). Either way the QP's solution, to round-off and DAQP's
        tolerances."""
        n = self.tree.n
        up, lo = self._up, self._lo
        up[n] = self._dbeta + u_prev  # the first shared move is u_0 - u_prev
        lo[n] = u_prev - self._dbeta
        if warm is not None and self._lam is not None:
            x = np.empty(n)
            lam = np.empty(2 * n)
            if self._k_active(hess, grad, self.tree.predecessor, self._lam, float(u_prev),
                              self._beta, self._dbeta, KKT_PRIMAL_TOL, KKT_DUAL_TOL, x, lam):
                self._lam = lam
                return x, 1
        self._lam = None
        try:
            if warm is None:
                x, _, flag, info = daqp.solve(hess, grad, self.tree.rate_rows, up, lo,
                                              self._sense)
            else:
                x, _, flag, info = daqp.solve(hess, grad, self.tree.rate_rows, up, lo,
                                              self._sense, primal_start=warm)
        except (ValueError, ArithmeticError):
            return None, 0
        iters = int(info.get("iterations", 0))
        if flag not in _OK_FLAGS:
            return None, iters
        self._lam = np.asarray(info["lam"], dtype=float)
        return x, iters

    def lateral(self, maps: list[tuple[FloatArray, FloatArray | None]]) -> FloatArray:
        """Each scenario's lateral errors (m) as maps of its moves, (S, p, m + 1)."""
        scale = self.qp.lat_scale
        return np.stack([lateral_errors(lat, scale) for lat, _ in maps])

    def solve(self, maps: list[tuple[FloatArray, FloatArray | None]] | FloatArray,
              u_prev: float, bound: FloatArray | None = None,
              ) -> tuple[QPSolution, FloatArray, FloatArray, FloatArray]:
        """The step's tree QP from each scenario's error maps (a list of ``(lat, head)`` or
        stacked (S, q, m + 1)): the solution and the scenario blocks ``(H_s, f_s, k_s)``
        (see :meth:`solve_blocks`)."""
        if isinstance(maps, np.ndarray):
            hess_s, grad_s, const_s = self.stacked_blocks(maps, u_prev)
            emap = self.stacked_lateral(maps) if bound is not None else None
        else:
            hess_s, grad_s, const_s = self.blocks(maps, u_prev)
            emap = self.lateral(maps) if bound is not None else None
        return self.solve_blocks(hess_s, grad_s, const_s, u_prev, emap, bound), hess_s, \
            grad_s, const_s

    def stacked_lateral(self, maps: FloatArray) -> FloatArray:
        """:meth:`lateral` of stacked maps (S, q, m + 1)."""
        out: FloatArray = maps[:, :self.p] * (1.0 / self.qp.lat_scale)
        return out

    def solve_blocks(self, hess_s: FloatArray, grad_s: FloatArray, const_s: FloatArray,
                     u_prev: float, emap: FloatArray | None = None,
                     bound: FloatArray | None = None, start: float | None = None,
                     ) -> QPSolution:
        """The tree's QP from the scenario blocks: its ``u`` the tree's unknowns (n,),
        ``slack`` the largest lane slack (m). ``emap`` (S, p, m + 1): each scenario's lateral
        errors (m) as maps of its moves, and ``bound`` (p,) the lane bound (m), with lane
        bounds. ``start``: a first guess of the shared move (rad) for the decomposition over
        the scenarios (:class:`~rmpc_cli.controllers.treesplit.SplitMean`; default the
        bound-free minimum's). DAQP on the dense mean QP starts from :attr:`warm` when it is
        set (and clears it)."""
        slack = math.nan
        free = None
        warm, self.warm = self.warm, None
        if warm is None:
            self._lam = None  # a cold solve: no active set kept from another step or run
        if self.split is not None and bound is None and start is not None:
            # robust horizon 1, mean, no lane, a first guess: the scenarios' decomposition
            # (it finds the bound-free minimum too, when that keeps the bounds)
            split = self.split.solve(hess_s, grad_s, u_prev, start, 0.0)
            if split is not None:
                return QPSolution(split, "optimal", self.split.iterations)
        if self.tree.S > 1:
            unbounded, schur = self.unbounded(hess_s, grad_s)
            free = self.keeps_bounds(unbounded, u_prev)
            if free is None and self.split is not None and bound is None \
                    and unbounded is not None and schur is not None:
                # robust horizon 1, mean, no lane: the scenarios' decomposition
                guess = float(unbounded[0]) if start is None else start
                split = self.split.solve(hess_s, grad_s, u_prev, guess, float(schur[0, 0]))
                if split is not None:
                    return QPSolution(split, "optimal", self.split.iterations)
        if free is not None and self.objective == "mean" and bound is None:
            return QPSolution(free, "optimal", 0, slack=slack)
        hess, grad = self.assemble(hess_s, grad_s)
        x: FloatArray | None = free
        iters = 0
        if x is None:
            x, iters = self.solve_mean(hess, grad, u_prev, warm)
        if x is None:
            return QPSolution(None, "failed", iters)
        if self.objective == "worst" and self.tree.S > 1:
            found, n_iter, slack = self.worst.solve(x, hess_s, grad_s, const_s, u_prev, emap,
                                                    bound)
            iters += n_iter
            if found is None:
                return QPSolution(None, "failed", iters)
            status = "optimal" if self.worst.converged else "inaccurate"
            return QPSolution(found, status, iters, slack=slack)
        if bound is not None and self.lane is not None:
            assert emap is not None
            stacked = self.tree.expand(emap)
            found_soft, iters, slack = self.lane.solve(x, iters, hess, grad, stacked,
                                                       np.tile(bound, self.tree.S), u_prev)
            if found_soft is None:
                return QPSolution(None, "failed", iters)
            x = found_soft
        return QPSolution(x, "optimal", iters, slack=slack)
