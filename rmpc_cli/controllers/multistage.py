"""``position`` with ``controller.robust``: multi-stage (scenario-tree) robust MPC.

Each scenario of the tree (:mod:`rmpc_cli.controllers.scenarios`) predicts with its own
Euler bicycle (its l_r, its speed and slip offset) linearized as ``position`` does: at the
measured state and the last input (``linearize: current``) or along its own predicted
trajectory, the previous step's plan of that scenario shifted by one (``trajectory``). The
command ``u`` enters each scenario's model through its steering map, linearized at the same
point: ``beta_s ~ g_s(ub) + g_s'(ub) (u - ub) + slip_offset_s + d`` (``d`` the filter's
slip bias). The fast path builds every scenario's error maps at once (the kernels'
formulas batched over the scenarios, :meth:`MultiStagePosition.point_maps`, or
:class:`~rmpc_cli.controllers.treeresiduals.TreeResiduals` along the plans; one scenario by
the nominal kernel, :class:`~rmpc_cli.controllers.kernels.PositionKernel`, one per l_r, the
speed as a ratio, the linearized steering map as the input's deviation map) and solves the
tree's QP
(:class:`~rmpc_cli.controllers.treeqp.TreeQP`); a CVXPY solver solves the same problem from
each scenario's affine model (:class:`~rmpc_cli.controllers.treecvxpy.CvxpyTreeQP`). The
applied move is the shared first move. A tree of one nominal scenario is the nominal
controller (docs/multistage.md).
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any

import numpy as np

from rmpc_cli.controllers.base import STATUS_FAILED, HorizonController, StepResult, local_state
from rmpc_cli.controllers.condensed import CondensedQP
from rmpc_cli.controllers.kernels import PositionKernel, normal_offset
from rmpc_cli.controllers.position import PositionMPC
from rmpc_cli.controllers.qp import QPData, QPSolution
from rmpc_cli.controllers.scenarios import Scenario, ScenarioTree, SteeringMap
from rmpc_cli.controllers.treecvxpy import CvxpyTreeQP, conic_solvers
from rmpc_cli.controllers.treeqp import TreeQP
from rmpc_cli.controllers.treeresiduals import TreeResiduals
from rmpc_cli.errors import SpecError
from rmpc_cli.model.plant import FloatArray
from rmpc_cli.references.base import Window, unwrap_near


class TreeController(HorizonController):
    """What every multi-stage controller shares: its tree, the scenarios' models and the
    tree's plan. Mixed into a nominal controller class (``position``, ``nmpc``)."""

    tree: ScenarioTree | None = None
    objective = "mean"
    #: the tree's unknowns of the last accepted solution (n,), rad
    tree_plan: FloatArray | None = None

    def set_scenarios(self, scenarios: list[Scenario], weights: FloatArray,
                      robust_horizon: int, objective: str) -> None:
        """Take the tree: the scenarios (grid order), their normalized weights, the robust
        horizon and the objective (``mean`` or ``worst``)."""
        self.tree = ScenarioTree(scenarios, weights, self.m, robust_horizon)
        self.objective = objective
        self._bikes = [sc.bike(self.bike) for sc in scenarios]
        self._steer = [SteeringMap(self.bike, b) for b in self._bikes]
        self._offsets = np.array([sc.slip_offset for sc in scenarios])
        self._speeds = np.array([sc.speed_scale for sc in scenarios])

    @property
    def engaged(self) -> bool:
        """Whether the tree runs (a tree of one nominal scenario is the nominal controller)."""
        return self.tree is not None and not self.tree.trivial

    def reset(self, state: FloatArray, beta: float) -> None:
        super().reset(state, beta)
        self.tree_plan = None
        qp = self.tree_qp()
        if qp is not None and qp.split is not None:
            qp.split.reset()  # a run starts from nothing kept (bit for bit reproducible)

    def tree_qp(self) -> TreeQP | None:
        """The fast path's tree QP (None on another solver)."""
        return None

    def scenario_plans(self) -> FloatArray:
        """Every scenario's moves (S, m) of the last accepted tree plan (the last input held
        before there is one), rad."""
        tree = self.tree
        assert tree is not None
        if self.tree_plan is None:
            return np.full((tree.S, tree.m), self.u_prev)
        return tree.moves(self.tree_plan)

    def scenario_speed(self, s: int) -> float:
        """Scenario s's speed over the model's: its scale times the step's ratio."""
        return float(self._speeds[s]) * self.speed_ratio

    def _accept_tree(self, solution: QPSolution) -> tuple[float, str]:
        """Accept a tree solution (its ``u`` the unknowns): the plan is the representative
        scenario's moves, the applied move the shared first one."""
        tree = self.tree
        assert tree is not None
        x = solution.u
        if x is not None and all(map(math.isfinite, x.tolist())):
            self.tree_plan = x
            plan = x[tree.index[tree.representative]]
            return self._accept(dataclasses.replace(solution, u=plan))
        return self._accept(solution)

    def scenario_model(self, s: int, measured: FloatArray) -> tuple[FloatArray, FloatArray,
                                                                   FloatArray, FloatArray]:
        """Scenario s's affine model in the command (local frame): ``A`` (p, 3, 3), ``B``
        (p, 3), ``c`` (p, 3), ``z0`` (3,), linearized as the step does (its l_r and speed,
        its slip offset plus the filter's slip bias, the steering map linearized at the
        same commands)."""
        tree = self.tree
        assert tree is not None
        sc_bike = self._bikes[s]
        speed = self.bike.speed * self.scenario_speed(s)
        bike = sc_bike if speed == sc_bike.speed else dataclasses.replace(sc_bike, speed=speed)
        commands = self.nominal_commands(s)
        steer = self._steer[s]
        bias = float(self._offsets[s]) + self.slip_bias
        model_in = (commands if steer.identity else steer(commands)) + bias
        slope = np.ones(self.p) if steer.identity else steer.slope(commands)
        z0 = local_state(measured)
        a = np.empty((self.p, 3, 3))
        b = np.empty((self.p, 3))
        c = np.empty((self.p, 3))
        z = z0
        along = self.along_plan()
        for i in range(self.p):
            a[i], b[i], c[i] = bike.affine(z, float(model_in[i]), self.ts)
            if along:
                z = bike.euler(z, float(model_in[i]), self.ts)
        c += b * (model_in - slope * commands)[:, None]
        b *= slope[:, None]
        return a, b, c, z0

    def along_plan(self) -> bool:
        """Whether each scenario is linearized along its plan (else at the measured state
        and the last input for the whole horizon)."""
        return True

    def nominal_commands(self, s: int) -> FloatArray:
        """Scenario s's nominal commands over the horizon (p,), rad: its plan shifted by one
        (the last move held), or the last input before there is a plan."""
        moves = self.scenario_plans()[s]
        shift = np.minimum(np.arange(self.p) + 1, self.m - 1)
        return moves[shift] if self.tree_plan is not None else np.full(self.p, self.u_prev)

    def scenario_positions(self, measured: FloatArray,
                           tree_plan: FloatArray) -> FloatArray:
        """Every scenario's predicted positions (S, p + 1, 2), m, global frame, under its own
        moves of ``tree_plan`` (n,), by its own step model (call it on a copy taken before
        the step, as :meth:`predicted_positions`)."""
        tree = self.tree
        assert tree is not None
        out = np.empty((tree.S, self.p + 1, 2))
        blocked = np.minimum(np.arange(self.p), self.m - 1)
        for s in range(tree.S):
            moves = tree.moves(tree_plan)[s][blocked]
            a, b, c, z = self.scenario_model(s, measured)
            out[s, 0] = 0.0
            for i in range(self.p):
                z = a[i] @ z + b[i] * moves[i] + c[i]
                out[s, i + 1] = z[:2]
        out += np.asarray(measured, dtype=float)[:2]
        return out

    def predicted_positions(self, measured: FloatArray, plan: FloatArray) -> FloatArray:
        """The representative scenario's (nearest the nominal model) predicted positions
        (p + 1, 2) under the moves ``plan`` (m,): the tree's answer to the figures'
        question (without a tree, the nominal model's)."""
        tree = self.tree
        if tree is None:
            raise NotImplementedError("a controller without a tree")
        a, b, c, z = self.scenario_model(tree.representative, measured)
        moves = np.asarray(plan, dtype=float)[np.minimum(np.arange(self.p), self.m - 1)]
        out = np.empty((self.p + 1, 2))
        out[0] = 0.0
        for i in range(self.p):
            z = a[i] @ z + b[i] * moves[i] + c[i]
            out[i + 1] = z[:2]
        out += np.asarray(measured, dtype=float)[:2]
        return out


