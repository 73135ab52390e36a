"""Exported render programs kept beside the compilation cache, so a second process skips tracing.

JAX's persistent cache (:mod:`jaxgfx._cache`) skips XLA's compile, but a process still traces the
Python renderer and lowers it to StableHLO before it can look the program up: a few tenths of a
second per program, which is most of what a second process waits for once XLA's part is cached.
Here the render program of a concrete scene is kept as a serialized :mod:`jax.export` program,
a function of the scene's flat array leaves and the key's data, filed under a digest of
everything that decides its trace:

- the scene's tree structure with every static field (method, size, spp, which terms and lights
  exist, equinox static fields, non-array leaves) in a canonical text;
- each array leaf's shape, dtype and weak type, and the key's kind (typed key and its
  implementation, or a raw ``uint32`` key);
- JAX's configuration (x64, PRNG, matmul precision, ...), the backend and device kind, the versions
  of jax, jaxlib, equinox, numpy and jaxtyping, ``EQX_ON_ERROR``, and a hash of jaxgfx's own source
  files, so that editing the package invalidates every entry.

A scene whose static data has no canonical text (an object this module does not know how to
write down) is rendered as before, by tracing. The first process exports the program, writes it,
reads its own bytes back and calls that, so both processes hand XLA the same module and the second
finds the compiled code in the persistent cache. Files go to ``exported/`` inside the version
folder of the compilation cache (written to a temporary file and renamed into place, bounded at
:data:`MAX_BYTES`, least recently used first); a file that cannot be read, names another digest,
or does not match the arguments is ignored and replaced. Only ``render`` called outside any JAX
transformation with concrete arrays takes this path; under ``grad``, ``vmap`` or a user's ``jit``
the leaves are tracers and ``render`` traces as before.
"""

from __future__ import annotations

import enum
import hashlib
import os
import threading
from pathlib import Path

__all__ = ["MAX_BYTES", "FOLDER", "Program", "forget", "prepare", "source_digest"]

FOLDER = "exported"
SUFFIX = ".jaxexport"
MAGIC = b"jaxgfx-exported-render 1\n"
MAX_BYTES = 64 * 1024 * 1024
# The environment variables that change what equinox or jaxgfx trace.
_TRACE_ENV = ("EQX_ON_ERROR",)

_lock = threading.Lock()
_memo: dict = {}  # digest -> jitted call of the exported program (one per process)
_failed: set = set()  # digests whose export failed in this process: traced from then on
_source: str | None = None
_environment: str | None = None


class _NoCanon(Exception):
    """Static data without a canonical text: the scene is traced as usual."""


def source_digest() -> str:
    """SHA-256 of jaxgfx's Python sources (paths and contents), computed once per process."""
    global _source
    if _source is None:
        # os.walk and plain strings: sorting pathlib paths costs several times the hashing.
        root = os.path.dirname(os.path.abspath(__file__))
        names = []
        for folder, dirs, files in os.walk(root):
            dirs[:] = [d for d in dirs if d != "__pycache__"]
            rel = os.path.relpath(folder, root).replace(os.sep, "/")
            names += [f if rel == "." else f"{rel}/{f}" for f in files if f.endswith(".py")]
        h = hashlib.sha256()
        for name in sorted(names):
            h.update(name.encode() + b"\0")
            with open(os.path.join(root, *name.split("/")), "rb") as f:
                h.update(f.read() + b"\0")
        _source = h.hexdigest()
    return _source


def _environment_text() -> str:
    """Versions, backend, JAX's configuration and trace-relevant environment, once per process."""
    global _environment
    if _environment is None:
        import equinox
        import jax
        import jaxlib
        import jaxtyping
        import numpy

        from . import __version__

        dev = jax.devices()[0]
        parts = [f"jaxgfx={__version__}", f"jax={jax.__version__}", f"jaxlib={jaxlib.__version__}",
                 f"equinox={equinox.__version__}", f"numpy={numpy.__version__}",
                 f"jaxtyping={getattr(jaxtyping, '__version__', '?')}",
                 f"backend={jax.default_backend()}", f"device={dev.platform}:{dev.device_kind}",
                 f"devices={jax.device_count()}", f"source={source_digest()}"]
        parts += [f"env {k}={os.environ.get(k, '')}" for k in _TRACE_ENV]
        # The cache's own settings (its folder, thresholds) do not change a trace; every other
        # option may, and jaxgfx cannot tell which, so all of them are part of the key.
        parts += [f"config {k}={v!r}" for k, v in sorted(jax.config.values.items()) if "cache" not in k]
        _environment = "\n".join(parts)
    return _environment


