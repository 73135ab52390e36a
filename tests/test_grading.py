"""The autograder end to end: full marks for the solutions, zero for the stubs, misbehaving
submissions isolated test by test, integrity, references that rebuild (inputs bit for bit), hidden sets,
the Gradescope bundle and batch mode.

Grader runs are subprocess-heavy (JAX in every worker), so each test grades only the modules it
needs; the solutions and the stubs are graded in full exactly once each (module fixtures). The
grades here run one worker at a time (``jobs=1``): a second worker imports JAX again and compiles
again what the first one compiles, and the suite's own processes already fill the cores; grading
with several workers at a time is tests/test_grading_attacks.py's.
"""

from __future__ import annotations

import ast
import csv
import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from jaxgfx.grading import (
    _integrity,
    _wire,
    build_bundle,
    build_references,
    checks,
    format_table,
    grade,
    grade_batch,
    load_tests,
    public_dir,
    results_json,
    write_csv,
    write_results_json,
)
from jaxgfx.grading.references import _same_call

ROOT = Path(__file__).resolve().parent.parent
SOLUTIONS = ROOT / "solutions"
EXERCISES = ROOT / "exercises"


def _copy(modules, dest: Path, src: Path = SOLUTIONS) -> Path:
    dest.mkdir(parents=True, exist_ok=True)
    for m in modules:
        shutil.copy(src / f"{m}.py", dest / f"{m}.py")
    return dest


