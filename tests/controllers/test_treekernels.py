"""The scenario tree's compiled kernels (rmpc_cli/controllers/treekernels.py) against the numpy
code they replaced, kept here as the reference: to 1e-12 relative (max norm) on random states,
windows, plans and trees of 1, 3 and 9 scenarios, with heading rows and without, a slip bias and
a speed ratio; the assembly bit for bit; and a closed loop of the SQP with the numpy reference
patched in everywhere, lane bounds on and off, giving the same moves.
"""

from __future__ import annotations

import zlib
from typing import Any

import numpy as np
import pytest

from rmpc_cli.controllers import treekernels
from rmpc_cli.controllers.condensed import Horizon
from rmpc_cli.controllers.treenmpc import MultiStageNMPC, TreeSQP
from rmpc_cli.controllers.treeqp import TreeQP
from rmpc_cli.controllers.treeresiduals import TreeResiduals
from rmpc_cli.loop.factories import build_controller
from rmpc_cli.model.plant import FloatArray
from rmpc_cli.references.base import Window
from tests.controllers.test_kernels import random_window
from tests.controllers.test_multistage import closed_loop, resolved_spec

TREES: dict[int, dict[str, Any]] = {
    1: {"lr_scale": [1.1], "slip_offset": [0.01]},
    3: {"lr_scale": [0.8, 1.0, 1.2]},
    9: {"lr_scale": [0.8, 1.0, 1.2], "speed_scale": [0.9, 1.0, 1.1]},
}
REL = 1e-12


def close(mine: FloatArray, ref: FloatArray) -> bool:
    """Equal to ``REL`` relative, in the max norm."""
    return float(np.max(np.abs(mine - ref))) <= REL * max(float(np.max(np.abs(ref))), 1e-300)


# ------------------------------------------------------------ the numpy references

def numpy_maps(res: TreeResiduals, moves: FloatArray) -> FloatArray:
    """``TreeResiduals.maps_at`` as it was in numpy (main c3f5dd7)."""
    hz = Horizon(res.p, res.m)
    lower, strict, blocking = hz.lower, hz.strict, hz.blocking
    u = moves[:, res.blocked]
    w = np.where(res.identity[:, None], u, np.arctan(res.kappa * np.tan(u)))
    w += res.offset
    if res.slip_bias:
        w += res.slip_bias
    rise, ch, sh, e = res._path(w)
    cw = np.cos(w)
    cu, su = np.cos(u), np.sin(u)
    slope = res.kappa / (cu * cu + (res.kappa * su) ** 2)
    gp = np.where(res.identity[:, None], 1.0, slope)
    rot = np.column_stack([res.cs, res.sn])
    c = np.matmul(rot, np.stack([ch, sh], axis=1))
    c *= lower
    a = res.tv * gp
    k = np.matmul(strict, (a * (res.kr * cw))[:, :, None] * blocking)
    k += a[:, :, None] * blocking
    jac = np.matmul(c, k)
    rows = 2 * res.p if res.head_scale > 0 else res.p
    out = np.empty((res.tree.S, rows, res.m + 1))
    lat = out[:, :res.p]
    lat[:, :, 1:] = jac
    lat[:, :, 0] = e - np.einsum("skj,sj->sk", jac, moves)
    lat *= res.lat_scale
    if res.head_scale > 0:
        jh = np.matmul(lower, (res.kr * cw * gp)[:, :, None] * blocking)
        head = out[:, res.p:]
        head[:, :, 1:] = jh
        head[:, :, 0] = rise + (res.psi0 - res.target) - np.einsum("skj,sj->sk", jh, moves)
        head *= res.head_scale
    return out


