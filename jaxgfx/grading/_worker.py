"""The grading worker: runs one submission module's tests in a child process.

The grader forks one worker per exercise module from a *zygote* (multiprocessing's forkserver,
started as a fresh interpreter that has imported jax, numpy and jaxgfx but run no computation;
forking after JAX's backend has started is unsafe, forking before it is fine). The worker:

1. redirects fd 1 and 2 into a pipe drained by a thread, keeping the first ``output_cap`` bytes of
   each test's output (a submission that prints megabytes only costs time);
2. starts the backend, then limits its address space (``RLIMIT_AS``: the backend's own reservation
   plus ``memory_mb``) and disables core dumps;
3. when run as root with ``drop_user`` set (Gradescope), drops to that user, so files the grader
   made root-only (hidden references) cannot be opened;
4. replaces the library functions that the tests forbid (``forbid``) by guards that record a call;
5. imports the submission and runs the tests one by one, each under a ``setitimer`` alarm,
   sending "start" before and "result" after each test.

It receives the tests' inputs only; expected outputs never leave the grader. Replies use
:mod:`jaxgfx.grading._wire` (JSON + ``.npy``), never pickle. A crash, ``os._exit`` or a hang the
alarm cannot interrupt is handled by the grader, which kills the process group and starts a new
worker for the remaining tests.
"""

from __future__ import annotations

import functools
import importlib
import importlib.util
import os
import resource
import signal
import sys
import threading
import time
import traceback
from typing import Any

import numpy as np

from . import _wire

# Imported here so that the zygote has them loaded (the worker only forks from it).
try:  # pragma: no cover - exercised in the zygote
    import jax
    import jax.numpy as jnp
    import jax.test_util  # noqa: F401

    import jaxgfx  # noqa: F401
    import jaxgfx.camera  # noqa: F401
    import jaxgfx.geometry  # noqa: F401
    import jaxgfx.shading  # noqa: F401
    import jaxgfx.transforms  # noqa: F401
except Exception:  # noqa: BLE001 - a broken library module must not stop grading
    pass
for _optional in ("jaxgfx.raster", "jaxgfx.montecarlo", "jaxgfx.shadows"):
    try:
        importlib.import_module(_optional)
    except Exception:  # noqa: BLE001 - not written yet, or broken: its guards are skipped
        pass

__all__ = ["worker_main", "GradeTimeout", "ForbiddenCall"]


class GradeTimeout(BaseException):
    """Raised by the alarm; a BaseException so that ``except Exception`` in a submission
    does not swallow it."""


class ForbiddenCall(BaseException):
    """Raised when a submission calls the library function it is asked to write."""


_ACTIVE_FORBID: set[str] = set()
_VIOLATIONS: set[str] = set()


# ------------------------------------------------------------------ output capture


class _Capture:
    """fd 1 and 2 go into a pipe; a thread keeps the first ``cap`` bytes per test."""

    def __init__(self, cap: int):
        self.cap = cap
        self.marker = b"\x00\x1bjaxgfx-grade-mark\x1b\x00"
        self.lock = threading.Lock()
        self.seen = threading.Event()
        self.buf = bytearray()
        self.total = 0
        r, w = os.pipe()
        sys.stdout.flush()
        sys.stderr.flush()
        os.dup2(w, 1)
        os.dup2(w, 2)
        os.close(w)
        self.r = r
        threading.Thread(target=self._drain, daemon=True).start()

    def _add(self, data: bytes) -> None:
        if not data:
            return
        with self.lock:
            self.total += len(data)
            room = self.cap - len(self.buf)
            if room > 0:
                self.buf += data[:room]

    def _drain(self) -> None:
        keep = len(self.marker) - 1
        carry = b""
        while True:
            try:
                data = os.read(self.r, 1 << 16)
            except OSError:
                return
            if not data:
                return
            data = carry + data
            while True:
                k = data.find(self.marker)
                if k < 0:
                    break
                self._add(data[:k])
                data = data[k + len(self.marker):]
                self.seen.set()
            if len(data) > keep:
                self._add(data[:-keep])
                carry = data[-keep:]
            else:
                carry = data

    def collect(self) -> tuple[str, int]:
        """The output since the last collect: (text, total bytes written)."""
        for stream in (sys.stdout, sys.stderr, sys.__stdout__, sys.__stderr__):
            try:
                stream.flush()
            except Exception:  # noqa: BLE001 - the submission may have replaced or closed it
                pass
        self.seen.clear()
        try:
            os.write(1, self.marker)
            self.seen.wait(2.0)
        except OSError:
            pass
        with self.lock:
            text = bytes(self.buf).decode("utf-8", "replace")
            total = self.total
            self.buf = bytearray()
            self.total = 0
        return text, total


