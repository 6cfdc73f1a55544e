"""Kinematic bicycle model (paper eq. 1): dynamics, integrators and Jacobians.

Pure numpy. The state is ``s = (x, y, psi)`` in m, m, rad; the input is the slip angle
``beta`` (rad) of the centre-of-mass velocity, held constant over each sample (zero-order
hold). Speed ``V`` (m/s) is constant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Bicycle:
    """Geometry and speed of a kinematic bicycle.

    Parameters
    ----------
    speed : float
        Constant speed V, m/s.
    lf, lr : float
        Distances from the centre of mass to the front and rear axles, m.
    """

    speed: float
    lf: float
    lr: float

    @property
    def ratio(self) -> float:
        """``l_r / (l_f + l_r)``: the slope of beta against tan(delta_f) (dimensionless)."""
        return self.lr / (self.lf + self.lr)

    def beta_from_delta(self, delta: float) -> float:
        """Slip angle beta (rad) produced by front steering angle ``delta`` (rad)."""
        return math.atan(self.ratio * math.tan(delta))

    def delta_from_beta(self, beta: float) -> float:
        """Front steering angle (rad) that produces slip angle ``beta`` (rad)."""
        return math.atan(math.tan(beta) / self.ratio)

    def derivative(self, s: FloatArray, beta: float) -> FloatArray:
        """Continuous-time dynamics ``ds/dt`` (m/s, m/s, rad/s), shape (3,)."""
        v = self.speed
        heading = s[2] + beta
        return np.array(
            [v * math.cos(heading), v * math.sin(heading), v / self.lr * math.sin(beta)]
        )

    def euler(self, s: FloatArray, beta: float, ts: float) -> FloatArray:
        """One forward-Euler step of length ``ts`` s (paper eq. 19), shape (3,)."""
        return s + ts * self.derivative(s, beta)

    def jacobians(self, s: FloatArray, beta: float, ts: float) -> tuple[FloatArray, FloatArray]:
        """Jacobians of the Euler model ``s+ = s + ts f(s, beta)``.

        Returns
        -------
        A : ndarray, shape (3, 3)
            ``d s+ / d s``.
        B : ndarray, shape (3,)
            ``d s+ / d beta``.
        """
        v = self.speed
        heading = s[2] + beta
        sh, ch = math.sin(heading), math.cos(heading)
        a = np.eye(3)
        a[0, 2] = -ts * v * sh
        a[1, 2] = ts * v * ch
        b = np.array([-ts * v * sh, ts * v * ch, ts * v / self.lr * math.cos(beta)])
        return a, b

    def affine(
        self, s0: FloatArray, beta0: float, ts: float
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Affine model ``s+ = A s + B beta + c`` of the Euler step at ``(s0, beta0)``.

        ``c = f(s0, beta0) - A s0 - B beta0`` is the paper's K term, so the model is exact at
        the operating point. Returns ``A`` (3, 3), ``B`` (3,), ``c`` (3,).
        """
        a, b = self.jacobians(s0, beta0, ts)
        c = self.euler(s0, beta0, ts) - a @ s0 - b * beta0
        return a, b, c


def integrate(
    bike: Bicycle, s: FloatArray, beta: float, ts: float, substeps: int, method: str
) -> FloatArray:
    """Advance the plant over one sample of ``ts`` s with ``beta`` held constant.

    Parameters
    ----------
    method : {"rk4", "euler"}
        Classical Runge-Kutta or forward Euler, each with ``substeps`` equal sub-steps.
    """
    h = ts / substeps
    state = np.array(s, dtype=float)
    for _ in range(substeps):
        if method == "euler":
            state = state + h * bike.derivative(state, beta)
        else:
            k1 = bike.derivative(state, beta)
            k2 = bike.derivative(state + 0.5 * h * k1, beta)
            k3 = bike.derivative(state + 0.5 * h * k2, beta)
            k4 = bike.derivative(state + h * k3, beta)
            state = state + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return state
