"""Output folders: atomic writes, figures in several formats, the manifest behind --force,
run.json, and a package that never picks the Matplotlib backend."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from matplotlib.figure import Figure

import smcarm
from smcarm import outputs
from smcarm.outputs import (
    figure_options,
    output_folder,
    parse_formats,
    provenance,
    read_manifest,
    remove_stale_tmp,
    save_figure,
    write_text_atomic,
)

SRC = Path(smcarm.__file__).parent


def _fig() -> Figure:
    fig = Figure(figsize=(3, 2))
    fig.add_subplot().plot([0, 1, 2], [1, 0, 1])
    return fig


def test_atomic_write_leaves_no_temporary_file(tmp_path):
    p = tmp_path / "a.csv"
    write_text_atomic(p, "x\n")
    write_text_atomic(p, "y\n")
    assert p.read_text() == "y\n"
    assert [q.name for q in tmp_path.iterdir()] == ["a.csv"]
    assert outputs.tmp_name(p) != outputs.tmp_name(p)  # two writers never share a temp file


def test_failed_write_keeps_the_old_file(tmp_path, monkeypatch):
    """A write that dies before the rename (a kill, Ctrl-C, a full disk) leaves the old file."""
    p = tmp_path / "fig.png"
    save_figure(_fig(), p)
    good = p.read_bytes()

    def boom(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(outputs.os, "replace", boom)
    with pytest.raises(KeyboardInterrupt):
        save_figure(_fig(), p, dpi=300)
    assert p.read_bytes() == good and len(good) > 1000
    assert sorted(q.name for q in tmp_path.iterdir()) == ["fig.png"]


def test_save_figure_formats_and_dpi(tmp_path):
    paths = save_figure(_fig(), tmp_path / "f.png", formats=("png", "pdf", "svg"), dpi=50)
    assert [q.name for q in paths] == ["f.png", "f.pdf", "f.svg"]
    assert (tmp_path / "f.png").read_bytes()[:4] == b"\x89PNG"
    assert (tmp_path / "f.pdf").read_bytes()[:4] == b"%PDF"
    assert b"<svg" in (tmp_path / "f.svg").read_bytes()
    small = (tmp_path / "f.png").stat().st_size
    with figure_options(("png",), 200):  # the defaults every plot function's save picks up
        save_figure(_fig(), tmp_path / "g.png")
    assert (tmp_path / "g.png").stat().st_size > small
    assert not (tmp_path / "g.pdf").exists()


def test_parse_formats():
    assert parse_formats("png, PDF,svg,png") == ("png", "pdf", "svg")
    for bad in ("", "jpg", "png,gif"):
        with pytest.raises(smcarm.SmcarmError, match="--format"):
            parse_formats(bad)


def test_manifest_lists_what_was_written(tmp_path):
    out = tmp_path / "o"
    with output_folder(out) as p:
        write_text_atomic(p / "a.csv", "1\n")
        (p / "sub").mkdir()
        write_text_atomic(p / "sub" / "b.npz", "2")
        write_text_atomic(tmp_path / "elsewhere.txt", "3")  # outside: not listed
    assert read_manifest(out) == ["a.csv", "sub/b.npz"]


def test_force_replaces_only_earlier_outputs(tmp_path):
    """--force: stale outputs of an earlier run go, user files stay, nothing is asked twice."""
    out = tmp_path / "o"
    with output_folder(out) as p:
        for name in ("metrics.csv", "torque.png", "old.png"):
            write_text_atomic(p / name, "old")
        (p / "ts").mkdir()
        write_text_atomic(p / "ts" / "ctc.npz", "old")
    (out / "notes.txt").write_text("mine")
    (out / "data.tmp").write_text("mine too")
    with pytest.raises(outputs.OutputExistsError, match="--force"):
        with output_folder(out):
            pass
    with output_folder(out, force=True) as p:
        write_text_atomic(p / "torque.png", "new")
    assert sorted(q.name for q in out.iterdir()) == ["data.tmp", "manifest.json", "notes.txt",
                                                     "torque.png"]
    assert (out / "torque.png").read_text() == "new"
    assert read_manifest(out) == ["torque.png"]


def test_interrupted_force_keeps_and_lists_earlier_outputs(tmp_path):
    out = tmp_path / "o"
    with output_folder(out) as p:
        write_text_atomic(p / "a.png", "old a")
        write_text_atomic(p / "b.png", "old b")
    with pytest.raises(KeyboardInterrupt):
        with output_folder(out, force=True) as p:
            write_text_atomic(p / "a.png", "new a")
            raise KeyboardInterrupt
    assert (out / "b.png").read_text() == "old b"  # lost nothing
    assert read_manifest(out) == ["a.png", "b.png"]  # still known: the next --force cleans it


def test_stale_temporary_files_are_ours_only(tmp_path):
    ours = [tmp_path / ".runs.csv.123.abcd1234.smcarm-tmp", tmp_path / "campaign.json.tmp"]
    theirs = [tmp_path / "x.tmp", tmp_path / "notes.txt"]
    for p in ours + theirs:
        p.write_text("")
    assert sorted(remove_stale_tmp(tmp_path)) == sorted(ours)
    assert all(p.exists() for p in theirs)


def test_provenance_fields():
    info = provenance(["smcarm", "run", "x.toml"], {"campaign": 3})
    for k in ("smcarm", "python", "numpy", "numba", "date_utc", "command", "seeds"):
        assert k in info, k
    assert info["smcarm"] == smcarm.__version__ and info["seeds"] == {"campaign": 3}
    assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ", info["date_utc"])
    commit = outputs.git_commit()
    assert commit is None or re.fullmatch(r"[0-9a-f]{40}", commit)
    assert ("git_commit" in info) == (commit is not None)
    json.dumps(info)


def test_git_commit_absent_without_git(monkeypatch):
    def no_git(*a, **k):
        raise FileNotFoundError("git")

    monkeypatch.setattr(outputs.subprocess, "run", no_git)
    assert outputs.git_commit() is None
    assert "git_commit" not in provenance([])


def test_package_never_selects_a_matplotlib_backend():
    """A notebook's backend is the user's: no matplotlib.use() anywhere in the package."""
    hits = [str(p.relative_to(SRC)) for p in SRC.rglob("*.py")
            if re.search(r"matplotlib\.use\(|\bmpl\.use\(|pyplot\.switch_backend",
                         p.read_text(encoding="utf-8"))]
    assert hits == []