class MultiStagePosition(TreeController, PositionMPC):
    """``position`` over a scenario tree (see the module docstring)."""

    def set_scenarios(self, scenarios: list[Scenario], weights: FloatArray,
                      robust_horizon: int, objective: str) -> None:
        super().set_scenarios(scenarios, weights, robust_horizon, objective)
        tree = self.tree
        assert tree is not None
        self._kernels: dict[float, PositionKernel] = {}
        self._residuals: TreeResiduals | None = None
        self._tree_qp: TreeQP | None = None
        self._cvx: CvxpyTreeQP | None = None
        solver = self.solver
        if tree.trivial:
            return  # the nominal controller runs (and numba is not imported)
        if isinstance(solver, CondensedQP):
            self._tree_qp = TreeQP(solver, tree, objective)
        else:
            structure: Any = getattr(solver, "structure", None)
            name = solver.name
            if objective == "worst" and tree.S > 1 and name not in conic_solvers():
                raise SpecError(
                    f"controller.solver: objective worst is a second-order cone program;"
                    f" {name} solves QPs only: use default or one of "
                    + ", ".join(conic_solvers()))
            self._cvx = CvxpyTreeQP(structure, tree, objective, name)

    def along_plan(self) -> bool:
        return self.linearize == "trajectory"

    def tree_qp(self) -> TreeQP | None:
        return getattr(self, "_tree_qp", None)

    def nominal_commands(self, s: int) -> FloatArray:
        if self.linearize != "trajectory":
            return np.full(self.p, self.u_prev)
        return super().nominal_commands(s)

    def _kernel_for(self, s: int, solver: CondensedQP) -> PositionKernel:
        """The kernel of scenario s's l_r (the speed enters as a ratio)."""
        assert self.tree is not None
        key = self.tree.scenarios[s].lr_scale
        kernel = self._kernels.get(key)
        if kernel is None or kernel.qp is not solver:
            kernel = self._kernels[key] = PositionKernel(self._hz, self._bikes[s], self.ts,
                                                         solver)
        return kernel

    def step_maps(self, measured: FloatArray, window: Window, solver: CondensedQP,
                  ) -> list[tuple[FloatArray, FloatArray | None]] | FloatArray:
        """The step's error maps of every scenario: along its plan, batched
        (:class:`~rmpc_cli.controllers.treenmpc.TreeResiduals` at its shifted plan: the same
        linearization), or at the measured state, batched (:meth:`point_maps`; one
        scenario: by the kernel, :meth:`scenario_maps`)."""
        if self.linearize != "trajectory":
            assert self.tree is not None
            if self.tree.S > 1:
                return self.point_maps(measured, window, solver)
            return self.scenario_maps(measured, window, solver)
        res = self._residuals
        if res is None or res.lat_scale != solver.lat_scale:
            assert self.tree is not None
            res = self._residuals = TreeResiduals(self._hz, self.bike, self.ts, self.weights,
                                                  solver, self.tree)
        res.prepare(measured, window, self.u_prev, self.slip_bias, self.heading_bias,
                    self.speed_ratio)
        plans = self.scenario_plans()
        shift = np.minimum(np.arange(self.m) + 1, self.m - 1)
        return res.maps_at(plans[:, shift] if self.tree_plan is not None else plans)

    def point_maps(self, measured: FloatArray, window: Window, solver: CondensedQP,
                   ) -> FloatArray:
        """Every scenario's scaled error maps (S, p or 2p, m + 1), linearized at the measured
        state and the last input (``linearize: current``), in a few batched operations:
        :meth:`PositionKernel.point_maps` for every scenario at once. Scenario s's model
        input deviates from its value at the last input by ``dw_i = g_s' (u_i - u_prev)``
        (``g_s`` its steering map, the identity at the nominal l_r), so with ``base = [-u_prev,
        M]`` (M the blocking map) its maps are ``g_s'`` times the kernel's maps of ``base``
        at its own ``kr_s``, speed ratio and linearization input ``g_s(u_prev) + o_s + d``."""
        tree = self.tree
        assert tree is not None
        hz = self._hz
        p = self.p
        u_prev = self.u_prev
        tv = self.ts * self.bike.speed
        lat_scale, head_scale = solver.lat_scale, solver.head_scale
        ratio = self._speeds * self.speed_ratio                          # (S,)
        kr = np.array([tv / b.lr for b in self._bikes]) * ratio          # (S,)
        gain = np.array([1.0 if g.identity else float(g.slope(np.array(u_prev)))
                         for g in self._steer])                          # g_s' (S,)
        mapped = np.array([u_prev if g.identity else float(g(np.array(u_prev)))
                           for g in self._steer])
        u_lin = mapped + self._offsets + self.slip_bias                  # (S,)
        base = hz.augmented(hz.blocking)
        base[:, 0] = -u_prev
        strict = np.dot(hz.strict, base)                                 # (p, m + 1)
        tvl = hz.lower * (tv * lat_scale)
        b = kr * np.cos(u_lin)                                           # (S,)
        rise = hz.steps * (kr * np.sin(u_lin))[:, None]                  # (S, p + 1)
        psi0 = float(measured[2])
        th = window.headings
        dh = (psi0 + u_lin)[:, None] - th                                # (S, p)
        # phi = g' (b strict + base), its free column plus the rise; lat = tvl phi
        lat_base = np.dot(tvl, base)
        lat_strict = np.dot(tvl, strict)
        rows = 2 * p if head_scale > 0 else p
        out = np.empty((tree.S, rows, self.m + 1))
        lat = out[:, :p]
        np.multiply((gain * b)[:, None, None], lat_strict, out=lat)
        lat += gain[:, None, None] * lat_base
        lat[:, :, 0] += np.dot(rise[:, :-1], tvl.T)
        lat *= (ratio[:, None] * np.cos(dh))[:, :, None]
        off, _, _ = normal_offset(window, measured)
        off *= lat_scale
        lat[:, :, 0] += off + (ratio[:, None] * (hz.count * (tv * lat_scale))) * np.sin(dh)
        if head_scale > 0:
            # head = g' b (strict + base), its free column the free headings minus the
            # reference headings
            head = out[:, p:]
            np.multiply((gain * b)[:, None, None], strict + base, out=head)
            free = rise[:, 1:] + psi0
            if self.heading_bias:
                free = free + self.heading_bias
            head[:, :, 0] += free - unwrap_near(th, psi0)
            head *= head_scale
        return out

    def scenario_maps(self, measured: FloatArray, window: Window,
                      solver: CondensedQP) -> list[tuple[FloatArray, FloatArray | None]]:
        """Every scenario's scaled lateral and heading error maps (p, m + 1) of this step."""
        tree = self.tree
        assert tree is not None
        psi0 = float(measured[2])
        hbias = self.heading_bias
        maps = []
        trajectory = self.linearize == "trajectory"
        blocking = self._hz.blocking
        for s in range(tree.S):
            kernel = self._kernel_for(s, solver)
            bias = float(self._offsets[s]) + self.slip_bias
            ratio = self.scenario_speed(s)
            steer = self._steer[s]
            commands = self.nominal_commands(s)
            if steer.identity:
                if trajectory:
                    nominal = commands + bias if bias else commands
                    maps.append(kernel.trajectory_maps(psi0, nominal, window, measured, bias,
                                                       hbias, ratio))
                else:
                    u_lin = self.u_prev + bias if bias else self.u_prev
                    maps.append(kernel.point_maps(psi0, u_lin, psi0, window, measured, bias,
                                                  hbias, ratio))
                continue
            slope = steer.slope(commands)
            deviation = np.empty((self.p, self.m + 1))
            deviation[:, 0] = -slope * commands
            deviation[:, 1:] = slope[:, None] * blocking
            model_in = steer(commands) + bias
            if trajectory:
                maps.append(kernel.trajectory_maps(psi0, model_in, window, measured, 0.0,
                                                   hbias, ratio, deviation))
            else:
                maps.append(kernel.point_maps(psi0, float(model_in[0]), psi0, window,
                                              measured, 0.0, hbias, ratio, deviation))
        return maps

    def scenario_data(self, s: int, measured: FloatArray, window: Window) -> QPData:
        """Scenario s's generic problem data (its affine model, the step's window)."""
        a, b, c, z0 = self.scenario_model(s, measured)
        rows, targets = self.output_rows(measured, window)
        if self.heading_bias:
            targets[:, 1] -= self.heading_bias
        return QPData(a=a, b=b, c=c, z0=z0, rows=rows, targets=targets, u_prev=self.u_prev)

    def horizon_data(self, measured: FloatArray) -> tuple[FloatArray, FloatArray,
                                                          FloatArray, FloatArray]:
        if not self.engaged:
            return super().horizon_data(measured)
        assert self.tree is not None
        return self.scenario_model(self.tree.representative, measured)

    def step(self, measured: FloatArray, window: Window) -> StepResult:
        if not self.engaged:
            return super().step(measured, window)
        start = time.perf_counter()
        bound = self.lane(window) if self.lane is not None else None
        solver = self.solver
        if isinstance(solver, CondensedQP):
            assert self._tree_qp is not None
            solution = self._tree_qp.solve(self.step_maps(measured, window, solver),
                                           self.u_prev, bound)[0]
        else:
            assert self._cvx is not None
            assert self.tree is not None
            data = [self.scenario_data(s, measured, window) for s in range(self.tree.S)]
            solution = self._cvx.solve(data, bound)
        beta, status = self._accept_tree(solution)
        elapsed = time.perf_counter() - start
        if self.lane is None:
            return StepResult(beta, status, solution.iterations, elapsed)
        slack = solution.slack if status != STATUS_FAILED else math.nan
        return StepResult(beta, status, solution.iterations, elapsed, extra=(slack,))


__all__ = ["MultiStagePosition", "TreeController"]