def _canon(x) -> str:
    """A canonical text of a static value (aux data of a tree node, a non-array leaf)."""
    if x is None or isinstance(x, (bool, int, str, bytes)):
        return f"{type(x).__name__}:{x!r}"
    if isinstance(x, float):
        return f"float:{x!r}"
    if isinstance(x, enum.Enum):
        return f"enum:{_qual(type(x))}.{x.name}"
    if isinstance(x, type):
        return f"type:{_qual(x)}"
    if isinstance(x, (tuple, list)):
        return f"{type(x).__name__}({','.join(_canon(v) for v in x)})"
    if isinstance(x, (frozenset, set)):
        # Sorted: a set's iteration order follows string hashing, which differs between processes.
        return f"{type(x).__name__}({','.join(sorted(_canon(v) for v in x))})"
    if isinstance(x, dict):
        return "dict(" + ",".join(f"{_canon(k)}:{_canon(v)}" for k, v in x.items()) + ")"
    if type(x).__module__.startswith("equinox") and type(x).__qualname__ == "_Missing":
        return "eqx:Missing"  # equinox's sentinel in a module's aux data
    if hasattr(x, "dtype") and hasattr(x, "shape") and x.shape == () and not hasattr(x, "aval"):
        return f"scalar:{x.dtype}:{x.item()!r}"  # a numpy scalar
    raise _NoCanon(type(x).__qualname__)


def _qual(t: type) -> str:
    return f"{t.__module__}.{t.__qualname__}"


def _canon_tree(treedef) -> str:
    nd = treedef.node_data()
    if nd is None:
        return "*"
    typ, aux = nd
    kids = ",".join(_canon_tree(c) for c in treedef.children())
    return f"{_qual(typ)}[{_canon(aux)}]({kids})"


class Program:
    """The exported render program of one scene shape, ready to call on ``args``."""

    def __init__(self, digest: str, call, args: tuple, how: str):
        self.digest = digest
        self.call = call  # a _Call: jax.jit of the exported program's call
        self.args = args  # (key data, *array leaves)
        self.how = how  # "read" (from the file), "exported" (written now) or "memo" (this process)


# Lowering the call of an exported program initialises JAX's LAPACK kernels on the CPU
# (``jax._src.export._export._ensure_backends_initialized``), which imports SciPy's linear algebra
# to find them: about a quarter of a CPU second, the largest fixed cost of a second process, and
# needed only by a program that calls LAPACK. A render program that names no LAPACK kernel is
# lowered with that step skipped; every other exported program (the user's, or one that does
# call LAPACK) is lowered as JAX does it.
_LAPACK = b"lapack_"  # the prefix of every CPU LAPACK kernel's custom-call target
_skip = threading.local()
_patched = False


def _skip_lapack_init() -> None:
    """Wrap JAX's backend initialisation of exported calls once, so that :class:`_Call` can skip it."""
    global _patched
    if _patched:
        return
    _patched = True
    try:
        from jax._src.export import _export as jax_export

        original = jax_export._ensure_backends_initialized
    except (ImportError, AttributeError):  # another JAX: nothing to skip, its own way runs
        return

    def ensure(platforms):
        if getattr(_skip, "on", False):
            return None
        return original(platforms)

    jax_export._ensure_backends_initialized = ensure


def needs_lapack(exp) -> bool:
    """Whether an exported program may call a CPU LAPACK kernel (its module names one).

    A plain search of the stored module: it also matches a debug location (a Python function
    whose name holds the prefix), which only costs the skipped set-up, never a kernel."""
    return _LAPACK in bytes(exp.mlir_module_serialized)


class _Call:
    """``jax.jit`` of an exported program's call, lowered without LAPACK's set-up when unused."""

    def __init__(self, jitted, needs_lapack: bool):
        self.jitted = jitted
        self.needs_lapack = needs_lapack
        if not needs_lapack:
            _skip_lapack_init()

    def _run(self, fun, args):
        if self.needs_lapack:
            return fun(*args)
        before = getattr(_skip, "on", False)
        _skip.on = True
        try:
            return fun(*args)
        finally:
            _skip.on = before

    def __call__(self, *args):
        return self._run(self.jitted, args)

    def lower(self, *args):
        return self._run(self.jitted.lower, args)


def _split(scene, key):
    """``(digest, arrays, rebuild, key_data, wrap)`` or ``None`` when the scene is not exportable."""
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    leaves, treedef = jax.tree.flatten(scene)
    arrays, where, statics = [], [], []
    parts = [_environment_text()]
    try:
        parts.append(_canon_tree(treedef))
        for i, leaf in enumerate(leaves):
            if eqx.is_array(leaf):
                if isinstance(leaf, jax.core.Tracer):
                    return None
                weak = bool(getattr(leaf, "weak_type", False))
                parts.append(f"{i}:array:{tuple(leaf.shape)}:{jnp.dtype(leaf.dtype)}:{weak}")
                arrays.append(leaf)
                where.append(i)
            else:
                parts.append(f"{i}:{_canon(leaf)}")
                statics.append((i, leaf))
    except _NoCanon:
        return None
    if isinstance(key, jax.core.Tracer):
        return None
    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        impl = jax.random.key_impl(key)
        key_data = jax.random.key_data(key)
        parts.append(f"key:typed:{impl}:{tuple(key.shape)}")

        def wrap(kd):
            return jax.random.wrap_key_data(kd, impl=impl)
    else:
        key_data = jnp.asarray(key)
        parts.append(f"key:raw:{tuple(key_data.shape)}:{key_data.dtype}")

        def wrap(kd):
            return kd
    parts.append(f"key data:{tuple(key_data.shape)}:{key_data.dtype}")
    n = len(leaves)

    def rebuild(arrs):
        full = [None] * n
        for i, a in zip(where, arrs, strict=True):
            full[i] = a
        for i, s in statics:
            full[i] = s
        return jax.tree.unflatten(treedef, full)

    digest = hashlib.sha256("\n".join(parts).encode()).hexdigest()
    return digest, tuple(arrays), rebuild, key_data, wrap


