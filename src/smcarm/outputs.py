"""Writing results to disk without losing anything a user already has.

Every file smcarm writes goes through :func:`write_bytes_atomic` (a uniquely named temporary
sibling, ``fsync``, then ``os.replace``), so a crash, a kill or Ctrl-C leaves either the old file
or the new one, never half of one. Figures go through :func:`save_figure` the same way.

An output folder opened with :func:`output_folder` keeps ``manifest.json``: the list of files
smcarm wrote there. ``--force`` removes exactly the files of the previous manifest before writing,
so no stale figure or table of an earlier run survives beside the new ones, and files smcarm did
not write are left alone.
"""

from __future__ import annotations

import contextlib
import contextvars
import csv
import io
import json
import os
import platform
import subprocess
import sys
import uuid
from collections.abc import Iterable, Iterator, Mapping, Sequence
from datetime import UTC, datetime
from pathlib import Path

from .errors import SmcarmError

MANIFEST = "manifest.json"
#: Formats a figure may be written in (``--format``).
FIGURE_FORMATS = ("png", "pdf", "svg")
DEFAULT_DPI = 110
_TMP_TAG = ".smcarm-tmp"


class OutputExistsError(SmcarmError):
    """The output directory already holds files and ``force`` was not given."""


def tmp_name(path: Path) -> Path:
    """A temporary sibling of ``path`` that no other writer can pick (pid + random)."""
    return path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}{_TMP_TAG}")


#: Outputs whose ``<name>.tmp`` an earlier smcarm version used as its temporary file.
_LEGACY_TMP = {"campaign.json", "runs.csv", "summary.csv", "metrics.csv", "report.md"}


def is_tmp(path: Path) -> bool:
    """Whether ``path`` is a temporary file left by an interrupted atomic write of smcarm's
    (a user's own ``*.tmp`` files are not)."""
    n = path.name
    return (n.startswith(".") and n.endswith(_TMP_TAG)) or (n.endswith(".tmp")
                                                            and n[:-4] in _LEGACY_TMP)


def remove_stale_tmp(folder: Path) -> list[Path]:
    """Delete the temporary files an interrupted write left in ``folder``; return them."""
    gone = []
    if folder.is_dir():
        for p in folder.iterdir():
            if p.is_file() and is_tmp(p):
                p.unlink(missing_ok=True)
                gone.append(p)
    return gone


def _fsync_dir(folder: Path) -> None:
    # the rename itself must reach the disk too; not possible on every platform
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_bytes_atomic(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary sibling, fsync and rename.

    The file is recorded in the active output folder's manifest (see :func:`output_folder`).
    """
    path = Path(path)
    _write_raw(path, data)
    _fsync_dir(path.parent)
    record(path)
    return path


def write_text_atomic(path: str | Path, text: str) -> Path:
    """Write a text file (UTF-8) atomically: a crash never leaves half a file."""
    return write_bytes_atomic(path, text.encode("utf-8"))


def format_number(v: float) -> str:
    """Ten significant digits: enough to compare runs to 6 digits after a round trip."""
    return f"{v:.10g}"


def _cell(v) -> str:
    """A CSV cell: strings as they are, numbers to ten digits, missing or NaN empty."""
    if isinstance(v, str):
        return v
    if v is None or v != v:
        return ""
    return format_number(v)


def write_metrics_csv(path: Path, rows: Iterable[Mapping[str, float]], columns: list[str],
                      labels: Iterable[str]) -> None:
    """One row per controller: ``controller`` then ``columns`` (a missing or NaN value is an
    empty cell, a string is written as it is)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["controller", *columns])
    for label, row in zip(labels, rows, strict=True):
        w.writerow([label, *(_cell(row.get(c)) for c in columns)])
    write_text_atomic(Path(path), buf.getvalue())


# --- figures ---------------------------------------------------------------------------------

_FIG_OPTIONS: contextvars.ContextVar[tuple[tuple[str, ...], int]] = contextvars.ContextVar(
    "smcarm_figure_options", default=(("png",), DEFAULT_DPI))


def parse_formats(text: str) -> tuple[str, ...]:
    """``"png,pdf"`` → ``("png", "pdf")``; raises :class:`SmcarmError` on an unknown format."""
    fmts = tuple(dict.fromkeys(f.strip().lower().lstrip(".") for f in text.split(",")
                               if f.strip()))
    bad = [f for f in fmts if f not in FIGURE_FORMATS]
    if not fmts or bad:
        raise SmcarmError(f"--format: expected a comma-separated list of "
                          f"{', '.join(FIGURE_FORMATS)}, got {text!r}")
    return fmts


