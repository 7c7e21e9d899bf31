"""Folders smcarm owns, and one writer at a time. An output folder opened with
:func:`output_folder` keeps ``manifest.json``: the list of files
smcarm wrote there, under a format marker and a folder id, so that a ``manifest.json`` of a
user's own is never taken for smcarm's. ``--force`` removes exactly the files of the previous
manifest that the new run does not write again, so no stale figure or table of an earlier run
survives beside the new ones, and files smcarm did not write are left alone: a write onto an
existing file that no smcarm manifest lists, onto the input being run, or through a symbolic link
leading out of the folder is refused (:class:`OutputExistsError`). One process at a time writes a
folder (:func:`lock_folder`).
"""

from __future__ import annotations

import contextlib
import contextvars
import fnmatch
import json
import os
import stat
import uuid
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path

from smcarm.errors import SmcarmError
from smcarm.outputs.atomic import ACTIVE, is_tmp, write_raw
from smcarm.outputs.figure_settings import FIGURE_FORMATS, figure_files

try:
    import fcntl
except ImportError:  # not POSIX (Windows): folders are not locked
    fcntl = None

MANIFEST = "manifest.json"
#: ``format`` of smcarm's manifests; a ``manifest.json`` without it (and a folder id) is a user's.
MANIFEST_FORMAT = "smcarm-output-manifest/1"
#: Lock file of a folder being written (removed when the writer ends; a killed writer's is
#: stale and harmless: the kernel drops the lock with the process).
LOCK = ".smcarm-lock"


class OutputExistsError(SmcarmError):
    """The output directory already holds files and ``force`` was not given, or a write would
    replace a file smcarm did not write."""


class FolderLocked(SmcarmError):
    """Another process is writing the same output folder."""

def remove_stale_tmp(folder: Path) -> list[Path]:
    """Delete the temporary files an interrupted write left in ``folder``; return them."""
    gone = []
    if folder.is_dir() and not _held_by_other(folder):  # a live writer's files are not stale
        for p in folder.iterdir():
            if p.is_file() and is_tmp(p):
                p.unlink(missing_ok=True)
                gone.append(p)
    return gone


# --- output folders and their manifest -------------------------------------------------------

class Manifest:
    """The files smcarm wrote into one output folder, kept in ``manifest.json`` as it goes.

    ``files`` lists what the folder holds of smcarm's (earlier outputs not yet replaced
    included, so that a crash mid-way leaves them still known); ``new`` what this run wrote.
    ``kind`` names the command that owns the folder (``run``, ``tune``, ...), ``folder_id`` is
    drawn when smcarm first writes the folder and kept by later runs there.
    """

    def __init__(self, root: Path, files: Sequence[str] = (), kind: str = "",
                 folder_id: str | None = None, protect: Iterable[Path] = ()):
        self.root = root.resolve()
        self.given = Path(os.path.abspath(root))  # as named (a link on the way kept)
        self.files: list[str] = list(files)
        self.new: list[str] = []
        self.kind = kind
        self.folder_id = folder_id or uuid.uuid4().hex
        self.protect = {Path(p).resolve() for p in protect}

    def _rel(self, path: Path) -> str | None:
        """``path`` relative to the folder, or None when it lies outside it. The parent is
        resolved (a link inside the folder that leads out is refused); the file itself is not,
        so that a link in its place is replaced, never followed."""
        full = Path(os.path.abspath(path))
        lexical = any(r == full.parent or r in full.parents for r in (self.root, self.given))
        real = full.parent.resolve()
        if real != self.root and self.root not in real.parents:
            if lexical:
                raise OutputExistsError(f"{path}: a symbolic link leads out of the output "
                                        f"folder {self.root}; smcarm writes only inside it")
            return None
        return (real / path.name).relative_to(self.root).as_posix()

    def claim(self, path: Path) -> str | None:
        """Check that ``path`` may be written (see :func:`write_bytes_atomic`); its name
        relative to the folder, or None when it lies outside."""
        rel = self._rel(path)
        if rel is None or rel == MANIFEST:
            return None
        if (self.root / rel) in self.protect:
            raise OutputExistsError(f"{path}: is the input being run; smcarm does not write "
                                    "over it (choose another --out)")
        if rel not in self.files and os.path.lexists(self.root / rel):
            raise OutputExistsError(f"{path}: exists and smcarm did not write it (it is not "
                                    f"in {MANIFEST}); move it away or choose another --out")
        return rel

    def add(self, path: Path) -> None:
        rel = self.claim(path)
        if rel is None or rel in self.new:
            return
        self.new.append(rel)
        if rel not in self.files:
            self.files.append(rel)
        self.save()

    def save(self) -> None:
        text = json.dumps({"format": MANIFEST_FORMAT, "written_by": "smcarm",
                           "folder_id": self.folder_id, "kind": self.kind,
                           "files": sorted(self.files)}, indent=1)
        write_raw(self.root / MANIFEST, text + "\n")

    def drop_stale(self) -> list[Path]:
        """Remove the earlier outputs this run did not write again; keep only this run's."""
        gone = _remove(self.root, [f for f in self.files if f not in self.new], self.protect)
        self.files = list(self.new)
        self.save()
        return gone


