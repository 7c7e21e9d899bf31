"""Backstepping integral global fast terminal sliding mode control (BIFTSMC), the paper's law.

Per joint ``i`` (symbols as in the paper, ``e = x_e``, ``ė = x_de``):

* sliding variable (docs/paper-notes.md on Eq. (7)): ``s = ∫ ṡ dt`` with, Eq. (17),
  ``ṡ = ė + A1(e) e + A2(e) |e|^κ sgn(e)``, ``A1 = 2α1 / (1 + exp(−β1(|e| − φ)))``,
  ``A2 = 2α2 / (1 + exp(β2(|e| − φ)))``, ``φ = (α2/α1)^(1/(1+κ))``;
* Eq. (19) ``Z = d/dt(ṡ − ė)``, so that ``s̈ = ë + Z`` (20);
* backstepping coordinates (22)–(24): ``ϑ1 = s``, ``ϑ2 = ṡ − ς1``, ``ϑ3 = s̈ − ς2`` with the
  virtual controls ``ς1 = −ξ1 ϑ1`` (28) and ``ς2 = −ϑ1 − ξ2 ϑ2 − ξ1 ṡ`` (33);
* torque (38)–(40): ``u = b⁻¹(u_eq − u_sw)``, ``u_eq = −Z − f + ẍ_d + ς2 − ∫(ξ3 ϑ3 + ϑ2)``,
  ``u̇_sw = (Λ + ν) sgn(ϑ3)``.

Internal states, three per joint, stored as ``z = [s (n), ∫(ξ3ϑ3 + ϑ2) (n), u_sw (n)]``.
``ϑ3`` needs the joint acceleration ``q̈`` (through ``s̈ = q̈ − q̈_ref + Z``); it enters the
torque only through the integral states, so there is no algebraic loop (docs/paper-notes.md
on Eq. (24)). With the plant's ``q̈`` the closed loop obeys ``ϑ̇3 = −ξ3 ϑ3 − ϑ2 − (Λ+ν) sgn(ϑ3) + Ḋ``.

Safeguard (Eq. (19)): ``|e|^(κ−1) ė`` is unbounded at ``e = 0`` for ``0 < κ < 1``. The kernel
evaluates ``max(|e|, e_floor)^(κ−1)`` in that one factor. The floor is a parameter
(``e_floor``, default 1e-6 rad); it bounds the start-up torque peak (at ``t = 0`` the arm starts at
``e = 0`` with ``ė ≠ 0``) and hardly changes the tracking error (docs/numerics.md).
The logistic factors use an overflow-free sigmoid so that large errors give finite values.
"""

import math

import numpy as np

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
    Param("alpha1", "α1 of Eq. (17)", unit="1/s", tune=(0.1, 1e3)),
    Param("alpha2", "α2 of Eq. (17)", unit="rad^(1−κ)/s", tune=(0.1, 1e3)),
    Param("beta1", "β1 of Eq. (17)", unit="1/rad", tune=(0.01, 100.0)),
    Param("beta2", "β2 of Eq. (17)", unit="1/rad", tune=(0.01, 100.0)),
    Param("kappa", "exponent 0 < κ < 1 of Eq. (17)", hi=1.0,
          unit="1", tune=(0.05, 0.95), log=False),
    Param("Lambda", "bound Λ on the derivative of the lumped disturbance, Eq. (5)",
          unit="rad/s³", tune=(0.01, 1e3)),
    Param("nu", "small margin ν of Eq. (40)", unit="rad/s³"),
    Param("xi1", "backstepping gain ξ1, Eq. (28)", unit="1/s", tune=(0.1, 1e3)),
    Param("xi2", "backstepping gain ξ2, Eq. (33)", unit="1/s", tune=(0.1, 1e3)),
    Param("xi3", "backstepping gain ξ3, Eq. (39)", unit="1/s", tune=(0.1, 1e3)),
    Param("e_floor", "safeguard: floor on |e| in the |e|^(κ−1) factor of Eq. (19) [rad]",
          default=1e-6, unit="rad"),
)
#: Constants computed once from the gains (:func:`_derive`).
DERIVED = ("phi", "floor_pow")
(ALPHA1, ALPHA2, BETA1, BETA2, KAPPA, LAMBDA, NU, XI1, XI2, XI3, E_FLOOR,
 PHI, FLOOR_POW) = gain_rows(PARAMS, DERIVED)

