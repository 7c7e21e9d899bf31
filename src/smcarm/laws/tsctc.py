"""Task-space computed torque (resolved-acceleration control), n-joint.

The law tracks the end effector's path ``x_d(t)`` in task space directly (``m ≤ 3`` world
axes, the model's ``task_labels``), instead of tracking the joint path of its inverse
kinematics. With ``x = x(q)``, ``ẋ = J(q) q̇`` and the task error ``e_x = x − x_d``:

* the resolved task acceleration ``r = ẍ_d − K_d (ẋ − ẋ_d) − K_p e_x − J̇ q̇``;
* the joint acceleration ``a = J⁺ r + (I − J⁺ J)(−k_n ė)``, with ``ė = q̇ − q̇_ref``: the
  null-space term damps the self-motion of a redundant arm (Panda: 7 joints, 3 task axes)
  towards the reference's joint velocity and leaves the task untouched;
* ``τ = M̂(q) a + ĥ(q, q̇)``.

J. Y. S. Luh, M. W. Walker and R. P. C. Paul, "Resolved-acceleration control of mechanical
manipulators", IEEE Trans. Automatic Control 25(3) (1980), pp. 468–474; the operational-space
form of the same idea is O. Khatib, "A unified approach for motion and force control of robot
manipulators: the operational space formulation", IEEE J. Robotics and Automation 3(1) (1987),
pp. 43–53; textbook: B. Siciliano, L. Sciavicco, L. Villani and G. Oriolo, *Robotics:
Modelling, Planning and Control*, Springer (2009), Sec. 8.6.3 (inverse dynamics control in the
operational space).

Singularity safeguard: ``J⁺ = Jᵀ (J Jᵀ + λ² I)⁻¹``, the damped least-squares inverse
(Y. Nakamura and H. Hanafusa 1986; C. W. Wampler 1986). Its singular values
``σ / (σ² + λ²)`` never exceed ``1 / (2λ)``, so at any configuration, a singular one included,
``‖J⁺ r‖ ≤ ‖r‖ / (2λ)``, and ``‖(I − J⁺ J) v‖ ≤ ‖v‖`` (eigenvalues ``λ² / (σ² + λ²)`` in
``(0, 1]``): ``‖a‖ ≤ ‖r‖ / (2λ) + ‖k_n ė‖`` and the torque stays finite. ``λ = 0`` is the plain
right pseudo-inverse ``Jᵀ (J Jᵀ)⁻¹`` (``m ≤ n`` and ``J`` of full rank): then, with an exact
model and no friction or disturbance, ``J q̈ = J a = r`` and the task error obeys
``ë_x + K_d ė_x + K_p e_x = 0``. With ``λ > 0`` the task acceleration is
``J J⁺ r = J Jᵀ (J Jᵀ + λ² I)⁻¹ r``, off ``r`` by the relative amount ``λ² / (σ_min² + λ²)``
(about 4·10⁻⁴ for the default ``λ = 10⁻³`` m at ``σ_min = 0.05`` m).

The task reference is the joint reference's image, computed by the engine
(:data:`smcarm.laws.base.INPUTS`, ``"task"``): ``x_d = x(q_ref)``, ``ẋ_d = J(q_ref) q̇_ref``,
``ẍ_d = J(q_ref) q̈_ref + J̇(q_ref, q̇_ref) q̇_ref``. For a task-space reference that is the
scenario's own path (the one its inverse kinematics mapped to joints); for a joint-space
reference, that reference's end-effector path. The kinematics are the nominal model's (its
kinematic tree; inertial model error leaves them exact).

``kp`` and ``kd`` act on task axes: give one number (a list's entry ``r`` acts on task axis
``r``, its last entry on axes beyond the joint count); ``kn`` is per joint and ``lam`` is one
number (the first entry is used). No internal states; the torque is continuous.
"""

from smcarm._jit import inline_kernel, kernel
from smcarm.laws.base import (
    T_AD,
    T_J,
    T_JDQ,
    T_M,
    T_VD,
    T_X,
    T_XD,
    ControlLaw,
    Param,
    blocks,
    gain_rows,
    input_blocks,
    no_states,
)

PARAMS = (
    Param("kp", "K_p, task-space stiffness on e_x = x − x_d [1/s²]", unit="1/s²",
          tune=(1.0, 1e5)),
    Param("kd", "K_d, task-space damping on ė_x [1/s]", unit="1/s", tune=(1.0, 500.0)),
    Param("kn", "k_n, joint damping of the self-motion, projected on the null space of J "
          "[1/s]", unit="1/s", lo_closed=True, default=10.0, tune=(0.1, 100.0)),
    Param("lam", "λ of the damped least-squares inverse Jᵀ(JJᵀ + λ²I)⁻¹ (0: the plain "
          "pseudo-inverse) [m]", unit="m", lo_closed=True, default=1e-3),
)
KP, KD, KN, LAM = gain_rows(PARAMS)

