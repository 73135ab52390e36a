"""The installed wheel works away from the checkout.

The wheel is built from a copy of the package's sources (so that nothing left in the checkout,
such as a stale ``build/`` folder, ends up in it), installed into a virtual environment that
reuses the installed dependencies (``--system-site-packages``; nothing is downloaded), and
``jaxgfx report --tiny --only stability`` runs from an empty folder: the stability suite must
come with the package and its section must list measured checks.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _can_build_wheels() -> bool:
    # setuptools builds wheels itself from 70.1; before that, with the ``wheel`` package.
    import setuptools

    major, minor = (int(x) for x in re.match(r"(\d+)\.(\d+)", setuptools.__version__).groups())
    if (major, minor) >= (70, 1):
        return True
    try:
        import wheel  # noqa: F401
    except ImportError:
        return False
    return True


def _run(cmd: list[str], *, cwd: Path, env: dict[str, str], timeout: float) -> subprocess.CompletedProcess:
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f"{' '.join(cmd)} exited {proc.returncode}:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return proc


@pytest.fixture(scope="module")
def venv(tmp_path_factory):
    """A virtual environment with the freshly built wheel installed: (its python, a clean env)."""
    if not _can_build_wheels():
        pytest.skip("building a wheel offline needs setuptools >= 70.1 or the wheel package "
                    "(pip install wheel), as pyproject.toml's build-system says")
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, src / name)
    shutil.copytree(ROOT / "jaxgfx", src / "jaxgfx", ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    # The subprocesses must see the venv's jaxgfx, not the checkout: no PYTHONPATH, no user site.
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    env.update(JAX_PLATFORMS="cpu", PYTHONNOUSERSITE="1", PIP_NO_INDEX="1", PIP_DISABLE_PIP_VERSION_CHECK="1")
    # The installed package runs as a user runs it: without the compiler option that
    # tests/conftest.py adds for the suite's own processes (XLA's default CPU emitters here).
    added = env.pop("JAXGFX_TEST_ADDED_XLA_FLAGS", "")
    if added:
        env["XLA_FLAGS"] = " ".join(x for x in env.get("XLA_FLAGS", "").split() if x != added)
    dist = tmp / "dist"
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index",
          "-w", str(dist), str(src)], cwd=tmp, env=env, timeout=300)
    (wheel,) = dist.glob("jaxgfx-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    venv = tmp / "venv"
    _run([sys.executable, "-m", "venv", "--system-site-packages", "--without-pip", str(venv)],
         cwd=tmp, env=env, timeout=120)
    py = venv / ("Scripts" if os.name == "nt" else "bin") / "python"
    # The outer pip, importable from the venv through the system site-packages, installs into
    # the venv; --ignore-installed leaves any jaxgfx outside the venv (an editable checkout) alone.
    _run([str(py), "-m", "pip", "install", "--no-deps", "--no-index", "--ignore-installed", str(wheel)],
         cwd=tmp, env=env, timeout=300)
    return py, env, names


def test_the_wheel_ships_the_suite_and_not_the_maintainer_tools(venv):
    _, _, names = venv
    assert "jaxgfx/stability/__main__.py" in names and "jaxgfx/report/_stability.py" in names
    assert any(n.startswith("jaxgfx/scenes/") and n.endswith(".toml") for n in names)
    assert not [n for n in names if "docs_figures" in n or n.startswith(("tools/", "tests/"))]


def test_report_stability_runs_from_an_empty_folder(venv, tmp_path):
    py, env, _ = venv
    empty = tmp_path / "empty"
    empty.mkdir()
    where = _run([str(py), "-c", "import jaxgfx; print(jaxgfx.__file__)"], cwd=empty, env=env, timeout=120)
    assert Path(where.stdout.strip()).resolve().is_relative_to(py.parent.parent.resolve()), where.stdout
    script = py.parent / ("jaxgfx.exe" if os.name == "nt" else "jaxgfx")
    _run([str(script), "report", "--tiny", "--only", "stability", "--no-progress", "-o", "report.md"],
         cwd=empty, env=env, timeout=600)
    md = (empty / "report.md").read_text()
    start = md.index('<a id="stability"></a>')
    section = md[start:]
    assert "## Stability on stiff and extreme cases" in section
    assert "did not run" not in section
    rows = [line for line in section.splitlines() if line.startswith("| ") and not line.startswith("| case ")]
    assert rows, section[:2000]
    # Every row is a measured check of a case that passed (the --tiny subset holds no known defect).
    assert all(line.rstrip().endswith("| PASSED |") for line in rows), "\n".join(rows)
