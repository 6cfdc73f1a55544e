"""The compiled soft lane solve (rmpc_cli/controllers/lanekernel.py, docs/lane.md section 3).

The dense dual active-set QP against DAQP and against CVXPY + Clarabel on random small QPs
(feasible, degenerate, bounds active at both sides, open sides), its failure reports; the
compiled soft solve against :meth:`SoftLane.lifted` and DAQP's rounds (the code it
replaces, kept as its fallback) on random and recorded windows; that binding steps take the
compiled path and fall back when it fails; that numba is imported only where lane bounds
run, and a fresh process loads the compiled code from numba's cache.
"""

from __future__ import annotations

import copy
import json
import pickle
import subprocess
import sys
from pathlib import Path
from typing import Any

import daqp
import numpy as np
import pytest

from rmpc_cli.controllers import lanekernel
from rmpc_cli.controllers.base import STATUS_OK, HorizonController
from rmpc_cli.controllers.condensed import CondensedQP
from rmpc_cli.controllers.lane import (
    LaneWeights,
    SoftLane,
    excess,
    lane_bound,
    lateral_errors,
    load_kernel,
    penalty,
    penalty_at,
)
from rmpc_cli.execution.experiment import resolve
from rmpc_cli.loop.factories import build_controller
from rmpc_cli.model.plant import FloatArray
from tests.controllers.test_lane import NARROW, REVISED, random_qp, unconstrained
from tests.helpers import make_spec

REPO = Path(__file__).resolve().parents[2]
TOL = 1e-9


def solve(h: FloatArray, f: FloatArray, a: FloatArray, lo: FloatArray, up: FloatArray,
          max_iter: int = 1000) -> tuple[int, int, FloatArray, FloatArray]:
    """:func:`lanekernel.dense_qp` on rows ``a`` (k, n): status, iterations, x, lam."""
    x = np.empty(len(f))
    lam = np.empty(len(lo))
    status, iters = lanekernel.dense_qp(h, f, np.ascontiguousarray(a.T), lo, up, max_iter, x,
                                        lam)
    return status, iters, x, lam


def clarabel(h: FloatArray, f: FloatArray, a: FloatArray, lo: FloatArray,
             up: FloatArray) -> tuple[str, Any]:
    """The same QP by CVXPY + Clarabel at tight tolerances."""
    import cvxpy as cp

    x = cp.Variable(len(f))
    rows = a @ x
    cons = [rows[i] >= lo[i] for i in range(len(lo)) if np.isfinite(lo[i])]
    cons += [rows[i] <= up[i] for i in range(len(up)) if np.isfinite(up[i])]
    problem = cp.Problem(cp.Minimize(0.5 * cp.quad_form(x, cp.psd_wrap(h)) + f @ x), cons)
    problem.solve(solver="CLARABEL", tol_gap_abs=1e-13, tol_gap_rel=1e-13, tol_feas=1e-13,
                  max_iter=400)
    return problem.status, x.value


