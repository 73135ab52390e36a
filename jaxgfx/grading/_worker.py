"""The grading worker: runs one submission's tests, one request at a time, in a sandbox.

Started by its supervisor (:mod:`jaxgfx.grading._supervisor`) as a fresh interpreter whose only
jaxgfx is the *worker runtime*: this module, :mod:`~jaxgfx.grading._wire` and the supervisor,
copied into a private folder. The library, the suite builders, ``grading._refs`` and every
reference file are not importable here, and under the supervisor's namespaces not even on disk.

The grader sends one request at a time over a pipe (fd 4) and reads one reply per request from
another (fd 3), both in :mod:`~jaxgfx.grading._wire`'s format (JSON plus ``.npy``, never pickle).
Each request carries a nonce drawn by the grader when it asks; a reply must repeat it. Requests:

- ``config``: output cap and memory allowance; the worker starts JAX's CPU backend, limits its
  address space (``RLIMIT_AS``: the backend's own reservation plus ``memory_mb``) and says ready;
- ``import``: import one submission module (its prints are captured and returned);
- ``test``: run one test. Plain calls, purity and Monte Carlo tests run eagerly and return their
  outputs. The ``jit``, ``vmap``, ``grad`` and ``check_grads`` tests receive only the shapes and
  dtypes of their array inputs and return a serialized ``jax.export`` of the jitted function
  (``vmap``: with a symbolic batch size; gradients: with its VJP); the grader runs that export in
  a separate judge process on the real inputs and compares with the references. A function that
  cannot be traced cannot be exported, and whatever the submission patches here, an export must
  itself compute the right values to earn anything;
- ``judge`` (only sent to a judge, a worker that never imports student code): deserialize an
  export, refuse custom calls outside a short list, run it (or its gradient, or
  ``jax.test_util.check_grads`` on it, in float64) on the grader's inputs and return the outputs.

fd 1 and 2 go into a pipe drained by a thread, keeping the first ``output_cap`` bytes per test.
Each test runs under a ``setitimer`` alarm; a crash or a hang the alarm cannot stop is the
grader's to handle (its supervisor kills the worker and a new one takes the remaining tests).
"""

from __future__ import annotations

import importlib.util
import os
import re
import resource
import signal
import sys
import threading
import time
import traceback
from multiprocessing.connection import Connection
from typing import Any

import jax
import jax.numpy as jnp
import jax.test_util  # noqa: F401 - the judge's check_grads
import numpy as np
from jax import export as jax_export

from . import _wire

__all__ = ["main", "GradeTimeout"]

# Taken before any submission runs: a module that patches jax.jit or jax.vmap changes its own
# functions, not how the worker exports and batches those of the modules graded after it.
_jit, _vmap = jax.jit, jax.vmap


class GradeTimeout(BaseException):
    """Raised by the alarm; a BaseException so that ``except Exception`` in a submission
    does not swallow it."""


class ForbiddenCall(BaseException):
    """Raised when graded code calls into the jaxgfx library (which is not there to call)."""


# ------------------------------------------------------------------ the absent library


class _LibraryStub:
    """Stands for any name under ``jaxgfx`` outside the runtime: importing it works (so a module
    that imports a library helper it never uses still grades), calling it raises ForbiddenCall.
    It holds no implementation: the library's code is not in this process or on its disk."""

    def __init__(self, name: str):
        object.__setattr__(self, "_name", name)

    def __getattr__(self, attr: str):
        if attr.startswith("__"):
            raise AttributeError(attr)
        return _LibraryStub(f"{self._name}.{attr}")

    def __call__(self, *args, **kwargs):
        raise ForbiddenCall(f"calls {self._name}: the jaxgfx library (the reference versions of the "
                            "exercises) is not available to graded code; write it yourself")

    def __repr__(self) -> str:
        return f"<not available to graded code: {self._name}>"


class _StubModule(type(sys)):
    def __getattr__(self, attr: str):
        if attr.startswith("__"):
            raise AttributeError(attr)
        return _LibraryStub(f"{self.__name__}.{attr}")