def _manifest_data(folder: Path) -> dict | None:
    """The content of ``folder/manifest.json`` when smcarm wrote it (its format marker and a
    folder id), else None (absent, unreadable, or a user's own file of that name)."""
    p = Path(folder) / MANIFEST
    try:
        if not p.is_file() or p.stat().st_size > 16 * 2**20:
            return None
        data = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict) or data.get("format") != MANIFEST_FORMAT:
        return None
    fid, files = data.get("folder_id"), data.get("files")
    if not (isinstance(fid, str) and len(fid) == 32 and all(c in "0123456789abcdef" for c in fid)
            and isinstance(files, list)):
        return None
    data["files"] = [f for f in files if isinstance(f, str) and _plain_relative(f)]
    return data


def _torn(folder: Path) -> bool:
    """Whether ``folder/manifest.json`` is a torn leftover (not JSON, in a folder holding only
    smcarm's temporary files and lock), which a new manifest may replace. A JSON document, or a
    folder holding anything else, is a user's."""
    p = Path(folder) / MANIFEST
    try:
        if p.is_symlink() or not p.is_file() or p.stat().st_size > 4096:
            return False
        json.loads(p.read_bytes())
        return False  # a JSON document that is not smcarm's: someone else's
    except ValueError:
        pass
    except OSError:
        return False
    return all(q.name in (MANIFEST, LOCK) or (q.is_file() and is_tmp(q))
               for q in Path(folder).iterdir())


def _plain_relative(name: str) -> bool:
    parts = Path(name).parts
    return bool(parts) and not Path(name).is_absolute() and ".." not in parts


def read_manifest(folder: Path) -> list[str]:
    """Files listed in ``folder/manifest.json`` when smcarm wrote it (format marker and folder
    id); empty if there is none, it is unreadable, or it is a user's own file."""
    data = _manifest_data(folder)
    return data["files"] if data else []


def folder_kind(folder: Path) -> str | None:
    """The command that owns ``folder`` (``run``, ``montecarlo``, ``tune``, ...) per smcarm's
    manifest there; ``""`` for a manifest of a version that did not say; None when the folder
    holds no manifest of smcarm's."""
    data = _manifest_data(folder)
    return None if data is None else str(data.get("kind") or "")


def _remove(folder: Path, names: Iterable[str], protect: Iterable[Path] = ()) -> list[Path]:
    """Delete the listed files of ``folder`` (only regular files, only inside it, never through
    a link, never a protected input)."""
    root = folder.resolve()
    keep = {Path(p).resolve() for p in protect}
    gone = []
    for rel in names:
        if not _plain_relative(rel):
            continue
        lexical = root / rel
        p = lexical.resolve()
        if root not in p.parents or p != lexical or not p.is_file() or p in keep:
            continue  # never outside the folder, never a link or a directory, never the input
        p.unlink()
        gone.append(p)
        parent = p.parent
        while parent != root and parent.is_dir() and not any(parent.iterdir()):
            parent.rmdir()  # an emptied sub-folder of ours (timeseries/)
            parent = parent.parent
    return gone


# --- one writer per folder -------------------------------------------------------------------

_HELD: dict[Path, int] = {}  # folders this process has locked: fd of the lock file


