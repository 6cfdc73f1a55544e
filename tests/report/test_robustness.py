"""Monte Carlo aggregation, the new metrics, studies and the robustness report."""

from __future__ import annotations

import csv
import itertools
import json
import math
import statistics
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy import stats

from rmpc_cli.cli import app
from rmpc_cli.config import registry
from rmpc_cli.errors import UserError
from rmpc_cli.execution.executors import Task, TaskResult, compute
from rmpc_cli.execution.experiment import resolve
from rmpc_cli.execution.outputs import TIMING_COLUMNS, write_summary
from rmpc_cli.execution.planning import plan
from rmpc_cli.execution.sweep import execute_plans
from rmpc_cli.execution.values import SweepParam
from rmpc_cli.references.shapes import dlc_sections
from rmpc_cli.references.tracker import PathReference
from rmpc_cli.report import robustness as rb
from rmpc_cli.report.table2 import build_entries, collect, to_markdown
from rmpc_cli.results import aggregate as ag
from rmpc_cli.results.metrics import (
    METRIC_KEYS,
    METRICS,
    TIMING_KEYS,
    LaneBound,
    compute_metrics,
    markdown_table,
)
from rmpc_cli.results.run import Run
from tests.helpers import make_spec, runner

REPO = Path(__file__).resolve().parents[2]

STEP = """\
name: tmc
controller: {model: weight_tuning, ts: 0.2, horizon: 10, control_horizon: 5}
reference: {shape: step, amplitude: 1.0, t_step: 0.4}
disturbance: {output_noise_std: 0.05}
simulation: {duration: 3.0}
"""

STUDY = """\
study:
  name: tstudy
  seeds: 3
  controllers:
    baseline: {model: baseline}
    position: {model: position}
  references:
    dlc: {shape: double_lane_change}
  factors:
    noise: [0.0, 0.1]
spec:
  controller: {ts: 0.2, horizon: 10, control_horizon: 5}
  simulation: {duration: 4.0}
"""


def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(encoding="utf-8", newline="") as fh:
        return list(csv.DictReader(fh))


def _num(text: str) -> float | None:
    return float(text) if text not in ("", None) else None


@pytest.fixture
def step_spec(tmp_path: Path) -> Path:
    path = tmp_path / "step.yaml"
    path.write_text(STEP, encoding="utf-8")
    return path


@pytest.fixture
def study_file(tmp_path: Path) -> Path:
    path = tmp_path / "study.yaml"
    path.write_text(STUDY, encoding="utf-8")
    return path


def seed_sweep(spec: Path, out: Path, *extra: str) -> Path:
    result = runner.invoke(app, ["sweep", "noise", "seed", "--spec", str(spec), "--values",
                                 "0.02,0.1", "--values", "0:4", "--no-plots", "--workers", "1",
                                 "--out", str(out), *extra])
    assert result.exit_code == 0, result.output
    return out / "tmc"


# --------------------------------------------------------------------------- aggregation


def test_aggregate_matches_an_independent_computation_from_summary(step_spec: Path,
                                                                   tmp_path: Path) -> None:
    exp = seed_sweep(step_spec, tmp_path / "out")
    summary = read_csv(exp / "summary.csv")
    cells = read_csv(exp / "aggregate.csv")
    assert [c["noise"] for c in cells] == ["0.02", "0.1"]
    assert len(summary) == 10
    for cell in cells:
        runs = [r for r in summary if r["noise"] == cell["noise"]]
        assert int(cell["n"]) == len(runs) == 5
        assert int(cell["n_ok"]) == sum(r["status"] == "ok" for r in runs)
        assert float(cell["ok_fraction"]) == int(cell["n_ok"]) / 5
        assert cell["lane_kept_fraction"] == ""  # a signal has no lane
        for metric in ("ssd_m2", "rms_error_m", "max_steer_rate_rad_s", "steps"):
            xs = [float(r[metric]) for r in runs]
            assert int(cell[f"{metric}_n"]) == 5
            assert float(cell[f"{metric}_mean"]) == pytest.approx(statistics.mean(xs),
                                                                 rel=1e-12)
            std = statistics.stdev(xs)
            assert float(cell[f"{metric}_std"]) == pytest.approx(std, rel=1e-9, abs=1e-15)
            assert float(cell[f"{metric}_min"]) == min(xs)
            assert float(cell[f"{metric}_max"]) == max(xs)
            half = stats.t.ppf(0.975, 4) * std / math.sqrt(5)
            assert float(cell[f"{metric}_ci95"]) == pytest.approx(half, rel=1e-9, abs=1e-15)
    # the seeds differ, so the SSDs of a cell do
    assert float(cells[1]["ssd_m2_std"]) > 0