class _LibraryFinder:
    """Last on ``sys.meta_path``: any ``jaxgfx`` module the runtime lacks becomes a stub module."""

    @staticmethod
    def find_spec(fullname, path=None, target=None):
        if not fullname.startswith("jaxgfx."):
            return None
        return importlib.util.spec_from_loader(fullname, _LibraryFinder, is_package=True)

    @staticmethod
    def create_module(spec):
        m = _StubModule(spec.name)
        m.__path__ = []
        return m

    @staticmethod
    def exec_module(module):
        return None


def _runtime_getattr(name: str):
    """``jaxgfx.<name>`` for names the runtime package lacks (re-exports such as jaxgfx.rotate_z)."""
    if name.startswith("__"):
        raise AttributeError(name)
    return _LibraryStub(f"jaxgfx.{name}")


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


# ------------------------------------------------------------------ running one test


def _on_alarm(signum, frame):
    raise GradeTimeout()


def _is_spec(x: Any) -> bool:
    return isinstance(x, dict) and set(x) == {"__spec__"}


def _split(args: list, kwargs: dict, is_array):
    """Positions of the traced (array) arguments and a function of them that calls ``f``."""
    idx = [i for i, a in enumerate(args) if is_array(a)]
    kw = [k for k, v in kwargs.items() if is_array(v)]

    def bind(f):
        def g(arrs, kw_arrs):
            a = list(args)
            for i, x in zip(idx, arrs, strict=True):
                a[i] = x
            k = dict(kwargs)
            k.update(kw_arrs)
            return f(*a, **k)

        return g

    return idx, kw, bind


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


class _NoDebugCallbacks:
    """``jax.debug.print`` and ``jax.debug.callback`` as no-ops while a function is exported: they
    lower to host callbacks, which an export cannot carry (and the judge would not run), so a
    debugging print left in honest code would otherwise cost its jit, vmap and gradient tests."""

    def __enter__(self):
        self.saved = (jax.debug.print, jax.debug.callback)
        jax.debug.print = lambda *args, **kwargs: None
        jax.debug.callback = lambda *args, **kwargs: None

    def __exit__(self, *exc):
        jax.debug.print, jax.debug.callback = self.saved


def _export(f, c: dict, test: dict) -> np.ndarray:
    """A serialized ``jax.export`` of ``f`` for this call's shapes (see the module docstring)."""
    mode = test["mode"]
    args, kwargs = list(c["args"]), dict(c["kwargs"])
    idx, kw, bind = _split(args, kwargs, _is_spec)
    g = bind(f)
    x64 = mode == "check_grads"

    def sds(spec, batched: tuple = ()):
        shape, dtype = spec["__spec__"]
        dt = np.dtype(dtype)
        if x64 and dt.kind == "f":
            dt = np.dtype(np.float64)
        return jax.ShapeDtypeStruct(tuple(batched) + tuple(shape[len(batched):]), dt)

    if mode == "vmap":
        axes = [test["in_axes"][i] if i < len(test["in_axes"]) else None for i in idx]
        (b,) = jax_export.symbolic_shape("b")

        def fn(arrs, kw_arrs):
            return _vmap(lambda *xs: g(list(xs), kw_arrs), in_axes=tuple(axes))(*arrs)

        arr_specs = [sds(args[i], (b,) if ax is not None else ()) for i, ax in zip(idx, axes, strict=True)]
    else:
        fn = g
        arr_specs = [sds(args[i]) for i in idx]
    kw_specs = {k: sds(kwargs[k]) for k in kw}
    with jax.enable_x64(x64), _NoDebugCallbacks():
        exported = jax_export.export(_jit(fn))(arr_specs, kw_specs)
        data = exported.serialize(vjp_order=1 if mode in ("grad", "check_grads") else 0)
    return np.frombuffer(bytes(data), np.uint8)


