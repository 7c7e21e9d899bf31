"""Closed-form planar two-link (2R) arm in a vertical plane: the robot of the paper's Table 1.

Joint angles are absolute for link 1 (from the +x axis) and relative for link 2. Gravity acts
along −y. Centre-of-mass distances ``lc1``, ``lc2`` are measured from each link's joint;
``I1``, ``I2`` are inertias about each link's centre of mass (docs/paper-notes.md, "Robot").

Parameter vector ``p = [l1, l2, m1, m2, lc1, lc2, I1, I2, g]``. The kernels are compiled into
each closed loop (not cached on their own as the tree kernels are): a fraction of a second each,
and inlined into the loop, where a call per stage would cost more than their arithmetic.
"""

from __future__ import annotations

import numpy as np

from smcarm._jit import kernel
from smcarm.errors import ScenarioError
from smcarm.robots.base import RobotModel, register_forward_dynamics

PARAM_NAMES = ("l1", "l2", "m1", "m2", "lc1", "lc2", "I1", "I2", "g")
#: Table 1 of the paper, SI units, g = 9.81 m/s².
PAPER_2R_PARAMS = {
    "l1": 0.3, "l2": 0.3,
    "m1": 11.941, "m2": 7.401,
    "lc1": 0.193, "lc2": 0.154,
    "I1": 150901.5816e-6, "I2": 78091.7067e-6,
    "g": 9.81,
}
_INERTIAL = (2, 3, 6, 7)  # m1, m2, I1, I2


@kernel
def mass_matrix_kernel(q, p, out):
    """``M(q)`` of the 2R arm into ``out`` (2 × 2)."""
    if q.shape[0] != 2 or out.shape[0] != 2 or out.shape[1] != 2:
        raise ValueError("planar2r kernel: q must have 2 entries and out be 2 x 2")
    l1, m2, lc1, lc2 = p[0], p[3], p[4], p[5]
    m1, I1, I2 = p[2], p[6], p[7]
    c2 = np.cos(q[1])
    out[0, 0] = I1 + I2 + m1 * lc1 * lc1 + m2 * (l1 * l1 + lc2 * lc2 + 2.0 * l1 * lc2 * c2)
    out[0, 1] = I2 + m2 * (lc2 * lc2 + l1 * lc2 * c2)
    out[1, 0] = out[0, 1]
    out[1, 1] = I2 + m2 * lc2 * lc2


@kernel
def bias_kernel(q, dq, p, out):
    """``C(q, q̇) q̇ + G(q)`` of the 2R arm into ``out``."""
    if q.shape[0] != 2 or dq.shape[0] != 2 or out.shape[0] != 2:
        raise ValueError("planar2r kernel: q, dq and out must have 2 entries")
    l1, m1, m2, lc1, lc2, g = p[0], p[2], p[3], p[4], p[5], p[8]
    h = m2 * l1 * lc2 * np.sin(q[1])
    c1 = np.cos(q[0])
    c12 = np.cos(q[0] + q[1])
    out[0] = -h * (2.0 * dq[0] * dq[1] + dq[1] * dq[1]) + (m1 * lc1 + m2 * l1) * g * c1 \
        + m2 * lc2 * g * c12
    out[1] = h * dq[0] * dq[0] + m2 * lc2 * g * c12


