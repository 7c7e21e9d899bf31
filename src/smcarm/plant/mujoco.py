"""MuJoCo as the plant: the model built from a robot's URDF, stepped, read and pushed.

The loop that drives it with :class:`smcarm.Controller` (as a robot's loop would) lives above
the engine, in :mod:`smcarm.sim.mujoco`: ``[plant] engine = "mujoco"`` in a scenario makes
:func:`smcarm.simulate` call it. The robot's URDF is loaded into MuJoCo (visual and collision
elements stripped, so no mesh file is read; fixed base; the joints smcarm locks made fixed;
gravity from the robot spec; joint damping, armature, friction loss, joint limits and contacts
off), MuJoCo steps at ``simulation.dt`` with its own integrator (``[plant] integrator``:
``"RK4"``, ``"implicitfast"``, ``"Euler"`` or ``"implicit"``), and the controller runs every
``simulation.control_period`` (a continuous-time scenario, ``control_period = 0``, runs at
``control_period = dt``: a real loop is sampled).

Per MuJoCo step the generalized force ``τ − F(q̇) − τ_d(t)`` goes into ``data.qfrc_applied``:
``τ`` held from the last control instant, the friction ``F`` at the step's starting velocity and
the disturbance ``τ_d`` at the step's midpoint time (:func:`external_force`, the plant objects'
own ``friction`` and ``disturbance``). MuJoCo holds ``qfrc_applied`` over the step, also across
RK4's stages; that is the one difference in how the two engines see friction.

The MuJoCo Python package is the optional ``mujoco`` extra (``pip install 'smcarm[mujoco]'``).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np

from smcarm.errors import ScenarioError

#: MuJoCo integrators a scenario may name (``[plant] integrator``).
INTEGRATORS = ("RK4", "implicitfast", "Euler", "implicit")
ENGINES = ("smcarm", "mujoco")


def import_mujoco(source: str | None = None, field: str = "plant.engine"):
    """Import MuJoCo, or raise a one-line :class:`ScenarioError` naming ``field``."""
    try:
        import mujoco
    except ImportError:
        raise ScenarioError("engine = 'mujoco' needs MuJoCo; install the extra: "
                            "pip install 'smcarm[mujoco]'", source, field) from None
    return mujoco


def mujoco_urdf(path, joints) -> str:
    """URDF text MuJoCo can load without meshes: ``<visual>``/``<collision>`` removed, the
    joints not in ``joints`` made fixed (locked at zero, as smcarm locks them), limits and
    ``<dynamics>`` removed (smcarm's plant has neither), and a ``<mujoco>`` compiler element."""
    root = ET.parse(path).getroot()
    for parent in list(root.iter()):
        for child in list(parent):
            if child.tag in ("visual", "collision", "transmission", "gazebo", "dynamics",
                             "safety_controller", "mujoco"):
                parent.remove(child)
    for j in root.iter("joint"):
        if j.get("type") not in ("fixed", None) and j.get("name") not in joints:
            j.set("type", "fixed")
        lim = j.find("limit")
        if lim is not None:
            for a in ("lower", "upper"):
                lim.attrib.pop(a, None)
    mj = ET.SubElement(root, "mujoco")
    ET.SubElement(mj, "compiler", discardvisual="true", fusestatic="false",
                  balanceinertia="false", strippath="true", angle="radian")
    return ET.tostring(root, encoding="unicode")


class MujocoPlant:
    """A smcarm URDF model as a MuJoCo model, with smcarm's joint order mapped to MuJoCo's.

    Parameters
    ----------
    model : RobotModel
        A URDF model (:func:`smcarm.robots.urdf.urdf_model`).
    dt : float
        MuJoCo time step [s].
    integrator : str
        One of :data:`INTEGRATORS`.
    source : str, optional
        Scenario file named in errors.

    Attributes
    ----------
    model, data : mujoco.MjModel, mujoco.MjData
    qadr, dadr : ndarray of int (n,)
        ``qpos``/``qvel`` addresses of smcarm's joints 1..n.
    """

    def __init__(self, model, dt: float, integrator: str = "RK4", source: str | None = None):
        from smcarm.robots.urdf import info

        mujoco = import_mujoco(source)
        inf = info(model)
        if inf is None:
            raise ScenarioError("engine = 'mujoco' needs a URDF robot ([robot] name or urdf; "
                                "the paper's arm: urdf = \"planar2r.urdf\")", source,
                                "plant.engine")
        if integrator not in INTEGRATORS:
            raise ScenarioError(f"expected one of {list(INTEGRATORS)}, got {integrator!r}",
                                source, "plant.integrator")
        joints = tuple(model.joint_names)
        try:
            m = mujoco.MjModel.from_xml_string(mujoco_urdf(inf.path, joints))
        except (ValueError, ET.ParseError) as err:
            first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
            first = first.removeprefix("Error: ")
            raise ScenarioError(f"MuJoCo cannot load {inf.path.name}: {first}", source,
                                "robot") from None
        if m.nv != model.n:
            raise ScenarioError(f"MuJoCo sees {m.nv} degrees of freedom in {inf.path.name}, "
                                f"smcarm {model.n}", source, "robot")
        ids = [m.joint(jn).id for jn in joints]
        self.qadr = np.array([m.jnt_qposadr[i] for i in ids])
        self.dadr = np.array([m.jnt_dofadr[i] for i in ids])
        m.opt.timestep = dt
        m.opt.integrator = getattr(mujoco.mjtIntegrator, f"mjINT_{integrator.upper()}")
        m.opt.gravity[:] = inf.backend.model.gravity.linear
        m.opt.disableflags |= (mujoco.mjtDisableBit.mjDSBL_CONTACT
                               | mujoco.mjtDisableBit.mjDSBL_LIMIT)
        m.dof_damping[:] = 0.0
        m.dof_armature[:] = 0.0
        m.dof_frictionloss[:] = 0.0
        m.jnt_limited[:] = 0
        self.mujoco, self.model, self.data = mujoco, m, mujoco.MjData(m)
        self.n = model.n
        self._M = np.zeros((m.nv, m.nv))

    def set_state(self, q: np.ndarray, dq: np.ndarray) -> None:
        """Put smcarm's ``q``, ``q̇`` into ``qpos``/``qvel`` (time left alone)."""
        self.data.qpos[self.qadr] = q
        self.data.qvel[self.dadr] = dq

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """``(q, q̇)`` in smcarm's joint order (copies)."""
        return self.data.qpos[self.qadr], self.data.qvel[self.dadr]

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """MuJoCo's ``M(q)`` (``mj_fullM``) in smcarm's joint order."""
        self.set_state(q, np.zeros(self.n))
        self.mujoco.mj_forward(self.model, self.data)
        if hasattr(self.data, "qM"):  # MuJoCo 3: mj_fullM(m, dst, qM)
            self.mujoco.mj_fullM(self.model, self._M, self.data.qM)
        else:  # MuJoCo 4: mj_fullM(m, d, dst)
            self.mujoco.mj_fullM(self.model, self.data, self._M)
        return self._M[np.ix_(self.dadr, self.dadr)].copy()

    def bias(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """MuJoCo's ``C(q, q̇)q̇ + G(q)`` (``qfrc_bias``) in smcarm's joint order."""
        self.set_state(q, dq)
        self.mujoco.mj_forward(self.model, self.data)
        return self.data.qfrc_bias[self.dadr].copy()

    def apply(self, force: np.ndarray) -> None:
        """Set the generalized force on smcarm's joints (``data.qfrc_applied``)."""
        self.data.qfrc_applied[self.dadr] = force

    def acceleration(self) -> np.ndarray:
        """``q̈`` at the current state under the applied force (``mj_forward``)."""
        self.mujoco.mj_forward(self.model, self.data)
        return self.data.qacc[self.dadr].copy()

    def step(self) -> None:
        """One MuJoCo step of ``dt`` with its integrator."""
        self.mujoco.mj_step(self.model, self.data)


def external_force(plant, t: float, dq: np.ndarray) -> np.ndarray:
    """``F(q̇) + τ_d(t)``: what Eq. (1) subtracts from the torque, from the plant's own friction
    and disturbance (the one place the MuJoCo loop evaluates them)."""
    return plant.friction(dq) + plant.disturbance(t)


def control_period(sc) -> float:
    """The period the controller runs at: ``simulation.control_period``, or ``dt`` for a
    continuous-time scenario."""
    return sc.sim.control_period if sc.sim.control_period > 0 else sc.sim.dt