def test_describe_known_values() -> None:
    out = ag.describe([1.0, 3.0])
    assert out["mean"] == 2.0
    assert out["std"] == math.sqrt(2.0)
    # t_{0.975, 1} = 12.7062...: half-width = t * sqrt(2) / sqrt(2)
    assert out["ci95"] == pytest.approx(12.706204736174707, rel=1e-12)
    one = ag.describe([5.0])
    assert (one["n"], one["mean"], one["std"], one["ci95"]) == (1, 5.0, None, None)
    assert ag.describe([])["mean"] is None


def _row(seed: int, status: str, ssd: str, kept: str, model: str = "a") -> dict[str, str]:
    return {"run_id": f"r{seed}{model}", "model": model, "seed": str(seed), "status": status,
            "ssd_m2": ssd, "lane_kept": kept}


def test_failed_runs_count_in_their_cell_and_an_all_failed_cell_is_a_row() -> None:
    rows = [_row(0, "ok", "1.0", "True"), _row(1, "error", "", ""),
            _row(2, "diverged", "9.0", "False"), _row(3, "ok", "2.0", "True"),
            _row(0, "error", "", "", "b"), _row(1, "error", "", "", "b")]
    text = ag.aggregate_csv(["model", "seed"], ["seed"], rows)
    cells = list(csv.DictReader(text.splitlines()))
    a, b = cells
    assert (a["model"], a["n"], a["n_ok"]) == ("a", "4", "2")
    assert float(a["ok_fraction"]) == 0.5
    assert float(a["lane_kept_fraction"]) == 0.5  # the run that raised did not keep it
    assert a["ssd_m2_n"] == "3"
    assert float(a["ssd_m2_mean"]) == 4.0
    assert (b["model"], b["n"], b["n_ok"], b["ok_fraction"]) == ("b", "2", "0", "0.0")
    assert b["ssd_m2_n"] == "0"
    assert b["ssd_m2_mean"] == ""
    assert b["ssd_m2_ci95"] == ""


def test_a_sweep_without_seed_writes_no_aggregate(step_spec: Path, tmp_path: Path) -> None:
    exp = seed_sweep(step_spec, tmp_path / "out")
    assert (exp / "aggregate.csv").is_file()
    result = runner.invoke(app, ["sweep", "noise", "--spec", str(step_spec), "--values",
                                 "0.02,0.1", "--no-plots", "--workers", "1", "--out",
                                 str(tmp_path / "out")])
    assert result.exit_code == 0, result.output
    assert not (exp / "aggregate.csv").exists(), "a stale aggregate would describe another grid"


def test_report_table_shows_mean_plus_minus_half_width(step_spec: Path,
                                                       tmp_path: Path) -> None:
    exp = seed_sweep(step_spec, tmp_path / "out")
    entries = build_entries(collect([exp]), paper=False)
    assert [(e.group, e.runs) for e in entries] == [("noise=0.02", 5), ("noise=0.1", 5)]
    cells = read_csv(exp / "aggregate.csv")
    for entry, cell in zip(entries, cells, strict=True):
        assert entry.half_widths["ssd_m2"] == pytest.approx(float(cell["ssd_m2_ci95"]),
                                                            rel=1e-12)
    md = to_markdown(entries, False)
    assert f"{entries[0].values['ssd_m2']:.4g} ± {entries[0].half_widths['ssd_m2']:.4g}" in md


# --------------------------------------------------------------------------- metrics


def _run(errors: Sequence[float], progress: Sequence[float], times: Sequence[float]) -> Run:
    n = len(errors)
    data = {"step": np.arange(n), "error": np.asarray(errors, dtype=float),
            "delta": np.zeros(n), "solve_time_s": np.asarray(times, dtype=float),
            "status": ["optimal"] * n, "progress": np.asarray(progress, dtype=float)}
    return Run(data=data, spec=make_spec(), info={"total_time_s": 1.0})


def _metrics(run: Run, bound: LaneBound | None = None, ts: float = 0.2) -> dict[str, Any]:
    return compute_metrics(run, ts=ts, initial_delta=0.0, controller="position",
                           lane_bound=bound)


def test_overrun_fraction_counts_steps_after_the_first_slower_than_ts() -> None:
    run = _run([0.0] * 5, [0.0] * 5, [1.0, 0.1, 0.3, 0.25, 0.2])
    assert _metrics(run)["overrun_fraction"] == 0.5  # 0.3 and 0.25 of 4 (0.2 is not)


