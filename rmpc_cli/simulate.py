"""The closed loop: controller against the nonlinear plant. No I/O, no printing, no plots."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from rmpc_cli.controllers import Controller, build_controller, model_bicycle
from rmpc_cli.controllers.base import STATUS_FAILED, STATUS_INACCURATE
from rmpc_cli.disturbances import MeasurementNoise
from rmpc_cli.plant import Bicycle, FloatArray, advance
from rmpc_cli.references.base import Reference
from rmpc_cli.run import COLUMNS, INT_COLUMNS, Run
from rmpc_cli.spec import ExperimentSpec, spec_to_data

ProgressCallback = Callable[[int, int], None]


@dataclass(frozen=True)
class SteeringLimits:
    """Projection of a command onto the steering (rad) and steering-rate (rad/s) limits."""

    max_steer: float
    max_rate: float
    ts: float

    def project(self, delta: float, previous: float) -> float:
        """The applied steering angle (rad) closest to ``delta`` within both limits.

        ``min(max(delta, previous - step), previous + step)``, then the same with
        ``-max_steer, max_steer``, written out (the builtins' semantics, NaN included).
        """
        step = self.max_rate * self.ts
        lo, hi = previous - step, previous + step
        clipped = lo if lo > delta else delta
        clipped = hi if hi < clipped else clipped
        bound = self.max_steer
        clipped = -bound if -bound > clipped else clipped
        return bound if bound < clipped else clipped


def plant_bicycle(spec: ExperimentSpec) -> Bicycle:
    """The simulated vehicle: nominal geometry with the spec's mismatch scales."""
    v, p = spec.vehicle, spec.plant
    return Bicycle(speed=v.speed * p.speed_scale, lf=v.lf, lr=v.lr * p.lr_scale)


def step_count(spec: ExperimentSpec) -> int:
    """Number of control steps of a resolved spec: ``round(duration / Ts)``, at least 1."""
    duration = spec.simulation.duration
    if duration is None:
        raise ValueError("simulation.duration must be resolved before simulating")
    return max(1, round(duration / spec.controller.ts))


def simulate(
    spec: ExperimentSpec,
    reference: Reference,
    on_step: ProgressCallback | None = None,
    controller: Controller | None = None,
) -> Run:
    """Simulate a resolved spec in closed loop and return the logged :class:`Run`.

    Row k holds the plant state at ``t_k = k Ts`` and the input applied over
    ``[t_k, t_k + Ts)``. A non-finite state ends the run early with status ``diverged``.
    """
    ctrl = controller if controller is not None else build_controller(spec)
    model = model_bicycle(spec)
    plant = plant_bicycle(spec)
    ts = spec.controller.ts
    horizon = spec.controller.horizon
    init = spec.plant.initial
    if init is None:
        raise ValueError("plant.initial must be resolved before simulating")
    limits = SteeringLimits(spec.vehicle.max_steer, spec.vehicle.max_steer_rate, ts)
    dist = spec.disturbance
    noise = MeasurementNoise(dist.output_noise_std, list(dist.noise_on), dist.output_offset,
                             dist.seed)
    tracker = reference.tracker(plant.speed)
    n_steps = step_count(spec)
    substeps, method = spec.plant.substeps, spec.plant.integrator
    rows: list[tuple[object, ...]] = []   # one per step, in COLUMNS order
    extras: list[tuple[float, ...]] = []  # one per step, in ctrl.extra_columns order

    x, y, psi = float(init.x), float(init.y), float(init.psi)
    state: FloatArray = np.array([x, y, psi])
    delta_prev = float(init.delta)
    ctrl.reset(state, model.beta_from_delta(delta_prev))
    run_status, message = "ok", ""
    start = time.perf_counter()
    for k in range(n_steps):
        t = k * ts
        mx, my, mpsi = noise.measure_xyz(x, y, psi)
        measured = np.array([mx, my, mpsi])
        result = ctrl.step(measured, tracker.window(t, measured, ts, horizon))
        delta = limits.project(model.delta_from_beta(result.beta), delta_prev)
        ctrl.applied(model.beta_from_delta(delta))
        beta = plant.beta_from_delta(delta)
        err = tracker.error(t, state)
        rows.append((k, t, x, y, psi, beta, delta, err.y_ref, my, err.error,
                     result.solve_time_s, result.status, err.x_ref, mx, mpsi, result.beta,
                     result.iterations, err.progress))
        extras.append(result.extra)
        if on_step is not None:
            on_step(k + 1, n_steps)
        x, y, psi = advance(plant, x, y, psi, beta, ts, substeps, method)
        state = np.array([x, y, psi])
        delta_prev = delta
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(psi)):
            run_status, message = "diverged", f"non-finite plant state after step {k}"
            break
    total = time.perf_counter() - start

    columns = dict(zip(COLUMNS, zip(*rows, strict=True), strict=True))
    data: dict[str, object] = {}
    for name, values in columns.items():
        if name == "status":
            data[name] = list(values)
        elif name in ("step", "iterations"):
            data[name] = np.asarray(values, dtype=np.int64)
        else:
            data[name] = np.asarray(values, dtype=float)
    for name, values in zip(ctrl.extra_columns, zip(*extras, strict=True), strict=True):
        data[name] = np.asarray(values, dtype=np.int64 if name in INT_COLUMNS else float)
    statuses = columns["status"]
    failures = sum(1 for s in statuses if s == STATUS_FAILED)
    if run_status == "ok" and failures:
        run_status = "solver_failures"
    info = {
        "solver": ctrl.solver_name,
        "total_time_s": total,
        "run_status": run_status,
        "message": message,
        "solver_failures": failures,
        "solver_inaccurate": sum(1 for s in statuses if s == STATUS_INACCURATE),
    }
    return Run(data=data, spec=spec_to_data(spec), info=info)

