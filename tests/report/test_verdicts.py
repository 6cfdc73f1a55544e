"""Paired verdicts of the robustness report, against an independent computation.

Every new column of ``robustness.csv`` and ``aggregate.csv`` is recomputed here from
``summary.csv`` with ``scipy.stats`` (``ttest_rel``, ``wilcoxon``, ``binomtest``, ``gmean``)
and a Holm step-down written separately; the verdict logic is driven through synthetic
studies that hit each verdict (docs/robustness.md, "Verdicts").
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy import stats

from rmpc_cli.cli import app
from rmpc_cli.report import findings as fd
from rmpc_cli.report import robustness as rb
from rmpc_cli.report import robustness_text as rt
from rmpc_cli.report import studies as st
from rmpc_cli.report import verdicts as vd
from rmpc_cli.report.paired import holm
from rmpc_cli.results import aggregate as ag
from tests.helpers import runner

Runs = list[tuple[float | None, bool | None]]
HEADER = ["run_id", "controller", "noise", "seed", "status", "error", "ssd_m2", "lane_kept"]


def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(encoding="utf-8", newline="") as fh:
        return list(csv.DictReader(fh))


def write_study(folder: Path, data: dict[tuple[str, str], Runs]) -> st.Study:
    """A study folder from ``(noise level, controller) -> [(SSD, lane kept), ...]`` (one
    entry per seed; SSD None: the run raised), read back as the report reads it."""
    folder.mkdir(parents=True, exist_ok=True)
    rows = []
    for (level, controller), runs in data.items():
        for seed, (ssd, kept) in enumerate(runs):
            rows.append({"run_id": f"{controller}-{level}-{seed}", "controller": controller,
                         "noise": level, "seed": str(seed),
                         "status": "ok" if ssd is not None else "error", "error": "",
                         "ssd_m2": "" if ssd is None else repr(float(ssd)),
                         "lane_kept": "" if kept is None else str(kept)})
    with (folder / "summary.csv").open("w", encoding="utf-8", newline="") as fh:
        writer = csv.DictWriter(fh, HEADER, lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
    (folder / "aggregate.csv").write_text(
        ag.aggregate_csv(["controller", "noise", "seed"], ["seed"], rows), encoding="utf-8")
    return st.load_study(folder)


def kept(values: Any, lane: bool | None = True) -> Runs:
    return [(float(v), lane) for v in values]


def verdict_map(study: st.Study) -> dict[tuple[str, str], str]:
    return {(v.condition, r.cell.controller): r.verdict for v in vd.verdicts(study)
            for r in v.rows}


# --------------------------------------------------------------------------- independent


def holm_step_down(pvalues: list[float], alpha: float = 0.05) -> tuple[list[float], list[bool]]:
    """Holm by the textbook loop: reject p_(k) while p_(k) <= alpha / (m - k + 1); the
    adjusted p-values by their definition, each computed from scratch."""
    m = len(pvalues)
    ranked = sorted(range(m), key=lambda i: pvalues[i])
    reject = [False] * m
    for k, i in enumerate(ranked, start=1):
        if pvalues[i] > alpha / (m - k + 1):
            break
        reject[i] = True
    adjusted = []
    for i in range(m):
        rank_i = ranked.index(i) + 1
        adjusted.append(min(1.0, max((m - ranked.index(j)) * pvalues[j] for j in ranked[:rank_i])))
    return adjusted, reject


def test_holm_against_the_step_down_loop() -> None:
    rng = np.random.default_rng(11)
    for _ in range(200):
        ps = list(rng.uniform(0, 0.08, rng.integers(1, 9)))
        adjusted, reject = holm_step_down(ps)
        assert holm(ps) == pytest.approx(adjusted, rel=1e-12)
        assert [q <= 0.05 for q in holm(ps)] == reject
    assert holm([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])


def _signed_rank_sign(d: np.ndarray) -> int:
    nz = d[d != 0]
    ranks = stats.rankdata(np.abs(nz))
    total = ranks[nz > 0].sum() - ranks[nz < 0].sum()
    return int(np.sign(total))


def heavy_study(tmp_path: Path) -> st.Study:
    """4 controllers x 2 levels x 12 seeds of heavy-tailed SSD with common noise per seed;
    ``c`` raised at one seed (a broken pair) and ``d`` left the lane at one level."""
    rng = np.random.default_rng(5)
    data: dict[tuple[str, str], Runs] = {}
    for level, scale in (("0.05", 1.0), ("0.1", 3.0)):
        common = np.exp(rng.normal(0.0, 1.5, 12)) * scale
        data[level, "a"] = kept(common * np.exp(rng.normal(0.0, 0.05, 12)))
        data[level, "b"] = kept(common * 1.3 * np.exp(rng.normal(0.0, 0.05, 12)))
        c = list(common * np.exp(rng.normal(0.02, 0.3, 12)))
        data[level, "c"] = [(None, None) if i == 4 else (v, True) for i, v in enumerate(c)]
        d = common * 0.5
        data[level, "d"] = [(v, not (level == "0.1" and i < 2)) for i, v in enumerate(d)]
    return write_study(tmp_path / "heavy", data)


def test_every_new_column_recomputed_from_summary(tmp_path: Path) -> None:
    study = heavy_study(tmp_path)
    rb.report([study.folder], tmp_path / "rep", figures=False)
    table = read_csv(tmp_path / "rep" / "robustness.csv")
    summary = read_csv(study.folder / "summary.csv")
    aggregate = read_csv(study.folder / "aggregate.csv")
    assert {r["verdict"] for r in table} <= set(vd.VERDICTS)
    for col in ("paired_diff_mean", "paired_diff_low", "paired_diff_high", "ratio_gmean",
                "ratio_low", "ratio_high", "wilcoxon_p", "holm_p", "seeds_won", "n_pairs",
                "verdict"):
        assert col in table[0]

    def runs(level: str, controller: str) -> dict[str, dict[str, str]]:
        return {r["seed"]: r for r in summary
                if r["noise"] == level and r["controller"] == controller}

    for level in ("0.05", "0.1"):
        rows = {r["controller"]: r for r in table if r["condition"] == f"noise={level}"}
        # the best, independently: fewest runs off the lane, then the lowest geometric mean
        left = {k: sum(r["lane_kept"] != "True" for r in runs(level, k).values())
                for k in rows}
        gmean = {k: stats.gmean([float(r["ssd_m2"]) for r in runs(level, k).values()
                                 if r["ssd_m2"]]) for k in rows}
        best = min(rows, key=lambda k: (left[k], gmean[k]))
        assert rows[best]["verdict"] == "best"
        assert all(r["best_controller"] == best for r in rows.values())
        tested, ps = [], []
        for k, row in rows.items():
            if k == best:
                assert row["paired_diff_mean"] == row["wilcoxon_p"] == ""
                continue
            a_runs, b_runs = runs(level, k), runs(level, best)
            seeds = [s for s in a_runs if a_runs[s]["ssd_m2"] and b_runs[s]["ssd_m2"]]
            a = np.array([float(a_runs[s]["ssd_m2"]) for s in seeds])
            b = np.array([float(b_runs[s]["ssd_m2"]) for s in seeds])
            assert int(row["n_pairs"]) == len(seeds) == (11 if k == "c" else 12)
            assert int(row["seeds_won"]) == int(np.sum(a < b))
            t = stats.ttest_rel(a, b)
            ci = t.confidence_interval(0.95)
            assert float(row["paired_diff_mean"]) == pytest.approx(np.mean(a - b), rel=1e-12)
            assert float(row["paired_diff_low"]) == pytest.approx(ci.low, rel=1e-9)
            assert float(row["paired_diff_high"]) == pytest.approx(ci.high, rel=1e-9)
            lt = stats.ttest_rel(np.log(a), np.log(b)).confidence_interval(0.95)
            assert float(row["ratio_gmean"]) == pytest.approx(stats.gmean(a / b), rel=1e-12)
            assert float(row["ratio_low"]) == pytest.approx(math.exp(lt.low), rel=1e-9)
            assert float(row["ratio_high"]) == pytest.approx(math.exp(lt.high), rel=1e-9)
            p = stats.wilcoxon(a - b).pvalue
            assert float(row["wilcoxon_p"]) == pytest.approx(p, rel=1e-12)
            if left[k] > left[best]:
                assert row["verdict"] == "lost_lane"
                assert row["holm_p"] == ""
            else:
                tested.append((k, _signed_rank_sign(a - b)))
                ps.append(p)
        adjusted, _ = holm_step_down(ps)
        for (k, sign), q in zip(tested, adjusted, strict=True):
            assert float(rows[k]["holm_p"]) == pytest.approx(q, rel=1e-12)
            expected = "worse" if q < 0.05 and sign > 0 else "not_separable"
            assert rows[k]["verdict"] == expected
    got = verdict_map(study)
    assert got["noise=0.1", "d"] == "lost_lane"  # the lowest SSD, but off the lane twice
    assert got["noise=0.05", "d"] == "best"
    assert got["noise=0.05", "b"] == "worse"  # 30% higher at every seed

    # aggregate.csv's added columns, from summary.csv
    for cell in aggregate:
        members = runs(cell["noise"], cell["controller"]).values()
        n, n_ok = len(members), sum(r["status"] == "ok" for r in members)
        k_kept = sum(r["lane_kept"] == "True" for r in members)
        for (lo, hi), k in ((("ok_low", "ok_high"), n_ok),
                            (("lane_kept_low", "lane_kept_high"), k_kept)):
            ci = stats.binomtest(k, n).proportion_ci(0.95, method="wilson")
            assert float(cell[lo]) == pytest.approx(ci.low, rel=1e-12, abs=1e-15)
            assert float(cell[hi]) == pytest.approx(ci.high, rel=1e-12, abs=1e-15)
        xs = np.array([float(r["ssd_m2"]) for r in members if r["ssd_m2"]])
        logs = np.log(xs)
        lo, hi = stats.t.interval(0.95, len(xs) - 1, loc=logs.mean(), scale=stats.sem(logs))
        assert float(cell["ssd_m2_gmean"]) == pytest.approx(stats.gmean(xs), rel=1e-12)
        assert float(cell["ssd_m2_gmean_low"]) == pytest.approx(math.exp(lo), rel=1e-10)
        assert float(cell["ssd_m2_gmean_high"]) == pytest.approx(math.exp(hi), rel=1e-10)
        assert cell["deterministic"] == "False"
    # the report's copies of the aggregate columns are aggregate.csv's
    for row in table:
        cell = next(c for c in aggregate if c["controller"] == row["controller"]
                    and f"noise={c['noise']}" == row["condition"])
        for col in ("ok_low", "ok_high", "lane_kept_low", "lane_kept_high", "ssd_m2_gmean",
                    "ssd_m2_gmean_low", "ssd_m2_gmean_high", "deterministic", "ssd_m2_mean"):
            assert row[col] == cell[col], col
        mean, half = float(cell["ssd_m2_mean"]), float(cell["ssd_m2_ci95"])
        assert float(row["ssd_m2_low"]) == max(0.0, mean - half)  # clipped at 0


# --------------------------------------------------------------------------- each verdict


def test_a_lost_lane_controller_with_a_low_mean_ranks_behind(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    base = 0.5 + 0.1 * rng.random(20)
    study = write_study(tmp_path / "s", {
        ("0.05", "keeps"): kept(base),
        ("0.05", "cuts"): [(0.1 * v, i != 7) for i, v in enumerate(base)]})  # 19/20, 5x lower
    v = vd.verdicts(study)[0]
    assert v.best is not None
    assert v.best.controller == "keeps"
    row = v.of("cuts")
    assert row is not None
    assert row.verdict == "lost_lane"
    assert row.paired is not None
    assert row.paired.seeds_won == 20  # lower SSD at every seed, and still behind
    assert row.holm_p is None


def test_three_seeds_claim_no_ranking_but_a_lost_lane_still_counts(tmp_path: Path) -> None:
    """The issue's case: at 3 seeds, a controller that left the lane in every run (SSD 1.2e5
    m^2, whose t interval reaches below 0) against the best (0.59 m^2)."""
    study = write_study(tmp_path / "s", {
        ("0.05", "good"): kept([0.58, 0.59, 0.60]),
        ("0.05", "close"): kept([0.60, 0.57, 0.61]),
        ("0.05", "lost"): kept([1.5e3, 2.1e5, 1.4e5], lane=False)})
    got = verdict_map(study)
    assert got == {("noise=0.05", "good"): "best", ("noise=0.05", "close"): "too_few_seeds",
                   ("noise=0.05", "lost"): "lost_lane"}
    lost = study.cell("noise=0.05", "lost")
    assert lost is not None
    assert lost.half is not None
    assert lost.mean is not None
    assert lost.mean - lost.half < 0  # the arithmetic interval would reach below 0 ...
    assert lost.interval is not None
    assert lost.interval[0] == 0.0
    assert lost.gmean_low is not None
    assert lost.gmean_low > 0


def test_a_ten_of_ten_paired_win_with_overlapping_intervals_is_worse(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    common = np.exp(rng.normal(0.0, 0.6, 10))  # the seed's noise moves both a lot
    a = common
    b = common * 1.04  # 4% worse at every seed
    study = write_study(tmp_path / "s", {("0.05", "nmpc"): kept(a),
                                         ("0.05", "position"): kept(b)})
    ca, cb = study.cell("noise=0.05", "nmpc"), study.cell("noise=0.05", "position")
    assert ca is not None
    assert cb is not None
    ia, ib = ca.interval, cb.interval
    assert ia is not None
    assert ib is not None
    assert ia[0] <= ib[1], "the marginal intervals overlap"
    assert ib[0] <= ia[1], "the marginal intervals overlap"
    v = vd.verdicts(study)[0]
    row = v.of("position")
    assert row is not None
    assert row.paired is not None
    assert row.verdict == "worse"
    assert row.paired.seeds_won == 0
    assert row.paired.wilcoxon_p == pytest.approx(2 / 2**10, rel=1e-12)  # exact, n = 10
    assert row.holm_p == row.paired.wilcoxon_p  # one comparison: Holm changes nothing


def test_deterministic_cells_are_compared_by_value(tmp_path: Path) -> None:
    study = write_study(tmp_path / "s", {
        ("0.0", "a"): kept([0.0456] * 20),
        ("0.0", "b"): kept([0.0456 * (1 + 1e-12)] * 20),  # equal within 1e-9
        ("0.0", "c"): kept([0.0456 * 1.002] * 20)})  # 0.2% higher: not "apart by intervals"
    got = verdict_map(study)
    assert got == {("noise=0.0", "a"): "best", ("noise=0.0", "b"): "deterministic_equal",
                   ("noise=0.0", "c"): "deterministic_worse"}
    cell = study.cell("noise=0.0", "c")
    assert cell is not None
    assert cell.deterministic
    assert cell.value == 0.0456 * 1.002
    assert cell.gmean_low is None
    assert cell.gmean_high is None
    agg = read_csv(study.folder / "aggregate.csv")
    assert [r["deterministic"] for r in agg] == ["True"] * 3
    assert agg[0]["ssd_m2_gmean_low"] == agg[0]["ssd_m2_gmean_high"] == ""
    row = vd.verdicts(study)[0].of("c")
    assert row is not None
    assert row.paired is not None
    assert row.paired.wilcoxon_p is None
    assert row.paired.diff_low is None
    assert row.paired.diff_mean == pytest.approx(0.0456 * 0.002, rel=1e-9)


def test_not_separable_and_the_holm_family(tmp_path: Path) -> None:
    rng = np.random.default_rng(4)
    common = np.exp(rng.normal(0.0, 0.5, 20))
    data = {("0.05", "a"): kept(common)}
    for name, shift in (("tie1", 0.0), ("tie2", 0.0), ("worse", 0.2)):
        data["0.05", name] = kept(common * np.exp(shift + rng.normal(0.0, 0.08, 20)))
    study = write_study(tmp_path / "s", data)
    v = vd.verdicts(study)[0]
    assert v.of("worse") is not None
    assert v.of("worse").verdict == "worse"
    tested = [r for r in v.rows if r.holm_p is not None]
    assert len(tested) == 3
    raw = [r.paired.wilcoxon_p for r in tested if r.paired is not None]
    assert [r.holm_p for r in tested] == pytest.approx(holm_step_down(raw)[0])  # type: ignore[arg-type]
    assert v.best is not None
    assert v.best.controller in ("a", "tie1", "tie2")
    for r in v.rows:
        if r.cell is not v.best and r.cell.controller != "worse":
            assert (r.verdict == "not_separable") == ((r.holm_p or 0) >= 0.05)
    assert {c.controller for c in v.ties} <= {"a", "tie1", "tie2"}


def test_a_controller_that_beats_the_lowest_geometric_mean_becomes_the_best(
        tmp_path: Path) -> None:
    """``a`` has the lower geometric mean (two seeds 1000x lower) but is higher at the other
    18 seeds: the signed-rank test says ``b`` is lower, so ``b`` is the best."""
    b = 1.0 + 0.001 * np.arange(20)
    a = np.where(np.arange(20) < 2, 1e-3, b + 0.01)
    study = write_study(tmp_path / "s", {("0.05", "a"): kept(a), ("0.05", "b"): kept(b)})
    ca, cb = study.cell("noise=0.05", "a"), study.cell("noise=0.05", "b")
    assert ca is not None
    assert cb is not None
    assert ca.gmean is not None
    assert cb.gmean is not None
    assert ca.gmean < cb.gmean
    v = vd.verdicts(study)[0]
    assert v.best is cb
    row = v.of("a")
    assert row is not None
    assert row.verdict == "worse"
    assert row.holm_p is not None
    assert row.holm_p < 0.05


def test_a_condition_where_every_run_raised(tmp_path: Path) -> None:
    study = write_study(tmp_path / "s", {("0.05", "a"): [(None, None)] * 8,
                                         ("0.05", "b"): [(None, None)] * 8})
    v = vd.verdicts(study)[0]
    assert v.best is None
    assert [r.verdict for r in v.rows] == ["too_few_seeds"] * 2
    assert "none (no run has an SSD)" in "\n".join(rt.best_table(study))


def test_a_broken_pair_is_left_out(tmp_path: Path) -> None:
    """A run that raised (seed 3 of ``b``) or is missing (seed 5 of ``a``: no row) breaks
    its pair: 8 seeds, 6 pairs."""
    a = [(1.0 + 0.1 * i, True) for i in range(8)]
    b = [(None, None) if i == 3 else (1.5 + 0.1 * i, True) for i in range(8)]
    study = write_study(tmp_path / "s", {("0.05", "a"): a, ("0.05", "b"): b})
    cell = study.cell("noise=0.05", "a")
    assert cell is not None
    del cell.runs["5"]
    other = study.cell("noise=0.05", "b")
    assert other is not None
    from rmpc_cli.report.paired import compare

    assert compare(other, cell).n_pairs == 6
    assert compare(other, cell).seeds_won == 0


def test_a_seed_twice_in_a_cell_is_refused(tmp_path: Path) -> None:
    from rmpc_cli.errors import UserError

    write_study(tmp_path / "s", {("0.05", "a"): kept([1.0, 2.0])})
    path = tmp_path / "s" / "summary.csv"
    text = path.read_text(encoding="utf-8").replace("a-0.05-1,a,0.05,1,", "a-0.05-1,a,0.05,0,")
    path.write_text(text, encoding="utf-8")
    # the results reader refuses the repeated grid point before the study's own check
    with pytest.raises(UserError, match=r"summary.csv: line 3: grid point .*seed=0' given twice"):
        st.load_study(tmp_path / "s")


# --------------------------------------------------------------------------- findings


def test_findings_are_a_table_few_sentences_and_a_recommendation(tmp_path: Path) -> None:
    study = heavy_study(tmp_path)
    text = fd.findings_markdown([study])
    assert "| condition | a | b | c | d |" in text
    assert "| heavy noise=0.05 | " in text
    sentences = [line for line in text.splitlines() if line.startswith("- ")]
    assert 1 <= len(sentences) <= fd.MAX_SENTENCES
    assert "**Which controller should I use**" in text
    advice = fd.recommendation([study])
    assert [a.kind for a in advice] == ["noise"]
    got = verdict_map(study)
    near = [k for k in study.controllers
            if all(got[c, k] in vd.NEAR_BEST for c in study.conditions)]
    assert advice[0].everywhere == sorted(near, key=lambda k: (
        -sum(got[c, k] == "best" for c in study.conditions),
        advice[0].worst_ratio.get(k) or 1.0))
    rb.report([study.folder], tmp_path / "rep", figures=False)
    md = (tmp_path / "rep" / "recommendation.md").read_text(encoding="utf-8")
    assert md.startswith("# Which controller should I use")
    rec = read_csv(tmp_path / "rep" / "recommendation.csv")
    assert rec
    assert rec[0]["disturbance"] == "noise"
    assert rec[0]["role"] in ("use", "closest")


def test_identical_conditions_of_two_studies_are_one_row(tmp_path: Path) -> None:
    same = {("0.05", "a"): kept([1.0, 2.0, 3.0]), ("0.05", "b"): kept([1.5, 2.5, 3.5])}
    one = write_study(tmp_path / "x_dlc", same)
    two = write_study(tmp_path / "y_dlc", same)
    tables = "\n".join(fd.compact_tables([one, two]))
    assert tables.count("| dlc noise=0.05 = noise=0.05 |") == 1


# --------------------------------------------------------------------------- seed warning


STEP = """\
name: tseed
controller: {model: weight_tuning, ts: 0.2, horizon: 10, control_horizon: 5}
reference: {shape: step, amplitude: 1.0, t_step: 0.4}
simulation: {duration: 1.0}
"""


def test_a_seed_sweep_without_a_random_source_is_warned_about(tmp_path: Path) -> None:
    spec = tmp_path / "s.yaml"
    spec.write_text(STEP, encoding="utf-8")
    result = runner.invoke(app, ["sweep", "noise", "seed", "--spec", str(spec), "--values",
                                 "0.0,0.05", "--values", "0:3", "--no-plots", "--workers", "1",
                                 "--out", str(tmp_path / "out")])
    assert result.exit_code == 0, result.output
    assert ("tseed: no random source depends on the seed in 1 of 2 grid points" in
            result.output)
    assert "3 of its 8 runs repeat another run" in result.output
    only = runner.invoke(app, ["sweep", "seed", "--spec", str(spec), "--values", "0:1",
                               "--no-plots", "--workers", "1", "--out", str(tmp_path / "out2")])
    assert "in 1 of 1 grid points" in only.output  # noise 0: the two seeds are one run
    assert "1 of its 2 runs repeat another run" in only.output
    noisy = tmp_path / "n.yaml"
    noisy.write_text(STEP + "disturbance: {slip_noise_std: 0.001}\n", encoding="utf-8")
    result = runner.invoke(app, ["sweep", "seed", "--spec", str(noisy), "--values", "0:1",
                                 "--no-plots", "--workers", "1", "--out",
                                 str(tmp_path / "out3")])
    assert result.exit_code == 0, result.output
    assert "random source" not in result.output


def test_seed_matters_reads_every_listed_source() -> None:
    from rmpc_cli.execution.seeds import RANDOM_SOURCES, seed_matters

    zero = {"disturbance": {k.split(".")[1]: 0.0 for k in RANDOM_SOURCES}}
    assert not seed_matters(zero)
    for key in RANDOM_SOURCES:  # speed_noise_std too, before the schema has it
        one = {"disturbance": {**zero["disturbance"], key.split(".")[1]: 0.01}}
        assert seed_matters(one), key
    assert not seed_matters({"disturbance": {"output_noise_std": True}})
    assert not seed_matters({})


# --------------------------------------------------------------------------- figures


def test_study_figures_small_multiples_and_the_heat_map(tmp_path: Path) -> None:
    from rmpc_cli.report.study_figures import lane_heatmap, ssd_panels

    rng = np.random.default_rng(8)
    data: dict[tuple[str, str], Runs] = {}
    for level in ("0.0", "0.02", "0.1"):
        for k in ("p", "q", "p+kf", "q+kf"):
            data[level, k] = [(float(v), bool(v < 2.5)) for v in np.exp(rng.normal(0, 1, 12))]
    study = write_study(tmp_path / "fig_dlc", data)
    fig = ssd_panels(study)
    axes = fig.get_axes()
    assert len(axes) == 2  # without and with the filter
    for ax in axes:
        assert ax.get_yscale() == "log"
        assert [t.get_text() for t in ax.get_xticklabels()] == ["0.0", "0.02", "0.1"]
        assert ax.get_xlabel() == "measurement noise std (m)"
        assert len(ax.lines) >= 2
    assert axes[0].get_ylabel() == "SSD, geometric mean (m^2)"
    assert "without" in axes[0].get_title()
    assert "with the filter" in axes[1].get_title()
    heat = lane_heatmap(study)
    assert heat is not None
    ax = heat.get_axes()[0]
    assert ax.images[0].get_cmap().name == "cividis"
    labels = [t.get_text() for t in ax.get_xticklabels()]
    assert labels == ["0.0", "0.02", "0.1"]
    assert not any("=" in t for t in labels)
    texts = {t.get_text() for t in ax.texts}
    cell = study.cell("noise=0.1", "q")
    assert cell is not None
    assert f"{cell.kept}/{cell.n}" in texts
    assert ax.get_xlabel() == "measurement noise std (m)"
    # under 10 runs a cell is drawn as its runs (dots), not as an interval
    few = write_study(tmp_path / "few", {(lv, "p"): kept([1.0, 2.0, 4.0])
                                         for lv in ("0.0", "0.1")})
    dots = [line for line in ssd_panels(few).get_axes()[0].lines
            if line.get_linestyle() == "None" and len(line.get_xdata()) == 3]
    assert len(dots) == 2
