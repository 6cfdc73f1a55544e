"""Shared test helpers: build specs and runs in memory."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from rmpc_cli.experiment import Outcome, run_experiment
from rmpc_cli.spec import ExperimentSpec, validate_data


def make_spec(**blocks: Any) -> ExperimentSpec:
    """A validated spec from keyword blocks (``controller={...}``, ``reference={...}``)."""
    data: dict[str, Any] = {"name": blocks.pop("name", "test")}
    data.update(blocks)
    data.setdefault("controller", {"model": "weight_tuning"})
    data.setdefault("reference", {"shape": "step"})
    return validate_data(data)


def run_in_memory(**blocks: Any) -> Outcome:
    """Run a spec without writing anything."""
    return run_experiment(make_spec(**blocks), Path(), None, plots=False)
