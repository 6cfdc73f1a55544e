"""The horizon QP: its data, its structure, and the CVXPY declaration that defines it.

:class:`CvxpyQP` declares the problem of :mod:`rmpc_cli.controllers.base` ONCE with
``cp.Parameter`` objects (DPP); each solve only assigns values. It is the definition of
every controller's problem; faster solvers must reproduce its answers.

CVXPY is imported only when a :class:`CvxpyQP` is built or solved (or
:func:`installed_solvers` is called): it costs about a second to import, and the default
fast path (condensed QP + DAQP) never needs it.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from rmpc_cli.controllers.lane import LaneWeights, declare_cvxpy
from rmpc_cli.model.plant import FloatArray

#: OSQP at CVXPY's default tolerances stops at max_iter on a large share of this badly scaled
#: QP and returns inaccurate moves (docs/controllers.md, section 6): these match Clarabel.
#: (Measured here: 1e-9 makes OSQP stall at max_iter on a quarter of the steps.)
OSQP_SETTINGS: dict[str, Any] = {
    "eps_abs": 1e-8,
    "eps_rel": 1e-8,
    "max_iter": 200_000,
    "polish": True,
    "adaptive_rho": True,
}


@dataclass(frozen=True)
class QPData:
    """One step's problem data (local frame: origin at the measured position).

    Attributes
    ----------
    a : ndarray, shape (p, n, n)
        State matrices ``A_i``.
    b : ndarray, shape (p, n)
        Input vectors ``B_i`` (per rad of beta).
    c : ndarray, shape (p, n)
        Affine terms ``c_i``.
    z0 : ndarray, shape (n,)
        Initial state.
    rows : ndarray, shape (p, n)
        Lateral-error rows ``C_i`` for prediction steps 1..p (unit normal on the position).
    targets : ndarray, shape (p, 2)
        Lateral target ``r_i`` (m) and heading target ``th_i`` (rad) per step.
    u_prev : float
        Slip angle applied over the previous sample, rad.
    lane_bound : ndarray, shape (p,), or None
        The lane bound ``b_i`` on ``|e_i|`` (m) when the structure has lane bounds
        (:mod:`rmpc_cli.controllers.lane`).
    """

    a: FloatArray
    b: FloatArray
    c: FloatArray
    z0: FloatArray
    rows: FloatArray
    targets: FloatArray
    u_prev: float
    lane_bound: FloatArray | None = None


@dataclass(frozen=True)
class QPStructure:
    """What stays fixed for a controller's lifetime.

    ``heading_index`` is the position of psi in z; weights multiply errors before squaring.
    ``lane``: the slack penalty of the soft lane bounds, None without them.
    """

    n: int
    p: int
    m: int
    heading_index: int
    w_output: float
    w_heading: float
    w_input: float
    w_rate: float
    beta_max: float
    dbeta_max: float
    lane: LaneWeights | None = None

    def blocking(self) -> FloatArray:
        """Move-blocking map (p, m): ``u_full = M @ u``, moves after m held."""
        mat = np.zeros((self.p, self.m))
        for i in range(self.p):
            mat[i, min(i, self.m - 1)] = 1.0
        return mat

    def differencing(self) -> FloatArray:
        """Map (m, m) with ``du = D @ u - e0 u_prev``: ``du_i = u_i - u_{i-1}``."""
        return np.eye(self.m) - np.eye(self.m, k=-1)


@dataclass(frozen=True)
class QPSolution:
    """Outcome of one solve: ``u`` (m,) in rad, or None when there is no usable answer."""

    u: FloatArray | None
    status: str  # "optimal", "inaccurate" or "failed"
    iterations: int
    states: FloatArray | None = None  # predicted z (p+1, n), when the solver gives it
    slack: float = math.nan  # the largest lane slack (m), with lane bounds


class QPSolver(Protocol):
    """Solves the horizon QP of a fixed :class:`QPStructure`."""

    name: str

    def solve(self, data: QPData) -> QPSolution:
        """Solve one step's problem."""
        ...


def cvxpy_status() -> dict[str, str]:
    """CVXPY statuses that give a usable answer, mapped to ours (other statuses fail)."""
    import cvxpy as cp

    return {
        cp.OPTIMAL: "optimal",
        cp.OPTIMAL_INACCURATE: "inaccurate",
    }


def solve_outcome(problem: Any) -> tuple[str, int]:
    """Our status of a solved CVXPY ``problem`` (:func:`cvxpy_status`; "failed" otherwise)
    and the solver's iteration count (0 when it reports none)."""
    status = cvxpy_status().get(problem.status, "failed")
    stats = problem.solver_stats
    return status, int(stats.num_iters) if stats is not None and stats.num_iters else 0


