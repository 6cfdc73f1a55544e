"""The one validation of a run (docs/limits.md): every check, before anything runs.

:func:`check_point` takes a parsed spec mapping (one sweep point, or the spec itself) and does
everything a run would refuse later: the schema, the name, the data-file policy, the step
limit, building the reference, the initial steering angle against the steering limit, and
building the controller (solver availability, a model not available). ``rmpc validate``,
``run``, ``sweep`` and ``reproduce`` all go through it (sweeps via
:func:`rmpc_cli.sweep.plan`), so what one refuses, the others refuse, and with the same lines.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rmpc_cli.controllers import build_controller
from rmpc_cli.errors import SpecError, UserError
from rmpc_cli.experiment import Resolved, resolve
from rmpc_cli.files import FileProblem, data_file, short
from rmpc_cli.limits import MAX_STEPS, MAX_SWEEP_RUNS
from rmpc_cli.spec import ExperimentSpec, Locator, WaypointsRef, validate_data

#: numeric trouble while building from the user's numbers is the input's fault
_NUMERIC = (ArithmeticError, ValueError, np.linalg.LinAlgError)


def _steps(duration: float, ts: float) -> float:
    ratio = duration / ts
    return float(round(ratio)) if math.isfinite(ratio) else math.inf


def _check_steps(spec: ExperimentSpec, locator: Locator, defaulted: bool) -> None:
    duration = spec.simulation.duration
    if duration is None:
        return
    steps = _steps(duration, spec.controller.ts)
    if steps > MAX_STEPS:
        # a default duration is the user's through ts (or the speed on a path): name ts
        key, what = (("controller.ts", "the default simulation.duration") if defaulted
                     else ("simulation.duration", "simulation.duration"))
        raise SpecError(locator.problem(
            key, f"{what} {duration:g} s at controller.ts {spec.controller.ts:g} s is "
                 f"{steps:g} steps; the limit is {MAX_STEPS} steps"))


def _build(stage: str, locator: Locator, job: Any) -> Any:
    """Run ``job()``; a user error or numeric failure becomes lines placed at ``stage``."""
    try:
        with np.errstate(over="raise", invalid="raise", divide="raise"):
            return job()
    except UserError as exc:
        raise SpecError([locator.adopt(line, stage) for line in exc.problems]) from None
    except _NUMERIC as exc:
        raise SpecError(locator.problem(
            stage, f"cannot be built from these values ({type(exc).__name__}: "
                   f"{short(str(exc))})")) from None


def check_point(data: dict[str, Any], base_dir: Path, locator: Locator,
                allowed: Sequence[Path] = ()) -> Resolved:
    """Validate one run's spec mapping completely and resolve it (see :func:`check`)."""
    return check(data, base_dir, locator, allowed)[1]


def check(data: dict[str, Any], base_dir: Path, locator: Locator,
          allowed: Sequence[Path] = ()) -> tuple[ExperimentSpec, Resolved]:
    """Validate one run's spec mapping completely: the spec, and the spec resolved.

    Parameters
    ----------
    data : dict
        The spec mapping (overrides and sweep values applied).
    base_dir : Path
        The spec file's folder (data files are relative to it).
    locator : Locator
        Where each key came from, for the messages.
    allowed : sequence of Path
        Extra folders data files may be read from (``--allow-dir``).

    Returns
    -------
    ExperimentSpec
        The validated spec (defaults that depend on the reference left unresolved).
    Resolved
        The resolved spec and its reference.

    Raises
    ------
    SpecError
        One line per problem, ``place: key: message``; nothing has run.
    """
    spec = validate_data(data, locator=locator)
    if isinstance(spec.reference, WaypointsRef):
        try:
            data_file(base_dir, spec.reference.file, allowed)
        except FileProblem as exc:
            raise SpecError(locator.problem("reference.file", exc.reason)) from None
    _check_steps(spec, locator, defaulted=False)
    stage = "reference.file" if isinstance(spec.reference, WaypointsRef) else "reference"
    resolved: Resolved = _build(stage, locator, lambda: resolve(spec, base_dir))
    if spec.simulation.duration is None:
        _check_steps(resolved.spec, locator, defaulted=True)
    initial = spec.plant.initial
    if initial is not None and abs(initial.delta) > spec.vehicle.max_steer:
        raise SpecError(locator.problem(
            "plant.initial.delta", f"{initial.delta:g} rad is beyond vehicle.max_steer "
            f"({spec.vehicle.max_steer:g} rad)"))
    _build("controller", locator, lambda: build_controller(resolved.spec))
    return spec, resolved


def check_grid_size(counts: Sequence[int], max_runs: int | None, where: str) -> None:
    """Refuse a grid of more than ``max_runs`` (default MAX_SWEEP_RUNS) points before it is
    expanded; ``counts`` are the value counts of the swept parameters."""
    limit = MAX_SWEEP_RUNS if max_runs is None else max_runs
    total = math.prod(counts)
    if total > limit:
        raise SpecError(f"{where}: sweep: the grid has {total} points, over the limit of {limit} "
                        "(raise it with rmpc sweep --max-runs N)")
