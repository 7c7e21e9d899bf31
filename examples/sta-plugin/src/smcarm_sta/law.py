"""Super-twisting sliding-mode control (Levant 1993) on the surface ``s = ė + c e``.

Per joint, with the nominal model's inverse dynamics (as the paper's SMC, Eq. (43)):

* ``s = ė + c e``;
* ``u = −k1 |s|^(1/2) sgn(s) + v``, ``v̇ = −k2 sgn(s)`` (the super-twisting algorithm);
* ``τ = M̂ (q̈_ref − c ė + u) + ĥ``.

With an exact model the surface obeys ``ṡ = u + D`` (``D`` the lumped disturbance), so ``s`` and
``ṡ`` reach zero in finite time when ``|Ḋ| ≤ L`` and, by Levant's (1998) rule,
``k1 = 1.5 √L``, ``k2 = 1.1 L``. The torque is continuous: the switching acts on ``v̇``.

References: A. Levant, "Sliding order and sliding accuracy in sliding mode control", Int. J.
Control 58 (1993); J. A. Moreno and M. Osorio, "Strict Lyapunov functions for the super-twisting
algorithm", IEEE TAC 57 (2012).
"""

import math

from smcarm.laws.base import (
    ControlLaw,
    Param,
    apply_nominal_inverse_dynamics,
    blocks,
    gain_rows,
    kernel,
    sgn,
)

PARAMS = (
    Param("c", "sliding-surface slope c [1/s]", tune=(0.5, 200.0), unit="1/s"),
    Param("k1", "super-twisting gain k1 on |s|^(1/2) sgn(s) [rad^(1/2)/s^(3/2)]",
          tune=(0.1, 1000.0), unit="rad^(1/2)/s^(3/2)"),
    Param("k2", "super-twisting gain k2 on the integral of sgn(s) [rad/s^3]",
          tune=(0.1, 1e5), unit="rad/s^3"),
)
C, K1, K2 = gain_rows(PARAMS)

#: One internal state per joint: the integral term v of the super-twisting algorithm.
STATES = ("v",)
(V,) = blocks(STATES)

#: Scratch, named once: one block of n floats for the commanded acceleration. The engine sizes
#: the work buffer from this tuple (``work=WORK`` below).
WORK = ("u",)
(W_U,) = blocks(WORK)


@kernel
def torque(t, e, de, qdd_ref, z, Mh, hh, g, w, out):
    """Torque ``M̂ (q̈_ref − c ė − k1 |s|^(1/2) sgn(s) + v) + ĥ``."""
    n = e.shape[0]
    u = w[W_U * n:(W_U + 1) * n]
    for i in range(n):
        s = de[i] + g[C, i] * e[i]
        sta = -g[K1, i] * math.sqrt(abs(s)) * sgn(s) + z[V * n + i]
        u[i] = qdd_ref[i] - g[C, i] * de[i] + sta
    apply_nominal_inverse_dynamics(u, Mh, hh, out)


@kernel
def zdot(t, e, de, qdd_ref, qdd, z, g, w, out):
    """``v̇ = −k2 sgn(s)``."""
    n = e.shape[0]
    for i in range(n):
        out[V * n + i] = -g[K2, i] * sgn(de[i] + g[C, i] * e[i])


LAW = ControlLaw("sta", "STA", PARAMS, STATES, torque, zdot,
                 "Levant (1993); gains after Levant (1998)", work=WORK,
                 reads=("M", "h"))  # zdot reads no q̈: a Controller runs it without one
