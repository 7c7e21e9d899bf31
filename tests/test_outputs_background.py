"""Figures drawn in a background process (outputs/background.py): the same bytes as drawn in
place, written by the main process into its folder's manifest, and drawn in place when the
worker is gone."""

from __future__ import annotations

import json
import os
import signal

import pytest

import smcarm
from smcarm.outputs.background import FigureWorker
from smcarm.outputs.figures import paper_figures
from smcarm.outputs.folders import figure_options, output_folder


@pytest.fixture(scope="module")
def results():
    return [smcarm.simulate(sc.with_sim(t_end=1.0, window=(0.0, 1.0)))
            for sc in smcarm.paper_scenarios(1)[:2]]


def _draw(tmp_path, name, results, enabled, kill=False):
    out = tmp_path / name
    with FigureWorker(enabled) as figs, figure_options(("png", "svg"), 60), \
            output_folder(out, False) as folder:
        drawing = figs.draw(paper_figures, results, 1, folder)
        if kill:  # the worker dies with the task in its queue
            os.kill(figs._proc.pid, signal.SIGKILL)
        paths = figs.write(drawing)
        assert (figs._proc is None) == (kill or not enabled)  # noticed, and drawn here
    return out, paths


@pytest.fixture(scope="module")
def in_place(tmp_path_factory, results):
    return _draw(tmp_path_factory.mktemp("figures"), "inplace", results, False)


def test_background_figures_are_the_bytes_drawn_in_place(tmp_path, results, in_place):
    a, pa = _draw(tmp_path, "worker", results, True)
    b, pb = in_place
    assert [p.name for p in pa] == [p.name for p in pb] and len(pa) == 8
    files = sorted(p.name for p in a.iterdir() if p.suffix in (".png", ".svg"))
    assert len(files) == 16  # eight figures, two formats
    for name in files:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    listed = json.loads((a / "manifest.json").read_text())["files"]
    assert set(files) <= set(listed)  # the main process wrote and recorded every one


def test_a_killed_worker_leaves_the_drawing_to_the_main_process(tmp_path, results, in_place):
    a, pa = _draw(tmp_path, "killed", results, True, kill=True)
    b, _ = in_place
    assert len(pa) == 8
    for p in pa:
        assert (a / p.name).read_bytes() == (b / p.name).read_bytes()


def test_a_script_without_a_main_guard_is_not_run_again(tmp_path):
    """The worker imports smcarm only: a user's unguarded script that draws in the background
    runs once (a spawned multiprocessing worker would import it again)."""
    import subprocess
    import sys

    script = tmp_path / "user_script.py"
    script.write_text(
        "import pathlib, smcarm\n"
        "from smcarm.outputs.background import FigureWorker\n"
        "from smcarm.outputs.figures import paper_figures\n"
        "pathlib.Path(__file__).with_suffix('.log').open('a').write('ran\\n')\n"
        "res = [smcarm.simulate(smcarm.paper_scenario(1, 'ctc').with_sim(t_end=0.05))]\n"
        "with FigureWorker(True) as figs:\n"
        "    d = figs.draw(paper_figures, res, 1, pathlib.Path(__file__).parent)\n"
        "    assert figs._proc is not None\n"
        "    print(len(figs.write(d)))\n")
    p = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                       timeout=300, cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert p.stdout.split() == ["8"]
    assert (tmp_path / "user_script.log").read_text() == "ran\n"


def test_an_error_in_the_worker_is_raised_in_the_main_process(tmp_path):
    with FigureWorker(True) as figs:
        d = figs.draw(paper_figures, [], 1, tmp_path)  # no results: the drawing fails
        with pytest.raises(IndexError):
            figs.write(d)
        assert figs._proc is not None  # the worker lives on
