"""The outcome of one closed-loop run: its data, its measures and its own plots."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .metrics import DEFAULT_LOST


@dataclass
class Result:
    """Time histories of one run, sampled every simulation step (rows = times).

    Attributes
    ----------
    t : ndarray (N,)
        Times [s].
    q, dq : ndarray (N, n)
        Joint positions [rad] and velocities [rad/s].
    q_ref, dq_ref, ddq_ref : ndarray (N, n)
        Joint reference and its derivatives.
    tau : ndarray (N, n)
        Applied torque [N·m].
    qdd : ndarray (N, n)
        Plant acceleration [rad/s²].
    z : ndarray (N, nz)
        Controller internal states (BIFTSMC: ``s``, ``∫(ξ3ϑ3 + ϑ2)``, ``u_sw``, n each).
    x, x_ref : ndarray (N, d) or None
        Actual and desired end-effector positions [m] for task-space references.
    controller, scenario : str
        Labels.
    window : tuple of float
        Evaluation window of the metrics [s].
    task_labels : tuple of str
        Names of the task-space coordinates.
    lost : tuple of float
        Thresholds of the ``lost`` status: window RMS joint error [rad] and task error [m].
    torque_limit, velocity_limit : ndarray (n,) or None
        The model's limits, for the ``tau_over`` / ``dq_over`` metrics.
    status : str
        ``"ok"`` or ``"lost"`` for a finished run (``"diverged"`` / ``"error"`` are rows of
        runs that gave no Result); see :func:`smcarm.metrics.run_status`.
    status_detail : str
        One line saying why (the worst error against its threshold, limits exceeded).
    """

    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    q_ref: np.ndarray
    dq_ref: np.ndarray
    ddq_ref: np.ndarray
    tau: np.ndarray
    qdd: np.ndarray
    z: np.ndarray
    x: np.ndarray | None
    x_ref: np.ndarray | None
    controller: str
    scenario: str
    window: tuple[float, float] = (1.0, 15.0)
    task_labels: tuple[str, ...] = ("x", "y")
    lost: tuple[float, float] = DEFAULT_LOST
    torque_limit: np.ndarray | None = None
    velocity_limit: np.ndarray | None = None
    status: str = "ok"
    status_detail: str = ""

    @property
    def n(self) -> int:
        """Number of joints."""
        return self.q.shape[1]

    @property
    def e(self) -> np.ndarray:
        """Joint position error ``q − q_ref``."""
        return self.q - self.q_ref

    @property
    def de(self) -> np.ndarray:
        """Joint velocity error ``q̇ − q̇_ref``."""
        return self.dq - self.dq_ref

    def metrics(self, t0: float | None = None, t1: float | None = None) -> dict[str, float]:
        """All measures over the window (default: the scenario's); see :mod:`smcarm.metrics`."""
        from .metrics import metrics

        w0, w1 = self.window
        return metrics(self, w0 if t0 is None else t0, w1 if t1 is None else t1)

    def rms_errors(self, t0: float | None = None, t1: float | None = None) -> dict[str, float]:
        """RMS errors of Eq. (51) over the window."""
        from .metrics import rms_errors

        w0, w1 = self.window
        return rms_errors(self, w0 if t0 is None else t0, w1 if t1 is None else t1)

    def plot(self, path=None):
        """Overview figure of this run (errors, velocity errors, torques).

        Parameters
        ----------
        path : str or Path, optional
            Where to save a PNG; the figure is returned either way.
        """
        from .plots import plot_comparison

        return plot_comparison([self], path=path)
