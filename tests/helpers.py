"""Shared test helpers: build specs and runs in memory, drive the CLI in-process.

:data:`runner` is the suite's one Typer ``CliRunner``; :func:`invoke` runs ``rmpc ARGS`` on
it and :func:`refused` checks the form of a refusal (exit 2, one ``error:`` line per problem,
no traceback, optionally naming a key at a spec line). ``tests/conftest.py`` hands the same
objects to tests as the ``cli`` and ``write_spec`` fixtures.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np
import typer.testing
import yaml
from typer.testing import CliRunner, Result

from rmpc_cli.cli import app
from rmpc_cli.config import registry
from rmpc_cli.config.limits import MAX_LINE_CHARS
from rmpc_cli.config.loading import spec_to_data, validate_data
from rmpc_cli.config.schema import ExperimentSpec
from rmpc_cli.execution.executors import TaskResult
from rmpc_cli.execution.experiment import Outcome, run_experiment
from rmpc_cli.execution.outputs import TIMING_COLUMNS

#: the controller blocks of every fast-path variant (the Table 2 columns, with both
#: linearizations of ``position``: ``position/current``), from the registry entries of the QP
#: kinds, so a newly registered QP controller is checked by every test that loops over these
CONTROLLER_VARIANTS: dict[str, dict[str, Any]] = registry.variants(
    k for k in registry.CONTROLLERS.values() if k.solves_qp)


def make_spec(**blocks: Any) -> ExperimentSpec:
    """A validated spec from keyword blocks (``controller={...}``, ``reference={...}``)."""
    data: dict[str, Any] = {"name": blocks.pop("name", "test")}
    data.update(blocks)
    data.setdefault("controller", {"model": "weight_tuning"})
    data.setdefault("reference", {"shape": "step"})
    return validate_data(data)


def run_in_memory(**blocks: Any) -> Outcome:
    """Run a spec without writing anything."""
    return run_experiment(make_spec(**blocks), Path())


def fingerprint(results: Iterable[TaskResult]) -> list[Any]:
    """What must not depend on the executor, bit for bit and as plain (JSON) data: every
    column but ``solve_time_s`` (float and int columns as their bytes), the metrics but the
    wall-time ones, and the spec. Raises if a result is an error."""
    prints: list[Any] = []
    for r in sorted(results, key=lambda r: r.index):
        if r.error or r.run is None or r.metrics is None:
            raise AssertionError(f"task {r.index} failed: {r.error}")
        columns: dict[str, Any] = {}
        for key, value in r.run.data.items():
            if key != "solve_time_s":
                arr = np.asarray(value)
                columns[key] = arr.tobytes().hex() if arr.dtype.kind in "fiub" else arr.tolist()
        metrics = {k: v for k, v in r.metrics.items() if k not in TIMING_COLUMNS}
        prints.append([r.index, columns, json.dumps(metrics, sort_keys=True),
                       spec_to_data(r.run.spec)])
    return prints


# ------------------------------------------------------------------------- the command line

def write_spec(folder: Path, spec: str | dict[str, Any], name: str = "spec.yaml") -> Path:
    """Write a spec file ``folder/name`` (created as needed); a mapping is dumped as YAML in
    its own key order. The ``write_spec`` fixture writes into the test's ``tmp_path``."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    path.write_text(spec if isinstance(spec, str) else yaml.safe_dump(spec, sort_keys=False),
                    encoding="utf-8")
    return path


def _command_once(build: Callable[[Any], Any]) -> Callable[[Any], Any]:
    """``typer.testing``'s command builder, with :data:`rmpc_cli.cli.app`'s command built
    once: Typer rebuilds it from the functions' signatures on every ``invoke`` (~14 ms here,
    paid thousands of times by the suite), where a real ``rmpc`` process builds it once."""
    built: list[Any] = []

    def get(app_: Any) -> Any:
        if app_ is not app:
            return build(app_)
        if not built:
            built.append(build(app_))
        return built[0]

    return get


typer.testing._get_command = _command_once(typer.testing._get_command)  # type: ignore[attr-defined]

#: the suite's one CLI runner (stdout and stderr apart, as a terminal shows them)
runner = CliRunner()


def invoke(*args: str | Path, **kwargs: Any) -> Result:
    """Run ``rmpc ARGS`` in-process (``kwargs`` go to ``CliRunner.invoke``)."""
    return runner.invoke(app, [str(a) for a in args], **kwargs)


def refused(*args: str | Path, count: int = 1, key: str | None = None,
            at: Path | str | None = None, line: int | None = None,
            absent: Path | str | None = None, quiet: bool = False) -> list[str]:
    """``rmpc ARGS`` is refused: exit 2, no traceback and no warning, exactly ``count``
    non-blank stderr lines, each ``error: ...`` and at most ``MAX_LINE_CHARS`` long.

    Parameters
    ----------
    count : int
        How many error lines (one per problem).
    key : str, optional
        The first line names this key: ``error: AT:N: KEY: ...`` (or ``error: AT: KEY: ...``
        without a line number; ``AT`` anything when not given).
    at : Path or str, optional
        The place the first line starts with (a spec file, a folder, ``--set '...'``).
    line : int, optional
        With ``key``: the spec line number the first line gives.
    absent : Path or str, optional
        A path that must not exist afterwards (nothing half-written).
    quiet : bool
        Nothing at all on stdout.

    Returns
    -------
    list of str
        The lines without their ``error: `` prefix.
    """
    res = invoke(*args)
    assert res.exit_code == 2, res.output
    assert "Traceback" not in res.output
    assert "Warning" not in res.output
    if quiet:
        assert res.stdout.strip() == "", res.stdout
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == count, lines
    assert all(ln.startswith("error: ") for ln in lines), lines
    assert all(len(ln) <= MAX_LINE_CHARS + len("error: ") for ln in lines), lines
    bare = [ln[len("error: "):] for ln in lines]
    if at is not None:
        assert bare[0].startswith(str(at)), bare[0]
    if key is not None:
        number = located(bare[0], at, key)
        assert line is None or number == line, (bare[0], line)
    if absent is not None:
        assert not Path(absent).exists(), f"{absent} was written"
    return bare


def located(text: str, at: Path | str | None, key: str) -> int | None:
    """The line number of ``AT:N: KEY: ...`` (None for ``AT: KEY: ...``); fails if ``text``
    does not name ``key`` after its place."""
    place = ".*?" if at is None else re.escape(str(at))
    match = re.match(rf"{place}(?::(\d+))?(?: \[[^\]]*\])?: {re.escape(key)}: ", text)
    assert match, text
    return None if match[1] is None else int(match[1])


class Cli:
    """``cli("run", spec)`` runs ``rmpc run SPEC`` in-process; ``cli.refused(...)`` checks a
    refusal (:func:`tests.helpers.refused`)."""

    runner = runner

    def __call__(self, *args: str | Path, **kwargs: Any) -> Result:
        return invoke(*args, **kwargs)

    refused = staticmethod(refused)


#: the ``write_spec`` fixture: ``write(spec, name="spec.yaml", folder=tmp_path) -> path``
SpecWriter = Callable[..., Path]
