"""Lane bounds as soft constraints (docs/lane.md): exactness of every path.

(a) a lane so wide that no bound is active changes no move (fast path: to 1e-9 rad, in fact
bit for bit; CVXPY and IPOPT: to their tolerance); (b) with bounds active on at least 10% of
the steps the fast path equals CVXPY + Clarabel (and nmpc's SQP equals IPOPT) to 1e-6 rad;
(c) the exact-penalty property on random feasible QPs against the hard-constrained QP solved
by CVXPY; (d) a window the rate limit cannot reach stays feasible with a positive slack.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rmpc_cli.controllers.base import STATUS_OK, HorizonController, StepResult
from rmpc_cli.controllers.condensed import CondensedQP
from rmpc_cli.controllers.lane import (
    VIOLATION_TOL,
    LaneBound,
    LaneWeights,
    SoftLane,
    excess,
    lane_bound,
    narrowest_allowed,
    penalty,
)
from rmpc_cli.controllers.nmpc import IpoptNLP, NonlinearMPC, StepProblem
from rmpc_cli.controllers.qp import CvxpyQP
from rmpc_cli.execution.experiment import resolve
from rmpc_cli.loop.factories import build_controller
from rmpc_cli.loop.simulate import simulate
from rmpc_cli.model.plant import FloatArray
from rmpc_cli.references.base import StationWindow, Window
from rmpc_cli.results.run import Run
from tests.controllers.test_fast_path import TightClarabel
from tests.helpers import CONTROLLER_VARIANTS, make_spec

REVISED = {"ts": 0.05, "horizon": 20, "control_horizon": 5}
#: the track with a 1.88 m lane: 4 cm allowed each side of a 1.8 m car
NARROW = {"shape": "track", "lane_width": 1.88}
WIDE = {"shape": "track", "lane_width": 100.0}
NOISE = {"output_noise_std": 0.05, "seed": 3}
LANE_ON = {"enabled": True}
NMPC = {"nmpc_sqp": {"model": "nmpc"}, "nmpc_rti": {"model": "nmpc",
                                                     "nmpc": {"max_iterations": 1}}}
EVERY = {**CONTROLLER_VARIANTS, **NMPC}


def closed_loop(controller: dict[str, Any], reference: dict[str, Any], duration: float,
                **blocks: Any) -> Run:
    spec = make_spec(controller={**REVISED, **controller}, reference=reference,
                     simulation={"duration": duration}, **blocks)
    resolved = resolve(spec, Path())
    return simulate(resolved.spec, resolved.reference)


# ------------------------------------------------------------------- (a) no active bound

@pytest.mark.parametrize("name", list(EVERY))
def test_a_wide_lane_changes_no_move_on_the_fast_path(name: str) -> None:
    """Noise 0.05 on the track in a 100 m lane: every step's move equals the controller's
    without lane bounds to 1e-9 rad (bit for bit: the bound-free solution is checked and
    kept), and every slack is 0."""
    block = EVERY[name]
    plain = closed_loop(block, WIDE, 4.0, disturbance=NOISE)
    soft = closed_loop({**block, "lane": LANE_ON}, WIDE, 4.0, disturbance=NOISE)
    assert soft.steps == plain.steps == 80
    assert np.max(np.abs(soft.column("beta_cmd") - plain.column("beta_cmd"))) <= 1e-9
    assert soft.data["delta"].tobytes() == plain.data["delta"].tobytes()
    assert "slack_max" not in plain.data
    assert np.all(soft.column("slack_max") == 0.0)


class Twins(HorizonController):
    """Stands in for the controller in the closed loop: each step is also solved, from the
    same state, by copies on other solvers (the CVXPY declaration, with and without lane
    bounds), and the largest differences of the plans are kept."""

    def __init__(self, fast: HorizonController, others: dict[str, Any]) -> None:
        self.fast = fast
        self.others = others
        self.worst = dict.fromkeys(others, 0.0)
        self.slack_gap = 0.0
        self.steps = 0
        self.bound_active = 0  # steps whose bound-free solution violates the bound
        lane = fast.solver.lane if isinstance(fast.solver, CondensedQP) else None
        if lane is not None:
            inner = lane.solve

            def counting(first: FloatArray, *args: Any) -> Any:
                emap, bound = args[3], args[4]
                if float(np.max(excess(emap, first, bound))) > VIOLATION_TOL:
                    self.bound_active += 1
                return inner(first, *args)

            lane.solve = counting  # type: ignore[method-assign]

    def horizon_data(self, measured: FloatArray) -> tuple[FloatArray, FloatArray,
                                                          FloatArray, FloatArray]:
        raise NotImplementedError

    def reset(self, state: FloatArray, beta: float) -> None:
        self.fast.reset(state, beta)

    def applied(self, beta: float) -> None:
        self.fast.applied(beta)

    def set_lane(self, bound: LaneBound) -> None:
        super().set_lane(bound)
        self.fast.set_lane(bound)

    @property
    def solver_name(self) -> str:
        return self.fast.solver_name

    def step(self, measured: FloatArray, window: Window) -> StepResult:
        fast = self.fast
        shared: dict[int, Any] = {id(s): s for s in self.others.values()}
        shared[id(fast.solver)] = fast.solver
        plans = {}
        for label, solver in self.others.items():
            twin = copy.deepcopy(fast, dict(shared))
            twin.solver = solver
            if label == "plain":
                twin.lane = None
            result = twin.step(measured, window)
            assert result.status == STATUS_OK, (label, result)
            plans[label] = (twin.plan, result)
        result = fast.step(measured, window)
        assert result.status == STATUS_OK, result
        assert fast.plan is not None
        for label, (plan, other) in plans.items():
            assert plan is not None
            self.worst[label] = max(self.worst[label], float(np.max(np.abs(fast.plan - plan))))
            if label == "clarabel":
                self.slack_gap = max(self.slack_gap, abs(result.extra[0] - other.extra[0]))
        self.steps += 1
        return result


def twins(name: str, reference: dict[str, Any], duration: float, lane: dict[str, Any],
          others: tuple[str, ...], **blocks: Any) -> tuple[Twins, Run]:
    spec = make_spec(controller={**REVISED, **CONTROLLER_VARIANTS[name], "lane": lane},
                     reference=reference, simulation={"duration": duration}, **blocks)
    resolved = resolve(spec, Path())
    fast = build_controller(resolved.spec)
    assert isinstance(fast, HorizonController)
    assert isinstance(fast.solver, CondensedQP)
    structure = fast.solver.structure
    solvers: dict[str, Any] = {}
    if "clarabel" in others:
        solvers["clarabel"] = TightClarabel(structure, "clarabel")
    if "plain" in others:  # the CVXPY declaration without lane bounds
        plain = TightClarabel(dataclasses.replace(structure, lane=None), "clarabel")
        solvers["plain"] = plain
    if "osqp" in others:
        solvers["osqp"] = CvxpyQP(structure, "osqp")
    rec = Twins(fast, solvers)
    run = simulate(resolved.spec, resolved.reference, controller=rec)
    assert run.info["run_status"] == "ok"
    return rec, run


@pytest.mark.parametrize("name", list(CONTROLLER_VARIANTS))
def test_a_wide_lane_on_the_cvxpy_path_is_the_bound_free_problem(name: str) -> None:
    """The CVXPY declaration with lane bounds (Clarabel) against itself without: the same
    plans to Clarabel's tolerance, and the fast path equals both."""
    rec, _ = twins(name, WIDE, 1.5, LANE_ON, ("clarabel", "plain"), disturbance=NOISE)
    assert rec.steps == 30
    assert rec.bound_active == 0
    assert rec.worst["clarabel"] <= 1e-6
    assert rec.worst["plain"] <= 1e-6
    assert rec.slack_gap <= 1e-8


