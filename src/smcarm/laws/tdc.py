"""Time-delay control (TDC): the model-free industrial baseline.

Per joint ``i``, with ``e = q − q_ref``:

``τ = τ(t − L) + M̄ (q̈_ref − K_d ė − K_p e − q̈(t − L))``

K. Youcef-Toumi and O. Ito, "A time delay controller for systems with unknown dynamics", ASME J.
Dyn. Syst. Meas. Control 112(1) (1990); T. C. Hsia and L. S. Gao, "Robot manipulator control
using decentralized linear time-invariant time-delayed joint controllers", Proc. IEEE ICRA (1990).
The unknown dynamics ``N = τ − M̄ q̈`` (all of ``M(q) − M̄``, ``C q̇``, ``G``, friction and
disturbance) are estimated by their value one delay ``L`` ago, ``N̂ = τ(t−L) − M̄ q̈(t−L)``, and
``τ = M̄ v + N̂`` with ``v = q̈_ref − K_d ė − K_p e``. The only model is the constant diagonal
``M̄`` (a gain per joint); ``M̂``, ``ĥ`` are not used. When ``N`` changes little over ``L``, the
error follows ``ë + K_d ė + K_p e = 0``; exactly, at a sample, ``ë + K_d ė + K_p e = (q̈ −
q̈(t−L)) − M̄⁻¹ (τ − τ(t−L))`` (the estimate's error). The estimate's error
``N − N̂`` is carried from one sample to the next by ``I − M̄ M(q)⁻¹``, so the eigenvalues of
``M̄ M⁻¹`` must lie in ``(0, 2)`` (the condition ``‖I − M⁻¹ M̄‖ < 1`` of the TDC literature):
for a diagonally dominant arm ``0 < M̄_ii < 2 M_ii``, but a coupled arm needs less (Panda's
smallest ``M_ii`` as ``M̄`` gives an eigenvalue of 30). :func:`safe_mbar` picks a ``M̄`` with
eigenvalues at most 1 along given configurations.

Internal states, per joint: the previous torque ``τ(t−L)`` and acceleration ``q̈(t−L)``. The
acceleration is ``zdot``'s ``qdd`` (the plant's, or the estimate of ``[deployment]
acceleration``) and the torque is the law's own command (it cannot see the actuator's output).
Both follow ``ż = (x − z) / L``:

* sampled mode (``control_period = P``): one Euler step per period gives
  ``z ← z + (P/L)(x − z)``, so with ``L = P`` the states are exactly the previous sample's
  torque and acceleration, the discrete law above; ``L > P`` low-pass filters the estimate;
  ``L < P`` is refused (:func:`check_run`): the step overshoots (``P/L > 1``) and diverges
  for ``P/L > 2``;
* continuous mode: a first-order lag of time constant ``L`` stands for the delay (the ODE has
  no memory of ``x(t − L)``). Then ``N̂ = τ_prev − M̄ q̈_prev`` obeys
  ``dN̂/dt = −(M̄ M⁻¹ / L)(N̂ − N)``: stable for any positive ``M̄``, at rates up to
  ``λ_max(M̄ M⁻¹) / L``, which a fixed-step explicit integrator must resolve
  (``h λ_max / L`` inside its stability region, about 3 for RK4 and DP5).

The states start at zero: the first torque is ``M̄ v``.
"""

import warnings

import numpy as np

from smcarm._jit import kernel
from smcarm.errors import ScenarioError
from smcarm.laws.base import ControlLaw, LawWarning, Param, blocks, gain_rows

PARAMS = (
    Param("mbar", "constant diagonal inertia M̄ of the estimate [kg·m²]", unit="kg·m²",
          tune=(1e-3, 10.0)),
    Param("kp", "proportional gain K_p of the error dynamics [1/s²]", unit="1/s²",
          tune=(1.0, 1e5)),
    Param("kd", "derivative gain K_d of the error dynamics [1/s]", unit="1/s",
          tune=(0.1, 1e3)),
    Param("L", "delay L of the estimate, at least the control period in sampled mode (L = P: "
          "the exact previous sample), a lag time constant in continuous mode [s]", unit="s",
          default=1e-3),
)
MBAR, KP, KD, L = gain_rows(PARAMS)

#: Two internal states per joint: the previous torque and the previous acceleration.
STATES = ("tau_prev", "qdd_prev")
TAU, ACC = blocks(STATES)


@kernel
def torque(t, e, de, qdd_ref, z, Mh, hh, g, w, out):
    """``τ = τ(t−L) + M̄ (q̈_ref − K_d ė − K_p e − q̈(t−L))`` (signature in
    :mod:`smcarm.laws.base`)."""
    n = e.shape[0]
    for i in range(n):
        v = qdd_ref[i] - g[KD, i] * de[i] - g[KP, i] * e[i]
        out[i] = z[TAU * n + i] + g[MBAR, i] * (v - z[ACC * n + i])