def _run_mode(f, test: dict) -> Any:
    mode = test["mode"]
    calls = test["calls"]
    if mode == "call":
        return [_to_numpy(f(*c["args"], **c["kwargs"])) for c in calls]
    if mode in ("jit", "vmap", "grad", "check_grads"):
        return [{"export": _export(f, c, test)} for c in calls]
    if mode == "pure":
        out = []
        for c in calls:
            first = _to_numpy(f(*c["args"], **c["kwargs"]))
            second = _to_numpy(f(*c["args"], **c["kwargs"]))
            after = [a if isinstance(a, np.ndarray) else None for a in c["args"]]
            out.append({"first": first, "second": second, "after": after})
        return out
    if mode == "keys":
        spec = test["keys"]
        out = []
        compiled: dict[str, Any] = {}  # one program for all calls whose static arguments agree
        for c in calls:
            keys = jax.random.split(jax.random.key(int(spec["seed"])), int(spec["count"]))
            idx, kw, bind = _split(c["args"], c["kwargs"], lambda a: isinstance(a, np.ndarray))
            static = repr([(i, a) for i, a in enumerate(c["args"]) if i not in idx]) + repr(
                sorted((k, v) for k, v in c["kwargs"].items() if k not in kw))

            def h(k, arrs, kw_arrs, bind=bind):
                return bind(lambda *xs, **kk: f(k, *xs, **kk))(arrs, kw_arrs)

            arrs = [c["args"][i] for i in idx]
            kw_arrs = {k: c["kwargs"][k] for k in kw}
            try:
                if static not in compiled:
                    compiled[static] = _jit(_vmap(h, in_axes=(0, None, None)))
                samples = _to_numpy(compiled[static](keys, arrs, kw_arrs))  # one compile, not op by op
                how = "vmap"
            except GradeTimeout:
                raise
            except Exception:  # noqa: BLE001 - not vmappable: fall back to a jitted loop
                jg = _jit(h)
                samples = np.stack([np.asarray(jg(k, arrs, kw_arrs)) for k in keys])
                how = "loop"
            out.append({"samples": samples, "how": how})
        return out
    raise ValueError(f"unknown test mode {mode!r}")


def _short_tb(e: BaseException, limit: int = 4000) -> str:
    # The submission's frames only (the worker's own are of no use to a student).
    frames = [f for f in traceback.extract_tb(e.__traceback__)
              if not f.filename.replace(os.sep, "/").endswith("jaxgfx/grading/_worker.py")]
    text = ("Traceback (most recent call last):\n" + "".join(traceback.format_list(frames))
            + "".join(traceback.format_exception_only(type(e), e))).rstrip()
    return text if len(text) <= limit else "...\n" + text[-limit:]


def _library_import(e: BaseException) -> str | None:
    """The jaxgfx module a submission tried to import (the library is not there to be used)."""
    name = getattr(e, "name", None) or ""
    if isinstance(e, ImportError) and (name == "jaxgfx" or name.startswith("jaxgfx.")):
        return name
    return None


def _failure(e: BaseException, timeout: float) -> dict:
    if isinstance(e, GradeTimeout):
        return {"status": "timeout", "message": f"timed out after {timeout:g} s"}
    if isinstance(e, ForbiddenCall):
        return {"status": "forbidden", "message": str(e)}
    lib = _library_import(e)
    if lib is not None:
        return {"status": "forbidden", "message": f"imports {lib}: the jaxgfx library is not available to "
                "graded code (it holds the reference versions of the exercises); write it yourself"}
    if isinstance(e, NotImplementedError):
        return {"status": "not_implemented", "message": str(e) or "raises NotImplementedError"}
    if isinstance(e, _wire.WireError):
        return {"status": "error", "message": f"unsupported return value: {e}"}
    if isinstance(e, RecursionError):
        return {"status": "error", "message": f"RecursionError: {e}"}
    return {"status": "error", "message": f"{type(e).__name__}: {e}"[:2000], "traceback": _short_tb(e)}


def _run_one(f, test: dict, timeout: float, capture: _Capture) -> tuple[dict, list]:
    header: dict = {"event": "result"}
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
    except BaseException as e:  # noqa: BLE001 - anything the submission raises (incl. SystemExit)
        header.update(_failure(e, timeout))
        blobs = []
    header["seconds"] = time.perf_counter() - t0
    text, total = capture.collect()
    header["stdout"] = text
    header["stdout_bytes"] = total
    return header, blobs


