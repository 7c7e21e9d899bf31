"""Performance measures of a run: Eq. (51) and the extras smcarm reports.

All measures are taken over the evaluation window ``t ∈ [t0, t1]`` (the scenario's; the paper's
is ``[1, 15] s``), sampled every simulation step, except ``tau_max`` which is the peak over the
whole run (it is the actuator requirement, start-up included).

* ``e_x``, ``e_y`` (task space) and ``e_1 … e_n`` (joints): RMS tracking errors, Eq. (51).
* ``ev_1 … ev_n``: RMS joint-velocity errors.
* ``tau_max``: ``max_t max_i |τ_i(t)|`` [N·m].
* ``tv_tau``: chattering measure, the total variation ``Σ_i Σ_k |τ_i(t_{k+1}) − τ_i(t_k)|`` of
  the torque over the window, summed over joints [N·m]. A smooth torque has a total variation of
  the order of its swing; a switching one adds twice its jump at every switch.
"""

from __future__ import annotations

import numpy as np


def window_mask(t: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """Samples with ``t0 ≤ t ≤ t1`` (tolerant to round-off in the time grid)."""
    eps = 1e-9 * max(1.0, abs(t1))
    m = (t >= t0 - eps) & (t <= t1 + eps)
    if m.sum() < 2:
        raise ValueError(f"window [{t0}, {t1}] s holds fewer than two samples of the run")
    return m


def _rms(a: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(np.square(a), axis=0))


def _window(result, t0: float | None, t1: float | None) -> tuple[float, float]:
    """``[t0, t1]``, each bound defaulting to the run's own window (its scenario's)."""
    w0, w1 = getattr(result, "window", (1.0, 15.0))
    return (w0 if t0 is None else t0), (w1 if t1 is None else t1)


def rms_errors(result, t0: float | None = None, t1: float | None = None) -> dict[str, float]:
    """RMS tracking errors of Eq. (51) over ``[t0, t1]`` (default: ``result.window``, the
    scenario's ``[metrics] window``).

    Returns
    -------
    dict
        ``e_x``, ``e_y`` (when the run has a task-space reference) then ``e_1 … e_n``, in m and
        rad.
    """
    t0, t1 = _window(result, t0, t1)
    m = window_mask(result.t, t0, t1)
    out: dict[str, float] = {}
    if result.x is not None:
        ex = _rms(result.x_ref[m] - result.x[m])
        for lab, v in zip(result.task_labels, ex, strict=True):
            out[f"e_{lab}"] = float(v)
    for i, v in enumerate(_rms(result.q_ref[m] - result.q[m])):
        out[f"e_{i + 1}"] = float(v)
    return out


def metrics(result, t0: float | None = None, t1: float | None = None) -> dict[str, float]:
    """Every column of ``metrics.csv`` for one run (see module docstring), over ``[t0, t1]``
    (default: ``result.window``, the scenario's ``[metrics] window``)."""
    t0, t1 = _window(result, t0, t1)
    m = window_mask(result.t, t0, t1)
    out = rms_errors(result, t0, t1)
    for i, v in enumerate(_rms(result.dq_ref[m] - result.dq[m])):
        out[f"ev_{i + 1}"] = float(v)
    out["tau_max"] = float(np.max(np.abs(result.tau)))
    out["tv_tau"] = float(np.abs(np.diff(result.tau[m], axis=0)).sum())
    return out


def metric_columns(n: int, task_labels: tuple[str, ...] | None) -> list[str]:
    """Column names of ``metrics.csv`` after ``controller``."""
    cols = [f"e_{lab}" for lab in (task_labels or ())]
    cols += [f"e_{i + 1}" for i in range(n)] + [f"ev_{i + 1}" for i in range(n)]
    return cols + ["tau_max", "tv_tau"]
