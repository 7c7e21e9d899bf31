"""The closed loop's stage logic, written once.

This module is the template of every compiled loop. :mod:`smcarm.engine.cache` turns it into
one module per model kind by replacing the block between the ``kernels`` markers with imports
of that kind's kernels (``M``, bias and, where it has one, forward dynamics) and ``jit`` with
Numba's on-disk-cached compiler, so that Numba compiles the functions below with the model's
kernels as compile-time constants. The robot itself is data (its parameter vector), so one
loop serves every robot of a kind (every URDF arm).

The law is data too: every function that calls a law kernel takes ``law`` last, the addresses
of the law's compiled ``torque`` and ``zdot`` and of this module's :func:`law_inputs`
(:mod:`smcarm.engine.firstclass` turns an address back into a callable), so one compile of a
model kind's loop serves every law, and a new law costs only its own kernels' compile. The
same text, executed with ``jit`` = identity and ``law`` holding the Python functions, is the
Python-path fallback for laws Numba cannot compile.

The pieces, each written once:

* :func:`control_torque` and :func:`control_states`: one control instant of a sampled
  controller: the law's torque at the measured state through the actuator, then the derivative
  of its states from the acceleration (the plant's or an estimate) and the anti-windup.
  :func:`loop` calls them at every control instant; :func:`controller_update` (the real-loop
  :class:`smcarm.Controller`) calls the same two functions;
* :func:`loop`: fixed-step explicit Runge–Kutta time stepping, continuous or sampled. What every
  stage does (the continuous law at the true state, the plant's equation) is spelled out in
  place; the law's kernels are the only calls per stage. A call with a dozen array arguments
  costs their reference counting unless the callee is compiled without it, which is why
  :func:`smcarm.engine.cache.law_addresses` compiles law kernels without reference counting
  (counting made the 2R loop 2x slower, measured).

The plant side (Eq. (1): ``M q̈ = τ − C q̇ − G − F(q̇) − τ_d``) takes the friction table and the
disturbance samples that :class:`smcarm.plant.terms.Plant` provides. It is the model's forward
dynamics ``fd_k`` (the articulated-body algorithm for trees, a closed-form solve for the 2R arm;
:func:`fd_lu`, ``M`` and an LU solve, for a model without one), except in continuous mode with
a nominal model that is exactly a multiple of the plant's: there the plant's ``M`` and bias are
computed anyway for the law, and an LU solve with them is cheaper than a second pass.
"""

import numpy as np

from smcarm.engine.deployment import (
    ACCEL,
    AW,
    actuate,
    difference_velocity,
    estimate,
    freeze_winding,
    measure,
)
from smcarm.engine.records import (
    ControlRecord,
    DeploymentRecord,
    ExogenousRecord,
    OutputRecord,
    PlantRecord,
)
from smcarm.laws.base import T_AD, T_J, T_JDQ, T_M, T_VD, T_X, T_XD
from smcarm.linalg import lu_solve, solve2
from smcarm.plant.terms import friction_kernel
from smcarm.robots.rbd import task_kinematics

# ---- kernels: replaced per model kind by smcarm.engine.cache -----------------------------
M_k = bias_k = fd_k = None


def jit(f):
    return f


def torque_at(f):  # compiled: smcarm.engine.firstclass (an address becomes the kernel)
    return f


zdot_at = inputs_at = torque_at


# ---- end of kernels --------------------------------------------------------------------------


@jit
def fd_lu(q, dq, u, p, out):
    """Forward dynamics ``M(q) q̈ = u − C q̇ − G`` by ``M``, the bias and an LU solve: the
    plant of a model kind that registers no forward-dynamics kernel (non-finite ``out`` where
    ``M`` is singular)."""
    n = q.shape[0]
    M = np.empty((n, n))
    r = np.empty(n)
    M_k(q, p, M)
    bias_k(q, dq, p, r)
    for i in range(n):
        r[i] = u[i] - r[i]
    if not lu_solve(M, r, out):
        for i in range(n):
            out[i] = np.nan


if globals().get("fd_k") is None:  # no forward-dynamics kernel bound in the kernels block
    fd_k = fd_lu


