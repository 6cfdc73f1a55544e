"""The mean tree QP with one shared move, by decomposition over the scenarios.

With ``robust_horizon`` 1 the scenarios share only the first move ``u0`` (a scalar). With
``u0`` fixed they decouple (docs/multistage.md, section 3)::

    F(u0) = sum_s w_s V_s(u0),   V_s(u0) = min { J_s(U) : U_0 = u0, |U| <= beta_max,
                                                  |U_j - U_j-1| <= dbeta_max, j >= 1 }

Each ``V_s`` is convex and piecewise quadratic (a strictly convex parametric QP), and its
derivative is ``-nu_s``, the multiplier of the row ``U_0 = u0`` (DAQP's sign: ``H U + f +
A' lam = 0``), so one small DAQP solve per scenario (m unknowns, the first pinned) gives
``F(u0)``'s derivative ``F'(u0) = -sum_s w_s nu_s``: monotone and piecewise linear. The
tree's solution is the zero of ``F'`` on the first move's interval ``[max(-beta_max, u_prev -
dbeta_max), min(beta_max, u_prev + dbeta_max)]`` (or the end where ``F'`` keeps its sign),
and its free moves are each scenario's solution at that ``u0``.

The zero is found by a safeguarded secant: from the bound-free tree minimum's first move,
a Newton step with the bound-free curvature (a lower bound of ``F''``: fixing more of a
scenario's moves never makes its value function flatter) passes the zero, which brackets
it; then the secant through the last two points when it falls inside the bracket, else
regula falsi, else bisection. Once two points share the zero's linear piece the secant
lands on it (to round-off). Cost: S small DAQP solves per evaluation, O(S) instead of the
dense tree QP's O(n^3).
"""

from __future__ import annotations

import math

import daqp
import numpy as np

from rmpc_cli.controllers.scenarios import ScenarioTree
from rmpc_cli.model.plant import FloatArray

