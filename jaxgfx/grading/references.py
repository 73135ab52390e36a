"""Reference folders: the test-case spec, the expected outputs, and a manifest of hashes.

A reference folder (the public one ships in ``jaxgfx/grading/references/public``; instructors keep
hidden ones elsewhere) holds::

    cases.json      every test: module, function, points, mode, inputs, expected outputs, check
    arrays/...      the arrays those refer to, one ``.npy`` each (np.save is byte-deterministic)
    manifest.json   seed, library versions, and the sha256 of every file

``build_references`` runs the suite builders (:mod:`jaxgfx.grading.suite`) with float64 enabled, so
that the expected outputs come from the library at full precision; the same seed on the same
machine regenerates every file bit for bit (``tests/test_grading.py`` checks the hashes).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import platform
import shutil
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "TestSpec",
    "build_references",
    "load_tests",
    "public_dir",
    "verify_references",
    "ReferenceError",
    "manifest_digest",
    "PUBLIC_DIGEST",
]

from ._public_digest import PUBLIC_DIGEST  # noqa: E402 - the public set's digest, kept outside its folder

FORMAT = 1


class ReferenceError(ValueError):
    """A reference folder that is missing, incomplete or does not match its manifest."""


def public_dir() -> Path:
    """The public reference folder shipped inside the package."""
    return Path(__file__).resolve().parent / "references" / "public"


@dataclasses.dataclass
class TestSpec:
    """One test as the grader runs it (loaded from a reference folder)."""

    id: str
    module: str
    name: str
    function: str
    points: float
    mode: str
    calls: list[dict]
    expected: list | None
    check: dict
    in_axes: list | None = None
    keys: dict | None = None
    grad: dict | None = None
    forbid: tuple[str, ...] = ()
    description: str = ""
    tags: tuple[str, ...] = ()
    visibility: str = "visible"
    set: str = "public"

    @property
    def docs(self) -> str:
        """Where a student reads up on this test: the exercise's docstring and the guide's section."""
        section = ("other-kinds-of-tests" if self.mode != "call" or self.check.get("kind") in ("choice", "ztest")
                   else "reading-the-report")
        return (f"exercises/{self.module}.py ({self.function}) and "
                f"docs/student-guide.md#{section}")


# ------------------------------------------------------------------ encoding


class _Writer:
    def __init__(self, root: Path):
        self.root = root
        self.files: dict[str, str] = {}

    def array(self, a: np.ndarray, rel: str) -> dict:
        path = self.root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        a = np.array(a, order="C", copy=True)  # (np.ascontiguousarray would make 0-d arrays 1-d)
        if a.dtype == object:
            raise TypeError(f"object array at {rel}")
        with open(path, "wb") as fh:
            np.save(fh, a, allow_pickle=False)
        self.files[rel] = _sha256(path)
        return {"nd": rel}

    def value(self, x: Any, rel: str) -> Any:
        if isinstance(x, (np.ndarray, np.generic)):
            return self.array(np.asarray(x), rel + ".npy")
        if x is None or isinstance(x, (bool, str)):
            return x
        if isinstance(x, int):
            return int(x)
        if isinstance(x, float):
            return x if math.isfinite(x) else {"float": repr(x)}
        if isinstance(x, tuple):
            return {"tuple": [self.value(v, f"{rel}_{i}") for i, v in enumerate(x)]}
        if isinstance(x, list):
            return [self.value(v, f"{rel}_{i}") for i, v in enumerate(x)]
        if isinstance(x, dict):
            return {"dict": {k: self.value(v, f"{rel}_{k}") for k, v in x.items()}}
        if isinstance(x, (set, frozenset)):
            return {"set": sorted(x)}
        if hasattr(x, "__array__") or isinstance(x, np.generic):
            return self.array(np.asarray(x), rel + ".npy")
        raise TypeError(f"cannot store {type(x).__name__} at {rel}")


def _decode(x: Any, root: Path) -> Any:
    if isinstance(x, list):
        return [_decode(v, root) for v in x]
    if isinstance(x, dict):
        if "nd" in x:
            return np.load(root / x["nd"], allow_pickle=False)
        if "float" in x:
            return float(x["float"])
        if "tuple" in x:
            return tuple(_decode(v, root) for v in x["tuple"])
        if "dict" in x:
            return {k: _decode(v, root) for k, v in x["dict"].items()}
        if "set" in x:
            return frozenset(x["set"])
        raise ReferenceError(f"malformed value in cases.json: {sorted(x)}")
    return x


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _versions() -> dict:
    import jax
    import jaxlib

    from .. import __version__

    return {"python": platform.python_version(), "numpy": np.__version__, "jax": jax.__version__,
            "jaxlib": jaxlib.__version__, "jaxgfx": __version__, "machine": platform.machine()}


# ------------------------------------------------------------------ build


def build_references(
    out_dir: str | Path, *, seed: int = 0, set_name: str = "public", modules: list[str] | None = None,
) -> dict:
    """Generate a reference folder with the library as the reference implementation.

    Args:
      out_dir: folder to (re)write; its ``cases.json``, ``arrays/`` and ``manifest.json`` are replaced.
      seed: drives every random input and PRNG key (hidden sets: use another seed than the public 0).
      set_name: ``"public"`` or ``"hidden"`` (test ids of a hidden set start with ``hidden/``).
      modules: only these exercise modules (default: all).

    Returns the manifest (also written to ``manifest.json``).
    """
    import jax

    from . import suite

    if set_name not in ("public", "hidden"):
        raise ValueError(f"set_name must be 'public' or 'hidden', got {set_name!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be a non-negative int, got {seed!r}")
    names = list(suite.MODULES) if modules is None else list(modules)
    unknown = [m for m in names if m not in suite.MODULES]
    if unknown:
        raise ValueError(f"unknown exercise modules {unknown}; known: {list(suite.MODULES)}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if (out / "arrays").exists():
        shutil.rmtree(out / "arrays")
    writer = _Writer(out)
    tests = []
    with jax.enable_x64(True):
        for m_index, module in enumerate(suite.MODULES):
            if module not in names:
                continue
            rng = np.random.default_rng([seed, m_index])
            cases = suite.MODULES[module](rng, hidden=set_name == "hidden", seed=seed)
            seen = set()
            for case in cases:
                if case.name in seen:
                    raise RuntimeError(f"duplicate test name {module}/{case.name}")
                seen.add(case.name)
                base = f"arrays/{module}/{case.name}"
                calls = []
                for i, c in enumerate(case.calls):
                    enc = {"args": writer.value(list(c["args"]), f"{base}/in{i}"),
                           "kwargs": {k: writer.value(v, f"{base}/in{i}_{k}") for k, v in c["kwargs"].items()}}
                    if "cotangent" in c:
                        enc["cotangent"] = writer.value(np.asarray(c["cotangent"]), f"{base}/cot{i}")
                    calls.append(enc)
                if case.expected is None and case.mode in _SELF_MODES:
                    case = _with_expected(case, cases)
                expected = None if case.expected is None else [
                    writer.value(e, f"{base}/exp{i}") for i, e in enumerate(case.expected)]
                tid = f"{module}/{case.name}" if set_name == "public" else f"hidden/{module}/{case.name}"
                tests.append({
                    "id": tid, "module": module, "name": case.name, "function": case.function,
                    "points": float(case.points), "mode": case.mode, "calls": calls, "expected": expected,
                    "check": case.check, "in_axes": case.in_axes, "keys": case.keys, "grad": case.grad,
                    "forbid": list(case.forbid), "description": case.description, "tags": list(case.tags),
                    "visibility": "visible" if set_name == "public" else "after_published", "set": set_name,
                    "reference": case.reference or suite.reference_of(module),
                })
    cases_path = out / "cases.json"
    cases_path.write_text(json.dumps({"format": FORMAT, "set": set_name, "seed": seed, "tests": tests},
                                     indent=1, sort_keys=True) + "\n")
    files = dict(sorted(writer.files.items()))
    files["cases.json"] = _sha256(cases_path)
    digest = hashlib.sha256("".join(f"{k}:{v}\n" for k, v in sorted(files.items())).encode()).hexdigest()
    manifest = {
        "format": FORMAT, "set": set_name, "seed": seed, "modules": [m for m in suite.MODULES if m in names],
        "generated_by": f"jaxgfx grade --build-references{' --hidden DIR' if set_name == 'hidden' else ''} --seed {seed}",
        "versions": _versions(), "tests": len(tests),
        "points": round(sum(t["points"] for t in tests), 6),
        "inputs": {t["id"]: {"function": t["function"], "mode": t["mode"], "calls": len(t["calls"]),
                             "keys": t["keys"]} for t in tests},
        "files": files, "digest": digest,
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    manifest["manifest_sha256"] = manifest_digest(out)
    if set_name == "public" and out.resolve() == public_dir():
        (Path(__file__).resolve().parent / "_public_digest.py").write_text(
            '"""The sha256 of the public references\' manifest.json, kept outside their folder, so that\n'
            'an edited array together with an edited manifest is refused. Written by\n'
            '``jaxgfx grade --build-references``."""\n\n'
            f'PUBLIC_DIGEST = "{manifest["manifest_sha256"]}"\n')
    return manifest


