"""The mean tree QP with robust horizon 1 by decomposition over the scenarios
(:class:`~rmpc_cli.controllers.treesplit.SplitMean`, docs/multistage.md section 3).

(a) ``F'`` is the derivative of the summed scenario values (central differences of DAQP's
optimal values), and each piece's affine map is every scenario's DAQP solution inside it;
(b) the decomposed solve equals DAQP on the dense tree QP to 1e-9 rad on random trees (S in
{2, 9, 27, 81}, unequal weights, input and rate bounds active, the shared move at either end
of its interval and inside it), also when it starts from the last solve's active rows;
(c) closed loops at S = 81 (``position`` both linearizations, ``nmpc`` SQP): every QP equals
the dense solve of the same blocks to 1e-7 rad; (d) with the decomposition forced onto 9
scenarios, the fast path equals the CVXPY declaration (Clarabel) to 1e-6 rad per step;
(e) ``linearize: current``'s batched maps equal the per-scenario kernels'; (f) a reused
controller repeats its run bit for bit (the kept guess is dropped at a run's start).
"""

from __future__ import annotations

from typing import Any

import daqp
import numpy as np
import pytest

from rmpc_cli.controllers import treeqp
from rmpc_cli.controllers.multistage import MultiStagePosition
from rmpc_cli.controllers.qp import QPSolution
from rmpc_cli.controllers.scenarios import ScenarioTree, scenario_grid
from rmpc_cli.controllers.treenmpc import MultiStageNMPC
from rmpc_cli.controllers.treeqp import TreeQP
from rmpc_cli.controllers.treesplit import SplitMean
from rmpc_cli.loop.factories import build_controller
from rmpc_cli.loop.simulate import simulate
from rmpc_cli.model.plant import FloatArray
from tests.controllers.test_multistage import GRID9, POSITION, STEP, resolved_spec, twins

BETA, DBETA = 0.3, 0.05


def random_tree(rng: np.random.Generator, S: int, m: int = 5,
                ) -> tuple[ScenarioTree, FloatArray, FloatArray]:
    """A tree of S scenarios (robust horizon 1, unequal weights) and random convex blocks
    whose bound-free minima break the bounds."""
    w = rng.uniform(0.1, 1.0, S)
    scen, share = scenario_grid(list(np.linspace(0.8, 1.2, S)), [1.0], [0.0], list(w))
    tree = ScenarioTree(scen, share, m, 1)
    g = rng.normal(size=(S, 20, m))
    hess = np.einsum("sij,sik->sjk", g, g) + 0.1 * np.eye(m)
    grad = rng.normal(scale=float(rng.choice([0.2, 1.0, 4.0])), size=(S, m))
    return tree, hess, grad


def dense(tree: ScenarioTree, hess: FloatArray, grad: FloatArray, u_prev: float,
          beta: float = BETA, dbeta: float = DBETA) -> FloatArray:
    """DAQP on the tree's dense QP (n unknowns, n rate rows) at a tight primal tolerance
    (at its default, 1e-6, DAQP may leave a bound broken by up to that and the moves off by
    as much)."""
    w = tree.weights
    h, f = tree.assemble(hess * w[:, None, None], grad * w[:, None])
    n = tree.n
    up = np.concatenate([np.full(n, beta), np.full(n, dbeta)])
    lo = -up
    up[n] += u_prev
    lo[n] += u_prev
    x, _, flag, _ = daqp.solve(h, f, tree.rate_rows, up, lo, np.zeros(2 * n, dtype=np.int32),
                               primal_tol=1e-13)
    assert flag == 1
    out: FloatArray = np.asarray(x)
    return out


def start(tree: ScenarioTree, hess: FloatArray, grad: FloatArray) -> tuple[float, float]:
    """The bound-free tree minimum's shared move and ``F''`` (written out on the dense
    matrices, not :meth:`TreeQP.unbounded`)."""
    w = tree.weights
    h, f = tree.assemble(hess * w[:, None, None], grad * w[:, None])
    x = np.linalg.solve(h, -f)
    schur = h[0, 0] - h[0, 1:] @ np.linalg.solve(h[1:, 1:], h[1:, 0])
    return float(x[0]), float(schur)


