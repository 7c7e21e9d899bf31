"""Inverse kinematics by the Jacobian: an end-effector path solved for the joints, time by time.

:func:`solve_path` runs Newton iterations with damped least-squares steps
``Δq = Jᵀ (J Jᵀ + λ² I)⁻¹ (x_d − fk(q))`` on a URDF model's frame Jacobian (position only),
then ``q̇ = J_f⁻¹ ẋ_d`` and ``q̈ = J_f⁻¹ (ẍ_d − J̇ q̇)`` on the free joints' columns ``J_f``
(``J̇ q̇`` from Pinocchio's classical frame acceleration): the exact derivatives of ``q(t)``.
Each time starts from a prediction from the previous ones, so the solution stays on the branch
of the first guess. :class:`smcarm.scenario.references.IKReference` is the reference built on it.
"""

from __future__ import annotations

import numpy as np

from smcarm._jit import cached_kernel
from smcarm.errors import ScenarioError
from smcarm.linalg import lu_solve as _lu_solve
from smcarm.robots.base import RobotModel

#: Smallest accepted Hadamard ratio ``|det J| / Π_j ‖J_:,j‖`` (1 for orthogonal columns, 0 at a
#: singularity) along a path; below it the Jacobian counts as singular.
MIN_JACOBIAN_RATIO = 1e-6


