"""The paper's two future-work questions (section VIII.A), answered from runs on disk.

1. How does nonlinear MPC compare with successive linearization? (``future_nmpc_track``,
   with ``table2_position`` for ``position``/``current``; the wider study is
   ``experiments/nmpc/``, tabulated by :func:`study_table`.)
2. What does weight tuning (alpha) do to the velocity model? (``future_alpha_velocity``.)

Every sentence is computed from the runs' metrics and trajectories: no number is typed in.
The functions take *records*: one dict per run with its swept labels, its metrics (the
``summary.csv`` row) and ``folder`` (the run folder, for ``trajectory.csv``).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from rmpc_cli.results import SPEC_FILE, TRAJECTORY_FILE, read_trajectory

Record = dict[str, Any]

NMPC_EXPERIMENT = "future_nmpc_track"
ALPHA_EXPERIMENT = "future_alpha_velocity"
CURRENT_EXPERIMENT = "table2_position"
#: what the paper says about each (one line each, for the report)
FINDINGS = {
    NMPC_EXPERIMENT: "Section VIII.A names nonlinear MPC as future work: how does it compare"
                     " with the successive linearizations (position, velocity)?",
    ALPHA_EXPERIMENT: "Section VIII.A asks what weight tuning (alpha) does to the velocity"
                      " model; the paper tunes alpha on the linear model only.",
}
#: a steering move within this fraction of Ts * max_steer_rate counts as rate-limited (the
#: slip-angle bound keeps steering moves just under the limit: d beta / d delta > l_r / l)
RATE_LIMITED = 0.99
#: the study of experiments/nmpc/: column label -> experiment name
STUDY = {
    "position/current": "nmpc_position_current",
    "position/trajectory": "nmpc_position_trajectory",
    "velocity": "nmpc_velocity",
    "nmpc (SQP)": "nmpc_sqp",
    "nmpc (IPOPT)": "nmpc_nmpc_ipopt",
}
STUDY_KEYS = ("reference.shape", "noise", "plant.lr_scale", "ts")


def _num(value: Any) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def rate_limited_share(folder: Path) -> float:
    """Fraction of a run's steps whose steering move is at the rate limit."""
    spec = yaml.safe_load((folder / SPEC_FILE).read_text(encoding="utf-8"))
    data = read_trajectory(folder / TRAJECTORY_FILE)
    delta = np.asarray(data["delta"], dtype=float)
    start = float(spec["plant"]["initial"]["delta"])
    limit = float(spec["vehicle"]["max_steer_rate"]) * float(spec["controller"]["ts"])
    moves = np.abs(np.diff(delta, prepend=start))
    return float(np.mean(moves >= RATE_LIMITED * limit)) if len(moves) else math.nan


def sqp_iterations(folder: Path) -> tuple[float, float]:
    """Median and 95th percentile of a run's SQP iterations (NaN without the column)."""
    data = read_trajectory(folder / TRAJECTORY_FILE)
    if "sqp_iterations" not in data:
        return math.nan, math.nan
    its = np.asarray(data["sqp_iterations"], dtype=float)
    return float(np.median(its)), float(np.percentile(its, 95))


def _pct(ratio: float) -> str:
    return f"{(ratio - 1.0) * 100.0:+.2f}%"


