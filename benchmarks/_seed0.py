"""The bench's own tuning study of seed 0 on one track, timed: what bench_exact_stop.py and
bench_lazy_draws.py run under their variants (not a benchmark itself)."""

from __future__ import annotations

import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import optuna

from smcarm.laws import get_law
from smcarm.studies.bench import load_suite
from smcarm.studies.bench.runner import _track_document, _tune_one
from smcarm.studies.bench.suite import with_tracks
from smcarm.studies.tuning import open_storage


def seed0_study(suite, track, key: str, folder: Path):
    """``(seconds, tune result, Optuna trials)`` of ``smcarm bench``'s study of seed 0 of law
    ``key`` on ``track``, in ``folder`` (new)."""
    law = get_law(key)
    doc = _track_document(track, law, suite)
    folder.mkdir(parents=True)
    url = f"journal:{folder / 'j.journal'}"
    t0 = time.perf_counter()
    res = _tune_one(suite, track, law, doc, 0, folder, url, False, 1)
    seconds = time.perf_counter() - t0
    st = optuna.load_study(study_name=f"{suite.name}/{track.name}/{key}/seed0",
                           storage=open_storage(url))
    return seconds, res, st.trials


def pairs(spec: str) -> Iterator[tuple[object, object, str, Path]]:
    """``(suite, track, law, folder)`` of each ``track:law`` of ``spec`` (comma-separated), on
    the default suite restricted to that track, with a temporary folder for its studies."""
    base = load_suite(None)
    with tempfile.TemporaryDirectory() as d:
        for i, pair in enumerate(spec.split(",")):
            name, key = pair.split(":")
            suite = with_tracks(base, [name])
            yield suite, suite.tracks[0], key, Path(d) / str(i)
