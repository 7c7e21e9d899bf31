"""Adaptive BIFTSMC: the paper's law with the switching gain Λ adapted online (its Remark 2).

Everything is BIFTSMC (:mod:`smcarm.laws.biftsmc`, Eqs. (17)-(40)) except the switching
term of Eq. (40), per joint ``i``:

* ``u̇_sw = (Λ̄ + ν) sgn(ϑ3)`` with the applied gain ``Λ̄ = min(Λ̂, Λ_max)`` in place of the
  bound ``Λ`` on the derivative of the lumped disturbance, which Remark 2 notes is hard to know;
* adaptation ``Λ̂̇ = γ |ϑ3| − σ (Λ̂ − Λ0)``, ``Λ̂(0) = Λ0``: the gain grows while ``ϑ3`` is off
  zero (Huang, Kuo and Chang 2008, on the backstepping variable ``ϑ3`` instead of ``s``); the
  σ-modification leaks it back towards ``Λ0`` (Ioannou and Sun 1996), so that it cannot grow
  without limit when noise or sampling keep ``ϑ3`` away from zero; ``σ = 0`` is the plain
  non-decreasing law;
* projection onto ``Λ̂ ≤ Λ_max``: ``Λ̂̇ = 0`` when ``Λ̂ ≥ Λ_max`` and the update would increase
  it (a fixed step may carry the state one step past the bound; the applied ``Λ̄`` never is).

With the plant's ``q̈`` the closed loop obeys BIFTSMC's identities with ``Λ̂`` for ``Λ``:
``ϑ3 = D − ∫(ξ3ϑ3 + ϑ2) − u_sw`` and ``ϑ̇3 = −ξ3ϑ3 − ϑ2 − (Λ̄ + ν) sgn(ϑ3) + Ḋ``.

Internal states, four per joint: BIFTSMC's three (``s``, ``∫(ξ3ϑ3 + ϑ2)``, ``u_sw``) then
``Λ̂ − Λ0`` (the engine starts every state at zero). The gain rows are the adaptation's three
gains followed by BIFTSMC's rows in BIFTSMC's order, so that ``g[BIF:]`` is a BIFTSMC gain array
and BIFTSMC's kernel pieces (``_surface_memo``, ``thetas_from``, ``_virtual``) run on it
unchanged; the scratch layout is BIFTSMC's. The gain ``Lambda`` keeps its name and is ``Λ0``.

References: Y.-J. Huang, T.-C. Kuo and S.-H. Chang, "Adaptive sliding-mode control for nonlinear
systems with uncertain parameters", IEEE TSMC-B 38 (2008); P. A. Ioannou and J. Sun, "Robust
Adaptive Control", Prentice Hall (1996), ch. 8 (σ-modification and projection).
"""

from dataclasses import replace

import numpy as np

from smcarm._jit import kernel
from smcarm.laws import biftsmc
from smcarm.laws.asmc import projected_rate
from smcarm.laws.base import ControlLaw, Param, blocks, gain_rows, sgn
from smcarm.laws.biftsmc import _surface_memo, thetas_from

ADAPTATION = (
    Param("gamma", "adaptation rate γ of Λ̂̇ = γ|ϑ3| − σ(Λ̂ − Λ0) [1/s]", tune=(0.1, 1e4),
          unit="1/s"),
    Param("sigma", "leakage σ of the σ-modification (0 = none) [1/s]", lo_closed=True,
          default=0.0, tune=(1e-3, 10.0), unit="1/s"),
    Param("Lambda_max", "safeguard: upper bound Λ_max on the switching gain (projection) "
          "[rad/s³]", unit="rad/s³"),
)
PARAMS = ADAPTATION + tuple(
    replace(p, doc="initial and leakage-target switching gain Λ0 = Λ̂(0), Eq. (40)")
    if p.name == "Lambda" else p for p in biftsmc.PARAMS)
DERIVED = biftsmc.DERIVED
(GAMMA, SIGMA, LAMBDA_MAX, ALPHA1, ALPHA2, BETA1, BETA2, KAPPA, LAMBDA, NU, XI1, XI2, XI3,
 E_FLOOR, PHI, FLOOR_POW) = gain_rows(PARAMS, DERIVED)
#: First row of the BIFTSMC gain array inside this law's gain array.
BIF = len(ADAPTATION)
_ROWS = tuple(p.name for p in PARAMS) + DERIVED
assert _ROWS[BIF:] == biftsmc.LAW.rows, "g[BIF:] must be laid out as BIFTSMC's gains"

#: Internal states per joint: BIFTSMC's three, then Λ̂ − Λ0.
STATES = biftsmc.STATES + ("Lambda_hat_minus_Lambda0",)
S, INT, U_SW, DLAMBDA = blocks(STATES)
assert (S, INT, U_SW) == (biftsmc.S, biftsmc.INT, biftsmc.U_SW)

#: Scratch per joint: BIFTSMC's (the torque's v, then the (e, ė) → (ṡ, Z) memo).
WORK = biftsmc.WORK
W_V = biftsmc.W_V


@kernel
def torque(t, e, de, qdd_ref, z, Mh, hh, g, w, out):
    """BIFTSMC's torque, Eqs. (38)-(39), on BIFTSMC's gain rows and its three states: the
    adaptation enters only through ``u_sw``."""
    biftsmc.torque(t, e, de, qdd_ref, z, Mh, hh, g[BIF:], w, out)


@kernel
def zdot(t, e, de, qdd_ref, qdd, z, g, w, out):
    """BIFTSMC's integrands with ``Λ̄`` in Eq. (40), and ``Λ̂̇``, projected onto ``Λ̂ ≤ Λ_max``."""
    n = e.shape[0]
    gb = g[BIF:]
    for i in range(n):
        sdot, Z = _surface_memo(e[i], de[i], gb, w, i, n)
        theta2, th3 = thetas_from(sdot, Z, qdd_ref[i], qdd[i], z[S * n + i], gb, i)
        dlam = z[DLAMBDA * n + i]
        lam = g[LAMBDA, i] + dlam
        out[S * n + i] = sdot
        out[INT * n + i] = g[XI3, i] * th3 + theta2
        out[U_SW * n + i] = (min(lam, g[LAMBDA_MAX, i]) + g[NU, i]) * sgn(th3)   # Eq. (40)
        out[DLAMBDA * n + i] = projected_rate(g[GAMMA, i] * abs(th3) - g[SIGMA, i] * dlam,
                                              lam, g[LAMBDA_MAX, i])


def _derive(g):
    """BIFTSMC's derived rows, computed from its part of the gains."""
    return np.vstack([g[:BIF], biftsmc.LAW.derive(g[BIF:])])


LAW = ControlLaw("abiftsmc", "ABIFTSMC", PARAMS, STATES, torque, zdot,
                 "Eqs. (17)-(40), Λ adapted (Remark 2)",
                 derive=_derive, derived=DERIVED, work=WORK)
