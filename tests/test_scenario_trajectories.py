"""References a user brings: ``type = "file"`` (CSV / NPZ samples through a quintic spline) and
``type = "minjerk"`` (via points), in joint and task space (smcarm.scenario.trajectories)."""

from __future__ import annotations

import hashlib
import io
import struct
import tomllib
import zipfile
from pathlib import Path

import numpy as np
import pytest

import smcarm
from smcarm.errors import ScenarioError
from smcarm.scenario import load_scenarios, scenarios_from_dict, shipped_path
from smcarm.scenario.references import Quintic
from smcarm.scenario.trajectories import Trajectory, minimum_jerk
from smcarm.scenario.writer import scenario_document, scenario_toml

# ---- the trajectory itself ---------------------------------------------------------------


def _knot_limits(f, tk, nu, d=1e-9):
    """The ``nu``-th derivative just left and just right of ``tk``."""
    return f(np.array([tk - d]), nu)[0], f(np.array([tk + d]), nu)[0]


def test_spline_derivatives_match_the_analytic_ones_of_a_known_motion():
    """Samples of q = [sin 1.3t, 0.4 cos 2t + 0.1 t] every 0.05 s: the quintic spline's q, q̇, q̈
    against the exact ones. Interpolation error of degree 5 goes as h⁶ f⁽⁶⁾: measured
    3e-10 / 2e-8 / 1e-6 in the interior, so 1e-8 / 5e-7 / 3e-5; the not-a-knot ends are
    looser (left out: the first and last 0.25 s)."""
    T = np.arange(0.0, 4.0 + 1e-9, 0.05)

    def exact(t):
        q = np.stack([np.sin(1.3 * t), 0.4 * np.cos(2 * t) + 0.1 * t], -1)
        dq = np.stack([1.3 * np.cos(1.3 * t), -0.8 * np.sin(2 * t) + 0.1], -1)
        ddq = np.stack([-1.69 * np.sin(1.3 * t), -1.6 * np.cos(2 * t)], -1)
        return q, dq, ddq

    tr = Trajectory(T, exact(T)[0], "free")
    t = np.linspace(0.25, 3.75, 3501)
    for got, want, tol in zip(tr.sample(t), exact(t), (1e-8, 5e-7, 3e-5), strict=True):
        np.testing.assert_allclose(got, want, rtol=0, atol=tol)
    np.testing.assert_allclose(tr.sample(T)[0], exact(T)[0], rtol=0, atol=1e-15)
    # and against central differences of its own q and q̇ (truncation ~h² · q⁽⁴⁾ ≈ 1e-10)
    h = 1e-5
    q, dq, ddq = tr.sample(t)
    np.testing.assert_allclose((tr.sample(t + h)[0] - tr.sample(t - h)[0]) / (2 * h), dq,
                               atol=1e-8)
    np.testing.assert_allclose((tr.sample(t + h)[1] - tr.sample(t - h)[1]) / (2 * h), ddq,
                               atol=1e-8)


@pytest.mark.parametrize("fit, smooth", [("free", 4), ("rest", 4), ("stop", 2)])
def test_continuity_at_the_samples(fit, smooth):
    """At every interior sample q and its derivatives up to order ``smooth`` agree from both
    sides (the spline fits are C⁴, stop-at-every-point is C²); the jerk of "stop" jumps."""
    T = np.array([0.0, 0.7, 1.5, 2.0, 3.1, 4.0, 5.2])
    P = np.array([[0.0, 1.0], [0.4, 0.6], [1.0, 0.9], [0.3, 0.2], [0.8, 0.1], [0.2, 0.5],
                  [0.5, 0.5]])
    tr = Trajectory(T, P, fit)
    for tk in T[1:-1]:
        for nu in range(smooth + 1):
            left, right = _knot_limits(tr._f, tk, nu)
            np.testing.assert_allclose(left, right, rtol=0, atol=1e-5 * 10 ** nu)
    if fit == "stop":
        _, dq, ddq = tr.sample(T)
        np.testing.assert_allclose(dq, 0.0, atol=1e-12)
        np.testing.assert_allclose(ddq, 0.0, atol=1e-11)
        jumps = [np.subtract(*_knot_limits(tr._f, tk, 3)) for tk in T[1:-1]]
        assert np.abs(jumps).max() > 1.0


