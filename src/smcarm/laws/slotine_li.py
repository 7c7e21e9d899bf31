"""Slotine–Li passivity-based control (non-adaptive form), n-joint.

With ``e = q − q_ref``, a diagonal ``Λ > 0`` and a diagonal ``K_D > 0``:

* the reference velocity and acceleration ``q̇_r = q̇_ref − Λ e``, ``q̈_r = q̈_ref − Λ ė``, and
  ``s = q̇ − q̇_r = ė + Λ e``;
* ``τ = M̂(q) q̈_r + Ĉ(q, q̇) q̇_r + Ĝ(q) − K_D s``.

J.-J. E. Slotine and W. Li, "On the adaptive control of robot manipulators", Int. J. Robotics
Research 6(3) (1987), pp. 49–59, there with ``Ŷ(q, q̇, q̇_r, q̈_r) â`` in place of the model terms
and the parameters adapted by ``â̇ = −Γ Yᵀ s``; the known-parameter version above is the law it
starts from (also J.-J. E. Slotine and W. Li, "Applied Nonlinear Control", Prentice Hall (1991),
chapter 9). This module is that non-adaptive form: the regressor ``Y`` of a URDF
tree (ten inertial parameters per link) is not built here, so nothing is adapted; with an inexact
model the error is bounded, not zero.

With the exact model, ``M ṡ + C s + K_D s = −(F(q̇) + τ_d)``: the plant's friction and disturbance
drive a passive system, and without them ``V = ½ sᵀ M s`` obeys ``V̇ = −sᵀ K_D s`` (``Ṁ − 2C``
skew-symmetric), so ``s → 0`` and then ``e → 0`` at the rates ``Λ``. That needs ``C`` in the
Christoffel form, not any factorisation with ``C q̇`` right: it is the declared input
``"coriolis"``, which the engine computes from the model's bias kernel
(:func:`smcarm.engine.template.law_inputs`). Written with ``ĥ = Ĉ q̇ + Ĝ``, the torque is
``τ = M̂ q̈_r + ĥ − Ĉ s − K_D s``, so no gravity input is needed.

No internal states; the torque is continuous.
"""

from smcarm._jit import kernel
from smcarm.laws.base import ControlLaw, Param, blocks, gain_rows, input_blocks, no_states

PARAMS = (
    Param("lam", "Λ of q̇_r = q̇_ref − Λ e, the rate at which e follows s [1/s]", unit="1/s",
          tune=(0.5, 200.0)),
    Param("kd", "damping K_D on s = ė + Λ e [N·m·s/rad]", unit="N·m·s/rad", tune=(0.1, 1e4)),
)
LAM, KD = gain_rows(PARAMS)

WORK = ("s",)
INPUTS = ("coriolis",)
(W_S,) = blocks(WORK)
(W_C,) = input_blocks(WORK, INPUTS)


@kernel
def torque(t, e, de, qdd_ref, z, Mh, hh, g, w, out):
    """``τ = M̂ q̈_r + ĥ − Ĉ s − K_D s`` (signature in :mod:`smcarm.laws.base`)."""
    n = e.shape[0]
    s = w[W_S * n:(W_S + 1) * n]
    for i in range(n):
        s[i] = de[i] + g[LAM, i] * e[i]
    for i in range(n):
        acc = hh[i] - g[KD, i] * s[i]
        for j in range(n):
            qdd_r = qdd_ref[j] - g[LAM, j] * de[j]
            acc += Mh[i, j] * qdd_r - w[W_C * n + j * n + i] * s[j]   # Ĉ_ij, stored by columns
        out[i] = acc


LAW = ControlLaw("slotine_li", "Slotine-Li", PARAMS, (), torque, no_states,
                 "Slotine and Li (1987), non-adaptive form", work=WORK,
                 inputs=INPUTS, reads=("M", "h"))
