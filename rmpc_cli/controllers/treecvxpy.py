"""The scenario tree's QP declared in CVXPY: the definition the fast path must reproduce.

As :class:`~rmpc_cli.controllers.qp.CvxpyQP` declares the nominal problem, with the states
kept as variables, this declares the tree (docs/multistage.md): the unknowns ``x`` (n,)
with each scenario's moves ``E_s x``, one state trajectory per scenario following its own
affine model ``z_{i+1} = A_si z_i + B_si u_si + c_si`` (its l_r, speed and slip offset,
linearized along its own plan, the steering map folded into ``B`` and ``c``), the cost
``J_s`` of :mod:`rmpc_cli.controllers.base` per scenario, the input and rate bounds on
``x`` and, with lane bounds, a slack per scenario and step. The objective is the weighted
mean of the scenario costs, or the epigraph ``t + eps mean`` with ``J_s + P_s <= t``
(``eps`` = :data:`~rmpc_cli.controllers.worst.TIE_WEIGHT`): a second-order cone program,
which needs a conic solver (Clarabel, SCS, ECOS; not OSQP). Declared once with parameters
(DPP); each solve assigns them.
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np

from rmpc_cli.controllers.lane import declare_cvxpy
from rmpc_cli.controllers.qp import (
    OSQP_SETTINGS,
    QPData,
    QPSolution,
    QPStructure,
    solve_outcome,
    tracking_terms,
)
from rmpc_cli.controllers.scenarios import ScenarioTree
from rmpc_cli.controllers.worst import TIE_WEIGHT


def conic_solvers() -> list[str]:
    """Lower-case names of the installed CVXPY solvers that take second-order cones."""
    import cvxpy as cp
    from cvxpy.reductions.solvers.defines import CONIC_SOLVERS

    return sorted(s.lower() for s in cp.installed_solvers() if s in CONIC_SOLVERS
                  and s not in ("OSQP",))


class CvxpyTreeQP:
    """The tree's QP in CVXPY (see the module docstring).

    Parameters
    ----------
    structure : QPStructure
        Sizes, weights and limits of one scenario's problem (the nominal controller's).
    tree : ScenarioTree
        The scenarios' layout and weights.
    objective : {"mean", "worst"}
        What is minimized.
    solver : str
        An installed CVXPY solver name.
    """

    def __init__(self, structure: QPStructure, tree: ScenarioTree, objective: str,
                 solver: str = "clarabel") -> None:
        import cvxpy as cp

        st = structure
        self.structure = st
        self.tree = tree
        self.name = solver.lower()
        n, p, m, nz = tree.n, st.p, st.m, st.n
        S = tree.S
        self.x = cp.Variable(n, name="x")
        self.u_prev = cp.Parameter(name="u_prev")
        self.rows = cp.Parameter((p, nz), name="C")
        self.targets = cp.Parameter((p, 2), name="r")
        e0 = np.zeros(n)
        e0[0] = 1.0
        rate = tree.rate_rows @ self.x - e0 * self.u_prev
        constraints: list[Any] = [cp.abs(self.x) <= st.beta_max, cp.abs(rate) <= st.dbeta_max]
        blocking = st.blocking()
        diff = st.differencing()
        self.a: list[Any] = []
        self.b: list[Any] = []
        self.c: list[Any] = []
        self.z0: list[Any] = []
        self.z: list[Any] = []
        self.slack: list[Any] = []
        self.lane_bound: Any = None
        if st.lane is not None:
            self.lane_bound = cp.Parameter(p, name="lane_bound")
        costs = []
        for s in range(S):
            select = np.zeros((m, n))
            select[np.arange(m), tree.index[s]] = 1.0
            u = select @ self.x
            a = cp.Parameter((nz * p, nz), name=f"A{s}")
            b = cp.Parameter((p, nz), name=f"B{s}")
            c = cp.Parameter((p, nz), name=f"c{s}")
            z0 = cp.Parameter(nz, name=f"z0_{s}")
            z = cp.Variable((p + 1, nz), name=f"z{s}")
            u_full = blocking @ u
            constraints.append(z[0] == z0)
            for i in range(p):
                constraints.append(z[i + 1] == a[nz * i:nz * (i + 1), :] @ z[i]
                                   + b[i] * u_full[i] + c[i])
            du = diff @ u - np.eye(m)[0] * self.u_prev
            lateral, terms = tracking_terms(st, z, self.rows, self.targets, u_full, du)
            if st.lane is not None:
                _, sl, lane_rows, lane_cost = declare_cvxpy(
                    lateral, p, st.lane, bound=self.lane_bound, name=f"lane_slack{s}")
                constraints += lane_rows
                terms.append(lane_cost)
                self.slack.append(sl)
            costs.append(cp.sum(terms))
            self.a.append(a)
            self.b.append(b)
            self.c.append(c)
            self.z0.append(z0)
            self.z.append(z)
        w = tree.weights
        mean = cp.sum([float(w[s]) * costs[s] for s in range(S)])
        if objective == "worst" and S > 1:
            t = cp.Variable(name="t")
            constraints += [cost <= t for cost in costs]
            goal = t + TIE_WEIGHT * mean
        else:
            goal = mean
        self.problem = cp.Problem(cp.Minimize(goal), constraints)

    def assign(self, data: list[QPData], bound: FloatLike) -> None:
        """Set every parameter from the scenarios' data (one :class:`QPData` each; the rows,
        targets and last input are the first's: one window for all)."""
        first = data[0]
        self.rows.value = first.rows
        self.targets.value = first.targets
        self.u_prev.value = first.u_prev
        for s, d in enumerate(data):
            self.a[s].value = d.a.reshape(-1, d.a.shape[-1])
            self.b[s].value = d.b
            self.c[s].value = d.c
            self.z0[s].value = d.z0
        if self.lane_bound is not None:
            if bound is None:
                raise ValueError("this QP has lane bounds: give them")
            self.lane_bound.value = bound

    def solve(self, data: list[QPData], bound: FloatLike = None,
              **options: Any) -> QPSolution:
        """Assign and solve; a solver error or a non-optimal status is a failed solve (the
        solution's ``u`` is the tree's unknowns, ``slack`` the largest lane slack, m)."""
        import cvxpy as cp

        self.assign(data, bound)
        opts: dict[str, Any] = dict(OSQP_SETTINGS) if self.name == "osqp" else {}
        opts.update(options)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                self.problem.solve(solver=self.name.upper(), **opts)
        except (cp.error.SolverError, ValueError, ArithmeticError):
            return QPSolution(None, "failed", 0)
        status, iters = solve_outcome(self.problem)
        if status == "failed" or self.x.value is None:
            return QPSolution(None, "failed", iters)
        slack = math.nan
        if self.slack:
            slack = max(max(float(np.max(sl.value)) for sl in self.slack), 0.0)
        return QPSolution(np.array(self.x.value, dtype=float), status, iters, slack=slack)


FloatLike = Any
