"""Run metrics (docs/results.md, section 3), computed from a :class:`Run` alone."""

from __future__ import annotations

from typing import Any

import numpy as np

from rmpc_cli.run import Run

METRIC_KEYS = (
    "ssd_m2", "rms_error_m", "max_abs_error_m", "steps", "solver_failures",
    "solver_inaccurate", "max_steer_rate_rad_s", "time_per_iteration_s", "median_step_s",
    "p95_step_s", "max_step_s", "first_step_s", "total_time_s", "realtime_factor",
    "path_end_s",
)


def compute_metrics(run: Run) -> dict[str, Any]:
    """Every metric of docs/results.md, section 3, plus run facts (status, solver).

    Tracking metrics use the logged ``error`` (true plant position). The steering rate
    counts the first step from ``plant.initial.delta``. Step timings are over steps 1..
    (step 0 pays the setup and is ``first_step_s``).
    """
    err = run.column("error")
    delta = run.column("delta")
    ts = float(run.spec["controller"]["ts"])
    delta0 = float(run.spec["plant"]["initial"]["delta"])
    rates = np.abs(np.diff(np.concatenate([[delta0], delta]))) / ts
    times = run.column("solve_time_s")
    later = times[1:] if len(times) > 1 else times
    statuses = list(run.data["status"])
    total = float(run.info.get("total_time_s", float(np.sum(times))))
    simulated = run.steps * ts
    return {
        "ssd_m2": float(np.sum(err**2)),
        "rms_error_m": float(np.sqrt(np.mean(err**2))) if len(err) else 0.0,
        "max_abs_error_m": float(np.max(np.abs(err))) if len(err) else 0.0,
        "steps": run.steps,
        "solver_failures": statuses.count("failed"),
        "solver_inaccurate": statuses.count("inaccurate"),
        "max_steer_rate_rad_s": float(np.max(rates)) if len(rates) else 0.0,
        "time_per_iteration_s": float(np.mean(later)) if len(later) else 0.0,
        "median_step_s": float(np.median(later)) if len(later) else 0.0,
        "p95_step_s": float(np.percentile(later, 95)) if len(later) else 0.0,
        "max_step_s": float(np.max(later)) if len(later) else 0.0,
        "first_step_s": float(times[0]) if len(times) else 0.0,
        "total_time_s": total,
        "realtime_factor": simulated / total if total > 0 else None,
        "path_end_s": path_end_time(run),
        "status": run.info.get("run_status", "ok"),
        "solver": run.info.get("solver", ""),
        "controller": run.spec["controller"]["model"],
    }


def path_end_time(run: Run) -> float | None:
    """When the run drove past the end of its open path: the first logged ``t`` (s) whose
    ``progress`` exceeds the path's length (``run.info["path_end_m"]``, m); None if it never
    did, and for a signal or a closed path (which has no end)."""
    end = run.info.get("path_end_m")
    if end is None or not run.steps:
        return None
    past = np.flatnonzero(run.column("progress") > end)
    return float(run.column("t")[past[0]]) if past.size else None