@pytest.mark.parametrize("fit", ["rest", "stop"])
def test_two_points_give_the_closed_form_minimum_jerk_move(fit):
    """x = x0 + (x1 − x0)(10 s³ − 15 s⁴ + 6 s⁵) written out here, s = (t − 0.5)/1.5; at rest
    (q̇ = q̈ = 0) at both ends and held outside [0.5, 2]."""
    x0, x1 = np.array([0.2, -1.0, 0.5]), np.array([1.0, 0.5, 0.5])
    tr = Trajectory(np.array([0.5, 2.0]), np.stack([x0, x1]), fit)
    t = np.linspace(0.0, 2.5, 251)
    s = np.clip((t - 0.5) / 1.5, 0, 1)[:, None]
    inside = ((t >= 0.5) & (t <= 2.0))[:, None]
    want = (x0 + (x1 - x0) * (10 * s**3 - 15 * s**4 + 6 * s**5),
            inside * (x1 - x0) * (30 * s**2 - 60 * s**3 + 30 * s**4) / 1.5,
            inside * (x1 - x0) * (60 * s - 180 * s**2 + 120 * s**3) / 1.5**2)
    for got, w in zip(tr.sample(t), want, strict=True):
        np.testing.assert_allclose(got, w, rtol=0, atol=1e-13)
    for got, w in zip(minimum_jerk(t, 0.5, 2.0, x0, x1), want, strict=True):
        np.testing.assert_allclose(got, w, rtol=0, atol=1e-15)
    _, dq, ddq = tr.sample([0.5, 2.0])
    np.testing.assert_allclose(dq, 0.0, atol=1e-14)
    np.testing.assert_allclose(ddq, 0.0, atol=1e-13)


def _jerk_cost(jerk, t):
    return float(np.trapezoid(np.sum(jerk**2, axis=-1), t))


def test_pass_through_via_points_is_the_minimum_jerk_trajectory():
    """The cost J = ∫ ‖x⃛‖² dt is stationary at the "rest" spline: perturbing it by ±ε φ, with
    φ = 0 at every via point (but moving through the via point t = 1 with a slope) and
    vanishing to second order at the ends of its support, changes J by the same ε² J(φ) both
    ways (first variation measured 1e-12 of the second); for the stop-at-every-point move and
    the quintic Hermite of ``type = "quintic"`` (both at zero acceleration at t = 1) the first
    variation is of the order of the second. Its cost is also the lowest of the three."""
    T = np.array([0.0, 1.0, 2.5, 3.0, 4.5])
    P = np.array([[0.0], [1.0], [0.2], [0.6], [0.0]])
    t = np.linspace(0.0, 4.5, 90001)
    inside = (t > 0.0) & (t < 2.5)
    phi = np.where(inside, np.sin(np.pi * t / 2.5) ** 6 * (t - 1.0), 0.0)
    phi3 = np.gradient(np.gradient(np.gradient(phi, t), t), t)[:, None]  # O(h²) = 3e-9

    def variations(jerk):
        jp, jm, j0 = (_jerk_cost(jerk + e * phi3, t) for e in (1e-2, -1e-2, 0.0))
        return abs(jp - jm) / 2, (jp + jm) / 2 - j0, j0

    first, second, cost = variations(Trajectory(T, P, "rest")._f(t, 3))
    assert second > 0 and first < 1e-6 * second, (first, second)
    f_s, s_s, cost_s = variations(Trajectory(T, P, "stop")._f(t, 3))
    # q̈ of the Hermite quintic is a polynomial on each segment: its jerk by differences
    f_h, s_h, cost_h = variations(np.gradient(Quintic(T, P).sample(t)[2], t, axis=0))
    assert f_s > 1e-2 * s_s and f_h > 1e-2 * s_h, (f_s, s_s, f_h, s_h)
    assert cost < min(cost_h, cost_s), (cost, cost_h, cost_s)


@pytest.mark.parametrize("fit", ["free", "rest", "stop"])
def test_sample_and_sample_into_against_scipy(fit):
    """sample (Horner's rule on the power-basis coefficients, arrays) against SciPy's own
    evaluation of the fitted spline / Bernstein polynomials, inside and outside the samples;
    sample_into (the same operations on floats, for Controller) gives the same bits, into a
    NaN-filled buffer."""
    T = np.linspace(0.0, 3.0, 9)
    P = np.stack([np.sin(T), np.cos(T), T**2 / 9], -1)
    tr = Trajectory(T, P, fit)
    ts = np.random.default_rng(3).uniform(-0.5, 3.5, 300)
    q, dq, ddq = tr.sample(ts)
    tc = ts if fit == "free" else np.clip(ts, 0.0, 3.0)
    moving = ((ts >= 0.0) & (ts <= 3.0))[:, None] | (fit == "free")
    for got, nu in ((q, 0), (dq, 1), (ddq, 2)):
        want = tr._f(tc, nu) * (moving if nu else 1.0)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    out = np.full(9, np.nan)
    for k, t in enumerate(ts):
        out[:] = np.nan
        tr.sample_into(float(t), out)
        np.testing.assert_array_equal(out, np.r_[q[k], dq[k], ddq[k]])
    if fit == "free":  # the end polynomials continue past the samples
        assert np.abs(tr.sample([3.4])[1]).max() > 0
    else:  # at rest on the end points
        q, dq, ddq = tr.sample([-0.4, 3.4])
        np.testing.assert_allclose(q, P[[0, -1]], rtol=0, atol=1e-14)
        np.testing.assert_array_equal(dq, 0.0)
        np.testing.assert_array_equal(ddq, 0.0)