# ------------------------------------------------------------------ integrity guards


def _install_guards(names: list[str]) -> list[str]:
    """Replace each ``module.attr`` (and every jaxgfx re-export of it) by a recording guard."""
    installed = []
    for full in sorted(set(names)):
        modname, attr = full.rsplit(".", 1)
        try:
            mod = importlib.import_module(modname)
            orig = getattr(mod, attr)
        except Exception:  # noqa: BLE001 - library part missing: nothing to guard
            continue

        def guard(*args, __full=full, __orig=orig, **kwargs):
            if __full in _ACTIVE_FORBID:
                _VIOLATIONS.add(__full)
                raise ForbiddenCall(f"{__full} is the library's reference for this exercise")
            return __orig(*args, **kwargs)

        functools.update_wrapper(guard, orig)
        for m in list(sys.modules.values()):
            name = getattr(m, "__name__", "") or ""
            if not name.startswith("jaxgfx") or name.startswith("jaxgfx.grading"):
                continue
            for k, v in list(vars(m).items()):
                if v is orig:
                    setattr(m, k, guard)
        installed.append(full)
    return installed


# ------------------------------------------------------------------ running one test


def _on_alarm(signum, frame):
    raise GradeTimeout()


def _split_static(args: tuple, kwargs: dict):
    """Arrays are traced; Python values (ints, strings, ...) stay static under jit/vmap."""
    idx = [i for i, a in enumerate(args) if isinstance(a, np.ndarray)]
    kw = [k for k, v in kwargs.items() if isinstance(v, np.ndarray)]

    def rebuild(arrs, kw_arrs):
        a = list(args)
        for i, x in zip(idx, arrs, strict=True):
            a[i] = x
        k = dict(kwargs)
        k.update(kw_arrs)
        return a, k

    return idx, kw, rebuild


def _call_jit(f, args, kwargs):
    idx, kw, rebuild = _split_static(args, kwargs)

    def g(arrs, kw_arrs):
        a, k = rebuild(arrs, kw_arrs)
        return f(*a, **k)

    return jax.jit(g)([args[i] for i in idx], {k: kwargs[k] for k in kw})


def _call_vmap(f, args, kwargs, in_axes):
    idx = [i for i, ax in enumerate(in_axes) if ax is not None]

    def g(*batched):
        a = list(args)
        for i, x in zip(idx, batched, strict=True):
            a[i] = x
        return f(*a, **kwargs)

    return jax.vmap(g)(*[args[i] for i in idx])


def _loop_items(f, args, kwargs, in_axes):
    n = next(args[i].shape[0] for i, ax in enumerate(in_axes) if ax is not None)
    outs = []
    for b in range(n):
        a = [x[b] if ax is not None else x for x, ax in zip(args, in_axes, strict=True)]
        outs.append(f(*a, **kwargs))
    return outs


def _to_numpy(tree: Any) -> Any:
    """Materialise JAX arrays (inside the timed region: dispatch is asynchronous)."""
    if isinstance(tree, list):
        return [_to_numpy(v) for v in tree]
    if isinstance(tree, tuple):
        return tuple(_to_numpy(v) for v in tree)
    if isinstance(tree, dict):
        return {k: _to_numpy(v) for k, v in tree.items()}
    if isinstance(tree, (set, frozenset, str, bool, int, float)) or tree is None:
        return tree
    if hasattr(tree, "block_until_ready") or hasattr(tree, "__array__"):
        return np.asarray(tree)
    return tree


