"""A compile cache that heals: every kind of damaged entry is detected, rebuilt and announced in
one notice line; a cache that cannot be written falls back to compiling in memory.

Each case runs in fresh processes (Numba reads its disk cache only when a process first calls a
function), on a tiny generated module so that a rebuild costs a fraction of a second; one case
runs the real closed loop.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"

# The module a process imports through import_generated and calls through call_generated; the
# answer is checked against plain Python arithmetic.
PROBE = textwrap.dedent('''
    import sys
    from smcarm.engine import cache

    SOURCE = """from numba import njit

    jit = njit(cache=True)


    @jit
    def f(x):
        return 3.0 * x + 1.0


    @jit
    def g(x):
        return x * x
    """
    name = "smcarm_loop_healtest0000000000000"
    y = cache.call_generated(lambda: cache.import_generated(name, SOURCE), "f", 2.0)
    z = cache.call_generated(lambda: cache.import_generated(name, SOURCE), "g", 3.0)
    assert (y, z) == (3.0 * 2.0 + 1.0, 9.0), (y, z)
    print("ok", y, z)
''')


def _run(cache: Path, code: str = PROBE) -> subprocess.CompletedProcess:
    env = {**os.environ, "SMCARM_CACHE_DIR": str(cache), "PYTHONPATH": str(SRC)}
    env.pop("NUMBA_CACHE_DIR", None)
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                          text=True, timeout=300)


@pytest.fixture(scope="module")
def pristine(tmp_path_factory) -> Path:
    """A cache holding the probe's compiled entries and their recorded checksums."""
    d = tmp_path_factory.mktemp("pristine")
    first = _run(d)
    assert first.returncode == 0 and first.stdout.startswith("ok"), first.stderr
    again = _run(d)  # loads from the disk cache, no notice
    assert again.returncode == 0 and again.stderr == "", again.stderr
    names = sorted(p.name for p in (d / "__pycache__").iterdir())
    assert any(n.endswith(".nbc") for n in names) and any(n.endswith(".sums.json")
                                                          for n in names), names
    return d


def _entry(cache: Path, fn: str, suffix: str) -> Path:
    return next(p for p in (cache / "__pycache__").iterdir()
                if f".{fn}-" in p.name and p.name.endswith(suffix))


