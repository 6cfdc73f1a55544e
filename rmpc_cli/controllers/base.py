"""What every controller shares: weights, limits, the step record and the QP step loop.

Every MPC variant here solves the same finite-horizon problem over the slip-angle moves
``u_0..u_{m-1}`` (rad; moves after the control horizon m are blocked, ``u_i = u_{m-1}``)::

    min  sum_{i=1..p} (w_y e_i)^2 + (w_h (psi_i - th_i))^2
       + sum_{i=0..p-1} (w_u u_i)^2 + (w_du (u_i - u_{i-1}))^2
    s.t. z_{i+1} = A_i z_i + B_i u_i + c_i,  z_0 = measured,  u_{-1} = last applied input,
         |u_i| <= beta_max,  |u_i - u_{i-1}| <= dbeta_max

with ``e_i = C_i z_i - r_i`` the lateral error to the reference window. The variants differ
only in the affine model sequence ``(A_i, B_i, c_i)`` and the state ``z`` they use, which
each one builds in :meth:`HorizonController.horizon_data`.
"""

from __future__ import annotations

import dataclasses
import math
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, replace

import numpy as np

from rmpc_cli.controllers.condensed import CondensedQP
from rmpc_cli.controllers.lane import SLACK_COLUMN, LaneBound, lateral_errors, load_kernel
from rmpc_cli.controllers.qp import QPData, QPSolution, QPSolver
from rmpc_cli.model.plant import Bicycle, FloatArray
from rmpc_cli.references.base import Window, unwrap_near

STATUS_OK = "optimal"
STATUS_INACCURATE = "inaccurate"
STATUS_FAILED = "failed"


@dataclass(frozen=True)
class CostWeights:
    """Effective (post-alpha) weights, each multiplying its error before squaring.

    Attributes
    ----------
    output : float
        On the lateral error, 1/m.
    heading : float
        On the heading error, 1/rad.
    input, input_rate : float
        On beta and on beta moves, 1/rad.
    """

    output: float
    heading: float
    input: float
    input_rate: float


def scale_weights(
    output: float, heading: float, inp: float, rate: float, alpha: float, rule: str
) -> CostWeights:
    """Apply the alpha rule (docs/controllers.md, section 2).

    ``aggressive``: W_y*alpha, W_u/alpha, W_du/alpha (larger alpha is more aggressive).
    ``paper``: eqs. 13-15 literally, W_y*alpha, W_u/alpha, W_du*alpha (with W_u = 0 this
    scales the whole cost by alpha^2 and leaves the optimum unchanged). The heading weight
    is scaled like the output weight.
    """
    if rule == "paper":
        return CostWeights(output * alpha, heading * alpha, inp / alpha, rate * alpha)
    return CostWeights(output * alpha, heading * alpha, inp / alpha, rate / alpha)


@dataclass(frozen=True)
class Limits:
    """Input limits on the slip angle, from the steering limits (docs/model.md, section 5).

    Attributes
    ----------
    beta_max : float
        ``atan(l_r / (l_f + l_r) tan(max_steer))``, rad.
    dbeta_max : float
        ``l_r / (l_f + l_r) * max_steer_rate * Ts``, rad per sample: this bound on beta
        moves guarantees the bound on steering moves, since d beta / d delta >= l_r/(l_f+l_r).
    """

    beta_max: float
    dbeta_max: float

    @classmethod
    def from_vehicle(
        cls, bike: Bicycle, max_steer: float, max_steer_rate: float, ts: float
    ) -> Limits:
        """Limits for the controller's model ``bike`` at sample time ``ts`` s."""
        return cls(bike.beta_from_delta(max_steer), bike.ratio * max_steer_rate * ts)


