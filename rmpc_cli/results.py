"""The results contract on disk (SPEC.md section 7): writing and reading run folders.

``results/<name>/<run id>/`` holds ``spec.yaml`` (resolved), ``trajectory.csv`` (full
precision), ``metrics.json`` and ``figures/``. Every file is written to a temporary name
and renamed, and a run folder is assembled beside its final place and renamed into it, so an
interrupted run never leaves a half-written file or folder.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import json
import math
import os
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from rmpc_cli.run import COLUMNS, EXTRA_COLUMNS, INT_COLUMNS, STR_COLUMNS, Run
from rmpc_cli.spec import dump_yaml

SPEC_FILE = "spec.yaml"
TRAJECTORY_FILE = "trajectory.csv"
METRICS_FILE = "metrics.json"
FIGURES_DIR = "figures"
REQUIRED_FILES = (SPEC_FILE, TRAJECTORY_FILE, METRICS_FILE)


def spec_hash(spec_data: dict[str, Any]) -> str:
    """Short stable hash of a resolved spec (its ``sweep`` block aside)."""
    payload = {k: v for k, v in spec_data.items() if k != "sweep"}
    text = json.dumps(payload, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:10]


def _label(value: Any) -> str:
    text = f"{value:g}" if isinstance(value, float) else str(value)
    return "".join(ch if ch.isalnum() or ch in "-_." else "-" for ch in text)


def run_id(spec_data: dict[str, Any], swept: dict[str, Any] | None = None) -> str:
    """Run folder name: swept values (if any) or the model, then the spec hash."""
    if swept:
        prefix = "_".join(f"{_label(k.split('.')[-1])}-{_label(v)}" for k, v in swept.items())
    else:
        prefix = str(spec_data["controller"]["model"])
    return f"{prefix}_{spec_hash(spec_data)}"


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` via a temporary file and an atomic rename."""
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    with tmp.open("w", encoding="utf-8", newline="") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())
    tmp.replace(path)


def _cells(name: str, values: Any) -> list[str]:
    """One column as text: ints, strings, and floats as ``repr`` (shortest round trip)."""
    items = values.tolist() if isinstance(values, np.ndarray) else list(values)
    if name in STR_COLUMNS:
        return list(map(str, items))
    if name in INT_COLUMNS:
        return list(map(str, map(int, items)))
    return list(map(repr, map(float, items)))


def trajectory_csv(run: Run) -> str:
    """``trajectory.csv`` text: a header, then one row per step, floats as ``repr``."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    names = (*COLUMNS, *(name for name in EXTRA_COLUMNS if name in run.data))
    writer.writerow(names)
    steps = run.steps
    writer.writerows(zip(*(_cells(name, run.data[name])[:steps] for name in names),
                         strict=True))
    return buf.getvalue()


def _json_safe(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def metrics_json(metrics: dict[str, Any]) -> str:
    """``metrics.json`` text (non-finite numbers become null)."""
    return json.dumps({k: _json_safe(v) for k, v in metrics.items()}, indent=2) + "\n"


@contextlib.contextmanager
def staged_folder(final: Path) -> Iterator[Path]:
    """A temporary folder beside ``final`` that replaces it when the block succeeds."""
    final.parent.mkdir(parents=True, exist_ok=True)
    stage = final.with_name(f".{final.name}.partial{os.getpid()}")
    if stage.exists():
        shutil.rmtree(stage)
    stage.mkdir()
    try:
        yield stage
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    old = final.with_name(f".{final.name}.old{os.getpid()}")
    if final.exists():
        final.replace(old)
    stage.replace(final)
    if old.exists():
        shutil.rmtree(old, ignore_errors=True)


def render_run_files(run: Run, metrics: dict[str, Any]) -> dict[str, str]:
    """The text of spec.yaml, trajectory.csv and metrics.json, by file name.

    Pure: sweep workers render it, so that the writing parent only writes.
    """
    return {SPEC_FILE: dump_yaml(run.spec), TRAJECTORY_FILE: trajectory_csv(run),
            METRICS_FILE: metrics_json(metrics)}


def write_run_files(folder: Path, run: Run, metrics: dict[str, Any],
                    rendered: dict[str, str] | None = None) -> None:
    """Write spec.yaml, trajectory.csv and metrics.json into ``folder`` (atomically each),
    from ``rendered`` (:func:`render_run_files` of the same run) when given."""
    texts = rendered if rendered is not None else render_run_files(run, metrics)
    for name in (SPEC_FILE, TRAJECTORY_FILE, METRICS_FILE):
        atomic_write_text(folder / name, texts[name])


def is_complete(folder: Path) -> bool:
    """Whether a run folder holds every required file."""
    return all((folder / name).is_file() for name in REQUIRED_FILES)


def read_trajectory(path: Path) -> dict[str, Any]:
    """Columns of a ``trajectory.csv`` (floats exact, ints, status strings)."""
    with path.open(encoding="utf-8", newline="") as fh:
        rows = list(csv.DictReader(fh))
    header = list(rows[0].keys()) if rows else list(COLUMNS)
    data: dict[str, Any] = {}
    for name in header:
        values = [row[name] for row in rows]
        if name in STR_COLUMNS:
            data[name] = values
        elif name in INT_COLUMNS:
            data[name] = np.asarray([int(v) for v in values], dtype=np.int64)
        else:
            data[name] = np.asarray([float(v) for v in values], dtype=float)
    return data


def read_run(folder: Path) -> Run:
    """Load a run folder back into a :class:`Run` (metrics go into ``info``)."""
    spec = yaml.safe_load((folder / SPEC_FILE).read_text(encoding="utf-8"))
    data = read_trajectory(folder / TRAJECTORY_FILE)
    metrics = json.loads((folder / METRICS_FILE).read_text(encoding="utf-8"))
    info = {
        "solver": metrics.get("solver", ""),
        "total_time_s": metrics.get("total_time_s", 0.0),
        "run_status": metrics.get("status", "ok"),
        "metrics": metrics,
    }
    return Run(data=data, spec=spec, info=info)


def find_runs(root: Path) -> list[Path]:
    """Every complete run folder below ``root`` (sorted)."""
    return sorted(p.parent for p in root.rglob(METRICS_FILE)
                  if is_complete(p.parent) and not p.parent.name.startswith("."))
