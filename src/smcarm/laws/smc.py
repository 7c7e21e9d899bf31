"""Conventional sliding mode control, Eq. (43).

``s = ė + c e``; ``u = b⁻¹ (−f + ẍ_d − c ė − (Ξ + ν) sgn(s))``, i.e.
``τ = M̂ (q̈_ref − c ė − (Ξ+ν) sgn(s)) + ĥ``.
"""

from smcarm._jit import kernel
from smcarm.laws.base import (
    ControlLaw,
    Param,
    apply_nominal_inverse_dynamics,
    blocks,
    gain_rows,
    no_states,
    sgn,
)

PARAMS = (
    Param("c", "sliding-surface slope c [1/s]", unit="1/s", tune=(0.1, 1e3)),
    Param("Xi", "bound Ξ on the lumped disturbance, Eq. (4) [rad/s²]",
          unit="rad/s²", tune=(0.01, 1e3)),
    Param("nu", "small margin ν added to the switching gain [rad/s²]", unit="rad/s²"),
)
C, XI, NU = gain_rows(PARAMS)


#: Scratch: one block of n floats, the acceleration handed to the nominal inverse dynamics.
WORK = ("v",)
(W_V,) = blocks(WORK)


@kernel
def torque(t, e, de, qdd_ref, z, Mh, hh, g, w, out):
    """Torque of Eq. (43) (signature in :mod:`smcarm.laws.base`)."""
    n = e.shape[0]
    v = w[W_V * n:(W_V + 1) * n]
    for i in range(n):
        c = g[C, i]
        s = de[i] + c * e[i]                                    # s = x_de + c x_e
        v[i] = qdd_ref[i] - c * de[i] - (g[XI, i] + g[NU, i]) * sgn(s)  # Eq. (43)
    apply_nominal_inverse_dynamics(v, Mh, hh, out)


LAW = ControlLaw("smc", "SMC", PARAMS, (), torque, no_states, "Eq. (43)",
                 switching=True,
                 work=WORK, reads=("M", "h"))
