"""Measurement disturbances: what the controller sees is not what the plant does."""

from __future__ import annotations

import numpy as np

from rmpc_cli.plant import FloatArray

CHANNELS = ("x", "y", "psi")


class MeasurementNoise:
    """Gaussian noise (std in m or rad) on the listed outputs plus a constant y offset (m).

    Three normal draws are taken every step whatever ``noise_on`` says, so the noise a channel
    gets depends only on the seed (common random numbers across specs that differ elsewhere).
    """

    def __init__(self, std: float, channels: list[str], offset: float, seed: int) -> None:
        self._rng = np.random.default_rng(seed)
        self._scale = std * np.array([1.0 if ch in channels else 0.0 for ch in CHANNELS])
        self._bias = np.array([0.0, offset, 0.0])

    def measure(self, state: FloatArray) -> FloatArray:
        """The measured state (3,) for a true state (3,)."""
        draw = self._rng.standard_normal(3)
        measured: FloatArray = np.asarray(state, dtype=float) + self._scale * draw + self._bias
        return measured
