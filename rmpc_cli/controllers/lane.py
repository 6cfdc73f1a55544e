"""Lane bounds as soft constraints, for every controller (docs/lane.md).

The predicted lateral error ``e_i`` of every prediction step i = 1..p (the error the cost
already weighs, m) must stay within the bound ``b_i = h_i - margin``, where ``h_i`` is the
reference's allowed half-width (half the lane minus half the car,
:meth:`rmpc_cli.references.base.Reference.allowed_half_width`) at the arc length of window
point i; a slack ``s_i >= 0`` (m) softens it::

    |e_i| <= b_i + s_i,   cost += weight_l1 * sum(s) + weight_l2 * sum(s^2)

Input and rate bounds stay hard, so the problem is always feasible. With ``weight_l1``
above the largest multiplier of the hard bounds, the soft problem has the hard problem's
solution (and zero slack) whenever that exists: the exact-penalty property.

This module holds everything the lane adds:

- :class:`LaneWeights` (what :class:`~rmpc_cli.controllers.qp.QPStructure` carries) and
  :class:`LaneBound` (``b_i`` of a window, from the reference);
- :class:`SoftLane`, the fast path's solve (condensed QP + DAQP, by constraint generation:
  see its docstring);
- :func:`declare_cvxpy`, the slack's part of the CVXPY declaration (the definition);
- :func:`penalty` and :func:`narrowest_allowed` for the SQP's merit and the validation.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from types import ModuleType
from typing import Any

import daqp
import numpy as np
from numpy.typing import NDArray

from rmpc_cli.model.plant import FloatArray
from rmpc_cli.references.base import Reference, StationWindow, Window

#: a bound counts as violated (and gets a slack) when ``|e_i|`` exceeds it by more than this, m
VIOLATION_TOL = 1e-9
#: DAQP exit flags that mean a solution was found (1 optimal, 2 soft-optimal)
_OK_FLAGS = (1, 2)
#: the name of the per-step log column (m): the largest slack of the step's solution
SLACK_COLUMN = "slack_max"
#: :mod:`~rmpc_cli.controllers.lanekernel` once loaded (:func:`load_kernel`)
_KERNEL: list[ModuleType] = []


@dataclass(frozen=True)
class LaneWeights:
    """The slack penalty ``l1 * sum(s) + l2 * sum(s^2)``.

    Attributes
    ----------
    l1 : float
        ``controller.lane.weight_l1``, per m of slack, >= 0.
    l2 : float
        ``controller.lane.weight_l2``, per m^2 of slack, >= 0 (not both 0).
    """

    l1: float
    l2: float


class LaneBound:
    """The bound ``b_i = h_i - margin`` (m) of a window, from the reference's lane.

    Parameters
    ----------
    allowed : callable
        Arc lengths ``s`` (m, shape (p,)) -> the allowed half-width there (m, shape (p,)):
        :meth:`Reference.allowed_half_width` at the vehicle width.
    margin : float
        ``controller.lane.margin``, m.
    """

    def __init__(self, allowed: Callable[[FloatArray], FloatArray | None],
                 margin: float, steps: tuple[FloatArray, FloatArray] | None = None) -> None:
        self._allowed = allowed
        self.margin = float(margin)
        # the bound as a step function of the arc length, where the reference has one:
        # each value the same two subtractions ``(h - w / 2) - margin`` as the general
        # path, so the same bits, for a search and a take instead of four numpy calls
        self._steps = None if steps is None else (steps[0], steps[1] - self.margin)

    def half_width(self, stations: FloatArray) -> FloatArray:
        """The allowed half-width ``h`` (m) at arc lengths ``stations`` (m)."""
        half = self._allowed(stations)
        if half is None:
            raise ValueError("lane bounds need a path reference (a signal has no lane)")
        return half

    def __call__(self, window: Window) -> FloatArray:
        """``h_i - margin`` (m) at the window's stations, shape (p,)."""
        if type(window) is not StationWindow:
            raise TypeError("lane bounds need the window's stations: make the tracker with"
                            " stations=True")
        if self._steps is not None:
            edges, values = self._steps
            found: FloatArray = values.take(np.searchsorted(edges, window.stations,
                                                            side="right"))
            return found
        bound: FloatArray = self.half_width(window.stations) - self.margin
        return bound


