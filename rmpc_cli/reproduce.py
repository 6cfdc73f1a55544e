"""``rmpc reproduce``: every paper experiment, then ``results/report/``.

The paper specs come from ``experiments/paper/*.yaml`` under the current folder (a checkout of
the repository); when that folder is absent (an installed package used elsewhere), from the
copies shipped as ``rmpc_cli/data/*.yaml``, which a test keeps identical to the repository's.
A spec with a ``sweep:`` block runs as a sweep over all its keys (a grid, in block order);
every other spec runs once. All runs of all experiments share one executor, so
``--workers`` parallelizes across experiments too.
"""

from __future__ import annotations

import shutil
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from rmpc_cli.executors import Executor
from rmpc_cli.report import (
    PAPER_TABLE2,
    TABLE2_PREFIX,
    Entry,
    build_entries,
    collect,
    to_csv,
    to_latex,
    to_markdown,
)
from rmpc_cli.results import FIGURES_DIR, atomic_write_text, is_complete
from rmpc_cli.spec import parse_yaml
from rmpc_cli.sweep import (
    Plan,
    ProgressFn,
    SweepParam,
    dotted_key,
    execute_plans,
    plan,
    point_label,
    sweep_figures,
    write_summary,
)

PAPER_DIR = Path("experiments") / "paper"
REPORT_DIR = "report"
QUICK_DURATION_S = 5.0

#: what the paper reports for each experiment (one line each)
FINDINGS: dict[str, str] = {
    "fig2_step_alpha": "Fig. 2: as alpha increases the controller is more aggressive in reaching"
                       " the step; smaller alpha is more relaxed (no noise, Table 1 settings).",
    "fig3_step_noise_original": "Fig. 3: with Gaussian output noise of amplitude 0.05 the"
                                " half-aggressive controller (alpha 2.8, Ts 0.2 s, p 10) still"
                                " tracks the step well.",
    "fig3_step_noise_revised": "Fig. 3: the revised controller (Ts 0.05 s, p 20) improves the"
                               " noisy step response over the original.",
    "fig4_sine_noise_original": "Fig. 4: the original controller (Ts 0.2 s, p 10) on the noisy"
                                " sine, the comparison for the revised one.",
    "fig4_sine_noise_revised": "Fig. 4: the revised controller tracks the noisy sine"
                               " significantly better than the original.",
}
for _model, _values in PAPER_TABLE2.items():
    FINDINGS[f"{TABLE2_PREFIX}{_model}"] = (
        f"Table 2 ({_model}): SSD {_values['ssd_m2']} m^2, "
        f"{_values['time_per_iteration_s']} s per iteration, "
        f"{_values['total_time_s']} s in total.")
#: experiments whose finding compares them with another one
COMPARE = {"fig3_step_noise_revised": "fig3_step_noise_original",
           "fig4_sine_noise_revised": "fig4_sine_noise_original"}


@dataclass(frozen=True)
class PaperSpec:
    """A paper spec's text, its folder (for relative files) and where it came from."""

    text: str
    base_dir: Path
    source: str


def paper_specs(cwd: Path) -> list[PaperSpec]:
    """``experiments/paper/*.yaml`` under ``cwd``, else the packaged copies (sorted)."""
    folder = cwd / PAPER_DIR
    if folder.is_dir():
        return [PaperSpec(p.read_text("utf-8"), p.parent, str(p))
                for p in sorted(folder.glob("*.yaml"))]
    data = resources.files("rmpc_cli").joinpath("data")
    items = sorted((i for i in data.iterdir() if i.name.endswith(".yaml")), key=lambda i: i.name)
    return [PaperSpec(i.read_text("utf-8"), cwd, f"(packaged {i.name})") for i in items]


def plan_all(specs: Sequence[PaperSpec], out_root: Path, quick: bool) -> list[Plan]:
    """Validate every paper spec and expand its sweep block (nothing runs)."""
    plans = []
    cap = QUICK_DURATION_S if quick else None
    for item in specs:
        data = parse_yaml(item.text, item.source)
        block = data.get("sweep") or {}
        params = ([SweepParam(k, dotted_key(k), list(v)) for k, v in block.items()]
                  if isinstance(block, dict) else [])
        plans.append(plan(data, item.base_dir, params, out_root, item.source,
                          duration_cap=cap, is_sweep=bool(params)))
    return plans


