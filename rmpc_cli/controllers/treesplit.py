"""The mean tree QP with one shared move, by decomposition over the scenarios.

With ``robust_horizon`` 1 the scenarios share only the first move ``u0`` (a scalar). With
``u0`` fixed they decouple (docs/multistage.md, section 3)::

    F(u0) = sum_s w_s V_s(u0),   V_s(u0) = min { J_s(U) : U_0 = u0, |U| <= beta_max,
                                                  |U_j - U_j-1| <= dbeta_max, j >= 1 }

Each ``V_s`` is convex and piecewise quadratic (a strictly convex parametric QP); where its
active rows are independent its multipliers are unique and its derivative is ``-nu_s``, the
multiplier of the row ``U_0 = u0`` (DAQP's sign: ``H U + f + A' lam = 0``). So one small
DAQP solve per scenario (m unknowns, the first pinned) gives ``F'(u0) = -sum_s w_s nu_s``:
nondecreasing and piecewise linear, with jumps where some scenario's active rows are
dependent (a chain of active rates from ``u0`` to an active box bound; there DAQP returns
one subgradient). The tree's solution is the zero of ``F'`` on the first move's interval
``[max(-beta_max, u_prev - dbeta_max), min(beta_max, u_prev + dbeta_max)]`` (or the end
where ``F'`` keeps its sign), and its free moves are each scenario's solution at that
``u0``.

Every evaluation also gives each scenario's piece (:meth:`SplitMean.pieces`): with its
active rows held, its solution and multipliers are affine in ``u0`` up to where an
inactive row meets a bound or a multiplier reaches 0. ``F'`` is then known exactly on the
pieces' common interval: a point whose interval holds the zero of its own line gives the
solution exactly (to round-off), and where the pieces of points on either side of the zero
meet, the zero is there (a jump). Between, :meth:`SplitMean.solve` takes Newton steps on
the pieces' exact slope inside a bracket (regula falsi, then bisection when it stalls); a
new point solves by DAQP only the scenarios that no known piece reaches. Cost: O(S) small
QPs instead of the dense tree QP's O(n^3).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import daqp
import numpy as np
from numpy.typing import NDArray

from rmpc_cli.controllers.scenarios import ScenarioTree
from rmpc_cli.model.plant import FloatArray

#: DAQP exit flags that mean a solution was found (1 optimal, 2 soft-optimal)
_OK_FLAGS = (1, 2)
#: DAQP's sense flag of an equality row
_EQUALITY = 5
#: at most this many evaluations of ``F'`` (then the caller's dense solve)
MAX_EVALUATIONS = 60
#: two pieces this close (rad) meet: the zero is between them
JOIN_TOL = 1e-13
#: DAQP's primal tolerance on the scenario QPs (its default, 1e-6, would let a point's
#: solution sit on the wrong side of a piece's end)
PRIMAL_TOL = 1e-14


@dataclass
class _Point:
    """One evaluation of ``F'`` at the first move ``u`` (rad): every scenario's solution
    ``U`` (S, m), multipliers ``lam`` (S, 2m - 1), their derivatives in ``u`` on the
    scenario's piece ``dU``, ``dlam`` and the piece's ends ``lo``, ``hi`` (S,); ``g =
    F'(u)``, ``slope = F''`` on the common piece ``[left, right]`` (F' is linear there)."""

    u: float
    U: FloatArray
    lam: FloatArray
    dU: FloatArray
    dlam: FloatArray
    lo: FloatArray
    hi: FloatArray
    g: float
    slope: float
    left: float
    right: float

    def moves_at(self, u: float) -> FloatArray:
        """Every scenario's moves (S, m) at a first move ``u`` inside ``[left, right]``."""
        out: FloatArray = self.U + self.dU * (u - self.u)
        out[:, 0] = u
        return out