def test_trajectory_refuses_bad_samples():
    T = np.linspace(0.0, 1.0, 6)
    for kw, msg in [(dict(times=T[:3], points=np.zeros((3, 1))), "at least 6 samples"),
                    (dict(times=T[::-1], points=np.zeros((6, 1))), "strictly increasing"),
                    (dict(times=T, points=np.full((6, 1), np.nan)), "finite"),
                    (dict(times=T, points=np.zeros((5, 1))), "shape"),
                    (dict(times=T, points=np.zeros((6, 1)), fit="cubic"), "fit"),
                    (dict(times=np.array([0, 1e-300, 2e-300, 1, 2, 3.0]),
                          points=np.array([[0], [1e300], [0], [1], [2], [3.0]])),
                     "no quintic spline fits")]:
        with pytest.raises(ScenarioError, match=msg):
            Trajectory(**kw)


# ---- scenario files ----------------------------------------------------------------------

_CASE1 = shipped_path("paper-case1").read_text()


def _case1(reference: str, t_end: float = 1.0, robot: str | None = None) -> str:
    """Paper case 1 with its [reference] table replaced, only CTC, a short run."""
    head, rest = _CASE1.split("[reference]", 1)
    tail = rest[rest.index("[initial]"):]
    text = head + "[reference]\n" + reference.strip() + "\n\n" + tail
    text = text.replace("t_end = 15.0", f"t_end = {t_end}").replace(
        "window = [1.0, 15.0]", f"window = [0.0, {t_end}]")
    text = text[:text.index("[laws.smc]")]
    if robot is not None:
        text = text.replace('[robot]\nmodel = "planar2r"', "[robot]\n" + robot.strip())
    return text


def _write_csv(path: Path, t, values, header: str | None = "t,a,b") -> Path:
    rows = [header] if header else []
    rows += [",".join(repr(float(x)) for x in (ti, *np.atleast_1d(v)))
             for ti, v in zip(t, values, strict=True)]
    path.write_text("\n".join(rows) + "\n")
    return path


def _circle_csv(path: Path, t_end: float = 2.0, h: float = 0.05) -> Path:
    t = np.arange(0.0, t_end + h / 2, h)
    return _write_csv(path, t, np.stack([0.3 + 0.05 * np.cos(t), 0.15 + 0.05 * np.sin(t)], -1),
                      "t,x,y")


