"""Computed torque control, Eq. (42).

``u = b⁻¹(x,t) (−f(x,t) + ẍ_d − K_p x_e − K_d x_de)``: with ``b = M̂⁻¹`` and ``f = −M̂⁻¹ĥ`` this is
``τ = M̂ (q̈_ref − K_p e − K_d ė) + ĥ``.
"""

from smcarm._jit import kernel
from smcarm.laws.base import (
    ControlLaw,
    Param,
    apply_nominal_inverse_dynamics,
    blocks,
    gain_rows,
    no_states,
)

PARAMS = (
    Param("kp", "proportional gain K_p [1/s²]", unit="1/s²", tune=(1.0, 1e5)),
    Param("kd", "derivative gain K_d [1/s]", unit="1/s", tune=(0.1, 1e3)),
)
KP, KD = gain_rows(PARAMS)


#: Scratch: one block of n floats, the acceleration handed to the nominal inverse dynamics.
WORK = ("v",)
(W_V,) = blocks(WORK)


@kernel
def torque(t, e, de, qdd_ref, z, Mh, hh, g, w, out):
    """Torque of Eq. (42) (signature in :mod:`smcarm.laws.base`)."""
    n = e.shape[0]
    v = w[W_V * n:(W_V + 1) * n]
    for i in range(n):
        v[i] = qdd_ref[i] - g[KP, i] * e[i] - g[KD, i] * de[i]  # Eq. (42)
    apply_nominal_inverse_dynamics(v, Mh, hh, out)


LAW = ControlLaw("ctc", "CTC", PARAMS, (), torque, no_states, "Eq. (42)",
                 work=WORK, reads=("M", "h"))
