"""The compiled solve of the soft lane QP (docs/lane.md, section 3), in numba.

Two kernels, both ``@numba.njit(cache=True)`` (compiled once per machine, then loaded from
numba's cache in ``__pycache__``):

- :func:`dense_qp`, a dense dual active-set QP solver (Goldfarb and Idnani's method on the
  Cholesky factor of ``H``) for ``min 1/2 x'Hx + f'x`` subject to ``lo <= A x <= up``, with
  infinite sides allowed: it starts at the unconstrained minimum and adds the most violated
  row, dropping active rows whose multiplier would turn negative, until no row is violated;
- :func:`soft_solve`, :class:`~rmpc_cli.controllers.lane.SoftLane`'s violation check and
  its rounds over the pieces (the same algorithm as ``SoftLane._pieces``, with
  :func:`dense_qp` as the inner QP).

This module imports numba (about 0.2 s): only :class:`SoftLane` imports it, when a
controller with lane bounds is built, never on the validation or listing paths.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from rmpc_cli.controllers.jit import compiled as _compiled
from rmpc_cli.model.plant import FloatArray

#: :func:`dense_qp`'s status codes
QP_OPTIMAL = 0
QP_ITERATION_CAP = 1
QP_NOT_CONVEX = 2  # H is not (numerically) positive definite
QP_INFEASIBLE = 3
#: :func:`soft_solve`'s status codes (the QP's failures keep their codes above)
SOFT_SOLVED = 0
SOFT_NOT_BINDING = 10  # the bound-free solution violates no bound: return it as it is
SOFT_UNDECIDED = 11  # too close to a threshold to tell from this check: the caller decides
SOFT_NOT_SETTLED = 12  # the rounds did not settle within their cap
#: a row counts as violated (and enters the active set) beyond this, in its own units
_PRIMAL_TOL = 1e-11
#: a new row is linearly dependent on the active ones when the part of ``J' n`` outside
#: them is below this share of ``|J' n|`` (squared: 1e-10 relative in norm)
_DEPENDENT = 1e-20
#: the unit roundoff of float64
_UNIT = 2.0**-53


@_compiled
def _inverse_factor(h: FloatArray, low: FloatArray,
                    j: FloatArray) -> bool:  # pragma: no cover - compiled
    """``J = L^{-T}`` (upper triangular, into ``j``) for the Cholesky factor ``H = L L'``
    (into ``low``; H's lower triangle is read); False when a pivot is not positive
    (relative to H's largest diagonal entry)."""
    n = h.shape[0]
    scale = 0.0
    for i in range(n):
        scale = max(scale, abs(h[i, i]))
    floor = 1e-14 * max(scale, 1e-300)
    for c in range(n):
        d = h[c, c]
        for k in range(c):
            d -= low[c, k] * low[c, k]
        if not d > floor:  # also catches NaN
            return False
        low[c, c] = math.sqrt(d)
        for r in range(c + 1, n):
            s = h[r, c]
            for k in range(c):
                s -= low[r, k] * low[c, k]
            low[r, c] = s / low[c, c]
    # L' J = I, column by column (J upper triangular)
    for c in range(n):
        for r in range(n):
            j[r, c] = 0.0
        j[c, c] = 1.0 / low[c, c]
        for r in range(c - 1, -1, -1):
            s = 0.0
            for k in range(r + 1, c + 1):
                s += low[k, r] * j[k, c]
            j[r, c] = -s / low[r, r]
    return True


@_compiled
def _rotate_columns(j: FloatArray, a: int, b: int, c: float,
                    s: float) -> None:  # pragma: no cover - compiled
    """Columns ``a``, ``b`` of ``j`` times the Givens rotation ``[[c, -s], [s, c]]``."""
    for r in range(j.shape[0]):
        ja = j[r, a]
        jb = j[r, b]
        j[r, a] = c * ja + s * jb
        j[r, b] = c * jb - s * ja


@_compiled
def dense_qp(h: FloatArray, f: FloatArray, at: FloatArray, lo: FloatArray, up: FloatArray,
             max_iter: int, x: FloatArray,
             lam: FloatArray) -> tuple[int, int]:  # pragma: no cover - compiled
    """Solve ``min 1/2 x'Hx + f'x`` s.t. ``lo <= A x <= up`` (a dual active-set method).

    Parameters
    ----------
    h : ndarray, shape (n, n)
        Symmetric positive definite (its lower triangle is read).
    f : ndarray, shape (n,)
    at : ndarray, shape (n, k)
        The rows transposed (column i is row i: the sweep over the rows for the most
        violated one then runs along contiguous memory).
    lo, up : ndarray, shape (k,)
        Their bounds (``-inf``/``inf`` for an open side; ``lo <= up``).
    max_iter : int
        The cap on the iterations (each adds or drops one row).
    x : ndarray, shape (n,)
        Out: the solution.
    lam : ndarray, shape (k,)
        Out: the multipliers, DAQP's sign convention (positive where the upper side is
        active, negative where the lower side is, 0 on inactive rows).

    Returns
    -------
    status : int
        :data:`QP_OPTIMAL`, :data:`QP_ITERATION_CAP`, :data:`QP_NOT_CONVEX` or
        :data:`QP_INFEASIBLE`.
    iterations : int
        Rows added and dropped.

    Notes
    -----
    Goldfarb and Idnani's dual method: with ``H = L L'`` and the active normals
    ``N = Q [R; 0]`` in the metric of ``L^{-1}``, ``J = L^{-T} Q`` (J's first q columns
    ``J1`` span the active rows, the rest ``J2`` their complement), the step towards a
    violated row ``n'x >= b`` is ``z = J2 J2' n`` in x and ``-R^{-1} J1' n`` in the active
    multipliers; a row whose multiplier would turn negative first is dropped, otherwise
    the new row is added once reached. Adding and dropping update J and R by Givens
    rotations. Every iterate is the minimum over the rows active at it, so the cost rises
    monotonically and no active set repeats.
    """
    n = h.shape[0]
    k = at.shape[1]
    return _qp(h, f, at, lo, up, max_iter, x, lam, *_workspace(n, k))


@_compiled
def _workspace(n: int, k: int) -> tuple[Any, ...]:  # pragma: no cover - compiled
    """The arrays :func:`_qp` works in, for n unknowns and k rows: the Cholesky factor,
    J, R, the active rows, their sides and multipliers, which rows are active, six
    n-vectors and the row products."""
    return (np.zeros((n, n)), np.empty((n, n)), np.zeros((n + 1, n + 1)),
            np.empty(n + 1, dtype=np.int64), np.empty(n + 1), np.zeros(n + 1),
            np.zeros(k, dtype=np.bool_), np.empty((4, n + 1)), np.empty(k))


@_compiled
def _qp(h: FloatArray, f: FloatArray, at: FloatArray, lo: FloatArray, up: FloatArray,
        max_iter: int, x: FloatArray, lam: FloatArray, low: FloatArray, j: FloatArray,
        big: FloatArray, act: np.ndarray, side: FloatArray, mult: FloatArray,
        active: np.ndarray, vec: FloatArray,
        prod: FloatArray) -> tuple[int, int]:  # pragma: no cover - compiled
    """:func:`dense_qp` in the work arrays of :func:`_workspace` (reset here)."""
    n = h.shape[0]
    k = at.shape[1]
    for i in range(k):
        # a row whose sides cross (a negative lane bound) is infeasible; NaN sides too.
        # Checked first: the search below adds a row on one side only and would not
        # look at its other side again
        if not lo[i] <= up[i]:
            return QP_INFEASIBLE, 0
        lam[i] = 0.0
        active[i] = False
    for r in range(n + 1):
        mult[r] = 0.0
        for c in range(n + 1):
            big[r, c] = 0.0
    if not _inverse_factor(h, low, j):
        return QP_NOT_CONVEX, 0
    normal = vec[0]
    d = vec[1]
    z = vec[2]
    r_step = vec[3]
    # the unconstrained minimum x = -H^{-1} f = -J J' f (t: J' f, in z)
    t = z
    for c in range(n):
        s = 0.0
        for r in range(n):
            s += j[r, c] * f[r]
        t[c] = s
    for r in range(n):
        s = 0.0
        for c in range(n):
            s -= j[r, c] * t[c]
        x[r] = s
    # big: R, upper triangular in its first q columns; act: the active row of each of its
    # columns; side: +1 for a row's lower side (a x >= lo), -1 for its upper side; mult:
    # the active rows' multipliers (>= 0)
    q = 0
    iterations = 0
    while True:
        # the most violated row (the products A x column by column: contiguous sweeps)
        for i in range(k):
            prod[i] = 0.0
        for c in range(n):
            xc = x[c]
            for i in range(k):
                prod[i] += at[c, i] * xc
        pick = -1
        pick_side = 0.0
        worst = _PRIMAL_TOL
        for i in range(k):
            if active[i]:
                continue
            s = prod[i]
            v = lo[i] - s
            if v > worst:
                worst, pick, pick_side = v, i, 1.0
            v = s - up[i]
            if v > worst:
                worst, pick, pick_side = v, i, -1.0
        if pick < 0:
            break
        rhs = lo[pick] if pick_side > 0.0 else -up[pick]
        for c in range(n):
            normal[c] = pick_side * at[c, pick]
        new_mult = 0.0
        while True:  # steps towards the picked row until it is added
            iterations += 1
            if iterations > max_iter:
                return QP_ITERATION_CAP, iterations
            # d = J' n; z = J2 d2; r = R^{-1} d1
            dd = 0.0
            for c in range(n):
                s = 0.0
                for r in range(n):
                    s += j[r, c] * normal[r]
                d[c] = s
                dd += s * s
            zz = 0.0
            for c in range(q, n):
                zz += d[c] * d[c]
            for r in range(n):
                s = 0.0
                for c in range(q, n):
                    s += j[r, c] * d[c]
                z[r] = s
            for i in range(q - 1, -1, -1):
                s = d[i]
                for c in range(i + 1, q):
                    s -= big[i, c] * r_step[c]
                r_step[i] = s / big[i, i]
            # the dual step length: the first active multiplier to reach 0
            t1 = math.inf
            drop = -1
            for i in range(q):
                if r_step[i] > 0.0:
                    ratio = max(mult[i], 0.0) / r_step[i]
                    if ratio < t1:
                        t1, drop = ratio, i
            if zz <= _DEPENDENT * dd:  # n depends on the active rows: a step in the duals
                if drop < 0:
                    return QP_INFEASIBLE, iterations
                for i in range(q):
                    mult[i] -= t1 * r_step[i]
                new_mult += t1
                q = _drop(big, j, act, side, mult, active, q, drop)
                continue
            s = 0.0
            zn = 0.0
            for c in range(n):
                s += normal[c] * x[c]
                zn += z[c] * normal[c]
            t2 = max((rhs - s) / zn, 0.0)  # the full step: the row reached
            step = t2 if t2 <= t1 else t1
            for c in range(n):
                x[c] += step * z[c]
            for i in range(q):
                mult[i] -= step * r_step[i]
            new_mult += step
            if t2 <= t1:
                # add the row: rotate d's tail into d[q], then R's new column is d[:q + 1]
                for c in range(n - 1, q, -1):
                    if d[c] != 0.0:
                        hyp = math.hypot(d[c - 1], d[c])
                        cs, sn = d[c - 1] / hyp, d[c] / hyp
                        d[c - 1] = hyp
                        d[c] = 0.0
                        _rotate_columns(j, c - 1, c, cs, sn)
                for i in range(q + 1):
                    big[i, q] = d[i]
                act[q] = pick
                side[q] = pick_side
                mult[q] = new_mult
                active[pick] = True
                q += 1
                break
            q = _drop(big, j, act, side, mult, active, q, drop)
    for i in range(q):
        lam[act[i]] = -side[i] * mult[i]
    for c in range(n):
        if not math.isfinite(x[c]):
            return QP_NOT_CONVEX, iterations
    return QP_OPTIMAL, iterations


@_compiled
def _drop(big: FloatArray, j: FloatArray, act: np.ndarray, side: FloatArray,
          mult: FloatArray, active: np.ndarray, q: int,
          drop: int) -> int:  # pragma: no cover - compiled
    """Remove active row ``drop`` (its position among the q active ones); returns q - 1.
    R loses that column and is made upper triangular again by rotations of its rows (and
    the same rotations of J's columns)."""
    active[act[drop]] = False
    for i in range(drop, q - 1):
        act[i] = act[i + 1]
        side[i] = side[i + 1]
        mult[i] = mult[i + 1]
        for r in range(q):
            big[r, i] = big[r, i + 1]
    q -= 1
    for r in range(q + 1):
        big[r, q] = 0.0
    mult[q] = 0.0
    for i in range(drop, q):
        lead, below = big[i, i], big[i + 1, i]
        if below == 0.0:
            continue
        hyp = math.hypot(lead, below)
        cs, sn = lead / hyp, below / hyp
        for c in range(i, q):
            ri, rn = big[i, c], big[i + 1, c]
            big[i, c] = cs * ri + sn * rn
            big[i + 1, c] = cs * rn - sn * ri
        big[i + 1, i] = 0.0
        _rotate_columns(j, i, i + 1, cs, sn)
    return q


@_compiled
def soft_rounds(piece: np.ndarray, hess: FloatArray, grad: FloatArray, emap: FloatArray,
                bound: FloatArray, u_prev: float, diff: FloatArray, beta_max: float,
                dbeta_max: float, weights: FloatArray, max_iter: int,
                moves: FloatArray) -> tuple[int, int, int]:  # pragma: no cover - compiled
    """The rounds over the pieces from ``piece`` (q,) in {-1 (N), 0 (I), 1 (P)}, each an
    inner QP by :func:`dense_qp` (docs/lane.md, section 3, stage 2).

    ``weights`` (3, q) holds per row ``l1``, ``l2`` and the multiplier above which a row
    held at the band's edge moves its step to the neighbouring piece; ``moves`` (m,) gets
    the solution. Returns the status (:data:`SOFT_SOLVED`, :data:`SOFT_NOT_SETTLED` or a
    QP failure code), the rounds and the QP iterations over them. ``piece`` is updated in
    place.
    """
    m = hess.shape[0]
    q = bound.shape[0]
    k = 2 * m + q
    at = np.zeros((m, k))  # the rows, transposed: box, rate, one per step
    lo = np.empty(k)
    up = np.empty(k)
    for i in range(m):
        at[i, i] = 1.0
        lo[i] = -beta_max
        up[i] = beta_max
        for c in range(m):
            at[c, m + i] = diff[i, c]
        lo[m + i] = -dbeta_max
        up[m + i] = dbeta_max
    lo[m] = u_prev - dbeta_max  # the first move is U_0 - u_prev
    up[m] = dbeta_max + u_prev
    for i in range(q):
        for c in range(m):
            at[c, 2 * m + i] = emap[i, c + 1]
    work = _workspace(m, k)
    h = np.empty((m, m))
    f = np.empty(m)
    lam = np.empty(k)
    total = 0
    for rounds in range(1, 2 * q + 3):
        for r in range(m):
            f[r] = grad[r]
            for c in range(m):
                h[r, c] = hess[r, c]
        for i in range(q):
            free = emap[i, 0]
            b = bound[i]
            row = 2 * m + i
            sigma = piece[i]
            if sigma == 0:  # the band: g U in [-b - a, b - a], no cost
                lo[row] = -b - free
                up[row] = b - free
                continue
            l1 = weights[0, i]
            l2 = weights[1, i]
            if sigma > 0:  # above: g U >= b - a; l1 (e - b) + l2 (e - b)^2
                lo[row] = b - free
                up[row] = math.inf
                coef = 2.0 * l2 * (free - b) + l1
            else:  # below: g U <= -b - a; -l1 (e + b) + l2 (e + b)^2
                lo[row] = -math.inf
                up[row] = -b - free
                coef = 2.0 * l2 * (free + b) - l1
            w = 2.0 * l2
            for r in range(m):
                gr = emap[i, r + 1]
                f[r] += coef * gr
                wg = w * gr
                for c in range(m):
                    h[r, c] += wg * emap[i, c + 1]
        status, iters = _qp(h, f, at, lo, up, max_iter, moves, lam, *work)
        total += iters
        if status != QP_OPTIMAL:
            return status, rounds, total
        moved = False
        for i in range(q):
            mu = lam[2 * m + i]
            if abs(mu) > weights[2, i]:
                piece[i] += 1 if mu > 0.0 else -1
                moved = True
        if not moved:
            return SOFT_SOLVED, rounds, total
    return SOFT_NOT_SETTLED, 2 * q + 2, total


@_compiled
def _row_excess(emap: FloatArray, moves: FloatArray, i: int, bound_i: float,
                gamma: float) -> tuple[float, float, float]:  # pragma: no cover - compiled
    """Step i's error ``e_i = emap[i] [1; moves]`` (m), its excess ``|e_i| - b_i`` (m) and
    the excess's rounding error bound ``gamma (sum of the terms' magnitudes + |b_i|)``
    (``gamma = 2 (m + 2) u``, with a 1% allowance; see :func:`soft_solve`)."""
    s = emap[i, 0]
    mag = abs(s)
    for c in range(moves.shape[0]):
        term = emap[i, c + 1] * moves[c]
        s += term
        mag += abs(term)
    return s, abs(s) - bound_i, gamma * (mag + abs(bound_i)) + 1e-300


@_compiled
def soft_solve(first: FloatArray, hess: FloatArray, grad: FloatArray, emap: FloatArray,
               bound: FloatArray, u_prev: float, diff: FloatArray, beta_max: float,
               dbeta_max: float, weights: FloatArray, violation_tol: float, max_iter: int,
               check: bool, piece: np.ndarray,
               moves: FloatArray) -> tuple[int, int, int, float]:  # pragma: no cover
    """:class:`SoftLane`'s solve from the bound-free solution ``first`` (m,).

    The check first: ``|e_i| - b_i`` at ``first`` for ``e = emap [1; first]``. Its sums run
    in another order than numpy's ``emap @ [1, first]``, so each is taken with its rounding
    error bound (``2 (m + 2) u`` times the sum of the magnitudes of its terms, ``u`` the
    unit roundoff: it covers both orders): :data:`SOFT_NOT_BINDING` only when every step is
    within its bound by more than that (numpy's check then finds every ``|e_i| - b_i <= 0``
    and returns ``first`` with slack 0.0: the same numbers), on to the rounds when a step
    exceeds ``violation_tol`` by more than that, and :data:`SOFT_UNDECIDED` otherwise (the
    caller runs numpy's check). The rounds start from the pieces the errors are in
    (``piece``, (q,), out) and put the solution into ``moves`` (m,). With ``check`` False
    the check is skipped and the rounds start from the given ``piece``.

    Returns
    -------
    status : int
        :data:`SOFT_SOLVED`, :data:`SOFT_NOT_BINDING`, :data:`SOFT_UNDECIDED`,
        :data:`SOFT_NOT_SETTLED` or a QP failure code of :func:`dense_qp`.
    rounds, iterations : int
        The rounds and their QP iterations.
    slack_max : float
        The largest slack ``max(|e_i| - b_i, 0)`` at the solution, m (SOFT_SOLVED only).
    """
    m = first.shape[0]
    q = bound.shape[0]
    gamma = 2.0 * (m + 2) * _UNIT * 1.01
    clear = check
    for i in range(q if check else 0):
        s, over, err = _row_excess(emap, first, i, bound[i], gamma)
        if over > violation_tol + err:
            piece[i] = 1 if s > 0.0 else -1
            clear = False
        elif over < -err:
            piece[i] = 0
        else:
            return SOFT_UNDECIDED, 0, 0, 0.0
    if clear:
        return SOFT_NOT_BINDING, 0, 0, 0.0
    status, rounds, iters = soft_rounds(piece, hess, grad, emap, bound, u_prev, diff,
                                        beta_max, dbeta_max, weights, max_iter, moves)
    if status != SOFT_SOLVED:
        return status, rounds, iters, math.nan
    for c in range(m):  # inf or NaN (numpy's error model): the caller falls back to DAQP
        if not math.isfinite(moves[c]):
            return QP_NOT_CONVEX, rounds, iters, math.nan
    return SOFT_SOLVED, rounds, iters, slack_of(emap, bound, moves)


@_compiled
def slack_of(emap: FloatArray, bound: FloatArray,
             moves: FloatArray) -> float:  # pragma: no cover - compiled
    """``max(max_i |e_i| - b_i, 0)`` (m) at ``moves``."""
    worst = 0.0
    m = moves.shape[0]
    for i in range(bound.shape[0]):
        s = emap[i, 0]
        for c in range(m):
            s += emap[i, c + 1] * moves[c]
        worst = max(worst, abs(s) - bound[i])
    return worst


@_compiled
def penalty_at(emap: FloatArray, moves: FloatArray, bound: FloatArray, l1: float,
               l2: float) -> float:  # pragma: no cover - compiled
    """The slack penalty ``l1 sum(s) + l2 sum(s^2)`` of the least slacks
    ``s_i = max(|e_i| - b_i, 0)`` at ``moves`` (m,), for ``e = emap [1; moves]``; -1.0 when
    some ``|e_i| - b_i`` is within its rounding error bound of 0 (see :func:`soft_solve`),
    so that the caller's numpy decides. Where every step is clearly inside its bound the
    penalty is 0.0, as numpy's."""
    m = moves.shape[0]
    gamma = 2.0 * (m + 2) * _UNIT * 1.01
    total = 0.0
    squares = 0.0
    for i in range(bound.shape[0]):
        _, over, err = _row_excess(emap, moves, i, bound[i], gamma)
        if over < -err:
            continue
        if over <= err:
            return -1.0
        total += over
        squares += over * over
    return l1 * total + l2 * squares


_warm: list[bool] = []


def warm_up() -> None:
    """Compile (or load from numba's cache) :func:`soft_solve` and :func:`penalty_at` with
    the argument types their callers pass, on a tiny problem, once per process: so that no
    controller step pays for it."""
    if _warm:
        return
    _warm.append(True)
    first = np.zeros(1)
    hess = np.eye(1)
    grad = np.ones(1)
    emap = np.array([[1.0, 1.0]])
    bound = np.array([0.5])
    weights = np.ones((3, 1))
    piece = np.zeros(1, dtype=np.int64)
    moves = np.empty(1)
    soft_solve(first, hess, grad, emap, bound, 0.0, np.eye(1), 1.0, 1.0, weights, 1e-9, 10,
               True, piece, moves)
    penalty_at(emap, first, bound, 1.0, 1.0)
