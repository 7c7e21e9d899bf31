"""Figures drawn in a background process (outputs/background.py): the same bytes as drawn in
place, written by the main process into its folder's manifest, and drawn in place when the
worker is gone."""

from __future__ import annotations

import json
import os
import signal
import time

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
        if kill:  # the worker is up, then killed: the pool breaks before the drawing
            figs._pool.submit(int).result(timeout=60)
            pid = next(iter(figs._pool._processes))
            os.kill(pid, signal.SIGKILL)
            time.sleep(1.0)  # the pool's manager notices the death
        drawing = figs.draw(paper_figures, results, 1, folder)
        paths = figs.write(drawing)
        if kill:
            assert figs._pool is None  # noticed, and drawn here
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
