"""Independent-joint PID control, the industrial baseline.

Per joint ``i``, with ``e = q − q_ref`` and ``ė = q̇ − q̇_ref``:

``τ_i = −K_p,i e_i − K_i,i ∫e_i dt − K_d,i ė_i``.

Exactly the textbook law (e.g. Spong, Hutchinson and Vidyasagar, "Robot Modeling and Control",
Wiley (2006), on independent joint control): no model, no feedforward, no coupling between
joints; the integral of the error is the law's one internal state per joint and starts at zero, and
it is what removes the steady error gravity would leave. With ``K_i = 0`` it is PD control
without gravity compensation; PD with gravity compensation is :mod:`smcarm.laws.pdg`.

Under a saturating actuator the engine's anti-windup (conditional integration, ``deployment``)
applies to the integral as to every law state.
"""

from smcarm._jit import kernel
from smcarm.laws.base import ControlLaw, Param, blocks, gain_rows

PARAMS = (
    Param("kp", "proportional gain K_p [N·m/rad]", tune=(1.0, 1e5), unit="N·m/rad"),
    Param("ki", "integral gain K_i [N·m/(rad·s)] (0 = PD)", lo_closed=True, tune=(0.1, 1e6),
          unit="N·m/(rad·s)"),
    Param("kd", "derivative gain K_d [N·m·s/rad]", tune=(0.1, 1e4), unit="N·m·s/rad"),
)
KP, KI, KD = gain_rows(PARAMS)

#: One internal state per joint: the integral of the position error.
STATES = ("int_e",)
(INT_E,) = blocks(STATES)


@kernel
def torque(t, e, de, qdd_ref, z, Mh, hh, g, w, out):
    """``τ = −K_p e − K_i ∫e − K_d ė`` (signature in :mod:`smcarm.laws.base`)."""
    n = e.shape[0]
    for i in range(n):
        out[i] = -g[KP, i] * e[i] - g[KI, i] * z[INT_E * n + i] - g[KD, i] * de[i]


@kernel
def zdot(t, e, de, qdd_ref, qdd, z, g, w, out):
    """The integral state's derivative is the position error."""
    n = e.shape[0]
    for i in range(n):
        out[INT_E * n + i] = e[i]


LAW = ControlLaw("pid", "PID", PARAMS, STATES, torque, zdot,
                 "independent-joint PID (textbook)", reads=())