def _run_mode(f, test: dict) -> Any:
    mode = test["mode"]
    calls = test["calls"]
    if mode == "call":
        return [_to_numpy(f(*c["args"], **c["kwargs"])) for c in calls]
    if mode == "jit":
        out = []
        for c in calls:
            eager = _to_numpy(f(*c["args"], **c["kwargs"]))
            jitted = _to_numpy(_call_jit(f, c["args"], c["kwargs"]))
            out.append({"eager": eager, "jit": jitted})
        return out
    if mode == "vmap":
        out = []
        for c in calls:
            axes = test["in_axes"]
            batched = _to_numpy(_call_vmap(f, c["args"], c["kwargs"], axes))
            items = [_to_numpy(o) for o in _loop_items(f, c["args"], c["kwargs"], axes)]
            out.append({"vmap": batched, "loop": items})
        return out
    if mode == "pure":
        out = []
        for c in calls:
            before = [np.array(a, copy=True) if isinstance(a, np.ndarray) else None for a in c["args"]]
            first = _to_numpy(f(*c["args"], **c["kwargs"]))
            second = _to_numpy(f(*c["args"], **c["kwargs"]))
            mutated = [i for i, (a, b) in enumerate(zip(c["args"], before, strict=True))
                       if b is not None and not np.array_equal(a, b, equal_nan=True)]
            out.append({"first": first, "second": second, "mutated": mutated})
        return out
    if mode == "grad":
        out = []
        argnums = tuple(test["grad"]["argnums"])
        for c in calls:
            cot = jnp.asarray(c["cotangent"])
            args = c["args"]

            def scalar(*diff, args=args, c=c, cot=cot, argnums=argnums):
                a = list(args)
                for i, x in zip(argnums, diff, strict=True):
                    a[i] = x
                return jnp.sum(jnp.asarray(f(*a, **c["kwargs"])) * cot)

            grads = jax.grad(scalar, argnums=tuple(range(len(argnums))))(
                *[jnp.asarray(args[i]) for i in argnums])
            out.append(_to_numpy(tuple(grads)))
        return out
    if mode == "check_grads":
        out = []
        argnums = tuple(test["grad"]["argnums"])
        for c in calls:
            with jax.enable_x64(True):
                args = [a.astype(np.float64) if isinstance(a, np.ndarray) and a.dtype.kind == "f" else a
                        for a in c["args"]]

                def fn(*diff, args=args, c=c, argnums=argnums):
                    a = list(args)
                    for i, x in zip(argnums, diff, strict=True):
                        a[i] = x
                    return f(*a, **c["kwargs"])

                try:
                    jax.test_util.check_grads(fn, tuple(jnp.asarray(args[i]) for i in argnums),
                                              order=1, modes=("rev",))
                    out.append("ok")
                except AssertionError as e:
                    out.append("gradient differs from finite differences: " + str(e)[:600])
        return out
    if mode == "keys":
        spec = test["keys"]
        out = []
        compiled: dict[str, Any] = {}  # one program for all calls whose static arguments agree
        for c in calls:
            keys = jax.random.split(jax.random.key(int(spec["seed"])), int(spec["count"]))
            idx, kw, rebuild = _split_static(c["args"], c["kwargs"])
            static = repr([(i, a) for i, a in enumerate(c["args"]) if i not in idx]) + repr(
                sorted((k, v) for k, v in c["kwargs"].items() if k not in kw))

            def h(k, arrs, kw_arrs, rebuild=rebuild):
                a, kk = rebuild(arrs, kw_arrs)
                return f(k, *a, **kk)

            arrs = [c["args"][i] for i in idx]
            kw_arrs = {k: c["kwargs"][k] for k in kw}
            try:
                if static not in compiled:
                    compiled[static] = jax.jit(jax.vmap(h, in_axes=(0, None, None)))
                samples = _to_numpy(compiled[static](keys, arrs, kw_arrs))  # one compile, not op by op
                how = "vmap"
            except GradeTimeout:
                raise
            except Exception:  # noqa: BLE001 - not vmappable: fall back to a jitted loop
                jg = jax.jit(h)
                samples = np.stack([np.asarray(jg(k, arrs, kw_arrs)) for k in keys])
                how = "loop"
            out.append({"samples": samples, "how": how})
        return out
    raise ValueError(f"unknown test mode {mode!r}")


