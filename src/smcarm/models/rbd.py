"""Compiled rigid-body dynamics of any fixed-base kinematic tree (serial or branched).

The two kernels of :mod:`smcarm.models.base` for a tree of revolute, prismatic and continuous
joints, written after R. Featherstone, *Rigid Body Dynamics Algorithms*, Springer, 2008:

* :func:`mass_matrix`: the composite-rigid-body algorithm (CRBA, the book's Table 6.2);
* :func:`bias`: the recursive Newton–Euler algorithm (RNEA, Table 5.1) with ``q̈ = 0``, which gives
  ``C(q, q̇) q̇ + G(q)``; gravity enters as a fictitious base acceleration ``a_0 = −a_g``.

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

from .._jit import inline_kernel, kernel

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

@inline_kernel
def _cross(a0, a1, a2, b0, b1, b2):
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@kernel
def _transforms(q, p, E, r):
    """``X_i = X_J(q_i) X_T(i)`` of every body as ``(E[i], r[i])``.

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
            E[i, 0, u] = ru0 * j00 + ru1 * j10 + ru2 * j20        # E = (R_T R_J)ᵀ
            E[i, 1, u] = ru0 * j01 + ru1 * j11 + ru2 * j21
            E[i, 2, u] = ru0 * j02 + ru1 * j12 + ru2 * j22
            r[i, u] = p[o + 14 + u] + ru0 * pj0 + ru1 * pj1 + ru2 * pj2


@inline_kernel
def _motion(E, r, i, m, src, dst):
    """``m[dst] = X_i m[src]`` for motion vectors ``[ω; v]``."""
    w0, w1, w2 = m[src, 0], m[src, 1], m[src, 2]
    c0, c1, c2 = _cross(r[i, 0], r[i, 1], r[i, 2], w0, w1, w2)
    v0, v1, v2 = m[src, 3] - c0, m[src, 4] - c1, m[src, 5] - c2
    for u in range(3):
        m[dst, u] = E[i, u, 0] * w0 + E[i, u, 1] * w1 + E[i, u, 2] * w2
        m[dst, 3 + u] = E[i, u, 0] * v0 + E[i, u, 1] * v1 + E[i, u, 2] * v2


@inline_kernel
def _force_back(E, r, i, f, out):
    """``out += X_iᵀ f`` for a force ``f = [n; f]`` (from body ``i`` to its parent)."""
    n0 = E[i, 0, 0] * f[0] + E[i, 1, 0] * f[1] + E[i, 2, 0] * f[2]
    n1 = E[i, 0, 1] * f[0] + E[i, 1, 1] * f[1] + E[i, 2, 1] * f[2]
    n2 = E[i, 0, 2] * f[0] + E[i, 1, 2] * f[1] + E[i, 2, 2] * f[2]
    g0 = E[i, 0, 0] * f[3] + E[i, 1, 0] * f[4] + E[i, 2, 0] * f[5]
    g1 = E[i, 0, 1] * f[3] + E[i, 1, 1] * f[4] + E[i, 2, 1] * f[5]
    g2 = E[i, 0, 2] * f[3] + E[i, 1, 2] * f[4] + E[i, 2, 2] * f[5]
    c0, c1, c2 = _cross(r[i, 0], r[i, 1], r[i, 2], g0, g1, g2)
    out[0] += n0 + c0
    out[1] += n1 + c1
    out[2] += n2 + c2
    out[3] += g0
    out[4] += g1
    out[5] += g2


@inline_kernel
def _apply_inertia(I, i, m, out):
    """``out = I_i m`` with ``I_i = (m, h, Ī)`` packed as ``I[i] = [m, h, Ī (row-major)]``."""
    w0, w1, w2 = m[0], m[1], m[2]
    v0, v1, v2 = m[3], m[4], m[5]
    hv0, hv1, hv2 = _cross(I[i, 1], I[i, 2], I[i, 3], v0, v1, v2)
    hw0, hw1, hw2 = _cross(I[i, 1], I[i, 2], I[i, 3], w0, w1, w2)
    out[0] = I[i, 4] * w0 + I[i, 5] * w1 + I[i, 6] * w2 + hv0
    out[1] = I[i, 7] * w0 + I[i, 8] * w1 + I[i, 9] * w2 + hv1
    out[2] = I[i, 10] * w0 + I[i, 11] * w1 + I[i, 12] * w2 + hv2
    out[3] = I[i, 0] * v0 - hw0
    out[4] = I[i, 0] * v1 - hw1
    out[5] = I[i, 0] * v2 - hw2


