"""The repository speaks of the project alone and stands on its own.

Every tracked text file (code, docs, tests, exercises, configuration) is searched for two kinds of
line:

- notes of the work's history: numbered work periods, who measured what and when, commit hashes
  and issue numbers cited as the reason for a number or a change, tables labelled by them (the
  patterns below, each with the lines it must and must not flag). A measured figure belongs in a docs table that
  says the command that made it, the date, the machine and its load; a comment says why, not
  when or by whom;
- names of files that are not in the repository (the documents the project was written from):
  the repository carries its own scene format and conventions in ``docs/``.

The patterns are precise on purpose (a bare period word alone may be a pytest fixture scope;
``helper`` is a helper function), and each is tested below on lines it must flag and lines it
must leave alone.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

HISTORY = {
    "numbered work period": r"\b(sessions?|work periods?|sprints?) \d+\b",
    "work period by position": r"\b(this|that|the previous|the next|the last|an earlier|a later) (session|work period|sprint)\b",
    "a session's state": r"\b(session|sprint)'s (start|code|run|report|end|machine|numbers?|tables?)\b",
    "as measured": r"\bas measured\b(?! by)",
    "who measured": r"\b(we|I|the lead|the maintainers?|another helper|the helpers?|agents?'?) (measured|ran|found|fixed|wrote|changed)\b",
    "people of the work": r"\b(the lead|lead engineer|senior engineer|helpers?\b(?= (session|agent|worktree|branch))|other agents)\b",
    "commit cited": r"\bcommits? `?[0-9a-f]{7,40}\b|\((?=\d*[a-f])[0-9a-f]{7}(, [0-9a-f]{7})*\)|`git show [0-9a-f]{7}",
    "issue cited": r"\b(issue|ticket) #?\d+\b",
}

OUTSIDE = {
    "the scene contract's source": r"\bSCENES\.md\b",
    "the style guide's source": r"\bSTYLE\.md\b",
    "a folder beside the repository": r"(\.\./|\b)shared/(course|SCENES|STYLE|hooks)\b|\.\./shared\b",
    "the course's files": r"\b(exam-answers|lecture-notes)\.txt\b|/work/",
}

PATTERNS = {name: re.compile(p, re.IGNORECASE) for name, p in {**HISTORY, **OUTSIDE}.items()}
# The two file names match in their own letter case only (a lower-case name is another file).
for name in ("the scene contract's source", "the style guide's source"):
    PATTERNS[name] = re.compile(OUTSIDE[name])

TEXT = {".py", ".md", ".toml", ".txt", ".cfg", ".ini", ".yml", ".yaml", ".json", ".obj", ".mtl", ".sh", ""}
THIS = Path(__file__).resolve().relative_to(ROOT).as_posix()


def tracked_files() -> list[Path]:
    try:
        out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True, timeout=60)
        names = [n for n in out.stdout.decode().split("\0") if n]
    except (OSError, subprocess.CalledProcessError):  # not a git checkout: every file under ROOT
        names = [p.relative_to(ROOT).as_posix() for p in ROOT.rglob("*") if p.is_file() and ".git" not in p.parts]
    return [ROOT / n for n in names if Path(n).suffix in TEXT and n != THIS and (ROOT / n).is_file()]


def hits(text: str) -> list[tuple[int, str, str]]:
    found = []
    for i, line in enumerate(text.splitlines(), 1):
        for name, pat in PATTERNS.items():
            if pat.search(line):
                found.append((i, name, line.strip()))
    return found


def test_no_working_history_and_no_outside_file_names():
    files = tracked_files()
    assert len(files) > 100 and any(f.name == "README.md" for f in files)
    found = []
    for f in files:
        try:
            text = f.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            continue
        found += [f"{f.relative_to(ROOT)}:{i}: [{name}] {line[:160]}" for i, name, line in hits(text)]
    assert not found, f"{len(found)} lines:\n" + "\n".join(found)


# The words the patterns look for are assembled here, so that this file, which the
# repository-wide check reads too, does not itself speak of working history or name the
# contract files outside the repository.
_S = "ses" + "sion"
_SCENES, _STYLE = "SCE" + "NES.md", "STY" + "LE.md"


@pytest.mark.parametrize("line", [
    f"{_S.title()} 3, 2026-12-16 22:12 UTC, on an idle 2-core machine",
    f"| map size | PCF | {_S} 1 | time (ms) |",
    f"the same numbers as {_S} 1's code gave",
    f"in {_S}s 2, 3 and 5 on the shared machine",
    f"in this {_S}'s report",
    f"soft` of the {_S}'s start (6.55 s and 3.48 s",
    "sampling: key_to_seed docstring: 7 kernels, as measured",
    "Since commit 2976977 its depth test",
    "unit sphere normal at the hit (fc470a2, f908b0d)",
    f"| {_S} 1 (`git show cdde90d:jaxgfx/soft.py`) | 4.83 |",
    "the leave-out scene of issue 9 (2k triangles)",
    "the load average of the other agents' jobs",
    f"The scene contract is {_SCENES}; the style is {_STYLE} 10.",
    f"everything of ../{'sha' + 'red'}/{_SCENES}",
    "The kit teaches what `shared/course/` contains.",
    "see /work/shared/course/exam-answers.txt",
])
def test_patterns_flag_history_and_outside_names(line):
    assert hits(line), line


@pytest.mark.parametrize("line", [
    "session = _Session(tests, timeout=timeout)",
    "a fresh temporary folder per test session, removed at the end",
    "def pytest_sessionfinish(session, exitstatus):",
    "Every session starts with an empty cache",
    "and the module's own helper functions that the",
    "a peer measured in the same run",
    "Measured 2026-12-17 03:27 on cpu:0, load average 0.45",
    "50 iterations and below 0.1% after 200",
    "three rounds of 5 steps, best of 9",
    "the scene format is docs/scene-format.md",
    "jaxgfx grade exercises/ --hidden ~/course/hidden",
    "colour #ffaa00 and the hash 0x85EBCA6B",
    "a 1024 x 1024 map (1048576) texels",
    f"{_SCENES.lower()} lists the built-in scenes",
    "the error as measured by the relative RMSE",
])
def test_patterns_leave_legitimate_words_alone(line):
    assert not hits(line), hits(line)


def _layout_paths() -> list[str]:
    """The paths of README's layout table: the first of a row is written from the root, the
    others of the same row are relative to its folder (``jaxgfx/raster/``, ``soft.py``)."""
    text = (ROOT / "README.md").read_text()
    table = text[text.index("## Layout"):]
    table = table[: table.index("\n\n", table.index("|---|"))]
    paths = []
    for row in table.splitlines()[2:]:
        cell = row.strip("|").split("|")[0]
        names = re.findall(r"`([^`]+)`", cell)
        base = ""
        for name in names:
            if "/" in name.rstrip("/"):
                base = name.rstrip("/").rsplit("/", 1)[0] + "/"
                paths.append(name)
            else:
                paths.append(name if not base or name.endswith("/") and (ROOT / name).is_dir() else base + name)
    return paths


def test_readme_layout_table_is_true():
    paths = _layout_paths()
    assert "jaxgfx/raster/" in paths and "jaxgfx/soft.py" in paths
    for p in paths:
        target = ROOT / p
        if p.endswith("/"):
            assert target.is_dir(), f"README layout: {p} is not a folder"
            if p.startswith("jaxgfx/"):  # a package (a namespace package has no __init__.py)
                assert list(target.glob("*.py")), f"README layout: {p} is not a package"
        else:
            assert target.is_file(), f"README layout: {p} is not a file" + (
                f" ({p[:-3]}/ is a package)" if (ROOT / p[:-3]).is_dir() else "")
    # Every module and package of jaxgfx/ is in the table.
    listed = {p.rstrip("/") for p in paths}
    for entry in sorted((ROOT / "jaxgfx").iterdir()):
        rel = f"jaxgfx/{entry.name}"
        if entry.name.startswith("__") or entry.suffix not in (".py", "") or entry.name == "py.typed":
            continue
        if entry.is_dir() and not list(entry.glob("*.py")):
            continue
        assert rel in listed, f"README layout: {rel} is not listed"


# A timing in a comment or docstring goes stale the day the code or the machine changes, and
# no command regenerates it: figures live in the docs tables (say why, and point there).
TIMING = re.compile(r"\b\d+(\.\d+)? ?(ms|us|µs|CPU seconds)\b|\b\d+(\.\d+)?x (faster|slower)\b"
                    r"|\b\d+(\.\d+)? s (of compile|faster|slower|less|more)\b|\b\d+(\.\d+)? ?% (faster|slower)\b")


def comments_and_docstrings(source: str) -> list[tuple[int, str]]:
    """``(line, text)`` of every comment and every docstring (module, class, function) of a
    Python source."""
    import ast
    import io
    import tokenize

    out = [(t.start[0], t.string) for t in tokenize.generate_tokens(io.StringIO(source).readline)
           if t.type == tokenize.COMMENT]
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant) \
                    and isinstance(body[0].value.value, str):
                out += [(body[0].lineno + k, line) for k, line in enumerate(body[0].value.value.splitlines())]
    return out


def test_no_timings_in_code_comments_or_docstrings():
    found = []
    for f in tracked_files():
        if f.suffix != ".py":
            continue
        for i, text in comments_and_docstrings(f.read_text(encoding="utf-8")):
            if TIMING.search(text):
                found.append(f"{f.relative_to(ROOT)}:{i}: {text.strip()[:160]}")
    assert not found, f"{len(found)} comments or docstrings quote timings:\n" + "\n".join(found)


@pytest.mark.parametrize(("source", "flagged"), [
    ("x = 1  # about 1 ms of a 10k-triangle frame\n", True),
    ('def f():\n    """Faster at run time (32 vs 40 us per 8192 lanes)."""\n', True),
    ("# 33 CPU seconds down to 20\n", True),
    ("# 8192 ran 15 % faster than 32768\n", True),
    ("# ran 1.5x faster than 8192\n", True),
    ("# add 10-20 s of compile time here\n", True),
    ('print(f"{t * 1e3:.1f} ms")  # the frame time, printed\n', False),
    ('"""Times the frame in ms; the tables are in docs/benchmarks.md."""\n', False),
    ("# half the CPU time, and no slower\n", False),
])
def test_timing_pattern(source, flagged):
    assert any(TIMING.search(t) for _, t in comments_and_docstrings(source)) == flagged, source
