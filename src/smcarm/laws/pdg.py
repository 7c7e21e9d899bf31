"""PD control with gravity compensation, the other industrial baseline.

Per joint ``i``, with ``e = q − q_ref`` and ``ė = q̇ − q̇_ref``:

``τ = −K_p e − K_d ė + Ĝ(q)``

with ``Ĝ`` the controller's nominal gravity torque at the measured ``q``. Takegaki and Arimoto
("A new feedback method for dynamic control of manipulators", ASME J. Dyn. Syst. Meas. Control
103 (1981)) showed that, for a set point and an exact ``Ĝ``, every positive ``K_p``, ``K_d``
make the equilibrium ``e = 0`` globally asymptotically stable (the Lyapunov function is the
kinetic energy plus ``½ eᵀK_p e``); along a moving reference it leaves an error set by the
unmodelled inertia and Coriolis terms. No model beyond ``Ĝ``, no feedforward.

``Ĝ`` is a declared input (``inputs = ("gravity",)``): the engine writes it into the law's work
buffer before every torque call (:mod:`smcarm.laws.base`).
"""

from smcarm._jit import kernel
from smcarm.laws.base import ControlLaw, Param, gain_rows, input_blocks, no_states

PARAMS = (
    Param("kp", "proportional gain K_p [N·m/rad]", tune=(1.0, 1e5), unit="N·m/rad"),
    Param("kd", "derivative gain K_d [N·m·s/rad]", tune=(0.1, 1e4), unit="N·m·s/rad"),
)
KP, KD = gain_rows(PARAMS)

#: No scratch of its own: ``w`` holds only the gravity input.
WORK = ()
INPUTS = ("gravity",)
(W_G,) = input_blocks(WORK, INPUTS)


@kernel
def torque(t, e, de, qdd_ref, z, Mh, hh, g, w, out):
    """``τ = −K_p e − K_d ė + Ĝ(q)`` (signature in :mod:`smcarm.laws.base`)."""
    n = e.shape[0]
    for i in range(n):
        out[i] = -g[KP, i] * e[i] - g[KD, i] * de[i] + w[W_G * n + i]


LAW = ControlLaw("pdg", "PD+G", PARAMS, (), torque, no_states,
                 "Takegaki and Arimoto (1981)", work=WORK, inputs=INPUTS,
                 reads=())
