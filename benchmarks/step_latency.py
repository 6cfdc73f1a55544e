"""Per-step controller latency: fast path (condensed + DAQP) against the CVXPY path, and
nonlinear MPC (SQP on the fast path, CasADi + IPOPT, and do-mpc when it is installed).

The latency is what :meth:`HorizonController.step` times and the run logs as
``solve_time_s``: model update + QP build + solve, measured with ``time.perf_counter`` over
closed-loop steps after a warm-up; the estimator's update is timed apart (it runs before
the controller step). Run ``python benchmarks/step_latency.py [--steps N] [--quick]
[--reference sine|track] [--nmpc-only] [--lane-only]``.

The lane table (``--lane-only`` prints it alone) times every controller with and without
``controller.lane`` (docs/lane.md) at p = 20 and 40, noise 0.05 on y, in two conditions: the
double lane change at the default lane settings (the study's condition), and the track in a
4 cm band (``lane_width`` 1.88 m for the 1.8 m car), where the bound binds on most steps.
The compiled soft solve (numba, docs/lane.md) is loaded or compiled when the controller gets
its lane, before the first step, and the warm-up steps are dropped besides.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path
from typing import Any

import cvxpy
import daqp  # noqa: F401  (its version is printed)
import numpy as np

from rmpc_cli.config import registry
from rmpc_cli.config.loading import validate_data
from rmpc_cli.config.schema import ExperimentSpec
from rmpc_cli.execution.experiment import resolve, run_experiment
from rmpc_cli.loop.factories import build_estimator, model_bicycle
from rmpc_cli.loop.simulate import simulate

#: every variant of every QP controller kind, from the registry (label -> controller keys)
CONTROLLERS: dict[str, dict[str, Any]] = registry.variants(
    k for k in registry.CONTROLLERS.values() if k.solves_qp)
#: the successive linearizations (the QP kinds that are not LTI)
LTV = tuple(registry.variants(
    k for k in registry.CONTROLLERS.values() if k.solves_qp and not k.lti))
TS = 0.05
WARMUP = 50
TARGET_MEDIAN_US = 100.0
TARGET_P95_US = 300.0
TARGET_TOTAL_S = 0.2
#: nmpc targets at p = 20: SQP median <= 5x position/trajectory's, IPOPT >= 30x slower
TARGET_SQP_OVER_LTV = 5.0
TARGET_IPOPT_OVER_SQP = 30.0
NMPC: dict[str, dict[str, Any]] = {
    "nmpc/sqp": {"model": "nmpc"},
    "nmpc/rti": {"model": "nmpc", "nmpc": {"max_iterations": 1}},
    "nmpc/ipopt": {"model": "nmpc", "solver": "ipopt"},
}
CONTROLLERS_ALL = {**CONTROLLERS, **NMPC}


#: lane bounds: a step with them at most this many times the step without (docs/lane.md)
TARGET_LANE_RATIO = 2.0
LANE_CONDITIONS: dict[str, dict[str, Any]] = {
    "dlc": {"shape": "double_lane_change"},
    "band 4 cm": {"shape": "track", "lane_width": 1.88},
}
LANE_CONTROLLERS = (*CONTROLLERS, "nmpc/sqp")

TARGET_ESTIMATOR_SHARE = 0.2
#: The estimator measured for the with/without table: the filter with a slip-bias state.
ESTIMATOR = {"type": "kalman", "disturbance_model": "input"}
#: ... and with the speed-error state too (docs/estimation.md, "The speed state").
ESTIMATOR_SPEED = {"type": "kalman", "disturbance_model": ["input", "speed"]}


def spec_for(name: str, reference: str, solver: str, steps: int, horizon: int = 20,
             estimator: dict[str, Any] | None = None) -> ExperimentSpec:
    data: dict[str, Any] = {
        "name": "bench",
        "controller": {"ts": TS, "horizon": horizon, "control_horizon": 5, "solver": solver,
                       **CONTROLLERS_ALL[name]},
        "reference": {"shape": reference},
        "simulation": {"duration": steps * TS},
    }
    if estimator is not None:
        data["estimator"] = estimator
        data["disturbance"] = {"output_noise_std": 0.05}
    return validate_data(data)


def estimator_row(name: str, reference: str, steps: int,
                  estimator: dict[str, Any] | None = None) -> list[str]:
    """Controller step and estimator update (us, medians) with and without the estimator
    (default :data:`ESTIMATOR`), and the whole run's total time, at p = 20.

    The estimator is timed on its own, re-run over the closed loop's logged measurements
    and applied inputs (the same calls the loop makes)."""
    estimator = ESTIMATOR if estimator is None else estimator
    plain = resolve(spec_for(name, reference, "daqp", steps + WARMUP), Path())
    with_est = resolve(spec_for(name, reference, "daqp", steps + WARMUP, estimator=estimator),
                       Path())
    run_plain = simulate(plain.spec, plain.reference)
    run_est = simulate(with_est.spec, with_est.reference)
    d = run_est.data
    ys = np.column_stack([d["x_meas"], d["y_meas"], d["psi_meas"]])
    model = model_bicycle(with_est.spec)
    us = [model.beta_from_delta(float(v)) for v in d["delta"]]
    est = build_estimator(with_est.spec)
    est.reset(ys[0])
    times = []
    for k in range(1, len(ys)):
        t0 = time.perf_counter()
        est.update(ys[k], us[k - 1])
        times.append(time.perf_counter() - t0)
    est_us = float(np.median(times[WARMUP:])) * 1e6
    step_plain = float(np.median(run_plain.data["solve_time_s"][WARMUP:])) * 1e6
    step_est = float(np.median(d["solve_time_s"][WARMUP:])) * 1e6
    share = est_us / step_plain
    model = estimator["disturbance_model"]
    label = model if isinstance(model, str) else "+".join(model)
    return [name, f"{type(est).__name__} ({label})", f"{step_plain:.1f}", f"{step_est:.1f}",
            f"{est_us:.1f}",
            f"{100 * share:.0f}%", f"{run_plain.info['total_time_s']:.3f}",
            f"{run_est.info['total_time_s']:.3f}",
            "yes" if share <= TARGET_ESTIMATOR_SHARE else "NO"]


def lane_loop(name: str, reference: dict[str, Any], lane: bool, steps: int,
              horizon: int) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Step times (us), the slack column and the SQP iterations (nmpc) of a closed loop
    with noise 0.05 on y, with or without lane bounds; warm-up dropped."""
    data: dict[str, Any] = {
        "name": "bench",
        "controller": {"ts": TS, "horizon": horizon, "control_horizon": 5,
                       **CONTROLLERS_ALL[name], "lane": {"enabled": lane}},
        "reference": reference,
        "simulation": {"duration": (steps + WARMUP) * TS},
        "disturbance": {"output_noise_std": 0.05, "seed": 1},
    }
    resolved = resolve(validate_data(data), Path())
    run = simulate(resolved.spec, resolved.reference)
    us = np.asarray(run.data["solve_time_s"], dtype=float)[WARMUP:] * 1e6
    slack = np.asarray(run.data["slack_max"], dtype=float)[WARMUP:] if lane else None
    sqp = (np.asarray(run.data["sqp_iterations"], dtype=float)[WARMUP:]
           if "sqp_iterations" in run.data else None)
    return us, slack, sqp


