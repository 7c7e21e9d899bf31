"""Result.save / smcarm.load_result: a bit-for-bit NPZ round trip with signal names and units."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

import smcarm
from conftest import same_metrics
from smcarm.result import SIGNALS


def _short(sc, t_end=0.3):
    return dataclasses.replace(sc.with_sim(t_end=t_end), window=(0.0, t_end))


def _assert_same(a, b):
    for f in dataclasses.fields(a):
        va, vb = getattr(a, f.name), getattr(b, f.name)
        if isinstance(va, np.ndarray) or isinstance(vb, np.ndarray):
            assert va.dtype == vb.dtype and va.shape == vb.shape, f.name
            assert np.array_equal(va, vb, equal_nan=True), f.name  # err is NaN at t = 0
        else:
            assert va == vb, f.name


def test_round_trip_bit_for_bit(tmp_path, case1_scenarios):
    res = smcarm.simulate(_short(case1_scenarios["biftsmc"]))
    p = res.save(tmp_path / "r.npz")
    back = smcarm.load_result(p)
    _assert_same(res, back)
    assert same_metrics(back.metrics(), res.metrics())


def test_file_holds_named_arrays_and_metadata(tmp_path, case1_scenarios):
    res = smcarm.simulate(_short(case1_scenarios["ctc"]))
    res.save(tmp_path / "r.npz")
    with np.load(tmp_path / "r.npz") as npz:  # readable with NumPy alone, no pickle
        meta = json.loads(str(npz["metadata"][()]))
        assert np.array_equal(npz["tau"], res.tau) and np.array_equal(npz["t"], res.t)
        names = set(npz.files)
    assert names == {"metadata", *SIGNALS}
    assert meta["controller"] == "CTC" and meta["scenario"] == "paper-case1"
    assert meta["window"] == [0.0, 0.3] and meta["task_labels"] == ["x", "y"]
    assert meta["signals"]["tau"]["unit"] == "N m" and meta["signals"]["q"]["unit"] == "rad"
    assert meta["signals"]["q"]["shape"] == list(res.q.shape)


def test_joint_space_run_has_no_task_arrays(tmp_path):
    d = smcarm.Result(t=np.arange(3.0), q=np.ones((3, 2)), dq=np.zeros((3, 2)),
                      q_ref=np.ones((3, 2)), dq_ref=np.zeros((3, 2)), ddq_ref=np.zeros((3, 2)),
                      tau=np.full((3, 2), 0.1), qdd=np.zeros((3, 2)), z=np.zeros((3, 0)),
                      x=None, x_ref=None, controller="SMC", scenario="s", window=(0.0, 2.0),
                      task_labels=("x", "y", "z"))
    back = smcarm.load_result(d.save(tmp_path / "j.npz"))
    _assert_same(d, back)


def test_not_a_result_is_one_line(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(smcarm.SmcarmError, match="bad.npz: not a saved smcarm result"):
        smcarm.load_result(bad)
    np.savez(tmp_path / "other.npz", a=np.ones(2))
    with pytest.raises(smcarm.SmcarmError, match="other.npz"):
        smcarm.load_result(tmp_path / "other.npz")