@contextlib.contextmanager
def figure_options(formats: Sequence[str] | None = None, dpi: int | None = None) -> Iterator:
    """Default formats and resolution of every :func:`save_figure` call inside the block."""
    cur_f, cur_d = _FIG_OPTIONS.get()
    tok = _FIG_OPTIONS.set((tuple(formats) if formats else cur_f, int(dpi) if dpi else cur_d))
    try:
        yield
    finally:
        _FIG_OPTIONS.reset(tok)


def figure_suffix() -> str:
    """Suffix of the first format :func:`save_figure` writes by default (for links to it)."""
    return "." + _FIG_OPTIONS.get()[0][0]


def save_figure(fig, path: str | Path, formats: Sequence[str] | None = None,
                dpi: int | None = None) -> list[Path]:
    """Save a Matplotlib figure atomically in each format; return the files written.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
    path : str or Path
        Target file; its suffix is replaced by each format's (``fig.png`` → ``fig.pdf``).
    formats : sequence of str, optional
        Among ``png``, ``pdf``, ``svg`` (default: those of :func:`figure_options`, else png).
    dpi : int, optional
        Resolution of raster formats (default: that of :func:`figure_options`, else 110).
    """
    import matplotlib

    dflt_f, dflt_d = _FIG_OPTIONS.get()
    path = Path(path)
    written = []
    for fmt in formats or dflt_f:
        target = path.with_suffix(f".{fmt}")
        buf = io.BytesIO()
        # no path simplification: it would drop isolated spikes of a few samples (e.g. an
        # error burst at a friction reversal), which are exactly what a reader must see
        with matplotlib.rc_context({"path.simplify": False, "svg.hashsalt": "smcarm"}):
            fig.savefig(buf, format=fmt, dpi=dpi or dflt_d,
                        metadata={"Date": None} if fmt in ("pdf", "svg") else None)
        written.append(write_bytes_atomic(target, buf.getvalue()))
    return written


# --- output folders and their manifest -------------------------------------------------------

class Manifest:
    """The files smcarm wrote into one output folder, kept in ``manifest.json`` as it goes.

    ``files`` lists what the folder holds of smcarm's (earlier outputs not yet replaced
    included, so that a crash mid-way leaves them still known); ``new`` what this run wrote.
    """

    def __init__(self, root: Path, files: Sequence[str] = ()):
        self.root = root.resolve()
        self.files: list[str] = list(files)
        self.new: list[str] = []

    def add(self, path: Path) -> None:
        try:
            rel = path.resolve().relative_to(self.root).as_posix()
        except ValueError:
            return  # written outside this folder
        if rel == MANIFEST or rel in self.new:
            return
        self.new.append(rel)
        if rel not in self.files:
            self.files.append(rel)
        self.save()

    def save(self) -> None:
        text = json.dumps({"written_by": "smcarm", "files": sorted(self.files)}, indent=1)
        _write_raw(self.root / MANIFEST, text + "\n")

    def drop_stale(self) -> list[Path]:
        """Remove the earlier outputs this run did not write again; keep only this run's."""
        gone = _remove(self.root, [f for f in self.files if f not in self.new])
        self.files = list(self.new)
        self.save()
        return gone


