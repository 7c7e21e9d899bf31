"""Compiled rigid-body dynamics of any fixed-base kinematic tree (serial or branched).

The two kernels of :mod:`smcarm.robots.base` for a tree of revolute, prismatic and continuous
joints, written after R. Featherstone, *Rigid Body Dynamics Algorithms*, Springer, 2008:

* :func:`mass_matrix`: the composite-rigid-body algorithm (CRBA, the book's Table 6.2);
* :func:`bias`: the recursive Newton–Euler algorithm (RNEA, Table 5.1) with ``q̈ = 0``, which gives
  ``C(q, q̇) q̇ + G(q)``; gravity enters as a fictitious base acceleration ``a_0 = −a_g``;
* :func:`forward_dynamics`: the articulated-body algorithm (ABA, Table 7.1), ``q̈`` from
  ``(q, q̇, τ)`` in O(n), the simulated plant's equation without forming ``M``.

The three kernels are cached on disk on their own (all the code they contain is in this file,
so Numba's per-file check keeps them fresh): compiled once per machine, they are loaded, not
compiled again, into the closed loop of every law.

Notation as in the book. Bodies are numbered ``i = 0 … nb−1`` with parents ``λ(i) < i``
(``−1``: the fixed base). Spatial vectors are Plücker coordinates with the angular part first
(motion ``[ω; v]``, force ``[n; f]``). ``X_i = X_J(q_i) X_T(i)`` is the transform from body
``λ(i)``'s coordinates to body ``i``'s, stored as the pair ``(E, r)`` of the book's Table 2.2
(rotation ``E``, and ``r``, the position of body ``i``'s origin in ``λ(i)``'s coordinates), so
that ``X m = [E ω; E (v − r × ω)]`` and ``Xᵀ f = [Eᵀ n + r × Eᵀ f; Eᵀ f]``. A body's spatial
inertia is ``(m, h = m c, Ī)``, with ``Ī`` about the body's origin, and
``I [ω; v] = [Ī ω + h × v; m v − h × ω]``. ``S_i`` is ``[a_i; 0]`` for a revolute joint and
``[0; a_i]`` for a prismatic one (``a_i``: the unit axis in the joint's frame).

Parameter vector (one flat ``float64`` array; :func:`pack` builds it from a Pinocchio model,
whose joints are numbered ``i + 1``)::

    p[0]                    nb, the number of bodies (= joints = n)
    p[1 + 10 i : 11 + 10 i] body i's ten dynamic parameters, Pinocchio's toDynamicParameters
                            order [m, m c_x, m c_y, m c_z, I_xx, I_xy, I_yy, I_xz, I_yz, I_zz]
                            (inertia about the joint frame): the inertial entries
    p[g : g + 3]            gravity in the base frame, g = 1 + 10 nb
    p[s + 17 i : …]         body i's joint, s = g + 3: λ(i), type (0 revolute, 1 prismatic),
                            axis a_i (3), then X_T(i) as Pinocchio's placement of the joint in
                            its parent's frame: rotation R_T (9, row-major, parent ← joint) and
                            translation p_T (3); the book's E_T = R_Tᵀ and r_T = p_T.

``M``, ``C`` and ``G`` are linear in the inertial entries (:func:`inertial_index`), so scaling
them scales the dynamics exactly. A continuous joint (Pinocchio's ``(cos, sin)``
representation) is a revolute joint of angle ``q_i`` here.
"""

from __future__ import annotations

import numpy as np

from smcarm._jit import cached_kernel, inline_kernel, kernel
from smcarm.robots.base import register_forward_dynamics

N_DYN = 10        # dynamic parameters per body
N_JOINT = 17      # joint entries per body: parent, type, axis (3), R_T (9), p_T (3)
REVOLUTE, PRISMATIC = 0, 1


# ---- layout ---------------------------------------------------------------------------------

def layout(nb: int) -> tuple[int, int, int]:
    """Offsets ``(inertial, gravity, joints)`` of the three blocks of a parameter vector."""
    g = 1 + N_DYN * nb
    return 1, g, g + 3


def inertial_index(nb: int) -> tuple[int, ...]:
    """The entries of the parameter vector that are masses, first moments and inertias."""
    return tuple(range(1, 1 + N_DYN * nb))


def joint_kind(joint) -> tuple[int, np.ndarray, bool] | None:
    """``(type, unit axis, continuous)`` of a Pinocchio joint model, or None if it is not a
    1-DOF revolute, continuous or prismatic joint."""
    short = joint.shortname()
    table = {"JointModelRX": (REVOLUTE, 0, False), "JointModelRY": (REVOLUTE, 1, False),
             "JointModelRZ": (REVOLUTE, 2, False), "JointModelRUBX": (REVOLUTE, 0, True),
             "JointModelRUBY": (REVOLUTE, 1, True), "JointModelRUBZ": (REVOLUTE, 2, True),
             "JointModelPX": (PRISMATIC, 0, False), "JointModelPY": (PRISMATIC, 1, False),
             "JointModelPZ": (PRISMATIC, 2, False)}
    if short in table:
        kind, ax, cont = table[short]
        axis = np.zeros(3)
        axis[ax] = 1.0
        return kind, axis, cont
    unaligned = {"JointModelRevoluteUnaligned": (REVOLUTE, False),
                 "JointModelRevoluteUnboundedUnaligned": (REVOLUTE, True),
                 "JointModelPrismaticUnaligned": (PRISMATIC, False)}
    if short in unaligned:
        kind, cont = unaligned[short]
        inner = joint.extract() if hasattr(joint, "extract") else joint  # the variant's joint
        axis = np.array(inner.axis, dtype=float).ravel()
        return kind, axis / np.linalg.norm(axis), cont
    return None


