"""Desired trajectories: task-space paths turned into joint references, and joint-space ones.

Every reference answers ``sample(t) -> (q_ref, dq_ref, ddq_ref)`` for an array of times (rows =
times). A task-space reference also answers ``task(t)`` with the desired end-effector position,
which the metrics compare against the forward kinematics of the measured joints.

The real-loop :class:`smcarm.Controller` samples one time per period. For that, the joint-space
references (:class:`JointSine`, :class:`Quintic`, :class:`LimitChecked`) and the planar circle of
the closed-form 2R arm (:class:`TaskSpaceReference`) also answer ``sample_into(t, out)``: the
same values as ``sample([t])``, written into a preallocated flat buffer of ``3 n`` floats
(``q``, then ``q̇``, then ``q̈``: a 1-D float64 array, or a memoryview of one, which is faster to
write item by item) in plain Python arithmetic on floats, so that nothing is allocated per call
(a NumPy expression per quantity, or a compiled call wrapping its arguments, would be).

The paper's path is the circle of Eq. (50), ``X_d = 0.3 + 0.05 cos t``, ``Y_d = 0.15 + 0.05 sin t``.
Joint references come from inverse kinematics (``q_ref``), then ``q̇_ref = J⁻¹ ẋ_d`` and
``q̈_ref = J⁻¹ (ẍ_d − J̇ q̇_ref)``.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass

import numpy as np

from smcarm._jit import cached_kernel
from smcarm.errors import ScenarioError
from smcarm.linalg import lu_solve as _lu_solve
from smcarm.robots.base import RobotModel
from smcarm.robots.ik import MIN_JACOBIAN_RATIO, solve_path


@dataclass(frozen=True)
class Circle:
    """A circle in the plane: ``x = c + r [cos(ω t + φ), sin(ω t + φ)]``.

    Parameters
    ----------
    center : ndarray, shape (2,)
        Centre [m].
    radius : float
        Radius [m].
    omega : float
        Angular rate [rad/s].
    phase : float
        Angle at ``t = 0`` [rad].
    """

    center: np.ndarray
    radius: float
    omega: float = 1.0
    phase: float = 0.0

    def _angle(self, t):
        return self.omega * np.asarray(t, dtype=float) + self.phase

    def position(self, t):
        a = self._angle(t)
        return self.center + self.radius * np.stack([np.cos(a), np.sin(a)], -1)

    def velocity(self, t):
        a = self._angle(t)
        return self.radius * self.omega * np.stack([-np.sin(a), np.cos(a)], -1)

    def acceleration(self, t):
        a = self._angle(t)
        return -self.radius * self.omega ** 2 * np.stack([np.cos(a), np.sin(a)], -1)


@dataclass(frozen=True)
class TaskSpaceReference:
    """End-effector path tracked through the model's inverse kinematics.

    Parameters
    ----------
    model : RobotModel
        Kinematics used for the inverse problem (the true arm's geometry).
    path : Circle
        Desired end-effector path.
    branch : str
        IK branch (``"down"`` or ``"up"`` elbow for the planar arm).
    """

    model: RobotModel
    path: Circle
    branch: str = "down"

    def __post_init__(self):
        from smcarm.robots.planar2r import ik as planar_ik

        fast = None  # the closed form of sample_into: the paper's arm on a circle
        if (self.model.ik is planar_ik and type(self.path) is Circle
                and self.branch in ("down", "up")):
            c, p = np.asarray(self.path.center, dtype=float), self.model.params
            r, om, l1, l2 = (float(v) for v in (self.path.radius, self.path.omega, p[0], p[1]))
            try:
                fast = (float(c[0]), float(c[1]), r, om, float(self.path.phase), l1, l2,
                        1.0 if self.branch == "down" else -1.0, l1 * l1, l2 * l2,
                        2.0 * l1 * l2, r * om, -r * om ** 2)
            except OverflowError:  # absurd omega or radius: the loader's check reports it
                fast = None
        object.__setattr__(self, "_fast", fast)

    def task(self, t: np.ndarray) -> np.ndarray:
        """Desired end-effector position at times ``t``, shape ``(len(t), 2)``."""
        return self.path.position(t)

    def sample_into(self, t: float, out) -> None:
        """``sample([t])`` written into the flat buffer ``out`` (``q``, ``q̇``, ``q̈``: 6 floats);
        allocation-free for the closed-form 2R arm on a :class:`Circle` (the same operations
        as :meth:`sample`, on floats), a copy of :meth:`sample` otherwise.

        Raises
        ------
        ScenarioError
            As :meth:`sample`: the point is out of reach, or the Jacobian is singular.
        """
        if self._fast is None:
            _copy_sample(self, t, out)
            return
        cx, cy, r, om, ph, l1, l2, sg, l1s, l2s, den, rw, rw2 = self._fast
        # products instead of ** (a pow() call each): the same roundings as NumPy's squares
        a = om * t + ph
        ca, sa = math.cos(a), math.sin(a)
        x, y = cx + r * ca, cy + r * sa
        dx, dy, ddx, ddy = rw * -sa, rw * ca, rw2 * ca, rw2 * sa
        c2 = (x * x + y * y - l1s - l2s) / den
        if abs(c2) > 1.0:
            self.sample(np.array([t]))  # raises sample's message
        s2 = sg * math.sqrt(max(1.0 - c2 * c2, 0.0))
        q2 = math.atan2(s2, c2)
        q1 = math.atan2(y, x) - math.atan2(l2 * s2, l1 + l2 * c2)
        s1, c1 = math.sin(q1), math.cos(q1)
        s12, c12 = math.sin(q1 + q2), math.cos(q1 + q2)
        # J = [[a, b], [c, d]], eliminated once with partial pivoting as _solve_batched does,
        # for both right-hand sides
        a, b, c, d = -l1 * s1 - l2 * s12, -l2 * s12, l1 * c1 + l2 * c12, l2 * c12
        norms = 1.0 * math.sqrt(a * a + c * c) * math.sqrt(b * b + d * d)
        swap = abs(c) > abs(a)
        if swap:
            a, b, c, d = c, d, a, b
            dx, dy = dy, dx
        f = c / a if a != 0.0 and math.isfinite(a) else math.nan
        if f != 0.0:
            d -= f * b
            dy -= f * dx
        if not (math.isfinite(f) and d != 0.0 and math.isfinite(d)
                and abs(a) * abs(d) >= MIN_JACOBIAN_RATIO * norms):
            self.sample(np.array([t]))  # raises sample's message (singular Jacobian)
        dq2 = dy / d
        dq1 = (dx - b * dq2) / a
        w1, w12 = dq1, dq1 + dq2
        bx = ddx - ((-l1 * c1 * w1 - l2 * c12 * w12) * dq1 + (-l2 * c12 * w12) * dq2)
        by = ddy - ((-l1 * s1 * w1 - l2 * s12 * w12) * dq1 + (-l2 * s12 * w12) * dq2)
        if swap:
            bx, by = by, bx
        if f != 0.0:
            by -= f * bx
        ddq2 = by / d
        ddq1 = (bx - b * ddq2) / a
        out[0] = q1
        out[1] = q2
        out[2] = dq1
        out[3] = dq2
        out[4] = ddq1
        out[5] = ddq2

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Joint reference ``(q, q̇, q̈)`` at times ``t``.

        Raises
        ------
        ScenarioError
            A point out of reach, or a (near-)singular Jacobian, naming the time.
        """
        t = np.atleast_1d(np.asarray(t, dtype=float))
        p = self.model.params
        x, dx, ddx = self.path.position(t), self.path.velocity(t), self.path.acceleration(t)
        try:
            q = self.model.ik(x, p, self.branch)
        except ScenarioError as err:
            bad = _first_unreachable(self.model, x)
            raise ScenarioError(f"{err.message} at t = {t[bad]:.4g} s", err.source,
                                err.field) from None
        J = self.model.jacobian(q, p)
        dq, k = solve_batched(J, dx, MIN_JACOBIAN_RATIO)
        if k >= 0:
            raise ScenarioError(
                f"the Jacobian is singular on the path at t = {t[k]:.4g} s (|det J| / product "
                f"of column norms < {MIN_JACOBIAN_RATIO:g}); move the path away from the "
                f"workspace boundary", field="reference")
        Jd = self.model.jacobian_dot(q, dq, p)
        ddq, _ = solve_batched(J, ddx - np.einsum("...ij,...j->...i", Jd, dq), 0.0)
        return q, dq, ddq


def solve_batched(J: np.ndarray, rhs: np.ndarray, min_ratio: float) -> tuple[np.ndarray, int]:
    """Solve ``J[k] x[k] = rhs[k]`` for a stack of small square matrices.

    Returns the solutions and the index of the first matrix whose Hadamard ratio
    ``|det J| / Π_j ‖J_:,j‖`` is below ``min_ratio`` (``-1`` if none).
    """
    J = np.ascontiguousarray(J, dtype=float)
    rhs = np.ascontiguousarray(rhs, dtype=float)
    out = np.empty_like(rhs)
    k = _solve_batched(J.reshape(-1, J.shape[-2], J.shape[-1]), rhs.reshape(-1, rhs.shape[-1]),
                       min_ratio, out.reshape(-1, rhs.shape[-1]))
    return out, int(k)


@cached_kernel
def _solve_batched(J, rhs, min_ratio, out):
    n = J.shape[1]
    A = np.empty((n, n))
    bb = np.empty(n)
    first_bad = -1
    for k in range(J.shape[0]):
        norms = 1.0
        for c in range(n):
            acc = 0.0
            for r in range(n):
                A[r, c] = J[k, r, c]
                acc += J[k, r, c] ** 2
            norms *= np.sqrt(acc)
        for r in range(n):
            bb[r] = rhs[k, r]
        ok = _lu_solve(A, bb, out[k])
        det = 1.0
        for r in range(n):
            det *= abs(A[r, r])
        if first_bad < 0 and (not ok or not det >= min_ratio * norms):
            first_bad = k
    return first_bad


def _copy_sample(reference, t: float, out) -> None:
    """``reference.sample([t])`` copied into the flat buffer ``out`` (allocates: the
    fallback)."""
    q, dq, ddq = reference.sample(np.array([t]))
    n = q.shape[1]
    for k, a in enumerate((q, dq, ddq)):
        for i in range(n):
            out[k * n + i] = float(a[0, i])


def _first_unreachable(model: RobotModel, x: np.ndarray) -> int:
    for k in range(len(x)):
        try:
            model.ik(x[k:k + 1], model.params, "down")
        except ScenarioError:
            return k
    return 0


# ---- n-joint references ---------------------------------------------------------------------

def _times(t) -> np.ndarray:
    return np.atleast_1d(np.asarray(t, dtype=float))


@dataclass(frozen=True)
class JointSine:
    """Joint-space sinusoids: ``q_i(t) = offset_i + Σ_k A_ki sin(ω_ki t + φ_ki)``.

    Parameters
    ----------
    offset : ndarray, shape (n,)
        Mean position [rad].
    amplitude, frequency, phase : ndarray, shape (K, n)
        Amplitudes [rad], angular frequencies [rad/s] and phases [rad] of ``K`` terms.
    """

    offset: np.ndarray
    amplitude: np.ndarray
    frequency: np.ndarray
    phase: np.ndarray

    def __post_init__(self):
        off = np.asarray(self.offset, dtype=float)
        A, W, F = (np.broadcast_to(np.asarray(x, dtype=float), np.shape(self.amplitude))
                   for x in (self.amplitude, self.frequency, self.phase))
        # per joint: its offset and its terms (A, ω, φ, A ω, A ω²) as floats, for sample_into
        rows = tuple((float(off[i]), tuple(
            (float(A[k, i]), float(W[k, i]), float(F[k, i]), float(A[k, i] * W[k, i]),
             float(A[k, i] * W[k, i] ** 2)) for k in range(A.shape[0])))
            for i in range(A.shape[1]))
        object.__setattr__(self, "_rows", rows)

    def sample_into(self, t: float, out) -> None:
        """``sample([t])`` written into the flat buffer ``out`` (``q``, ``q̇``, ``q̈``: ``3 n``
        floats), allocation-free (the same operations as :meth:`sample`, on floats)."""
        n = len(self._rows)
        for i, (off, terms) in enumerate(self._rows):
            q = dq = ddq = 0.0
            for k, (a, w, f, aw, aw2) in enumerate(terms):
                arg = t * w + f
                s, c = math.sin(arg), math.cos(arg)
                if k == 0:
                    q, dq, ddq = a * s, aw * c, aw2 * s
                else:
                    q += a * s
                    dq += aw * c
                    ddq += aw2 * s
            out[i] = off + q
            out[n + i] = dq
            out[2 * n + i] = -ddq

    def sample(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(q, q̇, q̈)`` at times ``t`` (rows = times), exact derivatives."""
        t = _times(t)
        arg = t[:, None, None] * self.frequency + self.phase
        s, c = np.sin(arg), np.cos(arg)
        q = self.offset + (self.amplitude * s).sum(1)
        dq = (self.amplitude * self.frequency * c).sum(1)
        ddq = -(self.amplitude * self.frequency ** 2 * s).sum(1)
        return q, dq, ddq


def _quintic_basis(s):
    """The quintic Hermite basis in ``s`` (zero end accelerations) and its first and second
    derivatives: position and slope weights ``h00, h01, h10, h11``, then ``d00, d10, d11`` and
    ``a00, a10, a11`` (``d01 = -d00``, ``a01 = -a00``). Works on floats (one time, no
    allocation) and on arrays alike."""
    return (1 - 10 * s**3 + 15 * s**4 - 6 * s**5, 10 * s**3 - 15 * s**4 + 6 * s**5,
            s - 6 * s**3 + 8 * s**4 - 3 * s**5, -4 * s**3 + 7 * s**4 - 3 * s**5,
            -30 * s**2 + 60 * s**3 - 30 * s**4, 1 - 18 * s**2 + 32 * s**3 - 15 * s**4,
            -12 * s**2 + 28 * s**3 - 15 * s**4, -60 * s + 180 * s**2 - 120 * s**3,
            -36 * s + 96 * s**2 - 60 * s**3, -24 * s + 84 * s**2 - 60 * s**3)


@dataclass(frozen=True)
class Quintic:
    """Point-to-point joint motion through via points, one quintic polynomial per segment.

    The arm is at ``points[0]`` until ``times[0]``, reaches ``points[k]`` at ``times[k]`` and
    stays at the last point afterwards. Each segment matches position, velocity and acceleration
    at its ends, so ``q``, ``q̇`` and ``q̈`` are continuous. Velocities at via points are the mean
    of the two adjacent segments' average slopes (zero where those slopes change sign, so that a
    via point that is an extremum is not overshot); accelerations at via points are zero; the
    motion starts and ends at rest.

    Parameters
    ----------
    times : ndarray, shape (P,)
        Strictly increasing times [s].
    points : ndarray, shape (P, n)
        Joint positions [rad].
    """

    times: np.ndarray
    points: np.ndarray

    def __post_init__(self):
        T, P = np.asarray(self.times, float), np.asarray(self.points, float)
        if T.ndim != 1 or len(T) < 2 or P.shape[0] != len(T) or not np.all(np.diff(T) > 0):
            raise ScenarioError("expected at least two strictly increasing times and one "
                                "point per time", field="reference.times")
        slope = np.diff(P, axis=0) / np.diff(T)[:, None]
        v = np.zeros_like(P)
        mid = 0.5 * (slope[:-1] + slope[1:])
        mid[np.sign(slope[:-1]) != np.sign(slope[1:])] = 0.0
        v[1:-1] = mid
        object.__setattr__(self, "_v", v)
        object.__setattr__(self, "_floats", (T.tolist(), P.tolist(), v.tolist()))

    def sample_into(self, t: float, out) -> None:
        """``sample([t])`` written into the flat buffer ``out`` (``q``, ``q̇``, ``q̈``: ``3 n``
        floats), allocation-free (the same operations as :meth:`sample`, on floats)."""
        T, P, V = self._floats
        seg = min(max(bisect_right(T, t) - 1, 0), len(T) - 2)
        T0, T1 = T[seg], T[seg + 1]
        D = T1 - T0
        s = min(max((t - T0) / (T1 - T0), 0.0), 1.0)
        h00, h01, h10, h11, d00, d10, d11, a00, a10, a11 = _quintic_basis(s)
        outside = t < T[0] or t > T[-1]
        p0, p1, w0, w1 = P[seg], P[seg + 1], V[seg], V[seg + 1]
        n = len(p0)
        for i in range(n):
            q0, q1, v0, v1 = p0[i], p1[i], w0[i] * D, w1[i] * D
            out[i] = h00 * q0 + h01 * q1 + h10 * v0 + h11 * v1
            if outside:
                out[n + i] = out[2 * n + i] = 0.0
            else:
                out[n + i] = (d00 * q0 - d00 * q1 + d10 * v0 + d11 * v1) / D
                out[2 * n + i] = (a00 * q0 - a00 * q1 + a10 * v0 + a11 * v1) / D**2

    def sample(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(q, q̇, q̈)`` at times ``t`` (rows = times)."""
        t = _times(t)
        T, P, V = np.asarray(self.times, float), np.asarray(self.points, float), self._v
        seg = np.clip(np.searchsorted(T, t, side="right") - 1, 0, len(T) - 2)
        T0, T1 = T[seg], T[seg + 1]
        D = (T1 - T0)[:, None]
        s = np.clip((t - T0) / (T1 - T0), 0.0, 1.0)[:, None]
        q0, q1, v0, v1 = P[seg], P[seg + 1], V[seg] * D, V[seg + 1] * D
        h00, h01, h10, h11, d00, d10, d11, a00, a10, a11 = _quintic_basis(s)
        q = h00 * q0 + h01 * q1 + h10 * v0 + h11 * v1
        dq = (d00 * q0 - d00 * q1 + d10 * v0 + d11 * v1) / D
        ddq = (a00 * q0 - a00 * q1 + a10 * v0 + a11 * v1) / D**2
        outside = ((t < T[0]) | (t > T[-1]))[:, None]
        dq = np.where(outside, 0.0, dq)
        ddq = np.where(outside, 0.0, ddq)
        return q, dq, ddq


def _unit(v, field: str) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    nv = np.linalg.norm(v)
    if not nv > 0:
        raise ScenarioError("expected a non-zero vector", field=field)
    return v / nv


@dataclass(frozen=True)
class Circle3D:
    """A circle in space: ``x = c + r (cos(ω t + φ) u + sin(ω t + φ) v)``.

    ``u`` and ``v`` are orthonormal and span the plane normal to ``normal``; ``u`` is the
    direction of ``start`` (a vector in that plane, default: the projection of the world x axis,
    or y if the normal is along x).
    """

    center: np.ndarray
    radius: float
    normal: np.ndarray
    omega: float = 1.0
    phase: float = 0.0
    start: np.ndarray | None = None

    def _basis(self):
        nrm = _unit(self.normal, "reference.normal")
        s = self.start
        if s is None:
            s = np.array([1.0, 0.0, 0.0]) if abs(nrm[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        u = np.asarray(s, float) - np.dot(s, nrm) * nrm
        u = _unit(u, "reference.start")
        return u, np.cross(nrm, u)

    def _trig(self, t, d):
        a = self.omega * np.asarray(t, dtype=float) + self.phase
        u, v = self._basis()
        w = self.omega ** d
        c, s = np.cos(a), np.sin(a)
        cu = (c, -s, -c, s)[d % 4]  # d-th derivative of cos, and of sin
        cv = (s, c, -s, -c)[d % 4]
        return w * self.radius * (cu[..., None] * u + cv[..., None] * v)

    def position(self, t):
        return np.asarray(self.center, float) + self._trig(t, 0)

    def velocity(self, t):
        return self._trig(t, 1)

    def acceleration(self, t):
        return self._trig(t, 2)


@dataclass(frozen=True)
class Line3D:
    """Back and forth along a segment: ``x = a + (b − a)(1 − cos(ω t + φ))/2``.

    Starts at ``a`` (for ``φ = 0``) at rest, reaches ``b`` at ``t = π/ω``, and comes back.
    """

    start: np.ndarray
    end: np.ndarray
    omega: float = 1.0
    phase: float = 0.0

    def _a(self, t):
        return self.omega * np.asarray(t, dtype=float) + self.phase

    def position(self, t):
        a, b = np.asarray(self.start, float), np.asarray(self.end, float)
        return a + (b - a) * (0.5 * (1.0 - np.cos(self._a(t))))[..., None]

    def velocity(self, t):
        d = np.asarray(self.end, float) - np.asarray(self.start, float)
        return d * (0.5 * self.omega * np.sin(self._a(t)))[..., None]

    def acceleration(self, t):
        d = np.asarray(self.end, float) - np.asarray(self.start, float)
        return d * (0.5 * self.omega ** 2 * np.cos(self._a(t)))[..., None]


@dataclass(frozen=True)
class IKReference:
    """An end-effector path turned into joint references by numerical inverse kinematics
    (:func:`smcarm.robots.ik.solve_path`, the solver; this reference chooses the held joints
    and checks the joint limits).

    At each time, Newton iterations with damped least squares steps
    ``Δq = Jᵀ (J Jᵀ + λ² I)⁻¹ (x_d − fk(q))`` on the model's frame Jacobian solve
    ``fk(q) = x_d`` (position only). An arm with more joints than task coordinates is made
    square by holding ``hold`` joints at their ``q_init`` values (default: the last ``n − d``
    joints, so a 6-joint arm tracks a 3-D point with its first three joints and keeps its
    wrist still); the remaining ``d`` joints are then a locally unique, smooth function of
    time. Then ``q̇ = J_f⁻¹ ẋ_d`` and ``q̈ = J_f⁻¹ (ẍ_d − J̇ q̇)`` (``J_f``: the columns of the
    free joints; ``J̇ q̇`` from Pinocchio's classical frame acceleration), which are the exact
    derivatives of ``q(t)``. Times are solved in increasing order, each one starting from a
    second-order prediction from the previous one, so the solution stays on the branch of
    ``q_init``.

    Parameters
    ----------
    model : RobotModel
        A URDF model (:func:`smcarm.robots.urdf.urdf_model`).
    path : Circle, Circle3D or Line3D
        Desired end-effector positions, in the model's task axes.
    q_init : ndarray, shape (n,)
        Initial guess at the first time, and the value of held joints.
    hold : tuple of int
        Held joints (0-based).
    tol : float
        Position tolerance of the solution [m].
    max_iter : int
        Newton iterations allowed per time (the first time gets ten times more).
    damping : float
        λ of the damped least-squares step [m].
    """

    model: RobotModel
    path: object
    q_init: np.ndarray
    hold: tuple[int, ...] | None = None
    tol: float = 1e-12
    max_iter: int = 20
    damping: float = 1e-6

    def task(self, t: np.ndarray) -> np.ndarray:
        """Desired end-effector position at times ``t``, shape ``(len(t), d)``."""
        return self.path.position(t)

    def free_joints(self) -> np.ndarray:
        n, d = self.model.n, len(self.model.task_labels)
        hold = tuple(range(d, n)) if self.hold is None else tuple(self.hold)
        free = np.array([i for i in range(n) if i not in hold], dtype=int)
        if len(free) != d:
            raise ScenarioError(f"{n} joints minus {len(hold)} held must equal the {d} task "
                                f"coordinates", field="reference.hold")
        return free

    def sample(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Joint reference ``(q, q̇, q̈)`` at times ``t`` (any order; rows = times).

        Raises
        ------
        ScenarioError
            IK not converging (target outside the workspace), a singular Jacobian, or a joint
            limit crossed, naming the time (and the joint).
        """
        t = _times(t)
        uniq, inv = np.unique(t, return_inverse=True)
        Q, dQ, ddQ = solve_path(self.model, uniq, self.path.position(uniq),
                                self.path.velocity(uniq), self.path.acceleration(uniq),
                                self.q_init, self.free_joints(), self.tol, self.max_iter,
                                self.damping)
        check_limits(self.model, uniq, Q)
        return Q[inv], dQ[inv], ddQ[inv]


def check_limits(model: RobotModel, t: np.ndarray, q: np.ndarray) -> None:
    """Raise a :class:`ScenarioError` naming the first time and joint where ``q`` leaves the
    URDF's position limits (no-op for models without limits)."""
    from smcarm.robots.urdf import info

    uinfo = info(model)
    if uinfo is None:
        return
    bad = (q < uinfo.lower - 1e-12) | (q > uinfo.upper + 1e-12)
    if np.any(bad):
        k, i = np.argwhere(bad)[0]
        name = model.joint_names[i] if model.joint_names else f"{i + 1}"
        raise ScenarioError(
            f"the reference leaves the limits of joint {i + 1} ({name}) at t = {t[k]:.4g} s: "
            f"q = {q[k, i]:.4g} rad, limits [{uinfo.lower[i]:.4g}, {uinfo.upper[i]:.4g}]",
            field="reference")


@dataclass(frozen=True)
class LimitChecked:
    """A joint-space reference whose samples are checked against the model's joint limits."""

    model: RobotModel
    inner: object

    def __post_init__(self):
        from smcarm.robots.urdf import info

        uinfo = info(self.model)
        bounds = None if uinfo is None else [
            (float(lo) - 1e-12, float(hi) + 1e-12) for lo, hi in zip(uinfo.lower, uinfo.upper,
                                                                     strict=True)]
        object.__setattr__(self, "_bounds", bounds)

    def sample(self, t):
        """``(q, q̇, q̈)`` of the inner reference at times ``t``, its ``q`` checked."""
        t = _times(t)
        q, dq, ddq = self.inner.sample(t)
        check_limits(self.model, t, q)
        return q, dq, ddq

    def sample_into(self, t: float, out) -> None:
        """``sample([t])`` into the flat buffer ``out`` (``3 n`` floats): allocation-free when
        the inner reference has a ``sample_into`` and no limit is crossed.

        Raises
        ------
        ScenarioError
            As :meth:`sample`, when ``q`` leaves the joint limits.
        """
        into = getattr(self.inner, "sample_into", None)
        if into is None:
            _copy_sample(self.inner, t, out)
        else:
            into(t, out)
        if self._bounds is not None:
            for i, (lo, hi) in enumerate(self._bounds):
                if not lo <= out[i] <= hi:
                    q = np.array([[out[j] for j in range(len(self._bounds))]])
                    check_limits(self.model, np.array([t]), q)  # raises
