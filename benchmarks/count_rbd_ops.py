"""What a per-robot specialization of the compiled tree kernels could save: their arithmetic
operations, counted, generic against folded.

The three kernels of :mod:`smcarm.robots.rbd` (ABA, and CRBA + RNEA, the controller's model)
run once in plain Python on symbols: every joint angle, velocity, torque, inertial parameter
and the gravity are unknowns, and each arithmetic operation on an unknown is one node of an
expression. *generic*: the joint structure (parents, joint types) is known but every number
of the kinematic tree (axes, placements) is an unknown, as the compiled kernels read it at run
time; *folded*: the robot's own axes and placements are numbers, and exact identities fold
away (``0 x = 0``, ``1 x = x``, ``x + 0 = x``, ``-1 x = -x``), which change no bit of a finite
result. The ratio bounds what a kernel generated per robot (straight-line code, those
constants in it) would save in arithmetic; memory traffic and branches are not counted. Run:
``python benchmarks/count_rbd_ops.py [ur5-circle panda-joint-sine kinova-joint-sine]``.
"""

from __future__ import annotations

import math
import sys
from collections import Counter

import numpy as np

from smcarm.robots import rbd
from smcarm.scenario import load_scenarios, shipped_path

OPS: Counter = Counter()


class Sym:
    """An unknown, or an expression of unknowns; every new one counts its operation."""

    __slots__ = ()

    def __init__(self, op: str = "in"):
        if op != "in":
            OPS[op] += 1

    def __add__(self, b): return _add(self, b)
    def __radd__(self, b): return _add(b, self)
    def __sub__(self, b): return _sub(self, b)
    def __rsub__(self, b): return _sub(b, self)
    def __mul__(self, b): return _mul(self, b)
    def __rmul__(self, b): return _mul(b, self)
    def __truediv__(self, b): return _div(self, b)
    def __rtruediv__(self, b): return _div(b, self)
    def __neg__(self): return Sym("neg")


def _is(x, v) -> bool:
    return not isinstance(x, Sym) and x == v


def _num(*xs) -> bool:
    return not any(isinstance(x, Sym) for x in xs)


def _add(a, b):
    if _is(a, 0):
        return b
    if _is(b, 0):
        return a
    return a + b if _num(a, b) else Sym("+")


def _sub(a, b):
    if _is(b, 0):
        return a
    if _num(a, b):
        return a - b
    return -b if _is(a, 0) else Sym("-")


def _mul(a, b):
    if _is(a, 0) or _is(b, 0):
        return 0.0
    for x, y in ((a, b), (b, a)):
        if _is(x, 1):
            return y
        if _is(x, -1):
            return -y
    return a * b if _num(a, b) else Sym("*")


def _div(a, b):
    if _is(b, 1):
        return a
    return a / b if _num(a, b) else Sym("/")


class _NumPy:
    """``np`` inside the kernels' Python code: object work arrays, symbolic cos and sin."""

    def __getattr__(self, name):
        return getattr(np, name)

    @staticmethod
    def empty(shape):
        return np.zeros(shape, dtype=object)

    @staticmethod
    def cos(x):
        return Sym("cos") if isinstance(x, Sym) else math.cos(x)

    @staticmethod
    def sin(x):
        return Sym("sin") if isinstance(x, Sym) else math.sin(x)




def main() -> None:
    names = sys.argv[1:] or ["ur5-circle", "panda-joint-sine", "kinova-joint-sine"]
    g = rbd.forward_dynamics.py_func.__globals__  # rbd's own namespace
    saved = dict(g)
    g["np"] = _NumPy()
    for k, v in saved.items():  # the inline helpers as plain Python
        if k.startswith("_") and hasattr(v, "py_func"):
            g[k] = v.py_func
    try:
        for name in names:
            p = np.asarray(load_scenarios(shipped_path(name))[0].plant.model.params, float)
            nb = int(p[0])
            _, grav, s = rbd.layout(nb)
            known = {0} | {s + rbd.N_JOINT * i + j for i in range(nb) for j in (0, 1)}
            q, dq, tau = ([Sym() for _ in range(nb)] for _ in range(3))
            q, dq, tau = (np.array(v, dtype=object) for v in (q, dq, tau))
            folded = np.array(list(p), dtype=object)
            for i in [*rbd.inertial_index(nb), grav, grav + 1, grav + 2]:
                folded[i] = Sym()
            generic = np.array([p[i] if i in known else Sym() for i in range(len(p))],
                               dtype=object)
            row = []
            for P in (generic, folded):
                out, M, b = (np.zeros(nb, dtype=object), np.zeros((nb, nb), dtype=object),
                             np.zeros(nb, dtype=object))
                OPS.clear()
                rbd.forward_dynamics.py_func(q, dq, tau, P, out)
                aba = sum(OPS.values())
                OPS.clear()
                rbd.mass_matrix.py_func(q, P, M)
                rbd.bias.py_func(q, dq, P, b)
                row.append((aba, sum(OPS.values())))
            (ga, gm), (fa, fm) = row
            print(f"{name} ({nb} joints): ABA {ga} operations generic, {fa} folded "
                  f"({ga / fa:.2f}x); CRBA + RNEA {gm} generic, {fm} folded ({gm / fm:.2f}x)")
    finally:
        g.clear()
        g.update(saved)


if __name__ == "__main__":
    main()
