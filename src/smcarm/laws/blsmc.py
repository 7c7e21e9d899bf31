"""Boundary-layer sliding mode control: the paper's SMC, Eq. (43), with ``sat(s/φ)`` in place of
``sgn(s)``, the standard remedy for chattering.

Per joint ``i``, with ``e = q − q_ref``:

* ``s = ė + c e``, the surface of Eq. (43);
* ``τ = M̂ (q̈_ref − c ė − (Ξ + ν) sat(s/φ)) + ĥ``, ``sat(x) = max(−1, min(1, x))``: outside the
  boundary layer ``|s| ≤ φ`` this is Eq. (43); inside it the switching term becomes the linear
  feedback ``−(Ξ + ν) s / φ`` (J.-J. E. Slotine, "Sliding controller design for non-linear
  systems", Int. J. Control 40(2) (1984); J.-J. E. Slotine and W. Li, "Applied Nonlinear
  Control", Prentice Hall (1991), Section 7.2, "Continuous approximations of switching control
  laws").

With the exact model and the plant's ``q̈`` the surface obeys ``ṡ = −(Ξ + ν) sat(s/φ) + D``,
``D`` the lumped disturbance of Eq. (4). The layer is attractive and invariant when
``Ξ ≥ |D|``: outside it ``s ṡ < 0``; inside it ``s`` settles to ``|s| ≤ φ |D| / (Ξ + ν)``, so the
tracking error is bounded by ``φ / c`` per joint instead of reaching zero (the price of a
continuous torque). ``φ → 0`` gives back SMC.

No internal states; the torque is continuous (``switching=False``).
"""

from smcarm._jit import inline_kernel, kernel
from smcarm.laws import smc
from smcarm.laws.base import (
    ControlLaw,
    Param,
    apply_nominal_inverse_dynamics,
    blocks,
    gain_rows,
    no_states,
)

PARAMS = smc.PARAMS + (  # SMC's gains, and the layer that replaces its sgn
    Param("phi", "boundary-layer thickness φ: sat(s/φ) replaces sgn(s) [rad/s]", unit="rad/s",
          tune=(1e-4, 1.0)),
)
C, XI, NU, PHI = gain_rows(PARAMS)


@inline_kernel
def sat(x):
    """``max(−1, min(1, x))``; comparisons, not min/max, so that NaN stays NaN."""
    if x > 1.0:
        return 1.0
    if x < -1.0:
        return -1.0
    return x


#: Scratch: one block of n floats, the acceleration handed to the nominal inverse dynamics.
WORK = ("v",)
(W_V,) = blocks(WORK)


@kernel
def torque(t, e, de, qdd_ref, z, Mh, hh, g, w, out):
    """``τ = M̂ (q̈_ref − c ė − (Ξ+ν) sat(s/φ)) + ĥ`` (signature in :mod:`smcarm.laws.base`)."""
    n = e.shape[0]
    v = w[W_V * n:(W_V + 1) * n]
    for i in range(n):
        c = g[C, i]
        s = de[i] + c * e[i]                                      # Eq. (43)'s surface
        v[i] = qdd_ref[i] - c * de[i] - (g[XI, i] + g[NU, i]) * sat(s / g[PHI, i])
    apply_nominal_inverse_dynamics(v, Mh, hh, out)


LAW = ControlLaw("blsmc", "BL-SMC", PARAMS, (), torque, no_states,
                 "Eq. (43) with sat(s/φ) (Slotine 1984; Slotine and Li 1991, Sec. 7.2)",
                 work=WORK, reads=("M", "h"))
