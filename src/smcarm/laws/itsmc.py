"""Integral terminal sliding mode control (ITSMC), n-joint.

Per joint ``i``, with ``e = q − q_ref``, ``x^[a] = |x|^a sgn(x)`` and ``0 < α < 1``:

* the integral terminal sliding variable
  ``s = ė + ∫₀ᵗ (k1 e^[α1] + k2 ė^[α2]) dt'`` with ``α2 = α``, ``α1 = α / (2 − α)``
  (C.-S. Chiu, "Derivative and integral terminal sliding mode control for a class of MIMO
  nonlinear systems", Automatica 48(2) (2012), pp. 316–326: its integral TSM for a
  second-order system, the exponents of S. P. Bhat and D. S. Bernstein, "Geometric homogeneity
  with applications to finite-time stability", Math. Control Signals Syst. 17 (2005));
* ``τ = M̂ (q̈_ref − k1 e^[α1] − k2 ė^[α2] − (Ξ + ν) sgn(s)) + ĥ``.

With the exact model and the plant's ``q̈``, ``ṡ = −(Ξ + ν) sgn(s) + D`` (``D`` the lumped
disturbance of Eq. (4)); with ``Ξ ≥ |D|`` the sliding mode ``s = 0`` is reached in finite time
and then ``ë = −k1 e^[α1] − k2 ė^[α2]``: Bhat and Bernstein's homogeneous controller, whose
origin is finite-time stable for ``k1, k2 > 0`` and ``α`` close enough to 1 (their
Proposition 8.1: ``α ∈ (1 − ε, 1)`` for some ``ε`` that depends on the gains), so that ``e`` and
``ė`` reach zero in finite time.

Singularity: the classic terminal surface ``ė + β e^(q/p)`` needs ``e^(q/p − 1) ė`` in its
equivalent control, infinite at ``e = 0``, ``ė ≠ 0``. Here every exponent is in ``(0, 1)`` and
no term is differentiated: the control holds only ``|e|^α1`` and ``|ė|^α2``, finite and
continuous everywhere, with no division (the integral form's point, Chiu 2012). What stays:
``α`` is restricted to the open interval ``(0, 1)`` (checked when the gains are read;
``α = 1`` would be the linear PD surface, ``α ≤ 0`` discontinuous at the origin), and
``sig_pow`` returns exactly 0 at 0, so no ``0 ** α`` is evaluated.

Internal state, one per joint: the integral ``∫ (k1 e^[α1] + k2 ė^[α2])``. The engine starts it at
zero, so ``s(0) = ė(0)``: a reaching phase when the arm starts off the reference velocity (Chiu
sets the integral's start to ``−ė(0)`` to remove it).
"""

import numpy as np

from smcarm._jit import kernel
from smcarm.laws.base import (
    ControlLaw,
    Param,
    apply_nominal_inverse_dynamics,
    blocks,
    gain_rows,
    sgn,
    sig_pow,
)

PARAMS = (
    Param("k1", "gain k1 on e^[α1] [rad^(1−α1)/s²]", unit="rad^(1−α1)/s²", tune=(0.1, 1e4)),
    Param("k2", "gain k2 on ė^[α2] [(rad/s)^(1−α2)/s]", unit="(rad/s)^(1−α2)/s",
          tune=(0.1, 1e3)),
    Param("alpha", "exponent α = α2 in (0, 1); α1 = α/(2 − α)", lo=0.0, hi=1.0, unit="1",
          tune=(0.5, 0.95), log=False),
    Param("Xi", "bound Ξ on the lumped disturbance [rad/s²]", unit="rad/s²", tune=(0.01, 1e3)),
    Param("nu", "small margin ν on the switching gain [rad/s²]", unit="rad/s²"),
)
DERIVED = ("alpha1",)
K1, K2, ALPHA, XI, NU, ALPHA1 = gain_rows(PARAMS, DERIVED)

#: One internal state per joint: the integral term of s.
STATES = ("integral",)
(INT,) = blocks(STATES)


def _derive(g: np.ndarray) -> np.ndarray:
    """Append ``α1 = α / (2 − α)``."""
    a = g[ALPHA]
    return np.vstack([g, a / (2.0 - a)])


#: Scratch: one block of n floats, the acceleration handed to the nominal inverse dynamics.
WORK = ("v",)
(W_V,) = blocks(WORK)


@kernel
def torque(t, e, de, qdd_ref, z, Mh, hh, g, w, out):
    """``τ = M̂ (q̈_ref − k1 e^[α1] − k2 ė^[α2] − (Ξ+ν) sgn(s)) + ĥ`` (signature in
    :mod:`smcarm.laws.base`)."""
    n = e.shape[0]
    v = w[W_V * n:(W_V + 1) * n]
    for i in range(n):
        s = de[i] + z[INT * n + i]
        u = g[K1, i] * sig_pow(e[i], g[ALPHA1, i]) + g[K2, i] * sig_pow(de[i], g[ALPHA, i])
        v[i] = qdd_ref[i] - u - (g[XI, i] + g[NU, i]) * sgn(s)
    apply_nominal_inverse_dynamics(v, Mh, hh, out)


@kernel
def zdot(t, e, de, qdd_ref, qdd, z, g, w, out):
    """The integrand ``k1 e^[α1] + k2 ė^[α2]``."""
    n = e.shape[0]
    for i in range(n):
        out[INT * n + i] = (g[K1, i] * sig_pow(e[i], g[ALPHA1, i])
                            + g[K2, i] * sig_pow(de[i], g[ALPHA, i]))


LAW = ControlLaw("itsmc", "ITSMC", PARAMS, STATES, torque, zdot,
                 "integral TSM of Chiu (2012), exponents of Bhat and Bernstein (2005)",
                 derive=_derive, derived=DERIVED, switching=True,
                 work=WORK, reads=("M", "h"))
