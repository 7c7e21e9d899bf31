"""Deployment conditions of a sampled-data controller: sensors, actuators, estimated acceleration.

The control laws never change for deployment; everything here sits between the plant and the law
and is applied by the simulator's sampled mode (``simulation.control_period > 0``) at each control
instant ``t_k = k P`` (``P`` the control period). Every option is off by default, so a scenario
without a ``[deployment]`` table runs exactly as before (docs/deployment.md).

Sensors (:func:`measure`, then :func:`difference_velocity`)
    ``q_m = Q(q) + n_q`` with ``Q(q) = δ·round(q/δ)``, ``δ = 2π / counts`` the encoder quantum,
    and ``n_q`` Gaussian (std per joint), pre-generated from the scenario's seed so that a run is
    deterministic. The velocity, ``velocity = "sensor"`` (default): ``q̇_m = q̇ + n_q̇``, a
    velocity sensor of its own; ``velocity = "difference"``: the measured position differenced
    over the control period, ``r_k = (q_m,k − q_m,k−1) / P``, optionally through a first-order
    low-pass of cut-off ``f_v`` (``velocity_cutoff_hz``), ``q̇_m,k = y_k = y_{k−1} + a_v (r_k −
    y_{k−1})``, ``a_v = P / (P + 1/(2π f_v))`` (the discretisation of ``filtered_difference``;
    ``f_v = 0``: no filter, ``a_v = 1``). At the first sample there is no earlier position: the
    arm is taken as at rest, ``q̇_m,0 = 0``.
Actuators (:func:`actuate`)
    the command ``u_k`` (the law's torque, or the previous sample's with a one-sample computation
    delay) is clipped to ``|τ_i| ≤ τ_max,i`` and its change per sample to ``|τ_k − τ_{k−1}| ≤
    R_i P`` (torque-rate limit ``R_i``), from the first sample on: the actuator starts at rest,
    ``τ_{−1} = 0``, so the first sample's torque is at most ``R_i P``.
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

import functools
import math
from dataclasses import dataclass

import numpy as np

from smcarm._jit import inline_kernel, kernel
from smcarm.errors import ScenarioError, show, suggest

#: ``acceleration`` option → code used by the compiled loop.
ACCELERATION_MODES = {"plant": 0, "filtered_difference": 1, "levant": 2}
ANTI_WINDUP_MODES = {"none": 0, "conditional": 1}
#: ``velocity`` option → code: a velocity sensor, or the measured position differenced.
VELOCITY_MODES = {"sensor": 0, "difference": 1}

#: Rows of the packed float settings ``dep_f`` (shape (8, n)), read by name in every kernel.
QUANTUM, TAU_MAX, RATE, FD_A, LEV_L, LEV_L0, LEV_L1, VEL_A = range(8)
#: Entries of the packed integer options ``dep_i``: deployment on, delay samples, acceleration
#: mode (:data:`ACCELERATION_MODES`), anti-windup mode (:data:`ANTI_WINDUP_MODES`), velocity
#: mode (:data:`VELOCITY_MODES`).
ON, DELAY, ACCEL, AW, VEL = range(5)

#: Per-joint options (a number or one value per joint) and whether 0 is allowed.
_PER_JOINT = {"noise_q": True, "noise_dq": True, "levant_L": False, "torque_limit": False,
              "torque_rate_limit": False}


@dataclass(frozen=True)
class Deployment:
    """Sampled-control deployment options (all off by default; see the module docstring).

    Attributes
    ----------
    delay_samples : int
        0, or 1 for a one-sample computation delay (torque computed at ``t_k`` applied at
        ``t_{k+1}``; at ``t_0``, ``u_0``). Longer delays are refused, not modelled.
    noise_q, noise_dq : ndarray (n,)
        Standard deviation of the Gaussian noise on ``q`` [rad] and ``q̇`` [rad/s] (``noise_dq``:
        the velocity sensor's, so 0 with ``velocity = "difference"``).
    counts_per_rev : float
        Encoder counts per revolution (0 = no quantization).
    velocity : {"sensor", "difference"}
        Where the measured velocity comes from: a velocity sensor (``q̇ + n_q̇``) or the
        measured position differenced over the control period.
    velocity_cutoff_hz : float
        Cut-off of the first-order low-pass on the differenced velocity [Hz]; 0 = none.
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

    Raises
    ------
    ScenarioError
        On construction (so in the loader, ``Scenario.with_deployment`` and ``Controller``
        alike), one line naming the field ``deployment.<name>``: an unknown choice, a value out
        of range, NaN, or ``noise_dq`` with a differenced velocity. :meth:`check_size` checks
        the per-joint lengths against a robot's ``n``.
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
    velocity: str = "sensor"
    velocity_cutoff_hz: float = 0.0

    def __post_init__(self) -> None:
        def err(name: str, msg: str) -> ScenarioError:
            return ScenarioError(msg, field=f"deployment.{name}")

        def integer(name: str, ok) -> None:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not ok(v):
                want = "0 or 1 (longer delays are not modelled)" if name == "delay_samples" \
                    else "a non-negative integer"
                raise err(name, f"expected {want}, got {show(v)}")

        integer("delay_samples", lambda v: v in (0, 1))
        integer("seed", lambda v: v >= 0)
        for name, table in (("acceleration", ACCELERATION_MODES),
                            ("anti_windup", ANTI_WINDUP_MODES), ("velocity", VELOCITY_MODES)):
            v = getattr(self, name)
            if not isinstance(v, str) or v not in table:
                hint = suggest(v, table) if isinstance(v, str) else ""
                raise err(name, f"expected one of {sorted(table)}, got {show(v)}{hint}")
        for name, lo, lo_ok in (("counts_per_rev", 0.0, True), ("cutoff_hz", 0.0, False),
                                ("velocity_cutoff_hz", 0.0, True),
                                ("levant_lambda0", 0.0, False), ("levant_lambda1", 0.0, False)):
            v = getattr(self, name)
            x = float(v) if isinstance(v, (int, float, np.number)) and not isinstance(v, bool) \
                else math.nan
            if not (math.isfinite(x) and (x >= lo if lo_ok else x > lo)):
                raise err(name, f"expected a finite number {'>=' if lo_ok else '>'} {lo:g}, "
                                f"got {show(v)}")
        for name, zero_ok in _PER_JOINT.items():
            v = getattr(self, name)
            try:
                a = np.asarray(v, dtype=float)
            except (TypeError, ValueError):
                a = None
            limit = name.startswith("torque")           # inf: no limit
            if a is None or a.ndim > 1 or a.size == 0 or np.any(np.isnan(a)) \
                    or (not limit and not np.all(np.isfinite(a))) \
                    or np.any(a < 0 if zero_ok else a <= 0):
                what = ">= 0" if zero_ok else "> 0"
                none = " (inf: none)" if limit else ""
                raise err(name, f"expected a number {what}{none} or one per joint, got {show(v)}")
        if self.velocity == "difference" and np.any(np.asarray(self.noise_dq, float) > 0):
            raise err("noise_dq", "is the velocity sensor's noise; with velocity = "
                                  "\"difference\" the velocity comes from the measured position "
                                  "(its noise is noise_q): set noise_dq = 0")

    def check_size(self, n: int) -> None:
        """Refuse a per-joint option whose length is not 1 or ``n`` (one-line
        :class:`ScenarioError` naming the field)."""
        for name in _PER_JOINT:
            a = np.asarray(getattr(self, name), dtype=float)
            if a.ndim == 1 and a.shape[0] not in (1, n):
                raise ScenarioError(f"expected a number or {n} values (one per joint), got "
                                    f"{a.shape[0]}", field=f"deployment.{name}")

    @property
    def active(self) -> bool:
        """Whether any option differs from the ideal controller."""
        return bool(self.delay_samples or np.any(np.asarray(self.noise_q) > 0)
                    or np.any(np.asarray(self.noise_dq) > 0) or self.counts_per_rev > 0
                    or self.acceleration != "plant" or self.velocity != "sensor"
                    or np.any(np.isfinite(np.asarray(self.torque_limit, dtype=float)))
                    or np.any(np.isfinite(np.asarray(self.torque_rate_limit, dtype=float))))

    def pack(self, n: int, period: float) -> tuple[np.ndarray, np.ndarray]:
        """``(dep_i, dep_f)`` for the compiled loop, given ``n`` joints and the control period."""
        self.check_size(n)
        dep_i = np.array([int(self.active), int(self.delay_samples),
                          ACCELERATION_MODES[self.acceleration],
                          ANTI_WINDUP_MODES[self.anti_windup], VELOCITY_MODES[self.velocity]],
                         dtype=np.int64)
        dep_f = np.zeros((8, n))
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
        fv = self.velocity_cutoff_hz
        dep_f[VEL_A] = period / (period + 1.0 / (2.0 * math.pi * fv)) if fv > 0 else 1.0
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
        # a copy: the caller owns its array, the memo keeps the drawn one
        return _drawn_noise(int(self.seed), int(n), int(samples), sq.tobytes(),
                            sd.tobytes()).copy()


@functools.lru_cache(maxsize=32)
def _drawn_noise(seed: int, n: int, samples: int, sq: bytes, sd: bytes) -> np.ndarray:
    """The noise of :meth:`Deployment.noise`, drawn once per process for each seed, shape
    and level: a tuning study runs the same draws (so the same noise seeds) in every trial,
    and the draw costs 1.5 to 4.3 ms per 15-s run (2 to 7 joints), 40 to 90 times its copy.
    At most 32 arrays are kept (54 MB for 7 joints at 15 001 samples)."""
    g = np.random.default_rng(seed).standard_normal((samples, 2, n))
    g[:, 0] *= np.frombuffer(sq)
    g[:, 1] *= np.frombuffer(sd)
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
def difference_velocity(qm, dqm, vel, first, P, dep_i, dep_f):
    """With ``velocity = "difference"``, replace ``dqm`` by the measured position ``qm``
    differenced over the period ``P`` and low-passed (gain ``dep_f[VEL_A]``; 1: none); a
    velocity sensor (the default) leaves ``dqm`` as :func:`measure` wrote it.

    ``vel`` (2, n) is the memory: the previous ``qm`` and the filter's output. At the first
    sample (``first``) there is no earlier position: the velocity is 0 (the arm at rest).
    """
    if dep_i[VEL] == 0:
        return
    for i in range(qm.shape[0]):
        if first:
            vel[1, i] = 0.0
        else:
            raw = (qm[i] - vel[0, i]) / P
            vel[1, i] += dep_f[VEL_A, i] * (raw - vel[1, i])
        vel[0, i] = qm[i]
        dqm[i] = vel[1, i]


@inline_kernel
def actuate(cmd, pend, tau, lim, first, dep_i, dep_f):
    """Actuator: delay, saturation and rate limit; updates ``tau`` (the held torque) in place.

    The rate limit holds from the first sample on, against the torque ``tau`` holds before it
    (zero after a reset: the actuator at rest). ``lim`` receives what the actuator would make
    of ``cmd`` now (for the anti-windup test).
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