def solve_path(model: RobotModel, t: np.ndarray, x, dx, ddx, q_init, free, tol: float = 1e-12,
               max_iter: int = 20, damping: float = 1e-6
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Joint positions, velocities and accelerations that put the end effector on a path.

    Parameters
    ----------
    model : RobotModel
        A URDF model (:func:`smcarm.robots.urdf.urdf_model`).
    t : ndarray, shape (N,)
        Increasing times [s], solved in this order.
    x, dx, ddx : array_like, shape (N, d)
        The path's position, velocity and acceleration at ``t``, in the model's task axes.
    q_init : array_like, shape (n,)
        Initial guess at the first time, and the value of the joints not in ``free``.
    free : array_like of int, shape (d,)
        The joints that move (0-based); the others are held at ``q_init``.
    tol : float
        Position tolerance of the solution [m].
    max_iter : int
        Newton iterations allowed per time (the first time gets ten times more).
    damping : float
        λ of the damped least-squares step [m].

    Returns
    -------
    q, dq, ddq : ndarray, shape (N, n)

    Raises
    ------
    ScenarioError
        Not a URDF model, IK not converging (a target outside the workspace) or a singular
        Jacobian, naming the time (field ``reference``).
    """
    from smcarm.robots.urdf import info

    uinfo = info(model)
    if uinfo is None:
        raise ScenarioError("inverse kinematics by Jacobian needs a URDF model",
                            field="reference")
    be = uinfo.backend
    pin = be.pin
    pm, pd, fid = be.model, be.kin, be.fid
    rows = np.asarray(be.axes, dtype=np.int64)
    LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    free = np.asarray(free, dtype=np.int64)
    n = model.n
    X = np.ascontiguousarray(x, dtype=float)
    dX = np.ascontiguousarray(dx, dtype=float)
    ddX = np.ascontiguousarray(ddx, dtype=float)
    N = len(t)
    Q, dQ, ddQ = np.empty((N, n)), np.zeros((N, n)), np.zeros((N, n))
    q = np.asarray(q_init, dtype=float).copy()
    zeros = np.zeros(n)
    work = np.empty((len(free), len(free) + 2))
    for k in range(N):
        if k:
            _predict(t, k, Q, dQ, ddQ, q)
        limit = max_iter * (10 if k == 0 else 1)
        for it in range(limit + 1):
            J6 = pin.computeFrameJacobian(pm, pd, be.configuration(q), fid, LWA)
            res = _ik_step(J6, pd.oMf[fid].translation, X[k], rows, free, q,
                           damping, tol, it == limit, work)
            if res <= tol:
                break
            if it == limit:
                raise ScenarioError(
                    f"inverse kinematics did not converge at t = {t[k]:.4g} s "
                    f"(residual {res:.3g} m after {limit} iterations): target "
                    f"{np.round(X[k], 4).tolist()} m is outside the workspace or at a "
                    f"singularity", field="reference")
        _ik_velocity(J6, rows, free, dX[k], dQ[k], work)
        pin.forwardKinematics(pm, pd, be.configuration(q), dQ[k], zeros)
        drift = pin.getFrameClassicalAcceleration(pm, pd, fid, LWA).linear
        ratio = _ik_acceleration(J6, rows, free, ddX[k], drift, ddQ[k], work)
        if not ratio >= MIN_JACOBIAN_RATIO:
            raise ScenarioError(
                f"the Jacobian is singular on the path at t = {t[k]:.4g} s; move the "
                f"path away from the workspace boundary", field="reference")
        Q[k] = q
    return Q, dQ, ddQ


# ---- compiled pieces of the inverse kinematics (small dense algebra, no allocation) ---------

@cached_kernel
def _predict(t, k, Q, dQ, ddQ, q):
    """Third-order Taylor prediction of ``q(t_k)`` from the previous solutions (the jerk by a
    difference of the last two accelerations), so that most times need no Newton step."""
    h = t[k] - t[k - 1]
    for i in range(q.shape[0]):
        jerk = 0.0
        if k >= 2:
            jerk = (ddQ[k - 1, i] - ddQ[k - 2, i]) / (t[k - 1] - t[k - 2])
        q[i] = Q[k - 1, i] + h * (dQ[k - 1, i] + h * (0.5 * ddQ[k - 1, i] + h * jerk / 6.0))


@cached_kernel
def _ik_step(J6, pos, x, rows, free, q, damping, tol, last, work):
    """Residual ``‖x − fk(q)‖``; above ``tol`` (and not ``last``) also apply one damped
    least-squares step ``q_f += Jᵀ (J Jᵀ + λ² I)⁻¹ (x − fk(q))`` to the free joints."""
    d = rows.shape[0]
    err = np.empty(d)
    r2 = 0.0
    for a in range(d):
        err[a] = x[a] - pos[rows[a]]
        r2 += err[a] * err[a]
    res = np.sqrt(r2)
    if res <= tol or last:
        return res
    A = work[:, :d]
    y = work[:, d]
    for a in range(d):
        for b in range(d):
            acc = 0.0
            for c in range(d):
                acc += J6[rows[a], free[c]] * J6[rows[b], free[c]]
            A[a, b] = acc
        A[a, a] += damping * damping
    if not _lu_solve(A, err, y):
        return np.inf
    for c in range(d):
        acc = 0.0
        for a in range(d):
            acc += J6[rows[a], free[c]] * y[a]
        q[free[c]] += acc
    return res


@cached_kernel
def _ik_velocity(J6, rows, free, dx, dq, work):
    """``q̇_f = J_f⁻¹ ẋ`` (held joints: 0)."""
    d = rows.shape[0]
    A = work[:, :d]
    b = np.empty(d)
    y = np.empty(d)
    for a in range(d):
        b[a] = dx[a]
        for c in range(d):
            A[a, c] = J6[rows[a], free[c]]
    _lu_solve(A, b, y)
    for i in range(dq.shape[0]):
        dq[i] = 0.0
    for c in range(d):
        dq[free[c]] = y[c]


@cached_kernel
def _ik_acceleration(J6, rows, free, ddx, drift, ddq, work):
    """``q̈_f = J_f⁻¹ (ẍ − J̇ q̇)``; returns the Hadamard ratio of ``J_f``."""
    d = rows.shape[0]
    A = work[:, :d]
    b = np.empty(d)
    y = np.empty(d)
    norms = 1.0
    for c in range(d):
        acc = 0.0
        for a in range(d):
            A[a, c] = J6[rows[a], free[c]]
            acc += A[a, c] ** 2
        norms *= np.sqrt(acc)
    for a in range(d):
        b[a] = ddx[a] - drift[rows[a]]
    ok = _lu_solve(A, b, y)
    det = 1.0
    for a in range(d):
        det *= abs(A[a, a])
    for i in range(ddq.shape[0]):
        ddq[i] = 0.0
    for c in range(d):
        ddq[free[c]] = y[c]
    if not ok or norms == 0.0:
        return 0.0
    return det / norms
