"""Nonsingular fast terminal sliding mode control, Eqs. (44)–(49).

``s = e + a1 e^[b1] + a2 ė^[b2]`` (47), ``φ(ė) = a2 b2 |ė|^(b2−1)`` (48),
``Γ = ė + a1 b1 |e|^(b1−1) ė`` (49), ``τ = M̂ (q̈_ref − φ⁻¹Γ − (Ξ+ν) sgn(s)) + ĥ`` (44)–(46).

Safeguard at ``ė = 0``: a literal ``Γ / φ`` divides by ``|ė|^(b2−1) → 0``. The quotient itself is
finite, ``φ⁻¹Γ = (1 + a1 b1 |e|^(b1−1)) ė^[2−b2] / (a2 b2)``, so with ``de_floor = 0`` (default) the
kernel evaluates that form, exact everywhere. ``de_floor > 0`` instead divides literally by
``φ(max(|ė|, de_floor))``, as some implementations do; it is there to compare against them.
"""

from smcarm._jit import inline_kernel, kernel
from smcarm.laws.base import (
    ControlLaw,
    Param,
    apply_nominal_inverse_dynamics,
    blocks,
    gain_rows,
    no_states,
    sgn,
    sig_pow,
)

PARAMS = (
    Param("a1", "weight a1 of e^[b1] in Eq. (47)", unit="rad^(1−b1)", tune=(0.1, 1e3)),
    Param("a2", "weight a2 of ė^[b2] in Eq. (47)", unit="rad^(1−b2)·s^b2", tune=(0.01, 100.0)),
    Param("b1", "exponent b1 > 1 of Eq. (47)", lo=1.0, unit="1", tune=(1.05, 3.0), log=False),
    Param("b2", "exponent 1 < b2 < 2 of Eq. (47)", lo=1.0, hi=2.0,
          unit="1", tune=(1.05, 1.95), log=False),
    Param("Xi", "bound Ξ on the lumped disturbance [rad/s²]", unit="rad/s²", tune=(0.01, 1e3)),
    Param("nu", "small margin ν on the switching gain [rad/s²]", unit="rad/s²"),
    Param("de_floor", "safeguard: 0 = exact finite form of φ⁻¹Γ; > 0 = literal division with "
          "|ė| floored at this value [rad/s]", lo_closed=True, default=0.0, unit="rad/s"),
)
A1, A2, B1, B2, XI, NU, DE_FLOOR = gain_rows(PARAMS)


@inline_kernel
def phi_inv_gamma(e, de, a1, a2, b1, b2, de_floor):
    """``φ⁻¹(ė) Γ(e, ė)`` of Eqs. (48)–(49), finite at ``ė = 0`` (see module docstring)."""
    k = 1.0 + a1 * b1 * abs(e) ** (b1 - 1.0)
    if de_floor > 0.0:
        return k * de / (a2 * b2 * max(abs(de), de_floor) ** (b2 - 1.0))
    return k * sig_pow(de, 2.0 - b2) / (a2 * b2)


#: Scratch: one block of n floats, the acceleration handed to the nominal inverse dynamics.
WORK = ("v",)
(W_V,) = blocks(WORK)


@kernel
def torque(t, e, de, qdd_ref, z, Mh, hh, g, w, out):
    """Torque of Eqs. (44)-(49) (signature in :mod:`smcarm.laws.base`)."""
    n = e.shape[0]
    v = w[W_V * n:(W_V + 1) * n]
    for i in range(n):
        a1, a2, b1, b2 = g[A1, i], g[A2, i], g[B1, i], g[B2, i]
        s = e[i] + a1 * sig_pow(e[i], b1) + a2 * sig_pow(de[i], b2)          # Eq. (47)
        ueq = qdd_ref[i] - phi_inv_gamma(e[i], de[i], a1, a2, b1, b2, g[DE_FLOOR, i])  # Eq. (45)
        v[i] = ueq - (g[XI, i] + g[NU, i]) * sgn(s)                           # Eqs. (44), (46)
    apply_nominal_inverse_dynamics(v, Mh, hh, out)


LAW = ControlLaw("nftsmc", "NFTSMC", PARAMS, (), torque, no_states, "Eqs. (44)-(49)",
                 switching=True,
                 work=WORK, reads=("M", "h"))