def pack(model) -> np.ndarray:
    """The parameter vector of a Pinocchio model whose every joint is 1-DOF revolute,
    continuous or prismatic (raises ``ValueError`` naming the others)."""
    nb = model.njoints - 1
    bad = [model.names[j] for j in range(1, model.njoints) if joint_kind(model.joints[j]) is None]
    if bad:
        raise ValueError(f"unsupported joints {bad}")
    if any(not model.parents[j] < j for j in range(1, model.njoints)):
        # the kernels' sweeps need every parent numbered below its child (Pinocchio's order)
        raise ValueError("every joint's parent must be numbered below it")
    i0, g, s = layout(nb)
    p = np.zeros(s + N_JOINT * nb)
    p[0] = nb
    for i in range(nb):
        j = i + 1
        p[i0 + N_DYN * i:i0 + N_DYN * (i + 1)] = model.inertias[j].toDynamicParameters()
        kind, axis, _ = joint_kind(model.joints[j])
        pl = model.jointPlacements[j]
        o = s + N_JOINT * i
        p[o] = model.parents[j] - 1
        p[o + 1] = kind
        p[o + 2:o + 5] = axis
        p[o + 5:o + 14] = np.asarray(pl.rotation).ravel()
        p[o + 14:o + 17] = np.asarray(pl.translation)
    p[g:g + 3] = np.asarray(model.gravity.linear)
    return p


# ---- spatial algebra (the book's chapter 2, in (E, r) form) -----------------------------------
#
# Work rows: every kernel keeps one row of a single work array per body, W[i] =
# [E (9, row-major) | r (3) | I = (m, h, Ī) (13: m, h, Ī row-major) | v (6) | a (6) | f (6)];
# spatial vectors in flight are six scalars (no allocation, no memory traffic).
_E, _R, _I, _V, _A, _F = 0, 9, 12, 25, 31, 37
_WIDTH = 43


@inline_kernel
def _cross(a0, a1, a2, b0, b1, b2):
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@inline_kernel
def _transforms(q, p, W):
    """``X_i = X_J(q_i) X_T(i)`` of every body as ``(E, r)`` in ``W[i]``.

    Pinocchio's placement of body ``i`` in its parent is ``(R_T R_J, p_T + R_T p_J)``, with
    ``R_J`` the rotation by ``q_i`` about ``a_i`` (Rodrigues) and ``p_J = a_i q_i``; the book's
    ``E`` is its transpose and ``r`` its translation.
    """
    nb = q.shape[0]
    s = 4 + N_DYN * nb
    for i in range(nb):
        o = s + N_JOINT * i
        a0, a1, a2 = p[o + 2], p[o + 3], p[o + 4]
        if p[o + 1] == REVOLUTE:
            c, sn = np.cos(q[i]), np.sin(q[i])
            t = 1.0 - c
            j00, j01, j02 = c + t * a0 * a0, t * a0 * a1 - sn * a2, t * a0 * a2 + sn * a1
            j10, j11, j12 = t * a0 * a1 + sn * a2, c + t * a1 * a1, t * a1 * a2 - sn * a0
            j20, j21, j22 = t * a0 * a2 - sn * a1, t * a1 * a2 + sn * a0, c + t * a2 * a2
            pj0 = pj1 = pj2 = 0.0
        else:
            j00, j01, j02 = 1.0, 0.0, 0.0
            j10, j11, j12 = 0.0, 1.0, 0.0
            j20, j21, j22 = 0.0, 0.0, 1.0
            pj0, pj1, pj2 = a0 * q[i], a1 * q[i], a2 * q[i]
        for u in range(3):
            ru0, ru1, ru2 = p[o + 5 + 3 * u], p[o + 6 + 3 * u], p[o + 7 + 3 * u]
            W[i, _E + u] = ru0 * j00 + ru1 * j10 + ru2 * j20          # E = (R_T R_J)ᵀ
            W[i, _E + 3 + u] = ru0 * j01 + ru1 * j11 + ru2 * j21
            W[i, _E + 6 + u] = ru0 * j02 + ru1 * j12 + ru2 * j22
            W[i, _R + u] = p[o + 14 + u] + ru0 * pj0 + ru1 * pj1 + ru2 * pj2


@inline_kernel
def _motion(W, i, w0, w1, w2, v0, v1, v2):
    """``X_i m`` for a motion vector ``m = [ω; v]``: ``[E ω; E (v − r × ω)]``."""
    c0, c1, c2 = _cross(W[i, _R], W[i, _R + 1], W[i, _R + 2], w0, w1, w2)
    v0, v1, v2 = v0 - c0, v1 - c1, v2 - c2
    e = W[i]
    return (e[0] * w0 + e[1] * w1 + e[2] * w2, e[3] * w0 + e[4] * w1 + e[5] * w2,
            e[6] * w0 + e[7] * w1 + e[8] * w2, e[0] * v0 + e[1] * v1 + e[2] * v2,
            e[3] * v0 + e[4] * v1 + e[5] * v2, e[6] * v0 + e[7] * v1 + e[8] * v2)


@inline_kernel
def _force_back(W, i, n0, n1, n2, f0, f1, f2):
    """``X_iᵀ f`` for a force ``f = [n; f]`` (body ``i``'s to its parent's coordinates):
    ``[Eᵀ n + r × Eᵀ f; Eᵀ f]``."""
    e = W[i]
    g0 = e[0] * f0 + e[3] * f1 + e[6] * f2
    g1 = e[1] * f0 + e[4] * f1 + e[7] * f2
    g2 = e[2] * f0 + e[5] * f1 + e[8] * f2
    c0, c1, c2 = _cross(e[_R], e[_R + 1], e[_R + 2], g0, g1, g2)
    return (e[0] * n0 + e[3] * n1 + e[6] * n2 + c0, e[1] * n0 + e[4] * n1 + e[7] * n2 + c1,
            e[2] * n0 + e[5] * n1 + e[8] * n2 + c2, g0, g1, g2)


