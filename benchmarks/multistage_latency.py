"""Per-step latency of multi-stage (scenario-tree) robust MPC (docs/multistage.md, section 6).

The median closed-loop step (what the run logs as ``solve_time_s``: the scenarios' maps,
the tree's QP build and its DAQP solves) at p = 20, m = 5, ts 0.05 on the double lane change
under noise 0.05, for S = 1, 3, 9, 27, 81 scenarios of ``position`` (both linearizations)
and ``nmpc`` (SQP), against the nominal controller measured in the same run, with the
issue's targets: S = 9 at most 12x the nominal step and at most 360 us, S = 81 below 5 ms.
Every tree controller runs once before anything is timed, so that numba's kernels
(rmpc_cli/controllers/treekernels.py) are compiled or loaded from its cache (the seconds
that took are printed).
A second table says where the time goes (the share of each stage, S = 9 and 81, and inside
the mean QP's decomposition over the scenarios where it runs, S >= 16). Every
controller runs the same steps; timings are wall clock on a shared machine, the CPU time per
step is printed beside them.

Run ``python benchmarks/multistage_latency.py [--duration S] [--quick]``. do-mpc (the
anchor, timed by ``benchmarks/do_mpc_nlp.py``) is printed when it is installed.
"""

from __future__ import annotations

import argparse
import importlib.util
import platform
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import daqp
import numpy as np

from rmpc_cli.config.loading import validate_data
from rmpc_cli.controllers import multistage as ms
from rmpc_cli.controllers import treeqp, treeresiduals, treesplit, worst
from rmpc_cli.execution.experiment import resolve
from rmpc_cli.loop.simulate import simulate

WARMUP = 20
TARGET_S9_RATIO = 12.0
TARGET_S9_US = 360.0
TARGET_S81_MS = 5.0
COUNTS = (1, 3, 9, 27, 81)
CONTROLLERS: dict[str, dict[str, Any]] = {
    "position/current": {"model": "position", "linearize": "current"},
    "position/trajectory": {"model": "position", "linearize": "trajectory"},
    "nmpc/sqp": {"model": "nmpc"},
}
#: do-mpc's multi-stage NMPC (IPOPT) on this machine, ms per step, for 1/9/27/81 scenarios
#: (the issue's measurement; benchmarks/do_mpc_nlp.py re-times it when do-mpc is installed)
DO_MPC_MS = {1: 12.7, 9: 36.0, 27: 119.0, 81: 347.0}


def grid(count: int) -> dict[str, Any]:
    """A ``controller.robust`` block of ``count`` scenarios (1: one non-nominal scenario, so
    the tree runs; 81: 9 l_r x 3 speeds x 3 slip offsets)."""
    lr = {1: [1.1], 3: [0.8, 1.0, 1.2], 9: [0.8, 1.0, 1.2], 27: [0.8, 1.0, 1.2],
          81: [0.8, 0.85, 0.9, 0.95, 1.0, 1.05, 1.1, 1.15, 1.2]}[count]
    speed = [1.0] if count < 9 else [0.9, 1.0, 1.1]
    slip = [0.0] if count < 27 else [-0.01, 0.0, 0.01]
    return {"lr_scale": lr, "speed_scale": speed, "slip_offset": slip}


def run_once(controller: dict[str, Any], duration: float) -> tuple[float, float, int]:
    """The median step (s) after the warm-up, the CPU time per step (s) and the steps."""
    data = {"name": "bench", "controller": {"ts": 0.05, "horizon": 20, "control_horizon": 5,
                                            **controller},
            "reference": {"shape": "double_lane_change"},
            "plant": {"lr_scale": 1.2}, "disturbance": {"output_noise_std": 0.05, "seed": 1},
            "simulation": {"duration": duration}}
    resolved = resolve(validate_data(data), Path())
    cpu = time.process_time()
    run = simulate(resolved.spec, resolved.reference)
    cpu = time.process_time() - cpu
    steps = run.column("solve_time_s")[WARMUP:]
    assert run.info["run_status"] == "ok", run.info
    return float(np.median(steps)), cpu / run.steps, run.steps


