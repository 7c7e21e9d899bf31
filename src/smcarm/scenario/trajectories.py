"""Trajectories through samples: a user's file of times and positions, and minimum-jerk moves.

A :class:`Trajectory` is a piecewise polynomial of degree 5 in time through given points, with
its first and second derivatives. It serves as a joint reference (``sample(t) -> (q, q̇, q̈)``,
wrapped in :class:`~smcarm.scenario.references.LimitChecked`) or as a task-space path
(``position``, ``velocity``, ``acceleration``, turned into joint references by the model's
inverse kinematics in :class:`~smcarm.scenario.references.TaskSpaceReference` or
:class:`~smcarm.scenario.references.IKReference`).

Why degree 5: the laws feed ``q̈_ref`` straight into the torque (computed torque's
``M q̈_ref``), so the reference must be C² at least. A cubic spline is C² but its ``q̈`` is
piecewise linear: the torque kinks at every sample and the fifth-order integrator's step sees a
jump in jerk there. A quintic spline is C⁴ (jerk and snap continuous), so the closed loop sees
a smooth input; its interpolation error also falls as ``h⁶`` instead of ``h⁴``.

Fits (``fit``):

- ``"free"``: the interpolating quintic spline of :func:`scipy.interpolate.make_interp_spline`
  (``k = 5``, not-a-knot ends): the end velocities and accelerations follow the data. Needs at
  least 6 samples. Past the last sample the end polynomial is continued.
- ``"rest"``: the interpolating quintic spline with ``ẋ = ẍ = 0`` at the first and last sample
  (clamped ends), held at its end points outside. Through via points at given times this is the
  minimum-jerk trajectory (Flash and Hogan 1985): minimising ``∫ ‖d³x/dt³‖² dt`` gives
  ``x⁽⁶⁾ = 0`` on each segment and continuity of the derivatives up to the fourth at each via
  point, which is exactly a quintic spline; with two points it is the closed-form
  ``x₀ + (x₁ − x₀)(10 s³ − 15 s⁴ + 6 s⁵)``, ``s = (t − t₀)/(t₁ − t₀)``.
- ``"stop"``: that closed-form rest-to-rest polynomial on every segment: the motion stops at
  every via point (``ẋ = ẍ = 0`` there), C² overall.

Files (:func:`read_samples`): a CSV (one row per time: ``t`` then one column per coordinate,
comma separated; ``#`` comments, blank lines and one header line are skipped) or an NPZ (arrays
``t`` and ``q`` for joint positions, or ``t`` and ``x`` for task positions). Every failure is one
:class:`~smcarm.errors.ScenarioError` line naming the scenario file, the field
(``reference.path``), the data file and what was expected.
"""

from __future__ import annotations

import hashlib
import io
import math
import zipfile
import zlib
from bisect import bisect_right
from dataclasses import dataclass
from lzma import LZMAError
from pathlib import Path

import numpy as np

from smcarm._files import read_regular
from smcarm.errors import ScenarioError

#: Polynomial degree of every trajectory.
DEGREE = 5
#: The fits a trajectory can have (see the module docstring).
FITS = ("free", "rest", "stop")
#: Largest data file read [bytes] (about 500 000 rows of a 6-joint CSV).
MAX_DATA_BYTES = 16 << 20
#: Largest decompressed size of an NPZ's two arrays together [bytes]: four times the file cap,
#: as a compressed NPZ holds more than its file's bytes.
MAX_NPZ_ARRAY_BYTES = 4 * MAX_DATA_BYTES
#: Fewest samples of each fit: not-a-knot needs ``DEGREE + 1``, a clamped one two.
MIN_SAMPLES = {"free": DEGREE + 1, "rest": 2, "stop": 2}


@dataclass(frozen=True)
class DataSource:
    """Where a trajectory's samples came from.

    Parameters
    ----------
    given : str
        The path as the scenario wrote it (``"arm.csv"``, ``"smcarm:paper-circle.csv"``).
    path : Path
        The file read, resolved.
    sha256 : str
        SHA-256 of the file's bytes (hex), recorded in resolved scenarios.
    shipped : bool
        True for a data file shipped with smcarm (written back as ``smcarm:NAME``).
    """

    given: str
    path: Path
    sha256: str
    shipped: bool = False


