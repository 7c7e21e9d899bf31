"""A track's anytime curves in ``anytime.csv``: written as their steps, read back whole."""

from __future__ import annotations

import math

import numpy as np
import pytest

from smcarm.studies.bench.results import _curves, curve_steps

NAN = math.nan


@pytest.mark.parametrize("curve", [
    [NAN, NAN, 3.0, 3.0, 2.0, 2.0, 2.0, 1.0],  # feasible from the third trial
    [5.0, 5.0, 5.0],  # never improved
    [NAN, NAN],  # never feasible: no row
    [4.0, 3.0, 2.0, 1.0],  # improved every trial: a row each
    [],
])
def test_anytime_steps_write_and_read_back_to_the_bit(tmp_path, curve):
    steps = curve_steps(curve)
    # a row where the best first exists or changes, and nowhere else
    want = [(k, v) for k, v in enumerate(curve) if not math.isnan(v)
            and (k == 0 or math.isnan(curve[k - 1]) or v != curve[k - 1])]
    assert steps == want
    f = tmp_path / "anytime.csv"
    f.write_text("law,seed,trial,best\n" + "".join(f"ctc,3,{k + 1},{v!r}\n" for k, v in steps))
    back = _curves(f, len(curve)).get("ctc", {}).get(3, [NAN] * len(curve))
    assert np.array_equal(back, curve, equal_nan=True)


def test_a_file_with_a_row_per_trial_reads_the_same(tmp_path):
    """The first boards wrote every trial's best; they read back as they were."""
    curve = [NAN, 3.0, 3.0, 1.5]
    f = tmp_path / "anytime.csv"
    f.write_text("law,seed,trial,best\n" + "".join(
        f"pdg,0,{k + 1},{'' if math.isnan(v) else repr(v)}\n" for k, v in enumerate(curve)))
    assert np.array_equal(_curves(f, 4)["pdg"][0], curve, equal_nan=True)