def values(tree: ScenarioTree, hess: FloatArray, grad: FloatArray, u0: float) -> float:
    """``F(u0) = sum_s w_s V_s(u0)``: each scenario's QP with the first move fixed at u0,
    its free moves the unknowns (DAQP's optimal value)."""
    m = tree.m
    total = 0.0
    for s in range(tree.S):
        h, f = hess[s], grad[s]
        # U = [u0, y]: 1/2 y' C y + (f_y + B u0)' y + const
        c, b = np.ascontiguousarray(h[1:, 1:]), h[1:, 0]
        lin = f[1:] + b * u0
        rows = np.eye(m - 1) - np.eye(m - 1, k=-1)  # rates of y (the first: y_0 - u0)
        up = np.concatenate([np.full(m - 1, BETA), np.full(m - 1, DBETA)])
        lo = -up
        up[m - 1] += u0
        lo[m - 1] += u0
        _x, fval, flag, _ = daqp.solve(c, lin, rows, up, lo,
                                      np.zeros(2 * m - 2, dtype=np.int32), primal_tol=1e-14)
        assert flag == 1
        total += float(tree.weights[s]) * (fval + 0.5 * h[0, 0] * u0**2 + f[0] * u0)
    return total


def test_a_the_derivative_and_the_pieces() -> None:
    """``F'(u0)`` equals the central difference of ``F`` (the scenario QPs in their free
    moves written separately here) to 1e-6 relative, ``F''`` on the piece that of ``F'``,
    and every scenario's piece map equals DAQP's solution at a point inside the piece."""
    rng = np.random.default_rng(11)
    checked = 0
    for _ in range(20):
        tree, hess, grad = random_tree(rng, int(rng.choice([2, 9, 27])))
        split = SplitMean(tree, BETA, DBETA)
        assert split.prepare(hess, grad)
        u0 = float(rng.uniform(-BETA + 0.01, BETA - 0.01))
        point = split.evaluate(u0, hess, grad, [])
        assert point is not None
        h = 1e-6
        if point.right - u0 < 2 * h or u0 - point.left < 2 * h:
            continue  # too near a piece's end for the differences
        fd = (values(tree, hess, grad, u0 + h) - values(tree, hess, grad, u0 - h)) / (2 * h)
        assert abs(fd - point.g) <= 1e-6 * max(1.0, abs(point.g))
        near = split.evaluate(u0 + h, hess, grad, [])
        assert near is not None
        assert abs((near.g - point.g) / h - point.slope) <= 1e-5 * max(1.0, point.slope)
        inside = float(rng.uniform(point.left, point.right))
        fresh = split.evaluate(inside, hess, grad, [])
        assert fresh is not None
        assert float(np.max(np.abs(point.moves_at(inside) - fresh.U))) <= 1e-12
        checked += 1
    assert checked >= 10


@pytest.mark.parametrize("S", [2, 9, 27, 81])
def test_b_split_equals_the_dense_qp_on_random_trees(S: int) -> None:
    """Random trees: the decomposed solve equals DAQP on the dense tree QP to 1e-9 rad (every
    unknown), with the shared move at the lower end, the upper end and inside its interval,
    input and rate bounds active; and again from the last solve's active rows on a
    perturbed problem (the guessed KKT solves)."""
    rng = np.random.default_rng(S)
    worst, ends, inner, box, rate, guessed = 0.0, set(), 0, 0, 0, 0
    for trial in range(40):
        tree, hess, grad = random_tree(rng, S)
        u_prev = float(rng.uniform(-BETA, BETA))
        if trial % 4 == 0:  # near an input bound, pushed beyond it: the box binds
            side = float(rng.choice([-1.0, 1.0]))
            u_prev = side * (BETA - 0.02)
            grad = grad - side * 20.0
        split = SplitMean(tree, BETA, DBETA)
        for again in range(2):
            guess, curvature = start(tree, hess, grad)
            x = split.solve(hess, grad, u_prev, guess, curvature)
            ref = dense(tree, hess, grad, u_prev)
            assert x is not None
            worst = max(worst, float(np.max(np.abs(x - ref))))
            lo, hi = max(-BETA, u_prev - DBETA), min(BETA, u_prev + DBETA)
            if abs(ref[0] - lo) < 1e-12:
                ends.add("lo")
            elif abs(ref[0] - hi) < 1e-12:
                ends.add("hi")
            else:
                inner += 1
            box += float(np.max(np.abs(ref[1:]))) > BETA - 1e-12
            moves = tree.moves(ref)
            rate += float(np.max(np.abs(np.diff(moves, axis=1)))) > DBETA - 1e-12
            guessed += again and split.guesses > 0
            # the next problem: the same tree, perturbed blocks, the last active rows kept
            grad = grad + rng.normal(scale=0.05 * float(np.std(grad)), size=grad.shape)
    assert worst <= 1e-9
    assert ends == {"lo", "hi"}
    assert inner >= 5
    assert box >= 5
    assert rate >= 20
    assert guessed >= 10


