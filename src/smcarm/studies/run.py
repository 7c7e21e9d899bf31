"""``smcarm run``: one scenario file's controllers run and written into one output folder."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from smcarm.engine.prepare import task_labels
from smcarm.outputs.folders import (
    figure_files,
    figure_options,
    figure_suffix,
    output_folder,
)
from smcarm.scenario.core import Scenario
from smcarm.studies.comparison import (
    Comparison,
    _progress,
    _save_timeseries,
    compare,
    write_provenance,
)

#: The files ``smcarm run`` writes at the top of its folder, besides its figures and
#: ``timeseries/<law key>.npz``.
RUN_FILES = ("metrics.csv", "report.md", "run.json", "scenario.toml")
#: Its figures' stems (``path`` only for a task-space reference), in the formats being written.
RUN_FIGURES = ("overview", "torque", "path")


def run_file(scenarios: Sequence[Scenario], out_dir: str | Path, force: bool = False,
             progress: bool = True, formats: Sequence[str] | None = None,
             dpi: int | None = None, command: Sequence[str] | None = None) -> Comparison:
    """Run one scenario file's controllers and write what they produced into ``out_dir``.

    ``metrics.csv``, figures (``overview``, ``torque``, ``path``; in ``formats`` at ``dpi``),
    ``timeseries/<controller key>.npz`` (:meth:`Result.save`), ``report.md``, ``run.json``,
    ``scenario.toml`` (the resolved scenario) and ``manifest.json``.
    """
    from smcarm.outputs.figures import path_figure, plot_comparison, torque_figure
    from smcarm.outputs.report import write_run_report

    def claims():  # in the formats of figure_options
        stems = [s for s in RUN_FIGURES if s != "path" or task_labels(scenarios[0])]
        return [*RUN_FILES, *(f"timeseries/{sc.law.key}.npz" for sc in scenarios),
                *figure_files(stems)]

    with figure_options(formats, dpi), output_folder(out_dir, force, claims=claims()) as out:
        write_provenance(out, {"run": scenarios}, command)
        with _progress(len(scenarios), progress) as bar:
            comp = compare(scenarios, bar)
        figures = []
        comp.write_csv(out / "metrics.csv")  # every controller has a row, whatever its status
        _save_timeseries(out, comp, scenarios)
        if comp.results:
            plot_comparison(comp.results, out / "overview.png", title=comp.name)
            torque_figure(comp.results, f"{comp.name}: control inputs", out / "torque.png")
            figures = ["overview", "torque"]
            x = comp.results[0].x
            if x is not None and x.shape[1] == 2:
                path_figure(comp.results, f"{comp.name}: end-effector path", out / "path.png")
                figures.append("path")
            elif x is not None and x.shape[1] == 3:
                from smcarm.outputs.figures import path_figure_3d

                path_figure_3d(comp.results, f"{comp.name}: end-effector path",
                               out / "path.png")
                figures.append("path")
        write_run_report(out / "report.md", comp, [f"{f}{figure_suffix()}" for f in figures])
    return comp