@inline_kernel
def _apply_inertia(W, i, w0, w1, w2, v0, v1, v2):
    """``I_i m = [Ī ω + h × v; m v − h × ω]`` for ``I_i = (m, h, Ī)`` in ``W[i]``."""
    b = W[i]
    hv0, hv1, hv2 = _cross(b[_I + 1], b[_I + 2], b[_I + 3], v0, v1, v2)
    hw0, hw1, hw2 = _cross(b[_I + 1], b[_I + 2], b[_I + 3], w0, w1, w2)
    m = b[_I]
    return (b[_I + 4] * w0 + b[_I + 5] * w1 + b[_I + 6] * w2 + hv0,
            b[_I + 7] * w0 + b[_I + 8] * w1 + b[_I + 9] * w2 + hv1,
            b[_I + 10] * w0 + b[_I + 11] * w1 + b[_I + 12] * w2 + hv2,
            m * v0 - hw0, m * v1 - hw1, m * v2 - hw2)


@inline_kernel
def _body_inertias(p, nb, W):
    """Each body's ``(m, h, Ī)`` from its ten dynamic parameters, into ``W[i]``."""
    for i in range(nb):
        o = 1 + N_DYN * i
        for u in range(4):
            W[i, _I + u] = p[o + u]
        ixx, ixy, iyy, ixz, iyz, izz = p[o + 4], p[o + 5], p[o + 6], p[o + 7], p[o + 8], p[o + 9]
        W[i, _I + 4], W[i, _I + 5], W[i, _I + 6] = ixx, ixy, ixz
        W[i, _I + 7], W[i, _I + 8], W[i, _I + 9] = ixy, iyy, iyz
        W[i, _I + 10], W[i, _I + 11], W[i, _I + 12] = ixz, iyz, izz


@inline_kernel
def _inertia_back(W, i, dst):
    """``I_dst += X_iᵀ I_i X_i``: body ``i``'s inertia in its parent's coordinates (Table 2.2:
    ``m``, ``Eᵀ h + m r``, ``Eᵀ Ī E − r× (Eᵀh)× − (Eᵀh + m r)× r×``)."""
    b = W[i]
    m = b[_I]
    # y = Eᵀ h, z = y + m r
    y0 = b[0] * b[_I + 1] + b[3] * b[_I + 2] + b[6] * b[_I + 3]
    y1 = b[1] * b[_I + 1] + b[4] * b[_I + 2] + b[7] * b[_I + 3]
    y2 = b[2] * b[_I + 1] + b[5] * b[_I + 2] + b[8] * b[_I + 3]
    r0, r1, r2 = b[_R], b[_R + 1], b[_R + 2]
    z0, z1, z2 = y0 + m * r0, y1 + m * r1, y2 + m * r2
    W[dst, _I] += m
    W[dst, _I + 1] += z0
    W[dst, _I + 2] += z1
    W[dst, _I + 3] += z2
    # a× b× = b aᵀ − (a·b) 1, so −r×y× − z×r× = (r·y + z·r) 1 − y rᵀ − r zᵀ
    d = r0 * y0 + r1 * y1 + r2 * y2 + z0 * r0 + z1 * r1 + z2 * r2
    for u in range(3):
        # column u of Ī E, then (Eᵀ Ī E)[w, u] = E[:, w] · (Ī E)[:, u]
        e0, e1, e2 = b[u], b[3 + u], b[6 + u]
        t0 = b[_I + 4] * e0 + b[_I + 5] * e1 + b[_I + 6] * e2
        t1 = b[_I + 7] * e0 + b[_I + 8] * e1 + b[_I + 9] * e2
        t2 = b[_I + 10] * e0 + b[_I + 11] * e1 + b[_I + 12] * e2
        ru = r0 if u == 0 else (r1 if u == 1 else r2)
        zu = z0 if u == 0 else (z1 if u == 1 else z2)
        for w in range(3):
            acc = b[w] * t0 + b[3 + w] * t1 + b[6 + w] * t2
            yw = y0 if w == 0 else (y1 if w == 1 else y2)
            rw = r0 if w == 0 else (r1 if w == 1 else r2)
            acc -= yw * ru + rw * zu
            if u == w:
                acc += d
            W[dst, _I + 4 + 3 * w + u] += acc


@inline_kernel
def _motion_subspace(p, o):
    """``S_i`` (6 numbers) of the joint whose entries start at ``p[o]``."""
    a0, a1, a2 = p[o + 2], p[o + 3], p[o + 4]
    if p[o + 1] == REVOLUTE:
        return a0, a1, a2, 0.0, 0.0, 0.0
    return 0.0, 0.0, 0.0, a0, a1, a2


# ---- the two kernels --------------------------------------------------------------------------

@inline_kernel
def _check_sizes(nb, q, dq, out):
    """Refuse arrays whose length is not the model's ``nb`` (``p[0]``): every offset into ``p``
    and every parent index derives from ``nb``, so a wrong length would walk the wrong entries
    (a parent walk that never ends, reads and writes out of bounds)."""
    if q.shape[0] != nb or dq.shape[0] != nb or out.shape[0] != nb:
        raise ValueError("rbd kernel: q, dq and out must have the model's n entries")


