"""Output folders: atomic writes, figures in several formats, the manifest behind --force,
run.json, and a package that never picks the Matplotlib backend."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from matplotlib.figure import Figure

import smcarm
from smcarm.outputs import atomic
from smcarm.outputs import folders as outputs
from smcarm.outputs import provenance as provenance_mod
from smcarm.outputs.folders import (
    FolderLocked,
    OutputExistsError,
    figure_options,
    lock_folder,
    output_folder,
    parse_formats,
    provenance,
    read_manifest,
    remove_stale_tmp,
    save_figure,
    write_text_atomic,
    writing,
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

    monkeypatch.setattr(atomic.os, "replace", boom)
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


# --- files smcarm did not write stay byte-identical (issue 15) ---------------------------------

def _snapshot(root: Path) -> dict[str, bytes | str]:
    """Every entry under ``root``: a file's bytes, a link's target (links are not followed)."""
    snap = {}
    for dirpath, dirs, files in os.walk(root):
        for name in dirs + files:
            p = Path(dirpath, name)
            rel = p.relative_to(root).as_posix()
            snap[rel] = ("link:" + os.readlink(p)) if p.is_symlink() else (
                p.read_bytes() if p.is_file() else "dir")
    return snap


def _web_app(root: Path) -> None:
    """A project folder with a manifest.json of its own (what the issue's user had)."""
    (root / "src").mkdir(parents=True)
    (root / "manifest.json").write_text(json.dumps({"name": "my-web-app",
                                                    "files": ["src/app.py", "index.html"]}))
    (root / "src" / "app.py").write_text("print('app')\n")
    (root / "index.html").write_text("<html></html>\n")


def test_a_users_manifest_is_not_smcarms(tmp_path):
    _web_app(tmp_path)
    before = _snapshot(tmp_path)
    assert read_manifest(tmp_path) == []  # no format marker, no folder id
    with pytest.raises(OutputExistsError, match="manifest.json: was not written by smcarm"):
        with output_folder(tmp_path, force=True) as p:
            write_text_atomic(p / "metrics.csv", "x")
    assert _snapshot(tmp_path) == before


@pytest.mark.parametrize("doc", [
    {"written_by": "smcarm", "files": ["notes.txt"]},  # what smcarm wrote before: no marker
    {"format": outputs.MANIFEST_FORMAT, "files": ["notes.txt"]},  # no folder id
    {"format": outputs.MANIFEST_FORMAT, "folder_id": "../../etc", "files": ["notes.txt"]},
    ["notes.txt"],
])
def test_a_manifest_without_marker_and_folder_id_lists_nothing(tmp_path, doc):
    (tmp_path / "manifest.json").write_text(json.dumps(doc))
    (tmp_path / "notes.txt").write_text("mine")
    assert read_manifest(tmp_path) == [] and outputs.folder_kind(tmp_path) is None


def test_manifest_has_marker_folder_id_and_kind_kept_by_a_forced_rerun(tmp_path):
    out = tmp_path / "o"
    with writing("run"), output_folder(out) as p:
        write_text_atomic(p / "a.csv", "1")
    doc = json.loads((out / "manifest.json").read_text())
    assert doc["format"] == outputs.MANIFEST_FORMAT and doc["kind"] == "run"
    assert re.fullmatch(r"[0-9a-f]{32}", doc["folder_id"])
    with output_folder(out, force=True) as p:
        write_text_atomic(p / "a.csv", "2")
    assert json.loads((out / "manifest.json").read_text())["folder_id"] == doc["folder_id"]
    assert outputs.folder_kind(out) == "run"


def test_listed_names_outside_the_folder_are_never_removed(tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_text("mine")
    out = tmp_path / "o"
    with output_folder(out) as p:
        write_text_atomic(p / "a.csv", "1")
    doc = json.loads((out / "manifest.json").read_text())
    doc["files"] += ["../victim.txt", str(victim)]
    (out / "manifest.json").write_text(json.dumps(doc))
    with output_folder(out, force=True):
        pass
    assert victim.read_text() == "mine"


def test_force_never_writes_over_a_file_smcarm_did_not_write(tmp_path):
    (tmp_path / "report.md").write_text("# my notes\n")
    (tmp_path / "notes.txt").write_text("mine")
    before = _snapshot(tmp_path)
    with pytest.raises(OutputExistsError, match="report.md: exists and smcarm did not write"):
        with output_folder(tmp_path, force=True) as p:
            write_text_atomic(p / "metrics.csv", "x")
            write_text_atomic(p / "report.md", "ours")
    after = _snapshot(tmp_path)
    assert {k: after[k] for k in before} == before
    assert read_manifest(tmp_path) == ["metrics.csv"]  # listed before it was written


def test_claims_are_checked_when_the_folder_opens(tmp_path):
    (tmp_path / "best.toml").write_text("# mine\n")
    before = _snapshot(tmp_path)
    with pytest.raises(OutputExistsError, match="best.toml"):
        with output_folder(tmp_path, force=True, claims=("trials.csv", "best.toml")):
            raise AssertionError("the block must not run")
    after = _snapshot(tmp_path)
    assert {k: after[k] for k in before} == before


def test_the_input_being_run_is_never_written_or_removed(tmp_path):
    out = tmp_path / "o"
    with output_folder(out) as p:
        write_text_atomic(p / "scenario.toml", "resolved")
    (out / "scenario.toml").write_text("# edited by the user\n")  # smcarm's name, user's text
    with writing("run", protect=[out / "scenario.toml"]):
        with pytest.raises(OutputExistsError, match="input being run"):
            with output_folder(out, force=True) as p:
                write_text_atomic(p / "scenario.toml", "resolved again")
        with output_folder(out, force=True):
            pass  # not written again, so stale: still not removed
    assert (out / "scenario.toml").read_text() == "# edited by the user\n"


def test_check_input_kept_refuses_an_out_over_the_input(tmp_path):
    scen = tmp_path / "scenario.toml"
    scen.write_text("# mine\n")
    with pytest.raises(OutputExistsError, match="would overwrite the input scenario.toml"):
        outputs.check_input_kept(tmp_path, [scen], ["scenario*.toml"])
    outputs.check_input_kept(tmp_path / "sub", [scen], ["scenario*.toml"])  # elsewhere: fine
    outputs.check_input_kept(tmp_path, [scen], ["metrics.csv"])


def test_writes_never_follow_a_link_out_of_the_folder(tmp_path):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "ctc.npz").write_bytes(b"user data")
    out = tmp_path / "o"
    with output_folder(out) as p:
        (p / "timeseries").mkdir()
        write_text_atomic(p / "timeseries" / "ctc.npz", "ours")
    (out / "timeseries" / "ctc.npz").unlink()
    (out / "timeseries").rmdir()
    (out / "timeseries").symlink_to(elsewhere)
    before = _snapshot(elsewhere)
    for target in (out, tmp_path / "via-link"):  # also with --out itself reached by a link
        if target != out:
            target.symlink_to(out)
        with pytest.raises(OutputExistsError, match="symbolic link leads out"):
            with output_folder(target, force=True) as p:
                write_text_atomic(p / "timeseries" / "ctc.npz", "new")
        assert _snapshot(elsewhere) == before


def test_a_link_in_place_of_an_output_is_replaced_not_followed(tmp_path):
    target = tmp_path / "important.csv"
    target.write_text("mine")
    out = tmp_path / "o"
    with output_folder(out) as p:
        write_text_atomic(p / "metrics.csv", "ours")
    (out / "metrics.csv").unlink()
    (out / "metrics.csv").symlink_to(target)  # smcarm's listed name, now a link
    with output_folder(out, force=True) as p:
        write_text_atomic(p / "metrics.csv", "new")
    assert target.read_text() == "mine" and not (out / "metrics.csv").is_symlink()


_HOLD = """
import sys, time
from smcarm.outputs.folders import output_folder
with output_folder(sys.argv[1], force=True):
    print("locked", flush=True)
    sys.stdin.readline()
"""


def _holder(out: Path) -> subprocess.Popen:
    """A second process holding ``out`` open for writing until its stdin closes."""
    proc = subprocess.Popen([sys.executable, "-c", _HOLD, str(out)], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    assert proc.stdout.readline().strip() == "locked"
    return proc


def test_a_second_writer_is_refused_naming_the_holder(tmp_path):
    out = tmp_path / "o"
    proc = _holder(out)
    try:
        with pytest.raises(FolderLocked, match=rf"being written by smcarm \(pid {proc.pid}\)"):
            with output_folder(out, force=True):
                raise AssertionError("must not be entered")
        assert remove_stale_tmp(out) == []  # a live writer's files are not touched
    finally:
        proc.stdin.close()
        assert proc.wait(timeout=60) == 0
        proc.stdout.close()  # a pipe left open warns when the Popen is freed, in a later test
    assert not (out / outputs.LOCK).exists()  # removed by the holder at its end
    with output_folder(out, force=True):
        assert (out / outputs.LOCK).read_text().strip() == str(os.getpid())


@pytest.mark.parametrize("kind", ["link", "dangling", "folder", "fifo"])
def test_a_lock_that_is_not_a_plain_file_is_refused_saying_what_to_remove(tmp_path, kind):
    out, elsewhere = tmp_path / "o", tmp_path / "elsewhere"
    out.mkdir()
    lock = out / outputs.LOCK
    if kind == "link":
        elsewhere.write_text("keep\n")
        lock.symlink_to(elsewhere)
    elif kind == "dangling":
        lock.symlink_to(elsewhere)
    elif kind == "folder":
        lock.mkdir()
    else:
        os.mkfifo(lock)
    what = {"link": "a symbolic link", "dangling": "a symbolic link", "folder": "a folder",
            "fifo": "not a regular file"}[kind]
    how = f"rm -r '{lock}'" if kind == "folder" else f"rm '{lock}'"
    with pytest.raises(OutputExistsError) as err:
        with lock_folder(out):
            raise AssertionError("must not be entered")
    assert str(err.value) == (f"{lock}: is {what}, not smcarm's lock file; remove it ({how}) "
                              "and run again")
    assert "\n" not in str(err.value)
    if kind == "link":
        assert elsewhere.read_text() == "keep\n"  # the link's target is never touched
    else:
        assert not elsewhere.exists()
    os.remove(lock) if kind != "folder" else lock.rmdir()
    with lock_folder(out):  # removed as told: the folder locks again
        assert lock.is_file() and not lock.is_symlink()


def test_a_killed_writer_leaves_no_lock(tmp_path):
    out = tmp_path / "o"
    proc = _holder(out)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=60)
    proc.stdin.close()
    proc.stdout.close()
    assert (out / outputs.LOCK).exists()  # stale file, no lock behind it
    with output_folder(out, force=True) as p:
        write_text_atomic(p / "a.csv", "1")
    with lock_folder(out), lock_folder(out):  # nested in one process: allowed
        pass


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

    monkeypatch.setattr(provenance_mod.subprocess, "run", no_git)
    assert outputs.git_commit() is None
    assert "git_commit" not in provenance([])


def test_package_never_selects_a_matplotlib_backend():
    """A notebook's backend is the user's: no matplotlib.use() anywhere in the package."""
    hits = [str(p.relative_to(SRC)) for p in SRC.rglob("*.py")
            if re.search(r"matplotlib\.use\(|\bmpl\.use\(|pyplot\.switch_backend",
                         p.read_text(encoding="utf-8"))]
    assert hits == []


def test_a_torn_manifest_is_replaced_only_among_smcarms_leftovers(tmp_path):
    """A manifest.json that is not JSON, beside nothing but smcarm's temporary files, is a kill's
    leftover and is replaced; beside a file of the user's, it is the user's and is kept."""
    left = tmp_path / "left"
    left.mkdir()
    (left / "manifest.json").write_text("{")
    (left / ".a.csv.77.deadbeef.smcarm-tmp").write_text("")
    with output_folder(left, fresh=False) as p:
        write_text_atomic(p / "a.csv", "1")
    assert read_manifest(left) == ["a.csv"]
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "manifest.json").write_text("{ my notes")
    (mine / "notes.txt").write_text("x")
    before = _snapshot(mine)
    with pytest.raises(OutputExistsError, match="was not written by smcarm"):
        with output_folder(mine, force=True):
            pass
    assert _snapshot(mine) == before
