"""Compiled kernels of the scenario tree's step (numba; docs/multistage.md, section 6).

A numpy call on these small arrays costs about a microsecond whatever its size, and one
SQP iteration of the tree made some sixty of them. These kernels do the same arithmetic in
loops compiled once (``cache=True``: a fresh process loads them from ``__pycache__``):

- :func:`tree_maps`: every scenario's Euler rollout along its moves, its Jacobians and its
  scaled error maps (what :meth:`TreeResiduals.maps_at` returns);
- :func:`tree_blocks`: every scenario's ``H_s``, ``f_s``, ``k_s`` from its maps (the Gram
  matrix, :meth:`TreeQP.stacked_blocks`); :func:`tree_costs` its cost ``J_s`` at the
  tree's unknowns; :func:`tree_point` all three at one iterate (the SQP's);
- :func:`tree_unbounded`: the mean QP's minimizer without bounds by the tree's structure
  (:meth:`TreeQP.unbounded`) and :func:`keeps_bounds`;
- :func:`tree_assemble`: the mean QP's ``(H, f)`` from the weighted blocks
  (:meth:`ScenarioTree.assemble`, the same sums in the same order: the same bits);
- :func:`mean_slope`: the SQP line search's predicted change of the mean objective.

The formulas are those of the numpy code they replaced (kept as the reference in
``tests/controllers/test_treekernels.py``, which checks them to 1e-12 relative); only the
order of some sums differs, so results agree to round-off. This module imports numba (about
0.2 s): only the tree's controllers import it, when a tree runs.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from rmpc_cli.controllers.jit import compiled as _compiled
from rmpc_cli.model.plant import FloatArray


@_compiled
def tree_maps(moves: FloatArray, blocked: Any, identity: Any, kappa: FloatArray,
              offset: FloatArray, slip_bias: float, psi0: float, kr: FloatArray,
              tv: FloatArray, cs: FloatArray, sn: FloatArray, off: FloatArray,
              target: FloatArray, lat_scale: float, head_scale: float,
              out: FloatArray) -> None:
    """Every scenario's scaled error maps at its moves, into ``out`` (S, p or 2p, m + 1).

    Parameters
    ----------
    moves : ndarray, shape (S, m)
        Each scenario's moves, rad.
    blocked : ndarray of int, shape (p,)
        The move of each prediction step, ``min(i, m - 1)``.
    identity : ndarray of bool, shape (S,)
        Whether the scenario's steering map is the identity.
    kappa, offset : ndarray, shape (S,)
        Its steering map's ``kappa`` and its slip offset (rad).
    slip_bias, psi0 : float
        The filter's slip bias and the measured heading, rad.
    kr, tv : ndarray, shape (S,)
        ``rho_s Ts V / l_r,s`` (rad per rad) and ``rho_s Ts V`` (m).
    cs, sn, off, target : ndarray, shape (p,)
        ``cos th_k``, ``sin th_k``, ``n_k . (s - q_k)`` (m) and the heading targets (rad).
    lat_scale, head_scale : float
        The error scales (:class:`CondensedQP`); no heading rows when ``head_scale <= 0``.
    out : ndarray, shape (S, p or 2p, m + 1)
        Written: the lateral rows, then the heading rows, the free column first.
    """
    n_s, m = moves.shape
    p = blocked.shape[0]
    heading = head_scale > 0.0
    wv = np.empty(m)    # per move: the model input w, sin w, cos w and g'
    sw = np.empty(m)
    cw = np.empty(m)
    gv = np.empty(m)
    run = np.empty(m)   # sum_{l<i} tv g'_l kr cos w_l over the steps of each move
    pc = np.empty(m)    # sum_{l<=i} cos hh_l K_l and sum_{l<=i} sin hh_l K_l
    ps = np.empty(m)
    hrun = np.empty(m)  # sum_{l<=i} kr cos w_l g'_l over the steps of each move
    for s in range(n_s):
        krs, tvs, ks = kr[s], tv[s], kappa[s]
        for j in range(m):
            uj = moves[s, j]
            if identity[s]:
                wj = uj
                gv[j] = 1.0
            else:
                wj = math.atan(ks * math.tan(uj))
                cu = math.cos(uj)
                su = ks * math.sin(uj)
                gv[j] = ks / (cu * cu + su * su)
            wj += offset[s]
            if slip_bias != 0.0:
                wj += slip_bias
            wv[j] = wj
            sw[j] = math.sin(wj)
            cw[j] = math.cos(wj)
            run[j] = 0.0
            pc[j] = 0.0
            ps[j] = 0.0
            hrun[j] = 0.0
        total = 0.0     # sum_{j<=i} sin w_j
        rise = 0.0      # kr sum_{j<i} sin w_j (the heading's rise before step i)
        xs = 0.0
        ys = 0.0
        for i in range(p):
            b = blocked[i]
            # the rollout: direction of travel hh_i, position, lateral error e_i
            hh = wv[b] + psi0
            if i > 0:
                hh += rise
            total += sw[b]
            ch = math.cos(hh)
            sh = math.sin(hh)
            xs += ch
            ys += sh
            e = (cs[i] * ys - sn[i] * xs) * tvs + off[i]
            # K_i = [tv g'_i at move b] + sum_{l<i} tv g'_l kr cos w_l (its move's column);
            # de_i/dU = sum_{l<=i} cos(hh_l - th_i) K_l = cos th_i pc + sin th_i ps
            a = tvs * gv[b]
            for j in range(m):
                kij = run[j] + a if j == b else run[j]
                pc[j] += ch * kij
                ps[j] += sh * kij
            run[b] += a * (krs * cw[b])
            dot = 0.0
            for j in range(m):
                jac = cs[i] * pc[j] + sn[i] * ps[j]
                out[s, i, 1 + j] = jac * lat_scale
                dot += jac * moves[s, j]
            out[s, i, 0] = (e - dot) * lat_scale
            rise = total * krs
            if heading:
                # psi_i+1 = psi0 + kr sum_{j<=i} sin w_j: Jacobian L diag(kr cos w g') M
                hrun[b] += (krs * cw[b]) * gv[b]
                dot = 0.0
                for j in range(m):
                    out[s, p + i, 1 + j] = hrun[j] * head_scale
                    dot += hrun[j] * moves[s, j]
                out[s, p + i, 0] = ((rise + (psi0 - target[i])) - dot) * head_scale


@_compiled
def tree_blocks(maps: FloatArray, hess2: FloatArray, rate2x2: float, rate0: float,
                u_prev: float, hess: FloatArray, grad: FloatArray,
                const: FloatArray) -> None:
    """Every scenario's ``H_s`` (S, m, m), ``f_s`` (S, m) and ``k_s`` (S,), written, from
    its scaled error maps ``maps`` (S, q, m + 1): the Gram matrix ``G`` of the maps,
    ``H_s = G[1:, 1:] + hess2``, ``f_s = G[0, 1:] - rate2x2 u_prev e_0`` and ``k_s = G[0, 0] / 2
    + rate0 u_prev^2`` (:meth:`CondensedQP.finish`)."""
    n_s, q, c = maps.shape
    for s in range(n_s):
        for a in range(c):
            for b in range(a, c):
                acc = 0.0
                for k in range(q):
                    acc += maps[s, k, a] * maps[s, k, b]
                if a == 0:
                    if b == 0:
                        const[s] = 0.5 * acc + rate0 * (u_prev * u_prev)
                    else:
                        grad[s, b - 1] = acc
                else:
                    hess[s, a - 1, b - 1] = acc + hess2[a - 1, b - 1]
                    if b != a:
                        hess[s, b - 1, a - 1] = acc + hess2[b - 1, a - 1]
        grad[s, 0] -= rate2x2 * u_prev


@_compiled
def tree_costs(x: FloatArray, index: Any, hess: FloatArray, grad: FloatArray,
               const: FloatArray, out: FloatArray) -> None:
    """Every scenario's ``J_s = 1/2 U_s' H_s U_s + f_s' U_s + k_s`` (S,), written, at the
    tree's unknowns ``x`` (n,) (``U_s = x[index[s]]``)."""
    n_s, m = index.shape
    for s in range(n_s):
        quad = 0.0
        lin = 0.0
        for i in range(m):
            hu = 0.0
            for j in range(m):
                hu += hess[s, i, j] * x[index[s, j]]
            ui = x[index[s, i]]
            quad += ui * hu
            lin += grad[s, i] * ui
        out[s] = (0.5 * quad + lin) + const[s]


