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

Safety rests on :func:`smcarm.engine.cache.law_addresses`: it compiles each kernel behind a
wrapper for exactly these argument types, returning nothing, and keeps the compiled code alive
for the process, so an address the loop receives always points at code of the signature it
is called with.
"""

from __future__ import annotations

from llvmlite import ir
from numba.core import cgutils, types
from numba.extending import intrinsic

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


def _at(ftype):
    def at(typingctx, addr):
        if not isinstance(addr, types.Integer):
            return None

        def codegen(context, builder, signature, args):
            voidptr = context.get_value_type(types.voidptr)
            fn = cgutils.create_struct_proxy(ftype)(context, builder)
            # only the Numba-convention address: the loop calls it directly (the C-wrapper
            # and Python-object slots stay null and are never read on that path)
            fn.c_addr = ir.Constant(voidptr, None)
            fn.py_addr = ir.Constant(voidptr, None)
            fn.jit_addr = builder.inttoptr(args[0], voidptr)
            return fn._getvalue()

        return ftype(addr), codegen

    return at


@intrinsic
def torque_at(typingctx, addr):
    """The law torque kernel whose compiled code is at ``addr`` (an integer)."""
    return _at(TORQUE_TYPE)(typingctx, addr)


@intrinsic
def zdot_at(typingctx, addr):
    """The law state-derivative kernel whose compiled code is at ``addr`` (an integer)."""
    return _at(ZDOT_TYPE)(typingctx, addr)


@intrinsic
def inputs_at(typingctx, addr):
    """The model kind's ``law_inputs`` whose compiled code is at ``addr`` (an integer)."""
    return _at(INPUTS_TYPE)(typingctx, addr)