@pytest.mark.parametrize("solver", ["default", "ipopt"])
def test_a_wide_lane_for_nmpc(solver: str) -> None:
    """nmpc: SQP bit for bit (every penalty is exactly 0, so every number is the bound-free
    SQP's); IPOPT (its NLP then has p more unknowns) to 1e-6 rad."""
    block = {"model": "nmpc", "solver": solver}
    plain = closed_loop(block, WIDE, 2.0, disturbance=NOISE)
    soft = closed_loop({**block, "lane": LANE_ON}, WIDE, 2.0, disturbance=NOISE)
    gap = float(np.max(np.abs(soft.column("delta") - plain.column("delta"))))
    if solver == "default":
        assert soft.data["delta"].tobytes() == plain.data["delta"].tobytes()
        assert soft.data["sqp_iterations"].tobytes() == plain.data["sqp_iterations"].tobytes()
    assert gap <= 1e-6
    assert np.all(soft.column("slack_max") <= 1e-9)


# ------------------------------------------------------------- (b) active bounds, exact

@pytest.mark.parametrize("name", list(CONTROLLER_VARIANTS))
def test_b_active_bounds_fast_path_equals_clarabel(name: str) -> None:
    """The 4 cm band on the track under noise 0.05: the bound is active (the bound-free
    solution violates it) on at least 10% of the steps, and the fast path's plans equal the
    CVXPY declaration's (Clarabel) to 1e-6 rad, the slacks to 1e-7 m."""
    rec, run = twins(name, NARROW, 4.0, LANE_ON, ("clarabel",), disturbance=NOISE)
    assert rec.steps == 80
    assert rec.bound_active >= 0.1 * rec.steps
    assert rec.worst["clarabel"] <= 1e-6
    assert rec.slack_gap <= 1e-7
    assert float(np.max(run.column("slack_max"))) > 0.0