# ------------------------------------------------------------------ the judge

# Custom calls a judged export may contain: typed FFI calls (XLA checks their buffers against the
# HLO types) of jax's own CPU lowerings, and the annotations shape polymorphism adds. Anything else
# (a legacy custom call reads raw pointers by an opaque descriptor) is refused unrun.
_CUSTOM_CALL_OK = re.compile(r"^(lapack_[a-z0-9_]+_ffi|Sharding|SPMDFullToShardShape|SPMDShardToFullShape|"
                             r"shape_assertion|annotate_device_placement|cu_threefry2x32_ffi)$")
_CUSTOM_CALL = re.compile(r"custom_call\s*@([A-Za-z0-9_.$-]+)|call_target_name\s*=\s*\"([^\"]*)\"")


def _judge(req: dict, arrays: list) -> Any:
    kind = req["kind"]
    data = _wire.tree_from_wire(req["data"], arrays)
    blob = data["export"]
    if not isinstance(blob, np.ndarray) or blob.dtype != np.uint8 or blob.ndim != 1:
        raise ValueError("the reply for this test holds no export")
    exported = jax_export.deserialize(bytearray(blob.tobytes()))
    text = exported.mlir_module()
    for m in _CUSTOM_CALL.finditer(text):
        target = m.group(1) or m.group(2)
        if not _CUSTOM_CALL_OK.match(target):
            raise ValueError(f"the export calls the custom call {target!r}, which the grader does not run")
    args, kwargs = list(data["args"]), dict(data["kwargs"])
    idx, kw, _ = _split(args, kwargs, lambda a: isinstance(a, np.ndarray))
    x64 = kind == "check_grads"
    with jax.enable_x64(x64):
        def cast(a):
            return a.astype(np.float64) if x64 and a.dtype.kind == "f" else a

        arrs = [jnp.asarray(cast(args[i])) for i in idx]
        kw_arrs = {k: jnp.asarray(cast(kwargs[k])) for k in kw}
        if kind in ("jit", "vmap"):
            return _to_numpy(exported.call(arrs, kw_arrs))
        pos = [idx.index(int(i)) for i in data["argnums"]]

        def with_diff(diff):
            a = list(arrs)
            for p, x in zip(pos, diff, strict=True):
                a[p] = x
            return exported.call(a, kw_arrs)

        if kind == "grad":
            cot = jnp.asarray(data["cotangent"])

            def scalar(*diff):
                return jnp.sum(jnp.asarray(with_diff(diff)) * cot)

            return _to_numpy(tuple(jax.grad(scalar, argnums=tuple(range(len(pos))))(*[arrs[p] for p in pos])))
        if kind == "check_grads":
            value = _to_numpy(exported.call(arrs, kw_arrs))
            try:
                jax.test_util.check_grads(lambda *d: with_diff(d), tuple(arrs[p] for p in pos), order=1,
                                          modes=("rev",))
                verdict = "ok"
            except AssertionError as e:
                verdict = "gradient differs from finite differences: " + str(e)[:600]
            return {"value": value, "grads": verdict}
    raise ValueError(f"unknown judge kind {kind!r}")


# ------------------------------------------------------------------ main loop


def _vm_bytes() -> int:
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmSize:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


def _reap() -> None:
    """Collect the dead children an earlier test left (the supervisor's sweep killed them). In its
    own PID namespace the worker is PID 1, so every orphan of the submission becomes its child,
    and a zombie keeps its place in the pids cgroup: unreaped, a fork bomb's leftovers would leave
    the next tests unable to start a thread (JAX's then crash)."""
    while True:
        try:
            pid, _ = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            return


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


