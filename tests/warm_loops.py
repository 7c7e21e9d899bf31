"""Compile the given (shipped scenario, law) loops into the test run's shared cache: a 2 ms run
each, and for an entry marked ``*batch`` a batch of two such runs too (the model kind's
``loop_batch``, which Monte Carlo chunks and robust tuning trials call: once per model kind, not
per law). Called by conftest.py as the test workers start; a law the scenario file does not
hold is a KeyError, which conftest shows as a warning."""

import json
import sys
import warnings

import smcarm
from smcarm.engine.batch import run_batch
from smcarm.engine.prepare import prepare
from smcarm.scenario import load_scenarios, shipped_path

warnings.simplefilter("ignore")
for name, law in json.loads(sys.argv[1]):
    law, batch, _ = law.partition("*batch")
    sc = {s.law.key: s for s in load_scenarios(shipped_path(name))}[law]
    sc = sc.with_sim(t_end=0.002, window=(0.0, 0.002))
    smcarm.simulate(sc)
    if batch:
        run_batch([prepare(sc), prepare(sc)])