def lane_tables(steps: int) -> bool:
    """The lane-bound rows; returns whether every median ratio is within the target."""
    rows = []
    met = True
    for label, reference in LANE_CONDITIONS.items():
        # the double lane change is driven once (290 steps): repeat it for more samples
        n = min(steps, 240) if reference["shape"] == "double_lane_change" else steps
        for p in (20, 40):
            for name in LANE_CONTROLLERS:
                plain, _, _ = lane_loop(name, reference, False, n, p)
                soft, slack, sqp = lane_loop(name, reference, True, n, p)
                assert slack is not None
                binds = slack > 0.0
                ratio = float(np.median(soft) / np.median(plain))
                bound_ratio = (f"{np.median(soft[binds]) / np.median(plain):.2f}x"
                               if binds.any() else "-")
                ok = ratio <= TARGET_LANE_RATIO
                met &= ok
                iters = "-" if sqp is None else f"{np.percentile(sqp, 95):.0f}"
                rows.append([label, str(p), name, f"{np.median(plain):.0f}",
                             f"{np.median(soft):.0f}", f"{ratio:.2f}x",
                             f"{100 * binds.mean():.0f}%", bound_ratio, iters,
                             "yes" if ok else "NO"])
    table("Lane bounds (noise 0.05 on y): median step without / with them (us), their ratio,"
          " the share of steps where the bound binds (slack > 0) and the median step there"
          f" over the median without; SQP iterations p95; target median ratio <= "
          f"{TARGET_LANE_RATIO:g}x",
          ["condition", "p", "controller", "plain us", "lane us", "ratio", "binds",
           "binding/plain", "sqp p95", "target"], rows)
    return met


