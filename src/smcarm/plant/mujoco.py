"""MuJoCo as the plant, driven by :class:`smcarm.Controller` as a robot's loop would drive it.

``[plant] engine = "mujoco"`` in a scenario makes :func:`smcarm.simulate` call
:func:`simulate_mujoco`: the robot's URDF is loaded into MuJoCo (visual and collision elements
stripped, so no mesh file is read; fixed base; the joints smcarm locks made fixed; gravity from
the robot spec; joint damping, armature, friction loss, joint limits and contacts off), MuJoCo
steps at ``simulation.dt`` with its own integrator (``[plant] integrator``: ``"RK4"``,
``"implicitfast"``, ``"Euler"`` or ``"implicit"``), and the controller runs every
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

from smcarm.analysis.result import Result
from smcarm.controller import Controller
from smcarm.engine.deployment import difference_velocity, measure
from smcarm.engine.prepare import DIVERGENCE_BOUND
from smcarm.errors import ScenarioError, SimulationDiverged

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


def simulate_mujoco(scenario) -> Result:
    """Run one closed loop with MuJoCo as the plant and :class:`smcarm.Controller` in the loop.

    Parameters
    ----------
    scenario : Scenario
        With a URDF robot; ``scenario.plant.integrator`` names MuJoCo's integrator.

    Returns
    -------
    Result
        Same fields as :func:`smcarm.simulate`, sampled every ``dt``; ``qdd`` is MuJoCo's
        acceleration at each sample under the force then applied.

    Raises
    ------
    ScenarioError
        MuJoCo missing, the robot not a URDF one, a URDF MuJoCo cannot load, a control period
        that is not a whole number of steps.
    SimulationDiverged
        If the state leaves :data:`smcarm.engine.simulator.DIVERGENCE_BOUND`.

    Notes
    -----
    A law with states under ``deployment.acceleration = "plant"`` gets MuJoCo's ``q̈`` at the
    control instant under the torque just computed, as smcarm's sampled mode does (``update`` is
    called once for the torque, the state restored, and called again with that ``q̈``). A real
    loop has no plant acceleration; name an estimator (``"levant"``, ``"filtered_difference"``).
    """
    from smcarm.engine.prepare import finish, prepare

    p = prepare(scenario)
    return finish(p, run_mujoco(p))


def run_mujoco(p) -> dict[str, np.ndarray]:
    """The MuJoCo plant's closed loop of a prepared run (:func:`smcarm.engine.prepare.prepare`):
    its records, as :func:`smcarm.engine.simulator.run_prepared` gives them (``fric`` and ``dist``:
    the generalized force applied at each sample) plus the reference ``q_ref``, ``dq_ref``,
    ``ddq_ref`` sampled at the sample times. The controller runs with the prepared run's
    deployment (``[simulation] saturate`` folded into its torque limit), so the applied torque
    is clipped exactly as on the smcarm plant."""
    sc = p.scenario
    opt = sc.sim
    plant = sc.plant
    mp = MujocoPlant(plant.model, opt.dt, getattr(plant, "integrator", "RK4"), sc.source)
    t = p.t
    hold = p.hold or 1  # a continuous-time scenario's controller runs at dt
    P = hold * opt.dt if p.hold == 0 else opt.control_period
    n = sc.n
    qr, dqr, ddqr = (np.ascontiguousarray(a, dtype=float) for a in sc.reference.sample(t))
    dep = p.deployment
    ctrl = Controller(sc.law, sc.gains, sc.nominal, P, dep)
    dep_i, dep_f = dep.pack(n, P)
    noise = p.noise if p.hold else dep.noise(n, (len(t) - 1) // hold + 1)
    needs_qdd = ctrl.needs_acceleration
    q0 = qr[0] + sc.q0_offset
    dq0 = dqr[0] * 0.0 + sc.dq0
    mp.set_state(q0, dq0)
    ctrl.reset(q0, 0.0)
    rec = p.records()
    rec.pop("err")  # MuJoCo integrates: smcarm has no local error estimate of its steps
    T_q, T_dq, T_tau, T_qdd, T_z = rec["q"], rec["dq"], rec["tau"], rec["qdd"], rec["z"]
    qm, dqm, vel = np.empty(n), np.empty(n), np.zeros((2, n))
    tau = np.zeros(n)
    qmax, dqmax = DIVERGENCE_BOUND
    for k in range(len(t)):
        q, dq = mp.state()
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(dq))
                and np.max(np.abs(q)) <= qmax and np.max(np.abs(dq)) <= dqmax):
            j = max(k - 1, 0)
            raise SimulationDiverged(t[j], T_q[j], T_dq[j], label=p.label)
        T_z[k] = ctrl.state.z  # the states the torque of this instant is computed from
        ext0 = external_force(plant, t[k], dq)
        if k % hold == 0:
            measure(q, dq, noise, k // hold, dep_f, qm, dqm)
            difference_velocity(qm, dqm, vel, k == 0, P, dep_i, dep_f)
            if needs_qdd:  # the plant's q̈ under the new torque, as the sampled simulator
                saved = ctrl.get_state()
                tau = ctrl.update(t[k], qm, dqm, qr[k], dqr[k], ddqr[k], np.zeros(n)).copy()
                mp.apply(tau - ext0)
                qdd_k = mp.acceleration()
                ctrl.set_state(saved)
                tau = ctrl.update(t[k], qm, dqm, qr[k], dqr[k], ddqr[k], qdd_k).copy()
            else:
                tau = ctrl.update(t[k], qm, dqm, qr[k], dqr[k], ddqr[k]).copy()
        T_q[k], T_dq[k], T_tau[k] = q, dq, tau
        mp.apply(tau - ext0)
        T_qdd[k] = mp.acceleration()
        if k < len(t) - 1:
            # τ_d at the step's midpoint: MuJoCo holds qfrc_applied over the step
            mp.apply(tau - external_force(plant, t[k] + 0.5 * opt.dt, dq))
            mp.step()
    rec.update(q_ref=qr, dq_ref=dqr, ddq_ref=ddqr)
    return rec