def _short_tb(e: BaseException, limit: int = 4000) -> str:
    tb = "".join(traceback.format_exception(type(e), e, e.__traceback__))
    lines = [ln for ln in tb.splitlines() if "jaxgfx/grading/_worker.py" not in ln]
    text = "\n".join(lines)
    return text if len(text) <= limit else "...\n" + text[-limit:]


def _send(conn, header: dict, blobs=()) -> None:
    conn.send_bytes(_wire.encode(header, list(blobs)))


def _run_one(f, test: dict, timeout: float, capture: _Capture) -> tuple[dict, list]:
    _VIOLATIONS.clear()
    _ACTIVE_FORBID.clear()
    _ACTIVE_FORBID.update(test.get("forbid", ()))
    header: dict = {"event": "result", "index": test["index"]}
    blobs: list = []
    t0 = time.perf_counter()
    signal.setitimer(signal.ITIMER_REAL, timeout)
    try:
        try:
            outputs = _run_mode(f, test)
            tree = _wire.to_wire_tree(outputs, blobs)
            header.update(status="ok", outputs=tree)
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
    except GradeTimeout:
        header.update(status="timeout", message=f"timed out after {timeout:g} s")
        blobs = []
    except ForbiddenCall as e:
        header.update(status="forbidden", message=str(e))
        blobs = []
    except NotImplementedError as e:
        header.update(status="not_implemented", message=str(e) or "raises NotImplementedError")
        blobs = []
    except _wire.WireError as e:
        header.update(status="error", message=f"unsupported return value: {e}")
        blobs = []
    except RecursionError as e:
        header.update(status="error", message=f"RecursionError: {e}")
        blobs = []
    except BaseException as e:  # noqa: BLE001 - anything the submission raises (incl. SystemExit)
        header.update(status="error", message=f"{type(e).__name__}: {e}"[:2000], traceback=_short_tb(e))
        blobs = []
    header["seconds"] = time.perf_counter() - t0
    _ACTIVE_FORBID.clear()
    if _VIOLATIONS:
        header["violations"] = sorted(_VIOLATIONS)
    text, total = capture.collect()
    header["stdout"] = text
    header["stdout_bytes"] = total
    return header, blobs


def _vm_bytes() -> int:
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmSize:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


def _readable_as(user: str, paths: list[str]) -> bool:
    """Whether ``user`` can read the Python installation and the submission (checked with the
    effective ids only, so that root can still switch back)."""
    import pwd

    pw = pwd.getpwnam(user)
    os.setegid(pw.pw_gid)
    os.seteuid(pw.pw_uid)
    try:
        return all(os.access(p, os.R_OK, effective_ids=True) for p in paths)
    finally:
        os.seteuid(0)
        os.setegid(0)


def _drop_privileges(user: str, paths: list[str]) -> str | None:
    """Become ``user`` for good; returns a note when that would break imports (then stays)."""
    import pwd

    try:
        pw = pwd.getpwnam(user)
    except KeyError:
        return f"no user {user!r}: workers ran with the grader's privileges"
    if not _readable_as(user, paths):
        return (f"the Python installation is not readable by {user!r} (e.g. under /root): workers ran "
                "with the grader's privileges, so they could read the hidden references")
    os.setgroups([])
    os.setgid(pw.pw_gid)
    os.setuid(pw.pw_uid)
    os.environ["HOME"] = "/tmp"
    return None


def _import(name: str, path: str, timeout: float):
    signal.setitimer(signal.ITIMER_REAL, timeout)
    try:
        spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
        return module
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)