@pytest.mark.parametrize("m", [2, 3, 7])
def test_b_other_control_horizons(m: int) -> None:
    """The decomposition with m = 2, 3, 7 moves (9 scenarios): equal to the dense QP to 1e-9
    rad on random trees, the rate bounds active on some."""
    rng = np.random.default_rng(100 + m)
    worst, rate = 0.0, 0
    for _ in range(20):
        tree, hess, grad = random_tree(rng, 9, m)
        u_prev = float(rng.uniform(-BETA, BETA))
        guess, curvature = start(tree, hess, grad)
        x = SplitMean(tree, BETA, DBETA).solve(hess, grad, u_prev, guess, curvature)
        ref = dense(tree, hess, grad, u_prev)
        assert x is not None
        worst = max(worst, float(np.max(np.abs(x - ref))))
        rate += float(np.max(np.abs(np.diff(tree.moves(ref), axis=1)))) > DBETA - 1e-12
    assert worst <= 1e-9
    assert rate >= 5


class DenseTwin:
    """Wraps a TreeQP's ``solve_blocks``: every decomposed solve is also solved by DAQP on
    the dense tree QP of the same blocks (:func:`dense`); the largest difference is kept."""

    def __init__(self, tq: TreeQP) -> None:
        assert tq.split is not None
        self.tq = tq
        self.inner = tq.solve_blocks
        self.worst = 0.0
        self.split_solves = 0
        self.calls = 0

    def __call__(self, hess: FloatArray, grad: FloatArray, const: FloatArray, u_prev: float,
                 emap: Any = None, bound: Any = None, start: float | None = None,
                 ) -> QPSolution:
        tq = self.tq
        out = self.inner(hess, grad, const, u_prev, emap, bound, start=start)
        split = tq.split
        assert split is not None
        assert out.u is not None
        if split.evaluations > 0:  # this solve was the decomposition's
            st = tq.qp.structure
            ref = dense(tq.tree, hess, grad, u_prev, st.beta_max, st.dbeta_max)
            self.worst = max(self.worst, float(np.max(np.abs(out.u - ref))))
            self.split_solves += 1
            split.evaluations = 0
        self.calls += 1
        return out


GRID81 = {"lr_scale": [0.8, 0.85, 0.9, 0.95, 1.0, 1.05, 1.1, 1.15, 1.2],
          "speed_scale": [0.9, 1.0, 1.1], "slip_offset": [-0.01, 0.0, 0.01]}
LOOPS = {**POSITION, "nmpc": {"model": "nmpc"}}


@pytest.mark.parametrize("name", list(LOOPS))
def test_c_closed_loop_with_81_scenarios_equals_the_dense_qp(name: str) -> None:
    """81 scenarios on the double lane change under noise (plant l_r x 1.2): every tree QP
    the step (or the SQP) solves by the decomposition equals the dense DAQP solve of the same
    blocks to 1e-7 rad (every unknown), on most steps."""
    resolved = resolved_spec({**LOOPS[name], "robust": GRID81},
                             {"shape": "double_lane_change"}, 1.5,
                             disturbance={"output_noise_std": 0.05, "seed": 1},
                             plant={"lr_scale": 1.2})
    ctrl = build_controller(resolved.spec)
    if isinstance(ctrl, MultiStageNMPC):
        method = ctrl.tree_method
        tq = method.qp  # type: ignore[union-attr]
    else:
        assert isinstance(ctrl, MultiStagePosition)
        assert ctrl._tree_qp is not None
        tq = ctrl._tree_qp
    twin = DenseTwin(tq)
    tq.solve_blocks = twin  # type: ignore[method-assign]
    run = simulate(resolved.spec, resolved.reference, controller=ctrl)
    assert run.info["run_status"] == "ok"
    assert set(run.data["status"]) == {"optimal"}
    assert twin.split_solves >= 20
    assert twin.worst <= 1e-7


