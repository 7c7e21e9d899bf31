"""smcarm bench: suite loading, scoring rules, a tiny end-to-end bench (best.toml reproduces its
rows bit for bit, resume, a plugin law), and the report as a browser and a parser see it."""

from __future__ import annotations

import csv
import html.parser
import json
import math
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import smcarm
from smcarm.cli import main
from smcarm.errors import ScenarioError
from smcarm.studies.bench import load_suite
from smcarm.studies.bench.scoring import RULES, SENSITIVITY_RULES, overall_rank

pytest.importorskip("optuna")

ROOT = Path(__file__).resolve().parents[1]

# A tiny suite: the paper's arm for 0.4 s, the three conditions, two laws of the warm list.
TINY = """
suite = "tiny"
version = 3

[tuning]
trials = 3
seeds = [0, 1]
draws = 2

[scoring]
seed = 77
draws = 2
robustness_draws = 1

[simulation]
control_period = 0.001
dt = 0.0005
t_end = 0.4

[conditions.deployed.deployment]
counts_per_rev = 0

[conditions.montecarlo.random]
"nominal.scale" = { dist = "uniform", low = 0.8, high = 1.0 }
"plant.disturbance.sine[0].amplitude" = { dist = "uniform", low = 0.5, high = 1.5, relative = true }

[robustness.model_error]
levels = [0.9, 0.8, 0.7, 0.6, 0.5]

[[scenario]]
name = "arm"
file = "paper-case1"
budget = { tau_max = 100.0, tv_rate = 3e4 }
metrics = { window = [0.1, 0.4] }
deployed = { torque_limit = [60.0, 20.0] }
"""


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """The tiny suite benched once for the module (CLI, in process): its folder."""
    d = tmp_path_factory.mktemp("bench")
    suite = d / "tiny.toml"
    suite.write_text(TINY)
    out = d / "out"
    code = main(["bench", str(suite), "--laws", "ctc,pdg", "--out", str(out), "--quiet"])
    assert code == 0
    return out


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_tiny_bench_writes_the_leaderboard_named_by_suite_and_rules(tiny):
    lb = _rows(tiny / "leaderboard.csv")
    assert [r["law"] for r in lb] in (["ctc", "pdg"], ["pdg", "ctc"])
    assert {r["suite"] for r in lb} == {"tiny"} and {r["suite_version"] for r in lb} == {"3"}
    assert {r["rules"] for r in lb} == {RULES}
    assert [int(r["rank"]) for r in lb] == [1, 2]
    assert float(lb[0]["score"]) == 1.0 or float(lb[0]["score"]) <= float(lb[1]["score"])
    tracks = _rows(tiny / "tracks.csv")
    assert {r["track"] for r in tracks} == {"arm/ideal", "arm/deployed", "arm/montecarlo"}
    for t in ("arm-ideal", "arm-deployed", "arm-montecarlo"):
        for law in ("ctc", "pdg"):
            assert (tiny / t / law / "best.toml").is_file()
        assert (tiny / t / "error_vs_chattering.svg").is_file()
    runs = {r["track"]: int(r["runs"]) for r in tracks if r["law"] == "ctc"}
    # 2 tuning seeds x 2 held-out scoring draws on every track (rules 2: nothing in-sample)
    assert runs == {"arm/ideal": 4, "arm/deployed": 4, "arm/montecarlo": 4}
    info = json.loads((tiny / "run.json").read_text())
    assert info["seeds"] == {"tuning": [0, 1], "scoring": 77}
    assert info["rules"] == RULES and info["suite"]["version"] == 3
    pre = info["precompile"]  # one scenario file, two laws: two loops, compiled before tuning
    assert pre["failed"] == 0 and pre["pairs"] == (2 if pre["processes"] else 0)
    md = (tiny / "leaderboard.md").read_text()
    assert "tiny v3" in md and RULES in md and "Sensitivity" in md
    # the statistics' tables: every ordered pair once, a profile per track and over tracks
    poi = _rows(tiny / "probability_of_improvement.csv")
    assert [(r["law_x"], r["law_y"]) for r in poi] == [(lb[0]["law"], lb[1]["law"])]
    assert float(poi[0]["p_lo"]) <= float(poi[0]["p_improvement"]) <= float(poi[0]["p_hi"])
    prof = _rows(tiny / "profiles.csv")
    assert {r["track"] for r in prof} == {"arm/ideal", "arm/deployed", "arm/montecarlo", "all"}
    assert {int(r["runs"]) for r in prof if r["track"] == "arm/deployed"} == {4}