def closed_loop_us(name: str, reference: str, solver: str, steps: int, horizon: int = 20,
                   ) -> np.ndarray:
    """Every step's solve_time_s (us) of a closed loop of ``steps + WARMUP`` steps."""
    resolved = resolve(spec_for(name, reference, solver, steps + WARMUP, horizon), Path())
    run = simulate(resolved.spec, resolved.reference)
    return np.asarray(run.data["solve_time_s"], dtype=float) * 1e6


def latencies(name: str, reference: str, solver: str, steps: int, horizon: int = 20,
              ) -> np.ndarray:
    """Per-step solve_time_s (us) of a closed loop, warm-up (and the first step's setup)
    dropped."""
    return closed_loop_us(name, reference, solver, steps, horizon)[WARMUP:]


def nmpc_loop(name: str, reference: str, steps: int, horizon: int,
              ) -> tuple[np.ndarray, np.ndarray]:
    """Step times (us) and solver iterations (SQP iterations; IPOPT's for ipopt) of an nmpc
    closed loop, warm-up dropped."""
    resolved = resolve(spec_for(name, reference, "default", steps + WARMUP, horizon), Path())
    run = simulate(resolved.spec, resolved.reference)
    us = np.asarray(run.data["solve_time_s"], dtype=float)[WARMUP:] * 1e6
    key = "iterations" if name == "nmpc/ipopt" else "sqp_iterations"
    return us, np.asarray(run.data[key], dtype=float)[WARMUP:]


def do_mpc_us(reference: str, steps: int, horizon: int) -> np.ndarray | None:
    """do-mpc's step time (us) on this NLP, or None when do-mpc is not installed."""
    import importlib.util

    if importlib.util.find_spec("do_mpc") is None:
        return None
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import warnings

    from do_mpc_nlp import closed_loop_us as do_mpc_loop

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)  # casadi's numpy notice, via do-mpc
        return np.asarray(do_mpc_loop(reference, steps, horizon, TS))