@dataclass(frozen=True)
class Trajectory:
    """A piecewise quintic through ``points`` at ``times``, with its derivatives.

    Parameters
    ----------
    times : ndarray, shape (P,)
        Strictly increasing, finite times [s].
    points : ndarray, shape (P, m)
        Positions at those times (joint angles [rad] or task coordinates [m]).
    fit : str
        ``"free"``, ``"rest"`` or ``"stop"`` (module docstring).
    origin : DataSource, optional
        The file the samples were read from (``None``: given in the scenario).
    field : str
        Field named in errors.

    Raises
    ------
    ScenarioError
        Wrong shapes, too few samples for the fit, times not strictly increasing, a value not
        finite.
    """

    times: np.ndarray
    points: np.ndarray
    fit: str = "free"
    origin: DataSource | None = None
    field: str = "reference.times"

    def __post_init__(self):
        from scipy.interpolate import BPoly, make_interp_spline

        T = np.asarray(self.times, dtype=float)
        P = np.asarray(self.points, dtype=float)
        if self.fit not in FITS:
            raise ScenarioError(f"expected a fit in {list(FITS)}, got {self.fit!r}",
                                field=self.field)
        need = MIN_SAMPLES[self.fit]
        if T.ndim != 1 or P.ndim != 2 or P.shape[0] != T.shape[0] or P.shape[1] < 1:
            raise ScenarioError(f"expected times of shape (P,) and points of shape (P, m), got "
                                f"{T.shape} and {P.shape}", field=self.field)
        if len(T) < need:
            raise ScenarioError(f"expected at least {need} samples for fit {self.fit!r}, got "
                                f"{len(T)}", field=self.field)
        if not (np.all(np.isfinite(T)) and np.all(np.isfinite(P))):
            raise ScenarioError("expected finite times and points", field=self.field)
        if not np.all(np.diff(T) > 0):
            k = int(np.flatnonzero(np.diff(T) <= 0)[0]) + 1
            raise ScenarioError(f"expected strictly increasing times, got t[{k}] = {T[k]:g} s "
                                f"after t[{k - 1}] = {T[k - 1]:g} s", field=self.field)
        T.flags.writeable = P.flags.writeable = False
        object.__setattr__(self, "times", T)
        object.__setattr__(self, "points", P)
        try:
            with np.errstate(all="ignore"):  # an overflow is reported below
                if self.fit == "stop":  # Hermite quintics, zero end velocity and acceleration
                    z = np.zeros(P.shape[1])
                    f = BPoly.from_derivatives(T, [[p, z, z] for p in P])
                    breaks = T
                else:
                    bc = None
                    if self.fit == "rest":
                        z = np.zeros(P.shape[1])
                        bc = ([(1, z), (2, z)], [(1, z), (2, z)])
                    f = make_interp_spline(T, P, k=DEGREE, bc_type=bc)
                    breaks = np.unique(f.t[DEGREE:-DEGREE])
                # The power-basis form (Taylor coefficients at each segment's left end, from
                # the right) of SciPy's polynomials: evaluated by Horner's rule, one time is a
                # few float operations, the same in sample (arrays) and sample_into (floats).
                x0 = breaks[:-1]
                coef = np.stack([f(x0, d) / math.factorial(d) for d in range(DEGREE + 1)],
                                axis=-1)
        except (ValueError, np.linalg.LinAlgError) as err:
            raise ScenarioError(f"no quintic spline fits these samples ({err})",
                                field=self.field) from None
        if not np.all(np.isfinite(coef)):
            raise ScenarioError("the spline through these samples overflows (times too close "
                                "together for their values?)", field=self.field)
        object.__setattr__(self, "_f", f)
        object.__setattr__(self, "_breaks", breaks.tolist())
        object.__setattr__(self, "_coef", coef)  # (segments, m, DEGREE + 1), ascending powers
        object.__setattr__(self, "_hold", self.fit != "free")

    @property
    def dim(self) -> int:
        """Number of coordinates ``m``."""
        return int(self.points.shape[1])

    @property
    def span(self) -> tuple[float, float]:
        """First and last time of the samples [s]."""
        return float(self.times[0]), float(self.times[-1])

    def _eval(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Horner's rule on each time's segment: the operations of :meth:`sample_into`, on
        arrays, so that both give the same bits."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        B = np.asarray(self._breaks)
        tc = np.clip(t, B[0], B[-1]) if self._hold else t
        seg = np.clip(np.searchsorted(B, tc, side="right") - 1, 0, len(B) - 2)
        h = (tc - B[seg])[:, None]
        c0, c1, c2, c3, c4, c5 = np.moveaxis(self._coef[seg], -1, 0)
        q = c0 + h * (c1 + h * (c2 + h * (c3 + h * (c4 + h * c5))))
        dq = c1 + h * (2 * c2 + h * (3 * c3 + h * (4 * c4 + h * 5 * c5)))
        ddq = 2 * c2 + h * (6 * c3 + h * (12 * c4 + h * 20 * c5))
        if self._hold:
            rest = ((t < B[0]) | (t > B[-1]))[:, None]  # at rest outside the samples
            dq = np.where(rest, 0.0, dq)
            ddq = np.where(rest, 0.0, ddq)
        return q, dq, ddq

    def position(self, t) -> np.ndarray:
        """Positions at times ``t``, shape ``(len(t), m)``."""
        return self._eval(t)[0]

    def velocity(self, t) -> np.ndarray:
        """First derivative at times ``t``, shape ``(len(t), m)``."""
        return self._eval(t)[1]

    def acceleration(self, t) -> np.ndarray:
        """Second derivative at times ``t``, shape ``(len(t), m)``."""
        return self._eval(t)[2]

    def sample(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(q, q̇, q̈)`` at times ``t`` (rows = times): the trajectory as a joint reference."""
        return self._eval(t)

    def sample_into(self, t: float, out) -> None:
        """``sample([t])`` written into the flat buffer ``out`` (``q``, ``q̇``, ``q̈``: ``3 m``
        floats), the same operations on floats (one small list per call)."""
        B = self._breaks
        m = self.dim
        rest = self._hold and (t < B[0] or t > B[-1])
        tc = min(max(t, B[0]), B[-1]) if self._hold else t
        seg = min(max(bisect_right(B, tc) - 1, 0), len(B) - 2)
        h = tc - B[seg]
        rows = self._coef[seg].tolist()
        for i in range(m):
            c0, c1, c2, c3, c4, c5 = rows[i]
            out[i] = c0 + h * (c1 + h * (c2 + h * (c3 + h * (c4 + h * c5))))
            if rest:
                out[m + i] = out[2 * m + i] = 0.0
            else:
                out[m + i] = c1 + h * (2 * c2 + h * (3 * c3 + h * (4 * c4 + h * 5 * c5)))
                out[2 * m + i] = 2 * c2 + h * (6 * c3 + h * (12 * c4 + h * 20 * c5))


def minimum_jerk(t, t0: float, t1: float, x0, x1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The closed-form rest-to-rest minimum-jerk move (Flash and Hogan 1985) and its first two
    derivatives: ``x = x₀ + (x₁ − x₀)(10 s³ − 15 s⁴ + 6 s⁵)``, ``s = (t − t₀)/(t₁ − t₀)``
    clipped to [0, 1].

    Returns ``(x, ẋ, ẍ)``, each of shape ``(len(t), m)``.
    """
    t = np.atleast_1d(np.asarray(t, dtype=float))
    x0, x1 = np.asarray(x0, dtype=float), np.asarray(x1, dtype=float)
    D = t1 - t0
    s = np.clip((t - t0) / D, 0.0, 1.0)[:, None]
    inside = ((t >= t0) & (t <= t1))[:, None]
    d = x1 - x0
    x = x0 + d * (10 * s**3 - 15 * s**4 + 6 * s**5)
    v = np.where(inside, d * (30 * s**2 - 60 * s**3 + 30 * s**4) / D, 0.0)
    a = np.where(inside, d * (60 * s - 180 * s**2 + 120 * s**3) / D**2, 0.0)
    return x, v, a


# ---- data files ------------------------------------------------------------------------------

def _fail(msg: str, data: str, source: str | None, field: str) -> ScenarioError:
    return ScenarioError(f"{data}: {msg}", source, field)


def read_samples(path: Path, columns: tuple[str, ...], key: str, source: str | None = None,
                 field: str = "reference.path", label: str | None = None
                 ) -> tuple[np.ndarray, np.ndarray, str]:
    """Times and positions from a CSV or NPZ file.

    Parameters
    ----------
    path : Path
        The file (``.csv`` or ``.npz``, by its suffix).
    columns : tuple of str
        Names of the position columns after ``t`` (``("q1", "q2")``, ``("x", "y", "z")``):
        their number is the count expected, the names go into messages.
    key : str
        The NPZ array holding the positions (``"q"`` or ``"x"``).
    source, field : str
        Scenario file and field named in errors.
    label : str, optional
        How the data file is named in messages (default: the path).

    Returns
    -------
    t : ndarray, shape (P,)
    values : ndarray, shape (P, len(columns))
    sha256 : str
        SHA-256 of the file's bytes.

    Raises
    ------
    ScenarioError
        Not a regular file, over :data:`MAX_DATA_BYTES`, an unknown suffix, a row or array of
        the wrong width, a value that is not a finite number, times not strictly increasing;
        for an NPZ, a damaged archive (bad CRC, sizes that disagree with a member's ``.npy``
        header, an encrypted member, an unknown compression method) or arrays whose headers
        declare more than :data:`MAX_NPZ_ARRAY_BYTES`, named by member and checked before
        anything is allocated.
        Whether the times cover the run is checked by the loader, which knows ``t_end``.
    """
    label = str(path) if label is None else label
    suffix = Path(path).suffix.lower()
    if suffix not in (".csv", ".npz"):
        raise _fail(f"expected a .csv or .npz file, got suffix {suffix or '(none)'!r}", label,
                    source, field)
    try:
        data = read_regular(path, MAX_DATA_BYTES, f"a reference data file ({suffix[1:]})",
                            ScenarioError, label)
    except ScenarioError as err:
        raise _fail(err.message, label, source, field) from None
    digest = hashlib.sha256(data).hexdigest()
    if suffix == ".csv":
        t, v = _read_csv(data, columns, label, source, field)
    else:
        t, v = _read_npz(data, columns, key, label, source, field)
    if len(t) < 2:
        raise _fail(f"expected at least 2 rows of samples, got {len(t)}", label, source, field)
    dt = np.diff(t)
    if not np.all(dt > 0):
        k = int(np.flatnonzero(~(dt > 0))[0]) + 1
        raise _fail(f"expected strictly increasing times, got t = {t[k]:g} s in sample "
                    f"{k + 1} after t = {t[k - 1]:g} s", label, source, field)
    return t, v, digest


def _read_csv(data: bytes, columns, label, source, field):
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as err:
        raise _fail(f"not UTF-8 text (byte 0x{data[err.start]:02x} at offset {err.start}); "
                    f"expected a CSV file", label, source, field) from None
    want = 1 + len(columns)
    names = ", ".join(("t", *columns))
    rows: list[list[float]] = []
    header_ok = True
    for lineno, line in enumerate(text.splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        cells = [c.strip() for c in line.split(",")]
        try:
            vals = [float(c) for c in cells]
        except ValueError:
            if header_ok and not rows:  # one header line, before any number
                header_ok = False
                if len(cells) != want:
                    raise _fail(f"line {lineno}: expected a header of {want} columns ({names}), "
                                f"got {len(cells)}", label, source, field) from None
                continue
            bad = next(c for c in cells if not _is_float(c))
            raise _fail(f"line {lineno}: expected numbers ({names}), got {bad[:40]!r}", label,
                        source, field) from None
        if len(vals) != want:
            raise _fail(f"line {lineno}: expected {want} columns ({names}), got {len(vals)}",
                        label, source, field)
        for j, x in enumerate(vals):
            if not math.isfinite(x):
                raise _fail(f"line {lineno}, column {j + 1} ({('t', *columns)[j]}): expected a "
                            f"finite number, got {cells[j]!r}", label, source, field)
        rows.append(vals)
    if not rows:
        raise _fail(f"no samples; expected rows of {want} columns ({names})", label, source,
                    field)
    arr = np.array(rows, dtype=float)
    return arr[:, 0].copy(), arr[:, 1:].copy()


def _is_float(c: str) -> bool:
    try:
        float(c)
    except ValueError:
        return False
    return True


#: Compression methods of an NPZ member that are read: ``numpy.savez`` stores,
#: ``numpy.savez_compressed`` deflates; Python's zipfile also reads bzip2 and LZMA.
_ZIP_METHODS = {zipfile.ZIP_STORED: "stored", zipfile.ZIP_DEFLATED: "deflate",
                zipfile.ZIP_BZIP2: "bzip2", zipfile.ZIP_LZMA: "lzma"}
#: Errors that a damaged member raises while it is read (bad CRC, a broken deflate stream,
#: a member shorter than its header, a method whose module is missing).
_MEMBER_ERRORS = (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError,
                  NotImplementedError, RuntimeError, LZMAError)


def _read_npz(data: bytes, columns, key, label, source, field):
    m = len(columns)
    try:
        zf = zipfile.ZipFile(io.BytesIO(data))
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as err:
        raise _fail(f"not a readable NPZ file ({type(err).__name__}: {err})", label, source,
                    field) from None
    with zf:
        # numpy's names: a member "t.npy" is the array "t"
        members = {i.filename.removesuffix(".npy"): i for i in zf.infolist()}
        have = sorted(members)
        for k in ("t", key):
            if k not in have:
                raise _fail(f"expected arrays 't' and {key!r}, found {have}", label, source,
                            field)
        budget = MAX_NPZ_ARRAY_BYTES
        t = _npz_member(zf, members["t"], "t", budget, label, source, field)
        v = _npz_member(zf, members[key], key, budget - t.nbytes, label, source, field)
    if v.ndim == 1 and m == 1:
        v = v[:, None]
    if t.ndim != 1 or v.ndim != 2 or v.shape != (t.shape[0], m):
        raise _fail(f"expected 't' of shape (P,) and {key!r} of shape (P, {m}) "
                    f"({', '.join(columns)}), got {t.shape} and {v.shape}", label, source,
                    field)
    t, v = t.astype(float), v.astype(float)
    for name, a in (("t", t), (key, v)):
        bad = ~np.isfinite(a)
        if np.any(bad):
            k = np.argwhere(bad)[0]
            raise _fail(f"array {name!r}: expected finite numbers, got {a[tuple(k)]} at index "
                        f"{tuple(int(i) for i in k)}", label, source, field)
    return t, v


def _npz_member(zf: zipfile.ZipFile, info: zipfile.ZipInfo, name: str, budget: int, label,
                source, field) -> np.ndarray:
    """One array of an NPZ file, its ``.npy`` header checked before anything is allocated.

    The zip directory's sizes and the ``.npy`` header's shape are claims: the header's shape
    times the item size must be the member's size in the directory and within ``budget``
    bytes, and the bytes read must be that many with a matching CRC (checked by zipfile).
    """
    where = f"member {info.filename!r}"

    def fail(msg: str) -> ScenarioError:
        return _fail(f"{where}: {msg}", label, source, field)

    if info.flag_bits & 0x1:
        raise fail("is encrypted; expected an unencrypted NPZ file (numpy.savez)")
    if info.compress_type not in _ZIP_METHODS:
        raise fail(f"uses zip compression method {info.compress_type}; expected one of "
                   f"{', '.join(_ZIP_METHODS.values())} (numpy.savez or savez_compressed)")
    fmt = np.lib.format
    try:
        with zf.open(info) as f:
            version = fmt.read_magic(f)
            if version == (1, 0):
                shape, fortran, dtype = fmt.read_array_header_1_0(f)
            elif version == (2, 0):
                shape, fortran, dtype = fmt.read_array_header_2_0(f)
            else:
                raise fail(f"is .npy format version {version[0]}.{version[1]}; expected 1.0 or "
                           "2.0")
            if dtype.hasobject:
                raise fail(f"cannot read its arrays: {name!r} holds Python objects (dtype "
                           f"{dtype}); expected real numbers")
            if dtype.kind not in "fiu":
                raise fail(f"array {name!r}: expected real numbers, got dtype {dtype}")
            nbytes = math.prod(shape) * dtype.itemsize  # Python ints: no overflow
            if nbytes > budget:
                raise fail(f"its header declares shape {shape} of {dtype}, {nbytes} bytes; "
                           f"at most {budget} are read")
            head = f.tell()
            if info.file_size != head + nbytes:
                raise fail(f"the zip directory gives {info.file_size} bytes, its .npy header "
                           f"declares {head + nbytes} (shape {shape} of {dtype}); the archive "
                           "is damaged")
            body = f.read(nbytes)
            if len(body) != nbytes or f.read(1):
                raise fail(f"holds {len(body)} bytes of data, its header declares {nbytes}; "
                           "the archive is damaged")
    except ScenarioError:
        raise
    except _MEMBER_ERRORS as err:
        first = (str(err).strip().splitlines() or [""])[0][:160]
        raise fail(f"cannot be read ({type(err).__name__}: {first}); the archive is damaged"
                   ) from None
    return np.frombuffer(body, dtype=dtype).reshape(shape, order="F" if fortran else "C")


def check_velocity(model, t: np.ndarray, dq: np.ndarray, field: str = "reference") -> None:
    """Raise a :class:`ScenarioError` naming the first time and joint where ``|q̇|`` exceeds the
    model's velocity limit (no-op for a model without one)."""
    lim = getattr(model, "velocity_limit", None)
    if lim is None:
        return
    lim = np.broadcast_to(np.asarray(lim, dtype=float), (model.n,))
    bad = np.abs(dq) > lim * (1 + 1e-12)
    if np.any(bad):
        k, i = np.argwhere(bad)[0]
        name = model.joint_names[i] if model.joint_names else f"{i + 1}"
        raise ScenarioError(
            f"the reference exceeds the velocity limit of joint {i + 1} ({name}) at "
            f"t = {t[k]:.4g} s: |dq| = {abs(dq[k, i]):.4g} rad/s, limit {lim[i]:.4g} rad/s "
            f"(slow the motion down: spread its times)", field=field)