def test_lane_metrics_use_the_lane_half_width_minus_half_the_vehicle() -> None:
    ref = resolve(make_spec(reference={"shape": "circle", "lane_width": 3.0}), Path()).reference
    assert np.all(ref.lane_half_width(np.array([0.0, 10.0, 1e4])) == 1.5)

    def bound(s: np.ndarray) -> np.ndarray | None:
        return ref.allowed_half_width(s, 1.8)

    inside = _metrics(_run([0.1, -0.6, 0.3], [0.0, 1.0, 2.0], [0.0] * 3), bound)
    assert inside["max_lane_excursion_m"] == 0.6
    assert inside["lane_kept"] is True  # 0.6 <= 1.5 - 0.9
    out = _metrics(_run([0.1, -0.6 - 1e-9, 0.3], [0.0, 1.0, 2.0], [0.0] * 3), bound)
    assert out["lane_kept"] is False


def test_double_lane_change_lanes_are_the_iso_widths_by_arc_length() -> None:
    spec = make_spec(reference={"shape": "double_lane_change", "vehicle_width": 2.0})
    ref = resolve(spec, Path()).reference
    assert isinstance(ref, PathReference)
    path = ref.path
    xs = path.points[:, 0]
    widths = {sec.x_start: sec.width for sec in dlc_sections(20.0, 2.0)}
    assert widths == {20.0: 1.1 * 2 + 0.25, 35.0: None, 65.0: 3.0, 90.0: None,
                      115.0: min(1.3 * 2 + 0.25, 3.0), 130.0: None}
    # the arc length at a lane's middle: the index of the sample nearest that x, times ds
    for x_mid, width in ((27.5, 2.45), (77.5, 3.0), (122.5, 2.85), (50.0, 3.5),
                         (140.0, 3.5), (5.0, 3.5)):
        s = float(np.argmin(np.abs(xs - x_mid))) * path.ds
        assert ref.lane_half_width(np.array([s]))[0] == pytest.approx(width / 2)
    # past the end of the path: the default lane
    assert ref.lane_half_width(np.array([path.length + 50.0]))[0] == 1.75


def test_run_metrics_json_has_lane_metrics_for_paths_only() -> None:
    base = {"name": "t", "controller": {"model": "position", "ts": 0.2},
            "simulation": {"duration": 3.0}}
    path = compute(Task(0, {**base, "reference": {"shape": "double_lane_change"}}, "."))
    signal = compute(Task(1, {**base, "reference": {"shape": "step"}}, "."))
    assert path.metrics is not None
    assert signal.metrics is not None
    m = path.metrics
    assert m["max_lane_excursion_m"] == max(abs(e) for e in path.run.column("error"))  # type: ignore[union-attr]
    assert m["lane_kept"] is True
    assert signal.metrics["lane_kept"] is None
    assert signal.metrics["max_lane_excursion_m"] is None
    assert 0.0 <= m["overrun_fraction"] <= 1.0
    assert json.loads(path.files["metrics.json"])["lane_kept"] is True


def test_one_metrics_registry() -> None:
    assert tuple(m.name for m in METRICS) == METRIC_KEYS
    assert set(TIMING_COLUMNS) == set(TIMING_KEYS) >= {"overrun_fraction", "total_time_s"}
    assert "overrun_fraction" in TIMING_KEYS
    guide = (REPO / "docs" / "guide" / "results-on-disk.md").read_text(encoding="utf-8")
    assert markdown_table() in guide, "the guide's metrics table: paste metrics.markdown_table()"


# --------------------------------------------------------------------------- streaming


class Reversed:
    """An executor that yields results in reverse order (a worst-case completion order);
    task 1 fails with a two-line message."""

    def run(self, tasks: Sequence[Task]) -> Iterator[TaskResult]:
        for task in reversed(list(tasks)):
            yield (TaskResult(task.index, error="worker failed: first\nsecond")
                   if task.index == 1 else compute(task))


def test_summary_is_in_grid_order_whatever_the_completion_order(step_spec: Path,
                                                                tmp_path: Path) -> None:
    import yaml

    data = yaml.safe_load(STEP)
    params = [SweepParam("seed", "disturbance.seed", [0, 1, 2, 3])]
    pl = plan(data, tmp_path, params, tmp_path / "out", "step")
    execute_plans([pl], tmp_path / "out", Reversed(), plots=False,  # type: ignore[arg-type]
                  keep_rows=False)
    assert pl.rows == []
    assert pl.spool is not None
    assert pl.spool.is_file()
    path = write_summary(pl, tmp_path / "out")
    assert not any(p.name.startswith(".") for p in path.parent.iterdir()), "spool left over"
    rows = read_csv(path)
    assert [r["seed"] for r in rows] == ["0", "1", "2", "3"]
    assert [r["status"] for r in rows] == ["ok", "error", "ok", "ok"]
    assert rows[1]["error"] == "worker failed: first\nsecond"
    assert pl.failed == 1
    assert pl.first_error == "worker failed: first\nsecond"
    assert [r["run_id"] for r in rows] == [p.folder.name for p in pl.points]


