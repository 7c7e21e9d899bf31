"""The outcome of one closed-loop run: its data and its measures (its file and its figure are
outputs/'s: :mod:`smcarm.outputs.results`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from smcarm.analysis.metrics import DEFAULT_LOST, DEFAULT_STEP_TOL

#: Arrays of a saved result: name → (unit, meaning). ``x``/``x_ref`` only for task-space runs.
SIGNALS = {
    "t": ("s", "time"),
    "q": ("rad", "joint position"),
    "dq": ("rad/s", "joint velocity"),
    "q_ref": ("rad", "reference joint position"),
    "dq_ref": ("rad/s", "reference joint velocity"),
    "ddq_ref": ("rad/s^2", "reference joint acceleration"),
    "tau": ("N m", "applied joint torque"),
    "qdd": ("rad/s^2", "plant joint acceleration"),
    "z": ("-", "controller internal states"),
    "x": ("m", "end-effector position"),
    "x_ref": ("m", "desired end-effector position"),
    "err": ("rad", "local error estimate of q over the step ending at t (NaN: none)"),
}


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
        The model's limits, for the ``tau_peak_ratio`` / ``dq_peak_ratio`` metrics.
    err : ndarray (N,) or None
        Local error estimate [rad] of the joint positions over the step that ends at each
        sample, ``max_i |q_i − q̂_i|`` (DP5's embedded pair; NaN at ``t = 0`` and where there
        is none; None: not recorded). Its window mean over the largest window RMS joint error is
        the ``step_err`` metric.
    step_tol : float
        ``step_err`` above which the run is flagged ``step-dependent`` (``[metrics] step_tol``).
    status : str
        ``"ok"`` or ``"lost"`` for a finished run (``"diverged"`` / ``"error"`` are rows of
        runs that gave no Result); see :func:`smcarm.analysis.metrics.run_status`.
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
    err: np.ndarray | None = None
    step_tol: float = DEFAULT_STEP_TOL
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
        """All measures over the window (default: the scenario's); see
        :mod:`smcarm.analysis.metrics`."""
        from smcarm.analysis.metrics import metrics

        w0, w1 = self.window
        return metrics(self, w0 if t0 is None else t0, w1 if t1 is None else t1)

    def rms_errors(self, t0: float | None = None, t1: float | None = None) -> dict[str, float]:
        """RMS errors of Eq. (51) over the window."""
        from smcarm.analysis.metrics import rms_errors

        w0, w1 = self.window
        return rms_errors(self, w0 if t0 is None else t0, w1 if t1 is None else t1)

    def save(self, path) -> Path:
        """Write the time series and labels to an NPZ file (format: docs/outputs.md): what
        :func:`smcarm.outputs.results.save_result` does, reached through :data:`RESULT_IO`."""
        return _io("save")(self, path)

    def plot(self, path=None):
        """Overview figure of this run (errors, velocity errors, torques):
        :func:`smcarm.outputs.results.plot_result`, reached through :data:`RESULT_IO`.

        Parameters
        ----------
        path : str or Path, optional
            Where to save a PNG; the figure is returned either way.
        """
        return _io("plot")(self, path)


#: The file and figure functions behind :meth:`Result.save` and :meth:`Result.plot`. They are
#: outputs/'s (:mod:`smcarm.outputs.results` fills this when imported, and ``smcarm/__init__``
#: imports it), so that analysis/ imports nothing above it (tests/test_rooms.py).
RESULT_IO: dict[str, object] = {}


def _io(name: str):
    try:
        return RESULT_IO[name]
    except KeyError:  # smcarm/__init__ imports outputs.results, so only a broken install
        raise RuntimeError(f"Result.{name} needs smcarm.outputs.results imported") from None
