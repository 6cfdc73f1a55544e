"""The ``rmpc`` command line (Typer). Each command: load, call the library, print a summary.

Exit codes: 0 success; 2 bad input (one line per problem naming the file and key);
1 an unexpected internal error (a bug).
"""

from __future__ import annotations

import contextlib
import time
import traceback
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated, Any

import typer
from pydantic import BaseModel
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table

from rmpc_cli import __version__
from rmpc_cli.errors import UserError

app = typer.Typer(
    name="rmpc",
    help="Model Predictive Control experiments for a self-driving car's front steering.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
out = Console()
err = Console(stderr=True)

DebugOpt = Annotated[bool, typer.Option("--debug", help="Show tracebacks for errors.")]
ISSUES_URL = "https://github.com/rmpc/rmpc/issues"


@contextlib.contextmanager
def guarded(debug: bool) -> Iterator[None]:
    """Turn user errors into exit code 2 and bugs into exit code 1, without tracebacks."""
    try:
        yield
    except UserError as exc:
        if debug:
            traceback.print_exc()
        for line in exc.problems:
            err.print(f"[bold red]error:[/] {line}", highlight=False, soft_wrap=True)
        raise typer.Exit(2) from None
    except (typer.Exit, typer.Abort, KeyboardInterrupt):
        raise
    except Exception as exc:
        if debug:
            traceback.print_exc()
        err.print(
            f"[bold red]internal error (a bug in rmpc {__version__}):[/] "
            f"{type(exc).__name__}: {exc}\nPlease report it at {ISSUES_URL} with the spec and"
            " the output of the same command with --debug.",
            highlight=False, soft_wrap=True,
        )
        raise typer.Exit(1) from None


def _version(value: bool) -> None:
    if value:
        out.print(f"rmpc {__version__}")
        raise typer.Exit(0)


@app.callback()
def _main(
    version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True,
                                          help="Print the version and exit.")] = False,
) -> None:
    """rmpc: run, validate and list MPC steering experiments."""


class LazyProgress:
    """A progress bar that appears only once a run has taken more than ``delay`` seconds."""

    def __init__(self, label: str, delay: float = 1.5) -> None:
        self.label = label
        self.delay = delay
        self.start = time.perf_counter()
        self.bar: Progress | None = None
        self.task: Any = None

    def __call__(self, done: int, total: int) -> None:
        if self.bar is None:
            if time.perf_counter() - self.start < self.delay or done >= total:
                return
            self.bar = Progress(TextColumn("{task.description}"), BarColumn(),
                                TextColumn("{task.completed}/{task.total} steps"),
                                TimeRemainingColumn(), console=err, transient=True)
            self.bar.start()
            self.task = self.bar.add_task(self.label, total=total)
        self.bar.update(self.task, completed=done)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.stop()


def metrics_table(title: str, metrics: dict[str, Any]) -> Table:
    """A two-column rich table of a run's metrics."""
    table = Table(title=title, show_header=True, header_style="bold")
    table.add_column("metric")
    table.add_column("value", justify="right")
    for key, value in metrics.items():
        text = f"{value:.6g}" if isinstance(value, float) else str(value)
        table.add_row(key, text)
    return table


@app.command()
def run(
    spec: Annotated[Path, typer.Argument(help="Experiment spec (YAML).")],
    set_: Annotated[list[str] | None, typer.Option(
        "--set", help="Override a dotted key, e.g. --set controller.alpha=3 (repeatable).")] = None,
    out_dir: Annotated[Path, typer.Option("--out", help="Results root folder.")] = Path("results"),
    no_plots: Annotated[bool, typer.Option("--no-plots", help="Skip the figures.")] = False,
    pdf: Annotated[bool, typer.Option("--pdf", help="Also write PDF figures.")] = False,
    debug: DebugOpt = False,
) -> None:
    """Run one experiment and write results/<name>/<run id>/."""
    from rmpc_cli.experiment import run_experiment
    from rmpc_cli.spec import load_spec

    with guarded(debug):
        experiment = load_spec(spec, tuple(set_ or ()))
        progress = LazyProgress(f"{experiment.name} ({experiment.controller.model})")
        try:
            outcome = run_experiment(experiment, spec.parent, out_dir, plots=not no_plots,
                                     pdf=pdf, on_step=progress)
        finally:
            progress.close()
        out.print(metrics_table(f"{experiment.name}: {outcome.folder}", outcome.metrics))
        status = outcome.metrics["status"]
        if status != "ok":
            message = outcome.run.info["message"]
            err.print(f"[yellow]warning:[/] run status {status}: "
                      f"{outcome.metrics['solver_failures']} failed solves"
                      f"{'; ' + message if message else ''}")


