"""numba's ``njit`` as the compiled kernels use it (:mod:`~rmpc_cli.controllers.lanekernel`,
:mod:`~rmpc_cli.controllers.treekernels`; docs/lane.md section 3, docs/multistage.md
section 3).

- ``cache=True``: compiled once per machine into numba's cache (the package's
  ``__pycache__``, else the user's cache directory). Where no location is writable numba
  refuses ``cache=True`` when the function is decorated; the kernels are then compiled in
  each process instead (a few seconds once per process), not refused.
- ``error_model="numpy"``: a float division by zero gives inf or NaN, as in numpy, instead
  of raising from compiled code; the kernels' finiteness checks then refuse the result and
  the callers fall back to DAQP. Divisions by non-zero numbers round the same either way.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

import numba

_F = TypeVar("_F", bound=Callable[..., Any])


def compiled(fn: _F) -> _F:
    """``numba.njit(cache=True, error_model="numpy")`` of ``fn``, without the cache where
    numba finds no writable cache location; typed as ``fn`` (numba ships no type hints)."""
    try:
        out: _F = numba.njit(cache=True, error_model="numpy")(fn)
    except RuntimeError:  # "cannot cache function ...: no locator available"
        out = numba.njit(error_model="numpy")(fn)
    return out