def manifest_digest(ref_dir: str | Path) -> str:
    """The sha256 of a reference folder's manifest.json (which lists the sha256 of every file)."""
    return _sha256(Path(ref_dir) / "manifest.json")


# Test modes whose expected values the builders leave to a sibling test of the same function.
_SELF_MODES = ("jit", "vmap", "pure", "check_grads")


def _same_call(a: dict, b: dict) -> bool:
    def same(x, y) -> bool:
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            return (isinstance(x, np.ndarray) and isinstance(y, np.ndarray) and x.shape == y.shape
                    and x.dtype == y.dtype and np.array_equal(x, y))
        if isinstance(x, (list, tuple)) and isinstance(y, (list, tuple)):
            return len(x) == len(y) and all(same(u, v) for u, v in zip(x, y, strict=True))
        if isinstance(x, dict) and isinstance(y, dict):
            return set(x) == set(y) and all(same(x[k], y[k]) for k in x)
        return type(x) is type(y) and x == y

    return same(a["args"], b["args"]) and same(a["kwargs"], b["kwargs"])


def _with_expected(case, cases):
    """The expected outputs of a jit / vmap / purity / check_grads test, taken from a test of the
    same function whose calls include the same inputs (for vmap: each item of the batch), with
    that test's tolerance. So these tests judge values on their inputs, not only self-agreement."""
    def stack(items):
        if isinstance(items[0], tuple):
            return tuple(stack([it[k] for it in items]) for k in range(len(items[0])))
        return np.stack([np.asarray(it) for it in items])

    for other in cases:
        if other.function != case.function or other.mode != "call" or other.expected is None:
            continue
        if other.check.get("kind") != "allclose":
            continue

        def lookup(c, other=other):
            for oc, oe in zip(other.calls, other.expected, strict=True):
                if _same_call(c, oc):
                    return oe
            raise KeyError

        try:
            if case.mode == "vmap":
                exp = []
                for c in case.calls:
                    n = next(a.shape[0] for a, ax in zip(c["args"], case.in_axes, strict=True) if ax is not None)
                    items = [{"args": [a[b] if ax is not None else a for a, ax in zip(c["args"], case.in_axes,
                                                                                    strict=True)],
                              "kwargs": c["kwargs"]} for b in range(n)]
                    exp.append(stack([lookup(it) for it in items]))
            else:
                exp = [lookup(c) for c in case.calls]
        except KeyError:
            continue
        check = {k: v for k, v in other.check.items() if k not in ("partial", "image", "labels")}
        if case.mode == "pure":
            check["kind"] = "pure"
        elif case.mode == "check_grads":
            check["kind"] = "check_grads"
        else:
            check["kind"] = "allclose"
        return dataclasses.replace(case, expected=exp, check=check)
    raise RuntimeError(f"{case.name}: no test of {case.function} with the same inputs to take expected values from")