@jit
def law_inputs(qs, dqs, e, de, ddr, p_nom, inp, w, gz):
    """Write the law's declared extra inputs into its work buffer: ``q``, ``q̇``, the nominal
    gravity ``Ĝ(q)`` (the bias at zero velocity) and the nominal ``Ĉ(q, q̇)`` at offsets
    ``inp`` (``-1``: not wanted); ``gz`` is scratch of ``2n`` floats.

    ``Ĉ`` comes from the model's own bias kernel, so every model kind has it compiled: with
    ``c(v) = ĥ(q, v) − Ĝ(q)`` quadratic in ``v``, ``c(v) = Σ_jk Γ_ijk v_j v_k`` with the
    Christoffel symbols ``Γ_ijk`` (symmetric in ``j, k``), and the Christoffel form of ``Ĉ``
    has the columns ``Ĉ e_j = Σ_k Γ_ijk q̇_k = (c(q̇ + e_j) − c(q̇ − e_j)) / 4`` (polarization;
    ``Ĝ`` cancels in the difference). That is ``2n`` bias evaluations, stored by columns:
    ``Ĉ_ij`` at ``inp[3] + j n + i``. The task input (``inp[4]``) needs the errors ``e, ė``
    and the reference acceleration ``ddr`` too (:func:`task_inputs`)."""
    n = qs.shape[0]
    for i in range(n):
        if inp[0] >= 0:
            w[inp[0] + i] = qs[i]
        if inp[1] >= 0:
            w[inp[1] + i] = dqs[i]
    if inp[2] >= 0:
        for i in range(n):
            gz[i] = 0.0
        bias_k(qs, gz[:n], p_nom, gz[n:])
        for i in range(n):
            w[inp[2] + i] = gz[n + i]
    if inp[3] >= 0:
        for j in range(n):
            col = w[inp[3] + j * n:inp[3] + (j + 1) * n]
            for i in range(n):
                gz[i] = dqs[i]
            gz[j] += 1.0
            bias_k(qs, gz[:n], p_nom, col)
            gz[j] -= 2.0
            bias_k(qs, gz[:n], p_nom, gz[n:])
            for i in range(n):
                col[i] = 0.25 * (col[i] - gz[n + i])
    if inp[4] >= 0:
        task_inputs(qs, dqs, e, de, ddr, p_nom, inp[4], w, gz)


@jit
def task_inputs(qs, dqs, e, de, ddr, p_nom, T, w, gz):
    """The law input ``"task"`` (:mod:`smcarm.laws.base`) at ``w[T:]``: the end effector's
    ``x``, ``J`` and ``J̇q̇`` at ``(q, q̇)``, and the task reference at the joint reference
    ``q_ref = q − e``, ``q̇_ref = q̇ − ė`` (``x_d``, ``ẋ_d = J q̇_ref``, ``ẍ_d = J q̈_ref +
    J̇ q̇_ref``). The kinematic tree rides at the end of ``p_nom`` with its length last
    (:func:`smcarm.engine.prepare.law_parameters`); the model kernels do not read past their
    own entries."""
    n = qs.shape[0]
    L = int(p_nom[p_nom.shape[0] - 1])
    kin = p_nom[p_nom.shape[0] - 1 - L:p_nom.shape[0] - 1]
    m = int(kin[1])
    for i in range(n):
        gz[i] = qs[i] - e[i]
        gz[n + i] = dqs[i] - de[i]
    J = w[T + T_J:T + T_J + 3 * n]
    S = w[T + T_J + 3 * n:T + T_J + 33 * n]
    task_kinematics(gz[:n], gz[n:], kin, w[T + T_XD:T + T_XD + 3], J, w[T + T_AD:T + T_AD + 3],
                    S)
    for r in range(m):
        vd = 0.0
        ad = 0.0
        for j in range(n):
            vd += J[r * n + j] * gz[n + j]
            ad += J[r * n + j] * ddr[j]
        w[T + T_VD + r] = vd
        w[T + T_AD + r] += ad
    task_kinematics(qs, dqs, kin, w[T + T_X:T + T_X + 3], J, w[T + T_JDQ:T + T_JDQ + 3], S)
    w[T + T_M] = m


@jit
def control_torque(first, t, qm, dqm, e, de, ddr, zs, p_nom, gains, w, dep_i, dep_f, Mh, hh,
                   cmd, pend, tau, lim, inp, gz, law):
    """A sampled controller's torque: its nominal model at the measured state ``qm, q̇m``, the
    law's command ``cmd``, and the actuator (delay, saturation, rate limit) into ``tau``."""
    torque_k = torque_at(law[0])
    M_k(qm, p_nom, Mh)
    bias_k(qm, dqm, p_nom, hh)
    if inp[0] >= 0 or inp[1] >= 0 or inp[2] >= 0 or inp[3] >= 0 or inp[4] >= 0:
        inputs_at(law[2])(qm, dqm, e, de, ddr, p_nom, inp, w, gz)
    torque_k(t, e, de, ddr, zs, Mh, hh, gains, w, cmd)
    actuate(cmd, pend, tau, lim, first, dep_i, dep_f)


