"""Bad ``controller.robust`` blocks (docs/multistage.md, section 1): exit 2, one line naming the
key, nothing written, for ``rmpc validate``, ``rmpc run`` and ``--set`` alike."""

from __future__ import annotations

from pathlib import Path

import pytest

from rmpc_cli.config import limits
from tests import helpers

SPEC = """\
name: t
controller:
  model: {model}
  ts: 0.05
  horizon: 10
  control_horizon: 5
  robust: {robust}
reference:
  shape: double_lane_change
simulation:
  duration: 0.5
"""



@pytest.fixture(autouse=True)
def _in_tmp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)


def refused(*args: str) -> str:
    """``rmpc ARGS`` is refused with one line naming its problem, nothing written
    (:func:`tests.helpers.refused`); the line without its ``error: `` prefix."""
    [line] = helpers.refused(*args, absent="out")
    return line


BAD = [
    ("position", "{lr_scale: []}", "controller.robust.lr_scale", "empty"),
    ("position", "{speed_scale: [1.0, 0.0]}", "controller.robust.speed_scale", "> 0"),
    ("nmpc", "{lr_scale: [-0.8]}", "controller.robust.lr_scale", "> 0"),
    ("position", "{lr_scale: [20.0]}", "controller.robust.lr_scale", "MAX_SCENARIO_SCALE"),
    ("position", "{slip_offset: [0.6]}", "controller.robust.slip_offset", "MAX_SCENARIO_SLIP"),
    ("position", "{slip_offset: []}", "controller.robust.slip_offset", "empty"),
    ("position", "{lr_scale: [1.0, 1.0]}", "controller.robust.lr_scale", "twice"),
    ("position", "{lr_scale: [0.8, 0.9, 1.0, 1.1, 1.2, 1.3, 1.4], speed_scale: [0.7, 0.8, 0.9,"
     " 1.0, 1.1, 1.2], slip_offset: [-0.03, -0.02, -0.01, 0.0, 0.01, 0.02]}",
     "controller.robust", "MAX_SCENARIOS"),
    ("position", "{lr_scale: [0.8, 1.2], weights: [1.0]}", "controller.robust.weights",
     "1 weights for 2 scenarios"),
    ("position", "{lr_scale: [0.8, 1.2], weights: [1.0, -1.0]}", "controller.robust.weights.1",
     "greater than or equal to 0"),
    ("position", "{lr_scale: [0.8, 1.2], weights: [0.0, 0.0]}", "controller.robust.weights",
     "every weight is 0"),
    ("position", "{robust_horizon: 6}", "controller.robust.robust_horizon",
     "control_horizon"),
    ("position", "{robust_horizon: 0}", "controller.robust.robust_horizon", ""),
    ("position", "{objective: best}", "controller.robust.objective", "mean"),
    ("position", "{lr_scales: [1.0]}", "controller.robust.lr_scales", ""),
    ("velocity", "{lr_scale: [0.8, 1.2]}", "controller.robust", "position, nmpc only"),
    ("weight_tuning", "{}", "controller.robust", "position, nmpc only"),
    ("baseline", "{}", "controller.robust", "position, nmpc only"),
]


@pytest.mark.parametrize(("model", "robust", "key", "fragment"), BAD)
def test_a_bad_robust_block_is_refused_naming_its_key(tmp_path: Path, model: str,
                                                      robust: str, key: str,
                                                      fragment: str) -> None:
    spec = tmp_path / "spec.yaml"
    spec.write_text(SPEC.format(model=model, robust=robust), encoding="utf-8")
    line = refused("validate", str(spec))
    assert refused("run", str(spec), "--out", "out", "--no-plots") == line
    assert f": {key}: " in line, line
    assert line.startswith(f"{spec}:"), line
    assert fragment in line, line


def test_a_tree_over_the_move_limit_is_refused() -> None:
    """243 scenarios are allowed, but at control_horizon 10 their 2188 moves are not."""
    robust = ("{lr_scale: [0.8, 0.9, 1.0], speed_scale: [0.9, 1.0, 1.1], slip_offset: [-0.02,"
              " -0.01, 0.0, 0.01, 0.02, 0.03, 0.04, 0.05, 0.06, 0.07, 0.08, 0.09, 0.1, 0.11,"
              " 0.12, 0.13, 0.14, 0.15, 0.16, 0.17, 0.18, 0.19, 0.2, 0.21, 0.22, 0.23, 0.24]}")
    spec = Path("spec.yaml")
    spec.write_text(SPEC.format(model="position", robust=robust).replace(
        "control_horizon: 5", "control_horizon: 10"), encoding="utf-8")
    line = refused("validate", str(spec))
    assert ": controller.robust: " in line
    assert "MAX_TREE_MOVES" in line
    assert limits.MAX_SCENARIOS == 243


def test_a_bad_set_value_is_refused_naming_the_key() -> None:
    spec = Path("spec.yaml")
    spec.write_text(SPEC.format(model="position", robust="{}"), encoding="utf-8")
    line = refused("run", str(spec), "--out", "out", "--no-plots", "--set",
                   "controller.robust.lr_scale=[0.8,0]")
    assert "controller.robust.lr_scale" in line
    assert "> 0" in line


def test_worst_on_a_qp_only_cvxpy_solver_is_refused() -> None:
    spec = Path("spec.yaml")
    spec.write_text(SPEC.format(model="position", robust="{lr_scale: [0.8, 1.2], objective:"
                                " worst}").replace("ts: 0.05", "ts: 0.05\n  solver: osqp"),
                    encoding="utf-8")
    line = refused("run", str(spec), "--out", "out", "--no-plots")
    assert "controller.solver" in line
    assert "second-order cone" in line