def _write_raw(path: Path, data: bytes | str) -> None:
    """Atomic write that is not itself recorded (the manifest, and under every recorded write):
    a temporary sibling, fsync, rename."""
    tmp = tmp_name(path)
    try:
        with open(tmp, "wb") as fh:
            fh.write(data.encode("utf-8") if isinstance(data, str) else data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


_ACTIVE: contextvars.ContextVar[tuple[Manifest, ...]] = contextvars.ContextVar(
    "smcarm_manifests", default=())


def record(path: Path) -> None:
    """Add ``path`` to the manifests of the output folders open around this call."""
    for m in _ACTIVE.get():
        m.add(path)


def read_manifest(folder: Path) -> list[str]:
    """Files listed in ``folder/manifest.json`` (empty if there is none or it is unreadable)."""
    try:
        data = json.loads((folder / MANIFEST).read_text(encoding="utf-8"))
        files = data["files"]
    except (OSError, ValueError, KeyError, TypeError):
        return []
    return [f for f in files if isinstance(f, str)] if isinstance(files, list) else []


def _remove(folder: Path, names: Iterable[str]) -> list[Path]:
    """Delete the listed files of ``folder`` (only regular files, only inside it)."""
    root = folder.resolve()
    gone = []
    for rel in names:
        p = (root / rel).resolve()
        if root not in p.parents or not p.is_file():
            continue  # never outside the folder, never a directory
        p.unlink()
        gone.append(p)
        parent = p.parent
        while parent != root and parent.is_dir() and not any(parent.iterdir()):
            parent.rmdir()  # an emptied sub-folder of ours (timeseries/)
            parent = parent.parent
    return gone


def prepare_out_dir(path: str | Path, force: bool = False) -> Path:
    """Create ``path`` (and parents); refuse a non-empty directory unless ``force``."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise OutputExistsError(f"{p}: exists and is not a directory")
    if p.is_dir() and any(p.iterdir()) and not force:
        raise OutputExistsError(f"{p}: output directory is not empty; pass --force to replace "
                                "smcarm's earlier outputs there")
    p.mkdir(parents=True, exist_ok=True)
    return p


@contextlib.contextmanager
def output_folder(path: str | Path, force: bool = False, fresh: bool = True) -> Iterator[Path]:
    """Open an output folder: every file written inside the block joins its ``manifest.json``.

    A non-empty folder is refused unless ``force``. With ``force``, the earlier outputs listed in
    the folder's manifest that this run does not write again are removed when the block ends
    normally, so nothing stale remains; files smcarm did not write are never touched. If the
    block is interrupted, the earlier outputs stay (and stay listed). ``fresh=False`` continues
    a folder (a resumed campaign) without the emptiness check.
    """
    p = prepare_out_dir(path, force) if fresh else Path(path)
    p.mkdir(parents=True, exist_ok=True)
    earlier = [f for f in read_manifest(p) if (p / f).is_file()]
    remove_stale_tmp(p)
    m = Manifest(p, earlier)
    m.save()
    tok = _ACTIVE.set((*_ACTIVE.get(), m))
    try:
        yield p
    finally:
        _ACTIVE.reset(tok)
    if fresh:
        m.drop_stale()


# --- provenance ------------------------------------------------------------------------------

def git_commit() -> str | None:
    """The commit of smcarm's source checkout, or ``None`` (an installed wheel, no git)."""
    src = Path(__file__).resolve().parent
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=src, capture_output=True,
                             text=True, timeout=5, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    commit = out.stdout.strip()
    return commit if out.returncode == 0 and len(commit) == 40 else None


def _git_dirty() -> bool:
    try:
        out = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "."],
                             cwd=Path(__file__).resolve().parent, capture_output=True,
                             text=True, timeout=5, check=False)
    except (OSError, subprocess.SubprocessError):
        return False
    return out.returncode == 0 and bool(out.stdout.strip())


def _version(module: str) -> str | None:
    try:
        mod = __import__(module)
    except Exception:  # noqa: BLE001 - an optional library that fails to import is absent
        return None
    return str(getattr(mod, "__version__", None) or "") or None


def provenance(command: Sequence[str] | None = None, seeds: Mapping | None = None,
               **extra) -> dict:
    """What produced an output folder: versions, commit, date, command line and seeds."""
    from ._version import __version__

    info: dict = {"smcarm": __version__}
    commit = git_commit()
    if commit:
        info["git_commit"] = commit
        if _git_dirty():
            info["git_dirty"] = True  # the checkout had uncommitted changes
    info["python"] = platform.python_version()
    for mod in ("numpy", "numba", "matplotlib"):
        info[mod] = _version(mod)
    pin = _version("pinocchio") if _importable("pinocchio") else None
    if pin:
        info["pinocchio"] = pin
    info["date_utc"] = datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    info["command"] = list(sys.argv if command is None else command)
    info["seeds"] = dict(seeds or {})
    info.update(extra)
    return info


def _importable(module: str) -> bool:
    import importlib.util

    return importlib.util.find_spec(module) is not None


def write_run_json(folder: Path, command: Sequence[str] | None = None,
                   seeds: Mapping | None = None, **extra) -> Path:
    """``folder/run.json``: :func:`provenance` as JSON."""
    info = provenance(command, seeds, **extra)
    return write_text_atomic(folder / "run.json", json.dumps(info, indent=1, default=str) + "\n")