def main(reply_fd: int, request_fd: int) -> None:
    """Entry point of the worker process (see the module docstring). Never returns normally."""
    rep = Connection(reply_fd, readable=False)
    req = Connection(request_fd, writable=False)

    def send(header: dict, blobs=()) -> None:
        rep.send_bytes(_wire.encode(header, list(blobs)))

    def receive() -> tuple[dict, list]:
        try:
            return _wire.decode(req.recv_bytes(_wire.MAX_MESSAGE))
        except (EOFError, OSError):
            os._exit(0)  # the grader is gone

    config, _ = receive()
    sys.argv = ["jaxgfx-grade-worker"]
    sys.meta_path.append(_LibraryFinder)
    sys.modules["jaxgfx"].__getattr__ = _runtime_getattr
    capture = _Capture(int(config.get("output_cap", 16384)))
    signal.signal(signal.SIGALRM, _on_alarm)
    # A compilation cache entry is code that later processes run, so a submission's programs must
    # not land where other submissions' workers or the grader read them: jaxgfx.render does not turn
    # its cache on in a worker.
    os.environ["JAXGFX_CACHE"] = "0"
    # XLA's compile options arrive in XLA_FLAGS, which the grader sets in the worker's environment
    # (jaxgfx.grading._sandbox.Supervised); the backend reads them when it starts, just below.
    # Grading is small arrays: the CPU backend, also on machines with a GPU (two workers would
    # each try to reserve most of its memory, and RLIMIT_AS does not mix with GPU drivers).
    jax.config.update("jax_platforms", "cpu")
    jnp.zeros(()).block_until_ready()  # start the backend before the memory limit
    mem = config.get("memory_mb")
    if mem:
        limit = _vm_bytes() + int(mem) * 1024 * 1024
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    capture.collect()
    send({"event": "ready", "nonce": config["nonce"]})
    timeout = float(config["timeout"])
    modules: dict[str, Any] = {}
    while True:
        header, arrays = receive()
        _reap()
        op, nonce = header.get("op"), header.get("nonce")
        if op == "import":
            name = str(header["module"])
            try:
                modules[name] = _import(f"submission_{name}", str(header["path"]), timeout)
            except BaseException as e:  # noqa: BLE001 - syntax errors, import errors, sys.exit at import
                text, total = capture.collect()
                fail = _failure(e, timeout)
                if fail["status"] == "timeout":
                    fail["message"] = f"importing the module timed out after {timeout:g} s"
                send({"event": "import_error", "nonce": nonce, **fail, "stdout": text, "stdout_bytes": total})
                continue
            text, total = capture.collect()
            send({"event": "imported", "nonce": nonce, "stdout": text, "stdout_bytes": total})
        elif op == "test":
            test = _wire.tree_from_wire(header["test"], arrays)
            f = getattr(modules.get(test["module"]), test["function"], None)
            if not callable(f):
                send({"event": "result", "nonce": nonce, "status": "error",
                      "message": f"the module has no function {test['function']!r}",
                      "seconds": 0.0, "stdout": "", "stdout_bytes": 0})
                continue
            out, blobs = _run_one(f, test, timeout, capture)
            out["nonce"] = nonce
            try:
                send(out, blobs)
            except _wire.WireError as e:
                send({"event": "result", "nonce": nonce, "status": "error", "message": f"unsupported return value: {e}",
                      "seconds": out["seconds"], "stdout": out.get("stdout", ""),
                      "stdout_bytes": out.get("stdout_bytes", 0)})
        elif op == "judge":
            signal.setitimer(signal.ITIMER_REAL, timeout)
            blobs: list = []
            try:
                try:
                    tree = _wire.to_wire_tree(_judge(header, arrays), blobs)
                finally:
                    signal.setitimer(signal.ITIMER_REAL, 0)
                out = {"event": "judged", "nonce": nonce, "status": "ok", "outputs": tree}
            except GradeTimeout:
                out, blobs = {"event": "judged", "nonce": nonce, "status": "timeout",
                              "message": f"running the exported function took more than {timeout:g} s"}, []
            except Exception as e:  # noqa: BLE001 - a broken or forged export
                out, blobs = {"event": "judged", "nonce": nonce, "status": "error",
                              "message": f"{type(e).__name__}: {e}"[:1500]}, []
            capture.collect()
            send(out, blobs)
        else:  # "bye" and anything unknown
            ru = resource.getrusage(resource.RUSAGE_SELF)
            send({"event": "done", "nonce": nonce, "cpu_seconds": ru.ru_utime + ru.ru_stime})
            os._exit(0)