@inline_kernel
def _body_inertias(p, nb, I):
    """Each body's ``(m, h, Ī)`` from its ten dynamic parameters, into ``I[i]`` (13 entries)."""
    for i in range(nb):
        o = 1 + N_DYN * i
        I[i, 0] = p[o]
        I[i, 1] = p[o + 1]
        I[i, 2] = p[o + 2]
        I[i, 3] = p[o + 3]
        ixx, ixy, iyy, ixz, iyz, izz = p[o + 4], p[o + 5], p[o + 6], p[o + 7], p[o + 8], p[o + 9]
        I[i, 4], I[i, 5], I[i, 6] = ixx, ixy, ixz
        I[i, 7], I[i, 8], I[i, 9] = ixy, iyy, iyz
        I[i, 10], I[i, 11], I[i, 12] = ixz, iyz, izz


@inline_kernel
def _inertia_back(E, r, i, I, dst):
    """``I[dst] += X_iᵀ I_i X_i``: body ``i``'s inertia in its parent's coordinates (Table 2.2:
    ``m``, ``Eᵀ h + m r``, ``Eᵀ Ī E − r× (Eᵀh)× − (Eᵀh + m r)× r×``)."""
    m = I[i, 0]
    # y = Eᵀ h, z = y + m r
    y0 = E[i, 0, 0] * I[i, 1] + E[i, 1, 0] * I[i, 2] + E[i, 2, 0] * I[i, 3]
    y1 = E[i, 0, 1] * I[i, 1] + E[i, 1, 1] * I[i, 2] + E[i, 2, 1] * I[i, 3]
    y2 = E[i, 0, 2] * I[i, 1] + E[i, 1, 2] * I[i, 2] + E[i, 2, 2] * I[i, 3]
    r0, r1, r2 = r[i, 0], r[i, 1], r[i, 2]
    z0, z1, z2 = y0 + m * r0, y1 + m * r1, y2 + m * r2
    I[dst, 0] += m
    I[dst, 1] += z0
    I[dst, 2] += z1
    I[dst, 3] += z2
    # a× b× = b aᵀ − (a·b) 1, so −r×y× − z×r× = (r·y + z·r) 1 − y rᵀ − r zᵀ
    d = r0 * y0 + r1 * y1 + r2 * y2 + z0 * r0 + z1 * r1 + z2 * r2
    for u in range(3):
        # column u of Ī E, then (Eᵀ Ī E)[w, u] = E[:, w] · (Ī E)[:, u]
        e0, e1, e2 = E[i, 0, u], E[i, 1, u], E[i, 2, u]
        t0 = I[i, 4] * e0 + I[i, 5] * e1 + I[i, 6] * e2
        t1 = I[i, 7] * e0 + I[i, 8] * e1 + I[i, 9] * e2
        t2 = I[i, 10] * e0 + I[i, 11] * e1 + I[i, 12] * e2
        ru = r0 if u == 0 else (r1 if u == 1 else r2)
        zu = z0 if u == 0 else (z1 if u == 1 else z2)
        for w in range(3):
            acc = E[i, 0, w] * t0 + E[i, 1, w] * t1 + E[i, 2, w] * t2
            yw = y0 if w == 0 else (y1 if w == 1 else y2)
            rw = r0 if w == 0 else (r1 if w == 1 else r2)
            acc -= yw * ru + rw * zu
            if u == w:
                acc += d
            I[dst, 4 + 3 * w + u] += acc


# ---- the two kernels --------------------------------------------------------------------------

@kernel
def mass_matrix(q, p, out):
    """Joint-space inertia ``H(q)`` by the composite-rigid-body algorithm (Table 6.2)."""
    nb = q.shape[0]
    s = 4 + N_DYN * nb
    E = np.empty((nb, 3, 3))
    r = np.empty((nb, 3))
    Ic = np.empty((nb, 13))
    F = np.empty(6)
    G = np.empty(6)
    _transforms(q, p, E, r)
    _body_inertias(p, nb, Ic)                               # I_i^c = I_i
    for i in range(nb - 1, -1, -1):
        lam = int(p[s + N_JOINT * i])
        if lam >= 0:
            _inertia_back(E, r, i, Ic, lam)                 # I_λ^c += X_iᵀ I_i^c X_i
    for i in range(nb):
        o = s + N_JOINT * i
        a0, a1, a2 = p[o + 2], p[o + 3], p[o + 4]
        for u in range(6):
            G[u] = 0.0
        if p[o + 1] == REVOLUTE:                            # S_i = [a; 0]
            G[0], G[1], G[2] = a0, a1, a2
        else:                                               # S_i = [0; a]
            G[3], G[4], G[5] = a0, a1, a2
        _apply_inertia(Ic, i, G, F)                         # F = I_i^c S_i
        j = i
        while True:
            oj = s + N_JOINT * j
            k = 0 if p[oj + 1] == REVOLUTE else 3
            Hij = F[k] * p[oj + 2] + F[k + 1] * p[oj + 3] + F[k + 2] * p[oj + 4]  # S_jᵀ F
            out[i, j] = Hij
            out[j, i] = Hij
            lam = int(p[oj])
            if lam < 0:
                break
            for u in range(6):
                G[u] = 0.0
            _force_back(E, r, j, F, G)                      # F = X_jᵀ F
            for u in range(6):
                F[u] = G[u]
            j = lam