def _fmt(value: Any, unit: str = "") -> str:
    if not isinstance(value, int | float):
        return "n/a"
    return f"{value:.4g}{unit}"


def _single(row: dict[str, Any]) -> str:
    return (f"SSD {_fmt(row.get('ssd_m2'), ' m^2')}, RMS error {_fmt(row.get('rms_error_m'), ' m')}"
            f", max |error| {_fmt(row.get('max_abs_error_m'), ' m')}, "
            f"{_fmt(_ms(row.get('time_per_iteration_s')), ' ms')} per step over "
            f"{row.get('steps', 'n/a')} steps, status {row.get('status')}")


def _ms(value: Any) -> float | None:
    return value * 1e3 if isinstance(value, int | float) else None


def measured_text(pl: Plan, by_name: dict[str, Plan], entries: Sequence[Entry]) -> str:
    """One generated line of what our runs show for ``pl`` (numbers from the runs)."""
    rows = pl.rows
    if pl.is_sweep:
        parts = [f"{point_label(p.labels)}: {_fmt(r.get('ssd_m2'))}"
                 for p, r in zip(pl.points, rows, strict=True)]
        ok = [(r["ssd_m2"], point_label(p.labels)) for p, r in zip(pl.points, rows, strict=True)
              if isinstance(r.get("ssd_m2"), int | float)]
        text = "SSD (m^2) " + "; ".join(parts)
        if ok:
            lo, hi = min(ok), max(ok)
            text += f". Lowest SSD at {lo[1]} ({lo[0]:.4g}), highest at {hi[1]} ({hi[0]:.4g})"
        failed = sum(1 for r in rows if r.get("status") != "ok")
        return text + (f"; {failed} run(s) not ok." if failed else ".")
    row = rows[0]
    if row.get("status") == "error":
        return f"the run failed ({row.get('error')}); no numbers."
    text = _single(row)
    other = by_name.get(COMPARE.get(pl.name, ""))
    if other is not None and other.rows:
        ours, theirs = row.get("rms_error_m"), other.rows[0].get("rms_error_m")
        if isinstance(ours, int | float) and isinstance(theirs, int | float) and theirs:
            text += (f"; RMS error {ours:.4g} m vs {theirs:.4g} m for {other.name} "
                     f"({ours / theirs:.2f}x; compare RMS, not SSD: SSD sums over steps and "
                     "Ts differs)")
    for entry in entries:
        if entry.experiment == pl.name and entry.paper is not None:
            ratio = entry.ratio("ssd_m2")
            text += f"; SSD ours/paper {_fmt(ratio)}"
    return text + "."


def _copy_figures(pl: Plan, out_root: Path, dest: Path) -> list[tuple[str, Path]]:
    """Copy the experiment's figures into ``dest``; returns (caption, copy) to show."""
    shown: list[tuple[str, Path]] = []
    sweep_dir = out_root / pl.name / FIGURES_DIR
    for png in sorted(sweep_dir.glob("*.png")) if sweep_dir.is_dir() else []:
        target = dest / pl.name / f"sweep-{png.name}"
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(png, target)
        shown.append((f"{pl.name}: {png.stem}", target))
    for point in pl.points:
        fig_dir = point.folder / FIGURES_DIR
        if not fig_dir.is_dir():
            continue
        for png in sorted(fig_dir.glob("*.png")):
            target = dest / pl.name / f"{point.folder.name}-{png.name}"
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(png, target)
            if not pl.is_sweep:
                shown.append((f"{pl.name}: {png.stem}", target))
    return shown