def _matrix(rows, seeds, draws):
    """Seeds x draws errors of one law on one track from scores.csv, by the rules' words:
    floored at 1e-6 rad, inf for a run that did not finish and for a seed with no rows."""
    m = [[math.inf] * draws for _ in seeds]
    for r in rows:
        if r["status"] in ("ok", "lost"):
            m[seeds.index(int(r["seed"]))][int(r["draw"])] = max(float(r["e_joint"]), 1e-6)
    return m


def test_overall_score_is_the_iqm_of_the_seed_replicates(tiny):
    """leaderboard.csv's score and tracks.csv's track scores recomputed from scores.csv by
    hand: each seed's median over its draws, the 25 % trimmed mean of their logs."""
    from scipy.stats import trim_mean

    draws = {"arm-ideal": 2, "arm-deployed": 2, "arm-montecarlo": 2}
    reps = {}
    tracks = {(r["track"], r["law"]): r for r in _rows(tiny / "tracks.csv")}
    for folder, d in draws.items():
        for law, rows in _scores(tiny, folder).items():
            meds = [float(np.median(row)) for row in _matrix(rows, [0, 1], d)]
            reps.setdefault(law, []).extend(meds)
            t = tracks[(folder.replace("-", "/"), law)]
            assert float(t["e_iqm"]) == pytest.approx(math.exp(trim_mean(np.log(meds), 0.25)),
                                                      rel=1e-12)
            assert (int(t["n_seeds"]), int(t["n_draws"])) == (2, d)
    for r in _rows(tiny / "leaderboard.csv"):
        want = math.exp(trim_mean(np.log(reps[r["law"]]), 0.25))
        assert float(r["score"]) == pytest.approx(want, rel=1e-12)
        assert int(r["n"]) == 6  # 2 seeds x 3 tracks
        assert float(r["score_lo"]) <= float(r["score"]) <= float(r["score_hi"])


def test_sensitivity_csv_holds_kendalls_tau_of_every_rule(tiny):
    from scipy.stats import kendalltau

    rows = _rows(tiny / "sensitivity.csv")
    assert rows[-1]["law"] == "kendall_tau"
    ranks = rows[:-1]
    main = [int(r["iqm"]) for r in ranks]
    assert main == [int(r["rank"]) for r in _rows(tiny / "leaderboard.csv")]
    for rule, _ in SENSITIVITY_RULES:
        want = kendalltau(main, [int(r[rule]) for r in ranks]).statistic
        assert float(rows[-1][rule]) == pytest.approx(want)
    assert "Kendall" in (tiny / "index.html").read_text()


def _scores(tiny, track):
    out = {}
    for r in _rows(tiny / track / "scores.csv"):
        out.setdefault(r["law"], []).append(r)
    return out


def test_best_toml_reproduces_its_rows_bit_for_bit(tiny):
    """Each law's best.toml, run as smcarm runs it (the Monte Carlo draws as run_chunk draws
    them), gives the rows of scores.csv for the representative seed, to the last bit."""
    from smcarm.analysis.metrics import metric_columns
    from smcarm.engine.prepare import task_labels
    from smcarm.scenario import load_scenarios
    from smcarm.scenario.loader import _read_toml
    from smcarm.scenario.random import apply_draw, draw, parse_random
    from smcarm.studies.montecarlo import BASE_COLUMNS, run_chunk

    tracks = {(r["track"], r["law"]): r for r in _rows(tiny / "tracks.csv")}
    for folder, track in (("arm-ideal", "arm/ideal"), ("arm-deployed", "arm/deployed"),
                          ("arm-montecarlo", "arm/montecarlo")):
        for law, rows in _scores(tiny, folder).items():
            rep = tracks[(track, law)]["rep_seed"]
            mine = [r for r in rows if r["seed"] == rep]
            path = tiny / folder / law / "best.toml"
            sc = load_scenarios(path)[0]
            # every track's scoring runs are the draws of best.toml's [random] table (the
            # held-out initial offset, and the track's own) with the scoring seed: draw r's
            # sensor noise is Monte Carlo run r's
            doc = _read_toml(path, str(path))
            assert "initial.q_offset" in doc["random"]
            entries = parse_random(doc["random"], sc.n, 1, str(path))
            runs = []
            for r in range(2):
                values, ns = draw(entries, 77, r)
                runs.append(apply_draw(sc, values, ns, {}))
            assert draw(entries, 77, 0)[1] == sc.deployment.seed  # draw 0's noise: the file's
            # smcarm montecarlo's own worker function agrees to its 10 printed digits
            got = run_chunk(doc, str(path), 77, [(0, [sc.law.key]), (1, [sc.law.key])])
            col = len(BASE_COLUMNS) + sum(e.size for e in entries) + metric_columns(
                sc.n, task_labels(sc)).index("tau_max")
            for g, m in zip(got, mine, strict=True):
                assert float(g[col]) == pytest.approx(float(m["tau_max"]), rel=1e-9)
            assert len(runs) == len(mine)
            for scr, row in zip(runs, mine, strict=True):
                m = smcarm.simulate(scr).metrics()
                for k, v in m.items():
                    cell = row[k]
                    assert (cell == "" and not math.isfinite(v)) or float(cell) == v, (law, k)


