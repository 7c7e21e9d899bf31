"""Desired trajectories: task-space paths turned into joint references, and joint-space ones.

Every reference answers ``sample(t) -> (q_ref, dq_ref, ddq_ref)`` for an array of times (rows =
times). A task-space reference also answers ``task(t)`` with the desired end-effector position,
which the metrics compare against the forward kinematics of the measured joints.

The paper's path is the circle of Eq. (50), ``X_d = 0.3 + 0.05 cos t``, ``Y_d = 0.15 + 0.05 sin t``.
Joint references come from inverse kinematics (``q_ref``), then ``q̇_ref = J⁻¹ ẋ_d`` and
``q̈_ref = J⁻¹ (ẍ_d − J̇ q̇_ref)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._jit import cached_kernel
from .errors import ScenarioError
from .linalg import lu_solve as _lu_solve
from .models.base import RobotModel

#: Smallest accepted Hadamard ratio ``|det J| / Π_j ‖J_:,j‖`` (1 for orthogonal columns, 0 at a
#: singularity) along a path; below it the Jacobian counts as singular.
MIN_JACOBIAN_RATIO = 1e-6


@dataclass(frozen=True)
class Circle:
    """A circle in the plane: ``x = c + r [cos(ω t + φ), sin(ω t + φ)]``.

    Parameters
    ----------
    center : ndarray, shape (2,)
        Centre [m].
    radius : float
        Radius [m].
    omega : float
        Angular rate [rad/s].
    phase : float
        Angle at ``t = 0`` [rad].
    """

    center: np.ndarray
    radius: float
    omega: float = 1.0
    phase: float = 0.0

    def _angle(self, t):
        return self.omega * np.asarray(t, dtype=float) + self.phase

    def position(self, t):
        a = self._angle(t)
        return self.center + self.radius * np.stack([np.cos(a), np.sin(a)], -1)

    def velocity(self, t):
        a = self._angle(t)
        return self.radius * self.omega * np.stack([-np.sin(a), np.cos(a)], -1)

    def acceleration(self, t):
        a = self._angle(t)
        return -self.radius * self.omega ** 2 * np.stack([np.cos(a), np.sin(a)], -1)


@dataclass(frozen=True)
class TaskSpaceReference:
    """End-effector path tracked through the model's inverse kinematics.

    Parameters
    ----------
    model : RobotModel
        Kinematics used for the inverse problem (the true arm's geometry).
    path : Circle
        Desired end-effector path.
    branch : str
        IK branch (``"down"`` or ``"up"`` elbow for the planar arm).
    """

    model: RobotModel
    path: Circle
    branch: str = "down"

    def task(self, t: np.ndarray) -> np.ndarray:
        """Desired end-effector position at times ``t``, shape ``(len(t), 2)``."""
        return self.path.position(t)

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Joint reference ``(q, q̇, q̈)`` at times ``t``.

        Raises
        ------
        ScenarioError
            A point out of reach, or a (near-)singular Jacobian, naming the time.
        """
        t = np.atleast_1d(np.asarray(t, dtype=float))
        p = self.model.params
        x, dx, ddx = self.path.position(t), self.path.velocity(t), self.path.acceleration(t)
        try:
            q = self.model.ik(x, p, self.branch)
        except ScenarioError as err:
            bad = _first_unreachable(self.model, x)
            raise ScenarioError(f"{err.message} at t = {t[bad]:.4g} s", err.source,
                                err.field) from None
        J = self.model.jacobian(q, p)
        dq, k = solve_batched(J, dx, MIN_JACOBIAN_RATIO)
        if k >= 0:
            raise ScenarioError(
                f"the Jacobian is singular on the path at t = {t[k]:.4g} s (|det J| / product "
                f"of column norms < {MIN_JACOBIAN_RATIO:g}); move the path away from the "
                f"workspace boundary", field="reference")
        Jd = self.model.jacobian_dot(q, dq, p)
        ddq, _ = solve_batched(J, ddx - np.einsum("...ij,...j->...i", Jd, dq), 0.0)
        return q, dq, ddq


def solve_batched(J: np.ndarray, rhs: np.ndarray, min_ratio: float) -> tuple[np.ndarray, int]:
    """Solve ``J[k] x[k] = rhs[k]`` for a stack of small square matrices.

    Returns the solutions and the index of the first matrix whose Hadamard ratio
    ``|det J| / Π_j ‖J_:,j‖`` is below ``min_ratio`` (``-1`` if none).
    """
    J = np.ascontiguousarray(J, dtype=float)
    rhs = np.ascontiguousarray(rhs, dtype=float)
    out = np.empty_like(rhs)
    k = _solve_batched(J.reshape(-1, J.shape[-2], J.shape[-1]), rhs.reshape(-1, rhs.shape[-1]),
                       min_ratio, out.reshape(-1, rhs.shape[-1]))
    return out, int(k)


@cached_kernel
def _solve_batched(J, rhs, min_ratio, out):
    n = J.shape[1]
    A = np.empty((n, n))
    bb = np.empty(n)
    first_bad = -1
    for k in range(J.shape[0]):
        norms = 1.0
        for c in range(n):
            acc = 0.0
            for r in range(n):
                A[r, c] = J[k, r, c]
                acc += J[k, r, c] ** 2
            norms *= np.sqrt(acc)
        for r in range(n):
            bb[r] = rhs[k, r]
        ok = _lu_solve(A, bb, out[k])
        det = 1.0
        for r in range(n):
            det *= abs(A[r, r])
        if first_bad < 0 and (not ok or not det >= min_ratio * norms):
            first_bad = k
    return first_bad


def _first_unreachable(model: RobotModel, x: np.ndarray) -> int:
    for k in range(len(x)):
        try:
            model.ik(x[k:k + 1], model.params, "down")
        except ScenarioError:
            return k
    return 0