@kernel
def forward_dynamics_kernel(q, dq, tau, p, out):
    """``q̈ = M(q)⁻¹ (τ − C(q, q̇) q̇ − G(q))`` of the 2R arm into ``out``, in closed form: ``M``
    and the bias as :func:`mass_matrix_kernel` and :func:`bias_kernel` write them, then the
    2 × 2 solve that :func:`smcarm.linalg.lu_solve` makes (partial pivoting, the same
    operations, so the same rounding). A singular ``M`` gives non-finite entries."""
    if q.shape[0] != 2 or dq.shape[0] != 2 or tau.shape[0] != 2 or out.shape[0] != 2:
        raise ValueError("planar2r kernel: q, dq, tau and out must have 2 entries")
    l1, m1, m2, lc1, lc2, g = p[0], p[2], p[3], p[4], p[5], p[8]
    I1, I2 = p[6], p[7]
    c2 = np.cos(q[1])
    a00 = I1 + I2 + m1 * lc1 * lc1 + m2 * (l1 * l1 + lc2 * lc2 + 2.0 * l1 * lc2 * c2)
    a01 = I2 + m2 * (lc2 * lc2 + l1 * lc2 * c2)
    a10 = a01
    a11 = I2 + m2 * lc2 * lc2
    h = m2 * l1 * lc2 * np.sin(q[1])
    c1 = np.cos(q[0])
    c12 = np.cos(q[0] + q[1])
    r0 = tau[0] - (-h * (2.0 * dq[0] * dq[1] + dq[1] * dq[1]) + (m1 * lc1 + m2 * l1) * g * c1
                   + m2 * lc2 * g * c12)
    r1 = tau[1] - (h * dq[0] * dq[0] + m2 * lc2 * g * c12)
    if abs(a10) > abs(a00):                 # partial pivoting: swap the rows
        a00, a01, a10, a11 = a10, a11, a00, a01
        r0, r1 = r1, r0
    f = a10 / a00
    if f != 0.0:
        a11 -= f * a01
        r1 -= f * r0
    out[1] = r1 / a11
    out[0] = (r0 - a01 * out[1]) / a00


def coriolis_matrix(q, dq, p):
    """``C(q, q̇)`` (Christoffel form) so that ``Ṁ − 2C`` is skew-symmetric."""
    h = p[3] * p[0] * p[5] * np.sin(q[1])
    return np.array([[-h * dq[1], -h * (dq[0] + dq[1])], [h * dq[0], 0.0]])


def fk(q, p):
    """End-effector position ``[x, y]`` [m]; ``q`` has shape (..., 2)."""
    q = np.asarray(q, dtype=float)
    l1, l2 = p[0], p[1]
    q1, q12 = q[..., 0], q[..., 0] + q[..., 1]
    return np.stack([l1 * np.cos(q1) + l2 * np.cos(q12), l1 * np.sin(q1) + l2 * np.sin(q12)], -1)


def jacobian(q, p):
    """Geometric Jacobian ``∂x/∂q`` (..., 2, 2)."""
    q = np.asarray(q, dtype=float)
    l1, l2 = p[0], p[1]
    s1, c1 = np.sin(q[..., 0]), np.cos(q[..., 0])
    s12, c12 = np.sin(q[..., 0] + q[..., 1]), np.cos(q[..., 0] + q[..., 1])
    J = np.empty(q.shape[:-1] + (2, 2))
    J[..., 0, 0] = -l1 * s1 - l2 * s12
    J[..., 0, 1] = -l2 * s12
    J[..., 1, 0] = l1 * c1 + l2 * c12
    J[..., 1, 1] = l2 * c12
    return J


def jacobian_dot(q, dq, p):
    """Time derivative of the Jacobian along ``q̇`` (..., 2, 2)."""
    q, dq = np.asarray(q, dtype=float), np.asarray(dq, dtype=float)
    l1, l2 = p[0], p[1]
    s1, c1 = np.sin(q[..., 0]), np.cos(q[..., 0])
    s12, c12 = np.sin(q[..., 0] + q[..., 1]), np.cos(q[..., 0] + q[..., 1])
    w1, w12 = dq[..., 0], dq[..., 0] + dq[..., 1]
    Jd = np.empty(q.shape[:-1] + (2, 2))
    Jd[..., 0, 0] = -l1 * c1 * w1 - l2 * c12 * w12
    Jd[..., 0, 1] = -l2 * c12 * w12
    Jd[..., 1, 0] = -l1 * s1 * w1 - l2 * s12 * w12
    Jd[..., 1, 1] = -l2 * s12 * w12
    return Jd