#: DAQP exit flags that mean a solution was found (1 optimal, 2 soft-optimal)
_OK_FLAGS = (1, 2)
#: DAQP's sense flag of an equality row
_EQUALITY = 5
#: converged when the Newton correction ``|F'| / F''`` is at most this, rad
TOLERANCE = 1e-13
#: at most this many evaluations of ``F'`` (then the caller's dense solve)
MAX_EVALUATIONS = 60
#: a kink of ``F'`` is tested this far on each side of it, rad
KINK_STEP = 1e-12
#: DAQP's primal tolerance on the scenario QPs: far below KINK_STEP, so that the side of a
#: kink a point lies on is the side its solution is on
PRIMAL_TOL = 1e-14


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
        self.tree = tree
        self.beta_max, self.dbeta_max = beta_max, dbeta_max
        # each scenario's rows: its moves' box (the first pinned), the rates of moves 1..m-1
        self._rows = (np.eye(m) - np.eye(m, k=-1))[1:]
        self._up = np.concatenate([np.full(m, beta_max), np.full(m - 1, dbeta_max)])
        self._lo = -self._up
        self._sense = np.zeros(2 * m - 1, dtype=np.int32)
        self._sense[0] = _EQUALITY
        #: evaluations of ``F'`` and DAQP iterations of the last solve
        self.evaluations = 0
        self.iterations = 0

    def derivative(self, u0: float, hess: FloatArray,
                   grad: FloatArray) -> tuple[float, FloatArray] | None:
        """``F'(u0)`` and every scenario's moves (S, m) at the first move ``u0`` (rad), from
        the scenario blocks ``hess`` (S, m, m) and ``grad`` (S, m); None when DAQP fails."""
        tree = self.tree
        up, lo, rows, sense = self._up, self._lo, self._rows, self._sense
        up[0] = lo[0] = u0
        moves = np.empty((tree.S, tree.m))
        pinned = np.empty(tree.S)
        iters = 0
        for s in range(tree.S):
            try:
                x, _, flag, info = daqp.solve(hess[s], grad[s], rows, up, lo, sense,
                                              primal_tol=PRIMAL_TOL)
            except (ValueError, ArithmeticError):
                return None
            if flag not in _OK_FLAGS:
                return None
            moves[s] = x
            pinned[s] = info["lam"][0]
            iters += int(info.get("iterations", 0))
        self.evaluations += 1
        self.iterations += iters
        return -float(tree.weights @ pinned), moves

    def kinks(self, lo: float, hi: float) -> list[float]:
        """The first moves in ``[lo, hi]`` (rad) where ``F'`` may jump: ``+-(beta_max - k
        dbeta_max)``, k = 0..m-1. Elsewhere every scenario's active rows are independent
        (a row set is dependent only when a chain of active rates joins the pinned move to
        an active box bound), so its multipliers are unique and ``V_s`` is differentiable."""
        out = []
        for k in range(self.tree.m):
            edge = self.beta_max - k * self.dbeta_max
            out += [v for v in (-edge, edge) if lo - KINK_STEP <= v <= hi + KINK_STEP]
        return sorted(set(out))

    def solve(self, hess: FloatArray, grad: FloatArray, u_prev: float, guess: float,
              curvature: float) -> FloatArray | None:
        """The tree's unknowns (n,) of the mean QP from the scenario blocks ``hess`` (S, m,
        m), ``grad`` (S, m), the last input ``u_prev`` (rad), a first guess of the shared
        move ``guess`` (rad: the bound-free minimum's) and ``curvature`` (> 0, the bound-free
        ``F''``, a lower bound of ``F''``); None when a solve fails or the search does not
        settle (then the dense QP decides).

        The zero ``u*`` of ``F'`` is kept in a bracket ``[a, b]`` (``F'(a) < 0`` gives ``u* >=
        a`` whichever subgradient DAQP returns at a kink, ``F'(b) > 0`` gives ``u* <= b``).
        Away from the :meth:`kinks` ``F'`` is continuous and piecewise linear (secant,
        regula falsi, bisection); a kink inside the bracket is tested on both sides, ``k -+
        KINK_STEP``, and is the zero when ``F'`` changes sign across it."""
        self.evaluations = self.iterations = 0
        lo = max(-self.beta_max, u_prev - self.dbeta_max)
        hi = min(self.beta_max, u_prev + self.dbeta_max)
        if not (lo <= hi and curvature > 0.0 and math.isfinite(curvature)
                and math.isfinite(guess)):
            return None
        kinks = self.kinks(lo, hi)
        c = min(max(guess, lo), hi)
        found = self.derivative(c, hess, grad)
        if found is None:
            return None
        g, moves = found
        a = b = math.nan   # the bracket (nan: that side not known yet)
        ga = gb = math.nan
        best = (math.inf, c, moves)  # the bracket end of the smallest |F'|
        prev_c = prev_g = math.nan
        width = hi - lo
        stalls = 0
        for _ in range(MAX_EVALUATIONS):
            if abs(g) < best[0]:
                best = (abs(g), c, moves)
            # |u0 - u*| <= |g| / curvature for any subgradient g at u0 (F is strongly convex)
            if abs(g) <= TOLERANCE * curvature:
                return self._unknowns(c, moves)
            if g < 0.0:
                a, ga = c, g
                if c >= hi:
                    return self._unknowns(c, moves)
            else:
                b, gb = c, g
                if c <= lo:
                    return self._unknowns(c, moves)
            if math.isnan(a) or math.isnan(b):
                # Newton with a lower bound of F'': it passes the zero (clipped to the ends)
                new = min(max(c - g / curvature, lo), hi)
            else:
                if b - a <= 2.5 * KINK_STEP:
                    return self._unknowns(best[1], best[2])
                stalls = stalls + 1 if b - a > 0.5 * width else 0
                width = min(width, b - a)
                new = self._proposal(a, b, ga, gb, c, g, prev_c, prev_g, stalls >= 3)
                new = self._kink_side(new, a, b, kinks)
            prev_c, prev_g = c, g
            found = self.derivative(new, hess, grad)
            if found is None:
                return None
            c = new
            g, moves = found
        return None

    @staticmethod
    def _proposal(a: float, b: float, ga: float, gb: float, c: float, g: float,
                  prev_c: float, prev_g: float, bisect: bool) -> float:
        """The next point inside ``(a, b)``: the secant through the last two points, else
        regula falsi, else (or when the bracket stalls) the midpoint."""
        if not bisect:
            if math.isfinite(prev_c) and prev_c != c and prev_g != g:
                new = c - g * (c - prev_c) / (g - prev_g)
                if a < new < b:
                    return new
            new = a - ga * (b - a) / (gb - ga)
            if a < new < b:
                return new
        return 0.5 * (a + b)

    @staticmethod
    def _kink_side(new: float, a: float, b: float, kinks: list[float]) -> float:
        """``new``, or the side of the kink inside ``(a, b)`` nearest it that the bracket
        has not reached yet (``F'`` is continuous between the kinks only)."""
        inside = [k for k in kinks if a < k < b
                  and not (a >= k - KINK_STEP and b <= k + KINK_STEP)]
        if not inside:
            return new
        k = min(inside, key=lambda v: abs(v - new))
        left, right = k - KINK_STEP, k + KINK_STEP
        if (new <= k and a < left) or not right < b:
            return left
        return right

    def _unknowns(self, u0: float, moves: FloatArray) -> FloatArray:
        """The tree's unknowns (n,): the shared move, then every scenario's free moves."""
        x = np.empty(self.tree.n)
        x[0] = u0
        x[1:] = moves[:, 1:].ravel()
        return x


__all__ = ["SplitMean"]