@cached_kernel
def mass_matrix(q, p, out):
    """Joint-space inertia ``H(q)`` by the composite-rigid-body algorithm (Table 6.2).

    Every entry of ``out`` is written: the CRBA reaches only the pairs of bodies on one path to
    the base, and the others (bodies on different branches) are zero.
    """
    nb = int(p[0])
    _check_sizes(nb, q, q, out)
    if out.shape[1] != nb:
        raise ValueError("rbd kernel: q, dq and out must have the model's n entries")
    s = 4 + N_DYN * nb
    for i in range(nb):
        for j in range(nb):
            out[i, j] = 0.0
    W = np.empty((nb, _WIDTH))
    _transforms(q, p, W)
    _body_inertias(p, nb, W)                                # I_i^c = I_i
    for i in range(nb - 1, -1, -1):
        lam = int(p[s + N_JOINT * i])
        if lam >= 0:
            _inertia_back(W, i, lam)                        # I_λ^c += X_iᵀ I_i^c X_i
    for i in range(nb):
        s0, s1, s2, s3, s4, s5 = _motion_subspace(p, s + N_JOINT * i)
        F = _apply_inertia(W, i, s0, s1, s2, s3, s4, s5)    # F = I_i^c S_i
        j = i
        while True:
            oj = s + N_JOINT * j
            s0, s1, s2, s3, s4, s5 = _motion_subspace(p, oj)
            Hij = s0 * F[0] + s1 * F[1] + s2 * F[2] + s3 * F[3] + s4 * F[4] + s5 * F[5]
            out[i, j] = Hij                                 # H_ij = F · S_j
            out[j, i] = Hij
            lam = int(p[oj])
            if lam < 0 or lam >= j:     # the base; a parent is numbered below its child
                break
            F = _force_back(W, j, F[0], F[1], F[2], F[3], F[4], F[5])   # F = X_jᵀ F
            j = lam


@cached_kernel
def bias(q, dq, p, out):
    """``C(q, q̇) q̇ + G(q)`` by the recursive Newton–Euler algorithm with ``q̈ = 0``
    (Table 5.1). Every entry of ``out`` is written."""
    nb = int(p[0])
    _check_sizes(nb, q, dq, out)
    g = 1 + N_DYN * nb
    s = g + 3
    W = np.empty((nb + 1, _WIDTH))   # row nb: the base, at rest, accelerating at a_0 = −a_g
    _transforms(q, p, W)
    _body_inertias(p, nb, W)
    for u in range(6):
        W[nb, _V + u] = 0.0
        W[nb, _A + u] = 0.0
    W[nb, _A + 3] = -p[g]            # gravity as a fictitious base acceleration
    W[nb, _A + 4] = -p[g + 1]
    W[nb, _A + 5] = -p[g + 2]
    for i in range(nb):
        o = s + N_JOINT * i
        lam = int(p[o])
        par = nb if lam < 0 else lam
        b = W[par]
        w0, w1, w2, v0, v1, v2 = _motion(W, i, b[_V], b[_V + 1], b[_V + 2], b[_V + 3],
                                         b[_V + 4], b[_V + 5])          # v_i = X_i v_λ
        x0, x1, x2, y0, y1, y2 = _motion(W, i, b[_A], b[_A + 1], b[_A + 2], b[_A + 3],
                                         b[_A + 4], b[_A + 5])          # a_i = X_i a_λ
        s0, s1, s2 = p[o + 2] * dq[i], p[o + 3] * dq[i], p[o + 4] * dq[i]   # a_i q̇_i
        if p[o + 1] == REVOLUTE:                            # S_i q̇_i = [a q̇; 0]
            w0, w1, w2 = w0 + s0, w1 + s1, w2 + s2          # v_i += S_i q̇_i
            c0, c1, c2 = _cross(w0, w1, w2, s0, s1, s2)     # a_i += v_i × S_i q̇_i
            d0, d1, d2 = _cross(v0, v1, v2, s0, s1, s2)
        else:                                               # S_i q̇_i = [0; a q̇]
            v0, v1, v2 = v0 + s0, v1 + s1, v2 + s2
            c0 = c1 = c2 = 0.0
            d0, d1, d2 = _cross(w0, w1, w2, s0, s1, s2)
        x0, x1, x2, y0, y1, y2 = x0 + c0, x1 + c1, x2 + c2, y0 + d0, y1 + d1, y2 + d2
        W[i, _V], W[i, _V + 1], W[i, _V + 2] = w0, w1, w2
        W[i, _V + 3], W[i, _V + 4], W[i, _V + 5] = v0, v1, v2
        W[i, _A], W[i, _A + 1], W[i, _A + 2] = x0, x1, x2
        W[i, _A + 3], W[i, _A + 4], W[i, _A + 5] = y0, y1, y2
        # f_i = I_i a_i + v_i ×* I_i v_i, with [ω; v] ×* [n; f] = [ω × n + v × f; ω × f]
        f = _apply_inertia(W, i, x0, x1, x2, y0, y1, y2)
        k = _apply_inertia(W, i, w0, w1, w2, v0, v1, v2)
        n0, n1, n2 = _cross(w0, w1, w2, k[0], k[1], k[2])
        m0, m1, m2 = _cross(v0, v1, v2, k[3], k[4], k[5])
        l0, l1, l2 = _cross(w0, w1, w2, k[3], k[4], k[5])
        W[i, _F] = f[0] + n0 + m0
        W[i, _F + 1] = f[1] + n1 + m1
        W[i, _F + 2] = f[2] + n2 + m2
        W[i, _F + 3] = f[3] + l0
        W[i, _F + 4] = f[4] + l1
        W[i, _F + 5] = f[5] + l2
    for i in range(nb - 1, -1, -1):
        o = s + N_JOINT * i
        s0, s1, s2, s3, s4, s5 = _motion_subspace(p, o)
        b = W[i]
        out[i] = (s0 * b[_F] + s1 * b[_F + 1] + s2 * b[_F + 2] + s3 * b[_F + 3]
                  + s4 * b[_F + 4] + s5 * b[_F + 5])        # τ_i = S_iᵀ f_i
        lam = int(p[o])
        if lam >= 0:                                        # f_λ += X_iᵀ f_i
            t = _force_back(W, i, b[_F], b[_F + 1], b[_F + 2], b[_F + 3], b[_F + 4], b[_F + 5])
            for u in range(6):
                W[lam, _F + u] += t[u]