# ------------------------------------------------------------------ load


def verify_references(ref_dir: str | Path) -> list[str]:
    """Files whose sha256 differs from the manifest (empty when the folder is intact)."""
    root = Path(ref_dir)
    try:
        manifest = json.loads((root / "manifest.json").read_text())
    except (OSError, ValueError) as e:
        raise ReferenceError(f"{root}: no readable manifest.json ({e}); build it with "
                             "jaxgfx grade --build-references") from None
    bad = []
    for rel, digest in manifest["files"].items():
        p = root / rel
        if not p.exists() or _sha256(p) != digest:
            bad.append(rel)
    return bad


def load_tests(ref_dir: str | Path, *, check: bool = True, digest: str | None = None) -> list[TestSpec]:
    """The tests of a reference folder, with inputs and expected outputs loaded.

    ``digest``: the sha256 of its manifest.json, kept somewhere else (see :func:`manifest_digest`);
    a folder whose manifest does not match it is refused, however consistent the folder is.
    """
    root = Path(ref_dir)
    if not (root / "cases.json").exists():
        raise ReferenceError(f"{root} has no cases.json; build one with jaxgfx grade --build-references "
                             "[--hidden DIR --seed S]")
    if digest is not None and (not (root / "manifest.json").exists() or manifest_digest(root) != digest):
        raise ReferenceError(f"{root}: manifest.json does not match the digest kept outside the folder "
                             f"({digest[:12]}...): the references were edited; rebuild them")
    if check:
        bad = verify_references(root)
        if bad:
            raise ReferenceError(f"{root}: {len(bad)} files do not match manifest.json (e.g. {bad[0]}); "
                                 "rebuild with jaxgfx grade --build-references")
    data = json.loads((root / "cases.json").read_text())
    if data.get("format") != FORMAT:
        raise ReferenceError(f"{root}: cases.json format {data.get('format')} is not {FORMAT}")
    out = []
    for t in data["tests"]:
        calls = []
        for c in t["calls"]:
            dc = {"args": _decode(c["args"], root), "kwargs": {k: _decode(v, root) for k, v in c["kwargs"].items()}}
            if "cotangent" in c:
                dc["cotangent"] = _decode(c["cotangent"], root)
            calls.append(dc)
        out.append(TestSpec(
            id=t["id"], module=t["module"], name=t["name"], function=t["function"], points=float(t["points"]),
            mode=t["mode"], calls=calls, expected=None if t["expected"] is None else _decode(t["expected"], root),
            check=t["check"], in_axes=t.get("in_axes"), keys=t.get("keys"), grad=t.get("grad"),
            forbid=tuple(t.get("forbid", ())), description=t.get("description", ""),
            tags=tuple(t.get("tags", ())), visibility=t.get("visibility", "visible"), set=t.get("set", "public"),
        ))
    return out
