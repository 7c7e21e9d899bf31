"""The true robot: a rigid-body model plus friction and an external disturbance.

The plant is what the controller does not see. Its acceleration is Eq. (1) as printed,

``q̈ = M(q)⁻¹ (τ − C(q,q̇)q̇ − F(q̇) − G(q) − τ_d(t))``,

with ``F(q̇) = F_v q̇ + F_c sgn(q̇) + F_s sin(q̇)`` per joint (Eq. (52) is ``F_v = −0.5``,
``F_s = [−0.5, −0.1]``) and ``τ_d(t) = Σ_k A_k sin(ω_k t + φ_k) + offset`` per joint (Eq. (53)).
With Eq. (52)'s negative coefficients, "friction" subtracted as Eq. (1) prints it *adds* energy;
smcarm follows the paper as printed (docs/assumptions.md). Model error is a separate, explicit
choice: the controller's nominal model is a scaled copy of the plant's (``RobotModel.scaled``).
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from smcarm._jit import inline_kernel
from smcarm.robots.base import RobotModel


@dataclass(frozen=True)
class Friction:
    """Joint friction ``F(q̇) = viscous·q̇ + coulomb·sgn(q̇) + sine·sin(q̇)`` [N·m]."""

    viscous: np.ndarray
    coulomb: np.ndarray
    sine: np.ndarray

    @classmethod
    def none(cls, n: int) -> Friction:
        z = np.zeros(n)
        return cls(z, z.copy(), z.copy())

    def as_array(self) -> np.ndarray:
        """Coefficients stacked as ``(3, n)`` for :func:`friction_kernel`: the one path by
        which the closed loops (compiled and Python) evaluate this friction."""
        return np.vstack([self.viscous, self.coulomb, self.sine]).astype(float)

    def __call__(self, dq: np.ndarray) -> np.ndarray:
        """``F(q̇)`` (the plain definition; tests hold the loops' kernel to it)."""
        dq = np.asarray(dq, dtype=float)
        return self.viscous * dq + self.coulomb * np.sign(dq) + self.sine * np.sin(dq)


_BASIS_CACHE: OrderedDict = OrderedDict()
_BASIS_CACHE_SIZE = 4


def clear_basis_cache() -> None:
    """Forget the cached unit sines of :meth:`Disturbance.sample`."""
    _BASIS_CACHE.clear()


@dataclass(frozen=True)
class Disturbance:
    """External joint torque ``τ_d(t)``: a sum of sinusoids plus a constant, per joint.

    Parameters
    ----------
    amplitude, frequency, phase : ndarray, shape (K, n)
        Term ``k`` on joint ``i`` is ``amplitude[k,i] sin(frequency[k,i] t + phase[k,i])``
        (frequency in rad/s).
    offset : ndarray, shape (n,)
        Constant part [N·m].
    step_time : ndarray, shape (J,), optional
        Times [s] of step changes (default: none).
    step_amplitude : ndarray, shape (J, n), optional
        Torque added from ``step_time[j]`` on (``t ≥ step_time[j]``) [N·m].
    """

    amplitude: np.ndarray
    frequency: np.ndarray
    phase: np.ndarray
    offset: np.ndarray
    step_time: np.ndarray | None = None
    step_amplitude: np.ndarray | None = None

    @classmethod
    def none(cls, n: int) -> Disturbance:
        e = np.zeros((0, n))
        return cls(e, e.copy(), e.copy(), np.zeros(n))

    def __call__(self, t: np.ndarray | float) -> np.ndarray:
        """``τ_d`` at times ``t``: shape ``(len(t), n)`` (or ``(n,)`` for a scalar)."""
        t = np.asarray(t, dtype=float)
        arg = t[..., None, None] * self.frequency + self.phase
        out = (self.amplitude * np.sin(arg)).sum(-2) + self.offset
        if self.step_time is not None and len(self.step_time):
            on = (t[..., None] >= self.step_time).astype(float)
            out = out + on @ self.step_amplitude
        return out

    def sample(self, t: np.ndarray, key: tuple | None = None,
               out: np.ndarray | None = None) -> np.ndarray:
        """``τ_d`` at the times ``t`` (1-D), shape ``(len(t), n)``: what the closed loop applies.

        Equal to :meth:`__call__` (sines, steps and offset); the unit sines
        ``sin(ω t + φ)`` are cached per frequency, phase and time grid, so that Monte Carlo
        draws of the amplitudes, offset or steps cost a weighted sum instead of new sines.

        Parameters
        ----------
        t : ndarray, shape (M,)
            Times [s].
        key : tuple, optional
            Hashable name of the grid ``t`` (the simulator passes its step count, step and
            tableau); by default the grid is identified by its bytes.
        out : ndarray, shape (M, n), optional
            C-ordered float64 array the samples are written into (and returned): a batch
            writes each draw's straight into its stacked input. The values do not depend on it.
        """
        t = np.ascontiguousarray(t, dtype=float)
        f, ph = self.frequency, self.phase
        grid = key if key is not None else (t.shape, hash(t.tobytes()))
        ck = (f.shape, f.tobytes(), ph.tobytes(), grid)
        basis = _BASIS_CACHE.get(ck)
        if basis is None:
            basis = np.sin(t[:, None, None] * f + ph)          # (M, K, n)
            basis.flags.writeable = False
            _BASIS_CACHE[ck] = basis
            while len(_BASIS_CACHE) > _BASIS_CACHE_SIZE:
                _BASIS_CACHE.popitem(last=False)
        else:
            _BASIS_CACHE.move_to_end(ck)
        n = f.shape[-1]
        if out is None:
            out = np.empty((len(t), n))
        elif out.shape != (len(t), n) or out.dtype != np.float64 or not out.flags.c_contiguous:
            raise ValueError(f"out must be a C-ordered float64 array of shape {(len(t), n)}")
        # in place, joint by joint (broadcasting an (n,) row over (M, n) runs an inner loop of
        # n elements): the values of einsum("mkn,kn->mn", basis, amplitude) + offset
        amp = self.amplitude
        offset = np.broadcast_to(np.asarray(self.offset), (n,))
        if amp.shape[0] == 1 and not np.any((offset == 0) & np.signbit(offset)):
            # one sine: einsum's sum is 0 + a·b, which is a·b but for the sign of a zero
            # product; adding an offset other than -0 gives both the same bits
            for i in range(n):
                np.multiply(basis[:, 0, i], amp[0, i], out=out[:, i])
                out[:, i] += offset[i]
        else:
            np.einsum("mkn,kn->mn", basis, amp, out=out)
            for i in range(n):
                out[:, i] += offset[i]
        if self.step_time is not None and len(self.step_time):
            on = (t[:, None] >= self.step_time).astype(float)
            out += on @ self.step_amplitude
        return out

    def derivative(self, t: np.ndarray | float) -> np.ndarray:
        """``dτ_d/dt`` at times ``t`` (steps excluded: their derivative is a Dirac pulse)."""
        t = np.asarray(t, dtype=float)
        arg = t[..., None, None] * self.frequency + self.phase
        return (self.amplitude * self.frequency * np.cos(arg)).sum(-2)


@dataclass(frozen=True)
class Plant:
    """The true world the controller acts on.

    Parameters
    ----------
    model : RobotModel
        True rigid-body dynamics.
    friction : Friction
    disturbance : Disturbance
    engine : {"smcarm", "mujoco"}
        Who integrates the plant: smcarm's Runge–Kutta loop, or MuJoCo from the robot's URDF
        (:mod:`smcarm.plant.mujoco`).
    integrator : {"RK4", "implicitfast", "Euler", "implicit"}
        MuJoCo's integrator (``engine = "mujoco"`` only).
    """

    model: RobotModel
    friction: Friction = field(default=None)  # type: ignore[assignment]
    disturbance: Disturbance = field(default=None)  # type: ignore[assignment]
    engine: str = "smcarm"
    integrator: str = "RK4"

    def __post_init__(self):
        if self.friction is None:
            object.__setattr__(self, "friction", Friction.none(self.model.n))
        if self.disturbance is None:
            object.__setattr__(self, "disturbance", Disturbance.none(self.model.n))

    @property
    def n(self) -> int:
        return self.model.n

    def acceleration(self, t: float, q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Eq. (1): the joint acceleration under torque ``tau`` (NumPy, for checks)."""
        rhs = (np.asarray(tau, float) - self.model.bias(q, dq) - self.friction(dq)
               - self.disturbance(t))
        return np.linalg.solve(self.model.mass_matrix(q), rhs)


@inline_kernel
def friction_kernel(dq, fr, out):
    """``out = F(q̇)`` with coefficients ``fr`` stacked as ``(3, n)``."""
    for i in range(dq.shape[0]):
        s = 0.0
        if dq[i] > 0.0:
            s = 1.0
        elif dq[i] < 0.0:
            s = -1.0
        out[i] = fr[0, i] * dq[i] + fr[1, i] * s + fr[2, i] * np.sin(dq[i])
