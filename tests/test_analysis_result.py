"""Result.save / smcarm.load_result: a bit-for-bit NPZ round trip with signal names and units."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

import smcarm
from conftest import same_metrics
from smcarm.analysis.result import SIGNALS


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


def _tiny():
    return smcarm.Result(t=np.arange(3.0), q=np.ones((3, 2)), dq=np.zeros((3, 2)),
                         q_ref=np.ones((3, 2)), dq_ref=np.zeros((3, 2)),
                         ddq_ref=np.zeros((3, 2)), tau=np.full((3, 2), 0.1),
                         qdd=np.zeros((3, 2)), z=np.zeros((3, 0)), x=None, x_ref=None,
                         controller="SMC", scenario="s", window=(0.0, 2.0),
                         task_labels=("x", "y"), status="lost", status_detail="why")


def _with_meta(tmp_path, name, edit):
    """A saved result whose metadata JSON was changed by ``edit``."""
    p = _tiny().save(tmp_path / "ok.npz")
    with np.load(p) as npz:
        arrays = {k: npz[k] for k in npz.files}
    meta = json.loads(str(arrays.pop("metadata")[()]))
    meta = edit(meta)
    out = tmp_path / name
    np.savez(out, metadata=np.array(json.dumps(meta)), **arrays)
    return out


@pytest.mark.parametrize("edit, words", [
    (lambda m: [m], "no smcarm metadata"),                      # a list, not an object
    (lambda m: {k: v for k, v in m.items() if k != "window"}, "no 'window'"),
    (lambda m: {**m, "window": "0..2"}, "'window' is str"),
    (lambda m: {**m, "task_labels": [1, 2]}, "'task_labels' is list"),
    (lambda m: {**m, "controller": 3}, "'controller' is int"),
    (lambda m: {**m, "extra": [1]}, "'extra' is list"),
    (lambda m: {**m, "extra": {"status": 5}}, "'extra.status' is int"),
    (lambda m: {**m, "version": 99}, "format 99"),
])
def test_malformed_metadata_is_one_line(tmp_path, edit, words):
    bad = _with_meta(tmp_path, "bad.npz", edit)
    with pytest.raises(smcarm.SmcarmError) as ei:
        smcarm.load_result(bad)
    msg = str(ei.value)
    assert "bad.npz" in msg and words in msg and "\n" not in msg
    assert type(ei.value) is smcarm.SmcarmError  # not a KeyError/TypeError/AttributeError


def test_malformed_files_are_one_line(tmp_path):
    import os

    empty = tmp_path / "empty.npz"
    empty.write_bytes(b"")
    fifo = tmp_path / "fifo.npz"
    os.mkfifo(fifo)
    np.savez(tmp_path / "short.npz", metadata=np.array("{}"), t=np.arange(3.0))
    arrays = {k: getattr(_tiny(), k) for k in ("t", "q", "dq", "q_ref", "dq_ref", "tau")}
    arrays["q"] = np.ones((4, 2))                                # rows disagree with t
    p = _tiny().save(tmp_path / "ok.npz")
    with np.load(p) as npz:
        meta = npz["metadata"]
    np.savez(tmp_path / "rows.npz", metadata=meta, **arrays)
    np.savez(tmp_path / "obj.npz", metadata=meta, **{**arrays, "q": np.array(["a", "b"])})
    for path, words in [(empty, "empty file"), (fifo, "not a regular file"),
                        (tmp_path, "is a directory"), (tmp_path / "none.npz", "not found"),
                        (tmp_path / "short.npz", "no smcarm metadata"),
                        (tmp_path / "rows.npz", "array 'q' has shape (4, 2)"),
                        (tmp_path / "obj.npz", "dtype <U1")]:
        with pytest.raises(smcarm.SmcarmError) as ei:
            smcarm.load_result(path)          # a FIFO is refused, not waited on
        assert words in str(ei.value) and "\n" not in str(ei.value), (path, str(ei.value))


def test_decompressed_size_is_capped_before_allocation(tmp_path):
    """A small compressed file whose arrays would expand past the cap is refused from the
    headers, before NumPy allocates what they claim."""
    big = tmp_path / "bomb.npz"
    np.savez_compressed(big, metadata=np.array('{"format": "smcarm.Result"}'),
                        t=np.zeros(4_000_000))                 # 32 MB of zeros, ~31 kB on disk
    assert big.stat().st_size < 100_000
    with pytest.raises(smcarm.SmcarmError, match="would take 32000108 bytes in memory"):
        smcarm.load_result(big, max_bytes=10_000_000)
    # a .npy header that claims a huge shape over a few bytes of data
    import io
    import zipfile

    head = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        head, {"descr": "<f8", "fortran_order": False, "shape": (900_000_000_000,)})
    lie = tmp_path / "lie.npz"
    with zipfile.ZipFile(_tiny().save(tmp_path / "ok.npz")) as zin, \
            zipfile.ZipFile(lie, "w") as zout:
        for info in zin.infolist():
            data = zin.read(info)
            if info.filename == "t.npy":
                data = head.getvalue() + b"\0" * 24
            zout.writestr(info.filename, data)
    with pytest.raises(smcarm.SmcarmError, match="in memory, over the limit"):
        smcarm.load_result(lie)