# ---- forward dynamics: the articulated-body algorithm ----------------------------------------
#
# Work rows of :func:`forward_dynamics`: E, r and I as above, then v (6), c (6; after the third
# pass, the acceleration a), p^A (6), U (6), D, u, and I^A (36, row-major 6 × 6).
_AV, _AC, _AP, _AU, _AD, _AUU, _AIA = 25, 31, 37, 43, 49, 50, 51
_AWIDTH = 87


@inline_kernel
def _articulated_back(W, i, dst, T):
    """``I^A_dst += X_iᵀ I^a_i X_i`` for the articulated inertia ``I^a_i`` (a symmetric 6 × 6,
    blocks ``[[A, B], [Bᵀ, C]]``) in ``W[i]``; ``T`` is scratch of 36 floats.

    With ``X = diag(E) [[1, 0], [−r×, 1]]``: rotate, ``A' = Eᵀ A E`` (and ``B'``, ``C'``), then
    shift: ``[[A' + r× B'ᵀ − TR r×, TR], [TRᵀ, C']]`` with ``TR = B' + r× C'``.
    """
    b = W[i]
    r0, r1, r2 = b[_R], b[_R + 1], b[_R + 2]
    for blk in range(3):                     # A' at T[0:9], B' at T[9:18], C' at T[18:27]
        ro = 0 if blk < 2 else 3
        co = 0 if blk == 0 else 3
        o = 9 * blk
        for k in range(3):                   # (X E)[k, j] = Σ_l X[k, l] E[l, j]
            x0 = b[_AIA + 6 * (ro + k) + co]
            x1 = b[_AIA + 6 * (ro + k) + co + 1]
            x2 = b[_AIA + 6 * (ro + k) + co + 2]
            for j in range(3):
                T[27 + 3 * k + j] = x0 * b[j] + x1 * b[3 + j] + x2 * b[6 + j]
        for m in range(3):                   # (Eᵀ X E)[m, j] = Σ_k E[k, m] (X E)[k, j]
            for j in range(3):
                T[o + 3 * m + j] = (b[m] * T[27 + j] + b[3 + m] * T[30 + j]
                                    + b[6 + m] * T[33 + j])
    for j in range(3):                       # TR = B' + r× C' at T[27:36] (column j)
        c0, c1, c2 = _cross(r0, r1, r2, T[18 + j], T[21 + j], T[24 + j])
        T[27 + j] = T[9 + j] + c0
        T[30 + j] = T[12 + j] + c1
        T[33 + j] = T[15 + j] + c2
    d = W[dst]
    for m in range(3):
        cb0, cb1, cb2 = _cross(r0, r1, r2, T[9 + 3 * m], T[10 + 3 * m], T[11 + 3 * m])
        ct0, ct1, ct2 = _cross(r0, r1, r2, T[27 + 3 * m], T[28 + 3 * m], T[29 + 3 * m])
        for u in range(3):
            cb = cb0 if u == 0 else (cb1 if u == 1 else cb2)
            ct = ct0 if u == 0 else (ct1 if u == 1 else ct2)
            tr = T[27 + 3 * m + u]
            d[_AIA + 6 * u + m] += cb                              # r× B'ᵀ, column m
            d[_AIA + 6 * m + u] += ct + T[3 * m + u]               # − TR r×, row m; A'
            d[_AIA + 6 * m + 3 + u] += tr                          # TR
            d[_AIA + 6 * (3 + u) + m] += tr                        # TRᵀ
            d[_AIA + 6 * (3 + m) + 3 + u] += T[18 + 3 * m + u]     # C'


