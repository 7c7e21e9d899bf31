"""Super-twisting sliding mode control (Levant 1993), n-joint, on the paper's SMC surface.

Per joint ``i``:

* ``s = ė + c e``, the surface of Eq. (43);
* the super-twisting algorithm ``u = −k1 |s|^(1/2) sgn(s) + v``, ``v̇ = −k2 sgn(s)``
  (Levant 1993): the discontinuity acts on ``v̇``, not on the torque, so the torque is
  continuous (``switching=False``);
* ``τ = M̂ (q̈_ref − c ė + u) + ĥ``.

With the exact model and the plant's ``q̈`` the surface obeys ``ṡ = u + D``, ``D`` the lumped
disturbance of Eq. (4) (``q̈ = M̂⁻¹(τ − ĥ) + D``). If ``|Ḋ| ≤ L``, the gains ``k1 = 1.5 √L``,
``k2 = 1.1 L`` (Levant's recommendation, 1998; Moreno and Osorio 2012 give a strict Lyapunov
function for the algorithm, with conditions of their own) make ``s`` and ``ṡ`` reach zero in
finite time, and ``v`` then equals ``−D``. The law takes ``k1`` and ``k2`` directly;
docs/extensions.md states the rule used for each scenario.

Internal state, one per joint: the integral term ``v`` (the engine starts it at zero).

References: A. Levant, "Sliding order and sliding accuracy in sliding mode control", Int. J.
Control 58 (1993); A. Levant, "Robust exact differentiation via sliding mode technique",
Automatica 34 (1998); J. A. Moreno and M. Osorio, "Strict Lyapunov functions for the
super-twisting algorithm", IEEE TAC 57 (2012).
"""

import math

from smcarm._jit import kernel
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
    Param("k1", "gain k1 of −k1 |s|^(1/2) sgn(s); Levant (1998): 1.5 √L [rad^(1/2)/s^(3/2)]",
          tune=(0.1, 100.0), unit="rad^(1/2)/s^(3/2)"),
    Param("k2", "gain k2 of v̇ = −k2 sgn(s); Levant (1998): 1.1 L [rad/s³]",
          tune=(0.1, 1e3), unit="rad/s³"),
)
C, K1, K2 = gain_rows(PARAMS)

#: One internal state per joint: the integral term v of the super-twisting algorithm.
STATES = ("v",)
(V,) = blocks(STATES)


#: Scratch: one block of n floats, the acceleration handed to the nominal inverse dynamics.
WORK = ("a",)
(W_A,) = blocks(WORK)


@kernel
def torque(t, e, de, qdd_ref, z, Mh, hh, g, w, out):
    """``τ = M̂ (q̈_ref − c ė − k1 |s|^(1/2) sgn(s) + v) + ĥ`` (signature in
    :mod:`smcarm.laws.base`)."""
    n = e.shape[0]
    a = w[W_A * n:(W_A + 1) * n]
    for i in range(n):
        c = g[C, i]
        s = de[i] + c * e[i]
        u = -g[K1, i] * math.sqrt(abs(s)) * sgn(s) + z[V * n + i]
        a[i] = qdd_ref[i] - c * de[i] + u
    apply_nominal_inverse_dynamics(a, Mh, hh, out)


@kernel
def zdot(t, e, de, qdd_ref, qdd, z, g, w, out):
    """``v̇ = −k2 sgn(s)``."""
    n = e.shape[0]
    for i in range(n):
        s = de[i] + g[C, i] * e[i]
        out[V * n + i] = -g[K2, i] * sgn(s)


def levant_gains(L: float) -> tuple[float, float]:
    """``(k1, k2) = (1.5 √L, 1.1 L)`` for a bound ``L`` on ``|Ḋ|`` (Levant 1998)."""
    return 1.5 * math.sqrt(L), 1.1 * L


LAW = ControlLaw("stsmc", "STSMC", PARAMS, STATES, torque, zdot,
                 "super-twisting on Eq. (43)'s surface (Levant 1993)", switching=False,
                 work=WORK, reads=("M", "h"))