class SplitMean:
    """The ``mean`` tree QP of a tree with robust horizon 1 (see the module docstring).

    Parameters
    ----------
    tree : ScenarioTree
        The scenarios' layout (``r == 1``) and weights.
    beta_max, dbeta_max : float
        Input and rate bounds, rad and rad per sample.
    """

    def __init__(self, tree: ScenarioTree, beta_max: float, dbeta_max: float) -> None:
        if tree.r != 1:
            raise ValueError("the decomposition needs robust horizon 1")
        m = tree.m
        q = 2 * m - 1
        self.tree = tree
        self.beta_max, self.dbeta_max = beta_max, dbeta_max
        # each scenario's rows: its moves' box (the first pinned), the rates of moves 1..m-1
        self._rows = (np.eye(m) - np.eye(m, k=-1))[1:]
        self._all_rows = np.vstack([np.eye(m), self._rows])   # (q, m), box rows first
        self._up = np.concatenate([np.full(m, beta_max), np.full(m - 1, dbeta_max)])
        self._lo = -self._up
        self._sense = np.zeros(q, dtype=np.int32)
        self._sense[0] = _EQUALITY
        self._prepare_rhs = np.empty((tree.S, m, q + 1))
        self._prepare_rhs[:, :, :q] = self._all_rows.T
        #: evaluations of ``F'``, scenario QPs solved by DAQP, scenario solutions from
        #: the guessed active rows (or a known piece), DAQP iterations (last solve)
        self.evaluations = 0
        self.solves = 0
        self.guesses = 0
        self.iterations = 0
        #: every scenario's active rows at the last solution (S, 2m - 1): +1 at the upper
        #: bound, -1 at the lower, 0 inactive; None before the first solve
        self.guess: NDArray[np.int8] | None = None
        self._u_prev = math.nan

    def reset(self) -> None:
        """Forget the last solve's active rows (a new run)."""
        self.guess = None
        self._u_prev = math.nan

    def evaluate(self, u: float, hess: FloatArray, grad: FloatArray,
                 known: list[_Point]) -> _Point | None:
        """``F'`` at the first move ``u`` (rad) from the scenario blocks ``hess`` (S, m, m)
        and ``grad`` (S, m): a scenario whose piece at a ``known`` point covers ``u`` is
        that piece's affine map there (exact: its active rows and signs hold), every other
        one solved by DAQP and its piece found (:meth:`pieces`); None when DAQP fails."""
        tree = self.tree
        S, m = tree.S, tree.m
        q = 2 * m - 1
        U = np.empty((S, m))
        lam = np.empty((S, q))
        dU = np.empty((S, m))
        dlam = np.empty((S, q))
        lo = np.empty(S)
        hi = np.empty(S)
        todo = np.ones(S, dtype=bool)
        for pt in known:
            take = todo & (pt.lo <= u) & (u <= pt.hi)
            if take.any():
                t = u - pt.u
                U[take] = pt.U[take] + pt.dU[take] * t
                lam[take] = pt.lam[take] + pt.dlam[take] * t
                dU[take], dlam[take] = pt.dU[take], pt.dlam[take]
                lo[take], hi[take] = pt.lo[take], pt.hi[take]
                todo &= ~take
        up, low, rows, sense = self._up, self._lo, self._rows, self._sense
        up[0] = low[0] = u
        if self.guess is not None and not known:
            # the last solve's active rows (the same step: the SQP's previous QP): one
            # batched KKT solve, kept where its signs and bounds hold (then it is the
            # scenario's solution), else DAQP below
            index = np.flatnonzero(todo)
            guessed = self.guessed(u, index, self.guess[index])
            if guessed is not None and guessed[1]:
                ok, parts = guessed
                keep = index[ok]
                U[keep], lam[keep], dU[keep], dlam[keep], lo[keep], hi[keep] = parts
                todo[keep] = False
        index = np.flatnonzero(todo)
        iters = 0
        solve = daqp.solve
        hs, gs = self._hess_rows, self._grad_rows  # the step's blocks, one list entry each
        for s in index.tolist():
            try:
                x, _, flag, info = solve(hs[s], gs[s], rows, up, low, sense,
                                         primal_tol=PRIMAL_TOL)
            except (ValueError, ArithmeticError):
                return None
            if flag not in _OK_FLAGS:
                return None
            U[s] = x
            lam[s] = info["lam"]
            iters += info["iterations"]
        U[:, 0] = u
        if len(index):
            piece = self.pieces(u, index, U[index], lam[index])
            if piece is None:
                return None
            dU[index], dlam[index], lo[index], hi[index] = piece
        self.evaluations += 1
        self.solves += len(index)
        self.guesses += S - len(index)
        self.iterations += iters
        w = tree.weights
        return _Point(u, U, lam, dU, dlam, lo, hi, g=-float(w @ lam[:, 0]),
                      slope=-float(w @ dlam[:, 0]), left=float(lo.max()),
                      right=float(hi.min()))

    def prepare(self, hess: FloatArray, grad: FloatArray) -> bool:
        """Factor the step's scenario blocks once for every KKT solve of :meth:`solve`:
        ``H_s^-1 A'`` (S, m, q), ``H_s^-1 f_s`` (S, m), ``A H_s^-1 A'`` (S, q, q) and
        ``A H_s^-1 f_s`` (S, q), ``A`` the rows (q, m); False when a block is singular."""
        self._hess_rows, self._grad_rows = list(hess), list(grad)
        rows = self._all_rows
        rhs = self._prepare_rhs
        rhs[:, :, -1] = grad
        try:
            sol = np.linalg.solve(hess, rhs)                          # H^-1 [A', f]
        except np.linalg.LinAlgError:
            return False
        self._hinv_rows = sol[:, :, :-1]                              # (S, m, q)
        self._hinv_grad = sol[:, :, -1]                               # (S, m)
        both = np.matmul(rows, sol)                                   # A H^-1 [A', f]
        self._schur = both[:, :, :-1]                                 # (S, q, q)
        self._rows_grad = both[:, :, -1]                              # (S, q)
        return bool(np.all(np.isfinite(both)))

    def _duals(self, index: NDArray[np.intp], active: NDArray[np.bool_],
               rhs: FloatArray) -> FloatArray | None:
        """The multipliers (k, q, c) of the scenarios ``index`` (k,) with their ``active``
        rows (k, q) held and the others' multipliers 0: ``A_a H^-1 A_a' lam_a = rhs_a``
        (the KKT system with ``U = -H^-1 (f + A' lam)`` eliminated; :meth:`prepare`),
        None when singular."""
        k, q = active.shape
        both = active[:, :, None] & active[:, None, :]
        mat = np.where(both, self._schur[index], 0.0)
        mat.reshape(k, q * q)[:, ::q + 1] += ~active                 # lam_i = 0 if inactive
        try:
            sol: FloatArray = np.asarray(np.linalg.solve(mat, rhs), dtype=float)
        except np.linalg.LinAlgError:
            return None
        return sol if np.all(np.isfinite(sol)) else None

    def pieces(self, u: float, index: NDArray[np.intp], U: FloatArray, lam: FloatArray,
               ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray] | None:
        """Each scenario's piece at ``u`` (the scenarios ``index``, their solutions ``U``
        and multipliers ``lam``): with its active rows (nonzero multipliers, DAQP keeps
        them independent) fixed, its solution and multipliers are affine in the pinned
        move; their derivatives ``dU`` (k, m), ``dlam`` (k, 2m - 1) solve the
        equality-constrained KKT system (batched), and the piece ends ``lo``, ``hi`` (k,)
        where an inactive row reaches a bound or an active multiplier reaches 0."""
        active = lam != 0.0
        active[:, 0] = True
        rhs = np.zeros((*active.shape, 1))
        rhs[:, 0, 0] = -1.0  # the pinned row moves with u, the other active rows stay
        sol = self._duals(index, active, rhs)
        if sol is None:
            return None
        dlam = sol[:, :, 0]
        dU = -np.einsum("sij,sj->si", self._hinv_rows[index], dlam)
        lo, hi = self._ends(u, U, lam, dU, dlam, active)
        return dU, dlam, lo, hi

    def _ends(self, u: float, U: FloatArray, lam: FloatArray, dU: FloatArray,
              dlam: FloatArray, active: NDArray[np.bool_]) -> tuple[FloatArray, FloatArray]:
        """The pieces' ends (k,) (rad) around ``u``: an inactive row ``v + r t`` reaches a
        bound at ``t = (bound - v) / r`` (a row past it by round-off: at once), an active
        multiplier ``lam + dlam t`` reaches 0 at ``-lam / dlam``; the nearest on either side
        (the pinned row's never)."""
        value = U @ self._all_rows.T                               # (k, q)
        rate = dU @ self._all_rows.T
        room_up = np.maximum(self._up - value, 0.0)                # >= 0
        room_lo = np.minimum(self._lo - value, 0.0)                # <= 0
        rising = rate > 0.0
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = -lam / dlam
            t_up = np.where(active, ratio, np.where(rising, room_up, room_lo) / rate)
            t_down = np.where(active, ratio, np.where(rising, room_lo, room_up) / rate)
        t_up[~(t_up >= 0.0)] = np.inf     # the other side, or no motion (nan): no end
        t_down[~(t_down <= 0.0)] = -np.inf
        t_up[:, 0] = np.inf
        t_down[:, 0] = -np.inf
        return u + t_down.max(axis=1), u + t_up.min(axis=1)

    def guessed(self, u: float, index: NDArray[np.intp], side: NDArray[np.int8],
                ) -> tuple[NDArray[np.bool_], tuple[FloatArray, ...]] | None:
        """The solutions at ``u`` of the scenarios ``index`` (k,) from guessed active rows
        ``side`` (k, q) (+1 upper, -1 lower, 0 inactive; the pin always held): which ones
        are solutions (k,) (the inactive rows within their bounds, the active multipliers
        of the right sign: the KKT conditions of a convex QP) and, for those, ``(U, lam,
        dU, dlam, lo, hi)`` as :meth:`evaluate` keeps them."""
        active = side != 0
        active[:, 0] = True
        bound = np.where(side > 0, self._up, self._lo)
        bound[:, 0] = u
        rhs = np.zeros((*active.shape, 2))
        rhs[:, :, 0] = np.where(active, -self._rows_grad[index] - bound, 0.0)
        rhs[:, 0, 1] = -1.0
        sol = self._duals(index, active, rhs)
        if sol is None:
            return None
        hr = self._hinv_rows[index]
        lam, dlam = sol[:, :, 0], sol[:, :, 1]
        U = -self._hinv_grad[index] - np.einsum("sij,sj->si", hr, lam)
        value = U @ self._all_rows.T
        inside = (value <= self._up + PRIMAL_TOL) & (value >= self._lo - PRIMAL_TOL)
        signs = lam * side >= 0.0
        ok = np.where(active, signs, inside)
        ok[:, 0] = True
        good: NDArray[np.bool_] = np.asarray(ok.all(axis=1), dtype=bool)
        if not good.any():
            return good, ()
        U, lam, dlam = U[good], lam[good], dlam[good]
        dU = -np.einsum("sij,sj->si", hr[good], dlam)
        U[:, 0] = u
        lo, hi = self._ends(u, U, lam, dU, dlam, active[good])
        return good, (U, lam, dU, dlam, lo, hi)

    def solve(self, hess: FloatArray, grad: FloatArray, u_prev: float, guess: float,
              curvature: float) -> FloatArray | None:
        """The tree's unknowns (n,) of the mean QP from the scenario blocks ``hess`` (S, m,
        m), ``grad`` (S, m), the last input ``u_prev`` (rad), a first guess of the shared
        move ``guess`` (rad) and ``curvature`` (the bound-free ``F''``, a lower bound of
        ``F''``, or 0 when not known); None when a solve fails or the search does not settle
        (then the dense QP decides).

        The zero ``u*`` of ``F'`` is kept in a bracket ``[a, b]`` (``F'(a) < 0`` gives ``u* >=
        a`` whichever subgradient DAQP returns at a kink, ``F'(b) > 0`` gives ``u* <= b``).
        Each point knows ``F'`` exactly on its common piece: when the zero of that line is
        on it, it is ``u*``; when the pieces of ``a`` and ``b`` meet, ``u*`` is the zero of
        one of their lines or the point where they meet (a jump of ``F'``). Otherwise the
        next point is the Newton step of the last one, regula falsi or the midpoint."""
        self.evaluations = self.solves = self.guesses = self.iterations = 0
        if u_prev != self._u_prev:  # a new step: the last active rows tell little
            self.guess = None
            self._u_prev = u_prev
        hess, grad = np.ascontiguousarray(hess), np.ascontiguousarray(grad)  # for DAQP
        lo = max(-self.beta_max, u_prev - self.dbeta_max)
        hi = min(self.beta_max, u_prev + self.dbeta_max)
        if not (lo <= hi and curvature >= 0.0 and math.isfinite(curvature)
                and math.isfinite(guess)) or not self.prepare(hess, grad):
            return None
        point = self.evaluate(min(max(guess, lo), hi), hess, grad, [])
        if point is None:
            return None
        a: _Point | None = None   # F'(a.u) < 0
        b: _Point | None = None   # F'(b.u) > 0
        width = hi - lo
        stalls = 0
        for _ in range(MAX_EVALUATIONS):
            u, g = point.u, point.g
            if g == 0.0:
                return self._unknowns(u, point.U, point)
            if g < 0.0:
                a = point
                if u >= hi:
                    return self._unknowns(hi, point.U, point)
            else:
                b = point
                if u <= lo:
                    return self._unknowns(lo, point.U, point)
            for end in (a, b):
                if end is None:
                    continue
                slope = max(end.slope, 0.0)
                zero = end.u - end.g / slope if slope > 0.0 else (hi if end.g < 0 else lo)
                zero = min(max(zero, lo), hi)
                if end.left <= zero <= end.right:
                    return self._unknowns(zero, end.moves_at(zero), end)
            if a is not None and b is not None:
                # F' < 0 on a's piece, > 0 on b's (neither line's zero is on its piece):
                # u* is between them, so where they meet (F' jumps over 0 there)
                if a.right >= b.left - JOIN_TOL or b.u - a.u <= JOIN_TOL:
                    meet = min(max(0.5 * (a.right + b.left), a.u), b.u)
                    return self._unknowns(meet, a.moves_at(min(meet, a.right)), a)
                stalls = stalls + 1 if b.u - a.u > 0.5 * width else 0
                width = min(width, b.u - a.u)
                new = math.nan
                if stalls < 3 and point.slope > 0.0:
                    new = u - g / point.slope
                if not a.u < new < b.u:
                    new = a.u - a.g * (b.u - a.u) / (b.g - a.g)
                    if not a.u < new < b.u or stalls >= 3:
                        new = 0.5 * (a.u + b.u)
            else:
                # one side known: Newton, on at least the bound-free curvature when given
                # (a lower bound of F'': the step then passes the zero)
                slope = max(point.slope, curvature)
                if not slope > 0.0:
                    return None
                new = min(max(u - g / slope, lo), hi)
            known = [pt for pt in (point, a, b) if pt is not None]
            found = self.evaluate(new, hess, grad, known)
            if found is None:
                return None
            point = found
        return None

    def _unknowns(self, u0: float, moves: FloatArray, point: _Point) -> FloatArray:
        """The tree's unknowns (n,): the shared move, then every scenario's free moves (of
        ``point``'s pieces, whose active rows are the next solve's guess)."""
        side = np.sign(point.lam).astype(np.int8)
        side[:, 0] = 1
        self.guess = side
        x = np.empty(self.tree.n)
        x[0] = u0
        x[1:] = moves[:, 1:].ravel()
        return x


__all__ = ["SplitMean"]