@jit
def control_states(first, P, t, e, de, ddr, dqm, qdd, zs, Mh, hh, gains, w, dep_i, dep_f, cmd,
                   lim, est, qdd_est, trial, zt, dz, law):
    """The derivative ``dz`` of a sampled controller's states over the coming period ``P``.

    The acceleration is the given ``qdd`` (``acceleration = "plant"``) or the estimate from the
    measured velocity; the anti-windup zeroes the derivative of joints whose trial update would
    wind the command further past what the actuator delivers.
    """
    torque_k = torque_at(law[0])
    zdot_k = zdot_at(law[1])
    nz = zs.shape[0]
    if dep_i[ACCEL] > 0:
        estimate(dqm, est, first, P, dep_i, dep_f, qdd_est)
    else:
        for i in range(qdd.shape[0]):
            qdd_est[i] = qdd[i]
    zdot_k(t, e, de, ddr, qdd_est, zs, gains, w, dz)
    if dep_i[AW] > 0:
        for m in range(nz):
            zt[m] = zs[m] + P * dz[m]
        torque_k(t, e, de, ddr, zt, Mh, hh, gains, w, trial)
        freeze_winding(cmd, lim, trial, dz, nz)


@jit
def loop(plant, ctrl, exo, dep, rec, law):
    """Fixed-step closed loop; fills the records ``rec`` and returns the index of the first
    non-finite or out-of-bound step (``-1`` when the run completed).

    The arguments are five records (tuples; :mod:`smcarm.engine.prepare` names their fields):

    * ``plant`` = ``(q0, dq0, h, nsteps, A, b, c, E, p_true, fric, qmax, dqmax)``: initial
      state, step, number of steps, Runge–Kutta tableau and its error weights ``E`` (below),
      plant parameters and friction coefficients, divergence bounds;
    * ``ctrl`` = ``(z0, p_nom, nom_scale, gains, wsize, inp, hold, tau_limit)``: the law's
      initial states, nominal parameters (``nom_scale > 0``: exactly that multiple of the
      plant's), packed gains, work size, input offsets, steps per control period, torque clip;
    * ``exo`` = ``(ref, dist)``: the reference and the disturbance at every stage;
    * ``dep`` = ``(dep_i, dep_f, noise)``: the packed deployment and the sensor noise;
    * ``rec`` = ``(T_q, T_dq, T_z, T_tau, T_qdd, T_fric, T_dist, T_err)``: the outputs, one row
      per sample (``T_err`` (N+1,): the per-step error estimate, below).

    ``T_fric`` and ``T_dist`` record the friction ``F(q̇)`` and the disturbance ``τ_d`` that
    entered the plant's equation at each sample (stage 0), so that tests can hold them to the
    plant objects' own values.

    ``hold = 0``: continuous controller, evaluated in every stage, its states in the ODE state
    ``x = [q, q̇, z]``. ``hold = m``: sampled controller every ``m`` steps (zero-order hold); the
    sensors (:func:`smcarm.engine.deployment.measure`, noise sample ``k // hold``) give what it
    sees, and
    its states advance by one Euler step of the period. ``tau_limit`` (per joint, ``inf`` =
    none) saturates the continuous controller's torque.

    ``E`` asks for the local error estimate (empty: none): the ``S + 1`` weights ``b − b̂`` of
    an embedded pair. ``T_err[k]`` (k ≥ 1) is then ``max_i |h Σ_j E_j K_ji|`` over the joint
    positions: the estimated local error [rad] of step ``k−1 → k``, its last stage being the
    first stage of step ``k`` (FSAL). That stage's position part is the velocity, continuous
    across a sample instant, so a sampled controller's torque update is not counted as error.
    """
    q0, dq0, h, nsteps, A, b, c, E, p_true, fric, qmax, dqmax = plant
    z0, p_nom, nom_scale, gains, wsize, inp, hold, tau_limit = ctrl
    ref, dist = exo
    dep_i, dep_f, noise = dep
    T_q, T_dq, T_z, T_tau, T_qdd, T_fric, T_dist, T_err = rec
    torque_k = torque_at(law[0])
    zdot_k = zdot_at(law[1])
    n = q0.shape[0]
    nz = z0.shape[0]
    S = b.shape[0]
    nx = 2 * n + nz
    P = hold * h
    # element loops, not slice assignments: a slice assignment compiles Numba's broadcast
    # check with its error-message formatting, 2.6 s of a first compile (measured)
    x = np.empty(nx)
    for i in range(n):
        x[i] = q0[i]
        x[n + i] = dq0[i]
    for m in range(nz):
        x[2 * n + m] = z0[m]
    K = np.zeros((S, nx))
    qs = np.empty(n)
    dqs = np.empty(n)
    zs = np.empty(nz)
    e = np.empty(n)
    de = np.empty(n)
    ddr = np.empty(n)
    Mh = np.empty((n, n))
    Mt = np.empty((n, n))
    hh = np.empty(n)
    ht = np.empty(n)
    fr = np.empty(n)
    rhs = np.empty(n)
    tau = np.zeros(n)
    qdd = np.zeros(n)
    w = np.empty(wsize)  # the law's declared scratch; NaN: no memo hit yet
    for m in range(wsize):
        w[m] = np.nan
    dz = np.zeros(nz)
    qm = np.empty(n)
    dqm = np.empty(n)
    cmd = np.zeros(n)
    pend = np.zeros(n)
    lim = np.zeros(n)
    trial = np.zeros(n)
    zt = np.empty(nz)
    est = np.zeros((4, n))
    vel = np.zeros((2, n))  # velocity = "difference": previous measured position, filter
    qdd_est = np.zeros(n)
    clip = False
    for i in range(n):
        clip = clip or tau_limit[i] < np.inf
    gz = np.zeros(2 * n)
    extra = inp[0] >= 0 or inp[1] >= 0 or inp[2] >= 0 or inp[3] >= 0 or inp[4] >= 0
    # continuous mode with M̂ = s M exactly: the law's nominal terms are the plant's, scaled
    scaled = hold == 0 and nom_scale > 0.0
    # local error estimate (E non-empty): the step's own stages' part, finished by the FSAL
    # stage, the first of the next step
    est_on = E.shape[0] > 0
    esum = np.zeros(n)
    for k in range(nsteps + 1):
        last = k == nsteps
        sample = hold > 0 and k % hold == 0
        for j in range(1 if last else S):
            for m in range(nx):
                acc = x[m]
                for l in range(j):
                    acc += h * A[j, l] * K[l, m]
                if m < n:
                    qs[m] = acc
                elif m < 2 * n:
                    dqs[m - n] = acc
                else:
                    zs[m - 2 * n] = acc
            t = (k + c[j]) * h
            if scaled:  # the plant's M and bias serve the law (x nom_scale) and the plant
                M_k(qs, p_true, Mt)
                bias_k(qs, dqs, p_true, ht)
            if hold == 0:
                for i in range(n):
                    e[i] = qs[i] - ref[k, j, 0, i]
                    de[i] = dqs[i] - ref[k, j, 1, i]
                    ddr[i] = ref[k, j, 2, i]
                # the law at the true state with its nominal model; nom_scale > 0: the nominal
                # model is exactly nom_scale x the plant's, whose Mt, ht are known here
                if scaled:
                    for i in range(n):
                        hh[i] = nom_scale * ht[i]
                        for l in range(n):
                            Mh[i, l] = nom_scale * Mt[i, l]
                else:
                    M_k(qs, p_nom, Mh)
                    bias_k(qs, dqs, p_nom, hh)
                if extra:
                    inputs_at(law[2])(qs, dqs, e, de, ddr, p_nom, inp, w, gz)
                torque_k(t, e, de, ddr, zs, Mh, hh, gains, w, tau)
                if clip:  # [simulation] saturate; comparisons, not min/max: NaN stays NaN
                    for i in range(n):
                        if tau[i] > tau_limit[i]:
                            tau[i] = tau_limit[i]
                        elif tau[i] < -tau_limit[i]:
                            tau[i] = -tau_limit[i]
            elif j == 0 and sample:
                # what a real controller sees: the measured state, its own model there
                measure(qs, dqs, noise, k // hold, dep_f, qm, dqm)
                difference_velocity(qm, dqm, vel, k == 0, P, dep_i, dep_f)
                for i in range(n):
                    e[i] = qm[i] - ref[k, j, 0, i]
                    de[i] = dqm[i] - ref[k, j, 1, i]
                    ddr[i] = ref[k, j, 2, i]
                control_torque(k == 0, t, qm, dqm, e, de, ddr, zs, p_nom, gains, w, dep_i,
                               dep_f, Mh, hh, cmd, pend, tau, lim, inp, gz, law)
            # plant, Eq. (1): M q̈ = τ − C q̇ − G − F(q̇) − τ_d
            friction_kernel(dqs, fric, fr)
            if scaled:  # with the plant's M at hand (Mt is overwritten)
                for i in range(n):
                    rhs[i] = tau[i] - ht[i] - fr[i] - dist[k, j, i]
                if n == 2:  # lu_solve's operations unrolled (no call per stage): same bits
                    if not solve2(Mt, rhs, qdd):
                        return k
                elif not lu_solve(Mt, rhs, qdd):
                    return k
            else:       # forward dynamics of τ − F(q̇) − τ_d, O(n) for trees
                for i in range(n):
                    rhs[i] = tau[i] - fr[i] - dist[k, j, i]
                fd_k(qs, dqs, rhs, p_true, qdd)
            for i in range(n):
                K[j, i] = dqs[i]
                K[j, n + i] = qdd[i]
            if est_on and j == 0 and k > 0:
                worst = 0.0
                for i in range(n):
                    d = abs(h * (esum[i] + E[S] * K[0, i]))
                    if not d <= worst:  # NaN wins: a NaN estimate is not hidden
                        worst = d
                T_err[k] = worst
            if hold == 0:
                if nz > 0:  # a call per stage less for a law without states
                    zdot_k(t, e, de, ddr, qdd, zs, gains, w, dz)
                for m in range(nz):
                    K[j, 2 * n + m] = dz[m]
            else:
                for m in range(nz):
                    K[j, 2 * n + m] = 0.0
            if j == 0:
                for i in range(n):
                    T_q[k, i] = qs[i]
                    T_dq[k, i] = dqs[i]
                    T_tau[k, i] = tau[i]
                    T_qdd[k, i] = qdd[i]
                    T_fric[k, i] = fr[i]
                    T_dist[k, i] = dist[k, 0, i]
                for m in range(nz):
                    T_z[k, m] = zs[m]
                if sample and nz > 0:
                    control_states(k == 0, P, t, e, de, ddr, dqm, qdd, zs, Mh, hh, gains, w,
                                   dep_i, dep_f, cmd, lim, est, qdd_est, trial, zt, dz, law)
        if last:
            break
        if est_on:
            for i in range(n):
                acc = 0.0
                for j in range(S):
                    acc += E[j] * K[j, i]
                esum[i] = acc
        bad = False
        for m in range(nx):
            acc = 0.0
            for j in range(S):
                acc += b[j] * K[j, m]
            x[m] += h * acc
            if sample and m >= 2 * n:
                x[m] += P * dz[m - 2 * n]
            if not np.isfinite(x[m]):
                bad = True
            elif m < n and abs(x[m]) > qmax:
                bad = True
            elif n <= m < 2 * n and abs(x[m]) > dqmax:
                bad = True
        if bad:
            return k + 1
    return -1


def controller_buffer_size(n, nz, nw):
    """Floats in the one buffer that holds a real-loop controller's state and work arrays."""
    return 3 * nz + nw + 15 * n + n * n


@jit
def controller_views(buf, n, nz, nw):
    """The arrays :func:`controller_update` works on, as views of one buffer (one argument to
    pass from Python instead of fifteen: each array argument costs a conversion per call)."""
    zs = buf[0:nz]
    w = buf[nz:nz + nw]
    o = nz + nw
    est = buf[o:o + 4 * n].reshape((4, n))
    o += 4 * n
    pend = buf[o:o + n]
    tau = buf[o + n:o + 2 * n]
    e = buf[o + 2 * n:o + 3 * n]
    de = buf[o + 3 * n:o + 4 * n]
    hh = buf[o + 4 * n:o + 5 * n]
    cmd = buf[o + 5 * n:o + 6 * n]
    lim = buf[o + 6 * n:o + 7 * n]
    qdd_est = buf[o + 7 * n:o + 8 * n]
    trial = buf[o + 8 * n:o + 9 * n]
    o += 9 * n
    Mh = buf[o:o + n * n].reshape((n, n))
    o += n * n
    zt = buf[o:o + nz]
    dz = buf[o + nz:o + 2 * nz]
    gz = buf[o + 2 * nz:o + 2 * nz + 2 * n]
    return zs, w, est, pend, tau, e, de, hh, cmd, lim, qdd_est, Mh, zt, dz, trial, gz


@jit
def controller_update(first, t, qm, dqm, q_ref, dq_ref, qdd_ref, qdd, p_nom, gains, dep_i,
                      dep_f, P, buf, nz, nw, inp, law):
    """One period of the real-loop controller: :func:`control_torque`, then
    :func:`control_states` and the Euler step of the states, in the sampled loop's order.
    The torque to apply is left in ``tau`` (see :func:`controller_views`).

    Returns 0, or, before anything is written, the 1-based position among ``qm, dqm, q_ref,
    dq_ref, qdd_ref, qdd`` of the first one holding a non-finite value (checked here, not in
    Python, because a NumPy reduction per array would cost more than the whole update)."""
    n = qm.shape[0]
    for i in range(n):
        if not np.isfinite(qm[i]):
            return 1
    for i in range(n):
        if not np.isfinite(dqm[i]):
            return 2
    for i in range(n):
        if not np.isfinite(q_ref[i]):
            return 3
    for i in range(n):
        if not np.isfinite(dq_ref[i]):
            return 4
    for i in range(n):
        if not np.isfinite(qdd_ref[i]):
            return 5
    for i in range(n):
        if not np.isfinite(qdd[i]):
            return 6
    zs, w, est, pend, tau, e, de, hh, cmd, lim, qdd_est, Mh, zt, dz, trial, gz = \
        controller_views(buf, n, nz, nw)
    for i in range(n):
        e[i] = qm[i] - q_ref[i]
        de[i] = dqm[i] - dq_ref[i]
    control_torque(first, t, qm, dqm, e, de, qdd_ref, zs, p_nom, gains, w, dep_i, dep_f, Mh,
                   hh, cmd, pend, tau, lim, inp, gz, law)
    if nz > 0:
        control_states(first, P, t, e, de, qdd_ref, dqm, qdd, zs, Mh, hh, gains, w, dep_i,
                       dep_f, cmd, lim, est, qdd_est, trial, zt, dz, law)
        for m in range(nz):
            zs[m] += P * dz[m]
    return 0


@jit
def loop_batch(plant, ctrl, exo, dep, draws, out, status, law):
    """:func:`loop` over a batch of ``B`` draws of one (model kind, law) pair, in one call.

    ``plant``, ``ctrl``, ``exo`` and ``dep`` are one draw's records (the fields every draw
    shares are read from them: step, tableau, bounds, work size, inputs, hold, reference,
    packed deployment flags). ``draws`` = ``(q0, dq0, z0, p_true, fric, p_nom, nom_scale,
    gains, tau_limit, dist, dep_f, noise)`` stacks what may differ per draw along a first axis
    of length ``B``; ``out`` = ``(q, dq, z, tau, qdd, fric, dist, err)`` are the records
    stacked the same way (NaN-filled by the caller); ``status[r]`` receives :func:`loop`'s
    return value for draw ``r``. Each draw runs :func:`loop` itself, with records of the same
    types as a single run's (named tuples, same array layouts), so its numbers are a single
    run's, bit for bit.
    """
    q0, dq0, h, nsteps, A, b, c, E, p_true, fric, qmax, dqmax = plant
    z0, p_nom, nom_scale, gains, wsize, inp, hold, tau_limit = ctrl
    ref, dist = exo
    dep_i, dep_f, noise = dep
    Q0, DQ0, Z0, P_TRUE, FRIC, P_NOM, NOM_SCALE, GAINS, TAU_LIMIT, DIST, DEP_F, NOISE = draws
    O_q, O_dq, O_z, O_tau, O_qdd, O_fric, O_dist, O_err = out
    for r in range(Q0.shape[0]):
        status[r] = loop(
            PlantRecord(Q0[r], DQ0[r], h, nsteps, A, b, c, E, P_TRUE[r], FRIC[r], qmax, dqmax),
            ControlRecord(Z0[r], P_NOM[r], NOM_SCALE[r], GAINS[r], wsize, inp, hold,
                          TAU_LIMIT[r]),
            ExogenousRecord(ref, DIST[r]),
            DeploymentRecord(dep_i, DEP_F[r], NOISE[r]),
            OutputRecord(O_q[r], O_dq[r], O_z[r], O_tau[r], O_qdd[r], O_fric[r], O_dist[r],
                         O_err[r]), law)
