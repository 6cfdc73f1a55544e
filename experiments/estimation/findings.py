"""Tables of the state-estimation study, from the run folders of its sweeps.

Run the sweeps first (each file's header gives its command), then::

    python experiments/estimation/findings.py [RESULTS_DIR]

RESULTS_DIR defaults to ``results``. Prints, in Markdown: the mean SSD over the seeds per
controller with and without the Kalman filter for each noisy experiment (with the velocity /
position ratio), and the steady cross-track error (mean |error| over the last 5 s) of the
circle-mismatch and slip-offset runs per controller and disturbance model.
"""

from __future__ import annotations

import csv
import json
import statistics
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

import yaml

NOISY = ("noisy_sine_y", "noisy_sine_xyz", "noisy_step_y", "noisy_step_xyz")
STEADY = ("circle_mismatch", "slip_offset")
STEADY_WINDOW_S = 5.0


def runs(root: Path, name: str) -> list[tuple[dict[str, Any], dict[str, Any], Path]]:
    """(spec, metrics, folder) of every complete run of experiment ``estimation_<name>``."""
    out = []
    for metrics_file in sorted((root / f"estimation_{name}").glob("*/metrics.json")):
        folder = metrics_file.parent
        spec = yaml.safe_load((folder / "spec.yaml").read_text(encoding="utf-8"))
        out.append((spec, json.loads(metrics_file.read_text(encoding="utf-8")), folder))
    return out


def steady_error_mm(folder: Path, ts: float) -> float:
    """Mean |error| over the last :data:`STEADY_WINDOW_S` s of a run, mm."""
    with (folder / "trajectory.csv").open(encoding="utf-8", newline="") as fh:
        errors = [abs(float(r["error"])) for r in csv.DictReader(fh)]
    tail = errors[-round(STEADY_WINDOW_S / ts):]
    return 1e3 * sum(tail) / len(tail)


def ssd_table(root: Path, name: str) -> str:
    groups: dict[tuple[str, str], list[float]] = defaultdict(list)
    for spec, metrics, _ in runs(root, name):
        groups[(spec["controller"]["model"], spec["estimator"]["type"])].append(
            float(metrics["ssd_m2"]))
    models = sorted({m for m, _ in groups}, key=["baseline", "position", "velocity"].index)
    lines = [f"{name} (mean SSD m^2 over seeds; n runs)", "",
             "| controller | no estimator | kalman | improvement |", "|---|---|---|---|"]
    mean = {k: statistics.fmean(v) for k, v in groups.items()}
    for m in models:
        none, kal = mean.get((m, "none")), mean.get((m, "kalman"))
        n = len(groups.get((m, "kalman"), []))
        if none is None or kal is None:
            continue
        lines.append(f"| {m} | {none:.4g} | {kal:.4g} (n={n}) | {none / kal:.1f}x |")
    if ("velocity", "kalman") in mean and ("position", "kalman") in mean:
        lines.append("")
        without = mean[("velocity", "none")] / mean[("position", "none")]
        with_est = mean[("velocity", "kalman")] / mean[("position", "kalman")]
        lines.append(f"velocity / position: {without:.1f}x without, {with_est:.2f}x with the"
                     " estimator")
    return "\n".join(lines)


def steady_table(root: Path, name: str) -> str:
    lines = [f"{name} (steady |cross-track error|, mm, last {STEADY_WINDOW_S:g} s)", "",
             "| controller | no estimator | kalman, none | input | output |",
             "|---|---|---|---|---|"]
    cells: dict[str, dict[str, float]] = defaultdict(dict)
    for spec, _, folder in runs(root, name):
        dm = spec["estimator"]["disturbance_model"] if spec["estimator"]["type"] != "none" \
            else "-"
        cells[spec["controller"]["model"]][dm] = steady_error_mm(folder, spec["controller"]["ts"])
    for model, row in cells.items():
        lines.append(f"| {model} | " + " | ".join(
            f"{row[k]:.3g}" if k in row else "" for k in ("-", "none", "input", "output")) + " |")
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    root = Path(argv[1]) if len(argv) > 1 else Path("results")
    for name in NOISY:
        print(ssd_table(root, name), end="\n\n")
    for name in STEADY:
        print(steady_table(root, name), end="\n\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