# --------------------------------------------------------------------------- studies


def study(*args: str) -> Any:
    return runner.invoke(app, ["study", *args])


@pytest.mark.integration
def test_study_runs_writes_aggregates_and_the_report(study_file: Path,
                                                     tmp_path: Path) -> None:
    out = tmp_path / "out"
    result = study(str(study_file), "--workers", "1", "--out", str(out))
    assert result.exit_code == 0, result.output
    exp = out / "tstudy_dlc"
    rows = read_csv(exp / "summary.csv")
    assert len(rows) == 2 * 2 * 3
    assert list(rows[0])[:5] == ["run_id", "controller", "noise", "seed", "status"]
    assert rows[0]["run_id"].startswith("controller-baseline_output_noise_std-0_seed-0_")
    cells = read_csv(exp / "aggregate.csv")
    assert [(c["controller"], c["noise"], c["n"]) for c in cells] == [
        ("baseline", "0.0", "3"), ("baseline", "0.1", "3"), ("position", "0.0", "3"),
        ("position", "0.1", "3")]
    report = out / "robustness"
    md = (report / "robustness.md").read_text(encoding="utf-8")
    assert "tstudy_dlc" in md
    assert "Best controller per condition" in md
    assert (report / "figures" / "tstudy_dlc_ssd.png").is_file()
    assert (report / "figures" / "tstudy_dlc_lane_kept.png").is_file()
    table = read_csv(report / "robustness.csv")
    assert {(r["condition"], r["controller"]) for r in table} == {
        (f"noise={n}", c) for n in ("0.0", "0.1") for c in ("baseline", "position")}
    for r in table:
        cell = next(c for c in cells if c["controller"] == r["controller"]
                    and f"noise={c['noise']}" == r["condition"])
        assert r["ssd_m2_mean"] == cell["ssd_m2_mean"]
        assert r["lane_kept_fraction"] == cell["lane_kept_fraction"]
        assert r["max_lane_excursion_m_mean"] == cell["max_lane_excursion_m_mean"]
        assert r["overrun_fraction_mean"] == cell["overrun_fraction_mean"]
    assert "max lane excursion m (mean)" in md


@pytest.mark.integration
def test_study_resume_reruns_only_missing_runs(study_file: Path, tmp_path: Path) -> None:
    import shutil

    out = tmp_path / "out"
    assert study(str(study_file), "--workers", "1", "--out", str(out),
                 "--no-report").exit_code == 0
    exp = out / "tstudy_dlc"
    before = read_csv(exp / "aggregate.csv")
    folders = sorted(p for p in exp.iterdir() if p.is_dir())
    victim = folders[3]
    shutil.rmtree(victim)
    stamps = {p.name: (p / "metrics.json").stat().st_mtime_ns for p in folders if p != victim}
    result = study(str(study_file), "--workers", "1", "--out", str(out), "--resume",
                   "--no-report")
    assert result.exit_code == 0, result.output
    assert (victim / "metrics.json").is_file()
    assert stamps == {p: (exp / p / "metrics.json").stat().st_mtime_ns for p in stamps}
    assert _untimed(read_csv(exp / "aggregate.csv")) == _untimed(before)


