"""Explicit Runge–Kutta tableaux for the fixed-step simulator.

``dp5`` is the fifth-order Dormand–Prince solution used without step-size control: Simulink's
fixed-step ODE5, which the paper used at 1 ms. Its seventh (FSAL) stage only serves the error
estimate, so a fixed step takes six evaluations. Its embedded fourth-order weights ``bhat``
(Dormand & Prince 1980) give the local error estimate ``h Σ (b_j − b̂_j) K_j`` from the same
stages, the seventh being ``f(t + h, y_new)``, the first stage of the next step: the simulator
records it per step (:mod:`smcarm.engine.simulator`, docs/numerics.md). ``rk4`` is the classical
fourth-order method and ``euler`` the forward Euler method; both are there to compare against,
and they have no embedded pair (no estimate).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Tableau:
    """Butcher tableau of an explicit Runge–Kutta method.

    Attributes
    ----------
    name : str
    A : ndarray, shape (s, s)
        Strictly lower-triangular stage coefficients.
    b : ndarray, shape (s,)
        Weights of the solution.
    c : ndarray, shape (s,)
        Stage times as fractions of the step.
    order : int
        Classical order of accuracy.
    bhat : ndarray, shape (s + 1,) or None
        Weights of the embedded lower-order solution over the ``s`` stages and the FSAL stage
        ``f(t + h, y_new)``; None for a method without an embedded pair.
    """

    name: str
    A: np.ndarray
    b: np.ndarray
    c: np.ndarray
    order: int
    bhat: np.ndarray | None = None

    @property
    def stages(self) -> int:
        return len(self.b)

    @property
    def error_weights(self) -> np.ndarray | None:
        """``b − b̂`` over the ``s + 1`` stages (the solution's weight of the FSAL stage is 0):
        the local error estimate of a step is ``h Σ_j error_weights[j] K_j``. None without an
        embedded pair."""
        if self.bhat is None:
            return None
        return np.append(self.b, 0.0) - self.bhat


DP5 = Tableau(
    "dp5",
    np.array([
        [0, 0, 0, 0, 0, 0],
        [1 / 5, 0, 0, 0, 0, 0],
        [3 / 40, 9 / 40, 0, 0, 0, 0],
        [44 / 45, -56 / 15, 32 / 9, 0, 0, 0],
        [19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729, 0, 0],
        [9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656, 0],
    ], dtype=float),
    np.array([35 / 384, 0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84]),
    np.array([0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1]),
    5,
    np.array([5179 / 57600, 0, 7571 / 16695, 393 / 640, -92097 / 339200, 187 / 2100, 1 / 40]),
)
RK4 = Tableau(
    "rk4",
    np.array([[0, 0, 0, 0], [0.5, 0, 0, 0], [0, 0.5, 0, 0], [0, 0, 1, 0]], dtype=float),
    np.array([1 / 6, 1 / 3, 1 / 3, 1 / 6]),
    np.array([0, 0.5, 0.5, 1.0]),
    4,
)
EULER = Tableau("euler", np.zeros((1, 1)), np.ones(1), np.zeros(1), 1)

TABLEAUX = {t.name: t for t in (DP5, RK4, EULER)}


def step(f: Callable[[float, np.ndarray], np.ndarray], t: float, y: np.ndarray, h: float,
         tab: Tableau) -> np.ndarray:
    """One explicit Runge–Kutta step of ``y' = f(t, y)`` (NumPy reference implementation).

    The compiled simulator applies the same tableau; this form exists for tests and notebooks.
    """
    k = np.empty((tab.stages,) + np.shape(y))
    for i in range(tab.stages):
        yi = y + h * np.tensordot(tab.A[i, :i], k[:i], axes=1) if i else y
        k[i] = f(t + tab.c[i] * h, yi)
    return y + h * np.tensordot(tab.b, k, axes=1)


def step_embedded(f: Callable[[float, np.ndarray], np.ndarray], t: float, y: np.ndarray,
                  h: float, tab: Tableau) -> tuple[np.ndarray, np.ndarray]:
    """One step of ``tab`` and of its embedded solution (NumPy reference implementation).

    Returns
    -------
    y_new : ndarray
        The solution of order ``tab.order`` (what :func:`step` returns).
    y_hat : ndarray
        The embedded solution ``y + h Σ b̂_j K_j``, the last stage being ``f(t + h, y_new)``.
        ``y_new − y_hat`` is the local error estimate the simulator records.

    Raises
    ------
    ValueError
        If ``tab`` has no embedded pair.
    """
    if tab.bhat is None:
        raise ValueError(f"tableau {tab.name!r} has no embedded pair (bhat)")
    k = np.empty((tab.stages + 1,) + np.shape(y))
    for i in range(tab.stages):
        yi = y + h * np.tensordot(tab.A[i, :i], k[:i], axes=1) if i else y
        k[i] = f(t + tab.c[i] * h, yi)
    y_new = y + h * np.tensordot(tab.b, k[:-1], axes=1)
    k[-1] = f(t + h, y_new)
    return y_new, y + h * np.tensordot(tab.bhat, k, axes=1)