@cached_kernel
def forward_dynamics(q, dq, tau, p, out):
    """``q̈ = H(q)⁻¹ (τ − C(q, q̇) q̇ − G(q))`` by the articulated-body algorithm (the book's
    Table 7.1), O(n): velocities and bias accelerations outwards, articulated inertias and bias
    forces inwards, accelerations outwards. Every entry of ``out`` is written; a singular
    articulated inertia (``D_i = 0``) gives non-finite entries, not an exception."""
    nb = int(p[0])
    _check_sizes(nb, q, dq, out)
    if tau.shape[0] != nb:
        raise ValueError("rbd kernel: q, dq and out must have the model's n entries")
    g = 1 + N_DYN * nb
    s = g + 3
    W = np.empty((nb, _AWIDTH))
    T = np.empty(36)
    _transforms(q, p, W)
    _body_inertias(p, nb, W)
    for i in range(nb):                                     # pass 1, outwards
        o = s + N_JOINT * i
        lam = int(p[o])
        if lam >= 0:
            b = W[lam]
            w0, w1, w2, v0, v1, v2 = _motion(W, i, b[_AV], b[_AV + 1], b[_AV + 2],
                                             b[_AV + 3], b[_AV + 4], b[_AV + 5])
        else:
            w0 = w1 = w2 = v0 = v1 = v2 = 0.0
        s0, s1, s2 = p[o + 2] * dq[i], p[o + 3] * dq[i], p[o + 4] * dq[i]   # a_i q̇_i
        if p[o + 1] == REVOLUTE:
            w0, w1, w2 = w0 + s0, w1 + s1, w2 + s2          # v_i = X_i v_λ + S_i q̇_i
            c0, c1, c2 = _cross(w0, w1, w2, s0, s1, s2)     # c_i = v_i × S_i q̇_i
            d0, d1, d2 = _cross(v0, v1, v2, s0, s1, s2)
        else:
            v0, v1, v2 = v0 + s0, v1 + s1, v2 + s2
            c0 = c1 = c2 = 0.0
            d0, d1, d2 = _cross(w0, w1, w2, s0, s1, s2)
        row = W[i]
        row[_AV], row[_AV + 1], row[_AV + 2] = w0, w1, w2
        row[_AV + 3], row[_AV + 4], row[_AV + 5] = v0, v1, v2
        row[_AC], row[_AC + 1], row[_AC + 2] = c0, c1, c2
        row[_AC + 3], row[_AC + 4], row[_AC + 5] = d0, d1, d2
        k = _apply_inertia(W, i, w0, w1, w2, v0, v1, v2)   # p^A_i = v_i ×* I_i v_i
        n0, n1, n2 = _cross(w0, w1, w2, k[0], k[1], k[2])
        m0, m1, m2 = _cross(v0, v1, v2, k[3], k[4], k[5])
        l0, l1, l2 = _cross(w0, w1, w2, k[3], k[4], k[5])
        row[_AP], row[_AP + 1], row[_AP + 2] = n0 + m0, n1 + m1, n2 + m2
        row[_AP + 3], row[_AP + 4], row[_AP + 5] = l0, l1, l2
        # I^A_i = I_i = [[Ī, h×], [−h×, m 1]]
        m = row[_I]
        h0, h1, h2 = row[_I + 1], row[_I + 2], row[_I + 3]
        for a in range(3):
            for c in range(3):
                row[_AIA + 6 * a + c] = row[_I + 4 + 3 * a + c]
                row[_AIA + 6 * (3 + a) + 3 + c] = m if a == c else 0.0
        row[_AIA + 3], row[_AIA + 4], row[_AIA + 5] = 0.0, -h2, h1
        row[_AIA + 9], row[_AIA + 10], row[_AIA + 11] = h2, 0.0, -h0
        row[_AIA + 15], row[_AIA + 16], row[_AIA + 17] = -h1, h0, 0.0
        row[_AIA + 18], row[_AIA + 19], row[_AIA + 20] = 0.0, h2, -h1
        row[_AIA + 24], row[_AIA + 25], row[_AIA + 26] = -h2, 0.0, h0
        row[_AIA + 30], row[_AIA + 31], row[_AIA + 32] = h1, -h0, 0.0
    for i in range(nb - 1, -1, -1):                          # pass 2, inwards
        o = s + N_JOINT * i
        a0, a1, a2 = p[o + 2], p[o + 3], p[o + 4]
        sc = 0 if p[o + 1] == REVOLUTE else 3                # S_i's nonzero block
        row = W[i]
        D = 0.0
        u = tau[i]
        for r in range(6):                                   # U_i = I^A_i S_i
            U = (row[_AIA + 6 * r + sc] * a0 + row[_AIA + 6 * r + sc + 1] * a1
                 + row[_AIA + 6 * r + sc + 2] * a2)
            row[_AU + r] = U
        D = row[_AU + sc] * a0 + row[_AU + sc + 1] * a1 + row[_AU + sc + 2] * a2
        u -= row[_AP + sc] * a0 + row[_AP + sc + 1] * a1 + row[_AP + sc + 2] * a2
        row[_AD] = D
        row[_AUU] = u
        lam = int(p[o])
        if lam < 0:
            continue
        ud = u / D
        for r in range(6):                                   # I^a = I^A − U Uᵀ / D
            Ur = row[_AU + r] / D
            for c in range(6):
                row[_AIA + 6 * r + c] -= Ur * row[_AU + c]
        for r in range(6):                                   # p^a = p^A + I^a c + U u / D
            acc = row[_AP + r] + row[_AU + r] * ud
            for c in range(6):
                acc += row[_AIA + 6 * r + c] * row[_AC + c]
            T[r] = acc
        f = _force_back(W, i, T[0], T[1], T[2], T[3], T[4], T[5])
        for r in range(6):
            W[lam, _AP + r] += f[r]                          # p^A_λ += X_iᵀ p^a
        _articulated_back(W, i, lam, T)                      # I^A_λ += X_iᵀ I^a X_i
    for i in range(nb):                                      # pass 3, outwards
        o = s + N_JOINT * i
        lam = int(p[o])
        if lam >= 0:
            b = W[lam]
            x = _motion(W, i, b[_AC], b[_AC + 1], b[_AC + 2], b[_AC + 3], b[_AC + 4],
                        b[_AC + 5])                          # X_i a_λ
        else:                                                # a_0 = −a_g
            x = _motion(W, i, 0.0, 0.0, 0.0, -p[g], -p[g + 1], -p[g + 2])
        row = W[i]
        a = (x[0] + row[_AC], x[1] + row[_AC + 1], x[2] + row[_AC + 2],
             x[3] + row[_AC + 3], x[4] + row[_AC + 4], x[5] + row[_AC + 5])   # a' = X a_λ + c
        Ua = 0.0
        for r in range(6):
            Ua += row[_AU + r] * a[r]
        qdd = (row[_AUU] - Ua) / row[_AD]
        out[i] = qdd
        sc = 0 if p[o + 1] == REVOLUTE else 3
        for r in range(6):
            row[_AC + r] = a[r]                              # a_i = a' + S_i q̈_i
        row[_AC + sc] += p[o + 2] * qdd
        row[_AC + sc + 1] += p[o + 3] * qdd
        row[_AC + sc + 2] += p[o + 4] * qdd