def test_resume_reads_the_studies_back_and_gives_the_same_leaderboard(tiny, tmp_path):
    before = (tiny / "leaderboard.csv").read_text()
    trials = (tiny / "arm-ideal" / "ctc" / "tune-seed0" / "trials.csv").read_text()
    suite = tiny.parent / "tiny.toml"
    code = main(["bench", str(suite), "--laws", "ctc,pdg", "--out", str(tiny), "--resume",
                 "--quiet"])
    assert code == 0
    assert (tiny / "leaderboard.csv").read_text() == before
    assert (tiny / "arm-ideal" / "ctc" / "tune-seed0" / "trials.csv").read_text() == trials
    # without --resume a bench folder is refused, one line, exit 2
    assert main(["bench", str(suite), "--laws", "ctc", "--out", str(tiny), "--quiet"]) == 2


@pytest.mark.parametrize("failure", ["refused", "dropped"])
def test_a_storage_that_fails_stops_the_bench_and_is_never_tabled(tmp_path, monkeypatch, capsys,
                                                                 failure):
    """A storage that refuses a study (a server out of connections: StorageError from
    open_storage) or drops one mid-run (SQLAlchemy's OperationalError) is the machinery's
    failure, not the law's: the bench stops with one line naming --storage, exit 2, and writes
    no board. (It was tabled as the law's "cannot run this track", ranked, exit 0.)"""
    import smcarm.studies.tuning as tuning
    from smcarm.errors import StorageError

    def broken(*a, **k):
        if failure == "refused":
            raise StorageError("cannot open storage 'postgresql://x': FATAL:  sorry, too many "
                               "clients already", "--storage")
        from sqlalchemy.exc import OperationalError

        raise OperationalError("SELECT 1", {}, Exception("server closed the connection"))

    monkeypatch.setattr(tuning, "tune", broken)
    suite = tmp_path / "tiny.toml"
    suite.write_text(TINY)
    out = tmp_path / "out"
    code = main(["bench", str(suite), "--laws", "ctc", "--out", str(out), "--processes", "1",
                 "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert "--storage" in err[0] and ("too many clients" in err[0] or "closed" in err[0]), err
    assert not (out / "leaderboard.csv").exists() and not (out / "tracks.csv").exists()


def test_a_study_cut_short_starts_again_on_resume(tiny, tmp_path):
    """A study of the bench's own journal that a kill left with fewer trials than the suite's
    starts again from its first trial on --resume, so the board is an uninterrupted bench's,
    byte for byte (continued, its sampler would be seeded again halfway: other trials)."""
    import optuna

    from smcarm.outputs.board import without_wall_times
    from smcarm.studies.tuning import open_storage

    out = tmp_path / "cut"
    shutil.copytree(tiny, out)
    st = open_storage(f"journal:{(out / 'studies.journal').resolve()}")
    name = "tiny/arm/ideal/ctc/seed0"
    old = optuna.load_study(study_name=name, storage=st)
    kept, attrs = old.trials[:2], old.user_attrs
    assert len(old.trials) == 3
    optuna.delete_study(study_name=name, storage=st)
    cut = optuna.create_study(study_name=name, storage=st)  # as a kill after trial 1 leaves it
    for k, v in attrs.items():
        cut.set_user_attr(k, v)
    cut.add_trials(kept)
    assert main(["bench", str(tiny.parent / "tiny.toml"), "--laws", "ctc,pdg", "--out",
                 str(out), "--resume", "--quiet"]) == 0
    for f in ("arm-ideal/scores.csv", "arm-ideal/anytime.csv", "arm-ideal/ctc/best.toml",
              "arm-ideal/ctc/tune-seed0/best.toml", "leaderboard.csv"):
        assert without_wall_times(out / f) == without_wall_times(tiny / f), f
    # trial after trial, the same gains and outcomes (continued, trial 2 would repeat trial 1)
    timing = {"seconds_prefix", "seconds_full", "worker", "process"}
    a, b = (_rows(d / "arm-ideal" / "ctc" / "tune-seed0" / "trials.csv") for d in (out, tiny))
    assert [{k: v for k, v in r.items() if k not in timing} for r in a] == \
        [{k: v for k, v in r.items() if k not in timing} for r in b]


@pytest.mark.slow  # 40-70 s under load: a bench killed in a subprocess, then resumed
def test_a_killed_bench_resumes_to_a_full_leaderboard(tmp_path, tiny):
    """A bench killed (SIGKILL) in the middle of its studies resumes to the board of an
    uninterrupted bench (the module's ``tiny``), byte for byte, wall times aside: the studies
    the kill cut short start again from their first trial."""
    import signal
    import time

    from smcarm.outputs.board import without_wall_times

    suite = tmp_path / "tiny.toml"
    suite.write_text(TINY)
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    cmd = [sys.executable, "-m", "smcarm.cli", "bench", str(suite), "--laws", "ctc,pdg",
           "--out", str(out), "--quiet"]
    p = subprocess.Popen(cmd, env=env, cwd=tmp_path, stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL)
    t0 = time.time()
    # kill it once the deployed track's first study has started: earlier studies are done
    while not (out / "arm-deployed" / "ctc" / "tune-seed0").exists() and time.time() - t0 < 240:
        time.sleep(0.05)
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    assert not (out / "leaderboard.csv").exists()
    q = subprocess.run(cmd + ["--resume"], env=env, cwd=tmp_path, capture_output=True,
                       text=True, timeout=600)
    assert q.returncode == 0, q.stderr
    lb = _rows(out / "leaderboard.csv")
    assert {r["law"] for r in lb} == {"ctc", "pdg"}
    for t in ("arm-ideal", "arm-deployed", "arm-montecarlo"):
        for law in ("ctc", "pdg"):
            for s in (0, 1):
                rows = _rows(out / t / law / f"tune-seed{s}" / "trials.csv")
                done = [r for r in rows if r["state"] in ("COMPLETE", "PRUNED")]
                assert len(done) >= 3, (t, law, s)
    files = sorted(f.relative_to(tiny) for f in tiny.rglob("*")
                   if f.suffix == ".csv" and "tune-seed" not in str(f) or f.name == "best.toml")
    files += [Path("leaderboard.md")]
    assert Path("arm-deployed/scores.csv") in files and Path("arm-ideal/ctc/best.toml") in files
    for f in files:
        assert without_wall_times(out / f) == without_wall_times(tiny / f), f
    # its wall time is the resumed run's alone, and its run.json and README sentence say so
    from smcarm.outputs.board import readme_section

    assert json.loads((out / "run.json").read_text())["resumed"] is True
    # --resume on a new, an empty or a manifest-less folder starts afresh: nothing resumed
    from smcarm.studies.bench.runner import _holds_a_bench

    (tmp_path / "empty").mkdir()
    (tmp_path / "tmp-only").mkdir()
    (tmp_path / "tmp-only" / ".x.tmp").write_text("")
    assert _holds_a_bench(out) and not any(
        _holds_a_bench(tmp_path / d) for d in ("new", "empty", "tmp-only"))
    assert "; it resumed an earlier run, whose time is not counted." in readme_section(out)
    secs = json.loads((out / "run.json").read_text())["seconds"]
    assert (f"Wall time {secs:.0f} s, this run's alone: it resumed an earlier run, whose time "
            "is not counted.") in (out / "leaderboard.md").read_text()


class _Page(html.parser.HTMLParser):
    def __init__(self):
        super().__init__()
        self.urls, self.figures, self.svg_in, self.paths, self.stack = [], {}, 0, {}, []
        self.tables = set()

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        for k, v in attrs:
            if k in ("src", "href", "xlink:href", "action", "poster", "data") and v and (
                    "://" in v or v.startswith("//")):
                self.urls.append(v)
        if tag in ("script", "link", "img", "iframe", "object", "embed"):
            self.urls.append(f"<{tag}>")
        if tag == "table" and a.get("id"):
            self.tables.add(a["id"])
        if tag == "figure":
            self.stack.append(a.get("id"))
            self.figures[a.get("id")] = 0
        if tag == "svg" and self.stack:
            self.figures[self.stack[-1]] += 1
        if tag in ("path", "use", "text") and self.stack:  # drawn: lines, markers, words
            self.paths[self.stack[-1]] = self.paths.get(self.stack[-1], 0) + 1

    def handle_endtag(self, tag):
        if tag == "figure" and self.stack:
            self.stack.pop()


def test_index_html_is_self_contained_with_every_figure(tiny):
    text = (tiny / "index.html").read_text()
    page = _Page()
    page.feed(text)
    assert page.urls == []
    assert "http" not in text and "@import" not in text
    assert all(u.startswith("#") for u in re.findall(r"url\(([^)]*)\)", text))  # in-page only
    want = {"fig-overall"} | {f"fig-arm-{c}-{f}" for c in ("ideal", "deployed", "montecarlo")
                              for f in ("error_vs_chattering", "draws")}
    assert set(page.figures) == want
    assert all(page.figures[f] == 1 and page.paths.get(f, 0) > 20 for f in want)
    assert "leaderboard-table" in page.tables


def _chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome", "chrome"):
        p = shutil.which(name)
        if p:
            return p
    return None


@pytest.mark.skipif(_chromium() is None, reason="no browser: Debian's chromium is not "
                    "installed (apt-get install -y chromium) and none could be found on PATH")
def test_index_html_renders_in_a_real_browser(tiny, tmp_path):
    """Chromium, headless, renders the page: it is not blank, the leaderboard's text is there,
    and every figure is drawn where the page places it (each figure outlined in a colour of
    the test's own, found on the screenshot, and holding axes, text and data)."""
    # figures at their natural size: the page is about 5000 px tall
    assert_renders((tiny / "index.html").read_text(), tmp_path, height=8000)


def assert_renders(text: str, tmp_path: Path, height: int = 3600, dump: bool = False) -> str:
    """Headless Chromium draws the page ``text`` in a window ``height`` px tall: not blank,
    text at the top, and every figure on the screenshot with axes, text and data in it.
    Returns the page's DOM after load where ``dump`` (the same browser run)."""
    from matplotlib.image import imread
    from scipy import ndimage

    page = tmp_path / "index.html"
    page.write_text(text.replace("</style>", "figure{outline:4px solid #00ff00}</style>", 1))
    shot = tmp_path / "page.png"
    p = subprocess.run([_chromium(), "--headless", "--no-sandbox", "--disable-gpu",
                        "--hide-scrollbars", f"--window-size=1280,{height}",
                        f"--screenshot={shot}", *(["--dump-dom"] if dump else []),
                        page.as_uri()],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0 and shot.is_file(), p.stderr[-2000:]
    img = imread(shot)[:, :, :3]
    gray = img.mean(axis=2)
    assert gray.std() > 0.05 and (gray < 0.5).mean() > 0.005  # not blank: text and lines
    assert (gray[:300] < 0.5).sum() > 2000  # the title and the leaderboard at the top
    green = (img[:, :, 1] > 0.9) & (img[:, :, 0] < 0.1) & (img[:, :, 2] < 0.1)
    labels, n = ndimage.label(green)
    boxes = [b for b in ndimage.find_objects(labels)
             if b[0].stop - b[0].start > 100 and b[1].stop - b[1].start > 200]
    assert len(boxes) == text.count("<figure"), boxes  # every figure on the screenshot
    for rows, cols in boxes:
        inner = img[rows.start + 8:rows.stop - 8, cols.start + 8:cols.stop - 8]
        g = inner.mean(axis=2)
        assert (g < 0.35).mean() > 0.01  # axes, tick labels, markers
        assert (g < 0.98).mean() > 0.03  # and the figure is not an empty frame
    return p.stdout


@pytest.mark.slow  # a subprocess bench with the plugin's law (45 s with its first compile)
def test_a_plugin_law_enters_the_leaderboard(sta_site, tmp_path):
    """The example plugin (installed as pip installs it) enters with --laws sta, no other
    change."""
    suite = tmp_path / "tiny.toml"
    suite.write_text(TINY.replace('budget = { tau_max',
                                  'conditions = ["ideal"]\nbudget = { tau_max'))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(sta_site), str(ROOT / "src")])}
    p = subprocess.run([sys.executable, "-m", "smcarm.cli", "bench", str(suite), "--laws",
                        "sta,ctc", "--out", str(tmp_path / "out"), "--quiet"],
                       capture_output=True, text=True, env=env, cwd=tmp_path, timeout=600)
    assert p.returncode == 0, p.stderr
    lb = _rows(tmp_path / "out" / "leaderboard.csv")
    sta = next(r for r in lb if r["law"] == "sta")
    assert sta["origin"] == "smcarm-sta" and sta["label"] == "STA"
    assert (tmp_path / "out" / "arm-ideal" / "sta" / "best.toml").is_file()
    assert "STA" in (tmp_path / "out" / "index.html").read_text()


# ---- suite file and options --------------------------------------------------------------


def test_the_default_suite_has_the_issue_tracks():
    s = load_suite()
    assert s.name == "smcarm-default" and s.version >= 2 and len(s.seeds) == 5
    names = {t.name for t in s.tracks}
    for sc in ("2r-case1", "2r-case2", "ur5-circle", "panda-coulomb", "kinova"):
        for c in ("ideal", "deployed", "montecarlo"):
            assert f"{sc}/{c}" in names
    assert all(t.simulation["control_period"] > 0 for t in s.tracks)  # sampled controllers
    q = load_suite(quick=True)
    assert q.name == "smcarm-default-quick" and {t.scenario for t in q.tracks} == {"2r-case1"}
    assert q.trials < s.trials and len(q.seeds) == 5


@pytest.mark.parametrize("change, field", [
    (("version = 3", "version = 0"), "version"),
    (("seed = 77", "seed = 1"), "tuning.seeds"),  # a tuning seed
    (("trials = 3", "trials = 3\nbogus = 1"), "tuning.bogus"),
    (('file = "paper-case1"', 'file = "paper-case9"'), "scenario[0].file"),
    (("[[scenario]]", "[[scenario]]\nconditions = [\"sunny\"]"), "scenario[0].conditions"),
    (("low = 0.5, high = 1.5, relative = true", "low = 0.5, high = 1.5, relative = 1"),
     "conditions.montecarlo.random.plant.disturbance.sine[0].amplitude.relative"),
])
def test_a_bad_suite_is_one_line_naming_the_field(tmp_path, capsys, change, field):
    p = tmp_path / "bad.toml"
    p.write_text(TINY.replace(*change))
    with pytest.raises(ScenarioError, match=re.escape(f"field '{field}'")):
        load_suite(p)
    assert main(["bench", str(p), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and field in err
    assert not (tmp_path / "o").exists()


def test_unknown_law_and_bad_options_are_refused_before_anything_runs(tmp_path, capsys):
    p = tmp_path / "t.toml"
    p.write_text(TINY)
    for args, word in ((["--laws", "ctc,nosuchlaw"], "nosuchlaw"), (["--trials", "0"], "trials"),
                       (["--draws", "0"], "draws"), (["--workers", "0"], "workers"),
                       (["--storage", "memory", "--resume"], "storage"),
                       (["--laws", "ctc+ndob"], "observer")):
        assert main(["bench", str(p), "--out", str(tmp_path / "o"), *args]) == 2
        assert word in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


# ---- scoring rules -----------------------------------------------------------------------


def _m(*seeds):
    return np.array([[v] for v in seeds], dtype=float)


def test_a_track_where_most_runs_did_not_finish_scores_infinite():
    rows = overall_rank({"a": {"t1": _m(1e-5, 1e-5), "t2": _m(math.inf, math.inf)},
                         "b": {"t1": _m(2e-5, 2e-5), "t2": _m(3e-5, 3e-5)}}, {}, ["t1", "t2"])
    assert [r["law"] for r in rows] == ["b", "a"] and rows[1]["score"] == math.inf
    assert rows[1]["score_hi"] == math.inf


def test_overall_rank_puts_budget_failures_last():
    inf = math.inf
    mats = {"a": {"t1": _m(1e-5), "t2": _m(4e-5)}, "b": {"t1": _m(2e-5), "t2": _m(1e-5)},
            "c": {"t1": _m(5e-6), "t2": _m(inf)}}
    rows = overall_rank(mats, {"c": ["t2"]}, ["t1", "t2"])
    assert [r["law"] for r in rows] == ["b", "a", "c"]
    # two replicates, nothing trimmed: b sqrt(2e-5 * 1e-5), a sqrt(1e-5 * 4e-5)
    assert rows[0]["score"] == pytest.approx(2 ** .5 * 1e-5)
    assert rows[1]["score"] == pytest.approx(2e-5)
    assert rows[2]["failed"] == 1 and rows[2]["band"] == (3, 3)
    assert rows[0]["ratios"] == pytest.approx({"t1": 4.0, "t2": 1.0})  # c's 5e-6 is best on t1


@pytest.mark.slow  # about 20 s: a command-line Dask cluster starts and loads the loops
def test_a_bench_on_a_command_line_dask_cluster_gives_the_local_rows(tiny, tmp_path):
    from real_servers import dask_cluster, dask_missing

    if dask_missing() is not None:
        pytest.skip(str(dask_missing()))
    out = tmp_path / "dask"
    with dask_cluster(workers=2) as addr:
        code = main(["bench", str(tiny.parent / "tiny.toml"), "--laws", "ctc,pdg", "--out",
                     str(out), "--quiet", "--scheduler", addr])
    assert code == 0
    assert json.loads((out / "run.json").read_text())["scheduler"] == addr
    assert (out / "leaderboard.csv").read_bytes() == (tiny / "leaderboard.csv").read_bytes()
    for t in ("arm-ideal", "arm-deployed", "arm-montecarlo"):
        assert (out / t / "scores.csv").read_bytes() == (tiny / t / "scores.csv").read_bytes()
        for law in ("ctc", "pdg"):
            assert ((out / t / law / "best.toml").read_bytes()
                    == (tiny / t / law / "best.toml").read_bytes())


def test_precompile_gives_each_model_kind_its_own_process():
    """Every file once; a kind's files in one process where kinds suffice (its loop compiles
    once); the second process walks from the end (it meets the shared law kernels late)."""
    from smcarm.studies.bench.runner import _spread

    kinds = {"planar2r": ["a1", "a2", "a3"], "urdf": ["b1", "b2", "b3", "b4"]}
    parts = _spread(kinds, 2)
    assert parts == [["a1", "a2", "a3"], ["b4", "b3", "b2", "b1"]]
    one = _spread({"planar2r": ["a1", "a2", "a3"]}, 2)
    assert sorted(sum(one, [])) == ["a1", "a2", "a3"] and len(one) == 2
    assert one[1] == ["a2"] and one[0] == ["a1", "a3"]
    three = _spread(kinds, 1)
    assert three == [["a1", "a2", "a3", "b1", "b2", "b3", "b4"]]


def test_pool_and_one_process_give_the_same_board(tiny, tmp_path):
    """The (track, law) pairs run over a pool of processes by default (one per core); a bench
    in one process writes the same CSVs, scores and best.toml files, byte for byte, apart from
    the wall-time column; run.json records the processes and the peak memory."""
    suite = tiny.parent / "tiny.toml"
    one = tmp_path / "one"
    assert main(["bench", str(suite), "--laws", "ctc,pdg", "--out", str(one), "--quiet",
                 "--processes", "1"]) == 0
    files = sorted(p.relative_to(tiny) for p in tiny.rglob("*")
                   if p.suffix in (".csv", ".toml", ".md") and "tune-seed" not in str(p))
    assert len(files) > 10
    from smcarm.outputs.board import without_wall_times

    for f in files:
        assert without_wall_times(tiny / f) == without_wall_times(one / f), f
    pool, alone = (json.loads((d / "run.json").read_text()) for d in (tiny, one))
    assert alone["processes"] == 1
    assert pool["processes"] == min(os.cpu_count() or 1, 6)
    assert pool["memory"]["self_mib"] > 0 and pool["memory"]["bound_mib"] >= \
        pool["memory"]["self_mib"]