@dataclass(frozen=True)
class StepResult:
    """One controller step.

    Attributes
    ----------
    beta : float
        Slip-angle command for the coming sample, rad (before the steering projection).
    status : str
        ``optimal``, ``inaccurate`` (solution used, but the solver flagged it) or ``failed``
        (no usable solution: the next move of the previous plan was applied).
    iterations : int
        Solver iterations (0 when unknown).
    solve_time_s : float
        Wall time of the model update and the solve, s.
    extra : tuple
        Values of the controller's :attr:`Controller.extra_columns`, in order (empty for
        the controllers that log nothing more).
    """

    beta: float
    status: str
    iterations: int
    solve_time_s: float
    extra: tuple[float, ...] = ()


class Controller(ABC):
    """The protocol the closed loop uses."""

    #: estimated slip-angle bias (rad) added to the model's input in the prediction
    slip_bias: float = 0.0
    #: estimated bias (rad) of the measured heading, added to the predicted heading
    heading_bias: float = 0.0

    def set_bias(self, slip: float, heading: float) -> None:
        """Take the estimator's disturbance estimates (rad) for the coming steps' predictions."""
        self.slip_bias = float(slip)
        self.heading_bias = float(heading)

    #: the speed (m/s) the prediction uses; None: the model's nominal speed
    speed: float | None = None

    def set_speed(self, speed: float) -> None:
        """Take the speed (m/s) the coming step predicts at: measured, or nominal or measured
        plus the estimated speed error (docs/estimation.md, "Speed: measured, not
        assumed")."""
        self.speed = float(speed)

    #: names of the extra per-step values in :attr:`StepResult.extra`, logged as
    #: trajectory.csv columns (one of :data:`rmpc_cli.results.run.EXTRA_COLUMNS`' names each)
    extra_columns: tuple[str, ...] = ()
    #: the lane bounds of the prediction (docs/lane.md); None: no lane bounds
    lane: LaneBound | None = None

    def set_lane(self, bound: LaneBound) -> None:
        """Bound the predicted lateral errors by the lane (the solver's structure must carry
        the slack penalty); each step then also logs its largest slack, ``slack_max`` (m)."""
        self.lane = bound
        load_kernel()  # the compiled soft solve (numba), before the first timed step
        if SLACK_COLUMN not in self.extra_columns:
            self.extra_columns = (*self.extra_columns, SLACK_COLUMN)

    @abstractmethod
    def reset(self, state: FloatArray, beta: float) -> None:
        """Start a run at plant state (3,) with ``beta`` (rad) the last applied input."""

    @abstractmethod
    def step(self, measured: FloatArray, window: Window) -> StepResult:
        """Compute the input for the coming sample from a measured state (3,)."""

    @abstractmethod
    def applied(self, beta: float) -> None:
        """Tell the controller the slip angle (rad, in its model) that was really applied."""

    @property
    @abstractmethod
    def solver_name(self) -> str:
        """The solver that runs (e.g. ``daqp``, ``osqp``, ``clarabel``)."""