def _flip_keep_mtime(p: Path) -> None:
    """A bit flip that leaves size and mtime alone (bit rot): Numba itself cannot see it."""
    st = p.stat()
    b = bytearray(p.read_bytes())
    b[len(b) // 2] ^= 0x10
    p.write_bytes(bytes(b))
    os.utime(p, ns=(st.st_atime_ns, st.st_mtime_ns))


DAMAGE = {
    "garbage module": lambda d: next(d.glob("smcarm_loop_*.py")).write_text("garbage(\n"),
    "empty module": lambda d: next(d.glob("smcarm_loop_*.py")).write_text(""),
    "random index": lambda d: _entry(d, "f", ".nbi").write_bytes(os.urandom(300)),
    "truncated data": lambda d: os.truncate(_entry(d, "f", ".nbc"), 100),
    "flipped data": lambda d: _flip_keep_mtime(_entry(d, "f", ".nbc")),
}


@pytest.mark.parametrize("case", sorted(DAMAGE))
def test_damaged_entry_is_rebuilt_with_one_notice(pristine, tmp_path, case):
    d = tmp_path / "cache"
    shutil.copytree(pristine, d)
    DAMAGE[case](d)
    healed = _run(d)
    assert healed.returncode == 0 and healed.stdout.startswith("ok"), healed.stderr
    notes = healed.stderr.strip().splitlines()
    assert len(notes) == 1 and notes[0].startswith("smcarm: notice: rebuilt damaged "
                                                   "compile-cache entries"), notes
    assert str(d) in notes[0]
    after = _run(d)  # healed for good: the next process loads quietly
    assert after.returncode == 0 and after.stderr == "", after.stderr


def test_unwritable_cache_compiles_in_memory(tmp_path):
    """A full disk while Numba saves (simulated: root ignores permissions) ends in one notice
    and a correct answer, and nothing is left half-written."""
    code = textwrap.dedent('''
        import errno
        from numba.core import caching

        def full(*a, **k):
            raise OSError(errno.ENOSPC, "No space left on device")
        caching.IndexDataCacheFile.save = full
    ''') + PROBE
    out = _run(tmp_path / "cache", code)
    assert out.returncode == 0 and out.stdout.startswith("ok"), out.stderr
    notes = out.stderr.strip().splitlines()
    assert len(notes) == 1 and "cannot be written (No space left on device)" in notes[0]
    assert "compiling in memory" in notes[0]


def test_closed_loop_heals_a_truncated_entry(ctc_cold_compile, tmp_path):
    """The real engine: a truncated compiled loop is rebuilt, and the run equals the run made
    before the damage (bit for bit). The cache starts as a copy of conftest's cold compile of
    this loop (``ctc_cold_compile``, same layout as ``_run``'s), so only the rebuild compiles."""
    code = ("import smcarm, numpy as np\n"
            "r = smcarm.simulate(smcarm.paper_scenario(1, 'ctc').with_sim(t_end=2.0))\n"
            "print(repr(float(np.abs(r.tau).sum())))\n")
    d = tmp_path / "cache"
    shutil.copytree(ctc_cold_compile[0], d)
    first = _run(d, code)
    assert first.returncode == 0 and first.stderr == "", first.stderr  # the copy loads quietly
    loop = next(p for p in (d / "__pycache__").iterdir()
                if ".loop-" in p.name and p.name.endswith(".nbc"))
    os.truncate(loop, 64)
    healed = _run(d, code)
    assert healed.returncode == 0, healed.stderr
    assert healed.stdout == first.stdout
    notes = healed.stderr.strip().splitlines()
    assert len(notes) == 1 and "rebuilt damaged compile-cache entries" in notes[0], notes


def _cli(d: Path, *args: str) -> subprocess.CompletedProcess:
    code = "import sys; from smcarm.cli import main; sys.exit(main(sys.argv[1:]))"
    env = {**os.environ, "SMCARM_CACHE_DIR": str(d), "PYTHONPATH": str(SRC)}
    env.pop("NUMBA_CACHE_DIR", None)
    return subprocess.run([sys.executable, "-c", code, *args], env=env, capture_output=True,
                          text=True, timeout=120)


USER_LAW = "smcarm_law_" + "f" * 20  # a user's file that only looks like a generated one


def test_cache_command_lists_and_clears_only_its_own_files(pristine, tmp_path):
    d = tmp_path / "cache"
    shutil.copytree(pristine, d)
    (d / "notes.txt").write_text("mine")
    (d / "__pycache__" / "other.cpython-311.pyc").write_bytes(b"not smcarm's")
    (d / f"{USER_LAW}.py").write_text("# my own law\n")
    (d / "__pycache__" / f"{USER_LAW}.torque-3.py311.nbi").write_bytes(b"mine too")
    show = _cli(d, "cache")
    assert show.returncode == 0, show.stderr
    assert f"compile cache: {d}" in show.stdout and "1 modules" in show.stdout
    assert "smcarm_loop_healtest" in show.stdout and USER_LAW not in show.stdout
    clear = _cli(d, "cache", "--clear")
    assert clear.returncode == 0 and "cleared 1 compiled modules" in clear.stdout
    left = sorted(p.name for p in d.rglob("*") if p.is_file())
    assert left == sorted(["notes.txt", "other.cpython-311.pyc", "smcarm-index.txt",
                           f"{USER_LAW}.py", f"{USER_LAW}.torque-3.py311.nbi"])
    assert (d / "notes.txt").read_text() == "mine"
    assert (d / f"{USER_LAW}.py").read_text() == "# my own law\n"
    assert (d / "smcarm-index.txt").read_text() == ""  # the cleared module left the index


def test_a_clear_that_fails_says_so_and_counts_true(pristine, tmp_path):
    """Numba's data files cannot be deleted (simulated: unlink raises PermissionError, as on
    a read-only folder, which root would not see): exit 2, one error line, 0 modules cleared,
    every such file still there and the module still listed; a clear that can delete then
    clears it."""
    d = tmp_path / "cache"
    shutil.copytree(pristine, d)
    code = textwrap.dedent('''
        import sys
        from pathlib import Path
        real = Path.unlink

        def unlink(self, *a, **k):
            if self.suffix == ".nbc":
                raise PermissionError(13, "Permission denied")
            return real(self, *a, **k)

        Path.unlink = unlink
        from smcarm.cli import main
        sys.exit(main(["cache", "--clear"]))
    ''')
    failed = _run(d, code)
    assert failed.returncode == 2 and failed.stdout == ""
    lines = failed.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"smcarm: error: {d}: could not delete 2 ")
    assert "Permission denied" in lines[0] and "cleared 0 compiled modules" in lines[0]
    assert len(list((d / "__pycache__").glob("*.nbc"))) == 2
    assert "smcarm_loop_healtest" in (d / "smcarm-index.txt").read_text()
    assert "smcarm_loop_healtest" in _cli(d, "cache").stdout
    clear = _cli(d, "cache", "--clear")
    assert clear.returncode == 0 and "cleared 1 compiled modules" in clear.stdout
    assert clear.stderr == "" and not list((d / "__pycache__").glob("*.nb?"))


def _read_only(folders: list[Path], on: bool) -> bool:
    """Make ``folders`` read-only (``on``) or writable again: chmod, or for root (whom
    permissions do not stop) the immutable attribute. False where neither can be set."""
    if os.geteuid() != 0:
        for f in folders:
            f.chmod(0o555 if on else 0o755)
        return True
    flag = "+i" if on else "-i"
    return all(subprocess.run(["chattr", flag, str(f)], capture_output=True).returncode == 0
               for f in folders) if shutil.which("chattr") else False