@_compiled
def tree_point(x: FloatArray, index: Any, blocked: Any, identity: Any, kappa: FloatArray,
               offset: FloatArray, slip_bias: float, psi0: float, kr: FloatArray,
               tv: FloatArray, cs: FloatArray, sn: FloatArray, off: FloatArray,
               target: FloatArray, lat_scale: float, head_scale: float, hess2: FloatArray,
               rate2x2: float, rate0: float, u_prev: float,
               ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """The SQP's QP at the tree's unknowns ``x`` (n,) in one call: the maps (S, q, m + 1)
    (:func:`tree_maps` of ``x[index]``), the blocks ``H_s, f_s, k_s`` (:func:`tree_blocks`)
    and the costs ``J_s`` there (:func:`tree_costs`; exact: the maps are exact at their own
    point)."""
    n_s, m = index.shape
    p = blocked.shape[0]
    moves = np.empty((n_s, m))
    for s in range(n_s):
        for j in range(m):
            moves[s, j] = x[index[s, j]]
    rows = 2 * p if head_scale > 0.0 else p
    maps = np.empty((n_s, rows, m + 1))
    tree_maps(moves, blocked, identity, kappa, offset, slip_bias, psi0, kr, tv, cs, sn, off,
              target, lat_scale, head_scale, maps)
    hess = np.empty((n_s, m, m))
    grad = np.empty((n_s, m))
    const = np.empty(n_s)
    tree_blocks(maps, hess2, rate2x2, rate0, u_prev, hess, grad, const)
    values = np.empty(n_s)
    tree_costs(x, index, hess, grad, const, values)
    return maps, hess, grad, const, values


@_compiled
def _lu_solve(mat: FloatArray, rhs: FloatArray) -> bool:
    """Solve ``mat X = rhs`` in place (``rhs`` becomes X; ``mat`` is overwritten) by LU with
    partial pivoting; False when a pivot is exactly zero (singular, as LAPACK's gesv)."""
    n = mat.shape[0]
    cols = rhs.shape[1]
    for k in range(n):
        piv = k
        best = abs(mat[k, k])
        for i in range(k + 1, n):
            v = abs(mat[i, k])
            if v > best:
                best, piv = v, i
        if mat[piv, k] == 0.0:
            return False
        if piv != k:
            for j in range(n):
                mat[k, j], mat[piv, j] = mat[piv, j], mat[k, j]
            for j in range(cols):
                rhs[k, j], rhs[piv, j] = rhs[piv, j], rhs[k, j]
        for i in range(k + 1, n):
            f = mat[i, k] / mat[k, k]
            if f != 0.0:
                for j in range(k + 1, n):
                    mat[i, j] -= f * mat[k, j]
                for j in range(cols):
                    rhs[i, j] -= f * rhs[k, j]
    for k in range(n - 1, -1, -1):
        for j in range(cols):
            acc = rhs[k, j]
            for i in range(k + 1, n):
                acc -= mat[k, i] * rhs[i, j]
            rhs[k, j] = acc / mat[k, k]
    return True


@_compiled
def tree_unbounded(hess: FloatArray, grad: FloatArray, weights: FloatArray, r: int,
                   x: FloatArray, schur: FloatArray) -> bool:
    """The mean QP's minimizer without bounds into ``x`` (n,) and the Schur complement of
    the shared moves into ``schur`` (r, r), from the scenario blocks ``hess`` (S, m, m) and
    ``grad`` (S, m) and the weights (S,); False when a system is singular.

    Each scenario's free moves are eliminated from its own weighted block (``C_s^-1 [B_s',
    h_s]``), the shared ones solve ``(sum_s A_s - B_s C_s^-1 B_s') u = -(g - sum_s B_s
    C_s^-1 h_s)`` (:meth:`TreeQP.unbounded`)."""
    n_s, m = grad.shape
    free = m - r
    a = np.zeros((r, r))
    g = np.zeros(r)
    for s in range(n_s):
        ws = weights[s]
        for i in range(r):
            g[i] += grad[s, i] * ws
            for j in range(r):
                a[i, j] += hess[s, i, j] * ws
    sol = np.empty((n_s, free, r + 1))
    if free > 0:
        sub = np.zeros((r, r))
        gsub = np.zeros(r)
        c = np.empty((free, free))
        rhs = np.empty((free, r + 1))
        for s in range(n_s):
            ws = weights[s]
            for i in range(free):
                for j in range(free):
                    c[i, j] = hess[s, r + i, r + j] * ws
                for j in range(r):
                    rhs[i, j] = hess[s, j, r + i] * ws
                rhs[i, r] = grad[s, r + i] * ws
            if not _lu_solve(c, rhs):
                return False
            sol[s] = rhs
            for i in range(r):
                for k in range(free):
                    bik = hess[s, i, r + k] * ws
                    for j in range(r):
                        sub[i, j] += bik * rhs[k, j]
                    gsub[i] += bik * rhs[k, r]
        for i in range(r):
            g[i] -= gsub[i]
            for j in range(r):
                a[i, j] -= sub[i, j]
    schur[:, :] = a
    shared = np.empty((r, 1))
    for i in range(r):
        shared[i, 0] = -g[i]
    if not _lu_solve(a.copy(), shared):
        return False
    for i in range(r):
        x[i] = shared[i, 0]
    for s in range(n_s):
        for k in range(free):
            acc = 0.0
            for j in range(r):
                acc += sol[s, k, j] * shared[j, 0]
            x[r + s * free + k] = -(acc + sol[s, k, r])
    return True


@_compiled
def keeps_bounds(x: FloatArray, predecessor: Any, u_prev: float, beta_max: float,
                 dbeta_max: float) -> bool:
    """Whether the tree's unknowns ``x`` (n,) are finite and keep ``|x| <= beta_max`` and
    every rate row ``|x_a - x_pred(a)| <= dbeta_max`` (``u_prev`` before unknown 0)."""
    for a in range(x.shape[0]):
        v = x[a]
        if not math.isfinite(v) or abs(v) > beta_max:
            return False
        before = u_prev if predecessor[a] < 0 else x[predecessor[a]]
        if not abs(v - before) <= dbeta_max:  # NaN (in u_prev): not kept
            return False
    return True


@_compiled
def tree_assemble(hess: FloatArray, grad: FloatArray, weights: FloatArray, index: Any,
                  n: int, scale: bool) -> tuple[FloatArray, FloatArray]:
    """The tree's ``(H, f)`` (n x n, n): ``H = sum_s w_s E_s' H_s E_s``, ``f`` likewise
    (each entry summed in scenario order from zero, as ``np.bincount``; ``scale`` False:
    the blocks unweighted)."""
    n_s, m = grad.shape
    h = np.zeros((n, n))
    f = np.zeros(n)
    for s in range(n_s):
        ws = weights[s]
        for i in range(m):
            a = index[s, i]
            f[a] += grad[s, i] * ws if scale else grad[s, i]
            for j in range(m):
                h[a, index[s, j]] += hess[s, i, j] * ws if scale else hess[s, i, j]
    return h, f


@_compiled
def mean_slope(x: FloatArray, new: FloatArray, index: Any, hess: FloatArray,
               grad: FloatArray, weights: FloatArray) -> float:
    """``sum_s w_s (H_s U_s + f_s)' (U_s,new - U_s)``: the first-order change of the mean
    cost from the tree's unknowns ``x`` to ``new`` (n,)."""
    n_s, m = index.shape
    total = 0.0
    for s in range(n_s):
        first = 0.0
        for i in range(m):
            gu = 0.0
            for j in range(m):
                gu += hess[s, i, j] * x[index[s, j]]
            gu += grad[s, i]
            first += gu * (new[index[s, i]] - x[index[s, i]])
        total += weights[s] * first
    return total


@_compiled
def active_set_qp(hess: FloatArray, grad: FloatArray, predecessor: Any, guess: FloatArray,
                  u_prev: float, beta_max: float, dbeta_max: float, primal_tol: float,
                  dual_tol: float, x: FloatArray, lam: FloatArray) -> bool:
    """The tree's mean QP (``min 1/2 x'Hx + f'x``, ``|x| <= beta_max``, ``|x_a - x_pred(a)|
    <= dbeta_max``, ``u_prev`` before unknown 0) solved on a guessed active set, and whether
    that is its solution: the minimizer with the guessed rows held at their bounds, checked
    by the KKT conditions (every other row kept to ``primal_tol``, every multiplier of the
    right sign to ``dual_tol``). True: ``x`` (n,) holds the QP's (unique) solution and
    ``lam`` (2n,) its multipliers. False (the guess is not the solution's active set, or it
    holds an unknown twice): solve the QP otherwise (``x``, ``lam`` are garbage).

    ``guess`` (2n,): multipliers in DAQP's order and signs (the n input bounds, then the n
    rate rows; positive at an upper bound, negative at a lower one, zero: not held), e.g.
    the last QP's. Each held row fixes its unknown, to a bound or to its predecessor plus a
    rate bound (an unknown's predecessor comes before it), so ``x = T z + t`` with every row
    of ``T`` zero or a unit row: the reduced Hessian ``T'HT`` sums entries of H (Cholesky),
    and the multipliers follow from the stationarity ``Hx + f + A'lam = 0`` from the last
    unknown back (a rate row's multiplier enters its predecessor's equation)."""
    n = grad.shape[0]
    group = np.empty(n, dtype=np.int64)
    t = np.empty(n)
    k = 0
    for a in range(n):
        bnd = guess[a]
        rate = guess[n + a]
        pred = predecessor[a]
        if bnd != 0.0 and rate != 0.0:
            return False
        if bnd != 0.0:
            group[a] = -1
            t[a] = beta_max if bnd > 0.0 else -beta_max
        elif rate != 0.0:
            if pred < 0:
                group[a] = -1
                t[a] = dbeta_max + u_prev if rate > 0.0 else u_prev - dbeta_max
            else:
                group[a] = group[pred]
                t[a] = t[pred] + (dbeta_max if rate > 0.0 else -dbeta_max)
        else:
            group[a] = k
            t[a] = 0.0
            k += 1
    # the reduced problem (T'HT) z = -T'(H t + f)
    red = np.zeros((k, k))
    rhs = np.zeros(k)
    for a in range(n):
        ga = group[a]
        if ga < 0:
            continue
        acc = grad[a]
        for b in range(n):
            acc += hess[a, b] * t[b]
            gb = group[b]
            if gb >= 0:
                red[ga, gb] += hess[a, b]
        rhs[ga] -= acc
    for i in range(k):  # Cholesky, in place (lower triangle)
        d = red[i, i]
        for j in range(i):
            d -= red[i, j] * red[i, j]
        if not d > 0.0:
            return False
        d = math.sqrt(d)
        red[i, i] = d
        for r in range(i + 1, k):
            v = red[r, i]
            for j in range(i):
                v -= red[r, j] * red[i, j]
            red[r, i] = v / d
    for i in range(k):
        v = rhs[i]
        for j in range(i):
            v -= red[i, j] * rhs[j]
        rhs[i] = v / red[i, i]
    for i in range(k - 1, -1, -1):
        v = rhs[i]
        for j in range(i + 1, k):
            v -= red[j, i] * rhs[j]
        rhs[i] = v / red[i, i]
    for a in range(n):
        x[a] = t[a] if group[a] < 0 else rhs[group[a]] + t[a]
    # every other row kept (the held ones are at their bounds by construction)
    for a in range(n):
        pred = predecessor[a]
        before = u_prev if pred < 0 else x[pred]
        if not math.isfinite(x[a]):
            return False
        # written as `not (... <= ...)` so that a NaN (in u_prev) refuses the guess
        if guess[a] == 0.0 and not abs(x[a]) <= beta_max + primal_tol:
            return False
        if guess[n + a] == 0.0 and not abs(x[a] - before) <= dbeta_max + primal_tol:
            return False
    # the multipliers, from the last unknown back (a row's children come after it)
    for i in range(2 * n):
        lam[i] = 0.0
    children = np.zeros(n)
    for a in range(n - 1, -1, -1):
        g = grad[a]
        for b in range(n):
            g += hess[a, b] * x[b]
        value = children[a] - g
        if guess[a] != 0.0:
            if not (value if guess[a] > 0.0 else -value) >= -dual_tol:  # NaN: refused
                return False
            lam[a] = value
        elif guess[n + a] != 0.0:
            if not (value if guess[n + a] > 0.0 else -value) >= -dual_tol:
                return False
            lam[n + a] = value
            if predecessor[a] >= 0:
                children[predecessor[a]] += value
    return True