def lane_bound(reference: Reference, vehicle_width: float, margin: float) -> LaneBound:
    """The :class:`LaneBound` of a path reference for a car ``vehicle_width`` m wide."""
    def allowed(s: FloatArray) -> FloatArray | None:
        return reference.allowed_half_width(s, vehicle_width)

    from rmpc_cli.references.tracker import PathReference  # loaded with any path (scipy)

    steps = (reference.allowed_steps(vehicle_width) if isinstance(reference, PathReference)
             else None)
    return LaneBound(allowed, margin, steps)


def narrowest_allowed(reference: Reference, vehicle_width: float, s_end: float,
                      spacing: float = 0.05) -> float | None:
    """The smallest allowed half-width (m) over arc lengths ``[0, s_end]`` (m), sampled every
    ``spacing`` m (at most a million samples); None for a signal."""
    count = min(max(math.ceil(max(s_end, 0.0) / spacing) + 1, 2), 1_000_000)
    half = reference.allowed_half_width(np.linspace(0.0, max(s_end, spacing), count),
                                        vehicle_width)
    return None if half is None else float(np.min(half))


def lateral_errors(lat: FloatArray, scale: float) -> FloatArray:
    """The lateral error map (m; (p, m + 1), free column first) from a scaled one (the
    cost's map, errors times ``scale``; see :mod:`rmpc_cli.controllers.condensed`)."""
    out: FloatArray = lat * (1.0 / scale)
    return out


def excess(emap: FloatArray, moves: FloatArray, bound: FloatArray) -> FloatArray:
    """``|e_i| - b_i`` (m, shape (p,)) at the moves (m,) for an error map ``emap``."""
    e = np.dot(emap[:, 1:], moves)
    e += emap[:, 0]
    out: FloatArray = np.abs(e) - bound
    return out


def penalty(weights: LaneWeights, over: FloatArray) -> float:
    """The slack penalty of the least slacks ``max(over, 0)`` (``over = |e| - b``, m)."""
    s = np.maximum(over, 0.0)
    return weights.l1 * float(np.sum(s)) + weights.l2 * float(np.dot(s, s))


def penalty_at(weights: LaneWeights, emap: FloatArray, moves: FloatArray,
               bound: FloatArray) -> float:
    """:func:`penalty` of ``excess(emap, moves, bound)``: compiled where the compiled code
    is loaded (:func:`load_kernel`) and every step is clearly inside or outside its bound
    (0.0 where none is beyond, as numpy's), else by numpy."""
    if _KERNEL:
        found: float = _KERNEL[0].penalty_at(emap, moves, bound, weights.l1, weights.l2)
        if found >= 0.0:
            return found
    return penalty(weights, excess(emap, moves, bound))


