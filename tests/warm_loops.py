"""Compile the given (shipped scenario, law) loops into the test run's shared cache: a 2 ms run
each, and for an entry marked ``*batch`` a batch of two such runs too (the model kind's
``loop_batch``, which Monte Carlo chunks and robust tuning trials call: once per model kind, not
per law). A law that the scenario file does not hold runs on the file's CTC scenario at the
default suite's start gains (as the bench starts it). Called by conftest.py as the test workers
start."""

import json
import sys
import warnings

import smcarm
from smcarm.engine.batch import run_batch
from smcarm.engine.prepare import prepare
from smcarm.laws import get_law
from smcarm.scenario import load_scenarios, shipped_path
from smcarm.studies.bench import load_suite
from smcarm.studies.bench.suite import start_gains

warnings.simplefilter("ignore")
suite = load_suite()
for name, law in json.loads(sys.argv[1]):
    law, batch, _ = law.partition("*batch")
    base, _, obs = law.partition("+")
    have = {s.law.key: s for s in load_scenarios(shipped_path(name))}
    sc = have.get(base) or have["ctc"].with_law(base, **start_gains(get_law(base), suite))
    if obs:
        gain = {"l": 50.0} if obs == "ndob" else {"omega0": 50.0}
        sc = sc.with_law(law, **sc.gains_input, **gain)
    sc = sc.with_sim(t_end=0.002, window=(0.0, 0.002))
    smcarm.simulate(sc)
    if batch:
        run_batch([prepare(sc), prepare(sc)])