WORK = ("a",)
INPUTS = ("dq", "task")
(W_A,) = blocks(WORK)
W_DQ, W_T = input_blocks(WORK, INPUTS)


@inline_kernel
def _solve_spd3(m, a00, a01, a02, a11, a12, a22, b0, b1, b2):
    """``y = A⁻¹ b`` for a symmetric ``m × m`` matrix (``m ≤ 3``; entries of the unused rows
    ignored) by Cholesky, in scalars: no allocation in the law's kernel."""
    if m < 3:
        a02, a12, a22, b2 = 0.0, 0.0, 1.0, 0.0
    if m < 2:
        a01, a11, b1 = 0.0, 1.0, 0.0
    l00 = a00 ** 0.5
    l10 = a01 / l00
    l20 = a02 / l00
    l11 = (a11 - l10 * l10) ** 0.5
    l21 = (a12 - l20 * l10) / l11
    l22 = (a22 - l20 * l20 - l21 * l21) ** 0.5
    z0 = b0 / l00
    z1 = (b1 - l10 * z0) / l11
    z2 = (b2 - l20 * z0 - l21 * z1) / l22
    y2 = z2 / l22
    y1 = (z1 - l21 * y2) / l11
    y0 = (z0 - l10 * y1 - l20 * y2) / l00
    return y0, y1, y2


@inline_kernel
def _jjt(w, T, n, lam2, r, c):
    """``(J Jᵀ + λ² I)_rc`` from the Jacobian in the task input (rows ``r, c`` < m)."""
    acc = lam2 if r == c else 0.0
    for j in range(n):
        acc += w[T + T_J + r * n + j] * w[T + T_J + c * n + j]
    return acc


@kernel
def torque(t, e, de, qdd_ref, z, Mh, hh, g, w, out):
    """``τ = M̂ (J⁺ r + (I − J⁺J)(−k_n ė)) + ĥ`` (signature in :mod:`smcarm.laws.base`)."""
    n = e.shape[0]
    T = W_T * n
    m = int(w[T + T_M])
    lam2 = g[LAM, 0] * g[LAM, 0]
    a00 = _jjt(w, T, n, lam2, 0, 0)
    a01 = _jjt(w, T, n, lam2, 0, 1) if m > 1 else 0.0
    a02 = _jjt(w, T, n, lam2, 0, 2) if m > 2 else 0.0
    a11 = _jjt(w, T, n, lam2, 1, 1) if m > 1 else 1.0
    a12 = _jjt(w, T, n, lam2, 1, 2) if m > 2 else 0.0
    a22 = _jjt(w, T, n, lam2, 2, 2) if m > 2 else 1.0
    # r = ẍ_d − K_d (ẋ − ẋ_d) − K_p (x − x_d) − J̇q̇, and u = J v with v = −k_n ė
    rr0 = rr1 = rr2 = 0.0
    u0 = u1 = u2 = 0.0
    for k in range(m):
        gk = k if k < n else n - 1
        xd = 0.0
        uk = 0.0
        for j in range(n):
            Jkj = w[T + T_J + k * n + j]
            xd += Jkj * w[W_DQ * n + j]
            uk -= Jkj * g[KN, j] * de[j]
        rk = (w[T + T_AD + k] - g[KD, gk] * (xd - w[T + T_VD + k])
              - g[KP, gk] * (w[T + T_X + k] - w[T + T_XD + k]) - w[T + T_JDQ + k])
        if k == 0:
            rr0, u0 = rk, uk
        elif k == 1:
            rr1, u1 = rk, uk
        else:
            rr2, u2 = rk, uk
    # a = Jᵀ (JJᵀ + λ²I)⁻¹ r + v − Jᵀ (JJᵀ + λ²I)⁻¹ J v, one solve for r − J v
    y0, y1, y2 = _solve_spd3(m, a00, a01, a02, a11, a12, a22, rr0 - u0, rr1 - u1, rr2 - u2)
    a = w[W_A * n:(W_A + 1) * n]
    for j in range(n):
        acc = -g[KN, j] * de[j]
        acc += w[T + T_J + j] * y0
        if m > 1:
            acc += w[T + T_J + n + j] * y1
        if m > 2:
            acc += w[T + T_J + 2 * n + j] * y2
        a[j] = acc
    for i in range(n):
        acc = hh[i]
        for j in range(n):
            acc += Mh[i, j] * a[j]
        out[i] = acc


LAW = ControlLaw("tsctc", "TS-CTC", PARAMS, (), torque, no_states,
                 "Luh, Walker and Paul (1980); Siciliano et al. (2009) Sec. 8.6.3; "
                 "damped least-squares inverse", work=WORK, inputs=INPUTS,
                 reads=("M", "h"))
