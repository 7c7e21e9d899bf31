"""The model type every robot in smcarm shares.

A model is data (a parameter vector) plus functions over it, in the spirit of Pinocchio's
``Model``/algorithms split. The two kernels the control loop needs have fixed signatures so that the
compiled simulator can take any model:

``mass_matrix(q, p, out)``
    writes the joint-space inertia ``M(q)`` (n × n) into ``out``.
``bias(q, dq, p, out)``
    writes ``C(q, q̇) q̇ + G(q)`` (n) into ``out``.

A model kind may also give its forward dynamics, ``forward_dynamics(q, dq, tau, p, out)``:
``q̈ = M(q)⁻¹ (τ − C(q, q̇) q̇ − G(q))`` into ``out``, registered for its mass-matrix kernel
(:func:`register_forward_dynamics`); the simulated plant then calls it instead of ``M`` and an
LU solve (the tree models: the articulated-body algorithm, O(n)).

Kernels that Numba compiled (``compiled=True``) run inside the compiled loop; other kernels (for
instance Pinocchio bindings) run through the same laws from a Python loop.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np


@dataclass(frozen=True)
class RobotModel:
    """Rigid-body dynamics of a fixed-base serial robot.

    Parameters
    ----------
    name : str
        Human-readable name, e.g. ``"planar2r"``.
    n : int
        Number of actuated joints.
    params : ndarray
        Parameter vector passed to every kernel.
    mass_matrix_kernel, bias_kernel : callable
        See the module docstring for their signatures.
    inertial_index : tuple of int
        Entries of ``params`` that scale linearly with the inertia (masses and inertias). Scaling
        them by ``s`` scales ``M``, ``C`` and ``G`` by ``s``: that is how model error is made.
    fk, jacobian, jacobian_dot, ik : callable
        Task-space functions, vectorised over leading axes of ``q``: ``fk(q, p) -> x``,
        ``jacobian(q, p) -> J``, ``jacobian_dot(q, dq, p) -> J̇``, ``ik(x, p, branch) -> q``.
    coriolis_matrix : callable, optional
        ``C(q, q̇)`` as a matrix, used by the identity checks (``Ṁ − 2C`` skew-symmetric).
    task_labels : tuple of str
        Names of the task-space coordinates (``("x", "y")`` for a planar arm).
    compiled : bool
        Whether the kernels are Numba functions usable inside the compiled loop.
    joint_names : tuple of str
        Names of the actuated joints (URDF models).
    torque_limit, velocity_limit : ndarray (n,), optional
        The actuators' torque [N·m or N] and velocity [rad/s or m/s] limits per joint (URDF
        ``effort`` / ``velocity``, or ``[robot] torque_limit`` / ``velocity_limit``); ``None``
        when unknown. Metrics report the peaks over them; ``[simulation] saturate`` clips the
        torque at ``torque_limit``.
    kinematics : ndarray, optional
        The end effector's kinematic tree (:func:`smcarm.robots.rbd.kinematic_tree`), for the
        compiled task-space kinematics :func:`smcarm.robots.rbd.task_kinematics` (the law
        input ``"task"``); ``None``: the model has none.
    """

    name: str
    n: int
    params: np.ndarray
    mass_matrix_kernel: Callable
    bias_kernel: Callable
    inertial_index: tuple[int, ...] = ()
    fk: Callable | None = None
    jacobian: Callable | None = None
    jacobian_dot: Callable | None = None
    ik: Callable | None = None
    coriolis_matrix: Callable | None = None
    task_labels: tuple[str, ...] = ("x", "y")
    compiled: bool = True
    joint_names: tuple[str, ...] = field(default=())
    torque_limit: np.ndarray | None = None
    velocity_limit: np.ndarray | None = None
    kinematics: np.ndarray | None = None

    def __repr__(self) -> str:
        # the generated repr prints the parameter array and every kernel
        kind = "Numba" if self.compiled else "Python"
        return (f"RobotModel({self.name!r}, n={self.n}, task={''.join(self.task_labels)}, "
                f"{len(self.params)} parameters, {kind} kernels)")

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """Joint-space inertia matrix ``M(q)`` (n × n)."""
        out = np.empty((self.n, self.n))
        self.mass_matrix_kernel(np.asarray(q, dtype=float), self.params, out)
        return out

    def bias(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """Bias vector ``C(q, q̇) q̇ + G(q)`` (n)."""
        out = np.empty(self.n)
        self.bias_kernel(np.asarray(q, dtype=float), np.asarray(dq, dtype=float),
                         self.params, out)
        return out

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """Gravity torque ``G(q)``: the bias at zero velocity."""
        return self.bias(q, np.zeros(self.n))

    def scaled(self, scale: float) -> RobotModel:
        """Copy of the model with every inertial parameter multiplied by ``scale``.

        ``M``, ``C`` and ``G`` are linear in masses and inertias, so the copy has exactly
        ``scale × M``, ``scale × C`` and ``scale × G``.
        """
        if not self.inertial_index:
            raise NotImplementedError(f"model {self.name!r} does not declare inertial parameters")
        p = self.params.copy()
        p[list(self.inertial_index)] *= scale
        return replace(self, params=p)

    def forward_dynamics(self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """``q̈ = M(q)⁻¹ (τ − C(q, q̇) q̇ − G(q))`` (n): the model kind's forward-dynamics kernel
        where it registered one, else an LU solve of ``M`` and the bias."""
        q, dq, tau = (np.asarray(a, dtype=float) for a in (q, dq, tau))
        fd = forward_dynamics_kernel(self.mass_matrix_kernel)
        if fd is None:
            return np.linalg.solve(self.mass_matrix(q), tau - self.bias(q, dq))
        out = np.empty(self.n)
        fd(q, dq, tau, self.params, out)
        return out


_FORWARD_DYNAMICS: dict[int, tuple[Callable, Callable]] = {}


def register_forward_dynamics(mass_matrix_kernel: Callable, kernel: Callable) -> None:
    """Declare ``kernel(q, dq, tau, p, out)`` the forward dynamics of the models whose
    mass-matrix kernel is ``mass_matrix_kernel`` (see the module docstring)."""
    _FORWARD_DYNAMICS[id(mass_matrix_kernel)] = (mass_matrix_kernel, kernel)


def forward_dynamics_kernel(mass_matrix_kernel: Callable) -> Callable | None:
    """The forward-dynamics kernel registered for ``mass_matrix_kernel``, or None."""
    hit = _FORWARD_DYNAMICS.get(id(mass_matrix_kernel))
    return hit[1] if hit is not None and hit[0] is mass_matrix_kernel else None