class SoftLane:
    """The fast path's soft-constrained QP, solved exactly over the moves ``U`` (m,) alone.

    With the least slacks ``s_i = max(|e_i| - b_i, 0)`` substituted, the soft problem is
    ``min J(U) + sum_i phi(e_i(U))`` over the input and rate bounds, with
    ``phi(e) = l1 (|e| - b)_+ + l2 (|e| - b)_+^2`` convex and piecewise quadratic: zero on the
    band ``I`` (``|e| <= b``), ``l1 (e - b) + l2 (e - b)^2`` above it (``P``), the mirror
    image below (``N``). Given each step's piece, the problem restricted to those pieces is a
    QP in ``U`` only (the pieces' quadratics folded into ``H`` and ``f``, one row per step
    keeping ``e_i`` in its piece: ``[-b - a, b - a]``, ``[b - a, inf)`` or ``(-inf, -b - a]``
    on ``g_i U`` for ``e_i = a_i + g_i U``), a QP with m unknowns. Its solution
    solves the soft problem when no step's row is held at the band's edge by a multiplier
    above ``l1`` (the subgradient of ``phi`` there is ``[0, l1]``): otherwise those steps
    move to the neighbouring piece and the QP is solved again. Each move lowers the cost
    (the point stays feasible for the new pieces and has a descent direction into them), so
    the pieces never repeat; they start where the bound-free solution puts the errors, and
    one or two rounds are usual.

    When no bound is violated by the bound-free solution, that solution is the soft
    problem's (it is feasible with zero slack, and no slack can lower the cost below the
    bound-free minimum): it is returned as is, so runs whose bounds never bind are bit for bit
    those without lane bounds.

    The check and the rounds run compiled (:mod:`~rmpc_cli.controllers.lanekernel`, with
    its dense dual active-set QP as the inner QP; docs/lane.md, section 3). Should its QP
    fail (iteration cap, a matrix not positive definite, infeasible rows) or its rounds not
    settle, the same rounds run with DAQP as the inner QP (:meth:`_pieces`, the code before
    the compiled one), and should those fail too, the lifted QP with explicit slacks
    (:meth:`lifted`).

    Parameters
    ----------
    m : int
        Control horizon (the number of moves).
    beta_max, dbeta_max : float
        Input and rate bounds, rad and rad per sample.
    weights : LaneWeights
        The slack penalty.
    diff : ndarray, shape (m, m), optional
        The rate rows (``diff @ U``, the first row's bounds shifted by the last input);
        default the differencing map of one move sequence. A scenario tree passes its own
        (docs/multistage.md).
    row_scale : ndarray, shape (q,), optional
        A factor on both slack weights per lateral row (a scenario tree's objective weight
        of each row's scenario); the solves then need exactly q rows.
    """

    def __init__(self, m: int, beta_max: float, dbeta_max: float,
                 weights: LaneWeights, diff: FloatArray | None = None,
                 row_scale: FloatArray | None = None) -> None:
        self.m = m
        self.beta_max = float(beta_max)
        self.dbeta_max = float(dbeta_max)
        self.weights = weights
        self._diff = np.ascontiguousarray(np.eye(m) - np.eye(m, k=-1) if diff is None else diff,
                                          dtype=float)
        # the slack weights per row (scalars unless scaled per row)
        self._l1: Any = weights.l1 if row_scale is None else weights.l1 * row_scale
        self._l2: Any = weights.l2 if row_scale is None else weights.l2 * row_scale
        # a multiplier above this moves a step across the band's edge
        self._edge = self._l1 * (1.0 + 1e-9) + 1e-12
        self._p = -1
        #: solve the rounds compiled (:mod:`~rmpc_cli.controllers.lanekernel`); False: by
        #: DAQP, as before it (the tests' oracle)
        self.compiled = True
        #: the compiled inner QP's iteration cap (None: 10 (2 m + q) + 50 for q rows)
        self.max_iter: int | None = None
        #: how often each way of solving a binding step was taken: ``compiled`` (the
        #: compiled rounds), ``rounds`` (DAQP's rounds), ``lifted`` (the explicit slacks)
        self.taken = {"compiled": 0, "rounds": 0, "lifted": 0}

    def _buffers(self, p: int) -> None:
        """The constant parts of the piece QP for horizon p (rows, bounds and tables)."""
        m = self.m
        self._p = p
        self._x1 = np.ones(m + 1)  # [1, U]
        self._rows = np.zeros((m + p, m))
        self._rows[:m] = self._diff
        self._upper = np.empty(2 * m + p)
        self._lower = np.empty(2 * m + p)
        self._upper[:m] = self.beta_max
        self._lower[:m] = -self.beta_max
        self._upper[m:2 * m] = self.dbeta_max
        self._lower[m:2 * m] = -self.dbeta_max
        self._sense = np.zeros(2 * m + p, dtype=np.int32)
        self._flat = p + np.arange(p)  # index of piece 0 (I) in the (3, p) tables below
        # per piece N, I, P: the rows' upper and lower bounds, the pieces' quadratic weight
        # 2 l2 and linear coefficient (set per solve)
        self._tables = np.empty((4, 3, p))
        self._tables[0, 2] = np.inf
        self._tables[1, 0] = -np.inf
        self._tables[2, 0] = 2.0 * self._l2
        self._tables[2, 1] = 0.0
        self._tables[2, 2] = 2.0 * self._l2
        self._tables[3, 1] = 0.0
        self._flat_tables = self._tables.reshape(4, 3 * p)
        self._sides = np.array([[-1.0], [1.0]])       # N's and P's edge: -b and b
        self._l1_sides = np.vstack([np.broadcast_to(-self._l1, (1, p)),
                                    np.broadcast_to(self._l1, (1, p))])
        # the compiled solve's per-row l1, l2 and edge, and its pieces
        self._weights = np.ascontiguousarray(np.vstack([
            np.broadcast_to(self._l1, (p,)), np.broadcast_to(self._l2, (p,)),
            np.broadcast_to(self._edge, (p,))]), dtype=float)
        self._piece = np.zeros(p, dtype=np.int64)
        self._cap = 10 * (2 * m + p) + 50

    def solve(self, first: FloatArray, iterations: int, hess: FloatArray, grad: FloatArray,
              emap: FloatArray, bound: FloatArray,
              u_prev: float) -> tuple[FloatArray | None, int, float]:
        """The soft problem's moves from the bound-free solution ``first`` (m,).

        Parameters
        ----------
        first : ndarray, shape (m,)
            The solution of the QP ``(hess, grad)`` without lane bounds, rad.
        iterations : int
            DAQP's iterations for ``first``.
        hess, grad : ndarray, shapes (m, m), (m,)
            The condensed QP (``1/2 U' H U + f' U``, the cost ``J`` up to a constant).
        emap : ndarray, shape (p, m + 1)
            Lateral errors (m) as affine maps of the moves, free column first.
        bound : ndarray, shape (p,)
            ``b_i`` (m), > 0.
        u_prev : float
            The last applied input, rad.

        Returns
        -------
        moves : ndarray (m,) or None
            The solution (``first`` itself when no bound is violated), None when DAQP fails.
        iterations : int
            The QP iterations over every solve (DAQP's, and the compiled QP's: rows
            added and dropped).
        slack_max : float
            The largest slack ``max(|e_i| - b_i, 0)`` at the solution, m.
        """
        p = len(bound)
        if p != self._p:
            self._buffers(p)
        check = True
        if self.compiled:
            status, n_iter, slack, moves = self._solve_compiled(
                first, hess, grad, emap, bound, u_prev, True)
            if status == _KERNEL[0].SOFT_NOT_BINDING:  # numpy's check: the same numbers
                return first, iterations, 0.0
            if status == _KERNEL[0].SOFT_SOLVED:
                return moves, iterations + n_iter, slack
            # undecided by the compiled check: numpy's decides (below) and the compiled
            # rounds run from its pieces; a failed compiled solve falls back to DAQP
            check = status == _KERNEL[0].SOFT_UNDECIDED
            iterations += n_iter
        x1 = self._x1
        x1[1:] = first
        e = np.dot(emap, x1)
        over = np.abs(e)
        over -= bound
        worst = float(over.max())
        if worst <= VIOLATION_TOL:
            return first, iterations, max(worst, 0.0)
        piece = np.subtract(e > 0.0, e < 0.0, dtype=np.intp)  # the side of each error
        piece *= over > VIOLATION_TOL
        if self.compiled and check:
            self._piece[:] = piece
            status, n_iter, slack, moves = self._solve_compiled(
                first, hess, grad, emap, bound, u_prev, False)
            iterations += n_iter
            if status == _KERNEL[0].SOFT_SOLVED:
                return moves, iterations, slack
        found, n_iter = self._pieces(piece, first, hess, grad, emap, bound, u_prev)
        iterations += n_iter
        if found is not None:
            self.taken["rounds"] += 1
        else:
            found, n_iter = self.lifted(first, hess, grad, emap, bound, u_prev)
            iterations += n_iter
            if found is None:
                return None, iterations, math.nan
            self.taken["lifted"] += 1
        moves = found
        x1[1:] = moves
        over = np.abs(np.dot(emap, x1))
        over -= bound
        return moves, iterations, max(float(over.max()), 0.0)

    def _solve_compiled(self, first: FloatArray, hess: FloatArray, grad: FloatArray,
                        emap: FloatArray, bound: FloatArray, u_prev: float,
                        check: bool) -> tuple[int, int, float, FloatArray]:
        """:func:`~rmpc_cli.controllers.lanekernel.soft_solve` (loaded on first use): with
        ``check`` its own violation check first, else its rounds from :attr:`_piece`. Its
        status, QP iterations, largest slack (m) and the moves (m,), counted in
        :attr:`taken` when solved."""
        kernel = _KERNEL[0] if _KERNEL else load_kernel()
        moves = np.empty(self.m)
        cap = self._cap if self.max_iter is None else self.max_iter
        status, _, n_iter, slack = kernel.soft_solve(
            first, hess, grad, emap, bound, float(u_prev), self._diff, self.beta_max,
            self.dbeta_max, self._weights, VIOLATION_TOL, cap, check, self._piece, moves)
        if status == kernel.SOFT_SOLVED:
            self.taken["compiled"] += 1
        return status, n_iter, slack, moves

    def _pieces(self, piece: NDArray[np.intp], first: FloatArray, hess: FloatArray,
                grad: FloatArray, emap: FloatArray, bound: FloatArray,
                u_prev: float) -> tuple[FloatArray | None, int]:
        """The rounds over the pieces from ``piece`` (p,) in {-1 (N), 0 (I), 1 (P)}, DAQP
        warm-started at ``first`` and then at each round's solution; the moves, or None when
        the rounds do not settle or DAQP fails."""
        m, p = self.m, len(bound)
        gains = emap[:, 1:]
        rows, upper, lower = self._rows, self._upper, self._lower
        rows[m:] = gains
        upper[m] = self.dbeta_max + u_prev  # the first move is U_0 - u_prev
        lower[m] = u_prev - self.dbeta_max
        tables = self._tables
        edges = tables[0, :2]  # upper bounds of N, I: g U <= -b - a (e <= -b), <= b - a
        np.multiply(self._sides, bound, out=edges)
        edges -= emap[:, 0]
        tables[1, 1:] = edges  # lower bounds of I, P: the same edges
        # f of the pieces N, P: 2 l2 (a - sigma b) g + sigma l1 g (sigma = -1, +1)
        np.multiply(edges, -2.0 * self._l2, out=tables[3, ::2])
        tables[3, ::2] += self._l1_sides
        flat = self._flat_tables
        start = first
        total = 0
        for _ in range(2 * p + 2):
            index = piece * p
            index += self._flat
            np.take(flat[0], index, out=upper[2 * m:])
            np.take(flat[1], index, out=lower[2 * m:])
            weight = flat[2].take(index)
            h = np.dot(gains.T * weight, gains)
            h += hess
            f = np.dot(flat[3].take(index), gains)
            f += grad
            try:
                x, _, flag, info = daqp.solve(h, f, rows, upper, lower, self._sense,
                                              primal_start=start)
            except (ValueError, ArithmeticError):
                return None, total
            total += int(info.get("iterations", 0))
            if flag not in _OK_FLAGS:
                return None, total
            lam = info["lam"][2 * m:]
            moved = np.abs(lam) > self._edge
            if not moved.any():
                moves: FloatArray = x  # a fresh array per call
                return moves, total
            push = np.subtract(lam > 0.0, lam < 0.0, dtype=np.intp)
            push *= moved
            piece = piece + push
            start = x
        return None, total

    def lifted(self, first: FloatArray, hess: FloatArray, grad: FloatArray,
               emap: FloatArray, bound: FloatArray,
               u_prev: float) -> tuple[FloatArray | None, int]:
        """The soft problem with explicit slacks ``s_i >= 0`` as DAQP unknowns, by
        constraint generation: slacks for the steps ``first`` violates, then for any step
        the new solution violates, until none is (a relaxation whose solution is feasible
        for the full problem has its solution; at most p rounds). Slower than the rounds
        over the pieces, and independent of them: the fallback, and a check in the tests."""
        over = excess(emap, first, bound)
        active = over > VIOLATION_TOL
        moves: FloatArray | None = first
        total = 0
        for _ in range(len(bound)):
            found, n_iter = self._subset(hess, grad, emap, bound, u_prev,
                                         np.flatnonzero(active))
            total += n_iter
            if found is None:
                return None, total
            moves = found
            new = (excess(emap, moves, bound) > VIOLATION_TOL) & ~active
            if not new.any():
                break
            active |= new
        return moves, total

    def _subset(self, hess: FloatArray, grad: FloatArray, emap: FloatArray,
                bound: FloatArray, u_prev: float,
                rows: NDArray[np.intp]) -> tuple[FloatArray | None, int]:
        """Solve with slacks on the steps ``rows`` only; returns the moves (or None)."""
        m, k = self.m, len(rows)
        n = m + k
        h = np.zeros((n, n))
        h[:m, :m] = hess
        l1 = np.broadcast_to(self._l1, bound.shape)[rows]
        l2 = np.broadcast_to(self._l2, bound.shape)[rows]
        h.flat[m * (n + 1)::n + 1] = 2.0 * l2  # the slacks' diagonal
        f = np.concatenate([grad, l1])
        sens = emap[rows]
        a = np.zeros((m + 2 * k, n))
        a[:m, :m] = self._diff
        a[m:m + k, :m] = sens[:, 1:]
        a[m + k:, :m] = sens[:, 1:]
        slack_cols = m + np.arange(k)
        a[m + np.arange(k), slack_cols] = -1.0       # e_i - s_i <= b_i
        a[m + k + np.arange(k), slack_cols] = 1.0    # e_i + s_i >= -b_i
        free, b = sens[:, 0], bound[rows]
        inf = np.full(k, np.inf)
        rate_up = np.full(m, self.dbeta_max)
        rate_lo = -rate_up
        rate_up[0] += u_prev
        rate_lo[0] += u_prev
        upper = np.concatenate([np.full(m, self.beta_max), inf, rate_up, b - free, inf])
        lower = np.concatenate([np.full(m, -self.beta_max), np.zeros(k), rate_lo, -inf,
                                -b - free])
        sense = np.zeros(len(upper), dtype=np.int32)
        try:
            x, _, flag, info = daqp.solve(h, f, a, upper, lower, sense)
        except (ValueError, ArithmeticError):
            return None, 0
        iters = int(info.get("iterations", 0))
        if flag not in _OK_FLAGS or not np.all(np.isfinite(x)):
            return None, iters
        moves: FloatArray = np.array(x[:m])
        return moves, iters


