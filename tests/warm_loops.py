"""Compile the given (shipped scenario, law) loops into the test run's shared cache: a 2 ms run
each. Called by conftest.py before the test workers start."""

import json
import sys
import warnings

import smcarm
from smcarm.scenario import load_scenarios, shipped_path

warnings.simplefilter("ignore")
for name, law in json.loads(sys.argv[1]):
    base, _, obs = law.partition("+")
    sc = next(s for s in load_scenarios(shipped_path(name)) if s.law.key == base)
    if obs:
        gain = {"l": 50.0} if obs == "ndob" else {"omega0": 50.0}
        sc = sc.with_law(law, **sc.gains_input, **gain)
    smcarm.simulate(sc.with_sim(t_end=0.002, window=(0.0, 0.002)))
