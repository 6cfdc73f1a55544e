"""A finished closed-loop run: per-step arrays plus what produced them (no I/O here)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rmpc_cli.plant import FloatArray

#: trajectory.csv columns, in order (SPEC.md section 7 requires the first twelve).
COLUMNS = (
    "step", "t", "x", "y", "psi", "beta", "delta", "y_ref", "y_meas", "error",
    "solve_time_s", "status", "x_ref", "x_meas", "psi_meas", "beta_cmd", "iterations",
    "progress",
)
#: Columns only some controllers log, after :data:`COLUMNS` when present: ``nmpc``'s SQP
#: iterations and final step norm (rad; NaN for ``solver: ipopt``). Existing runs keep
#: their files byte for byte.
EXTRA_COLUMNS = ("sqp_iterations", "step_norm")
INT_COLUMNS = ("step", "iterations", "sqp_iterations")
STR_COLUMNS = ("status",)


@dataclass(frozen=True)
class Run:
    """Arrays of one run, one entry per control step k (state at ``t_k = k Ts``).

    Attributes
    ----------
    data : dict
        Column name -> array of length ``steps`` (see :data:`COLUMNS`): positions in m,
        angles in rad, times in s; ``status`` holds strings, ``step``/``iterations`` ints.
    spec : dict
        The fully resolved spec (plain data), as written to ``spec.yaml``.
    info : dict
        Run-level facts: ``solver``, ``total_time_s``, ``run_status``, ``error_message``.
    """

    data: dict[str, Any]
    spec: dict[str, Any]
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def steps(self) -> int:
        """Number of control steps."""
        return len(self.data["step"])

    def column(self, name: str) -> FloatArray:
        """A numeric column as a float array."""
        return np.asarray(self.data[name], dtype=float)

    def to_frame(self) -> dict[str, Any]:
        """The columns as a plain dict (e.g. ``pandas.DataFrame(run.to_frame())``)."""
        return {name: self.data[name] for name in (*COLUMNS, *EXTRA_COLUMNS)
                if name in self.data}