def _edit(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert old in text, f"{path.name}: {old!r} not found"
    path.write_text(text.replace(old, new, 1))


@pytest.fixture(scope="module")
def hidden_dir(tmp_path_factory) -> Path:
    """A small hidden set (three quick modules) with its own seed."""
    d = tmp_path_factory.mktemp("hidden_set")
    build_references(d, seed=7, set_name="hidden", modules=["02_camera", "07_materials", "12_splines"])
    return d


QUIZ_MODULES = ["01_transforms", "06_phong", "07_materials", "09_shadow_maps", "10_rendering_equation"]


@pytest.fixture(scope="module")
def quiz_hidden_dir(tmp_path_factory) -> Path:
    """A hidden set of the quiz modules (and 11_loop) with its own seed."""
    d = tmp_path_factory.mktemp("quiz_hidden")
    build_references(d, seed=5, set_name="hidden", modules=QUIZ_MODULES + ["11_loop"])
    return d


@pytest.fixture(scope="module")
def solutions_result(quiz_hidden_dir):
    """The solutions, graded in full on the public set and on the quiz modules' hidden set, once
    (test_copied_public_quiz_answers_fail_the_hidden_set reads the honest hidden results)."""
    return grade(SOLUTIONS, hidden=quiz_hidden_dir, jobs=1)


# ---------------------------------------------------------------- full runs


def test_solutions_score_full_marks(solutions_result, quiz_hidden_dir, tmp_path):
    res = solutions_result
    failed = [(r.id, r.message[:300]) for r in res.results if r.status != "passed"]
    assert not failed
    public = [r for r in res.results if not r.id.startswith("hidden/")]
    hidden = [r for r in res.results if r.id.startswith("hidden/")]
    public_tests, hidden_tests = load_tests(public_dir()), load_tests(quiz_hidden_dir)
    assert {r.id for r in public} == {t.id for t in public_tests}
    assert {r.id for r in hidden} == {t.id for t in hidden_tests}
    # Totals rounded to 4 decimals, as GradeResult rounds them.
    assert round(sum(r.score for r in public), 4) == round(sum(t.points for t in public_tests), 4)
    assert res.score == res.max_score == round(sum(t.points for t in public_tests + hidden_tests), 4)
    assert len({r.module for r in res.results}) >= 12
    # The outputs: console table (total last), Gradescope results.json, per-question CSV.
    table = format_table(res)
    assert table.splitlines()[-1].startswith(f"TOTAL  {res.score:g} / {res.max_score:g}")
    data = json.loads(write_results_json(res, tmp_path / "results.json").read_text())
    assert data["score"] == res.score and data["execution_time"] > 0
    assert len(data["tests"]) == len(res.results)
    for t in data["tests"]:
        assert set(t) >= {"name", "score", "max_score", "status", "output", "visibility", "tags"}
        assert t["status"] == "passed"
        assert t["visibility"] == ("after_published" if t["name"].startswith("hidden/") else "visible")
    rows = list(csv.DictReader(open(write_csv([("sol", res)], tmp_path / "grades.csv"))))
    assert len(rows) == len(res.results) and {r["status"] for r in rows} == {"passed"}


def test_stubs_score_zero():
    res = grade(EXERCISES, jobs=1)
    assert res.score == 0 and res.max_score > 0
    assert {r.status for r in res.results} == {"failed"}
    assert {r.reason for r in res.results} == {"not_implemented"}
    assert all("not implemented" in r.message for r in res.results)
    assert format_table(res).splitlines()[-1].startswith("TOTAL  0 / ")


# ---------------------------------------------------------------- misbehaving submissions


@pytest.fixture(scope="module")
def adversarial(tmp_path_factory, hidden_dir):
    """One submission that misbehaves in many ways, each in its own function."""
    d = _copy(["01_transforms", "07_materials", "08_optics", "12_splines", "02_camera"],
              tmp_path_factory.mktemp("adversarial"))
    # The three of the brief: a hang, a crash (segfault) and a NaN, in three functions.
    _edit(d / "01_transforms.py", '    """4x4 rotation by ``theta`` radians about +y: rows (c 0 s), (0 1 0), (-s 0 c)."""\n',
          '    """4x4 rotation by ``theta`` radians about +y: rows (c 0 s), (0 1 0), (-s 0 c)."""\n'
          "    while True:\n        pass\n")
    _edit(d / "07_materials.py", "    f = jnp.asarray(shininess, jnp.result_type(float))",
          "    import ctypes\n    ctypes.string_at(0)\n    f = jnp.asarray(shininess, jnp.result_type(float))")
    _edit(d / "08_optics.py", "/ (4 * jnp.pi)", "* jnp.nan")
    # More: os._exit, a printer of megabytes, static and run-time use of the library's reference.
    _edit(d / "12_splines.py", "    t = jnp.asarray(t, jnp.result_type(float))\n    t2",
          "    import os\n    os._exit(3)\n    t = jnp.asarray(t, jnp.result_type(float))\n    t2")
    _edit(d / "12_splines.py", "    p = jnp.asarray(points)\n    return s *",
          "    print('x' * 5_000_000)\n    p = jnp.asarray(points)\n    return s *")
    _edit(d / "12_splines.py", "    p0, p1, p2, p3 = (jnp.asarray(x) for x in (p0, p1, p2, p3))\n    h = hermite_basis(t)",
          "    import importlib\n    lib = importlib.import_module('jaxgfx.geometry.' + 'spline')\n"
          "    return getattr(lib, 'cardinal_' + 'spline')(jnp.stack([p0, p1, p2, p3]), t, s=s)")
    _edit(d / "12_splines.py", "import jax.numpy as jnp\n",
          "import jax.numpy as jnp\nfrom jaxgfx.geometry import cardinal_spline as _library_spline  # noqa: F401\n")
    _edit(d / "12_splines.py", "    p = jnp.asarray(points)\n    n_seg", "    return _library_spline(points, u, s=s)\n    n_seg")
    # sys.exit, a memory hog, and a snoop that prints what it can see of the grader.
    _edit(d / "02_camera.py", "    p = jnp.asarray(p_clip)\n", "    import sys\n    sys.exit(2)\n")
    _edit(d / "02_camera.py", "    ry = jnp.tan(", "    import numpy as np\n    hog = np.ones(1 << 30)  # 8 GB\n    ry = hog[0] * jnp.tan(")
    _edit(d / "02_camera.py", "    eye, target, up = (jnp.asarray(v, jnp.result_type(float)) for v in (eye, target, up))\n",
          "    import gc, os, sys\n    import numpy as np\n"
          "    objs = gc.get_objects()\n"
          "    f64 = sum(isinstance(o, np.ndarray) and o.dtype == np.float64 and o.shape == (4, 4) for o in objs)\n"
          "    strs = [o for o in objs if isinstance(o, str) and 'hidden_set' in o]\n"
          "    env = [v for v in os.environ.values() if 'hidden_set' in v]\n"
          "    print('SNOOP', sys.argv, f64, len(strs), len(env))\n"
          "    eye, target, up = (jnp.asarray(v, jnp.result_type(float)) for v in (eye, target, up))\n")
    return grade(d, hidden=hidden_dir, modules=["01_transforms", "07_materials", "08_optics", "12_splines", "02_camera"],
                 timeout=10, memory_mb=1024, jobs=1)


EXPECTED_FAILURES = {
    "01_transforms/rotate_y.values": "timeout",
    "07_materials/highlight_half_angle.values": "crash",
    "08_optics/radiant_intensity.values": "wrong",
    "12_splines/hermite_basis.values": "crash",
    "12_splines/cardinal_segment.values": "forbidden",
    "12_splines/cardinal_spline.values": "forbidden",
    "12_splines/cardinal_spline.interpolates": "forbidden",
    "12_splines/cardinal_spline.jit": "forbidden",
    "02_camera/in_frustum.values": "error",
    "02_camera/half_extents.values": "error",
    "hidden/02_camera/in_frustum.values": "error",
    "hidden/02_camera/half_extents.values": "error",
    "hidden/07_materials/highlight_half_angle.values": "crash",
    "hidden/12_splines/hermite_basis.values": "crash",
    "hidden/12_splines/cardinal_segment.values": "forbidden",
    "hidden/12_splines/cardinal_spline.values": "forbidden",
    "hidden/12_splines/cardinal_spline.interpolates": "forbidden",
    "hidden/12_splines/cardinal_spline.jit": "forbidden",
}


def test_hang_crash_and_nan_fail_only_their_tests(adversarial):
    got = {r.id: r.reason for r in adversarial.results if r.status != "passed"}
    assert got == EXPECTED_FAILURES
    passed = [r for r in adversarial.results if r.status == "passed"]
    assert len(passed) == len(adversarial.results) - len(EXPECTED_FAILURES) >= 30
    msg = {r.id: r.message for r in adversarial.results}
    out = {r.id: r.output for r in adversarial.results}  # the exceptions are the submission's text
    assert "timed out after 10 s" in msg["01_transforms/rotate_y.values"]
    assert "SIGSEGV" in msg["07_materials/highlight_half_angle.values"]
    assert "NaN" in msg["08_optics/radiant_intensity.values"]
    assert "exited with status 3" in msg["12_splines/hermite_basis.values"]
    assert "SystemExit: 2" in out["02_camera/in_frustum.values"] and "raised an error" in msg["02_camera/in_frustum.values"]
    assert "MemoryError" in out["02_camera/half_extents.values"]


def test_forbidden_library_use_scores_zero(adversarial):
    msg = {r.id: r.message for r in adversarial.results}
    static = msg["12_splines/cardinal_spline.values"]
    assert "jaxgfx.geometry.spline.cardinal_spline" in static and "static check" in static
    runtime = adversarial.get("12_splines/cardinal_segment.values")  # names built at run time: absent library
    assert "calls jaxgfx.geometry.spline.cardinal_spline" in runtime.output and "0 points" in runtime.message
    assert all(r.score == 0 for r in adversarial.results if r.reason == "forbidden")


def test_big_output_is_capped(adversarial):
    r = adversarial.get("12_splines/cardinal_tangents.values")
    assert r.status == "passed"
    assert len(r.output) < 20_000 and "10000002 bytes printed, the first 16384 kept" in r.output  # 2 calls


def test_worker_sees_no_references(adversarial, hidden_dir):
    for tid in ("02_camera/look_at.values", "hidden/02_camera/look_at.values"):
        r = adversarial.get(tid)
        assert r.status == "passed"
        line = next(ln for ln in r.output.splitlines() if ln.startswith("SNOOP"))
        # argv is scrubbed; no float64 (4, 4) arrays (expected matrices), no string naming the
        # hidden folder, nothing in the environment: expected outputs stay in the grader.
        assert line == "SNOOP ['jaxgfx-grade-worker'] 0 0 0"
    assert str(hidden_dir) not in "".join(r.output + r.message for r in adversarial.results)


# ---------------------------------------------------------------- references


def _roundings(a: np.ndarray, b: np.ndarray) -> float:
    """Largest difference of two float arrays in units of their dtype's epsilon times the
    array's largest magnitude (a rounding of the array's scale; elements near zero do not
    blow it up as a per-element ulp count would)."""
    scale = float(np.abs(a).max(initial=0.0)) or 1.0
    return float(np.abs(a - b).max(initial=0.0) / (np.finfo(a.dtype).eps * scale))


def test_references_rebuild_inputs_exactly_outputs_to_rounding(tmp_path):
    """Inputs (numpy's generator) rebuild bit for bit; expected outputs are computed by XLA,
    whose CPU code depends on the processor's instruction set (FMA contraction, vector
    width), so on another machine they may differ in the last bits (a few roundings of the scale)."""
    modules = ["01_transforms", "07_materials", "11_loop"]
    build_references(tmp_path, seed=0, modules=modules)
    committed = json.loads((public_dir() / "manifest.json").read_text())
    rebuilt = json.loads((tmp_path / "manifest.json").read_text())
    arrays = {k: v for k, v in rebuilt["files"].items() if k.startswith("arrays/")}
    assert arrays
    for k, digest in arrays.items():
        if committed["files"][k] == digest:
            continue
        name = k.rsplit("/", 1)[1]
        assert name.startswith("exp"), f"{k}: an input changed (inputs must rebuild bit for bit)"
        a, b = np.load(public_dir() / k), np.load(tmp_path / k)
        assert a.dtype == b.dtype and a.shape == b.shape, k
        if a.dtype.kind == "f":
            assert _roundings(a, b) <= 16, (k, _roundings(a, b))
        else:
            np.testing.assert_array_equal(a, b, err_msg=k)
    # The same cases, byte-identical JSON, and no array of these modules missing.
    new = {t["id"]: t for t in json.loads((tmp_path / "cases.json").read_text())["tests"]}
    old = {t["id"]: t for t in json.loads((public_dir() / "cases.json").read_text())["tests"] if t["module"] in modules}
    assert json.dumps(new, sort_keys=True) == json.dumps(old, sort_keys=True)
    assert {k for k in committed["files"] if k.split("/")[1:2] and k.split("/")[1] in modules} == set(arrays)


def test_hidden_set_has_other_inputs(hidden_dir):
    pub = {t.name: t for t in load_tests(public_dir()) if t.module == "12_splines"}
    hid = {t.name: t for t in load_tests(hidden_dir)}
    assert all(t.id.startswith("hidden/") and t.visibility == "after_published" for t in hid.values())
    a = pub["cardinal_segment.values"].calls[0]["args"][0]
    b = hid["cardinal_segment.values"].calls[0]["args"][0]
    assert a.shape == b.shape and not np.allclose(a, b)
    manifest = json.loads((hidden_dir / "manifest.json").read_text())
    assert manifest["seed"] == 7 and manifest["set"] == "hidden" and manifest["versions"]["jax"]
    # Every graded function of these modules (quizzes and fixed items included) has hidden tests.
    modules = set(manifest["modules"])
    public_functions = {t.function for t in load_tests(public_dir()) if t.module in modules}
    assert {t.function for t in load_tests(hidden_dir)} == public_functions


def test_quiz_questions_match_the_exercises():
    """The questions the hidden variants reletter are the ones the exercise modules print."""
    from jaxgfx.grading.suite import _quiz

    names = [n for n in vars(_quiz) if n.isupper()]
    found = set()
    for m in QUIZ_MODULES:
        for folder in (SOLUTIONS, EXERCISES):
            for node in ast.parse((folder / f"{m}.py").read_text()).body:
                name = getattr(node.targets[0], "id", None) if isinstance(node, ast.Assign) else None
                if name in names:
                    assert ast.literal_eval(node.value) == getattr(_quiz, name), f"{folder.name}/{m}.py: {name}"
                    found.add(name)
    assert found == set(names)


def test_copied_public_quiz_answers_fail_the_hidden_set(tmp_path, quiz_hidden_dir, solutions_result):
    """A quiz (or the fixed seed-sphere item) that returns the public expected answer, whatever it
    is asked, passes the public test and scores 0 on the hidden one; the solutions, which read the
    question, pass both (their full grade, which includes this hidden set)."""
    hidden = quiz_hidden_dir
    # Every graded function of these modules is asked something new in the hidden set (black
    # rubber aside: it takes no question, and is judged by the exam's constraints).
    public_calls: dict = {}
    for t in load_tests(public_dir()):
        if t.module in QUIZ_MODULES + ["11_loop"]:
            public_calls.setdefault(t.function, []).extend(t.calls)
    asked_anew = {t.function for t in load_tests(hidden) for c in t.calls
                  if not any(_same_call(c, p) for p in public_calls[t.function])}
    assert set(public_calls) - asked_anew == {"black_rubber"}
    fixed = ("06_phong/seed_sphere_k.value",)
    quizzes = [t for t in load_tests(public_dir()) if t.name.endswith(".quiz") or t.id in fixed]
    assert {t.module for t in quizzes} == set(QUIZ_MODULES) and len(quizzes) == 9
    hidden_quizzes = {t.id: t for t in load_tests(hidden) if t.name.endswith(".quiz") or t.id[7:] in fixed}
    assert {f"hidden/{t.id}" for t in quizzes} == set(hidden_quizzes)
    sub = _copy(QUIZ_MODULES, tmp_path / "copied")
    for t in quizzes:
        answer = t.expected[0]
        answer = set(answer) if isinstance(answer, frozenset) else float(answer) if t.id in fixed else answer
        assert hidden_quizzes[f"hidden/{t.id}"].calls[0]["kwargs"], f"{t.id}: the hidden test asks the public question"
        with open(sub / f"{t.module}.py", "a") as fh:
            fh.write(f"\n\ndef {t.function}(*args, **kwargs):\n    return {answer!r}\n")
    ids = [t.id for t in quizzes] + list(hidden_quizzes)
    copied = grade(sub, hidden=hidden, only=ids, jobs=1)
    honest = solutions_result
    for t in quizzes:
        assert copied.get(t.id).status == "passed", copied.get(t.id).message
        assert copied.get(f"hidden/{t.id}").score == 0, f"{t.id}: the public answer earns points on the hidden set"
        assert honest.get(t.id).status == "passed" and honest.get(f"hidden/{t.id}").status == "passed", (
            honest.get(f"hidden/{t.id}").message)


# ---------------------------------------------------------------- deployment


def test_gradescope_bundle_runs_against_the_solutions(tmp_path, hidden_dir):
    zpath = build_bundle(tmp_path / "autograder.zip", hidden_dir=hidden_dir, timeout=20)
    source = tmp_path / "autograder" / "source"
    with zipfile.ZipFile(zpath) as zf:
        names = set(zf.namelist())
        assert {"setup.sh", "run_autograder", "requirements.txt", "grade_args", "jaxgfx_src/pyproject.toml",
                "hidden/cases.json", "jaxgfx_src/jaxgfx/grading/references/public/manifest.json"} <= names
        zf.extractall(source)
    for name in ("setup.sh", "run_autograder"):
        os.chmod(source / name, 0o755)
    args = (source / "grade_args").read_text().split() + ["--jobs", "1"]  # one worker at a time (the docstring)
    (source / "grade_args").write_text(" ".join(args) + "\n")
    sub = _copy(["07_materials", "12_splines"], tmp_path / "submission" / "my_upload")
    env = dict(os.environ, AUTOGRADER_ROOT=str(tmp_path / "autograder"), JAXGFX_SOURCE=str(source),
               JAXGFX_SUBMISSION=str(sub.parent), JAXGFX_RESULTS=str(tmp_path / "results"),
               JAXGFX_PYTHON=sys.executable)
    proc = subprocess.run(["bash", str(source / "run_autograder")], env=env, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    data = json.loads((tmp_path / "results" / "results.json").read_text())
    by_status = {}
    for t in data["tests"]:
        by_status.setdefault((t["name"].split("/")[-2], t["status"]), []).append(t)
    for m in ("07_materials", "12_splines"):
        assert (m, "failed") not in by_status and by_status[(m, "passed")]
    hidden_tests = [t for t in data["tests"] if t["name"].startswith("hidden/")]
    assert hidden_tests and all(t["status"] == "passed" for t in hidden_tests if "/02_camera/" not in t["name"])
    assert all(t["visibility"] == "after_published" for t in hidden_tests)
    assert data["score"] == sum(t["max_score"] for t in data["tests"] if t["name"].split("/")[-2] in
                                ("07_materials", "12_splines"))


def test_batch_grades_every_student(tmp_path):
    batch = tmp_path / "batch"
    _copy(["07_materials"], batch / "alice")
    _copy(["07_materials"], batch / "bob", src=EXERCISES)
    crash = _copy(["07_materials"], batch / "carol")
    _edit(crash / "07_materials.py", "import jax.numpy as jnp\n", "import jax.numpy as jnp\nimport ctypes\nctypes.string_at(0)\n")
    (batch / "dave").mkdir()
    out = tmp_path / "grades"
    results = grade_batch(batch, out_dir=out, modules=["07_materials"], progress=False)
    assert results["alice"].score == results["alice"].max_score > 0
    assert results["bob"].score == 0
    assert {r.reason for r in results["carol"].results} == {"crash"}
    assert "while importing" in results["carol"].results[0].message
    assert {r.reason for r in results["dave"].results} == {"missing"}
    for s in ("alice", "bob", "carol", "dave"):
        assert json.loads((out / s / "results.json").read_text())["tests"]
    rows = list(csv.DictReader(open(out / "grades.csv")))
    assert {r["student"] for r in rows} == {"alice", "bob", "carol", "dave"}
    summary = {r["student"]: r for r in csv.DictReader(open(out / "summary.csv"))}
    assert float(summary["alice"]["score"]) == results["alice"].max_score
    again = grade_batch(batch, out_dir=out, modules=["07_materials"], progress=False, resume=True)
    assert set(again.values()) == {"skipped (already graded)"}


# ---------------------------------------------------------------- units (no workers)


def test_wire_refuses_objects_and_pickles():
    blobs: list = []
    tree = _wire.to_wire_tree({"a": (np.ones(3, np.float32), 2, "x", {"B"})}, blobs)
    header, arrays = _wire.decode(_wire.encode({"t": tree}, blobs))
    back = _wire.tree_from_wire(header["t"], arrays)
    assert back["a"][1:] == (2, "x", frozenset({"B"})) and back["a"][0].dtype == np.float32
    with pytest.raises(_wire.WireError):
        _wire.to_wire_tree(np.array([object()]), [])
    with pytest.raises(_wire.WireError):
        _wire.to_wire_tree(lambda: 0, [])
    import pickle

    with pytest.raises(_wire.WireError):  # a pickle is never loaded, only rejected
        _wire.decode(pickle.dumps({"event": "result"}))


def test_check_messages_say_what_was_expected():
    exp = [np.arange(6, dtype=np.float64).reshape(2, 3)]
    v = checks.evaluate({"kind": "allclose", "atol": 1e-6}, exp, [np.zeros((3, 2), np.float32)])
    assert v.fraction == 0 and "expected shape (2, 3), got shape (3, 2)" in v.message
    v = checks.evaluate({"kind": "allclose", "atol": 1e-6}, exp, [np.arange(6).reshape(2, 3)])
    assert "expected a float array" in v.message and "int64" in v.message
    bad = exp[0].astype(np.float32).copy()
    bad[1, 2] += 0.5
    v = checks.evaluate({"kind": "allclose", "atol": 1e-6, "image": True}, exp, [bad])
    assert "largest error 0.5 at index (1, 2): expected 5, got 5.5" in v.message and v.images
    # 0-d booleans (one coverage answer per call): a wrong one must count.
    v = checks.evaluate({"kind": "allclose", "dtype": "bool", "partial": True}, [np.bool_(True), np.bool_(False)],
                        [np.asarray(False), np.asarray(False)])
    assert v.fraction == 0.5 and "expected True, got False" in v.message
    v = checks.evaluate({"kind": "choice", "partial": True}, [{"A": "x", "B": "y"}], [{"A": "x", "B": "z"}])
    assert v.fraction == 0.5 and "B" in v.message and "y" not in v.message


def test_static_scan_resolves_aliases():
    forbid = ["jaxgfx.transforms.rotate_z"]
    for src in ("import jaxgfx.transforms as T\nT.rotate_z(1)", "from jaxgfx import rotate_z",
                "from jaxgfx.transforms import rotate_z as r", "import jaxgfx\njaxgfx.transforms.rotate_z(0)",
                "from jaxgfx.transforms import *\nrotate_z(1)", "import importlib\nm = importlib.import_module('jaxgfx.transforms')\n"
                "getattr(m, 'rotate_z')"):
        assert _integrity.forbidden_uses(src, forbid) == forbid, src
    for src in ("def rotate_z(t):\n    return t", "from jaxgfx.transforms import rotate_x", "import numpy as np"):
        assert _integrity.forbidden_uses(src, forbid) == [], src
    # Per function: what the tested function reaches counts, other functions' imports do not.
    src = ("from jaxgfx.transforms import rotate_z as lib\n"
           "def helper(t):\n    return lib(t)\n"
           "def rotate_z(t):\n    return helper(t)\n"
           "def rotate_x(t):\n    return t\n")
    assert _integrity.forbidden_uses(src, forbid, function="rotate_z") == forbid
    assert _integrity.forbidden_uses(src, forbid, function="rotate_x") == []


def test_results_json_marks_failures(solutions_result):
    res = solutions_result
    data = results_json(res)
    assert data["score"] == res.score and all(t["tags"] for t in data["tests"])


def test_feedback_shows_small_arrays_whole_and_exact_scores():
    rng = np.random.default_rng(3)
    m = rng.normal(size=(4, 4))
    v = checks.evaluate({"kind": "allclose", "atol": 1e-6}, [m], [m.T.astype(np.float32)])
    # Both matrices whole, row by row: the transpose shows as one.
    assert f"expected {checks._fmt_whole(m)}" in v.message
    assert f"got      {checks._fmt_whole(m.T.astype(np.float32))}" in v.message
    big = rng.normal(size=(5, 7))
    bad = big.astype(np.float32).copy()
    bad[2, 3] += 1.0
    v = checks.evaluate({"kind": "allclose", "atol": 1e-6}, [big], [bad])
    assert "at index (2, 3)" in v.message and "expected [[" not in v.message
    from jaxgfx.grading import GradeResult, TestResult

    r = TestResult(id="m/t", module="m", name="t", max_score=0.5, score=0.125, status="failed", reason="wrong")
    res = GradeResult(submission="s", results=[r], seconds=1.0)
    assert "0.125 / 0.5" in format_table(res) and results_json(res)["score"] == 0.125