#: Internal states per joint: s, ∫(ξ3ϑ3 + ϑ2) of Eq. (39), u_sw of Eq. (40).
STATES = ("s", "int_xi3_theta3_theta2", "u_sw")
S, INT, U_SW = blocks(STATES)

#: Scratch per joint: the torque's v, then the (e, ė) → (ṡ, Z) memo.
WORK = ("v", "memo_e", "memo_de", "memo_sdot", "memo_Z")
W_V, W_E, W_DE, W_SDOT, W_Z = blocks(WORK)


@inline_kernel
def _sigmoid(x):
    if x >= 0.0:
        return 1.0 / (1.0 + math.exp(-x))
    ex = math.exp(x)
    return ex / (1.0 + ex)


@inline_kernel
def surface_terms(e, de, alpha1, alpha2, beta1, beta2, kappa, e_floor, phi):
    """Return ``(ṡ, Z)`` of Eqs. (17) and (19) for one joint; ``phi = (α2/α1)^(1/(1+κ))``."""
    return _surface_terms(e, de, alpha1, alpha2, beta1, beta2, kappa, e_floor,
                          e_floor ** (kappa - 1.0), phi)


@inline_kernel
def _surface_terms(e, de, alpha1, alpha2, beta1, beta2, kappa, e_floor, floor_pow, phi):
    """:func:`surface_terms` with ``floor_pow = e_floor^(κ−1)`` given (a gain-derived constant:
    below the floor, the usual case once the error has converged, it saves a ``pow``)."""
    ae = abs(e)
    sg1 = _sigmoid(beta1 * (ae - phi))   # 1/(1+exp(-β1(|e|-φ)))
    sg2 = _sigmoid(-beta2 * (ae - phi))  # 1/(1+exp(+β2(|e|-φ)))
    A1 = 2.0 * alpha1 * sg1
    A2 = 2.0 * alpha2 * sg2
    aek = ae ** kappa
    # |e|^(κ−1), floored (the safeguard); reuse |e|^κ above the floor to save a pow
    aekm1 = aek / ae if ae > e_floor else floor_pow
    sdot = de + A1 * e + A2 * aek * sgn(e)                                   # Eq. (17)
    dA1 = 2.0 * alpha1 * beta1 * sg1 * (1.0 - sg1)   # dA1/d|e|
    dA2 = -2.0 * alpha2 * beta2 * sg2 * (1.0 - sg2)  # dA2/d|e|
    Z = (A1 * de + dA1 * ae * de                                             # Eq. (19)
         + A2 * kappa * aekm1 * de
         + dA2 * aek * de)
    return sdot, Z


@inline_kernel
def _virtual(s1, sdot, xi1, xi2):
    """``(ϑ2, ς2)`` of Eqs. (23), (28) and (33)."""
    theta1 = s1                                   # Eq. (22)
    theta2 = sdot + xi1 * s1                      # Eq. (23) with ς1 = −ξ1 ϑ1 (28)
    varsigma2 = -theta1 - xi2 * theta2 - xi1 * sdot  # Eq. (33)
    return theta2, varsigma2


@inline_kernel
def _surface_memo(e, de, g, w, i, n):
    """``(ṡ, Z)`` of joint ``i``, remembered in ``w`` with the ``(e, ė)`` they belong to.

    ``torque`` and ``zdot`` are called at the same stage with the same errors; the memo lets the
    second call skip two exponentials and a power per joint. It is keyed by the exact inputs
    (the gains are fixed for a given ``w``, see ``base`` on the work buffer), so a miss simply
    recomputes.
    """
    if w[W_E * n + i] == e and w[W_DE * n + i] == de:
        return w[W_SDOT * n + i], w[W_Z * n + i]
    sdot, Z = _surface_terms(e, de, g[ALPHA1, i], g[ALPHA2, i], g[BETA1, i], g[BETA2, i],
                             g[KAPPA, i], g[E_FLOOR, i], g[FLOOR_POW, i], g[PHI, i])
    w[W_E * n + i] = e
    w[W_DE * n + i] = de
    w[W_SDOT * n + i] = sdot
    w[W_Z * n + i] = Z
    return sdot, Z