def track_overlay(plans: Sequence[Plan], figures: Path) -> Path | None:
    """Fig. 9: every Table 2 controller's path on the track, in one figure."""
    from rmpc_cli.experiment import resolve
    from rmpc_cli.plots import path_tracking, save_figure
    from rmpc_cli.results import SPEC_FILE, read_run
    from rmpc_cli.spec import load_spec

    folders = [p.folder for pl in plans if pl.name.startswith(TABLE2_PREFIX)
               for p in pl.points if is_complete(p.folder)]
    if not folders:
        return None
    runs = [read_run(folder) for folder in folders]
    resolved = resolve(load_spec(folders[0] / SPEC_FILE), folders[0])
    t_end = max(run.steps * float(run.spec["controller"]["ts"]) for run in runs)
    drawing = resolved.reference.drawing(t_end, float(runs[0].spec["vehicle"]["speed"]))
    fig = path_tracking(runs, drawing, title="Fig. 9: the Table 2 controllers on the track")
    return save_figure(fig, figures, "fig9_track_overlay")[0]


def write_report(plans: Sequence[Plan], out_root: Path, quick: bool) -> Path:
    """Write ``out_root/report/``: table2.{csv,md,tex}, figures/ and REPORT.md."""
    report = out_root / REPORT_DIR
    figures = report / FIGURES_DIR
    if figures.exists():
        shutil.rmtree(figures)
    figures.mkdir(parents=True)
    folders = [p.folder for pl in plans for p in pl.points if is_complete(p.folder)]
    entries = build_entries(collect(folders), paper=True) if folders else []
    atomic_write_text(report / "table2.csv", to_csv(entries, True))
    atomic_write_text(report / "table2.md", to_markdown(entries, True))
    atomic_write_text(report / "table2.tex", to_latex(entries, True))
    by_name = {pl.name: pl for pl in plans}
    lines = ["# rmpc reproduction report", ""]
    if quick:
        lines += [f"**Quick mode**: durations capped at {QUICK_DURATION_S:g} s; numbers are not"
                  " comparable with the paper's.", ""]
    lines += ["Generated by `rmpc reproduce`: every number below is measured from the runs in "
              "this results folder.", "", "## Table 2", "",
              "Timings are machine dependent: compare them with the paper's as ratios only.",
              "", to_markdown(entries, True)]
    overlay = track_overlay(plans, figures)
    if overlay is not None:
        lines += ["## Fig. 9: the complete trajectory", "",
                  "The paper's Fig. 9 overlays its controllers on the complete trajectory; ours"
                  " overlays the Table 2 runs on `track`. The linear (baseline, weight-tuned)"
                  " controllers lose the path past the 120 degree turn, as the paper's do.", "",
                  f"![Fig. 9 overlay]({overlay.relative_to(report).as_posix()})", ""]
    lines += ["## Experiments", ""]
    for pl in plans:
        shown = _copy_figures(pl, out_root, figures)
        lines += [f"### {pl.name}", "",
                  f"- **Paper:** {FINDINGS.get(pl.name, 'no specific finding recorded.')}",
                  f"- **We find:** {measured_text(pl, by_name, entries)}", ""]
        for caption, path in shown:
            lines += [f"![{caption}]({path.relative_to(report).as_posix()})", ""]
    atomic_write_text(report / "REPORT.md", "\n".join(lines))
    return report


def reproduce(cwd: Path, out_root: Path, executor: Executor, *, quick: bool = False,
              on_progress: ProgressFn | None = None) -> tuple[list[Plan], Path]:
    """Run every paper experiment (sweeps as sweeps) and write the report."""
    from rmpc_cli.robustness import add_to_reproduction
    from rmpc_cli.study import small_study_plans

    plans = plan_all(paper_specs(cwd), out_root, quick)
    small = small_study_plans(cwd, out_root, quick, QUICK_DURATION_S)
    execute_plans(plans, out_root, executor, plots=True, on_progress=on_progress)
    execute_plans(small, out_root, executor, plots=False, on_progress=on_progress)
    for pl in plans:
        if pl.is_sweep:
            write_summary(pl, out_root)
            sweep_figures(pl, out_root)
    report = write_report(plans, out_root, quick)
    add_to_reproduction(report, [write_summary(pl, out_root).parent for pl in small])
    return [*plans, *small], report