def load_kernel() -> ModuleType:
    """:mod:`~rmpc_cli.controllers.lanekernel`, imported and its solve compiled or loaded
    from numba's cache (:func:`~rmpc_cli.controllers.lanekernel.warm_up`). Importing numba
    takes about 0.2 s and loading the solve from its cache about 0.3 s, so this runs only
    where lane bounds do: when a controller is given its lane
    (:meth:`~rmpc_cli.controllers.base.Controller.set_lane`, before the run's first step),
    or at the first solve; never on the validation or listing paths."""
    if not _KERNEL:
        from rmpc_cli.controllers import lanekernel

        lanekernel.warm_up()
        _KERNEL.append(lanekernel)
    return _KERNEL[0]


def declare_cvxpy(lateral: Any, p: int, weights: LaneWeights, bound: Any = None,
                  name: str = "lane_slack") -> tuple[Any, Any, list[Any], Any]:
    """The lane's part of the CVXPY declaration (DPP): the bound parameter ``b`` (p,; a new
    one unless ``bound`` is given, as a scenario tree shares one), the slack variable
    ``s >= 0`` (p,) called ``name``, the constraints ``|lateral| <= b + s`` and the penalty
    ``l1 sum(s) + l2 sum_squares(s)`` (``lateral``: the predicted lateral errors, (p,))."""
    import cvxpy as cp

    if bound is None:
        bound = cp.Parameter(p, name="lane_bound")
    slack = cp.Variable(p, name=name, nonneg=True)
    constraints = [lateral <= bound + slack, -lateral <= bound + slack]
    terms = []
    if weights.l1 > 0:
        terms.append(weights.l1 * cp.sum(slack))
    if weights.l2 > 0:
        terms.append(weights.l2 * cp.sum_squares(slack))
    return bound, slack, constraints, cp.sum(terms)
