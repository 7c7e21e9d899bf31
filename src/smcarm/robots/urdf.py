"""Any fixed-base robot arm from a URDF: Pinocchio loads it, compiled kernels run its dynamics.

:func:`urdf_model` turns a URDF file (or the name of a built-in robot, see :data:`BUILTIN`) into
a :class:`~smcarm.robots.base.RobotModel` like the closed-form 2R arm: the same two kernels
(``M(q)`` and ``C(q, q̇) q̇ + G(q)``), task-space functions of an end-effector frame, and a
parameter vector. The kernels are the compiled rigid-body algorithms of :mod:`smcarm.robots.rbd`
(``compiled=True``), so URDF robots run in the simulator's compiled loop. Pinocchio is the
loader, the kinematics and IK engine (``fk``, ``jacobian``, ``jacobian_dot``, the IK reference)
and the reference the compiled dynamics are tested against; :func:`pinocchio_dynamics` gives the
same model with Pinocchio's own ``crba``/``nonLinearEffects`` as kernels (the Python-path loop).

Joints
    Revolute, prismatic and continuous joints (any axis). A continuous joint is stored by
    Pinocchio as ``(cos θ, sin θ)`` (``nq = 2``, ``nv = 1``); smcarm's ``q_i`` is the angle
    ``θ`` and :meth:`_Backend.configuration` maps ``q`` to Pinocchio's configuration.

Parameter vector
    The layout of :mod:`smcarm.robots.rbd`: Pinocchio's ten dynamic parameters of every moving
    body (one body per joint, fixed links merged) ``[m, m c_x, m c_y, m c_z, I_xx, I_xy, I_yy,
    I_xz, I_yz, I_zz]`` with the inertia about the joint frame, then gravity and the joint
    geometry. ``M``, ``C`` and ``G`` are linear in the dynamic parameters (``inertial_index``),
    so ``RobotModel.scaled(s)`` multiplies the three by ``s`` (case 2's global model error) and
    :func:`scale_links` scales each body separately (per-link model error).

Pinocchio (PyPI ``pin``) and ``example-robot-data`` are the optional ``urdf`` extra; this module
imports them only when called, and says how to install them if they are missing. Nothing is
downloaded: example-robot-data's URDF files come with its wheel, and only the kinematic and
inertial data of a URDF are read (no meshes).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, replace
from importlib import resources
from pathlib import Path

import numpy as np

from smcarm.errors import PhysicsWarning, ScenarioError, show, suggest
from smcarm.robots import rbd
from smcarm.robots.base import RobotModel

N_DYN = rbd.N_DYN  # dynamic parameters per body (Pinocchio's toDynamicParameters)


@dataclass(frozen=True)
class RobotSpec:
    """A built-in robot: where its URDF is and which part of it smcarm drives.

    Attributes
    ----------
    name : str
        Name used in scenario files (``[robot] name = "ur5"``).
    urdf : str
        ``"erd:<path>"`` (inside example-robot-data's ``robots`` folder) or ``"smcarm:<file>"``
        (shipped in :mod:`smcarm.robots`).
    joints : tuple of str or None
        Arm joints, in order; every other joint is locked at zero (``None``: all joints).
    end_effector : str
        Frame whose origin is the tracked point.
    gravity : tuple of float
        Gravity vector in the world frame [m/s²].
    task_axes : tuple of int
        World axes of the task space (``(0, 1, 2)`` for 3-D, ``(0, 1)`` for a planar arm).
    description : str
    """

    name: str
    urdf: str
    joints: tuple[str, ...] | None
    end_effector: str
    gravity: tuple[float, float, float] = (0.0, 0.0, -9.81)
    task_axes: tuple[int, ...] = (0, 1, 2)
    description: str = ""


#: Robots available by name. ``planar2r-urdf`` is the paper's arm (Table 1) as a URDF.
BUILTIN: dict[str, RobotSpec] = {
    s.name: s for s in (
        RobotSpec("ur5", "erd:ur_description/urdf/ur5_robot.urdf", None, "tool0",
                  description="Universal Robots UR5 (example-robot-data)"),
        RobotSpec("panda", "erd:panda_description/urdf/panda.urdf",
                  tuple(f"panda_joint{i}" for i in range(1, 8)), "panda_hand_tcp",
                  description="Franka Emika Panda, arm joints only, fingers locked "
                              "(example-robot-data)"),
        RobotSpec("kinova", "erd:kinova_description/robots/kinova.urdf",
                  tuple(f"j2s6s200_joint_{i}" for i in range(1, 7)), "j2s6s200_end_effector",
                  description="Kinova Jaco j2s6s200, 6 joints (3 continuous), fingers fixed "
                              "(example-robot-data)"),
        RobotSpec("planar2r-urdf", "smcarm:planar2r.urdf", None, "tool", (0.0, -9.81, 0.0),
                  (0, 1), description="the paper's planar 2R arm (Table 1) as a URDF, "
                                      "shipped with smcarm"),
    )
}
_AXES = "xyz"


def import_pinocchio(field: str = "robot"):
    """Import Pinocchio, or raise a one-line :class:`ScenarioError` naming ``field``."""
    try:
        import pinocchio
    except ImportError:
        raise ScenarioError("URDF robots need Pinocchio; install the extra: "
                            "pip install 'smcarm[urdf]'", field=field) from None
    return pinocchio


def example_robot_data_dir(field: str = "robot.name") -> Path:
    """The ``robots`` folder of the installed ``example-robot-data`` wheel (no Python module:
    PyPI's wheel ships data files under ``cmeel.prefix/share/example-robot-data``)."""
    import importlib.metadata as md

    try:
        dist = md.distribution("example-robot-data")
    except md.PackageNotFoundError:
        raise ScenarioError("built-in robots need example-robot-data; install the extra: "
                            "pip install 'smcarm[urdf]'", field=field) from None
    root = Path(str(dist.locate_file("cmeel.prefix/share/example-robot-data/robots")))
    if not root.is_dir():
        try:  # an install laid out by cmeel elsewhere
            import cmeel

            root = Path(cmeel.cmeel_prefix()) / "share" / "example-robot-data" / "robots"
        except (ImportError, AttributeError):
            pass
    if not root.is_dir():
        raise ScenarioError(f"example-robot-data is installed but its robots folder is "
                            f"missing ({root})", field=field)
    return root


#: How a scenario names a URDF file shipped with smcarm: ``urdf = "smcarm:planar2r.urdf"``.
SHIPPED_PREFIX = "smcarm:"


def shipped_urdf(fname: str) -> Path:
    """Path of a URDF shipped in :mod:`smcarm.robots`."""
    return Path(str(resources.files("smcarm.robots").joinpath(fname)))


def shipped_urdfs() -> list[str]:
    """Names of the URDF files shipped with smcarm."""
    root = resources.files("smcarm.robots")
    return sorted(p.name for p in root.iterdir() if p.name.endswith(".urdf"))


def resolve_spec_path(spec: RobotSpec) -> Path:
    """File of a built-in robot's URDF."""
    kind, rel = spec.urdf.split(":", 1)
    if kind == "smcarm":
        return shipped_urdf(rel)
    return example_robot_data_dir() / rel


class _Backend:
    """A Pinocchio model of the arm plus one (model, data) pair per parameter vector."""

    def __init__(self, pin, model, fid: int, axes: tuple[int, ...]):
        self.pin, self.model, self.fid, self.axes = pin, model, fid, list(axes)
        self.kin = model.createData()  # kinematics only: the parameters do not matter
        self._table: dict[int, tuple] = {}
        n = model.nv
        self.lower = np.tril_indices(n, -1)
        joints = [model.joints[j] for j in range(1, model.njoints)]
        cont = [rbd.joint_kind(jm)[2] for jm in joints]
        self.continuous = np.array(cont, dtype=bool)
        idx = [(jm.idx_q, jm.idx_v, c) for jm, c in zip(joints, cont, strict=True)]
        self._iq = np.array([iq for iq, _, c in idx if not c], dtype=np.int64)
        self._iv = np.array([iv for _, iv, c in idx if not c], dtype=np.int64)
        self._cq = np.array([iq for iq, _, c in idx if c], dtype=np.int64)
        self._cv = np.array([iv for _, iv, c in idx if c], dtype=np.int64)

    def configuration(self, q: np.ndarray) -> np.ndarray:
        """Pinocchio's configuration (``nq`` entries, ``(cos, sin)`` for a continuous joint) of
        joint positions ``q`` (``nv`` entries; any leading axes)."""
        q = np.asarray(q, dtype=float)
        if not len(self._cq):
            return q
        out = np.empty(q.shape[:-1] + (self.model.nq,))
        out[..., self._iq] = q[..., self._iv]
        out[..., self._cq] = np.cos(q[..., self._cv])
        out[..., self._cq + 1] = np.sin(q[..., self._cv])
        return out

    def get(self, p: np.ndarray):
        hit = self._table.get(id(p))
        if hit is not None and hit[0] is p:
            return hit[1], hit[2]
        pin = self.pin
        m = pin.Model(self.model)
        i0, g, _ = rbd.layout(m.njoints - 1)
        for j in range(1, m.njoints):
            o = i0 + N_DYN * (j - 1)
            m.inertias[j] = pin.Inertia.FromDynamicParameters(
                np.asarray(p[o:o + N_DYN], dtype=float))
        m.gravity = pin.Motion(np.asarray(p[g:g + 3], dtype=float), np.zeros(3))
        d = m.createData()
        if len(self._table) > 16:  # bounded: sweeps create many parameter vectors
            self._table.clear()
        self._table[id(p)] = (p, m, d)  # holding p keeps its id from being reused
        return m, d


def _make_functions(be: _Backend, n: int):
    pin = be.pin
    lower = be.lower
    LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    axes = be.axes

    conf = be.configuration

    def mass_matrix_kernel(q, p, out):
        m, d = be.get(p)
        M = pin.crba(m, d, conf(q))
        out[:] = M
        out[lower] = M.T[lower]  # CRBA's upper triangle is the computed one: mirror it

    def bias_kernel(q, dq, p, out):
        m, d = be.get(p)
        out[:] = pin.nonLinearEffects(m, d, conf(q), dq)

    def coriolis_matrix(q, dq, p):
        m, d = be.get(p)
        return np.array(pin.computeCoriolisMatrix(m, d, conf(q), np.asarray(dq, float)))

    def _rows(q):
        q = np.asarray(q, dtype=float)
        return q.reshape(-1, n), q.shape[:-1]

    def fk(q, p=None):
        qq, lead = _rows(q)
        out = np.empty((len(qq), len(axes)))
        # without a continuous joint Pinocchio's configuration is the row itself (what conf()
        # returns for it): no call per row, about a tenth of a 15-s UR5 run's fk
        rows = (conf(qk) for qk in qq) if len(be._cq) else qq
        model, kin, fid = be.model, be.kin, be.fid
        forward, place = pin.forwardKinematics, pin.updateFramePlacement
        for k, qk in enumerate(rows):
            forward(model, kin, qk)
            out[k] = place(model, kin, fid).translation[axes]
        return out.reshape(lead + (len(axes),))

    def jacobian(q, p=None):
        qq, lead = _rows(q)
        out = np.empty((len(qq), len(axes), n))
        for k, qk in enumerate(qq):
            out[k] = pin.computeFrameJacobian(be.model, be.kin, conf(qk), be.fid, LWA)[axes]
        return out.reshape(lead + (len(axes), n))

    def jacobian_dot(q, dq, p=None):
        qq, lead = _rows(q)
        vv = np.asarray(dq, dtype=float).reshape(-1, n)
        out = np.empty((len(qq), len(axes), n))
        for k in range(len(qq)):
            pin.computeJointJacobiansTimeVariation(be.model, be.kin, conf(qq[k]), vv[k])
            pin.updateFramePlacement(be.model, be.kin, be.fid)
            out[k] = pin.getFrameJacobianTimeVariation(be.model, be.kin, be.fid, LWA)[axes]
        return out.reshape(lead + (len(axes), n))

    return mass_matrix_kernel, bias_kernel, coriolis_matrix, fk, jacobian, jacobian_dot


@dataclass(frozen=True)
class UrdfInfo:
    """What a URDF model knows beyond :class:`RobotModel`: limits and its Pinocchio backend."""

    path: Path
    end_effector: str
    lower: np.ndarray
    upper: np.ndarray
    velocity_limit: np.ndarray
    effort_limit: np.ndarray
    backend: object


#: URDF information of models built here, keyed by ``id(model.fk)`` (one ``fk`` closure per
#: loaded URDF; the compiled kernels are shared by every URDF model). The closure is held too,
#: so that its id is never reused while the entry exists.
_INFO: dict[int, tuple[object, UrdfInfo]] = {}


def info(model: RobotModel) -> UrdfInfo | None:
    """URDF information (joint limits, backend) of a model built by :func:`urdf_model`."""
    hit = _INFO.get(id(model.fk))
    return hit[1] if hit is not None and hit[0] is model.fk else None


def pinocchio_dynamics(model: RobotModel) -> RobotModel:
    """The same URDF model with Pinocchio's ``crba`` and ``nonLinearEffects`` as its kernels
    (``compiled=False``: the simulator runs its Python-path loop). The reference against which
    the compiled kernels are tested, and the loop they are compared with."""
    uinfo = info(model)
    if uinfo is None:
        raise ScenarioError(f"model {model.name!r} is not a URDF model", field="robot")
    mk, bk = uinfo.backend.kernels
    return replace(model, mass_matrix_kernel=mk, bias_kernel=bk, compiled=False)


#: Relative tolerance of the inertia checks (a tensor printed with 6-8 digits is exact to that).
INERTIA_RTOL = 1e-9


def check_inertias(path: Path, field: str) -> list[str]:
    """Check every ``<inertial>`` of a URDF file for physical consistency.

    A link's mass must be finite and ≥ 0 and its rotational inertia (about the centre of mass)
    symmetric positive semidefinite: an indefinite link makes ``M(q)`` indefinite, and every law
    then tracks a non-physical arm. A zero tensor is accepted (a massless frame, or a point mass
    such as Baxter's grippers in example-robot-data). The triangle inequalities of the principal
    moments (``I1 + I2 ≥ I3``, which any real mass distribution satisfies) are only reported:
    published models break them (example-robot-data's Allegro fingertips: 2.30 + 3.49 < 7.27
    ·1e-6 kg·m²) while their ``M(q)`` stays positive definite.

    Parameters
    ----------
    path : Path
        The URDF file (already parsed once by Pinocchio).
    field : str
        Scenario field named in errors.

    Returns
    -------
    list of str
        One line per link that breaks a triangle inequality (for a warning).

    Raises
    ------
    ScenarioError
        A negative or non-finite mass, or an indefinite inertia: the message names the link.
    """
    import xml.etree.ElementTree as ET

    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError) as err:
        raise ScenarioError(f"invalid URDF {path.name}: {err}", field=field) from None
    notes = []
    for link in root.iter("link"):
        inertial = link.find("inertial")
        if inertial is None:
            continue
        lname = link.get("name", "?")
        where = f"{path.name}: link {lname!r}"
        m_el, i_el = inertial.find("mass"), inertial.find("inertia")
        try:
            mass = float(m_el.get("value")) if m_el is not None else 0.0
            k = {a: float(i_el.get(a, 0.0)) if i_el is not None else 0.0
                 for a in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")}
        except (TypeError, ValueError):
            raise ScenarioError(f"{where}: mass and inertia must be numbers",
                                field=field) from None
        if not math.isfinite(mass) or mass < 0:
            raise ScenarioError(f"{where}: mass {mass:g} kg, expected a finite mass >= 0",
                                field=field)
        J = np.array([[k["ixx"], k["ixy"], k["ixz"]], [k["ixy"], k["iyy"], k["iyz"]],
                      [k["ixz"], k["iyz"], k["izz"]]])
        if not np.all(np.isfinite(J)):
            raise ScenarioError(f"{where}: inertia entries must be finite", field=field)
        ev = np.linalg.eigvalsh(J)
        tol = INERTIA_RTOL * max(float(np.abs(ev).max()), 1e-300)
        if ev[0] < -tol:
            raise ScenarioError(f"{where}: inertia is not positive semidefinite (principal moments "
                                f"{', '.join(f'{e:.4g}' for e in ev)} kg m^2)", field=field)
        if mass > 0 and ev[0] + ev[1] < ev[2] - tol:
            notes.append(f"{where}: principal moments {', '.join(f'{e:.4g}' for e in ev)} "
                         "kg m^2 break the triangle inequality I1 + I2 >= I3")
    return notes


def urdf_model(urdf: str | Path | None = None, *, name: str | None = None,
               joints: list[str] | tuple[str, ...] | None = None,
               end_effector: str | None = None,
               gravity: list[float] | tuple[float, ...] | None = None,
               task_axes: str | None = None, field: str = "robot") -> RobotModel:
    """Build a model from a URDF file or a built-in robot.

    Parameters
    ----------
    urdf : str or Path, optional
        URDF file. Give either ``urdf`` or ``name``.
    name : str, optional
        A key of :data:`BUILTIN` (``"ur5"``, ``"panda"``, ``"kinova"``, ``"planar2r-urdf"``).
    joints : sequence of str, optional
        Arm joints to keep, in order; all other joints are locked at zero. Default: the built-in
        robot's choice, or every joint of the file.
    end_effector : str, optional
        Frame tracked in task space. Default: the built-in's, or the last frame of the file.
    gravity : sequence of 3 floats, optional
        World gravity [m/s²]; default ``[0, 0, -9.81]`` (the built-in's for built-ins).
    task_axes : str, optional
        World axes of the task space, e.g. ``"xyz"`` (default) or ``"xy"`` for a planar arm.
    field : str
        Scenario field named in errors.

    Raises
    ------
    ScenarioError
        Pinocchio missing, unknown name, missing or invalid URDF, unknown joint or frame,
        an arm joint that is not revolute, continuous or prismatic (the message names it).

    Examples
    --------
    >>> ur5 = urdf_model(name="ur5")            # doctest: +SKIP
    >>> ur5.n, ur5.task_labels                  # doctest: +SKIP
    (6, ('x', 'y', 'z'))
    """
    pin = import_pinocchio(field)
    spec = None
    if (urdf is None) == (name is None):
        raise ScenarioError("give exactly one of 'urdf' (a file) and 'name' (a built-in robot)",
                            field=field)
    if name is not None:
        spec = BUILTIN.get(name)
        if spec is None:
            raise ScenarioError(f"unknown robot {name!r}{suggest(name, BUILTIN)}; built-in "
                                f"robots: {sorted(BUILTIN)} (or give a file with 'urdf')",
                                field=f"{field}.name")
        path = resolve_spec_path(spec)
        joints = spec.joints if joints is None else joints
        end_effector = end_effector or spec.end_effector
        gravity = spec.gravity if gravity is None else gravity
        task_axes = task_axes or "".join(_AXES[a] for a in spec.task_axes)
        label = spec.name
    else:
        path = Path(urdf)
        label = path.stem
    ufield = f"{field}.name" if name is not None else f"{field}.urdf"
    if not path.is_file():
        raise ScenarioError(f"URDF file not found: {path}", field=ufield)
    from smcarm._stdio import captured_fds, first_error_line

    try:
        with captured_fds() as console:  # urdfdom prints to fds 1/2: keep it off the console
            full = pin.buildModelFromUrdf(str(path))
    except Exception as err:  # Pinocchio raises ValueError/RuntimeError with long messages
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        said = first_error_line(console[0] if console else "")
        raise ScenarioError(f"invalid URDF {path.name}: {first}" + (f" ({said})" if said else ""),
                            field=ufield) from None
    for note in check_inertias(path, ufield):
        warnings.warn(note, PhysicsWarning, stacklevel=2)
    names = [full.names[j] for j in range(1, full.njoints)]
    if joints is None:
        joints = tuple(names)
    joints = tuple(joints)
    for jn in joints:
        if jn not in names:
            raise ScenarioError(f"no joint {jn!r} in {path.name}{suggest(jn, names)}; "
                                f"joints: {', '.join(names)}",
                                field=f"{field}.joints")
    lock = [full.getJointId(jn) for jn in names if jn not in joints]
    model = pin.buildReducedModel(full, lock, pin.neutral(full)) if lock else full
    if [model.names[j] for j in range(1, model.njoints)] != list(joints):
        # buildReducedModel keeps the file's order; the arm must be given in that order
        raise ScenarioError(f"joints must be listed in the file's order "
                            f"{[j for j in names if j in joints]}", field=f"{field}.joints")
    bad = [f"{model.names[j]} ({model.joints[j].shortname()})"
           for j in range(1, model.njoints) if rbd.joint_kind(model.joints[j]) is None]
    if bad or model.nv != len(joints):
        raise ScenarioError("every arm joint must be a 1-DOF revolute, continuous or prismatic "
                            f"joint; not supported: {', '.join(bad)}", field=f"{field}.joints")
    if not joints:
        raise ScenarioError("the robot has no moving joint", field=ufield)
    if end_effector is None:
        end_effector = model.frames[len(model.frames) - 1].name
    if not model.existFrame(end_effector):
        frames = [f.name for f in model.frames]
        raise ScenarioError(f"no frame {end_effector!r} in {path.name}"
                            f"{suggest(end_effector, frames)}; frames: {', '.join(frames)}",
                            field=f"{field}.end_effector")
    fid = model.getFrameId(end_effector)
    g = np.asarray((0.0, 0.0, -9.81) if gravity is None else gravity, dtype=float)
    if g.shape != (3,) or not np.all(np.isfinite(g)):
        raise ScenarioError(f"expected 3 finite numbers, got {show(np.ravel(g))}",
                            field=f"{field}.gravity")
    model.gravity = pin.Motion(g, np.zeros(3))
    task_axes = task_axes or "xyz"
    if (not task_axes or len(set(task_axes)) != len(task_axes)
            or any(c not in _AXES for c in task_axes)):
        raise ScenarioError(f"expected distinct letters among 'xyz', got {task_axes!r}",
                            field=f"{field}.task_axes")
    axes = tuple(_AXES.index(c) for c in task_axes)
    be = _Backend(pin, model, fid, axes)
    n = model.nv
    mk, bk, cor, fk, jac, jacd = _make_functions(be, n)
    be.kernels = (mk, bk)
    params = rbd.pack(model)
    masses = params[1:1 + N_DYN * n:N_DYN]
    if np.any(masses <= 0.0):
        bad = int(np.flatnonzero(masses <= 0.0)[0])
        raise ScenarioError(f"body of joint {joints[bad]!r} has no mass: M(q) would be "
                            f"singular", field=ufield)
    lower, upper, vel, eff = _limits(model, be.continuous)
    kin = _kinematics(model, fid, params, axes)
    if kin is not None:
        fk = _compiled_fk(kin, n, fk)
    rm = RobotModel(
        name=label, n=n, params=params, mass_matrix_kernel=rbd.mass_matrix,
        bias_kernel=rbd.bias, inertial_index=rbd.inertial_index(n), fk=fk, jacobian=jac,
        jacobian_dot=jacd, ik=None, coriolis_matrix=cor, task_labels=tuple(task_axes),
        compiled=True, joint_names=joints,
        torque_limit=eff if np.any(np.isfinite(eff)) else None,
        velocity_limit=vel if np.any(np.isfinite(vel)) else None,
        kinematics=kin,
    )
    _INFO[id(fk)] = (fk, UrdfInfo(path, end_effector, lower, upper, vel, eff, be))
    return rm


def _compiled_fk(kin: np.ndarray, n: int, reference):
    """``fk(q, p=None)`` by the compiled kinematic tree (:func:`smcarm.robots.rbd.positions`):
    a whole run's record in one call, 5.3× faster than Pinocchio's per-row calls on UR5
    (``benchmarks/bench_fk.py``). ``reference`` (Pinocchio's, the test's reference) is its
    ``pinocchio`` attribute."""
    m = int(kin[1])

    def fk(q, p=None):
        q = np.asarray(q, dtype=float)
        qq = np.ascontiguousarray(q.reshape(-1, n))
        out = np.full((len(qq), m), np.nan)  # every entry is written: NaN shows one that is not
        rbd.positions(qq, kin, out)
        return out.reshape(q.shape[:-1] + (m,))

    fk.pinocchio = reference
    return fk


def _kinematics(model, fid: int, params: np.ndarray,
                axes: tuple[int, ...]) -> np.ndarray | None:
    """The end-effector frame's kinematic tree: the frame's placement in its parent joint
    joins the joint blocks of ``params``; ``None`` for a frame fixed to the base (it does
    not move)."""
    frame = model.frames[fid]
    parent = getattr(frame, "parentJoint", None)
    parent = frame.parent if parent is None else parent
    pl = frame.placement
    if parent < 1:
        return None
    return rbd.kinematic_tree(params, parent - 1, np.asarray(pl.rotation),
                              np.asarray(pl.translation), axes)


def _limits(model, continuous: np.ndarray) -> tuple[np.ndarray, ...]:
    """Per-joint ``(lower, upper, velocity, effort)`` limits of a Pinocchio model, in smcarm's
    coordinates: a continuous joint has no position limits, and a velocity or effort limit the
    URDF gives as 0 (or not at all) counts as none (``inf``)."""
    lower, upper = np.full(model.nv, -np.inf), np.full(model.nv, np.inf)
    for i in range(model.nv):
        jm = model.joints[i + 1]
        if not continuous[i]:
            lower[i] = model.lowerPositionLimit[jm.idx_q]
            upper[i] = model.upperPositionLimit[jm.idx_q]

    def positive(v):
        v = np.array(v, dtype=float)
        v[~(v > 0)] = np.inf
        return v

    return lower, upper, positive(model.velocityLimit), positive(model.effortLimit)


def scale_links(model: RobotModel, scales: np.ndarray) -> RobotModel:
    """Copy of a URDF model with body ``i``'s mass and inertia multiplied by ``scales[i]``.

    Each body's ten dynamic parameters scale together, so its centre of mass stays where it is
    and its inertia stays physical.
    """
    scales = np.asarray(scales, dtype=float)
    if info(model) is None:
        raise ScenarioError(f"per-link scaling needs a URDF model, got {model.name!r}",
                            field="nominal.link_scale")
    if scales.shape != (model.n,):
        raise ScenarioError(f"expected {model.n} scales, got {scales.shape}",
                            field="nominal.link_scale")
    p = model.params.copy()
    i0 = rbd.layout(model.n)[0]
    p[i0:i0 + N_DYN * model.n] *= np.repeat(scales, N_DYN)
    return replace(model, params=p)


def link_factors(model: RobotModel, nominal: RobotModel, scale: float) -> list[float] | None:
    """Per-link factors ``f`` with ``nominal == scale_links(model, scale × f)`` to the last bit,
    or ``None`` when ``nominal`` is no per-link scaling of ``model``.

    The inverse of :func:`scale_links`: the writer records a per-link model error through it,
    and a drawn global scale (:func:`smcarm.scenario.random.rescaled_nominal`) keeps it.
    """
    inertial = list(model.inertial_index)  # the bodies' dynamic parameters, N_DYN each
    p = model.params[inertial].reshape(-1, N_DYN)
    t = nominal.params[inertial].reshape(-1, N_DYN)
    f = [_exact_factor(p[i], t[i], float(scale)) for i in range(p.shape[0])]
    if not np.array_equal(scale_links(model, float(scale) * np.asarray(f)).params,
                          nominal.params):
        return None
    return f


def _exact_factor(p: np.ndarray, target: np.ndarray, s: float) -> float:
    """A factor ``f`` with ``p * (s * f) == target`` elementwise, to the last bit if possible."""
    k = int(np.flatnonzero(p != 0)[0]) if np.any(p != 0) else 0
    f = float(target[k] / p[k]) / s if p[k] != 0 else 1.0
    best = f
    for _ in range(2):
        for cand in (best, np.nextafter(best, math.inf), np.nextafter(best, -math.inf)):
            if np.array_equal(p * (s * float(cand)), target):
                return float(cand)
        best = float(target[k] / p[k] / s)
    return f


def builtin_table() -> list[tuple[str, int | None, str]]:
    """``(name, joint count, description)`` of every built-in robot (count ``None`` if its URDF
    cannot be loaded here), with the closed-form ``planar2r`` first."""
    rows: list[tuple[str, int | None, str]] = [
        ("planar2r", 2, "the paper's planar 2R arm, closed-form model (Table 1)")]
    for spec in BUILTIN.values():
        try:
            n = urdf_model(name=spec.name).n
        except ScenarioError:
            n = None
        rows.append((spec.name, n, spec.description))
    return rows


def describe(robot: str) -> str:
    """Text listing a robot's joints (name, type, position, velocity and effort limits) and
    frames: ``robot`` is a built-in name or a URDF file (``smcarm robots --show``)."""
    if robot in BUILTIN:
        model = urdf_model(name=robot)
    elif Path(robot).is_file():
        model = urdf_model(urdf=robot, field="robots --show")
    else:
        raise ScenarioError(f"no built-in robot or URDF file {robot!r}; built-in robots: "
                            f"{sorted(BUILTIN)}", field="robots --show")
    ui = info(model)
    pm = ui.backend.model
    lines = [f"{model.name}: {model.n} joints, end effector {ui.end_effector!r}, task axes "
             f"{''.join(model.task_labels)} ({ui.path})",
             f"  {'joint':28s} {'type':10s} {'lower':>9s} {'upper':>9s} {'velocity':>9s} "
             f"{'effort':>9s}"]

    def num(v: float) -> str:
        return "-" if not np.isfinite(v) else f"{v:.4g}"

    for i, jn in enumerate(model.joint_names):
        kind, _, cont = rbd.joint_kind(pm.joints[i + 1])
        typ = "continuous" if cont else ("revolute" if kind == rbd.REVOLUTE else "prismatic")
        lines.append(f"  {jn:28s} {typ:10s} {num(ui.lower[i]):>9s} {num(ui.upper[i]):>9s} "
                     f"{num(ui.velocity_limit[i]):>9s} {num(ui.effort_limit[i]):>9s}")
    lines.append("  (limits in rad, rad/s and N m for rotary joints, m, m/s and N for prismatic; "
                 "-: none)")
    frames = [pm.frames[k].name for k in range(len(pm.frames))]
    lines.append(f"frames ({len(frames)}): " + ", ".join(frames))
    return "\n".join(lines)