def _held_by_other(folder: Path) -> bool:
    """Whether another process holds ``folder``'s lock now."""
    lock = Path(folder) / LOCK
    if fcntl is None or Path(folder).resolve() in _HELD or not lock.is_file() \
            or lock.is_symlink():
        return False
    try:
        fd = os.open(lock, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except OSError:
        return True
    finally:
        os.close(fd)
    return False


def _holder(lock: Path) -> str:
    try:
        with open(lock, "rb") as fh:
            text = fh.read(64).decode("ascii", "replace").strip()
    except OSError:
        text = ""
    return f"pid {text}" if text.isdigit() else "another process"


def _check_lock_file(lock: Path) -> None:
    """Refuse a lock path that is not a plain file (a symbolic link, a folder, a FIFO): opening
    it would fail with the system's raw words, or follow the link out of the folder."""
    try:
        st = os.lstat(lock)
    except FileNotFoundError:
        return
    if stat.S_ISREG(st.st_mode):
        return
    what = ("a symbolic link" if stat.S_ISLNK(st.st_mode) else
            "a folder" if stat.S_ISDIR(st.st_mode) else "not a regular file")
    how = f"rm -r '{lock}'" if stat.S_ISDIR(st.st_mode) else f"rm '{lock}'"
    raise OutputExistsError(f"{lock}: is {what}, not smcarm's lock file; remove it ({how}) "
                            "and run again")


@contextlib.contextmanager
def lock_folder(path: str | Path) -> Iterator[Path]:
    """Hold an exclusive lock on an output folder (created if missing) for the block.

    The lock is an ``flock`` on ``path/.smcarm-lock``, which holds the writer's pid and is
    removed when the block ends; the kernel releases it if the process dies, so a killed run
    never leaves the folder locked. Nested use on the same folder in one process is allowed.

    Raises
    ------
    FolderLocked
        Another process holds the lock (one line naming its pid).
    OutputExistsError
        ``path/.smcarm-lock`` is a symbolic link, a folder or another non-regular file (one line
        saying what to remove).
    """
    root = Path(path)
    root.mkdir(parents=True, exist_ok=True)
    key = root.resolve()
    if key in _HELD or fcntl is None:
        yield root
        return
    lock = root / LOCK
    for _ in range(10):  # a lock file unlinked by the holder between our open and flock: again
        _check_lock_file(lock)
        try:
            fd = os.open(lock, os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0), 0o644)
        except OSError:
            _check_lock_file(lock)  # replaced by a link or a folder since the check
            raise
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            raise FolderLocked(f"{root}: is being written by smcarm ({_holder(lock)}); wait for "
                               "it to end or choose another --out") from None
        try:
            same = os.path.samestat(os.fstat(fd), os.stat(lock, follow_symlinks=False))
        except OSError:
            same = False
        if same:
            break
        os.close(fd)
    else:
        raise FolderLocked(f"{root}: its lock file keeps changing; another smcarm is writing it")
    os.ftruncate(fd, 0)
    os.write(fd, f"{os.getpid()}\n".encode())
    _HELD[key] = fd
    try:
        yield root
    finally:
        del _HELD[key]
        with contextlib.suppress(OSError):
            lock.unlink()  # before the unlock: a waiting writer then sees a new file
        os.close(fd)


def _entries(folder: Path) -> list[Path]:
    """What ``folder`` holds, the lock file of a writer aside."""
    return [p for p in folder.iterdir() if p.name != LOCK]


def check_input_kept(out: str | Path, inputs: Iterable[str | Path],
                     names: Iterable[str]) -> None:
    """Refuse an output folder where a file the command writes (``names``, glob patterns
    relative to the folder) would replace one of its ``inputs`` (e.g. ``smcarm run
    scenario.toml --out .``), before anything runs."""
    root = Path(out).resolve()
    for inp in inputs:
        p = Path(inp).resolve()
        if not p.is_file() or p.parent != root:
            continue
        for pat in names:
            if fnmatch.fnmatchcase(p.name, pat):
                raise OutputExistsError(f"--out: {out} would overwrite the input {p.name} (the "
                                        f"command writes {pat} there); choose another --out")


_DEFAULTS: contextvars.ContextVar[tuple[str, tuple[Path, ...]]] = contextvars.ContextVar(
    "smcarm_output_defaults", default=("", ()))


@contextlib.contextmanager
def writing(kind: str = "", protect: Iterable[str | Path] = ()) -> Iterator[None]:
    """Defaults of the output folders opened inside the block (the CLI sets them per command):
    the command that owns them (``kind``) and input files never written or removed."""
    tok = _DEFAULTS.set((kind, tuple(Path(p) for p in protect)))
    try:
        yield
    finally:
        _DEFAULTS.reset(tok)


