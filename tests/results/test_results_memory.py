"""Memory of results read back: a stated multiple of the file's size (docs/limits.md).

Reading a results CSV keeps it by column (numbers as float64, text as bytes) and counts what
it keeps as it reads: a file that would need more than ``RESULT_MEMORY_FACTOR`` times its size
is refused. Measured here with ``tracemalloc`` (deterministic: allocations, not time), on a
file like rmpc's and on hostile ones built to cost the most per byte; the size limit then
keeps a file at the limit within 2 GB. ``benchmarks/results_memory.py`` measures the same
on larger files, with the resident set and whole commands.
"""

from __future__ import annotations

import csv
import io
import random
import tracemalloc
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from rmpc_cli.config import limits
from rmpc_cli.results.run import TRAJECTORY_COLUMNS

SLACK = 1 << 18  # the reader's own constant costs (the header, buffers: ~95 kB measured)
#: rows of the hostile files: large enough that SLACK is at most ~the file's size (the
#: per-byte cost has settled by then), small enough that tracing stays quick
ROWS = 4000


def _trajectory(rows: int, cell: Callable[[random.Random], str]) -> str:
    rng = random.Random(0)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(TRAJECTORY_COLUMNS)
    for k in range(rows):
        w.writerow([str(k) if name in ("step", "iterations") else "optimal"
                    if name == "status" else "" if name == "d_est" else cell(rng)
                    for name in TRAJECTORY_COLUMNS])
    return buf.getvalue()


def _summary(rows: int, metric: str | None, error: str = "") -> str:
    from rmpc_cli.results.metrics import METRIC_KEYS

    rng = random.Random(1)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["run_id", "controller", "seed", "status", "error", *METRIC_KEYS])
    for i in range(rows):
        w.writerow([f"controller-{('a', 'b')[i % 2]}_seed-{i // 2}_{i:010x}", ("a", "b")[i % 2],
                    i // 2, "error" if error else "ok", error,
                    *(metric if metric is not None else repr(rng.random())
                      for _ in METRIC_KEYS)])
    return buf.getvalue()


def _peak(read: Callable[[], Any]) -> tuple[int, Any]:
    tracemalloc.start()
    try:
        try:
            result: Any = read()
        except ValueError as exc:
            result = exc
        return tracemalloc.get_traced_memory()[1], result
    finally:
        tracemalloc.stop()


def test_rmpcs_own_trajectory_costs_less_than_its_size(tmp_path: Path) -> None:
    """Numbers parsed into float64 as they are read: ~0.5 x the text (it was ~10 x)."""
    from rmpc_cli.results.store import read_trajectory

    path = tmp_path / "trajectory.csv"
    path.write_text(_trajectory(ROWS, lambda r: repr(r.gauss(0.0, 3.0))), encoding="utf-8")
    size = path.stat().st_size
    peak, data = _peak(lambda: read_trajectory(path))
    assert len(data["x"]) == ROWS
    assert peak <= size + SLACK, peak / size


@pytest.mark.parametrize(("kind", "make", "outcome"), [
    ("summary, rmpc's", lambda n: _summary(n, None), "read"),
    ("summary, every run raised", lambda n: _summary(
        n, "", "RuntimeError: the solver stopped"), "read"),
    ("summary, 1-character metrics", lambda n: _summary(n, "1"), "read"),
    ("summary, empty metrics, no error", lambda n: _summary(n, ""), "either"),
    ("trajectory, 0.5 everywhere", lambda n: _trajectory(n, lambda r: "0.5"), "read"),
    ("trajectory, 1-character numbers", lambda n: _trajectory(n, lambda r: "5"), "refused"),
])
def test_any_results_file_costs_at_most_the_stated_multiple(
        tmp_path: Path, kind: str, make: Callable[[int], str], outcome: str) -> None:
    """Hostile files of tiny cells either fit the budget or are refused once over it: the
    memory taken stays within RESULT_MEMORY_FACTOR times the size either way."""
    from rmpc_cli.results.store import read_trajectory

    path = tmp_path / ("trajectory.csv" if kind.startswith("trajectory") else "summary.csv")
    path.write_text(make(ROWS), encoding="utf-8")
    size = path.stat().st_size
    if path.name == "trajectory.csv":
        peak, result = _peak(lambda: read_trajectory(path))
    else:
        from rmpc_cli.results.store import read_summary

        peak, result = _peak(lambda: read_summary(path))
    assert peak <= limits.RESULT_MEMORY_FACTOR * size + SLACK, (kind, peak / size)
    if outcome == "refused":  # 8 bytes a number for 2 bytes of text: over the budget
        assert isinstance(result, ValueError)
        assert f"would need more than {limits.RESULT_MEMORY_FACTOR} times" in str(result)
    elif outcome == "read":
        assert not isinstance(result, Exception), result


def test_a_file_at_the_limit_fits_in_2_gb() -> None:
    """The budget (with 10% for the arrays' growth) times the limit, plus the program's own
    resident set (under 256 MiB with matplotlib loaded: benchmarks/results_memory.py)."""
    worst = limits.MAX_RESULT_FILE_BYTES * limits.RESULT_MEMORY_FACTOR * 1.1
    assert worst + (256 << 20) <= 2e9
