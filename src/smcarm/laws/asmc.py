"""Adaptive-gain sliding mode control: the paper's SMC, Eq. (43), with the switching gain adapted.

Per joint ``i``:

* ``s = ė + c e`` and ``τ = M̂ (q̈_ref − c ė − (Ξ̄ + ν) sgn(s)) + ĥ`` as Eq. (43), with the fixed
  bound ``Ξ`` replaced by the applied gain ``Ξ̄ = min(Ξ̂, Ξ_max)``;
* adaptation ``Ξ̂̇ = γ |s| − σ (Ξ̂ − Ξ0)``, ``Ξ̂(0) = Ξ0``: the gain grows while the error is
  off the surface, until it dominates the lumped disturbance (Huang, Kuo and Chang 2008; Plestan,
  Shtessel, Brégeault and Poznyak 2010). ``σ = 0`` gives the plain non-decreasing law;
  ``σ > 0`` is the σ-modification (leakage, Ioannou and Sun 1996), here towards the prior
  ``Ξ0`` rather than towards 0, as in the adaptive BIFTSMC: it keeps ``Ξ̂`` bounded when ``s``
  never reaches zero (noise, sampling), and ``Ξ̂`` never falls below ``Ξ0``. ``Ξ0 = 0`` gives
  the classic leakage ``−σ Ξ̂`` (docs/extensions.md compares the two starts);
* projection onto ``Ξ̂ ≤ Ξ_max`` (Ioannou and Sun 1996): ``Ξ̂̇ = 0`` when
  ``Ξ̂ ≥ Ξ_max`` and the update would increase it. A fixed-step integrator can still carry the
  state one step past ``Ξ_max``; the gain the torque applies is clipped to ``Ξ_max``, so the
  bound on the applied gain is exact.

With the exact model and the plant's ``q̈`` the surface obeys ``ṡ = −(Ξ̄ + ν) sgn(s) + D``, ``D``
the lumped disturbance of Eq. (4) (``q̈ = M̂⁻¹(τ − ĥ) + D``).

Internal state, one per joint: ``Ξ̂ − Ξ0`` (the engine starts every state at zero). A scenario with
``Ξ0 > Ξ_max`` applies ``Ξ_max`` from the start.

References: Y.-J. Huang, T.-C. Kuo and S.-H. Chang, "Adaptive sliding-mode control for nonlinear
systems with uncertain parameters", IEEE TSMC-B 38 (2008); F. Plestan, Y. Shtessel, V. Brégeault
and A. Poznyak, "New methodologies for adaptive sliding mode control", Int. J. Control 83 (2010);
P. A. Ioannou and J. Sun, "Robust Adaptive Control", Prentice Hall (1996), ch. 8 (σ-modification
and projection).
"""

from smcarm._jit import inline_kernel, kernel
from smcarm.laws.base import (
    ControlLaw,
    Param,
    apply_nominal_inverse_dynamics,
    blocks,
    gain_rows,
    sgn,
)

PARAMS = (
    Param("c", "sliding-surface slope c [1/s]", tune=(0.5, 200.0), unit="1/s"),
    Param("Xi0", "initial switching gain Ξ̂(0) [rad/s²]", lo_closed=True, tune=(0.1, 100.0),
          unit="rad/s²"),
    Param("gamma", "adaptation rate γ of Ξ̂̇ = γ|s| − σ(Ξ̂ − Ξ0) [1/s²]", tune=(0.1, 1e4),
          unit="1/s²"),
    Param("sigma", "leakage σ of the σ-modification (0 = none) [1/s]", lo_closed=True,
          default=0.0, tune=(1e-3, 10.0), unit="1/s"),
    Param("Xi_max", "safeguard: upper bound Ξ_max on the switching gain (projection) [rad/s²]",
          unit="rad/s²"),
    Param("nu", "small margin ν added to the switching gain [rad/s²]", unit="rad/s²"),
)
C, XI0, GAMMA, SIGMA, XI_MAX, NU = gain_rows(PARAMS)

#: One internal state per joint: the deviation Ξ̂ − Ξ0 of the adapted gain from its start.
STATES = ("Xi_hat_minus_Xi0",)
(DXI,) = blocks(STATES)


@inline_kernel
def projected_rate(rate, gain, gain_max):
    """``rate``, or 0 when ``gain ≥ gain_max`` and ``rate > 0`` (projection onto the bound)."""
    if gain >= gain_max and rate > 0.0:
        return 0.0
    return rate


#: Scratch: one block of n floats, the acceleration handed to the nominal inverse dynamics.
WORK = ("v",)
(W_V,) = blocks(WORK)


@kernel
def torque(t, e, de, qdd_ref, z, Mh, hh, g, w, out):
    """Torque of Eq. (43) with the adapted gain (signature in :mod:`smcarm.laws.base`)."""
    n = e.shape[0]
    v = w[W_V * n:(W_V + 1) * n]
    for i in range(n):
        c = g[C, i]
        s = de[i] + c * e[i]
        xi = min(g[XI0, i] + z[DXI * n + i], g[XI_MAX, i])   # applied gain Ξ̄
        v[i] = qdd_ref[i] - c * de[i] - (xi + g[NU, i]) * sgn(s)
    apply_nominal_inverse_dynamics(v, Mh, hh, out)


@kernel
def zdot(t, e, de, qdd_ref, qdd, z, g, w, out):
    """``Ξ̂̇ = γ|s| − σ(Ξ̂ − Ξ0)``, projected onto ``Ξ̂ ≤ Ξ_max``."""
    n = e.shape[0]
    for i in range(n):
        s = de[i] + g[C, i] * e[i]
        dxi = z[DXI * n + i]
        out[DXI * n + i] = projected_rate(g[GAMMA, i] * abs(s) - g[SIGMA, i] * dxi,
                                          g[XI0, i] + dxi, g[XI_MAX, i])


LAW = ControlLaw("asmc", "ASMC", PARAMS, STATES, torque, zdot,
                 "Eq. (43), Ξ adapted (Huang et al. 2008)", switching=True,
                 work=WORK, reads=("M", "h"))