def _load(tmp_path: Path, text: str, name: str = "s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return load_scenarios(p)


def _error(tmp_path: Path, text: str) -> ScenarioError:
    with pytest.raises(ScenarioError) as ei:
        _load(tmp_path, text)
    return ei.value


_FILE = 'type = "file"\npath = "{path}"\nspace = "{space}"\n{extra}'


def _joint_csv(tmp_path, t, q, name="q.csv"):
    return _write_csv(tmp_path / name, t, q, "t,q1,q2")


def test_refusals_name_the_scenario_the_field_and_the_data_file(tmp_path):
    """Every bad file is one ScenarioError line: scenario file, field 'reference.path', the
    data file, and what was expected."""
    t = np.arange(0.0, 1.05, 0.05)
    good = np.stack([0.1 * np.sin(t), 1.0 + 0.1 * t], -1)
    cases = {
        "missing.csv": (None, "file not found"),
        "dir.csv": ("dir", "is a directory"),
        "data.txt": ("good", "expected a .csv or .npz file"),
        "short.csv": ("0.0,1.0,2.0\n0.1,1.0\n",
                      "line 2: expected 3 columns (t, joint1, joint2), got 2"),
        "word.csv": ("t,q1,q2\n0.0,1.0,abc\n", "line 2: expected numbers"),
        "nan.csv": ("0.0,1.0,2.0\n0.1,nan,2.0\n", "line 2, column 2 (joint1): expected a finite"),
        "order.csv": ("0,0,0\n0.5,0,0\n0.5,0,0\n1,0,0\n", "strictly increasing times, got t = "
                                                         "0.5 s in sample 3"),
        "header.csv": ("t,q\n0,0,0\n", "expected a header of 3 columns"),
        "empty.csv": ("# nothing\n", "no samples"),
        "few.csv": ("0,0,0\n0.5,0,0\n1,0,0\n", "at least 6 samples for fit 'free'"),
        "late.csv": ("start", "its times span [0.1, 1] s; expected them to cover the run, "
                              "[0, t_end = 1] s"),
        "early.csv": ("end", "its times span [0, 0.8] s"),
        "bin.csv": (b"\xff\xfe\x00", "not UTF-8 text"),
    }
    for name, (content, msg) in cases.items():
        p = tmp_path / name
        if content == "dir":
            p.mkdir()
        elif content == "good":
            _joint_csv(tmp_path, t, good, name)
        elif content == "start":
            _joint_csv(tmp_path, t[2:], good[2:], name)
        elif content == "end":
            _joint_csv(tmp_path, t[:-4], good[:-4], name)
        elif isinstance(content, bytes):
            p.write_bytes(content)
        elif content is not None:
            p.write_text(content)
        err = _error(tmp_path, _case1(_FILE.format(path=name, space="joint", extra="")))
        text = str(err)
        assert "\n" not in text
        assert text.startswith(str(tmp_path / "s.toml")), text
        assert "field 'reference.path'" in text and name in text and msg in text, text


def test_npz_files_and_their_refusals(tmp_path):
    t = np.linspace(0.0, 1.0, 21)
    q = np.stack([0.1 * np.sin(t), 1.0 + 0.1 * t], -1)
    np.savez(tmp_path / "ok.npz", t=t, q=q)
    ref = _load(tmp_path, _case1(_FILE.format(path="ok.npz", space="joint", extra="")))[0]
    np.testing.assert_allclose(ref.reference.sample(t)[0], q, atol=1e-15)
    np.savez(tmp_path / "x.npz", t=t, q=q[:, :1])
    np.savez(tmp_path / "keys.npz", time=t, q=q)
    np.savez(tmp_path / "obj.npz", t=t, q=np.array([{"a": 1}] * 21, dtype=object))
    np.savez(tmp_path / "str.npz", t=t, q=np.array(["a"] * 21))
    np.savez(tmp_path / "inf.npz", t=t, q=np.where(t[:, None] > 0.5, np.inf, q))
    (tmp_path / "junk.npz").write_bytes(b"PK not a zip")
    for name, msg in [("x.npz", "'q' of shape (P, 2) (joint1, joint2), got (21,) and (21, 1)"),
                      ("keys.npz", "expected arrays 't' and 'q', found ['q', 'time']"),
                      ("obj.npz", "cannot read its arrays"),
                      ("str.npz", "expected real numbers"),
                      ("inf.npz", "array 'q': expected finite numbers, got inf at index (11, 0)"),
                      ("junk.npz", "not a readable NPZ file")]:
        err = _error(tmp_path, _case1(_FILE.format(path=name, space="joint", extra="")))
        assert "field 'reference.path'" in str(err) and name in str(err), str(err)
        assert msg in str(err), str(err)


# ---- damaged NPZ archives: each crafted by bytes surgery on numpy.savez's output -----------

def _zip_entry(data: bytearray, sig: bytes, name_at: int, len_at: int, name: str) -> int:
    """Offset of the zip header (local ``PK\\3\\4`` or central ``PK\\1\\2``) of member
    ``name``."""
    i = data.find(sig)
    while i >= 0:
        n = struct.unpack_from("<H", data, i + len_at)[0]
        if data[i + name_at:i + name_at + n] == name.encode():
            return i
        i = data.find(sig, i + 4)
    raise KeyError(name)


def _patched(data: bytes, name: str, local: tuple | None, central: tuple | None) -> bytes:
    """``data`` with one field of member ``name``'s local and central headers overwritten
    (each ``(offset, struct format, value)``)."""
    data = bytearray(data)
    for sig, name_at, len_at, edit in ((b"PK\x03\x04", 30, 26, local),
                                       (b"PK\x01\x02", 46, 28, central)):
        if edit is not None:
            off, fmt, value = edit
            struct.pack_into(fmt, data, _zip_entry(data, sig, name_at, len_at, name) + off,
                             value)
    return bytes(data)


def _npz_bytes(compressed: bool = False, **arrays) -> bytes:
    buf = io.BytesIO()
    (np.savez_compressed if compressed else np.savez)(buf, **arrays)
    return buf.getvalue()


def _damaged_npz(t, q) -> dict[str, tuple[bytes, str]]:
    """Damaged archives and what their one line says."""
    good, packed = _npz_bytes(t=t, q=q), _npz_bytes(True, t=t, q=q)
    npy = io.BytesIO()
    np.lib.format.write_array_header_1_0(npy, {"descr": "<f8", "fortran_order": False,
                                               "shape": (10**12, 2)})
    huge = io.BytesIO()
    with zipfile.ZipFile(huge, "w") as zf:
        zf.writestr("t.npy", _npz_member_bytes(t))
        zf.writestr("q.npy", npy.getvalue() + bytes(16))
    whole = len(_npz_member_bytes(q))
    return {
        # local header offsets: 6 flags, 8 method, 14 CRC, 22 size; central: +2 each
        "understated.npz": (_patched(good, "q.npy", (22, "<I", 100), (24, "<I", 100)),
                            "member 'q.npy'"),
        "understated-z.npz": (_patched(packed, "q.npy", (22, "<I", 100), (24, "<I", 100)),
                              "member 'q.npy'"),
        "overstated.npz": (_patched(good, "q.npy", None, (24, "<I", whole + 8)),
                           "member 'q.npy': the zip directory gives"),
        "crc.npz": (_patched(good, "q.npy", (14, "<I", 12345), (16, "<I", 12345)),
                    "member 'q.npy': cannot be read (BadZipFile: Bad CRC-32"),
        "crc-z.npz": (_patched(packed, "t.npy", (14, "<I", 12345), (16, "<I", 12345)),
                      "member 't.npy': cannot be read"),
        "method.npz": (_patched(good, "q.npy", (8, "<H", 99), (10, "<H", 99)),
                       "member 'q.npy': uses zip compression method 99"),
        "encrypted.npz": (_patched(good, "q.npy", (6, "<H", 1), (8, "<H", 1)),
                          "member 'q.npy': is encrypted"),
        "huge.npz": (huge.getvalue(), "member 'q.npy': its header declares shape "
                                      "(1000000000000, 2) of float64, 16000000000000 bytes"),
        "cut.npz": (good[:len(good) // 2], "not a readable NPZ file"),
    }


def _npz_member_bytes(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array(buf, a)
    return buf.getvalue()


def test_damaged_npz_archives_are_one_line_naming_the_member(tmp_path, capsys):
    """Each damaged archive is one ScenarioError line through the loader and exit 2 with the
    same one line through ``smcarm run``; nothing is allocated from a header's claim."""
    from smcarm.cli import EXIT_USAGE, main

    t = np.linspace(0.0, 1.0, 21)
    q = np.stack([0.1 * np.sin(t), 1.0 + 0.1 * t], -1)
    for name, (data, msg) in _damaged_npz(t, q).items():
        (tmp_path / name).write_bytes(data)
        scen = _case1(_FILE.format(path=name, space="joint", extra=""))
        err = str(_error(tmp_path, scen))
        assert "\n" not in err and name in err and "field 'reference.path'" in err, err
        assert msg in err, (name, err)
        out = tmp_path / "out"
        assert main(["run", str(tmp_path / "s.toml"), "--out", str(out), "--quiet"]) \
            == EXIT_USAGE
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1 and msg in lines[0] and "Traceback" not in lines[0], lines
        assert not out.exists()
    # the checks leave good archives of every layout alone
    for i, data in enumerate((_npz_bytes(t=t, q=q), _npz_bytes(True, t=t, q=q),
                              _npz_bytes(t=t.astype(np.float32), q=np.asfortranarray(q)))):
        (tmp_path / f"ok{i}.npz").write_bytes(data)
        ref = _load(tmp_path, _case1(_FILE.format(path=f"ok{i}.npz", space="joint", extra="")))
        np.testing.assert_allclose(ref[0].reference.sample(t)[0], q, atol=1e-15)


def test_limits_of_the_robot_are_checked(tmp_path):
    """A joint file that leaves a URDF's position limits names the joint and the time; one
    faster than [robot] velocity_limit names the joint, time and limit."""
    t = np.linspace(0.0, 1.0, 21)
    q = np.stack([0.1 * np.sin(3 * t), 1.0 + 0.5 * t], -1)
    _joint_csv(tmp_path, t, q)
    # velocity of joint 2 is 0.5 rad/s: a 0.4 rad/s limit is exceeded at once
    err = _error(tmp_path, _case1(_FILE.format(path="q.csv", space="joint", extra=""),
                                  robot='model = "planar2r"\nvelocity_limit = [5.0, 0.4]'))
    assert "velocity limit of joint 2" in str(err) and "limit 0.4 rad/s" in str(err), str(err)
    assert "field 'reference.path'" in str(err)
    assert _load(tmp_path, _case1(_FILE.format(path="q.csv", space="joint", extra=""),
                                  robot='model = "planar2r"\nvelocity_limit = [5.0, 0.6]'))
    pytest.importorskip("pinocchio")
    urdf = ('urdf = "smcarm:planar2r.urdf"\nend_effector = "tool"\ngravity = [0.0, -9.81, 0.0]'
            '\ntask_axes = "xy"')
    _joint_csv(tmp_path, t, np.stack([q[:, 0], 6.0 + 0.5 * t], -1), "far.csv")
    err = _error(tmp_path, _case1(_FILE.format(path="far.csv", space="joint", extra=""),
                                  robot=urdf))
    assert "leaves the limits of joint 2" in str(err) and "t = 0.5" in str(err), str(err)


def test_fields_of_a_file_reference_are_checked(tmp_path):
    _circle_csv(tmp_path / "c.csv")
    for extra, field, msg in [('ends = "clamped"', "reference.ends", "expected one of"),
                              ('sha256 = "abc"', "reference.sha256", "64 hexadecimal"),
                              ('sha256 = "' + "0" * 64 + '"', "reference.sha256",
                               "the file changed since"),
                              ("bogus = 1", "reference.bogus", "unknown key")]:
        err = _error(tmp_path, _case1(_FILE.format(path="c.csv", space="task", extra=extra)))
        assert err.field == field and msg in str(err), str(err)
    err = _error(tmp_path, _case1('type = "file"\npath = "smcarm:nope.csv"'))
    assert "smcarm ships no reference data file 'nope.csv'" in str(err)
    assert "paper-circle.csv" in str(err)
    err = _error(tmp_path, _case1('type = "minjerk"\ntimes = [0.0, 1.0]\npoints = [[0.3], '
                                  '[0.2]]'))
    assert err.field == "reference.points" and "2 lists of 2 task positions" in str(err)
    err = _error(tmp_path, _case1('type = "minjerk"\ntimes = [1.0, 0.5]\npoints = [[0.3, 0.1], '
                                  '[0.2, 0.1]]'))
    assert err.field == "reference.times" and "strictly increasing" in str(err)


def test_shipped_file_reference_is_the_papers_circle():
    """paper-file-reference's spline through 151 samples of Eq. (50) gives the analytic
    reference of paper-case1: q_ref within 3e-11 rad, q̇_ref within 1e-9 rad/s, q̈_ref within
    5e-8 rad/s² (measured 2.3e-11, 9.8e-10, 5.0e-8) away from the not-a-knot ends, within
    3e-9 / 3e-7 / 2e-5 there (measured 2.9e-9, 2.1e-7, 1.0e-5)."""
    ref = load_scenarios("paper-file-reference")[0].reference
    circle = smcarm.paper_scenario(1, "ctc").reference
    t = np.linspace(0.0, 15.0, 6001)
    inner = (t > 0.5) & (t < 14.5)
    for a, b, tol_in, tol in zip(ref.sample(t), circle.sample(t), (3e-11, 1e-9, 6e-8),
                                 (3e-9, 3e-7, 2e-5), strict=True):
        assert np.abs(a - b)[inner].max() < tol_in
        assert np.abs(a - b).max() < tol


def test_resolved_file_reference_round_trips(tmp_path):
    """load → write → load: the same samples bit for bit, the data file's absolute path and its
    SHA-256 recorded (the shipped one by name); writing again gives the same text; a changed
    file is refused."""
    scs = load_scenarios("paper-file-reference")
    text = scenario_toml(scs)
    doc = tomllib.loads(text)
    assert doc["reference"]["path"] == "smcarm:paper-circle.csv"
    assert doc["reference"]["sha256"] == hashlib.sha256(
        shipped_path("paper-file-reference").with_name("paper-circle.csv").read_bytes()
    ).hexdigest()
    again = scenarios_from_dict(doc, str(tmp_path / "scenario.toml"), tmp_path)
    t = np.linspace(0.0, 15.0, 1501)
    for a, b in zip(scs[0].reference.sample(t), again[0].reference.sample(t), strict=True):
        np.testing.assert_array_equal(a, b)
    assert scenario_document(again) == scenario_document(scs)
    # a user's file, named relative to its scenario: written back as an absolute path
    data = tmp_path / "data"
    data.mkdir()
    t = np.linspace(0.0, 1.0, 11)
    q = np.stack([0.1 * np.sin(t), 1.0 + 0.1 * t], -1)
    np.savez(data / "q.npz", t=t, q=q)
    first = _load(data, _case1(_FILE.format(path="q.npz", space="joint", extra='ends = "rest"')))
    doc = tomllib.loads(scenario_toml(first))
    assert doc["reference"] == {"type": "file", "space": "joint",
                                "path": str((data / "q.npz").resolve()),
                                "sha256": hashlib.sha256((data / "q.npz").read_bytes()
                                                         ).hexdigest(), "ends": "rest"}
    out = tmp_path / "out"
    out.mkdir()
    (out / "scenario.toml").write_text(scenario_toml(first))
    back = load_scenarios(out / "scenario.toml")
    ts = np.linspace(0.0, 1.0, 101)
    for a, b in zip(first[0].reference.sample(ts), back[0].reference.sample(ts), strict=True):
        np.testing.assert_array_equal(a, b)
    np.savez(data / "q.npz", t=t, q=q + 1e-3)
    with pytest.raises(ScenarioError, match="the file changed since") as ei:
        load_scenarios(out / "scenario.toml")
    assert ei.value.field == "reference.sha256"


def test_resolved_minjerk_round_trips(tmp_path):
    ref = ('type = "minjerk"\nspace = "joint"\nvia = "stop"\ntimes = [0.2, 0.6, 1.0]\n'
           'points = [[0.0, 1.0], [0.3, 0.8], [0.1, 1.2]]')
    scs = _load(tmp_path, _case1(ref))
    text = scenario_toml(scs)
    doc = tomllib.loads(text)
    assert doc["reference"] == {"type": "minjerk", "space": "joint", "via": "stop",
                                "times": [0.2, 0.6, 1.0],
                                "points": [[0.0, 1.0], [0.3, 0.8], [0.1, 1.2]]}
    again = scenarios_from_dict(doc, "scenario.toml")
    assert scenario_document(again) == scenario_document(scs)
    t = np.linspace(0.0, 1.0, 101)
    for a, b in zip(scs[0].reference.sample(t), again[0].reference.sample(t), strict=True):
        np.testing.assert_array_equal(a, b)


# ---- closed-loop runs (short; loops already compiled by conftest's warm list) -------------

def test_file_reference_runs_on_the_2r_arm():
    """paper-file-reference for 2 s, CTC and BIFTSMC (the paper-case1 loops): ok, and the
    errors equal paper-case1's on the analytic circle to 0.1 % (CTC) and 5 % (BIFTSMC, whose
    1e-8 m errors feel the 1e-8 rad/s² differences of q̈_ref)."""
    scs = {sc.law.key: sc.with_sim(t_end=2.0) for sc in load_scenarios("paper-file-reference")}
    for key in ("ctc", "biftsmc"):
        res = smcarm.simulate(scs[key])
        base = smcarm.simulate(smcarm.paper_scenario(1, key).with_sim(t_end=2.0))
        assert res.status == "ok"
        m, mb = res.metrics(), base.metrics()
        tol = 1e-3 if key == "ctc" else 5e-2
        for col in ("e_x", "e_y", "e_1", "e_2"):
            assert m[col] == pytest.approx(mb[col], rel=tol), (key, col, m[col], mb[col])


def test_minjerk_runs_on_the_2r_arm(tmp_path):
    """A task-space minimum-jerk move through three points and a joint-space stop-at-every-point
    one, 1 s, CTC and BIFTSMC (the paper-case1 loops), window [0, 1] s: ok, and errors of the
    size each law has on case 1: CTC below 1e-2 rad and 2e-3 m (measured 6.2e-3 rad,
    6.5e-4 m), BIFTSMC below 2e-4 rad and 1e-5 m (measured 4.7e-5 rad, 8.0e-7 m)."""
    task = ('type = "minjerk"\ntimes = [0.0, 0.5, 1.0]\n'
            'points = [[0.35, 0.15], [0.3, 0.2], [0.25, 0.15]]')
    joint = ('type = "minjerk"\nspace = "joint"\nvia = "stop"\ntimes = [0.0, 0.5, 1.0]\n'
             'points = [[0.0, 1.0], [0.3, 0.8], [0.1, 1.2]]')
    gains = _CASE1[_CASE1.index("[laws.biftsmc]"):]
    for ref, task_space in ((task, True), (joint, False)):
        text = _case1(ref) + "\n" + gains
        for sc in _load(tmp_path, text):
            res = smcarm.simulate(sc)
            assert res.status == "ok"
            m = res.metrics()
            joint_tol, task_tol = (1e-2, 2e-3) if sc.law.key == "ctc" else (2e-4, 1e-5)
            assert max(m["e_1"], m["e_2"]) < joint_tol, (sc.law.key, m)
            if task_space:
                assert max(m["e_x"], m["e_y"]) < task_tol, (sc.law.key, m)
                np.testing.assert_allclose(res.x_ref[[0, 500, 1000]],
                                           [[0.35, 0.15], [0.3, 0.2], [0.25, 0.15]], atol=1e-14)
            else:
                np.testing.assert_allclose(res.q_ref[[0, 500, 1000]],
                                           [[0.0, 1.0], [0.3, 0.8], [0.1, 1.2]], atol=1e-14)
                np.testing.assert_allclose(res.dq_ref[[0, 500, 1000]], 0.0, atol=1e-12)


_UR5 = shipped_path("ur5-minjerk")


def test_minjerk_runs_on_ur5():
    """ur5-minjerk for 2 s (at rest until 1 s, then moving), CTC and BIFTSMC (the URDF loops
    of paper-case1-urdf): ok, task errors below 1e-3 m (CTC, measured 4.6e-4 m) and 1e-4 m
    (BIFTSMC, measured 6.4e-6 m); the reference passes the via points."""
    pytest.importorskip("pinocchio")
    scs = {sc.law.key: sc.with_sim(t_end=2.0) for sc in load_scenarios(_UR5)}
    ref = scs["ctc"].reference
    t = np.array([1.0, 4.0, 7.0])
    np.testing.assert_allclose(ref.task(t), ref.path.points[:3], atol=1e-15)
    np.testing.assert_allclose(ref.model.fk(ref.sample(t)[0]), ref.path.points[:3], atol=1e-11)
    for key in ("ctc", "biftsmc"):
        res = smcarm.simulate(scs[key])
        assert res.status == "ok"
        m = res.metrics()
        tol = 1e-3 if key == "ctc" else 1e-4
        assert max(m["e_x"], m["e_y"], m["e_z"]) < tol, (key, m)


def test_file_reference_runs_on_ur5(tmp_path):
    """A joint-space CSV for UR5 (sines about ur5-circle's pose, 0.1 s samples, 1 s), CTC:
    ok, joint errors below 5e-3 rad."""
    pytest.importorskip("pinocchio")
    t = np.arange(0.0, 1.0 + 1e-9, 0.1)
    q0 = np.array([0.0, -1.2, 1.5, -1.9, -1.57, 0.0])
    q = q0 + 0.2 * np.sin(np.outer(t, [1.0, 0.8, 1.2, 0.0, 0.0, 0.0]))
    _write_csv(tmp_path / "ur5.csv", t, q, None)
    text = _UR5.read_text()
    head, rest = text.split("[reference]", 1)
    text = (head + '[reference]\ntype = "file"\npath = "ur5.csv"\n\n'
            + rest[rest.index("[simulation]"):]).replace("t_end = 15.0", "t_end = 1.0").replace(
        "window = [1.0, 15.0]", "window = [0.2, 1.0]")
    sc = {s.law.key: s for s in _load(tmp_path, text)}["ctc"]
    res = smcarm.simulate(sc)
    assert res.status == "ok"
    m = res.metrics()
    assert max(m[f"e_{i}"] for i in range(1, 7)) < 5e-3, m


def test_controller_samples_a_file_reference_as_the_simulator_does(tmp_path):
    """Controller.update without references samples the joint-space file reference through
    sample_into: the same torques, bit for bit, as update given ``sample``'s references (the
    simulator's), over 200 periods of 1 ms."""
    t = np.linspace(0.0, 1.0, 21)
    _joint_csv(tmp_path, t, np.stack([0.1 * np.sin(3 * t), 1.0 + 0.5 * t], -1))
    text = _case1(_FILE.format(path="q.csv", space="joint", extra="")).replace(
        "control_period = 0.0", "control_period = 0.001")
    sc = _load(tmp_path, text)[0]
    own, given = smcarm.Controller.from_scenario(sc), smcarm.Controller.from_scenario(sc)
    q, dq = np.array([0.01, 1.0]), np.array([0.0, 0.1])
    own.reset(q, 0.0)
    given.reset(q, 0.0)
    for k in range(200):
        tk = k * 1e-3
        r = [np.ascontiguousarray(a[0]) for a in sc.reference.sample(np.array([tk]))]
        np.testing.assert_array_equal(own.update(tk, q, dq), given.update(tk, q, dq, *r))
        q = q + 1e-3 * dq


def test_task_file_through_numerical_ik_on_a_urdf_arm():
    """The shipped circle file on paper-case1-urdf (numerical IK from q_init) gives the
    closed-form arm's analytic-IK reference: q_ref within 1e-10 rad, q̇_ref within 1e-8 rad/s
    (the same spline, two inverse kinematics)."""
    pytest.importorskip("pinocchio")
    text = shipped_path("paper-case1-urdf").read_text()
    head, rest = text.split("[reference]", 1)
    text = (head + '[reference]\ntype = "file"\npath = "smcarm:paper-circle.csv"\n'
            'space = "task"\nq_init = [-0.5, 1.8]\n\n' + rest[rest.index("[initial]"):])
    doc = tomllib.loads(text)
    doc["simulation"]["t_end"] = 2.0
    doc["metrics"]["window"] = [0.2, 2.0]
    urdf = scenarios_from_dict(doc, "urdf-file.toml")[0].reference
    closed = load_scenarios("paper-file-reference")[0].reference
    t = np.linspace(0.0, 2.0, 401)
    for a, b, tol in zip(urdf.sample(t), closed.sample(t), (1e-10, 1e-8, 1e-6), strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=tol)
    assert scenario_document([scenarios_from_dict(doc, "urdf-file.toml")[0]])["reference"][
        "q_init"] == [-0.5, 1.8]


def test_monte_carlo_finds_the_data_file_next_to_its_scenario(tmp_path, monkeypatch):
    """A campaign's workers build the scenario from its document: a relative data path is
    still read next to the scenario file, not in the working folder."""
    from smcarm.studies.montecarlo import _base_scenarios

    sub = tmp_path / "campaign"
    sub.mkdir()
    _circle_csv(sub / "c.csv")
    text = _case1(_FILE.format(path="c.csv", space="task", extra=""))
    (sub / "s.toml").write_text(text)
    monkeypatch.chdir(tmp_path)
    scs = _base_scenarios(tomllib.loads(text), str(sub / "s.toml"))
    assert scs[0].reference.path.origin.path == sub / "c.csv"