register_forward_dynamics(mass_matrix, forward_dynamics)


# ---- task-space kinematics (law input "task") ------------------------------------------------
#
# A kinematic tree: the joint blocks of the parameter vector above, plus the end-effector frame
# and the task axes, in one flat array that any model kind can build (the closed-form 2R arm
# builds its own: smcarm.robots.planar2r.kinematic_tree)::
#
#     k[0]          nb, the number of bodies
#     k[1]          m, the number of task axes (1 to 3)
#     k[2:5]        the world axes of the task (0 x, 1 y, 2 z; unused entries −1)
#     k[5]          the body the end-effector frame is fixed to (its parent joint − 1)
#     k[6:15]       the frame's rotation in that body (row-major; kept for completeness)
#     k[15:18]      the frame's origin in that body's coordinates
#     k[18 + 17 i]  body i's joint block, as in the parameter vector (parent, type, axis,
#                   R_T, p_T)

KIN_HEADER = 18


def kinematic_tree(params: np.ndarray, parent_body: int, rotation: np.ndarray,
                   translation: np.ndarray, axes: tuple[int, ...]) -> np.ndarray:
    """The kinematic-tree array of a tree whose parameter vector (:func:`pack`) is ``params``,
    with the end-effector frame at ``(rotation, translation)`` in body ``parent_body``'s
    coordinates and the task along the world ``axes`` (indices among x, y, z)."""
    nb = int(params[0])
    s = layout(nb)[2]
    if not 1 <= len(axes) <= 3 or not 0 <= parent_body < nb:
        raise ValueError("kinematic_tree: 1 to 3 task axes and a body of the tree")
    k = np.full(KIN_HEADER + N_JOINT * nb, -1.0)
    k[0], k[1] = nb, len(axes)
    k[2:2 + len(axes)] = axes
    k[5] = parent_body
    k[6:15] = np.asarray(rotation, dtype=float).ravel()
    k[15:18] = np.asarray(translation, dtype=float)
    k[KIN_HEADER:] = params[s:s + N_JOINT * nb]
    return k


#: Scratch floats per body that :func:`task_kinematics` needs.
KIN_SCRATCH = 30