def test_a_bad_study_file_exits_2_and_writes_nothing(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text(STUDY.replace("seeds: 3", "seeds: 0"), encoding="utf-8")
    result = study(str(bad), "--out", str(tmp_path / "out"))
    assert result.exit_code == 2
    assert "study.seeds" in result.output
    assert not (tmp_path / "out").exists()
    bad.write_text(STUDY.replace("noise: [0.0, 0.1]", "noise: [0.0, -1.0]"), encoding="utf-8")
    result = study(str(bad), "--out", str(tmp_path / "out"))
    assert result.exit_code == 2
    # the problem every point shares is one line (not one per controller or seed), placed at
    # the factor's line of the study file
    lines = [line for line in result.output.splitlines() if "output_noise_std" in line]
    assert len(lines) == 1, result.output
    factor_line = next(i for i, text in enumerate(bad.read_text().splitlines(), 1)
                       if "noise: [0.0, -1.0]" in text)
    assert f"bad.yaml:{factor_line} [" in lines[0], lines[0]
    assert not (tmp_path / "out").exists()


def test_a_bad_estimator_in_a_preset_is_placed_at_the_presets_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text(STUDY.replace(
        "    position: {model: position}\n",
        "    position+kf: {model: position, estimator: {type: kalmann}}\n"
        "    velocity+bias: {model: velocity, estimator: {disturbance_model: input}}\n"
        "    velocity+kf: {model: velocity, estimator: kalman}\n"), encoding="utf-8")
    at = {text.split(":")[0].strip(): i for i, text in enumerate(bad.read_text().splitlines(), 1)}
    result = study(str(bad), "--out", str(tmp_path / "out"))
    assert result.exit_code == 2
    assert f"bad.yaml:{at['velocity+kf']}: study.controllers.velocity+kf.estimator: must be a" \
           " mapping" in result.output
    bad.write_text("\n".join(line for line in bad.read_text().splitlines()
                             if "velocity+kf" not in line) + "\n", encoding="utf-8")
    result = study(str(bad), "--out", str(tmp_path / "out"))
    assert result.exit_code == 2
    assert f"bad.yaml:{at['position+kf']} [controller=position+kf, noise=0, seed=0]: " \
           "estimator.type: 'kalmann'" in result.output
    assert f"bad.yaml:{at['velocity+bias']} [controller=velocity+bias, noise=0, seed=0]: " \
           "estimator.disturbance_model:" in result.output
    assert "Traceback" not in result.output
    assert not (tmp_path / "out").exists()


def _untimed(rows: list[dict[str, str]]) -> list[dict[str, str]]:
    return [{k: v for k, v in r.items() if not any(k.startswith(t) for t in TIMING_KEYS)}
            for r in rows]


@pytest.mark.integration
def test_aggregate_is_identical_whatever_the_executor(study_file: Path,
                                                      tmp_path: Path) -> None:
    distributed = pytest.importorskip("distributed")
    got = {}
    for label, extra in (("serial", ["--workers", "1"]), ("local", ["--workers", "2"])):
        out = tmp_path / label
        result = study(str(study_file), *extra, "--out", str(out), "--no-report")
        assert result.exit_code == 0, result.output
        got[label] = _untimed(read_csv(out / "tstudy_dlc" / "aggregate.csv"))
    # dashboard on a free port: None means the default 8787, which another process may hold
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address="127.0.0.1:0") as cluster:
        out = tmp_path / "dask"
        result = study(str(study_file), "--scheduler", cluster.scheduler_address, "--out",
                       str(out), "--no-report")
        assert result.exit_code == 0, result.output
        got["dask"] = _untimed(read_csv(out / "tstudy_dlc" / "aggregate.csv"))
    assert got["serial"] == got["local"] == got["dask"]
    assert len(got["serial"]) == 4
    assert "ssd_m2_mean" in got["serial"][0]
    assert not any(k.startswith("total_time_s") for k in got["serial"][0])


# --------------------------------------------------------------------------- README


def test_readme_findings_are_replaced_between_the_markers(tmp_path: Path) -> None:
    readme = tmp_path / "README.md"
    readme.write_text(f"intro\n{rb.README_START}\nold\n{rb.README_END}\nrest\n",
                      encoding="utf-8")
    rb.update_readme(readme, "new findings\n")
    assert readme.read_text(encoding="utf-8") == (
        f"intro\n{rb.README_START}\nnew findings\n{rb.README_END}\nrest\n")


def test_report_robustness_on_a_plain_seed_sweep(step_spec: Path, tmp_path: Path) -> None:
    exp = seed_sweep(step_spec, tmp_path / "out")
    result = runner.invoke(app, ["report", "robustness", str(tmp_path / "out"), "--out",
                                 str(tmp_path / "rep")])
    assert result.exit_code == 0, result.output
    table = read_csv(tmp_path / "rep" / "robustness.csv")
    # one controller (from spec.yaml), conditions from the other swept values
    assert [(r["condition"], r["controller"]) for r in table] == [
        ("noise=0.02", "weight_tuning"), ("noise=0.1", "weight_tuning")]
    assert (tmp_path / "rep" / "figures" / "tmc_ssd.png").is_file()
    assert not (tmp_path / "rep" / "figures" / "tmc_lane_kept.png").exists()  # a signal
    assert exp.is_dir()
    empty = runner.invoke(app, ["report", "robustness", str(tmp_path / "rep")])
    assert empty.exit_code == 2


