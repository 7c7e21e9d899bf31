"""The outcome of one closed-loop run: its data, its measures and its own plots."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from smcarm.analysis.metrics import DEFAULT_LOST, DEFAULT_STEP_TOL

#: Format version of :meth:`Result.save` files (docs/outputs.md).
NPZ_FORMAT = 1
#: Arrays of a saved result: name → (unit, meaning). ``x``/``x_ref`` only for task-space runs.
SIGNALS = {
    "t": ("s", "time"),
    "q": ("rad", "joint position"),
    "dq": ("rad/s", "joint velocity"),
    "q_ref": ("rad", "reference joint position"),
    "dq_ref": ("rad/s", "reference joint velocity"),
    "ddq_ref": ("rad/s^2", "reference joint acceleration"),
    "tau": ("N m", "applied joint torque"),
    "qdd": ("rad/s^2", "plant joint acceleration"),
    "z": ("-", "controller internal states"),
    "x": ("m", "end-effector position"),
    "x_ref": ("m", "desired end-effector position"),
    "err": ("rad", "local error estimate of q over the step ending at t (NaN: none)"),
}


@dataclass
class Result:
    """Time histories of one run, sampled every simulation step (rows = times).

    Attributes
    ----------
    t : ndarray (N,)
        Times [s].
    q, dq : ndarray (N, n)
        Joint positions [rad] and velocities [rad/s].
    q_ref, dq_ref, ddq_ref : ndarray (N, n)
        Joint reference and its derivatives.
    tau : ndarray (N, n)
        Applied torque [N·m].
    qdd : ndarray (N, n)
        Plant acceleration [rad/s²].
    z : ndarray (N, nz)
        Controller internal states (BIFTSMC: ``s``, ``∫(ξ3ϑ3 + ϑ2)``, ``u_sw``, n each).
    x, x_ref : ndarray (N, d) or None
        Actual and desired end-effector positions [m] for task-space references.
    controller, scenario : str
        Labels.
    window : tuple of float
        Evaluation window of the metrics [s].
    task_labels : tuple of str
        Names of the task-space coordinates.
    lost : tuple of float
        Thresholds of the ``lost`` status: window RMS joint error [rad] and task error [m].
    torque_limit, velocity_limit : ndarray (n,) or None
        The model's limits, for the ``tau_peak_ratio`` / ``dq_peak_ratio`` metrics.
    err : ndarray (N,) or None
        Local error estimate [rad] of the joint positions over the step that ends at each
        sample, ``max_i |q_i − q̂_i|`` (DP5's embedded pair; NaN at ``t = 0`` and where there
        is none; None: not recorded). Its window mean over the largest window RMS joint error is
        the ``step_err`` metric.
    step_tol : float
        ``step_err`` above which the run is flagged ``step-dependent`` (``[metrics] step_tol``).
    status : str
        ``"ok"`` or ``"lost"`` for a finished run (``"diverged"`` / ``"error"`` are rows of
        runs that gave no Result); see :func:`smcarm.analysis.metrics.run_status`.
    status_detail : str
        One line saying why (the worst error against its threshold, limits exceeded).
    """

    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    q_ref: np.ndarray
    dq_ref: np.ndarray
    ddq_ref: np.ndarray
    tau: np.ndarray
    qdd: np.ndarray
    z: np.ndarray
    x: np.ndarray | None
    x_ref: np.ndarray | None
    controller: str
    scenario: str
    window: tuple[float, float] = (1.0, 15.0)
    task_labels: tuple[str, ...] = ("x", "y")
    lost: tuple[float, float] = DEFAULT_LOST
    torque_limit: np.ndarray | None = None
    velocity_limit: np.ndarray | None = None
    err: np.ndarray | None = None
    step_tol: float = DEFAULT_STEP_TOL
    status: str = "ok"
    status_detail: str = ""

    @property
    def n(self) -> int:
        """Number of joints."""
        return self.q.shape[1]

    @property
    def e(self) -> np.ndarray:
        """Joint position error ``q − q_ref``."""
        return self.q - self.q_ref

    @property
    def de(self) -> np.ndarray:
        """Joint velocity error ``q̇ − q̇_ref``."""
        return self.dq - self.dq_ref

    def metrics(self, t0: float | None = None, t1: float | None = None) -> dict[str, float]:
        """All measures over the window (default: the scenario's); see
        :mod:`smcarm.analysis.metrics`."""
        from smcarm.analysis.metrics import metrics

        w0, w1 = self.window
        return metrics(self, w0 if t0 is None else t0, w1 if t1 is None else t1)

    def rms_errors(self, t0: float | None = None, t1: float | None = None) -> dict[str, float]:
        """RMS errors of Eq. (51) over the window."""
        from smcarm.analysis.metrics import rms_errors

        w0, w1 = self.window
        return rms_errors(self, w0 if t0 is None else t0, w1 if t1 is None else t1)

    def save(self, path) -> Path:
        """Write the time series and labels to an NPZ file (format: docs/outputs.md).

        Every array is stored as it is (bit for bit); a ``metadata`` entry holds JSON with the
        signal names, units, controller, scenario, window and task labels.
        """
        from smcarm.outputs.folders import write_bytes_atomic

        arrays = {k: getattr(self, k) for k in SIGNALS if getattr(self, k) is not None}
        meta = {"format": "smcarm.Result", "version": NPZ_FORMAT,
                "controller": self.controller, "scenario": self.scenario,
                "window": [float(w) for w in self.window],
                "task_labels": list(self.task_labels),
                "signals": {k: {"unit": SIGNALS[k][0], "meaning": SIGNALS[k][1],
                                "shape": list(v.shape)} for k, v in arrays.items()}}
        extra = self._extra_metadata()
        if extra:
            meta["extra"] = extra
        import io

        buf = io.BytesIO()
        np.savez(buf, metadata=np.array(json.dumps(meta, sort_keys=True)), **arrays)
        return write_bytes_atomic(Path(path), buf.getvalue())

    def _extra_metadata(self) -> dict:
        """JSON-safe scalar fields added to Result after format 1 (kept on a round trip)."""
        import dataclasses

        known = set(SIGNALS) | {"controller", "scenario", "window", "task_labels"}
        out = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name not in known and (v is None or isinstance(v, str | int | float | bool)):
                out[f.name] = v
        return out

    def plot(self, path=None):
        """Overview figure of this run (errors, velocity errors, torques).

        Parameters
        ----------
        path : str or Path, optional
            Where to save a PNG; the figure is returned either way.
        """
        from smcarm.outputs.figures import plot_comparison

        return plot_comparison([self], path=path)


#: Largest saved-result file :func:`load_result` reads [bytes], on disk and decompressed alike.
MAX_RESULT_BYTES = 1 << 31


def _npz_members(data: bytes, label: str, max_bytes: int) -> dict[str, tuple]:
    """Each ``.npy`` member's (dtype, shape) from its header, checked before any array is
    allocated: a header may claim any shape, and NumPy allocates what it claims."""
    import io
    import zipfile

    from smcarm.errors import SmcarmError

    out, total = {}, 0
    with zipfile.ZipFile(io.BytesIO(data)) as zf:
        for info in zf.infolist():
            name = info.filename.removesuffix(".npy")
            with zf.open(info) as fh:
                version = np.lib.format.read_magic(fh)
                if version == (1, 0):
                    shape, fortran, dtype = np.lib.format.read_array_header_1_0(fh)
                else:
                    shape, fortran, dtype = np.lib.format.read_array_header_2_0(fh)
            if dtype.hasobject:
                raise SmcarmError(f"{label}: array {name!r} holds Python objects; a saved "
                                  "result holds numbers and one JSON string")
            nbytes = int(np.prod(shape, dtype=np.float64)) * dtype.itemsize
            total += nbytes
            if total > max_bytes:
                raise SmcarmError(f"{label}: its arrays would take {total} bytes in memory, "
                                  f"over the limit of {max_bytes} bytes")
            out[name] = (dtype, shape)
    return out


def _meta_field(meta: dict, key: str, kind, label: str, default=None):
    """``meta[key]`` checked against ``kind`` (a type or a predicate)."""
    from smcarm.errors import SmcarmError

    if key not in meta:
        if default is not None:
            return default
        raise SmcarmError(f"{label}: metadata has no {key!r}; not a saved smcarm result")
    v = meta[key]
    ok = kind(v) if callable(kind) and not isinstance(kind, type) else isinstance(v, kind)
    if not ok:
        raise SmcarmError(f"{label}: metadata {key!r} is {type(v).__name__} "
                          f"{json.dumps(v)[:60]}, not what a saved result holds")
    return v


def load_result(path, max_bytes: int = MAX_RESULT_BYTES) -> Result:
    """Read a file written by :meth:`Result.save`; arrays come back bit for bit.

    Parameters
    ----------
    path : path-like
        The ``.npz`` file.
    max_bytes : int
        Largest file, and largest total of its decompressed arrays, accepted [bytes].

    Raises
    ------
    SmcarmError
        One line naming the file: not a regular file (a FIFO is refused, not waited on), over
        ``max_bytes`` on disk or once decompressed, not an NPZ, or not a saved smcarm result
        (metadata missing, of the wrong type or of another format version).
    """
    import dataclasses
    import io
    import zipfile

    from smcarm._files import read_regular
    from smcarm.errors import SmcarmError

    label = str(path)
    data = read_regular(path, max_bytes, "a saved result (NPZ)", SmcarmError)
    if not data:
        raise SmcarmError(f"{label}: empty file, not a saved smcarm result")
    try:
        members = _npz_members(data, label, max_bytes)
        if "metadata" not in members:
            raise SmcarmError(f"{label}: not a saved smcarm result (no metadata entry)")
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            raw = npz["metadata"]
            if raw.shape != () or raw.dtype.kind not in "US":
                raise SmcarmError(f"{label}: its metadata is not one JSON string")
            meta = json.loads(str(raw[()]))
            arrays = {k: npz[k] for k in SIGNALS if k in npz.files}
    except SmcarmError:
        raise
    except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile) as err:
        raise SmcarmError(f"{label}: not a saved smcarm result ({type(err).__name__})") from None
    if not isinstance(meta, dict) or meta.get("format") != "smcarm.Result":
        raise SmcarmError(f"{label}: not a saved smcarm result (no smcarm metadata)")
    version = meta.get("version")
    if not isinstance(version, int) or version > NPZ_FORMAT:
        raise SmcarmError(f"{label}: saved result format {version!r}; this smcarm reads "
                          f"formats up to {NPZ_FORMAT}")

    def is_window(v):
        return (isinstance(v, list) and len(v) == 2
                and all(isinstance(x, int | float) and not isinstance(x, bool) for x in v))

    def is_labels(v):
        return isinstance(v, list) and all(isinstance(x, str) for x in v)

    controller = _meta_field(meta, "controller", str, label)
    scenario = _meta_field(meta, "scenario", str, label)
    window = _meta_field(meta, "window", is_window, label)
    labels = _meta_field(meta, "task_labels", is_labels, label)
    extra_in = _meta_field(meta, "extra", dict, label, default={})
    for k in ("t", "q", "dq", "q_ref", "dq_ref", "tau"):
        if k not in arrays:
            raise SmcarmError(f"{label}: saved result has no {k!r} array")
    for k, a in arrays.items():
        if a.dtype.kind not in "fiu":
            raise SmcarmError(f"{label}: array {k!r} has dtype {a.dtype}, expected numbers")
    nt = arrays["t"].shape[0] if arrays["t"].ndim == 1 else -1
    for k, a in arrays.items():
        if nt < 0 or a.ndim == 0 or a.shape[0] != nt:
            raise SmcarmError(f"{label}: array {k!r} has shape {a.shape}; every signal has one "
                              f"row per time (t has shape {arrays['t'].shape})")
    fields = {f.name: f for f in dataclasses.fields(Result)}
    extra = {k: v for k, v in extra_in.items() if k in fields and k not in SIGNALS}
    for k, v in extra.items():
        want = type(fields[k].default)
        if (want is str and not isinstance(v, str)) or not (
                v is None or isinstance(v, str | int | float | bool)):
            raise SmcarmError(f"{label}: metadata 'extra.{k}' is {type(v).__name__}, "
                              f"expected {want.__name__}")
    return Result(**{k: arrays.get(k) for k in SIGNALS}, controller=controller,
                  scenario=scenario, window=tuple(float(w) for w in window),
                  task_labels=tuple(labels), **extra)
