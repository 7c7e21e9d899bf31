"""A law's kernels as first-class functions of the compiled loop.

The closed loop is compiled once per model kind (:mod:`smcarm.engine.cache`), and the law's
two kernels enter it as data: the addresses of their compiled code, two integers. A third
address is the model kind's ``law_inputs`` (the template's), compiled only for a law that
declares extra inputs, so that the loop's own compile leaves that code out. Inside the
loop, :func:`torque_at` and :func:`zdot_at` turn an address back into a callable of the kernel's
fixed signature (the argument types the template calls it with, :data:`TORQUE_ARGS` and
:data:`ZDOT_ARGS`), and the call goes through Numba's own calling convention, as a call between
two compiled functions does. Why not Numba's first-class function objects as arguments: their
conversion from Python costs about 45 µs per call (measured), more than a whole
:meth:`smcarm.Controller.update`; two integers convert in nanoseconds.

A call through an address costs about 1.5 ns more than an inlined one (measured on a 2R
torque with ten array arguments), and lets a law's compile be its own (about a second) rather
than a new closed loop's (several seconds).

The struct an address fills is Numba's, not public API: it is built in
:mod:`smcarm._numba` (:func:`~smcarm._numba.address_intrinsic`),
whose guard switches the engine to a public path where it differs.

Safety rests on :func:`smcarm.engine.cache.law_addresses`: it compiles each kernel behind a
wrapper for exactly these argument types, returning nothing, and keeps the compiled code alive
for the process, so an address the loop receives always points at code of the signature it
is called with.
"""

from __future__ import annotations

from numba import types

from smcarm._numba import address_intrinsic

_F, _V, _M = types.float64, types.float64[::1], types.float64[:, ::1]

#: ``torque(t, e, de, qdd_ref, z, Mh, hh, g, w, out)`` as the template calls it.
TORQUE_ARGS = (_F, _V, _V, _V, _V, _M, _V, _M, _V, _V)
#: ``zdot(t, e, de, qdd_ref, qdd, z, g, w, out)`` as the template calls it.
ZDOT_ARGS = (_F, _V, _V, _V, _V, _V, _M, _V, _V)

#: ``law_inputs(q, dq, e, de, qdd_ref, p_nom, inp, w, gz)`` of the template (the model kind's
#: own, compiled only for a law that declares inputs).
INPUTS_ARGS = (_V, _V, _V, _V, _V, _V, types.int64[::1], _V, _V)

TORQUE_TYPE = types.FunctionType(types.none(*TORQUE_ARGS))
ZDOT_TYPE = types.FunctionType(types.none(*ZDOT_ARGS))
INPUTS_TYPE = types.FunctionType(types.none(*INPUTS_ARGS))

torque_at = address_intrinsic(
    TORQUE_TYPE, "The law torque kernel whose compiled code is at ``addr`` (an integer).")
zdot_at = address_intrinsic(
    ZDOT_TYPE, "The law state-derivative kernel whose compiled code is at ``addr`` (an integer).")
inputs_at = address_intrinsic(
    INPUTS_TYPE, "The model kind's ``law_inputs`` whose compiled code is at ``addr`` (an integer).")