class Stages:
    """Wall time per stage: wraps the tree's functions with timers (for the second table)."""

    def __init__(self) -> None:
        self.total: dict[str, float] = defaultdict(float)
        self._undo: list[Callable[[], None]] = []

    def wrap(self, owner: Any, name: str, label: str) -> None:
        inner = getattr(owner, name)
        total = self.total

        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return inner(*args, **kwargs)
            finally:
                total[label] += time.perf_counter() - t0

        setattr(owner, name, timed)
        self._undo.append(lambda: setattr(owner, name, inner))

    def undo(self) -> None:
        for f in reversed(self._undo):
            f()
        self._undo.clear()


class TimedDAQP:
    """Stands in for the ``daqp`` module inside :mod:`treesplit`: times its solves."""

    def __init__(self, total: dict[str, float], label: str) -> None:
        self._total, self._label = total, label

    def solve(self, *args: Any, **kwargs: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return daqp.solve(*args, **kwargs)
        finally:
            self._total[self._label] += time.perf_counter() - t0


def where(controller: dict[str, Any], count: int, duration: float,
          ) -> tuple[dict[str, float], dict[str, float]]:
    """The share (%) of each stage of the step, and 'other' (the Python in between); and
    the shares inside the decomposed mean QP (:class:`treesplit.SplitMean`) when it ran."""
    st = Stages()
    inner = Stages()
    inner.wrap(treesplit.SplitMean, "prepare", "H_s^-1 and Schur complements")
    inner.wrap(treesplit.SplitMean, "_duals", "pieces: KKT solves (batched)")
    inner.wrap(treesplit.SplitMean, "_ends", "pieces: their ends (batched)")
    label = "DAQP, one scenario QP at a time"
    treesplit.daqp = TimedDAQP(inner.total, label)  # type: ignore[assignment]
    inner._undo.append(lambda: setattr(treesplit, "daqp", daqp))
    st.wrap(treesplit.SplitMean, "solve", "decomposed mean QP (treesplit)")
    st.wrap(treeresiduals.TreeResiduals, "maps_at", "maps (compiled)")
    st.wrap(treeresiduals.TreeResiduals, "point", "maps + blocks + costs (compiled)")
    st.wrap(treeqp.TreeQP, "unbounded", "bound-free minimum (compiled)")
    st.wrap(ms.MultiStagePosition, "scenario_maps", "maps (kernels, per scenario)")
    st.wrap(ms.MultiStagePosition, "point_maps", "maps (batched, at the measured state)")
    st.wrap(treeqp.TreeQP, "stacked_blocks", "blocks H_s, f_s (compiled)")
    st.wrap(treeqp.TreeQP, "blocks", "blocks H_s, f_s")
    st.wrap(treeqp.TreeQP, "assemble", "assemble H, f (compiled)")
    st.wrap(treeqp.TreeQP, "solve_mean", "DAQP (mean QP)")
    st.wrap(worst.WorstCase, "solve", "worst-case SQP")
    st.wrap(treeresiduals.TreeResiduals, "costs", "line search (true costs)")
    data = {"name": "bench", "controller": {"ts": 0.05, "horizon": 20, "control_horizon": 5,
                                            **controller, "robust": grid(count)},
            "reference": {"shape": "double_lane_change"},
            "plant": {"lr_scale": 1.2}, "disturbance": {"output_noise_std": 0.05, "seed": 1},
            "simulation": {"duration": duration}}
    resolved = resolve(validate_data(data), Path())
    try:
        run = simulate(resolved.spec, resolved.reference)
    finally:
        st.undo()
        inner.undo()
    step_total = float(np.sum(run.column("solve_time_s")))
    shares = {k: 100.0 * v / step_total for k, v in st.total.items() if v > 0}
    shares["other (Python glue, copies)"] = max(100.0 - sum(shares.values()), 0.0)
    split_total = st.total.get("decomposed mean QP (treesplit)", 0.0)
    parts: dict[str, float] = {}
    if split_total > 0:
        parts = {k: 100.0 * v / split_total for k, v in inner.total.items() if v > 0}
        parts["other (bookkeeping, the search)"] = max(100.0 - sum(parts.values()), 0.0)
    return shares, parts


def warm_up() -> float:
    """Run every tree controller once (a 9-scenario and an 81-scenario tree, both
    objectives' code paths) so that the compiled kernels are compiled or loaded from
    numba's cache before anything is timed; the seconds that took."""
    t0 = time.perf_counter()
    for block in CONTROLLERS.values():
        for count in (9, 81):
            run_once({**block, "robust": grid(count)}, 0.2 + WARMUP * 0.05)
    return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=8.0, help="seconds per run")
    parser.add_argument("--quick", action="store_true", help="2 s runs (a smoke test)")
    args = parser.parse_args()
    duration = 2.0 if args.quick else args.duration
    print(f"# multi-stage step latency: p = 20, m = 5, ts 0.05, DLC, noise 0.05, plant l_r x"
          f" 1.2, {duration:g} s runs (median after {WARMUP} steps)")
    print(f"# {platform.processor() or platform.machine()}, python"
          f" {platform.python_version()}")
    print(f"# warm-up (the kernels compiled, or loaded from numba's cache): {warm_up():.1f} s")
    print("| controller | S | unknowns | median step (us) | x nominal | CPU per step (us) |")
    print("|---|---|---|---|---|---|")
    failures = []
    for label, block in CONTROLLERS.items():
        nominal, cpu, _ = run_once(block, duration)
        print(f"| {label} nominal | - | 5 | {1e6 * nominal:.0f} | 1.0 | {1e6 * cpu:.0f} |")
        for count in COUNTS:
            med, cpu, _ = run_once({**block, "robust": grid(count)}, duration)
            n = 1 + count * 4
            print(f"| {label} | {count} | {n} | {1e6 * med:.0f} | {med / nominal:.1f} |"
                  f" {1e6 * cpu:.0f} |")
            if count == 9:
                ok_ratio = med / nominal <= TARGET_S9_RATIO
                ok_us = 1e6 * med <= TARGET_S9_US
                print(f"|   target S = 9: <= {TARGET_S9_RATIO:g}x nominal"
                      f" {'met' if ok_ratio else 'MISSED'}, <= {TARGET_S9_US:g} us"
                      f" {'met' if ok_us else 'MISSED'} | | | | | |")
                if not (ok_ratio and ok_us):
                    failures.append(f"{label} S=9")
            if count == 81:
                ok = 1e3 * med < TARGET_S81_MS
                print(f"|   target S = 81: < {TARGET_S81_MS:g} ms"
                      f" {'met' if ok else 'MISSED'} | | | | | |")
                if not ok:
                    failures.append(f"{label} S=81")
    print()
    installed = importlib.util.find_spec("do_mpc") is not None
    print("# do-mpc (multi-stage NMPC, IPOPT, horizon 20), ms per step:",
          ", ".join(f"S={k}: {v:g}" for k, v in DO_MPC_MS.items()),
          "(the issue's measurement on this machine;",
          "re-time it with benchmarks/do_mpc_nlp.py)" if installed else
          "do-mpc is not installed here: not re-timed)")
    print()
    print("# where the time goes (share of the summed step time, %)")
    for label in ("position/current", "position/trajectory", "nmpc/sqp"):
        for count in (9, 81):
            shares, parts = where(CONTROLLERS[label], count, min(duration, 4.0))
            text = ", ".join(f"{k} {v:.0f}" for k, v in sorted(shares.items(),
                                                               key=lambda kv: -kv[1]))
            print(f"- {label}, S = {count}: {text}")
            if parts:
                text = ", ".join(f"{k} {v:.0f}" for k, v in sorted(parts.items(),
                                                                   key=lambda kv: -kv[1]))
                print(f"  - inside the decomposed mean QP: {text}")
    print()
    print("targets:", "all met" if not failures else "MISSED: " + ", ".join(failures))


if __name__ == "__main__":
    main()