def numpy_blocks(tq: TreeQP, maps: FloatArray, u_prev: float,
                 ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``TreeQP.stacked_blocks`` as it was in numpy."""
    gram = np.matmul(maps.transpose(0, 2, 1), maps)
    hess = gram[:, 1:, 1:] + tq.qp._hess2
    grad = gram[:, 0, 1:].copy()
    grad[:, 0] -= tq.qp._rate2x2 * u_prev
    const = 0.5 * gram[:, 0, 0] + tq._rate0 * u_prev**2
    return hess, grad, const


def numpy_unbounded(tq: TreeQP, hess_s: FloatArray, grad_s: FloatArray,
                    ) -> tuple[FloatArray | None, FloatArray | None]:
    """``TreeQP.unbounded`` as it was in numpy (batched LAPACK solves)."""
    tree = tq.tree
    r, w = tree.r, tree.weights
    hw = hess_s * w[:, None, None]
    gw = grad_s * w[:, None]
    a = hw[:, :r, :r].sum(axis=0)
    g = gw[:, :r].sum(axis=0)
    if r < tree.m:
        b = hw[:, :r, r:]
        c = hw[:, r:, r:]
        rhs = np.concatenate([b.transpose(0, 2, 1), gw[:, r:, None]], axis=2)
        try:
            sol = np.linalg.solve(c, rhs)
        except np.linalg.LinAlgError:
            return None, None
        a = a - np.einsum("sij,sjk->ik", b, sol[:, :, :r])
        g = g - np.einsum("sij,sj->i", b, sol[:, :, r])
    try:
        shared = np.linalg.solve(a, -g)
    except np.linalg.LinAlgError:
        return None, None
    x = np.empty(tree.n)
    x[:r] = shared
    if r < tree.m:
        x[r:] = (-(np.einsum("sij,j->si", sol[:, :, :r], shared) + sol[:, :, r])).ravel()
    return x, a


def numpy_keeps(tq: TreeQP, x: FloatArray, u_prev: float) -> bool:
    """``TreeQP.keeps_bounds`` as it was in numpy."""
    st = tq.qp.structure
    rate = tq.tree.rate_rows @ x
    rate[0] -= u_prev
    return bool(np.all(np.isfinite(x)) and float(np.max(np.abs(x))) <= st.beta_max
                and float(np.max(np.abs(rate))) <= st.dbeta_max)


def numpy_assemble(tq: TreeQP, hess: FloatArray, grad: FloatArray,
                   ) -> tuple[FloatArray, FloatArray]:
    """``TreeQP.assemble`` as it was (``ScenarioTree.assemble``'s bincount)."""
    w = tq.tree.weights
    if tq.tree.S == 1 and w[0] == 1.0:
        return tq.tree.assemble(hess, grad)
    return tq.tree.assemble(hess * w[:, None, None], grad * w[:, None])


def numpy_slope(tq: TreeQP, x: FloatArray, new: FloatArray, hess: FloatArray,
                grad: FloatArray) -> float:
    """The mean objective's first-order change, as ``TreeSQP._slope`` had it in numpy."""
    u, u_new = tq.tree.moves(x), tq.tree.moves(new)
    gu = np.einsum("sij,sj->si", hess, u) + grad
    return float(tq.tree.weights @ np.einsum("si,si->s", gu, u_new - u))


# ------------------------------------------------------------ random cases

def tree_sqp(count: int, heading: float, lane: bool = False, robust_horizon: int = 1,
             ) -> TreeSQP:
    """The tree SQP of an nmpc controller over the tree of ``count`` scenarios."""
    block: dict[str, Any] = {"model": "nmpc", "weights": {"heading": heading},
                             "robust": {**TREES[count], "robust_horizon": robust_horizon}}
    if lane:
        block["lane"] = {"enabled": True}
    resolved = resolved_spec(block, {"shape": "double_lane_change"}, 1.0)
    ctrl = build_controller(resolved.spec)
    assert isinstance(ctrl, MultiStageNMPC)
    method = ctrl.tree_method
    assert isinstance(method, TreeSQP)
    return method


def random_step(rng: np.random.Generator, method: TreeSQP) -> tuple[FloatArray, Window, float]:
    """Prepare ``method``'s residuals for a random step (measured state, curved window, last
    input, slip and heading biases, speed ratio); the measured state, window and last
    input."""
    measured = np.array([rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(-7, 7)])
    window = random_window(rng, method.res.p, measured)
    u_prev = float(rng.uniform(-0.3, 0.3))
    method.res.prepare(measured, window, u_prev, float(rng.uniform(-0.05, 0.05)),
                       float(rng.uniform(-0.05, 0.05)), float(rng.uniform(0.8, 1.2)))
    return measured, window, u_prev


CASES = [(count, heading) for count in TREES for heading in (0.0, 0.7)]


@pytest.mark.parametrize(("count", "heading"), CASES)
def test_tree_maps_equals_numpy(count: int, heading: float) -> None:
    """Every scenario's scaled error maps (the rollout, Jacobians, condensing), heading rows
    when weighted."""
    rng = np.random.default_rng(zlib.crc32(f"maps {count} {heading}".encode()))
    method = tree_sqp(count, heading)
    res = method.res
    assert (res.head_scale > 0) == (heading > 0)
    for _ in range(20):
        random_step(rng, method)
        moves = rng.uniform(-0.4, 0.4, (res.tree.S, res.m))
        mine, ref = res.maps_at(moves), numpy_maps(res, moves)
        assert mine.shape == ref.shape == (count, (2 if heading else 1) * res.p, res.m + 1)
        assert close(mine, ref)


@pytest.mark.parametrize(("count", "heading"), CASES)
def test_tree_point_blocks_and_costs_equal_numpy(count: int, heading: float) -> None:
    """The SQP's one call at an iterate: maps, blocks H_s, f_s, k_s (also from arbitrary
    maps) and the costs J_s, which equal the true NLP costs (the maps are exact at their own
    point)."""
    rng = np.random.default_rng(zlib.crc32(f"point {count} {heading}".encode()))
    method = tree_sqp(count, heading)
    res, tq = method.res, method.qp
    for _ in range(20):
        _, _, u_prev = random_step(rng, method)
        x = rng.uniform(-0.4, 0.4, tq.tree.n)
        maps, hess, grad, const, values = res.point(x, tq.qp._hess2, tq.qp._rate2x2,
                                                    tq._rate0)
        ref_maps = numpy_maps(res, tq.tree.moves(x))
        ref_blocks = numpy_blocks(tq, ref_maps, u_prev)
        assert close(maps, ref_maps)
        for mine, ref in zip((hess, grad, const), ref_blocks, strict=True):
            assert close(mine, ref)
        assert close(values, tq.worst.costs(x, *ref_blocks))
        assert close(values, res.costs(x))  # the true costs (forward simulation)
        arbitrary = rng.normal(0.0, 3.0, ref_maps.shape)
        for mine, ref in zip(tq.stacked_blocks(arbitrary, u_prev),
                             numpy_blocks(tq, arbitrary, u_prev), strict=True):
            assert close(mine, ref)


def random_blocks(rng: np.random.Generator, S: int, m: int) -> tuple[FloatArray, FloatArray]:
    """Random positive definite H_s (S, m, m), ill-conditioned up to 1e4, and f_s (S, m)."""
    q = np.linalg.qr(rng.normal(size=(S, m, m)))[0]
    eig = 10.0 ** rng.uniform(-2.0, 2.0, (S, m))
    hess = np.einsum("sij,sj,skj->sik", q, eig, q)
    return hess, rng.normal(0.0, 1.0, (S, m))


@pytest.mark.parametrize("count", list(TREES))
@pytest.mark.parametrize("r", [1, 2, 5])
def test_unbounded_keeps_bounds_assemble_and_slope_equal_numpy(count: int, r: int) -> None:
    """The bound-free minimum and its Schur complement (robust horizons 1, 2 and m = 5),
    the bound check (near and across the bounds, NaN), the assembly (bit for bit) and the
    line search's slope, on random blocks and unequal weights."""
    rng = np.random.default_rng(zlib.crc32(f"qp {count} {r}".encode()))
    method = tree_sqp(count, 0.0, robust_horizon=r)
    tq = method.qp
    tree = tq.tree
    tree.weights = rng.uniform(0.1, 1.0, tree.S)
    tree.weights /= tree.weights.sum()
    tq._scaled = True
    st = tq.qp.structure
    for _ in range(20):
        hess, grad = random_blocks(rng, tree.S, tree.m)
        x, schur = tq.unbounded(hess, grad)
        ref_x, ref_schur = numpy_unbounded(tq, hess, grad)
        assert x is not None
        assert schur is not None
        assert ref_x is not None
        assert ref_schur is not None
        assert close(x, ref_x)
        assert close(schur, ref_schur)
        h, f = tq.assemble(hess, grad)
        ref_h, ref_f = numpy_assemble(tq, hess, grad)
        assert h.tobytes() == ref_h.tobytes()
        assert f.tobytes() == ref_f.tobytes()
        new = rng.uniform(-0.3, 0.3, tree.n)
        assert abs(method._mean_slope(ref_x, new, tree.index, hess, grad, tree.weights)
                   - numpy_slope(tq, ref_x, new, hess, grad)) <= REL * float(
            np.sum(np.abs(hess)) + np.sum(np.abs(grad)))
        u_prev = float(rng.uniform(-0.1, 0.1))
        for scale in (0.5, 0.99, 1.0, 1.01, 3.0):
            point = u_prev + rng.uniform(-1.0, 1.0, tree.n) * st.dbeta_max * scale
            assert (tq.keeps_bounds(point, u_prev) is not None) == numpy_keeps(tq, point, u_prev)
        point[tree.n // 2] = np.nan
        assert tq.keeps_bounds(point, u_prev) is None
        assert not numpy_keeps(tq, point, u_prev)
    # a singular block: both say so
    hess, grad = random_blocks(rng, tree.S, tree.m)
    hess[0] = 0.0
    if r < tree.m:
        assert tq.unbounded(hess, grad) == (None, None)
        assert numpy_unbounded(tq, hess, grad) == (None, None)


def test_the_one_nominal_block_is_copied_by_the_assembly() -> None:
    """One scenario of weight 1: the assembly copies its block (the nominal bits)."""
    rng = np.random.default_rng(5)
    tq = tree_sqp(1, 0.0).qp
    assert not tq._scaled
    hess, grad = random_blocks(rng, 1, tq.tree.m)
    h, f = tq.assemble(hess, grad)
    assert h.tobytes() == hess[0].tobytes()
    assert f.tobytes() == grad[0].tobytes()


class NumpyPoint:
    """``TreeResiduals.point`` from the numpy references."""

    def __init__(self, res: TreeResiduals, tq: TreeQP) -> None:
        self.res, self.tq = res, tq

    def __call__(self, x: FloatArray, *_: Any) -> tuple[FloatArray, ...]:
        maps = numpy_maps(self.res, self.tq.tree.moves(x))
        blocks = numpy_blocks(self.tq, maps, self.res.u_prev)
        return (maps, *blocks, self.tq.worst.costs(x, *blocks))


@pytest.mark.parametrize("lane", [False, True])
def test_the_sqp_on_the_kernels_equals_the_sqp_on_numpy(lane: bool,
                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    """A closed loop of the 9-scenario SQP (DLC, noise, plant l_r x 1.2, soft lane bounds
    on and off) on the kernels, and again as it was before them (every kernel replaced by
    its numpy reference, every QP solved by DAQP from a cold start): the same moves to 1e-9
    rad."""
    block: dict[str, Any] = {"model": "nmpc", "robust": TREES[9]}
    if lane:
        block["lane"] = {"enabled": True}
    noise = {"output_noise_std": 0.05, "seed": 2}
    plant = {"lr_scale": 1.2}
    fast = closed_loop(block, {"shape": "double_lane_change"}, 3.0, disturbance=noise,
                       plant=plant)
    original_init = TreeSQP.__init__

    def numpy_init(self: TreeSQP, *args: Any, **kwargs: Any) -> None:
        original_init(self, *args, **kwargs)
        tq = self.qp
        self.res.point = NumpyPoint(self.res, tq)  # type: ignore[method-assign]
        tq.unbounded = lambda h, g: numpy_unbounded(tq, h, g)  # type: ignore[method-assign]
        tq.keeps_bounds = lambda x, u: (  # type: ignore[method-assign]
            x if x is not None and numpy_keeps(tq, x, u) else None)
        tq.assemble = lambda h, g: numpy_assemble(tq, h, g)  # type: ignore[method-assign]
        tq.stacked_blocks = lambda maps, u: numpy_blocks(tq, maps, u)  # type: ignore
        self._mean_slope = lambda x, new, _i, h, g, _w: numpy_slope(tq, x, new, h, g)
        cold = tq.solve_mean  # and DAQP cold on every QP, as before the warm starts
        tq.solve_mean = lambda h, g, u, warm=None: cold(h, g, u)  # type: ignore

    monkeypatch.setattr(TreeSQP, "__init__", numpy_init)
    slow = closed_loop(block, {"shape": "double_lane_change"}, 3.0, disturbance=noise,
                       plant=plant)
    assert fast.info["run_status"] == slow.info["run_status"] == "ok"
    gap = float(np.max(np.abs(fast.column("delta") - slow.column("delta"))))
    assert gap <= 1e-9
    assert float(np.max(np.abs(fast.column("delta")))) > 0.05  # it steers
    if lane:
        assert np.nanmax(fast.column("slack_max")) >= 0.0


def test_the_kernels_are_compiled_once() -> None:
    """Each kernel has one compiled signature after the runs above (no recompilation for
    another layout of the same arrays)."""
    tree_sqp(9, 0.7)  # at least one tree built in this process
    for name in ("tree_maps", "tree_point", "tree_blocks", "tree_unbounded", "keeps_bounds",
                 "tree_assemble", "mean_slope"):
        kernel = getattr(treekernels, name)
        assert len(kernel.signatures) <= 1, (name, kernel.signatures)


@pytest.mark.parametrize("count", list(TREES))
@pytest.mark.parametrize("r", [1, 2])
def test_the_active_set_guess_is_the_qp_solution_only_when_it_is(count: int, r: int) -> None:
    """The mean QP on a guessed active set (the SQP's later QPs): with DAQP's own active
    set of a random tree QP (input and rate bounds active, assembled from random blocks)
    it is accepted, and gives DAQP's solution (to 1e-9 rad, DAQP's tolerances) and
    multipliers (1e-6 relative), unless that set holds an unknown twice (its bound and its
    rate row: degenerate, refused, left to DAQP); with one active row dropped, or one
    inactive row added, it is refused (the KKT check fails) unless that row was weakly
    active."""
    rng = np.random.default_rng(zlib.crc32(f"active {count} {r}".encode()))
    tq = tree_sqp(count, 0.0, robust_horizon=r).qp
    tree = tq.tree
    n = tree.n
    st = tq.qp.structure
    accepted = refused = twice = 0
    for _ in range(30):
        hess, grad = random_blocks(rng, tree.S, tree.m)
        grad *= rng.uniform(0.5, 30.0)  # the bound-free minimum far outside the bounds
        h, f = tq.assemble(hess, grad)
        u_prev = float(rng.uniform(-st.beta_max, st.beta_max))
        tq._lam = None
        x_ref, _ = tq.solve_mean(h, f, u_prev)
        assert x_ref is not None
        lam_ref = tq._lam
        assert lam_ref is not None
        x = np.empty(n)
        lam = np.empty(2 * n)
        ok = treekernels.active_set_qp(h, f, tree.predecessor, lam_ref, u_prev, st.beta_max,
                                       st.dbeta_max, 1e-12, 1e-12, x, lam)
        if np.any((lam_ref[:n] != 0.0) & (lam_ref[n:] != 0.0)):
            assert not ok  # an unknown held twice (degenerate): left to DAQP
            twice += 1
            continue
        assert ok
        assert float(np.max(np.abs(x - x_ref))) <= 1e-9
        assert float(np.max(np.abs(lam - lam_ref))) <= 1e-6 * float(np.max(np.abs(lam_ref)))
        accepted += 1
        # the same through TreeQP (warm): one iteration, the same point
        x_warm, iters = tq.solve_mean(h, f, u_prev, warm=x_ref)
        assert iters == 1
        assert x_warm is not None
        assert float(np.max(np.abs(x_warm - x_ref))) <= 1e-9
        held = np.flatnonzero(lam_ref)
        free = np.flatnonzero(lam_ref == 0.0)
        assert len(held) > 0
        for wrong in (held[rng.integers(len(held))], -1 - free[rng.integers(len(free))]):
            guess = lam_ref.copy()
            if wrong >= 0:
                guess[wrong] = 0.0  # an active row released
            else:
                guess[-1 - wrong] = 1.0  # an inactive row held at its upper bound
            if treekernels.active_set_qp(h, f, tree.predecessor, guess, u_prev, st.beta_max,
                                         st.dbeta_max, 1e-12, 1e-12, x, lam):
                # accepted only if it is the same solution (a weakly active row)
                assert float(np.max(np.abs(x - x_ref))) <= 1e-9
            else:
                refused += 1
    assert accepted + twice == 30
    assert accepted >= 20
    assert refused >= 1.5 * accepted


@pytest.mark.parametrize("count", [3, 9])
def test_a_held_row_is_accepted_exactly_when_its_multiplier_has_its_sign(count: int) -> None:
    """One row held (an input bound or a rate row, either side), the others not checked
    (``primal_tol`` infinite): the guess is accepted exactly when the held row's multiplier,
    from the KKT system solved here in numpy (``[[H, a], [a', 0]]``), has the sign of its
    side (positive at an upper bound), and then gives that system's point."""
    rng = np.random.default_rng(zlib.crc32(f"sign {count}".encode()))
    tq = tree_sqp(count, 0.0).qp
    tree = tq.tree
    n = tree.n
    beta, dbeta = 0.3, 0.05
    seen = set()
    for _ in range(40):
        hess, grad = random_blocks(rng, tree.S, tree.m)
        h, f = tq.assemble(hess, grad)
        u_prev = float(rng.uniform(-0.1, 0.1))
        row = int(rng.integers(2 * n))
        side = 1.0 if rng.random() < 0.5 else -1.0
        a = row % n
        vec = np.zeros(n)
        vec[a] = 1.0
        if row < n:
            value = side * beta
        else:
            pred = tree.predecessor[a]
            if pred >= 0:
                vec[pred] = -1.0
            value = side * dbeta + (u_prev if pred < 0 else 0.0)
        kkt = np.block([[h, vec[:, None]], [vec[None, :], np.zeros((1, 1))]])
        sol = np.linalg.solve(kkt, np.concatenate([-f, [value]]))
        x_ref, lam_ref = sol[:n], sol[n]
        guess = np.zeros(2 * n)
        guess[row] = side
        x = np.empty(n)
        lam = np.empty(2 * n)
        ok = treekernels.active_set_qp(h, f, tree.predecessor, guess, u_prev, beta, dbeta,
                                       np.inf, 0.0, x, lam)
        assert ok == (side * lam_ref >= 0.0)
        seen.add((row < n, ok))
        if ok:
            assert float(np.max(np.abs(x - x_ref))) <= 1e-9
            assert abs(lam[row] - lam_ref) <= 1e-9 * max(1.0, abs(lam_ref))
    assert seen == {(True, True), (True, False), (False, True), (False, False)}


@pytest.mark.parametrize("lane", [False, True])
def test_a_reused_sqp_repeats_its_run_bit_for_bit(lane: bool) -> None:
    """The dense QP keeps the last solve's multipliers as the next guess: a controller run
    twice, and a fresh one, give the same applied moves bit for bit (a step's first QP
    forgets them)."""
    from rmpc_cli.loop.simulate import simulate

    block: dict[str, Any] = {"model": "nmpc", "robust": TREES[9]}
    if lane:
        block["lane"] = {"enabled": True}
    resolved = resolved_spec(block, {"shape": "double_lane_change"}, 2.0,
                             disturbance={"output_noise_std": 0.05, "seed": 4},
                             plant={"lr_scale": 1.2})
    ctrl = build_controller(resolved.spec)
    first = simulate(resolved.spec, resolved.reference, controller=ctrl)
    method = ctrl.tree_method  # type: ignore[attr-defined]
    assert method.qp._lam is not None  # something was kept
    again = simulate(resolved.spec, resolved.reference, controller=ctrl)
    fresh = simulate(resolved.spec, resolved.reference)
    assert again.data["delta"].tobytes() == first.data["delta"].tobytes()
    assert fresh.data["delta"].tobytes() == first.data["delta"].tobytes()


NUMBA_PROBE = """
import json, sys
from pathlib import Path
from rmpc_cli.config.loading import validate_data
from rmpc_cli.execution.experiment import resolve
from rmpc_cli.loop.simulate import simulate
seen = []
for robust in (None, {}, {"lr_scale": [0.8, 1.2]}):
    for model in ("position", "nmpc"):
        data = {"name": "probe", "controller": {"model": model},
                "reference": {"shape": "double_lane_change"}, "simulation": {"duration": 0.2}}
        if robust is not None:
            data["controller"]["robust"] = robust
        resolved = resolve(validate_data(data), Path())
        simulate(resolved.spec, resolved.reference)
        seen.append("numba" in sys.modules)
print(json.dumps(seen))
"""


@pytest.mark.integration
def test_numba_is_imported_only_where_a_tree_runs() -> None:
    """A fresh process: validating and running nominal controllers, and ``robust: {}`` (the
    nominal controller), leave numba unimported (about 0.2 s); a tree of two scenarios
    imports it."""
    import json
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", NUMBA_PROBE], capture_output=True, text=True,
                         check=True)
    assert json.loads(out.stdout) == [False, False, False, False, True, True]


def test_a_nan_refuses_the_active_set_guess_and_the_bound_check() -> None:
    """A NaN in the gradient or in ``u_prev`` fails the KKT check (comparisons written so
    that NaN refuses) instead of passing a held point as the solution."""
    pred = np.array([-1, 0], dtype=np.intp)
    held = np.array([1.0, 1.0, 0.0, 0.0])  # both unknowns at their upper bound
    x = np.empty(2)
    lam = np.empty(4)
    args = (0.2, 0.5, 1e-12, 1e-12, x, lam)  # beta_max, dbeta_max, tolerances
    good = np.array([-5.0, -5.0])
    assert treekernels.active_set_qp(np.eye(2), good, pred, held, 0.1, *args)
    assert np.array_equal(x, [0.2, 0.2])
    assert not treekernels.active_set_qp(np.eye(2), np.array([np.nan, -5.0]), pred, held,
                                         0.1, *args)
    free = np.zeros(4)
    assert not treekernels.active_set_qp(np.eye(2), np.array([-0.1, -0.1]), pred, free,
                                         float("nan"), *args)
    point = np.array([0.1, 0.1])
    assert treekernels.keeps_bounds(point, pred, 0.1, 0.2, 0.5)
    assert not treekernels.keeps_bounds(point, pred, float("nan"), 0.2, 0.5)