@kernel
def bias(q, dq, p, out):
    """``C(q, q̇) q̇ + G(q)`` by the recursive Newton–Euler algorithm with ``q̈ = 0``
    (Table 5.1)."""
    nb = q.shape[0]
    g = 1 + N_DYN * nb
    s = g + 3
    E = np.empty((nb, 3, 3))
    r = np.empty((nb, 3))
    I = np.empty((nb, 13))
    va = np.zeros((2 * nb + 2, 6))   # rows 2i, 2i+1: v_i, a_i; the last two: the base's
    f = np.empty((nb, 6))
    Iv = np.empty(6)
    _transforms(q, p, E, r)
    _body_inertias(p, nb, I)
    base = 2 * nb
    va[base + 1, 3] = -p[g]          # a_0 = −a_g: gravity as a base acceleration
    va[base + 1, 4] = -p[g + 1]
    va[base + 1, 5] = -p[g + 2]
    for i in range(nb):
        o = s + N_JOINT * i
        lam = int(p[o])
        pv = base if lam < 0 else 2 * lam
        _motion(E, r, i, va, pv, 2 * i)                     # v_i = X_i v_λ
        _motion(E, r, i, va, pv + 1, 2 * i + 1)             # a_i = X_i a_λ
        s0, s1, s2 = p[o + 2] * dq[i], p[o + 3] * dq[i], p[o + 4] * dq[i]   # a_i q̇_i
        v = 2 * i
        a = 2 * i + 1
        if p[o + 1] == REVOLUTE:                            # S_i q̇_i = [a q̇; 0]
            va[v, 0] += s0
            va[v, 1] += s1
            va[v, 2] += s2
            c0, c1, c2 = _cross(va[v, 0], va[v, 1], va[v, 2], s0, s1, s2)
            d0, d1, d2 = _cross(va[v, 3], va[v, 4], va[v, 5], s0, s1, s2)
            va[a, 0] += c0                                  # a_i += v_i × S_i q̇_i
            va[a, 1] += c1
            va[a, 2] += c2
            va[a, 3] += d0
            va[a, 4] += d1
            va[a, 5] += d2
        else:                                               # S_i q̇_i = [0; a q̇]
            va[v, 3] += s0
            va[v, 4] += s1
            va[v, 5] += s2
            c0, c1, c2 = _cross(va[v, 0], va[v, 1], va[v, 2], s0, s1, s2)
            va[a, 3] += c0
            va[a, 4] += c1
            va[a, 5] += c2
        # f_i = I_i a_i + v_i ×* I_i v_i
        _apply_inertia(I, i, va[a], f[i])
        _apply_inertia(I, i, va[v], Iv)
        w0, w1, w2 = va[v, 0], va[v, 1], va[v, 2]
        n0, n1, n2 = _cross(w0, w1, w2, Iv[0], Iv[1], Iv[2])
        m0, m1, m2 = _cross(va[v, 3], va[v, 4], va[v, 5], Iv[3], Iv[4], Iv[5])
        k0, k1, k2 = _cross(w0, w1, w2, Iv[3], Iv[4], Iv[5])
        f[i, 0] += n0 + m0
        f[i, 1] += n1 + m1
        f[i, 2] += n2 + m2
        f[i, 3] += k0
        f[i, 4] += k1
        f[i, 5] += k2
    for i in range(nb - 1, -1, -1):
        o = s + N_JOINT * i
        k = 0 if p[o + 1] == REVOLUTE else 3
        out[i] = f[i, k] * p[o + 2] + f[i, k + 1] * p[o + 3] + f[i, k + 2] * p[o + 4]  # S_iᵀ f_i
        lam = int(p[o])
        if lam >= 0:
            _force_back(E, r, i, f[i], f[lam])              # f_λ += X_iᵀ f_i