def test_b_osqp_runs_the_same_declaration() -> None:
    """Any installed CVXPY QP solver runs the lane bounds: OSQP (tightened) agrees too."""
    rec, _ = twins("position/current", NARROW, 2.0, LANE_ON, ("osqp",), disturbance=NOISE)
    assert rec.bound_active >= 0.1 * rec.steps
    assert rec.worst["osqp"] <= 1e-5


def test_b_generic_condensing_equals_the_kernels() -> None:
    """The generic condensed path (:meth:`CondensedQP.solve` of the step's QPData with its
    lane bound) gives the fast path's plan to 1e-9 rad."""
    spec = make_spec(controller={**REVISED, "model": "velocity", "lane": LANE_ON},
                     reference=NARROW, simulation={"duration": 3.0}, disturbance=NOISE)
    resolved = resolve(spec, Path())
    fast = build_controller(resolved.spec)
    assert isinstance(fast, HorizonController)
    solver = fast.solver
    assert isinstance(solver, CondensedQP)
    worst, active = 0.0, 0
    original = fast.step

    def both(measured: FloatArray, window: Window) -> StepResult:
        nonlocal worst, active
        twin = copy.deepcopy(fast, {id(solver): solver})
        assert twin.lane is not None
        data = dataclasses.replace(twin.qp_data(measured, window),
                                   lane_bound=twin.lane(window))
        generic = solver.solve(data)
        result = original(measured, window)
        assert generic.u is not None
        assert fast.plan is not None
        worst = max(worst, float(np.max(np.abs(generic.u - fast.plan))))
        active += result.extra[0] > 0
        return result

    fast.step = both  # type: ignore[method-assign]
    simulate(resolved.spec, resolved.reference, controller=fast)
    assert active >= 6
    assert worst <= 1e-9


def test_b_nmpc_sqp_equals_ipopt_with_active_bounds() -> None:
    """nmpc in the 4 cm band under noise: at every step of the SQP's closed loop, IPOPT on
    the same NLP with slacks, from the same warm start, gives the same moves to 1e-6 rad
    (the bound active on at least 10% of the steps)."""
    spec = make_spec(controller={**REVISED, "model": "nmpc", "lane": LANE_ON},
                     reference=NARROW, simulation={"duration": 4.0}, disturbance=NOISE)
    resolved = resolve(spec, Path())
    sqp = build_controller(resolved.spec)
    assert isinstance(sqp, NonlinearMPC)
    assert isinstance(sqp.solver, CondensedQP)
    ipopt = IpoptNLP(sqp.hz, sqp.bike, sqp.ts, sqp.weights, sqp.limits,
                     sqp.solver.structure.lane)
    worst, slack_gap, active, steps = 0.0, 0.0, 0, 0
    original = sqp.step

    def both(measured: FloatArray, window: Window) -> StepResult:
        nonlocal worst, slack_gap, active, steps
        assert sqp.lane is not None
        bound = sqp.lane(window)
        ref, _, _ = ipopt.solve(sqp.initial_moves(), measured, window, sqp.u_prev, 0.0, 0.0,
                                bound=bound)
        result = original(measured, window)
        assert ref.status == STATUS_OK
        assert result.status == STATUS_OK
        assert ref.u is not None
        assert sqp.plan is not None
        worst = max(worst, float(np.max(np.abs(ref.u - sqp.plan))))
        slack_gap = max(slack_gap, abs(ref.slack - result.extra[2]))
        active += result.extra[2] > 1e-9
        steps += 1
        return result

    sqp.step = both  # type: ignore[method-assign]
    run = simulate(resolved.spec, resolved.reference, controller=sqp)
    assert run.info["run_status"] == "ok"
    assert steps == 80
    assert active >= 0.1 * steps
    assert worst <= 1e-6
    assert slack_gap <= 1e-6