def worker_main(conn, job: dict) -> None:
    """Entry point of the forked worker (see the module docstring). Never returns normally.

    ``job["modules"]`` maps module names to files; the tests run in order, each module imported
    (under its own alarm) just before its first test, so the JAX warm-up (compiling the basic
    operations) is paid once per worker rather than once per module.
    """
    try:
        os.setpgid(0, 0)  # own process group: the grader kills it whole on timeout
    except OSError:
        pass
    capture = _Capture(int(job.get("output_cap", 16384)))
    signal.signal(signal.SIGALRM, _on_alarm)
    # A compilation cache entry is code that later processes run, so a submission's programs must
    # not land where other submissions' workers or the grader read them: jaxgfx.render does not turn
    # its cache on in a worker.
    os.environ["JAXGFX_CACHE"] = "0"
    if job.get("fast_compile", True):
        # Test inputs are tiny: compile time dominates, so skip LLVM's expensive optimisations
        # (about 20% less CPU for the whole suite). Read when the backend starts, just below.
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=0"
                                   " --xla_llvm_disable_expensive_passes=true").strip()
    # Grading is small arrays: the CPU backend, also on machines with a GPU (two workers would
    # each try to reserve most of its memory, and RLIMIT_AS does not mix with GPU drivers).
    jax.config.update("jax_platforms", job.get("platform", "cpu"))
    jnp.zeros(()).block_until_ready()  # start the backend before the memory limit
    resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
    mem = job.get("memory_mb")
    if mem:
        limit = _vm_bytes() + int(mem) * 1024 * 1024
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    note = None
    if job.get("drop_user") and os.geteuid() == 0:
        import importlib.util as _u

        paths = [os.path.dirname(jax.__file__), os.path.dirname(np.__file__), *job["modules"].values()]
        spec = _u.find_spec("jax.experimental.multihost_utils")  # a lazily imported module
        if spec is not None and spec.origin:
            paths.append(spec.origin)
        note = _drop_privileges(job["drop_user"], paths)
    _install_guards([n for t in job["tests"] for n in t.get("forbid", ())])
    capture.collect()
    if note:
        _send(conn, {"event": "note", "text": note})
    modules: dict[str, Any] = {}
    failed: set[str] = set()
    for test in job["tests"]:
        name = test["module"]
        if name in failed:
            continue
        if name not in modules:
            _send(conn, {"event": "import", "module": name})
            try:
                modules[name] = _import(f"submission_{name}", job["modules"][name], float(job["import_timeout"]))
            except GradeTimeout:
                text, _ = capture.collect()
                _send(conn, {"event": "import_error", "module": name, "stdout": text, "message":
                             f"importing the module timed out after {job['import_timeout']:g} s"})
                failed.add(name)
                continue
            except BaseException as e:  # noqa: BLE001 - syntax errors, import errors, sys.exit at import
                text, _ = capture.collect()
                _send(conn, {"event": "import_error", "module": name, "message": f"{type(e).__name__}: {e}"[:2000],
                             "traceback": _short_tb(e), "stdout": text})
                failed.add(name)
                continue
            text, total = capture.collect()
            _send(conn, {"event": "imported", "module": name, "stdout": text, "stdout_bytes": total})
        f = getattr(modules[name], test["function"], None)
        _send(conn, {"event": "start", "index": test["index"]})
        if not callable(f):
            _send(conn, {"event": "result", "index": test["index"], "status": "error",
                         "message": f"the module has no function {test['function']!r}",
                         "seconds": 0.0, "stdout": "", "stdout_bytes": 0})
            continue
        header, blobs = _run_one(f, test, float(job["timeout"]), capture)
        try:
            _send(conn, header, blobs)
        except _wire.WireError as e:
            _send(conn, {"event": "result", "index": test["index"], "status": "error",
                         "message": f"unsupported return value: {e}", "seconds": header["seconds"],
                         "stdout": header.get("stdout", ""), "stdout_bytes": header.get("stdout_bytes", 0)})
    ru = resource.getrusage(resource.RUSAGE_SELF)
    _send(conn, {"event": "done", "cpu_seconds": ru.ru_utime + ru.ru_stime})
    os._exit(0)