def _read(path: Path, digest: str):
    """The exported program in ``path``, or ``None`` (missing, foreign, truncated or corrupted)."""
    from jax import export

    try:
        blob = path.read_bytes()
    except OSError:
        return None
    head = MAGIC + digest.encode() + b"\n"
    if not blob.startswith(head):
        return None
    try:
        exp = export.deserialize(bytearray(blob[len(head):]))
    except Exception:  # noqa: BLE001 - any unreadable file is a miss, never an error
        return None
    try:
        os.utime(path)  # its age is its last use: the bound removes the oldest first
    except OSError:
        pass
    return exp


def _write(folder: Path, path: Path, digest: str, payload: bytes) -> None:
    """Atomically write the program (temporary file, then rename), then keep the folder bounded."""
    tmp = folder / f".{digest}.{os.getpid()}.{threading.get_ident()}.tmp"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        tmp.write_bytes(MAGIC + digest.encode() + b"\n" + payload)
        os.replace(tmp, path)
    except OSError:
        tmp.unlink(missing_ok=True)
        return
    _bound(folder, MAX_BYTES)


def _bound(folder: Path, max_bytes: int) -> None:
    files = []
    for p in folder.glob(f"*{SUFFIX}"):
        try:
            st = p.stat()
        except FileNotFoundError:
            continue
        files.append((st.st_mtime, st.st_size, p))
    total = sum(f[1] for f in files)
    for _mtime, size, p in sorted(files):
        if total <= max_bytes:
            break
        p.unlink(missing_ok=True)
        total -= size


def _matches(exp, args) -> bool:
    import jax.numpy as jnp

    if len(exp.in_avals) != len(args):
        return False
    return all(tuple(a.shape) == tuple(x.shape) and a.dtype == jnp.dtype(x.dtype)
               for a, x in zip(exp.in_avals, args, strict=True))


def prepare(scene, key, folder: Path | None, render_one):
    """The :class:`Program` that renders ``scene`` with ``key``, or ``None`` to trace as usual.

    ``render_one(scene, key)`` is the method's un-jitted renderer; ``folder`` is the compilation
    cache's version folder (``None``: the cache is off, and so is this path). ``None`` is also
    returned under a JAX transformation, for a scene without a canonical key, and when exporting
    fails (a program JAX cannot serialize, or a renderer's error, which the ordinary trace then
    raises).
    """
    import jax

    if folder is None or jax.config.jax_disable_jit:
        return None
    split = _split(scene, key)
    if split is None:
        return None
    digest, arrays, rebuild, key_data, wrap = split
    args = (key_data, *arrays)
    with _lock:
        call = _memo.get(digest)
        if call is not None:
            return Program(digest, call, args, "memo")
        if digest in _failed:
            return None
        sub = Path(folder) / FOLDER
        path = sub / f"{digest}{SUFFIX}"
        exp = _read(path, digest)
        how = "read"
        if exp is None or not _matches(exp, args):
            exp = _export(render_one, rebuild, wrap, args)
            if exp is None:
                _failed.add(digest)
                return None
            payload = exp.serialize()
            _write(sub, path, digest, payload)
            # Call the program as read back, so this process and the next give XLA one module.
            from jax import export

            exp = export.deserialize(bytearray(payload))
            how = "exported"
        from . import _xla

        call = _Call(jax.jit(exp.call, compiler_options=_xla.compiler_options(scene)),
                     needs_lapack(exp))
        _memo[digest] = call
        return Program(digest, call, args, how)


def _export(render_one, rebuild, wrap, args):
    import jax
    from jax import export

    def render_flat(key_data, *arrays):
        return render_one(rebuild(arrays), wrap(key_data))

    try:
        return export.export(jax.jit(render_flat))(*args)
    except Exception:  # noqa: BLE001 - e.g. a host callback JAX cannot serialize: trace instead
        return None


def forget(digest: str) -> None:
    """Drop a program from this process's memo and mark it for tracing (it failed to run)."""
    with _lock:
        _memo.pop(digest, None)
        _failed.add(digest)