@pytest.mark.skipif(os.name != "posix", reason="POSIX permissions")
def test_a_clear_of_a_read_only_cache_exits_2(pristine, tmp_path):
    d = tmp_path / "cache"
    shutil.copytree(pristine, d)
    before = sorted(p.name for p in d.rglob("*"))
    folders = [d, d / "__pycache__"]
    try:
        if not _read_only(folders, True):
            pytest.skip("root, and no immutable attribute here (the unlink case simulates it)")
        clear = _cli(d, "cache", "--clear")
    finally:
        _read_only(folders, False)
    assert clear.returncode == 2 and clear.stdout == ""
    assert "could not delete" in clear.stderr and "cleared 0 compiled modules" in clear.stderr
    assert "Traceback" not in clear.stderr and len(clear.stderr.strip().splitlines()) == 1
    assert sorted(p.name for p in d.rglob("*")) == before


# Numba's own entries of the package's cache=True kernels (smcarm._jit.cached_kernel), in a
# folder of their own (NUMBA_CACHE_DIR): two of them called, checked against plain NumPy.
KERNELS = textwrap.dedent('''
    import numpy as np
    from smcarm.analysis.metrics import rms_diff
    from smcarm.scenario.references import solve_batched

    a = np.arange(20.0).reshape(10, 2)
    b = np.cos(a)
    got = rms_diff(a, b, slice(2, 9))
    assert np.allclose(got, np.sqrt(np.mean((a[2:9] - b[2:9]) ** 2, axis=0)), rtol=1e-15), got
    J = np.array([[[2.0, 1.0], [0.5, 3.0]]] * 3)
    x, k = solve_batched(J, np.ones((3, 2)), 1e-6)
    assert k == -1 and np.allclose(np.einsum("kij,kj->ki", J, x), 1.0, rtol=1e-14), x
    print("ok")
''')


def _run_kernels(numba_dir: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(numba_dir), "PYTHONPATH": str(SRC),
           "SMCARM_CACHE_DIR": str(numba_dir / "smcarm")}
    return subprocess.run([sys.executable, "-c", KERNELS], env=env, capture_output=True,
                          text=True, timeout=300)


@pytest.fixture(scope="module")
def kernels_pristine(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("kernels")
    first = _run_kernels(d)
    assert first.returncode == 0 and first.stdout == "ok\n", first.stderr
    again = _run_kernels(d)
    assert again.returncode == 0 and again.stderr == "", again.stderr
    return d


def _kernel_entries(d: Path, suffix: str) -> list[Path]:
    return sorted(p for p in d.rglob(f"*{suffix}")
                  if "_rms_diff_kernel" in p.name or "_solve_batched" in p.name)


@pytest.mark.parametrize("damage", ["truncated index", "truncated data", "flipped data"])
def test_numbas_own_entries_of_cached_kernels_heal(kernels_pristine, tmp_path, damage):
    """Every entry of the two kernels damaged at once: one notice (no UnpicklingError
    traceback), the right answers, and the next run loads quietly."""
    d = tmp_path / "numba"
    shutil.copytree(kernels_pristine, d)
    suffix = ".nbi" if damage == "truncated index" else ".nbc"
    hit = _kernel_entries(d, suffix)
    assert len(hit) == 2, hit
    for p in hit:
        if damage == "flipped data":
            _flip_keep_mtime(p)
        else:
            os.truncate(p, p.stat().st_size // 3)
    healed = _run_kernels(d)
    assert healed.returncode == 0 and healed.stdout == "ok\n", healed.stderr
    notes = healed.stderr.strip().splitlines()
    assert len(notes) == 1 and notes[0].startswith(
        "smcarm: notice: rebuilt damaged compile-cache entries of smcarm's cached kernels"), notes
    after = _run_kernels(d)
    assert after.returncode == 0 and after.stderr == "", after.stderr


def test_every_cached_kernel_of_the_package_heals():
    """Each disk-cached dispatcher in smcarm's modules carries the healing cache."""
    import importlib
    import pkgutil

    import smcarm
    from smcarm._numba import HealingCache

    cached = {}
    for info in pkgutil.walk_packages(smcarm.__path__, "smcarm."):
        try:
            mod = importlib.import_module(info.name)
        except ImportError:  # an optional extra (MuJoCo, Pinocchio) that is not installed
            continue
        for v in vars(mod).values():
            cache = getattr(v, "_cache", None)
            if getattr(v, "py_func", None) is not None and type(cache).__name__ != "NullCache":
                cached[f"{v.py_func.__module__}.{v.py_func.__name__}"] = cache
    assert {"smcarm.scenario.references._solve_batched",
            "smcarm.analysis.metrics._rms_diff_kernel"} <= set(cached)
    plain = sorted(k for k, c in cached.items() if not isinstance(c, HealingCache))
    assert plain == [], plain
