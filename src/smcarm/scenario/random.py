"""The ``[random]`` table of a scenario file: which quantities are drawn, from which
distributions, and how one draw is applied to a scenario. Monte Carlo campaigns
(:mod:`smcarm.studies.montecarlo`) and robust tuning (:mod:`smcarm.studies.tuning`) draw the
same way, so a tuning study and a campaign with the same seed see the same draws.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from smcarm.errors import ScenarioError, show
from smcarm.plant.terms import Friction

DISTRIBUTIONS = {"uniform": ("low", "high"), "normal": ("mean", "std"),
                 "lognormal": ("mean", "sigma")}


_VECTOR_QUANTITIES = ("plant.friction.viscous", "plant.friction.coulomb", "plant.friction.sine",
                      "plant.disturbance.offset", "initial.q_offset", "initial.dq",
                      "deployment.noise_q", "deployment.noise_dq")


_SINE = re.compile(r"^plant\.disturbance\.sine\[(\d+)\]\.(amplitude|frequency|phase)$")


@dataclass(frozen=True)
class RandomEntry:
    """One random quantity: its dotted name, distribution and parameters (per joint)."""

    name: str
    dist: str
    a: np.ndarray
    b: np.ndarray
    size: int  # 1 for a scalar quantity, n for a per-joint one

    def columns(self) -> list[str]:
        """Its column names in ``runs.csv`` (``name`` or ``name[i]`` per joint)."""
        return [self.name] if self.size == 1 else [f"{self.name}[{i}]" for i in range(self.size)]

    def draw(self, rng: np.random.Generator) -> np.ndarray:
        """One draw (shape ``(size,)``) from ``rng``."""
        if self.dist == "uniform":
            return rng.uniform(self.a, self.b)
        if self.dist == "normal":
            return rng.normal(self.a, self.b)
        return rng.lognormal(self.a, self.b)


def parse_random(table, n: int, n_sines: int, source: str) -> list[RandomEntry]:
    """Validate a ``[random]`` table; errors name the file and the dotted field."""
    if not isinstance(table, dict) or not table:
        raise ScenarioError("expected a non-empty table [random] of distributions", source,
                            "random")
    out = []
    for name, spec in table.items():
        field = f"random.{name}"
        m = _SINE.match(name)
        if name == "nominal.scale":
            size = 1
        elif name in _VECTOR_QUANTITIES:
            size = n
        elif m:
            if int(m.group(1)) >= n_sines:
                raise ScenarioError(f"the scenario has {n_sines} disturbance sine term(s)",
                                    source, field)
            size = n
        else:
            raise ScenarioError("unknown random quantity; expected nominal.scale, "
                                f"{', '.join(_VECTOR_QUANTITIES)} or "
                                "plant.disturbance.sine[k].amplitude|frequency|phase", source,
                                field)
        if not isinstance(spec, dict):
            raise ScenarioError("expected a table {dist = ..., ...}", source, field)
        dist = spec.get("dist")
        if dist not in DISTRIBUTIONS:
            raise ScenarioError(f"expected dist one of {sorted(DISTRIBUTIONS)}, got {show(dist)}",
                                source, f"{field}.dist")
        keys = DISTRIBUTIONS[dist]
        for k in spec:
            if k != "dist" and k not in keys:
                raise ScenarioError(f"unknown key; {dist} takes {list(keys)}", source,
                                    f"{field}.{k}")
        vals = []
        for k in keys:
            v = spec.get(k)
            f = f"{field}.{k}"
            if isinstance(v, bool) or v is None:
                raise ScenarioError("missing required number", source, f)
            if isinstance(v, int | float):
                arr = np.full(size, float(v))
            elif (isinstance(v, list) and size > 1 and len(v) == size
                  and all(isinstance(x, int | float) and not isinstance(x, bool) for x in v)):
                arr = np.asarray(v, float)
            else:
                want = "a number" if size == 1 else f"a number or a list of {size} numbers"
                raise ScenarioError(f"expected {want}, got {show(v)}", source, f)
            if not np.all(np.isfinite(arr)):
                raise ScenarioError("expected finite numbers", source, f)
            vals.append(arr)
        a, b = vals
        if dist == "uniform" and np.any(b < a):
            raise ScenarioError("expected high >= low", source, f"{field}.high")
        if dist != "uniform" and np.any(b < 0):
            raise ScenarioError(f"expected {keys[1]} >= 0", source, f"{field}.{keys[1]}")
        out.append(RandomEntry(name, dist, a, b, size))
    return out


def draw(entries: Sequence[RandomEntry], seed: int, run: int) -> tuple[dict, int]:
    """The drawn values of run ``run`` (name → array) and its sensor-noise seed."""
    ss_draw, ss_noise = np.random.SeedSequence([seed, run]).spawn(2)
    rng = np.random.default_rng(ss_draw)
    values = {e.name: e.draw(rng) for e in entries}
    return values, int(ss_noise.generate_state(1, np.uint64)[0] >> np.uint64(1))


def rescaled_nominal(sc, s: float):
    """The scenario's nominal model with its global scale ``sc.nominal_scale`` replaced by ``s``.

    A drawn ``nominal.scale`` multiplies the file's own model error: a URDF scenario's per-link
    factors (``[nominal] link_scale`` / ``link_spread``) stay, so the nominal model is
    ``scale_links(true, s × f)``, as the loader builds it, and the written ``scenario.toml``
    (global ``scale`` plus ``link_scale``) is exactly what ran. With ``s`` equal to the file's
    scale the model is the file's own, to the last bit.
    """
    model, nominal, s0 = sc.plant.model, sc.nominal, float(sc.nominal_scale)
    if s == s0:
        return nominal
    if nominal is model or np.array_equal(nominal.params, model.params):
        return model.scaled(s)
    if s0 != 1.0 and np.array_equal(nominal.params, model.scaled(s0).params):
        return model.scaled(s)
    from smcarm.robots.urdf import info, link_factors, scale_links

    if info(model) is not None:
        f = link_factors(model, nominal, s0)
        if f is not None:
            return scale_links(model, s * np.asarray(f))
    # any other nominal model: its inertial parameters scale by the ratio (M, C, G are linear)
    return nominal.scaled(s / s0)


def apply_draw(sc, values: dict, noise_seed: int, cache: dict):
    """Scenario ``sc`` with the drawn values substituted (objects not drawn are kept as they are,
    so their cached samples are reused). ``cache`` shares the drawn plant between controllers."""
    plant = cache.get("plant")
    if plant is None:
        plant = sc.plant
        fr, dist = plant.friction, plant.disturbance
        fkw = {k: values[f"plant.friction.{k}"] for k in ("viscous", "coulomb", "sine")
               if f"plant.friction.{k}" in values}
        if fkw:
            fr = replace(fr, **fkw) if isinstance(fr, Friction) else fr
        amp, freq, ph = dist.amplitude.copy(), dist.frequency.copy(), dist.phase.copy()
        changed = False
        for name, v in values.items():
            m = _SINE.match(name)
            if m:
                k, what = int(m.group(1)), m.group(2)
                {"amplitude": amp, "frequency": freq, "phase": ph}[what][k] = v
                changed = True
        offset = values.get("plant.disturbance.offset", dist.offset)
        if changed or "plant.disturbance.offset" in values:
            # replace, not rebuild: the steps (and any other term) stay as the file gives them
            dist = replace(dist, amplitude=amp, frequency=freq, phase=ph,
                           offset=np.asarray(offset, float))
        if fkw or dist is not plant.disturbance:
            plant = replace(plant, friction=fr, disturbance=dist)
        cache["plant"] = plant
    kw = {"plant": plant}
    if "nominal.scale" in values:
        s = float(values["nominal.scale"][0])
        if not s > 0:
            raise ScenarioError(f"drawn nominal.scale = {s:g} is not > 0", field="nominal.scale")
        kw["nominal"] = rescaled_nominal(sc, s)
        kw["nominal_scale"] = s
    if "initial.q_offset" in values:
        kw["q0_offset"] = np.asarray(values["initial.q_offset"], float)
    if "initial.dq" in values:
        kw["dq0"] = np.asarray(values["initial.dq"], float)
    dep = {"seed": noise_seed}
    for k in ("noise_q", "noise_dq"):
        if f"deployment.{k}" in values:
            dep[k] = np.maximum(values[f"deployment.{k}"], 0.0)  # a std below 0 means none
    kw["deployment"] = replace(sc.deployment, **dep)
    return replace(sc, **kw)