def nmpc_answer(records: Sequence[Record], current: Record | None = None) -> list[str]:
    """Sentences answering question 1 from the ``future_nmpc_track`` records (labels
    ``model`` and ``noise``) and the ``table2_position`` record (``position``/``current``,
    no noise), when there is one."""
    by_key = {(str(r.get("model")), _num(r.get("noise"))): r for r in records}
    noises = sorted({n for _, n in by_key})
    lines = []
    for noise in noises:
        nm = by_key.get(("nmpc", noise))
        pos = by_key.get(("position", noise))
        vel = by_key.get(("velocity", noise))
        if nm is None or pos is None:
            continue
        s_nm, s_pos = _num(nm.get("ssd_m2")), _num(pos.get("ssd_m2"))
        cond = "without noise" if noise == 0 else f"with {noise:g} m noise on y"
        text = (f"On the track {cond}, nmpc (SQP to convergence) scores SSD {s_nm:.5g} m^2"
                f" against {s_pos:.5g} for position/trajectory ({_pct(s_nm / s_pos)})")
        if noise == 0 and current is not None:
            text += f", {_num(current.get('ssd_m2')):.5g} for position/current"
        if vel is not None:
            text += f" and {_num(vel.get('ssd_m2')):.5g} for velocity"
        text += "."
        if "folder" in nm:
            med, p95 = sqp_iterations(Path(nm["folder"]))
            t_nm, t_pos = _num(nm.get("median_step_s")), _num(pos.get("median_step_s"))
            text += (f" The SQP took a median of {med:.0f} iterations per step (p95 {p95:.0f}),"
                     f" {t_nm * 1e6:.0f} us per step against {t_pos * 1e6:.0f} us for"
                     f" position/trajectory ({t_nm / t_pos:.1f}x).")
        lines.append(text)
        ratio = s_nm / s_pos
        if abs(ratio - 1.0) <= 0.05:
            verdict = (f"Verdict {cond}: converging the NLP changes the SSD by {_pct(ratio)}"
                       " only: one Gauss-Newton step along the shifted plan (position/"
                       "trajectory, the real-time iteration) already solves this problem"
                       " nearly as well as the exact nonlinear MPC")
        elif ratio < 1.0:
            verdict = (f"Verdict {cond}: the exact nonlinear MPC tracks better than successive"
                       f" linearization by {(1.0 - ratio) * 100.0:.1f}% of SSD")
        else:
            verdict = (f"Verdict {cond}: the exact nonlinear MPC tracks worse than successive"
                       f" linearization by {(ratio - 1.0) * 100.0:.1f}% of SSD (the NLP's"
                       " optimum is not the lowest tracking error of the closed loop)")
        lines.append(verdict + ".")
    return lines


def alpha_answer(records: Sequence[Record]) -> list[str]:
    """Sentences answering question 2 from the ``future_alpha_velocity`` records (labels
    ``alpha`` and ``noise``; each with its ``folder`` for the rate-limit share)."""
    lines = []
    for noise in sorted({_num(r.get("noise")) for r in records}):
        group = sorted((r for r in records if _num(r.get("noise")) == noise),
                       key=lambda r: _num(r.get("alpha")))
        alphas = [_num(r.get("alpha")) for r in group]
        ssd = [_num(r.get("ssd_m2")) for r in group]
        share = [rate_limited_share(Path(r["folder"])) if "folder" in r else math.nan
                 for r in group]
        if not group:
            continue
        cond = "Without noise" if noise == 0 else f"With {noise:g} m noise on y"
        top = max(share)
        # the rate limit governs from the smallest alpha on which every larger alpha keeps
        # the steering at its limit on at least half as many steps as the most limited run
        start = len(group)
        for i in range(len(group) - 1, -1, -1):
            if top > 0 and share[i] >= 0.5 * top:
                start = i
            else:
                break
        best = int(np.nanargmin(ssd))
        text = (f"{cond}: SSD {ssd[0]:.4g} m^2 at alpha {alphas[0]:g} (steering at its rate"
                f" limit on {share[0] * 100:.0f}% of the steps), lowest {ssd[best]:.4g} at alpha"
                f" {alphas[best]:g}, {ssd[-1]:.4g} at alpha {alphas[-1]:g}")
        if start < len(group):
            band = ssd[start:]
            lo, hi = min(band), max(band)
            text += (f". For alpha >= {alphas[start]:g} the steering is at its rate limit on"
                     f" {min(share[start:]) * 100:.0f}-{max(share[start:]) * 100:.0f}% of the"
                     f" steps and SSD stays between {lo:.4g} and {hi:.4g}"
                     f" (spread {(hi / lo - 1.0) * 100.0:.0f}%): there the rate limit, not"
                     " alpha, shapes the response")
            if start > 0:
                below = ", ".join(f"{s:.4g} at {a:g}" for a, s in
                                  zip(alphas[:start], ssd[:start], strict=True))
                text += f"; below it alpha changes the response ({below})"
        else:
            text += "; the rate limit never governs this response"
        lines.append(text + ".")
    return lines


