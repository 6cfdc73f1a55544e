"""The mean tree QP with robust horizon 1: dense DAQP against the decomposition over the
scenarios (docs/multistage.md, sections 3 and 6), on the same QPs.

Records every tree QP of one closed loop (p = 20, m = 5, ts 0.05, the double lane change
under noise 0.05, plant l_r x 1.2; the scenario grids of ``multistage_latency.py``), then
solves each recorded QP again on the dense path (DAQP on the n x n tree QP, after the
bound-free shortcut) and by the decomposition (``treesplit.SplitMean``), in the order of the
loop, and prints the CPU time per QP of each, their ratio and the largest difference of the
unknowns. This is what ``treeqp.SPLIT_MIN_SCENARIOS`` is set from.

Run ``python benchmarks/multistage_split.py [--duration S]``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np
from multistage_latency import CONTROLLERS, grid  # the sibling benchmark

from rmpc_cli.config.loading import validate_data
from rmpc_cli.controllers import treeqp
from rmpc_cli.controllers.treenmpc import MultiStageNMPC
from rmpc_cli.execution.experiment import resolve
from rmpc_cli.loop.factories import build_controller
from rmpc_cli.loop.simulate import simulate

COUNTS = (9, 27, 81)


def tree_qp(ctrl: Any) -> treeqp.TreeQP:
    """The controller's TreeQP (the SQP's for nmpc)."""
    if isinstance(ctrl, MultiStageNMPC):
        return ctrl.tree_method.qp  # type: ignore[union-attr]
    out: treeqp.TreeQP = ctrl._tree_qp
    return out


def compare(controller: dict[str, Any], count: int, duration: float,
            ) -> tuple[float, float, float, int]:
    """CPU time per QP (s) dense and decomposed, the largest difference (rad), the QPs."""
    data = {"name": "bench", "controller": {"ts": 0.05, "horizon": 20, "control_horizon": 5,
                                            **controller, "robust": grid(count)},
            "reference": {"shape": "double_lane_change"},
            "plant": {"lr_scale": 1.2}, "disturbance": {"output_noise_std": 0.05, "seed": 1},
            "simulation": {"duration": duration}}
    resolved = resolve(validate_data(data), Path())
    ctrl = build_controller(resolved.spec)
    tq = tree_qp(ctrl)
    inner = tq.solve_blocks
    recorded: list[tuple[Any, ...]] = []

    def keep(hess: Any, grad: Any, const: Any, u_prev: float, emap: Any = None,
             bound: Any = None, start: float | None = None) -> Any:
        recorded.append((hess.copy(), grad.copy(), const.copy(), u_prev, start))
        return inner(hess, grad, const, u_prev, emap, bound, start=start)

    tq.solve_blocks = keep  # type: ignore[method-assign]
    simulate(resolved.spec, resolved.reference, controller=ctrl)
    times, answers = [], []
    for split_from in (10**9, 2):
        treeqp.SPLIT_MIN_SCENARIOS = split_from
        fresh = tree_qp(build_controller(resolved.spec))
        out = []
        t0 = time.process_time()
        for hess, grad, const, u_prev, start in recorded:
            out.append(fresh.solve_blocks(hess, grad, const, u_prev, start=start).u)
        times.append((time.process_time() - t0) / len(recorded))
        answers.append(out)
    treeqp.SPLIT_MIN_SCENARIOS = 16
    gap = max(float(np.max(np.abs(a - b))) for a, b in zip(*answers, strict=True))
    return times[0], times[1], gap, len(recorded)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=4.0, help="seconds per loop")
    args = parser.parse_args()
    print(f"# the tree QPs of {args.duration:g} s closed loops (p = 20, m = 5, DLC, noise"
          " 0.05, plant l_r x 1.2): CPU time per QP")
    print("| controller | S | QPs | dense (us) | decomposed (us) | dense / decomposed |"
          " largest difference (rad) |")
    print("|---|---|---|---|---|---|---|")
    for label, block in CONTROLLERS.items():
        for count in COUNTS:
            dense, split, gap, n = compare(block, count, args.duration)
            print(f"| {label} | {count} | {n} | {1e6 * dense:.0f} | {1e6 * split:.0f} |"
                  f" {dense / split:.2f} | {gap:.1e} |")


if __name__ == "__main__":
    main()