def test_report_robustness_fills_every_readme_it_is_given(step_spec: Path,
                                                          tmp_path: Path) -> None:
    """``--readme`` is repeatable: the findings go between the findings markers, the
    recommendation table between the recommendation markers, in each file that has them;
    a file with neither is refused before anything is written."""
    from rmpc_cli.report.findings import recommendation, recommendation_table
    from rmpc_cli.report.studies import find_studies, load_study

    seed_sweep(step_spec, tmp_path / "out")
    findings = tmp_path / "findings.md"
    findings.write_text(f"a\n{rb.README_START}\nold\n{rb.README_END}\n", encoding="utf-8")
    readme = tmp_path / "README.md"
    readme.write_text(f"b\n{rb.RECOMMENDATION_START}\nold\n{rb.RECOMMENDATION_END}\nc\n",
                      encoding="utf-8")
    plain = tmp_path / "plain.md"
    plain.write_text("no markers\n", encoding="utf-8")
    refused = runner.invoke(app, ["report", "robustness", str(tmp_path / "out"), "--out",
                                  str(tmp_path / "rep0"), "--readme", str(findings),
                                  "--readme", str(plain), "--no-plots"])
    assert refused.exit_code == 2
    assert "no findings markers" in refused.output
    assert not (tmp_path / "rep0").exists()
    assert "old" in findings.read_text(encoding="utf-8")
    result = runner.invoke(app, ["report", "robustness", str(tmp_path / "out"), "--out",
                                 str(tmp_path / "rep"), "--readme", str(findings),
                                 "--readme", str(readme), "--no-plots"])
    assert result.exit_code == 0, result.output
    got = findings.read_text(encoding="utf-8")
    assert (tmp_path / "rep" / "findings.md").read_text(encoding="utf-8") in got
    studies = [load_study(f) for f in find_studies([tmp_path / "out"])]
    table = "\n".join(recommendation_table(recommendation(studies)))
    assert readme.read_text(encoding="utf-8") == (
        f"b\n{rb.RECOMMENDATION_START}\n{table}\n{rb.RECOMMENDATION_END}\nc\n")
    assert table in (tmp_path / "rep" / "recommendation.md").read_text(encoding="utf-8")


def test_packaged_small_study_is_the_repositorys_copy() -> None:
    from rmpc_cli.execution.study import SMALL_STUDY

    packaged = sorted((REPO / "rmpc_cli" / "data" / "robustness").glob("*.yaml"))
    assert [p.name for p in packaged] == [SMALL_STUDY.name]
    for path in packaged:
        source = REPO / "experiments" / "robustness" / path.name
        assert path.read_text() == source.read_text(), (
            f"cp experiments/robustness/{path.name} rmpc_cli/data/robustness/")


@pytest.mark.integration
def test_the_shipped_studies_validate(tmp_path: Path) -> None:
    from rmpc_cli.execution.study import plan_studies

    plans = plan_studies([REPO / "experiments" / "robustness"], tmp_path, seeds=1)
    assert sorted(pl.name for pl in plans) == sorted(
        [*(f"robust_{f}_{r}" for f in ("lane", "lr_scale", "noise", "slip_offset",
                                        "speed_meas_scale", "speed_scale", "multistage")
           for r in ("dlc", "track")),
         "robust_multistage_narrow_dlc_narrow", "robust_multistage_narrow_track_narrow"])
    assert not (tmp_path / "robust_noise_dlc").exists()


#: the lane-bound study (lane.yaml) crosses every controller with the bounds and the filter
#: over several factors at once; the others are one factor each
LANE_STUDY = REPO / "experiments" / "robustness" / "lane.yaml"
#: the multi-stage studies (docs/multistage.md) compare their own presets: checked in
#: tests/controllers/test_multistage.py
MULTISTAGE_STUDIES = {REPO / "experiments" / "robustness" / f"{n}.yaml"
                      for n in ("multistage", "multistage_narrow")}
SHIPPED = sorted(p for p in (REPO / "experiments" / "robustness").glob("*.yaml")
                 if p != LANE_STUDY and p not in MULTISTAGE_STUDIES)
CONTROLLERS = tuple(registry.CONTROLLERS)


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_every_shipped_study_has_every_controller_with_and_without_the_filter(
        path: Path) -> None:
    from rmpc_cli.execution.study import _block

    block, _, _ = _block(path)
    assert block.seeds >= 20
    assert sorted(block.references.values(), key=str) == [
        {"shape": "double_lane_change"}, {"shape": "track"}]
    assert list(block.controllers) == [*CONTROLLERS, *(f"{c}+kf" for c in CONTROLLERS),
                                       "position+kf(input)"]
    for name in CONTROLLERS:
        plain, kf = block.controllers[name], dict(block.controllers[f"{name}+kf"])
        assert plain["model"] == name
        assert "estimator" not in plain
        estimator = kf.pop("estimator")
        assert kf == plain, "a +kf preset is its controller plus the estimator"
        # the slip bias and the speed error wherever the controller takes them
        takes = registry.controller(name).disturbance_models
        expected = [m for m in ("input", "speed") if takes is None or m in takes]
        assert estimator.get("disturbance_model", "none") == expected
        assert estimator["type"] == "kalman"
    # the filter of the study before the speed state stays, so its failure stays visible
    old = dict(block.controllers["position+kf(input)"])
    assert old.pop("estimator") == {"type": "kalman", "disturbance_model": "input"}
    assert old == block.controllers["position"]