def records_of(plan: Any) -> list[Record]:
    """Records of a :class:`rmpc_cli.sweep.Plan` (its points' labels, rows and folders)."""
    return [{**point.labels, **row, "folder": point.folder}
            for point, row in zip(plan.points, plan.rows, strict=True)]


def report_section(plans: dict[str, Any]) -> list[str]:
    """Markdown lines of REPORT.md's future-work section (empty without the experiments)."""
    lines: list[str] = []
    nm = plans.get(NMPC_EXPERIMENT)
    if nm is not None and nm.rows:
        cur = plans.get(CURRENT_EXPERIMENT)
        current = records_of(cur)[0] if cur is not None and cur.rows else None
        lines += ["### 1. Nonlinear MPC against successive linearization", ""]
        lines += [f"- {s}" for s in nmpc_answer(records_of(nm), current)] + [""]
    al = plans.get(ALPHA_EXPERIMENT)
    if al is not None and al.rows:
        lines += ["### 2. Alpha on the velocity model", ""]
        lines += [f"- {s}" for s in alpha_answer(records_of(al))] + [""]
    if lines:
        lines = ["## The paper's future-work questions (section VIII.A)", "",
                 "Computed from the runs of this report (docs/nmpc.md explains the NLP).", "",
                 *lines]
    return lines


def _summary(results: Path, name: str) -> list[dict[str, str]]:
    path = results / name / "summary.csv"
    if not path.is_file():
        return []
    with path.open(encoding="utf-8", newline="") as fh:
        return list(csv.DictReader(fh))


def study_table(results: Path) -> str:
    """Markdown SSD table of experiments/nmpc/ (one row per condition, one column per
    controller, and nmpc's SSD relative to the best successive linearization: position
    current or trajectory, or velocity)."""
    cells: dict[tuple[str, ...], dict[str, float]] = {}
    flags: dict[tuple[str, ...], dict[str, str]] = {}
    for label, name in STUDY.items():
        for summary in _summary(results, name):
            key = tuple(summary.get(k, "") for k in STUDY_KEYS)
            cells.setdefault(key, {})[label] = _num(summary.get("ssd_m2"))
            bad = int(_num(summary.get("solver_failures")) or 0) + int(
                _num(summary.get("solver_inaccurate")) or 0)
            if summary.get("status") != "ok" or bad:
                flags.setdefault(key, {})[label] = f" ({summary.get('status')}: {bad} steps)"
    head = ["path", "noise", "lr_scale", "Ts", *STUDY, "nmpc / pos-traj",
            "nmpc / best linearized"]
    linearized = ("position/current", "position/trajectory", "velocity")
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for key in sorted(cells, key=lambda k: (k[0], _num(k[3]), _num(k[1]), -_num(k[2]))):
        ssd = cells[key]
        lin = [ssd.get(c, math.nan) for c in linearized]
        best = min((v for v in lin if math.isfinite(v)), default=math.nan)
        ours = ssd.get("nmpc (SQP)", math.nan)
        vals = [(f"{ssd[c]:.4g}" if math.isfinite(ssd.get(c, math.nan)) else "n/a")
                + flags.get(key, {}).get(c, "") for c in STUDY]
        ratios = [f"{ours / ref:.3f}" if ref else "n/a"
                  for ref in (ssd.get("position/trajectory", math.nan), best)]
        out.append("| " + " | ".join([*key, *vals, *ratios]) + " |")
    return "\n".join(out) + "\n"