def ik(x, p, branch="down"):
    """Analytic inverse kinematics.

    Parameters
    ----------
    x : array_like, shape (..., 2)
        End-effector positions [m].
    p : ndarray
        Parameter vector.
    branch : {"down", "up"}
        ``"down"``: elbow below the line from the base to the target (``q2 > 0``);
        ``"up"``: elbow above it (``q2 < 0``).

    Raises
    ------
    ScenarioError
        If a point is out of reach (the first offending index is named).
    """
    x = np.asarray(x, dtype=float)
    l1, l2 = p[0], p[1]
    c2 = (x[..., 0] ** 2 + x[..., 1] ** 2 - l1 ** 2 - l2 ** 2) / (2.0 * l1 * l2)
    bad = np.abs(c2) > 1.0
    if np.any(bad):
        i = np.flatnonzero(bad.ravel())[0]
        pt = x.reshape(-1, 2)[i]
        raise ScenarioError(
            f"point ({pt[0]:.4g}, {pt[1]:.4g}) m is out of reach (|x| must lie in "
            f"[{abs(l1 - l2):.4g}, {l1 + l2:.4g}] m)", field="reference")
    if branch not in ("down", "up"):
        raise ScenarioError(f"elbow must be 'down' or 'up', got {branch!r}",
                            field="reference.elbow")
    sgn = 1.0 if branch == "down" else -1.0
    s2 = sgn * np.sqrt(np.clip(1.0 - c2 ** 2, 0.0, None))
    q2 = np.arctan2(s2, c2)
    q1 = np.arctan2(x[..., 1], x[..., 0]) - np.arctan2(l2 * s2, l1 + l2 * c2)
    return np.stack([q1, q2], -1)


def planar2r(**overrides: float) -> RobotModel:
    """The planar 2R arm with Table 1's parameters, optionally overridden by name.

    Examples
    --------
    >>> arm = planar2r()
    >>> arm.mass_matrix([0.0, 0.5]).shape
    (2, 2)
    """
    unknown = set(overrides) - set(PARAM_NAMES)
    if unknown:
        raise ScenarioError(f"unknown planar2r parameter(s) {sorted(unknown)}; "
                            f"expected some of {list(PARAM_NAMES)}", field="robot")
    vals = {**PAPER_2R_PARAMS, **overrides}
    for k, v in vals.items():
        if k != "g" and not v > 0:
            raise ScenarioError(f"must be > 0, got {v}", field=f"robot.{k}")
    p = np.array([float(vals[k]) for k in PARAM_NAMES])
    return RobotModel(
        name="planar2r", n=2, params=p,
        mass_matrix_kernel=mass_matrix_kernel, bias_kernel=bias_kernel,
        inertial_index=_INERTIAL, fk=fk, jacobian=jacobian, jacobian_dot=jacobian_dot, ik=ik,
        coriolis_matrix=coriolis_matrix, task_labels=("x", "y"), compiled=True,
        joint_names=("joint1", "joint2"), kinematics=kinematic_tree(p),
    )


register_forward_dynamics(mass_matrix_kernel, forward_dynamics_kernel)


def kinematic_tree(p: np.ndarray) -> np.ndarray:
    """The arm as a kinematic tree (:func:`smcarm.robots.rbd.kinematic_tree`'s layout) for the
    compiled task-space kinematics: two revolute joints about the plane's normal ``z``, the
    second at ``(l1, 0, 0)`` in link 1, the end effector at ``(l2, 0, 0)`` in link 2, and the
    task along ``x, y``: :func:`fk`, :func:`jacobian` and :func:`jacobian_dot` compiled."""
    from smcarm.robots import rbd

    eye = np.eye(3).ravel()
    blocks = []
    for parent, offset in ((-1, 0.0), (0, float(p[0]))):
        blocks.append(np.concatenate([[parent, rbd.REVOLUTE, 0.0, 0.0, 1.0], eye,
                                      [offset, 0.0, 0.0]]))
    tree = np.concatenate([[2.0], np.zeros(rbd.layout(2)[2] - 1), *blocks])  # pack()-shaped
    return rbd.kinematic_tree(tree, 1, np.eye(3), np.array([float(p[1]), 0.0, 0.0]), (0, 1))