def test_required_levels_are_in_the_shipped_studies() -> None:
    from rmpc_cli.execution.study import _block

    factors = {k: v for p in SHIPPED for k, v in _block(p)[0].factors.items()}
    assert factors == {"noise": [0.0, 0.02, 0.05, 0.1], "plant.lr_scale": [0.8, 1.0, 1.2],
                       "plant.speed_scale": [0.9, 1.0, 1.1],
                       "disturbance.speed_meas_scale": [0.95, 1.0, 1.05],
                       "disturbance.slip_offset": [0.0, 0.01]}


#: Study entries added by issue 16 (the speed state, docs/estimation.md) after the README's
#: findings were last generated. The findings are regenerated once the report's new
#: statistics land (``rmpc study experiments/robustness/`` then ``rmpc report robustness
#: results --readme docs/findings/robustness.md --readme README.md``); until then these
#: entries are not required in them. Empty this set when regenerating.
NOT_YET_IN_README: set[str] = set()


def test_the_lane_study_crosses_every_controller_with_bounds_and_filter() -> None:
    """lane.yaml: each controller as it is, +lane (controller.lane.enabled), +kf (the filter
    with the slip bias and the speed error) and +kf+lane, over noise {0.05, 0.1}, Ts {0.05, 0.2} and
    plant.speed_scale {1.0, 1.2}, 20 seeds, on the double lane change and the track."""
    from rmpc_cli.execution.study import _block

    block, spec, _ = _block(LANE_STUDY)
    assert block.seeds >= 20
    assert sorted(block.references.values(), key=str) == [
        {"shape": "double_lane_change"}, {"shape": "track"}]
    assert block.factors == {"noise": [0.05, 0.1], "ts": [0.05, 0.2],
                             "plant.speed_scale": [1.0, 1.2]}
    suffixes = ("", "+lane", "+kf", "+kf+lane")
    assert sorted(block.controllers) == sorted(f"{c}{s}" for c in CONTROLLERS for s in suffixes)
    kalman = {"type": "kalman", "disturbance_model": ["input", "speed"]}
    for name in CONTROLLERS:
        plain = block.controllers[name]
        assert plain["model"] == name
        assert "lane" not in plain
        assert "estimator" not in plain
        assert block.controllers[f"{name}+lane"] == {**plain, "lane": {"enabled": True}}
        assert block.controllers[f"{name}+kf"] == {**plain, "estimator": kalman}
        assert block.controllers[f"{name}+kf+lane"] == {**plain, "lane": {"enabled": True},
                                                        "estimator": kalman}
    assert "ts" not in spec["controller"]  # a factor here


def test_generated_findings_cover_the_shipped_study() -> None:
    """The generated findings (docs/findings/robustness.md, between its markers) come from a
    run of the current study files, in the compact form (docs/robustness.md, "Findings"):
    every sweep's every condition is a row of a table whose header names every controller
    preset, at most ten sentences, and a "which controller should I use" row per disturbance
    kind (regenerate with ``rmpc study experiments/robustness/`` then ``rmpc report
    robustness results --readme docs/findings/robustness.md --readme README.md``)."""
    from rmpc_cli.execution.study import _block
    from rmpc_cli.report.findings import MAX_SENTENCES

    text = (REPO / "docs" / "findings" / "robustness.md").read_text(encoding="utf-8")
    findings = text.split(rb.README_START, 1)[1].split(rb.README_END, 1)[0]
    lines = findings.splitlines()
    headers = [line for line in lines if line.startswith("| condition | ")]
    rows = [line.split(" | ")[0].removeprefix("| ") for line in lines
            if line.startswith("| ") and not line.startswith(("| condition", "|---",
                                                              "| disturbance"))]
    kinds = []
    for path in [*SHIPPED, LANE_STUDY]:
        block = _block(path)[0]
        if block.name in NOT_YET_IN_README:
            continue
        for label in block.controllers:
            if label not in NOT_YET_IN_README:
                assert any(f" {label} |" in h for h in headers), label
        keys = [k.rsplit(".", 1)[-1] for k in block.factors]
        kinds.append(" x ".join(keys))
        for ref in block.references:
            labels = {part for r in rows if r.startswith(f"{ref} ")
                      for part in r.removeprefix(f"{ref} ").split(" = ")}
            for combo in itertools.product(*block.factors.values()):
                cond = ", ".join(f"{k.rsplit('.', 1)[-1]}={v!r}"
                                 for k, v in zip(block.factors, combo, strict=True))
                assert cond in labels, (ref, cond)
    sentences = [line for line in lines if line.startswith("- ")]
    assert 1 <= len(sentences) <= MAX_SENTENCES
    answers = [line.split(" | ")[0].removeprefix("| ") for line in lines
               if line.startswith("| ") and (" | **" in line or "closest:" in line)]
    assert sorted(answers) == sorted(kinds)
    assert "Which controller should I use" in findings


