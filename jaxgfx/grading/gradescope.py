"""The Gradescope autograder bundle: ``jaxgfx grade --gradescope-bundle autograder.zip``.

Gradescope unpacks the zip into ``/autograder/source``, runs ``setup.sh`` once to build the
image, then, once per submission in a fresh container, runs ``run_autograder``, which must write
``/autograder/results/results.json``. The bundle holds:

    setup.sh           installs the pinned Python dependencies (not jaxgfx itself: see below)
    run_autograder     copies the submission's NN_topic.py files into a work folder and grades it
    requirements.txt   versions of this machine's jax, numpy, ... (the references were built with them)
    jaxgfx_src/        this jaxgfx (package + public references), imported through PYTHONPATH
    hidden/            the hidden test set (if given)
    grade_args         extra arguments (timeout, memory, --drop-user nobody, the hidden set's digest)

jaxgfx is deliberately not installed into site-packages, where the workers' user could read it:
``run_autograder`` makes the whole source folder (package, references, hidden set) root-only,
and the workers, running as ``nobody`` from a runtime without the library, cannot open it. The
hidden set's manifest digest sits in ``grade_args``, outside the hidden folder.

``run_autograder`` reads ``AUTOGRADER_ROOT``, ``JAXGFX_SUBMISSION``, ``JAXGFX_RESULTS`` and
``JAXGFX_PYTHON`` so that it can be tried locally (``tests/test_grading.py`` does).
"""

from __future__ import annotations

import os
import shutil
import stat
import tempfile
import zipfile
from pathlib import Path

__all__ = ["build_bundle", "RUN_AUTOGRADER", "SETUP_SH"]

SETUP_SH = """#!/usr/bin/env bash
# Gradescope image setup: Python, the pinned dependencies, then the bundled jaxgfx.
set -euo pipefail
cd "$(dirname "$0")"
if ! command -v python3 >/dev/null; then
  apt-get update && apt-get install -y python3 python3-pip
fi
python3 -m pip install --upgrade pip
python3 -m pip install -r requirements.txt
PYTHONPATH=./jaxgfx_src python3 -c "import jaxgfx.grading; print('jaxgfx grading ready')"
"""

RUN_AUTOGRADER = r"""#!/usr/bin/env bash
# Grade one submission (Gradescope runs this once per submission, in its own container).
set -u
ROOT="${AUTOGRADER_ROOT:-/autograder}"
SRC="${JAXGFX_SOURCE:-$ROOT/source}"
SUB="${JAXGFX_SUBMISSION:-$ROOT/submission}"
RES="${JAXGFX_RESULTS:-$ROOT/results}"
PY="${JAXGFX_PYTHON:-python3}"
mkdir -p "$RES"
WORK="$(mktemp -d)"
chmod 755 "$WORK"
# Only the exercise modules count, wherever they sit in the upload (a zipped folder is fine).
find "$SUB" -type f -name '[0-9][0-9]_*.py' -exec cp {} "$WORK"/ \;
# The workers run as nobody: package, references and hidden set must be root-only.
chmod -R go-rwx "$SRC/jaxgfx_src" 2>/dev/null || true
HIDDEN_ARGS=()
if [ -d "$SRC/hidden" ]; then
  chmod -R go-rwx "$SRC/hidden" 2>/dev/null || true
  HIDDEN_ARGS=(--hidden "$SRC/hidden")
fi
export PYTHONPATH="$SRC/jaxgfx_src${PYTHONPATH:+:$PYTHONPATH}"
read -r -a EXTRA < "$SRC/grade_args"
"$PY" -m jaxgfx.grading.cli "$WORK" --json "$RES/results.json" "${HIDDEN_ARGS[@]}" "${EXTRA[@]}" --no-progress \
  --feedback none
STATUS=$?
if [ ! -s "$RES/results.json" ]; then
  "$PY" -c 'import json, sys; json.dump({"score": 0, "tests": [], "output": "The autograder itself failed (exit status " + sys.argv[2] + "); please tell your instructor."}, open(sys.argv[1], "w"))' "$RES/results.json" "$STATUS"
fi
rm -rf "$WORK"
exit 0
"""

_PINNED = ("jax", "jaxlib", "numpy", "equinox", "jaxtyping", "optimistix", "lineax", "scikit-image", "tqdm",
           "flatbuffers")


def _requirements() -> str:
    from importlib import metadata

    lines = []
    for name in _PINNED:
        try:
            lines.append(f"{name}=={metadata.version(name)}")
        except metadata.PackageNotFoundError:
            lines.append(name)
    return "\n".join(lines) + "\n"


def _copy_package(dest: Path) -> None:
    import jaxgfx

    pkg = Path(jaxgfx.__file__).resolve().parent
    dest.mkdir(parents=True, exist_ok=True)
    shutil.copytree(pkg, dest / "jaxgfx", ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    repo = pkg.parent
    for extra in ("pyproject.toml", "README.md", "LICENSE"):
        if (repo / extra).exists():
            shutil.copy2(repo / extra, dest / extra)
    if not (dest / "pyproject.toml").exists():
        raise FileNotFoundError(f"no pyproject.toml beside {pkg}: build the bundle from a source checkout")
    if not (dest / "README.md").exists():
        (dest / "README.md").write_text("jaxgfx\n")


def build_bundle(
    zip_path: str | Path,
    *,
    hidden_dir: str | Path | None = None,
    timeout: float = 20.0,
    memory_mb: int = 4096,
    drop_user: str = "nobody",
) -> Path:
    """Write the Gradescope autograder zip (see the module docstring); returns its path."""
    from .references import load_tests, public_dir, verify_references

    bad = verify_references(public_dir())
    if bad:
        raise ValueError(f"the public references do not match their manifest ({bad[0]}, ...): rebuild them first")
    digest_arg = ""
    if hidden_dir is not None:
        from .references import manifest_digest

        load_tests(hidden_dir)  # refuses a broken or incomplete hidden set before shipping it
        digest_arg = f" --hidden-digest {manifest_digest(hidden_dir)}"
    out = Path(zip_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        (root / "setup.sh").write_text(SETUP_SH)
        (root / "run_autograder").write_text(RUN_AUTOGRADER)
        for name in ("setup.sh", "run_autograder"):
            os.chmod(root / name, 0o755)
        (root / "requirements.txt").write_text(_requirements())
        (root / "grade_args").write_text(f"--timeout {timeout:g} --memory {int(memory_mb)} --drop-user {drop_user}"
                                         f"{digest_arg}\n")
        _copy_package(root / "jaxgfx_src")
        if hidden_dir is not None:
            shutil.copytree(hidden_dir, root / "hidden")
        with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as zf:
            for p in sorted(root.rglob("*")):
                if p.is_file():
                    info = zipfile.ZipInfo(str(p.relative_to(root)))
                    mode = p.stat().st_mode
                    info.external_attr = (stat.S_IFREG | (0o755 if mode & 0o111 else 0o644)) << 16
                    info.compress_type = zipfile.ZIP_DEFLATED
                    zf.writestr(info, p.read_bytes())
    return out