def test_b_real_time_iteration_with_bounds_is_position_trajectory() -> None:
    """max_iterations 1 with lane bounds reproduces position/trajectory with lane bounds bit
    for bit (the same maps, the same soft QP)."""
    rti = closed_loop({"model": "nmpc", "nmpc": {"max_iterations": 1}, "lane": LANE_ON},
                      NARROW, 4.0, disturbance=NOISE)
    ltv = closed_loop({"model": "position", "linearize": "trajectory", "lane": LANE_ON},
                      NARROW, 4.0, disturbance=NOISE)
    assert float(np.max(ltv.column("slack_max"))) > 0.0
    for name in ("delta", "beta_cmd", "error", "iterations", "slack_max"):
        assert rti.data[name].tobytes() == ltv.data[name].tobytes(), name


def test_b_sqp_merit_includes_the_penalty() -> None:
    """The SQP's forward-simulation cost with a bound is the NLP cost plus the least-slack
    penalty, computed here from the predicted lateral errors by a plain loop."""
    ctrl = build_controller(make_spec(controller={**REVISED, "model": "nmpc",
                                                  "lane": LANE_ON}, reference=NARROW))
    assert isinstance(ctrl, NonlinearMPC)
    problem = StepProblem(ctrl.hz, ctrl.bike, ctrl.ts, ctrl.weights)
    weights = LaneWeights(1000.0, 10.0)
    problem.lane = weights
    rng = np.random.default_rng(5)
    measured = np.array([3.0, 0.4, 0.1])
    pts = np.column_stack([np.arange(1, 21) * 0.5 + 3.0, np.zeros(20)])
    window = Window(pts, np.zeros(20))
    bound = np.full(20, 0.05)
    moves = rng.uniform(-0.05, 0.05, 5)
    problem.set(measured, window, 0.01, bound=bound)
    with_lane = problem.cost(moves)
    problem.set(measured, window, 0.01)
    without = problem.cost(moves)
    s = measured.copy()
    lateral = []
    for i in range(20):
        s = ctrl.bike.euler(s, float(moves[min(i, 4)]), ctrl.ts)
        lateral.append(s[1])
    over = np.maximum(np.abs(lateral) - bound, 0.0)
    expected = 1000.0 * over.sum() + 10.0 * over @ over
    assert over.sum() > 0
    assert with_lane - without == pytest.approx(expected, rel=1e-10)
    assert penalty(weights, np.abs(lateral) - bound) == pytest.approx(expected, rel=1e-12)


# ----------------------------------------------------------------- (c) exact penalty

def random_qp(rng: np.random.Generator, m: int, p: int,
              dbeta_max: float) -> tuple[Any, ...]:
    """A random condensed QP with a lateral-error map and lane bounds that some moves
    within the rate limit satisfy (so the hard QP is feasible), and whose unconstrained
    minimum lies beyond the bounds (so they matter)."""
    a = rng.normal(size=(m + 2, m))
    hess = a.T @ a + 0.1 * np.eye(m)
    u_prev = float(rng.uniform(-0.05, 0.05))
    inside = u_prev + np.cumsum(rng.uniform(-0.8, 0.8, m) * dbeta_max)  # feasible moves
    gains = rng.normal(size=(p, m))
    bound = rng.uniform(0.05, 0.6, p)
    free = -gains @ inside + rng.uniform(-0.9, 0.9, p) * bound
    emap = np.column_stack([free, gains])
    far = inside + rng.normal(size=m) * 0.2
    grad = -hess @ far
    return hess, grad, emap, bound, u_prev