@app.command()
def validate(
    spec: Annotated[Path, typer.Argument(help="Experiment spec (YAML).")],
    set_: Annotated[list[str] | None, typer.Option("--set", help="Override a dotted key.")] = None,
    debug: DebugOpt = False,
) -> None:
    """Check a spec (and its reference files) without running it: exit 0 or 2."""
    from rmpc_cli.experiment import resolve
    from rmpc_cli.spec import load_spec

    with guarded(debug):
        experiment = load_spec(spec, tuple(set_ or ()))
        resolve(experiment, spec.parent)
        out.print(f"{spec}: ok ({experiment.controller.model} on {experiment.reference.shape})")


def _fields(model: type[BaseModel], prefix: str = "") -> Iterator[tuple[str, str, str]]:
    for name, field in model.model_fields.items():
        key = f"{prefix}{name}"
        annotation = field.annotation
        subs = [a for a in getattr(annotation, "__args__", (annotation,))
                if isinstance(a, type) and issubclass(a, BaseModel)]
        if subs and name != "reference":
            yield from _fields(subs[0], f"{key}.")
            continue
        if field.is_required():
            default = "REQUIRED"
        elif field.default_factory is not None:
            default = repr(field.default_factory())  # type: ignore[call-arg]
        else:
            default = repr(field.default)
        yield key, default, field.description or ""


@app.command("list")
def list_() -> None:
    """Controllers, references and every spec key with units and defaults."""
    from rmpc_cli.controllers import DESCRIPTIONS
    from rmpc_cli.references import SHAPE_DOCS
    from rmpc_cli.spec import REFERENCE_MODELS, ExperimentSpec

    table = Table(title="controller.model", header_style="bold")
    table.add_column("model")
    table.add_column("what it is")
    for name, text in DESCRIPTIONS.items():
        table.add_row(name, text)
    out.print(table)
    table = Table(title="reference.shape", header_style="bold")
    for col in ("shape", "what it is", "parameters (default) [unit]"):
        table.add_column(col)
    for shape, model in REFERENCE_MODELS.items():
        params = ", ".join(f"{k} ({d}) {u}" for k, d, u in _fields(model) if k != "shape")
        table.add_row(shape, SHAPE_DOCS[shape], params)
    out.print(table)
    table = Table(title="spec keys", header_style="bold")
    for col in ("key", "default", "meaning [unit]"):
        table.add_column(col)
    for key, default, text in _fields(ExperimentSpec):
        table.add_row(key, default, text)
    out.print(table)


@app.command()
def plot(
    run_dir: Annotated[Path, typer.Argument(help="A run folder results/<name>/<run id>.")],
    pdf: Annotated[bool, typer.Option("--pdf", help="Also write PDF figures.")] = False,
    debug: DebugOpt = False,
) -> None:
    """Redraw the figures of a run folder from its files."""
    from rmpc_cli.experiment import resolve
    from rmpc_cli.results import SPEC_FILE, is_complete, read_run
    from rmpc_cli.spec import load_spec

    with guarded(debug):
        if not is_complete(run_dir):
            raise UserError(f"{run_dir}: not a complete run folder (needs spec.yaml, "
                            "trajectory.csv and metrics.json)")
        resolved = resolve(load_spec(run_dir / SPEC_FILE), run_dir)
        from rmpc_cli.plots import save_run_figures

        save_run_figures(read_run(run_dir), resolved.reference, run_dir, pdf=pdf)
        out.print(f"figures written to {run_dir / 'figures'}")


def main() -> None:
    """Console-script entry point."""
    app()