@kernel
def zdot(t, e, de, qdd_ref, qdd, z, g, w, out):
    """``ż = (x − z) / L`` for ``x`` = the torque (recomputed from the same inputs) and the
    acceleration ``qdd``."""
    n = e.shape[0]
    for i in range(n):
        v = qdd_ref[i] - g[KD, i] * de[i] - g[KP, i] * e[i]
        r = 1.0 / g[L, i]
        out[TAU * n + i] = r * g[MBAR, i] * (v - z[ACC * n + i])   # (τ − τ_prev) / L
        out[ACC * n + i] = r * (qdd[i] - z[ACC * n + i])


#: Laws whose M̄ warning this process has given (it is said once, not once per trial).
_WARNED: set[str] = set()


def check_run(law, g, period, nominal, q0, source=None) -> None:
    """TDC's checks of a run before it starts (``ControlLaw.validate``).

    Sampled mode (``period > 0``) only: there ``N̂`` is built from samples, so

    * a delay ``L`` shorter than the control period is refused: the law's lag would ask for
      a sample that does not exist yet, and the Euler update ``z ← z + (P/L)(x − z)``
      overshoots (``P/L > 1``; ``P/L > 2`` diverges);
    * the stability condition ``0 < M̄ < 2 M(q)`` (eigenvalues of ``M̄ M⁻¹`` in ``(0, 2)``) is
      checked against the controller's nominal model at ``q0`` (skipped when ``q0`` is None).
      A failure is a :class:`~smcarm.laws.base.LawWarning`, not an error: ``M̂`` is the
      controller's model at one configuration, not the plant along the path.

    Continuous mode has neither condition (the lag's ``N̂`` is stable for every positive
    ``M̄``; module docstring).

    Raises
    ------
    ScenarioError
        ``L`` below the control period, naming ``laws.<law>.L``.
    """
    if not period > 0:
        return
    row = law.row("L")
    short = np.flatnonzero(g[row] < period * (1.0 - 1e-9))
    if short.size:
        raise ScenarioError(f"expected the delay L >= the control period {period:g} s (L = P: "
                            f"the previous sample), got {g[row, short[0]]:g} s: a shorter "
                            "delay asks for a sample that does not exist yet",
                            source, f"laws.{law.key}.L")
    if q0 is None:
        return
    M = np.asarray(nominal.mass_matrix(np.asarray(q0, dtype=float)), dtype=float)
    # M̄ M⁻¹ is similar to the symmetric M^(-1/2) M̄ M^(-1/2): real eigenvalues
    lam = np.linalg.eigvals(g[law.row("mbar")][:, None] * np.linalg.inv(M)).real
    if not (lam.min() > 0.0 and lam.max() < 2.0) and law.key not in _WARNED:
        _WARNED.add(law.key)  # once per process: a tuning study tries many M̄
        warnings.warn(f"{law.label}: M̄ breaks the TDC stability condition 0 < M̄ < 2 M̂(q0) "
                      f"(eigenvalues of M̄ M̂⁻¹ in [{lam.min():.3g}, {lam.max():.3g}], "
                      "expected inside (0, 2)); tdc.safe_mbar picks a M̄ that meets it (said once "
                      "per process)",
                      LawWarning, stacklevel=2)


LAW = ControlLaw("tdc", "TDC", PARAMS, STATES, torque, zdot,
                 "Youcef-Toumi and Ito (1990); Hsia and Gao (1990)", reads=("qdd",),
                 validate=check_run)


def safe_mbar(mass_matrix, qs) -> np.ndarray:
    """A ``M̄`` on the safe side of the stability condition: the smallest ``M_ii`` over the
    configurations ``qs`` per joint, scaled down (all joints alike) until the largest eigenvalue
    of ``M̄ M(q)⁻¹`` over ``qs`` is at most 1.

    Parameters
    ----------
    mass_matrix : callable
        ``mass_matrix(q) -> M(q)`` (n × n), e.g. ``model.mass_matrix``.
    qs : array_like (K, n)
        Configurations along the task (samples of the reference).

    Returns
    -------
    ndarray (n,)
        The diagonal of ``M̄``, a value for the ``mbar`` gain.
    """
    Ms = [np.asarray(mass_matrix(q), dtype=float) for q in np.atleast_2d(qs)]
    d = np.min([np.diag(M) for M in Ms], axis=0)
    lam = max(float(np.linalg.eigvals(d[:, None] * np.linalg.inv(M)).real.max()) for M in Ms)
    return d / max(1.0, lam)