def solve_cvxpy(hess: FloatArray, grad: FloatArray, emap: FloatArray, bound: FloatArray,
                u_prev: float, beta_max: float, dbeta_max: float,
                lane: LaneWeights | None) -> tuple[str, Any, Any, Any]:
    """The QP by CVXPY + Clarabel: hard lane bounds (``lane`` None) or soft ones."""
    import cvxpy as cp

    m = len(grad)
    u = cp.Variable(m)
    du = cp.hstack([u[0] - u_prev, u[1:] - u[:-1]])
    lateral = emap[:, 1:] @ u + emap[:, 0]
    cost = 0.5 * cp.quad_form(u, hess) + grad @ u
    cons = [cp.abs(u) <= beta_max, cp.abs(du) <= dbeta_max]
    slack = None
    if lane is None:
        lane_cons = [lateral <= bound, -lateral <= bound]
    else:
        slack = cp.Variable(len(bound), nonneg=True)
        lane_cons = [lateral <= bound + slack, -lateral <= bound + slack]
        cost = cost + lane.l1 * cp.sum(slack) + lane.l2 * cp.sum_squares(slack)
    problem = cp.Problem(cp.Minimize(cost), cons + lane_cons)
    problem.solve(solver="CLARABEL", tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
    multipliers = None
    if problem.status == cp.OPTIMAL:
        multipliers = np.maximum(lane_cons[0].dual_value, lane_cons[1].dual_value)
    return problem.status, u.value, multipliers, None if slack is None else slack.value


def unconstrained(hess: FloatArray, grad: FloatArray, beta_max: float, dbeta_max: float,
                  u_prev: float) -> tuple[FloatArray, int]:
    from rmpc_cli.controllers.qp import QPStructure

    m = len(grad)
    st = QPStructure(n=3, p=1, m=m, heading_index=2, w_output=1.0, w_heading=0.0,
                     w_input=0.0, w_rate=0.0, beta_max=beta_max, dbeta_max=dbeta_max)
    sol = CondensedQP(st).solve_matrices(hess, grad, u_prev)
    assert sol.u is not None
    return sol.u, sol.iterations


def test_c_exact_penalty_on_random_feasible_qps() -> None:
    """On random QPs whose hard lane bounds are feasible and active: with weight_l1 above the
    largest multiplier, the soft solution (fast path, and the CVXPY declaration) is the hard
    one to 1e-6 rad and the slack is 0; with weight_l1 below it, the soft solution is not
    (the test can fail)."""
    rng = np.random.default_rng(17)
    beta_max, dbeta_max = 0.3, 0.08
    checked = below_differs = 0
    for _ in range(120):
        m, p = int(rng.integers(2, 6)), int(rng.integers(4, 16))
        hess, grad, emap, bound, u_prev = random_qp(rng, m, p, dbeta_max)
        status, hard, lam, _ = solve_cvxpy(hess, grad, emap, bound, u_prev, beta_max,
                                           dbeta_max, None)
        if status != "optimal":
            continue
        free, iters = unconstrained(hess, grad, beta_max, dbeta_max, u_prev)
        if float(np.max(excess(emap, free, bound))) <= 1e-6:
            continue  # the bounds are not active: nothing to test
        largest = float(np.max(lam))
        for l2 in (10.0, 0.0):
            weights = LaneWeights(2.0 * largest + 1.0, l2)
            soft, _, slack = SoftLane(m, beta_max, dbeta_max, weights).solve(
                free, iters, hess, grad, emap, bound, u_prev)
            assert soft is not None
            assert np.max(np.abs(soft - hard)) <= 1e-6
            assert slack <= 1e-7
            _, ref, _, ref_slack = solve_cvxpy(hess, grad, emap, bound, u_prev, beta_max,
                                               dbeta_max, weights)
            assert np.max(np.abs(ref - hard)) <= 1e-6
            assert float(np.max(ref_slack)) <= 1e-7
        if largest > 1e-3:  # below the multiplier the penalty is not exact
            weights = LaneWeights(0.25 * largest, 0.0)
            soft, _, slack = SoftLane(m, beta_max, dbeta_max, weights).solve(
                free, iters, hess, grad, emap, bound, u_prev)
            assert soft is not None
            if np.max(np.abs(soft - hard)) > 1e-4 and slack > 1e-4:
                below_differs += 1
        checked += 1
    assert checked >= 40
    assert below_differs >= checked // 2


def test_c_soft_lane_equals_cvxpy_on_random_infeasible_qps() -> None:
    """Where the hard bounds are infeasible the soft QP still has one solution: the fast
    path's equals CVXPY's soft problem (Clarabel) to 1e-6 rad, slack to 1e-6 m."""
    rng = np.random.default_rng(23)
    beta_max, dbeta_max = 0.3, 0.08
    seen = 0
    for _ in range(80):
        m, p = int(rng.integers(2, 6)), int(rng.integers(4, 16))
        hess, grad, emap, bound, u_prev = random_qp(rng, m, p, dbeta_max)
        bound = bound * 0.1
        status, *_ = solve_cvxpy(hess, grad, emap, bound, u_prev, beta_max, dbeta_max, None)
        if status == "optimal":
            continue
        weights = LaneWeights(float(rng.uniform(0.0, 50.0)), float(rng.uniform(0.5, 50.0)))
        free, iters = unconstrained(hess, grad, beta_max, dbeta_max, u_prev)
        soft, _, slack = SoftLane(m, beta_max, dbeta_max, weights).solve(
            free, iters, hess, grad, emap, bound, u_prev)
        _, ref, _, ref_slack = solve_cvxpy(hess, grad, emap, bound, u_prev, beta_max,
                                           dbeta_max, weights)
        assert soft is not None
        assert np.max(np.abs(soft - ref)) <= 1e-6
        assert abs(slack - float(np.max(ref_slack))) <= 1e-6
        assert slack > 0
        seen += 1
    assert seen >= 20


# ----------------------------------------------------------------- (d) infeasible window

@pytest.mark.parametrize("name", list(EVERY))
def test_d_an_unreachable_lane_stays_feasible_and_the_run_goes_on(name: str) -> None:
    """The car starts 1 m off the track's centre line in a 4 cm band: the first move can
    change the predicted lateral error by less than 1 cm (rate limit), so the hard bounds
    are infeasible. The soft QP is solved on every step, the slack is positive (metres at
    the start), and the run ends ok and steers back into the band."""
    run = closed_loop({**EVERY[name], "lane": LANE_ON}, NARROW, 6.0,
                      plant={"initial": {"x": 0.0, "y": 1.0, "psi": 0.0, "delta": 0.0}})
    assert run.info["run_status"] == "ok"
    assert run.info["solver_failures"] == 0
    slack = run.column("slack_max")
    assert np.all(np.isfinite(slack))
    assert slack[0] > 0.5
    assert abs(run.column("error")[-1]) < 0.04


def test_d_the_hard_window_is_infeasible_and_the_soft_one_is_not() -> None:
    """The first step of that run: the CVXPY declaration with the slack forced to 0 is
    infeasible; with the slack it is optimal, and the fast path agrees with it."""
    import cvxpy as cp

    spec = make_spec(controller={**REVISED, "model": "position", "lane": LANE_ON},
                     reference=NARROW,
                     plant={"initial": {"x": 0.0, "y": 1.0, "psi": 0.0, "delta": 0.0}})
    resolved = resolve(spec, Path())
    ctrl = build_controller(resolved.spec)
    assert isinstance(ctrl, HorizonController)
    assert isinstance(ctrl.solver, CondensedQP)
    ref = resolved.reference
    ctrl.set_lane(lane_bound(ref, 1.8, 0.0))
    state = np.array([0.0, 1.0, 0.0])
    ctrl.reset(state, 0.0)
    window = ref.tracker(10.0, stations=True).window(0.0, state, 0.05, 20)
    assert ctrl.lane is not None
    data = dataclasses.replace(ctrl.qp_data(state, window), lane_bound=ctrl.lane(window))
    soft = TightClarabel(ctrl.solver.structure, "clarabel")
    sol = soft.solve(data)
    assert sol.status == STATUS_OK
    assert sol.slack > 0.5
    hard = cp.Problem(soft.problem.objective, [*soft.problem.constraints,
                                               soft.lane_slack == 0])
    hard.solve(solver="CLARABEL")
    assert hard.status == cp.INFEASIBLE
    fast = ctrl.step(state, window)
    assert fast.status == STATUS_OK
    assert ctrl.plan is not None
    assert sol.u is not None
    assert np.max(np.abs(ctrl.plan - sol.u)) <= 1e-6
    assert fast.extra[0] == pytest.approx(sol.slack, abs=1e-7)


# ------------------------------------------------------------------------- the bound

def test_the_bound_is_the_allowed_half_width_at_the_stations_minus_the_margin() -> None:
    """On the double lane change the bound changes along the horizon at a section
    boundary: entry lane 1.1 w + 0.25 wide, then the 3.5 m lane between the gates."""
    spec = make_spec(controller={**REVISED, "model": "position"},
                     reference={"shape": "double_lane_change"})
    ref = resolve(spec, Path()).reference
    bound = lane_bound(ref, 1.8, 0.05)
    tracker = ref.tracker(10.0, stations=True)
    state = np.array([30.2, 0.0, 0.0])  # 4.8 m before the entry lane ends (x = 35 m)
    window = tracker.window(0.0, state, 0.05, 20)
    assert isinstance(window, StationWindow)
    np.testing.assert_allclose(window.stations, 30.2 + 0.5 * np.arange(1, 21), atol=1e-6)
    b = bound(window)
    inside = window.stations < 35.0 - 1e-6
    assert inside.sum() == 9
    assert (~inside).sum() == 11
    np.testing.assert_allclose(b[inside], (1.1 * 1.8 + 0.25) / 2 - 0.9 - 0.05, atol=1e-12)
    np.testing.assert_allclose(b[~inside], 3.5 / 2 - 0.9 - 0.05, atol=1e-12)
    plain = ref.tracker(10.0).window(0.0, state, 0.05, 20)
    assert type(plain) is Window  # no stations without lane bounds
    assert plain.points.tobytes() == window.points.tobytes()
    assert plain.headings.tobytes() == window.headings.tobytes()
    with pytest.raises(TypeError, match="stations"):
        bound(plain)


def test_stations_on_a_closed_path_keep_counting_past_a_lap() -> None:
    """A later lap of the circle: the stations are the progress (not wrapped), the points
    those of the first lap (the tracker's own wrapping)."""
    spec = make_spec(controller={**REVISED, "model": "position"},
                     reference={"shape": "circle", "radius": 40.0, "laps": 2.0})
    ref = resolve(spec, Path()).reference
    tracker = ref.tracker(10.0, stations=True)
    plain = ref.tracker(10.0)
    lap = 2 * math.pi * 40.0
    for s in np.linspace(0.0, 1.5 * lap, 200):
        state = np.array([40.0 * math.sin(s / 40.0), 40.0 * (1 - math.cos(s / 40.0)),
                          s / 40.0])
        w = tracker.window(0.0, state, 0.05, 10)
        w0 = plain.window(0.0, state, 0.05, 10)
        assert isinstance(w, StationWindow)
        assert w.points.tobytes() == w0.points.tobytes()
    assert w.stations[0] > lap


def test_narrowest_allowed_half_width() -> None:
    spec = make_spec(controller={**REVISED, "model": "position"},
                     reference={"shape": "double_lane_change"})
    ref = resolve(spec, Path()).reference
    assert narrowest_allowed(ref, 1.8, 200.0) == pytest.approx((1.1 * 1.8 + 0.25) / 2 - 0.9)
    assert narrowest_allowed(ref, 1.8, 10.0) == pytest.approx(3.5 / 2 - 0.9)
    step = resolve(make_spec(), Path()).reference
    assert narrowest_allowed(step, 1.8, 10.0) is None


@pytest.mark.parametrize("reference", [{"shape": "double_lane_change"}, NARROW,
                                       {"shape": "circle"}])
def test_the_bound_by_its_step_table_is_the_allowed_half_width_bit_for_bit(
        reference: dict[str, Any]) -> None:
    """The bound of :func:`lane_bound` (a search in the reference's step table) equals
    ``allowed_half_width(s) - margin`` bit for bit: at random stations, at every lane edge
    and next to it, past the end and at NaN."""
    ref = resolve(make_spec(controller={**REVISED, "model": "position"},
                            reference=reference), Path()).reference
    fast = lane_bound(ref, 1.8, 0.05)
    assert fast._steps is not None  # the table is used, so the test compares two ways
    edges = fast._steps[0]
    rng = np.random.default_rng(4)
    stations = np.concatenate([rng.uniform(-5.0, 400.0, 500), edges,
                               np.nextafter(edges, -np.inf), np.nextafter(edges, np.inf),
                               [0.0, 1e6, np.nan]])
    window = StationWindow(points=np.zeros((len(stations), 2)),
                           headings=np.zeros(len(stations)), stations=stations)
    expected = ref.allowed_half_width(stations, 1.8) - 0.05
    assert fast(window).tobytes() == expected.tobytes()
    general = LaneBound(lambda s: ref.allowed_half_width(s, 1.8), 0.05)
    assert general(window).tobytes() == expected.tobytes()
