"""Signal references ``y_ref(t)`` on a straight road along +x (the paper's Figs. 2-4)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from rmpc_cli.references.base import Drawing, ErrorSample, FloatArray, Window


@dataclass(frozen=True)
class Step:
    """A step of ``amplitude`` m at ``t_step`` s: ``y_ref = amplitude`` for ``t >= t_step``."""

    amplitude: float
    t_step: float

    def __call__(self, t: FloatArray) -> FloatArray:
        return np.where(np.asarray(t) >= self.t_step - 1e-12, self.amplitude, 0.0)


@dataclass(frozen=True)
class Sine:
    """``y_ref = amplitude * sin(2 pi frequency t + phase)``: m, Hz, rad."""

    amplitude: float
    frequency: float
    phase: float

    def __call__(self, t: FloatArray) -> FloatArray:
        return self.amplitude * np.sin(2.0 * math.pi * self.frequency * np.asarray(t) + self.phase)


class SignalTracker:
    """Previews ``y_ref(t_k + i Ts)``, i = 1..p, or holds ``y_ref(t_k)`` without preview."""

    def __init__(self, signal: Step | Sine, preview: bool, speed: float) -> None:
        self._signal = signal
        self._preview = preview
        self._speed = speed

    def window(self, t: float, measured: FloatArray, ts: float, horizon: int) -> Window:
        steps = np.arange(1, horizon + 1, dtype=float)
        times = t + steps * ts if self._preview else np.full(horizon, t)
        ys = self._signal(times)
        xs = measured[0] + self._speed * ts * steps
        return Window(points=np.column_stack([xs, ys]), headings=np.zeros(horizon))

    def error(self, t: float, true_state: FloatArray) -> ErrorSample:
        y_ref = float(self._signal(np.array(t)))
        return ErrorSample(error=float(true_state[1]) - y_ref, x_ref=float(true_state[0]),
                           y_ref=y_ref, progress=float(true_state[0]))


@dataclass(frozen=True)
class SignalReference:
    """A signal reference as the closed loop uses it."""

    signal: Step | Sine
    preview: bool
    kind: Literal["signal", "path"] = "signal"

    def tracker(self, speed: float) -> SignalTracker:
        return SignalTracker(self.signal, self.preview, speed)

    def default_duration(self, speed: float) -> float | None:
        return None

    def initial_pose(self) -> tuple[float, float, float] | None:
        return None

    def drawing(self, t_end: float, speed: float) -> Drawing:
        t = np.linspace(0.0, t_end, 801)
        return Drawing(line=np.column_stack([speed * t, self.signal(t)]))