@kernel
def torque(t, e, de, qdd_ref, z, Mh, hh, g, w, out):
    """Torque of Eqs. (38)-(39) (signature in :mod:`smcarm.laws.base`)."""
    n = e.shape[0]
    v = w[W_V * n:(W_V + 1) * n]
    for i in range(n):
        sdot, Z = _surface_memo(e[i], de[i], g, w, i, n)
        theta2, varsigma2 = _virtual(z[S * n + i], sdot, g[XI1, i], g[XI2, i])
        # Eqs. (38)-(39): b⁻¹(u_eq − u_sw) with u_eq = −Z − f + ẍ_d + ς2 − ∫(ξ3ϑ3 + ϑ2)
        v[i] = -Z + qdd_ref[i] + varsigma2 - z[INT * n + i] - z[U_SW * n + i]
    apply_nominal_inverse_dynamics(v, Mh, hh, out)


@inline_kernel
def thetas_from(sdot, Z, qdd_ref, qdd, s1, g, i):
    """``(ϑ2, ϑ3)`` of joint ``i`` from ``(ṡ, Z)`` and the joint acceleration (Eqs. (20)-(24))."""
    theta2, varsigma2 = _virtual(s1, sdot, g[XI1, i], g[XI2, i])
    return theta2, qdd - qdd_ref + Z - varsigma2   # ϑ3 = s̈ − ς2 with s̈ = ë + Z


@inline_kernel
def thetas(e, de, qdd_ref, qdd, s1, g, i):
    """``(ṡ, ϑ2, ϑ3)`` of joint ``i`` given the joint acceleration (Eqs. (17)-(24))."""
    sdot, Z = surface_terms(e, de, g[ALPHA1, i], g[ALPHA2, i], g[BETA1, i], g[BETA2, i],
                            g[KAPPA, i], g[E_FLOOR, i], g[PHI, i])
    theta2, th3 = thetas_from(sdot, Z, qdd_ref, qdd, s1, g, i)
    return sdot, theta2, th3


@kernel
def zdot(t, e, de, qdd_ref, qdd, z, g, w, out):
    """Derivatives of the three integral states per joint: ``ṡ``, ``ξ3ϑ3 + ϑ2``, Eq. (40)."""
    n = e.shape[0]
    for i in range(n):
        sdot, Z = _surface_memo(e[i], de[i], g, w, i, n)
        theta2, th3 = thetas_from(sdot, Z, qdd_ref[i], qdd[i], z[S * n + i], g, i)
        out[S * n + i] = sdot                                       # s = ∫ ṡ
        out[INT * n + i] = g[XI3, i] * th3 + theta2                 # ∫(ξ3 ϑ3 + ϑ2), Eq. (39)
        out[U_SW * n + i] = (g[LAMBDA, i] + g[NU, i]) * sgn(th3)    # Eq. (40)


def _derive(g):
    """Append the constants of the gains, in the order of ``DERIVED``:
    ``φ = (α2/α1)^(1/(1+κ))`` and ``e_floor^(κ−1)``."""
    phi = (g[ALPHA2] / g[ALPHA1]) ** (1.0 / (1.0 + g[KAPPA]))
    return np.vstack([g, phi, g[E_FLOOR] ** (g[KAPPA] - 1.0)])


LAW = ControlLaw("biftsmc", "BIFTSMC", PARAMS, STATES, torque, zdot,
                 "Eqs. (17)-(19), (22)-(24), (28), (33), (38)-(40)", derive=_derive,
                 derived=DERIVED, work=WORK)