@kernel
def task_kinematics(q, dq, k, x, J, jdq, S):
    """End-effector position ``x`` (m), Jacobian ``J`` (m × n, row-major, flat: ``J[r n + j]``)
    and ``J̇ q̇`` (m) of the kinematic tree ``k`` at ``(q, q̇)``, in the world frame; ``S``:
    scratch of :data:`KIN_SCRATCH` ``× n`` floats (nothing is allocated: the law input runs
    in a real-time loop).

    One sweep from the base: body ``i``'s rotation ``R_i = R_λ R_T R_J(q_i)`` and origin
    ``o_i = o_λ + R_λ (p_T + R_T p_J)``; its angular velocity ``ω_i = ω_λ + z_i q̇_i``
    (revolute; ``z_i = R_λ R_T a_i`` the joint's world axis) and origin velocity
    ``ȯ_i = ȯ_λ + ω_λ × (o_i − o_λ) + z_i q̇_i`` (prismatic); the accelerations at ``q̈ = 0``
    differentiate these once more (``ż_i = ω_λ × z_i``). The frame's classical acceleration
    at ``q̈ = 0`` is ``J̇ q̇`` (Pinocchio's ``getFrameClassicalAcceleration``); the columns of
    ``J`` are ``z_j × (p_e − o_j)`` (revolute) and ``z_j`` (prismatic) for the joints on the
    path to the base (Siciliano et al., *Robotics*, 2009, Sec. 3.1)."""
    nb = int(k[0])
    m = int(k[1])
    if q.shape[0] != nb or dq.shape[0] != nb or x.shape[0] < m or J.shape[0] < m * nb \
            or jdq.shape[0] < m or S.shape[0] < KIN_SCRATCH * nb:
        raise ValueError("task_kinematics: q, dq need the tree's n entries, x, J, jdq, S room")
    # per body in S: R (9), o (3), z (3), ω (3), ȯ (3), ω̇ (3), ö (3), J's column (3)
    for i in range(nb):
        o = KIN_HEADER + N_JOINT * i
        lam = int(k[o])
        a0, a1, a2 = k[o + 2], k[o + 3], k[o + 4]
        rev = k[o + 1] == REVOLUTE
        b = S[KIN_SCRATCH * i:KIN_SCRATCH * (i + 1)]
        P = S[KIN_SCRATCH * lam:KIN_SCRATCH * (lam + 1)] if lam >= 0 else S[0:KIN_SCRATCH]
        # R_λ R_T into b[0:9], o_i = o_λ + R_λ p_T (the joint's own p_J added below)
        for u in range(3):
            pt = 0.0
            for v in range(3):
                if lam >= 0:
                    acc = (P[3 * u] * k[o + 5 + v] + P[3 * u + 1] * k[o + 8 + v]
                           + P[3 * u + 2] * k[o + 11 + v])
                    pt += P[3 * u + v] * k[o + 14 + v]
                else:
                    acc = k[o + 5 + 3 * u + v]
                b[3 * u + v] = acc
            b[9 + u] = (P[9 + u] + pt) if lam >= 0 else k[o + 14 + u]
        for u in range(3):
            b[12 + u] = b[3 * u] * a0 + b[3 * u + 1] * a1 + b[3 * u + 2] * a2   # z_i
        if rev:
            c, sn = np.cos(q[i]), np.sin(q[i])
            t = 1.0 - c
            j00, j01, j02 = c + t * a0 * a0, t * a0 * a1 - sn * a2, t * a0 * a2 + sn * a1
            j10, j11, j12 = t * a0 * a1 + sn * a2, c + t * a1 * a1, t * a1 * a2 - sn * a0
            j20, j21, j22 = t * a0 * a2 - sn * a1, t * a1 * a2 + sn * a0, c + t * a2 * a2
            for u in range(3):   # R_i = (R_λ R_T) R_J, row by row in place
                r0, r1, r2 = b[3 * u], b[3 * u + 1], b[3 * u + 2]
                b[3 * u] = r0 * j00 + r1 * j10 + r2 * j20
                b[3 * u + 1] = r0 * j01 + r1 * j11 + r2 * j21
                b[3 * u + 2] = r0 * j02 + r1 * j12 + r2 * j22
        else:
            for u in range(3):   # o_i += (R_λ R_T) a q_i = z_i q_i
                b[9 + u] += b[12 + u] * q[i]
        if lam < 0:
            for u in range(15, 27):
                b[u] = 0.0
            w0 = w1 = w2 = 0.0
        else:
            w0, w1, w2 = P[15], P[16], P[17]
            # r = o_i − o_λ; ȯ_i = ȯ_λ + ω_λ × r; ö_i = ö_λ + ω̇_λ × r + ω_λ × (ω_λ × r)
            r0, r1, r2 = b[9] - P[9], b[10] - P[10], b[11] - P[11]
            c0, c1, c2 = _cross(w0, w1, w2, r0, r1, r2)
            e0, e1, e2 = _cross(P[21], P[22], P[23], r0, r1, r2)
            f0, f1, f2 = _cross(w0, w1, w2, c0, c1, c2)
            b[15], b[16], b[17] = w0, w1, w2
            b[18], b[19], b[20] = P[18] + c0, P[19] + c1, P[20] + c2
            b[21], b[22], b[23] = P[21], P[22], P[23]
            b[24], b[25], b[26] = P[24] + e0 + f0, P[25] + e1 + f1, P[26] + e2 + f2
        z0, z1, z2 = b[12] * dq[i], b[13] * dq[i], b[14] * dq[i]       # z_i q̇_i
        d0, d1, d2 = _cross(w0, w1, w2, z0, z1, z2)                    # ż_i q̇_i = ω_λ × z_i q̇_i
        if rev:
            b[15], b[16], b[17] = b[15] + z0, b[16] + z1, b[17] + z2
            b[21], b[22], b[23] = b[21] + d0, b[22] + d1, b[23] + d2
        else:
            # ȯ_i += z_i q̇_i; ö_i += 2 ω_λ × z_i q̇_i (the moving point on a turning axis)
            b[18], b[19], b[20] = b[18] + z0, b[19] + z1, b[20] + z2
            b[24], b[25], b[26] = b[24] + 2.0 * d0, b[25] + 2.0 * d1, b[26] + 2.0 * d2
        b[27] = b[28] = b[29] = 0.0
    # the end-effector point p_e = o_k + R_k p_EE
    kb = int(k[5])
    b = S[KIN_SCRATCH * kb:KIN_SCRATCH * (kb + 1)]
    p0 = b[9] + b[0] * k[15] + b[1] * k[16] + b[2] * k[17]
    p1 = b[10] + b[3] * k[15] + b[4] * k[16] + b[5] * k[17]
    p2 = b[11] + b[6] * k[15] + b[7] * k[16] + b[8] * k[17]
    r0, r1, r2 = p0 - b[9], p1 - b[10], p2 - b[11]
    c0, c1, c2 = _cross(b[15], b[16], b[17], r0, r1, r2)
    e0, e1, e2 = _cross(b[21], b[22], b[23], r0, r1, r2)
    f0, f1, f2 = _cross(b[15], b[16], b[17], c0, c1, c2)
    ac0, ac1, ac2 = b[24] + e0 + f0, b[25] + e1 + f1, b[26] + e2 + f2
    j = kb
    while j >= 0:
        bj = S[KIN_SCRATCH * j:KIN_SCRATCH * (j + 1)]
        oj = KIN_HEADER + N_JOINT * j
        if k[oj + 1] == REVOLUTE:
            bj[27], bj[28], bj[29] = _cross(bj[12], bj[13], bj[14], p0 - bj[9], p1 - bj[10],
                                            p2 - bj[11])
        else:
            bj[27], bj[28], bj[29] = bj[12], bj[13], bj[14]
        lam = int(k[oj])
        if lam >= j:     # a parent is numbered below its child
            break
        j = lam
    for r in range(m):
        ax = int(k[2 + r])
        x[r] = p0 if ax == 0 else (p1 if ax == 1 else p2)
        jdq[r] = ac0 if ax == 0 else (ac1 if ax == 1 else ac2)
        for i in range(nb):
            J[r * nb + i] = S[KIN_SCRATCH * i + 27 + ax]


@cached_kernel
def positions(Q, k, out):
    """End-effector positions of every row of ``Q`` (rows × n) into ``out`` (rows × m) for the
    kinematic tree ``k``: :func:`task_kinematics` at ``q̇ = 0`` row by row (its Jacobian
    outputs unused), for a run's whole record at once. Every entry of ``out`` is written."""
    nb = int(k[0])
    m = int(k[1])
    if Q.shape[1] != nb or out.shape[0] != Q.shape[0] or out.shape[1] != m:
        raise ValueError("positions: Q needs the tree's n columns, out (rows, m)")
    dq = np.zeros(nb)
    x = np.empty(m)
    J = np.empty(m * nb)
    jdq = np.empty(m)
    S = np.empty(KIN_SCRATCH * nb)
    for r in range(Q.shape[0]):
        task_kinematics(Q[r], dq, k, x, J, jdq, S)
        for c in range(m):
            out[r, c] = x[c]