def nmpc_tables(ref: str, steps: int, ipopt_steps: int) -> bool:
    """The nmpc rows; returns whether the p = 20 targets are met."""
    rows = []
    met = True
    for p in (20, 40, 80):
        n = steps if p == 20 else max(steps // 4, 100)
        ni = ipopt_steps if p == 20 else max(ipopt_steps // 4, 25)
        ltv = stats(latencies("position/trajectory", ref, "daqp", n, p))
        sqp, sqp_it = nmpc_loop("nmpc/sqp", ref, n, p)
        rti, _ = nmpc_loop("nmpc/rti", ref, n, p)
        ipo, ipo_it = nmpc_loop("nmpc/ipopt", ref, ni, p)
        s, r, i = stats(sqp), stats(rti), stats(ipo)
        over_ltv, speedup = s[0] / ltv[0], i[0] / s[0]
        ok = over_ltv <= TARGET_SQP_OVER_LTV and speedup >= TARGET_IPOPT_OVER_SQP
        if p == 20:
            met &= ok
        rows.append([str(p), f"{ltv[0]:.0f}/{ltv[1]:.0f}", f"{r[0]:.0f}/{r[1]:.0f}",
                     f"{s[0]:.0f}/{s[1]:.0f}",
                     f"{np.median(sqp_it):.0f}/{np.percentile(sqp_it, 95):.0f}/"
                     f"{np.max(sqp_it):.0f}",
                     f"{i[0]:.0f}/{i[1]:.0f}",
                     f"{np.median(ipo_it):.0f}/{np.percentile(ipo_it, 95):.0f}",
                     f"{over_ltv:.1f}x", f"{speedup:.0f}x",
                     ("yes" if ok else "NO") if p == 20 else "-"])
    table(f"NMPC per-step latency, median/p95 us (reference {ref}, m = 5); iterations "
          f"median/p95(/max); target at p = 20: SQP <= {TARGET_SQP_OVER_LTV:g}x pos/traj and"
          f" IPOPT >= {TARGET_IPOPT_OVER_SQP:g}x SQP",
          ["p", "pos/traj", "nmpc rti", "nmpc sqp", "sqp iters", "ipopt", "ipopt iters",
           "sqp/ltv", "ipopt/sqp", "target"], rows)
    dm = do_mpc_us(ref, max(ipopt_steps // 2, 25), 20)
    if dm is None:
        print("do-mpc: not installed, not timed (pip install do-mpc to include it)")
    else:
        sqp20 = float(rows[0][3].split("/")[0])
        print(f"do-mpc at p = 20 (m = p, its NLP; benchmarks/do_mpc_nlp.py): median "
              f"{np.median(dm):.0f} us, p95 {np.percentile(dm, 95):.0f} us = "
              f"{np.median(dm) / sqp20:.0f}x the nmpc SQP median")
    return met


def stats(us: np.ndarray) -> tuple[float, float, float]:
    return float(np.median(us)), float(np.percentile(us, 95)), float(np.max(us))


def table(title: str, header: list[str], rows: list[list[str]]) -> None:
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(header)]
    print(f"\n{title}")

    def fmt(cells: list[str]) -> str:
        return "  ".join(c.rjust(w) if i else c.ljust(w)
                         for i, (c, w) in enumerate(zip(cells, widths, strict=True)))

    line = fmt(header)
    print(line)
    print("-" * len(line))
    for r in rows:
        print(fmt(r))


def machine() -> None:
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        load = " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        load = "?"
    from importlib.metadata import version
    print(f"platform: {platform.platform()}  python {platform.python_version()}")
    print(f"cpu: {cpu}  ({len(__import__('os').sched_getaffinity(0))} cores usable, "
          f"load avg {load})")
    print(f"numpy {np.__version__}  daqp {version('daqp')}  cvxpy {cvxpy.__version__}  "
          f"clarabel {version('clarabel')}  osqp {version('osqp')}  numba {version('numba')}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=1000, help="fast-path steps per controller")
    ap.add_argument("--cvxpy-steps", type=int, default=200, help="CVXPY steps per controller")
    ap.add_argument("--quick", action="store_true", help="few steps (smoke run)")
    ap.add_argument("--reference", default="sine", choices=["sine", "track"])
    ap.add_argument("--ipopt-steps", type=int, default=200, help="IPOPT steps at p = 20")
    ap.add_argument("--nmpc-only", action="store_true", help="only the nmpc tables")
    ap.add_argument("--lane-only", action="store_true", help="only the lane-bound table")
    args = ap.parse_args(argv)
    steps, cvx_steps = args.steps, args.cvxpy_steps
    if args.quick:
        steps, cvx_steps = min(steps, 200), min(cvx_steps, 30)
    ref = args.reference
    t_start = time.perf_counter()
    machine()
    print(f"p = 20, m = 5, Ts = {TS}, reference {ref}; {steps} fast steps, {cvx_steps} CVXPY"
          f" steps per controller after {WARMUP} warm-up steps; times in us")

    if args.lane_only:
        met = lane_tables(min(steps, 400))
        print(f"\nlane targets met: {'yes' if met else 'NO'}   "
              f"(benchmark wall time {time.perf_counter() - t_start:.0f} s)")
        return 0
    if args.nmpc_only:
        ipopt_steps = min(args.ipopt_steps, 50) if args.quick else args.ipopt_steps
        met = nmpc_tables(ref, steps, ipopt_steps)
        print(f"\nnmpc targets met: {'yes' if met else 'NO'}   "
              f"(benchmark wall time {time.perf_counter() - t_start:.0f} s)")
        return 0
    rows = []
    met = True
    for name in CONTROLLERS:
        every = closed_loop_us(name, ref, "daqp", steps)
        fast = stats(every[WARMUP:])
        osqp = stats(latencies(name, ref, "osqp", cvx_steps))
        clar = stats(latencies(name, ref, "clarabel", cvx_steps))
        ok = fast[0] <= TARGET_MEDIAN_US and fast[1] <= TARGET_P95_US
        met &= ok
        rows.append([name, *(f"{v:.0f}" for v in fast), f"{every[0]:.0f}",
                     *(f"{v:.0f}" for v in osqp[:2]), *(f"{v:.0f}" for v in clar[:2]),
                     f"{osqp[0] / fast[0]:.0f}x", f"{clar[0] / fast[0]:.0f}x",
                     "yes" if ok else "NO"])
    table("Per-step latency (model update + QP build + solve); 'first' is step 0 with its "
          "setup, not in the statistics",
          ["controller", "daqp med", "p95", "max", "first", "osqp med", "p95", "clarabel med",
           "p95", "osqp/daqp", "clar/daqp", "target"], rows)

    scale_rows = []
    for p in (10, 20, 40, 80):
        row = [str(p)]
        for name in CONTROLLERS:
            fast = stats(latencies(name, ref, "daqp", max(steps // 4, 100), p))
            row.append(f"{fast[0]:.0f}/{fast[1]:.0f}")
        clar = stats(latencies("position/trajectory", ref, "clarabel",
                               max(cvx_steps // 4, 20), p))
        row.append(f"{clar[0]:.0f}/{clar[1]:.0f}")
        scale_rows.append(row)
    table("Scaling over p (m = 5): fast path median/p95 us; last column CVXPY+Clarabel",
          ["p", *CONTROLLERS, "pos/traj clarabel"], scale_rows)

    run_rows = []
    for name in CONTROLLERS:
        out = run_experiment(spec_for(name, ref, "daqp", 1000), Path())
        total = float(out.run.info["total_time_s"])
        solve = float(np.sum(np.asarray(out.run.data["solve_time_s"], dtype=float)))
        ok = total <= TARGET_TOTAL_S
        if name in LTV:
            met &= ok
        run_rows.append([name, f"{total:.3f}", f"{solve:.3f}", f"{total - solve:.3f}",
                         ("yes" if ok else "NO") if name in LTV else "-"])
    table("Whole 1000-step closed loop (plots off): total_time_s, of which controller steps",
          ["controller", "total s", "steps s", "rest s", "<= 0.2 s"], run_rows)

    est_rows = [estimator_row(name, ref, steps, est) for name in CONTROLLERS
                for est in (ESTIMATOR, ESTIMATOR_SPEED)]
    met &= all(r[-1] == "yes" for r in est_rows)
    table("Estimator at p = 20 (kalman, disturbance_model input, and [input, speed]; noise "
          "0.05 on y): controller step without / with the estimator, the estimator's update, "
          f"its share of a step (target <= {100 * TARGET_ESTIMATOR_SHARE:.0f}%), and the whole "
          f"{steps}-step run without / with it",
          ["controller", "filter", "step us", "step+est us", "est us", "est/step",
           "run s", "run+est s", "<= 20%"], est_rows)

    ipopt_steps = min(args.ipopt_steps, 50) if args.quick else args.ipopt_steps
    nmpc_met = nmpc_tables(ref, steps, ipopt_steps)
    print(f"nmpc targets met: {'yes' if nmpc_met else 'NO'}")
    met &= nmpc_met
    lane_met = lane_tables(min(steps, 400))
    print(f"lane targets met: {'yes' if lane_met else 'NO'}")
    met &= lane_met
    print(f"\nall targets met: {'yes' if met else 'NO'}   "
          f"(benchmark wall time {time.perf_counter() - t_start:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
