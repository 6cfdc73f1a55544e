"""The kernels' njit (rmpc_cli/controllers/jit.py): numpy's error model and the fallback
where numba finds no writable cache location."""

from __future__ import annotations

import math
from typing import Any

import numba
import pytest

from rmpc_cli.controllers import jit


def _ratio(a: float, b: float) -> float:
    return a / b


def test_a_division_by_zero_gives_inf_not_an_exception() -> None:
    """numpy's error model: the kernels' finiteness checks see inf/NaN and fall back."""
    fn = jit.compiled(_ratio)
    assert fn(1.0, 4.0) == 0.25
    assert fn(1.0, 0.0) == math.inf
    assert math.isnan(fn(0.0, 0.0))


def test_no_writable_cache_location_compiles_without_the_cache(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """numba refuses ``cache=True`` at decoration when no cache location is writable (a
    read-only install and HOME): the kernel is compiled per process instead."""
    real = numba.njit
    calls: list[dict[str, Any]] = []

    def njit(*args: Any, **options: Any) -> Any:
        if args:  # numba's own calls while it compiles
            return real(*args, **options)
        calls.append(options)
        if options.get("cache"):
            raise RuntimeError("cannot cache function '_ratio': no locator available")
        return real(**options)

    monkeypatch.setattr(jit.numba, "njit", njit)
    fn = jit.compiled(_ratio)
    assert fn(3.0, 2.0) == 1.5
    assert calls == [{"cache": True, "error_model": "numpy"}, {"error_model": "numpy"}]