def test_d_split_forced_on_nine_scenarios_equals_cvxpy(monkeypatch: pytest.MonkeyPatch) -> None:
    """The decomposition forced onto the 9-scenario tree (robust horizon 1) on the 1 m step
    at l_r x 1.2: the rate bound holds the shared move on some steps, and every step's
    unknowns equal Clarabel's on the CVXPY declaration to 1e-6 rad."""
    monkeypatch.setattr(treeqp, "SPLIT_MIN_SCENARIOS", 2)
    rec, _ = twins({**POSITION["position/trajectory"], "robust": GRID9}, STEP, 4.0,
                   plant={"lr_scale": 1.2})
    assert rec.fast._tree_qp is not None
    assert rec.fast._tree_qp.split is not None
    assert rec.steps == 80
    assert rec.rate_active >= 10
    assert rec.worst_plan <= 1e-6
    assert rec.worst_move <= 1e-6


# ------------------------- (e) position/current: every scenario's maps at once

@pytest.mark.parametrize("model", [["input", "speed"], ["output", "speed"]])
def test_e_batched_point_maps_equal_the_kernels(model: list[str]) -> None:
    """``linearize: current`` with 18 scenarios (l_r, speed and slip offsets; the filter's
    slip or heading bias and speed estimate on, a heading weight): at every step the batched
    maps (:meth:`MultiStagePosition.point_maps`) equal the per-scenario kernels'
    (:meth:`MultiStagePosition.scenario_maps`) to 1e-13 relative."""
    resolved = resolved_spec({
        "model": "position", "linearize": "current", "weights": {"heading": 0.5},
        "robust": {"lr_scale": [0.8, 1.0, 1.2], "speed_scale": [0.9, 1.0, 1.1],
                   "slip_offset": [-0.01, 0.0]}},
        {"shape": "double_lane_change"}, 3.0, disturbance={"output_noise_std": 0.05, "seed": 3},
        plant={"lr_scale": 1.2}, estimator={"type": "kalman", "disturbance_model": model})
    ctrl = build_controller(resolved.spec)
    assert isinstance(ctrl, MultiStagePosition)
    worst, steps, biased = 0.0, 0, 0

    def both(measured: FloatArray, window: Any, solver: Any) -> Any:
        nonlocal worst, steps, biased
        batched = ctrl.point_maps(measured, window, solver)
        each = np.stack([np.vstack([lat, head]) for lat, head in
                         ctrl.scenario_maps(measured, window, solver)])
        assert batched.shape == each.shape
        worst = max(worst, float(np.max(np.abs(batched - each)) / np.max(np.abs(each))))
        steps += 1
        biased += bool(ctrl.slip_bias or ctrl.heading_bias)
        return batched

    ctrl.step_maps = both  # type: ignore[method-assign]
    run = simulate(resolved.spec, resolved.reference, controller=ctrl)
    assert run.info["run_status"] == "ok"
    assert steps == 60
    assert biased >= 50
    assert worst <= 1e-13


@pytest.mark.parametrize("name", ["position/trajectory", "nmpc"])
def test_f_a_reused_controller_repeats_its_run_bit_for_bit(name: str) -> None:
    """The decomposition keeps the last solve's active rows as a guess: a controller run
    twice (and a fresh one) gives the same applied moves bit for bit (the guess is dropped
    at a run's start)."""
    resolved = resolved_spec({**LOOPS[name], "robust": GRID81}, {"shape": "double_lane_change"},
                             1.0, disturbance={"output_noise_std": 0.05, "seed": 1},
                             plant={"lr_scale": 1.2})
    ctrl = build_controller(resolved.spec)
    first = simulate(resolved.spec, resolved.reference, controller=ctrl)
    split = ctrl.tree_qp().split  # type: ignore[attr-defined]
    assert split is not None
    assert split.guess is not None  # something was kept
    again = simulate(resolved.spec, resolved.reference, controller=ctrl)
    fresh = simulate(resolved.spec, resolved.reference)
    assert again.data["delta"].tobytes() == first.data["delta"].tobytes()
    assert fresh.data["delta"].tobytes() == first.data["delta"].tobytes()