def test_the_readme_recommendation_is_the_generated_one() -> None:
    """The README's "which controller should I use" table is the recommendation table of
    the same generated findings (both written by one ``rmpc report robustness --readme ...
    --readme README.md``), between the README's recommendation markers."""
    findings = (REPO / "docs" / "findings" / "robustness.md").read_text(encoding="utf-8")
    findings = findings.split(rb.README_START, 1)[1].split(rb.README_END, 1)[0]
    readme = (REPO / "README.md").read_text(encoding="utf-8")
    answer = readme.split(rb.RECOMMENDATION_START, 1)[1].split(rb.RECOMMENDATION_END, 1)[0]
    table = [line for line in answer.splitlines() if line.startswith("|")]
    assert table[0].startswith("| disturbance | use |")
    assert len(table) >= 3
    assert "\n".join(table) in findings


def test_readme_sections_are_replaced_where_the_file_has_them(tmp_path: Path) -> None:
    both = tmp_path / "both.md"
    both.write_text(f"a\n{rb.RECOMMENDATION_START}\nold\n{rb.RECOMMENDATION_END}\nb\n"
                    f"{rb.README_START}\nold\n{rb.README_END}\nc\n", encoding="utf-8")
    rb.update_readme(both, "F\n", "R\n")
    assert both.read_text(encoding="utf-8") == (
        f"a\n{rb.RECOMMENDATION_START}\nR\n{rb.RECOMMENDATION_END}\nb\n"
        f"{rb.README_START}\nF\n{rb.README_END}\nc\n")
    only = tmp_path / "only.md"
    only.write_text(f"{rb.RECOMMENDATION_END}\n{rb.RECOMMENDATION_START}\n", encoding="utf-8")
    with pytest.raises(UserError, match="no findings markers"):
        rb.update_readme(only, "F\n", "R\n")  # an end before its start is no section


@pytest.mark.integration
def test_a_tiny_slip_offset_study_runs_and_the_filter_removes_the_offset(
        tmp_path: Path) -> None:
    """The shipped slip-offset study, 1 seed, 3 s runs on the dlc only: every preset runs, its
    runs carry the preset's estimator and the slip offset, and under the offset ``+kf``
    (slip bias and speed error) and ``position+kf(input)`` track better than the plain
    controller."""
    from rmpc_cli.execution.executors import Executor
    from rmpc_cli.execution.study import plan_study

    path = REPO / "experiments" / "robustness" / "slip_offset.yaml"
    plans = plan_study(path, tmp_path, seeds=1, duration_cap=3.0)
    dlc = next(pl for pl in plans if pl.name == "robust_slip_offset_dlc")
    with Executor(1) as ex:
        execute_plans([dlc], tmp_path, ex, plots=False, keep_rows=False)
    rows = read_csv(write_summary(dlc, tmp_path))
    assert len(rows) == 11 * 2
    assert all(r["status"] == "ok" for r in rows)
    by = {(r["controller"], r["disturbance.slip_offset"]): r for r in rows}
    spec = (tmp_path / "robust_slip_offset_dlc" / by["position+kf", "0.01"]["run_id"]
            / "spec.yaml").read_text(encoding="utf-8")
    assert "disturbance_model:\n  - input\n  - speed\n" in spec
    assert "slip_offset: 0.01" in spec
    old = (tmp_path / "robust_slip_offset_dlc" / by["position+kf(input)", "0.01"]["run_id"]
           / "spec.yaml").read_text(encoding="utf-8")
    assert "disturbance_model: input\n" in old
    for name in ("baseline", "position", "velocity"):
        assert float(by[f"{name}+kf", "0.01"]["ssd_m2"]) < float(by[name, "0.01"]["ssd_m2"])
    assert float(by["position+kf(input)", "0.01"]["ssd_m2"]) < float(
        by["position", "0.01"]["ssd_m2"])


def test_a_large_sweep_streams_without_a_table(step_spec: Path, tmp_path: Path,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    from rmpc_cli import cli

    monkeypatch.setattr(cli, "SWEEP_ROWS_SHOWN", 3)
    exp = seed_sweep(step_spec, tmp_path / "out")
    result = runner.invoke(app, ["sweep", "noise", "seed", "--spec", str(step_spec), "--values",
                                 "0.02,0.1", "--values", "0:4", "--no-plots", "--workers", "1",
                                 "--out", str(tmp_path / "big")])
    assert result.exit_code == 0, result.output
    assert "10 runs (no table or sweep figures above 3 runs)" in result.output
    big = tmp_path / "big" / "tmc"
    assert _untimed(read_csv(big / "summary.csv")) == _untimed(read_csv(exp / "summary.csv"))
    assert _untimed(read_csv(big / "aggregate.csv")) == _untimed(read_csv(exp / "aggregate.csv"))