def tracking_terms(st: QPStructure, z: Any, rows: Any, targets: Any, u_full: Any,
                   du: Any) -> tuple[Any, list[Any]]:
    """The CVXPY expressions of one prediction's cost (controllers.md, section 6): the
    predicted lateral errors ``rows . z_i - r_i`` (p,) and the weighted squares of the
    lateral and heading errors, the inputs ``u_full`` (p,) and the moves ``du`` (m,).
    ``z`` is the (p + 1, n) state variable, ``rows`` and ``targets`` the window's
    parameters."""
    import cvxpy as cp

    lateral = cp.sum(cp.multiply(rows, z[1:]), axis=1) - targets[:, 0]
    heading = z[1:, st.heading_index] - targets[:, 1]
    terms = [st.w_output**2 * cp.sum_squares(lateral)]
    if st.w_heading > 0:
        terms.append(st.w_heading**2 * cp.sum_squares(heading))
    if st.w_input > 0:
        terms.append(st.w_input**2 * cp.sum_squares(u_full))
    if st.w_rate > 0:
        terms.append(st.w_rate**2 * cp.sum_squares(du))
    return lateral, terms


class CvxpyQP:
    """The horizon QP declared once in CVXPY with Parameters (DPP).

    Parameters
    ----------
    structure : QPStructure
        Sizes, weights and limits.
    solver : str
        An installed CVXPY solver name (``osqp``, ``clarabel``, ...).
    warm_start : bool
        Pass CVXPY's warm start (re-use the solver's factorization between solves).
    """

    def __init__(self, structure: QPStructure, solver: str = "osqp",
                 warm_start: bool = True) -> None:
        import cvxpy as cp

        st = structure
        self.structure = st
        self.name = solver.lower()
        self.warm_start = warm_start
        n, p, m = st.n, st.p, st.m
        self.a = [cp.Parameter((n, n), name=f"A{i}") for i in range(p)]
        self.b = cp.Parameter((p, n), name="B")
        self.c = cp.Parameter((p, n), name="c")
        self.z0 = cp.Parameter(n, name="z0")
        self.rows = cp.Parameter((p, n), name="C")
        self.targets = cp.Parameter((p, 2), name="r")
        self.u_prev = cp.Parameter(name="u_prev")
        self.z = cp.Variable((p + 1, n), name="z")
        self.u = cp.Variable(m, name="u")

        u_full = st.blocking() @ self.u
        e0 = np.zeros(m)
        e0[0] = 1.0
        du = st.differencing() @ self.u - e0 * self.u_prev
        constraints = [self.z[0] == self.z0]
        for i in range(p):
            constraints.append(
                self.z[i + 1] == self.a[i] @ self.z[i] + self.b[i] * u_full[i] + self.c[i]
            )
        constraints += [cp.abs(self.u) <= st.beta_max, cp.abs(du) <= st.dbeta_max]
        lateral, terms = tracking_terms(st, self.z, self.rows, self.targets, u_full, du)
        self.lane_bound: Any = None
        self.lane_slack: Any = None
        if st.lane is not None:  # the soft lane bounds (docs/lane.md)
            self.lane_bound, self.lane_slack, lane_rows, lane_cost = declare_cvxpy(
                lateral, p, st.lane)
            constraints += lane_rows
            terms.append(lane_cost)
        self.problem = cp.Problem(cp.Minimize(cp.sum(terms)), constraints)

    def is_dpp(self) -> bool:
        """Whether the declaration follows CVXPY's DPP rules (parameters re-used fast)."""
        return bool(self.problem.is_dpp())

    def assign(self, data: QPData) -> None:
        """Set every parameter from one step's data."""
        for i, param in enumerate(self.a):
            param.value = data.a[i]
        self.b.value = data.b
        self.c.value = data.c
        self.z0.value = data.z0
        self.rows.value = data.rows
        self.targets.value = data.targets
        self.u_prev.value = data.u_prev
        if self.lane_bound is not None:
            if data.lane_bound is None:
                raise ValueError("this QP has lane bounds: the step's data must give them")
            self.lane_bound.value = data.lane_bound

    def _solve(self, opts: dict[str, Any], warm: bool) -> None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # inaccurate results are counted, not warned
            self.problem.solve(solver=self.name.upper(), warm_start=warm, **opts)

    def solve(self, data: QPData) -> QPSolution:
        """Assign and solve; a solver error or a non-optimal status is a failed solve."""
        import cvxpy as cp

        self.assign(data)
        opts: dict[str, Any] = dict(OSQP_SETTINGS) if self.name == "osqp" else {}
        try:
            self._solve(opts, self.warm_start)
        except (cp.error.SolverError, ValueError, ArithmeticError):
            # A warm start can fail when the sparsity of the problem data changes (a
            # parameter entry becoming exactly zero): retry once from scratch.
            if not self.warm_start:
                return QPSolution(None, "failed", 0)
            try:
                self._solve(opts, False)
            except (cp.error.SolverError, ValueError, ArithmeticError):
                return QPSolution(None, "failed", 0)
        status, iters = solve_outcome(self.problem)
        if status == "failed" or self.u.value is None:
            return QPSolution(None, "failed", iters)
        slack = math.nan
        if self.lane_slack is not None and self.lane_slack.value is not None:
            slack = max(float(np.max(self.lane_slack.value)), 0.0)
        return QPSolution(np.array(self.u.value, dtype=float), status, iters,
                          np.array(self.z.value, dtype=float), slack)


def installed_solvers() -> list[str]:
    """Lower-case names of the CVXPY solvers installed here."""
    import cvxpy as cp

    return sorted(s.lower() for s in cp.installed_solvers())
