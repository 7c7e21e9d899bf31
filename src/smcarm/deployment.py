"""Deployment conditions of a sampled-data controller: sensors, actuators, estimated acceleration.

The control laws never change for deployment; everything here sits between the plant and the law
and is applied by the simulator's sampled mode (``simulation.control_period > 0``) at each control
instant ``t_k = k P`` (``P`` the control period). Every option is off by default, so a scenario
without a ``[deployment]`` table runs exactly as before (docs/deployment.md).

Sensors (:func:`measure`)
    ``q_m = Q(q) + n_q``, ``q̇_m = q̇ + n_q̇`` with ``Q(q) = δ·round(q/δ)``, ``δ = 2π / counts`` the
    encoder quantum, and ``n_q``, ``n_q̇`` Gaussian (std per joint), pre-generated from the
    scenario's seed so that a run is deterministic.
Actuators (:func:`actuate`)
    the command ``u_k`` (the law's torque, or the previous sample's with a one-sample computation
    delay) is clipped to ``|τ_i| ≤ τ_max,i`` and its change per sample to ``|τ_k − τ_{k−1}| ≤
    R_i P`` (torque-rate limit ``R_i``).
Acceleration for BIFTSMC's ``ϑ3`` (Eq. (24)), :func:`estimate`, from the measured velocity ``f_k``:
    * ``filtered_difference``: ``y_k = y_{k−1} + a ((f_k − f_{k−1})/P − y_{k−1})`` with
      ``a = P / (P + T_f)``, ``T_f = 1 / (2π f_c)``: a backward difference through a first-order
      low-pass of cut-off ``f_c`` [Hz] (backward-Euler discretisation). Delay ≈ ``T_f + P/2``;
      a smaller ``f_c`` trades lag for less noise.
    * ``levant``: Levant's robust exact differentiator, first order (Levant 1998, 2003),
      ``ż0 = v0 = −λ1 L^{1/2} |z0 − f|^{1/2} sgn(z0 − f) + z1``, ``ż1 = −λ0 L sgn(z1 − v0)``,
      discretised by forward Euler at ``P``; ``z1`` is the estimate of ``ḟ``. It is exact (after a
      finite time) for noise-free signals whose second derivative is bounded by ``L``; with noise of
      amplitude ``ε`` its error is ``O(√(L ε))``, and with sampling ``O(L P)``. ``L`` should be an
      upper bound of ``|q⃛|`` along the motion: too small and the estimate loses track of fast
      changes, too large and it amplifies noise. Defaults ``λ0 = 1.1``, ``λ1 = 1.5`` (Levant 2003).
Anti-windup (:func:`freeze_winding`), engine-side conditional integration
    on a joint whose command was modified by the actuator (saturation or rate limit), the update
    of the controller's internal states of that joint (``z[m]`` with ``m mod n = i``: laws store
    their states in blocks of ``n``) is skipped when a trial update would move the command further
    from what the actuator delivers, i.e. ``|τ_i(z + P ż) − τ_lim,i| > |τ_i(z) − τ_lim,i|``.
    Updates that bring the command back are kept, so the integrator unwinds on its own.

References: A. Levant, "Robust exact differentiation via sliding mode technique", Automatica 34
(1998); A. Levant, "Higher-order sliding modes, differentiation and output-feedback control",
Int. J. Control 76 (2003).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ._jit import inline_kernel, kernel

#: ``acceleration`` option → code used by the compiled loop.
ACCELERATION_MODES = {"plant": 0, "filtered_difference": 1, "levant": 2}
ANTI_WINDUP_MODES = {"none": 0, "conditional": 1}

#: Rows of the packed float settings ``dep_f`` (shape (7, n)), read by name in every kernel.
QUANTUM, TAU_MAX, RATE, FD_A, LEV_L, LEV_L0, LEV_L1 = range(7)
#: Entries of the packed integer options ``dep_i``: deployment on, delay samples, acceleration
#: mode (:data:`ACCELERATION_MODES`), anti-windup mode (:data:`ANTI_WINDUP_MODES`).
ON, DELAY, ACCEL, AW = range(4)


@dataclass(frozen=True)
class Deployment:
    """Sampled-control deployment options (all off by default; see the module docstring).

    Attributes
    ----------
    delay_samples : int
        0, or 1 for a one-sample computation delay (torque computed at ``t_k`` applied at
        ``t_{k+1}``).
    noise_q, noise_dq : ndarray (n,)
        Standard deviation of the Gaussian noise on ``q`` [rad] and ``q̇`` [rad/s].
    counts_per_rev : float
        Encoder counts per revolution (0 = no quantization).
    acceleration : {"plant", "filtered_difference", "levant"}
        Where BIFTSMC's ``q̈`` comes from.
    cutoff_hz : float
        Cut-off ``f_c`` of the filtered difference [Hz].
    levant_L : ndarray (n,)
        Levant's Lipschitz constant ``L`` (bound on ``|q⃛|``) [rad/s³].
    levant_lambda0, levant_lambda1 : float
        Levant's coefficients ``λ0``, ``λ1``.
    torque_limit, torque_rate_limit : ndarray (n,)
        ``|τ| ≤ torque_limit`` [N·m], ``|τ̇| ≤ torque_rate_limit`` [N·m/s] (``inf`` = none).
    anti_windup : {"none", "conditional"}
        Protection of the internal states when the actuator limits the command.
    seed : int
        Seed of the sensor noise.
    """

    delay_samples: int = 0
    noise_q: np.ndarray | float = 0.0
    noise_dq: np.ndarray | float = 0.0
    counts_per_rev: float = 0.0
    acceleration: str = "plant"
    cutoff_hz: float = 50.0
    levant_L: np.ndarray | float = 100.0
    levant_lambda0: float = 1.1
    levant_lambda1: float = 1.5
    torque_limit: np.ndarray | float = math.inf
    torque_rate_limit: np.ndarray | float = math.inf
    anti_windup: str = "conditional"
    seed: int = 0

    @property
    def active(self) -> bool:
        """Whether any option differs from the ideal controller."""
        return bool(self.delay_samples or np.any(np.asarray(self.noise_q) > 0)
                    or np.any(np.asarray(self.noise_dq) > 0) or self.counts_per_rev > 0
                    or self.acceleration != "plant"
                    or np.any(np.isfinite(np.asarray(self.torque_limit, dtype=float)))
                    or np.any(np.isfinite(np.asarray(self.torque_rate_limit, dtype=float))))

    def pack(self, n: int, period: float) -> tuple[np.ndarray, np.ndarray]:
        """``(dep_i, dep_f)`` for the compiled loop, given ``n`` joints and the control period."""
        dep_i = np.array([int(self.active), int(self.delay_samples),
                          ACCELERATION_MODES[self.acceleration],
                          ANTI_WINDUP_MODES[self.anti_windup]], dtype=np.int64)
        dep_f = np.zeros((7, n))
        dep_f[QUANTUM] = 2.0 * math.pi / self.counts_per_rev if self.counts_per_rev > 0 else 0.0
        dep_f[TAU_MAX] = np.broadcast_to(np.asarray(self.torque_limit, float), (n,))
        rate = np.broadcast_to(np.asarray(self.torque_rate_limit, float), (n,))
        fin = np.isfinite(rate)
        dep_f[RATE] = math.inf
        dep_f[RATE, fin] = rate[fin] * period  # largest torque step per sample
        tf = 1.0 / (2.0 * math.pi * self.cutoff_hz)
        dep_f[FD_A] = period / (period + tf)
        dep_f[LEV_L] = np.broadcast_to(np.asarray(self.levant_L, float), (n,))
        dep_f[LEV_L0] = self.levant_lambda0
        dep_f[LEV_L1] = self.levant_lambda1
        return dep_i, dep_f

    def noise(self, n: int, samples: int) -> np.ndarray:
        """Pre-generated sensor noise, shape ``(samples, 2, n)`` (``[:, 0]`` on q, ``[:, 1]`` on q̇).

        Drawn from ``numpy.random.default_rng(seed)`` so that a run is reproducible and
        independent of anything else the process did.
        """
        sq = np.broadcast_to(np.asarray(self.noise_q, float), (n,))
        sd = np.broadcast_to(np.asarray(self.noise_dq, float), (n,))
        if not (np.any(sq > 0) or np.any(sd > 0)):
            return np.zeros((samples, 2, n))
        g = np.random.default_rng(self.seed).standard_normal((samples, 2, n))
        g[:, 0] *= sq
        g[:, 1] *= sd
        return g


# ---- compiled pieces, called by the engine (engine/template.py) at control instants ---------

@inline_kernel
def measure(qs, dqs, noise, s, dep_f, qm, dqm):
    """Sensor model: ``q_m = Q(q) + n_q``, ``q̇_m = q̇ + n_q̇`` (sample ``s`` of the noise)."""
    for i in range(qs.shape[0]):
        d = dep_f[QUANTUM, i]
        q = qs[i]
        if d > 0.0:
            q = d * math.floor(q / d + 0.5)
        qm[i] = q + noise[s, 0, i]
        dqm[i] = dqs[i] + noise[s, 1, i]


@inline_kernel
def actuate(cmd, pend, tau, lim, first, dep_i, dep_f):
    """Actuator: delay, saturation and rate limit; updates ``tau`` (the held torque) in place.

    ``lim`` receives what the actuator would make of ``cmd`` now (for the anti-windup test).
    """
    n = cmd.shape[0]
    for i in range(n):
        u = cmd[i]
        if dep_i[DELAY] > 0:
            u = pend[i] if not first else cmd[i]
            pend[i] = cmd[i]
        tmax = dep_f[TAU_MAX, i]
        r = dep_f[RATE, i]
        prev = tau[i]
        for pass_ in range(2):
            v = u if pass_ == 0 else cmd[i]
            if v > tmax:
                v = tmax
            elif v < -tmax:
                v = -tmax
            if not first:
                if v > prev + r:
                    v = prev + r
                elif v < prev - r:
                    v = prev - r
            if pass_ == 0:
                tau[i] = v
            else:
                lim[i] = v


@inline_kernel
def estimate(f, est, first, P, dep_i, dep_f, out):
    """Acceleration estimate from the measured velocity ``f`` (one control period ``P`` later).

    ``est`` rows: previous ``f``, filtered difference ``y``, Levant's ``z0`` and ``z1``.
    """
    mode = dep_i[ACCEL]
    for i in range(f.shape[0]):
        if first:
            est[0, i] = f[i]
            est[1, i] = 0.0
            est[2, i] = f[i]
            est[3, i] = 0.0
        if mode == 1:
            raw = (f[i] - est[0, i]) / P
            est[1, i] += dep_f[FD_A, i] * (raw - est[1, i])
            est[0, i] = f[i]
            out[i] = est[1, i]
        else:
            L = dep_f[LEV_L, i]
            d = est[2, i] - f[i]
            sd = 1.0 if d > 0.0 else (-1.0 if d < 0.0 else 0.0)
            v0 = -dep_f[LEV_L1, i] * math.sqrt(L * abs(d)) * sd + est[3, i]
            out[i] = est[3, i]
            w = est[3, i] - v0
            sw = 1.0 if w > 0.0 else (-1.0 if w < 0.0 else 0.0)
            est[2, i] += P * v0
            est[3, i] += -P * dep_f[LEV_L0, i] * L * sw


@inline_kernel
def freeze_winding(cmd, lim, trial, dz, nz):
    """Conditional integration: zero ``dz`` of joints whose trial update winds further up."""
    n = cmd.shape[0]
    for i in range(n):
        if lim[i] != cmd[i] and abs(trial[i] - lim[i]) > abs(cmd[i] - lim[i]):
            for m in range(i, nz, n):
                dz[m] = 0.0


@kernel
def _run_estimator(f, P, dep_i, dep_f, out):
    n = f.shape[1]
    est = np.zeros((4, n))
    o = np.empty(n)
    for k in range(f.shape[0]):
        estimate(f[k], est, k == 0, P, dep_i, dep_f, o)
        for i in range(n):
            out[k, i] = o[i]


def estimate_derivative(f: np.ndarray, period: float, method: str = "levant", *,
                        cutoff_hz: float = 50.0, L: float = 100.0, lambda0: float = 1.1,
                        lambda1: float = 1.5) -> np.ndarray:
    """Run an acceleration estimator over sampled values (rows = samples every ``period``).

    Parameters
    ----------
    f : ndarray (N,) or (N, n)
        Samples of the signal to differentiate (a measured velocity).
    period : float
        Sampling period [s].
    method : {"filtered_difference", "levant"}
    cutoff_hz, L, lambda0, lambda1 : float
        Parameters (see the module docstring).

    Returns
    -------
    ndarray
        The estimate of ``ḟ`` at every sample, same shape as ``f``. This is the exact kernel the
        simulator runs, so tests on known signals apply to the closed loop.
    """
    f2 = np.ascontiguousarray(np.atleast_1d(np.asarray(f, float)))
    flat = f2.ndim == 1
    if flat:
        f2 = f2[:, None]
    dep = Deployment(acceleration=method, cutoff_hz=cutoff_hz, levant_L=L,
                     levant_lambda0=lambda0, levant_lambda1=lambda1)
    dep_i, dep_f = dep.pack(f2.shape[1], period)
    out = np.empty_like(f2)
    _run_estimator(f2, float(period), dep_i, dep_f, out)
    return out[:, 0] if flat else out
