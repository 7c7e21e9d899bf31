"""Gain tuning with Optuna: every law searched with the same budget and the same effort.

:func:`tune` searches one law's gains on one scenario file; :func:`compare_tuned` tunes every law
of the file under the same torque and chattering budget and the same number of trials, so that a
comparison says something about the laws rather than about hand-picked gains (docs/tuning.md).

* **Search space**: each gain's declared range (``Param.tune``, log scale where ``Param.log``);
  gains without a range (redundant margins such as ``nu``, safeguards such as ``e_floor``) keep
  the scenario's value unless a space file asks for them (:func:`load_space`). One value per gain,
  shared by every joint.
* **Objective**: the RMS tracking error over the scenario's metrics window, ``e_joint`` =
  ``sqrt(mean_i e_i²)`` over joints [rad] or ``e_task`` = the same over task coordinates [m].
  ``robust = RUNS`` scores its 95th percentile over ``RUNS`` draws of the file's ``[random]``
  table, drawn exactly as :mod:`smcarm.studies.montecarlo` draws campaign runs ``0 … RUNS-1``
  with the
  tuning seed, so every trial sees the same draws.
* **Constraints** (Optuna constraints, not penalties; a value ``≤ 0`` is met):
  ``max_i peak|τ_i| / limit_i − 1`` (limit: ``budget["tau_max"]``, else the robot's torque
  limit), ``tv_tau / budget["tv_tau"] − 1``, and ``0``/``1`` for the run status (``ok`` or not;
  a diverged run is not ok). With ``robust`` the worst draw counts.
* **Pruning**: a trial first simulates the first :data:`PREFIX` of the run. The peak torque and
  the total variation over the part of the window it covers can only grow with the rest of the
  run, so a prefix that already breaks the budget (or is lost or diverged) proves the trial
  infeasible: it is stopped there (state ``PRUNED``) without the full run.
* **Storage**: Optuna's journal file ``DIR/study.journal`` unless ``storage`` names another
  (an SQLAlchemy URL such as ``sqlite:///PATH`` or ``postgresql+psycopg2://…``, ``journal:PATH``);
  the study is the record, so a killed study resumes and several processes (``workers``, or
  other machines on a shared server) work on one study. The sampler works on an in-memory copy
  and the storage gets one write per finished trial.
* **Determinism**: the TPE sampler is seeded, trial 0 is the scenario's own gains, and runs are
  deterministic, so the same seed with one worker gives the same trial sequence.
"""

from smcarm.studies.tuning.compare import compare_tuned
from smcarm.studies.tuning.objective import PREFIX, Evaluation, Problem, run_fields
from smcarm.studies.tuning.report import TuneResult, pareto_front
from smcarm.studies.tuning.space import (
    BUDGET_KEYS,
    OBJECTIVES,
    Dim,
    load_space,
    parse_budget,
    search_space,
)
from smcarm.studies.tuning.storage import open_storage, trial_info
from smcarm.studies.tuning.study import TUNE_FILES, NoFeasibleTrial, tune
from smcarm.studies.tuning.tuned_toml import relocate_text, replace_controllers, replace_laws

__all__ = ["BUDGET_KEYS", "OBJECTIVES", "PREFIX", "TUNE_FILES", "Dim", "Evaluation",
           "NoFeasibleTrial", "Problem", "TuneResult", "compare_tuned", "load_space",
           "open_storage", "pareto_front", "parse_budget", "relocate_text", "replace_controllers",
           "replace_laws", "run_fields", "search_space", "trial_info", "tune"]