def random_dense(rng: np.random.Generator, kind: str) -> tuple[FloatArray, ...]:
    """A random QP of one kind: ``feasible`` (general rows), ``repeated`` (rows repeated,
    some scaled), ``both`` (box rows tight enough that both sides become active),
    ``open`` (a share of the sides infinite)."""
    n = int(rng.integers(2, 8))
    k = int(rng.integers(3, 30))
    root = rng.normal(size=(n + 2, n))
    h = root.T @ root + 0.05 * np.eye(n)
    f = rng.normal(size=n) * 3.0
    a = rng.normal(size=(k, n))
    lo = -rng.uniform(0.0, 1.5, k)
    up = rng.uniform(0.0, 1.5, k)
    if kind == "repeated":
        # the last half repeats rows of the first, some scaled by 2 with their bounds: the
        # same constraints twice (the multipliers are then not unique)
        copies = rng.integers(0, k - k // 2, size=k // 2)
        factor = rng.choice([1.0, 2.0], size=len(copies))
        a[k - len(copies):] = a[copies] * factor[:, None]
        lo[k - len(copies):] = lo[copies] * factor
        up[k - len(copies):] = up[copies] * factor
    elif kind == "both":
        a = np.vstack([np.eye(n), -np.eye(n), a[: k // 3]])
        lo = np.concatenate([-rng.uniform(0.05, 0.3, 2 * n), -rng.uniform(0.5, 2, k // 3)])
        up = -lo
        f = rng.normal(size=n) * 20.0  # the minimum far outside the box: sides of both signs
    elif kind == "open":
        lo[rng.random(k) < 0.4] = -np.inf
        up[rng.random(k) < 0.4] = np.inf
    return h, f, a, lo, up


@pytest.mark.parametrize("kind", ["feasible", "repeated", "both", "open"])
def test_dense_qp_equals_daqp_and_clarabel_on_random_qps(kind: str) -> None:
    """To 1e-9 in x against DAQP (and its multipliers to 1e-7 where they are unique), and
    to 1e-9 against Clarabel at tight tolerances; the solutions are constrained (several
    active rows, both sides of a row among them), so the test can fail."""
    rng = np.random.default_rng({"feasible": 1, "repeated": 2, "both": 3, "open": 4}[kind])
    solved = lower_active = upper_active = 0
    for _ in range(60):
        h, f, a, lo, up = random_dense(rng, kind)
        status, _, x, lam = solve(h, f, a, lo, up)
        ref, _, flag, info = daqp.solve(h, f, a, up, lo, np.zeros(len(lo), dtype=np.int32))
        if flag not in (1, 2):
            assert status == lanekernel.QP_INFEASIBLE, (flag, status)
            continue
        assert status == lanekernel.QP_OPTIMAL
        assert np.max(np.abs(x - ref)) <= TOL
        rows = a @ x
        assert np.all(rows >= lo - 1e-10)
        assert np.all(rows <= up + 1e-10)
        if kind != "repeated":
            assert np.max(np.abs(lam - info["lam"])) <= 1e-7
        # KKT: H x + f + A' lam = 0 (DAQP's sign: lam > 0 at an upper side)
        assert np.max(np.abs(h @ x + f + a.T @ lam)) <= 1e-8
        assert np.all(lam[lam > 0] * (up[lam > 0] - rows[lam > 0]) <= 1e-9)
        assert np.all(lam[lam < 0] * (rows[lam < 0] - lo[lam < 0]) <= 1e-9)
        cvx_status, cvx = clarabel(h, f, a, lo, up)
        assert cvx_status == "optimal"
        assert np.max(np.abs(x - cvx)) <= TOL
        solved += 1
        lower_active += int(np.sum(lam < 0))
        upper_active += int(np.sum(lam > 0))
    assert solved >= 40
    assert lower_active >= 40
    assert upper_active >= 40


def test_dense_qp_refuses_rows_whose_sides_cross() -> None:
    """A row with ``lo > up`` (a lane bound below zero) or a NaN side is infeasible: the
    search would otherwise add it on one side and never look at the other."""
    h = np.eye(2)
    f = np.array([-1.0, 0.5])
    a = np.array([[1.0, 0.0], [0.0, 1.0]])
    crossed = solve(h, f, a, np.array([1.0, -1.0]), np.array([-1.0, 1.0]))
    assert crossed[0] == lanekernel.QP_INFEASIBLE
    assert solve(h, f, a, np.array([np.nan, -1.0]), np.array([1.0, 1.0]))[0] == \
        lanekernel.QP_INFEASIBLE
    equal = solve(h, f, a, np.array([0.3, -1.0]), np.array([0.3, 1.0]))  # lo == up: kept
    assert equal[0] == lanekernel.QP_OPTIMAL
    assert equal[2][0] == pytest.approx(0.3, abs=1e-12)


def test_dense_qp_reports_its_failures() -> None:
    """Infeasible rows, a singular H and the iteration cap are reported, not solved."""
    h = np.eye(2)
    f = np.array([1.0, -1.0])
    a = np.array([[1.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    lo = np.array([1.0, -np.inf, -1.0])
    up = np.array([np.inf, 0.0, 1.0])  # x0 >= 1 and x0 <= 0
    assert solve(h, f, a, lo, up)[0] == lanekernel.QP_INFEASIBLE
    singular = np.array([[1.0, 1.0], [1.0, 1.0]])
    assert solve(singular, f, a[2:], lo[2:], up[2:])[0] == lanekernel.QP_NOT_CONVEX
    assert solve(np.full((2, 2), np.nan), f, a[2:], lo[2:], up[2:])[0] == \
        lanekernel.QP_NOT_CONVEX
    box = np.vstack([np.eye(2), np.ones((1, 2))])
    tight = np.array([0.1, 0.1, 0.15])
    full = solve(h, np.array([-5.0, -1.0]), box, -tight, tight)
    assert full[0] == lanekernel.QP_OPTIMAL
    assert full[1] >= 2
    assert solve(h, np.array([-5.0, -1.0]), box, -tight, tight, max_iter=1)[0] == \
        lanekernel.QP_ITERATION_CAP


# ------------------------------------------------------------------ the soft solve

def three_ways(lane: SoftLane, first: FloatArray, iters: int, hess: FloatArray,
               grad: FloatArray, emap: FloatArray, bound: FloatArray,
               u_prev: float) -> tuple[Any, ...]:
    """The compiled solve, DAQP's rounds and the lifted QP of one window."""
    lane.compiled = True
    before = dict(lane.taken)
    compiled, _, slack = lane.solve(first, iters, hess, grad, emap, bound, u_prev)
    took = {k: lane.taken[k] - before[k] for k in before}
    lane.compiled = False
    rounds, _, slack_rounds = lane.solve(first, iters, hess, grad, emap, bound, u_prev)
    lane.compiled = True
    lifted, _ = lane.lifted(first, hess, grad, emap, bound, u_prev)
    return compiled, slack, rounds, slack_rounds, lifted, took


@pytest.mark.parametrize("p", [20, 40])
@pytest.mark.parametrize("scaled", [False, True])
def test_compiled_soft_solve_equals_lifted_and_daqp_rounds_on_random_windows(
        p: int, scaled: bool) -> None:
    """Random windows, feasible and infeasible (the bound a tenth: the slack is then
    positive), with per-row weights (a scenario tree's ``row_scale``) or not: the compiled
    solve equals DAQP's rounds and the lifted QP to 1e-9 rad, slack to 1e-9 m, and every
    binding window is solved by the compiled path."""
    rng = np.random.default_rng(p + 7 * scaled)
    beta_max, dbeta_max = 0.3, 0.08
    binding = infeasible = 0
    for trial in range(60):
        m = int(rng.integers(2, 7))
        hess, grad, emap, bound, u_prev = random_qp(rng, m, p, dbeta_max)
        if trial % 2:
            bound = bound * 0.1
        weights = LaneWeights(float(rng.uniform(0.0, 200.0)), float(rng.uniform(0.5, 50.0)))
        scale = rng.uniform(0.2, 3.0, p) if scaled else None
        lane = SoftLane(m, beta_max, dbeta_max, weights, row_scale=scale)
        first, iters = unconstrained(hess, grad, beta_max, dbeta_max, u_prev)
        if float(np.max(excess(emap, first, bound))) <= 1e-6:
            continue
        compiled, slack, rounds, slack_rounds, lifted, took = three_ways(
            lane, first, iters, hess, grad, emap, bound, u_prev)
        assert took == {"compiled": 1, "rounds": 0, "lifted": 0}
        assert compiled is not None
        assert rounds is not None
        assert lifted is not None
        assert np.max(np.abs(compiled - rounds)) <= TOL
        assert np.max(np.abs(compiled - lifted)) <= TOL
        assert abs(slack - slack_rounds) <= TOL
        assert slack == pytest.approx(max(float(np.max(excess(emap, compiled, bound))), 0.0),
                                      abs=1e-12)
        binding += 1
        infeasible += slack > 1e-6
    assert binding >= 40
    assert infeasible >= 15


def test_a_step_on_its_bound_is_left_to_numpys_check() -> None:
    """A step whose error sits on its bound (within the rounding the compiled check cannot
    rule out): numpy's check decides, as before the compiled code. With nothing else beyond
    its bound the bound-free solution comes back with numpy's slack; with another step
    clearly beyond, the compiled rounds start from numpy's pieces and solve it."""
    load_kernel()
    rng = np.random.default_rng(11)
    m, p = 4, 20
    hess, grad, emap, _, u_prev = random_qp(rng, m, p, 0.08)
    first, iters = unconstrained(hess, grad, 0.3, 0.08, u_prev)
    e = emap @ np.concatenate([[1.0], first])
    on_edge = np.abs(e) + 1.0
    on_edge[3] = abs(float(e[3]))  # |e_3| - b_3 is 0 (or a rounding from it)
    piece = np.zeros(p, dtype=np.int64)
    status = lanekernel.soft_solve(first, hess, grad, emap, on_edge, u_prev,
                                   np.eye(m) - np.eye(m, k=-1), 0.3, 0.08, np.ones((3, p)),
                                   1e-9, 500, True, piece, np.empty(m))[0]
    assert status == lanekernel.SOFT_UNDECIDED
    lane = SoftLane(m, 0.3, 0.08, LaneWeights(100.0, 10.0))
    moves, _, slack = lane.solve(first, iters, hess, grad, emap, on_edge, u_prev)
    assert moves is first
    assert slack == max(float(np.max(np.abs(emap @ np.concatenate([[1.0], first]))
                                     - on_edge)), 0.0)
    assert lane.taken == {"compiled": 0, "rounds": 0, "lifted": 0}
    beyond = on_edge.copy()
    beyond[7] = 0.5 * abs(float(e[7]))  # clearly violated
    compiled, slack, rounds, _, lifted, took = three_ways(lane, first, iters, hess, grad,
                                                          emap, beyond, u_prev)
    assert took == {"compiled": 1, "rounds": 0, "lifted": 0}
    assert np.max(np.abs(compiled - rounds)) <= TOL
    assert np.max(np.abs(compiled - lifted)) <= TOL
    assert slack > 0.0


def recorded_windows(model: str, p: int, steps: int = 60) -> tuple[SoftLane, list[Any]]:
    """The soft QPs of a closed loop in the 4 cm band (noise 0.05): each step's bound-free
    solution, condensed QP, lateral map, bound and last input."""
    spec = make_spec(controller={**REVISED, "horizon": p, "model": model,
                                 "lane": {"enabled": True}},
                     reference=NARROW, simulation={"duration": steps * 0.05},
                     disturbance={"output_noise_std": 0.05, "seed": 5})
    resolved = resolve(spec, Path())
    ctrl = build_controller(resolved.spec)
    assert isinstance(ctrl, HorizonController)
    assert isinstance(ctrl.solver, CondensedQP)
    solver = ctrl.solver
    assert solver.lane is not None
    lane = solver.lane
    ref = resolved.reference
    ctrl.set_lane(lane_bound(ref, 1.8, 0.0))
    assert ctrl.lane is not None
    tracker = ref.tracker(10.0, stations=True)
    rng = np.random.default_rng(p)
    state = np.array([0.0, 0.02, 0.0])
    ctrl.reset(state, 0.0)
    windows = []
    for k in range(steps):
        measured = state + np.array([0.0, rng.normal(0.0, 0.05), 0.0])
        window = tracker.window(k * 0.05, measured, 0.05, p)
        lat, head = ctrl.error_maps(measured, window, solver)
        hess, grad = solver.finish(lat, head, ctrl.u_prev)
        first = solver.solve_matrices(hess, grad, ctrl.u_prev)
        assert first.u is not None
        windows.append((first.u, first.iterations, hess, grad,
                        lateral_errors(lat, solver.lat_scale), ctrl.lane(window), ctrl.u_prev))
        result = ctrl.step(measured, window)
        assert result.status == STATUS_OK
        ctrl.applied(result.beta)
        # a crude plant: the model's own prediction of the first step
        state = np.array([state[0] + 0.5, state[1] + 0.5 * np.sin(state[2] + result.beta),
                          state[2] + 0.5 / 1.6 * np.sin(result.beta)])
    return lane, windows


@pytest.mark.parametrize("model", ["baseline", "position", "velocity"])
@pytest.mark.parametrize("p", [20, 40])
def test_compiled_soft_solve_equals_lifted_and_daqp_rounds_on_recorded_windows(
        model: str, p: int) -> None:
    """The windows of a closed loop in the 4 cm band: where the bound binds the compiled
    solve equals DAQP's rounds and the lifted QP to 1e-9 rad; where it does not, the
    bound-free solution itself comes back (the same array)."""
    lane, windows = recorded_windows(model, p)
    binding = 0
    for first, iters, hess, grad, emap, bound, u_prev in windows:
        over = float(np.max(excess(emap, first, bound)))
        compiled, slack, rounds, _, lifted, took = three_ways(lane, first, iters, hess, grad,
                                                              emap, bound, u_prev)
        if over <= 1e-9:
            assert compiled is first
            assert slack == max(over, 0.0)
            assert took == {"compiled": 0, "rounds": 0, "lifted": 0}
            continue
        assert took == {"compiled": 1, "rounds": 0, "lifted": 0}
        assert np.max(np.abs(compiled - rounds)) <= TOL
        assert np.max(np.abs(compiled - lifted)) <= TOL
        binding += 1
    assert binding >= 10


def test_a_failed_compiled_solve_falls_back_to_daqp_then_lifted(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """An iteration cap of 1 makes the compiled QP fail on a binding window: DAQP's rounds
    solve it instead (the same solution); with those failing too, the lifted QP does."""
    rng = np.random.default_rng(3)
    m, p = 5, 20
    while True:
        hess, grad, emap, bound, u_prev = random_qp(rng, m, p, 0.08)
        first, iters = unconstrained(hess, grad, 0.3, 0.08, u_prev)
        if float(np.max(excess(emap, first, bound))) > 1e-3:
            break
    lane = SoftLane(m, 0.3, 0.08, LaneWeights(100.0, 10.0))
    good, _, slack = lane.solve(first, iters, hess, grad, emap, bound, u_prev)
    assert lane.taken == {"compiled": 1, "rounds": 0, "lifted": 0}
    lane.max_iter = 1
    capped, _, capped_slack = lane.solve(first, iters, hess, grad, emap, bound, u_prev)
    assert lane.taken == {"compiled": 1, "rounds": 1, "lifted": 0}
    assert good is not None
    assert capped is not None
    assert np.max(np.abs(good - capped)) <= TOL
    assert abs(slack - capped_slack) <= TOL
    monkeypatch.setattr(lane, "_pieces", lambda *args: (None, 0))
    lifted, _, _ = lane.solve(first, iters, hess, grad, emap, bound, u_prev)
    assert lane.taken == {"compiled": 1, "rounds": 1, "lifted": 1}
    assert lifted is not None
    assert np.max(np.abs(good - lifted)) <= TOL


def test_a_binding_closed_loop_step_takes_the_compiled_path() -> None:
    """The car 1 m off the 4 cm band (the window no move can bring inside): the step is
    solved by the compiled rounds, with one compiled signature for every call, and the
    controller still deep-copies and pickles."""
    spec = make_spec(controller={**REVISED, "model": "position", "lane": {"enabled": True}},
                     reference=NARROW)
    resolved = resolve(spec, Path())
    ctrl = build_controller(resolved.spec)
    assert isinstance(ctrl, HorizonController)
    assert isinstance(ctrl.solver, CondensedQP)
    lane = ctrl.solver.lane
    assert lane is not None
    ref = resolved.reference
    ctrl.set_lane(lane_bound(ref, 1.8, 0.0))
    state = np.array([0.0, 1.0, 0.0])
    ctrl.reset(state, 0.0)
    window = ref.tracker(10.0, stations=True).window(0.0, state, 0.05, 20)
    result = ctrl.step(state, window)
    assert result.status == STATUS_OK
    assert result.extra[0] > 0.5
    assert lane.taken == {"compiled": 1, "rounds": 0, "lifted": 0}
    assert len(lanekernel.soft_solve.signatures) == 1  # type: ignore[attr-defined]
    # the controller holds no compiled object: it still copies and pickles
    twin = copy.deepcopy(ctrl)
    assert twin.step(state, window).beta == result.beta
    assert pickle.loads(pickle.dumps(lane)).taken == lane.taken


def test_the_compiled_penalty_is_numpys() -> None:
    """:func:`lane.penalty_at` (the SQP's merit): exactly 0.0 where every step is inside
    its bound, numpy's to 1e-12 (relative) where some are beyond, and numpy's own number
    where a step sits on its bound (the compiled check cannot tell: numpy decides)."""
    load_kernel()
    rng = np.random.default_rng(9)
    weights = LaneWeights(100.0, 10.0)
    inside = beyond = edge = 0
    for _ in range(300):
        m, p = int(rng.integers(1, 7)), int(rng.integers(1, 41))
        emap = rng.normal(size=(p, m + 1)) * 0.1
        moves = rng.normal(size=m) * 0.2
        e = emap @ np.concatenate([[1.0], moves])
        bound = np.abs(e) * rng.uniform(0.5, 1.5, p)
        if rng.random() < 0.3:
            bound = np.abs(e) + 0.05
        if rng.random() < 0.2:
            bound[0] = abs(float(emap[0] @ np.concatenate([[1.0], moves])))  # on the edge
        expected = penalty(weights, excess(emap, moves, bound))
        found = penalty_at(weights, emap, moves, bound)
        compiled = lanekernel.penalty_at(emap, moves, bound, 100.0, 10.0)
        if expected == 0.0 and compiled == 0.0:
            inside += 1
            assert found == 0.0
        elif compiled < 0.0:
            edge += 1
            assert found == expected
        else:
            beyond += 1
            assert found == pytest.approx(expected, rel=1e-12)
    assert min(inside, beyond, edge) >= 20


# ------------------------------------------------------------- imports and the cache

PROBE = """
import json, sys
from pathlib import Path
from rmpc_cli.cli import main
for argv in (["list"], ["validate", "experiments/dlc_position.yaml", "--set",
                        "controller.lane.enabled=true"]):
    sys.argv = ["rmpc", *argv]
    try:
        main()
    except SystemExit as exc:
        assert exc.code in (0, None), exc.code
before = "numba" in sys.modules
from rmpc_cli.config.loading import validate_data
from rmpc_cli.controllers.lane import lane_bound
from rmpc_cli.execution.experiment import resolve
from rmpc_cli.loop.factories import build_controller
spec = validate_data({"name": "x", "reference": {"shape": "double_lane_change"},
                      "controller": {"model": "position", "lane": {"enabled": True}}})
resolved = resolve(spec, Path())
ctrl = build_controller(resolved.spec)
built = "numba" in sys.modules
ctrl.set_lane(lane_bound(resolved.reference, 1.8, 0.0))
from rmpc_cli.controllers import lanekernel
stats = lanekernel.soft_solve.stats
print(json.dumps({"before": before, "built": built, "after": "numba" in sys.modules,
                  "hits": sum(stats.cache_hits.values()),
                  "misses": sum(stats.cache_misses.values())}))
"""


@pytest.mark.integration
def test_numba_only_with_lane_bounds_and_loaded_from_its_cache() -> None:
    """``rmpc list`` and ``rmpc validate`` of a spec with lane bounds import no numba, nor
    does building its controller; giving the controller its lane does (before the run's
    first step), and a second fresh process loads the compiled solve from numba's cache
    (no compile)."""
    outs = []
    for _ in range(2):
        proc = subprocess.run([sys.executable, "-c", PROBE], cwd=REPO, capture_output=True,
                              text=True, check=False, timeout=300)
        assert proc.returncode == 0, proc.stderr
        outs.append(json.loads(proc.stdout.strip().splitlines()[-1]))
    assert outs[0]["before"] is False
    assert outs[0]["built"] is False
    assert outs[0]["after"] is True
    assert outs[1]["misses"] == 0
    assert outs[1]["hits"] >= 1