def prepare_out_dir(path: str | Path, force: bool = False) -> Path:
    """Create ``path`` (and parents); refuse a non-empty directory unless ``force``."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise OutputExistsError(f"{p}: exists and is not a directory")
    if p.is_dir() and _entries(p) and not force:
        raise OutputExistsError(f"{p}: output directory is not empty; pass --force to replace "
                                "smcarm's earlier outputs there")
    p.mkdir(parents=True, exist_ok=True)
    return p


@contextlib.contextmanager
def output_folder(path: str | Path, force: bool = False, fresh: bool = True, kind: str = "",
                  protect: Iterable[str | Path] = (), claims: Iterable[str] = (),
                  clear: Iterable[str] = (), adopt: Iterable[str] = ()) -> Iterator[Path]:
    """Open an output folder: every file written inside the block joins its ``manifest.json``.

    A non-empty folder is refused unless ``force``. With ``force``, the earlier outputs listed in
    the folder's manifest that this run does not write again are removed when the block ends
    normally, so nothing stale remains; files smcarm did not write are never touched, and
    writing over one is refused. If the block is interrupted, the earlier outputs stay (and stay
    listed). ``fresh=False`` continues a folder (a resumed campaign or study) without the
    emptiness check. The folder is locked for the block (:func:`lock_folder`).

    Parameters
    ----------
    path : str or Path
    force, fresh : bool
    kind : str
        The command that owns the folder (``run``, ``reproduce``, ``montecarlo``, ``tune``,
        ``compare``), recorded in the manifest and checked by a resume.
    protect : paths
        Files never written or removed (the input being run).
    claims : names
        Files the block will write, checked when the folder opens (not only at the write):
        one that exists and is not smcarm's is refused before any work. A figure's name
        (``convergence.png``) stands for the figure in each format of :func:`figure_options`
        too (``convergence.pdf``, ...).
    clear : names
        Earlier outputs (listed in the manifest) removed when the folder opens, before the
        block: a ``--force`` that starts a study again removes the earlier study first.
    adopt : glob patterns
        Files taken as smcarm's although no manifest lists them, for a caller that has checked
        the folder is its own (a campaign folder whose ``campaign.json`` matches, left by a kill
        or an earlier version).

    Raises
    ------
    OutputExistsError
        A non-empty folder without ``force``; a ``manifest.json`` that smcarm did not write; a
        claimed name that is a user's file.
    FolderLocked
        Another process is writing the folder.
    """
    p = prepare_out_dir(path, force) if fresh else Path(path)
    with lock_folder(p):
        if os.path.lexists(p / MANIFEST) and _manifest_data(p) is None and not _torn(p):
            raise OutputExistsError(f"{p / MANIFEST}: was not written by smcarm (no format "
                                    "marker and folder id); smcarm keeps its list of outputs "
                                    "under that name, so it writes nothing there: choose "
                                    "another --out")
        data = _manifest_data(p) or {}
        earlier = [f for f in data.get("files", []) if (p / f).is_file()]
        pats = tuple(adopt)
        if pats:
            earlier += [q.name for q in sorted(p.iterdir()) if q.is_file() and not q.is_symlink()
                        and q.name not in earlier and q.name != MANIFEST
                        and any(fnmatch.fnmatchcase(q.name, pat) for pat in pats)]
        remove_stale_tmp(p)
        dflt_kind, dflt_protect = _DEFAULTS.get()
        m = Manifest(p, earlier, kind or dflt_kind or str(data.get("kind") or ""),
                     data.get("folder_id"), (*protect, *dflt_protect))
        for name in claims:
            m.claim(p / name)
            stem, dot, ext = name.rpartition(".")
            if dot and ext in FIGURE_FORMATS:  # the same figure in the formats being written
                for other in figure_files([stem]):
                    m.claim(p / other)
        if clear:
            gone = _remove(p, [f for f in clear if f in m.files], m.protect)
            m.files = [f for f in m.files if (m.root / f) not in gone]
        m.save()
        tok = ACTIVE.set((*ACTIVE.get(), m))
        try:
            yield p
        except BaseException as err:
            # an error raised after every output was written (no tuning trial met the budget)
            # still leaves no stale file; any other keeps the earlier outputs
            if fresh and getattr(err, "outputs_complete", False):
                m.drop_stale()
            raise
        finally:
            ACTIVE.reset(tok)
        if fresh:
            m.drop_stale()