class HorizonController(Controller):
    """Shared step loop: build the horizon data, solve the QP, fall back on failure."""

    #: index of x in the model state z (y and psi follow it)
    pos_index: int = 0
    state_dim: int = 3

    def __init__(
        self,
        bike: Bicycle,
        ts: float,
        horizon: int,
        control_horizon: int,
        weights: CostWeights,
        limits: Limits,
        solver: QPSolver,
    ) -> None:
        self.bike = bike
        self.ts = ts
        self.p = horizon
        self.m = control_horizon
        self.weights = weights
        self.limits = limits
        self.solver = solver
        self.u_prev = 0.0
        self._plan: FloatArray | None = None
        self._plan_age = 0

    @property
    def solver_name(self) -> str:
        return self.solver.name

    def reset(self, state: FloatArray, beta: float) -> None:
        self.u_prev = float(beta)
        self._plan = None
        self._plan_age = 0
        self.slip_bias = self.heading_bias = 0.0
        self.speed = None

    @property
    def speed_ratio(self) -> float:
        """The step's speed over the model's (:meth:`set_speed`; exactly 1.0 without one).

        Every increment of the Euler model is linear in the speed (``Ts V``, ``Ts V / l_r``),
        so the fast path scales its speed-dependent parts by this ratio."""
        return 1.0 if self.speed is None else self.speed / self.bike.speed

    @property
    def step_bike(self) -> Bicycle:
        """The model vehicle at the step's speed (the generic and CVXPY path's model)."""
        speed = self.speed
        return self.bike if speed is None or speed == self.bike.speed else replace(
            self.bike, speed=speed)

    def applied(self, beta: float) -> None:
        self.u_prev = float(beta)

    @abstractmethod
    def horizon_data(self, measured: FloatArray) -> tuple[FloatArray, FloatArray,
                                                          FloatArray, FloatArray]:
        """Model sequence in the local frame (origin at the measured position), with the
        slip bias (:attr:`slip_bias`) added to the model's input, at the step's speed
        (:attr:`step_bike`).

        Returns ``A`` (p, n, n), ``B`` (p, n), ``c`` (p, n), ``z0`` (n,).
        """

    def output_rows(self, measured: FloatArray, window: Window) -> tuple[FloatArray, FloatArray]:
        """Lateral-error rows ``C`` (p, n) and targets ``r`` (p, 2) = (lateral, heading)."""
        j = self.pos_index
        th = unwrap_near(window.headings, float(measured[2]))
        nx = -np.sin(th)
        ny = np.cos(th)
        rows = np.zeros((self.p, self.state_dim))
        rows[:, j] = nx
        rows[:, j + 1] = ny
        targets = np.empty((self.p, 2))
        targets[:, 0] = (nx * (window.points[:, 0] - measured[0])
                         + ny * (window.points[:, 1] - measured[1]))
        targets[:, 1] = th
        return rows, targets

    def qp_data(self, measured: FloatArray, window: Window) -> QPData:
        """The step's generic problem data: :meth:`horizon_data` and :meth:`output_rows`
        (a heading bias moves the heading targets: predicted measured heading = psi + bias)."""
        a, b, c, z0 = self.horizon_data(measured)
        rows, targets = self.output_rows(measured, window)
        if self.heading_bias:
            targets[:, 1] -= self.heading_bias
        return QPData(a=a, b=b, c=c, z0=z0, rows=rows, targets=targets, u_prev=self.u_prev)

    def condensed_matrices(self, measured: FloatArray, window: Window,
                           solver: CondensedQP) -> tuple[FloatArray, FloatArray]:
        """Condensed ``(H, f)`` of this step for ``solver`` (same side effects as
        :meth:`horizon_data`). Generic here; the controllers override it with a
        structure-exploiting build of the same matrices."""
        return solver.matrices(self.qp_data(measured, window))

    def error_maps(self, measured: FloatArray, window: Window,
                   solver: CondensedQP) -> tuple[FloatArray, FloatArray | None]:
        """The step's scaled lateral and heading error maps for ``solver`` (see
        :meth:`CondensedQP.finish`), from which :meth:`condensed_matrices` builds ``(H, f)``
        (same side effects). The controllers with a structured build override it."""
        raise NotImplementedError(f"{type(self).__name__} builds no error maps")

    def step(self, measured: FloatArray, window: Window) -> StepResult:
        if self.lane is not None:
            return self._lane_step(measured, window, self.lane)
        start = time.perf_counter()
        solver = self.solver
        if type(solver) is CondensedQP:
            # fast path: (H, f) built directly, no QPData (same problem, see condensed.py)
            hess, grad = self.condensed_matrices(measured, window, solver)
            solution = solver.solve_matrices(hess, grad, self.u_prev)
        else:
            solution = solver.solve(self.qp_data(measured, window))
        beta, status = self._accept(solution)
        elapsed = time.perf_counter() - start
        return StepResult(beta, status, solution.iterations, elapsed)

    def _lane_step(self, measured: FloatArray, window: Window, lane: LaneBound) -> StepResult:
        """:meth:`step` with the soft lane bounds (docs/lane.md); logs the largest slack."""
        start = time.perf_counter()
        bound = lane(window)
        solver = self.solver
        if type(solver) is CondensedQP:
            lat, head = self.error_maps(measured, window, solver)
            hess, grad = solver.finish(lat, head, self.u_prev)
            emap = lateral_errors(lat, solver.lat_scale)
            solution = solver.solve_soft(hess, grad, emap, bound, self.u_prev)
        else:
            data = dataclasses.replace(self.qp_data(measured, window), lane_bound=bound)
            solution = solver.solve(data)
        beta, status = self._accept(solution)
        elapsed = time.perf_counter() - start
        slack = solution.slack if status != STATUS_FAILED else math.nan
        return StepResult(beta, status, solution.iterations, elapsed, extra=(slack,))

    def _accept(self, solution: QPSolution) -> tuple[float, str]:
        u = solution.u
        if u is not None and all(map(math.isfinite, u.tolist())):
            self._plan = u
            self._plan_age = 0
            self.after_solve(solution)
            status = STATUS_OK if solution.status == STATUS_OK else STATUS_INACCURATE
            return float(u[0]), status
        # No usable solution: apply the next move of the previous plan, or hold the input.
        self._plan_age += 1
        if self._plan is not None and self._plan_age < len(self._plan):
            beta = float(self._plan[self._plan_age])
        else:
            beta = self.u_prev
        lim = self.limits
        beta = float(np.clip(beta, self.u_prev - lim.dbeta_max, self.u_prev + lim.dbeta_max))
        return float(np.clip(beta, -lim.beta_max, lim.beta_max)), STATUS_FAILED

    def after_solve(self, solution: QPSolution) -> None:
        """Hook for controllers that keep the plan (e.g. trajectory linearization)."""

    @property
    def plan(self) -> FloatArray | None:
        """The latest accepted move plan (m,), rad."""
        return self._plan

    #: the prediction model of :meth:`predicted_positions`: ``affine``, the model sequence
    #: of :meth:`horizon_data`; ``euler``, the Euler bicycle itself (nmpc's NLP)
    prediction: str = "affine"

    def predicted_positions(self, measured: FloatArray, plan: FloatArray) -> FloatArray:
        """The positions this step's prediction model gives under the moves ``plan`` (m,),
        rad (blocked after m), from ``measured`` (3,): shape (p + 1, 2), m, global frame,
        row 0 the measured position, row i the prediction i steps ahead.

        Call it on a copy (``copy.copy``) of the controller taken just before its step, with
        the plan that step accepted: the model of a step depends on the state the step starts
        from (the last input, the previous plan, velocity's last measurement, the biases),
        which the step updates, and :meth:`horizon_data` may update it too (on the copy).
        """
        moves = np.asarray(plan, dtype=float)[np.minimum(np.arange(self.p), self.m - 1)]
        out = np.empty((self.p + 1, 2))
        out[0] = 0.0
        if self.prediction == "euler":  # the model's input is the move plus the slip bias
            s = local_state(measured)
            for i in range(self.p):
                s = self.bike.euler(s, float(moves[i]) + self.slip_bias, self.ts)
                out[i + 1] = s[:2]
        else:
            a, b, c, z = self.horizon_data(measured)
            j = self.pos_index
            for i in range(self.p):
                z = a[i] @ z + b[i] * moves[i] + c[i]
                out[i + 1] = z[j:j + 2]
        out += np.asarray(measured, dtype=float)[:2]
        return out


def local_state(measured: FloatArray) -> FloatArray:
    """The measured state in the local frame: position at the origin, heading kept (3,)."""
    return np.array([0.0, 0.0, float(measured[2])])


def wrap(angle: float) -> float:
    """Angle (rad) wrapped to [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi
