"""``jaxgfx report`` end to end at its tiny sizes, and its command-line checks.

One module fixture runs ``jaxgfx.report.main(["--tiny", ...])`` into a temporary folder: every
section at 8x8 pixels, a subset of estimators and leave-out cases, the fast stability subset,
programs compiled with XLA optimisation off (tens of seconds). At these sizes the numbers say
nothing about the methods (a Monte Carlo slope near -1/2 needs hundreds of samples per pixel
to be within a few hundredths of it), so the tests check the report's structure, that every
number it needs is there and finite, and that its slopes are the least-squares slopes of the
numbers it tabulates; the methods' own accuracy is tested in their own test files.
"""

from __future__ import annotations

import contextlib
import io
import re

import numpy as np
import pytest

from jaxgfx import report as R
from jaxgfx.report import _markdown, _stability

TITLES = {
    "montecarlo": "Monte Carlo estimators",
    "antialias": "Ray-traced antialiasing",
    "soft": "Soft rasterizer: sigma and gamma",
    "shadows": "Shadow maps: size and PCF",
    "tessellation": "Tessellation level against the analytic sphere",
    "precision": "Float32 against float64",
    "stability": "Stability on stiff and extreme cases",
    "leaveout": "Leaving out what a scene does not need",
}
FIGURES = {"montecarlo", "antialias", "soft", "shadows", "tessellation"}


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("report") / "docs" / "report.md"
    err = io.StringIO()
    with contextlib.redirect_stderr(err):  # tqdm writes its bars to sys.stderr
        rc = R.main(["--tiny", "-o", str(out)])
    return rc, out, out.read_text(), err.getvalue()


def _section(md: str, name: str) -> str:
    start = md.index(f'<a id="{name}"></a>')
    nxt = md.find('<a id="', start + 1)
    return md[start:] if nxt < 0 else md[start:nxt]


def _tables(text: str) -> list[list[list[str]]]:
    """Markdown tables of ``text``: rows of cells, the header first, the |---| line dropped."""
    tables, cur = [], []
    for line in text.splitlines() + [""]:
        if line.startswith("|"):
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            if not all(set(c) <= set("-:") and c for c in cells):
                cur.append(cells)
        elif cur:
            tables.append(cur)
            cur = []
    return tables


def _table(text: str, first_header: str) -> list[list[str]]:
    found = [t for t in _tables(text) if t[0][0] == first_header and len(t[0]) > 1]
    assert found, f"no table whose first column is {first_header!r}"
    return found


def test_every_section_is_written(run):
    rc, out, md, _ = run
    assert rc == 0
    assert "This section failed" not in md
    assert not re.search(r"\{[a-z_]+[.}]", md), "an f-string placeholder was left unformatted"
    for name, title in TITLES.items():
        sec = _section(md, name)
        assert f"## {title}" in sec, name
    # The header's table of sections links every section with its time.
    header = md[: md.index('<a id="')]
    links = _table(header, "section")[0][1:]
    assert {re.search(r"\(#(\w+)\)", row[0]).group(1) for row in links} == set(TITLES)
    assert "--tiny" in header and "load average" in header
    # --tiny runs only a subset of the stability suite, and the header says so.
    assert "stability: only the cases matching" in header and R.QUICK_STABILITY in header


def test_curves_have_compile_time_apart_from_run_time(run):
    _, _, md, _ = run
    # One curve table per swept section: parameter, error, run time and compile time columns.
    params = {"montecarlo": "spp", "antialias": "spp", "soft": "value", "shadows": "map size",
              "tessellation": "sphere triangles"}
    for name, param in params.items():
        (table,) = _table(_section(md, name), "curve")[1:]  # [0] is the slope table
        assert table[0][1] == param and table[0][3] == "run time (s)" and table[0][4] == "compile (s)"
        rows = table[1:]
        assert len(rows) >= 2, name
        for row in rows:
            assert np.isfinite(float(row[2])) and float(row[3]) > 0, (name, row)
        assert float(rows[0][4]) > 0  # compile time on the first row of each curve
    # Soft: both parameters swept; shadows: map size per PCF; precision: both dtypes.
    soft_curves = {r[0] for r in _table(_section(md, "soft"), "curve")[0][1:]}
    assert soft_curves == {"sigma (gamma 1e-9)", "gamma (sigma 1e-9)"}
    assert "pcf 1" in _section(md, "shadows")
    (prec,) = _table(_section(md, "precision"), "method")
    assert prec[0][1] == "max abs error (f32 vs f64)" and "f32 compile (s)" in prec[0] and "f64 compile (s)" in prec[0]
    assert prec[1][0] == "raytrace" and all(np.isfinite(float(c)) for c in prec[1][1:])


def _curve_points(md: str, name: str) -> dict[str, tuple[list, list, list]]:
    """``label -> (values, errors, times)`` from a section's curve table."""
    table = _table(_section(md, name), "curve")[1]
    curves, label = {}, None
    for row in table[1:]:
        label = row[0] or label
        v, e, t = curves.setdefault(label, ([], [], []))
        v.append(float(row[1]))
        e.append(float(row[2]))
        t.append(float(row[3]))
    return curves


DELTA = 5e-3  # a number printed to 3 significant digits is within a relative 5e-3 of its value


def _slope_tolerance(x, y, slope) -> float | None:
    """How far the least-squares slope of the printed points may be from the printed slope.

    Every printed number is within a relative DELTA of the measured one (worst case just above
    a power of ten), so each log within DELTA. With dx_i = lx_i - mean(lx), residuals r_i and
    the slope s = sum(dx_i ly_i) / sum(dx_i^2), moving every ly_i by at most DELTA moves s by at
    most DELTA sum|dx_i| / sum(dx_i^2), and moving every lx_i by at most DELTA moves it, to first
    order, by at most DELTA sum|r_i - s dx_i| / sum(dx_i^2). The first order holds within a
    factor 1.5 when the logs span more than 10 DELTA; below that the comparison says nothing
    (``None``: e.g. run times that agree to three digits). The printed slope itself is within
    DELTA |s| of the computed one."""
    lx, ly = np.log(np.asarray(x, np.float64)), np.log(np.asarray(y, np.float64))
    if np.ptp(lx) <= 10 * DELTA:
        return None
    dx = lx - lx.mean()
    r = ly - ly.mean() - slope * dx
    first_order = DELTA * (np.abs(dx).sum() + np.abs(r - slope * dx).sum()) / (dx * dx).sum()
    return 1.5 * first_order + DELTA * abs(slope)


@pytest.mark.parametrize("name", sorted(FIGURES))
def test_slopes_are_finite_and_fit_the_tabulated_points(run, name):
    _, _, md, _ = run
    slopes = _table(_section(md, name), "curve")[0]
    assert slopes[0][1] == "slope of log error vs log time" and slopes[0][2].startswith("slope vs log")
    points = _curve_points(md, name)
    assert {r[0] for r in slopes[1:]} == set(points)
    for label, s_time, s_param, _expected in slopes[1:]:
        s_time, s_param = float(s_time), float(s_param)  # "–" (not finite) would raise here
        assert np.isfinite(s_time) and np.isfinite(s_param), (name, label)
        values, errors, times = points[label]
        for x, printed in ((times, s_time), (values, s_param)):
            tol = _slope_tolerance(x, errors, printed)
            if tol is not None:
                fitted = R.loglog_slope(x, errors)
                assert abs(fitted - printed) <= tol, (name, label, fitted, printed, tol)


def test_figures_exist_and_are_small_pngs(run):
    pytest.importorskip("matplotlib", reason="the plots need the optional `report` extra")
    _, out, md, _ = run
    linked = dict(re.findall(r"!\[(\w+)\]\(([^)]+)\)", md))
    assert set(linked) == FIGURES
    for name, rel in linked.items():
        path = out.parent / rel
        data = path.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n", name
        assert 1_000 < len(data) < 200_000, (name, len(data))


def test_stability_table(run):
    _, _, md, _ = run
    sec = _section(md, "stability")
    assert "a subset of the stability suite (`jaxgfx.stability`" in sec
    (table,) = _table(sec, "case")
    assert table[0] == ["case", "measured error", "tolerance", "within", "test outcome"]
    rows = table[1:]
    # The subset: shininess 0 and 1e4 (3 checks each when written) and the tangent-plane light
    # (2): every row is one of those cases, and both are there.
    assert any("shininess" in r[0] for r in rows) and any("tangent plane" in r[0] for r in rows)
    assert all("shininess" in r[0] or "tangent plane" in r[0] for r in rows)
    for case, err, tol, within, outcome in rows:
        assert float(err) <= float(tol) and within == "yes" and outcome == "PASSED", case


def test_leaveout_tables(run):
    _, _, md, _ = run
    sec = _section(md, "leaveout")
    cases = _table(sec, "case")[0]
    assert [r[0] for r in cases[1:]] == list(R.config("tiny").leaveout_cases)
    head = cases[0]
    # Each "... on" column is followed by its "off" column (headers "off", "off (s)").
    col = {h: i for i, h in enumerate(head) if h not in ("off", "off (s)")}
    for row in cases[1:]:
        # Program size is deterministic: the feature-off program is smaller (tests/test_leaveout.py
        # checks the same on every case); the times are only required to be there.
        assert int(row[col["equations on"] + 1]) < int(row[col["equations on"]])
        # XLA's own estimate of the compiled programs: less work without the feature.
        assert float(row[col["XLA flops on"]]) > float(row[col["XLA flops on"] + 1]) > 0
        assert float(row[col["run on (s)"]]) > 0 and float(row[col["run on (s)"] + 1]) > 0
        num = r"(\d[\d.]*(?:e[+-]\d+)?)"
        m = re.fullmatch(rf"{num}x \[{num}-{num}\] \({num}-{num}\)", row[col["per round: median [quartiles] (min-max)"]])
        median, q25, q75, lo, hi = (float(g) for g in m.groups())
        assert lo <= q25 <= median <= q75 <= hi
    hidden = _table(sec, "image")[0]
    scenes = [r[1] for r in hidden[1:]]
    assert scenes[0] == "base" and any("behind the camera" in s for s in scenes) and any("off screen" in s for s in scenes)


def test_progress_bar_per_section(run):
    _, _, _, err = run
    for name in TITLES:
        assert name in err, name
    assert "compiling" in err  # what is running, not only what is done


def test_bad_output_and_section_are_refused_before_running(tmp_path, capsys):
    def refused(argv, message):
        with pytest.raises(SystemExit) as e:
            R.main(argv)
        assert e.value.code == 2
        assert message in capsys.readouterr().err

    refused(["--tiny", "-o", str(tmp_path)], "is a folder")
    refused(["--tiny", "-o", str(tmp_path / "report.txt")], "ending in .md")
    (tmp_path / "file").write_text("")
    refused(["--tiny", "-o", str(tmp_path / "file" / "report.md")], "is a file, not a folder")
    refused(["--tiny", "--only", "nope"], "invalid choice: 'nope'")
    refused(["--tiny", "--quick"], "not allowed with")
    with pytest.raises(ValueError, match="names: unknown section"):
        R.run_sections(["montecarlo", "nope"], R.config("tiny"), tmp_path)
    with pytest.raises(ValueError, match="mode"):
        R.config("huge")
    assert R.config(True).mode == "quick" and R.config(False).mode == "full"


def test_loglog_slope_and_relative_rmse():
    # y = 3 x^-0.5 exactly: slope -0.5; non-positive points are left out.
    x = np.array([1.0, 4.0, 16.0, 64.0, 0.0])
    assert R.loglog_slope(x, 3 * np.where(x > 0, x, 1) ** -0.5) == pytest.approx(-0.5, abs=1e-12)
    assert np.isnan(R.loglog_slope([1.0], [1.0]))
    # img = ref (1 + e): relative RMSE is |e|.
    ref = np.random.default_rng(0).uniform(0.1, 1, (4, 4, 3))
    assert R.relative_rmse(ref * 1.01, ref) == pytest.approx(0.01, rel=1e-12)
    assert np.isnan(R.relative_rmse(ref, np.zeros_like(ref)))


def test_stability_outcomes_are_tabulated_with_their_status():
    # The runner's outcomes (dataclasses.asdict of jaxgfx.stability.Outcome): one row per check
    # with its case's status; a marked defect that now passes is named as fixed, failures and
    # errors as unexpected, expected failures listed with their reason.
    def outcome(case, status, reason="", error=0.0):
        return {"case": case, "status": status, "reason": reason, "seconds": 0.1,
                "checks": [{"case": case, "what": f"check of {case}", "error": error, "tol": 1.0, "note": ""}]}

    outs = [outcome("a", "passed"), outcome("b[raster]", "xpass", "raster: known defect"),
            outcome("c", "xfail", "pathtrace: leaks", error=2.0), outcome("d", "failed", "d: too far", error=3.0),
            {"case": "e", "status": "error", "reason": "ValueError: bad\ntraceback", "seconds": 0.0, "checks": []}]
    md = _stability.stability_section(outs, 1.0).markdown
    (table,) = _table(md, "case")
    assert [r[-1] for r in table[1:]] == ["PASSED", "XPASS", "XFAIL", "FAILED", "ERROR"]
    assert [r[3] for r in table[1:]] == ["yes", "yes", "**no**", "**no**", "–"]
    assert "**Fixed, still marked:**" in md and "`b[raster]`" in md
    assert "**Unexpected outcomes:** `d` (FAILED: d: too far); `e` (ERROR: ValueError: bad)" in md
    assert "- `c`: pathtrace: leaks" in md
    assert "1 error, 1 failed, 1 passed, 1 xfail, 1 xpass" in md


def test_without_matplotlib_the_tables_stay_and_a_note_says_why(monkeypatch, tmp_path):
    import builtins

    real_import = builtins.__import__

    def no_matplotlib(name, *args, **kwargs):
        if name == "matplotlib" or name.startswith("matplotlib."):
            raise ImportError("No module named 'matplotlib'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_matplotlib)
    curve = R.Curve("a", "spp")
    for k in (1, 2, 4):
        curve.add(k, 1.0 / k, 0.1 * k)
    assert _markdown._figure(tmp_path / "x.png", [curve], xlabel="t") is None
    assert not (tmp_path / "x.png").exists()
    assert "matplotlib is not installed" in _markdown._picture("x", None)
    assert _markdown._picture("x", "x.png").startswith("![x](")
